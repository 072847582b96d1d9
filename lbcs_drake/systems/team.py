"""A team of mobile manipulators in one diagram: the team's law (13) as Drake LeafSystems.

:class:`TeamController` is the counterpart of
:class:`~lbcs_drake.systems.controller.LbcsController` for several robots in one workspace, a
thin adapter over :func:`lbcs_drake.model.team.team_evaluate`: it reads every robot's state,
evaluates L_team, its gradients and the team's law once per context in a cache entry (by the
compiled kernel, :func:`~lbcs_drake.model.team.team_evaluate_fast`, where it is available), and
gives the controls of the robots it owns. Each owned robot in the latched two-step mode
(ERRATA E11) holds its phase as discrete state, switched once, for good, by a witness
function on its own d − c, or by the initialization event when it starts inside its disc.

:func:`build_team_diagram` wires one :class:`~lbcs_drake.systems.plant.MobileManipulatorPlant`
per robot and, by default, one controller per robot: robot k's controller owns robot k (its
control, its phase, its witness), reads every state and the other robots' phases from their
controllers, since law (13) for robot a reads ∂L_team/∂x_a, whose pair terms are weighted by
G_a + G_b. The K controllers share one :class:`TeamEvaluations`, a memo of the team's
evaluation, so the team is evaluated once per state, not K times (some 70 µs for two robots
compiled, 3 ms in NumPy). ``per_robot=False`` wires one controller owning every robot instead; both give
the same controls to the bit. A robot switching its phase changes L_team through every pair
it is in, so its record (L_team just before and after) is the team's, from every state and
phase its controller reads.

Several robots share one SceneGraph when each plant registers its geometry under its own
source name (``MobileManipulatorPlant(..., source_name=...)``; :mod:`lbcs_drake.run.team`
does so and cross-checks the robot–robot distances against Drake's queries).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import SceneGraph
from pydrake.systems.framework import (
    Diagram,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.team import (
    PairParameters,
    TeamEvaluation,
    TeamFastParameters,
    team_evaluate,
    team_evaluate_fast,
    team_lyapunov,
)
from lbcs_drake.systems import scene
from lbcs_drake.systems.modes.latch import LYAPUNOV_AFTER, LYAPUNOV_BEFORE, PHASE, SWITCH_TIME
from lbcs_drake.systems.plant import MobileManipulatorPlant

# Each latched robot's discrete state has the elements of the single controller's latch
# (PHASE, SWITCH_TIME, LYAPUNOV_BEFORE, LYAPUNOV_AFTER); the L recorded is the team's.


@dataclasses.dataclass(frozen=True)
class TeamRobot:
    """One robot of a team: its parameters and where it starts."""

    params: LbcsParameters  # its goal, obstacles, gains and two-step mode
    initial_state: np.ndarray  # x(0), (2n+7,), the paper's order

    def __post_init__(self):
        size = StateIndex(self.params.n).size
        x0 = np.array(self.initial_state, dtype=float)
        if x0.shape != (size,):
            raise ValueError(f"a robot of {self.params.n} links starts from {size} numbers, "
                             f"got shape {x0.shape}")
        x0.setflags(write=False)
        object.__setattr__(self, "initial_state", x0)

    @classmethod
    def from_scenario(cls, scenario, params: LbcsParameters | None = None) -> TeamRobot:
        """The robot of a single-robot ``config.Scenario``: its parameters (or ``params``,
        e.g. with another goal) and its start pose at rest."""
        params = LbcsParameters.from_scenario(scenario) if params is None else params
        return cls(params, params.initial_state(scenario))


def pair_indices(count: int) -> list[tuple[int, int]]:
    """The pairs a < b of a team of ``count`` robots, in the order of ``pair_clearance``."""
    return [(a, b) for a in range(count) for b in range(a + 1, count)]


class TeamEvaluations:
    """A memo of :func:`team_evaluate` at the latest team states, shared by the controllers
    of one team: a pure function's results, not state. With one controller per robot, every
    controller evaluates the whole team at the same states and phases; the first computes,
    the others read. The integrator asks again for states it has evaluated, too (a rejected
    step restarts at its first state).

    Args:
        params_list: one :class:`LbcsParameters` per robot.
        pair_params: the terms between every two robots.
        size: how many evaluations it remembers.
        compiled: evaluate with the compiled kernel
            (:func:`~lbcs_drake.model.team.team_evaluate_fast`, a
            :class:`~lbcs_drake.model.team.TeamKernelEvaluation`) or the NumPy reference
            (:func:`~lbcs_drake.model.team.team_evaluate`); None: the kernel where it is
            available (``kernel.AVAILABLE``), as the single controller chooses.
    """

    def __init__(self, params_list: Sequence[LbcsParameters], pair_params: PairParameters,
                 size: int = 8, compiled: bool | None = None):
        self.params = tuple(params_list)
        self.pair_params = pair_params
        self._size = int(size)
        self._memo = {}
        self.compiled = bool(kernel.AVAILABLE if compiled is None else compiled)
        self._fast = TeamFastParameters(self.params, pair_params) if self.compiled else None

    def __call__(self, xs: Sequence[np.ndarray], phases: Sequence[int]) -> TeamEvaluation:
        """The team's evaluation at states xs in phases."""
        key = (tuple(np.asarray(x, dtype=float).tobytes() for x in xs), tuple(phases))
        memo = self._memo
        ev = memo.get(key)
        if ev is None:
            if self._fast is not None:
                ev = team_evaluate_fast(xs, self._fast, phases)
            else:
                ev = team_evaluate(xs, self.params, self.pair_params, list(phases))
            if len(memo) >= self._size:
                del memo[next(iter(memo))]  # the oldest
            memo[key] = ev
        return ev


