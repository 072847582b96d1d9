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

import dataclasses
import json
import math
import re
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import InitializeParams

from lbcs_drake import config
from lbcs_drake.model.kinematics import end_effector_trajectory
from lbcs_drake.model.problem import Problem, resolve
from lbcs_drake.model.validation import ENERGETIC_START_TIME  # ERRATA E19
from lbcs_drake.run import diagnosis
from lbcs_drake.run.monitor import (  # the last three are re-exported: they moved there
    MIN_REJECTED_STEP,  # noqa: F401
    REJECTED_STEP_FRACTION,  # noqa: F401
    RunMonitor,
    StateEvaluator,
    has_lbcs_interface,
    unbounded_note,  # noqa: F401
)
from lbcs_drake.systems.builders import OPTIONAL_SIGNALS, build_diagram, make_simulator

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
    "unreachable",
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
        return save_run(output_dir, self.summary, self.arrays(), self.scenario, self.scenario_name)


def save_run(output_dir, summary: dict, arrays: dict, scenario, scenario_name: str) -> Path:
    """A run's files in output_dir (made if missing): ``summary.json``, ``trajectory.npz`` of
    the arrays and the resolved ``scenario.yaml``; returns the folder."""
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    np.savez_compressed(out / "trajectory.npz", **arrays)
    config.save_scenario(scenario, out / "scenario.yaml", scenario_name)
    return out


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
    if robots := getattr(getattr(scenario, "scenario", scenario), "robots", None):
        raise config.ScenarioError(
            f"the scenario has {len(robots)} robots (robots:): run it with "
            "lbcs_drake.run.team.simulate_team, which drives them all; simulate drives one")
    problem = resolve(scenario)  # the scenario's one conversion; every block below shares it
    diagram, handles, simulator, monitor = _build(
        problem, meshcat, controller, progress, max_wall_time
    )
    wall = _run(simulator, monitor, problem.run.duration, problem.unreachable)
    result = _collect(diagram, handles, simulator, problem.scenario, scenario_name)
    result.summary = _summarise(result, handles, simulator, monitor, wall)
    _diagnose_stall(result, handles, monitor, simulator)
    if mode != "off":
        _add_crosscheck(result, mode, problem)
    return result


def _build(problem: Problem, meshcat, controller, progress, max_wall_time):
    """The diagram, its Simulator and the run's monitor, set on the Simulator."""
    diagram, handles = build_diagram(problem, meshcat=meshcat, controller=controller)
    simulator = make_simulator(diagram, problem)  # with the accuracy the witness needs
    monitor = RunMonitor(diagram, handles, problem, progress, max_wall_time)
    monitor.set_integrator(simulator.get_mutable_integrator())
    simulator.set_monitor(monitor)
    return diagram, handles, simulator, monitor


def _run(simulator, monitor: RunMonitor, duration: float, unreachable: str = "") -> float:
    """Advances to ``duration`` or the monitor's outcome, redoing rejected steps (ERRATA E21);
    sets the outcome of a run that the monitor did not end; a goal found unreachable before
    the run ends it at t = 0 with that reason. Returns the wall time [s]."""
    root = simulator.get_mutable_context()
    start = time.perf_counter()
    monitor.start_clock()
    try:
        simulator.Initialize()
        if unreachable:
            monitor.outcome, monitor.message = "unreachable", unreachable
        while monitor.outcome is None:
            simulator.AdvanceTo(duration)
            if monitor.rejection.rejected is None:
                break
            _restart(simulator, monitor)
    except KeyboardInterrupt:
        monitor.outcome, monitor.message = "interrupted", (
            f"interrupted by the user at t = {root.get_time():.1f} s"
        )
    except RuntimeError as error:
        if not is_integrator_failure(error):
            raise  # not the integrator: the caller sees the original error
        monitor.outcome = "integrator_failure"
        monitor.message = f"integrator failure at t = {root.get_time():.3f} s: " + " ".join(
            str(error).split()
        )
    finally:
        wall = time.perf_counter() - start
        monitor.end_progress()  # whatever ended the run: the line ends, its redraws stop
    if monitor.outcome is None:
        monitor.outcome = "time_limit"
        monitor.message = f"time limit {duration:g} s reached"
    return wall


def _restart(simulator, monitor: RunMonitor) -> None:
    """After a rejected step: back to the last step that ended inside D, keeping the
    abandoned branch's statistics (``Initialize`` resets them)."""
    t_good, x_good, _ = monitor.rejection.rejected
    monitor.rejection.rejected = None
    monitor.earlier_steps += simulator.get_num_steps_taken()
    monitor.earlier_evaluations += simulator.get_integrator().get_num_derivative_evaluations()
    root = simulator.get_mutable_context()
    root.SetTime(t_good)
    root.SetContinuousState(x_good)
    simulator.Initialize(InitializeParams(suppress_initialization_events=True))


