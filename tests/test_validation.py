"""Tests of lbcs_drake.model.validation: the start in D, a reachable goal, the reach warning."""

from __future__ import annotations

import copy
import functools
import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbcs_drake import config
from lbcs_drake.config import ScenarioError, ScenarioWarning, load_scenario
from lbcs_drake.model import potentials, validation

PAPER = config.DEFAULT_SCENARIO_FILE
WHERE = f"{PAPER}: scenario 'scenario1': "


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "scenario3_tuned"])
def test_the_paper_scenarios_pass_without_a_warning(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        scenario = load_scenario(PAPER, name)
    assert list(validation.start_problems(scenario)) == []
    assert list(validation.goal_problems(scenario)) == []
    assert list(validation.reach_problems(scenario)) == []


@functools.cache
def _scenario1() -> config.Scenario:
    return load_scenario(PAPER, "scenario1")


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER, "scenario1", text)
    message = str(info.value)
    assert "\n" not in message
    return message


_START = [
    # the three examples
    ("{start: {position: [-2.0, 3.0]}}", "start", "platform side 'front' is 0.5 ft inside rod 1"),
    ("{start: {link_angles_deg: [200.0, -45.0]}}", "start.link_angles_deg[0]",
     "θ1(0) = 200° is outside (0°, 180°)"),
    ("{robot: {link_lengths: [6.0, 3.0, 3.0]}, start: {link_angles_deg: [90.0, 30.0, 220.0]}}",
     "start.link_angles_deg[2]", "links 2 and 3 fold back: |θ3(0) − θ2(0)| = 190°"),
    ("{start: {link_angles_deg: [90.0, 90.0]}}", "start.link_angles_deg[1]",
     "links 1 and 2 are fully stretched"),
    ("{start: {link_angles_deg: [0.0, -45.0]}}", "start.link_angles_deg[0]",
     "θ1(0) = 0° is outside (0°, 180°)"),
    ("{start: {link_angles_deg: [10.0, -90.0]}}", "start", "the end of link 2 is 3.96 ft below the floor"),
    ("{start: {link_angles_deg: [90.0, 60.0]}}", "start", "the end of link 2 is 2.2 ft above z = η3"),
    ("{start: {position: [-19.0, 10.0]}}", "start.position",
     "the platform's rear-right corner is 2.5 ft beyond the wall x = −η1"),
    ("{start: {position: [-15.0, 19.0], heading_deg: 90.0, base_angle_deg: 180.0}}",
     "start.position", "the platform's front-right corner is 2.5 ft beyond the wall y = η2"),
    ("{start: {link_angles_deg: [30.0, 10.0], base_angle_deg: 180.0, position: [-12.0, 10.0]}}",
     "start", "the end of link 2 is"),
    ("{spheres: [{center: [-15.0, 10.0, 7.0], radius: 1.5}]}", "start", "link 1 is 1.5 ft inside sphere 1"),
]


@pytest.mark.parametrize("text, field, problem", _START)
def test_a_start_outside_D_names_the_function_and_by_how_much(monkeypatch, text, field, problem):
    message = _error(text)
    assert message.startswith(WHERE + f"{field}: "), message
    assert problem in message, message
    # and the start is indeed outside D by the potentials' own test
    monkeypatch.setattr(config, "CHECKS", [c for c in config.CHECKS if c is not config._check_start])
    scenario = load_scenario(PAPER, "scenario1", text)
    P = potentials.LbcsParameters.from_scenario(scenario)
    with np.errstate(all="ignore"):
        assert not potentials.is_in_domain(potentials.evaluate(P.initial_state(scenario), P))


def test_every_problem_is_counted_in_one_line():
    message = _error("{start: {link_angles_deg: [200.0, -45.0]}}")
    assert re.search(r"\(and \d+ more\)$", message)


