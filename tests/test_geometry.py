"""Tests of lbcs_drake.model.geometry against brute force.

The truth is never the code's own output: every closest distance is the minimum over a dense
grid of the sets' parameters, refined with scipy.optimize.minimize from the best grid point
and with scipy.optimize.lsq_linear (a bounded linear least-squares problem, since every point
of a segment or rectangle is affine in its parameters). The returned distance must be at most
that minimum + 1e-9 (it may not be worse than any sampled pair) and at least it − 1e-6, and the
returned points must lie on their sets and reproduce the returned distance.
"""

from fractions import Fraction

import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize

from lbcs_drake.model import geometry, kinematics

ON_SET_TOL = 1e-9  # [ft] how far a returned point may be from its set
ABOVE_TOL = 1e-9  # [ft] how far the returned distance may exceed the brute force
BELOW_TOL = 1e-6  # [ft] how far below the brute force it may be (the refinement's accuracy)


# --- Brute force -------------------------------------------------------------------------------
#
# A set is (origin, generators, bounds): the points origin + Σ x_i·generators[i] with x in the
# box bounds. A point has no generators, a segment [a, b] has (b − a) on [0, 1], a rectangle
# (c, u, e) has u, e on [−1, 1]².


def point_set(p):
    return np.asarray(p, float), np.zeros((0, 3)), np.zeros((0, 2))


def segment_set(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a, (b - a)[None, :], np.array([[0.0, 1.0]])


def rectangle_set(c, u, e):
    return np.asarray(c, float), np.stack([u, e]).astype(float), np.array([[-1.0, 1.0]] * 2)


GRID = {1: 2001, 2: 201, 3: 41}  # samples per parameter, by the number of parameters


def brute_distance(set1, set2):
    """min |P − Q| over P in set1 and Q in set2: dense grid, then two refinements."""
    o1, g1, b1 = set1
    o2, g2, b2 = set2
    # P − Q = (o1 − o2) + A x, x = (x1, x2) in the product box.
    A = np.concatenate([g1, -g2]).T  # (3, k)
    r0 = o1 - o2
    bounds = np.concatenate([b1, b2])
    k = len(bounds)
    if k == 0:
        return float(np.linalg.norm(r0))
    axes = [np.linspace(lo, hi, GRID[k]) for lo, hi in bounds]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    dist2 = ((r0 + grid @ A.T) ** 2).sum(-1)
    best = float(dist2.min())
    x0 = grid[np.argmin(dist2)]

    def fun(x):
        r = r0 + A @ x
        return r @ r, 2.0 * A.T @ r

    res = minimize(
        fun,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"ftol": 1e-16, "gtol": 1e-14, "maxiter": 10_000},
    )
    best = min(best, float(res.fun))
    if np.any(A):
        lsq = lsq_linear(A, -r0, bounds=(bounds[:, 0], bounds[:, 1]), method="bvls", tol=1e-14)
        r = r0 + A @ np.clip(lsq.x, bounds[:, 0], bounds[:, 1])
        best = min(best, float(r @ r))
    return float(np.sqrt(max(best, 0.0)))


def assert_near_brute(distance, truth):
    assert distance <= truth + ABOVE_TOL, (distance, truth)
    assert distance >= truth - BELOW_TOL, (distance, truth)


def distance_to_set(p, the_set):
    """|p − set| (for checking that p lies on the set), by lsq_linear alone."""
    o, g, b = the_set
    if not np.any(g):
        return float(np.linalg.norm(p - o))
    lsq = lsq_linear(g.T, p - o, bounds=(b[:, 0], b[:, 1]), method="bvls", tol=1e-14)
    return float(np.linalg.norm(o + g.T @ lsq.x - p))


def assert_on(p, the_set):
    assert distance_to_set(np.asarray(p), the_set) <= ON_SET_TOL


# --- Random inputs -----------------------------------------------------------------------------


