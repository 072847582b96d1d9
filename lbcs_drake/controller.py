"""LbcsController: law (13) as a Drake LeafSystem, a thin adapter over :mod:`potentials`."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)

from lbcs_drake import kernel, potentials
from lbcs_drake.kinematics import StateIndex
from lbcs_drake.potentials import LbcsParameters

#: Elements of the latched mode's discrete state.
PHASE, SWITCH_TIME, LYAPUNOV_BEFORE, LYAPUNOV_AFTER = range(4)


class LbcsController(LeafSystem):
    """The Lyapunov-based control scheme: law (13) from the total potential L (12).

    Input ``state`` (2n+7): the plant's state in the paper's order.

    Outputs (each reads one cache entry, computed once per context):

    - ``control`` (n+3): (ρ1, ρ2, σ0..σn), law (13).
    - ``lyapunov`` (3): (L, dL/dt = ∇L·f(x, u), dissipation −(δ1 v² + δ2 ϖ² + Σ δ ωi²)).
    - ``clearance`` (q+m): per obstacle (spheres, then rods), the minimum over the robot's
      bodies of the distance minus the obstacle's radius [ft].
    - ``phase`` (1): the two-step phase, 1 before the switch, 2 after. In the ``latched`` mode it
      is the discrete state; in ``exact`` and ``gain_scheduled`` it says whether the platform is
      inside the switch disc d ≤ c.

    In the ``latched`` mode (ERRATA E11) the context holds a discrete state
    (phase, switch time, L just before, L just after the switch). A witness function on d − c
    switches it once, permanently, by an unrestricted update; an initialization event does the
    same when the run starts inside the disc.

    .. pydrake_system::

        name: LbcsController
        input_ports:
        - state
        output_ports:
        - control
        - lyapunov
        - clearance
        - phase
    """

    def __init__(self, params: LbcsParameters, compiled: bool | None = None):
        """
        Args:
            params: the scheme's parameters.
            compiled: evaluate with the compiled kernel (:mod:`kernel`, numba) rather than the
                NumPy reference :func:`potentials.evaluate`; default: when numba is available.
        """
        super().__init__()
        self._params = params
        self._fast = kernel.FastParameters(params) if (
            kernel.AVAILABLE if compiled is None else compiled
        ) else None
        index = StateIndex(params.n)
        self._state_port = self.DeclareVectorInputPort("state", index.size)
        prerequisites = {self.input_port_ticket(self._state_port.get_index())}
        self._latched = params.two_step == "latched"
        if self._latched:
            self._discrete_index = self.DeclareDiscreteState(np.array([1.0, np.nan, np.nan, np.nan]))
            prerequisites.add(self.discrete_state_ticket(self._discrete_index))
            self._switch_witness = self.MakeWitnessFunction(
                "platform reaches the switch disc (d - c)",
                WitnessFunctionDirection.kPositiveThenNonPositive,
                self._switch_guard,
                UnrestrictedUpdateEvent(self._switch),
            )
            self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize_phase)
        self._evaluation = self.DeclareCacheEntry(
            "LbCS evaluation: L, its gradient and law (13)",
            ValueProducer(
                allocate=AbstractValue.Make(object()).Clone, calc=self._calc_evaluation
            ),
            prerequisites_of_calc=prerequisites,
        )
        ticket = {self._evaluation.ticket()}
        self.DeclareVectorOutputPort(
            "control", index.control_size, self._calc_control, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "lyapunov", 3, self._calc_lyapunov, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "clearance", params.num_obstacles, self._calc_clearance, prerequisites_of_calc=ticket
        )
        phase_prerequisites = prerequisites if self._latched else ticket
        self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase, prerequisites_of_calc=phase_prerequisites
        )

    @property
    def params(self) -> LbcsParameters:
        return self._params

    # ---- the evaluation, once per context ----

    def phase(self, context) -> int:
        """The two-step phase in force in this context (1 or 2)."""
        if self._latched:
            return int(context.get_discrete_state(self._discrete_index).GetAtIndex(PHASE))
        x = self._state_port.Eval(context)
        return potentials.phase_of(x, self._params)

    def switch_record(self, context):
        """(switch time, L before, L after) of the latched switch; NaN before it happens."""
        if not self._latched:
            return (np.nan, np.nan, np.nan)
        value = context.get_discrete_state(self._discrete_index).CopyToVector()
        return (value[SWITCH_TIME], value[LYAPUNOV_BEFORE], value[LYAPUNOV_AFTER])

    def cached_evaluation(self, context):
        """The cache entry's value: L, dL/dt, the control, the clearances and the domain check.

        A :class:`kernel.FastEvaluation` with the compiled kernel, else a full
        :class:`potentials.Evaluation`; both have the attributes the outputs read.
        """
        return self._evaluation.Eval(context)

    def evaluation(self, context) -> potentials.Evaluation:
        """The full :class:`potentials.Evaluation` (gradient, closest points, every avoidance
        function) for this context, from the NumPy reference."""
        if self._fast is None:
            return self._evaluation.Eval(context)
        return potentials.evaluate(self._state_port.Eval(context), self._params, self._phase_index(context))

    def _phase_index(self, context) -> int:
        return self.phase(context) if self._latched else 1

    def _calc_evaluation(self, context, abstract_value):
        x = self._state_port.Eval(context)
        phase = self._phase_index(context)
        if self._fast is not None:
            abstract_value.set_value(kernel.FastEvaluation(x, self._fast, phase))
        else:
            abstract_value.set_value(potentials.evaluate(x, self._params, phase))

    # ---- outputs ----

    def _calc_control(self, context, output):
        output.SetFromVector(self.cached_evaluation(context).control)

    def _calc_lyapunov(self, context, output):
        ev = self.cached_evaluation(context)
        output.SetFromVector([ev.lyapunov, ev.lyapunov_rate, ev.dissipation])

    def _calc_clearance(self, context, output):
        output.SetFromVector(self.cached_evaluation(context).clearance)

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, float(self.phase(context)))

    # ---- the latched switch (ERRATA E11) ----

    def DoGetWitnessFunctions(self, context):
        if self._latched and self.phase(context) == 1:
            return [self._switch_witness]
        return []

    def _switch_guard(self, context):
        ev = self.cached_evaluation(context)
        return ev.pseudo_target_distance - self._params.switch_distance

    def _latch(self, context, state):
        x = self._state_port.Eval(context)
        before = potentials.evaluate(x, self._params, 1).lyapunov
        after = potentials.evaluate(x, self._params, 2).lyapunov
        state.get_mutable_discrete_state(self._discrete_index).SetFromVector(
            [2.0, context.get_time(), before, after]
        )

    def _switch(self, context, event, state):
        if self.phase(context) == 1:
            self._latch(context, state)
        return EventStatus.Succeeded()

    def _initialize_phase(self, context, state):
        x = self._state_port.Eval(context)
        if potentials.phase_of(x, self._params) == 2:
            self._latch(context, state)
        return EventStatus.Succeeded()
