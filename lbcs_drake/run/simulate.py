"""simulate: run a scenario through Drake's Simulator and summarise the run.

A monitor, called by the Simulator after every step, ends the run with one outcome:

- ``converged``: platform error and end-effector error below ``convergence_tolerance`` [ft]
  and every speed (|v| [ft/s], |ϖ| and |ωi| [rad/s]) below the same number;
- ``stalled`` (ERRATA E12): for ``stall_time`` seconds within one mode segment (the latched
  phase, an escape or the return from one), L has fallen by less than 0.1 % and the motion has
  dissipated less than 0.1 % of L, and the run has not converged; the message says why no
  escape left it (``escape.mode: landmark``), e.g. that the cap was reached;
  a controller without L (no ``lyapunov`` output, e.g. the CBF-QP baseline) stalls when for
  ``stall_time`` seconds of one phase every speed stayed below ``convergence_tolerance`` and
  the platform and end-effector errors fell by less than 0.1 % (``stall_kind`` ``at_rest``);
- ``constraint_violated`` (ERRATA E13): an avoidance function ≤ 0 (named in the message; a
  left corner's H with ``bound_all_corners: false`` is said to carry no barrier in L, ERRATA
  E5), or a non-finite state;
- ``time_limit``: ``duration`` reached;
- ``integrator_failure``: the integrator gave up (Drake's own message says why; any other
  exception, in a step or in ``Simulator.Initialize``, propagates with its own message);
- ``interrupted``: the user pressed Ctrl-C; everything up to then is kept;
- ``wall_time_limit``: the run took longer than its ``max_wall_time`` (a few obstacle fields
  make the integrator crawl against a barrier); everything up to then is kept.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import InitializeParams
from pydrake.systems.framework import EventStatus

from lbcs_drake.run import diagnosis
from lbcs_drake.model import kernel, potentials
from lbcs_drake.systems.builders import OPTIONAL_SIGNALS, build_diagram, make_simulator
from lbcs_drake.model.escape import STALL_RELATIVE_FALL  # ERRATA E12; the escape's check shares it
from lbcs_drake.model.kinematics import CORNER_NAMES, StateIndex, end_effector_trajectory
from lbcs_drake.model.problem import resolve
from lbcs_drake.model.validation import ENERGETIC_START_TIME  # ERRATA E19

#: The summary's L fields, null for a controller without a ``lyapunov`` output.
LYAPUNOV_FIELDS = (
    "lyapunov_initial", "lyapunov_final", "lyapunov_max_rise", "lyapunov_identity_error",
    "lyapunov_identity_error_by_phase", "lyapunov_identity_error_by_mode",
    "lyapunov_drain_time",
)
#: The summary's fields of a QP controller's fallbacks and cost (null for the others):
#: the steps that began with a fallback (``qp_fallbacks`` output), the logged samples with
#: ``qp_status`` ≠ 0, and from the controller's ``statistics`` the evaluations, those that
#: fell back and the µs per evaluation.
QP_FIELDS = ("qp_fallbacks", "qp_failed_samples", "qp_evaluations", "qp_fallback_evaluations",
             "qp_us_per_evaluation")
#: The outcomes of a run cut short by a limit of time, not decided by the scheme.
LIMIT_OUTCOMES = ("time_limit", "wall_time_limit")
#: ``stall_kind`` of a stall detected from the motion (a controller without L).
STALL_AT_REST = "at_rest"

OUTCOMES = (
    "converged",
    "stalled",
    "constraint_violated",
    "time_limit",
    "integrator_failure",
    "interrupted",
    "wall_time_limit",
)


#: How Drake's integrators say they gave up (systems/analysis: IntegratorBase's error control,
#: the implicit integrators' Newton iterations, RK3's embedded RK2, whose text reads "asingle").
#: Only these end a run ``integrator_failure``; any other exception propagates.
INTEGRATOR_FAILURE = re.compile(
    r"Error control wants to select step smaller than minimum allowed"
    r"|Integrator has been directed to a near zero-length step"
    r"|integrator failed to take a ?single fixed step"
)


_DID_NOTHING = EventStatus.DidNothing()

#: The shortest step that ``simulation.reject_crossing_steps`` redoes (ERRATA E21): a
#: rejected step restarts with a maximum step of half its length, so a crossing
#: that a step this short still makes ends the run ``constraint_violated`` [s].
MIN_REJECTED_STEP = 1e-10
#: The maximum step after a rejection, as a fraction of the rejected step; it doubles at
#: every accepted step until it is the integrator's own maximum again.
REJECTED_STEP_FRACTION = 0.5


def is_integrator_failure(error: BaseException) -> bool:
    """Whether an exception is Drake's integrator giving up (:data:`INTEGRATOR_FAILURE`)."""
    return isinstance(error, RuntimeError) and INTEGRATOR_FAILURE.search(str(error)) is not None


