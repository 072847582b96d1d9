"""simulate_team: run a team of robots (a scenario's ``robots:``, ERRATA E24) through Drake's
Simulator and summarise the run, robot by robot and for the team.

The diagram is :func:`lbcs_drake.systems.team.build_team_diagram`: one plant per robot and the
team's law (13). A monitor, called by the Simulator after every step, ends the run with one
outcome:

- ``converged``: every robot passes the single robot's test at the same step
  (:class:`~lbcs_drake.run.monitor.Convergence`: platform and end-effector errors and every
  speed below ``convergence_tolerance``);
- ``constraint_violated``: two robots' bodies touch (a pair avoidance function Q ≤ 0), a
  robot leaves its own domain D (the avoidance function is named), or a state is not finite;
- ``stalled``: for ``stall_time`` seconds within one set of phases L_team has fallen by
  less than 0.1 % and the motion dissipated less than 0.1 % of it
  (:class:`~lbcs_drake.run.monitor.LyapunovStall`), every robot at rest; the message names
  each robot not converged and the body nearest it (an obstacle or another robot);
- ``time_limit``: ``duration`` reached; ``integrator_failure`` and ``wall_time_limit`` as
  for one robot (:mod:`lbcs_drake.run.simulate`).

The simulator is the scenario's (:func:`lbcs_drake.systems.builders.make_simulator`): its
integrator, accuracy and step limits come from ``simulation.simulator_config``; the run's
limits and tolerances (duration, convergence tolerance, stall time, log period) are the
scenario's ``simulation`` section, shared by the team.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake import config
from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import (
    StateIndex,
    end_effector_trajectory,
    joint_positions,
    platform_axes,
)
from lbcs_drake.model.team import PairParameters
from lbcs_drake.run.crosscheck import (
    CAPSULE_TOLERANCE,
    SIDE_FACE_SLACK,
    crosscheck_states,
    segment_distance_to_body,
    select_samples,
)
from lbcs_drake.run.monitor import (
    Convergence,
    Extrema,
    LyapunovStall,
    MinimumStep,
    StateEvaluator,
    WallClock,
    largest_speed,
    left_domain_message,
)
from lbcs_drake.run.simulate import (
    _identity_error,
    _max_rise_within_phase,
    is_integrator_failure,
    path_length,
    save_run,
)
from lbcs_drake.systems.builders import make_simulator
from lbcs_drake.systems.plant import MobileManipulatorPlant
from lbcs_drake.systems.team import TeamRobot, build_team_diagram, pair_indices

_DID_NOTHING = EventStatus.DidNothing()

#: The pair terms' radii by default [ft]: each platform's safety rectangle (ℓ0 + 2ε by w)
#: kept a further 0.5 ft clear, each link a rod of radius 0.25 ft.
DEFAULT_PAIR_RADII = {"platform_radius": 0.5, "link_radius": 0.25}

#: A robot–robot pair with a link whose pairwise distance differs from ours by more than
#: this is refined by the point query (:meth:`TeamDistanceCrosscheck.refine`) [ft].
REFINE_THRESHOLD = 1e-6

#: The team's outcomes (a robot's ``outcome`` is ``converged`` or the team's).
TEAM_OUTCOMES = ("converged", "stalled", "constraint_violated", "time_limit",
                 "integrator_failure", "interrupted", "wall_time_limit")


def default_pair_parameters(params_list) -> PairParameters:
    """The terms between every two robots: the first robot's rod gain ξ and barrier range,
    with :data:`DEFAULT_PAIR_RADII`."""
    return PairParameters.from_parameters(params_list[0], **DEFAULT_PAIR_RADII)


def pair_name(a: int, b: int) -> str:
    """A pair's key in the summary, ``"a-b"``."""
    return f"{a}-{b}"


