"""The damping boost for energetic starts (ERRATA E20)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from lbcs_drake import config
from lbcs_drake.model import damping, potentials
from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.run.simulate import simulate
from lbcs_drake.systems.controller import LbcsController

PAPER = config.DEFAULT_SCENARIO_FILE


def _near(extra: str = ""):
    """Scenario 1 with a sphere 0.03 ft from the end-effector at the start: L(0) ≈ 1e4."""
    base = config.load_scenario(PAPER, "scenario1")
    P = potentials.LbcsParameters.from_scenario(base)
    tip = potentials.evaluate(P.initial_state(base), P).joints[-1]
    sphere = f"{{center: [{tip[0] + 1.03:.6f}, {tip[1]:.6f}, {tip[2]:.6f}], radius: 1.0}}"
    text = f"{{spheres: [{sphere}]" + (f", {extra}" if extra else "") + "}"
    with pytest.warns(config.EnergeticStartWarning):
        return config.load_scenario(PAPER, "scenario1", text)


@pytest.mark.parametrize("text,match", [
    ("{damping: {boost: 0.5}}", "damping.boost: must be at least 1"),
    ("{damping: {boost: 10, enter_drain_time: 2, leave_drain_time: 3}}",
     "damping.leave_drain_time: must be below enter_drain_time"),
    ("{damping: {check_period: 0}}", "damping.check_period: must be positive"),
])
def test_bad_damping_settings_are_one_line_errors(text, match):
    with pytest.raises(config.ScenarioError, match=match):
        config.load_scenario(PAPER, "scenario1", text)


def test_the_boost_is_off_by_default_and_adds_no_state():
    scenario = config.load_scenario(PAPER, "scenario1")
    assert scenario.damping == config.Damping() and scenario.damping.boost == 1.0
    params = potentials.LbcsParameters.from_scenario(scenario)
    plain = LbcsController(params)
    boosted = LbcsController(params, damping_settings=DampingSettings(boost=10.0))
    assert (boosted.CreateDefaultContext().num_discrete_state_groups()
            == plain.CreateDefaultContext().num_discrete_state_groups() + 1)
    with pytest.raises(ValueError, match="damping boost must be off"):
        LbcsController(params, damping_settings=DampingSettings(boost=2.0), fixed_phase=1)


def test_the_switching_rule_has_hysteresis_in_drain_time():
    params = potentials.LbcsParameters.from_scenario(config.load_scenario(PAPER, "scenario1"))
    s = DampingSettings(boost=10.0, enter_drain_time=10.0, leave_drain_time=2.0)
    D = params.max_dissipation  # δ(v_max² + ϖ_max² + (n+1)u_max²), closed form in test_potentials
    for boosted, L, expected in [
        (False, 10.01 * D, True), (False, 9.99 * D, False), (False, 5.0 * D, False),
        (True, 5.0 * D, True), (True, 2.01 * D, True), (True, 1.99 * D, False),
    ]:
        assert damping.boosted_next(boosted, L, params, s) is expected, (boosted, L / D)
    # L does not depend on δ: the boosted parameters give the same L at any state
    boosted_params = damping.boosted_parameters(params, 10.0)
    assert boosted_params.convergence == 10.0 * params.convergence
    rng = np.random.default_rng(3)
    x = params.initial_state(config.load_scenario(PAPER, "scenario1"))
    for _ in range(5):
        y = x + rng.normal(scale=0.05, size=x.size)
        a, b = potentials.evaluate(y, params, 1), potentials.evaluate(y, boosted_params, 1)
        assert b.lyapunov == a.lyapunov
        assert b.dissipation == pytest.approx(10.0 * a.dissipation, rel=1e-12)


def test_an_energetic_start_is_boosted_and_each_mode_keeps_its_identity():
    """δ × 10 from t = 0 (L(0)/D_max > 10 s), back to δ when L/D_max is 2 s; within each mode
    dL/dt is that mode's dissipation, computed here from the logged speeds."""
    scenario = _near("damping: {boost: 10}, simulation: {duration: 12}")
    result = simulate(scenario, "near", crosscheck=False)
    s = result.summary
    P = potentials.LbcsParameters.from_scenario(scenario)
    log = s["damping_log"]
    assert s["damping_boosts"] == 1
    assert [r["kind"] for r in log] == ["enter", "leave"], log
    assert log[0]["time"] == 0.0 and log[0]["lyapunov"] == pytest.approx(s["lyapunov_initial"])
    assert P.drain_time(log[1]["lyapunov"]) <= 2.0 < P.drain_time(s["lyapunov_initial"])
    assert log[1]["time"] % 0.5 == pytest.approx(0.0, abs=1e-9)  # at a periodic check
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    assert s["lyapunov_identity_error"] <= 1e-9
    idx = StateIndex(P.n)
    x = result.state
    speeds = x[:, idx.V] ** 2 + x[:, idx.VARPI] ** 2 + (x[:, idx.omega] ** 2).sum(axis=1)
    boosted = result.time < log[1]["time"] - 1e-9
    factor = np.where(boosted, 10.0, 1.0)
    after = result.time > log[1]["time"] + 1e-9
    k = boosted | after  # the logged instant of the switch itself may be either side
    expected = -factor * P.convergence * speeds
    np.testing.assert_allclose(result.dissipation[k], expected[k], rtol=1e-12,
                               atol=1e-12 * np.abs(expected).max())


