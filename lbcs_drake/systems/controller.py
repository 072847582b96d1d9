"""LbcsController: law (13) as a Drake LeafSystem, a thin adapter over :mod:`potentials`.

Its hybrid features are mode groups (:mod:`lbcs_drake.systems.modes`, one class each), whose
states live in the Context and switch by Drake events only, so a user's own ``Simulator`` on
the diagram behaves exactly as :func:`simulate.simulate`:

- the latched two-step phase (ERRATA E11, :class:`~lbcs_drake.systems.modes.latch.Latch`): a
  witness function on d − c;
- the escape from nonholonomic stalls (ERRATA E16,
  :class:`~lbcs_drake.systems.modes.escape.Escape`), with ``escape.mode: landmark``: a periodic
  unrestricted update checks progress and starts an escape; witness functions and the same
  check end it;
- the damping boost for energetic starts (ERRATA E20,
  :class:`~lbcs_drake.systems.modes.boost.DampingBoost`), with ``damping.boost`` > 1: a periodic
  unrestricted update multiplies δ while L/D_max is large;
- the barrier ratchet (ERRATA E13, :class:`~lbcs_drake.systems.modes.ratchet.BarrierRatchet`),
  with ``simulation.barrier_ratchet`` r > 0: a witness per bounded family of avoidance
  functions cuts every step that would more than divide its margin by 1/r.

The controller holds the list of its groups (:attr:`mode_groups`) and knows none by name: it
declares them in order, asks each what it makes of the law in force
(:class:`~lbcs_drake.systems.modes.base.Law`) and which of its witnesses are active, sums their
switches into the ``mode`` port's segment, merges their records (:meth:`summary_records`), and
passes a group's switch of the L in force on to the others.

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

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractValue
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems import modes
from lbcs_drake.systems.modes.base import ModeGroup

#: How many kernel results the controller remembers (:meth:`_packed`).
_MEMO_SIZE = 8


class _ModeGroupHost:
    """The controller's side of its mode groups (:mod:`lbcs_drake.systems.modes`): it declares
    them, and answers for the phase, the mode, the segment, the active witness functions, the
    records and the queries by iterating over them; it passes a group's switch of the L in
    force on to the others. It knows no group by name."""

    def _declare_groups(self, groups: list[ModeGroup]) -> None:
        """Checks the groups fit together, then declares them in order."""
        answers = {}
        for group in groups:
            for name in group.ANSWERS:
                if name in answers:
                    raise ValueError(f"two mode groups answer {name!r}")
                answers[name] = group
        holders = [group for group in groups if group.HOLDS_PHASE]
        if len(holders) > 1 or (holders and self._fixed_phase is not None):
            raise ValueError("the phase is held by one mode group at most, and not with "
                             "fixed_phase")
        for group in groups:
            group.declare(self)
        self._groups = tuple(groups)
        self._answers = {name: getattr(group, name) for name, group in answers.items()}
        self._phase_group = holders[0] if holders else None
        self._replacing = tuple(group for group in groups if group.MAY_REPLACE)

    @property
    def mode_groups(self) -> tuple[ModeGroup, ...]:
        """The controller's mode groups, in the order they were declared."""
        return self._groups

    def phase(self, context) -> int:
        """The two-step phase in force in this context (1 or 2)."""
        if self._fixed_phase is not None:
            return self._fixed_phase
        if self._phase_group is not None:
            return self._phase_group.phase(context)
        x = self._state_port.Eval(context)
        return potentials.phase_of(x, self._params)

    def nominal_phase(self, context) -> int:
        """The phase the nominal L is evaluated in: the held phase, else 1 (the geometric
        modes decide at each state)."""
        if self._fixed_phase is not None or self._phase_group is not None:
            return self.phase(context)
        return 1

    def escaping(self, context) -> bool:
        """Whether a mode group (the escape) replaces the L in force in this context."""
        for group in self._replacing:
            if group.replacing(context):
                return True
        return False

    def query(self, name: str, context, default=None):
        """The answer named ``name`` of the mode group that gives it
        (:attr:`ModeGroup.ANSWERS`) in this context; ``default`` without such a group."""
        answer = self._answers.get(name)
        return default if answer is None else answer(context)

    def summary_records(self, context) -> dict:
        """Every mode group's records for the run's summary, merged: e.g. ``switch_record``,
        ``escape_status``, ``escape_log``, ``damping_log``."""
        records = {}
        for group in self._groups:
            records.update(group.records(context))
        return records

    def switch_record(self, context):
        """(switch time, L before, L after) of the latched switch; NaN before it happens."""
        return self.query("switch_record", context, (np.nan, np.nan, np.nan))

    def landmark(self, context):
        """The landmark of the escape in force (2,), else None."""
        return self.query("landmark", context)

    def mode(self, context) -> np.ndarray:
        """(escaping, escapes started, segment), as the ``mode`` port."""
        started = segment = 0.0
        for group in self._groups:
            started += group.replacements(context)
            segment += group.switches(context)
        return np.array([float(self.escaping(context)), started, segment])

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
        """Whether a mode group has found a state it cannot leave: the escape's check, a stall
        with the platform held that it cannot escape (:data:`escape.FINAL_REFUSALS`: a
        critical point of L without ``critical_points``, E32, no feasible landmark, the last of
        ``max_escapes`` escapes made, or two failed escapes from a stall at this L; the run's
        monitor ends the run there, ERRATA E16) and no group can recover (a route planned
        again, E23); from the cache entry of :meth:`segment`."""
        return self._segment.Eval(context)[2]

    def any_gave_up(self, context) -> bool:
        """Whether a mode group has found a state it cannot leave, whether or not another
        can still recover (:meth:`escape_gave_up` is the run's verdict)."""
        return any(group.gave_up(context) for group in self._groups)

    def can_recover(self, context) -> bool:
        """Whether a mode group can still change the law when another gives up (a route that
        can be planned again, ERRATA E23)."""
        return any(group.recovers(context) for group in self._groups)

    def _calc_segment(self, context, abstract_value):
        held = self._fixed_phase is not None or self._phase_group is not None
        segment = sum(group.switches(context) for group in self._groups)
        abstract_value.set_value((self.phase(context) if held else None, segment,
                                  self.any_gave_up(context) and not self.can_recover(context)))

    def escape_status(self, context) -> dict:
        """The escape's counts and why the last stall was not escaped ("" if it was)."""
        return self.query("escape_status", context,
                          {"enabled": False, "escapes": 0, "max_escapes": 0, "refusal": ""})

    def escape_log(self, context) -> list[dict]:
        """Every recorded switch of the escape, in order: {time, kind, lyapunov_before,
        lyapunov_after, landmark}."""
        return self.query("escape_log", context, [])

    def boosted(self, context) -> bool:
        """Whether the damping boost (ERRATA E20) is in force in this context."""
        return self.query("boosted", context, False)

    def damping_log(self, context) -> list[dict]:
        """Every recorded switch of the damping boost, in order: {time, kind ("enter" or
        "leave"), lyapunov} (L is the same on both sides of the switch)."""
        return self.query("damping_log", context, [])

    def announce_switch(self, source: ModeGroup, context, state, time, lyapunov, x) -> None:
        """Group ``source`` switched the L in force (to ``lyapunov`` at state x), in an
        update of ``state``: every other group hears it (:meth:`ModeGroup.on_switch`)."""
        for group in self._groups:
            if group is not source:
                group.on_switch(context, state, time, lyapunov, x)

    def announce_leg(self, source: ModeGroup, context, state) -> None:
        """Group ``source`` (a route) began a new leg, in an update of ``state``: every other
        group hears it (:meth:`ModeGroup.on_leg`)."""
        for group in self._groups:
            if group is not source:
                group.on_leg(context, state)

    def announce_return(self, source: ModeGroup, context, state) -> None:
        """Group ``source`` stopped replacing the L in force, in an update of ``state``:
        every other group hears it (:meth:`ModeGroup.on_return`)."""
        for group in self._groups:
            if group is not source:
                group.on_return(context, state)

    def DoGetWitnessFunctions(self, context):
        witnesses = []
        for group in self._groups:
            witnesses += group.witnesses(context)
        return witnesses