def random_rectangle(rng):
    """A rectangle in general position: centre, and orthogonal half-extents of random size."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return rng.uniform(-2, 2, 3), rng.uniform(0.3, 3) * q[:, 0], rng.uniform(0.3, 3) * q[:, 1]


def normal_of(u, e):
    n = np.cross(u, e)
    return n / np.linalg.norm(n)


# --- Point–segment -----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(20))
def test_point_segment_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    p, a, b = rng.uniform(-3, 3, (3, 3))
    point, t = geometry.closest_point_on_segment(p, a, b)
    assert 0.0 <= t <= 1.0
    np.testing.assert_allclose(point, a + t * (b - a), atol=1e-12)
    assert_near_brute(np.linalg.norm(point - p), brute_distance(point_set(p), segment_set(a, b)))


def test_point_segment_end_points_and_degenerate():
    a, b = np.zeros(3), np.array([2.0, 0.0, 0.0])
    point, t = geometry.closest_point_on_segment([-1.0, 1.0, 0.0], a, b)
    assert t == 0.0
    np.testing.assert_array_equal(point, a)
    point, t = geometry.closest_point_on_segment([5.0, 1.0, 0.0], a, b)
    assert t == 1.0
    np.testing.assert_array_equal(point, b)
    point, t = geometry.closest_point_on_segment([5.0, 1.0, 0.0], b, b)
    assert t == 0.0
    np.testing.assert_array_equal(point, b)


def test_point_segment_broadcasts_over_leading_axes():
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, (5, 1, 3))
    a, b = rng.uniform(-3, 3, (2, 1, 4, 3))
    point, t = geometry.closest_point_on_segment(p, a, b)
    assert point.shape == (5, 4, 3) and t.shape == (5, 4)
    for i in range(5):
        for j in range(4):
            truth = brute_distance(point_set(p[i, 0]), segment_set(a[0, j], b[0, j]))
            assert_near_brute(np.linalg.norm(point[i, j] - p[i, 0]), truth)


# --- Point–rectangle ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(20))
def test_point_rectangle_matches_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    c, u, e = random_rectangle(rng)
    p = rng.uniform(-4, 4, 3)
    point, s, t = geometry.closest_point_on_rectangle(p, c, u, e)
    assert -1.0 <= s <= 1.0 and -1.0 <= t <= 1.0
    np.testing.assert_allclose(point, c + s * u + t * e, atol=1e-12)
    assert_near_brute(
        np.linalg.norm(point - p), brute_distance(point_set(p), rectangle_set(c, u, e))
    )


def test_point_rectangle_inside_projects_onto_the_plane():
    rng = np.random.default_rng(7)
    c, u, e = random_rectangle(rng)
    inside = c + 0.3 * u - 0.6 * e
    point, s, t = geometry.closest_point_on_rectangle(inside + 1.5 * normal_of(u, e), c, u, e)
    np.testing.assert_allclose(point, inside, atol=1e-12)
    np.testing.assert_allclose([s, t], [0.3, -0.6], atol=1e-12)


# --- Segment–segment ---------------------------------------------------------------------------


def check_segment_segment(a0, a1, b0, b1):
    pa, pb, s, t = geometry.closest_points_segment_segment(a0, a1, b0, b1)
    assert 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0
    np.testing.assert_allclose(pa, a0 + s * (a1 - a0), atol=1e-12)
    np.testing.assert_allclose(pb, b0 + t * (b1 - b0), atol=1e-12)
    distance = np.linalg.norm(pa - pb)
    assert_near_brute(distance, brute_distance(segment_set(a0, a1), segment_set(b0, b1)))
    return distance


@pytest.mark.parametrize("seed", range(30))
def test_segment_segment_random(seed):
    rng = np.random.default_rng(200 + seed)
    check_segment_segment(*rng.uniform(-3, 3, (4, 3)))


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("shift", [-3.0, -0.5, 0.0, 0.4, 2.5])
def test_segment_segment_parallel(seed, shift):
    rng = np.random.default_rng(300 + seed)
    a0, d, offset = rng.uniform(-2, 2, (3, 3))
    sign = 1.0 if seed % 2 else -1.0  # same or opposite direction
    b0 = a0 + offset + shift * d
    check_segment_segment(a0, a0 + d, b0, b0 + sign * rng.uniform(0.2, 2.0) * d)


@pytest.mark.parametrize("seed", range(10))
def test_segment_segment_collinear(seed):
    rng = np.random.default_rng(400 + seed)
    a0, d = rng.uniform(-2, 2, (2, 3))
    # Overlapping: [0, 1] and [0.3, 1.7] along d (distance 0), reversed on odd seeds.
    b0, b1 = (a0 + 0.3 * d, a0 + 1.7 * d)[:: 1 if seed % 2 else -1]
    assert check_segment_segment(a0, a0 + d, b0, b1) <= 1e-12
    # Disjoint: [0, 1] and [1.5, 2.5]; the gap is 0.5 |d|.
    gap = check_segment_segment(a0, a0 + d, a0 + 2.5 * d, a0 + 1.5 * d)
    np.testing.assert_allclose(gap, 0.5 * np.linalg.norm(d), rtol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_segment_segment_degenerate(seed):
    rng = np.random.default_rng(500 + seed)
    a0, a1, b0, b1 = rng.uniform(-3, 3, (4, 3))
    check_segment_segment(a0, a0, b0, b1)  # first a point
    check_segment_segment(a0, a1, b0, b0)  # second a point
    check_segment_segment(a0, a0, b0, b0)  # both points
    _, _, s, t = geometry.closest_points_segment_segment(a0, a0, b0, b0)
    assert s == 0.0 and t == 0.0
    _, _, s, _ = geometry.closest_points_segment_segment(a0, a0, b0, b1)
    assert s == 0.0


def test_segment_segment_crossing_gives_zero():
    rng = np.random.default_rng(9)
    x, d1, d2 = rng.uniform(-2, 2, (3, 3))
    pa, pb, s, t = geometry.closest_points_segment_segment(
        x - 0.3 * d1, x + 0.7 * d1, x - 0.6 * d2, x + 0.4 * d2
    )
    assert np.linalg.norm(pa - pb) <= 1e-12
    np.testing.assert_allclose([s, t], [0.3, 0.6], atol=1e-12)
    np.testing.assert_allclose(pa, x, atol=1e-12)


def exact_segment_segment_distance(a0, a1, b0, b1):
    """The distance between two segments in exact rational arithmetic on the float inputs.

    |a0 + s·d1 − b0 − t·d2|² is a convex quadratic on [0, 1]²: its minimum is at the interior
    stationary point, if it lies in the square, or on one of the four sides, where it is a
    clamped 1-D minimum. Enumerate them all.
    """
    a0, a1, b0, b1 = ([Fraction(float(x)) for x in v] for v in (a0, a1, b0, b1))
    d1 = [q - p for p, q in zip(a0, a1)]
    d2 = [q - p for p, q in zip(b0, b1)]
    r = [p - q for p, q in zip(a0, b0)]

    def dot(x, y):
        return sum(xi * yi for xi, yi in zip(x, y))

    a, e, b, c, f, rr = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r), dot(r, r)

    def clamp(x):
        return min(max(x, Fraction(0)), Fraction(1))

    candidates = [(s, clamp((b * s + f) / e) if e else Fraction(0)) for s in (0, 1)]
    candidates += [(clamp((b * t - c) / a) if a else Fraction(0), t) for t in (0, 1)]
    if (denom := a * e - b * b) != 0:
        s, t = (b * f - c * e) / denom, (a * f - b * c) / denom
        if 0 <= s <= 1 and 0 <= t <= 1:
            candidates.append((s, t))
    dist2 = min(
        a * s * s + e * t * t - 2 * b * s * t + 2 * c * s - 2 * f * t + rr for s, t in candidates
    )
    return float(dist2) ** 0.5


@pytest.mark.parametrize("seed", range(25))
@pytest.mark.parametrize("tilt", [1e-4, 1e-6, 1e-8, 1e-10, 1e-12, 1e-15])
def test_segment_segment_nearly_parallel_is_accurate(seed, tilt):
    """ae − b² cancels for nearly parallel segments; the result must stay within rounding.

    Ericson's printed denom ae − b² gave errors of ~1e-8 ft here at a tilt of 1e-8, by picking
    the wrong end of the overlap. Far from the origin, as the robot's coordinates are.
    """
    rng = np.random.default_rng(1100 + seed)
    a0, d, offset = rng.uniform(-3, 3, (3, 3))
    a0 += 50.0
    b0 = a0 + offset + rng.uniform(-2, 2) * d
    d2 = rng.uniform(-2, 2) * d + tilt * rng.normal(size=3)
    pa, pb, _, _ = geometry.closest_points_segment_segment(a0, a0 + d, b0, b0 + d2)
    truth = exact_segment_segment_distance(a0, a0 + d, b0, b0 + d2)
    np.testing.assert_allclose(np.linalg.norm(pa - pb), truth, rtol=0, atol=1e-12)


def test_segment_segment_vectorised_matches_elementwise_brute_force():
    rng = np.random.default_rng(11)
    a0, a1, b0, b1 = rng.uniform(-3, 3, (4, 6, 3))
    a1[0] = a0[0]  # a degenerate one and a parallel one among generic ones
    b1[1] = b0[1] + 2.0 * (a1[1] - a0[1])
    pa, pb, s, t = geometry.closest_points_segment_segment(a0, a1, b0, b1)
    assert pa.shape == pb.shape == (6, 3) and s.shape == t.shape == (6,)
    for i in range(6):
        truth = brute_distance(segment_set(a0[i], a1[i]), segment_set(b0[i], b1[i]))
        assert_near_brute(np.linalg.norm(pa[i] - pb[i]), truth)


# --- Segment–rectangle -------------------------------------------------------------------------


def check_segment_rectangle(a0, a1, c, u, e):
    p_seg, p_rect = geometry.closest_points_segment_rectangle(a0, a1, c, u, e)
    assert_on(p_seg, segment_set(a0, a1))
    assert_on(p_rect, rectangle_set(c, u, e))
    distance = np.linalg.norm(p_seg - p_rect)
    assert_near_brute(distance, brute_distance(segment_set(a0, a1), rectangle_set(c, u, e)))
    return distance


@pytest.mark.parametrize("seed", range(30))
def test_segment_rectangle_random(seed):
    rng = np.random.default_rng(600 + seed)
    c, u, e = random_rectangle(rng)
    a0, a1 = rng.uniform(-4, 4, (2, 3))
    check_segment_rectangle(a0, a1, c, u, e)


@pytest.mark.parametrize("seed", range(10))
def test_segment_rectangle_crossing_gives_zero(seed):
    rng = np.random.default_rng(700 + seed)
    c, u, e = random_rectangle(rng)
    x = c + rng.uniform(-0.95, 0.95) * u + rng.uniform(-0.95, 0.95) * e
    d = rng.normal(size=3)
    d += 2.0 * np.sign(d @ normal_of(u, e)) * normal_of(u, e)  # well away from the plane
    assert check_segment_rectangle(x - 0.4 * d, x + 1.1 * d, c, u, e) <= 1e-12
    p_seg, p_rect = geometry.closest_points_segment_rectangle(x - 0.4 * d, x + 1.1 * d, c, u, e)
    np.testing.assert_allclose(p_seg, x, atol=1e-12)
    np.testing.assert_allclose(p_rect, x, atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("height", [0.0, 0.7])
def test_segment_rectangle_parallel_to_the_face(seed, height):
    rng = np.random.default_rng(800 + seed)
    c, u, e = random_rectangle(rng)
    n = normal_of(u, e)
    # In the plane, or at a height above it; the projection hits the face, or misses it.
    a0 = c + height * n + rng.uniform(-2.5, 2.5) * u + rng.uniform(-2.5, 2.5) * e
    a1 = a0 + rng.uniform(-2, 2) * u + rng.uniform(-2, 2) * e
    distance = check_segment_rectangle(a0, a1, c, u, e)
    assert distance >= height - 1e-12


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("along", ["u", "e"])
def test_segment_rectangle_parallel_to_an_edge(seed, along):
    rng = np.random.default_rng(900 + seed)
    c, u, e = random_rectangle(rng)
    d = u if along == "u" else e
    a0 = c + rng.uniform(-3, 3, 3) + rng.uniform(-2, 2) * d
    check_segment_rectangle(a0, a0 + rng.uniform(0.5, 3) * d, c, u, e)
    # Beside an edge, off the plane, overlapping the edge's span: the distance is exact.
    n = normal_of(u, e)
    other = e if along == "u" else u
    a0 = c + other + 0.5 * other / np.linalg.norm(other) + 0.5 * n - 0.5 * d
    distance = check_segment_rectangle(a0, a0 + 2.0 * d, c, u, e)
    np.testing.assert_allclose(distance, np.sqrt(0.5), rtol=1e-12)


def test_segment_rectangle_degenerate_segment_and_broadcasting():
    rng = np.random.default_rng(13)
    c, u, e = random_rectangle(rng)
    a0 = rng.uniform(-4, 4, (5, 1, 3))
    a1 = rng.uniform(-4, 4, (1, 3, 3))
    p_seg, p_rect = geometry.closest_points_segment_rectangle(a0, a1, c, u, e)
    assert p_seg.shape == p_rect.shape == (5, 3, 3)
    for i in range(5):
        for j in range(3):
            truth = brute_distance(segment_set(a0[i, 0], a1[0, j]), rectangle_set(c, u, e))
            assert_near_brute(np.linalg.norm(p_seg[i, j] - p_rect[i, j]), truth)
    check_segment_rectangle(a0[0, 0], a0[0, 0], c, u, e)


# --- The robot ---------------------------------------------------------------------------------


def robot_bodies(n=2, seed=None):
    """The paper's robot (scenario 1's dimensions) with n links."""
    robot = kinematics.RobotGeometry(5.0, 4.3, 1.0, 1.0, (6.0,) * n)
    if seed is None:
        x = np.array([-15.0, 10.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2, -np.pi / 4, 0.0, 0.0, 0.0])
    else:
        rng = np.random.default_rng(seed)
        x = np.zeros(2 * n + 7)
        x[:3] = rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-np.pi, np.pi)
        x[5 : 6 + n] = rng.uniform(-np.pi / 2, np.pi / 2, n + 1)
    c, u, e = kinematics.platform_sides(x, robot)
    joints = kinematics.joint_positions(x, robot)
    sides = [rectangle_set(c[i], u[i], e[i]) for i in range(4)]
    links = [segment_set(joints[i], joints[i + 1]) for i in range(n)]
    return (c, u, e, joints[:-1], joints[1:]), sides + links


def check_closest_points(result, body_sets, obstacle_sets):
    B, N = len(body_sets), len(obstacle_sets)
    assert result.body_points.shape == result.obstacle_points.shape == (B, N, 3)
    assert result.distance.shape == (B, N)
    np.testing.assert_allclose(
        result.distance,
        np.linalg.norm(result.body_points - result.obstacle_points, axis=-1),
        atol=1e-12,
    )
    for i, body in enumerate(body_sets):
        for j, obstacle in enumerate(obstacle_sets):
            assert_on(result.body_points[i, j], body)
            assert_on(result.obstacle_points[i, j], obstacle)
            assert_near_brute(result.distance[i, j], brute_distance(body, obstacle))


SPHERES = np.array([[-8.0, 10.0, 5.0], [-15.0, 14.0, 0.5], [-20.0, 6.0, 3.0], [-15.0, 10.0, 8.0]])
RODS = np.array(
    [
        [[-12.0, 5.0, 0.0], [-12.0, 5.0, 10.0]],  # vertical, beside the front right corner
        [[-20.0, 13.0, 4.0], [-10.0, 13.0, 4.0]],  # horizontal, parallel to the left side
        [[-18.0, 0.0, 6.0], [-14.0, 20.0, 9.0]],  # oblique, passing over the platform
        [[-15.0, 16.0, 12.0], [-15.0, 4.0, 0.5]],  # through the arm's workspace
    ]
)


def test_spheres_against_brute_force_on_the_paper_robot():
    bodies, body_sets = robot_bodies()
    result = geometry.closest_points_to_spheres(*bodies, SPHERES)
    check_closest_points(result, body_sets, [point_set(o) for o in SPHERES])
    np.testing.assert_array_equal(result.obstacle_points, np.broadcast_to(SPHERES, (6, 4, 3)))


def test_rods_against_brute_force_on_the_paper_robot():
    bodies, body_sets = robot_bodies()
    result = geometry.closest_points_to_rods(*bodies, RODS[:, 0], RODS[:, 1])
    check_closest_points(result, body_sets, [segment_set(p, q) for p, q in RODS])


@pytest.mark.parametrize("n", [1, 3])
def test_rods_and_spheres_against_brute_force_in_random_states(n):
    bodies, body_sets = robot_bodies(n, seed=n)
    rng = np.random.default_rng(1000 + n)
    centre = np.array([*bodies[0].mean(axis=0)[:2], 3.0])
    centers = centre + rng.uniform(-8, 8, (3, 3))
    rods = centre + rng.uniform(-10, 10, (3, 2, 3))
    result = geometry.closest_points_to_spheres(*bodies, centers)
    check_closest_points(result, body_sets, [point_set(o) for o in centers])
    result = geometry.closest_points_to_rods(*bodies, rods[:, 0], rods[:, 1])
    check_closest_points(result, body_sets, [segment_set(p, q) for p, q in rods])


@pytest.mark.parametrize("tilt", [0.0, 1e-9, 1e-6, -1e-6])
def test_vertical_link_beside_a_vertical_rod(tilt):
    """Scenario 1's kink (E7): link 1 (nearly) vertical beside a vertical rod."""
    robot = kinematics.RobotGeometry(5.0, 4.3, 1.0, 1.0, (6.0, 6.0))
    x = np.array([-15.0, 10.0, 0.3, 0.0, 0.0, 0.2, np.pi / 2 + tilt, -np.pi / 4, 0, 0, 0])
    c, u, e = kinematics.platform_sides(x, robot)
    joints = kinematics.joint_positions(x, robot)
    rod = np.array([[-13.0, 11.0, 0.0], [-13.0, 11.0, 10.0]])
    result = geometry.closest_points_to_rods(c, u, e, joints[:-1], joints[1:], rod[:1], rod[1:])
    truth = exact_segment_segment_distance(joints[0], joints[1], rod[0], rod[1])
    np.testing.assert_allclose(result.distance[4, 0], truth, rtol=0, atol=1e-12)
    assert_on(result.body_points[4, 0], segment_set(joints[0], joints[1]))
    assert_on(result.obstacle_points[4, 0], segment_set(rod[0], rod[1]))


