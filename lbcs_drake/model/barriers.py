"""Control barrier functions of the domain D for the CBF-QP baseline (no Drake systems).

Every constraint of the domain D (section 6.1) that the LbCS avoidance functions (6)–(11)
encode becomes a barrier h(x) ≥ 0 here, in its natural units:

=====================  ===========================================  ==========  ==========
family                 h                                            units       rel. degree
=====================  ===========================================  ==========  ==========
sphere (8)             d(body, centre) − r − margin, per body        ft          2
rod (9)                d(body, axis) − r − margin, per body          ft          2
arm workspace (10)     each link end inside the box, six walls       ft          2
platform workspace     all four corners inside the walls (ERRATA E5)  ft          2
(11)
joint angle (7)        S − joint margin (θ1 ∈ (0, π), |θi − θi−1|    rad         2
                       ∈ (0, π))
speed (6)              ν_max − ν and ν + ν_max, ν = v, ϖ, ωi         ft/s, rad/s 1
=====================  ===========================================  ==========  ==========

The bodies are those of the minimum-distance technique (the four platform side faces, then
links 1..n, ``potentials.minimum_distances``), so a distance barrier is the same number as
the LbCS controller's clearance, less the margin.

The inputs u = (ρ1, ρ2, σ0..σn) are accelerations, so every position barrier has relative
degree 2. With the configuration q = (x0, y0, ϑ, θ0..θn) and the speeds ν = (v, ϖ, ω0..ωn),
system (3) is q̇ = J(ϑ) ν, ν̇ = u, and

    ḣ = ∇_q h · J ν,        ḧ = L_f ḣ + (∇_q h · J) u,

where L_f ḣ = q̇ᵀ ∇²h q̇ + ∇_q h · J̇ ν is the derivative of ḣ(x) along the drift f(x, 0).
∇_q h of a minimum distance follows the envelope theorem (ERRATA E6): the closest-point
parameters are held fixed, so it is n̂ᵀ ∂p/∂q for the unit normal n̂ from the obstacle's
point to the body's point p. L_f ḣ is a central finite difference of ḣ along f(x, 0), step
ε = 10⁻⁵ / max|f(x, 0)| s (:func:`drift_of_rate`): exact to O(ε²) where the distance is C²,
and large where the closest point jumps (a link or edge parallel to a rod, ERRATA E7), which
only makes the constraint there stricter or, rarely, infeasible (the controller's fallback).

The NumPy functions are the reference; with numba, :func:`position_barriers` runs a compiled
twin built on the closest-point routines of :mod:`kernel` (the LbCS controller's fast path),
held to the reference by the tests (about 25 µs against 3 ms per call), and
:func:`constraints` runs the whole pipeline for one state in one compiled call
(:class:`CompiledConstraints`: the barriers at x and at x ± ε f(x, 0), the rates, the drift,
the rows), held by the tests to :func:`constraints_by_parts`, the same composed from the
functions here: to 1e-12, and L_f ḣ to the rounding of its difference quotient.

A higher-order CBF (Xiao & Belta) for relative degree 2 asks

    ψ2 = ḧ + (α1 + α2) ḣ + α1 α2 h ≥ 0,

which keeps ψ1 = ḣ + α1 h ≥ 0 and h ≥ 0 forward invariant from any start with ψ1 ≥ 0 (at
rest: h ≥ 0). A speed barrier asks ḣ + α h ≥ 0, a bound on one input.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lbcs_drake.model import geometry, kernel
from lbcs_drake.model.compiled import NumbaFunctions
from lbcs_drake.model.kinematics import (
    CORNER_NAMES,
    RobotGeometry,
    dynamics,
    joint_positions,
    link_direction_derivatives,
    link_directions,
    platform_corners,
)
from lbcs_drake.model.potentials import LbcsParameters, body_names, minimum_distances

#: The step of the directional finite difference of ḣ, in units of the state [-].
FD_STEP = 1e-5

_WALLS = ("x ≥ −η1", "x ≤ η1", "y ≥ −η2", "y ≤ η2", "z ≥ 0", "z ≤ η3")
# the outward direction of each wall's barrier gradient: h = ±p·e + const
_WALL_NORMALS = np.array(
    [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]
)


@dataclasses.dataclass(frozen=True)
class BarrierParameters:
    """The domain's geometry and the barriers' margins.

    Attributes:
        scheme: the LbCS parameters (robot, obstacles, workspace, limits, targets).
        margin: added to every obstacle radius and taken off every wall [ft].
        joint_margin: taken off every joint-angle limit [rad].
        speed_limits: (n+3,) ν_max = limit_fraction · (v_max, ϖ_max, u_max, ..., u_max).
    """

    scheme: LbcsParameters
    margin: float
    joint_margin: float
    speed_limits: np.ndarray

    @property
    def n(self) -> int:
        return self.scheme.n

    @property
    def robot(self) -> RobotGeometry:
        return self.scheme.robot

    @classmethod
    def from_scheme(cls, scheme: LbcsParameters, margin: float = 0.0,
                    joint_margin: float = 0.0, limit_fraction: float = 1.0):
        """Builds the barriers of ``scheme``'s domain with the given margins."""
        limits = np.concatenate([[scheme.v_max, scheme.varpi_max], np.full(scheme.n + 1, scheme.u_max)])
        return cls(scheme, float(margin), float(joint_margin), limit_fraction * limits)

    @property
    def sphere_centers(self) -> np.ndarray:
        return np.ascontiguousarray(self.scheme.sphere_centers, float).reshape(-1, 3)

    @property
    def rod_starts(self) -> np.ndarray:
        return np.ascontiguousarray(self.scheme.rod_starts, float).reshape(-1, 3)

    @property
    def rod_ends(self) -> np.ndarray:
        return np.ascontiguousarray(self.scheme.rod_ends, float).reshape(-1, 3)

    @property
    def num_position_barriers(self) -> int:
        n, P = self.n, self.scheme
        return (n + 4) * P.num_obstacles + 6 * n + 16 + 2 * n


