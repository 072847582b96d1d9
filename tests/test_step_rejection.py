"""The rejection of steps that end across a bounded barrier (ERRATA E21)."""

from __future__ import annotations

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import potentials
from lbcs_drake.run.monitor import (
    MIN_REJECTED_STEP,
    REJECTED_STEP_FRACTION,
    RunMonitor,
)
from lbcs_drake.run.simulate import _final_branch, simulate
from lbcs_drake.systems.builders import build_diagram

PAPER = config.DEFAULT_SCENARIO_FILE

#: Scenario 2 with explicit RK2 at a fixed step of 0.1 s: the steering rate's barrier U2 is
#: stepped across at t = 4 s; with the rejection the run goes on to the workspace's left corner,
#: for which L carries no barrier (ERRATA E5).
COARSE = ("{simulation: {duration: 30, reject_crossing_steps: %s, simulator_config: "
          "{integration_scheme: runge_kutta2, max_step_size: 0.1}}}")


def test_the_final_branch_drops_the_samples_of_abandoned_steps():
    # a run logged 0 … 0.3, a step ending at 0.3 was rejected back to 0.15 and redone
    times = [0.0, 0.1, 0.2, 0.3, 0.15, 0.2, 0.3, 0.4]
    assert _final_branch(times).tolist() == [True, True, False, False, True, True, True, True]
    assert _final_branch([0.0, 0.1, 0.1]).tolist() == [True, False, True]  # a restart's re-log
    assert _final_branch([]).tolist() == []
    assert _final_branch(np.arange(5.0)).all()


def test_rejection_is_off_by_default_and_a_coarse_step_then_crosses():
    assert config.load_scenario(PAPER, "scenario2").simulation.reject_crossing_steps is False
    s = simulate(config.load_scenario(PAPER, "scenario2", COARSE % "false"), crosscheck=False).summary
    assert s["outcome"] == "constraint_violated" and "U2" in s["message"], s["message"]
    assert s["final_time"] == pytest.approx(4.0) and s["rejected_steps"] == 0


@pytest.fixture(scope="module")
def coarse():
    """The coarse run of scenario 2 with the rejection on."""
    scenario = config.load_scenario(PAPER, "scenario2", COARSE % "true")
    return scenario, simulate(scenario, crosscheck=False)


def test_rejected_steps_keep_every_bounded_barrier_and_the_log_monotone(coarse):
    scenario, result = coarse
    s = result.summary
    assert s["rejected_steps"] > 0
    # the run now ends at what L does not bound: a left corner of the workspace (E5)
    assert s["outcome"] == "constraint_violated" and "carries no barrier" in s["message"]
    assert s["final_time"] > 4.0
    assert np.all(np.diff(result.time) > 0)  # one branch: no sample of a rejected step
    params = potentials.LbcsParameters.from_scenario(scenario)
    speeds = np.abs(result.state[:, [3, 4]]) / [params.v_max, params.varpi_max]
    omega = np.abs(result.state[:, 5 + params.n + 1:]) / params.u_max
    assert speeds.max() < 1.0 and omega.max() < 1.0  # every speed barrier held at every sample
    assert s["max_speed_ratio"] < 1.0  # and at every accepted step's end
    for x in result.state[:-1]:  # inside D up to the last state, by the NumPy reference
        assert potentials.evaluate(x, params, 1).in_domain
    # the log restarts at the step's start, so the loggers' samples stay on the period
    assert np.allclose(np.diff(result.time[:-1]), scenario.simulation.log_period)


def test_a_crossing_of_an_unbounded_corner_or_of_a_tiny_step_is_not_redone(coarse):
    scenario, result = coarse
    diagram, handles = build_diagram(scenario)
    rejection = RunMonitor(diagram, handles, handles.problem).rejection
    params = handles.params
    x = result.state[0].copy()
    x[3] = 1.5 * params.v_max  # across U1, a bounded barrier
    bounded = potentials.evaluate(x, params, 1)
    assert not bounded.in_domain
    assert rejection.verdict(2.0, bounded) == (False, "")  # no step inside D yet
    rejection.accept(1.0, None, x)
    assert rejection.verdict(2.0, bounded) == (True, "")
    redo, note = rejection.verdict(1.0 + 0.5 * MIN_REJECTED_STEP, bounded)
    assert not redo and note.startswith("; a step of 5e-11 s crossed it after 0 rejected steps")
    # the run's last state: a left corner, for which L carries no barrier as printed (E5)
    unbounded = potentials.evaluate(result.state[-1], params, 1)
    name, value = potentials.worst_constraint(unbounded, params)
    assert value <= 0 and "left corner" in name, name
    assert rejection.verdict(2.0, unbounded) == (False, "")
    assert rejection.verdict(1.0 + 0.5 * MIN_REJECTED_STEP, unbounded) == (False, "")


