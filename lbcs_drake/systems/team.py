"""A team of mobile manipulators in one diagram: the team's law (13) as one Drake LeafSystem.

:class:`TeamController` is the counterpart of
:class:`~lbcs_drake.systems.controller.LbcsController` for several robots in one workspace, a
thin adapter over :func:`lbcs_drake.model.team.team_evaluate`: it reads every robot's state,
evaluates L_team, its gradient and the team's law once per context in a cache entry, and
gives each robot its control. Each robot in the latched two-step mode (ERRATA E11) holds its
phase as discrete state, switched once, for good, by a witness function on its own d − c, or
by the initialization event when it starts inside its disc.

One controller for the team, not one per robot: law (13) for robot a reads ∂L_team/∂x_a,
whose pair terms are weighted by G_a + G_b, so every robot's control depends on every
robot's state and phase. K controllers would each evaluate the whole team (K times the cost
of an evaluation, some 15 ms for two robots in NumPy) or share one evaluation through an
abstract port; and a robot's phase switch changes L_team through every pair it is in, so its
record (L_team just before and after) needs the whole team's states and phases. The split
into one controller per robot over a shared evaluation is left for when the robots' views of
one another differ (sensing ranges, delays).

:func:`build_team_diagram` wires one :class:`~lbcs_drake.systems.plant.MobileManipulatorPlant`
per robot and the controller, with optional loggers. The robots' geometry is not registered
in a SceneGraph yet: the plant registers its geometry under one fixed source name.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    Diagram,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.team import PairParameters, TeamEvaluation, team_evaluate, team_lyapunov
from lbcs_drake.systems.plant import MobileManipulatorPlant

#: Elements of each latched robot's discrete state, as the single controller's latch
#: (:mod:`lbcs_drake.systems.modes.latch`): the L recorded is the team's.
PHASE, SWITCH_TIME, LYAPUNOV_BEFORE, LYAPUNOV_AFTER = range(4)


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


class TeamController(LeafSystem):
    """The team's law (13): every robot's control from L_team (:mod:`lbcs_drake.model.team`).

    Inputs ``state_<k>`` (2n_k+7), k = 0..K−1: robot k's state in the paper's order.

    Outputs (each reads one cache entry, :func:`team_evaluate` once per context):

    - ``control_<k>`` (n_k+3): robot k's (ρ1, ρ2, σ0..σn), the team's law (13).
    - ``lyapunov`` (3): (L_team, dL_team/dt = Σ_a ∇_a L_team · f(x_a, u_a), the team's
      dissipation −Σ_a (δ v_a² + δ ϖ_a² + Σ δ ω_ai²)), as the single controller's port.
    - ``pair_clearance`` (K(K−1)/2): per pair a < b (:func:`pair_indices`), the smallest
      d − r over the two robots' bodies [ft].
    - ``phase`` (K): each robot's two-step phase, 1 before its switch, 2 after: the latch's
      discrete state in the latched mode, else whether its platform is in its disc d ≤ c.

    Each latched robot k declares one discrete group (phase, switch time, L_team just before,
    L_team just after the switch), switched by the witness function "robot k reaches its
    switch disc (d - c)" or, if it starts inside the disc, by the initialization event.

    .. pydrake_system::

        name: TeamController
        input_ports:
        - state_0
        - state_1
        output_ports:
        - control_0
        - control_1
        - lyapunov
        - pair_clearance
        - phase
    """

    def __init__(self, params_list: Sequence[LbcsParameters], pair_params: PairParameters):
        """
        Args:
            params_list: one :class:`LbcsParameters` per robot (at least one).
            pair_params: the terms between every two robots.
        """
        super().__init__()
        if not params_list:
            raise ValueError("a team has at least one robot")
        self._params = tuple(params_list)
        self._pair_params = pair_params
        count = len(self._params)
        self._state_ports = tuple(
            self.DeclareVectorInputPort(f"state_{k}", StateIndex(P.n).size)
            for k, P in enumerate(self._params)
        )
        # the latched robots' phases: one discrete group each (None: the geometric phase)
        self._latches = tuple(
            self.DeclareDiscreteState(np.array([1.0, np.nan, np.nan, np.nan]))
            if P.two_step == "latched" else None
            for P in self._params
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
        state_tickets = {self.input_port_ticket(port.get_index()) for port in self._state_ports}
        latch_tickets = {self.discrete_state_ticket(index) for index in self._latches
                         if index is not None}
        self._evaluation = self.DeclareCacheEntry(
            "the team's evaluation: L_team, its gradients and law (13)",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone,
                          calc=self._calc_evaluation),
            prerequisites_of_calc=state_tickets | latch_tickets,
        )
        ticket = {self._evaluation.ticket()}
        self._control_ports = tuple(
            self.DeclareVectorOutputPort(
                f"control_{k}", StateIndex(P.n).control_size,
                functools.partial(self._calc_control, k), prerequisites_of_calc=ticket)
            for k, P in enumerate(self._params)
        )
        self.DeclareVectorOutputPort("lyapunov", 3, self._calc_lyapunov,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("pair_clearance", len(pair_indices(count)),
                                     self._calc_pair_clearance, prerequisites_of_calc=ticket)
        # a held phase is the discrete state alone; a geometric one reads its robot's state
        phase_tickets = latch_tickets | {
            self.input_port_ticket(port.get_index())
            for port, index in zip(self._state_ports, self._latches, strict=True)
            if index is None
        }
        self.DeclareVectorOutputPort("phase", count, self._calc_phase,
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

    def witness(self, k: int):
        """Robot k's witness function of its switch disc (None unless latched)."""
        return self._witnesses[k]

    # ---- the phases ----

    def phases(self, context) -> list[int]:
        """Each robot's two-step phase in force in this context (1 or 2)."""
        return [self._phase(context, k) for k in range(self.robot_count)]

    def _phase(self, context, k: int) -> int:
        index = self._latches[k]
        if index is None:
            return potentials.phase_of(self._state_ports[k].Eval(context), self._params[k])
        return int(context.get_discrete_state(index).GetAtIndex(PHASE))

    def switch_records(self, context) -> list[tuple[float, float, float]]:
        """Per robot, (switch time, L_team before, L_team after) of its latched switch; NaN
        before it happens or for a robot not latched."""
        records = []
        for index in self._latches:
            if index is None:
                records.append((math.nan, math.nan, math.nan))
                continue
            v = context.get_discrete_state(index).CopyToVector()
            records.append((v[SWITCH_TIME], v[LYAPUNOV_BEFORE], v[LYAPUNOV_AFTER]))
        return records

    def DoGetWitnessFunctions(self, context):
        return [w for k, w in enumerate(self._witnesses)
                if w is not None and self._phase(context, k) == 1]

    def _switch_guard(self, k: int, context) -> float:
        x = self._state_ports[k].Eval(context)
        e0, c = self._params[k].pseudo_target, self._params[k].switch_distance
        return math.hypot(x[0] - e0[0], x[1] - e0[1]) - c

    def _latch(self, k: int, context, state) -> None:
        """Robot k's phase 2 from now on; the phases of ``state`` are the ones in force, so
        robots switching at one instant see each other's switches in order."""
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
        abstract_value.set_value(team_evaluate(self._states(context), self._params,
                                               self._pair_params, self.phases(context)))

    # ---- outputs ----

    def _calc_control(self, k: int, context, output):
        output.SetFromVector(self.cached_evaluation(context).controls[k])

    def _calc_lyapunov(self, context, output):
        ev = self.cached_evaluation(context)
        output.SetFromVector([ev.lyapunov, ev.lyapunov_rate, ev.dissipation])

    def _calc_pair_clearance(self, context, output):
        output.SetFromVector([p.clearance for p in self.cached_evaluation(context).pairs])

    def _calc_phase(self, context, output):
        output.SetFromVector(np.array(self.phases(context), dtype=float))