_GOAL = [
    ("{goal: {end_effector_target: [25.0, -10.0, 8.8]}}", "goal.end_effector_target",
     "(25, -10, 8.8) is outside the workspace (beyond the wall x = η1)"),
    ("{goal: {end_effector_target: [15.0, -10.0, -1.0]}}", "goal.end_effector_target",
     "height p3 = -1 ft is outside the workspace"),
    ("{goal: {end_effector_target: [15.0, -10.0, 13.5]}, workspace: {height: 20.0}}",
     "goal.end_effector_target", "height p3 = 13.5 ft is not below a + Σℓ = 13 ft"),
    ("{goal: {pseudo_target: [0.0, -10.0]}}", "goal.pseudo_target",
     "is outside the neighbourhood 𝒩 of the end-effector target (definition 4.1, ERRATA E14)"),
    ("{goal: {pseudo_target: [25.0, -10.0], end_effector_target: [19.0, -10.0, 8.8]}}",
     "goal.pseudo_target", "(25, -10) is outside the workspace (beyond the wall x = η1)"),
    ("{goal: {pseudo_target: [1.0, 3.0], end_effector_target: [4.0, 3.0, 5.0]}}",
     "goal.pseudo_target", ("the pseudo-target disc (radius c = 1 ft about (1, 3), 0 ≤ z ≤ a = 1 ft) "
     "overlaps rod 1 by 2 ft")),
    ("{goal: {pseudo_target: [0.0, 5.5], end_effector_target: [4.0, 5.0, 5.0]}}",
     "goal.pseudo_target", "overlaps rod 1 by 0.5 ft"),
    ("{goal: {pseudo_target: [0.0, -1.0], end_effector_target: [0.0, 3.0, 3.0]}}",
     "goal.end_effector_target", "(0, 3, 3) is 2 ft inside rod 1"),
    ("{spheres: [{center: [15.0, -10.0, 8.0], radius: 1.0}]}", "goal.end_effector_target",
     "(15, -10, 8.8) is 0.2 ft inside sphere 1"),
    ("{spheres: [{center: [10.0, -11.5, 0.5], radius: 1.0}]}", "goal.pseudo_target",
     "overlaps sphere 1 by 0.5 ft"),
]


@pytest.mark.parametrize("text, field, problem", _GOAL)
def test_an_unreachable_goal_is_an_error(text, field, problem):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        message = _error(text)
    assert message.startswith(WHERE + f"{field}: "), message
    assert problem in message, message


def test_the_neighbourhood_uses_the_anchor_height_errata_e14():
    """Scenario 1: Σℓ = 12, a = 1, p3 = 8.8. Printed (p3²): reach 8.16 ft; E14: 9.12 ft."""
    total, a, p3 = 12.0, 1.0, 8.8
    printed, corrected = math.sqrt(total**2 - p3**2), math.sqrt(total**2 - (p3 - a) ** 2)
    between = 0.5 * (printed + corrected)
    # the pseudo-target straight behind the target, at a distance between the two reaches
    ok = load_scenario(PAPER, "scenario1", f"{{goal: {{pseudo_target: [{15 - between}, -10.0]}}}}")
    assert ok.goal.pseudo_target[0] == pytest.approx(15 - between)
    message = _error(f"{{goal: {{pseudo_target: [{15 - corrected - 0.05}, -10.0]}}}}")
    assert f"√((Σℓ)² − (p3 − a)²) = {corrected:.3g} ft" in message


def test_an_unreachable_pose_at_the_goal_is_a_one_line_warning():
    """The platform cannot stand at x = 19 (half-length 3.5 ft, η1 = 20) at any heading."""
    text = "{goal: {pseudo_target: [19.0, -10.0], end_effector_target: [15.0, -10.0, 8.8]}}"
    with pytest.warns(ScenarioWarning) as record:
        scenario = load_scenario(PAPER, "scenario1", text)
    assert scenario.goal.pseudo_target == [19.0, -10.0]  # a warning does not stop the run
    (warning,) = record
    message = str(warning.message)
    assert message.startswith(WHERE + "goal: no pose found") and "\n" not in message
    assert "H (" in message