def position_barrier_names(B: BarrierParameters) -> list[str]:
    """A readable name for each position barrier, in :func:`position_barriers` order."""
    n, P = B.n, B.scheme
    bodies = body_names(n)
    names = [f"{b} / sphere {k + 1}" for b in bodies for k in range(len(P.sphere_radii))]
    names += [f"{b} / rod {k + 1}" for b in bodies for k in range(len(P.rod_radii))]
    names += [f"end of link {i + 1}: {w}" for i in range(n) for w in _WALLS]
    names += [f"{c} corner: {w}" for c in CORNER_NAMES for w in _WALLS[:4]]
    names += ["θ1 > 0", "θ1 < π"]
    names += [f"links {i - 1} and {i} not stretched" for i in range(2, n + 1)]
    names += [f"links {i - 1} and {i} not folded back" for i in range(2, n + 1)]
    return names


# ---- the configuration and its velocity --------------------------------------------------


def configuration(x, n: int) -> np.ndarray:
    """q = (x0, y0, ϑ, θ0..θn) of the state x, (n+4,)."""
    return np.concatenate([x[0:3], x[5 : 6 + n]])


def speeds(x, n: int) -> np.ndarray:
    """ν = (v, ϖ, ω0..ωn) of the state x, (n+3,); ν̇ = u."""
    return np.concatenate([x[3:5], x[6 + n :]])


def velocity_map(x, robot: RobotGeometry) -> np.ndarray:
    """J(ϑ), (n+4, n+3), with q̇ = J ν (system (3))."""
    n = robot.n
    c, s = math.cos(x[2]), math.sin(x[2])
    half = 0.5 * robot.axle_distance
    J = np.zeros((n + 4, n + 3))
    J[0, 0], J[0, 1] = c, -half * s
    J[1, 0], J[1, 1] = s, half * c
    J[2, 1] = 1.0
    J[3:, 2:] = np.eye(n + 1)
    return J


