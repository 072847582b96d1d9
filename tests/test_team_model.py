"""The team's model (model.team): the distances between two robots' bodies, L_team, its
gradient and the team's law (13), against closed forms, sampling, finite differences,
AutoDiffXd, the identity of theorem 6.1 and the plain scheme."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import central_difference, random_scenario, random_state
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from lbcs_drake import config
from lbcs_drake.model import geometry, kernel, potentials, team
from lbcs_drake.model.kinematics import (
    StateIndex,
    dynamics,
    joint_positions,
    platform_corners,
    platform_sides,
)
from lbcs_drake.model.potentials import LbcsParameters

#: The kinds' radii: platform 0.5 ft, links 0.25 ft.
RADII = {"platform_radius": 0.5, "link_radius": 0.25}


def _scenario(link_angles_deg=(90.0, -45.0), link_lengths=(6.0, 6.0)):
    scenario = config.load_scenario(None, "scenario1")
    return dataclasses.replace(
        scenario,
        robot=dataclasses.replace(scenario.robot, link_lengths=list(link_lengths)),
        start=dataclasses.replace(scenario.start, link_angles_deg=list(link_angles_deg)),
    )


@pytest.fixture(scope="module")
def scenario():
    return _scenario()


@pytest.fixture(scope="module")
def params(scenario):
    return LbcsParameters.from_scenario(scenario)


@pytest.fixture(scope="module")
def team_params(scenario, params):
    """Three robots of 2, 2 and 3 links, each with its own goal, near (−15, 10)."""
    second = dataclasses.replace(params, pseudo_target=np.array([-10.0, 15.0]),
                                 target=np.array([-6.0, 15.0, 5.0]))
    third_scenario = _scenario(link_angles_deg=(70.0, 20.0, -60.0), link_lengths=(4.0, 3.0, 3.0))
    third = dataclasses.replace(LbcsParameters.from_scenario(third_scenario),
                                pseudo_target=np.array([-18.0, 0.0]),
                                target=np.array([-14.0, 0.0, 4.0]))
    return [params, second, third]


def _state(P, rng, centre):
    """A random pose about centre, with moderate speeds (2n+7,)."""
    n = P.n
    x = np.zeros(StateIndex(n).size)
    x[0:2] = centre + rng.uniform(-1.0, 1.0, size=2)
    x[2] = rng.uniform(-math.pi, math.pi)
    x[5] = rng.uniform(-math.pi, math.pi)
    x[6 : 6 + n] = P.theta_initial[1:] + rng.normal(0.0, 0.2, size=n)
    x[3] = rng.uniform(-0.8, 0.8) * P.v_max
    x[4] = rng.uniform(-0.8, 0.8) * P.varpi_max
    x[6 + n :] = rng.uniform(-0.8, 0.8, size=n + 1) * P.u_max
    return x


def _team_state(rng, params_list, pair, phases=None, near=2.0):
    """Random states of the robots about a circle around (−10, 8), every one inside its own
    D, the bodies of every two apart, and some two within ``near`` ft of each other (the pair
    terms matter)."""
    count = len(params_list)
    radii = (3.0, 5.0) if count == 2 else (4.5, 6.5)
    for _ in range(2000):
        angles = (rng.uniform(0.0, 2 * math.pi) + 2 * math.pi * np.arange(count) / count
                  + rng.uniform(-0.3, 0.3, size=count))
        centres = np.array([-10.0, 8.0]) + rng.uniform(*radii, size=count)[:, None] * np.column_stack(
            [np.cos(angles), np.sin(angles)])
        xs = [_state(P, rng, c) for P, c in zip(params_list, centres, strict=True)]
        if not all(potentials.is_in_domain(potentials.evaluate(x, P)) for x, P in
                   zip(xs, params_list, strict=True)):
            continue
        ev = team.team_evaluate(xs, params_list, pair, phases)
        if ev.in_domain and ev.pair_clearance < near and math.isfinite(ev.lyapunov):
            return xs
    raise RuntimeError("no random team state with the robots near each other")


def _split(X, params_list):
    sizes = np.cumsum([StateIndex(P.n).size for P in params_list])[:-1]
    return np.split(X, sizes)


# ---- the pair distances ----


def _rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("angle", [0.0, 0.3, -2.0])
def test_rectangles_apart_along_x_are_the_gap_apart(angle):
    R = _rotation(angle)  # both turned together about the origin: the same gap
    c_a, u_a, e_a = R @ [0.0, 0.0, 0.0], R @ [1.0, 0.0, 0.0], R @ [0.0, 2.0, 0.0]
    c_b, u_b, e_b = R @ [5.0, 0.5, 0.0], R @ [1.5, 0.0, 0.0], R @ [0.0, 1.0, 0.0]
    p_a, p_b = geometry.closest_points_coplanar_rectangles(c_a, u_a, e_a, c_b, u_b, e_b)
    assert np.linalg.norm(p_a - p_b) == pytest.approx(5.0 - 1.0 - 1.5, abs=1e-12)
    np.testing.assert_allclose((R.T @ p_a)[0], 1.0, atol=1e-12)
    np.testing.assert_allclose((R.T @ p_b)[0], 3.5, atol=1e-12)


@pytest.mark.parametrize(
    "c_b, u_b, e_b",
    [
        ([0.5, 0.5, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]),  # b inside a
        ([0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0]),  # a inside b
        ([1.5, 0.0, 0.0], [1.0, 1.0, 0.0], [-0.5, 0.5, 0.0]),  # overlapping, edges cross
        ([0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.1, 0.0]),  # a cross: no corner inside
    ],
)
def test_overlapping_rectangles_are_at_distance_zero(c_b, u_b, e_b):
    p_a, p_b = geometry.closest_points_coplanar_rectangles(
        [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], c_b, u_b, e_b
    )
    assert np.linalg.norm(p_a - p_b) == pytest.approx(0.0, abs=1e-12)


def _rectangle_boundary(c, u, e, k=1000):
    s = np.linspace(-1.0, 1.0, k)[:, None]
    return np.concatenate([c + s * u + e, c + s * u - e, c + u + s * e, c - u + s * e])


def _to_rectangle(points, c, u, e):
    """The distances of points (k, 3) to the solid rectangle (c, u, e), u ⟂ e: clamp the
    coordinates along u and e."""
    w = points - c
    s = np.clip(w @ u / (u @ u), -1.0, 1.0)
    t = np.clip(w @ e / (e @ e), -1.0, 1.0)
    return np.linalg.norm(points - (c + s[:, None] * u + t[:, None] * e), axis=1)


def _to_segment(points, p, q):
    """The distances of points (k, 3) to the segment [p, q]."""
    d = q - p
    t = np.clip((points - p) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - (p + t[:, None] * d), axis=1)


def test_rectangle_distance_against_sampling(rng):
    """One rectangle's boundary sampled every ≤ 6 mm against the other, solid."""
    checked = 0
    for _ in range(20):
        angles = rng.uniform(-math.pi, math.pi, size=2)
        halves = rng.uniform(0.5, 3.0, size=(2, 2))
        centres = np.zeros((2, 3))
        centres[1, :2] = rng.uniform(-6.0, 6.0, size=2)
        rects = [
            (centres[i], _rotation(angles[i]) @ [halves[i, 0], 0, 0],
             _rotation(angles[i]) @ [0, halves[i, 1], 0])
            for i in range(2)
        ]
        p_a, p_b = geometry.closest_points_coplanar_rectangles(*rects[0], *rects[1])
        distance = np.linalg.norm(p_a - p_b)
        sampled = _to_rectangle(_rectangle_boundary(*rects[0]), *rects[1]).min()
        if sampled < 0.01:  # they meet: the overlaps have their own test
            continue
        checked += 1
        assert distance <= sampled + 1e-12
        assert sampled <= distance + 6.0 / 1000
    assert checked >= 10


