"""The run's monitor: what Drake's Simulator calls after every step (``Simulator.set_monitor``).

One small class per check, each with one method called per step; :class:`RunMonitor`
composes them and calls them in a fixed order, ending the run with the first outcome one of
them finds (the outcomes are listed in :mod:`lbcs_drake.run.simulate`):

=====================  ===================================================================
:class:`Extrema`       the running minima of the clearances and margins, the largest speed
                       ratio (the summary's ``min_*`` and ``max_speed_ratio``)
:class:`StepRejection` a step that ends across a bounded barrier is redone (ERRATA E21)
:class:`MinimumStep`   the smallest step, where no barrier is in reach of it (ERRATA E7)
:class:`Convergence`   both errors and every speed below the tolerance
:class:`LyapunovStall` L has not fallen for ``stall_time`` within one mode segment (E12)
:class:`RestStall`     without L: at rest for ``stall_time`` and the errors not falling
:class:`WallClock`     the run's wall-time limit
:class:`ProgressLine`  the progress line on stderr (:class:`TickingProgressLine` on a terminal)
=====================  ===================================================================

The checks run once per step of the integrator, so they are written for it: Python floats
read one by one rather than NumPy temporaries, and no allocation on a step that ends nothing.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.escape import STALL_RELATIVE_FALL  # ERRATA E12; the escape's check shares it
from lbcs_drake.model.kinematics import CORNER_NAMES, StateIndex

_DID_NOTHING = EventStatus.DidNothing()

#: The shortest step that ``simulation.reject_crossing_steps`` redoes (ERRATA E21): a
#: rejected step restarts with a maximum step of half its length, so a crossing
#: that a step this short still makes ends the run ``constraint_violated`` [s].
MIN_REJECTED_STEP = 1e-10
#: The maximum step after a rejection, as a fraction of the rejected step; it doubles at
#: every accepted step until it is the integrator's own maximum again.
REJECTED_STEP_FRACTION = 0.5

_LBCS_METHODS = ("cached_evaluation", "evaluation", "phase", "mode", "switch_record",
                 "escape_status", "escape_log")


def has_lbcs_interface(controller) -> bool:
    """Whether a controller is the LbCS controller (or has its whole Python interface: the
    cached evaluation, the latched switch's record, the mode and the escape's status)."""
    return all(hasattr(controller, name) for name in _LBCS_METHODS)


def unbounded_note(name: str, params) -> str:
    """For a violated avoidance function that L carries no barrier for — a left corner's H
    with ``bound_all_corners: false`` (ERRATA E5) — a clause saying so; else ""."""
    unbounded = tuple(f"H ({corner} corner" for corner in CORNER_NAMES[2:])
    if not params.bound_all_corners and name.startswith(unbounded):
        return ("; L carries no barrier for it (workspace.bound_all_corners: false, ERRATA E5), "
                "so law (13) does not keep it positive")
    return ""


def left_domain_message(t: float, full, params, note: str = "") -> str:
    """The message of a run that left the domain D: the smallest avoidance function of the
    evaluation ``full`` (a :class:`potentials.Evaluation`), and why L did not bound it."""
    name, value = potentials.worst_constraint(full, params)
    return (f"left the domain D at t = {t:.3f} s: {name} = {value:.3g} ≤ 0"
            + unbounded_note(name, params) + note)


def escape_note(status: dict) -> str:
    """Why the escape did not leave a stall, from the controller's ``escape_status``, for the
    message ("" without an escape)."""
    if not status["enabled"]:
        return ""
    count, cap = status["escapes"], status["max_escapes"]
    if count >= cap:
        return f"; the escape cap was reached ({count} of max_escapes {cap})"
    if status["refusal"]:
        return f"; not escaped: {status['refusal']} ({count} escapes so far)"
    return f"; {count} escapes so far"


def largest_speed(x, omega: slice) -> float:
    """max(|v|, |ϖ|, |ωi|) of a state (an array or a list); ``omega`` the slice of the ωi."""
    return max(abs(x[3]), abs(x[4]), max(map(abs, x[omega])))


class StateEvaluator:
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


class Extrema:
    """The running minima of the clearances (per obstacle) and of the workspace and joint
    margins, and the largest ratio of a speed to its limit, over every step's end."""

    def __init__(self, params):
        self.min_clearance = np.full(params.num_obstacles, np.inf)
        self.min_workspace_margin = math.inf
        self.min_joint_margin = math.inf
        self.max_speed_ratio = 0.0
        self._speed_ratio = potentials.SpeedRatio(params)

    def track(self, x, ev) -> None:
        """One step's end: ``x`` the state (a list of its floats, or an array), ``ev`` its
        evaluation."""
        np.minimum(self.min_clearance, ev.clearance, out=self.min_clearance)
        self.min_workspace_margin = min(self.min_workspace_margin, ev.min_workspace_margin)
        self.min_joint_margin = min(self.min_joint_margin, ev.min_joint_margin)
        ratio = self._speed_ratio(x)
        if ratio > self.max_speed_ratio:
            self.max_speed_ratio = float(ratio)