def point_jacobians(x, robot: RobotGeometry, points, link, lam):
    """∂p/∂q for points fixed on the robot's bodies.

    Args:
        x: the state.
        points: (K, 3) the points in W [ft].
        link: (K,) the body of each point: 0 the platform, j the link j (1..n).
        lam: (K,) for a point on link j, its fraction along the link, (p − J_{j−1})·u_j / ℓj.

    Returns:
        (K, 3, n+4) Jacobians wrt q = (x0, y0, ϑ, θ0..θn).
    """
    n = robot.n
    points, link, lam = np.asarray(points, float), np.asarray(link), np.asarray(lam, float)
    K = len(points)
    jac = np.zeros((K, 3, n + 4))
    jac[:, 0, 0] = 1.0
    jac[:, 1, 1] = 1.0
    # ϑ turns every body about the vertical axis through (x0, y0); θ0 turns the arm only
    r = points[:, :2] - x[:2]
    jac[:, 0, 2], jac[:, 1, 2] = -r[:, 1], r[:, 0]
    on_arm = link > 0
    jac[:, 0, 3], jac[:, 1, 3] = -r[:, 1] * on_arm, r[:, 0] * on_arm
    # θi moves link i's points by λ ℓi u'_i and every later link's by ℓi u'_i
    tangents = link_direction_derivatives(x[2] + x[5], x[6 : 6 + n])
    tangents = tangents * np.asarray(robot.link_lengths)[:, None]  # (n, 3)
    i = np.arange(1, n + 1)[None, :]
    coef = np.where(i < link[:, None], 1.0, np.where(i == link[:, None], lam[:, None], 0.0))
    jac[:, :, 4:] = np.einsum("ki,ic->kci", coef, tangents)
    return jac


# ---- the closest points, compiled --------------------------------------------------------

#: This module's functions for numba, compiled on first use by :func:`_jit`.
_numba = NumbaFunctions(globals(), before=kernel._jit)
_compiled = _numba.mark


def _jit() -> None:
    """Replaces the marked functions by numba dispatchers, once; the kernel's closest-point
    routines they call become dispatchers first (``kernel._jit``: the kernel itself runs
    from its ahead-of-time module, whose routines are not callable from numba)."""
    _numba.compile()



@_compiled
def _closest_points(x, lengths, half_len, half_wid, a_h, sph_c, rod_a, rod_b):
    """``potentials.minimum_distances`` with the compiled kernel's closest-point routines.

    Returns (body points, obstacle points, distances), (n+4, q+m, 3), (n+4, q+m, 3),
    (n+4, q+m): spheres' columns, then rods'.
    """
    n = lengths.shape[0]
    x0, y0, th = x[0], x[1], x[2]
    yaw = th + x[5]
    cy, sy, ch, sh = math.cos(yaw), math.sin(yaw), math.cos(th), math.sin(th)
    joints = np.empty((n + 1, 3))
    joints[0, 0], joints[0, 1], joints[0, 2] = x0, y0, a_h
    for i in range(n):
        ct, st = math.cos(x[6 + i]), math.sin(x[6 + i])
        joints[i + 1, 0] = joints[i, 0] + lengths[i] * ct * cy
        joints[i + 1, 1] = joints[i, 1] + lengths[i] * ct * sy
        joints[i + 1, 2] = joints[i, 2] + lengths[i] * st
    # the side faces front, rear, right, left (kinematics.platform_sides)
    centers = np.zeros((4, 3))
    half_u = np.zeros((4, 3))
    half_e = np.zeros((4, 3))
    for k in range(2):
        sgn = 1.0 - 2.0 * k
        centers[k, 0], centers[k, 1] = x0 + sgn * half_len * ch, y0 + sgn * half_len * sh
        half_u[k, 0], half_u[k, 1] = half_wid * sh, -half_wid * ch
        centers[2 + k, 0] = x0 + sgn * half_wid * sh
        centers[2 + k, 1] = y0 - sgn * half_wid * ch
        half_u[2 + k, 0], half_u[2 + k, 1] = half_len * ch, half_len * sh
    for k in range(4):
        centers[k, 2] = 0.5 * a_h
        half_e[k, 2] = 0.5 * a_h
    return kernel._closest_points(joints, centers, half_u, half_e, lengths, sph_c, rod_a, rod_b)


@_compiled
def _gradient_row(x, p, link, lam, normal, tangents, row):
    """row = normalᵀ ∂p/∂q for a point p on the platform (link 0) or on link ``link``."""
    row[0], row[1] = normal[0], normal[1]
    turn = -normal[0] * (p[1] - x[1]) + normal[1] * (p[0] - x[0])
    row[2] = turn
    row[3] = turn if link > 0 else 0.0
    for i in range(1, tangents.shape[0] + 1):
        coef = 1.0 if i < link else (lam if i == link else 0.0)
        row[3 + i] = coef * (normal[0] * tangents[i - 1, 0] + normal[1] * tangents[i - 1, 1]
                             + normal[2] * tangents[i - 1, 2])


