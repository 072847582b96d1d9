"""The resolved problem: a scenario turned, once, into the numbers every block of a run reads.

A ``config.Scenario`` is what a file says; a :class:`Problem` is what the run computes with:
law (13)'s :class:`~lbcs_drake.model.potentials.LbcsParameters` (the robot's geometry among
them), x(0), the settings of every mode group of the controller (the escape, ERRATA E16; the
damping boost, E20; the barrier ratchet, E13; the two-step mode, E11, and a phase held for
good, the route planned through free space, E23), the goal pose's verdict and the choice of
an ``auto`` pseudo-target (:mod:`lbcs_drake.model.goal`) and the run's own settings
(duration, tolerances, the integrator's configuration).
:func:`resolve` builds it at the top of a run and everything downstream — the builders, the
monitor, the cross-check — takes it, so ``LbcsParameters.from_scenario`` runs once per run.

Duck-typed on the scenario (this floor does not import ``config``): :func:`resolve` reads the
attributes a ``config.Scenario`` has. Pure Python; no Drake systems.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.goal import AutoChoice, GoalPose, choose_pseudo_target, pose_verdict
from lbcs_drake.model.kinematics import RobotGeometry
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.route import (
    PLANNERS,
    Route,
    RouteSettings,
    enclosure,
    floor_plan,
    plan_route,
)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What the run itself needs of ``config.Simulation``, as the scenario gives it."""

    duration: float  # longest simulated time [s]
    convergence_tolerance: float  # distance counted as arrived [ft], speeds [ft/s], [rad/s]
    stall_time: float  # time without progress within one mode that is a stall (E12) [s]
    log_period: float  # sampling period of the logs [s]
    minimum_step_size: float  # the smallest step where no barrier is in reach (E7); 0: none [s]
    reject_crossing_steps: bool  # redo a step that ends across a bounded barrier (E21)
    simulator_config: object  # Drake's ``SimulatorConfig`` (integrator, accuracy, steps)

    @classmethod
    def from_config(cls, simulation) -> RunSettings:
        """From a ``config.Simulation``; the values are kept as given."""
        return cls(**{f.name: getattr(simulation, f.name) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A scenario resolved for a run (:func:`resolve`). Read-only: share it, do not copy it."""

    scenario: object  # the ``config.Scenario`` it was resolved from (saved beside the run)
    params: LbcsParameters  # law (13)'s numbers, the robot's geometry among them
    initial_state: np.ndarray  # x(0), the start pose at rest, (2n+7,), read-only
    controller: str  # the scenario's ``controller`` key: "lbcs" or "cbf_qp"
    escape: EscapeSettings  # the escape (ERRATA E16)
    damping: DampingSettings  # the damping boost (ERRATA E20)
    barrier_ratchet: float  # the ratchet's ratio r (ERRATA E13); 0: off [-]
    fixed_phase: int | None  # the latched mode's phase held for good; None: switched
    run: RunSettings  # the run's own settings
    route: RouteSettings = dataclasses.field(default_factory=RouteSettings)  # ERRATA E23
    route_plan: Route | None = None  # the route planned before the run, if route.mode plan
    #: a pose at the pseudo-target inside D with the arm on its target, searched before the run
    #: with route.mode plan (:func:`lbcs_drake.model.goal.pose_verdict`); None otherwise
    goal_pose: GoalPose | None = None
    #: the choice of ``goal: {pseudo_target: auto}`` (:func:`~lbcs_drake.model.goal.
    #: choose_pseudo_target`); None when the scenario gives the pseudo-target
    pseudo_target_auto: AutoChoice | None = None

    @property
    def unreachable(self) -> str:
        """Why the goal cannot be reached, found before the run ("" when nothing says so):
        no route for the platform (the obstacles that close the way are named), no
        pseudo-target found for ``pseudo_target: auto``, or no pose at the pseudo-target inside
        D with the arm on its target (the obstacle too close, or the best pose's worst
        constraint)."""
        if self.route_plan is not None and not self.route_plan.found:
            return self.route_plan.reason
        if self.pseudo_target_auto is not None and not self.pseudo_target_auto.found:
            return self.pseudo_target_auto.reason
        if self.goal_pose is not None and not self.goal_pose.found:
            return self.goal_pose.reason
        return ""

    @property
    def route_waypoints(self):
        """(settings, waypoints, radii) of the route the controller drives, or None."""
        if self.route_plan is None or not self.route_plan.found:
            return None
        return self.route, self.route_plan.waypoints, self.route_plan.radii

    @property
    def robot(self) -> RobotGeometry:
        """The robot's dimensions (those of :attr:`params`)."""
        return self.params.robot

    @property
    def two_step(self) -> str:
        """The two-step mode (ERRATA E11), one of ``potentials.TWO_STEP_MODES``."""
        return self.params.two_step

    @property
    def n(self) -> int:
        return self.params.n


def plan_way(params: LbcsParameters, start, heading: float, settings: RouteSettings,
             planner: str, *, plan=None, straight: bool = True, avoid=(),
             goal_tolerance: float | None = None) -> Route:
    """The platform's route from ``start`` (x, y) [ft], facing ``heading`` [rad], to the
    pseudo-target, by ``planner``: ``grid`` (:func:`lbcs_drake.model.route.plan_route`) or
    ``poses`` (:func:`lbcs_drake.model.lattice.plan_pose_route`, ERRATA E26), with the
    settings' cell, longest leg and waypoint radius; ``plan``: the floor plan, if built;
    ``straight``: whether a straight way with room is the pseudo-target alone (False: it is
    searched and cut into legs all the same, ERRATA E30); ``avoid``: (K, 2) waypoints to
    keep off where the search can (ERRATA E31); ``goal_tolerance``: how near the
    pseudo-target the pose search ends [ft] (None: ``lattice.GOAL_TOLERANCE``; ERRATA E33).
    A start that stands round an obstacle it cannot leave has no route (ERRATA E27,
    :func:`lbcs_drake.model.route.enclosure`)."""
    if planner not in PLANNERS:
        raise ValueError(f"route planner must be one of {', '.join(PLANNERS)}, got {planner!r}")
    if plan is None:
        plan = floor_plan(params, settings.resolution, anchor=settings.anchor_margin)
    enclosed = enclosure(params, start, heading, params.pseudo_target, prints=plan.prints)
    if enclosed is not None:  # an obstacle inside the platform's outline (ERRATA E27)
        return enclosed
    options = {"resolution": settings.resolution, "max_leg": settings.max_leg, "plan": plan,
               "straight": straight, "avoid": avoid}
    if planner == "grid":
        return plan_route(params, start, params.pseudo_target, **options)
    from lbcs_drake.model import lattice  # numba at import: only for a pose route

    tolerance = lattice.GOAL_TOLERANCE if goal_tolerance is None else goal_tolerance
    return lattice.plan_pose_route(params, start, heading, params.pseudo_target,
                                   waypoint_radius=settings.waypoint_radius,
                                   goal_tolerance=tolerance, **options)


def resolve(scenario, *, params: LbcsParameters | None = None,
            fixed_phase: int | None = None) -> Problem:
    """The scenario's :class:`Problem`; a Problem is returned as it is.

    Args:
        scenario: a ``config.Scenario``, or a :class:`Problem`.
        params: the scenario's :class:`LbcsParameters` if the caller has them already (they
            are used instead of ``LbcsParameters.from_scenario``, and x(0) is built from them).
        fixed_phase: the latched mode's phase to hold for good (1 or 2); None: switched.

    Returns:
        The :class:`Problem`.
    """
    if isinstance(scenario, Problem):
        if params is None or params is scenario.params:  # the route and the choices stand
            if fixed_phase is None or fixed_phase == scenario.fixed_phase:
                return scenario
            return dataclasses.replace(scenario, fixed_phase=fixed_phase)
        return resolve(scenario.scenario, params=scenario.params if params is None else params,
                       fixed_phase=scenario.fixed_phase if fixed_phase is None else fixed_phase)
    params = LbcsParameters.from_scenario(scenario) if params is None else params
    initial_state = params.initial_state(scenario)
    initial_state.setflags(write=False)
    simulation = scenario.simulation
    controller = getattr(scenario, "controller", "lbcs")
    route = RouteSettings.from_config(getattr(scenario, "route", None))
    plan = pose = auto = None
    routed = route.enabled and controller == "lbcs"
    chosen = bool(getattr(scenario.goal, "pseudo_target_auto", None))
    floor = (floor_plan(params, route.resolution, anchor=route.anchor_margin)
             if routed or chosen else None)
    if chosen:  # chosen again as the loader chose it (deterministic), for the summary
        auto = choose_pseudo_target(params, initial_state[:2],
                                    simulation.convergence_tolerance, floor)
    if routed:  # planned once, before the run
        plan = plan_way(params, initial_state[:2], float(initial_state[2]), route,
                        route.planner, plan=floor)
        pose = pose_verdict(params, simulation.convergence_tolerance, floor)
    return Problem(
        scenario=scenario,
        params=params,
        initial_state=initial_state,
        controller=controller,
        escape=EscapeSettings.from_config(scenario.escape),
        damping=DampingSettings.from_config(scenario.damping),
        barrier_ratchet=simulation.barrier_ratchet,
        fixed_phase=fixed_phase,
        run=RunSettings.from_config(simulation),
        route=route,
        route_plan=plan,
        goal_pose=pose,
        pseudo_target_auto=auto,
    )
