"""The team's diagram layer (systems.team): the TeamController against model.team called
directly and against the single-robot controller, and short closed-loop runs of two robots in a
plain Drake Simulator (a head-on start, a latched switch by the witness function)."""

from __future__ import annotations

import copy
import dataclasses
import math
import typing

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials, team
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.builders import make_simulator
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.team import (
    TeamController,
    TeamEvaluations,
    TeamRobot,
    build_team_diagram,
    pair_indices,
)

#: The pair terms' radii: platform 0.5 ft, links 0.25 ft.
RADII = {"platform_radius": 0.5, "link_radius": 0.25}
#: The runs' integrator accuracy: scenario 1's RK3 with error control, looser than its 1e-6
#: (at 1e-4 a second is ~250 evaluations, not ~1200; without the compiled kernel the team is
#: evaluated in NumPy, some 3 ms each).
ACCURACY = 1e-4


def _scenario(accuracy: float = ACCURACY):
    scenario = config.load_scenario(None, "scenario1")
    simulator_config = copy.copy(scenario.simulation.simulator_config)
    simulator_config.accuracy = accuracy
    return dataclasses.replace(
        scenario, simulation=dataclasses.replace(scenario.simulation,
                                                 simulator_config=simulator_config))


@pytest.fixture(scope="module")
def scenario():
    return _scenario()


@pytest.fixture(scope="module")
def params(scenario):
    return LbcsParameters.from_scenario(scenario)


@pytest.fixture(scope="module")
def pair(params):
    return team.PairParameters.from_parameters(params, **RADII)


def _robot(params, scenario, start, heading, pseudo_target, target, speed=0.0):
    """Scenario 1's robot at ``start`` (x, y) turned to ``heading`` [rad], moving at
    ``speed`` [ft/s], with another goal."""
    P = dataclasses.replace(params, pseudo_target=np.array(pseudo_target, dtype=float),
                            target=np.array(target, dtype=float))
    x0 = params.initial_state(scenario)
    x0[0:2], x0[2], x0[3] = start, heading, speed
    return TeamRobot(P, x0)


def _head_on(params, scenario):
    """Two robots facing each other on the line y = 10, 16 ft apart, each with its goal 4 ft
    behind the other's start (scenario 1's rod is 7 ft below the line)."""
    return [
        _robot(params, scenario, [-8.0, 10.0], 0.0, [12.0, 10.0], [16.0, 10.0, 5.0]),
        _robot(params, scenario, [8.0, 10.0], math.pi, [-12.0, 10.0], [-16.0, 10.0, 5.0]),
    ]


def _logs(handles, context, names):
    return {name: handles.loggers[name].FindLog(context) for name in names}


def _assert_identity(rate, dissipation, rtol=1e-9):
    """dL/dt = dissipation to ``rtol`` where the robots move; at rest (the start) both 0."""
    moving = dissipation != 0.0
    np.testing.assert_array_equal(rate[~moving], 0.0)
    assert np.all(np.abs(rate - dissipation)[moving] <= rtol * np.abs(dissipation[moving]))


class Run(typing.NamedTuple):
    """A finished run: the diagram, its handles, the final context, and per step (t, d − c of
    each robot)."""

    diagram: object
    handles: object
    context: object
    steps: np.ndarray


def _monitored_run(diagram, handles, scenario, duration):
    """Runs the diagram in a plain Simulator, recording after each step the time and each
    robot's d − c (the witness functions' guards, computed here from the plant's state)."""
    simulator = make_simulator(diagram, scenario)
    steps = []

    def monitor(root):
        row = [root.get_time()]
        for plant, robot in zip(handles.plants, handles.robots, strict=True):
            x = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(root))
            P = robot.params
            row.append(math.hypot(x[0] - P.pseudo_target[0], x[1] - P.pseudo_target[1])
                       - P.switch_distance)
        steps.append(row)

    simulator.set_monitor(monitor)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return Run(diagram, handles, simulator.get_context(), np.array(steps))


