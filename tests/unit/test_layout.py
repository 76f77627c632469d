"""The layers, checked on the imports (docs/architecture.md, "Layers"): `shared` (the runtime) imports nothing of
ours; each service imports `shared` and nothing of another service or of the lab; the lab (`lab`) sits on top.
No robot-side service can reach the simulator's ground truth (rooms, goal cells, the generator's tables), which
only the sim and the benchmark's oracle may see."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("services", "shared", "lab")
ROBOT_SIDE = ("perception", "mapping", "llm", "planner", "ros2")
SERVICES = sorted(p.parent.name for p in (REPO / "services").glob("*/__main__.py"))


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
        found.update(n for n in names if n.split(".")[0] in PACKAGES)
    return found


def _reachable(folder: Path) -> set[str]:
    """The project modules a folder's code can load, following imports through every module they load."""
    todo = list(folder.rglob("*.py"))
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


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(f"{package}.")


def test_every_service_is_checked():
    assert set(ROBOT_SIDE) | {"sim"} <= set(SERVICES)


def test_the_runtime_library_imports_nothing_of_ours():
    assert {m for m in _reachable(REPO / "shared") if not _within(m, "shared")} == set()


@pytest.mark.parametrize("service", SERVICES)
def test_a_service_imports_the_runtime_only_besides_itself(service):
    own = f"services.{service}"
    foreign = {m for m in _reachable(REPO / "services" / service)
               if not _within(m, own) and not _within(m, "shared") and m != "services"}
    assert foreign == set(), f"services/{service} reaches into {sorted(foreign)}"


@pytest.mark.parametrize("service", ROBOT_SIDE)
def test_no_robot_side_service_can_load_the_ground_truth(service):
    truth = {m for m in _reachable(REPO / "services" / service) if _within(m, "services.sim") or _within(m, "lab")}
    assert truth == set()


def test_the_lab_loads_services_and_the_runtime():
    reached = _reachable(REPO / "lab")
    assert any(_within(m, "services.sim") for m in reached) and any(_within(m, "shared") for m in reached)


def test_the_check_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from lab.oracle import oracle_scores\n")
    assert "lab.oracle" in _project_imports(probe)
