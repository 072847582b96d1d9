"""The latched two-step phase (ERRATA E11): phase 2 from the first time d ≤ c, for good."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake.model import potentials
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.modes.base import SingleGroupMode, value

#: Elements of the latched mode's discrete state.
PHASE, SWITCH_TIME, LYAPUNOV_BEFORE, LYAPUNOV_AFTER = range(4)


class Latch(SingleGroupMode):
    """The latched phase: a discrete state (phase, switch time, L just before, L just after
    the switch). A witness function on d − c switches it once, permanently, by an unrestricted
    update; an initialization event does the same when the run starts inside the disc, and so
    does the end of a replacement of the L in force (an escape) if the platform reached the
    disc meanwhile. The witness rests while another group replaces the L in force.

    Args:
        params: the scheme's parameters (``two_step`` latched).
    """

    ANSWERS = RECORDS = ("switch_record",)
    HOLDS_PHASE = True

    def __init__(self, params: LbcsParameters):
        self._params = params
        self._e0 = (float(params.pseudo_target[0]), float(params.pseudo_target[1]))
        self._switch_distance = float(params.switch_distance)

    def declare(self, controller) -> None:
        super().declare(controller)
        self._index = controller.DeclareDiscreteState(np.array([1.0, np.nan, np.nan, np.nan]))
        self._witness = self._make_witness(
            "platform reaches the switch disc (d - c)", self._switch_guard, self._switch)
        controller.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)

    @property
    def witness(self):
        """The witness function of the switch disc."""
        return self._witness

    def phase(self, context) -> int:
        return int(value(context.get_discrete_state(self._index).GetAtIndex(PHASE)))

    def switches(self, context) -> float:
        return float(self.phase(context) - 1)

    def witnesses(self, context) -> list:
        if self.phase(context) == 1 and not self._controller.escaping(context):
            return [self._witness]
        return []

    def switch_record(self, context):
        """(switch time, L before, L after) of the latched switch; NaN before it happens."""
        vector = context.get_discrete_state(self._index).CopyToVector()
        return (vector[SWITCH_TIME], vector[LYAPUNOV_BEFORE], vector[LYAPUNOV_AFTER])

    def on_return(self, context, state) -> None:
        x = self._state_port.Eval(context)
        if self.phase(context) == 1 and potentials.phase_of(x, self._params) == 2:
            self._latch(context, state)  # the disc reached meanwhile

    def _switch_guard(self, context):
        x = self._state_port.Eval(context)
        return math.hypot(x[0] - self._e0[0], x[1] - self._e0[1]) - self._switch_distance

    def _latch(self, context, state):
        x = self._state_port.Eval(context)
        before = potentials.evaluate(x, self._params, 1).lyapunov
        after = potentials.evaluate(x, self._params, 2).lyapunov
        state.get_mutable_discrete_state(self._index).SetFromVector(
            [2.0, context.get_time(), before, after]
        )
        self._controller.announce_switch(self, context, state, context.get_time(), after, x)

    def _switch(self, context, event, state):
        if self.phase(context) == 1:
            self._latch(context, state)
        return EventStatus.Succeeded()

    def _initialize(self, context, state):
        x = self._state_port.Eval(context)
        if potentials.phase_of(x, self._params) == 2:
            self._latch(context, state)
        return EventStatus.Succeeded()