@_compiled
def _position_barriers(x, lengths, half_len, half_wid, a_h, sph_c, sph_r, rod_a, rod_b, rod_r,
                       eta, margin, joint_margin):
    """The compiled :func:`position_barriers`: (h, ∇_q h, clearance)."""
    n = lengths.shape[0]
    q, m = sph_c.shape[0], rod_a.shape[0]
    nb = n + 4
    body, obst, dist = _closest_points(x, lengths, half_len, half_wid, a_h, sph_c, rod_a, rod_b)
    K = nb * (q + m) + 6 * n + 16 + 2 * n
    h = np.empty(K)
    grad = np.zeros((K, n + 4))
    yaw = x[2] + x[5]
    cy, sy = math.cos(yaw), math.sin(yaw)
    tangents = np.empty((n, 3))
    units = np.empty((n, 3))
    joints = np.empty((n + 1, 3))
    joints[0, 0], joints[0, 1], joints[0, 2] = x[0], x[1], a_h
    for i in range(n):
        ct, st = math.cos(x[6 + i]), math.sin(x[6 + i])
        units[i, 0], units[i, 1], units[i, 2] = ct * cy, ct * sy, st
        tangents[i, 0] = -st * cy * lengths[i]
        tangents[i, 1] = -st * sy * lengths[i]
        tangents[i, 2] = ct * lengths[i]
        for k in range(3):
            joints[i + 1, k] = joints[i, k] + lengths[i] * units[i, k]
    radii = np.empty(q + m)
    radii[:q] = sph_r
    radii[q:] = rod_r
    clearance = np.full(q + m, np.inf)
    normal = np.empty(3)
    # distances: spheres (bodies × spheres), then rods (bodies × rods), row-major
    k = 0
    for family in range(2):
        lo, hi = (0, q) if family == 0 else (q, q + m)
        for b in range(nb):
            for j in range(lo, hi):
                d = dist[b, j]
                h[k] = d - radii[j] - margin
                clearance[j] = min(clearance[j], d - radii[j])
                for c in range(3):
                    normal[c] = (body[b, j, c] - obst[b, j, c]) / max(d, 1e-12)
                link, lam = 0, 0.0
                if b >= 4:
                    link = b - 3
                    lam = ((body[b, j, 0] - joints[link - 1, 0]) * units[link - 1, 0]
                           + (body[b, j, 1] - joints[link - 1, 1]) * units[link - 1, 1]
                           + (body[b, j, 2] - joints[link - 1, 2]) * units[link - 1, 2]
                           ) / lengths[link - 1]
                _gradient_row(x, body[b, j], link, lam, normal, tangents, grad[k])
                k += 1
    # the link ends in the box: x ≥ −η1, x ≤ η1, y ≥ −η2, y ≤ η2, z ≥ 0, z ≤ η3
    walls = (eta[0], eta[0], eta[1], eta[1], 0.0, eta[2])
    for i in range(n):
        p = joints[i + 1]
        for w in range(6):
            sign = 1.0 if w % 2 == 0 else -1.0
            axis = w // 2
            h[k] = sign * p[axis] + walls[w] - margin
            normal[:] = 0.0
            normal[axis] = sign
            _gradient_row(x, p, i + 1, 1.0, normal, tangents, grad[k])
            k += 1
    # the four corners (front-right, rear-right, front-left, rear-left) inside the walls
    ch, sh = math.cos(x[2]), math.sin(x[2])
    corner = np.zeros(3)
    for c in range(4):
        s_h = 1.0 if c % 2 == 0 else -1.0
        s_r = 1.0 if c < 2 else -1.0
        corner[0] = x[0] + s_h * half_len * ch + s_r * half_wid * sh
        corner[1] = x[1] + s_h * half_len * sh - s_r * half_wid * ch
        for w in range(4):
            sign = 1.0 if w % 2 == 0 else -1.0
            axis = w // 2
            h[k] = sign * corner[axis] + walls[w] - margin
            normal[:] = 0.0
            normal[axis] = sign
            _gradient_row(x, corner, 0, 0.0, normal, tangents, grad[k])
            k += 1
    # the joint angles (7)
    h[k], grad[k, 4] = x[6] - joint_margin, 1.0
    h[k + 1], grad[k + 1, 4] = math.pi - x[6] - joint_margin, -1.0
    for i in range(2, n + 1):
        rel = x[5 + i] - x[4 + i]
        sign = 1.0 if rel >= 0.0 else -1.0
        r1, r2 = k + i, k + i + n - 1
        h[r1] = abs(rel) - joint_margin
        grad[r1, 3 + i], grad[r1, 2 + i] = sign, -sign
        h[r2] = math.pi - abs(rel) - joint_margin
        grad[r2, 3 + i], grad[r2, 2 + i] = -sign, sign
    return h, grad, clearance