def _distance(position, point) -> float:
    """The distance [ft] of the platform centre (x0, y0), read from ``position`` (a state, or
    its first two entries), to ``point`` (x, y)."""
    return math.hypot(position[0] - point[0], position[1] - point[1])


class Convergence:
    """Arrival: the platform within ``tolerance`` of e0, the end-effector within it of ea, and
    every speed below it."""

    def __init__(self, params, tolerance):
        self.tolerance = tolerance
        self.time = None  # when it converged
        self._e0 = (float(params.pseudo_target[0]), float(params.pseudo_target[1]))
        self._omega = StateIndex(params.n).omega

    def platform_error(self, x) -> float:
        """‖(x0, y0) − e0‖ [ft], e0 the pseudo-target (not a waypoint or a landmark)."""
        return _distance(x, self._e0)

    def reached(self, x, ev) -> bool:
        tol = self.tolerance
        return (
            self.platform_error(x) < tol
            and ev.end_effector_error < tol
            and largest_speed(x, self._omega) < tol
        )

    def arrive(self, t, x, ev) -> str:
        """Records the time of arrival and returns the message; ``x`` the state's array."""
        self.time = t
        return (f"converged at t = {t:.1f} s: platform error {self.platform_error(x):.3g} ft, "
                f"end-effector error {ev.end_effector_error:.3g} ft")


class _Window:
    """Samples (t, value, work) of one segment, the oldest the newest one at least
    ``stall_time`` old; a new segment starts it afresh."""

    def __init__(self, stall_time):
        self.stall_time = stall_time
        self.segment = None
        self._samples = collections.deque()

    def enter(self, segment) -> bool:
        """Whether ``segment`` starts a new window (it differs from the last one's)."""
        if segment != self.segment:
            self._samples.clear()
            self.segment = segment
            return True
        return False

    def clear(self) -> None:
        self._samples.clear()

    def slide(self, t, value, work) -> tuple:
        """Appends (t, value, work) and drops the samples older than the newest one at least
        ``stall_time`` old; returns the window's start."""
        samples = self._samples
        samples.append((t, value, work))
        while len(samples) >= 2 and samples[1][0] <= t - self.stall_time:
            samples.popleft()
        return samples[0]


