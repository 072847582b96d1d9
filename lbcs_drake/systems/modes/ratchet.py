"""The barrier ratchet (ERRATA E13), with ``simulation.barrier_ratchet`` r > 0.

Per bounded family of avoidance functions (:data:`potentials.BARRIERS`), a witness on its
smallest member minus r times its mark cuts every integrator step that would more than divide
the margin by 1/r; the event moves the mark. A step can then never jump from a positive
margin across zero.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake.model import potentials
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.modes.base import ModeGroup


class BarrierRatchet(ModeGroup):
    """The ratchet: a discrete group of one mark per family (initialized to the margins at
    the start), and one witness per family present (the sphere and rod families only with
    such obstacles), always active. It changes nothing in the law.

    Args:
        params: the scheme's parameters.
        ratio: the ratchet's ratio r in (0, 1).
    """

    def __init__(self, params: LbcsParameters, ratio: float):
        self._params = params
        self._ratio = float(ratio)

    def declare(self, controller) -> None:
        super().declare(controller)
        self._index = controller.DeclareDiscreteState(np.full(len(potentials.BARRIERS), np.inf))
        controller.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        p = self._params
        present = (True, True, len(p.sphere_radii) > 0, len(p.rod_radii) > 0, True, True)
        self._witnesses = [
            self._make_witness(
                f"barrier ratchet: min {name} - r mark",
                lambda context, k=k: self._guard(context, k),
                lambda context, event, state, k=k: self._step(context, state, k),
            )
            for k, name in enumerate(potentials.BARRIERS) if present[k]
        ]

    @property
    def index(self) -> int:
        """The index of the group's discrete state (the marks) in the controller's context."""
        return self._index

    def witnesses(self, context) -> list:
        return self._witnesses

    def _guard(self, context, k):
        mark = context.get_discrete_state(self._index).GetAtIndex(k)
        return self._controller.cached_evaluation(context).barrier_margins[k] - self._ratio * mark

    def _step(self, context, state, k):
        margin = self._controller.cached_evaluation(context).barrier_margins[k]
        state.get_mutable_discrete_state(self._index).SetAtIndex(k, margin)
        return EventStatus.Succeeded()

    def _initialize(self, context, state):
        margins = self._controller.cached_evaluation(context).barrier_margins
        state.get_mutable_discrete_state(self._index).SetFromVector(margins)
        return EventStatus.Succeeded()