def _two_robots(params, xa, xb):
    return team.pair_distances(np.asarray(xa, float), params, np.asarray(xb, float), params)


def _pose(params, x0, y0, heading, base=0.0, links=(90.0, -45.0)):
    x = np.zeros(StateIndex(params.n).size)
    x[0:3] = x0, y0, heading
    x[5] = base
    x[6 : 6 + params.n] = np.radians(links)
    return x


def test_platforms_side_by_side_are_the_gap_apart(params):
    robot = params.robot
    gap = 1.7
    xa = _pose(params, 0.0, 0.0, 0.0)
    xb = _pose(params, 2 * robot.half_length + gap, 0.3, 0.0)
    d = _two_robots(params, xa, xb)
    assert d.platforms.distance[0, 0] == pytest.approx(gap, abs=1e-12)
    # beside each other along y, one turned by π
    xb = _pose(params, 0.4, 2 * robot.half_width + gap, math.pi)
    assert _two_robots(params, xa, xb).platforms.distance[0, 0] == pytest.approx(gap, abs=1e-12)


def test_parallel_vertical_links_are_their_anchors_apart(params):
    """Link 1 of both robots vertical (θ1 = π/2) from z = a to a + ℓ1: parallel segments side
    by side, at the distance of the platforms' centres."""
    xa = _pose(params, 0.0, 0.0, 0.2, base=0.0, links=(90.0, -45.0))
    xb = _pose(params, 9.0, 4.0, -1.0, base=2.0, links=(90.0, 30.0))
    d = _two_robots(params, xa, xb)
    assert d.links_links.distance[0, 0] == pytest.approx(math.hypot(9.0, 4.0), rel=1e-12)


