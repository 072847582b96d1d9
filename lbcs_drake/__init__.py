"""lbcs-drake: the Lyapunov-based Control Scheme for a 3D mobile manipulator, in Drake.

The builders are importable from the package itself::

    from lbcs_drake import add_lbcs_controller, add_mobile_manipulator, load_scenario, make_simulator

They load on first use, so ``import lbcs_drake`` stays light (no pydrake, numba or matplotlib).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: The names the package exports, and the module each comes from.
_EXPORTS = {
    "add_mobile_manipulator": "lbcs_drake.diagram",
    "add_lbcs_controller": "lbcs_drake.diagram",
    "add_controller": "lbcs_drake.diagram",
    "make_simulator": "lbcs_drake.diagram",
    "build_diagram": "lbcs_drake.diagram",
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
