"""The house's rules (docs/architecture.md), checked on every module's imports: data flows one way, from the
world (warehouse/) to the minds (agents/) to the face (app.py, appkit/); benchmarks/ and examples/ stand beside
the face and nothing imports them; the world is numpy only; the planners need no torch; Ray lives only in the
experiments and examples; Gradio only in the face."""
import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("warehouse", "agents", "appkit", "benchmarks", "examples")

# room -> the rooms and third-party packages it must never import (the import's first dotted parts)
FORBIDDEN = {
    "warehouse": ("agents", "appkit", "benchmarks", "examples", "app", "torch", "gradio", "ray"),
    "agents": ("appkit", "benchmarks", "examples", "app", "gradio"),
    "agents.planning": ("torch", "agents.learners", "agents.experiments"),
    "agents.learners": ("agents.experiments", "ray"),
    "agents.policies": ("agents.experiments", "ray"),
    "agents.evaluate": ("agents.experiments", "ray"),
    "appkit": ("benchmarks", "examples", "app", "ray", "agents.experiments.train", "agents.experiments.evaluate",
               "agents.experiments.sweep"),
    "benchmarks": ("appkit", "examples", "app"),
    "examples": ("appkit", "benchmarks", "app"),
}
RAY_HOMES = ("agents.experiments.sweep", "examples", "benchmarks")  # the only modules that may import ray


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every module a file imports, at any depth of its code (a function's lazy import counts too), absolute."""
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found |= {f"{base}.{alias.name}" for alias in node.names}  # `from agents import trainer` names a module
    return found


def modules() -> dict[str, set[str]]:
    files = [ROOT / "app.py", *(p for room in ROOMS for p in (ROOT / room).rglob("*.py"))]
    return {module_name(p): imports_of(p) for p in files}


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def rule_breaks(graph: dict[str, set[str]]) -> list[str]:
    broken = []
    for module, imported in sorted(graph.items()):
        for room, banned in FORBIDDEN.items():
            if within(module, room):
                broken += [f"{module} imports {name} (forbidden in {room})" for name in sorted(imported)
                           for ban in banned if within(name, ban)]
        if not any(within(module, home) for home in RAY_HOMES):
            broken += [f"{module} imports {name} (Ray only in {', '.join(RAY_HOMES)})"
                       for name in sorted(imported) if within(name, "ray")]
    return broken


def test_every_room_keeps_the_house_rules():
    assert not rule_breaks(modules()), "\n".join(rule_breaks(modules()))


def test_the_rules_catch_an_arrow_back_up():
    """The checker itself: a world module importing torch or the minds, or a planner importing torch, is caught."""
    graph = {"warehouse.engine": {"numpy", "agents.planning.planner"}, "agents.planning.shield": {"torch"},
             "appkit.ui": {"benchmarks.speed"}, "agents.learners.trainer": {"ray.tune"}}
    found = "\n".join(rule_breaks(graph))
    for expected in ("warehouse.engine imports agents.planning.planner", "agents.planning.shield imports torch",
                     "appkit.ui imports benchmarks.speed", "agents.learners.trainer imports ray.tune"):
        assert expected in found


def test_relative_imports_resolve_to_their_package(tmp_path, monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "agents" / "planning").mkdir(parents=True)
    shield = tmp_path / "agents" / "planning" / "shield.py"
    shield.write_text("from .planner import PIBTPolicy\nfrom .. import policies\n\ndef f():\n    import torch\n")
    assert imports_of(shield) >= {"agents.planning.planner", "agents.policies", "torch"}


def test_no_circle_between_modules():
    """No module of ours reaches itself through imports of ours (a lazy import inside a function counts too)."""
    graph = modules()
    edges = {m: {n for n in imported if n in graph and n != m} for m, imported in graph.items()}

    def reach(start):
        seen, todo = set(), [start]
        while todo:
            for nxt in edges[todo.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    circles = sorted(m for m in edges if m in reach(m))
    assert not circles, f"modules on an import circle: {circles}"


@pytest.mark.parametrize("folder", ["agents", "appkit", "warehouse"])
def test_no_folder_outgrows_its_rooms(folder):
    """A folder of more than ~15 modules is split along its seams (docs/architecture.md)."""
    flat = [p for p in (ROOT / folder).glob("*.py") if p.name != "__init__.py"]
    assert len(flat) <= 15, f"{folder}/ has {len(flat)} modules in one folder"
