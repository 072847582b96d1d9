"""A module's functions marked for numba and compiled on first use, numba imported only then.

A module marks the functions it wants compiled and calls :meth:`NumbaFunctions.compile` before
the first call that should be fast; until then (and where numba is absent) the functions are
plain Python. Each function stays in its own module, so numba's cache (``cache=True``) keys it
by that module's file as before::

    _numba = NumbaFunctions(globals())
    _compiled = _numba.mark

    @_compiled
    def _f(x): ...

    def _jit():
        _numba.compile()
"""

from __future__ import annotations

from collections.abc import Callable


class NumbaFunctions:
    """The functions of one module's namespace to compile with ``numba.njit(cache=True)``.

    Args:
        namespace: the module's ``globals()``, where each dispatcher replaces its function.
        before: called once before the first compilation (e.g. another module's
            :meth:`compile`, whose functions these call).
    """

    def __init__(self, namespace: dict, before: Callable[[], None] | None = None):
        self._namespace = namespace
        self._names: list[str] = []
        self._before = before

    def mark(self, f):
        """Marks ``f`` for compilation; returns it unchanged (a decorator)."""
        self._names.append(f.__name__)
        return f

    @property
    def compiled(self) -> bool:
        """Whether every marked function is a numba dispatcher already."""
        return all(hasattr(self._namespace[name], "py_func") for name in self._names)

    def compile(self) -> None:
        """Replaces the marked functions by numba dispatchers, once."""
        if self.compiled:
            return
        from numba import njit

        if self._before is not None:
            self._before()
        for name in self._names:
            if not hasattr(self._namespace[name], "py_func"):
                self._namespace[name] = njit(cache=True)(self._namespace[name])
