"""Speed barriers that do not fade at the goal (``barriers: {speed_floor: γ}``, ERRATA E25).

L (12) weighs the speed barriers 1/U by G, which vanishes at the goal (E13). With a floor γ
they weigh G + γ, less their value at rest: L gains γ α Σ (1/U − 1/U(rest)). The checks here
are the term's closed form and a run: with weak damping (δ = 2) scenario 1's platform
reaches its pseudo-target at v_max and crosses |v| < v_max there; with the floor the speeds
keep the bound the floor's term puts on them, U ≥ 1 / (1/U(rest) + L / (γ α)), at every
logged sample. The kernel against the NumPy reference is in tests/test_kernel.py, law (13)
as the gradient law of this L in tests/test_stability.py and tests/test_team_model.py.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake import config
from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters


def _limits(P: LbcsParameters) -> np.ndarray:
    return np.array([P.v_max, P.varpi_max] + [P.u_max] * (P.n + 1))


def _speeds(x, P: LbcsParameters) -> np.ndarray:
    return np.concatenate([x[3:5], x[StateIndex(P.n).omega]])


@pytest.mark.parametrize("trial", range(6))
def test_the_floor_adds_its_closed_form_to_l_and_nothing_at_rest(trial):
    rng = np.random.default_rng(40 + trial)
    scenario = random_scenario(rng, 1 + trial % 3, spheres=1, rods=1, two_step="latched")
    paper = LbcsParameters.from_scenario(scenario)
    floored = dataclasses.replace(paper, speed_floor=0.5 + trial)
    x = random_state(rng, paper, scenario)
    limits, speeds = _limits(paper), _speeds(x, paper)
    # γ α Σ (1/U − 1/U(rest)), U = ½ (limit² − speed²), written out
    by_hand = floored.speed_floor * paper.velocity_limits * np.sum(
        2.0 / (limits**2 - speeds**2) - 2.0 / limits**2)
    assert by_hand > 0.0
    for phase in (1, 2):
        gained = potentials.lyapunov(x, floored, phase) - potentials.lyapunov(x, paper, phase)
        assert gained == pytest.approx(by_hand, rel=1e-9)
    at_rest = x.copy()
    at_rest[3:5] = 0.0
    at_rest[StateIndex(paper.n).omega] = 0.0
    assert potentials.lyapunov(at_rest, floored) == potentials.lyapunov(at_rest, paper)


def test_the_floor_leaves_the_forces_and_scales_the_speeds_denominators(rng):
    """No position in the term, so ∂L/∂(x0, y0, ϑ, θ) is the paper's; ∂L/∂v = v (1 + (G + γ)
    α/U²) (ERRATA E1 with G + γ)."""
    scenario = random_scenario(rng, 2, spheres=2, rods=1, two_step="latched")
    paper = LbcsParameters.from_scenario(scenario)
    floored = dataclasses.replace(paper, speed_floor=3.0)
    x = random_state(rng, paper, scenario)
    a, b = potentials.evaluate(x, paper), potentials.evaluate(x, floored)
    idx = StateIndex(paper.n)
    positions = np.r_[0:3, idx.theta]
    np.testing.assert_array_equal(b.gradient[positions], a.gradient[positions])
    U = 0.5 * (_limits(paper) ** 2 - _speeds(x, paper) ** 2)
    expected = _speeds(x, paper) * (1.0 + (a.auxiliary + 3.0) * paper.velocity_limits / U**2)
    np.testing.assert_allclose(b.gradient[np.r_[3:5, idx.omega]], expected, rtol=1e-12)


def _run(text: str):
    from lbcs_drake.run.simulate import simulate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", config.ScenarioWarning)
        scenario = config.load_scenario(name="scenario1", text=text)
    return scenario, simulate(scenario, "scenario1", progress=False, crosscheck="off")


def test_weak_damping_crosses_the_speed_limit_at_the_goal_unless_the_floor_holds_it():
    weak = "{gains: {convergence: 2.0}, simulation: {duration: 12.0}"
    _, paper = _run(weak + "}")
    assert paper.summary["outcome"] == "constraint_violated"
    assert "U1 (|v| < v_max)" in paper.summary["message"]
    crossed = paper.summary["final_time"]
    assert 5.0 < crossed < 12.0
    # where it crossed, G had faded: the platform at its pseudo-target
    assert paper.summary["platform_error"] < 0.5

    scenario, held = _run(weak + ", barriers: {speed_floor: 1.0}}")
    s = held.summary
    assert s["outcome"] != "constraint_violated", s["message"]
    assert s["final_time"] == pytest.approx(12.0)
    assert max(s["lyapunov_identity_error_by_mode"].values()) < 1e-9
    # the bound the floor's term puts on every speed, from L alone, at every sample
    P = LbcsParameters.from_scenario(scenario)
    rest = 0.5 * _limits(P) ** 2
    states = held.state if held.state.shape[0] == len(held.time) else held.state.T
    speeds = np.concatenate([states[:, 3:5], states[:, StateIndex(P.n).omega]], axis=1)
    U = 0.5 * (_limits(P) ** 2 - speeds**2)
    bound = 1.0 / (1.0 / rest + held.lyapunov[:, None] / (P.speed_floor * P.velocity_limits))
    assert np.all(U >= bound * (1.0 - 1e-9))
    assert np.max(speeds[:, 0]) > 0.99 * P.v_max  # the bound was tested near the limit


def test_a_negative_floor_is_refused():
    with pytest.raises(config.ScenarioError, match="barriers.speed_floor"):
        config.load_scenario(name="scenario1", text="{barriers: {speed_floor: -1.0}}")