def test_crossing_links_are_at_distance_zero(params):
    """Link 1 of a along +x, link 1 of b along +y, both horizontal at the height a."""
    xa = _pose(params, 0.0, 0.0, 0.0, links=(0.0, 45.0))
    xb = _pose(params, 3.0, -3.0, math.pi / 2, links=(0.0, 45.0))
    d = _two_robots(params, xa, xb)
    assert d.links_links.distance[0, 0] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(d.links_links.body_points[0, 0], [3.0, 0.0, 1.0], atol=1e-12)


def test_a_vertical_link_before_a_front_face(params):
    """b's link 1 stands vertical from z = a in front of a's front face (z from 0 to a): the
    nearest points are the face's top edge and the link's foot."""
    robot = params.robot
    ahead = 4.5  # b's platform, turned by π, starts 1 ft beyond a's front face
    xa = _pose(params, 0.0, 0.0, 0.0)
    xb = _pose(params, robot.half_length + ahead, 0.5, math.pi, base=math.pi, links=(90.0, 60.0))
    d = _two_robots(params, xa, xb)
    # b's link 2 leans away from a (its yaw is 2π): link 1 is the nearest
    assert d.sides_links.distance[0, 0] == pytest.approx(ahead, abs=1e-12)  # front face
    assert d.sides_links.distance[:, 0].min() == pytest.approx(ahead, abs=1e-12)
    np.testing.assert_allclose(d.sides_links.obstacle_points[0, 0],
                               [robot.half_length + ahead, 0.5, robot.base_height], atol=1e-12)


def _segment_samples(p, q, k=2000):
    return p + np.linspace(0.0, 1.0, k)[:, None] * (q - p)


def test_pair_distances_against_sampling(rng, params):
    """Every kind of pair against one body sampled every ≤ 3 mm, measured to the other."""
    robot = params.robot
    for _ in range(4):
        xa = _state(params, rng, np.zeros(2))
        xb = _state(params, rng, rng.uniform(-7.0, 7.0, size=2))
        d = team.pair_distances(xa, params, xb, params)
        ja, jb = joint_positions(xa, robot), joint_positions(xb, robot)
        sa, sb = platform_sides(xa, robot), platform_sides(xb, robot)
        links_a = [_segment_samples(ja[i], ja[i + 1]) for i in range(params.n)]
        links_b = [_segment_samples(jb[i], jb[i + 1]) for i in range(params.n)]
        faces_a = [tuple(side[k] for side in sa) for k in range(4)]
        faces_b = [tuple(side[k] for side in sb) for k in range(4)]
        foot_a = [np.append(v, 0.0) for v in _footprint2(xa, params)]
        foot_b = [np.append(v, 0.0) for v in _footprint2(xb, params)]
        expected = {
            "platforms": [[_to_rectangle(_rectangle_boundary(*foot_a), *foot_b).min()]],
            "sides_links": [[_to_rectangle(link, *f).min() for link in links_b] for f in faces_a],
            "links_sides": [[_to_rectangle(link, *f).min() for f in faces_b] for link in links_a],
            "links_links": [[_to_segment(p, jb[j], jb[j + 1]).min() for j in range(params.n)]
                            for p in links_a],
        }
        for kind, cp in zip(team.PAIR_KINDS, d.kinds(), strict=True):
            sampled = np.array(expected[kind])
            if kind == "platforms" and sampled[0, 0] < 0.01:  # the footprints meet
                assert cp.distance[0, 0] == pytest.approx(0.0, abs=1e-12)
                continue
            assert np.all(cp.distance <= sampled + 1e-12), kind
            assert np.all(sampled <= cp.distance + 3e-3), kind
            np.testing.assert_allclose(np.linalg.norm(cp.body_points - cp.obstacle_points,
                                                      axis=-1), cp.distance, rtol=1e-14)