class _LbcsControllerBase(_ModeGroupHost):
    """The Lyapunov-based control scheme: law (13) from the total potential L (12).

    Input ``state`` (2n+7): the plant's state in the paper's order.

    Outputs (each reads one cache entry, computed once per context):

    - ``control`` (n+3): (ρ1, ρ2, σ0..σn), law (13).
    - ``lyapunov`` (3): (L, dL/dt = ∇L·f(x, u), dissipation −(δ1 v² + δ2 ϖ² + Σ δ ωi²)) of
      the L in force: the nominal L, or during an escape the escape LbCS's L.
    - ``clearance`` (q+m): per obstacle (spheres, then rods), the minimum over the robot's
      bodies of the distance minus the obstacle's radius [ft].
    - ``phase`` (1): the two-step phase, 1 before the switch, 2 after. In the ``latched`` mode it
      is the latch's discrete state; in ``exact`` and ``gain_scheduled`` it says whether the
      platform is inside the switch disc d ≤ c.
    - ``mode`` (3): (escaping 0/1, escapes started, segment). The segment counts the switches
      of the L in force (the latched phase switch, every escape start and return), so the logs
      split by it into pieces where dL/dt = dissipation holds.

    Each mode group declares its own discrete groups, in the order of the groups: the latch
    (phase, switch time, L just before, L just after), the escape's mode and bookkeeping, the
    damping boost's, the ratchet's marks.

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
                 damping_settings: DampingSettings | None = None, extra_groups=(), route=None):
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
            extra_groups: keyword only: more :class:`~lbcs_drake.systems.modes.base.ModeGroup`
                s, undeclared, declared after the scheme's own (scalar conversion and
                ``Clone`` declare copies).
            route: keyword only: (``RouteSettings``, waypoints (K, 2)) of a planned route
                (ERRATA E23, :class:`~lbcs_drake.systems.modes.route.Route`); None: none.
        """
        super().__init__(converter=converter)
        self._params = params
        self._compiled_option = compiled
        self._compiled = ((kernel.AVAILABLE if compiled is None else compiled)
                          and isinstance(self, LeafSystem))
        self._escape = escape_settings if escape_settings is not None else EscapeSettings()
        self._ratchet = float(barrier_ratchet)
        self._damping = damping_settings if damping_settings is not None else DampingSettings()
        self._fixed_phase = _check_fixed_phase(
            fixed_phase, params, self._escape,
            self._ratchet > 0.0 or self._damping.enabled or route is not None)
        self._extra_groups = tuple(extra_groups)
        self._route = route
        # a tuple of changes (modes.Law) -> (parameters, kernel arguments): a memo, not state
        fast = kernel.FastParameters(params) if self._compiled else None
        self._arguments = {(): (params, fast)}
        # (state bytes, phase, kernel arguments) -> the kernel's evaluation: a memo of a pure
        # function, not state. The integrator asks again for states it has evaluated: every
        # error-controlled step starts by marking the state changed (the monitor's evaluation
        # at the end of a step is the next step's first), a rejected step restarts at x0.
        self._memo = {}
        index = StateIndex(params.n)
        self._state_port = self.DeclareVectorInputPort("state", index.size)
        latched = params.two_step == "latched" and self._fixed_phase is None
        groups = modes.scheme_groups(params, latched, self._escape, self._damping, self._ratchet,
                                     route)
        self._declare_groups(groups + list(self._extra_groups))
        nothing = {self.nothing_ticket()}
        holder = self._phase_group
        phase_tickets = holder.law_tickets() if holder is not None else set()
        law_tickets = set().union(phase_tickets, *(g.law_tickets() for g in self._groups))
        mode_tickets = set().union(phase_tickets, *(g.mode_tickets() for g in self._groups))
        # which L is in force, from the discrete state alone: recomputed at a switch only, so
        # an evaluation reads one cache entry instead of the discrete groups
        self._in_force = self._declare_cache(
            "the L in force: (nominal phase, phase, parameters, kernel arguments)",
            self._calc_in_force, law_tickets or nothing)
        # (phase, segment, gave up) for the run's monitor, from the discrete state alone
        self._segment = self._declare_cache(
            "the discrete phase (None if geometric), the segment, whether a group gave up",
            self._calc_segment, mode_tickets or nothing)
        evaluation_tickets = {self.input_port_ticket(self._state_port.get_index()),
                              self._in_force.ticket()}
        self._nominal = self._declare_cache("LbCS evaluation: L, its gradient and law (13)",
                                            self._calc_nominal, evaluation_tickets)
        self._evaluation = self._nominal
        if self._replacing:
            self._evaluation = self._declare_cache(
                "LbCS evaluation in force: the nominal one, or a replacement's",
                self._calc_evaluation, evaluation_tickets)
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
        # a held phase is the discrete state alone; the geometric one reads the state
        if self._fixed_phase is not None:
            phase_prerequisites = nothing
        elif holder is not None:
            phase_prerequisites = phase_tickets
        else:
            phase_prerequisites = {self.input_port_ticket(self._state_port.get_index())}
        self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase, prerequisites_of_calc=phase_prerequisites
        )
        self.DeclareVectorOutputPort(
            "mode", 3, self._calc_mode, prerequisites_of_calc=mode_tickets or nothing
        )

    def _declare_cache(self, description: str, calc, prerequisites):
        return self.DeclareCacheEntry(
            description,
            ValueProducer(allocate=AbstractValue.Make(object()).Clone, calc=calc),
            prerequisites_of_calc=prerequisites,
        )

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

    @property
    def scalar_type(self):
        """The scalar type T of ``LbcsController_[T]`` (float or AutoDiffXd)."""
        return self._T

    # ---- the evaluation, once per context ----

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

    def nominal_params(self, context) -> LbcsParameters:
        """The parameters of the nominal L in force: the scheme's with the changes of the
        groups that change it (a route's waypoint as e0, δ boosted)."""
        return self._in_force.Eval(context)[4]

    def params_in_force(self, context) -> LbcsParameters:
        """The parameters of the L in force: the nominal ones or the escape LbCS's, with δ
        boosted while the damping boost is in force."""
        return self._in_force.Eval(context)[2]

    def evaluation(self, context) -> potentials.Evaluation:
        """The full :class:`potentials.Evaluation` (gradient, closest points, every avoidance
        function) of the L in force for this context, from the NumPy reference (at the
        state's values, for AutoDiffXd)."""
        _, phase, params, _, _, _ = self._in_force.Eval(context)
        return potentials.evaluate(_values(self._state_port.Eval(context)), params, phase)

    def evaluate_law(self, x, changes: tuple, phase: int):
        """The evaluation at x of the scheme's law with ``changes`` made
        (:class:`~lbcs_drake.systems.modes.base.Law`), in ``phase``: for the groups."""
        params, fast = self._arguments_of(tuple(changes))
        return self._evaluate(x, params, phase, fast)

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
        nominal = self.nominal_phase(context)
        law = modes.Law()
        for group in self._groups:
            law = group.law(context, law)
        nominal_arguments = self._arguments_of(law.nominal)
        phase = nominal if law.phase is None else law.phase
        abstract_value.set_value(
            (nominal, phase, *self._arguments_of(law.changes), *nominal_arguments))

    def _calc_nominal(self, context, abstract_value):
        x = self._state_port.Eval(context)
        phase, _, _, _, params, fast = self._in_force.Eval(context)
        abstract_value.set_value(self._evaluate(x, params, phase, fast))

    def _arguments_of(self, changes: tuple):
        """(parameters, kernel arguments or None) of the scheme's parameters with ``changes``
        made in order (the escape LbCS to a landmark, δ boosted, ...)."""
        arguments = self._arguments.get(changes)
        if arguments is None:
            params = self._params
            for change in changes:
                params = change.apply(params)
            fast = kernel.FastParameters(params) if self._compiled else None
            arguments = self._arguments[changes] = (params, fast)
        return arguments

    def _calc_evaluation(self, context, abstract_value):
        _, phase, params, fast, _, _ = self._in_force.Eval(context)
        abstract_value.set_value(self._evaluate(self._state_port.Eval(context), params, phase,
                                                fast))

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
            "fixed_phase: the escape, the barrier ratchet, the route and the damping boost "
            "must be off"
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
                       converter=None, damping_settings: DampingSettings | None = None,
                       *, extra_groups=(), route=None):
            self._declare(params, compiled, escape_settings, barrier_ratchet, fixed_phase,
                          converter, damping_settings, extra_groups, route)

        _construct.__doc__ = _LbcsControllerBase._declare.__doc__

        def _construct_copy(self, other, converter=None):
            """The same controller for another scalar type (Drake's scalar conversion)."""
            self._declare(other._params, other._compiled_option, other._escape, other._ratchet,
                          other._fixed_phase, converter, other._damping,
                          [group.copy() for group in other._extra_groups], other._route)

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