@dataclasses.dataclass
class TeamResult:
    """The logs of one team run (sampled every ``log_period``, plus the final instant) and its
    summary. Per-robot arrays are lists in the team's order, time along the first axis:
    ``states[k]`` (T, 2n_k+7), ``controls[k]`` (T, n_k+3), ``end_effectors[k]`` (T, 3),
    ``clearances[k]`` (T, q+m) the robot's distances to the obstacles; ``pair_clearance``
    (T, K(K−1)/2) the smallest d − r of each pair a < b (:func:`pair_indices`), ``phase``
    (T, K)."""

    scenario: object  # config.Scenario
    scenario_name: str
    time: np.ndarray
    states: list
    controls: list
    end_effectors: list
    clearances: list
    lyapunov: np.ndarray  # L_team
    lyapunov_rate: np.ndarray  # dL_team/dt
    dissipation: np.ndarray  # the team's dissipation
    pair_clearance: np.ndarray
    phase: np.ndarray
    summary: dict

    @property
    def outcome(self) -> str:
        return self.summary["outcome"]

    @property
    def robot_count(self) -> int:
        return len(self.states)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in ``trajectory.npz``: the team's, and ``state_<k>``,
        ``control_<k>``, ``end_effector_<k>``, ``clearance_<k>`` per robot."""
        arrays = {"time": self.time, "lyapunov": self.lyapunov,
                  "lyapunov_rate": self.lyapunov_rate, "dissipation": self.dissipation,
                  "pair_clearance": self.pair_clearance, "phase": self.phase}
        for k in range(self.robot_count):
            arrays[f"state_{k}"] = self.states[k]
            arrays[f"control_{k}"] = self.controls[k]
            arrays[f"end_effector_{k}"] = self.end_effectors[k]
            arrays[f"clearance_{k}"] = self.clearances[k]
        return arrays

    def save(self, output_dir) -> Path:
        """Writes ``summary.json``, ``trajectory.npz`` and ``scenario.yaml`` into output_dir."""
        return save_run(output_dir, self.summary, self.arrays(), self.scenario, self.scenario_name)


class TeamMonitor:
    """Watches every step of a team run: each robot's extrema and convergence, the team's
    domain (the robots' own and every pair's), L_team's stall, the wall clock.

    Args:
        diagram: the team's diagram (:func:`build_team_diagram`).
        handles: its ``TeamHandles``.
        run: the scenario's ``simulation`` section.
        max_wall_time: the wall-time limit [s]; None or 0: none.
    """

    def __init__(self, diagram, handles, run, max_wall_time=None):
        self._diagram = diagram
        self._handles = handles
        self._params = [robot.params for robot in handles.robots]
        self._controller = handles.controllers[0]  # every controller has the team's evaluation
        self._state_ports = [plant.GetOutputPort("state") for plant in handles.plants]
        self._root = None
        self._contexts = None
        self._tolerance = run.convergence_tolerance
        self._omegas = [StateIndex(P.n).omega for P in self._params]
        self._evaluators = [StateEvaluator(P) for P in self._params]
        self.extrema = [Extrema(P) for P in self._params]
        self.convergence = [Convergence(P, run.convergence_tolerance) for P in self._params]
        #: since when each robot has passed the convergence test, without a break (None: not)
        self.converged_since = [None] * len(self._params)
        self.min_pair_clearance = np.full(len(pair_indices(len(self._params))), np.inf)
        self._stall_time = run.stall_time
        self.stall = LyapunovStall(run.stall_time)
        self.clock = WallClock(max_wall_time)
        #: ``simulation.minimum_step_size`` where it is safe (ERRATA E7), for every robot
        #: and every pair: the pairs' smallest Q is one more bounded family
        self.minimum_step = MinimumStep(float(run.minimum_step_size), list(self._params))
        self.outcome, self.message = None, ""

    def set_integrator(self, integrator) -> None:
        """The integrator whose steps the minimum step sets."""
        self.minimum_step.set_integrator(integrator)

    def __call__(self, root_context):
        t = root_context.get_time()
        if root_context is not self._root:
            self._contexts = (
                [p.GetMyContextFromRoot(root_context) for p in self._handles.plants],
                self._controller.GetMyContextFromRoot(root_context),
            )
            self._root = root_context
        plant_contexts, controller_context = self._contexts
        xs = [port.Eval(c) for port, c in zip(self._state_ports, plant_contexts, strict=True)]
        if not all(np.all(np.isfinite(x)) for x in xs):
            return self._finish("constraint_violated", f"non-finite state at t = {t:.3f} s")
        team_ev = self._controller.cached_evaluation(controller_context)
        clearances = [p.clearance for p in team_ev.pairs]
        if clearances:
            np.minimum(self.min_pair_clearance, clearances, out=self.min_pair_clearance)
        evs = [evaluate(x) for evaluate, x in zip(self._evaluators, xs, strict=True)]
        for extrema, x, ev in zip(self.extrema, xs, evs, strict=True):
            extrema.track(x, ev)
        if not team_ev.in_domain or not math.isfinite(team_ev.lyapunov):
            return self._finish("constraint_violated", self._left_domain(t, xs, team_ev, evs))
        phases = tuple(self._controller.phases(controller_context))
        if self.minimum_step.h:
            self._hold_minimum_step(t, xs, team_ev, evs, phases)
        arrived = []
        for k, (convergence, x, ev) in enumerate(zip(self.convergence, xs, evs, strict=True)):
            if convergence.reached(x, ev):
                if self.converged_since[k] is None:
                    self.converged_since[k] = t
                    convergence.time = t
                arrived.append(True)
            else:
                self.converged_since[k] = None
                arrived.append(False)
        if all(arrived):
            return self._finish("converged", f"every robot converged at t = {t:.1f} s")
        stall = self.stall.check(t, float(team_ev.lyapunov), float(team_ev.dissipation),
                                 evs[arrived.index(False)], phases)
        at_rest = all(largest_speed(x, omega) < self._tolerance
                      for x, omega in zip(xs, self._omegas, strict=True))
        if stall and at_rest:
            return self._finish("stalled", self._stall_message(t, team_ev, xs, evs, arrived))
        if self.clock.expired():
            return self._finish("wall_time_limit", self.clock.message(t))
        return _DID_NOTHING

    def _hold_minimum_step(self, t, xs, team_ev, evs, phases) -> None:
        """The minimum step where it is safe, and never into a latched switch: a robot in
        phase 1 within a step's reach of its switch disc may switch at the next step's start,
        where L and law (13) jump (the end-effector's term joins) and a forced step of h
        could carry a speed across its limit (measured in ``crossing``: a joint speed at 1.6
        times its limit in one forced step after the last robot's switch)."""
        h = self.minimum_step.h
        for x, P, phase in zip(xs, self._params, phases, strict=True):
            if P.two_step == "latched" and phase == 1:
                reach = (abs(float(x[3])) + 0.5 * P.robot.axle_distance * abs(float(x[4]))) * h
                d = math.hypot(x[0] - P.pseudo_target[0], x[1] - P.pseudo_target[1])
                if d - P.switch_distance <= 2.0 * reach + 1e-9:
                    self.minimum_step.release()
                    return
        speeds, controls, margins = [], [], []
        for x, omega, control, ev in zip(xs, self._omegas, team_ev.controls, evs, strict=True):
            values = x.tolist()
            speeds += values[3:5] + values[omega]
            controls += list(control)
            margins += ev.barrier_margins.tolist()
        margins += [min(float(np.min(Q)) for Q in p.avoidance if np.size(Q))
                    for p in team_ev.pairs]
        self.minimum_step.update_values(t, speeds, controls, margins)

    def _left_domain(self, t, xs, team_ev, evs) -> str:
        """Which robots touch, or which robot left its own D and by what."""
        for p in team_ev.pairs:
            if not all(np.all(np.asarray(Q, float) > 0.0) for Q in p.avoidance):
                return (f"robots {p.a} and {p.b} touch at t = {t:.3f} s: clearance "
                        f"{p.clearance:.3g} ft between their bodies")
        for k, (x, ev) in enumerate(zip(xs, evs, strict=True)):
            if not ev.in_domain:
                full = potentials.evaluate(x, self._params[k], 1)
                return f"robot {k}: " + left_domain_message(t, full, self._params[k])
        return f"L_team is not finite at t = {t:.3f} s"

    def _stall_message(self, t, team_ev, xs, evs, arrived) -> str:
        """Each robot not converged: its errors and the body nearest it."""
        count = len(xs)
        pairs = dict(zip(pair_indices(count), team_ev.pairs, strict=True))
        parts = []
        for k in range(count):
            if arrived[k]:
                continue
            P, ev = self._params[k], evs[k]
            names = ([f"sphere {i + 1}" for i in range(len(P.sphere_radii))]
                     + [f"rod {i + 1}" for i in range(len(P.rod_radii))])
            near = [(float(c), name) for c, name in zip(ev.clearance, names, strict=True)]
            near += [(float(pairs[tuple(sorted((k, j)))].clearance), f"robot {j}")
                     for j in range(count) if j != k]
            nearest = f"; nearest {min(near)[1]} at {min(near)[0]:.3g} ft" if near else ""
            parts.append(f"robot {k} not converged (platform {ev.pseudo_target_distance:.3g} ft "
                         f"from its pseudo-target, end-effector {ev.end_effector_error:.3g} ft "
                         f"from its target{nearest})")
        return (f"stalled at t = {t:.1f} s: L_team = {float(team_ev.lyapunov):.4g} fell by "
                f"less than 0.1 % over the last {self._stall_time:g} s, every "
                f"robot at rest; " + "; ".join(parts))

    def _finish(self, outcome: str, message: str):
        self.outcome, self.message = outcome, message
        return EventStatus.ReachedTermination(self._diagram, message)


def team_robots(scenario) -> list[TeamRobot]:
    """The scenario's robots (its ``robots:``, or its one robot), at their starts."""
    return [TeamRobot(params, x0) for params, x0 in config.team_problems(scenario)]


def simulate_team(scenario, scenario_name: str = "scenario",
                  pair_params: PairParameters | None = None, per_robot: bool = True,
                  max_wall_time: float | None = None, crosscheck: bool = True,
                  meshcat=None) -> TeamResult:
    """Runs a scenario's team to its outcome.

    Args:
        scenario: a ``config.Scenario``; its ``robots:`` are the team (none: its one robot).
        scenario_name: the name recorded in the summary.
        pair_params: the terms between every two robots; None:
            :func:`default_pair_parameters`.
        per_robot: one controller per robot (True) or one for the team
            (:func:`build_team_diagram`).
        max_wall_time: end the run ``wall_time_limit`` after this many seconds of wall time.
        crosscheck: after the run, compare the distances between the robots' bodies with
            Drake's signed distances (:class:`TeamDistanceCrosscheck`), and each robot's
            distances to the obstacles as a single run's are
            (:func:`lbcs_drake.run.crosscheck.crosscheck_states`), at the logged states of
            the closest approaches and a sparse grid (``select_samples``).
        meshcat: a ``pydrake.geometry.Meshcat`` to show the run live (every robot in its
            colour; :func:`build_team_diagram`); None: the fast diagram without geometry.

    Returns:
        The :class:`TeamResult`, with the summary of the run.
    """
    robots = team_robots(scenario)
    if pair_params is None:
        pair_params = default_pair_parameters([r.params for r in robots])
    run = scenario.simulation
    diagram, handles = build_team_diagram(robots, pair_params, log_period=run.log_period,
                                          per_robot=per_robot, meshcat=meshcat)
    simulator = make_simulator(diagram, scenario)
    monitor = TeamMonitor(diagram, handles, run, max_wall_time)
    simulator.set_monitor(monitor)
    monitor.set_integrator(simulator.get_mutable_integrator())
    wall = _run(simulator, monitor, run.duration)
    result = _collect(handles, simulator, scenario, scenario_name)
    result.summary = _summarise(result, handles, simulator, monitor, wall)
    if crosscheck:
        _add_crosscheck(result, [r.params for r in robots], pair_params)
    return result


def _run(simulator, monitor: TeamMonitor, duration: float) -> float:
    """Advances to ``duration`` or the monitor's outcome; returns the wall time [s]."""
    root = simulator.get_mutable_context()
    start = time.perf_counter()
    monitor.clock.start()
    try:
        simulator.Initialize()
        if monitor.outcome is None:
            simulator.AdvanceTo(duration)
    except KeyboardInterrupt:
        monitor.outcome = "interrupted"
        monitor.message = f"interrupted by the user at t = {root.get_time():.1f} s"
    except RuntimeError as error:
        if not is_integrator_failure(error):
            raise
        monitor.outcome = "integrator_failure"
        monitor.message = f"integrator failure at t = {root.get_time():.3f} s: " + " ".join(
            str(error).split())
    wall = time.perf_counter() - start
    if monitor.outcome is None:
        monitor.outcome, monitor.message = "time_limit", f"time limit {duration:g} s reached"
    return wall


def _collect(handles, simulator, scenario, scenario_name) -> TeamResult:
    """The logs, with the final instant appended when the last log is older."""
    root = simulator.get_context()
    count = len(handles.robots)
    logs = {name: logger.FindLog(root) for name, logger in handles.loggers.items()}
    times = logs["state_0"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    controller = handles.controllers[0]
    controller_context = controller.GetMyContextFromRoot(root)
    t_final = root.get_time()
    if len(times) == 0 or times[-1] < t_final:
        final = {}
        for k, plant in enumerate(handles.plants):
            final[f"state_{k}"] = plant.GetOutputPort("state").Eval(
                plant.GetMyContextFromRoot(root))
        final["lyapunov"] = controller.GetOutputPort("lyapunov").Eval(controller_context)
        final["phase"] = np.array(controller.phases(controller_context), dtype=float)
        if "pair_clearance" in data:
            final["pair_clearance"] = controller.GetOutputPort("pair_clearance").Eval(
                controller_context)
        times = np.append(times, t_final)
        data = {name: np.vstack([data[name], np.atleast_2d(final[name])]) for name in data}
    states = [data[f"state_{k}"] for k in range(count)]
    # the controls and obstacle clearances at the logged states, of the team's law
    evaluations = handles.controllers[0].evaluations
    phases = data["phase"]
    controls = [[] for _ in range(count)]
    for i in range(len(times)):
        ev = evaluations([s[i] for s in states], [int(p) for p in phases[i]])
        for k in range(count):
            controls[k].append(np.asarray(ev.controls[k], float))
    evaluators = [StateEvaluator(robot.params) for robot in handles.robots]
    clearances = [
        np.array([evaluate(x).clearance for x in s]).reshape(len(s), robot.params.num_obstacles)
        for evaluate, s, robot in zip(evaluators, states, handles.robots, strict=True)
    ]
    pair_clearance = data.get("pair_clearance", np.zeros((len(times), 0)))
    return TeamResult(
        scenario=scenario, scenario_name=scenario_name, time=np.asarray(times), states=states,
        controls=[np.array(c) for c in controls],
        end_effectors=[end_effector_trajectory(s, robot.params.robot)
                       for s, robot in zip(states, handles.robots, strict=True)],
        clearances=clearances, lyapunov=data["lyapunov"][:, 0],
        lyapunov_rate=data["lyapunov"][:, 1], dissipation=data["lyapunov"][:, 2],
        pair_clearance=pair_clearance, phase=phases, summary={},
    )


def _finite_or_none(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _robot_summary(k, result: TeamResult, handles, monitor: TeamMonitor, switch,
                   by_pair: dict) -> dict:
    """Robot k's fields: its outcome, errors, clearances and switch."""
    P = handles.robots[k].params
    x, ee = result.states[k][-1], result.end_effectors[k][-1]
    extrema = monitor.extrema[k]
    logged = (result.clearances[k].min(axis=0) if result.clearances[k].size
              else np.zeros(0))
    by_obstacle = np.minimum(extrema.min_clearance, logged)
    converged = monitor.outcome == "converged" or monitor.converged_since[k] is not None
    switch_time, before, after = switch
    pairs = [pair_name(a, b) for a, b in pair_indices(result.robot_count) if k in (a, b)]
    return {
        "robot": k,
        "outcome": "converged" if converged else monitor.outcome,
        "time_to_converge": (float(monitor.converged_since[k])
                             if converged and monitor.converged_since[k] is not None else None),
        "platform_error": float(np.linalg.norm(x[:2] - P.pseudo_target)),
        "end_effector_error": float(np.linalg.norm(ee - P.target)),
        "min_clearance": _finite_or_none(by_obstacle.min()) if by_obstacle.size else None,
        "min_clearance_by_obstacle": [float(c) for c in by_obstacle],
        "min_robot_clearance": min((by_pair[p] for p in pairs if p in by_pair), default=None),
        "min_workspace_margin": _finite_or_none(extrema.min_workspace_margin),
        "min_joint_margin": _finite_or_none(extrema.min_joint_margin),
        "max_speed_ratio": float(extrema.max_speed_ratio),
        "switch_time": _finite_or_none(switch_time),
        "lyapunov_jump": _finite_or_none(after - before),
        "platform_path_length": path_length(result.states[k][:, :2]),
        "end_effector_path_length": path_length(result.end_effectors[k]),
    }


def _summarise(result: TeamResult, handles, simulator, monitor: TeamMonitor, wall) -> dict:
    """The team's summary: the outcome, the robots' clearance, L_team's fields, the run's
    statistics and ``robots_summary``, one entry per robot."""
    count = result.robot_count
    logged = (result.pair_clearance.min(axis=0) if result.pair_clearance.size
              else np.zeros(0))
    by_pair = np.minimum(monitor.min_pair_clearance, logged) if logged.size else logged
    named = {pair_name(a, b): float(c)
             for (a, b), c in zip(pair_indices(count), by_pair, strict=True)}
    switches = handles.switch_records(simulator.get_context())
    robots = [_robot_summary(k, result, handles, monitor, switches[k], named)
              for k in range(count)]
    integrator = simulator.get_integrator()
    evaluations = int(integrator.get_num_derivative_evaluations())
    phase_key = result.phase @ (3.0 ** np.arange(count)) if count else result.phase
    converged = monitor.outcome == "converged"
    return {
        "scenario": result.scenario_name,
        "robots": count,
        "outcome": monitor.outcome,
        "message": monitor.message,
        "final_time": float(result.time[-1]),
        "time_to_converge": float(result.time[-1]) if converged else None,
        "converged_robots": sum(r["outcome"] == "converged" for r in robots),
        "min_robot_clearance": (_finite_or_none(by_pair.min()) if by_pair.size else None),
        #: the smallest clearance of any robot to any obstacle (None: no obstacle)
        "min_clearance": min((r["min_clearance"] for r in robots
                              if r["min_clearance"] is not None), default=None),
        "min_robot_clearance_by_pair": named,
        "pair_platform_radius": float(handles.pair_params.platform_radius),
        "pair_link_radius": float(handles.pair_params.link_radius),
        "lyapunov_initial": float(result.lyapunov[0]),
        "lyapunov_final": float(result.lyapunov[-1]),
        "lyapunov_max_rise": _max_rise_within_phase(result.lyapunov, phase_key),
        "lyapunov_identity_error": _identity_error(result.lyapunov_rate, result.dissipation),
        "steps": int(simulator.get_num_steps_taken()),
        "derivative_evaluations": evaluations,
        "wall_time_s": float(wall),
        "realtime_factor": float(result.time[-1] / wall) if wall > 0 else None,
        "robots_summary": robots,
    }



class TeamDistanceCrosscheck:
    """The robots of a team posed in one SceneGraph, each under its own geometry source
    (``robot_<k>``), queried state by state: Drake's signed distance of every two bodies of
    different robots against the minimum-distance technique's (:func:`model.team.pair_distances`).

    Drake's link capsules have a radius (``scene.LINK_RADIUS``) and our links are segments,
    so ours = Drake's + r for a platform–link pair and + 2r for a link–link pair. The two
    platform boxes stand on the ground with overlapping heights, so their distance is the
    planar one of the footprints. As for an obstacle (:mod:`lbcs_drake.run.crosscheck`), our
    platform–link distance is to the box's side faces: a pair whose witness on the box lies
    inside its top face is counted (``top_face``) and checked only for ours ≥ Drake's; an
    overlapping pair (either distance negative) is counted (``penetrating``), not compared.

    Args:
        params_list: one ``LbcsParameters`` per robot (only the robots' dimensions are read).
    """

    def __init__(self, params_list):
        from pydrake.geometry import SceneGraph
        from pydrake.systems.framework import DiagramBuilder

        self._params = list(params_list)
        builder = DiagramBuilder()
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        self._plants = []
        for k, P in enumerate(self._params):
            plant = builder.AddNamedSystem(f"plant_{k}", MobileManipulatorPlant(
                P.robot, scene_graph=scene_graph, source_name=f"robot_{k}"))
            builder.Connect(plant.GetOutputPort("geometry_pose"),
                            scene_graph.get_source_pose_port(plant.geometry.source))
            self._plants.append(plant)
        self._diagram = builder.Build()
        self._scene_graph = scene_graph
        self._context = self._diagram.CreateDefaultContext()
        self._plant_contexts = [p.GetMyContextFromRoot(self._context) for p in self._plants]
        self._scene_context = scene_graph.GetMyContextFromRoot(self._context)
        # geometry id -> (robot, body): body 0 the platform box, i link i
        self._bodies = {gid: (k, i) for k, plant in enumerate(self._plants)
                        for i, gid in enumerate(plant.geometry.bodies)}
        self._link_radius = [plant.geometry.link_radius for plant in self._plants]

    def ours(self, xs) -> dict:
        """{(a, i, b, j): our distance} between body i of robot a and body j of robot b, a < b."""
        from lbcs_drake.model import team

        distances = {}
        for a, b in pair_indices(len(xs)):
            pd = team.pair_distances(xs[a], self._params[a], xs[b], self._params[b])
            distances[(a, 0, b, 0)] = float(pd.platforms.distance[0, 0])
            for j, d in enumerate(pd.sides_links.distance.min(axis=0), start=1):
                distances[(a, 0, b, j)] = float(d)
            for i, d in enumerate(pd.links_sides.distance.min(axis=1), start=1):
                distances[(a, i, b, 0)] = float(d)
            for (i, j), d in np.ndenumerate(pd.links_links.distance):
                distances[(a, i + 1, b, j + 1)] = float(d)
        return distances

    def drake(self, xs) -> tuple[dict, dict]:
        """Drake's distance per pair, the capsules' radii added back, and per pair whether
        each box witness lies on a side face (True where there is no box)."""
        for plant, context, x in zip(self._plants, self._plant_contexts, xs, strict=True):
            plant.set_state(context, x)
        query = self._scene_graph.get_query_output_port().Eval(self._scene_context)
        distances, on_side = {}, {}
        for pair in query.ComputeSignedDistancePairwiseClosestPoints():
            (a, i), (b, j) = self._bodies[pair.id_A], self._bodies[pair.id_B]
            p_A, p_B = pair.p_ACa, pair.p_BCb
            if a > b:
                (a, i, p_A), (b, j, p_B) = (b, j, p_B), (a, i, p_A)
            radii = (self._link_radius[a] if i else 0.0) + (self._link_radius[b] if j else 0.0)
            key = (a, i, b, j)
            distances[key] = pair.distance + radii
            side = True
            for robot, body, p in ((a, i, p_A), (b, j, p_B)):
                if body == 0 and (i != 0 or j != 0):  # a box against a link
                    R = self._params[robot].robot
                    half = np.array([R.half_length, R.half_width])
                    side = side and bool(np.any(np.abs(p[:2]) >= half - SIDE_FACE_SLACK))
            on_side[key] = side
        for a, b in pair_indices(len(xs)):
            distances[(a, 0, b, 0)] = min(distances[(a, 0, b, 0)],
                                          self._boxes(query, xs, a, b))
        return distances, on_side

    def _boxes(self, query, xs, a, b) -> float:
        """Drake's distance between robots a's and b's platform boxes by its exact point
        query: the boxes stand on the ground with overlapping heights, so their distance is
        that of the nearest vertical edge of one to the other, and the query of the edges'
        points at a common height gives it. (Drake's pairwise box–box query, GJK, can stop
        at two corners where two faces are parallel: 13.69 ft for 13 ft, head-on.)"""
        height = 0.5 * min(self._params[a].robot.base_height, self._params[b].robot.base_height)
        best = math.inf
        for one, other in ((a, b), (b, a)):
            x, R = xs[one], self._params[one].robot
            h, r = platform_axes(x[2])
            box = self._plants[other].geometry.platform
            for sh, sr in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                corner = np.array([x[0], x[1], 0.0]) + sh * R.half_length * np.asarray(h) \
                    + sr * R.half_width * np.asarray(r)
                corner[2] = height
                for d in query.ComputeSignedDistanceToPoint(corner):
                    if d.id_G == box:
                        best = min(best, d.distance)
        return best

    def refine(self, query, xs, key) -> float:
        """Drake's distance of a pair with a link by its exact point query, at the state last
        passed to :meth:`drake`: the distance from a point of the link's axis to the other
        body is convex along the axis, and its minimum (golden-section search), the other's
        capsule radius added back, is the pair's distance between the link's segment and the
        other body. (The pairwise query is GJK's upper bound, up to ~1e-4 ft too far.)"""
        a, i, b, j = key
        (robot, link), (other, body) = ((b, j), (a, i)) if j else ((a, i), (b, j))
        joints = joint_positions(xs[robot], self._params[robot].robot)
        start, end = joints[link - 1], joints[link]
        gid = self._plants[other].geometry.bodies[body]

        best = segment_distance_to_body(query, start, end, gid)
        return best + (self._link_radius[other] if body else 0.0)

    def compare(self, states) -> dict:
        """The cross-check at every team state (one (2n_k+7,) array per robot each): the
        summary's ``distance_crosscheck_*`` fields."""
        max_error, worst, samples = 0.0, "", 0
        top_face = violations = penetrating = refined = 0
        pairwise_max_error = 0.0
        for t, xs in enumerate(states):
            samples += 1
            ours = self.ours(xs)
            drake, on_side = self.drake(xs)
            if set(drake) != set(ours):
                raise RuntimeError("SceneGraph did not report every pair of two robots' bodies")
            query = self._scene_graph.get_query_output_port().Eval(self._scene_context)
            for key, d_ours in ours.items():
                d_drake = drake[key]
                if (key[1] or key[3]) and on_side[key] and d_ours >= 0.0 and d_drake >= 0.0:
                    pairwise_max_error = max(pairwise_max_error, abs(d_ours - d_drake))
                    if abs(d_ours - d_drake) > REFINE_THRESHOLD:
                        d_drake = min(d_drake, self.refine(query, xs, key))
                        refined += 1
                if d_ours < 0.0 or d_drake < 0.0:
                    penetrating += 1
                    continue
                if not on_side[key]:
                    top_face += 1
                    violations += int(d_ours < d_drake - CAPSULE_TOLERANCE)
                    continue
                error = abs(d_ours - d_drake)
                if error > max_error or not worst:
                    a, i, b, j = key
                    body = ["platform", *(f"link {n}" for n in range(1, 16))]
                    max_error = max(max_error, error)
                    worst = (f"robot {a}'s {body[i]} / robot {b}'s {body[j]} at sample {t}: "
                             f"ours {d_ours:.9g} ft, Drake's {d_drake:.9g} ft")
        ok = max_error <= CAPSULE_TOLERANCE and violations == 0
        return {
            "distance_crosscheck_ok": ok,
            "distance_crosscheck_max_error": max_error,
            "distance_crosscheck_samples": samples,
            "distance_crosscheck_pairs": len(self._bodies) and sum(
                (1 + self._params[a].n) * (1 + self._params[b].n)
                for a, b in pair_indices(len(self._params))),
            "distance_crosscheck_top_face": top_face,
            "distance_crosscheck_top_face_violations": violations,
            "distance_crosscheck_penetrating": penetrating,
            "distance_crosscheck_worst": worst,
            "distance_crosscheck_pairwise_max_error": pairwise_max_error,
            "distance_crosscheck_refined": refined,
        }


def _add_crosscheck(result: TeamResult, params_list, pair_params: PairParameters) -> None:
    """Drake's distances against ours along the logs, into the summary: the robots' pairs
    in the team's fields, each robot's obstacles in its ``robots_summary`` entry."""
    summary = result.summary
    notes = []
    if result.robot_count > 1:
        index = select_samples(result.pair_clearance)
        states = [[s[i] for s in result.states] for i in index]
        fields = TeamDistanceCrosscheck(params_list).compare(states)
        summary.update(fields)
        if not fields["distance_crosscheck_ok"]:
            notes.append(f"robot-robot distance cross-check MISMATCH: max error "
                         f"{fields['distance_crosscheck_max_error']:.2g} ft "
                         f"({fields['distance_crosscheck_worst']})")
    for k, single in enumerate(config.robot_scenarios(result.scenario)):
        index = select_samples(result.clearances[k])
        report = crosscheck_states(single, result.states[k][index])
        entry = summary["robots_summary"][k]
        entry["distance_crosscheck_ok"] = bool(report.ok)
        entry["distance_crosscheck_max_error"] = float(report.max_error)
        if not report.ok:
            notes.append(f"robot {k}: " + report.message())
    if notes:
        summary["message"] += "; " + "; ".join(notes)
