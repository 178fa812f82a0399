"""The layering rules of docs/architecture.md, read from the code's own imports (ast).

- nothing in ``swarm_mj`` imports ``training``, but the front door ``swarm_mj/cli.py``;
- ``swarm_mj/comms`` is pure torch: it imports neither MuJoCo nor the env side;
- ``training/`` has no import cycle (imports inside functions count too: a cycle is a
  cycle wherever the import statement sits).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FRONT_DOOR = "swarm_mj.cli"
ENV_SIDE = ("mujoco", "swarm_mj.env", "swarm_mj.sim", "swarm_mj.scene", "swarm_mj.tasks")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(package: str) -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / package).rglob("*.py"))}


def imports(path: Path) -> set[str]:
    """Every module named by an import statement of ``path`` (relative ones resolved):
    ``from a import b`` names ``a.b`` where that is a module of the repo, else ``a``."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(
                    sub
                    if (ROOT / sub.replace(".", "/")).with_suffix(".py").is_file()
                    or (ROOT / sub.replace(".", "/") / "__init__.py").is_file()
                    else base
                )
    return found


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_library_never_imports_the_trainer_but_through_the_front_door():
    offenders = {
        name: sorted(i for i in imports(path) if within(i, ("training",)))
        for name, path in modules("swarm_mj").items()
        if name != FRONT_DOOR
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def test_comms_is_pure_torch():
    offenders = {
        name: sorted(i for i in imports(path) if within(i, ENV_SIDE))
        for name, path in modules("swarm_mj/comms").items()
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def import_graph(package: str) -> dict[str, set[str]]:
    mods = modules(package)
    return {
        name: {i for i in imports(path) if i in mods and i != name} for name, path in mods.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a path that ends where it starts, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_training_has_no_import_cycle():
    assert find_cycle(import_graph("training")) is None


@pytest.mark.parametrize(
    "graph, cycle",
    [
        ({"a": {"b"}, "b": {"a"}}, ["a", "b", "a"]),
        ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
        ({"a": {"b"}, "b": {"c"}, "c": {"b"}}, ["b", "c", "b"]),
    ],
)
def test_the_cycle_finder_finds_cycles(graph, cycle):
    assert find_cycle(graph) == cycle


def test_the_import_reader_sees_imports_inside_functions():
    found = imports(ROOT / "swarm_mj" / "cli.py")
    assert "training.evaluate" in found  # imported inside a function of the front door
    assert "swarm_mj.errors" in found
