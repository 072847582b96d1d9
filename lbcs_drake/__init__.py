"""lbcs-drake: the Lyapunov-based Control Scheme for a 3D mobile manipulator, in Drake.

The builders are importable from the package itself::

    from lbcs_drake import add_lbcs_controller, add_mobile_manipulator, load_scenario, make_simulator

They load on first use, so ``import lbcs_drake`` stays light (no pydrake, numba or matplotlib).

The package is built in floors, each importing only from those below it: ``model`` (the math),
``config`` (the scenario), ``systems`` (Drake systems and builders), ``run`` (simulate and the
run's checks), ``views`` (figures, replay) and ``studies`` (sweeps, fields), with ``cli`` on
top. The flat module paths of version 0.1 (``lbcs_drake.simulate``, ``lbcs_drake.diagram``, …)
still import, with a DeprecationWarning naming the new path (CHANGELOG.md).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

__version__ = "0.1.0"

#: The names the package exports, and the module each comes from.
_EXPORTS = {
    "add_mobile_manipulator": "lbcs_drake.systems.builders",
    "add_lbcs_controller": "lbcs_drake.systems.builders",
    "add_controller": "lbcs_drake.systems.builders",
    "make_simulator": "lbcs_drake.systems.builders",
    "build_diagram": "lbcs_drake.systems.builders",
    "load_scenario": "lbcs_drake.config",
}

__all__ = [
    "__version__",
    "add_controller",
    "add_lbcs_controller",
    "add_mobile_manipulator",
    "build_diagram",
    "load_scenario",
    "make_simulator",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'lbcs_drake' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__():
    return sorted({*globals(), *_EXPORTS})


#: The module paths of version 0.1 and where each module lives now (CHANGELOG.md).
MOVED_MODULES = {
    "kinematics": "model.kinematics", "geometry": "model.geometry",
    "potentials": "model.potentials", "kernel": "model.kernel", "barriers": "model.barriers",
    "damping": "model.damping", "escape": "model.escape", "nominal": "model.nominal",
    "validation": "model.validation", "plant": "systems.plant",
    "controller": "systems.controller", "cbf_qp": "systems.cbf_qp", "scene": "systems.scene",
    "visualization": ("systems.visualization", "views.replay"), "diagram": "systems.builders",
    "simulate": "run.simulate", "diagnosis": "run.diagnosis", "crosscheck": "run.crosscheck",
    "stability": "run.stability", "plotting": "views.plotting", "rendering": "views.rendering",
    "gallery": "views.gallery", "sweep": "studies.sweep", "random_workspace": "studies.fields",
}


class _Merged(types.ModuleType):
    """A 0.1 module whose names now live in several modules: each name from the first that
    has it."""

    def __init__(self, name, modules):
        super().__init__(name)
        self._modules = modules

    def __getattr__(self, name):
        for module in object.__getattribute__(self, "_modules"):
            if hasattr(module, name):
                return getattr(module, name)
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``import lbcs_drake.simulate`` (a 0.1 path) gives the module at its new path, with a
    DeprecationWarning; the old name becomes an alias of the same module object."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.rpartition(".")
        if package != __name__ or name not in MOVED_MODULES:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        targets = MOVED_MODULES[spec.name.rpartition(".")[2]]
        if isinstance(targets, str):
            targets = (targets,)
        names = [f"{__name__}.{target}" for target in targets]
        warnings.warn(f"{spec.name} moved to {' and '.join(names)} (see CHANGELOG.md)",
                      DeprecationWarning, stacklevel=2)
        modules = [importlib.import_module(name) for name in names]
        if len(modules) == 1:
            return modules[0]
        return _Merged(spec.name, modules)

    def exec_module(self, module):
        pass  # the module at its new path is already executed


if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
    sys.meta_path.append(_MovedModuleFinder())