@_compiled
def _rate(x, gradient, half_axle, rate):
    """rate = ∇_q h · J(ϑ) ν (:func:`barrier_rate`), J ν in :func:`velocity_map`'s order."""
    n = (x.shape[0] - 7) // 2
    c, s = math.cos(x[2]), math.sin(x[2])
    qdot = np.empty(n + 4)
    qdot[0] = c * x[3] + (-half_axle * s) * x[4]
    qdot[1] = s * x[3] + (half_axle * c) * x[4]
    qdot[2] = x[4]
    for i in range(n + 1):
        qdot[3 + i] = x[6 + n + i]
    for k in range(gradient.shape[0]):
        total = 0.0
        for j in range(n + 4):
            total += gradient[k, j] * qdot[j]
        rate[k] = total


@_compiled
def _constraints(x, lengths, half_len, half_wid, a_h, half_axle, sph_c, sph_r, rod_a, rod_b,
                 rod_r, eta, margin, joint_margin, speed_limits, alpha1, alpha2, alpha_speed):
    """The compiled :func:`constraints`: the position barriers at x and at x ± ε f(x, 0),
    the rates, the drift and the rows, in one call.

    Returns (h, ∇_q h, clearance, A, b, ḣ, L_f ḣ, lower, upper).
    """
    n = lengths.shape[0]
    h, gradient, clearance = _position_barriers(
        x, lengths, half_len, half_wid, a_h, sph_c, sph_r, rod_a, rod_b, rod_r, eta, margin,
        joint_margin,
    )
    K = h.shape[0]
    rate = np.empty(K)
    _rate(x, gradient, half_axle, rate)
    # L_f ḣ by the central difference of drift_of_rate, f(x, 0) as kinematics.dynamics
    c, s = math.cos(x[2]), math.sin(x[2])
    f0 = np.zeros(x.shape[0])
    f0[0] = x[3] * c - half_axle * x[4] * s
    f0[1] = x[3] * s + half_axle * x[4] * c
    f0[2] = x[4]
    for i in range(n + 1):
        f0[5 + i] = x[6 + n + i]
    scale = 0.0
    for i in range(f0.shape[0]):
        scale = max(scale, abs(f0[i]))
    drift = np.zeros(K)
    if scale > 0.0:
        eps = FD_STEP / scale
        forward, backward = np.empty(K), np.empty(K)
        for y, out in ((x + eps * f0, forward), (x - eps * f0, backward)):
            g = _position_barriers(
                y, lengths, half_len, half_wid, a_h, sph_c, sph_r, rod_a, rod_b, rod_r, eta,
                margin, joint_margin,
            )[1]
            _rate(y, g, half_axle, out)
        for k in range(K):
            drift[k] = (forward[k] - backward[k]) / (2.0 * eps)
    # A = ∇_q h · J(ϑ), b = −(L_f ḣ + (α1 + α2) ḣ + α1 α2 h)
    A = np.empty((K, n + 3))
    j01, j11 = -half_axle * s, half_axle * c
    sum_alpha, prod_alpha = alpha1 + alpha2, alpha1 * alpha2
    b = np.empty(K)
    for k in range(K):
        A[k, 0] = gradient[k, 0] * c + gradient[k, 1] * s
        A[k, 1] = gradient[k, 0] * j01 + gradient[k, 1] * j11 + gradient[k, 2]
        for i in range(n + 1):
            A[k, 2 + i] = gradient[k, 3 + i]
        b[k] = -(drift[k] + sum_alpha * rate[k] + prod_alpha * h[k])
    # the speed barriers as input bounds: −α (ν_max + ν) ≤ u ≤ α (ν_max − ν)
    lower, upper = np.empty(n + 3), np.empty(n + 3)
    for i in range(n + 3):
        nu = x[3 + i] if i < 2 else x[4 + n + i]
        lower[i] = -alpha_speed * (speed_limits[i] + nu)
        upper[i] = alpha_speed * (speed_limits[i] - nu)
    return h, gradient, clearance, A, b, rate, drift, lower, upper