def test_the_boost_sheds_an_energetic_start_faster():
    """The same start with and without the boost, 3 s: L falls further with it."""
    ends = {}
    for boost in (1, 10):
        scenario = _near(f"damping: {{boost: {boost}}}, simulation: {{duration: 3}}")
        ends[boost] = simulate(scenario, "near", crosscheck=False).summary["lyapunov_final"]
    assert ends[10] < 0.5 * ends[1], ends


def test_the_number_of_boosts_is_capped():
    """The controller alone, its input switched between an energetic and a calm state every
    check: it enters at most MAX_BOOSTS times, and each switch is recorded."""
    scenario = config.load_scenario(PAPER, "scenario1")
    params = potentials.LbcsParameters.from_scenario(scenario)
    calm = params.initial_state(scenario)
    energetic = calm.copy()
    energetic[StateIndex.V] = 0.99999 * params.v_max  # L far above 10 s of D_max
    assert params.drain_time(potentials.evaluate(energetic, params).lyapunov) > 10.0
    assert params.drain_time(potentials.evaluate(calm, params).lyapunov) < 3.0
    settings = DampingSettings(boost=4.0, leave_drain_time=3.0)
    controller = LbcsController(params, damping_settings=settings)
    simulator = Simulator(controller)
    context = simulator.get_mutable_context()
    port = controller.GetInputPort("state")
    for k in range(2 * damping.MAX_BOOSTS + 6):
        port.FixValue(context, energetic if k % 2 == 0 else calm)
        simulator.AdvanceTo(0.5 * k + 0.25)  # one check at 0.5 k
        boosted_params = controller.params_in_force(context)
        if k < 2 * damping.MAX_BOOSTS:
            assert controller.boosted(context) == (k % 2 == 0), k
            assert boosted_params.convergence == params.convergence * (4.0 if k % 2 == 0 else 1.0)
        else:
            assert not controller.boosted(context), k
    log = controller.damping_log(context)
    assert [r["kind"] for r in log] == ["enter", "leave"] * damping.MAX_BOOSTS
    assert [r["time"] for r in log] == pytest.approx([0.5 * k for k in range(2 * damping.MAX_BOOSTS)])


#: Field 78 of the 200-field study around scenario 1 (seed 1, all corners bounded): it starts
#: 0.01 ft from rod 2 with L(0) = 2.8e4 (ERRATA E19), and with law (13) as printed a step
#: crosses a barrier after the latched switch, taken while the speeds are pinned.
FIELD_78 = (
    "{workspace: {bound_all_corners: true}, escape: {mode: landmark}, spheres: [], rods: "
    "[{start: [-2.41, -9.37, 2.14], end: [-9.59, -8.21, 2.14], radius: 0.84}, {start: [-14.49, "
    "13.09, 0.0], end: [-14.49, 13.09, 3.77], radius: 0.93}], damping: {boost: 10}}"
)


def test_the_energetic_field_78_converges_with_the_boost():
    with pytest.warns(config.EnergeticStartWarning):
        scenario = config.load_scenario(PAPER, "scenario1", FIELD_78)
    s = simulate(scenario, "field78", crosscheck=False).summary
    assert s["outcome"] == "converged", s["message"]
    P = potentials.LbcsParameters.from_scenario(scenario)
    assert P.drain_time(s["lyapunov_initial"]) > 70.0  # without the boost: 80 s at the least
    assert s["time_to_converge"] < 70.0
    assert s["damping_log"][0] == {"time": 0.0, "kind": "enter",
                                   "lyapunov": pytest.approx(s["lyapunov_initial"])}
    assert s["min_clearance"] > 0 and s["lyapunov_identity_error"] <= 1e-9


@pytest.mark.parametrize("two_step", ["exact", "gain_scheduled", "latched"])
def test_the_boost_works_in_every_two_step_mode(two_step):
    """Far from the switch disc every two-step mode is law (13) with the exact gradient, so the
    boosted mode keeps the identity in each."""
    scenario = _near(f"two_step: {two_step}, damping: {{boost: 10}}, simulation: {{duration: 2}}")
    s = simulate(scenario, "near", crosscheck=False).summary
    assert [r["kind"] for r in s["damping_log"]] == ["enter"]
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    assert s["lyapunov_identity_error"] <= 1e-9
