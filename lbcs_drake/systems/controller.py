"""LbcsController: law (13) as a Drake LeafSystem, a thin adapter over :mod:`potentials`.

Its hybrid states live in the Context and switch by Drake events only, so a user's own
``Simulator`` on the diagram behaves exactly as :func:`simulate.simulate`:

- the latched two-step phase (ERRATA E11): a witness function on d − c;
- the escape from nonholonomic stalls (ERRATA E16, :mod:`lbcs_drake.model.escape`), with
  ``escape.mode: landmark``: a periodic unrestricted update checks progress and starts an
  escape; witness functions and the same check end it;
- the damping boost for energetic starts (ERRATA E20, :mod:`lbcs_drake.model.damping`), with
  ``damping.boost`` > 1: a periodic unrestricted update multiplies δ while L/D_max is large;
- the barrier ratchet (ERRATA E13), with ``simulation.barrier_ratchet`` r > 0: per bounded
  family of avoidance functions, a witness on its smallest member minus r times its mark cuts
  every integrator step that would more than divide the margin by 1/r; the event moves the
  mark. A step can then never jump from a positive margin across zero.

The controller is a Drake system template (:class:`pydrake.systems.scalar_conversion.TemplateSystem`,
like the plant): ``LbcsController_[T]`` for T in float and AutoDiffXd, with
``LbcsController = LbcsController_[None]`` the double one, so ``ToAutoDiffXd()`` and ``Clone()``
work on it and on the closed loop. The double controller evaluates with the compiled kernel
when available; the AutoDiffXd one with the NumPy law :func:`potentials.control_law`, whose
derivatives are exact. With ``fixed_phase`` (latched mode, no escape) the phase is a
constant and the controller has no discrete state, so the closed loop can be linearized in
each phase (:mod:`lbcs_drake.run.stability`).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractValue
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    EventStatus,
    LeafSystem,
    LeafSystem_,
    UnrestrictedUpdateEvent_,
    ValueProducer,
    WitnessFunctionDirection,
)
from pydrake.systems.scalar_conversion import TemplateSystem

from lbcs_drake.model import damping, escape, kernel, potentials, stall
from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters

#: Elements of the latched mode's discrete state.
PHASE, SWITCH_TIME, LYAPUNOV_BEFORE, LYAPUNOV_AFTER = range(4)
#: Elements of the escape's mode group (what the evaluation depends on).
ESCAPING, LANDMARK_X, LANDMARK_Y, LYAPUNOV_STAR, ESCAPE_START, RETURN_LEVEL, ARRIVAL = range(7)
#: Elements of the escape's bookkeeping group, then the switch records from RECORDS on.
MARK_TIME, MARK_LYAPUNOV, ESCAPE_COUNT, SEGMENT, REFUSAL, RECORD_COUNT, MARK_X, MARK_Y, RECORDS = (
    range(9))
#: Elements of the damping boost's group, then its switch records from BOOST_RECORDS on.
BOOSTED, BOOST_COUNT, BOOST_RECORD_COUNT, BOOST_RECORDS = range(4)
#: How many kernel results the controller remembers (:meth:`_packed`).
_MEMO_SIZE = 8
#: Fields of one switch record.
RECORD_FIELDS = ("time", "kind", "lyapunov_before", "lyapunov_after", "landmark_x",
                 "landmark_y")

class _LbcsControllerBase:
    """The Lyapunov-based control scheme: law (13) from the total potential L (12).

    Input ``state`` (2n+7): the plant's state in the paper's order.

    Outputs (each reads one cache entry, computed once per context):

    - ``control`` (n+3): (ρ1, ρ2, σ0..σn), law (13).
    - ``lyapunov`` (3): (L, dL/dt = ∇L·f(x, u), dissipation −(δ1 v² + δ2 ϖ² + Σ δ ωi²)) of
      the L in force: the nominal L, or during an escape the escape LbCS's L.
    - ``clearance`` (q+m): per obstacle (spheres, then rods), the minimum over the robot's
      bodies of the distance minus the obstacle's radius [ft].
    - ``phase`` (1): the two-step phase, 1 before the switch, 2 after. In the ``latched`` mode it
      is the discrete state; in ``exact`` and ``gain_scheduled`` it says whether the platform is
      inside the switch disc d ≤ c.
    - ``mode`` (3): (escaping 0/1, escapes started, segment). The segment counts the switches
      of the L in force (the latched phase switch, every escape start and return), so the logs
      split by it into pieces where dL/dt = dissipation holds.

    In the ``latched`` mode (ERRATA E11) the context holds a discrete state
    (phase, switch time, L just before, L just after the switch). A witness function on d − c
    switches it once, permanently, by an unrestricted update; an initialization event does the
    same when the run starts inside the disc.

    With an escape (:mod:`lbcs_drake.model.escape`) two more discrete groups: the mode (escaping,
    landmark, L*, start time), on which the evaluation depends, and the bookkeeping (progress
    mark, counts, the switch records), on which it does not. With the barrier ratchet one
    more group holds the marks of the bounded families. With the damping boost (ERRATA E20,
    :mod:`lbcs_drake.model.damping`) one more: (boosted, entries, record count, the switch records);
    the evaluation depends on it through the parameters in force.

    .. pydrake_system::

        name: LbcsController
        input_ports:
        - state
        output_ports:
        - control
        - lyapunov
        - clearance
        - phase
        - mode
    """

    def _declare(self, params: LbcsParameters, compiled: bool | None = None,
                 escape_settings: EscapeSettings | None = None, barrier_ratchet: float = 0.0,
                 fixed_phase: int | None = None, converter=None,
                 damping_settings: DampingSettings | None = None):
        """
        Args:
            params: the scheme's parameters.
            compiled: evaluate with the compiled kernel (:mod:`kernel`, numba) rather than the
                NumPy reference :func:`potentials.evaluate`; default: when numba is available.
                Double only: the AutoDiffXd controller always runs the NumPy law.
            escape_settings: the escape (``config.Escape``); None or mode ``none``: none.
            barrier_ratchet: the ratchet's ratio r in [0, 1); 0: no ratchet.
            fixed_phase: latched mode only: 1 or 2, the phase held for good (no discrete
                state, no switch), e.g. to linearize the closed loop in one phase; None (the
                default): the latched switch. Not with an escape, a ratchet or a boost.
            converter: Drake's scalar converter (passed by the template machinery).
            damping_settings: the damping boost (``config.Damping``); None or boost 1: none.
        """
        super().__init__(converter=converter)
        self._params = params
        self._compiled_option = compiled
        self._double = isinstance(self, LeafSystem)
        self._compiled = (kernel.AVAILABLE if compiled is None else compiled) and self._double
        self._fast = kernel.FastParameters(params) if self._compiled else None
        self._escape = escape_settings if escape_settings is not None else EscapeSettings()
        self._escaping_on = self._escape.enabled
        self._ratchet = float(barrier_ratchet)
        self._damping = damping_settings if damping_settings is not None else DampingSettings()
        self._boost_on = self._damping.enabled
        self._fixed_phase = _check_fixed_phase(fixed_phase, params, self._escape,
                                               self._ratchet > 0.0 or self._boost_on)
        # (landmark or None, boosted) -> (parameters, kernel arguments): a memo, not state
        self._arguments = {(None, False): (params, self._fast)}
        # (state bytes, phase, kernel arguments) -> the kernel's evaluation: a memo of a pure
        # function, not state. The integrator asks again for states it has evaluated: every
        # error-controlled step starts by marking the state changed (the monitor's evaluation
        # at the end of a step is the next step's first), a rejected step restarts at x0.
        self._memo = {}
        self._e0 = (float(params.pseudo_target[0]), float(params.pseudo_target[1]))
        self._switch_distance = float(params.switch_distance)
        index = StateIndex(params.n)
        self._index = index
        self._state_port = self.DeclareVectorInputPort("state", index.size)
        prerequisites = {self.input_port_ticket(self._state_port.get_index())}
        self._latched = params.two_step == "latched" and self._fixed_phase is None
        discrete = set()  # the discrete groups the phase and the mode read
        if self._latched:
            self._discrete_index = self.DeclareDiscreteState(np.array([1.0, np.nan, np.nan, np.nan]))
            prerequisites.add(self.discrete_state_ticket(self._discrete_index))
            discrete.add(self.discrete_state_ticket(self._discrete_index))
            self._switch_witness = self.MakeWitnessFunction(
                "platform reaches the switch disc (d - c)",
                WitnessFunctionDirection.kPositiveThenNonPositive,
                self._switch_guard,
                UnrestrictedUpdateEvent_[self._T](self._switch),
            )
            self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize_phase)
        nominal_prerequisites = set(prerequisites)
        mode_prerequisites = set(discrete)  # the mode reads discrete state only
        in_force_prerequisites = set(discrete)
        if self._escaping_on:
            self._declare_escape(prerequisites)
            mode_prerequisites.add(self.discrete_state_ticket(self._book_index))
            mode_prerequisites.add(self.discrete_state_ticket(self._mode_index))
            in_force_prerequisites.add(self.discrete_state_ticket(self._mode_index))
        if self._boost_on:
            self._declare_boost()
            in_force_prerequisites.add(self.discrete_state_ticket(self._boost_index))
        # which L is in force, from the discrete state alone: recomputed at a switch only, so
        # an evaluation reads one cache entry instead of the discrete groups
        self._in_force = self.DeclareCacheEntry(
            "the L in force: (nominal phase, phase, parameters, kernel arguments)",
            ValueProducer(
                allocate=AbstractValue.Make(object()).Clone, calc=self._calc_in_force
            ),
            prerequisites_of_calc=in_force_prerequisites or {self.nothing_ticket()},
        )
        prerequisites.add(self._in_force.ticket())
        nominal_prerequisites.add(self._in_force.ticket())
        # (phase, segment) for the run's monitor, from the discrete state alone
        segment_prerequisites = set(discrete)
        if self._escaping_on:
            segment_prerequisites.add(self.discrete_state_ticket(self._book_index))
        self._segment = self.DeclareCacheEntry(
            "the discrete phase (None if geometric) and the mode's segment",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone, calc=self._calc_segment),
            prerequisites_of_calc=segment_prerequisites or {self.nothing_ticket()},
        )
        self._nominal = self.DeclareCacheEntry(
            "LbCS evaluation: L, its gradient and law (13)",
            ValueProducer(
                allocate=AbstractValue.Make(object()).Clone, calc=self._calc_nominal
            ),
            prerequisites_of_calc=nominal_prerequisites,
        )
        self._evaluation = self._nominal
        if self._escaping_on:
            self._evaluation = self.DeclareCacheEntry(
                "LbCS evaluation in force: the nominal one, or the escape's",
                ValueProducer(
                    allocate=AbstractValue.Make(object()).Clone, calc=self._calc_evaluation
                ),
                prerequisites_of_calc=prerequisites,
            )
        if self._ratchet > 0.0:
            self._declare_ratchet()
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
        # the latched phase is the discrete state alone; the geometric one reads the state
        if self._fixed_phase is not None:
            phase_prerequisites = {self.nothing_ticket()}
        elif self._latched:
            phase_prerequisites = discrete
        else:
            phase_prerequisites = {self.input_port_ticket(self._state_port.get_index())}
        self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase, prerequisites_of_calc=phase_prerequisites
        )
        if not mode_prerequisites:
            mode_prerequisites = {self.nothing_ticket()}
        self.DeclareVectorOutputPort(
            "mode", 3, self._calc_mode, prerequisites_of_calc=mode_prerequisites
        )

    def _declare_escape(self, prerequisites):
        cap = int(self._escape.max_escapes)
        self._mode_index = self.DeclareDiscreteState(np.array([0.0] + [np.nan] * 6))
        prerequisites.add(self.discrete_state_ticket(self._mode_index))
        book = np.full(RECORDS + 2 * cap * len(RECORD_FIELDS), np.nan)
        book[[ESCAPE_COUNT, SEGMENT, REFUSAL, RECORD_COUNT]] = 0.0
        self._book_index = self.DeclareDiscreteState(book)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._escape.check_period, 0.0, self._check_progress
        )
        direction = WitnessFunctionDirection.kPositiveThenNonPositive
        self._descended_witness = self.MakeWitnessFunction(
            "escape: nominal L down to the return level", direction, self._descended_guard,
            UnrestrictedUpdateEvent_[self._T](self._return_descended),
        )
        self._arrived_witness = self.MakeWitnessFunction(
            "escape: platform at the landmark", direction, self._arrived_guard,
            UnrestrictedUpdateEvent_[self._T](self._return_arrived),
        )

    def _declare_boost(self):
        group = np.full(BOOST_RECORDS + 2 * damping.MAX_BOOSTS * len(damping.RECORD_FIELDS),
                        np.nan)
        group[[BOOSTED, BOOST_COUNT, BOOST_RECORD_COUNT]] = 0.0
        self._boost_index = self.DeclareDiscreteState(group)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._damping.check_period, 0.0, self._check_damping
        )

    def _declare_ratchet(self):
        self._ratchet_index = self.DeclareDiscreteState(np.full(len(potentials.BARRIERS), np.inf))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize_ratchet)
        p = self._params
        present = (True, True, len(p.sphere_radii) > 0, len(p.rod_radii) > 0, True, True)
        self._ratchet_witnesses = [
            self.MakeWitnessFunction(
                f"barrier ratchet: min {name} - r mark",
                WitnessFunctionDirection.kPositiveThenNonPositive,
                lambda context, k=k: self._ratchet_guard(context, k),
                UnrestrictedUpdateEvent_[self._T](
                    lambda context, event, state, k=k: self._ratchet_step(context, state, k)
                ),
            )
            for k, name in enumerate(potentials.BARRIERS) if present[k]
        ]

    @property
    def params(self) -> LbcsParameters:
        return self._params

    @property
    def escape_settings(self) -> EscapeSettings:
        return self._escape

    @property
    def damping_settings(self) -> DampingSettings:
        return self._damping

    @property
    def fixed_phase(self) -> int | None:
        """The phase held for good (latched mode, see the constructor), else None."""
        return self._fixed_phase

    # ---- the evaluation, once per context ----

    def phase(self, context) -> int:
        """The two-step phase in force in this context (1 or 2)."""
        if self._fixed_phase is not None:
            return self._fixed_phase
        if self._latched:
            value = context.get_discrete_state(self._discrete_index).GetAtIndex(PHASE)
            return int(value) if self._double else int(_value(value))
        x = self._state_port.Eval(context)
        return potentials.phase_of(x, self._params)

    def switch_record(self, context):
        """(switch time, L before, L after) of the latched switch; NaN before it happens."""
        if not self._latched:
            return (np.nan, np.nan, np.nan)
        value = context.get_discrete_state(self._discrete_index).CopyToVector()
        return (value[SWITCH_TIME], value[LYAPUNOV_BEFORE], value[LYAPUNOV_AFTER])

    def escaping(self, context) -> bool:
        """Whether an escape is in force in this context."""
        if not self._escaping_on:
            return False
        return bool(context.get_discrete_state(self._mode_index).GetAtIndex(ESCAPING))

    def landmark(self, context):
        """The landmark of the escape in force (2,), else None."""
        if not self.escaping(context):
            return None
        value = context.get_discrete_state(self._mode_index).CopyToVector()
        return value[[LANDMARK_X, LANDMARK_Y]]

    def mode(self, context) -> np.ndarray:
        """(escaping, escapes started, segment), as the ``mode`` port."""
        segment = (self.phase(context) - 1) if self._latched else 0
        if not self._escaping_on:
            return np.array([0.0, 0.0, float(segment)])
        book = context.get_discrete_state(self._book_index)
        return np.array([float(self.escaping(context)), book.GetAtIndex(ESCAPE_COUNT),
                         book.GetAtIndex(SEGMENT)])

    def segment(self, context) -> tuple[int, float]:
        """(phase, segment): the phase port's value and the mode port's segment, from a cache
        entry of the discrete state (the run's monitor splits the stall window by it)."""
        return self.segment_state(context)[0]

    def segment_state(self, context) -> tuple[tuple[int, float], bool]:
        """(:meth:`segment`, :meth:`escape_gave_up`) from one read of their cache entry (the
        run's monitor reads both at every step)."""
        phase, segment, gave_up = self._segment.Eval(context)
        return ((self.phase(context) if phase is None else phase), segment), gave_up

    def escape_gave_up(self, context) -> bool:
        """Whether the escape's check has found a stall with the platform held that it cannot
        leave (:data:`escape.FINAL_REFUSALS`: a critical point of L, no feasible landmark, the
        last of ``max_escapes`` escapes made, or two failed escapes from a stall at this L;
        the run's monitor ends the run there, ERRATA E16); from the cache entry of
        :meth:`segment`."""
        return self._segment.Eval(context)[2]

    def _calc_segment(self, context, abstract_value):
        phase = self.phase(context) if self._latched or self._fixed_phase else None
        gave_up = False
        if self._escaping_on:
            book = context.get_discrete_state(self._book_index)
            segment = float(_value(book.GetAtIndex(SEGMENT)))
            gave_up = int(_value(book.GetAtIndex(REFUSAL))) in escape.FINAL_REFUSALS
        else:
            segment = float(phase - 1) if self._latched else 0.0
        abstract_value.set_value((phase, segment, gave_up))

    def escape_status(self, context) -> dict:
        """The escape's counts and why the last stall was not escaped ("" if it was)."""
        if not self._escaping_on:
            return {"enabled": False, "escapes": 0, "max_escapes": 0, "refusal": ""}
        book = context.get_discrete_state(self._book_index).CopyToVector()
        return {
            "enabled": True,
            "escapes": int(book[ESCAPE_COUNT]),
            "max_escapes": int(self._escape.max_escapes),
            "refusal": escape.REFUSALS[int(book[REFUSAL])],
        }

    def escape_log(self, context) -> list[dict]:
        """Every recorded switch of the escape, in order: {time, kind, lyapunov_before,
        lyapunov_after, landmark}."""
        if not self._escaping_on:
            return []
        book = context.get_discrete_state(self._book_index).CopyToVector()
        return [
            {
                "time": float(r[0]),
                "kind": escape.SWITCH_KINDS[int(r[1])],
                "lyapunov_before": float(r[2]),
                "lyapunov_after": float(r[3]),
                "landmark": [float(r[4]), float(r[5])],
            }
            for r in _records(book, RECORD_COUNT, RECORDS, len(RECORD_FIELDS))
        ]

    def boosted(self, context) -> bool:
        """Whether the damping boost (ERRATA E20) is in force in this context."""
        if not self._boost_on:
            return False
        return bool(_value(context.get_discrete_state(self._boost_index).GetAtIndex(BOOSTED)))

    def damping_log(self, context) -> list[dict]:
        """Every recorded switch of the damping boost, in order: {time, kind ("enter" or
        "leave"), lyapunov} (L is the same on both sides of the switch)."""
        if not self._boost_on:
            return []
        group = context.get_discrete_state(self._boost_index).CopyToVector()
        return [
            {"time": float(r[0]), "kind": damping.SWITCH_KINDS[int(r[1])], "lyapunov": float(r[2])}
            for r in _records(group, BOOST_RECORD_COUNT, BOOST_RECORDS,
                              len(damping.RECORD_FIELDS))
        ]

    def cached_evaluation(self, context):
        """The cache entry's value: L, dL/dt, the control, the clearances and the domain check
        of the L in force.

        A :class:`potentials.LawEvaluation`, with or without the compiled kernel and for
        every scalar type; :meth:`evaluation` gives the full NumPy details.
        """
        return self._evaluation.Eval(context)

    def nominal_evaluation(self, context):
        """As :meth:`cached_evaluation`, of the nominal L (the pseudo-target's), even during
        an escape."""
        return self._nominal.Eval(context)

    def params_in_force(self, context) -> LbcsParameters:
        """The parameters of the L in force: the nominal ones or the escape LbCS's, with δ
        boosted while the damping boost is in force."""
        return self._arguments_of(self.landmark(context), self.boosted(context))[0]

    def evaluation(self, context) -> potentials.Evaluation:
        """The full :class:`potentials.Evaluation` (gradient, closest points, every avoidance
        function) of the L in force for this context, from the NumPy reference (at the
        state's values, for AutoDiffXd)."""
        return potentials.evaluate(
            _values(self._state_port.Eval(context)), self.params_in_force(context),
            self._phase_in_force(context),
        )

    def _phase_index(self, context) -> int:
        return self.phase(context) if self._latched or self._fixed_phase else 1

    def _phase_in_force(self, context) -> int:
        return 1 if self.escaping(context) else self._phase_index(context)

    def _evaluate(self, x, params, phase, fast):
        if fast is None:
            return potentials.law_evaluation(x, params, phase)
        return kernel.KernelEvaluation(self._packed(x, phase, fast), fast.sizes)

    def _packed(self, x, phase, fast):
        """The kernel's packed result at x, from a memo of the latest states: the monitor's
        evaluation at a step's end is the next step's first control."""
        key = (x.tobytes(), phase, id(fast))  # every `fast` lives as long as the controller
        memo = self._memo
        out = memo.get(key)
        if out is None:
            out = kernel.evaluate_packed(x, fast, phase)
            if len(memo) >= _MEMO_SIZE:
                del memo[next(iter(memo))]  # the oldest
            memo[key] = out
        return out

    def _calc_in_force(self, context, abstract_value):
        nominal = self._phase_index(context)
        boosted = self.boosted(context)
        nominal_arguments = self._arguments_of(None, boosted)
        if self.escaping(context):
            value = (nominal, 1, *self._arguments_of(self.landmark(context), boosted))
        else:
            value = (nominal, nominal, *nominal_arguments)
        abstract_value.set_value((*value, *nominal_arguments))

    def _calc_nominal(self, context, abstract_value):
        x = self._state_port.Eval(context)
        phase, _, _, _, params, fast = self._in_force.Eval(context)
        abstract_value.set_value(self._evaluate(x, params, phase, fast))

    def _arguments_of(self, landmark, boosted: bool):
        """(parameters, kernel arguments or None) of the nominal LbCS (``landmark`` None) or
        the escape LbCS to a landmark, with δ boosted or not (ERRATA E20)."""
        key = (None if landmark is None else (float(landmark[0]), float(landmark[1])), boosted)
        arguments = self._arguments.get(key)
        if arguments is None:
            params = self._params if landmark is None else escape.escape_parameters(
                self._params, landmark)
            if boosted:
                params = damping.boosted_parameters(params, self._damping.boost)
            fast = kernel.FastParameters(params) if self._compiled else None
            arguments = self._arguments[key] = (params, fast)
        return arguments

    def _escape_evaluation(self, x, landmark):
        params, fast = self._arguments_of(landmark, False)  # for its L, which δ leaves alone
        return self._evaluate(x, params, 1, fast)

    def _evaluate_in_force(self, context):
        """The evaluation of the L in force (the nominal one or the escape's) at the state."""
        _, phase, params, fast, _, _ = self._in_force.Eval(context)
        return self._evaluate(self._state_port.Eval(context), params, phase, fast)

    def _calc_evaluation(self, context, abstract_value):
        abstract_value.set_value(self._evaluate_in_force(context))

    # ---- outputs ----

    def _calc_control(self, context, output):
        if self._compiled:  # without the cache entry's callback (a fifth of a derivative's
            # cost) and without an evaluation object: the kernel's array, from the memo that
            # the cache entry (the monitor's) shares
            _, phase, _, fast, _, _ = self._in_force.Eval(context)
            out = self._packed(self._state_port.Eval(context), phase, fast)
            output.SetFromVector(out[: fast.sizes[0]])
        else:  # the reference (and every other scalar type): the cache entry
            output.SetFromVector(self._evaluation.Eval(context).control)

    def _calc_lyapunov(self, context, output):
        ev = self.cached_evaluation(context)
        output.SetFromVector([ev.lyapunov, ev.lyapunov_rate, ev.dissipation])

    def _calc_clearance(self, context, output):
        output.SetFromVector(self.cached_evaluation(context).clearance)

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, float(self.phase(context)))

    def _calc_mode(self, context, output):
        output.SetFromVector(self.mode(context))

    # ---- witness functions ----

    def DoGetWitnessFunctions(self, context):
        witnesses = []
        escaping = self.escaping(context)
        if self._latched and self.phase(context) == 1 and not escaping:
            witnesses.append(self._switch_witness)
        if escaping:
            witnesses += [self._descended_witness, self._arrived_witness]
        if self._ratchet > 0.0:
            witnesses += self._ratchet_witnesses
        return witnesses

    # ---- the latched switch (ERRATA E11) ----

    def _switch_guard(self, context):
        x = self._state_port.Eval(context)
        return math.hypot(x[0] - self._e0[0], x[1] - self._e0[1]) - self._switch_distance

    def _latch(self, context, state):
        x = self._state_port.Eval(context)
        before = potentials.evaluate(x, self._params, 1).lyapunov
        after = potentials.evaluate(x, self._params, 2).lyapunov
        state.get_mutable_discrete_state(self._discrete_index).SetFromVector(
            [2.0, context.get_time(), before, after]
        )
        if self._escaping_on:  # a new segment, and a new progress mark
            book = state.get_mutable_discrete_state(self._book_index)
            book.SetAtIndex(SEGMENT, book.GetAtIndex(SEGMENT) + 1.0)
            self._set_mark(book, context.get_time(), after, x)

    def _switch(self, context, event, state):
        if self.phase(context) == 1:
            self._latch(context, state)
        return EventStatus.Succeeded()

    def _initialize_phase(self, context, state):
        x = self._state_port.Eval(context)
        if potentials.phase_of(x, self._params) == 2:
            self._latch(context, state)
        return EventStatus.Succeeded()

    # ---- the escape (ERRATA E16, lbcs_drake.model.escape) ----

    @staticmethod
    def _set_mark(book, time, lyapunov, x):
        """The progress mark: the time, L and the platform's position (x0, y0)."""
        for i, value in ((MARK_TIME, time), (MARK_LYAPUNOV, lyapunov), (MARK_X, x[0]),
                         (MARK_Y, x[1])):
            book.SetAtIndex(i, float(value))

    def _record(self, book, time, kind, before, after, landmark):
        _append_record(book, RECORD_COUNT, RECORDS,
                       (time, escape.SWITCH_KINDS.index(kind), before, after, *landmark))

    def _check_progress(self, context, state):
        """The periodic check: a progress mark, and the switches it decides."""
        t = context.get_time()
        book = state.get_mutable_discrete_state(self._book_index)
        escaping = self.escaping(context)
        if escaping and not self._still_escaping(context, state):  # a witness ended it
            return EventStatus.Succeeded()
        L = float(self.cached_evaluation(context).lyapunov)
        x = self._state_port.Eval(context)
        mark_t, mark_L = book.GetAtIndex(MARK_TIME), book.GetAtIndex(MARK_LYAPUNOV)
        mark_xy = (book.GetAtIndex(MARK_X), book.GetAtIndex(MARK_Y))
        if not math.isfinite(mark_t) or L < (1.0 - escape.STALL_RELATIVE_FALL) * mark_L:
            self._set_mark(book, t, L, x)
            stalled = False
        else:
            stalled = t - mark_t >= self._escape.stall_time - 1e-9
        if escaping:
            started = context.get_discrete_state(self._mode_index).GetAtIndex(ESCAPE_START)
            if t - started >= self._escape.max_duration - 1e-9:
                self._end_escape(context, state, "return_timeout")
            elif stalled:
                self._end_escape(context, state, "return_stalled")
            return EventStatus.Succeeded()
        if not stalled:
            return EventStatus.Succeeded()
        self._set_mark(book, t, L, x)  # a refused stall is looked at again after stall_time
        refusal = 0
        if book.GetAtIndex(ESCAPE_COUNT) >= self._escape.max_escapes:
            refusal = escape.REFUSED_CAP
        else:
            gradient = potentials.evaluate(x, self._params, self._phase_index(context)).gradient
            forces = stall.rest_forces(gradient, x, self._params.robot.axle_distance)
            kind = stall.stall_kind(forces)  # about the platform; the arm may creep (E7)
            if kind == "critical_point":
                refusal = escape.REFUSED_CRITICAL
            elif not escape.platform_held(x, mark_xy, self._params):
                refusal = escape.REFUSED_UNRESOLVED
        landmark, kind = None, "start"
        log = self.escape_log(context) if not refusal else []
        if not refusal and escape.failed_escapes_from(log, L) >= escape.MAX_FAILED_REVISITS:
            refusal = escape.REFUSED_REVISITED  # boxed in: the same stall, escaped in vain
        if not refusal:
            phase = self._phase_index(context)
            landmark, landmark_L = escape.choose_landmark(
                x, self._params, phase, self._escape, L, escape.failed_landmarks(log))
            if landmark is None:  # near the goal: park, accepting a bounded rise of L
                parks = sum(r["kind"] == "park" for r in log)
                landmark, landmark_L = escape.choose_parking(x, self._params, phase,
                                                             self._escape, parks)
                kind = "park"
            if landmark is None:
                refusal = escape.REFUSED_NO_LANDMARK
        book.SetAtIndex(REFUSAL, float(refusal))
        if landmark is not None:
            self._start_escape(context, state, x, L, landmark, landmark_L, kind)
        return EventStatus.Succeeded()

    def _start_escape(self, context, state, x, lyapunov_star, landmark, landmark_L,
                      kind="start"):
        t = context.get_time()
        after = float(self._escape_evaluation(x, landmark).lyapunov)
        level = (escape.return_level(lyapunov_star, landmark_L) if kind == "start"
                 else (1.0 - escape.DESCENT_FRACTION) * lyapunov_star)
        state.get_mutable_discrete_state(self._mode_index).SetFromVector(
            [1.0, landmark[0], landmark[1], lyapunov_star, t, level,
             escape.arrival_radius(x, landmark, self._escape)]
        )
        book = state.get_mutable_discrete_state(self._book_index)
        book.SetAtIndex(ESCAPE_COUNT, book.GetAtIndex(ESCAPE_COUNT) + 1.0)
        book.SetAtIndex(SEGMENT, book.GetAtIndex(SEGMENT) + 1.0)
        self._set_mark(book, t, after, x)
        self._record(book, t, kind, lyapunov_star, after, landmark)

    def _end_escape(self, context, state, kind):
        t = context.get_time()
        mode = context.get_discrete_state(self._mode_index).CopyToVector()
        landmark = mode[[LANDMARK_X, LANDMARK_Y]]
        before = float(self.cached_evaluation(context).lyapunov)
        after = float(self._nominal.Eval(context).lyapunov)
        mode[ESCAPING] = 0.0
        state.get_mutable_discrete_state(self._mode_index).SetFromVector(mode)
        book = state.get_mutable_discrete_state(self._book_index)
        book.SetAtIndex(SEGMENT, book.GetAtIndex(SEGMENT) + 1.0)
        x = self._state_port.Eval(context)
        self._set_mark(book, t, after, x)
        self._record(book, t, kind, before, after, landmark)
        if (self._latched and self.phase(context) == 1
                and potentials.phase_of(x, self._params) == 2):  # the disc reached meanwhile
            self._latch(context, state)

    def _descended_guard(self, context):
        level = context.get_discrete_state(self._mode_index).GetAtIndex(RETURN_LEVEL)
        return self._nominal.Eval(context).lyapunov - level

    def _arrived_guard(self, context):
        x = self._state_port.Eval(context)
        mode = context.get_discrete_state(self._mode_index)
        lx, ly = mode.GetAtIndex(LANDMARK_X), mode.GetAtIndex(LANDMARK_Y)
        return math.hypot(x[0] - lx, x[1] - ly) - mode.GetAtIndex(ARRIVAL)

    def _still_escaping(self, context, state) -> bool:
        """Escaping in the context, and no event of this instant has ended it already (the
        handlers of one instant update one state in turn)."""
        pending = state.get_discrete_state().get_vector(self._mode_index).GetAtIndex(ESCAPING)
        return self.escaping(context) and bool(pending)

    def _return_descended(self, context, event, state):
        if self._still_escaping(context, state):
            self._end_escape(context, state, "return_descended")
        return EventStatus.Succeeded()

    def _return_arrived(self, context, event, state):
        if self._still_escaping(context, state):
            self._end_escape(context, state, "return_arrived")
        return EventStatus.Succeeded()

    # ---- the damping boost (ERRATA E20, lbcs_drake.model.damping) ----

    def _check_damping(self, context, state):
        """The periodic check: enter or leave the boost by the drain time of the L in force."""
        group = state.get_mutable_discrete_state(self._boost_index)
        boosted = bool(group.GetAtIndex(BOOSTED))
        count = int(group.GetAtIndex(BOOST_COUNT))
        L = float(self.cached_evaluation(context).lyapunov)
        after = damping.boosted_next(boosted, L, self._params, self._damping)
        if after == boosted or (after and count >= damping.MAX_BOOSTS):
            return EventStatus.DidNothing()
        group.SetAtIndex(BOOSTED, float(after))
        if after:
            group.SetAtIndex(BOOST_COUNT, count + 1.0)
        _append_record(group, BOOST_RECORD_COUNT, BOOST_RECORDS,
                       (context.get_time(), float(after), L))
        return EventStatus.Succeeded()

    # ---- the barrier ratchet (ERRATA E13) ----

    def _ratchet_guard(self, context, k):
        mark = context.get_discrete_state(self._ratchet_index).GetAtIndex(k)
        return self.cached_evaluation(context).barrier_margins[k] - self._ratchet * mark

    def _ratchet_step(self, context, state, k):
        margin = self.cached_evaluation(context).barrier_margins[k]
        state.get_mutable_discrete_state(self._ratchet_index).SetAtIndex(k, margin)
        return EventStatus.Succeeded()

    def _initialize_ratchet(self, context, state):
        margins = self.cached_evaluation(context).barrier_margins
        state.get_mutable_discrete_state(self._ratchet_index).SetFromVector(margins)
        return EventStatus.Succeeded()