class LyapunovStall:
    """ERRATA E12: L has not fallen (nor energy been dissipated) for ``stall_time`` seconds
    within one segment = (phase, segment): the window restarts at a switch. With the
    ``pseudo_target`` e0 (x, y), a stall's message gives the platform's distance to it, read
    from the ``position`` the check is given, beside the distance to the e0 of the L in force
    where that is another point (a waypoint of the route)."""

    def __init__(self, stall_time, pseudo_target=None):
        self._window = _Window(stall_time)
        self._e0 = None if pseudo_target is None else (float(pseudo_target[0]),
                                                       float(pseudo_target[1]))
        self._dissipated = 0.0  # ∫ −dissipation dt within the segment
        self._last = None  # (t, dissipation) of the previous step

    def check(self, t, lyapunov, dissipation, ev, segment, held: bool = False,
              position=None) -> str:
        """The stall's message, or "". With ``held`` (the escape's own check found a stall
        with the platform held that it cannot leave, ERRATA E16) the dissipated energy is not
        asked for: speeds chattering across a kink of the minimum distance (ERRATA E7)
        dissipate without moving the robot. ``position``: the state, or its (x0, y0), for the
        distance to the pseudo-target (read only when the message is made)."""
        if self._window.enter(segment):
            self._dissipated = 0.0
            self._last = None
        if self._last is not None:
            t0, d0 = self._last
            self._dissipated += -0.5 * (d0 + dissipation) * (t - t0)
        self._last = (t, dissipation)
        t_start, L_start, dissipated_start = self._window.slide(t, lyapunov, self._dissipated)
        if t - t_start < self._window.stall_time or L_start <= 0.0:
            return ""
        fall = L_start - lyapunov
        work = self._dissipated - dissipated_start
        if (fall if held else max(fall, work)) < STALL_RELATIVE_FALL * L_start:
            platform_error = None
            if self._e0 is not None and position is not None:
                platform_error = _distance(position, self._e0)
            return (
                f"stalled at t = {t:.1f} s: L = {lyapunov:.4g} fell by {fall:.3g} "
                f"({100 * fall / L_start:.3g} %) over the last {t - t_start:.1f} s; platform "
                f"{_platform_distances(ev.pseudo_target_distance, platform_error)}, "
                f"end-effector {ev.end_effector_error:.3g} ft from the target"
            )
        return ""


def _platform_distances(in_force: float, platform_error: float | None) -> str:
    """The platform's distance to the pseudo-target, and to the e0 of the L in force where
    that is another point."""
    if platform_error is None or abs(platform_error - in_force) <= 1e-6:
        return f"{in_force:.3g} ft from the pseudo-target"
    return (f"{platform_error:.3g} ft from the pseudo-target ({in_force:.3g} ft from the e0 of "
            f"the L in force)")


class RestStall:
    """The stall of a controller without L: for ``stall_time`` seconds of one phase every
    speed stayed below ``tolerance`` and the sum of the platform and end-effector errors fell
    by less than 0.1 % (the share of ERRATA E12's check)."""

    def __init__(self, stall_time, tolerance, omega: slice):
        self._window = _Window(stall_time)
        self._tolerance = tolerance
        self._omega = omega
        self._rest_since = None  # since when every speed is below the tolerance

    def check(self, t, x, ev, phase) -> str:
        """The stall's message, or ""."""
        if self._window.enter((phase, 0.0)):
            self._rest_since = None
        if largest_speed(x, self._omega) >= self._tolerance:
            self._rest_since = None
            self._window.clear()
            return ""
        if self._rest_since is None:
            self._rest_since = t
        error = ev.pseudo_target_distance + ev.end_effector_error
        t_start, error_start, _ = self._window.slide(t, error, 0.0)
        stall_time = self._window.stall_time
        if t - t_start < stall_time or t - self._rest_since < stall_time:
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


class WallClock:
    """The run's wall-time limit [s] (None or 0: none), from :meth:`start` on."""

    def __init__(self, limit):
        self.limit = limit
        self._deadline = math.inf

    def start(self) -> None:
        if self.limit:
            self._deadline = time.perf_counter() + self.limit

    def expired(self) -> bool:
        return time.perf_counter() > self._deadline

    def message(self, t) -> str:
        return f"wall-time limit {self.limit:g} s reached at t = {t:.1f} s"