def closest_points(x, B: BarrierParameters, compiled: bool | None = None):
    """(spheres, rods) as ``potentials.minimum_distances`` returns them (ERRATA E6).

    Args:
        compiled: use the compiled routines of :mod:`kernel` (the LbCS controller's fast
            path, held to the NumPy reference by the tests); default: when numba is there.
    """
    P = B.scheme
    if not (kernel.AVAILABLE if compiled is None else compiled):
        return minimum_distances(x, P)
    r = P.robot
    _jit()
    body, obst, dist = _closest_points(
        np.asarray(x, float), np.asarray(r.link_lengths, float), r.half_length, r.half_width,
        r.base_height, B.sphere_centers, B.rod_starts, B.rod_ends,
    )
    q = B.sphere_centers.shape[0]
    return (geometry.ClosestPoints(body[:, :q], obst[:, :q], dist[:, :q]),
            geometry.ClosestPoints(body[:, q:], obst[:, q:], dist[:, q:]))


# ---- the barriers ------------------------------------------------------------------------


@dataclasses.dataclass
class PositionBarriers:
    """The position barriers at one state.

    Attributes:
        h: (K,) the barrier values, :func:`position_barrier_names` order.
        gradient: (K, n+4) ∇_q h (envelope theorem for the distances, ERRATA E6).
        clearance: (q+m,) per obstacle the minimum over bodies of distance − radius [ft],
            spheres then rods (the LbCS controller's ``clearance``, no margin).
        pseudo_target_distance: d = ‖(x0, y0) − e0‖ [ft].
    """

    h: np.ndarray
    gradient: np.ndarray
    clearance: np.ndarray
    pseudo_target_distance: float


def _distance_rows(x, B: BarrierParameters, joints, cp, radii):
    """h and ∇_q h of every body–obstacle distance of one family (spheres or rods)."""
    n = B.n
    no = cp.distance.shape[1]
    h = cp.distance - radii - B.margin  # (n+4, N)
    if no == 0:
        return h.ravel(), np.zeros((0, n + 4))
    link = np.repeat(np.concatenate([np.zeros(4, int), np.arange(1, n + 1)]), no)
    points = cp.body_points.reshape(-1, 3)
    u = link_directions(x[2] + x[5], x[6 : 6 + n])
    starts = np.concatenate([np.zeros((4, 3)), joints[:-1]])  # the start of each body's link
    dirs = np.concatenate([np.zeros((4, 3)), u / np.asarray(B.robot.link_lengths)[:, None]])
    lam = np.einsum("bnk,bk->bn", cp.body_points - starts[:, None], dirs).ravel()
    jac = point_jacobians(x, B.robot, points, link, lam)
    diff = (cp.body_points - cp.obstacle_points).reshape(-1, 3)
    normal = diff / np.maximum(cp.distance.reshape(-1, 1), 1e-12)
    return h.ravel(), np.einsum("kc,kcq->kq", normal, jac)


