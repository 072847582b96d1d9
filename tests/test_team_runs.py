"""A team from a scenario's ``robots:`` list (config) and its runs (run.team)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.config import ScenarioError
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.studies import sweep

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