def _footprint2(x, P):
    """The safety rectangle as centre and half-extent vectors in the plane, from the
    corners (kinematics.platform_corners: front-right, rear-right, front-left, rear-left)."""
    corners = platform_corners(x, P.robot)
    centre = corners.mean(axis=0)
    return centre, 0.5 * (corners[0] - corners[1]), 0.5 * (corners[2] - corners[0])


# ---- L_team and its gradient ----


def _floored(params_list, speed_floor):
    """The robots with the speed floor γ (ERRATA E25); 0: the paper's L."""
    return [dataclasses.replace(P, speed_floor=speed_floor) for P in params_list]


def _pairs(params, barrier_range=0.0):
    pair = team.PairParameters.from_parameters(params, **RADII)
    return dataclasses.replace(pair, barrier_range=barrier_range)


@pytest.mark.parametrize("robots", [2, 3])
@pytest.mark.parametrize("phases", [(1, 1, 1), (2, 1, 2)])
@pytest.mark.parametrize("speed_floor", [0.0, 2.0])
def test_team_gradient_matches_autodiff(rng, team_params, robots, phases, speed_floor):
    params_list = _floored(team_params[:robots], speed_floor)
    pair = _pairs(params_list[0])
    phases = phases[:robots]
    xs = _team_state(rng, params_list, pair, phases)
    X = np.concatenate(xs)
    value = team.team_lyapunov(_split(InitializeAutoDiff(X).ravel(), params_list), params_list,
                               pair, phases)
    expected = ExtractGradient(np.array([value])).ravel()
    ev = team.team_evaluate(xs, params_list, pair, phases)
    gradient = np.concatenate(ev.gradients)
    assert ev.lyapunov == pytest.approx(value.value(), rel=1e-12)
    np.testing.assert_allclose(gradient, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())
    # the pair terms are in it: the robots' own gradients alone are far from it
    own = np.concatenate([potentials.evaluate(x, P, ph).gradient
                          for x, P, ph in zip(xs, params_list, phases, strict=True)])
    assert np.abs(gradient - own).max() > 1e-3 * np.abs(gradient).max()