#: The two wirings of build_team_diagram: one controller per robot, one for the team.
WIRINGS = {"per_robot": True, "one_controller": False}


@pytest.fixture(scope="module")
def head_on_runs(params, scenario, pair):
    """The head-on start for 3 s, in both wirings."""
    runs = {}
    for name, per_robot in WIRINGS.items():
        robots = _head_on(params, scenario)
        diagram, handles = build_team_diagram(robots, pair, log_period=0.05,
                                              per_robot=per_robot)
        runs[name] = _monitored_run(diagram, handles, scenario, duration=3.0)
    return runs


@pytest.fixture(params=list(WIRINGS))
def head_on_run(request, head_on_runs):
    return head_on_runs[request.param]


# ---- the controller alone ----


def test_controller_ports_and_their_sizes(params, pair):
    three = [params, params, dataclasses.replace(params, two_step="exact")]
    controller = TeamController(three, pair)
    index = StateIndex(params.n)
    for k in range(3):
        assert controller.GetInputPort(f"state_{k}").size() == index.size
        assert controller.GetOutputPort(f"control_{k}").size() == index.control_size
    assert controller.GetOutputPort("lyapunov").size() == 3
    assert controller.GetOutputPort("pair_clearance").size() == 3
    assert pair_indices(3) == [(0, 1), (0, 2), (1, 2)]
    assert controller.GetOutputPort("phase").size() == 3
    # the two latched robots hold a phase each, the geometric one none
    assert controller.CreateDefaultContext().num_discrete_state_groups() == 2
    # a latched robot's phase is its discrete state alone; the geometric one reads its state
    phase = controller.GetOutputPort("phase").get_index()
    assert [controller.HasDirectFeedthrough(k, phase) for k in range(3)] == [False, False, True]
    with pytest.raises(ValueError, match="at least one robot"):
        TeamController([], pair)


def test_a_team_robot_starts_from_a_state_of_its_size(params, scenario):
    robot = TeamRobot.from_scenario(scenario)
    np.testing.assert_array_equal(robot.initial_state, params.initial_state(scenario))
    assert not robot.initial_state.flags.writeable
    with pytest.raises(ValueError, match="a robot of 2 links starts from 11 numbers"):
        TeamRobot(params, np.zeros(10))


def test_a_robot_controller_owns_its_robot_and_reads_the_others_phases(params, pair):
    three = [params, params, dataclasses.replace(params, two_step="exact")]
    controller = TeamController(three, pair, robots=[1])
    assert controller.owned == (1,)
    inputs = [controller.get_input_port(i).get_name()
              for i in range(controller.num_input_ports())]
    outputs = [controller.get_output_port(i).get_name()
               for i in range(controller.num_output_ports())]
    assert inputs == ["state_0", "state_1", "state_2", "phase_0", "phase_2"]
    assert outputs == ["control_1", "lyapunov", "pair_clearance", "phase"]
    assert controller.GetOutputPort("phase").size() == 1
    assert controller.CreateDefaultContext().num_discrete_state_groups() == 1
    # its phase is its discrete state alone: no feedthrough from any input
    phase = controller.GetOutputPort("phase").get_index()
    assert not any(controller.HasDirectFeedthrough(i, phase)
                   for i in range(controller.num_input_ports()))
    assert controller.witness(1) is not None and controller.witness(0) is None
    with pytest.raises(ValueError, match="owns some of robots 0..2"):
        TeamController(three, pair, robots=[3])
    with pytest.raises(ValueError, match="another team"):
        TeamController(three, pair, robots=[0],
                       evaluations=TeamEvaluations(three[:2], pair))