def position_barriers(x, B: BarrierParameters, compiled: bool | None = None) -> PositionBarriers:
    """Every position barrier h(q) ≥ 0 and its gradient wrt q at the state x.

    Args:
        compiled: closest points by the compiled routines (:func:`closest_points`).
    """
    x = np.asarray(x, float)
    n, P, robot, m = B.n, B.scheme, B.robot, B.margin
    d = float(np.hypot(*(x[:2] - P.pseudo_target)))
    if kernel.AVAILABLE if compiled is None else compiled:
        _jit()
        h, gradient, clearance = _position_barriers(
            x, np.asarray(robot.link_lengths, float), robot.half_length, robot.half_width,
            robot.base_height, B.sphere_centers, np.asarray(P.sphere_radii, float), B.rod_starts,
            B.rod_ends, np.asarray(P.rod_radii, float), np.asarray(P.eta, float), m,
            B.joint_margin,
        )
        return PositionBarriers(h, gradient, clearance, d)
    joints = joint_positions(x, robot)
    sph, rod = minimum_distances(x, P, joints)
    h_s, g_s = _distance_rows(x, B, joints, sph, P.sphere_radii)
    h_r, g_r = _distance_rows(x, B, joints, rod, P.rod_radii)

    # the arm's link ends in the box (10), every wall
    ends = joints[1:]
    eta = P.eta
    walls = np.array([eta[0], eta[0], eta[1], eta[1], 0.0, eta[2]])
    h_b = (ends @ _WALL_NORMALS.T + walls - m).ravel()  # (n*6,)
    jac_e = point_jacobians(x, robot, ends, np.arange(1, n + 1), np.ones(n))
    g_b = np.einsum("wc,kcq->kwq", _WALL_NORMALS, jac_e).reshape(-1, n + 4)

    # all four platform corners inside the walls (11), ERRATA E5
    corners = np.column_stack([platform_corners(x, robot), np.zeros(4)])
    h_h = (corners @ _WALL_NORMALS[:4].T + walls[:4] - m).ravel()  # (16,)
    jac_c = point_jacobians(x, robot, corners, np.zeros(4, int), np.zeros(4))
    g_h = np.einsum("wc,kcq->kwq", _WALL_NORMALS[:4], jac_c).reshape(-1, n + 4)

    # joint-angle limits (7): S as in potentials.AvoidanceFunctions, less the margin
    theta = x[5 : 6 + n]
    rel = theta[2:] - theta[1:-1]
    sign = np.where(rel >= 0.0, 1.0, -1.0)
    h_j = np.concatenate([[theta[1], math.pi - theta[1]], np.abs(rel), math.pi - np.abs(rel)])
    h_j = h_j - B.joint_margin
    g_j = np.zeros((2 * n, n + 4))
    g_j[0, 4], g_j[1, 4] = 1.0, -1.0
    k = np.arange(n - 1)
    g_j[2 + k, 5 + k], g_j[2 + k, 4 + k] = sign, -sign
    g_j[n + 1 + k, 5 + k], g_j[n + 1 + k, 4 + k] = -sign, sign

    clearance = np.concatenate(
        [
            (sph.distance - P.sphere_radii).min(axis=0, initial=np.inf),
            (rod.distance - P.rod_radii).min(axis=0, initial=np.inf),
        ]
    )
    return PositionBarriers(
        h=np.concatenate([h_s, h_r, h_b, h_h, h_j]),
        gradient=np.concatenate([g_s, g_r, g_b, g_h, g_j]),
        clearance=clearance,
        pseudo_target_distance=d,
    )


def barrier_rate(x, B: BarrierParameters, barriers: PositionBarriers | None = None,
                 compiled: bool | None = None):
    """ḣ = ∇_q h · J(ϑ) ν for every position barrier, (K,)."""
    barriers = position_barriers(x, B, compiled) if barriers is None else barriers
    n = B.n
    qdot = velocity_map(x, B.robot) @ speeds(x, n)
    return barriers.gradient @ qdot


def drift_of_rate(x, B: BarrierParameters, compiled: bool | None = None) -> np.ndarray:
    """L_f ḣ: the derivative of ḣ(x) along the drift f(x, 0), by a central difference.

    ḣ(x ± ε f(x, 0)) with ε = FD_STEP / max|f(x, 0)|; zero when the robot is at rest.
    """
    x = np.asarray(x, float)
    f0 = dynamics(x, np.zeros(B.n + 3), B.robot)
    scale = float(np.max(np.abs(f0)))
    if scale == 0.0:
        return np.zeros(B.num_position_barriers)
    eps = FD_STEP / scale
    forward = barrier_rate(x + eps * f0, B, compiled=compiled)
    backward = barrier_rate(x - eps * f0, B, compiled=compiled)
    return (forward - backward) / (2.0 * eps)


@dataclasses.dataclass
class BarrierConstraints:
    """The CBF conditions at one state as linear constraints on u.

    Attributes:
        A, b: (K, n+3), (K,): the HOCBF conditions ψ2 = A u − b ≥ 0 of the position barriers,
            A = ∇_q h · J and b = −(L_f ḣ + (α1 + α2) ḣ + α1 α2 h).
        lower, upper: (n+3,) the first-order speed barriers ḣ + α h ≥ 0 as input bounds:
            −α (ν_max + ν) ≤ u ≤ α (ν_max − ν).
        h, rate, drift: (K,) h, ḣ and L_f ḣ of the position barriers.
        barriers: the :class:`PositionBarriers` at the state (clearance, d).
    """

    A: np.ndarray
    b: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    h: np.ndarray
    rate: np.ndarray
    drift: np.ndarray
    barriers: PositionBarriers


