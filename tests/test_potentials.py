"""The potentials, L (12), its analytic gradient and law (13), against independent truths."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import central_difference, random_scenario, random_state
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from lbcs_drake import config
from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import dynamics
from lbcs_drake.model.potentials import LbcsParameters, evaluate, lyapunov

# (mode, phase, where the platform is relative to the switch disc)
CASES = [
    ("exact", 1, False),
    ("exact", 1, True),
    ("gain_scheduled", 1, True),
    ("latched", 1, True),
    ("latched", 2, False),
    ("latched", 2, True),
]


def _setup(rng, n, mode, inside, spheres=2, rods=2):
    scenario = random_scenario(rng, n, spheres=spheres, rods=rods, two_step=mode)
    params = LbcsParameters.from_scenario(scenario)
    return scenario, params, random_state(rng, params, scenario, inside_disc=inside)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("mode,phase,inside", CASES)
def test_gradient_matches_autodiff(rng, n, mode, phase, inside):
    _, params, x = _setup(rng, n, mode, inside)
    value = lyapunov(InitializeAutoDiff(x).ravel(), params, phase)
    expected = ExtractGradient(np.array([value])).ravel()
    ev = evaluate(x, params, phase)
    assert ev.lyapunov == pytest.approx(value.value(), rel=1e-12)
    np.testing.assert_allclose(ev.gradient, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("mode,phase,inside", CASES[:2] + CASES[4:5])
def test_gradient_matches_central_differences(rng, n, mode, phase, inside):
    _, params, x = _setup(rng, n, mode, inside)
    expected = central_difference(lambda y: evaluate(y, params, phase).lyapunov, x)
    gradient = evaluate(x, params, phase).gradient
    scale = np.abs(expected).max()
    np.testing.assert_allclose(gradient, expected, rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize("n", [1, 2, 4])
@pytest.mark.parametrize("mode,phase,inside", [c for c in CASES if c[0] != "gain_scheduled"])
def test_law_13_dissipates_exactly(rng, n, mode, phase, inside):
    """Theorem 6.1: with law (13), ∇L·f(x, u) = −(δ1 v² + δ2 ϖ² + Σ δ ωi²)."""
    _, params, x = _setup(rng, n, mode, inside)
    ev = evaluate(x, params, phase)
    rate = ev.gradient @ dynamics(x, ev.control, params.robot)
    delta = params.convergence
    dissipation = -delta * (x[3] ** 2 + x[4] ** 2 + np.sum(x[6 + n :] ** 2))
    assert rate == pytest.approx(dissipation, rel=1e-9, abs=1e-9)
    assert ev.lyapunov_rate == pytest.approx(dissipation, rel=1e-9, abs=1e-9)
    assert ev.dissipation == pytest.approx(dissipation, rel=1e-12)


def test_gain_scheduled_breaks_the_identity_inside_the_disc_only(rng):
    scenario, params, x_in = _setup(rng, 2, "gain_scheduled", True)
    ev = evaluate(x_in, params)
    exact = evaluate(x_in, dataclasses.replace(params, two_step="exact"))
    assert ev.lyapunov == pytest.approx(exact.lyapunov, rel=1e-14)  # L itself is unchanged
    np.testing.assert_allclose(ev.gradient, exact.gradient, rtol=1e-12)
    assert not np.allclose(ev.law_gradient[:2], ev.gradient[:2])
    assert abs(ev.lyapunov_rate - ev.dissipation) > 1e-8
    x_out = random_state(rng, params, scenario, inside_disc=False)
    out = evaluate(x_out, params)
    assert out.lyapunov_rate == pytest.approx(out.dissipation, rel=1e-9, abs=1e-9)


def test_h_c_is_c1_across_the_switch_circle(rng):
    """ERRATA E3: L and ∇L are continuous across d = c in the exact mode."""
    _, params, x = _setup(rng, 2, "exact", True)
    direction = (x[:2] - params.pseudo_target) / np.linalg.norm(x[:2] - params.pseudo_target)
    values = []
    for radius in (params.switch_distance - 1e-7, params.switch_distance + 1e-7):
        y = x.copy()
        y[:2] = params.pseudo_target + radius * direction
        values.append(evaluate(y, params))
    assert values[0].lyapunov == pytest.approx(values[1].lyapunov, rel=1e-6)
    np.testing.assert_allclose(values[0].gradient, values[1].gradient, rtol=1e-5, atol=1e-5)


def test_v3_vanishes_at_the_pseudo_target():
    """ERRATA E2: with (1 − h_c/c⁴), V3 = 0 when the platform is on the pseudo-target (c ≠ 1)."""
    scenario = config.load_scenario(text="{two_step: exact, goal: {switch_distance: 2.0}}")
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    x[:2] = params.pseudo_target
    x[6] += 0.3  # θ1 away from θ1(0)
    strong = dataclasses.replace(params, angle_restoring=50.0)
    assert evaluate(x, params).lyapunov == pytest.approx(evaluate(x, strong).lyapunov, rel=1e-14)
    assert evaluate(x, params).h == pytest.approx(2.0**4)


def test_avoidance_functions_closed_forms():
    scenario = config.load_scenario()
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    x[3], x[4] = 2.0, 0.1
    x[8] = 0.5  # ω0
    a = evaluate(x, params).avoidance
    varpi_max = 5.0 * math.tan(math.radians(70.0)) / 5.0
    np.testing.assert_allclose(a.U[:3], [0.5 * (25 - 4), 0.5 * (varpi_max**2 - 0.01), 0.5 * (1 - 0.25)])
    # θ1 = 90°, θ2 = −45°: S = (θ1, π − θ1, |θ2 − θ1|, π − |θ2 − θ1|)
    np.testing.assert_allclose(a.S, [math.pi / 2, math.pi / 2, 0.75 * math.pi, 0.25 * math.pi])
    # platform at (−15, 10) heading 0: front-right corner (−15 + 3.5, 10 − 2.15)
    np.testing.assert_allclose(a.H[0], [-11.5 + 20, 20 + 11.5, 7.85 + 20, 20 - 7.85])
    # end of link 1 straight up at (−15, 10, 7)
    np.testing.assert_allclose(a.B[0], [5, 35, 30, 10, 7, 3])
    # the rod (0, 3, 0)–(0, 3, 4), r = 2: nearest body is the front face at x = −11.5
    np.testing.assert_allclose(a.R.min(), 0.5 * ((11.5**2 + (10 - 2.15 - 3) ** 2) - 4))


def test_bound_all_corners_adds_the_left_corners():
    """ERRATA E5: the printed H bound only the right corners; the option adds the left ones."""
    scenario = config.load_scenario()
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    both = dataclasses.replace(params, bound_all_corners=True)
    a = evaluate(x, params).avoidance
    extra = params.platform_workspace * np.sum(1.0 / a.H[2:])
    G = evaluate(x, params).auxiliary
    assert evaluate(x, both).lyapunov - evaluate(x, params).lyapunov == pytest.approx(G * extra)


def test_clearance_against_sampled_bodies(rng):
    _, params, x = _setup(rng, 3, "latched", False, spheres=2, rods=2)
    ev = evaluate(x, params)
    # sample every body densely
    from lbcs_drake.model.kinematics import platform_sides

    s = np.linspace(-1, 1, 61)
    centers, half_u, half_e = platform_sides(x, params.robot)
    faces = centers[:, None, None] + s[:, None, None] * half_u[:, None, None] + s[None, :, None] * half_e[:, None, None]
    t = np.linspace(0, 1, 401)
    links = ev.joints[:-1, None] + t[:, None] * (ev.joints[1:, None] - ev.joints[:-1, None])
    points = np.concatenate([faces.reshape(-1, 3), links.reshape(-1, 3)])
    expected = []
    for centre, radius in zip(params.sphere_centers, params.sphere_radii):
        expected.append(np.linalg.norm(points - centre, axis=1).min() - radius)
    g = np.linspace(0, 1, 401)
    for a, b, radius in zip(params.rod_starts, params.rod_ends, params.rod_radii):
        rod_points = a + g[:, None] * (b - a)
        d = np.linalg.norm(points[:, None] - rod_points[None], axis=2)
        expected.append(d.min() - radius)
    # the closest pair is exact; sampling only overestimates, by less than the grid spacing
    assert np.all(ev.clearance <= np.array(expected) + 1e-9)
    np.testing.assert_allclose(ev.clearance, expected, atol=0.05)


def test_worst_constraint_names_the_function():
    scenario = config.load_scenario()
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    x[3] = 1.01 * params.v_max
    ev = evaluate(x, params)
    assert not potentials.is_in_domain(ev)
    name, value = potentials.worst_constraint(ev, params)
    assert name.startswith("U1") and value < 0
    x[3] = 0.0
    x[0] = -4.5  # the platform's front face at x = −1, inside the rod at x = 0 ± 2
    x[1] = 3.0
    x[5] = math.pi  # the arm points backwards, away from the rod
    name, value = potentials.worst_constraint(evaluate(x, params), params)
    assert name == "R (platform side 'front' / rod 1)" and value < 0


@pytest.mark.parametrize("n", [1, 2, 4])
def test_max_dissipation_bounds_the_dissipation_inside_D(rng, n):
    """ERRATA E19: −dissipation = δ (v² + ϖ² + Σ ωi²) < δ (v_max² + ϖ_max² + (n+1) u_max²)
    at states inside D, and the bound is reached as every speed approaches its limit."""
    scenario = random_scenario(rng, n)
    P = LbcsParameters.from_scenario(scenario)
    for _ in range(20):
        x = random_state(rng, P, scenario)
        assert -evaluate(x, P).dissipation < P.max_dissipation
    x = random_state(rng, P, scenario)
    scale = 1.0 - 1e-9
    x[3], x[4] = scale * P.v_max, -scale * P.varpi_max
    x[6 + n :] = scale * P.u_max * np.where(np.arange(n + 1) % 2, 1.0, -1.0)
    speeds = np.r_[x[3], x[4], x[6 + n :]]
    assert -evaluate(x, P).dissipation == pytest.approx(P.convergence * speeds @ speeds, rel=1e-12)
    assert -evaluate(x, P).dissipation == pytest.approx(P.max_dissipation, rel=1e-8)
    assert P.drain_time(2.0 * P.max_dissipation) == pytest.approx(2.0)
