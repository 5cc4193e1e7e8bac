"""Test tooling shared by the tests and the benchmarks (never shipped in the wheel): live servers,
a throwaway PostgreSQL, stream readers, factories of stored rows."""