def test_rods_agree_with_the_pairwise_functions():
    """The fused computation in closest_points_to_rods equals the public pairwise functions."""
    (c, u, e, starts, ends), _ = robot_bodies(3, seed=5)
    rods = np.random.default_rng(5).uniform(-12, 12, (6, 2, 3))
    result = geometry.closest_points_to_rods(c, u, e, starts, ends, rods[:, 0], rods[:, 1])
    rod, side = geometry.closest_points_segment_rectangle(
        rods[None, :, 0], rods[None, :, 1], c[:, None], u[:, None], e[:, None]
    )
    link, rod_l, _, _ = geometry.closest_points_segment_segment(
        starts[:, None], ends[:, None], rods[None, :, 0], rods[None, :, 1]
    )
    np.testing.assert_allclose(np.linalg.norm(side - rod, axis=-1), result.distance[:4], atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(link - rod_l, axis=-1), result.distance[4:], atol=1e-12
    )


def test_obstacles_touching_the_bodies_give_zero():
    (c, u, e, starts, ends), _ = robot_bodies()
    h = np.array([1.0, 0.0, 0.0])  # heading ϑ = 0: the front face's normal
    on_front = c[0] + 0.3 * u[0] - 0.5 * e[0]
    on_link = starts[1] + 0.4 * (ends[1] - starts[1])
    corner = c[0] + u[0] + e[0]  # front face, top right corner
    spheres = geometry.closest_points_to_spheres(
        c, u, e, starts, ends, np.stack([on_front, on_link, corner])
    )
    assert spheres.distance[0, 0] <= 1e-12  # centre on the front face
    assert spheres.distance[5, 1] <= 1e-12  # centre on link 2
    assert spheres.distance[0, 2] <= 1e-12 and spheres.distance[2, 2] <= 1e-12
    across = np.array([0.0, 1.0, 0.3])
    rods = np.stack(
        [
            [on_front - 2.0 * h + across, on_front + 2.0 * h - across],  # through the front face
            [on_link - 3.0 * across, on_link + 2.0 * across],  # through link 2
            [corner - np.array([1.0, -1.0, 1.0]), corner + np.array([1.0, -1.0, 1.0])],  # corner
            [on_front, on_front + 2.0 * h + across],  # ending on the front face
        ]
    )
    result = geometry.closest_points_to_rods(c, u, e, starts, ends, rods[:, 0], rods[:, 1])
    for body, rod in [(0, 0), (5, 1), (0, 2), (2, 2), (0, 3)]:
        assert result.distance[body, rod] <= 1e-12, (body, rod, result.distance[body, rod])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("count", [0, 1, 3])