@pytest.mark.parametrize("barrier_range", [0.0, 4.0])
def test_team_gradient_matches_central_differences(rng, team_params, barrier_range):
    params_list = team_params
    pair = _pairs(params_list[0], barrier_range=barrier_range)
    xs = _team_state(rng, params_list, pair)
    X = np.concatenate(xs)
    expected = central_difference(
        lambda y: team.team_lyapunov(_split(y, params_list), params_list, pair), X, step=1e-5
    )
    gradient = np.concatenate(team.team_evaluate(xs, params_list, pair).gradients)
    np.testing.assert_allclose(gradient, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


def test_team_gradient_with_h_c_matches_autodiff(rng, params):
    """The exact two-step mode, both robots inside their switch discs, 7 ft apart: the pair
    terms' G carries h_c and its gradient (ERRATA E3)."""
    first = dataclasses.replace(params, two_step="exact", pseudo_target=np.array([-10.0, 8.0]),
                                target=np.array([-6.0, 8.0, 5.0]))
    second = dataclasses.replace(first, pseudo_target=np.array([-10.0, 15.0]),
                                 target=np.array([-6.0, 15.0, 5.0]))
    params_list = [first, second]
    pair = _pairs(first)
    for _ in range(1000):
        xs = [_state(P, rng, P.pseudo_target) for P in params_list]
        for x, P in zip(xs, params_list, strict=True):
            x[0:2] = P.pseudo_target + rng.uniform(-0.6, 0.6, size=2)
        ev = team.team_evaluate(xs, params_list, pair)
        if ev.in_domain and ev.pair_clearance < 3.0:
            break
    assert ev.in_domain
    assert all(potentials.evaluate(x, P).h > 0.0 for x, P in zip(xs, params_list, strict=True))
    value = team.team_lyapunov(_split(InitializeAutoDiff(np.concatenate(xs)).ravel(),
                                      params_list), params_list, pair)
    expected = ExtractGradient(np.array([value])).ravel()
    gradient = np.concatenate(ev.gradients)
    np.testing.assert_allclose(gradient, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())


# ---- the team's law ----


@pytest.mark.parametrize("robots", [2, 3])
@pytest.mark.parametrize("barrier_range,speed_floor", [(0.0, 0.0), (4.0, 0.0), (0.0, 2.0)])
def test_team_law_dissipates_exactly(rng, team_params, robots, barrier_range, speed_floor):
    """Theorem 6.1 for the team: Σ_a ∂L_team/∂x_a · f(x_a, u_a) = −Σ_a (δ v² + δ ϖ² + Σ δ ω²)."""
    params_list = _floored(team_params[:robots], speed_floor)
    pair = _pairs(params_list[0], barrier_range=barrier_range)
    for _ in range(3):
        xs = _team_state(rng, params_list, pair)
        ev = team.team_evaluate(xs, params_list, pair)
        rate = sum(g @ dynamics(x, u, P.robot) for g, x, u, P in
                   zip(ev.gradients, xs, ev.controls, params_list, strict=True))
        dissipation = -sum(
            P.convergence * (x[3] ** 2 + x[4] ** 2 + np.sum(x[StateIndex(P.n).omega] ** 2))
            for x, P in zip(xs, params_list, strict=True)
        )
        assert rate == pytest.approx(dissipation, rel=1e-9)
        assert ev.lyapunov_rate == pytest.approx(dissipation, rel=1e-9)
        assert ev.dissipation == pytest.approx(dissipation, rel=1e-12)
        # and the law differs from each robot's own: the others push
        own = [potentials.evaluate(x, P).control for x, P in zip(xs, params_list, strict=True)]
        assert max(np.abs(u - v).max() for u, v in zip(ev.controls, own, strict=True)) > 1e-3


def test_team_law_on_autodiff_carries_the_derivatives(rng, team_params):
    params_list = team_params[:2]
    pair = _pairs(params_list[0])
    xs = _team_state(rng, params_list, pair)
    X = np.concatenate(xs)
    controls, L, rate, dissipation = team.team_control_law(
        _split(InitializeAutoDiff(X).ravel(), params_list), params_list, pair
    )
    floats = team.team_evaluate(xs, params_list, pair)
    for u, v in zip(controls, floats.controls, strict=True):
        np.testing.assert_allclose([a.value() for a in u], v, rtol=1e-13)
    assert L.value() == pytest.approx(floats.lyapunov, rel=1e-13)
    assert rate.value() == pytest.approx(dissipation.value(), rel=1e-9)
    # the control's Jacobian against central differences
    jacobian = ExtractGradient(np.concatenate(controls))
    expected = np.column_stack([
        (np.concatenate(team.team_evaluate(_split(X + e, params_list), params_list,
                                           pair).controls)
         - np.concatenate(team.team_evaluate(_split(X - e, params_list), params_list,
                                             pair).controls)) / 2e-6
        for e in 1e-6 * np.eye(len(X))
    ])
    np.testing.assert_allclose(jacobian, expected, rtol=1e-4, atol=1e-5 * np.abs(expected).max())


# ---- the team of one, symmetry, the goal ----


@pytest.mark.parametrize("mode,phase,inside", [("exact", 1, True), ("gain_scheduled", 1, True),
                                               ("latched", 1, False), ("latched", 2, True)])
@pytest.mark.parametrize("n", [1, 3])
def test_a_team_of_one_is_the_plain_scheme_bit_for_bit(rng, n, mode, phase, inside):
    scenario = random_scenario(rng, n, spheres=2, rods=2, two_step=mode)
    P = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, P, scenario, inside_disc=inside)
    ev = potentials.evaluate(x, P, phase)
    one = team.team_evaluate([x], [P], _pairs(P), [phase])
    assert one.lyapunov == ev.lyapunov
    for mine, plain in [(one.gradients[0], ev.gradient), (one.law_gradients[0], ev.law_gradient),
                        (one.controls[0], ev.control)]:
        assert mine.tobytes() == plain.tobytes()  # every bit, the signs of zeros too
    assert one.lyapunov_rate == ev.lyapunov_rate
    assert one.dissipation == ev.dissipation
    assert team.team_lyapunov([x], [P], _pairs(P), [phase]) == ev.lyapunov
    assert one.pairs == [] and one.pair_clearance == math.inf
    assert one.in_domain == ev.in_domain