def test_with_no_crossing_the_rejection_changes_nothing():
    text = "{simulation: {duration: 3, reject_crossing_steps: %s}}"
    off = simulate(config.load_scenario(PAPER, "scenario1", text % "false"), crosscheck=False)
    on = simulate(config.load_scenario(PAPER, "scenario1", text % "true"), crosscheck=False)
    assert on.summary["rejected_steps"] == 0
    assert on.summary["steps"] == off.summary["steps"]
    np.testing.assert_array_equal(on.state, off.state)


#: Field 117 of the 200-field study around scenario 1 (seed 1), with the study's options: at
#: the goal (G ≈ 2e-6) the arm whips round with two joint rates pinned at ±u_max, and without
#: the rejection a step crosses |ω0| = u_max at t = 59.0 s.
FIELD_117 = (
    "{workspace: {bound_all_corners: true}, escape: {mode: landmark, max_escapes: 10}, "
    "damping: {boost: 10}, simulation: {minimum_step_size: 0.001, reject_crossing_steps: %s}, "
    "spheres: [{center: [17.11, 8.56, 0.62], radius: 2.28}, {center: [6.2, -10.26, 2.64], "
    "radius: 1.69}], rods: [{start: [1.77, -5.21, 3.43], end: [5.48, 0.38, 3.43], radius: 1.27}, "
    "{start: [10.12, -5.82, 2.29], end: [13.73, -1.18, 2.29], radius: 0.65}]}"
)


def test_field_117_converges_with_the_rejection():
    scenario = config.load_scenario(PAPER, "scenario1", FIELD_117 % "true")
    result = simulate(scenario, "field117", crosscheck=False)
    s = result.summary
    assert s["outcome"] == "converged", s["message"]
    assert s["rejected_steps"] > 0 and s["max_speed_ratio"] < 1.0
    assert s["min_clearance"] > 0 and s["lyapunov_identity_error"] <= 1e-9
    by_mode = s["lyapunov_identity_error_by_mode"]
    assert max(by_mode.values()) <= 1e-9, by_mode
    assert np.all(np.diff(result.time) > 0)


def test_the_maximum_step_halves_at_a_rejection_and_doubles_back_per_accepted_step():
    scenario = config.load_scenario(PAPER, "scenario1", "{simulation: {reject_crossing_steps: true}}")
    diagram, handles = build_diagram(scenario)
    monitor = RunMonitor(diagram, handles, handles.problem)
    rejection = monitor.rejection
    assert rejection.enabled and rejection.plant_state_is_all

    class Integrator:  # records the maximum step simulate() asks for
        maximum, initial = 0.1, None

        def get_maximum_step_size(self):
            return 0.1

        def set_maximum_step_size(self, h):
            self.maximum = h

        def request_initial_step_size_target(self, h):
            self.initial = h

        def get_fixed_step_mode(self):
            return False

    integrator = Integrator()
    monitor.set_integrator(integrator)
    context = diagram.CreateDefaultContext()
    x = context.get_continuous_state_vector().CopyToVector()
    rejection.accept(1.0, context, x)
    assert integrator.maximum == 0.1  # nothing rejected yet: the configured maximum
    rejection.reject(1.08)  # a step of 0.08 s from t = 1 crossed
    assert rejection.rejected[0] == 1.0 and rejection.rejected[2] == 1.08
    np.testing.assert_array_equal(rejection.rejected[1], x)  # the restart's state
    assert REJECTED_STEP_FRACTION == 0.5
    assert integrator.maximum == pytest.approx(0.04) and integrator.initial == integrator.maximum
    rejection.accept(1.0, context, x)  # Initialize's call of the monitor at the restart
    assert integrator.maximum == pytest.approx(0.04)
    rejection.accept(1.03, context, x)
    assert integrator.maximum == pytest.approx(0.08)
    rejection.accept(1.09, context, x)
    assert integrator.maximum == pytest.approx(0.1)  # back at the configured maximum
    assert rejection.rejections == 1
    # where another system has continuous state too, the restart keeps the whole of it
    rejection.plant_state_is_all = False
    rejection.accept(1.1, context, x[:3])
    np.testing.assert_array_equal(rejection.last_good[1], x)