def test_shapes(n, count):
    bodies, _ = robot_bodies(n, seed=n)
    obstacles = np.random.default_rng(n).uniform(-10, 10, (count, 2, 3))
    spheres = geometry.closest_points_to_spheres(*bodies, obstacles[:, 0])
    rods = geometry.closest_points_to_rods(*bodies, obstacles[:, 0], obstacles[:, 1])
    for result in (spheres, rods):
        assert result.body_points.shape == (4 + n, count, 3)
        assert result.obstacle_points.shape == (4 + n, count, 3)
        assert result.distance.shape == (4 + n, count)
        assert result.distance.dtype == np.float64


def test_bad_shapes_are_rejected():
    bodies, _ = robot_bodies()
    with pytest.raises(ValueError, match="side_u must have shape"):
        geometry.closest_points_to_spheres(bodies[0], bodies[1][:3], *bodies[2:], SPHERES)
    with pytest.raises(ValueError, match="rod_ends must have shape"):
        geometry.closest_points_to_rods(*bodies, RODS[:, 0], RODS[:2, 1])
    with pytest.raises(ValueError, match="centers must have shape"):
        geometry.closest_points_to_spheres(*bodies, SPHERES[0])


def test_object_arrays_give_the_float_result():
    bodies, _ = robot_bodies(seed=3)
    as_object = [np.asarray(x, dtype=object) for x in bodies]
    for fn, obstacles in [
        (geometry.closest_points_to_spheres, (SPHERES,)),
        (geometry.closest_points_to_rods, (RODS[:, 0], RODS[:, 1])),
    ]:
        expected = fn(*bodies, *obstacles)
        result = fn(*as_object, *[np.asarray(x, dtype=object) for x in obstacles])
        assert result.body_points.dtype == object
        np.testing.assert_allclose(
            result.body_points.astype(float), expected.body_points, atol=1e-12
        )
        np.testing.assert_allclose(result.distance.astype(float), expected.distance, atol=1e-12)
