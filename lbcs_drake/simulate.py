"""simulate: run a scenario through Drake's Simulator and summarise the run.

A monitor, called by the Simulator after every step, ends the run with one outcome:

- ``converged``: platform error and end-effector error below ``convergence_tolerance`` [ft]
  and every speed (|v| [ft/s], |ϖ| and |ωi| [rad/s]) below the same number;
- ``stalled`` (ERRATA E12): for ``stall_time`` seconds within one mode segment (the latched
  phase, an escape or the return from one), L has fallen by less than 0.1 % and the motion has
  dissipated less than 0.1 % of L, and the run has not converged; the message says why no
  escape left it (``escape.mode: landmark``), e.g. that the cap was reached;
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
from pydrake.systems.framework import EventStatus

from lbcs_drake import diagnosis, potentials
from lbcs_drake.diagram import build_diagram, make_simulator
from lbcs_drake.escape import STALL_RELATIVE_FALL  # ERRATA E12; the escape's check shares it
from lbcs_drake.kinematics import CORNER_NAMES, StateIndex, end_effector_trajectory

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


class _RunMonitor:
    """Watches every step: outcome detection, running extrema and the progress line."""

    def __init__(self, diagram, handles, scenario, progress: bool, max_wall_time=None):
        self._diagram = diagram
        self._plant = handles.plant
        self._controller = handles.controller
        self._params = handles.params
        sim = scenario.simulation
        self._duration = sim.duration
        self._tolerance = sim.convergence_tolerance
        self._stall_time = sim.stall_time
        self._progress = progress
        self._tty = progress and sys.stderr.isatty()
        self._last_print = -math.inf
        self._next_line = 0.0
        self._window = collections.deque()  # (t, L, ∫ −dissipation dt) within the segment
        self._window_phase = None  # (phase, segment) of the window
        self._dissipated = 0.0
        self._last = None  # (t, dissipation) of the previous step
        self.outcome = None
        self.message = ""
        q = len(self._params.sphere_radii)
        m = len(self._params.rod_radii)
        self.min_clearance = np.full(q + m, np.inf)
        self.min_workspace_margin = math.inf
        self.min_joint_margin = math.inf
        self.max_speed_ratio = 0.0
        self.converged_time = None
        self._index = StateIndex(self._params.n)
        self._max_wall_time = max_wall_time
        self._deadline = math.inf

    def start_clock(self):
        """Starts the wall-time limit (just before the run)."""
        if self._max_wall_time:
            self._deadline = time.perf_counter() + self._max_wall_time

    def _finish(self, outcome: str, message: str):
        self.outcome, self.message = outcome, message
        return EventStatus.ReachedTermination(self._diagram, message)

    def __call__(self, root_context):
        t = root_context.get_time()
        plant_context = self._plant.GetMyContextFromRoot(root_context)
        x = plant_context.get_continuous_state_vector().CopyToVector()
        self._print_progress(t)
        if not np.all(np.isfinite(x)):
            return self._finish("constraint_violated", f"non-finite state at t = {t:.3f} s")
        controller_context = self._controller.GetMyContextFromRoot(root_context)
        ev = self._controller.cached_evaluation(controller_context)
        self._track_extrema(x, ev)
        if not ev.in_domain or not np.isfinite(ev.lyapunov):
            full = self._controller.evaluation(controller_context)
            name, value = potentials.worst_constraint(full, self._params)
            return self._finish(
                "constraint_violated",
                f"left the domain D at t = {t:.3f} s: {name} = {value:.3g} ≤ 0"
                + unbounded_note(name, self._params),
            )
        if self._converged(x, ev):
            self.converged_time = t
            return self._finish(
                "converged",
                f"converged at t = {t:.1f} s: platform error "
                f"{np.linalg.norm(x[:2] - self._params.pseudo_target):.3g} ft, end-effector "
                f"error {ev.end_effector_error:.3g} ft",
            )
        segment = (self._controller.phase(controller_context),
                   float(self._controller.mode(controller_context)[2]))
        stall = self._stalled(t, ev, segment)
        if stall:
            return self._finish("stalled", stall + self._escape_note(controller_context))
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

    def _track_extrema(self, x, ev):
        self.min_clearance = np.minimum(self.min_clearance, ev.clearance)
        self.min_workspace_margin = min(self.min_workspace_margin, ev.min_workspace_margin)
        self.min_joint_margin = min(self.min_joint_margin, ev.min_joint_margin)
        p = self._params
        ratios = np.abs(np.concatenate([[x[3] / p.v_max, x[4] / p.varpi_max],
                                        x[self._index.omega] / p.u_max]))
        self.max_speed_ratio = max(self.max_speed_ratio, float(ratios.max()))

    def _converged(self, x, ev) -> bool:
        tol = self._tolerance
        speeds = np.concatenate([[x[3], x[4]], x[self._index.omega]])
        return (
            np.linalg.norm(x[:2] - self._params.pseudo_target) < tol
            and ev.end_effector_error < tol
            and np.abs(speeds).max() < tol
        )

    def _stalled(self, t, ev, phase) -> str:
        """ERRATA E12: L has not fallen (nor energy been dissipated) for stall_time seconds
        within one segment ``phase`` = (phase, segment): the window restarts at a switch."""
        if phase != self._window_phase:
            self._window.clear()
            self._window_phase = phase
            self._dissipated = 0.0
            self._last = None
        if self._last is not None:
            t0, d0 = self._last
            self._dissipated += -0.5 * (d0 + ev.dissipation) * (t - t0)
        self._last = (t, ev.dissipation)
        self._window.append((t, ev.lyapunov, self._dissipated))
        # keep the newest sample at least stall_time old as the window's start
        while len(self._window) >= 2 and self._window[1][0] <= t - self._stall_time:
            self._window.popleft()
        t_start, L_start, dissipated_start = self._window[0]
        if t - t_start < self._stall_time or L_start <= 0.0:
            return ""
        fall = L_start - ev.lyapunov
        work = self._dissipated - dissipated_start
        if max(fall, work) < STALL_RELATIVE_FALL * L_start:
            return (
                f"stalled at t = {t:.1f} s: L = {ev.lyapunov:.4g} fell by {fall:.3g} "
                f"({100 * fall / L_start:.3g} %) over the last {t - t_start:.1f} s; platform "
                f"{ev.pseudo_target_distance:.3g} ft from the pseudo-target, end-effector "
                f"{ev.end_effector_error:.3g} ft from the target"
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
    crosscheck: bool | str = True, max_wall_time: float | None = None,
) -> SimulationResult:
    """Runs a scenario to its outcome.

    Args:
        scenario: a ``config.Scenario``.
        scenario_name: the name recorded in the summary.
        progress: print a progress line with the simulated time on stderr.
        meshcat: a ``pydrake.geometry.Meshcat`` to show the run live (SceneGraph and the
            visualizer then run in the loop); None for the fast diagram without geometry.
        crosscheck: compare the minimum distances with Drake's along the logged states, after
            the run (:mod:`lbcs_drake.crosscheck`); a mismatch is added to the message.
            ``"closest"`` (or True): every obstacle's closest approach and a sparse grid;
            ``"full"``: every logged state; False or ``"off"``: none.
        max_wall_time: end the run with outcome ``wall_time_limit`` after this many seconds
            of wall time [s]; None or 0: no limit.

    Returns:
        The :class:`SimulationResult`, with the summary of the run.
    """
    mode = _crosscheck_mode(crosscheck)  # a bad mode fails before the run, not after
    diagram, handles = build_diagram(scenario, meshcat=meshcat)
    simulator = make_simulator(diagram, scenario)  # with the accuracy the witness needs
    root = simulator.get_mutable_context()
    monitor = _RunMonitor(diagram, handles, scenario, progress, max_wall_time)
    simulator.set_monitor(monitor)

    start = time.perf_counter()
    monitor.start_clock()
    try:
        simulator.Initialize()
        if monitor.outcome is None:
            simulator.AdvanceTo(scenario.simulation.duration)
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
    diagnosis.summarise_stall(result, handles.params)  # stall_kind, _forces, _dominant (E16)
    if mode != "off":
        try:
            _add_crosscheck(result, mode)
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


def _add_crosscheck(result: SimulationResult, mode: str = "closest") -> None:
    """Drake's distance queries against ours along the logs, into the summary (item 4)."""
    from lbcs_drake.crosscheck import crosscheck_result

    report = crosscheck_result(result, mode=mode)
    result.summary.update(report.summary_fields())
    if not report.ok:
        result.summary["message"] += "; " + report.message()


