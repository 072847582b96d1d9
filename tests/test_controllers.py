"""Any controller in the loop: a user's LeafSystem, the CBF-QP baseline selected by the
scenario, through build_diagram, simulate and the command line."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, LeafSystem

from lbcs_drake import cli, config
from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import StateIndex, end_effector
from lbcs_drake.model.problem import resolve
from lbcs_drake.run.simulate import LYAPUNOV_FIELDS, OUTCOMES, simulate
from lbcs_drake.systems.builders import build_diagram


class GoToGoal(LeafSystem):
    """Drives the platform's centre towards a point, the arm held still: a plain
    proportional law on the desired speeds, no Lyapunov function, no clearance output."""

    def __init__(self, n: int, goal, v_max: float, varpi_max: float, gain: float = 2.0):
        super().__init__()
        self._index = StateIndex(n)
        self._goal = np.asarray(goal, float)
        self._v_max, self._varpi_max, self._gain = v_max, varpi_max, gain
        self.DeclareVectorInputPort("state", self._index.size)
        self.DeclareVectorOutputPort("control", self._index.control_size, self._calc)

    def _calc(self, context, output):
        x = self.get_input_port(0).Eval(context)
        dx, dy = self._goal - x[:2]
        bearing = math.atan2(dy, dx) - x[2]
        distance = math.hypot(dx, dy)
        v_d = np.clip(0.5 * distance * math.cos(bearing), -0.4 * self._v_max, 0.4 * self._v_max)
        w_d = np.clip(math.sin(bearing), -0.4 * self._varpi_max, 0.4 * self._varpi_max)
        u = np.empty(self._index.control_size)
        u[0] = self._gain * (v_d - x[3])
        u[1] = self._gain * (w_d - x[4])
        u[2:] = -self._gain * x[self._index.omega]
        output.SetFromVector(u)


class Brake(LeafSystem):
    """u = −k ν: the robot, starting at rest, stays at rest away from its goal."""

    def __init__(self, n: int, gain: float = 1.0):
        super().__init__()
        index = StateIndex(n)
        self._speeds = _speeds(n)
        self._gain = gain
        self.DeclareVectorInputPort("state", index.size)
        self.DeclareVectorOutputPort("control", index.control_size, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(-self._gain * self.get_input_port(0).Eval(context)[self._speeds])


def _scenario(text: str = "", name: str = "scenario1"):
    return config.load_scenario(name=name, text=text or None)


def _go_to_goal(scenario):
    P = potentials.LbcsParameters.from_scenario(scenario)
    return GoToGoal(P.n, P.pseudo_target, P.v_max, P.varpi_max), P


def test_a_users_controller_gets_an_outcome_and_a_summary():
    scenario = _scenario("{simulation: {duration: 8}}")
    controller, P = _go_to_goal(scenario)
    result = simulate(scenario, "scenario1", controller=controller, crosscheck="off")
    s = result.summary
    assert s["outcome"] in OUTCOMES and s["outcome"] == "time_limit"
    assert s["controller"] == "GoToGoal"
    assert s["lyapunov_available"] is False and not result.lyapunov_available
    assert all(s[field] is None for field in LYAPUNOV_FIELDS)
    assert s["lyapunov_jump"] is None and s["escapes"] == 0 and s["qp_fallbacks"] is None
    # the clearances and margins are the NumPy reference's at every logged state, at least
    evaluations = [potentials.evaluate(x, P, 1) for x in result.state]
    logged = np.min([ev.clearance for ev in evaluations], axis=0)
    assert np.all(np.array(s["min_clearance_by_obstacle"]) <= logged + 1e-12)
    assert np.array(s["min_clearance_by_obstacle"]) == pytest.approx(logged, abs=0.05)
    assert s["min_workspace_margin"] <= min(ev.min_workspace_margin for ev in evaluations)
    assert s["min_joint_margin"] <= min(ev.min_joint_margin for ev in evaluations)
    np.testing.assert_allclose(result.clearance, [ev.clearance for ev in evaluations],
                               atol=1e-9)
    # the platform moved towards its goal, along a path no shorter than the chord
    start, end = result.state[0, :2], result.state[-1, :2]
    assert np.linalg.norm(end - P.pseudo_target) < np.linalg.norm(start - P.pseudo_target) - 1
    chord = float(np.linalg.norm(end - start))
    assert chord <= s["platform_path_length"] <= P.v_max * s["final_time"]
    ee_chord = np.linalg.norm(end_effector(result.state[-1], P.robot)
                              - end_effector(result.state[0], P.robot))
    assert ee_chord <= s["end_effector_path_length"] + 1e-12
    assert s["platform_error"] == pytest.approx(np.linalg.norm(end - P.pseudo_target))


def test_a_controller_at_rest_without_l_stalls_after_stall_time():
    scenario = _scenario("{simulation: {duration: 30, stall_time: 3}}")
    P = potentials.LbcsParameters.from_scenario(scenario)
    result = simulate(scenario, "scenario1", controller=Brake(P.n), crosscheck="off")
    s = result.summary
    assert s["outcome"] == "stalled" and s["stall_kind"] == "at_rest", s["message"]
    # at rest from t = 0: the stall is found at the first step at least stall_time in
    assert 3.0 <= s["final_time"] < 3.0 + 0.5
    assert "at rest" in s["message"] and s["lyapunov_available"] is False


#: The ``lyapunov`` port's elements, in the order build_diagram and simulate read them.
LYAPUNOV_PORT = ("lyapunov", "rate", "dissipation")


class EnergyBrake(LeafSystem):
    """u = −K ν (K = diag(k), one gain per speed) with L = ½|ν|² on its ``lyapunov`` port, its
    elements in the order ``order``.

    System (3) integrates the speeds' derivatives straight from the control (ν̇ = u), so from
    ν(0) the speeds are νi(0) e^{−ki t} and L = ½ Σ νi(0)² e^{−2 ki t}. dL/dt is ν·u of the
    control actually sent; the dissipation claimed is −k_d |ν|² (k_d: the smallest gain, a
    bound on the decay that is the rate itself when the gains are equal).
    """

    def __init__(self, n: int, gains, order=LYAPUNOV_PORT):
        super().__init__()
        index = StateIndex(n)
        self._speeds = _speeds(n)
        self._gains = np.broadcast_to(np.asarray(gains, float), self._speeds.shape)
        self._order = [LYAPUNOV_PORT.index(name) for name in order]
        self.DeclareVectorInputPort("state", index.size)
        self.DeclareVectorOutputPort("control", index.control_size, self._calc)
        self.DeclareVectorOutputPort("lyapunov", 3, self._calc_lyapunov)

    def _control(self, context):
        return -self._gains * self.get_input_port(0).Eval(context)[self._speeds]

    def _calc(self, context, output):
        output.SetFromVector(self._control(context))

    def _calc_lyapunov(self, context, output):
        nu = self.get_input_port(0).Eval(context)[self._speeds]
        values = np.array([0.5 * (nu @ nu), nu @ self._control(context),
                           -self._gains.min() * (nu @ nu)])
        output.SetFromVector(values[self._order])


def _speeds(n: int) -> np.ndarray:
    """The state's indices of ν = (v, ϖ, ω0..ωn), in the control's order."""
    index = StateIndex(n)
    return np.r_[3, 4, np.arange(index.omega.start, index.omega.stop)]


def _energy_brake_run(gains, order=LYAPUNOV_PORT):
    """EnergyBrake for 2 s from scenario 1's start pose with the speeds ν(0) (a Problem with
    its x(0) replaced); returns (result, ν(0), the gains per speed)."""
    problem = resolve(_scenario("{simulation: {duration: 2}}"))
    P = problem.params
    nu0 = np.r_[0.5 * P.v_max, -0.3 * P.varpi_max, np.linspace(0.2, -0.15, P.n + 1) * P.u_max]
    x0 = problem.initial_state.copy()
    x0[_speeds(P.n)] = nu0
    problem = dataclasses.replace(problem, initial_state=x0)
    controller = EnergyBrake(P.n, gains, order)
    result = simulate(problem, "s", controller=controller, crosscheck="off")
    return result, nu0, np.broadcast_to(np.asarray(gains, float), nu0.shape)


def _energy_mismatches(result, nu0, gains) -> list[str]:
    """The run's L fields that disagree with EnergyBrake's closed form, by name."""
    s, t = result.summary, result.time
    squares = nu0**2 * np.exp(-2.0 * np.outer(t, gains))  # νi(t)², (samples, speeds)
    L = 0.5 * squares.sum(axis=1)
    rate = -(squares * gains).sum(axis=1)
    dissipation = -gains.min() * squares.sum(axis=1)
    identity = np.abs(rate - dissipation).max() / max(1.0, np.abs(dissipation).max())
    checks = {
        "lyapunov_initial": s["lyapunov_initial"] == pytest.approx(0.5 * nu0 @ nu0, rel=1e-12),
        "lyapunov_final": s["lyapunov_final"] == pytest.approx(L[-1], rel=1e-6),
        "logged L": np.allclose(result.lyapunov, L, rtol=1e-6, atol=0.0),
        "logged dL/dt": np.allclose(result.lyapunov_rate, rate, rtol=1e-6, atol=0.0),
        "logged dissipation": np.allclose(result.dissipation, dissipation, rtol=1e-6, atol=0.0),
        "lyapunov_identity_error": (
            s["lyapunov_identity_error"] == pytest.approx(identity, rel=1e-6, abs=1e-9)),
    }
    return [name for name, ok in checks.items() if not ok]


def test_a_controller_with_a_lyapunov_output_gets_the_l_fields():
    scenario = _scenario("{simulation: {duration: 2}}")
    P = potentials.LbcsParameters.from_scenario(scenario)
    _, handles = build_diagram(scenario, controller=EnergyBrake(P.n, 1.0))
    assert set(handles.loggers) == {"state", "control", "lyapunov"}
    result, nu0, gains = _energy_brake_run(0.8)
    s = result.summary
    assert s["lyapunov_available"] is True and s["outcome"] == "time_limit", s["message"]
    assert s["controller"] == "EnergyBrake"
    # the run started from ν(0) and system (3) braked it as ν̇ = u = −k ν: ν(0) e^{−kt}
    assert result.time[-1] == pytest.approx(2.0) and len(result.time) > 10
    np.testing.assert_allclose(result.state[:, _speeds(P.n)],
                               nu0 * np.exp(-np.outer(result.time, gains)), rtol=1e-6)
    # L(0) = ½|ν(0)|² by hand, L = L(0) e^{−2kt} and dL/dt = −2k L logged in their fields (to
    # the integrator's accuracy), and the identity dL/dt = dissipation holds
    assert _energy_mismatches(result, nu0, gains) == []
    assert s["lyapunov_identity_error"] < 1e-9
    assert s["lyapunov_initial"] > 1.0 and s["lyapunov_final"] < 0.05 * s["lyapunov_initial"]


@pytest.mark.parametrize("order", list(itertools.permutations(LYAPUNOV_PORT)), ids="-".join)
def test_each_element_of_the_lyapunov_port_lands_in_its_field(order):
    # unequal gains: L, dL/dt and the dissipation claimed (−k_min |ν|²) all differ, so any
    # other order of the port's elements shows in a field; the port as declared shows in none
    result, nu0, gains = _energy_brake_run([0.8, 0.5, 1.2, 0.9, 1.5], order)  # v, ϖ, ω0..ω2
    assert result.summary["outcome"] == "time_limit", result.summary["message"]
    wrong = _energy_mismatches(result, nu0, gains)
    if order == LYAPUNOV_PORT:
        assert wrong == []
        assert result.summary["lyapunov_identity_error"] > 0.1  # the claim is a bound only
    else:
        assert wrong, order


def test_a_system_without_the_ports_is_a_clear_error():
    scenario = _scenario()
    size = StateIndex(potentials.LbcsParameters.from_scenario(scenario).n).size

    class NoControl(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorInputPort("state", BasicVector(size))

    with pytest.raises(ValueError, match="no output port 'control'"):
        build_diagram(scenario, controller=NoControl())
    P = potentials.LbcsParameters.from_scenario(_scenario(name="scenario2"))
    with pytest.raises(ValueError, match="has size"):
        build_diagram(scenario, controller=GoToGoal(P.n + 1, P.pseudo_target, 1.0, 1.0))


def test_the_lbcs_summary_says_lbcs_and_has_l():
    s = simulate(_scenario("{simulation: {duration: 2}}"), "s", crosscheck="off").summary
    assert s["controller"] == "lbcs" and s["lyapunov_available"] is True
    assert s["lyapunov_initial"] > s["lyapunov_final"] > 0
    assert s["qp_fallbacks"] is None and s["platform_path_length"] > 0


def test_controller_cbf_qp_is_selected_by_the_scenario():
    scenario = _scenario("{controller: cbf_qp, simulation: {duration: 3}}")
    _, handles = build_diagram(scenario)
    assert set(handles.loggers) == {"state", "control", "clearance", "phase", "qp_status",
                                    "qp_fallbacks"}
    result = simulate(scenario, "scenario1", crosscheck="off")
    s = result.summary
    assert s["controller"] == "cbf_qp" and s["lyapunov_available"] is False
    assert s["qp_fallbacks"] == 0 and s["qp_evaluations"] > s["steps"]
    assert s["qp_us_per_evaluation"] > 0
    assert "qp_status" in result.arrays()
    # the controller's clearance output is the minimum-distance technique's
    P = potentials.LbcsParameters.from_scenario(scenario)
    np.testing.assert_allclose(
        result.clearance[-1], potentials.evaluate(result.state[-1], P, 1).clearance, atol=1e-9
    )


def test_the_command_line_runs_cbf_qp_to_a_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["simulate", "--scenario_text",
                     "{controller: cbf_qp, simulation: {duration: 2}}",
                     "--output_dir", str(out), "--no_replay", "--crosscheck", "off", "--quiet"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "cbf_qp" and summary["outcome"] == "time_limit"
    for name in ("trajectory.png", "controls.png", "angles.png", "clearance.png"):
        assert (out / name).stat().st_size > 0
    assert not (out / "lyapunov.png").exists()  # no Lyapunov function to draw


def test_a_sweep_over_the_controller_key_runs_both(tmp_path):
    from lbcs_drake.studies import sweep

    plan = sweep.plan_sweep(scenario_name="scenario1", scenario_text="{simulation: {duration: 1}}",
                            grid=["controller=lbcs,cbf_qp"])
    report = sweep.run_sweep(plan, tmp_path, workers=1, figures=False, progress=False,
                             crosscheck="off")
    assert not report.failures
    _, rows = sweep.read_rows(tmp_path / sweep.RESULTS)
    by = {row["controller"]: row for row in rows}
    assert set(by) == {"lbcs", "cbf_qp"}
    # one schema for both: the QP's columns exist, empty for LbCS, and L's the other way round
    assert by["lbcs"]["qp_fallbacks"] == "" and by["cbf_qp"]["qp_fallbacks"] == "0"
    assert by["cbf_qp"]["lyapunov_final"] == "" and float(by["lbcs"]["lyapunov_final"]) > 0