def constraints(x, B: BarrierParameters, alpha1: float, alpha2: float,
                alpha_speed: float, compiled: bool | None = None) -> BarrierConstraints:
    """The HOCBF conditions of every position barrier and the speed barriers' input bounds.

    With numba the whole pipeline runs in one compiled call (:class:`CompiledConstraints`);
    without, or with ``compiled=False``, :func:`constraints_by_parts` composes the NumPy
    reference.

    Args:
        x: the state (2n+7,).
        B: the barriers.
        alpha1, alpha2: the HOCBF's class-K gains (linear) [1/s].
        alpha_speed: the speed barriers' gain [1/s].
        compiled: the compiled pipeline; default: when numba is there.
    """
    if kernel.AVAILABLE if compiled is None else compiled:
        return CompiledConstraints(B, alpha1, alpha2, alpha_speed)(x)
    return constraints_by_parts(x, B, alpha1, alpha2, alpha_speed, compiled=False)


def constraints_by_parts(x, B: BarrierParameters, alpha1: float, alpha2: float,
                         alpha_speed: float, compiled: bool | None = None) -> BarrierConstraints:
    """:func:`constraints` from its parts, the reference of the compiled pipeline:
    :func:`position_barriers`, :func:`barrier_rate`, :func:`drift_of_rate` (closest points
    compiled or not, ``compiled``) and the rows by NumPy."""
    x = np.asarray(x, float)
    n = B.n
    barriers = position_barriers(x, B, compiled)
    J = velocity_map(x, B.robot)
    rate = barrier_rate(x, B, barriers)
    drift = drift_of_rate(x, B, compiled)
    A = barriers.gradient @ J
    b = -(drift + (alpha1 + alpha2) * rate + alpha1 * alpha2 * barriers.h)
    nu = speeds(x, n)
    lower = -alpha_speed * (B.speed_limits + nu)
    upper = alpha_speed * (B.speed_limits - nu)
    return BarrierConstraints(A, b, lower, upper, barriers.h, rate, drift, barriers)


class CompiledConstraints:
    """:func:`constraints` for one set of barriers and gains, in one compiled call per state.

    The barriers' arrays are gathered once, here; each call finds the closest points, h, ∇_q h,
    ḣ, L_f ḣ by the same central difference as :func:`drift_of_rate` (the barriers again at
    x ± ε f(x, 0)), the rows A, b and the speed bounds in numba, within rounding of
    :func:`constraints_by_parts` (the tests hold them to 1e-12 of it).
    """

    def __init__(self, B: BarrierParameters, alpha1: float, alpha2: float, alpha_speed: float):
        P, robot = B.scheme, B.robot
        self._pseudo_target = np.asarray(P.pseudo_target, float)
        self._args = (
            np.ascontiguousarray(robot.link_lengths, float), float(robot.half_length),
            float(robot.half_width), float(robot.base_height), 0.5 * float(robot.axle_distance),
            B.sphere_centers, np.ascontiguousarray(P.sphere_radii, float), B.rod_starts,
            B.rod_ends, np.ascontiguousarray(P.rod_radii, float),
            np.ascontiguousarray(P.eta, float), B.margin, B.joint_margin,
            np.ascontiguousarray(B.speed_limits, float), float(alpha1), float(alpha2),
            float(alpha_speed),
        )
        _jit()
        if not _constraints.signatures:
            # compiled (or loaded from numba's cache) here, not inside the first timed call
            self(np.zeros(2 * B.n + 7))

    def __call__(self, x) -> BarrierConstraints:
        x = np.asarray(x, float)
        h, gradient, clearance, A, b, rate, drift, lower, upper = _constraints(x, *self._args)
        d = math.hypot(x[0] - self._pseudo_target[0], x[1] - self._pseudo_target[1])
        return BarrierConstraints(
            A, b, lower, upper, h, rate, drift, PositionBarriers(h, gradient, clearance, d)
        )


def speed_barriers(x, B: BarrierParameters) -> np.ndarray:
    """The speed barriers (ν_max − ν, ν + ν_max), (2(n+3),)."""
    nu = speeds(np.asarray(x, float), B.n)
    return np.concatenate([B.speed_limits - nu, B.speed_limits + nu])
