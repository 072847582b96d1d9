"""Obstacles that act where they are (``barriers: {range: R}``, ERRATA E22): the cut-off χ,
L and its gradient against finite differences, AutoDiffXd and the paper's terms, and the
compiled kernel against the NumPy reference where it skips the obstacles out of range."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from lbcs_drake import config
from lbcs_drake.model import kernel, kinematics, potentials

R = 6.0


def test_the_cutoff_is_one_near_contact_zero_beyond_the_range_and_c2_between():
    c = np.array([-1.0, 0.0, 0.5 * R, R, 2 * R])
    chi, dchi = potentials.cutoff(c, R)
    np.testing.assert_array_equal(chi, [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(dchi, 0.0)
    # dχ/dc against central differences inside the band
    c = np.linspace(0.5 * R + 0.01, R - 0.01, 37)
    h = 1e-6
    fd = (potentials.cutoff(c + h, R)[0] - potentials.cutoff(c - h, R)[0]) / (2 * h)
    np.testing.assert_allclose(potentials.cutoff(c, R)[1], fd, atol=1e-8)
    assert np.all(np.diff(potentials.cutoff(c, R)[0]) < 0)  # falls monotonically
    # C²: the second difference of χ vanishes at both edges of the band
    for edge in (0.5 * R, R):
        for side in (-1, 1):
            e = edge + side * 1e-3
            second = (potentials.cutoff(e + 1e-4, R)[0] - 2 * potentials.cutoff(e, R)[0]
                      + potentials.cutoff(e - 1e-4, R)[0]) / 1e-8
            assert abs(second) < 0.01 * 30 / (0.5 * R) ** 2  # the band's scale of χ''


def _scenario_and_states(name="scenario2", count=4, seed=0):
    s = config.load_scenario(name=name)
    P = potentials.LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    x0[3], x0[4] = 1.0, 0.1
    rng = np.random.default_rng(seed)
    scale = np.r_[5, 5, 1, 0.5, 0.05, np.full(x0.size - 5, 0.1)]
    states = []
    while len(states) < count:
        x = x0 + 0.3 * rng.normal(size=x0.size) * scale
        if potentials.evaluate(x, P).in_domain:
            states.append(x)
    return s, P, states


def test_inside_the_range_l_and_its_gradient_are_the_papers():
    _, P, states = _scenario_and_states()
    far = dataclasses.replace(P, barrier_range=1e4)  # every pair within R/2: χ = 1
    for x in states:
        a, b = potentials.evaluate(x, P), potentials.evaluate(x, far)
        assert b.lyapunov == pytest.approx(a.lyapunov, rel=1e-14)
        np.testing.assert_allclose(b.gradient, a.gradient, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.control, a.control, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("barrier_range", [14.0, 25.0])
def test_the_cut_off_gradient_against_finite_differences_and_autodiff(barrier_range):
    _, P, states = _scenario_and_states()
    P = dataclasses.replace(P, barrier_range=barrier_range)
    in_band = 0
    for x in states:
        ev = potentials.evaluate(x, P)
        in_band += np.sum((ev.clearance > 0.5 * barrier_range) & (ev.clearance < barrier_range))
        h = 1e-6
        fd = np.array([(potentials.lyapunov(x + e, P) - potentials.lyapunov(x - e, P)) / (2 * h)
                       for e in h * np.eye(x.size)])
        np.testing.assert_allclose(ev.gradient, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
        ad = ExtractGradient(np.array([potentials.lyapunov(InitializeAutoDiff(x).ravel(), P)]))
        np.testing.assert_allclose(ev.gradient, ad.ravel(), rtol=1e-11, atol=1e-11)
        # law (13) is the gradient law of this L: dL/dt equals the dissipation
        assert ev.lyapunov_rate == pytest.approx(ev.dissipation, rel=1e-9, abs=1e-12)
    assert in_band > 0, "no obstacle in the cut-off band: the test would not test it"


def test_the_kernel_skips_far_obstacles_and_agrees_with_the_reference():
    from lbcs_drake.studies import fields

    s = fields.draw_corridor(config.load_scenario(name="scenario1"), 1, 0)
    P = dataclasses.replace(potentials.LbcsParameters.from_scenario(s), barrier_range=3.0)
    fast = kernel.FastParameters(P)
    x = P.initial_state(s)
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        y = x.copy()
        y[0] += rng.uniform(0, 60)
        y[1] += rng.uniform(-3, 3)
        y[2] += rng.uniform(-0.3, 0.3)
        y[3], y[4] = rng.uniform(-2, 2), rng.uniform(-0.2, 0.2)
        ev = potentials.evaluate(y, P)
        if not ev.in_domain:
            continue
        checked += 1
        control, lyap, clearance, _ = kernel.evaluate_fast(y, fast)
        np.testing.assert_allclose(control, ev.control, rtol=1e-9, atol=1e-9)
        assert lyap[0] == pytest.approx(ev.lyapunov, rel=1e-12)
        near = ev.clearance < 3.0
        np.testing.assert_allclose(clearance[near], ev.clearance[near], atol=1e-9)
        # the obstacles skipped: their clearance is a lower bound, and beyond the range
        skipped = ~np.isclose(clearance, ev.clearance, rtol=0.0, atol=1e-9)
        assert np.all(clearance[skipped] <= ev.clearance[skipped] + 1e-12)
        assert np.all(clearance[skipped] >= 3.0)
        assert skipped.sum() > 100  # most of the map is out of reach
    assert checked >= 5


def test_a_body_on_a_rods_axis_evaluates_with_a_range():
    """A link that crosses a rod's axis has distance 0 to it (the rod's radius keeps W < 0,
    outside D): both evaluations give finite numbers, as without a range, and agree."""
    s = config.load_scenario(name="scenario1")
    P = dataclasses.replace(potentials.LbcsParameters.from_scenario(s), barrier_range=4.0)
    x = P.initial_state(s)
    joints = kinematics.joint_positions(x, P.robot)
    middle = 0.5 * (joints[1] + joints[2])  # the middle of link 2
    rod = np.array([[middle[0], middle[1], 0.0]]), np.array([[middle[0], middle[1], 9.0]])
    P = dataclasses.replace(P, rod_starts=rod[0], rod_ends=rod[1], rod_radii=np.array([0.5]))
    ev = potentials.evaluate(x, P)
    assert ev.rods.distance[5, 0] == pytest.approx(0.0, abs=1e-12) and not ev.in_domain
    assert np.all(np.isfinite(ev.gradient)) and np.all(np.isfinite(ev.control))
    control, lyap, _, _ = kernel.evaluate_fast(x, kernel.FastParameters(P))
    np.testing.assert_allclose(control, ev.control, rtol=1e-9)
    assert lyap[0] == pytest.approx(ev.lyapunov, rel=1e-12)


@pytest.mark.parametrize("barrier_range", [0.0, 4.0])
def test_a_state_on_the_boundary_of_d_is_outside_it_and_raises_nothing(barrier_range):
    """A sphere exactly its radius from the platform's front face (W = 0, in exact
    arithmetic): the kernel says outside D, as the reference does, and raises nothing (a
    landmark candidate of the escape once stood there)."""
    s = config.load_scenario(name="scenario1")
    P = potentials.LbcsParameters.from_scenario(s)
    x = P.initial_state(s)  # at (−15, 10), heading 0: the front face at x = −15 + 3.5
    front = x[0] + P.robot.half_length
    P = dataclasses.replace(P, barrier_range=barrier_range,
                            sphere_centers=np.array([[front + 0.5, 10.0, 0.5]]),
                            sphere_radii=np.array([0.5]))
    with np.errstate(all="ignore"):
        ev = potentials.evaluate(x, P)
    assert ev.avoidance.W[0, 0] == 0.0 and not ev.in_domain
    _, lyap, clearance, info = kernel.evaluate_fast(x, kernel.FastParameters(P))
    assert clearance[0] == 0.0
    assert info[kernel.INFO.index("in_domain")] == 0.0 and not np.isfinite(lyap[0])