def test_controller_outputs_equal_the_model_called_directly(params, scenario, pair, rng):
    """Every output at a context is team_evaluate at its states, and each pair's clearance the
    smallest d − r of model.team.pair_distances."""
    robots = _head_on(params, scenario)
    Ps = [r.params for r in robots]
    controller = TeamController(Ps, pair)
    context = controller.CreateDefaultContext()
    for _ in range(3):
        xs = [r.initial_state.copy() for r in robots]
        for x, P in zip(xs, Ps, strict=True):
            x[0:2] += rng.uniform(-1.5, 1.5, size=2)
            x[3] = rng.uniform(-0.8, 0.8) * P.v_max
            x[4] = rng.uniform(-0.8, 0.8) * P.varpi_max
            x[StateIndex(P.n).omega] = rng.uniform(-0.8, 0.8, size=P.n + 1) * P.u_max
        for k, x in enumerate(xs):
            controller.GetInputPort(f"state_{k}").FixValue(context, x)
        reference = team.team_evaluate(xs, Ps, pair, [1, 1])
        assert reference.in_domain
        # bit for bit the function the controller evaluates (the compiled kernel where it is
        # available), and the NumPy reference to rounding
        expected = (team.team_evaluate_fast(xs, team.TeamFastParameters(Ps, pair), [1, 1])
                    if controller.evaluations.compiled else reference)
        for k in range(2):
            control = controller.GetOutputPort(f"control_{k}").Eval(context)
            np.testing.assert_array_equal(control, expected.controls[k])
            np.testing.assert_allclose(control, reference.controls[k], rtol=1e-10,
                                       atol=1e-11 * np.abs(reference.controls[k]).max())
        np.testing.assert_array_equal(
            controller.GetOutputPort("lyapunov").Eval(context),
            [expected.lyapunov, expected.lyapunov_rate, expected.dissipation])
        distances = team.pair_distances(xs[0], Ps[0], xs[1], Ps[1])
        smallest = min(np.min(cp.distance - r) for cp, r in
                       zip(distances.kinds(), pair.radii(), strict=True))
        np.testing.assert_allclose(controller.GetOutputPort("pair_clearance").Eval(context),
                                   [smallest], rtol=1e-14)
        np.testing.assert_array_equal(controller.GetOutputPort("phase").Eval(context), [1, 1])
        # robot 1's own controller, robot 0 in phase 2 by its phase input
        own = TeamController(Ps, pair, robots=[1])
        own_context = own.CreateDefaultContext()
        for k, x in enumerate(xs):
            own.GetInputPort(f"state_{k}").FixValue(own_context, x)
        own.GetInputPort("phase_0").FixValue(own_context, [2.0])
        expected = (team.team_evaluate_fast(xs, team.TeamFastParameters(Ps, pair), [2, 1])
                    if own.evaluations.compiled else team.team_evaluate(xs, Ps, pair, [2, 1]))
        np.testing.assert_array_equal(own.GetOutputPort("control_1").Eval(own_context),
                                      expected.controls[1])
        np.testing.assert_array_equal(
            own.GetOutputPort("lyapunov").Eval(own_context),
            [expected.lyapunov, expected.lyapunov_rate, expected.dissipation])


def test_the_evaluation_is_computed_once_per_context(params, scenario, pair, monkeypatch):
    from lbcs_drake.systems import team as team_systems

    calls = []

    def counting(original):
        def count(*args, **kwargs):
            calls.append(1)
            return original(*args, **kwargs)
        return count

    # the reference or the compiled kernel, whichever the controller evaluates
    for name in ("team_evaluate", "team_evaluate_fast"):
        monkeypatch.setattr(team_systems, name, counting(getattr(team_systems, name)))
    robots = _head_on(params, scenario)
    controller = TeamController([r.params for r in robots], pair)
    context = controller.CreateDefaultContext()
    for k, r in enumerate(robots):
        controller.GetInputPort(f"state_{k}").FixValue(context, r.initial_state)
    for name in ("control_0", "control_1", "lyapunov", "pair_clearance", "control_0"):
        controller.GetOutputPort(name).Eval(context)
    assert len(calls) == 1
    x = robots[1].initial_state.copy()
    x[3] = 1.0
    controller.GetInputPort("state_1").FixValue(context, x)
    controller.GetOutputPort("control_0").Eval(context)
    assert len(calls) == 2
    # one controller per robot: the team is evaluated once for both robots' controls
    diagram, _ = build_team_diagram(robots, pair, per_robot=True)
    context = diagram.CreateDefaultContext()
    for name in ("control_0", "control_1", "lyapunov", "pair_clearance"):
        diagram.GetOutputPort(name).Eval(context)
    assert len(calls) == 3


