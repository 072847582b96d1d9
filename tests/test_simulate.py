"""Runs through Drake's Simulator: outcomes, the dL/dt identity and the paper's scenarios."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.problem import resolve
from lbcs_drake.run import simulate as simulate_module
from lbcs_drake.run.monitor import RunMonitor
from lbcs_drake.run.simulate import OUTCOMES, simulate
from lbcs_drake.systems import plant

PAPER = config.DEFAULT_SCENARIO_FILE


def _run(name="scenario1", text=""):
    return simulate(config.load_scenario(PAPER, name, text), name)


def _all_scenarios():
    files = sorted(PAPER.parent.glob("*.yaml"))
    return [(f, name) for f in files for name in config.load_scenarios(f)]


@pytest.mark.parametrize("path,name", _all_scenarios(), ids=lambda v: getattr(v, "name", v))
def test_every_scenario_runs_briefly(path, name):
    scenario = config.load_scenario(path, name, "{simulation: {duration: 1.0}}")
    if scenario.robots:  # a team's (tests/test_team_runs.py runs them): simulate says so
        with pytest.raises(config.ScenarioError, match="simulate_team"):
            simulate(scenario, name)
        return
    result = simulate(scenario, name)
    assert result.outcome == "time_limit", result.summary["message"]
    assert result.time[0] == 0.0 and result.time[-1] == pytest.approx(1.0)
    assert np.all(np.isfinite(result.state))
    assert result.summary["min_clearance"] > 0


@pytest.mark.parametrize("mode", ["exact", "latched"])
@pytest.mark.parametrize("name", ["scenario2", "scenario3"])
def test_lyapunov_identity_along_a_short_run(name, mode):
    """dL/dt = −(δ1 v² + δ2 ϖ² + Σ δ ωi²) at every logged sample, and L never rises."""
    result = _run(name, f"{{two_step: {mode}, simulation: {{duration: 10.0, log_period: 0.01}}}}")
    s = result.summary
    assert s["lyapunov_identity_error"] <= 1e-6
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    # independent of the summary: L against the integral of the dissipation
    dissipated = np.concatenate(
        [[0], np.cumsum(0.5 * (result.dissipation[1:] + result.dissipation[:-1]) * np.diff(result.time))]
    )
    fall = result.lyapunov - result.lyapunov[0]
    np.testing.assert_allclose(fall, dissipated, atol=1e-3 * result.lyapunov[0])


@pytest.mark.parametrize("name", ["scenario1", "scenario2"])
def test_latched_converges_without_touching_an_obstacle(name):
    result = _run(name)
    s = result.summary
    assert s["outcome"] == "converged", s["message"]
    assert s["min_clearance"] > 0 and s["min_workspace_margin"] > 0 and s["min_joint_margin"] > 0
    assert s["platform_error"] < 0.1 and s["end_effector_error"] < 0.1
    assert s["time_to_converge"] == pytest.approx(s["final_time"])
    assert max(s["lyapunov_identity_error_by_phase"].values()) <= 1e-6
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    assert s["switch_time"] is not None and np.isfinite(s["lyapunov_jump"])
    # one switch, at the recorded time, and the clearance log agrees with the summary
    assert np.all(np.diff(result.phase) >= 0)
    assert result.time[result.phase == 2].min() >= s["switch_time"]
    assert result.clearance.min() >= s["min_clearance"] - 1e-12
    assert np.max(np.abs(result.state[:, 3])) < 5.0  # |v| < v_max


def test_exact_mode_stalls_on_the_ring():
    """ERRATA E11: with the exact gradient the platform stops just inside d = c."""
    result = _run("scenario1", "{two_step: exact}")
    s = result.summary
    assert s["outcome"] == "stalled", s["message"]
    d = np.linalg.norm(result.state[-1, :2] - np.array([10.0, -10.0]))
    assert 0.9 < d <= 1.0
    assert s["end_effector_error"] > 1.0
    assert s["lyapunov_identity_error"] <= 1e-6


def test_start_outside_the_domain_is_a_violation():
    scenario = config.load_scenario(PAPER, "scenario1")
    inside_rod = dataclasses.replace(scenario.start, position=[-4.5, 3.0], base_angle_deg=180.0)
    result = simulate(dataclasses.replace(scenario, start=inside_rod), "inside_rod")
    assert result.outcome == "constraint_violated"
    assert "R (platform side 'front' / rod 1)" in result.summary["message"]
    assert result.summary["final_time"] == 0.0


def test_integrator_failure_is_an_outcome(monkeypatch):
    """Drake's own failure: error control wants a step below a minimum it may not go under."""
    original = simulate_module.make_simulator

    def with_a_minimum_step(diagram, scenario):
        simulator = original(diagram, scenario)
        integrator = simulator.get_mutable_integrator()
        integrator.set_requested_minimum_step_size(0.002)
        integrator.set_throw_on_minimum_step_size_violation(True)
        return simulator

    monkeypatch.setattr(simulate_module, "make_simulator", with_a_minimum_step)
    result = _run("scenario1", "{simulation: {duration: 30.0}}")
    assert result.outcome == "integrator_failure"
    assert "Error control wants to select step smaller than minimum allowed (0.002)" in (
        result.summary["message"]
    )
    assert result.time[-1] > 0 and result.summary["final_time"] == result.time[-1]


