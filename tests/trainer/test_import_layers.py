"""Imports in the trainer run one way (schedule -> oversight / agents -> planning -> models ->
envs -> types), counting imports inside functions, computed from the sources."""

from __future__ import annotations

import ast
from pathlib import Path

import trainer

ROOT = Path(trainer.__file__).parent

CORE = ("trainer.envs", "trainer.models", "trainer.planning", "trainer.oversight")
"""The packages whose modules must sit on no import cycle."""


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Every trainer module -> the trainer modules it imports anywhere in its source."""
    modules = {module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets.add(node.module)
                targets |= {f"{node.module}.{alias.name}" for alias in node.names}
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def reaches(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, stack = set(), [start]
    while stack:
        for nxt in graph[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def test_no_core_module_is_on_an_import_cycle() -> None:
    graph = import_graph()
    on_cycles = sorted(
        name for name in graph if name.startswith(CORE) and name in reaches(graph, name)
    )
    assert on_cycles == []


def test_models_never_import_planning_and_a_spec_needs_no_registry() -> None:
    graph = import_graph()
    models = [n for n in graph if n.startswith("trainer.models")]
    assert sorted(n for m in models for n in graph[m] if n.startswith("trainer.planning")) == []
    assert not {"trainer.envs.registry", "trainer.envs.search"} & reaches(
        graph, "trainer.envs.spec"
    )