class MinimumStep:
    """``simulation.minimum_step_size`` h, where it is safe (ERRATA E7): at a kink of the
    minimum distance law (13) switches and an error-controlled integrator shrinks its steps
    without end; h stops that, but a forced step of h must not carry the state across a
    barrier. So the next step may be forced to h only if at this state (i) for every speed
    s with limit s_max and acceleration a, |a| h is below half the headroom s_max − |s|,
    and (ii) the smallest avoidance function of every bounded family, falling at its rate
    over the last step, would lose less than a quarter of its value in h."""

    def __init__(self, h: float, params):
        """``params``: the robot's :class:`LbcsParameters`, or a team's, one per robot (whose
        speeds :meth:`update_values` then reads robot after robot)."""
        self.h = h  # 0: off
        team = isinstance(params, (list, tuple))
        self._omega = None if team else StateIndex(params.n).omega
        self._speed_limits = [limit for P in (params if team else [params])
                              for limit in P.speed_limits.tolist()]
        self._on = False
        self._integrator = None
        self._last_margins = None  # (t, barrier margins) at the last step

    def set_integrator(self, integrator) -> None:
        self._integrator = integrator
        if self.h:
            integrator.set_throw_on_minimum_step_size_violation(False)

    def update(self, t, x, ev) -> None:
        """After a step inside D: forces the next step to h or frees it. ``x`` a list of the
        state's floats, ``ev`` its evaluation."""
        self.update_values(t, x[3:5] + x[self._omega], ev.control.tolist(),
                           ev.barrier_margins.tolist())

    def update_values(self, t, speeds, controls, margins) -> None:
        """:meth:`update` from lists of floats: the speeds (v, ϖ, ω0..ωn of each robot),
        their accelerations (the controls) and the smallest avoidance function of each
        bounded family (inf: an empty family)."""
        h = self.h
        last, self._last_margins = self._last_margins, (t, margins)
        safe = last is not None and t > last[0]
        if safe:
            for a, s, limit in zip(controls, speeds, self._speed_limits, strict=True):
                if not abs(a) * h < 0.5 * (limit - abs(s)):
                    safe = False
                    break
        if safe:
            dt = t - last[0]
            for margin, before in zip(margins, last[1]):  # an empty family's margin is inf
                if math.isfinite(margin) and not -((margin - before) / dt) * h < 0.25 * margin:
                    safe = False
                    break
        if safe != self._on:
            self._integrator.set_requested_minimum_step_size(h if safe else 0.0)
            self._on = safe

    def release(self) -> None:
        """At a rejected step: the next step is free, and the rates start afresh."""
        if self._on:
            self._integrator.set_requested_minimum_step_size(0.0)
            self._on = False
        self._last_margins = None