def _append_record(group, count_at: int, first_at: int, values) -> None:
    """Appends one switch record to a discrete group (its count at ``count_at``, the records
    from ``first_at`` on); a full group keeps the records it has."""
    k = int(group.GetAtIndex(count_at))
    width = len(values)
    if first_at + (k + 1) * width > group.size():
        return
    for j, value in enumerate(values):
        group.SetAtIndex(first_at + k * width + j, float(value))
    group.SetAtIndex(count_at, k + 1.0)


def _records(vector: np.ndarray, count_at: int, first_at: int, width: int):
    """The switch records of a discrete group's values, as :func:`_append_record` wrote them."""
    for k in range(int(vector[count_at])):
        yield vector[first_at + k * width : first_at + (k + 1) * width]


def _value(a) -> float:
    return float(a.value()) if isinstance(a, AutoDiffXd) else float(a)


def _values(x) -> np.ndarray:
    """The values of a state: itself for floats, the values of AutoDiffXd."""
    x = np.asarray(x)
    return ExtractValue(x).ravel() if x.dtype == object else x


def _check_fixed_phase(fixed_phase, params, escape_settings, hybrid):
    if fixed_phase is None:
        return None
    if params.two_step != "latched":
        raise ValueError(
            f"fixed_phase applies to the latched mode only, not to {params.two_step!r}"
        )
    if fixed_phase not in (1, 2):
        raise ValueError(f"fixed_phase must be 1 or 2, got {fixed_phase!r}")
    if escape_settings.enabled or hybrid:
        raise ValueError(
            "fixed_phase: the escape, the barrier ratchet and the damping boost must be off"
        )
    return int(fixed_phase)