@pytest.mark.parametrize("compiled", [False, None])
@pytest.mark.parametrize("mode,inside", [("latched", False), ("latched", True),
                                         ("exact", True), ("gain_scheduled", False)])
def test_a_team_of_one_in_the_diagram_is_the_single_controller(rng, compiled, mode, inside):
    """The team diagram of one robot gives the control and L of LbcsController at the same
    states: bit for bit against its NumPy law, to 1e-12 against the compiled kernel."""
    if compiled is None and not kernel.AVAILABLE:
        pytest.skip("no compiled kernel")
    scen = random_scenario(rng, 2, spheres=2, rods=2, two_step=mode)
    P = LbcsParameters.from_scenario(scen)
    pair = team.PairParameters.from_parameters(P, **RADII)
    diagram, handles = build_team_diagram([TeamRobot.from_scenario(scen)], pair,
                                          compiled=compiled)
    assert diagram.GetOutputPort("pair_clearance").size() == 0
    single = LbcsController(P, compiled=compiled)
    single_context = single.CreateDefaultContext()
    for _ in range(3):
        x = random_state(rng, P, scen, inside_disc=inside)
        context = diagram.CreateDefaultContext()
        handles.plants[0].set_state(handles.plants[0].GetMyMutableContextFromRoot(context), x)
        diagram.ExecuteInitializationEvents(context)
        single.GetInputPort("state").FixValue(single_context, x)
        single.ExecuteInitializationEvents(single_context)
        # the latch's initialization event: both in phase 2 when starting inside the disc
        phase = single.GetOutputPort("phase").Eval(single_context)
        np.testing.assert_array_equal(diagram.GetOutputPort("phase").Eval(context), phase)
        control = diagram.GetOutputPort("control_0").Eval(context)
        lyapunov = diagram.GetOutputPort("lyapunov").Eval(context)
        expected_control = single.GetOutputPort("control").Eval(single_context)
        expected_lyapunov = single.GetOutputPort("lyapunov").Eval(single_context)
        if compiled is False:
            assert control.tobytes() == expected_control.tobytes()
            assert lyapunov.tobytes() == expected_lyapunov.tobytes()
        else:
            np.testing.assert_allclose(control, expected_control, rtol=1e-12,
                                       atol=1e-12 * np.abs(expected_control).max())
            np.testing.assert_allclose(lyapunov, expected_lyapunov, rtol=1e-12,
                                       atol=1e-12 * np.abs(expected_lyapunov).max())


@pytest.mark.parametrize("per_robot", list(WIRINGS.values()), ids=list(WIRINGS))
def test_a_robot_starting_inside_its_disc_is_latched_by_the_initialization_event(
        params, scenario, pair, per_robot):
    robots = _head_on(params, scenario)
    inside = dataclasses.replace(robots[1].params,
                                 pseudo_target=robots[1].initial_state[:2] + [0.3, 0.2])
    robots[1] = TeamRobot(inside, robots[1].initial_state)
    diagram, handles = build_team_diagram(robots, pair, per_robot=per_robot)
    context = diagram.CreateDefaultContext()
    np.testing.assert_array_equal(diagram.GetOutputPort("phase").Eval(context), [1, 1])
    diagram.ExecuteInitializationEvents(context)
    np.testing.assert_array_equal(diagram.GetOutputPort("phase").Eval(context), [1, 2])
    records = handles.switch_records(context)
    assert all(math.isnan(v) for v in records[0])
    xs = [r.initial_state for r in robots]
    Ps = [r.params for r in robots]
    assert records[1] == pytest.approx(
        (0.0, team.team_lyapunov(xs, Ps, pair, [1, 1]), team.team_lyapunov(xs, Ps, pair, [1, 2])),
        rel=1e-14)
    # in phase 2 the L_team in force is robot 1's phase-2 L
    np.testing.assert_allclose(diagram.GetOutputPort("lyapunov").Eval(context)[0],
                               team.team_lyapunov(xs, Ps, pair, [1, 2]), rtol=1e-14)
    # and only robot 0's witness is active
    witnesses = [w for c in handles.controllers
                 for w in c.GetWitnessFunctions(c.GetMyContextFromRoot(context))]
    assert len(witnesses) == 1 and witnesses[0] is handles.controller_of(0).witness(0)


