"""Tests of lbcs_drake.config: strict loading, the paper's scenarios, merging, validation."""

import dataclasses
import math
import re
import typing
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from lbcs_drake import config
from lbcs_drake.config import (
    Gains,
    Rod,
    Scenario,
    ScenarioError,
    Sphere,
    load_scenario,
    load_scenarios,
    save_scenario,
    scenario_n,
    validate,
)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
SCENARIO_FILES = sorted(SCENARIO_DIR.glob("*.yaml"))
PAPER = config.DEFAULT_SCENARIO_FILE
PAPER_NAMES = ("scenario1", "scenario2", "scenario3", "scenario3_tuned", "scenario3_escape")


def _write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _set(obj, path, value):
    """Sets the field at a dotted path such as ``rods[0].start`` (test helper)."""
    *parents, last = re.findall(r"\w+|\[\d+\]", path)
    for part in parents:
        obj = obj[int(part[1:-1])] if part.startswith("[") else getattr(obj, part)
    if last.startswith("["):
        obj[int(last[1:-1])] = value
    else:
        setattr(obj, last, value)


def _schema_fields(schema):
    if dataclasses.is_dataclass(schema):
        return {f.name: f.type for f in dataclasses.fields(schema)}
    return {f.name: f.type for f in getattr(schema, "__fields__", ())}  # SimulatorConfig


def _missing_keys(node, schema, path=""):
    """Every schema key that the raw YAML ``node`` leaves out (a walk written for the test);
    an optional key (``Optional[X]``, written only when set: goal.pseudo_target_auto) is not
    missing."""
    if typing.get_origin(schema) is list:
        item = typing.get_args(schema)[0]
        return [m for i, x in enumerate(node) for m in _missing_keys(x, item, f"{path}[{i}]")]
    fields = _schema_fields(schema)
    missing = [f"{path}.{name}" for name, sub_schema in fields.items()
               if name not in node and typing.get_origin(sub_schema) is not typing.Union]
    for name, sub_schema in fields.items():
        if name in node:
            missing += _missing_keys(node[name], sub_schema, f"{path}.{name}")
    return missing


def test_missing_keys_helper_finds_a_left_out_key():
    raw = yaml.safe_load(PAPER.read_text(encoding="utf-8"))["scenario3"]
    del raw["rods"][1]["radius"], raw["simulation"]["simulator_config"]["start_time"]
    assert _missing_keys(raw, Scenario) == [
        ".rods[1].radius",
        ".simulation.simulator_config.start_time",
    ]


# ---- The scenario files ------------------------------------------------------------------


def test_default_file_is_the_papers():
    assert PAPER == SCENARIO_DIR / "paper.yaml"
    assert PAPER.is_file()
    assert config.DEFAULT_SCENARIO_NAME == "scenario1"


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_every_scenario_file_loads_strictly_and_validates(path):
    scenarios = load_scenarios(path)
    assert scenarios
    for name, scenario in scenarios.items():
        validate(scenario, f"{path}: scenario '{name}'")
        assert load_scenario(path, name) == scenario


def test_paper_file_holds_the_four_scenarios():
    assert tuple(load_scenarios(PAPER)) == PAPER_NAMES


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_paper_file_writes_every_key(name):
    raw = yaml.safe_load(PAPER.read_text(encoding="utf-8"))[name]
    assert _missing_keys(raw, Scenario) == []


def test_scenario1_is_the_defaults_plus_one_rod():
    # Section 7.1: rod (0, 3, 0)-(0, 3, 4), cross-sectional diameter 4 (ERRATA E8).
    expected = Scenario(rods=[Rod(start=[0, 3, 0], end=[0, 3, 4], radius=4 / 2)])
    assert load_scenario() == expected
    assert load_scenario(PAPER, "scenario1") == expected


