"""The HTTP side: routes (one module per resource), their dependencies, the guard middleware, the
OpenAPI schema and the exception handlers."""
