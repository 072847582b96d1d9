"""The resolved problem (lbcs_drake.model.problem): a scenario converted once per run."""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import kinematics, potentials
from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.problem import Problem, resolve

PAPER = config.DEFAULT_SCENARIO_FILE

#: A scenario whose every mode group is off its default, so a setting taken from the wrong
#: place (a default instead of the scenario's) shows.
CUSTOM = (
    "{escape: {mode: landmark, stall_time: 3.5, max_escapes: 7, distance: 2.5}, "
    "damping: {boost: 4.0, enter_drain_time: 12.0, leave_drain_time: 1.5, check_period: 0.25}, "
    "simulation: {duration: 42.0, convergence_tolerance: 0.05, stall_time: 11.0, "
    "log_period: 0.2, barrier_ratchet: 0.5, minimum_step_size: 0.001, "
    "reject_crossing_steps: true}, two_step: exact}"
)


@pytest.fixture(scope="module")
def scenario():
    return config.load_scenario(PAPER, "scenario3", CUSTOM)


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def test_resolve_holds_the_scenarios_parameters_and_start(scenario):
    problem = resolve(scenario)
    assert isinstance(problem, Problem) and problem.scenario is scenario
    expected = _fields(potentials.LbcsParameters.from_scenario(scenario))
    for name, value in _fields(problem.params).items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name)
    assert problem.robot is problem.params.robot
    assert problem.robot.link_lengths == tuple(scenario.robot.link_lengths)
    assert problem.robot.axle_distance == scenario.robot.axle_distance
    assert problem.two_step == scenario.two_step == "exact"
    assert problem.n == len(scenario.robot.link_lengths)
    assert problem.controller == scenario.controller
    # x(0): the start pose at rest, angles from the file's degrees
    index = kinematics.StateIndex(problem.n)
    x0 = problem.initial_state
    np.testing.assert_array_equal(x0[:2], scenario.start.position)
    assert x0[2] == pytest.approx(math.radians(scenario.start.heading_deg), abs=1e-15)
    angles = [scenario.start.base_angle_deg, *scenario.start.link_angles_deg]
    np.testing.assert_allclose(x0[index.theta], np.deg2rad(angles), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(x0[3:5], 0.0)
    np.testing.assert_array_equal(x0[index.omega], 0.0)
    with pytest.raises(ValueError, match="read-only"):
        x0[0] = 1.0  # shared by every block of the run


def test_resolve_holds_every_mode_groups_settings_and_the_runs(scenario):
    problem = resolve(scenario)
    for name, value in _fields(problem.escape).items():
        assert value == getattr(scenario.escape, name), name
    assert problem.escape.enabled and problem.escape.max_escapes == 7
    for name, value in _fields(problem.damping).items():
        assert value == getattr(scenario.damping, name), name
    assert problem.damping.enabled and problem.damping.boost == 4.0
    sim = scenario.simulation
    assert problem.barrier_ratchet == sim.barrier_ratchet == 0.5
    assert problem.fixed_phase is None
    for name, value in _fields(problem.run).items():
        assert value is getattr(sim, name) or value == getattr(sim, name), name
    assert problem.run.simulator_config is sim.simulator_config
    assert (problem.run.duration, problem.run.stall_time) == (42.0, 11.0)


def test_the_default_scenario_resolves_to_the_defaults_of_its_groups():
    problem = resolve(config.load_scenario(PAPER, "scenario1"))
    assert problem.escape == EscapeSettings() and not problem.escape.enabled
    assert problem.damping == DampingSettings() and not problem.damping.enabled
    assert problem.barrier_ratchet == 0.0 and problem.controller == "lbcs"


def test_a_problem_resolves_to_itself_and_takes_given_parameters(scenario, monkeypatch):
    problem = resolve(scenario)
    assert resolve(problem) is problem
    assert resolve(problem, params=problem.params) is problem
    calls = []
    original = potentials.LbcsParameters.from_scenario.__func__
    monkeypatch.setattr(potentials.LbcsParameters, "from_scenario", classmethod(
        lambda cls, s: calls.append(s) or original(cls, s)))
    boosted = dataclasses.replace(problem.params, convergence=2 * problem.params.convergence)
    given = resolve(scenario, params=boosted)
    assert given.params is boosted and not calls  # no conversion when the caller has them
    held = resolve(problem, fixed_phase=2)
    assert held.fixed_phase == 2 and held.params is problem.params and not calls
    assert problem.fixed_phase is None  # frozen: resolve made a new one
    with pytest.raises(dataclasses.FrozenInstanceError):
        problem.barrier_ratchet = 0.0


def _count_conversions(monkeypatch) -> collections.Counter:
    """Wraps the scenario's conversions with counters."""
    counts = collections.Counter()
    cls = potentials.LbcsParameters
    from_scenario = cls.from_scenario.__func__

    def counted_from_scenario(klass, scenario):
        counts["LbcsParameters.from_scenario"] += 1
        return from_scenario(klass, scenario)

    init = kinematics.RobotGeometry.__init__

    def counted_init(self, *args, **kwargs):
        counts["RobotGeometry"] += 1
        init(self, *args, **kwargs)

    monkeypatch.setattr(cls, "from_scenario", classmethod(counted_from_scenario))
    monkeypatch.setattr(kinematics.RobotGeometry, "__init__", counted_init)
    for settings in (EscapeSettings, DampingSettings):
        original = settings.from_config.__func__

        def counted(klass, section, original=original):
            counts[f"{klass.__name__}.from_config"] += 1
            return original(klass, section)

        monkeypatch.setattr(settings, "from_config", classmethod(counted))
    return counts


@pytest.mark.parametrize("controller,crosscheck", [
    ("lbcs", "closest"), ("lbcs", "full"), ("cbf_qp", "closest"),
])
def test_one_simulate_converts_the_scenario_once(monkeypatch, controller, crosscheck):
    from lbcs_drake.run.simulate import simulate

    scenario = config.load_scenario(  # loading checks the scenario: before the counting
        PAPER, "scenario1", f"{{controller: {controller}, simulation: {{duration: 0.5}}}}"
    )
    counts = _count_conversions(monkeypatch)
    result = simulate(scenario, crosscheck=crosscheck)
    assert result.summary["distance_crosscheck_mode"] == crosscheck  # the cross-check ran
    assert result.summary["controller"] == controller
    assert counts == {
        "LbcsParameters.from_scenario": 1, "RobotGeometry": 1,
        "EscapeSettings.from_config": 1, "DampingSettings.from_config": 1,
    }, counts


def test_the_builders_convert_a_scenario_once_each_and_a_problem_never(monkeypatch):
    from pydrake.systems.framework import DiagramBuilder

    from lbcs_drake.systems import builders

    scenario = config.load_scenario(PAPER, "scenario1")
    counts = _count_conversions(monkeypatch)
    builder = DiagramBuilder()
    builders.add_mobile_manipulator(builder, scenario)
    builders.add_lbcs_controller(builder, scenario)
    assert counts["LbcsParameters.from_scenario"] == 2  # each resolves the scenario it is given
    counts.clear()
    problem = resolve(scenario)
    diagram, handles = builders.build_diagram(problem)
    builders.make_simulator(diagram, problem)
    builders.build_scene_diagram(problem)
    builder = DiagramBuilder()
    builders.add_mobile_manipulator(builder, problem)
    builders.add_controller(builder, problem)
    assert handles.problem is problem and handles.params is problem.params
    assert counts["LbcsParameters.from_scenario"] == 1 and counts["RobotGeometry"] == 1