def _collect(diagram, handles, simulator, scenario, scenario_name) -> SimulationResult:
    """The logs, with the final instant appended when the last log is older."""
    root = simulator.get_context()
    logs = {name: logger.FindLog(root) for name, logger in handles.loggers.items()}
    times = logs["state"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    t_final = root.get_time()
    if len(times) == 0 or times[-1] < t_final:
        controller_context = handles.controller.GetMyContextFromRoot(root)
        plant_context = handles.plant.GetMyContextFromRoot(root)
        final = {"state": plant_context.get_continuous_state_vector().CopyToVector()}
        for name in ("control", "lyapunov", "clearance", "phase", "mode"):
            final[name] = handles.controller.GetOutputPort(name).Eval(controller_context)
        times = np.append(times, t_final)
        data = {name: np.vstack([data[name], np.atleast_2d(final[name])]) for name in data}
    robot = handles.plant.robot
    return SimulationResult(
        scenario=scenario,
        scenario_name=scenario_name,
        time=np.asarray(times),
        state=data["state"],
        control=data["control"],
        lyapunov=data["lyapunov"][:, 0],
        lyapunov_rate=data["lyapunov"][:, 1],
        dissipation=data["lyapunov"][:, 2],
        end_effector=end_effector_trajectory(data["state"], robot),
        clearance=data["clearance"],
        phase=data["phase"][:, 0],
        summary={},
        mode=data["mode"],
    )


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


def _summarise(result: SimulationResult, handles, simulator, monitor, wall) -> dict:
    params = handles.params
    root = simulator.get_context()
    x = result.state[-1]
    logged_clearance = (
        result.clearance.min(axis=0) if result.clearance.size else np.zeros(0)
    )
    by_obstacle = np.minimum(monitor.min_clearance, logged_clearance)
    controller_context = handles.controller.GetMyContextFromRoot(root)
    switch_time, before, after = handles.controller.switch_record(controller_context)
    escape_status = handles.controller.escape_status(controller_context)
    if params.two_step != "latched" and np.any(result.phase == 2):
        switch_time = result.time[np.argmax(result.phase == 2)]  # first logged entry into the disc
    phases = sorted({int(p) for p in result.phase})
    integrator = simulator.get_integrator()
    converged = monitor.outcome == "converged"
    return {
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
        "switch_time": _finite_or_none(switch_time),
        "lyapunov_jump": _finite_or_none(after - before),
        "steps": int(simulator.get_num_steps_taken()),
        "derivative_evaluations": int(integrator.get_num_derivative_evaluations()),
        "wall_time_s": float(wall),
        "realtime_factor": float(result.time[-1] / wall) if wall > 0 else None,
        "escapes": int(escape_status["escapes"]),
        "escape_log": handles.controller.escape_log(controller_context),
    }