@dataclasses.dataclass
class SimulationResult:
    """The logs of one run (sampled every ``log_period``, plus the final instant) and its summary.

    Arrays have time along the first axis: ``state`` (T, 2n+7), ``control`` (T, n+3),
    ``end_effector`` (T, 3), ``clearance`` (T, q+m).
    """

    scenario: object  # config.Scenario
    scenario_name: str
    time: np.ndarray
    state: np.ndarray
    control: np.ndarray
    lyapunov: np.ndarray
    lyapunov_rate: np.ndarray
    dissipation: np.ndarray
    end_effector: np.ndarray
    clearance: np.ndarray
    phase: np.ndarray
    summary: dict
    mode: np.ndarray | None = None  # (T, 3): escaping, escapes started, segment (see controller)
    #: further logged controller outputs (``qp_status``, ``qp_fallbacks``), each (T, 1)
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def lyapunov_available(self) -> bool:
        """Whether the run has an L (the LbCS controller, or a ``lyapunov`` output)."""
        return bool(self.summary.get("lyapunov_available", np.isfinite(self.lyapunov).any()))

    @property
    def outcome(self) -> str:
        return self.summary["outcome"]

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in ``trajectory.npz``."""
        names = (
            "time state control lyapunov lyapunov_rate dissipation end_effector clearance phase"
        )
        arrays = {name: getattr(self, name) for name in names.split()}
        if self.mode is not None:
            arrays["mode"] = self.mode
        arrays.update(self.extra)
        return arrays

    def save(self, output_dir) -> Path:
        """Writes ``summary.json``, ``trajectory.npz`` and ``scenario.yaml`` into output_dir."""
        from lbcs_drake.config import save_scenario

        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(self.summary, indent=2) + "\n")
        np.savez_compressed(out / "trajectory.npz", **self.arrays())
        save_scenario(self.scenario, out / "scenario.yaml", self.scenario_name)
        return out


def unbounded_note(name: str, params) -> str:
    """For a violated avoidance function that L carries no barrier for — a left corner's H
    with ``bound_all_corners: false`` (ERRATA E5) — a clause saying so; else ""."""
    unbounded = tuple(f"H ({corner} corner" for corner in CORNER_NAMES[2:])
    if not params.bound_all_corners and name.startswith(unbounded):
        return ("; L carries no barrier for it (workspace.bound_all_corners: false, ERRATA E5), "
                "so law (13) does not keep it positive")
    return ""


def has_lbcs_interface(controller) -> bool:
    """Whether a controller is the LbCS controller (or has its whole Python interface: the
    cached evaluation, the latched switch's record, the mode and the escape's status)."""
    return all(hasattr(controller, name) for name in _LBCS_METHODS)


_LBCS_METHODS = ("cached_evaluation", "evaluation", "phase", "mode", "switch_record",
                 "escape_status", "escape_log")


class _StateEvaluator:
    """The clearances, margins, errors and domain check at a state, for a controller that does
    not compute them itself: the compiled kernel's ``info`` (:class:`kernel.FastEvaluation`),
    else the NumPy reference :func:`potentials.evaluate`. The avoidance functions do not depend
    on the phase, so phase 1 is evaluated."""

    def __init__(self, params):
        self._params = params
        self._fast = kernel.FastParameters(params) if kernel.AVAILABLE else None

    def __call__(self, x):
        if self._fast is not None:
            return kernel.FastEvaluation(x, self._fast, 1)
        return potentials.evaluate(x, self._params, 1)


class _RunMonitor:
    """Watches every step: outcome detection, running extrema and the progress line.

    With the LbCS controller (:func:`has_lbcs_interface`) it reads the controller's cached
    evaluation once per step. With any other controller it evaluates the avoidance functions
    at the state itself (:class:`_StateEvaluator`); it reads L from a ``lyapunov`` output
    when the controller has one, and otherwise detects a stall from the motion
    (:meth:`_stalled_at_rest`).
    """

    def __init__(self, diagram, handles, scenario, progress: bool, max_wall_time=None):
        self._diagram = diagram
        self._plant = handles.plant
        self._controller = handles.controller
        self._params = handles.params
        self._lbcs = has_lbcs_interface(self._controller)
        has = self._controller.HasOutputPort
        self._evaluator = None if self._lbcs else _StateEvaluator(self._params)
        self._lyapunov_port = (
            self._controller.GetOutputPort("lyapunov")
            if not self._lbcs and has("lyapunov") else None
        )
        self._phase_port = (
            self._controller.GetOutputPort("phase") if not self._lbcs and has("phase") else None
        )
        #: whether the run has an L: the LbCS controller, or a ``lyapunov`` output
        self.lyapunov_available = self._lbcs or self._lyapunov_port is not None
        sim = scenario.simulation
        self._duration = sim.duration
        self._tolerance = sim.convergence_tolerance
        self._stall_time = sim.stall_time
        self._progress = progress
        self._tty = progress and sys.stderr.isatty()
        self._last_print = -math.inf
        self._next_line = 0.0
        # (t, L, ∫ −dissipation dt) within the segment; without L (t, errors, 0)
        self._window = collections.deque()
        self._window_phase = None  # (phase, segment) of the window
        self._dissipated = 0.0
        self._last = None  # (t, dissipation) of the previous step
        self._rest_since = None  # without L: since when every speed is below the tolerance
        self.outcome = None
        self.message = ""
        self.stall_at_rest = False  # the stall was detected from the motion (no L)
        q = len(self._params.sphere_radii)
        m = len(self._params.rod_radii)
        self.min_clearance = np.full(q + m, np.inf)
        self.min_workspace_margin = math.inf
        self.min_joint_margin = math.inf
        self.max_speed_ratio = 0.0
        self.converged_time = None
        self._index = StateIndex(self._params.n)
        self._omega = self._index.omega
        p = self._params
        self._v_max, self._varpi_max, self._u_max = (float(p.v_max), float(p.varpi_max),
                                                     float(p.u_max))
        self._e0 = (float(p.pseudo_target[0]), float(p.pseudo_target[1]))
        self._max_wall_time = max_wall_time
        # the smallest step where safe (ERRATA E7), set by _limit_steps; LbCS only
        self._minimum_step = float(sim.minimum_step_size) if self._lbcs else 0.0
        self._minimum_on = False
        self._integrator = None
        self._last_margins = None  # (t, barrier margins) at the last step, for _limit_steps
        self._speed_limits = [self._v_max, self._varpi_max] + [self._u_max] * (p.n + 1)
        self._deadline = math.inf
        self._state_port = self._plant.GetOutputPort("state")
        self._root = None  # the root context of the subcontexts below
        self._plant_context = self._controller_context = None
        # ((phase, segment), whether the escape gave up) of the controller's context
        self._segment_state = getattr(self._controller, "segment_state", None)
        if self._segment_state is None:  # the LbCS interface without the LbCS controller's
            segment = getattr(self._controller, "segment", None) or self._segment_of
            gave_up = getattr(self._controller, "escape_gave_up", None) or (
                lambda controller_context: False)
            self._segment_state = lambda context: (segment(context), gave_up(context))
        # the rejection of steps that cross a bounded barrier (ERRATA E21); LbCS only
        self._reject = bool(sim.reject_crossing_steps) and self._lbcs
        self._good = None  # (t, continuous state) at the last step that ended inside D
        self._plant_state_is_all = (diagram.num_continuous_states()
                                    == self._plant.num_continuous_states())
        self.rejected = None  # (t, continuous state, t of the rejected step's end), or None
        self.rejections = 0
        self.earlier_steps = self.earlier_evaluations = 0  # of the branches before a restart
        self._step_cap = math.inf  # the maximum step while recovering from a rejection
        self._default_max_step = math.inf

    def set_integrator(self, integrator) -> None:
        """The integrator whose smallest step :meth:`_limit_steps` sets (ERRATA E7)."""
        self._integrator = integrator
        if self._reject:  # the maximum a rejection's cap grows back to
            self._default_max_step = integrator.get_maximum_step_size()
        if self._minimum_step:
            integrator.set_throw_on_minimum_step_size_violation(False)

    def _limit_steps(self, t, x, ev) -> None:
        """``simulation.minimum_step_size`` h, where it is safe (ERRATA E7): at a kink of the
        minimum distance law (13) switches and an error-controlled integrator shrinks its steps
        without end; h stops that, but a forced step of h must not carry the state across a
        barrier. So the next step may be forced to h only if at this state (i) for every speed
        s with limit s_max and acceleration a, |a| h is below half the headroom s_max − |s|,
        and (ii) the smallest avoidance function of every bounded family, falling at its rate
        over the last step, would lose less than a quarter of its value in h."""
        h = self._minimum_step
        margins = ev.barrier_margins.tolist()  # Python floats: a handful, read one by one
        last, self._last_margins = self._last_margins, (t, margins)
        safe = last is not None and t > last[0]
        if safe:
            speeds = x[3:5] + x[self._omega]
            for a, s, limit in zip(ev.control.tolist(), speeds, self._speed_limits):
                if not abs(a) * h < 0.5 * (limit - abs(s)):
                    safe = False
                    break
        if safe:
            dt = t - last[0]
            for margin, before in zip(margins, last[1]):  # an empty family's margin is inf
                if math.isfinite(margin) and not -((margin - before) / dt) * h < 0.25 * margin:
                    safe = False
                    break
        if safe != self._minimum_on:
            self._integrator.set_requested_minimum_step_size(h if safe else 0.0)
            self._minimum_on = safe

    def _rejection(self, t, full) -> tuple[bool, str]:
        """For a step that ended outside D: whether to redo it, and else the message's note.

        It is redone when the rejection is on, the step started inside D, it crossed an
        avoidance function L carries a barrier for, and it is at least MIN_REJECTED_STEP long;
        a shorter one that crossed such a function is noted."""
        if not self._reject or self._good is None:
            return False, ""
        name, _ = potentials.worst_constraint(full, self._params)
        if unbounded_note(name, self._params):
            return False, ""  # the scheme's own outcome (E5), which _left_domain explains
        step = t - self._good[0]
        if step >= MIN_REJECTED_STEP:
            return True, ""
        return False, f"; a step of {step:.2g} s crossed it after {self.rejections} rejected steps"

    def _accept_step(self, t, root_context, x) -> None:
        """Remembers the step's end as the restart of a rejection; lets the cap grow back
        (not at the restart itself, where ``Initialize`` calls the monitor again). ``x``: the
        plant's state (a copy), which is the whole continuous state when no other system has
        one."""
        restart = self._good is not None and t <= self._good[0]
        if not self._plant_state_is_all:
            x = root_context.get_continuous_state_vector().CopyToVector()
        self._good = (t, x)
        if self._step_cap < self._default_max_step and not restart:
            self._step_cap = min(2.0 * self._step_cap, self._default_max_step)
            self._integrator.set_maximum_step_size(self._step_cap)

    def _reject_step(self, t):
        """Ends this AdvanceTo so that :func:`simulate` restarts from the last good step."""
        self.rejected = (*self._good, t)
        self.rejections += 1
        self._step_cap = REJECTED_STEP_FRACTION * (t - self._good[0])
        self._integrator.set_maximum_step_size(self._step_cap)
        if not self._integrator.get_fixed_step_mode():  # its first step must fit the cap
            self._integrator.request_initial_step_size_target(self._step_cap)
        if self._minimum_on:
            self._integrator.set_requested_minimum_step_size(0.0)
            self._minimum_on = False
        self._last_margins = None
        return EventStatus.ReachedTermination(self._diagram, "step rejected")

    def start_clock(self):
        """Starts the wall-time limit (just before the run)."""
        if self._max_wall_time:
            self._deadline = time.perf_counter() + self._max_wall_time

    def _finish(self, outcome: str, message: str):
        self.outcome, self.message = outcome, message
        return EventStatus.ReachedTermination(self._diagram, message)

    def _segment_of(self, controller_context):
        """(phase, segment) of a controller with the LbCS interface but no ``segment``."""
        return (self._controller.phase(controller_context),
                float(self._controller.mode(controller_context)[2]))

    def _contexts(self, root_context):
        """The plant's and the controller's contexts, looked up once per root context."""
        if root_context is not self._root:
            self._plant_context = self._plant.GetMyContextFromRoot(root_context)
            self._controller_context = self._controller.GetMyContextFromRoot(root_context)
            self._root = root_context
        return self._plant_context, self._controller_context

    def __call__(self, root_context):
        t = root_context.get_time()
        plant_context, controller_context = self._contexts(root_context)
        x = self._state_port.Eval(plant_context)
        xs = x.tolist()  # Python floats: cheaper to read one by one than NumPy's scalars
        if self._progress:
            self._print_progress(t)
        # the sum is finite when every element is (and, for states this size, only then)
        if not math.isfinite(sum(xs)) and not np.all(np.isfinite(x)):
            return self._finish("constraint_violated", f"non-finite state at t = {t:.3f} s")
        if not self._lbcs:
            return self._check_other(t, x, controller_context)
        ev = self._controller.cached_evaluation(controller_context)  # read once per step
        lyapunov = ev.lyapunov
        if not ev.in_domain or not math.isfinite(lyapunov):
            full = self._controller.evaluation(controller_context)
            redo, note = self._rejection(t, full)
            if redo:
                return self._reject_step(t)
            self._track_extrema(xs, ev)
            return self._left_domain(t, full, note)
        self._track_extrema(xs, ev)
        if self._reject:
            self._accept_step(t, root_context, x)
        if self._minimum_step:
            self._limit_steps(t, xs, ev)
        if self._converged(xs, ev):
            return self._converge(t, x, ev)
        segment, gave_up = self._segment_state(controller_context)
        stall = self._stalled(t, lyapunov, ev.dissipation, ev, segment, gave_up)
        if stall:
            return self._finish("stalled", stall + self._escape_note(controller_context))
        if time.perf_counter() > self._deadline:
            return self._check_wall_time(t)
        return _DID_NOTHING

    def _check_other(self, t, x, controller_context):
        """A step of a run with a controller other than LbCS."""
        ev = self._evaluator(x)
        self._track_extrema(x, ev)
        if not ev.in_domain:
            return self._left_domain(t, potentials.evaluate(x, self._params, 1))
        if self._converged(x, ev):
            return self._converge(t, x, ev)
        phase = 1 if self._phase_port is None else int(self._phase_port.Eval(controller_context)[0])
        if self._lyapunov_port is not None:
            L, _, dissipation = self._lyapunov_port.Eval(controller_context)
            stall = self._stalled(t, L, dissipation, ev, (phase, 0.0))
        else:
            stall = self._stalled_at_rest(t, x, ev, phase)
            self.stall_at_rest = bool(stall)
        if stall:
            return self._finish("stalled", stall)
        return self._check_wall_time(t)

    def _left_domain(self, t, full, note: str = ""):
        name, value = potentials.worst_constraint(full, self._params)
        return self._finish(
            "constraint_violated",
            f"left the domain D at t = {t:.3f} s: {name} = {value:.3g} ≤ 0"
            + unbounded_note(name, self._params) + note,
        )

    def _converge(self, t, x, ev):
        self.converged_time = t
        return self._finish(
            "converged",
            f"converged at t = {t:.1f} s: platform error "
            f"{np.linalg.norm(x[:2] - self._params.pseudo_target):.3g} ft, end-effector "
            f"error {ev.end_effector_error:.3g} ft",
        )

    def _check_wall_time(self, t):
        if time.perf_counter() > self._deadline:
            return self._finish(
                "wall_time_limit",
                f"wall-time limit {self._max_wall_time:g} s reached at t = {t:.1f} s",
            )
        return EventStatus.DidNothing()

    def _escape_note(self, controller_context) -> str:
        """Why the escape did not leave this stall, for the message ("" without an escape)."""
        status = self._controller.escape_status(controller_context)
        if not status["enabled"]:
            return ""
        count, cap = status["escapes"], status["max_escapes"]
        if count >= cap:
            return f"; the escape cap was reached ({count} of max_escapes {cap})"
        if status["refusal"]:
            return f"; not escaped: {status['refusal']} ({count} escapes so far)"
        return f"; {count} escapes so far"

    def _largest_speed(self, x) -> float:
        """max(|v|, |ϖ|, |ωi|) of a state (an array or a list)."""
        return max(abs(x[3]), abs(x[4]), max(map(abs, x[self._omega])))

    def _track_extrema(self, x, ev):
        """The running minima and the largest speed ratio; x a list of the state's floats."""
        np.minimum(self.min_clearance, ev.clearance, out=self.min_clearance)
        self.min_workspace_margin = min(self.min_workspace_margin, ev.min_workspace_margin)
        self.min_joint_margin = min(self.min_joint_margin, ev.min_joint_margin)
        ratio = max(abs(x[3]) / self._v_max, abs(x[4]) / self._varpi_max,
                    max(map(abs, x[self._omega])) / self._u_max)
        if ratio > self.max_speed_ratio:
            self.max_speed_ratio = float(ratio)

    def _converged(self, x, ev) -> bool:
        tol = self._tolerance
        dx = x[0] - self._e0[0]
        dy = x[1] - self._e0[1]
        return (
            math.sqrt(dx * dx + dy * dy) < tol
            and ev.end_effector_error < tol
            and self._largest_speed(x) < tol
        )

    def _new_segment(self, phase) -> None:
        if phase != self._window_phase:
            self._window.clear()
            self._window_phase = phase
            self._dissipated = 0.0
            self._last = None
            self._rest_since = None

    def _slide(self, t, value, work) -> tuple:
        """Appends (t, value, work) and drops the samples older than the newest one at least
        ``stall_time`` old; returns the window's start."""
        self._window.append((t, value, work))
        # keep the newest sample at least stall_time old as the window's start
        while len(self._window) >= 2 and self._window[1][0] <= t - self._stall_time:
            self._window.popleft()
        return self._window[0]

    def _stalled(self, t, lyapunov, dissipation, ev, phase, held: bool = False) -> str:
        """ERRATA E12: L has not fallen (nor energy been dissipated) for stall_time seconds
        within one segment ``phase`` = (phase, segment): the window restarts at a switch.

        With ``held`` (the escape's own check found a stall with the platform held that it
        cannot leave, ERRATA E16) the dissipated energy is not asked for: speeds chattering
        across a kink of the minimum distance (ERRATA E7) dissipate without moving the robot."""
        self._new_segment(phase)
        if self._last is not None:
            t0, d0 = self._last
            self._dissipated += -0.5 * (d0 + dissipation) * (t - t0)
        self._last = (t, dissipation)
        t_start, L_start, dissipated_start = self._slide(t, lyapunov, self._dissipated)
        if t - t_start < self._stall_time or L_start <= 0.0:
            return ""
        fall = L_start - lyapunov
        work = self._dissipated - dissipated_start
        if (fall if held else max(fall, work)) < STALL_RELATIVE_FALL * L_start:
            return (
                f"stalled at t = {t:.1f} s: L = {lyapunov:.4g} fell by {fall:.3g} "
                f"({100 * fall / L_start:.3g} %) over the last {t - t_start:.1f} s; platform "
                f"{ev.pseudo_target_distance:.3g} ft from the pseudo-target, end-effector "
                f"{ev.end_effector_error:.3g} ft from the target"
            )
        return ""

    def _stalled_at_rest(self, t, x, ev, phase) -> str:
        """The stall of a controller without L: for ``stall_time`` seconds of one phase every
        speed stayed below ``convergence_tolerance`` and the sum of the platform and
        end-effector errors fell by less than 0.1 % (the share of ERRATA E12's check)."""
        self._new_segment((phase, 0.0))
        if self._largest_speed(x) >= self._tolerance:
            self._rest_since = None
            self._window.clear()
            return ""
        if self._rest_since is None:
            self._rest_since = t
        error = ev.pseudo_target_distance + ev.end_effector_error
        t_start, error_start, _ = self._slide(t, error, 0.0)
        if t - t_start < self._stall_time or t - self._rest_since < self._stall_time:
            return ""
        fall = error_start - error
        if fall < STALL_RELATIVE_FALL * error_start:
            return (
                f"stalled at t = {t:.1f} s: at rest (every speed below {self._tolerance:g}) "
                f"for the last {t - self._rest_since:.1f} s, the errors fell by {fall:.3g} ft; "
                f"platform {ev.pseudo_target_distance:.3g} ft from the pseudo-target, "
                f"end-effector {ev.end_effector_error:.3g} ft from the target"
            )
        return ""

    def _print_progress(self, t):
        if not self._progress:
            return
        if self._tty:
            now = time.monotonic()
            if now - self._last_print > 0.25:
                self._last_print = now
                sys.stderr.write(f"\r  t = {t:7.1f} / {self._duration:g} s")
                sys.stderr.flush()
        elif t >= self._next_line:
            self._next_line = t + 0.1 * self._duration
            sys.stderr.write(f"  t = {t:7.1f} / {self._duration:g} s\n")
            sys.stderr.flush()

    def end_progress(self):
        if self._tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def simulate(
    scenario, scenario_name: str = "scenario", progress: bool = False, meshcat=None,
    crosscheck: bool | str = True, max_wall_time: float | None = None, controller=None,
) -> SimulationResult:
    """Runs a scenario to its outcome, with the scenario's controller or the caller's.

    Args:
        scenario: a ``config.Scenario`` (or its resolved
            :class:`~lbcs_drake.model.problem.Problem`).
        scenario_name: the name recorded in the summary.
        progress: print a progress line with the simulated time on stderr.
        meshcat: a ``pydrake.geometry.Meshcat`` to show the run live (SceneGraph and the
            visualizer then run in the loop); None for the fast diagram without geometry.
        crosscheck: compare the minimum distances with Drake's along the logged states, after
            the run (:mod:`lbcs_drake.run.crosscheck`); a mismatch is added to the message.
            ``"closest"`` (or True): every obstacle's closest approach and a sparse grid;
            ``"full"``: every logged state; False or ``"off"``: none.
        max_wall_time: end the run with outcome ``wall_time_limit`` after this many seconds
            of wall time [s]; None or 0: no limit.
        controller: a system with an input port ``state`` and an output port ``control``,
            not yet in any builder (:func:`lbcs_drake.systems.builders.build_diagram`); None: the one
            the scenario's ``controller`` key names (``lbcs`` or ``cbf_qp``). Without a
            ``lyapunov`` output the L fields of the summary are null (``lyapunov_available``
            false) and a stall is detected from the motion.

    Returns:
        The :class:`SimulationResult`, with the summary of the run.
    """
    mode = _crosscheck_mode(crosscheck)  # a bad mode fails before the run, not after
    problem = resolve(scenario)  # the scenario's one conversion; every block below shares it
    scenario = problem.scenario
    diagram, handles = build_diagram(problem, meshcat=meshcat, controller=controller)
    simulator = make_simulator(diagram, problem)  # with the accuracy the witness needs
    root = simulator.get_mutable_context()
    monitor = _RunMonitor(diagram, handles, scenario, progress, max_wall_time)
    integrator = simulator.get_mutable_integrator()
    monitor.set_integrator(integrator)
    simulator.set_monitor(monitor)

    start = time.perf_counter()
    monitor.start_clock()
    try:
        simulator.Initialize()
        while monitor.outcome is None:
            simulator.AdvanceTo(scenario.simulation.duration)
            if monitor.rejected is None:
                break
            t_good, x_good, _ = monitor.rejected
            monitor.rejected = None
            # Initialize resets the statistics: keep the branch's
            monitor.earlier_steps += simulator.get_num_steps_taken()
            monitor.earlier_evaluations += integrator.get_num_derivative_evaluations()
            root.SetTime(t_good)
            root.SetContinuousState(x_good)
            simulator.Initialize(InitializeParams(suppress_initialization_events=True))
    except KeyboardInterrupt:
        monitor.outcome, monitor.message = "interrupted", (
            f"interrupted by the user at t = {root.get_time():.1f} s"
        )
    except RuntimeError as error:
        if not is_integrator_failure(error):
            monitor.end_progress()
            raise  # not the integrator: the caller sees the original error
        monitor.outcome = "integrator_failure"
        monitor.message = f"integrator failure at t = {root.get_time():.3f} s: " + " ".join(
            str(error).split()
        )
    wall = time.perf_counter() - start
    monitor.end_progress()
    if monitor.outcome is None:
        monitor.outcome = "time_limit"
        monitor.message = f"time limit {scenario.simulation.duration:g} s reached"

    result = _collect(diagram, handles, simulator, scenario, scenario_name)
    result.summary = _summarise(result, handles, simulator, monitor, wall)
    if monitor.lyapunov_available and has_lbcs_interface(handles.controller):
        diagnosis.summarise_stall(result, handles.params)  # stall_kind, _forces, _dominant (E16)
    else:  # the E16 diagnosis is of LbCS's L; a stall without it is a rest of the motion
        result.summary.update(dict.fromkeys(diagnosis.STALL_FIELDS))
        if monitor.stall_at_rest:
            result.summary["stall_kind"] = STALL_AT_REST
    if mode != "off":
        try:
            _add_crosscheck(result, mode, problem)
        except KeyboardInterrupt:  # the run itself is complete: keep it, say what is missing
            result.summary["distance_crosscheck_ok"] = None
            result.summary["message"] += "; distance cross-check skipped (interrupted)"
    return result


