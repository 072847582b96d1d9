"""A team from a scenario's ``robots:`` list (config) and its runs (run.team)."""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.config import ScenarioError
from lbcs_drake.model import potentials
from lbcs_drake.model import team as team_model
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run.simulate import simulate
from lbcs_drake.run.team import (
    DEFAULT_PAIR_RADII,
    TeamDistanceCrosscheck,
    default_pair_parameters,
    simulate_team,
    team_robots,
)
from lbcs_drake.studies import sweep
from lbcs_drake.systems.team import TeamRobot

#: A second robot for scenario 1: it starts 20 ft ahead of the first, facing it, and goes to
#: the mirror image of scenario 1's goal.
SECOND = ("{start: {position: [5.0, 10.0], heading_deg: 180.0}, "
          "goal: {pseudo_target: [-10.0, -10.0], end_effector_target: [-15.0, -10.0, 8.8]}, "
          "gains: {convergence: 8.0}}")


def _team(*entries: str, text: str = ""):
    return config.load_scenario(None, "scenario1",
                                text=f"{{robots: [{', '.join(entries)}]{text}}}")


def _assert_same_parameters(P: LbcsParameters, Q: LbcsParameters):
    for f in dataclasses.fields(LbcsParameters):
        a, b = getattr(P, f.name), getattr(Q, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert a == b, f.name


# ---- robots: in the scenario (config) ----


def test_a_scenario_without_robots_is_one_robot_and_keeps_its_run_id():
    plain = config.load_scenario(None, "scenario1")
    assert plain.robots is None
    ((params, x0),) = config.team_problems(plain)
    _assert_same_parameters(params, LbcsParameters.from_scenario(plain))
    np.testing.assert_array_equal(x0, params.initial_state(plain))
    # no key is written, and an empty list is dropped from the hashed text
    assert "robots" not in config.yaml_dump_typed(plain, schema=config.Scenario,
                                                  child_name="scenario1")
    empty = config.load_scenario(None, "scenario1", text="{robots: []}")
    assert empty.robots == [] and config.robot_scenarios(empty) == [plain]
    assert sweep.run_id("scenario1", empty) == sweep.run_id("scenario1", plain)


def test_one_robot_in_robots_has_the_plain_scenarios_parameters():
    plain = config.load_scenario(None, "scenario1")
    team = _team("{}")
    ((params, x0),) = config.team_problems(team)
    _assert_same_parameters(params, LbcsParameters.from_scenario(plain))
    np.testing.assert_array_equal(x0, LbcsParameters.from_scenario(plain).initial_state(plain))
    assert config.robot_scenario(team, 0) == plain


def test_each_robot_has_its_own_values_merged_over_the_scenarios():
    plain = config.load_scenario(None, "scenario1")
    team = _team("{limits: {max_speed: 4.0}}", SECOND)
    (P0, x0), (P1, x1) = config.team_problems(team)
    assert P0.v_max == 4.0 and P1.v_max == plain.limits.max_speed
    assert P0.convergence == plain.gains.convergence and P1.convergence == 8.0
    np.testing.assert_array_equal(P0.pseudo_target, plain.goal.pseudo_target)
    np.testing.assert_array_equal(P1.pseudo_target, [-10.0, -10.0])
    np.testing.assert_array_equal(P1.target, [-15.0, -10.0, 8.8])
    np.testing.assert_array_equal(x0[:3], [-15.0, 10.0, 0.0])
    np.testing.assert_allclose(x1[:3], [5.0, 10.0, np.pi])
    # the keys an entry leaves out are the scenario's, the obstacles shared
    assert team.robots[1].start.link_angles_deg == plain.start.link_angles_deg
    for P in (P0, P1):
        np.testing.assert_array_equal(P.rod_starts, LbcsParameters.from_scenario(plain).rod_starts)


def test_a_saved_team_loads_to_the_same_robots(tmp_path):
    team = _team("{limits: {max_speed: 4.0}}", SECOND)
    config.save_scenario(team, tmp_path / "team.yaml", "team")
    assert config.load_scenario(tmp_path / "team.yaml", "team").robots == team.robots


@pytest.mark.parametrize("entries, message", [
    (["{start: {positon: [5.0, 10.0]}}"], "robots[0].start.positon: unknown key"),
    (["{}", "{limits: {max_speed: -1.0}}"], "robots[1].limits.max_speed: must be positive"),
    (["{}", "{start: {position: [-13.0, 10.0]}}"], "robots[1].start: robot 1 starts touching"),
    (["{start: {position: [1.0]}}"], "robots[0].start.position: must have 2 entries, got 1"),
    (["{}", "{goal: {pseudo_target: auto}}"], "robots[1].goal.pseudo_target: 'auto'"),
    (["3"], "robots[0]: expected a mapping, got 3"),
    (["{arm: {}}"], "robots[0].arm: unknown key (known: robot, limits, start, goal, gains)"),
])
def test_a_bad_robot_is_named_by_its_index_and_key(entries, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        _team(*entries)


def test_robots_must_be_a_list():
    with pytest.raises(ScenarioError, match=re.escape("robots: expected a list of mappings")):
        config.load_scenario(None, "scenario1", text="{robots: {start: {}}}")


# ---- simulate_team (run.team) ----

#: The runs' integrator: scenario 1's RK3, at a looser accuracy than its 1e-6 (a NumPy team
#: evaluation is some 5 ms), as tests/test_team_systems.py runs it.
LOOSE = "simulation: {duration: %g, simulator_config: {accuracy: 1e-4}}"
#: Two robots facing each other on the line y = 10, 16 ft apart, each with its goal 4 ft
#: behind the other's start (scenario 1's rod is 7 ft below the line).
HEAD_ON = (
    ("{start: {position: [-8.0, 10.0]}, "
     "goal: {pseudo_target: [12.0, 10.0], end_effector_target: [16.0, 10.0, 5.0]}}"),
    ("{start: {position: [8.0, 10.0], heading_deg: 180.0}, "
     "goal: {pseudo_target: [-12.0, 10.0], end_effector_target: [-16.0, 10.0, 5.0]}}"),
)


@pytest.fixture(scope="module")
def head_on():
    return simulate_team(_team(*HEAD_ON, text=", " + LOOSE % 3.0), "head_on")


def test_the_head_on_robots_keep_apart_and_the_identity_holds(head_on):
    summary = head_on.summary
    assert summary["robots"] == 2 and summary["outcome"] == "time_limit"
    assert 0.0 < summary["min_robot_clearance"] < 16.0
    # the pair's smallest clearance over the run, not above any logged one
    assert summary["min_robot_clearance"] <= head_on.pair_clearance.min()
    assert summary["lyapunov_identity_error"] <= 1e-9
    assert summary["lyapunov_max_rise"] == 0.0
    assert [r["robot"] for r in summary["robots_summary"]] == [0, 1]
    for robot in summary["robots_summary"]:
        assert robot["outcome"] == "time_limit"
        assert robot["min_robot_clearance"] == summary["min_robot_clearance"]
        assert robot["min_clearance"] > 0.0


def test_the_head_on_robots_closed_in_on_each_other(head_on):
    x0, x1 = head_on.states[0], head_on.states[1]
    gap = x1[:, 0] - x0[:, 0]
    assert gap[-1] < gap[0]  # both drove towards their goals, each through the other
    # the logged clearance is the pair's, from model.team at the last state
    params = [robot.params for robot in team_robots(head_on.scenario)]
    pair = team_model.PairParameters.from_parameters(params[0], **DEFAULT_PAIR_RADII)
    ev = team_model.team_evaluate([x0[-1], x1[-1]], params, pair, head_on.phase[-1].astype(int))
    assert ev.pair_clearance == pytest.approx(head_on.pair_clearance[-1, 0], abs=1e-12)


def test_a_team_run_saves_its_summary_and_arrays(head_on, tmp_path):
    import json

    out = head_on.save(tmp_path / "run")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["min_robot_clearance"] == head_on.summary["min_robot_clearance"]
    assert len(summary["robots_summary"]) == 2
    with np.load(out / "trajectory.npz") as arrays:
        for name in ("time", "lyapunov", "pair_clearance", "phase", "state_0", "state_1",
                     "control_1", "end_effector_0", "clearance_1"):
            assert name in arrays
        np.testing.assert_array_equal(arrays["state_1"], head_on.states[1])
    assert config.load_scenario(out / "scenario.yaml", "head_on").robots == head_on.scenario.robots


def test_one_robot_in_robots_runs_as_simulate_does():
    """A team of one is the plain scheme (model.team), and the TeamController's NumPy law
    agrees with the compiled kernel to rounding: the same steps, the same logs to ~1e-12."""
    plain = config.load_scenario(None, "scenario1", text="{" + LOOSE % 1.0 + "}")
    single = simulate(plain, crosscheck=False)
    one = simulate_team(_team("{}", text=", " + LOOSE % 1.0))
    np.testing.assert_array_equal(one.time, single.time)
    assert one.summary["steps"] == single.summary["steps"]
    np.testing.assert_allclose(one.states[0], single.state, rtol=0, atol=1e-10)
    np.testing.assert_allclose(one.controls[0], single.control, rtol=0, atol=1e-10)
    np.testing.assert_allclose(one.lyapunov, single.lyapunov, rtol=1e-12)
    np.testing.assert_allclose(one.clearances[0], single.clearance, rtol=0, atol=1e-10)
    robot = one.summary["robots_summary"][0]
    for key in ("platform_error", "end_effector_error", "min_clearance", "max_speed_ratio"):
        assert robot[key] == pytest.approx(single.summary[key], abs=1e-9)
    assert one.summary["min_robot_clearance"] is None


# ---- several robots in one SceneGraph: Drake's distances between them ----


def _apart(*poses):
    """Scenario 1's robot at each (x, y, heading [deg]) pose, its arm as at scenario 1's start."""
    entries = [f"{{start: {{position: [{x}, {y}], heading_deg: {h}}}}}" for x, y, h in poses]
    return [TeamRobot(P, x0) for P, x0 in config.team_problems(_team(*entries))]


def test_each_robot_registers_its_geometry_under_its_own_source():
    from pydrake.geometry import SceneGraph

    from lbcs_drake.systems.plant import MobileManipulatorPlant

    robot = LbcsParameters.from_scenario(config.load_scenario(None, "scenario1")).robot
    scene_graph = SceneGraph()
    plants = [MobileManipulatorPlant(robot, scene_graph=scene_graph, source_name=f"robot_{k}")
              for k in range(3)]
    assert len({plant.geometry.source for plant in plants}) == 3
    inspector = scene_graph.model_inspector()
    assert [inspector.GetName(plant.geometry.source) for plant in plants] == [
        "robot_0", "robot_1", "robot_2"]
    MobileManipulatorPlant(robot, scene_graph=SceneGraph())  # the default name, as before
    with pytest.raises(RuntimeError, match="robot_1"):
        MobileManipulatorPlant(robot, scene_graph=scene_graph, source_name="robot_1")


@pytest.mark.parametrize("poses, platforms", [
    # side by side, one heading: the long faces 10 − w apart (w = 4.3 ft)
    (((-10.0, 0.0, 0.0), (-10.0, 10.0, 0.0)), 10.0 - 4.3),
    # head-on, 20 ft apart: the fronts 20 − 2 (ℓ0/2 + ε) apart, where Drake's pairwise
    # box–box query stops at two corners, 13.69 ft
    (((-15.0, 10.0, 0.0), (5.0, 10.0, 180.0)), 20.0 - 2 * 3.5),
])
def test_drakes_distance_between_two_platforms_is_the_closed_form(poses, platforms):
    robots = _apart(*poses)
    check = TeamDistanceCrosscheck([r.params for r in robots])
    xs = [r.initial_state for r in robots]
    drake, _ = check.drake(xs)
    assert drake[(0, 0, 1, 0)] == pytest.approx(platforms, abs=1e-12)
    assert check.ours(xs)[(0, 0, 1, 0)] == pytest.approx(platforms, abs=1e-12)


def test_drakes_distances_between_three_robots_agree_with_ours():
    robots = _apart((-12.0, 10.0, 30.0), (0.0, 12.0, -100.0), (6.0, 0.0, 200.0))
    check = TeamDistanceCrosscheck([r.params for r in robots])
    fields = check.compare([[r.initial_state for r in robots]])
    assert fields["distance_crosscheck_ok"], fields["distance_crosscheck_worst"]
    assert fields["distance_crosscheck_max_error"] <= 1e-6
    assert fields["distance_crosscheck_pairs"] == 3 * 3 * 3  # 3 pairs × (platform + 2 links)²


def test_the_head_on_run_is_cross_checked_against_drake(head_on):
    summary = head_on.summary
    assert summary["distance_crosscheck_ok"], summary["distance_crosscheck_worst"]
    assert summary["distance_crosscheck_max_error"] <= 1e-4
    assert summary["distance_crosscheck_samples"] >= 16
    for robot in summary["robots_summary"]:
        assert robot["distance_crosscheck_ok"]
        assert robot["distance_crosscheck_max_error"] <= 1e-4


# ---- scenarios/teams.yaml ----

TEAMS = config.DEFAULT_SCENARIO_FILE.parent / "teams.yaml"


@pytest.mark.parametrize("name, count", [("swap", 2), ("shelf", 3), ("crossing", 4)])
def test_every_team_scenario_runs_briefly(name, count):
    scenario = config.load_scenario(TEAMS, name, "{simulation: {duration: 0.1}}")
    result = simulate_team(scenario, name)
    summary = result.summary
    assert summary["robots"] == count and summary["outcome"] == "time_limit", summary["message"]
    assert summary["min_robot_clearance"] > 0.0
    assert summary["lyapunov_identity_error"] <= 1e-9
    assert summary["distance_crosscheck_ok"], summary["distance_crosscheck_worst"]
    assert all(r["min_clearance"] is None or r["min_clearance"] > 0.0
               for r in summary["robots_summary"])


@pytest.mark.parametrize("name, count", [("swap", 2), ("shelf", 3), ("crossing", 4)])
def test_the_team_scenarios_converge_apart(name, count):
    """Every robot reaches its goal: no body of one robot touches another's or an obstacle,
    L_team never rises within a phase, its rate is the dissipation, and Drake's distances
    between the robots' bodies are ours."""
    scenario = config.load_scenario(TEAMS, name)
    summary = simulate_team(scenario, name).summary
    assert summary["outcome"] == "converged", summary["message"]
    assert summary["converged_robots"] == summary["robots"] == count
    assert summary["min_robot_clearance"] > 0.0
    assert summary["lyapunov_identity_error"] <= 1e-9
    assert summary["lyapunov_max_rise"] <= 1e-9 * summary["lyapunov_initial"]
    assert summary["distance_crosscheck_ok"], summary["distance_crosscheck_worst"]
    assert summary["distance_crosscheck_max_error"] <= 1e-4
    tolerance = scenario.simulation.convergence_tolerance
    for robot in summary["robots_summary"]:
        assert robot["outcome"] == "converged"
        assert robot["platform_error"] <= tolerance and robot["end_effector_error"] <= tolerance
        if scenario.spheres or scenario.rods:
            assert robot["min_clearance"] > 0.0
        else:  # crossing: the robots alone
            assert robot["min_clearance"] is None
        assert robot["distance_crosscheck_ok"]


# ---- random teams (studies.fields, the sweep) ----


def test_random_teams_are_feasible_apart_and_repeatable():
    from lbcs_drake.studies import fields

    base = config.load_scenario(None, "scenario1")
    kind = fields.TeamFieldConfig()
    counts = set()
    for index in range(6):
        team = fields.draw(base, 3, index, kind)
        count = len(team.robots)
        counts.add(count)
        assert kind.min_robots <= count <= kind.max_robots
        assert fields.is_feasible(team) and (team.spheres or team.rods)
        starts = np.array([m.start.position for m in team.robots])
        goals = np.array([m.goal.pseudo_target for m in team.robots])
        for points, spacing in ((starts, kind.start_spacing), (goals, kind.goal_spacing)):
            gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
            assert gaps[np.triu_indices(count, 1)].min() >= spacing
        assert np.linalg.norm(goals - starts, axis=1).min() >= kind.min_travel
        # the same team again, and its YAML text loads to it
        assert fields.draw(base, 3, index, kind) == team
        with warnings.catch_warnings():  # a slow start (E19) is a field worth running
            warnings.simplefilter("ignore", config.EnergeticStartWarning)
            loaded = config.load_scenario(None, "scenario1", text=fields.field_text(team, kind))
        assert loaded.spheres == team.spheres and loaded.rods == team.rods
        for a, b in zip(loaded.robots, team.robots, strict=True):
            assert (a.start, a.goal) == (b.start, b.goal)
    assert len(counts) > 1  # teams of different sizes


def test_a_sweep_of_random_teams_runs_each_team():
    plan = sweep.plan_sweep(None, "scenario1", "{simulation: {duration: 0.3}}",
                            random_workspaces=2, seed=5, field="{kind: team}")
    assert len(plan.runs) == 2
    for run in plan.runs:
        row = sweep.run_one(run)
        scenario = config.load_scenario(run.scenario_file, run.scenario_name,
                                        run.scenario_text)
        assert row["robots"] == len(scenario.robots) >= 2
        assert row["outcome"] == "time_limit", row["message"]
        assert row["min_robot_clearance"] > 0.0 and row["min_clearance"] > 0.0
        assert row["min_clearance"] == min(r["min_clearance"] for r in row["robots_summary"])
        # the closest approach over the run is at most the start's, of the reference evaluation
        at_start = min(potentials.evaluate(x0, P).clearance.min()
                       for P, x0 in config.team_problems(scenario))
        assert row["min_clearance"] <= at_start + 1e-9
        assert row["lyapunov_identity_error"] <= 1e-9


def test_the_minimum_step_is_never_forced_into_a_latched_switch():
    """simulation.minimum_step_size is held where safe, and released while a robot in phase
    1 could reach its switch disc within a step: the switch makes law (13) jump."""
    from lbcs_drake.run.team import TeamMonitor
    from lbcs_drake.systems.builders import make_simulator
    from lbcs_drake.systems.team import build_team_diagram

    scenario = config.load_scenario(TEAMS, "swap")
    robots = team_robots(scenario)
    params = [r.params for r in robots]
    diagram, handles = build_team_diagram(
        robots, default_pair_parameters(params), log_period=None)
    simulator = make_simulator(diagram, scenario)
    monitor = TeamMonitor(diagram, handles, scenario.simulation)
    integrator = simulator.get_mutable_integrator()
    monitor.set_integrator(integrator)
    root = simulator.get_mutable_context()
    h = scenario.simulation.minimum_step_size
    assert h > 0.0

    def step(t, xs):
        root.SetTime(t)
        for plant, x in zip(handles.plants, xs, strict=True):
            plant.set_state(plant.GetMyMutableContextFromRoot(root), x)
        monitor(root)
        return integrator.get_requested_minimum_step_size()

    xs = [r.initial_state.copy() for r in robots]
    for x in xs:
        x[3] = 1.0  # moving, far from the discs and the limits
    step(0.0, xs)
    assert step(0.01, xs) == h  # safe: held
    # robot 0 a hair outside its disc, heading for it
    P = params[0]
    near = xs[0].copy()
    near[0:2] = P.pseudo_target - [P.switch_distance + 1e-4, 0.0]
    assert step(0.02, [near, xs[1]]) == 0.0
    assert step(0.03, xs) == 0.0  # the rates start afresh
    assert step(0.04, xs) == h


def test_the_options_a_team_does_not_act_on_are_named_not_ignored_silently():
    with pytest.warns(config.IgnoredOptionWarning) as caught:
        config.load_scenario(TEAMS, "swap", "{escape: {mode: landmark}, damping: {boost: 5.0}}")
    said = " ".join(str(w.message) for w in caught)
    assert "escape.mode: does not act in a team" in said and "damping.boost" in said
    with warnings.catch_warnings():  # what a team does act on is said nothing of
        warnings.simplefilter("error", config.IgnoredOptionWarning)
        config.load_scenario(TEAMS, "swap", "{barriers: {speed_floor: 1.0}, "
                                            "simulation: {minimum_step_size: 0.002}}")
    # a random team with such an option is still drawn (the warning says nothing of its field)
    from lbcs_drake.studies import fields

    base = config.load_scenario(None, "scenario1", "{escape: {mode: landmark}}")
    team = fields.draw(base, 3, 0, fields.TeamFieldConfig())
    assert len(team.robots) >= 2