# ---- the closed loop: two robots head-on ----


def test_head_on_robots_never_touch(head_on_run, params):
    handles, context = head_on_run.handles, head_on_run.context
    logs = _logs(handles, context, ["pair_clearance", "state_0", "state_1"])
    clearance = logs["pair_clearance"].data()[0]
    assert clearance.min() > 0.0
    assert clearance.min() < clearance[0] - 2.0  # they do close in
    for k, robot in enumerate(handles.robots):
        states = logs[f"state_{k}"].data().T
        obstacle = [potentials.evaluate(x, robot.params).clearance.min() for x in states[::4]]
        assert min(obstacle) > 0.0
    # the logged pair clearances are those of the model at the logged states
    xs0, xs1 = logs["state_0"].data().T, logs["state_1"].data().T
    for i in range(0, len(clearance), 15):
        ev = team.team_evaluate([xs0[i], xs1[i]], [r.params for r in handles.robots],
                                handles.pair_params)
        assert ev.in_domain
        assert clearance[i] == pytest.approx(ev.pair_clearance, rel=1e-12)


def test_head_on_team_identity_holds_at_every_sample(head_on_run):
    """dL_team/dt = the dissipation −Σ_a δ (v_a² + ϖ_a² + Σ ω_ai²), the latter from the logged
    states, to 1e-9; and L_team's increments are the dissipation's integral."""
    handles, context = head_on_run.handles, head_on_run.context
    logs = _logs(handles, context, ["lyapunov", "state_0", "state_1"])
    L, rate, dissipation = logs["lyapunov"].data()
    from_states = np.zeros_like(dissipation)
    for k, robot in enumerate(handles.robots):
        x = logs[f"state_{k}"].data()
        omega = x[StateIndex(robot.params.n).omega]
        from_states -= robot.params.convergence * (x[3] ** 2 + x[4] ** 2
                                                   + np.sum(omega**2, axis=0))
    np.testing.assert_allclose(dissipation, from_states, rtol=1e-12)
    _assert_identity(rate, dissipation)
    # L(t_{i+1}) − L(t_i) = ∫ dL/dt: the trapezoid rule on the samples
    t = logs["lyapunov"].sample_times()
    increments = np.diff(L)
    trapezoid = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t)
    np.testing.assert_allclose(increments, trapezoid, rtol=0.05,
                               atol=0.05 * np.abs(trapezoid).max())


def test_head_on_lyapunov_falls(head_on_run):
    handles, context = head_on_run.handles, head_on_run.context
    logs = _logs(handles, context, ["lyapunov", "phase"])
    L = logs["lyapunov"].data()[0]
    phases = logs["phase"].data()
    assert np.all(phases == 1.0)  # no robot reaches its disc in 3 s
    assert np.all(np.diff(L) <= 1e-9 * L[:-1])
    assert L[-1] < L[0]