class StepRejection:
    """ERRATA E21: a step that ends outside D across a barrier L bounds is redone from its
    start (the last step that ended inside D) with a maximum step of
    :data:`REJECTED_STEP_FRACTION` of its length, which doubles back at every accepted step.

    ``plant_state_is_all``: the plant's state is the whole continuous state (no other system
    has one), so the restart keeps the plant's."""

    def __init__(self, params, enabled: bool, plant_state_is_all: bool = True):
        self.enabled = enabled
        self.plant_state_is_all = plant_state_is_all
        self.rejected = None  # (t, continuous state, t of the rejected step's end), or None
        self.rejections = 0
        self._params = params
        self._integrator = None
        self._good = None  # (t, continuous state) at the last step that ended inside D
        self._step_cap = math.inf  # the maximum step while recovering from a rejection
        self._default_max_step = math.inf

    def set_integrator(self, integrator) -> None:
        self._integrator = integrator
        if self.enabled:  # the maximum a rejection's cap grows back to
            self._default_max_step = integrator.get_maximum_step_size()

    @property
    def last_good(self):
        """(t, continuous state) at the last step that ended inside D, or None."""
        return self._good

    def verdict(self, t, full) -> tuple[bool, str]:
        """For a step that ended outside D: whether to redo it, and else the message's note.

        It is redone when the rejection is on, the step started inside D, it crossed an
        avoidance function L carries a barrier for, and it is at least MIN_REJECTED_STEP long;
        a shorter one that crossed such a function is noted."""
        if not self.enabled or self._good is None:
            return False, ""
        name, _ = potentials.worst_constraint(full, self._params)
        if unbounded_note(name, self._params):
            return False, ""  # the scheme's own outcome (E5), which the message explains
        step = t - self._good[0]
        if step >= MIN_REJECTED_STEP:
            return True, ""
        return False, f"; a step of {step:.2g} s crossed it after {self.rejections} rejected steps"

    def accept(self, t, root_context, x) -> None:
        """Remembers the step's end as the restart of a rejection; lets the cap grow back
        (not at the restart itself, where ``Initialize`` calls the monitor again). ``x``: the
        plant's state (a copy), which is the whole continuous state when no other system has
        one."""
        restart = self._good is not None and t <= self._good[0]
        if not self.plant_state_is_all:
            x = root_context.get_continuous_state_vector().CopyToVector()
        self._good = (t, x)
        if self._step_cap < self._default_max_step and not restart:
            self._step_cap = min(2.0 * self._step_cap, self._default_max_step)
            self._integrator.set_maximum_step_size(self._step_cap)

    def reject(self, t) -> None:
        """The step ending at t is redone: :attr:`rejected` says from where, and the
        integrator's maximum step is cut to a fraction of the step."""
        self.rejected = (*self._good, t)
        self.rejections += 1
        self._step_cap = REJECTED_STEP_FRACTION * (t - self._good[0])
        self._integrator.set_maximum_step_size(self._step_cap)
        if not self._integrator.get_fixed_step_mode():  # its first step must fit the cap
            self._integrator.request_initial_step_size_target(self._step_cap)


class ProgressLine:
    """The simulated time on stderr: rewritten in place on a terminal, a line per tenth of
    the run otherwise."""

    def __init__(self, duration, enabled: bool):
        self.enabled = enabled
        self._duration = duration
        self._tty = enabled and sys.stderr.isatty()
        self._last_print = -math.inf
        self._next_line = 0.0

    def update(self, t) -> None:
        if not self.enabled:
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

    def end(self) -> None:
        if self._tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


#: Wall time between redraws of the progress line on a terminal [s].
PROGRESS_TICK = 0.25


class TickingProgressLine:
    """The progress line on a terminal, redrawn in place every :data:`PROGRESS_TICK` of wall
    time by a thread while the run advances, with the wall time beside the simulated one: it
    moves even while one step or event takes long (an escape's landmark search, a crawl
    against a barrier). :func:`progress_line` gives it when stderr is a terminal (the same
    ``enabled``, ``update(t)`` and ``end()`` as :class:`ProgressLine`, which stays off one:
    a line per tenth of the run).

    Args:
        duration: the run's duration [s].
        stream: where to draw (default: ``sys.stderr`` when the first time arrives).
        tick: seconds between redraws (default :data:`PROGRESS_TICK`).
    """

    def __init__(self, duration, stream=None, tick: float = PROGRESS_TICK):
        self.enabled = True
        self._duration = duration
        self._stream = stream
        self._tick = tick
        self._t = 0.0
        self._started = None  # the wall clock at the first time (the end of Initialize)
        self._done = threading.Event()
        self._thread = None

    def update(self, t) -> None:
        """The simulated time [s] of the step just taken (the monitor's call): kept for the
        next redraw; the first call draws and starts the redraws."""
        self._t = t
        if self._thread is None:
            self._stream = self._stream or sys.stderr
            self._started = time.monotonic()
            self._draw()
            self._thread = threading.Thread(target=self._redraw, name="progress line",
                                            daemon=True)
            self._thread.start()

    def end(self) -> None:
        """The last redraw and the end of the line; the redraws stop."""
        if self._thread is None:
            return
        self._done.set()
        self._thread.join()
        self._draw()
        self._stream.write("\n")
        self._stream.flush()

    def _redraw(self) -> None:
        while not self._done.wait(self._tick):
            self._draw()

    def _draw(self) -> None:
        wall = time.monotonic() - self._started
        self._stream.write(f"\r  t = {self._t:7.1f} / {self._duration:g} s   {wall:4.0f} s wall")
        self._stream.flush()