@pytest.mark.parametrize("robots", [2, 3])
def test_swapping_robots_swaps_the_results(rng, team_params, robots):
    params_list = team_params[:robots]
    pair = _pairs(params_list[0])
    phases = [2, 1, 1][:robots]
    xs = _team_state(rng, params_list, pair, phases)
    order = list(range(robots))[::-1]
    ev = team.team_evaluate(xs, params_list, pair, phases)
    swapped = team.team_evaluate([xs[i] for i in order], [params_list[i] for i in order], pair,
                                 [phases[i] for i in order])
    assert swapped.lyapunov == pytest.approx(ev.lyapunov, rel=1e-13)
    assert swapped.lyapunov_rate == pytest.approx(ev.lyapunov_rate, rel=1e-12)
    assert swapped.pair_clearance == pytest.approx(ev.pair_clearance, rel=1e-12)
    for k, i in enumerate(order):
        scale = np.abs(ev.gradients[i]).max()
        np.testing.assert_allclose(swapped.gradients[k], ev.gradients[i], rtol=1e-12,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(swapped.controls[k], ev.controls[i], rtol=1e-12,
                                   atol=1e-12 * np.abs(ev.controls[i]).max())


def test_pair_distances_seen_from_the_other_robot(rng, params):
    xa = _state(params, rng, np.zeros(2))
    xb = _state(params, rng, np.array([4.0, -3.0]))
    ab = team.pair_distances(xa, params, xb, params)
    ba = team.pair_distances(xb, params, xa, params)
    for mine, theirs in zip(ab.swapped().kinds(), ba.kinds(), strict=True):
        np.testing.assert_allclose(mine.distance, theirs.distance, rtol=1e-12, atol=1e-12)


def test_the_team_goal_is_a_zero_of_l_team_and_a_parked_robot_still_repels(team_params):
    """At the team's goal (phase 1: every platform on its pseudo-target at rest, the arm at its
    start angles) every G vanishes and L_team = 0, though the pair terms are finite; away
    from it the sum G_a + G_b keeps the terms of a robot parked at its goal."""
    params_list = team_params[:2]
    pair = _pairs(params_list[0])
    goal = []
    for P in params_list:
        x = np.zeros(StateIndex(P.n).size)
        x[0:2] = P.pseudo_target
        x[StateIndex(P.n).theta] = P.theta_initial
        goal.append(x)
    ev = team.team_evaluate(goal, params_list, pair)
    assert ev.pairs_apart and ev.pairs[0].A > 0.0
    assert ev.lyapunov == 0.0
    # robot 0 comes near robot 1, parked at its goal
    near = goal[0].copy()
    near[0:2] = params_list[1].pseudo_target + [0.0, -7.5]
    ev = team.team_evaluate([near, goal[1]], params_list, pair)
    own = sum(potentials.evaluate(x, P).lyapunov for x, P in
              zip([near, goal[1]], params_list, strict=True))
    G0 = ev.auxiliaries[0]
    assert ev.auxiliaries[1] == 0.0 and G0 > 0.0
    assert ev.lyapunov == pytest.approx(own + G0 * ev.pairs[0].A, rel=1e-12)
    # the parked robot is pushed too: its own gradient in (x0, y0, ϑ) is 0 at its goal, the
    # team's holds the pair's force, weighted by G0
    np.testing.assert_array_equal(potentials.evaluate(goal[1], params_list[1]).gradient[:3], 0.0)
    assert np.abs(ev.gradients[1][:3]).max() > 1e-3


def test_far_robots_with_a_barrier_range_follow_their_own_laws(rng, team_params):
    """Beyond the pair terms' range (ERRATA E22) every robot's law is its own."""
    params_list = team_params[:2]
    pair = _pairs(params_list[0], barrier_range=2.0)
    xs = [_state(params_list[0], rng, np.array([-15.0, 10.0])),
          _state(params_list[1], rng, np.array([10.0, 10.0]))]
    ev = team.team_evaluate(xs, params_list, pair)
    assert ev.pair_clearance > 2.0
    for x, P, u, g in zip(xs, params_list, ev.controls, ev.gradients, strict=True):
        own = potentials.evaluate(x, P)
        np.testing.assert_allclose(u, own.control, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(g, own.gradient, rtol=1e-14, atol=1e-14)


def test_mismatched_inputs_are_refused(params):
    x = np.zeros(StateIndex(params.n).size)
    pair = _pairs(params)
    with pytest.raises(ValueError, match="one state per robot"):
        team.team_evaluate([x, x], [params], pair)
    with pytest.raises(ValueError, match="one phase per robot"):
        team.team_evaluate([x, x], [params, params], pair, [1])
    with pytest.raises(ValueError, match="has 11 entries"):
        team.team_lyapunov([x[:-1]], [params], pair)
    with pytest.raises(ValueError, match="gain must be positive"):
        team.PairParameters(gain=0.0)


def test_rectangle_distances_broadcast_over_leading_axes(rng):
    """A batch of rectangle pairs gives, row by row, what each pair gives alone."""
    k = 7
    angles = rng.uniform(-math.pi, math.pi, size=(2, k))
    halves = rng.uniform(0.5, 3.0, size=(2, k, 2))
    centres = np.zeros((2, k, 3))
    centres[1, :, :2] = rng.uniform(-6.0, 6.0, size=(k, 2))
    u = np.stack([[_rotation(a) @ [h[0], 0, 0] for a, h in zip(angles[i], halves[i],
                                                                 strict=True)] for i in range(2)])
    e = np.stack([[_rotation(a) @ [0, h[1], 0] for a, h in zip(angles[i], halves[i],
                                                                 strict=True)] for i in range(2)])
    p_a, p_b = geometry.closest_points_coplanar_rectangles(centres[0], u[0], e[0],
                                                           centres[1], u[1], e[1])
    assert p_a.shape == p_b.shape == (k, 3)
    for j in range(k):
        q_a, q_b = geometry.closest_points_coplanar_rectangles(centres[0, j], u[0, j], e[0, j],
                                                               centres[1, j], u[1, j], e[1, j])
        np.testing.assert_array_equal(p_a[j], q_a)
        np.testing.assert_array_equal(p_b[j], q_b)


# ---- the compiled team's law against the reference ----

needs_kernel = pytest.mark.skipif(not kernel.AVAILABLE, reason="the compiled kernel is off "
                                  "(LBCS_KERNEL=reference, or no numba)")


def _position_part(gradient, P):
    """∂/∂(x0, y0, ϑ, θ0..θn) of a state-sized gradient."""
    return np.concatenate([gradient[0:3], gradient[StateIndex(P.n).theta]])


@needs_kernel
@pytest.mark.parametrize("robots", [2, 3])
@pytest.mark.parametrize("phases,barrier_range,speed_floor", [
    ((1, 1, 1), 0.0, 0.0), ((2, 1, 2), 0.0, 0.0), ((1, 2, 1), 4.0, 0.0), ((2, 1, 2), 0.0, 2.0)])
def test_the_compiled_team_law_is_the_reference(rng, team_params, robots, phases,
                                                barrier_range, speed_floor):
    params_list = _floored(team_params[:robots], speed_floor)
    pair = _pairs(params_list[0], barrier_range=barrier_range)
    phases = phases[:robots]
    fast = team.TeamFastParameters(params_list, pair)
    for _ in range(5):
        xs = _team_state(rng, params_list, pair, phases)
        ev = team.team_evaluate(xs, params_list, pair, phases)
        got = team.team_evaluate_fast(xs, fast, phases)
        assert got.lyapunov == pytest.approx(ev.lyapunov, rel=1e-12)
        assert got.lyapunov_rate == pytest.approx(ev.lyapunov_rate, rel=1e-9,
                                                  abs=1e-9 * abs(ev.dissipation))
        assert got.dissipation == pytest.approx(ev.dissipation, rel=1e-12)
        assert got.in_domain and ev.in_domain
        for k, P in enumerate(params_list):
            scale = np.abs(ev.gradients[k]).max()
            np.testing.assert_allclose(got.position_gradients[k],
                                       _position_part(ev.gradients[k], P),
                                       rtol=1e-10, atol=1e-11 * scale)
            np.testing.assert_allclose(got.controls[k], ev.controls[k], rtol=1e-10,
                                       atol=1e-11 * np.abs(ev.controls[k]).max())
            assert got.auxiliaries[k] == pytest.approx(ev.auxiliaries[k], rel=1e-12)
        for mine, theirs in zip(got.pairs, ev.pairs, strict=True):
            assert (mine.a, mine.b) == (theirs.a, theirs.b)
            assert mine.A == pytest.approx(theirs.A, rel=1e-11)
            assert mine.clearance == pytest.approx(theirs.clearance, abs=1e-11)
            for Q_min, Q in zip(mine.avoidance, theirs.avoidance, strict=True):
                assert Q_min[0] == pytest.approx(float(np.min(Q)), rel=1e-11)


@needs_kernel
def test_the_compiled_team_law_in_the_gain_scheduled_mode_is_the_reference(rng, params):
    """Both robots in their discs with the paper's gain-scheduled switch: the law's gradient
    leaves out ∇h_c, the true one keeps it, and the pair terms add to both."""
    first = dataclasses.replace(params, two_step="gain_scheduled",
                                pseudo_target=np.array([-10.0, 8.0]),
                                target=np.array([-6.0, 8.0, 5.0]))
    second = dataclasses.replace(first, pseudo_target=np.array([-10.0, 15.0]),
                                 target=np.array([-6.0, 15.0, 5.0]))
    params_list = [first, second]
    pair = _pairs(first)
    xs = _team_state(rng, params_list, pair)
    ev = team.team_evaluate(xs, params_list, pair)
    got = team.team_evaluate_fast(xs, team.TeamFastParameters(params_list, pair))
    for k, P in enumerate(params_list):
        for mine, theirs in [(got.position_gradients[k], ev.gradients[k]),
                             (got.law_position_gradients[k], ev.law_gradients[k])]:
            theirs = _position_part(theirs, P)
            np.testing.assert_allclose(mine, theirs, rtol=1e-10,
                                       atol=1e-11 * np.abs(theirs).max())
        np.testing.assert_allclose(got.controls[k], ev.controls[k], rtol=1e-10,
                                   atol=1e-11 * np.abs(ev.controls[k]).max())


@needs_kernel
@pytest.mark.parametrize("mode,phase,inside", [("exact", 1, True), ("latched", 2, True)])
def test_a_compiled_team_of_one_is_the_kernel_bit_for_bit(rng, mode, phase, inside):
    scenario = random_scenario(rng, 2, spheres=2, rods=2, two_step=mode)
    P = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, P, scenario, inside_disc=inside)
    plain = kernel.FastEvaluation(x, kernel.FastParameters(P), phase)
    one = team.team_evaluate_fast([x], team.TeamFastParameters([P], _pairs(P)), [phase])
    assert one.controls[0].tobytes() == plain.control.tobytes()
    assert (one.lyapunov, one.lyapunov_rate, one.dissipation) == (
        plain.lyapunov, plain.lyapunov_rate, plain.dissipation)
    assert one.pairs == [] and one.in_domain == plain.in_domain


@needs_kernel
def test_the_compiled_team_law_sees_robots_touch(rng, team_params):
    """Two platforms overlapping: the pair's Q negative, the team outside its domain, as the
    reference says."""
    params_list = team_params[:2]
    pair = _pairs(params_list[0])
    xs = [x.copy() for x in _team_state(rng, params_list, pair)]
    xs[1][0:3] = xs[0][0:3] + [1.0, 0.5, 0.3]
    got = team.team_evaluate_fast(xs, team.TeamFastParameters(params_list, pair))
    ev = team.team_evaluate(xs, params_list, pair)
    assert not got.in_domain and not ev.in_domain
    assert got.pairs[0].avoidance[0][0] < 0.0
    assert got.pairs[0].clearance == pytest.approx(ev.pairs[0].clearance, abs=1e-12)


def test_the_compiled_team_law_refuses_mismatched_inputs(params):
    fast = team.TeamFastParameters([params, params], _pairs(params))
    x = params.initial_state(config.load_scenario(None, "scenario1"))
    with pytest.raises(ValueError, match="one state and one phase per robot"):
        team.team_evaluate_fast([x], fast)
    with pytest.raises(ValueError, match="sizes"):
        team.team_evaluate_fast([x, x[:-1]], fast)
