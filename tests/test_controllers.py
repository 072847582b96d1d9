"""Any controller in the loop: a user's LeafSystem, the CBF-QP baseline selected by the
scenario, through build_diagram, simulate and the command line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, LeafSystem

from lbcs_drake import cli, config
from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import StateIndex, end_effector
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

    def __init__(self, n: int, lyapunov: bool = False, gain: float = 1.0):
        super().__init__()
        index = StateIndex(n)
        self._speeds = np.r_[3, 4, np.arange(index.omega.start, index.omega.stop)]
        self._gain = gain
        self.DeclareVectorInputPort("state", index.size)
        self.DeclareVectorOutputPort("control", index.control_size, self._calc)
        if lyapunov:  # the kinetic energy ½|ν|²: dL/dt = ν·u = −k|ν|² (system (3): ν̇ = u)
            self.DeclareVectorOutputPort("lyapunov", 3, self._calc_lyapunov)

    def _calc(self, context, output):
        output.SetFromVector(-self._gain * self.get_input_port(0).Eval(context)[self._speeds])

    def _calc_lyapunov(self, context, output):
        nu = self.get_input_port(0).Eval(context)[self._speeds]
        energy = float(nu @ nu)
        output.SetFromVector([0.5 * energy, -self._gain * energy, -self._gain * energy])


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


def test_a_controller_with_a_lyapunov_output_gets_the_l_fields():
    # pushed into motion by a nonzero start speed, the brake's kinetic energy decays
    scenario = _scenario("{simulation: {duration: 2}}")
    P = potentials.LbcsParameters.from_scenario(scenario)
    _, handles = build_diagram(scenario, controller=Brake(P.n, lyapunov=True))
    assert set(handles.loggers) == {"state", "control", "lyapunov"}
    result = simulate(scenario, "s", controller=Brake(P.n, lyapunov=True), crosscheck="off")
    s = result.summary
    assert s["lyapunov_available"] is True
    # at rest throughout, L = 0 and the identity dL/dt = dissipation holds exactly
    assert s["lyapunov_initial"] == 0.0 and s["lyapunov_identity_error"] == 0.0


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