def progress_line(duration, enabled: bool):
    """The run's progress line: :class:`TickingProgressLine` when enabled on a terminal,
    else :class:`ProgressLine`."""
    if enabled and sys.stderr.isatty():
        return TickingProgressLine(duration)
    return ProgressLine(duration, enabled)


def _segment_reader(controller):
    """``context -> ((phase, segment), whether the escape gave up)`` for a controller with
    the LbCS interface: its own ``segment_state``, else built from what it has."""
    segment_state = getattr(controller, "segment_state", None)
    if segment_state is not None:
        return segment_state
    segment = getattr(controller, "segment", None) or (
        lambda context: (controller.phase(context), float(controller.mode(context)[2])))
    gave_up = getattr(controller, "escape_gave_up", None) or (lambda context: False)
    return lambda context: (segment(context), gave_up(context))


class RunMonitor:
    """Watches every step: the checks above, in order, and the first outcome.

    With the LbCS controller (:func:`has_lbcs_interface`) it reads the controller's cached
    evaluation once per step. With any other controller it evaluates the avoidance functions
    at the state itself (:class:`StateEvaluator`); it reads L from a ``lyapunov`` output
    when the controller has one, and otherwise detects a stall from the motion
    (:class:`RestStall`). The step rejection and the minimum step are LbCS only.

    Args:
        diagram: the built diagram (``build_diagram``).
        handles: its ``DiagramHandles``.
        problem: the run's resolved scenario (``model.problem.Problem``).
        progress: print the progress line.
        max_wall_time: the wall-time limit [s]; None or 0: none.
    """

    def __init__(self, diagram, handles, problem, progress: bool = False, max_wall_time=None):
        params, run, controller = handles.params, problem.run, handles.controller
        self._diagram = diagram
        self._plant, self._controller, self._params = handles.plant, controller, params
        self._state_port = self._plant.GetOutputPort("state")
        self._root = self._plant_context = self._controller_context = None
        self._lbcs = lbcs = has_lbcs_interface(controller)
        port = controller.GetOutputPort
        has = controller.HasOutputPort
        self._lyapunov_port = None if lbcs or not has("lyapunov") else port("lyapunov")
        self._phase_port = None if lbcs or not has("phase") else port("phase")
        #: whether the run has an L: the LbCS controller, or a ``lyapunov`` output
        self.lyapunov_available = lbcs or self._lyapunov_port is not None
        self.outcome, self.message = None, ""
        self.stall_at_rest = False  # the stall was detected from the motion (no L)
        self.earlier_steps = self.earlier_evaluations = 0  # of the branches before a restart
        omega = StateIndex(params.n).omega
        self.extrema = Extrema(params)
        self.convergence = Convergence(params, run.convergence_tolerance)
        self.rejection = StepRejection(
            params, bool(run.reject_crossing_steps) and lbcs,
            diagram.num_continuous_states() == self._plant.num_continuous_states())
        self.minimum_step = MinimumStep(float(run.minimum_step_size) if lbcs else 0.0, params)
        self.stall = LyapunovStall(run.stall_time, params.pseudo_target)
        self.rest = RestStall(run.stall_time, run.convergence_tolerance, omega)
        self.clock = WallClock(max_wall_time)
        self.progress = progress_line(run.duration, progress)
        self._evaluator = None if lbcs else StateEvaluator(params)
        self._segment_state = _segment_reader(controller) if lbcs else None
        self._step = self._lbcs_step if lbcs else self._other_step

    def set_integrator(self, integrator) -> None:
        """The integrator whose steps the minimum step and the rejection set."""
        self.minimum_step.set_integrator(integrator)
        self.rejection.set_integrator(integrator)

    def start_clock(self) -> None:
        """Starts the wall-time limit (just before the run)."""
        self.clock.start()

    def end_progress(self) -> None:
        self.progress.end()

    def __call__(self, root_context):
        t = root_context.get_time()
        if root_context is not self._root:  # the subcontexts, looked up once per root
            self._plant_context = self._plant.GetMyContextFromRoot(root_context)
            self._controller_context = self._controller.GetMyContextFromRoot(root_context)
            self._root = root_context
        x = self._state_port.Eval(self._plant_context)
        xs = x.tolist()  # Python floats: cheaper to read one by one than NumPy's scalars
        if self.progress.enabled:
            self.progress.update(t)
        # the sum is finite when every element is (and, for states this size, only then)
        if not math.isfinite(sum(xs)) and not np.all(np.isfinite(x)):
            return self._finish("constraint_violated", f"non-finite state at t = {t:.3f} s")
        return self._step(t, root_context, self._controller_context, x, xs)

    def _lbcs_step(self, t, root_context, controller_context, x, xs):
        """A step with the LbCS controller, from its cached evaluation."""
        ev = self._controller.cached_evaluation(controller_context)  # read once per step
        lyapunov = ev.lyapunov
        if not ev.in_domain or not math.isfinite(lyapunov):
            return self._outside(t, controller_context, xs, ev)
        self.extrema.track(xs, ev)
        if self.rejection.enabled:
            self.rejection.accept(t, root_context, x)
        if self.minimum_step.h:
            self.minimum_step.update(t, xs, ev)
        if self.convergence.reached(xs, ev):
            return self._finish("converged", self.convergence.arrive(t, x, ev))
        segment, gave_up = self._segment_state(controller_context)
        stall = self.stall.check(t, lyapunov, ev.dissipation, ev, segment, gave_up, xs)
        if stall:
            status = self._controller.escape_status(controller_context)
            return self._finish("stalled", stall + escape_note(status))
        if self.clock.expired():
            return self._finish("wall_time_limit", self.clock.message(t))
        return _DID_NOTHING

    def _outside(self, t, controller_context, xs, ev):
        """A step of the LbCS controller that ended outside D: redone, or the run's end."""
        full = self._controller.evaluation(controller_context)
        redo, note = self.rejection.verdict(t, full)
        if redo:
            self.rejection.reject(t)
            self.minimum_step.release()
            return EventStatus.ReachedTermination(self._diagram, "step rejected")
        self.extrema.track(xs, ev)
        return self._finish("constraint_violated",
                            left_domain_message(t, full, self._params, note))

    def _other_step(self, t, root_context, controller_context, x, xs):
        """A step of a run with a controller other than LbCS."""
        ev = self._evaluator(x)
        self.extrema.track(x, ev)
        if not ev.in_domain:
            full = potentials.evaluate(x, self._params, 1)
            return self._finish("constraint_violated", left_domain_message(t, full, self._params))
        if self.convergence.reached(x, ev):
            return self._finish("converged", self.convergence.arrive(t, x, ev))
        phase = 1 if self._phase_port is None else int(self._phase_port.Eval(controller_context)[0])
        if self._lyapunov_port is not None:
            L, _, dissipation = self._lyapunov_port.Eval(controller_context)
            stall = self.stall.check(t, L, dissipation, ev, (phase, 0.0))
        else:
            stall = self.rest.check(t, x, ev, phase)
            self.stall_at_rest = bool(stall)
        if stall:
            return self._finish("stalled", stall)
        if self.clock.expired():
            return self._finish("wall_time_limit", self.clock.message(t))
        return _DID_NOTHING

    def _finish(self, outcome: str, message: str):
        self.outcome, self.message = outcome, message
        return EventStatus.ReachedTermination(self._diagram, message)