def test_an_error_that_is_not_the_integrators_propagates_with_its_message(monkeypatch):
    original = plant.dynamics

    def failing(x, u, robot):
        if x[0] > -14.0:
            raise RuntimeError("the dynamics failed on purpose")
        return original(x, u, robot)

    monkeypatch.setattr(plant, "dynamics", failing)
    compiled = kernel.dynamics_function

    def failing_compiled():  # the double plant's compiled f(x, u, ℓ0/2) fails the same way
        f = compiled()
        return lambda x, u, half: failing(x, u, None) if x[0] > -14.0 else f(x, u, half)

    monkeypatch.setattr(kernel, "dynamics_function", failing_compiled)
    with pytest.raises(RuntimeError, match="the dynamics failed on purpose"):
        _run("scenario1", "{simulation: {duration: 30.0}}")


@pytest.mark.parametrize("error", [RuntimeError, ValueError])
def test_an_error_during_initialize_surfaces_with_its_message(monkeypatch, error):
    """Simulator.Initialize evaluates the controller first; here that one evaluation fails.

    Only the first: an error that the summary's own evaluations would raise again could
    surface by accident, however the run's except clause treats it.
    """
    scenario = config.load_scenario(PAPER, "scenario1", "{simulation: {duration: 1.0}}")
    calls = []

    def refuse_once(original):
        def evaluate(*args):
            calls.append(1)
            if len(calls) == 1:
                raise error("the kernel refused the start")
            return original(*args)

        return evaluate

    monkeypatch.setattr(kernel, "evaluate_packed", refuse_once(kernel.evaluate_packed))
    monkeypatch.setattr(potentials, "evaluate", refuse_once(potentials.evaluate))
    with pytest.raises(error, match="the kernel refused the start"):
        simulate(scenario, "scenario1")
    assert len(calls) == 1  # raised in Initialize, and nothing ran after it


@pytest.mark.parametrize(
    "message, expected",
    [
        ("Error control wants to select step smaller than minimum allowed (1e-14). This is", True),
        ("Integrator has been directed to a near zero-length step in order to obtain", True),
        ("Embedded RK2 integrator failed to take asingle fixed step to the requested time.", True),
        ("Integrator is not operating in fixed step mode and accuracy is not set", False),
        ("step size too small", False),
    ],
)
def test_only_drakes_integrator_failures_are_integrator_failures(message, expected):
    assert simulate_module.is_integrator_failure(RuntimeError(message)) is expected
    assert not simulate_module.is_integrator_failure(ValueError(message))


def test_summary_fields():
    s = _run("scenario1", "{simulation: {duration: 0.5}}").summary
    required = {
        "scenario", "two_step", "outcome", "message", "final_time", "time_to_converge",
        "platform_error", "end_effector_error", "min_clearance", "min_clearance_by_obstacle",
        "min_workspace_margin", "min_joint_margin", "max_speed_ratio", "lyapunov_initial",
        "lyapunov_final", "lyapunov_max_rise", "lyapunov_identity_error", "switch_time",
        "lyapunov_jump", "steps", "derivative_evaluations", "wall_time_s", "realtime_factor",
    }
    assert required <= set(s)
    assert s["outcome"] in OUTCOMES and s["time_to_converge"] is None
    assert s["steps"] > 0 and s["derivative_evaluations"] >= s["steps"]


def test_ctrl_c_during_the_crosscheck_keeps_the_run(monkeypatch):
    from lbcs_drake.run import crosscheck

    def interrupted(result, **options):
        raise KeyboardInterrupt

    monkeypatch.setattr(crosscheck, "crosscheck_result", interrupted)
    result = _run("scenario1", "{simulation: {duration: 1.0}}")
    assert result.outcome == "time_limit"
    assert result.summary["distance_crosscheck_ok"] is None
    assert "cross-check skipped" in result.summary["message"]


def test_max_wall_time_ends_the_run_and_keeps_it():
    # no stall detection: Table 2's gains would run the whole 500 s
    scenario = config.load_scenario(PAPER, "scenario3", "{simulation: {stall_time: 1000.0}}")
    result = simulate(scenario, "scenario3", max_wall_time=0.3, crosscheck=False)
    s = result.summary
    assert s["outcome"] == "wall_time_limit", s["message"]
    assert s["message"].startswith("wall-time limit 0.3 s reached at t = ")
    assert 0.0 < s["final_time"] < 500.0 and s["wall_time_s"] < 5.0
    assert result.time[-1] == pytest.approx(s["final_time"])