def test_both_wirings_run_the_same_to_the_bit(head_on_runs):
    """One controller per robot over a shared evaluation, or one for the team: the same
    steps, states and L_team."""
    per_robot, one = head_on_runs["per_robot"], head_on_runs["one_controller"]
    assert per_robot.diagram.HasSubsystemNamed("controller_1")
    assert one.diagram.HasSubsystemNamed("team_controller")
    np.testing.assert_array_equal(per_robot.steps, one.steps)
    for name in ("state_0", "state_1", "lyapunov", "pair_clearance", "phase"):
        np.testing.assert_array_equal(
            per_robot.handles.loggers[name].FindLog(per_robot.context).data(),
            one.handles.loggers[name].FindLog(one.context).data())


def test_head_on_outputs_in_the_diagram_equal_the_model(head_on_run):
    """At the run's final context the exported outputs are team_evaluate at the plants'
    states."""
    diagram, handles, context = head_on_run.diagram, head_on_run.handles, head_on_run.context
    xs = [diagram.GetOutputPort(f"state_{k}").Eval(context) for k in range(2)]
    phases = diagram.GetOutputPort("phase").Eval(context).astype(int)
    Ps = [r.params for r in handles.robots]
    reference = team.team_evaluate(xs, Ps, handles.pair_params, phases)
    expected = (team.team_evaluate_fast(xs, team.TeamFastParameters(Ps, handles.pair_params),
                                        phases)
                if handles.controllers[0].evaluations.compiled else reference)
    for k in range(2):
        control = diagram.GetOutputPort(f"control_{k}").Eval(context)
        np.testing.assert_array_equal(control, expected.controls[k])
        np.testing.assert_allclose(control, reference.controls[k], rtol=1e-10,
                                   atol=1e-11 * np.abs(reference.controls[k]).max())
    np.testing.assert_array_equal(diagram.GetOutputPort("lyapunov").Eval(context),
                                  [expected.lyapunov, expected.lyapunov_rate,
                                   expected.dissipation])


# ---- the latched switch ----


@pytest.fixture(scope="module", params=list(WIRINGS))
def switch_run(request, params, scenario, pair):
    """Robot 0 moving at 2 ft/s towards its pseudo-target, 1.1 ft away (c = 1 ft); robot 1
    far away above it, moving towards its own goal."""
    robots = [
        _robot(params, scenario, [-7.1, -10.0], 0.0, [-6.0, -10.0], [-2.0, -10.0, 5.0],
               speed=2.0),
        _robot(params, scenario, [8.0, 10.0], math.pi, [-12.0, 10.0], [-16.0, 10.0, 5.0]),
    ]
    diagram, handles = build_team_diagram(robots, pair, log_period=0.05,
                                          per_robot=WIRINGS[request.param])
    return _monitored_run(diagram, handles, scenario, duration=2.0)


def test_the_witness_latches_robot_0_once_at_its_disc(switch_run):
    handles, context, steps = switch_run.handles, switch_run.context, switch_run.steps
    records = handles.switch_records(context)
    t_switch, before, after = records[0]
    assert 0.0 < t_switch < 2.0
    assert all(math.isnan(v) for v in records[1])
    # the step that ends at the switch ends on the disc's edge (the witness localises d − c = 0)
    at = np.flatnonzero(steps[:, 0] == t_switch)
    assert at.size == 1
    assert abs(steps[at[0], 1]) < 1e-3
    assert np.all(steps[: at[0], 1] > 0.0)
    # the phase port: 1 before the switch, 2 after, for good; robot 1 stays in phase 1
    logs = _logs(handles, context, ["lyapunov", "phase"])
    t = logs["phase"].sample_times()
    phases = logs["phase"].data()
    np.testing.assert_array_equal(phases[0], np.where(t < t_switch, 1.0, 2.0))
    np.testing.assert_array_equal(phases[1], 1.0)
    # L_team non-increasing within each phase; the jump at the switch is the record's
    L = logs["lyapunov"].data()[0]
    for inside in (t < t_switch, t > t_switch):
        assert np.all(np.diff(L[inside]) <= 1e-9 * L[inside][:-1])
    assert L[t < t_switch][-1] >= before
    assert after >= L[t > t_switch][0]
    # the identity holds in both phases
    _assert_identity(*logs["lyapunov"].data()[1:])