def test_scenario1_defaults_match_the_paper():
    s = Scenario()
    r = s.robot
    assert (r.axle_distance, r.axle_length, r.safety_margin, r.base_height) == (5, 4.3, 1, 1)
    assert r.link_lengths == [6, 6]
    np.testing.assert_allclose(np.deg2rad(s.start.link_angles_deg), [np.pi / 2, -np.pi / 4])
    assert (s.limits.max_speed, s.limits.max_steering_angle_deg) == (5, 70)
    assert s.limits.max_joint_speed == 1
    assert s.goal.pseudo_target == [10, -10]
    assert s.goal.end_effector_target == [15, -10, 8.8]
    g = s.gains
    assert (g.convergence, g.angle_restoring, g.velocity_limits, g.joint_limits) == (
        10,
        5,
        0.01,
        0.01,
    )
    assert (g.rod_avoidance, g.arm_workspace, g.platform_workspace) == (0.5, 0.1, 0.1)
    assert (s.workspace.half_length, s.workspace.half_width, s.workspace.height) == (20, 20, 10)
    assert s.two_step == "latched"
    sim = s.simulation.simulator_config
    assert (sim.integration_scheme, sim.accuracy) == ("runge_kutta3", 1e-6)


def test_scenario2_matches_table1():
    s = load_scenario(PAPER, "scenario2")
    assert s.start.position == [-15, 10]
    np.testing.assert_allclose(np.deg2rad(s.start.link_angles_deg), [np.pi / 2, -np.pi / 4])
    assert s.goal.pseudo_target == [15, -15]
    assert s.goal.end_effector_target == [18, -18, 8.8]
    assert s.robot.link_lengths == [5, 5]
    assert s.spheres == []
    assert s.rods == [
        Rod([2, -8, 0], [2, -8, 4], 2.0),  # radius 2 (ERRATA E8)
        Rod([2, 10, 0], [2, 10, 4], 2.0),
        Rod([2, -8, 4], [2, 10, 4], 2.0),
    ]
    g = s.gains
    assert (g.convergence, g.velocity_limits, g.joint_limits, g.rod_avoidance) == (
        10,
        0.1,
        0.1,
        0.5,
    )
    assert (g.arm_workspace, g.platform_workspace, g.angle_restoring) == (0.1, 0.1, 5)
    assert s.limits == config.Limits(max_speed=5, max_steering_angle_deg=70, max_joint_speed=1)


def test_scenario3_matches_table2_and_errata():
    s = load_scenario(PAPER, "scenario3")
    assert scenario_n(s) == 4
    assert s.start.position == [-15, 15]
    theta = 2 * np.pi / 5
    np.testing.assert_allclose(np.deg2rad(s.start.link_angles_deg), [theta, -theta] * 2)
    assert s.robot.link_lengths == [5] * 4
    assert s.goal.pseudo_target == [15, -10]
    assert s.goal.end_effector_target == [22, -15, 12]
    assert s.spheres == [Sphere([0, 0, 1], 2)]
    # ERRATA E10: η = (25, 25, 25); the shelf is a frame of four rods r = 0.1 at z = 12.
    assert (s.workspace.half_length, s.workspace.half_width, s.workspace.height) == (25, 25, 25)
    ends = {tuple(map(tuple, (rod.start, rod.end))) for rod in s.rods}
    assert ends == {
        ((25, 25, 12), (25, -25, 12)),
        ((20, 25, 12), (20, -25, 12)),
        ((20, 25, 12), (25, 25, 12)),
        ((20, -25, 12), (25, -25, 12)),
    }
    assert {rod.radius for rod in s.rods} == {0.1}
    g = s.gains
    assert (g.convergence, g.velocity_limits, g.joint_limits) == (10, 0.1, 0.1)
    assert (g.sphere_avoidance, g.rod_avoidance, g.arm_workspace) == (0.5, 0.1, 0.1)
    assert (g.platform_workspace, g.angle_restoring) == (0.1, 5)


def test_scenario3_tuned_differs_only_in_two_gains():
    s3 = load_scenario(PAPER, "scenario3")
    tuned = load_scenario(PAPER, "scenario3_tuned")
    gains = dataclasses.replace(s3.gains, sphere_avoidance=2.0, convergence=15.0)
    assert tuned == dataclasses.replace(s3, gains=gains)
    assert tuned != s3