class TeamController(LeafSystem):
    """The team's law (13) for some or all robots of a team (:mod:`lbcs_drake.model.team`).

    The controller *owns* robots: it gives their controls and holds their phases. It reads
    every robot's state, and the phase of each robot it does not own from that robot's
    controller, for law (13) of any robot reads the whole team (the pair terms are weighted
    by G_a + G_b). Owning every robot (the default) it is the team's one controller; owning
    robot k alone, it is robot k's controller, one of K that share one :class:`TeamEvaluations`
    so the team is evaluated once per state (:func:`build_team_diagram`, ``per_robot``).

    Inputs:

    - ``state_<j>`` (2n_j+7), every robot j = 0..K−1: its state in the paper's order.
    - ``phase_<j>`` (1), every robot j not owned: its phase (1 or 2), from the ``phase``
      output of the controller that owns it.

    Outputs (each reads one cache entry, the team's evaluation once per context):

    - ``control_<k>`` (n_k+3), every owned robot k: its (ρ1, ρ2, σ0..σn), the team's law (13).
    - ``lyapunov`` (3): (L_team, dL_team/dt = Σ_a ∇_a L_team · f(x_a, u_a), the team's
      dissipation −Σ_a (δ v_a² + δ ϖ_a² + Σ δ ω_ai²)), as the single controller's port.
    - ``pair_clearance`` (K(K−1)/2): per pair a < b (:func:`pair_indices`), the smallest
      d − r over the two robots' bodies [ft].
    - ``phase`` (one per owned robot, in order): its two-step phase, 1 before its switch, 2
      after: the latch's discrete state in the latched mode (no direct feedthrough), else
      whether its platform is in its disc d ≤ c.

    Each owned latched robot k declares one discrete group (phase, switch time, L_team just
    before, L_team just after the switch), switched by the witness function "robot k reaches
    its switch disc (d - c)" or, if it starts inside the disc, by the initialization event.
    The record's L_team after the switch holds the switches of the same instant made by this
    controller, not those another controller makes at that instant (Drake computes every
    system's update from the context before the event).

    .. pydrake_system::

        name: TeamController
        input_ports:
        - state_<j>
        - phase_<j>
        output_ports:
        - control_<k>
        - lyapunov
        - pair_clearance
        - phase
    """

    def __init__(self, params_list: Sequence[LbcsParameters], pair_params: PairParameters,
                 robots: Sequence[int] | None = None,
                 evaluations: TeamEvaluations | None = None):
        """
        Args:
            params_list: one :class:`LbcsParameters` per robot (at least one).
            pair_params: the terms between every two robots.
            robots: the indices of the robots it owns, at least one; None: every robot.
            evaluations: the team's :class:`TeamEvaluations`, shared with the team's other
                controllers (with the same parameters); None: its own.
        """
        super().__init__()
        if not params_list:
            raise ValueError("a team has at least one robot")
        self._params = tuple(params_list)
        self._pair_params = pair_params
        count = len(self._params)
        owned = tuple(range(count)) if robots is None else tuple(sorted(set(robots)))
        if not owned or not all(0 <= k < count for k in owned):
            raise ValueError(f"a controller owns some of robots 0..{count - 1}, got {robots}")
        self._owned = owned
        if evaluations is None:
            evaluations = TeamEvaluations(self._params, pair_params)
        elif (len(evaluations.params) != count
              or any(a is not b for a, b in zip(evaluations.params, self._params, strict=True))
              or evaluations.pair_params is not pair_params):
            raise ValueError("the shared evaluations are of another team (the same parameter "
                             "objects are expected)")
        self._evaluations = evaluations
        self._state_ports = tuple(
            self.DeclareVectorInputPort(f"state_{k}", StateIndex(P.n).size)
            for k, P in enumerate(self._params)
        )
        # the phases of the robots others own, from their controllers
        self._phase_ports = tuple(
            None if k in owned else self.DeclareVectorInputPort(f"phase_{k}", 1)
            for k in range(count)
        )
        # the owned latched robots' phases: one discrete group each (None: not held here)
        self._latches = tuple(
            self.DeclareDiscreteState(np.array([1.0, np.nan, np.nan, np.nan]))
            if k in owned and P.two_step == "latched" else None
            for k, P in enumerate(self._params)
        )
        self._witnesses = tuple(
            None if index is None else self.MakeWitnessFunction(
                f"robot {k} reaches its switch disc (d - c)",
                WitnessFunctionDirection.kPositiveThenNonPositive,
                functools.partial(self._switch_guard, k),
                UnrestrictedUpdateEvent(functools.partial(self._switch, k)),
            )
            for k, index in enumerate(self._latches)
        )
        if any(index is not None for index in self._latches):
            self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        input_tickets = {self.input_port_ticket(port.get_index())
                         for port in self._state_ports + self._phase_ports if port is not None}
        latch_tickets = {self.discrete_state_ticket(index) for index in self._latches
                         if index is not None}
        self._evaluation = self.DeclareCacheEntry(
            "the team's evaluation: L_team, its gradients and law (13)",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone,
                          calc=self._calc_evaluation),
            prerequisites_of_calc=input_tickets | latch_tickets,
        )
        ticket = {self._evaluation.ticket()}
        for k in owned:
            self.DeclareVectorOutputPort(
                f"control_{k}", StateIndex(self._params[k].n).control_size,
                functools.partial(self._calc_control, k), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("lyapunov", 3, self._calc_lyapunov,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("pair_clearance", len(pair_indices(count)),
                                     self._calc_pair_clearance, prerequisites_of_calc=ticket)
        # a held phase is the discrete state alone; a geometric one reads its robot's state
        phase_tickets = latch_tickets | {
            self.input_port_ticket(self._state_ports[k].get_index())
            for k in owned if self._latches[k] is None
        }
        self.DeclareVectorOutputPort("phase", len(owned), self._calc_phase,
                                     prerequisites_of_calc=phase_tickets or
                                     {self.nothing_ticket()})

    @property
    def params(self) -> tuple[LbcsParameters, ...]:
        """The robots' parameters, in the team's order."""
        return self._params

    @property
    def pair_params(self) -> PairParameters:
        return self._pair_params

    @property
    def robot_count(self) -> int:
        return len(self._params)

    @property
    def owned(self) -> tuple[int, ...]:
        """The robots whose controls and phases this controller gives, in order."""
        return self._owned

    @property
    def evaluations(self) -> TeamEvaluations:
        return self._evaluations

    def witness(self, k: int):
        """Robot k's witness function of its switch disc (None unless latched and owned)."""
        return self._witnesses[k]

    # ---- the phases ----

    def phases(self, context) -> list[int]:
        """Every robot's two-step phase in force in this context (1 or 2)."""
        return [self._phase(context, k) for k in range(self.robot_count)]

    def _phase(self, context, k: int) -> int:
        index, port = self._latches[k], self._phase_ports[k]
        if port is not None:
            return int(port.Eval(context)[0])
        if index is None:
            return potentials.phase_of(self._state_ports[k].Eval(context), self._params[k])
        return int(context.get_discrete_state(index).GetAtIndex(PHASE))

    def switch_records(self, context) -> dict[int, tuple[float, float, float]]:
        """Per owned robot, (switch time, L_team before, L_team after) of its latched switch;
        NaN before it happens or for a robot not latched."""
        records = {}
        for k in self._owned:
            index = self._latches[k]
            if index is None:
                records[k] = (math.nan, math.nan, math.nan)
                continue
            v = context.get_discrete_state(index).CopyToVector()
            records[k] = (v[SWITCH_TIME], v[LYAPUNOV_BEFORE], v[LYAPUNOV_AFTER])
        return records

    def DoGetWitnessFunctions(self, context):
        return [w for k, w in enumerate(self._witnesses)
                if w is not None and self._phase(context, k) == 1]

    def _switch_guard(self, k: int, context) -> float:
        x = self._state_ports[k].Eval(context)
        e0, c = self._params[k].pseudo_target, self._params[k].switch_distance
        return math.hypot(x[0] - e0[0], x[1] - e0[1]) - c

    def _latch(self, k: int, context, state) -> None:
        """Robot k's phase 2 from now on; the phases this controller holds are read from
        ``state``, so its robots switching at one instant see each other's switches in
        order."""
        xs = self._states(context)
        phases = [
            self._phase(context, j) if index is None
            else int(state.get_discrete_state().get_vector(index).GetAtIndex(PHASE))
            for j, index in enumerate(self._latches)
        ]
        before = team_lyapunov(xs, self._params, self._pair_params, phases)
        phases[k] = 2
        after = team_lyapunov(xs, self._params, self._pair_params, phases)
        state.get_mutable_discrete_state(self._latches[k]).SetFromVector(
            [2.0, context.get_time(), before, after])

    def _switch(self, k: int, context, event, state):
        if int(state.get_discrete_state().get_vector(self._latches[k]).GetAtIndex(PHASE)) == 1:
            self._latch(k, context, state)
        return EventStatus.Succeeded()

    def _initialize(self, context, state):
        for k, index in enumerate(self._latches):
            x = self._state_ports[k].Eval(context)
            if index is not None and potentials.phase_of(x, self._params[k]) == 2:
                self._latch(k, context, state)
        return EventStatus.Succeeded()

    # ---- the evaluation, once per context ----

    def _states(self, context) -> list[np.ndarray]:
        return [port.Eval(context) for port in self._state_ports]

    def cached_evaluation(self, context) -> TeamEvaluation:
        """The cache entry's :class:`~lbcs_drake.model.team.TeamEvaluation` in this context."""
        return self._evaluation.Eval(context)

    def _calc_evaluation(self, context, abstract_value):
        abstract_value.set_value(self._evaluations(self._states(context), self.phases(context)))

    # ---- outputs ----

    def _calc_control(self, k: int, context, output):
        output.SetFromVector(self.cached_evaluation(context).controls[k])

    def _calc_lyapunov(self, context, output):
        ev = self.cached_evaluation(context)
        output.SetFromVector([ev.lyapunov, ev.lyapunov_rate, ev.dissipation])

    def _calc_pair_clearance(self, context, output):
        output.SetFromVector([p.clearance for p in self.cached_evaluation(context).pairs])

    def _calc_phase(self, context, output):
        output.SetFromVector(np.array([self._phase(context, k) for k in self._owned],
                                      dtype=float))


class TeamHandles(typing.NamedTuple):
    """The blocks of :func:`build_team_diagram`."""

    plants: tuple[MobileManipulatorPlant, ...]  # robot k's plant, named plant_<k>
    #: the team's one controller, or robot k's controller (``controller_<k>``) at k
    controllers: tuple[TeamController, ...]
    #: "state_<k>" per robot, "lyapunov", "phase" and, of two robots or more,
    #: "pair_clearance"; empty without a log period
    loggers: dict[str, VectorLogSink]
    robots: tuple[TeamRobot, ...]
    pair_params: PairParameters
    #: with a Meshcat: the SceneGraph of every robot and the obstacles, and its visualizer
    scene_graph: SceneGraph | None = None
    visualizer: object = None

    def controller_of(self, k: int) -> TeamController:
        """The controller that owns robot k."""
        return next(c for c in self.controllers if k in c.owned)

    def switch_records(self, root_context) -> list[tuple[float, float, float]]:
        """Per robot, (switch time, L_team before, L_team after) of its latched switch, from
        the diagram's context; NaN before it happens or for a robot not latched."""
        records = {}
        for controller in self.controllers:
            records.update(controller.switch_records(
                controller.GetMyContextFromRoot(root_context)))
        return [records[k] for k in range(len(self.robots))]


def build_team_diagram(
    robots: Sequence[TeamRobot], pair_params: PairParameters, log_period: float | None = None,
    per_robot: bool = True, compiled: bool | None = None, meshcat=None,
    publish_period: float = 0.1,
) -> tuple[Diagram, TeamHandles]:
    """Wires one plant (system (3)) per robot and the team's law (13).

    Args:
        robots: the team, in order: robot k's plant is ``plant_<k>`` and starts at its
            ``initial_state``.
        pair_params: the terms between every two robots.
        log_period: the loggers' publish period [s]; None: no loggers.
        per_robot: one :class:`TeamController` per robot (``controller_<k>``, owning robot
            k, reading every state and the other robots' phases, sharing one
            :class:`TeamEvaluations`); False: one for the team (``team_controller``).
        compiled: evaluate the team's law with the compiled kernel; None: where it is
            available (:class:`TeamEvaluations`).
        meshcat: a ``pydrake.geometry.Meshcat`` to show the team in: a SceneGraph then holds
            every robot's geometry (robot k under the source ``robot_<k>``, in its colour
            ``scene.robot_rgba(k)``) and the shared obstacles, shown by a MeshcatVisualizer;
            None: no geometry (the fast diagram).
        publish_period: the visualizer's period [s].

    Returns:
        (diagram, handles). The diagram exports ``state_<k>`` and ``control_<k>`` per robot,
        and the team's ``lyapunov``, ``pair_clearance`` and ``phase`` (K, every robot's).
    """
    robots = tuple(robots)
    params_list = [robot.params for robot in robots]
    count = len(robots)
    builder = DiagramBuilder()
    scene_graph = None
    if meshcat is not None:
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        scene.register_environment(scene_graph, params_list[0])  # the obstacles are shared
        scene.register_team_goals(scene_graph, params_list)
    # the robots, system (3) each, at their starts
    plants = tuple(
        builder.AddNamedSystem(f"plant_{k}", MobileManipulatorPlant(
            robot.params.robot, robot.initial_state, scene_graph=scene_graph,
            source_name=f"robot_{k}", platform_rgba=scene.robot_rgba(k),
            link_rgba=scene.robot_rgba(k, shade=0.6)))
        for k, robot in enumerate(robots)
    )
    visualizer = None
    if scene_graph is not None:
        from lbcs_drake.systems import visualization

        for plant in plants:
            builder.Connect(plant.GetOutputPort("geometry_pose"),
                            scene_graph.get_source_pose_port(plant.geometry.source))
        visualizer = visualization.add_team_view(builder, scene_graph, params_list[0],
                                                 meshcat, publish_period)
    # the team's law (13): one controller per robot over one shared evaluation, or one
    evaluations = TeamEvaluations(params_list, pair_params, compiled=compiled)
    if per_robot:
        controllers = tuple(
            builder.AddNamedSystem(f"controller_{k}", TeamController(
                params_list, pair_params, robots=[k], evaluations=evaluations))
            for k in range(count)
        )
    else:
        controllers = (builder.AddNamedSystem(
            "team_controller", TeamController(params_list, pair_params, evaluations=evaluations)),)
    # every controller reads every state; robot k's control drives plant k
    for controller in controllers:
        for k, plant in enumerate(plants):
            builder.Connect(plant.GetOutputPort("state"),
                            controller.GetInputPort(f"state_{k}"))
        for k in controller.owned:
            builder.Connect(controller.GetOutputPort(f"control_{k}"),
                            plants[k].GetInputPort("control"))
    # each robot's phase, from its owner to the controllers that read it
    for owner in controllers:
        for reader in controllers:
            if reader is not owner:
                (k,) = owner.owned
                builder.Connect(owner.GetOutputPort("phase"),
                                reader.GetInputPort(f"phase_{k}"))
    if per_robot and count > 1:
        # the team's phases as one vector, in the robots' order
        phases = builder.AddNamedSystem("phases", Multiplexer([1] * count))
        for k, controller in enumerate(controllers):
            builder.Connect(controller.GetOutputPort("phase"), phases.get_input_port(k))
        phase_port = phases.get_output_port(0)
    else:
        phase_port = controllers[0].GetOutputPort("phase")
    # the team's L and pair clearances: every controller gives the same; the first's
    team_ports = {"lyapunov": controllers[0].GetOutputPort("lyapunov"),
                  "pair_clearance": controllers[0].GetOutputPort("pair_clearance"),
                  "phase": phase_port}

    # loggers, at the log period only
    loggers = {}
    if log_period is not None:
        for k, plant in enumerate(plants):
            loggers[f"state_{k}"] = LogVectorOutput(plant.GetOutputPort("state"), builder,
                                                    log_period)
        for name, port in team_ports.items():
            if port.size() > 0:
                loggers[name] = LogVectorOutput(port, builder, log_period)
        for name, logger in loggers.items():
            logger.set_name(f"{name}_logger")

    # the exported ports, for a team inside a larger diagram
    for k, plant in enumerate(plants):
        builder.ExportOutput(plant.GetOutputPort("state"), f"state_{k}")
        builder.ExportOutput(_control_port(controllers, k), f"control_{k}")
    for name, port in team_ports.items():
        builder.ExportOutput(port, name)

    diagram = builder.Build()
    diagram.set_name("lbcs_team")
    return diagram, TeamHandles(plants, controllers, loggers, robots, pair_params, scene_graph,
                                visualizer)


def _control_port(controllers, k: int):
    """Robot k's ``control_<k>`` output, of the controller that owns it."""
    return next(c for c in controllers if k in c.owned).GetOutputPort(f"control_{k}")
