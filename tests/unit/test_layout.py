"""The layout's rules, checked on the imports: services depend on the shared library, never on each other,
and no robot-side service can reach the simulator's ground truth (rooms, goal cells, the generator's tables),
which only the sim and the benchmark's oracle may see."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROBOT_SIDE = ("perception", "mapping", "llm", "planner")


def _module_path(module: str) -> Path | None:
    base = REPO.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.exists():
            return path
    return None


def _project_imports(path: Path) -> set[str]:
    """Every project name a file imports, at its top or inside a function (a module or a name in one)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(n for n in names if n.split(".")[0] in ("services", "shared"))
    return found


def _reachable(service: str) -> set[str]:
    """The project modules a service's code can load, following imports through the shared library."""
    todo = list((REPO / "services" / service).rglob("*.py"))
    seen_files: set[Path] = set()
    modules: set[str] = set()
    while todo:
        path = todo.pop()
        if path in seen_files:
            continue
        seen_files.add(path)
        for module in _project_imports(path):
            parts = module.split(".")
            for prefix in (".".join(parts[:n]) for n in range(1, len(parts) + 1)):  # packages load first
                if (prefix_path := _module_path(prefix)) is not None:
                    modules.add(prefix)
                    todo.append(prefix_path)
    return modules


@pytest.mark.parametrize("service", [*ROBOT_SIDE, "sim"])
def test_a_service_imports_no_other_service(service):
    own = f"services.{service}"
    others = {m for m in _reachable(service) if m.startswith("services.") and m != own
              and not m.startswith(f"{own}.")}
    assert others == set(), f"services/{service} reaches into {sorted(others)}"


@pytest.mark.parametrize("service", ROBOT_SIDE)
def test_no_robot_side_service_can_load_the_ground_truth(service):
    truth = {m for m in _reachable(service) if m.startswith(("services.sim", "shared.oracle", "shared.evaluate"))}
    assert truth == set()


def test_the_check_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from shared.oracle import oracle_scores\n")
    assert "shared.oracle" in _project_imports(probe)