#: The cross-check's modes for :func:`simulate`; True means the first.
CROSSCHECK_MODES = ("closest", "full", "off")


def _crosscheck_mode(crosscheck) -> str:
    if crosscheck is True:
        return CROSSCHECK_MODES[0]
    if crosscheck is False or crosscheck is None:
        return "off"
    if crosscheck not in CROSSCHECK_MODES:
        raise ValueError(
            f"crosscheck must be one of {', '.join(CROSSCHECK_MODES)}, got {crosscheck!r}"
        )
    return crosscheck


def _add_crosscheck(result: SimulationResult, mode: str = "closest", problem=None) -> None:
    """Drake's distance queries against ours along the logs, into the summary (item 4)."""
    from lbcs_drake.run.crosscheck import crosscheck_result

    report = crosscheck_result(result, mode=mode, problem=problem)
    result.summary.update(report.summary_fields())
    if not report.ok:
        result.summary["message"] += "; " + report.message()


def _collect(diagram, handles, simulator, scenario, scenario_name) -> SimulationResult:
    """The logs, with the final instant appended when the last log is older.

    A controller without an output the result holds gets it filled in: ``lyapunov`` (and
    dL/dt, dissipation) NaN, ``phase`` 1, ``mode`` None, ``clearance`` evaluated at every
    logged state by the minimum-distance technique (:class:`_StateEvaluator`).
    """
    root = simulator.get_context()
    logs = {name: logger.FindLog(root) for name, logger in handles.loggers.items()}
    times = logs["state"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    kept = _final_branch(times)  # without the samples of rejected steps (ERRATA E21)
    if not kept.all():
        times = times[kept]
        data = {name: values[kept] for name, values in data.items()}
    t_final = root.get_time()
    if len(times) == 0 or times[-1] < t_final:
        controller_context = handles.controller.GetMyContextFromRoot(root)
        plant_context = handles.plant.GetMyContextFromRoot(root)
        final = {"state": plant_context.get_continuous_state_vector().CopyToVector()}
        for name in data:
            if name != "state":
                final[name] = handles.controller.GetOutputPort(name).Eval(controller_context)
        times = np.append(times, t_final)
        data = {name: np.vstack([data[name], np.atleast_2d(final[name])]) for name in data}
    robot = handles.plant.robot
    states = data["state"]
    samples = len(states)
    if "lyapunov" not in data:
        data["lyapunov"] = np.full((samples, 3), np.nan)
    if "phase" not in data:
        data["phase"] = np.ones((samples, 1))
    if "clearance" not in data:
        evaluate = _StateEvaluator(handles.params)
        data["clearance"] = np.array(
            [evaluate(x).clearance for x in states]
        ).reshape(samples, handles.params.num_obstacles)
    extra = {name: data[name] for name in OPTIONAL_SIGNALS if name in data}
    return SimulationResult(
        scenario=scenario,
        scenario_name=scenario_name,
        time=np.asarray(times),
        state=states,
        control=data["control"],
        lyapunov=data["lyapunov"][:, 0],
        lyapunov_rate=data["lyapunov"][:, 1],
        dissipation=data["lyapunov"][:, 2],
        end_effector=end_effector_trajectory(states, robot),
        clearance=data["clearance"],
        phase=data["phase"][:, 0],
        summary={},
        mode=data.get("mode"),
        extra=extra,
    )


def _final_branch(times) -> np.ndarray:
    """Which samples of a log belong to the run's final branch: a restart after a rejected
    step (ERRATA E21) logs again from an earlier time, and every sample not older than a
    later one was logged on a branch that was abandoned."""
    times = np.asarray(times)
    if len(times) == 0:
        return np.ones(0, dtype=bool)
    later = np.minimum.accumulate(times[::-1])[::-1]  # the earliest time from each sample on
    kept = np.ones(len(times), dtype=bool)
    kept[:-1] = times[:-1] < later[1:]
    return kept


def _segments(result: SimulationResult) -> np.ndarray:
    """A label per sample that changes at every switch of the L in force: the phase and the
    controller's segment (the latched switch, every escape start and return)."""
    segment = result.mode[:, 2] if result.mode is not None else np.zeros_like(result.phase)
    return result.phase * 1e6 + segment


def _max_rise_within_phase(lyapunov, phase) -> float:
    """The largest rise of L between consecutive samples of the same phase or segment label
    (0 if none)."""
    same = phase[1:] == phase[:-1]
    rises = np.diff(lyapunov)[same]
    return float(max(0.0, rises.max())) if rises.size else 0.0


def _identity_error(rate, dissipation) -> float:
    """max |dL/dt − dissipation| / max(1, max |dissipation|)."""
    if rate.size == 0:
        return 0.0
    scale = max(1.0, float(np.abs(dissipation).max()))
    return float(np.abs(rate - dissipation).max() / scale)


def _identity_error_by_mode(result: SimulationResult) -> dict:
    """The identity error over the samples of the nominal mode and of escapes."""
    escaping = (result.mode[:, 0] > 0) if result.mode is not None else np.zeros(len(result.time), bool)
    errors = {"nominal": _identity_error(result.lyapunov_rate[~escaping],
                                         result.dissipation[~escaping])}
    if escaping.any():
        errors["escape"] = _identity_error(result.lyapunov_rate[escaping],
                                           result.dissipation[escaping])
    return errors


def _finite_or_none(value):
    value = float(value)
    return value if math.isfinite(value) else None


def path_length(points) -> float:
    """The length of the polyline through the points (T, k) [ft]."""
    points = np.asarray(points, float)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def controller_name(controller) -> str:
    """The summary's ``controller``: ``lbcs``, ``cbf_qp``, or a user system's class name."""
    if has_lbcs_interface(controller):
        return "lbcs"
    if all(controller.HasOutputPort(name) for name in OPTIONAL_SIGNALS) and hasattr(
        controller, "step_counts"
    ):
        return "cbf_qp"
    return type(controller).__name__


def _summarise(result: SimulationResult, handles, simulator, monitor, wall) -> dict:
    params = handles.params
    root = simulator.get_context()
    x = result.state[-1]
    logged_clearance = (
        result.clearance.min(axis=0) if result.clearance.size else np.zeros(0)
    )
    by_obstacle = np.minimum(monitor.min_clearance, logged_clearance)
    controller = handles.controller
    controller_context = controller.GetMyContextFromRoot(root)
    lbcs = has_lbcs_interface(controller)
    entered = np.any(result.phase == 2)
    if lbcs:
        switch_time, before, after = controller.switch_record(controller_context)
        escape_status = controller.escape_status(controller_context)
        escape_log = controller.escape_log(controller_context)
        # the damping boost (ERRATA E20); a controller of the LbCS interface may lack it
        damping_log = getattr(controller, "damping_log", lambda context: [])(controller_context)
        if params.two_step != "latched" and entered:
            switch_time = result.time[np.argmax(result.phase == 2)]  # first logged entry into the disc
    else:
        switch_time, before, after = math.nan, math.nan, math.nan
        if hasattr(controller, "switch_time"):  # the CBF-QP baseline latches its phase too
            switch_time = controller.switch_time(controller_context)
        if not math.isfinite(switch_time) and entered:
            switch_time = result.time[np.argmax(result.phase == 2)]  # first logged phase 2
        escape_status, escape_log, damping_log = {"escapes": 0}, [], []
    phases = sorted({int(p) for p in result.phase})
    integrator = simulator.get_integrator()
    converged = monitor.outcome == "converged"
    summary = {
        "scenario": result.scenario_name,
        "two_step": params.two_step,
        "outcome": monitor.outcome,
        "message": monitor.message,
        "final_time": float(result.time[-1]),
        "time_to_converge": float(monitor.converged_time) if converged else None,
        "platform_error": float(np.linalg.norm(x[:2] - params.pseudo_target)),
        "end_effector_error": float(np.linalg.norm(result.end_effector[-1] - params.target)),
        "min_clearance": _finite_or_none(by_obstacle.min()) if by_obstacle.size else None,
        "min_clearance_by_obstacle": [float(c) for c in by_obstacle],
        "min_workspace_margin": _finite_or_none(monitor.min_workspace_margin),
        "min_joint_margin": _finite_or_none(monitor.min_joint_margin),
        "max_speed_ratio": float(monitor.max_speed_ratio),
    }
    if monitor.lyapunov_available:
        summary.update({
            "lyapunov_initial": float(result.lyapunov[0]),
            "lyapunov_final": float(result.lyapunov[-1]),
            "lyapunov_max_rise": _max_rise_within_phase(result.lyapunov, _segments(result)),
            "lyapunov_identity_error": _identity_error(result.lyapunov_rate, result.dissipation),
            "lyapunov_identity_error_by_phase": {
                str(p): _identity_error(
                    result.lyapunov_rate[result.phase == p], result.dissipation[result.phase == p]
                )
                for p in phases
            },
            "lyapunov_identity_error_by_mode": _identity_error_by_mode(result),
            # the least time law (13) needs to shed L(0) in one mode (ERRATA E19)
            "lyapunov_drain_time": (
                params.drain_time(result.lyapunov[0]) if lbcs else None
            ),
        })
        drain = summary["lyapunov_drain_time"]
        if (drain is not None and monitor.outcome in LIMIT_OUTCOMES
                and drain > ENERGETIC_START_TIME):  # the start's warning, repeated
            summary["message"] += (
                f"; L(0) = {result.lyapunov[0]:.4g} takes at least {drain:.3g} s to shed: law "
                f"(13) dissipates at most {params.max_dissipation:.4g} per second (ERRATA E19)"
            )
    else:
        summary.update(dict.fromkeys(LYAPUNOV_FIELDS))
    evaluations = int(integrator.get_num_derivative_evaluations()) + monitor.earlier_evaluations
    summary.update({
        "switch_time": _finite_or_none(switch_time),
        "lyapunov_jump": _finite_or_none(after - before),
        "steps": int(simulator.get_num_steps_taken()) + monitor.earlier_steps,
        "rejected_steps": int(monitor.rejections),
        "derivative_evaluations": evaluations,
        "wall_time_s": float(wall),
        "realtime_factor": float(result.time[-1] / wall) if wall > 0 else None,
        "escapes": int(escape_status["escapes"]),
        "escape_log": escape_log,
        "damping_boosts": sum(r["kind"] == "enter" for r in damping_log),
        "damping_log": damping_log,
        "controller": controller_name(controller),
        "lyapunov_available": bool(monitor.lyapunov_available),
        "platform_path_length": path_length(result.state[:, :2]),
        "end_effector_path_length": path_length(result.end_effector),
        "wall_us_per_derivative_evaluation": (
            1e6 * float(wall) / evaluations if evaluations else None
        ),
    })
    summary.update(dict.fromkeys(QP_FIELDS))  # every summary has the same fields
    if "qp_fallbacks" in result.extra:
        summary["qp_fallbacks"] = int(result.extra["qp_fallbacks"][-1, 0])
        summary["qp_failed_samples"] = int(np.count_nonzero(result.extra["qp_status"][:, 0]))
        stats = getattr(controller, "statistics", None)
        if stats and stats.get("evaluations"):
            summary["qp_evaluations"] = int(stats["evaluations"])
            summary["qp_fallback_evaluations"] = int(stats["fallbacks"])
            summary["qp_us_per_evaluation"] = 1e6 * stats["seconds"] / stats["evaluations"]
    return summary
