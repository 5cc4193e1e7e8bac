"""The shape of the house, computed from the sources: imports run one way (no cycle, counting
imports inside functions), the trainer never imports the app, and no function runs past a
screenful and a half."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("app", "trainer")
MAX_FUNCTION_LINES = 100


def module_files() -> dict[str, Path]:
    """Every module of the packages by dotted name (a package by its `__init__`)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> Iterator[str]:
    """The dotted names an import statement asks for: `from x import y` names `x.y` too, which
    is a module when `y` is a submodule."""
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    if node.level:  # relative: counted from the importing module's package
        package = module.split(".") if is_package else module.split(".")[:-1]
        base = ".".join(package[: len(package) - node.level + 1] + ([node.module or ""]))
        base = base.rstrip(".")
    else:
        base = node.module or ""
    yield base
    for alias in node.names:
        yield f"{base}.{alias.name}"


def import_graph() -> dict[str, set[str]]:
    """module -> the modules of the packages it imports, wherever the import stands."""
    files = module_files()
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _imported(node, name, is_package):
                # `import a.b.c` and `from a.b import c` reach the deepest module they name.
                while target and target not in files:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def room_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The same imports between rooms: a subpackage stands for every module in it
    (`trainer.models.fitting` is `trainer.models`), a top-level module for itself."""

    def room(module: str) -> str:
        return ".".join(module.split(".")[:2])

    rooms: dict[str, set[str]] = {room(m): set() for m in graph}
    for module, targets in graph.items():
        rooms[room(module)] |= {room(t) for t in targets} - {room(module)}
    return rooms


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def a_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One cycle through the component's first module, as a path that ends where it began."""
    members, start = set(component), component[0]
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt_frontier = []
        for node in frontier:
            for nxt in sorted(graph[node] & members):
                if nxt == start:
                    return [*paths[node], start]
                if nxt not in paths:
                    paths[nxt] = [*paths[node], nxt]
                    nxt_frontier.append(nxt)
        frontier = nxt_frontier
    raise AssertionError(f"{component} is no cycle")


def test_the_graph_sees_imports_inside_functions_and_submodules() -> None:
    graph = import_graph()
    assert room_graph(graph)["trainer.cli"] >= {"trainer.experiments", "trainer.settings"}
    # `from trainer.cli.arguments import ...` at module level of a command module.
    assert "trainer.cli.arguments" in graph["trainer.cli.run"]
    # `from trainer.cli import add_commands`: the package, whose `__init__` registers them.
    assert "trainer.cli" in graph["app.cli"]
    # `from app.core.db import upgrade_database` inside a function of app.cli.
    assert "app.core.db" in graph["app.cli"]


def cycles(graph: dict[str, set[str]]) -> list[str]:
    return [" -> ".join(a_cycle(graph, component)) for component in strongly_connected(graph)]


def test_no_import_cycle_between_modules() -> None:
    found = cycles(import_graph())
    assert found == [], "import cycles:\n" + "\n".join(found)


def test_no_import_cycle_between_rooms() -> None:
    """Rooms import one way too: models never import planning, the envs never the schedule."""
    found = cycles(room_graph(import_graph()))
    assert found == [], "import cycles between rooms:\n" + "\n".join(found)


def reaches(graph: dict[str, set[str]], start: str) -> set[str]:
    """Every module `start` imports, directly or through others."""
    seen, stack = set(), [start]
    while stack:
        for nxt in graph[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def test_models_never_import_planning() -> None:
    """Planning is built on the models, not the other way round."""
    graph = import_graph()
    models = [module for module in graph if module.startswith("trainer.models")]
    assert sorted(t for m in models for t in graph[m] if t.startswith("trainer.planning")) == []


def test_an_env_spec_needs_no_registry_and_no_search() -> None:
    assert not {"trainer.envs.registry", "trainer.envs.search"} & reaches(
        import_graph(), "trainer.envs.spec"
    )


def test_the_trainer_never_imports_the_app() -> None:
    graph = import_graph()
    reaching = sorted(
        f"{module} -> {target}"
        for module, targets in graph.items()
        if module.startswith("trainer")
        for target in targets
        if target.split(".")[0] == "app"
    )
    assert reaching == []


def test_nothing_imports_the_command_line() -> None:
    """The CLI is the top of the trainer: only `app.cli` (the one `overseer`) registers it."""
    graph = import_graph()
    importers = sorted(
        module
        for module, targets in graph.items()
        if not module.startswith("trainer.cli")
        and any(t == "trainer.cli" or t.startswith("trainer.cli.") for t in targets)
    )
    assert importers == ["app.cli"]


def imports_package(path: Path, package: str) -> bool:
    """Whether the module at `path` imports `package` (a third-party one), wherever the import
    stands."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            if any(alias.name.split(".")[0] == package for alias in node.names):
                return True
        elif isinstance(node, ast.ImportFrom) and not node.level:
            if (node.module or "").split(".")[0] == package:
                return True
    return False


def test_the_web_app_never_imports_torch() -> None:
    """torch is the trainer's and the worker's: the web process would pay over a second of
    start-up and about a hundred MB for it (fitting a client's blocker is `app.worker.fits`)."""
    reached, files = reaches(import_graph(), "app.main") | {"app.main"}, module_files()
    assert sorted(m for m in reached if imports_package(files[m], "torch")) == []


def long_functions() -> dict[str, int]:
    """`module.function` (or `module.Class.method`) -> its lines, for those over the limit."""
    found = {}
    for module, path in module_files().items():
        tree = ast.parse(path.read_text(), str(path))
        scopes: list[tuple[str, ast.AST]] = [(module, tree)]
        while scopes:
            prefix, scope = scopes.pop()
            for node in ast.iter_child_nodes(scope):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                    name = f"{prefix}.{node.name}"
                    scopes.append((name, node))
                    if isinstance(node, ast.ClassDef):
                        continue
                    lines = (node.end_lineno or node.lineno) - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        found[name] = lines
    return found


def test_no_function_over_100_lines() -> None:
    assert long_functions() == {}