@TemplateSystem.define("LbcsController_", T_list=[float, AutoDiffXd])
def LbcsController_(T):
    """The controller for the scalar type T (float or AutoDiffXd)."""

    class Impl(_LbcsControllerBase, LeafSystem_[T]):
        __doc__ = _LbcsControllerBase.__doc__
        _T = T

        def _construct(self, params: LbcsParameters, compiled: bool | None = None,
                       escape_settings: EscapeSettings | None = None,
                       barrier_ratchet: float = 0.0, fixed_phase: int | None = None,
                       converter=None, damping_settings: DampingSettings | None = None):
            self._declare(params, compiled, escape_settings, barrier_ratchet, fixed_phase,
                          converter, damping_settings)

        _construct.__doc__ = _LbcsControllerBase._declare.__doc__

        def _construct_copy(self, other, converter=None):
            """The same controller for another scalar type (Drake's scalar conversion)."""
            self._declare(other._params, other._compiled_option, other._escape, other._ratchet,
                          other._fixed_phase, converter, other._damping)

        def Clone(self):
            """A copy of this controller: same scalar type, name and settings (Drake's own
            ``Clone`` would hand a Python system back wrapped)."""
            clone = Impl(self)
            clone.set_name(self.get_name())
            return clone

    return Impl


#: The double controller, ``LbcsController(params, compiled=None, escape_settings=None,
#: barrier_ratchet=0.0, fixed_phase=None, damping_settings=None)``.
LbcsController = LbcsController_[None]