def _diagnose_stall(result: SimulationResult, handles, monitor: RunMonitor, simulator) -> None:
    """The summary's stall fields: the E16 diagnosis of LbCS's L, or a rest of the motion.

    The diagnosis is of the nominal L in force at the end (a route's waypoint as e0, E23),
    the L whose stall the run detected."""
    controller = handles.controller
    if monitor.lyapunov_available and has_lbcs_interface(controller):
        params = handles.params
        if hasattr(controller, "nominal_params"):
            params = controller.nominal_params(
                controller.GetMyContextFromRoot(simulator.get_context()))
        diagnosis.summarise_stall(result, params)  # stall_kind, _forces, _dominant (E16)
    else:  # the E16 diagnosis is of LbCS's L; a stall without it is a rest of the motion
        result.summary.update(dict.fromkeys(diagnosis.STALL_FIELDS))
        if monitor.stall_at_rest:
            result.summary["stall_kind"] = STALL_AT_REST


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


def _add_crosscheck(result: SimulationResult, mode: str = "closest",
                    problem: Problem | None = None) -> None:
    """Drake's distance queries against ours along the logs, into the summary (item 4). A
    Ctrl-C here keeps the run, which is complete, and says what is missing."""
    from lbcs_drake.run.crosscheck import crosscheck_result

    try:
        report = crosscheck_result(result, mode=mode, problem=problem)
    except KeyboardInterrupt:
        result.summary["distance_crosscheck_ok"] = None
        result.summary["message"] += "; distance cross-check skipped (interrupted)"
        return
    result.summary.update(report.summary_fields())
    if not report.ok:
        result.summary["message"] += "; " + report.message()


def _collect(diagram, handles, simulator, scenario, scenario_name) -> SimulationResult:
    """The logs, with the final instant appended when the last log is older.

    A controller without an output the result holds gets it filled in: ``lyapunov`` (and
    dL/dt, dissipation) NaN, ``phase`` 1, ``mode`` None, ``clearance`` evaluated at every
    logged state by the minimum-distance technique
    (:class:`~lbcs_drake.run.monitor.StateEvaluator`).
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
        evaluate = StateEvaluator(handles.params)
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


def _summarise(result: SimulationResult, handles, simulator, monitor: RunMonitor, wall) -> dict:
    """The run's summary, its fields in a fixed order: the outcome and the extrema, L's,
    the run's statistics and the modes', the QP's (every summary has the same fields)."""
    params, controller = handles.params, handles.controller
    lbcs = has_lbcs_interface(controller)
    summary = _outcome_fields(result, params, monitor)
    if monitor.lyapunov_available:
        summary.update(_lyapunov_fields(result, params, lbcs))
        summary["message"] += _drain_note(result, params, monitor.outcome,
                                          summary["lyapunov_drain_time"])
    else:
        summary.update(dict.fromkeys(LYAPUNOV_FIELDS))
    summary.update(_run_fields(result, handles, simulator, monitor, wall, lbcs))
    summary.update(_qp_fields(result, controller))
    return summary


def _outcome_fields(result: SimulationResult, params, monitor: RunMonitor) -> dict:
    """The outcome, the final errors and the extrema over the run."""
    x = result.state[-1]
    logged_clearance = (
        result.clearance.min(axis=0) if result.clearance.size else np.zeros(0)
    )
    extrema = monitor.extrema
    by_obstacle = np.minimum(extrema.min_clearance, logged_clearance)
    converged = monitor.outcome == "converged"
    return {
        "scenario": result.scenario_name,
        "two_step": params.two_step,
        "outcome": monitor.outcome,
        "message": monitor.message,
        "final_time": float(result.time[-1]),
        "time_to_converge": float(monitor.convergence.time) if converged else None,
        "platform_error": float(np.linalg.norm(x[:2] - params.pseudo_target)),
        "end_effector_error": float(np.linalg.norm(result.end_effector[-1] - params.target)),
        "min_clearance": _finite_or_none(by_obstacle.min()) if by_obstacle.size else None,
        "min_clearance_by_obstacle": [float(c) for c in by_obstacle],
        "min_workspace_margin": _finite_or_none(extrema.min_workspace_margin),
        "min_joint_margin": _finite_or_none(extrema.min_joint_margin),
        "max_speed_ratio": float(extrema.max_speed_ratio),
    }


def _lyapunov_fields(result: SimulationResult, params, lbcs: bool) -> dict:
    """L's fields (:data:`LYAPUNOV_FIELDS`) of a run that has an L."""
    phases = sorted({int(p) for p in result.phase})
    return {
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
    }