class TeamHandles(typing.NamedTuple):
    """The blocks of :func:`build_team_diagram`."""

    plants: tuple[MobileManipulatorPlant, ...]  # robot k's plant, named plant_<k>
    controller: TeamController
    #: "state_<k>" per robot, "lyapunov", "pair_clearance" (two robots or more), "phase";
    #: empty without a log period
    loggers: dict[str, VectorLogSink]
    robots: tuple[TeamRobot, ...]
    pair_params: PairParameters


def build_team_diagram(
    robots: Sequence[TeamRobot], pair_params: PairParameters, log_period: float | None = None,
) -> tuple[Diagram, TeamHandles]:
    """Wires one plant (system (3)) per robot and the :class:`TeamController`.

    Args:
        robots: the team, in order: robot k's plant is ``plant_<k>`` and starts at rest at
            its ``initial_state``.
        pair_params: the terms between every two robots.
        log_period: the loggers' publish period [s]; None: no loggers.

    Returns:
        (diagram, handles). The diagram exports ``state_<k>`` and ``control_<k>`` per robot,
        and the team's ``lyapunov``, ``pair_clearance`` and ``phase``.
    """
    robots = tuple(robots)
    builder = DiagramBuilder()
    # the robots, system (3) each, at rest at their starts
    plants = tuple(
        builder.AddNamedSystem(
            f"plant_{k}", MobileManipulatorPlant(robot.params.robot, robot.initial_state))
        for k, robot in enumerate(robots)
    )
    # the team's law (13), reading every robot's state
    controller = builder.AddNamedSystem(
        "team_controller", TeamController([robot.params for robot in robots], pair_params))
    # close each robot's loop through the team: state_k -> controller -> control_k -> plant k
    for k, plant in enumerate(plants):
        builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort(f"state_{k}"))
        builder.Connect(controller.GetOutputPort(f"control_{k}"),
                        plant.GetInputPort("control"))

    # loggers, at the log period only
    loggers = {}
    if log_period is not None:
        for k, plant in enumerate(plants):
            loggers[f"state_{k}"] = LogVectorOutput(plant.GetOutputPort("state"), builder,
                                                    log_period)
        names = ["lyapunov", "phase"] + (["pair_clearance"] if len(robots) > 1 else [])
        for name in names:
            loggers[name] = LogVectorOutput(controller.GetOutputPort(name), builder, log_period)
        for name, logger in loggers.items():
            logger.set_name(f"{name}_logger")

    # the exported ports, for a team inside a larger diagram
    for k, plant in enumerate(plants):
        builder.ExportOutput(plant.GetOutputPort("state"), f"state_{k}")
        builder.ExportOutput(controller.GetOutputPort(f"control_{k}"), f"control_{k}")
    for name in ("lyapunov", "pair_clearance", "phase"):
        builder.ExportOutput(controller.GetOutputPort(name), name)

    diagram = builder.Build()
    diagram.set_name("lbcs_team")
    return diagram, TeamHandles(plants, controller, loggers, robots, pair_params)