def test_every_paper_scenario_shares_the_simulation_settings():
    for s in load_scenarios(PAPER).values():
        assert s.two_step == "latched"
        assert s.simulation == config.Simulation()


# ---- Equality, round trip, merge ---------------------------------------------------------


def test_simulation_equality_compares_the_simulator_config():
    a, b = config.Simulation(), config.Simulation()
    assert a == b  # SimulatorConfig itself only compares by identity
    b.simulator_config.accuracy = 1e-3
    assert a != b
    assert config.Simulation().simulator_config is not config.Simulation().simulator_config


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_save_load_round_trip(tmp_path, name):
    scenario = load_scenario(PAPER, name)
    scenario.simulation.simulator_config.max_step_size = 0.05
    path = tmp_path / "out.yaml"
    save_scenario(scenario, path, "saved")
    assert load_scenario(path, "saved") == scenario
    assert list(load_scenarios(path)) == ["saved"]


def test_a_file_may_leave_keys_out(tmp_path):
    path = _write(tmp_path, "short: {two_step: exact, robot: {base_height: 2.0}}\n")
    expected = Scenario(two_step="exact")
    expected.robot.base_height = 2.0
    assert load_scenario(path, "short") == expected


def test_numbers_in_exponent_form_without_a_dot_are_read(tmp_path):
    # YAML 1.1 reads 1e-3 as a string; Drake's loader parses it as a float.
    path = _write(tmp_path, "s: {simulation: {simulator_config: {accuracy: 1e-3}}}\n")
    assert load_scenario(path, "s").simulation.simulator_config.accuracy == 1e-3


def test_text_merge_changes_only_the_named_fields():
    base = load_scenario(PAPER, "scenario2")
    merged = load_scenario(PAPER, "scenario2", text="{two_step: exact, simulation: {duration: 50}}")
    expected = dataclasses.replace(
        base,
        two_step="exact",
        simulation=dataclasses.replace(base.simulation, duration=50.0),
    )
    assert merged == expected
    assert merged.simulation.simulator_config.integration_scheme == "runge_kutta3"


def test_text_merge_keeps_sibling_fields_of_nested_configs():
    merged = load_scenario(text="{simulation: {simulator_config: {accuracy: 1.0e-3}}}")
    sim = merged.simulation.simulator_config
    assert sim.accuracy == 1e-3
    assert sim.integration_scheme == "runge_kutta3"
    assert merged.simulation.duration == 500.0
    assert merged.rods == load_scenario().rods


def test_text_merge_replaces_lists():
    merged = load_scenario(
        text="{robot: {link_lengths: [4.0]}, start: {link_angles_deg: [30]}, rods: [],"
        " goal: {end_effector_target: [13.4641016, -10.0, 3.0]}}"  # one 4 ft link at 30°
    )
    assert merged.robot.link_lengths == [4.0]
    assert merged.start.link_angles_deg == [30.0]
    assert merged.rods == []
    assert merged.robot.axle_distance == 5.0


@pytest.mark.parametrize("text", [None, "", "   ", "{}"])
def test_empty_text_changes_nothing(text):
    assert load_scenario(text=text) == load_scenario()


def test_text_merge_is_validated():
    with pytest.raises(ScenarioError, match=r"start\.link_angles_deg: must have 3 entries"):
        load_scenario(text="{robot: {link_lengths: [1.0, 2.0, 3.0]}}")


def test_yaml_anchors_and_private_templates_work(tmp_path):
    text = """
_base: &base
  two_step: exact
  robot: {link_lengths: [5.0, 5.0]}
a:
  <<: *base
b:
  <<: *base
  two_step: gain_scheduled
"""
    scenarios = load_scenarios(_write(tmp_path, text))
    assert list(scenarios) == ["a", "b"]
    assert scenarios["a"].two_step == "exact"
    assert scenarios["b"].two_step == "gain_scheduled"
    assert scenarios["a"].robot.link_lengths == scenarios["b"].robot.link_lengths == [5.0, 5.0]