def _drain_note(result: SimulationResult, params, outcome: str, drain) -> str:
    """The start's warning (ERRATA E19), repeated for a run cut short by a limit of time."""
    if drain is not None and outcome in LIMIT_OUTCOMES and drain > ENERGETIC_START_TIME:
        return (
            f"; L(0) = {result.lyapunov[0]:.4g} takes at least {drain:.3g} s to shed: law "
            f"(13) dissipates at most {params.max_dissipation:.4g} per second (ERRATA E19)"
        )
    return ""


def _modes(result: SimulationResult, params, controller, controller_context, lbcs: bool):
    """(switch time, L before and after the switch, escape status, escape log, damping log)."""
    entered = np.any(result.phase == 2)
    if lbcs:
        switch_time, before, after = controller.switch_record(controller_context)
        escape_status = controller.escape_status(controller_context)
        escape_log = controller.escape_log(controller_context)
        # the damping boost (ERRATA E20); a controller of the LbCS interface may lack it
        damping_log = getattr(controller, "damping_log", lambda context: [])(controller_context)
        if params.two_step != "latched" and entered:
            # the first logged entry into the disc
            switch_time = result.time[np.argmax(result.phase == 2)]
        return switch_time, before, after, escape_status, escape_log, damping_log
    switch_time, before, after = math.nan, math.nan, math.nan
    if hasattr(controller, "switch_time"):  # the CBF-QP baseline latches its phase too
        switch_time = controller.switch_time(controller_context)
    if not math.isfinite(switch_time) and entered:
        switch_time = result.time[np.argmax(result.phase == 2)]  # first logged phase 2
    return switch_time, before, after, {"escapes": 0}, [], []


def _run_fields(result: SimulationResult, handles, simulator, monitor: RunMonitor, wall,
                lbcs: bool) -> dict:
    """The switch, the run's statistics (over every branch of a rejected step) and the
    modes' records."""
    controller = handles.controller
    controller_context = controller.GetMyContextFromRoot(simulator.get_context())
    switch_time, before, after, escape_status, escape_log, damping_log = _modes(
        result, handles.params, controller, controller_context, lbcs
    )
    integrator = simulator.get_integrator()
    evaluations = int(integrator.get_num_derivative_evaluations()) + monitor.earlier_evaluations
    return {
        "switch_time": _finite_or_none(switch_time),
        "lyapunov_jump": _finite_or_none(after - before),
        "steps": int(simulator.get_num_steps_taken()) + monitor.earlier_steps,
        "rejected_steps": int(monitor.rejection.rejections),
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
        **_route_fields(handles, controller, controller_context, lbcs),
        # goal: {pseudo_target: auto}: the point chosen and why (lbcs_drake.model.goal)
        "pseudo_target_auto": (None if handles.problem is None
                               or handles.problem.pseudo_target_auto is None
                               else handles.problem.pseudo_target_auto.summary()),
    }


def _route_fields(handles, controller, controller_context, lbcs: bool) -> dict:
    """The route planned before the run and its switches (ERRATA E23); null without one."""
    problem = handles.problem
    plan = None if problem is None else problem.route_plan
    if plan is None:
        return {"route": None, "route_log": []}
    summary_records = getattr(controller, "summary_records", None) if lbcs else None
    records = summary_records(controller_context) if summary_records else {}
    waypoints = plan.waypoints.tolist()
    if plan.found and hasattr(controller, "query"):
        waypoints = controller.query("route_waypoints", controller_context, waypoints)
    return {
        "route": {
            "found": plan.found,
            "waypoints": waypoints,
            "planned_waypoints": plan.waypoints.tolist(),
            "length": _finite_or_none(plan.length),
            "clearance": _finite_or_none(plan.clearance),
            "plan_time_s": float(plan.plan_time),
            "blocked_by": list(plan.blocked_by),
            "reason": plan.reason,
            "margin_kept": plan.margin_kept,
            "planner": plan.planner,
            "waypoint_radii": None if plan.radii is None else plan.radii.tolist(),
        },
        "route_log": records.get("route_log", []),
    }


def _qp_fields(result: SimulationResult, controller) -> dict:
    """The QP controller's fallbacks and cost (:data:`QP_FIELDS`), null for the others."""
    fields = dict.fromkeys(QP_FIELDS)
    if "qp_fallbacks" in result.extra:
        fields["qp_fallbacks"] = int(result.extra["qp_fallbacks"][-1, 0])
        fields["qp_failed_samples"] = int(np.count_nonzero(result.extra["qp_status"][:, 0]))
        stats = getattr(controller, "statistics", None)
        if stats and stats.get("evaluations"):
            fields["qp_evaluations"] = int(stats["evaluations"])
            fields["qp_fallback_evaluations"] = int(stats["fallbacks"])
            fields["qp_us_per_evaluation"] = 1e6 * stats["seconds"] / stats["evaluations"]
    return fields