def test_a_one_link_arm_off_its_reach_circle_warns():
    text = ("{robot: {link_lengths: [6.0]}, start: {link_angles_deg: [90.0]}, "
            "goal: {end_effector_target: [13.0, -10.0, 4.0]}}")
    with pytest.warns(ScenarioWarning, match="the arm cannot reach the end-effector target"):
        load_scenario(PAPER, "scenario1", text)


def _one_link_inside_its_reach(miss: float, tolerance: float) -> str:
    """A one-link arm (ℓ1 = 5, anchor (10, −10, 1)) and a target `miss` ft inside its sphere.

    For n = 1 the end-effector lies on the sphere of radius ℓ1 about the anchor, so the best
    miss is exactly ℓ1 − |ea − anchor| (ERRATA E15), whatever the search does.
    """
    direction = np.array([0.6, 0.0, 0.8])
    target = np.array([10.0, -10.0, 1.0]) + (5.0 - miss) * direction
    return ("{robot: {link_lengths: [5.0]}, start: {link_angles_deg: [90.0]}, "
            f"goal: {{end_effector_target: [{target[0]:.17g}, {target[1]:.17g}, {target[2]:.17g}]}}, "
            f"simulation: {{convergence_tolerance: {tolerance!r}}}}}")


def test_a_one_link_miss_within_the_convergence_tolerance_does_not_warn_errata_e15():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        load_scenario(PAPER, "scenario1", _one_link_inside_its_reach(0.07, 0.1))


def test_a_one_link_miss_beyond_the_convergence_tolerance_warns_with_the_numbers_errata_e15():
    with pytest.warns(ScenarioWarning) as record:
        load_scenario(PAPER, "scenario1", _one_link_inside_its_reach(0.07, 0.05))
    (warning,) = record
    message = str(warning.message)
    assert "the arm cannot reach the end-effector target" in message and "\n" not in message
    assert "best miss found, 0.07 ft, exceeds simulation.convergence_tolerance = 0.05 ft" in message


def test_a_one_link_arm_on_its_reach_circle_does_not_warn():
    # anchor (10, −10, 1), ℓ1 = 5: the target (13, −10, 5) is exactly 5 ft away
    text = ("{robot: {link_lengths: [5.0]}, start: {link_angles_deg: [90.0]}, "
            "goal: {end_effector_target: [13.0, -10.0, 5.0]}}")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        load_scenario(PAPER, "scenario1", text)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    point=st.tuples(*[st.floats(-6, 6)] * 3),
    direction=st.tuples(*[st.floats(-4, 4)] * 3),
    radius=st.floats(0.1, 3.0),
    height=st.floats(0.1, 3.0),
)
def test_segment_cylinder_distance_matches_sampling(point, direction, radius, height):
    a = np.array(point)
    b = a + np.array(direction)
    got = validation._segment_cylinder_distance(a, b, np.zeros(2), radius, height)
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    p = a + t * (b - a)
    horizontal = np.maximum(0.0, np.hypot(p[:, 0], p[:, 1]) - radius)
    vertical = np.maximum.reduce([np.zeros(len(p)), p[:, 2] - height, -p[:, 2]])
    sampled = np.hypot(horizontal, vertical).min()
    step = np.linalg.norm(b - a) / 4000
    assert got <= sampled + 1e-9
    assert got >= sampled - step - 1e-9


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    position=st.tuples(st.floats(-19, 19), st.floats(-19, 19)),
    heading=st.floats(-180, 180),
    angles=st.tuples(st.floats(-200, 380), st.floats(-380, 380)),
)
def test_the_start_check_agrees_with_the_domain(position, heading, angles):
    """The start passes the check exactly when x(0) is in D by potentials.is_in_domain."""
    scenario = copy.deepcopy(_scenario1())
    scenario.start.position = list(position)
    scenario.start.heading_deg = heading
    scenario.start.link_angles_deg = list(angles)
    P = potentials.LbcsParameters.from_scenario(scenario)
    with np.errstate(all="ignore"):
        in_d = potentials.is_in_domain(potentials.evaluate(P.initial_state(scenario), P))
    assert (list(validation.start_problems(scenario)) == []) == in_d