def test_private_keys_in_text_are_unknown_keys():
    with pytest.raises(ScenarioError, match=r"text override: _two_step: unknown key"):
        load_scenario(text="{_two_step: exact}")


# ---- Strictness --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "body, field",
    [
        ("{colour: red}", "colour"),
        ("{robot: {axel_distance: 5}}", "robot.axel_distance"),
        ("{simulation: {simulator_config: {accurcy: 1.0}}}", "simulation.simulator_config.accurcy"),
        ("{rods: [{start: [0, 0, 0], end: [0, 0, 1], radius: 1, colour: red}]}", "rods[0].colour"),
    ],
)
def test_unknown_key_is_an_error_naming_it(tmp_path, body, field):
    path = _write(tmp_path, f"foo: {body}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, "foo")
    message = str(info.value)
    assert message.startswith(f"{path}: scenario 'foo': {field}: unknown key")
    assert "\n" not in message
    with pytest.raises(ScenarioError, match=re.escape(field)):
        load_scenarios(path)
    with pytest.raises(ScenarioError, match=re.escape(f"text override: {field}: unknown key")):
        load_scenario(text=body)


@pytest.mark.parametrize(
    "body, field, problem",
    [
        ("{robot: 3}", "robot", "expected a mapping"),
        ("{robot: {axle_distance: [5]}}", "robot.axle_distance", "expected a number"),
        ("{robot: {axle_distance: five}}", "robot.axle_distance", "expected a number"),
        ("{robot: {axle_distance: true}}", "robot.axle_distance", "expected a number"),
        ("{robot: {link_lengths: 6}}", "robot.link_lengths", "expected a list"),
        ("{robot: {link_lengths: [6, x]}}", "robot.link_lengths[1]", "expected a number"),
        ("{two_step: 3}", "two_step", "expected a str"),
        ("{workspace: {bound_all_corners: 1}}", "workspace.bound_all_corners", "expected a bool"),
        ("{rods: [{start: [0, 0, 0], end: [0, 0, 1]}]}", "rods[0]", "missing radius"),
        ("{spheres: [{radius: 1.0}]}", "spheres[0]", "missing center"),
    ],
)
def test_wrong_type_is_an_error_naming_the_field(tmp_path, body, field, problem):
    path = _write(tmp_path, f"foo: {body}\n")
    with pytest.raises(ScenarioError, match=re.escape(f"'foo': {field}: {problem}")):
        load_scenario(path, "foo")


def test_unknown_scenario_name_lists_the_available_ones():
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER, "scenario4")
    message = str(info.value)
    assert "'scenario4'" in message
    for name in PAPER_NAMES:
        assert name in message


@pytest.mark.parametrize(
    "text, problem",
    [
        ("foo: {robot: {axle_distance: 5\n", "YAML syntax error"),
        ("foo: [1, 2\nbar: {", "YAML syntax error"),
        ("foo:\n  robot: {a: 1}\n bad indentation: 2\n", "YAML syntax error"),
        ("", "expected a mapping"),
        ("# only a comment\n", "expected a mapping"),
        ("- foo\n- bar\n", "expected a mapping"),
        ("foo: 3\n", "scenario 'foo': expected a mapping"),
        ("foo: {}\nfoo: {}\n", "duplicated key 'foo'"),
        ("foo: {robot: {base_height: 1.0, base_height: 2.0}}\n", "duplicated key 'base_height'"),
    ],
)
def test_bad_file_is_a_one_line_error_naming_the_file(tmp_path, text, problem):
    path = _write(tmp_path, text, "bad.yaml")
    for load in (load_scenarios, lambda p: load_scenario(p, "foo")):
        with pytest.raises(ScenarioError) as info:
            load(path)
        message = str(info.value)
        assert message.startswith(f"{path}: ")
        assert problem in message
        assert "\n" not in message and "Traceback" not in message


def test_missing_file_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.yaml")


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


# ---- Validation rules --------------------------------------------------------------------


