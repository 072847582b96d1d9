"""The goal pose (lbcs_drake.model.goal): the verdict on a pseudo-target with no room or no
pose that keeps the safety margin, and ``goal: {pseudo_target: auto}``, checked against
brute-force distances and :func:`lbcs_drake.model.potentials.evaluate`."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import goal, potentials
from lbcs_drake.model.problem import resolve

PAPER = config.DEFAULT_SCENARIO_FILE
#: scenario 1: e0 = (10, −10), ea = (15, −10, 8.8); ε = 1, w/2 = 2.15


def _post(x, y, radius=0.5, height=6.0) -> str:
    return f"{{start: [{x}, {y}, 0.0], end: [{x}, {y}, {height}], radius: {radius}}}"


def _load(text: str) -> config.Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", config.ScenarioWarning)
        return config.load_scenario(PAPER, "scenario1", text)


def _brute_slack(s: config.Scenario, xy) -> float:
    """Distance from xy to the nearest wall or vertical post (a disc on the floor plan),
    minus w/2 + ε."""
    best = min(s.workspace.half_length - abs(xy[0]), s.workspace.half_width - abs(xy[1]))
    for rod in s.rods:
        assert rod.start[:2] == rod.end[:2] and rod.start[2] == 0.0  # the posts of these tests
        best = min(best, math.hypot(xy[0] - rod.start[0], xy[1] - rod.start[1]) - rod.radius)
    return best - (s.robot.axle_length / 2 + s.robot.safety_margin)


def test_a_post_that_leaves_room_but_not_the_margin_lets_the_run_go_on():
    # 3.0 ft from e0: 2.5 ft from its surface, room for w/2 = 2.15 but not for ε = 1 more; a
    # pose inside D exists (the side towards the post), so no verdict: law (13) may converge
    s = _load(f"{{route: {{mode: plan}}, rods: [{_post(10.0, -7.0, 0.5)}]}}")
    slack = _brute_slack(s, s.goal.pseudo_target)
    assert -s.robot.safety_margin < slack < 0.0
    P = potentials.LbcsParameters.from_scenario(s)
    verdict = goal.pose_verdict(P, s.simulation.convergence_tolerance)
    assert verdict.found
    x = verdict.state
    ev = potentials.evaluate(x, P, 2)
    assert ev.in_domain and np.linalg.norm(ev.end_effector - P.target) <= (
        s.simulation.convergence_tolerance)
    problem = resolve(s)
    assert problem.route_plan.found and problem.unreachable == ""


def test_a_post_beside_the_pseudo_target_is_named_by_the_verdict_and_ends_the_run():
    # 2.5 ft from e0, radius 0.5: 2.0 ft from its surface, inside w/2 = 2.15
    s = _load(f"{{route: {{mode: plan}}, rods: [{_post(10.0, -7.5, 0.5)}], "
              "simulation: {duration: 5.0}}")
    slack = _brute_slack(s, s.goal.pseudo_target)
    margin = s.robot.safety_margin
    assert slack < -margin
    P = potentials.LbcsParameters.from_scenario(s)
    verdict = goal.pose_verdict(P, s.simulation.convergence_tolerance)
    assert not verdict.found
    assert "rod 1" in verdict.reason and f"{-slack - margin:.2f} ft too close" in verdict.reason
    problem = resolve(s)
    assert not problem.route_plan.found  # the route's own check refuses it too
    assert "rod 1" in problem.unreachable
    from lbcs_drake.run.simulate import simulate

    summary = simulate(problem, "post", crosscheck=False).summary
    assert summary["outcome"] == "unreachable" and summary["final_time"] == 0.0
    assert "rod 1" in summary["message"] and summary["pseudo_target_auto"] is None


def test_the_verdict_passes_the_paper_goal_with_a_route():
    s = _load("{route: {mode: plan}}")
    problem = resolve(s)
    assert problem.goal_pose.found and problem.unreachable == ""
    ev = potentials.evaluate(problem.goal_pose.state, problem.params)
    assert potentials.is_in_domain(ev) and ev.clearance.min() >= s.robot.safety_margin


BLOCKED = f"{{goal: {{pseudo_target: auto}}, rods: [{_post(10.0, -10.0, 1.0)}]}}"


@pytest.fixture(scope="module")
def blocked():
    return _load(BLOCKED)


def test_auto_chooses_a_point_with_room_and_a_pose_that_keeps_the_margin(blocked):
    s = blocked
    e0 = np.array(s.goal.pseudo_target)
    assert s.goal.pseudo_target_auto is True
    assert _brute_slack(s, [10.0, -10.0]) < 0.0  # the paper's e0 has no room
    assert _brute_slack(s, e0) >= 0.0
    P = potentials.LbcsParameters.from_scenario(s)
    reach = math.sqrt(12.0**2 - (8.8 - 1.0) ** 2)  # 𝒩 (definition 4.1, ERRATA E14)
    assert np.hypot(*(e0 - [15.0, -10.0])) < reach
    pose = goal.search_pose(P, e0, margin=s.robot.safety_margin,
                            convergence=s.simulation.convergence_tolerance)
    ev = potentials.evaluate(pose.state, P)  # the pose checked on its own
    assert potentials.is_in_domain(ev)
    assert ev.clearance.min() >= s.robot.safety_margin
    assert ev.end_effector_error <= s.simulation.convergence_tolerance
    np.testing.assert_allclose(pose.state[:2], e0, atol=0.0)
    choice = resolve(s).pseudo_target_auto
    assert choice.found and choice.chosen == tuple(e0)
    assert choice.candidates_tried >= 1 and choice.clearance >= s.robot.safety_margin


def test_auto_saved_and_reloaded_gives_the_same_point(blocked, tmp_path):
    config.save_scenario(blocked, tmp_path / "scenario.yaml", "blocked")
    text = (tmp_path / "scenario.yaml").read_text()
    assert "pseudo_target_auto: true" in text and "auto\n" not in text
    again = config.load_scenario(tmp_path / "scenario.yaml", "blocked")
    assert again == blocked
    assert resolve(again).pseudo_target_auto.chosen == tuple(blocked.goal.pseudo_target)
    # a point given over it is a point again
    given = config.load_scenario(tmp_path / "scenario.yaml", "blocked",
                                 "{goal: {pseudo_target: [9.0, -5.0]}}")
    assert given.goal.pseudo_target == [9.0, -5.0] and given.goal.pseudo_target_auto is None


def test_a_given_pseudo_target_keeps_todays_scenario():
    s = _load("")
    assert s.goal.pseudo_target_auto is None and resolve(s).pseudo_target_auto is None
    assert "pseudo_target_auto" not in _dump(s)


def _dump(s) -> str:
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(s, schema=config.Scenario)


def test_a_short_run_with_auto_heads_for_the_chosen_point(blocked):
    from lbcs_drake.run.simulate import simulate

    s = _load(BLOCKED[:-1] + ", simulation: {duration: 15.0}}")
    result = simulate(s, "auto", crosscheck=False)
    summary = result.summary
    assert summary["outcome"] in ("converged", "time_limit"), summary["message"]
    assert summary["pseudo_target_auto"]["chosen"] == s.goal.pseudo_target
    e0 = np.array(s.goal.pseudo_target)
    start, end = result.state[0, :2], result.state[-1, :2]
    assert np.hypot(*(end - e0)) < 0.5 * np.hypot(*(start - e0))
    assert summary["min_clearance"] > 0.0


def test_an_enclosed_target_ends_unreachable_at_t_0_with_the_reason():
    # 16 posts 9.9 ft tall round (p1, p2) at 3 ft: gaps of 0.18 ft, no way over (η3 = 10)
    ring = ", ".join(_post(15.0 + 3.0 * math.cos(a), -10.0 + 3.0 * math.sin(a), 0.5, 9.9)
                     for a in np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False))
    s = _load(f"{{goal: {{pseudo_target: auto}}, rods: [{ring}], simulation: {{duration: 5.0}}}}")
    problem = resolve(s)
    choice = problem.pseudo_target_auto
    assert not choice.found and problem.unreachable == choice.reason
    assert choice.reason.startswith("goal: {pseudo_target: auto} found no pseudo-target")
    from lbcs_drake.run.simulate import simulate

    result = simulate(problem, "enclosed", crosscheck=False)
    summary = result.summary
    assert summary["outcome"] == "unreachable" and summary["final_time"] == 0.0
    assert summary["message"].startswith("goal: {pseudo_target: auto} found no")
    assert summary["pseudo_target_auto"]["found"] is False
