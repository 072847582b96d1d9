"""The package's floors: each subpackage imports only from the floors below it, and no two
modules import each other (STYLE: "each floor imports only from below")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "lbcs_drake"

#: The floors, bottom first; a module may import from its own floor and every floor below.
FLOORS = ("model", "config", "systems", "run", "views", "studies", "cli")


def _floor(module: str) -> str:
    """The floor of a module path such as ``lbcs_drake.systems.modes.escape``."""
    parts = module.split(".")
    if len(parts) == 1:
        return "top"
    return parts[1] if parts[1] in FLOORS else "top"


def _imports(text: str, module: str = "") -> set[str]:
    """Every lbcs_drake module a source imports, at the top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("lbcs_drake")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if not node.module.startswith("lbcs_drake"):
                continue
            found.add(node.module)
            for alias in node.names:  # `from lbcs_drake.model import kernel` imports a module
                if (PACKAGE.parent / node.module.replace(".", "/") / f"{alias.name}.py").exists():
                    found.add(f"{node.module}.{alias.name}")
    found.discard(module)
    return found


MODULES = {
    ".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__"): p
    for p in sorted(PACKAGE.rglob("*.py"))
}


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "lbcs_drake"))
def test_a_module_imports_only_from_its_floor_and_below(module):
    floor = _floor(module)
    if floor == "top":
        pytest.skip("the package's own __init__ names its exports lazily")
    below = FLOORS[: FLOORS.index(floor) + 1]
    upward = sorted(m for m in _imports(MODULES[module].read_text(), module)
                    if m != "lbcs_drake" and _floor(m) not in below)
    assert not upward, f"{module} ({floor}) imports from a floor above it: {upward}"


def test_no_two_modules_import_each_other():
    graph = {m: {i for i in _imports(p.read_text(), m) if i in MODULES} for m, p in MODULES.items()}
    circles = sorted((a, b) for a in graph for b in graph[a] if a < b and a in graph.get(b, ()))
    assert not circles, circles


def test_the_checker_finds_an_upward_import_inside_a_function():
    text = "import math\n\ndef f():\n    from lbcs_drake.run import diagnosis\n"
    assert _imports(text) == {"lbcs_drake.run", "lbcs_drake.run.diagnosis"}
    assert _floor("lbcs_drake.run.diagnosis") == "run"
    assert _floor("lbcs_drake.systems.modes.escape") == "systems"


@pytest.mark.parametrize("name", ["add_mobile_manipulator", "add_lbcs_controller",
                                  "add_controller", "make_simulator", "build_diagram",
                                  "load_scenario"])
def test_the_package_exports_keep_working(name):
    import lbcs_drake

    assert callable(getattr(lbcs_drake, name))


def test_the_old_module_paths_import_with_a_warning_naming_the_new_one():
    import importlib
    import sys

    import lbcs_drake
    from lbcs_drake.run import simulate as new_simulate
    from lbcs_drake.views import replay

    for old in ("lbcs_drake.simulate", "lbcs_drake.visualization"):
        sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match="lbcs_drake.simulate moved to lbcs_drake.run"):
        old = importlib.import_module("lbcs_drake.simulate")
    assert old is new_simulate and old.simulate is new_simulate.simulate
    with pytest.warns(DeprecationWarning, match="views.replay"):
        visualization = importlib.import_module("lbcs_drake.visualization")
    assert visualization.save_replay is replay.save_replay  # split across two modules
    assert visualization.ClosestPointOverlay.__module__ == "lbcs_drake.systems.visualization"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = visualization.nope
    for name in lbcs_drake.MOVED_MODULES:  # every old path still imports
        sys.modules.pop(f"lbcs_drake.{name}", None)
        with pytest.warns(DeprecationWarning):
            importlib.import_module(f"lbcs_drake.{name}")