def _valid_scenario():
    return Scenario(
        spheres=[Sphere(center=[0.0, 0.0, 1.0], radius=2.0)],
        rods=[Rod(start=[0.0, 3.0, 0.0], end=[0.0, 3.0, 4.0], radius=2.0)],
    )


_POSITIVE_FIELDS = [
    "robot.axle_distance",
    "robot.axle_length",
    "robot.safety_margin",
    "robot.base_height",
    "limits.max_speed",
    "limits.max_steering_angle_deg",
    "limits.max_joint_speed",
    "goal.switch_distance",
    "workspace.half_length",
    "workspace.half_width",
    "workspace.height",
    "spheres[0].radius",
    "rods[0].radius",
    "simulation.duration",
    "simulation.convergence_tolerance",
    "simulation.stall_time",
    "simulation.log_period",
    "simulation.simulator_config.accuracy",
] + [f"gains.{f.name}" for f in dataclasses.fields(Gains)]

_BAD_VALUES = (
    [(path, 0.0) for path in _POSITIVE_FIELDS]
    + [(path, -1.0) for path in _POSITIVE_FIELDS[:4]]
    + [
        ("robot.link_lengths", []),
        ("robot.link_lengths[1]", -1.0),
        ("start.link_angles_deg", [90.0]),
        ("start.position", [1.0, 2.0, 3.0]),
        ("goal.pseudo_target", [1.0]),
        ("goal.end_effector_target", [1.0, 2.0]),
        ("spheres[0].center", [0.0, 0.0]),
        ("rods[0].start", [0.0, 3.0]),
        ("rods[0].end", [0.0, 3.0, 4.0, 5.0]),
        ("start.heading_deg", math.nan),
        ("start.link_angles_deg[0]", math.inf),
        ("goal.end_effector_target[2]", -math.inf),
        ("spheres[0].center[1]", math.nan),
        ("rods[0].end[0]", math.nan),
        ("robot.axle_distance", math.nan),
        ("limits.max_steering_angle_deg", 90.0),
        ("limits.max_steering_angle_deg", 120.0),
        ("two_step", "both"),
        ("simulation.simulator_config.integration_scheme", "rk4"),
        ("rods[0].end", [0.0, 3.0, 0.0]),  # start == end
    ]
)


def test_valid_scenario_passes():
    validate(_valid_scenario())
    validate(Scenario())


@pytest.mark.parametrize("path, value", _BAD_VALUES)
def test_validate_rejects(path, value):
    scenario = _valid_scenario()
    _set(scenario, path, value)
    field = "rods[0]" if path == "rods[0].end" and value == [0.0, 3.0, 0.0] else path
    with pytest.raises(ScenarioError, match=r"^" + re.escape(f"x.yaml: scenario 's': {field}")):
        validate(scenario, "x.yaml: scenario 's'")
    with pytest.raises(ScenarioError, match=r"^" + re.escape(field)):
        validate(scenario)