def test_l_falls_no_faster_than_the_dissipation_bound():
    """ERRATA E19: within each phase L(t1) − L(t2) ≤ max_dissipation · (t2 − t1) along a run;
    the summary's drain time is L(0) / max_dissipation, a lower bound on the time to converge."""
    result = _run("scenario1")
    s = result.summary
    P = potentials.LbcsParameters.from_scenario(result.scenario)
    assert s["lyapunov_drain_time"] == pytest.approx(result.lyapunov[0] / P.max_dissipation)
    for phase in (1, 2):
        k = result.phase == phase
        t, lyap = result.time[k], result.lyapunov[k]
        # the steepest fall over any interval of the phase: max over pairs of (L1 − L2)/Δt
        fall = (lyap[:, None] - lyap[None, :]) / np.maximum(t[None, :] - t[:, None], 1e-12)
        assert fall[np.triu_indices(len(t), 1)].max() < P.max_dissipation  # t2 > t1 only
    phase1 = result.phase == 1
    assert s["time_to_converge"] >= (result.lyapunov[0] - result.lyapunov[phase1][-1]) / P.max_dissipation


def test_a_wall_time_limited_energetic_start_says_how_long_l_takes_to_shed():
    """A start 0.03 ft from a sphere: L(0) is large, the load warns (ERRATA E19) and the cut run's
    message repeats the least time law (13) needs."""
    import warnings

    from lbcs_drake.model import validation

    base = config.load_scenario(PAPER, "scenario1")
    P = potentials.LbcsParameters.from_scenario(base)
    joints = potentials.evaluate(P.initial_state(base), P).joints
    tip = joints[-1]
    sphere = f"{{center: [{tip[0] + 1.03:.6f}, {tip[1]:.6f}, {tip[2]:.6f}], radius: 1.0}}"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = config.load_scenario(PAPER, "scenario1", f"{{spheres: [{sphere}]}}")
    messages = [str(w.message) for w in caught if "ERRATA E19" in str(w.message)]
    assert len(messages) == 1 and "sphere 1" in messages[0], messages
    P = potentials.LbcsParameters.from_scenario(scenario)
    drain = P.drain_time(potentials.evaluate(P.initial_state(scenario), P).lyapunov)
    assert drain > validation.ENERGETIC_START_TIME
    assert f"{drain:.3g} s" in messages[0]
    result = simulate(scenario, "near", max_wall_time=0.5, crosscheck=False)
    s = result.summary
    assert s["outcome"] == "wall_time_limit"
    assert s["lyapunov_drain_time"] == pytest.approx(drain)
    assert f"takes at least {drain:.3g} s to shed" in s["message"]


def test_the_minimum_step_is_forced_only_where_no_barrier_can_be_reached_in_it():
    """simulation.minimum_step_size h is set on the integrator only at states where, for every
    speed s with limit s_max and acceleration a, |a| h < (s_max − |s|) / 2, and every bounded
    family's smallest avoidance function, falling at its rate over the last step, loses less
    than a quarter of its value in h (ERRATA E7)."""
    import types

    from lbcs_drake.systems.builders import build_diagram

    scenario = config.load_scenario(PAPER, "scenario1", "{simulation: {minimum_step_size: 0.001}}")
    diagram, handles = build_diagram(scenario)
    monitor = RunMonitor(diagram, handles, handles.problem)

    class Integrator:
        def __init__(self):
            self.minimum, self.throw = [], True

        def set_requested_minimum_step_size(self, h):
            self.minimum.append(h)

        def set_throw_on_minimum_step_size_violation(self, flag):
            self.throw = flag

    integrator = Integrator()
    monitor.set_integrator(integrator)
    assert integrator.throw is False
    P = handles.params
    x = list(P.initial_state(scenario))
    margins = np.array([1.0, 1.0, np.inf, 2.0, 1.0, 1.0])  # no sphere: an empty family
    u = [0.0] * (P.n + 3)

    def step(t, x, u, margins):
        ev = types.SimpleNamespace(control=np.array(u), barrier_margins=margins)  # as evaluated
        monitor.minimum_step.update(t, x, ev)
        return integrator.minimum[-1] if integrator.minimum else None

    assert step(0.0, x, u, margins) is None  # no rate known yet: not forced
    assert step(0.01, x, u, margins) == 0.001
    u[1] = 0.51 * P.varpi_max / 0.001  # ϖ could reach past half its headroom in one step
    assert step(0.02, x, u, margins) == 0.0
    u[1] = 0.0
    x[3] = 0.99 * P.v_max  # headroom 0.01 v_max: |a| h must stay below 0.005 v_max
    u[0] = 0.0049 * P.v_max / 0.001
    assert step(0.03, x, u, margins) == 0.001
    u[0] = 0.0051 * P.v_max / 0.001
    assert step(0.04, x, u, margins) == 0.0
    u[0] = 0.0
    # a rod margin falling from 2.0 to 1.0 in 0.01 s (100 per s): 0.1 in h, below 0.25
    assert step(0.05, x, u, margins) == 0.001
    falling = margins.copy()
    falling[3] = 1.0
    assert step(0.06, x, u, falling) == 0.001
    falling = falling.copy()
    falling[3] = 0.2  # 80 per s: 0.08 in h, above a quarter of 0.2
    assert step(0.07, x, u, falling) == 0.0
    plain = RunMonitor(diagram, handles, resolve(config.load_scenario(PAPER, "scenario1")))
    plain.set_integrator(Integrator())
    assert plain.minimum_step.h == 0.0  # off by default: the integrator is left alone