def test_load_reports_validation_errors_with_file_scenario_and_field(tmp_path):
    path = _write(tmp_path, "foo: {robot: {link_lengths: [6.0, -1.0]}}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, "foo")
    assert str(info.value) == (
        f"{path}: scenario 'foo': robot.link_lengths[1]: must be positive, got -1.0"
    )


def test_scenario_n():
    assert scenario_n(Scenario()) == 2
    assert scenario_n(load_scenario(PAPER, "scenario3")) == 4


def test_two_step_modes():
    assert config.TWO_STEP_MODES == ("exact", "gain_scheduled", "latched")
    for mode in config.TWO_STEP_MODES:
        validate(dataclasses.replace(Scenario(), two_step=mode))


def test_a_scenario_pickles_with_its_simulator_config():
    import pickle

    scenario = config.load_scenario(
        PAPER, "scenario2",
        "{simulation: {simulator_config: {integration_scheme: runge_kutta2, max_step_size: 0.05}}}")
    copy = pickle.loads(pickle.dumps(scenario))
    assert copy == scenario
    assert copy.simulation.simulator_config.integration_scheme == "runge_kutta2"
    assert copy.simulation.simulator_config.max_step_size == 0.05


def test_lbcs_only_options_with_another_controller_warn_that_they_are_ignored():
    text = ("{controller: cbf_qp, escape: {mode: landmark}, damping: {boost: 10}, "
            "simulation: {minimum_step_size: 0.001, reject_crossing_steps: true}}")
    with pytest.warns(config.ScenarioWarning) as record:
        config.load_scenario(PAPER, "scenario1", text)
    ignored = [m.group(1) for w in record
               if (m := re.search(r"([\w.]+): applies to controller: lbcs only", str(w.message)))]
    assert ignored == ["escape.mode", "damping.boost", "simulation.minimum_step_size",
                       "simulation.reject_crossing_steps"], ignored
    with warnings.catch_warnings():
        warnings.simplefilter("error", config.ScenarioWarning)
        config.load_scenario(PAPER, "scenario1", text.replace("cbf_qp", "lbcs"))
        config.load_scenario(PAPER, "scenario1", "{controller: cbf_qp}")


@pytest.mark.parametrize("path", sorted(Path(config.DEFAULT_SCENARIO_FILE).parent.glob("*.yaml")))
def test_libyaml_reading_gives_what_drakes_loader_reads_from_the_file(path):
    """load_scenario reads with libyaml and types one scenario from its mapping; Drake's own
    loader, parsing the whole file, is the reference."""
    for name, raw in config._read(path).items():
        fast = config._typed_scenario("w", raw, path, name)
        drake = config._typed("w", raw, filename=str(path), child_name=name)
        assert fast == drake, name


def test_yaml_errors_keep_pure_pyyamls_wording():
    with pytest.raises(config.ScenarioError, match="found undefined alias 'x'"):
        config.load_scenario(PAPER, "scenario1", "{a: *x}")
    with pytest.raises(config.ScenarioError, match=r"\(line 1, column 10\): expected ',' or ']'"):
        config.load_scenario(PAPER, "scenario1", "{a: [1, 2}")


def test_the_cluttered_preset_sets_its_keys_and_an_explicit_key_wins():
    s = config.load_scenario(name="scenario1", text="{preset: cluttered}")
    assert s.route.mode == "plan" and s.route.switch_speed == 0.7
    assert s.route.planner == "poses" and s.route.replanner == "poses"
    assert s.route.max_leg == 4.0 and s.route.anchor_margin and s.route.replan_legs
    assert s.route.avoid_stalled and s.route.replan_goal_tolerance == 0.36
    assert s.barriers.range == 4.0 and s.barriers.speed_floor == 1.0
    assert s.escape.mode == "landmark" and s.escape.max_escapes == 10
    assert s.escape.park_in_niche and s.escape.max_per_leg == 3 and s.escape.critical_points
    assert s.damping.boost == 10.0 and s.workspace.bound_all_corners
    assert s.simulation.minimum_step_size == 0.001 and s.simulation.reject_crossing_steps
    # the scenario's own key wins, and the rest of the section is still the preset's
    mine = config.load_scenario(name="scenario1",
                                text="{preset: cluttered, barriers: {speed_floor: 0.5}}")
    assert mine.barriers.speed_floor == 0.5 and mine.barriers.range == s.barriers.range
    # the paper's scenario is untouched without the preset
    plain = config.load_scenario(name="scenario1")
    assert plain.barriers.speed_floor == 0.0 and plain.route.switch_speed == 1.0
    assert plain.route.planner == plain.route.replanner == "grid"
    assert plain.route.max_leg == 8.0  # route.MAX_LEG
    assert not plain.route.anchor_margin and not plain.route.replan_legs
    assert not plain.route.avoid_stalled and plain.route.replan_goal_tolerance == 1.0
    assert not plain.escape.park_in_niche and plain.escape.max_per_leg == 0
    assert not plain.escape.critical_points


def test_an_unknown_preset_is_named():
    with pytest.raises(config.ScenarioError, match="preset: must be one of"):
        config.load_scenario(name="scenario1", text="{preset: tidy}")
