"""A compiled (numba) evaluation of L (12), its gradient and law (13): the controller's fast path.

:func:`potentials.evaluate` is the reference — vectorised NumPy, readable, differentiable
with AutoDiffXd. This module computes the same numbers with scalar loops compiled by numba, for
the simulation loop, where NumPy's per-call overhead dominates (hundreds of small array
operations per evaluation). The tests hold the two to each other at random states.

The compiled code is loaded without numba in the process: :func:`_kernel_packed` is compiled
ahead of time (numba.pycc) into a small extension module in ``__pycache__``, once per source and
numba version. A run that finds no such module runs on numba's JIT (``cache=True``, the same
code and the same numbers), compiled then or loaded from numba's cache, and builds the module
for the next runs in a background process; where it cannot be built (no C compiler, or no
numba.pycc, which numba is retiring) numba's JIT serves every run, from its cache. Compiling
takes about 20–60 s once: the note :data:`BUILD_NOTE` is logged at INFO (:data:`log`) just
before, which the command line prints; :func:`ensure_compiled` builds it now and waits.
``LBCS_KERNEL=jit`` or ``reference`` chooses explicitly (:data:`KERNEL_ENV`). Without numba
installed and no module built, :data:`AVAILABLE` is False and the controller uses the reference.

The module's third entry, :func:`_team_packed` (:func:`team_function`), is a team's law
(``model.team``, ERRATA E24): every robot's :func:`_kernel` with its share of the pair terms
added to its A, the pair terms between every two robots' bodies, and each robot's law (13)
from the sum, held to ``model.team.team_evaluate`` by the tests.
"""

from __future__ import annotations

import logging
import math
import os

import numpy as np

from lbcs_drake.model.potentials import LawEvaluation

#: Compiled functions by name, with their numba options; compiled by :func:`_jit`.
_COMPILED: dict[str, dict] = {}


def _compiled(**options):
    """Marks a function for numba (``njit(cache=True, error_model="numpy", **options)``)
    without importing numba: the module's functions stay plain Python until :func:`_jit`
    replaces them. A division by zero gives inf or NaN, as in the NumPy reference, where a
    state lies on the boundary of D (an avoidance function exactly 0): the domain check then
    says it is outside, instead of the call raising ZeroDivisionError."""

    def mark(f):
        _COMPILED[f.__name__] = {"error_model": "numpy", **options}
        return f

    return mark


MODES = {"exact": 0, "gain_scheduled": 1, "latched": 2}

#: Entries of the ``info`` vector returned by :func:`evaluate_fast`.
INFO = (
    "pseudo_target_distance",
    "end_effector_error",
    "auxiliary",
    "h",
    "min_U",
    "min_S",
    "min_W",
    "min_R",
    "min_B",
    "min_H",
    "in_domain",
    "min_H_bounded",
)

_EPS = 1e-30
#: The ``info`` entries of ``potentials.BARRIERS``: min_U .. min_B and min_H_bounded.
_BARRIER_INFO = np.array([4, 5, 6, 7, 8, 11])


@_compiled(inline="always")
def _clip(v, lo, hi):
    return lo if v < lo else min(v, hi)


@_compiled(inline="always")
def _segment_segment_s(r0, r1, r2, d10, d11, d12, d20, d21, d22):
    """:func:`_segment_segment` on scalars, with r = a0 − b0: no arrays, so nothing to count
    references of in the kernel's inner loops."""
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    b = d10 * d20 + d11 * d21 + d12 * d22
    c = d10 * r0 + d11 * r1 + d12 * r2
    f = d20 * r0 + d21 * r1 + d22 * r2
    if a <= _EPS:
        if e <= _EPS:
            return 0.0, 0.0
        return 0.0, _clip(f / e, 0.0, 1.0)
    if e <= _EPS:
        return _clip(-c / a, 0.0, 1.0), 0.0
    n0 = d11 * d22 - d12 * d21
    n1 = d12 * d20 - d10 * d22
    n2 = d10 * d21 - d11 * d20
    denom = n0 * n0 + n1 * n1 + n2 * n2
    s = 0.0
    if denom > 0.0:
        m0 = d21 * r2 - d22 * r1
        m1 = d22 * r0 - d20 * r2
        m2 = d20 * r1 - d21 * r0
        s = _clip((n0 * m0 + n1 * m1 + n2 * m2) / denom, 0.0, 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = _clip(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t = 1.0
        s = _clip((b - c) / a, 0.0, 1.0)
    return s, t


@_compiled()
def _segment_segment(a0, d1, b0, d2):
    """(s, t) of the closest points of a0 + s d1 and b0 + t d2 (Ericson §5.1.9, robust denom)."""
    return _segment_segment_s(a0[0] - b0[0], a0[1] - b0[1], a0[2] - b0[2],
                              d1[0], d1[1], d1[2], d2[0], d2[1], d2[2])


@_compiled(inline="always")
def _point_rectangle_s(p0, p1, p2, c0, c1, c2, u0, u1, u2, e0, e1, e2):
    """:func:`_point_rectangle` on scalars: the closest point (3 floats)."""
    uu = u0 * u0 + u1 * u1 + u2 * u2
    ee = e0 * e0 + e1 * e1 + e2 * e2
    w0, w1, w2 = p0 - c0, p1 - c1, p2 - c2
    s = _clip((w0 * u0 + w1 * u1 + w2 * u2) / uu, -1.0, 1.0) if uu > _EPS else 0.0
    t = _clip((w0 * e0 + w1 * e1 + w2 * e2) / ee, -1.0, 1.0) if ee > _EPS else 0.0
    return c0 + s * u0 + t * e0, c1 + s * u1 + t * e1, c2 + s * u2 + t * e2


@_compiled()
def _point_rectangle(p, c, u, e, out):
    out[0], out[1], out[2] = _point_rectangle_s(p[0], p[1], p[2], c[0], c[1], c[2],
                                                u[0], u[1], u[2], e[0], e[1], e[2])


@_compiled()
def _segment_rectangle(a0, a1, c, u, e, p_seg, p_rect):
    """Closest points of the segment [a0, a1] and the rectangle (c, u, e); returns distance²."""
    best, ps0, ps1, ps2, pr0, pr1, pr2 = _segment_rectangle_s(
        a0[0], a0[1], a0[2], a1[0], a1[1], a1[2], c[0], c[1], c[2], u[0], u[1], u[2],
        e[0], e[1], e[2])
    p_seg[0], p_seg[1], p_seg[2] = ps0, ps1, ps2
    p_rect[0], p_rect[1], p_rect[2] = pr0, pr1, pr2
    return best


@_compiled()
def _segment_rectangle_s(a00, a01, a02, a10, a11, a12, c0, c1, c2, u0, u1, u2, e0, e1, e2):
    """:func:`_segment_rectangle` on scalars: (distance², closest point of the segment (3),
    closest point of the rectangle (3))."""
    d0, d1, d2 = a10 - a00, a11 - a01, a12 - a02
    best = np.inf
    ps0 = ps1 = ps2 = pr0 = pr1 = pr2 = 0.0
    # (i) the four edges: bottom, top, s = −1, s = +1
    for k in range(4):
        es = -1.0 if k < 3 else 1.0
        ee_ = -1.0 if k != 1 else 1.0
        ds = 2.0 if k < 2 else 0.0
        de = 0.0 if k < 2 else 2.0
        g0 = c0 + es * u0 + ee_ * e0
        g1 = c1 + es * u1 + ee_ * e1
        g2 = c2 + es * u2 + ee_ * e2
        h0 = ds * u0 + de * e0
        h1 = ds * u1 + de * e1
        h2 = ds * u2 + de * e2
        s, t = _segment_segment_s(a00 - g0, a01 - g1, a02 - g2, d0, d1, d2, h0, h1, h2)
        x0 = a00 + s * d0 - g0 - t * h0
        x1 = a01 + s * d1 - g1 - t * h1
        x2 = a02 + s * d2 - g2 - t * h2
        dist2 = x0 * x0 + x1 * x1 + x2 * x2
        if dist2 < best:
            best = dist2
            ps0, ps1, ps2 = a00 + s * d0, a01 + s * d1, a02 + s * d2
            pr0, pr1, pr2 = g0 + t * h0, g1 + t * h1, g2 + t * h2
    # (ii) the end points against the rectangle
    for end in range(2):
        p0, p1, p2 = (a00, a01, a02) if end == 0 else (a10, a11, a12)
        q0, q1, q2 = _point_rectangle_s(p0, p1, p2, c0, c1, c2, u0, u1, u2, e0, e1, e2)
        dist2 = (p0 - q0) ** 2 + (p1 - q1) ** 2 + (p2 - q2) ** 2
        if dist2 < best:
            best = dist2
            ps0, ps1, ps2 = p0, p1, p2
            pr0, pr1, pr2 = q0, q1, q2
    # (iii) the segment crossing the rectangle
    nx = u1 * e2 - u2 * e1
    ny = u2 * e0 - u0 * e2
    nz = u0 * e1 - u1 * e0
    h0 = (a00 - c0) * nx + (a01 - c1) * ny + (a02 - c2) * nz
    h1 = (a10 - c0) * nx + (a11 - c1) * ny + (a12 - c2) * nz
    if h0 * h1 <= 0.0 and h0 != h1:
        lam = h0 / (h0 - h1)
        uu = u0 * u0 + u1 * u1 + u2 * u2
        ee = e0 * e0 + e1 * e1 + e2 * e2
        q0, q1, q2 = a00 + lam * d0, a01 + lam * d1, a02 + lam * d2
        w0, w1, w2 = q0 - c0, q1 - c1, q2 - c2
        if abs(w0 * u0 + w1 * u1 + w2 * u2) <= uu and abs(w0 * e0 + w1 * e1 + w2 * e2) <= ee:
            best = 0.0
            ps0, ps1, ps2 = q0, q1, q2
            pr0, pr1, pr2 = q0, q1, q2
    return best, ps0, ps1, ps2, pr0, pr1, pr2


@_compiled()
def _closest_points(joints, centers, half_u, half_e, lengths, sph_c, rod_a, rod_b):
    """The closest points of every body and obstacle, (8) and (9) (ERRATA E6): the four side
    faces (centres, half-extents along and up) and the n links (between ``joints``) against
    the spheres' centres and the rods' segments.

    Returns (body points, obstacle points, distances): (n+4, q+m, 3), (n+4, q+m, 3),
    (n+4, q+m), spheres' columns, then rods'.
    """
    n = lengths.shape[0]
    q = sph_c.shape[0]
    m = rod_a.shape[0]
    nb = n + 4
    body_p = np.empty((nb, q + m, 3))
    obst_p = np.empty((nb, q + m, 3))
    dist = np.empty((nb, q + m))
    for j in range(q):
        o0, o1, o2 = sph_c[j, 0], sph_c[j, 1], sph_c[j, 2]
        for k in range(4):
            body_p[k, j, 0], body_p[k, j, 1], body_p[k, j, 2] = _point_rectangle_s(
                o0, o1, o2, centers[k, 0], centers[k, 1], centers[k, 2],
                half_u[k, 0], half_u[k, 1], half_u[k, 2], half_e[k, 0], half_e[k, 1],
                half_e[k, 2])
        for i in range(n):
            dd = lengths[i] * lengths[i]
            j0, j1, j2 = joints[i, 0], joints[i, 1], joints[i, 2]
            t = ((o0 - j0) * (joints[i + 1, 0] - j0) + (o1 - j1) * (
                joints[i + 1, 1] - j1) + (o2 - j2) * (joints[i + 1, 2] - j2)) / dd
            t = _clip(t, 0.0, 1.0)
            for kk in range(3):
                body_p[4 + i, j, kk] = joints[i, kk] + t * (joints[i + 1, kk] - joints[i, kk])
        for b in range(nb):
            obst_p[b, j, 0], obst_p[b, j, 1], obst_p[b, j, 2] = o0, o1, o2
    for jr in range(m):
        j = q + jr
        ra0, ra1, ra2 = rod_a[jr, 0], rod_a[jr, 1], rod_a[jr, 2]
        rb0, rb1, rb2 = rod_b[jr, 0], rod_b[jr, 1], rod_b[jr, 2]
        for k in range(4):
            _, ps0, ps1, ps2, pr0, pr1, pr2 = _segment_rectangle_s(
                ra0, ra1, ra2, rb0, rb1, rb2, centers[k, 0], centers[k, 1], centers[k, 2],
                half_u[k, 0], half_u[k, 1], half_u[k, 2], half_e[k, 0], half_e[k, 1],
                half_e[k, 2])
            body_p[k, j, 0], body_p[k, j, 1], body_p[k, j, 2] = pr0, pr1, pr2
            obst_p[k, j, 0], obst_p[k, j, 1], obst_p[k, j, 2] = ps0, ps1, ps2
        rd0, rd1, rd2 = rb0 - ra0, rb1 - ra1, rb2 - ra2
        for i in range(n):
            j0, j1, j2 = joints[i, 0], joints[i, 1], joints[i, 2]
            l0, l1, l2 = joints[i + 1, 0] - j0, joints[i + 1, 1] - j1, joints[i + 1, 2] - j2
            s, t = _segment_segment_s(j0 - ra0, j1 - ra1, j2 - ra2, l0, l1, l2, rd0, rd1, rd2)
            body_p[4 + i, j, 0] = j0 + s * l0
            body_p[4 + i, j, 1] = j1 + s * l1
            body_p[4 + i, j, 2] = j2 + s * l2
            obst_p[4 + i, j, 0] = ra0 + t * rd0
            obst_p[4 + i, j, 1] = ra1 + t * rd1
            obst_p[4 + i, j, 2] = ra2 + t * rd2
    for b in range(nb):
        for j in range(q + m):
            d0 = body_p[b, j, 0] - obst_p[b, j, 0]
            d1 = body_p[b, j, 1] - obst_p[b, j, 1]
            d2_ = body_p[b, j, 2] - obst_p[b, j, 2]
            dist[b, j] = math.sqrt(d0 * d0 + d1 * d1 + d2_ * d2_)
    return body_p, obst_p, dist


@_compiled()
def _near_obstacles(x0, y0, reach, sph_c, sph_r, rod_a, rod_b, rod_r, cut):
    """(active, bound) per obstacle for the barrier range ``cut`` (ERRATA E22): ``bound`` a
    lower bound on every body's distance to the obstacle — the floor-plan distance from the
    platform centre to the obstacle (a rod's projected segment) less ``reach``, the farthest
    any body point is from that centre in the plan — and ``active`` where the clearance it
    bounds, bound − radius, is below ``cut``: only those can have a term in L."""
    q = sph_c.shape[0]
    m = rod_a.shape[0]
    active = np.empty(q + m, dtype=np.bool_)
    bound = np.empty(q + m)
    for j in range(q):
        d = math.sqrt((sph_c[j, 0] - x0) ** 2 + (sph_c[j, 1] - y0) ** 2) - reach
        bound[j] = d
        active[j] = d - sph_r[j] < cut
    for jr in range(m):
        a0, a1 = rod_a[jr, 0], rod_a[jr, 1]
        e0, e1 = rod_b[jr, 0] - a0, rod_b[jr, 1] - a1
        ee = e0 * e0 + e1 * e1
        s = 0.0
        if ee > 0.0:
            s = _clip(((x0 - a0) * e0 + (y0 - a1) * e1) / ee, 0.0, 1.0)
        d = math.sqrt((a0 + s * e0 - x0) ** 2 + (a1 + s * e1 - y0) ** 2) - reach
        bound[q + jr] = d
        active[q + jr] = d - rod_r[jr] < cut
    return active, bound


@_compiled(inline="always")
def _cutoff(clearance, cut):
    """χ and dχ/dc (potentials.cutoff): 1 up to cut/2, 0 from cut on, C² between."""
    half = 0.5 * cut
    s = (clearance - half) / half
    if s <= 0.0:
        return 1.0, 0.0
    if s >= 1.0:
        return 0.0, 0.0
    return (1.0 - s * s * s * (10.0 - 15.0 * s + 6.0 * s * s),
            -30.0 * s * s * (1.0 - s) * (1.0 - s) / half)


@_compiled(inline="always")
def _frame(x, n, lengths, half_len, half_wid, a_h):
    """The robot's bodies at state x: the joints (n+1, 3), the links' unit directions and
    their derivatives ∂u_i/∂θi (n, 3) each, and the four side faces (front, rear, right,
    left; ``kinematics.platform_sides``): centres, half-extents along and up, (4, 3) each."""
    x0, y0, th = x[0], x[1], x[2]
    theta = x[5 : 6 + n]
    yaw = th + theta[0]
    cy, sy = math.cos(yaw), math.sin(yaw)
    ch, sh = math.cos(th), math.sin(th)
    joints = np.empty((n + 1, 3))
    udir = np.empty((n, 3))
    uprime = np.empty((n, 3))
    joints[0, 0], joints[0, 1], joints[0, 2] = x0, y0, a_h
    for i in range(n):
        ct, st = math.cos(theta[1 + i]), math.sin(theta[1 + i])
        udir[i, 0], udir[i, 1], udir[i, 2] = ct * cy, ct * sy, st
        uprime[i, 0], uprime[i, 1], uprime[i, 2] = -st * cy, -st * sy, ct
        for k in range(3):
            joints[i + 1, k] = joints[i, k] + lengths[i] * udir[i, k]
    # platform faces: front, rear, right, left (kinematics.platform_sides)
    hx, hy = ch, sh
    rx, ry = sh, -ch
    centers = np.empty((4, 3))
    half_u = np.empty((4, 3))
    half_e = np.zeros((4, 3))
    sgn = (1.0, -1.0)
    for k in range(2):
        centers[k, 0] = x0 + sgn[k] * half_len * hx
        centers[k, 1] = y0 + sgn[k] * half_len * hy
        half_u[k, 0], half_u[k, 1] = half_wid * rx, half_wid * ry
        centers[2 + k, 0] = x0 + sgn[k] * half_wid * rx
        centers[2 + k, 1] = y0 + sgn[k] * half_wid * ry
        half_u[2 + k, 0], half_u[2 + k, 1] = half_len * hx, half_len * hy
    for k in range(4):
        centers[k, 2] = 0.5 * a_h
        half_u[k, 2] = 0.0
        half_e[k, 2] = 0.5 * a_h
    return joints, udir, uprime, centers, half_u, half_e


@_compiled(inline="always")
def _joint_levers(qg, n, lengths, uprime, link_f, own):
    """qg[4 + i] = ∂/∂θ(i+1) of the point forces on the arm: ``link_f[i]`` the forces on
    link i (at its points and its end), ``own[i]`` their moments along it (λ g, λ ∈ [0, 1]),
    each force acting on every link from its own outward."""
    beyond0, beyond1, beyond2 = 0.0, 0.0, 0.0
    for i in range(n - 1, -1, -1):
        lever0 = beyond0 + own[i, 0]
        lever1 = beyond1 + own[i, 1]
        lever2 = beyond2 + own[i, 2]
        qg[4 + i] = lengths[i] * (uprime[i, 0] * lever0 + uprime[i, 1] * lever1
                                  + uprime[i, 2] * lever2)
        beyond0 += link_f[i, 0]
        beyond1 += link_f[i, 1]
        beyond2 += link_f[i, 2]


@_compiled(inline="always")
def _law_and_rate(x, n, gx, gy, lx, ly, qg, den, delta, half):
    """Law (13) from the position gradient the law reads ((lx, ly, qg[2:]), with qg the
    (n+4,) gradient in (x0, y0, ϑ, θ0..θn)) and its denominators ``den``, and dL/dt = ∇L ·
    f(x, u) with the true gradient (gx, gy, qg[2:]); ``half`` is ℓ0/2."""
    v, w = x[3], x[4]
    omega = x[6 + n : 7 + 2 * n]
    ch, sh = math.cos(x[2]), math.sin(x[2])
    control = np.empty(n + 3)
    control[0] = -(delta * v + lx * ch + ly * sh) / den[0]
    control[1] = -(delta * w - lx * half * sh + ly * half * ch + qg[2]) / den[1]
    for i in range(n + 1):
        control[2 + i] = -(delta * omega[i] + qg[3 + i]) / den[2 + i]
    rate = gx * (v * ch - half * w * sh) + gy * (v * sh + half * w * ch) + qg[2] * w
    rate += v * den[0] * control[0] + w * den[1] * control[1]
    for i in range(n + 1):
        rate += qg[3 + i] * omega[i] + omega[i] * den[2 + i] * control[2 + i]
    return control, rate


@_compiled()
def _kernel(x, phase, mode, geom, lengths, limits, theta0, e0, ea, eta, bound_all,
            sph_c, sph_r, rod_a, rod_b, rod_r, gains, cut, floor, extra_a):
    """Control (13), (L, dL/dt, dissipation), clearances, :data:`INFO`, and for a team
    (:func:`_team_packed`) the position gradient ∂L/∂(x0, y0, ϑ, θ0..θn), (2, n+4): the true
    one (row 0), the one law (13) reads (row 1), and law (13)'s denominators 1 + G α/U²
    (G + γ with the speed floor γ = ``floor`` > 0, ERRATA E25).

    ``extra_a`` is added to A (12): the robot's share Σ_b A_ab of a team's pair terms, which
    G multiplies as it multiplies the obstacles' (model.team); 0 for one robot."""
    n = lengths.shape[0]
    q = sph_r.shape[0]
    m = rod_r.shape[0]
    ell0, half_len, half_wid, a_h = geom[0], geom[1], geom[2], geom[3]
    v_max, varpi_max, u_max = limits[0], limits[1], limits[2]
    delta, kappa, alpha, beta = gains[0], gains[1], gains[2], gains[3]
    zeta, xi, vsig, mu, h_ee = gains[4], gains[5], gains[6], gains[7], gains[8]
    cs = geom[4]  # the switch distance c
    x0, y0, th, v, w = x[0], x[1], x[2], x[3], x[4]
    theta = x[5 : 6 + n]
    omega = x[6 + n : 7 + 2 * n]
    ch, sh = math.cos(th), math.sin(th)

    # kinematics
    joints, udir, uprime, centers, half_u, half_e = _frame(x, n, lengths, half_len, half_wid,
                                                           a_h)
    hx, hy = ch, sh
    rx, ry = sh, -ch
    # corners: front-right, rear-right, front-left, rear-left
    corners = np.empty((4, 2))
    for k in range(4):
        s_h = 1.0 if k % 2 == 0 else -1.0
        s_r = 1.0 if k < 2 else -1.0
        corners[k, 0] = x0 + s_h * half_len * hx + s_r * half_wid * rx
        corners[k, 1] = y0 + s_h * half_len * hy + s_r * half_wid * ry

    # attraction and the two-step weights
    dx, dy = x0 - e0[0], y0 - e0[1]
    d2 = dx * dx + dy * dy
    ex = joints[n, 0] - ea[0]
    ey = joints[n, 1] - ea[1]
    ez = joints[n, 2] - ea[2]
    E2 = ex * ex + ey * ey + ez * ez
    c2 = cs * cs
    h, k3, dh_dd2, dk3_dd2 = 0.0, 1.0, 0.0, 0.0
    if mode == 2:
        if phase >= 2:
            h, k3 = h_ee, 0.0
    elif d2 <= c2:
        h = (c2 - d2) ** 2
        k3 = 1.0 - h / (c2 * c2)
        dh_dd2 = -2.0 * (c2 - d2)
        dk3_dd2 = -dh_dd2 / (c2 * c2)
    sum_dth2 = 0.0
    for i in range(n + 1):
        sum_dth2 += (theta[i] - theta0[i]) ** 2
    G = 0.5 * d2 + 0.5 * h * E2
    in_domain = True

    # U (6)
    U = np.empty(n + 3)
    U[0] = 0.5 * (v_max * v_max - v * v)
    U[1] = 0.5 * (varpi_max * varpi_max - w * w)
    for i in range(n + 1):
        U[2 + i] = 0.5 * (u_max * u_max - omega[i] * omega[i])
    # S (7)
    S = np.empty(2 * n)
    S[0], S[1] = theta[1], math.pi - theta[1]
    for i in range(2, n + 1):
        rel = abs(theta[i] - theta[i - 1])
        S[i] = rel
        S[i + n - 1] = math.pi - rel

    # closest points (8), (9)
    nb = n + 4
    q_all, m_all = q, m
    sph_r_all, rod_r_all = sph_r, rod_r
    active, bound = np.ones(0, dtype=np.bool_), np.zeros(0)
    near_s, near_r = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if cut > 0.0:  # ERRATA E22: only the obstacles within reach of the cut-off, compacted
        reach = math.sqrt(half_len * half_len + half_wid * half_wid)
        arm = 0.0
        for i in range(n):
            arm += lengths[i]
        reach = max(reach, arm)
        active, bound = _near_obstacles(x0, y0, reach, sph_c, sph_r, rod_a, rod_b, rod_r, cut)
        near_s = np.nonzero(active[:q])[0]
        near_r = np.nonzero(active[q:])[0]
        sph_c, sph_r = sph_c[near_s], sph_r[near_s]
        rod_a, rod_b, rod_r = rod_a[near_r], rod_b[near_r], rod_r[near_r]
        q, m = near_s.shape[0], near_r.shape[0]
    body_p, obst_p, dist = _closest_points(joints, centers, half_u, half_e, lengths, sph_c,
                                           rod_a, rod_b)
    radii = np.empty(q + m)
    radii[:q] = sph_r
    radii[q:] = rod_r
    WR = np.empty((nb, q + m))
    for b in range(nb):
        for j in range(q + m):
            WR[b, j] = 0.5 * (dist[b, j] ** 2 - radii[j] ** 2)

    # B (10), H (11)
    B = np.empty((n, 6))
    for i in range(n):
        p = joints[i + 1]
        B[i, 0], B[i, 1] = p[0] + eta[0], eta[0] - p[0]
        B[i, 2], B[i, 3] = p[1] + eta[1], eta[1] - p[1]
        B[i, 4], B[i, 5] = p[2], eta[2] - p[2]
    H = np.empty((4, 4))
    for k in range(4):
        H[k, 0], H[k, 1] = corners[k, 0] + eta[0], eta[0] - corners[k, 0]
        H[k, 2], H[k, 3] = corners[k, 1] + eta[1], eta[1] - corners[k, 1]
    n_corners = 4 if bound_all else 2

    # A, L and the domain
    A = 0.0
    mins = np.full(6, np.inf)
    for i in range(n + 3):
        A += alpha / U[i]
        mins[0] = min(mins[0], U[i])
    for i in range(2 * n):
        A += beta / S[i]
        mins[1] = min(mins[1], S[i])
    for b in range(nb):
        for j in range(q + m):
            gain = zeta if j < q else xi
            if cut > 0.0:
                A += gain * _cutoff(dist[b, j] - radii[j], cut)[0] / WR[b, j]
            else:
                A += gain / WR[b, j]
            if j < q:
                mins[2] = min(mins[2], WR[b, j])
            else:
                mins[3] = min(mins[3], WR[b, j])
    for i in range(n):
        for r in range(6):
            A += vsig / B[i, r]
            mins[4] = min(mins[4], B[i, r])
    min_h_bounded = np.inf
    for k in range(4):
        for r in range(4):
            if k < n_corners:
                A += mu / H[k, r]
                min_h_bounded = min(min_h_bounded, H[k, r])
            mins[5] = min(mins[5], H[k, r])
    A += extra_a  # a team's pair terms (model.team); + 0.0 leaves A as it is
    if cut > 0.0:  # the obstacles out of range: W and R at the bound on their distance
        for j in range(q_all + m_all):
            if not active[j]:
                r = sph_r_all[j] if j < q_all else rod_r_all[j - q_all]
                family = 2 if j < q_all else 3
                mins[family] = min(mins[family], 0.5 * (bound[j] ** 2 - r * r))
    for k in range(6):
        if not mins[k] > 0.0:
            in_domain = False
    sum_w2 = 0.0
    for i in range(n + 1):
        sum_w2 += omega[i] * omega[i]
    L = (0.5 * d2 + 0.5 * (v * v + w * w) + 0.5 * h * E2 + 0.5 * sum_w2
         + 0.5 * kappa * k3 * sum_dth2 + G * A)
    speed_g = G
    if floor > 0.0:  # ERRATA E25: γ α Σ (1/U − 1/U(rest)), and the barriers weigh G + γ
        F = 0.0
        for i in range(n + 3):  # U(rest) = ½ limit², with no array per evaluation
            limit = v_max if i == 0 else (varpi_max if i == 1 else u_max)
            F += 1.0 / U[i] - 1.0 / (0.5 * limit * limit)
        L += floor * alpha * F
        speed_g = G + floor

    # gradient wrt (x0, y0, ϑ, θ0..θn): point forces through the Jacobians
    qg = np.zeros(n + 4)
    link_f = np.zeros((n, 3))
    own = np.zeros((n, 3))
    torque_plat = 0.0
    torque_arm = 0.0
    fx, fy = 0.0, 0.0
    for b in range(nb):
        for j in range(q + m):
            gain = zeta if j < q else xi
            if cut > 0.0:  # ∇(χ/W) = (χ'/(W d) − χ/W²)(p − o), ERRATA E22
                chi, dchi = _cutoff(dist[b, j] - radii[j], cut)
                if chi == 0.0:
                    continue
                term = -chi / (WR[b, j] * WR[b, j])
                if dchi != 0.0:  # in the band only, where d > r > 0 (a body on a rod's axis
                    # has d = 0 near contact, where χ' = 0)
                    term += dchi / (WR[b, j] * dist[b, j])
                wgt = gain * G * term
            else:
                wgt = -gain * G / (WR[b, j] * WR[b, j])
            g0 = wgt * (body_p[b, j, 0] - obst_p[b, j, 0])
            g1 = wgt * (body_p[b, j, 1] - obst_p[b, j, 1])
            g2 = wgt * (body_p[b, j, 2] - obst_p[b, j, 2])
            fx += g0
            fy += g1
            tq = (body_p[b, j, 1] - y0) * g0 - (body_p[b, j, 0] - x0) * g1
            if b < 4:
                torque_plat += tq
            else:
                i = b - 4
                torque_arm += tq
                lam = 0.0
                for kk in range(3):
                    lam += (body_p[b, j, kk] - joints[i, kk]) * udir[i, kk]
                lam /= lengths[i]
                link_f[i, 0] += g0
                link_f[i, 1] += g1
                link_f[i, 2] += g2
                own[i, 0] += lam * g0
                own[i, 1] += lam * g1
                own[i, 2] += lam * g2
    # link ends: B, and (1 + A) h e_E at the end-effector
    for i in range(n):
        g0 = -vsig * G * (1.0 / B[i, 0] ** 2 - 1.0 / B[i, 1] ** 2)
        g1 = -vsig * G * (1.0 / B[i, 2] ** 2 - 1.0 / B[i, 3] ** 2)
        g2 = -vsig * G * (1.0 / B[i, 4] ** 2 - 1.0 / B[i, 5] ** 2)
        if i == n - 1:
            g0 += (1.0 + A) * h * ex
            g1 += (1.0 + A) * h * ey
            g2 += (1.0 + A) * h * ez
        fx += g0
        fy += g1
        torque_arm += (joints[i + 1, 1] - y0) * g0 - (joints[i + 1, 0] - x0) * g1
        link_f[i, 0] += g0
        link_f[i, 1] += g1
        link_f[i, 2] += g2
        own[i, 0] += g0
        own[i, 1] += g1
        own[i, 2] += g2
    # corners
    for k in range(n_corners):
        g0 = -mu * G * (1.0 / H[k, 0] ** 2 - 1.0 / H[k, 1] ** 2)
        g1 = -mu * G * (1.0 / H[k, 2] ** 2 - 1.0 / H[k, 3] ** 2)
        fx += g0
        fy += g1
        torque_plat += (corners[k, 1] - y0) * g0 - (corners[k, 0] - x0) * g1
    qg[0] = fx + (1.0 + A) * dx
    qg[1] = fy + (1.0 + A) * dy
    qg[2] = -torque_plat - torque_arm
    qg[3] = -torque_arm
    _joint_levers(qg, n, lengths, uprime, link_f, own)
    for i in range(n + 1):
        qg[3 + i] += kappa * k3 * (theta[i] - theta0[i])
    qg[4] += beta * G * (1.0 / S[1] ** 2 - 1.0 / S[0] ** 2)
    for i in range(2, n + 1):
        sg = 1.0 if theta[i] - theta[i - 1] > 0 else (-1.0 if theta[i] - theta[i - 1] < 0 else 0.0)
        kr = beta * G * sg * (1.0 / S[i + n - 1] ** 2 - 1.0 / S[i] ** 2)
        qg[3 + i] += kr
        qg[2 + i] -= kr
    gh0, gh1 = 0.0, 0.0
    if dh_dd2 != 0.0:
        dL_dd2 = 0.5 * E2 * (1.0 + A) * dh_dd2 + 0.5 * kappa * sum_dth2 * dk3_dd2
        gh0, gh1 = dL_dd2 * 2.0 * dx, dL_dd2 * 2.0 * dy
    # the true gradient (position part) and the law's
    gx, gy = qg[0] + gh0, qg[1] + gh1
    lx, ly = gx, gy
    if mode == 1:
        lx, ly = qg[0], qg[1]

    # law (13) and dL/dt = ∇L · f(x, u)
    den = np.empty(n + 3)
    for i in range(n + 3):
        den[i] = 1.0 + speed_g * alpha / (U[i] * U[i])
    control, rate = _law_and_rate(x, n, gx, gy, lx, ly, qg, den, delta, 0.5 * ell0)
    dissipation = -delta * (v * v + w * w + sum_w2)
    grads = np.empty((2, n + 4))
    grads[0, :] = qg
    grads[1, :] = qg
    grads[0, 0], grads[0, 1], grads[1, 0], grads[1, 1] = gx, gy, lx, ly

    clearance = np.empty(q + m)
    for j in range(q + m):
        best = np.inf
        for b in range(nb):
            best = min(best, dist[b, j] - radii[j])
        clearance[j] = best
    if cut > 0.0:  # in the scenario's order; out of range: the bound, at least the range
        compact = clearance
        clearance = np.empty(q_all + m_all)
        for j in range(q_all):
            clearance[j] = bound[j] - sph_r_all[j]
        for j in range(m_all):
            clearance[q_all + j] = bound[q_all + j] - rod_r_all[j]
        for k in range(q):
            clearance[near_s[k]] = compact[k]
        for k in range(m):
            clearance[q_all + near_r[k]] = compact[q + k]

    lyap = np.empty(3)
    lyap[0], lyap[1], lyap[2] = L, rate, dissipation
    info = np.empty(12)
    info[0] = math.sqrt(d2)
    info[1] = math.sqrt(E2)
    info[2] = G
    info[3] = h
    for k in range(6):
        info[4 + k] = mins[k]
    info[10] = 1.0 if in_domain else 0.0
    info[11] = min_h_bounded  # the corners L bounds (ERRATA E5); min_H covers all four
    return control, lyap, clearance, info, grads, den


@_compiled()
def _unpacked_kernel(x, phase, packed, extra_a):
    """:func:`_kernel` with its parameters packed in one array (:class:`FastParameters`)."""
    mode = int(packed[0])
    n, q, m = int(packed[1]), int(packed[2]), int(packed[3])
    bound_all = packed[4] != 0.0
    k = 5
    geom = packed[k : k + 5]
    k += 5
    lengths = packed[k : k + n]
    k += n
    limits = packed[k : k + 3]
    k += 3
    theta0 = packed[k : k + n + 1]
    k += n + 1
    e0 = packed[k : k + 2]
    k += 2
    ea = packed[k : k + 3]
    k += 3
    eta = packed[k : k + 3]
    k += 3
    sph_c = np.ascontiguousarray(packed[k : k + 3 * q]).reshape((q, 3))
    k += 3 * q
    sph_r = packed[k : k + q]
    k += q
    rod_a = np.ascontiguousarray(packed[k : k + 3 * m]).reshape((m, 3))
    k += 3 * m
    rod_b = np.ascontiguousarray(packed[k : k + 3 * m]).reshape((m, 3))
    k += 3 * m
    rod_r = packed[k : k + m]
    k += m
    gains = packed[k : k + 9]
    cut, floor = packed[k + 9], packed[k + 10]
    return _kernel(x, phase, mode, geom, lengths, limits, theta0, e0, ea, eta, bound_all,
                   sph_c, sph_r, rod_a, rod_b, rod_r, gains, cut, floor, extra_a)


@_compiled()
def _kernel_packed(x, phase, packed):
    """:func:`_kernel` with its parameters packed in one array (:class:`FastParameters`) and
    its results in one array: one array to unbox and one to box per call instead of fifteen
    and five; the same arithmetic, the same numbers."""
    control, lyap, clearance, info, _, _ = _unpacked_kernel(x, phase, packed, 0.0)
    # one array to box on the way back, too: control | lyap | clearance | info
    out = np.empty(control.size + 3 + clearance.size + info.size)
    out[: control.size] = control
    k = control.size
    out[k : k + 3] = lyap
    out[k + 3 : k + 3 + clearance.size] = clearance
    out[k + 3 + clearance.size :] = info
    return out


# ---- a team's law (model.team): every robot's kernel and the pair terms between robots ----


@_compiled(inline="always")
def _footprint_edge(f, k):
    """Edge k of a footprint f (centre, half-extents u, e): its start and direction in the
    plane, in :func:`_segment_rectangle_s`'s order of edges."""
    s = -1.0 if k < 3 else 1.0
    e = -1.0 if k != 1 else 1.0
    ds = 2.0 if k < 2 else 0.0
    de = 0.0 if k < 2 else 2.0
    return (f[0, 0] + s * f[1, 0] + e * f[2, 0], f[0, 1] + s * f[1, 1] + e * f[2, 1],
            ds * f[1, 0] + de * f[2, 0], ds * f[1, 1] + de * f[2, 1])


@_compiled()
def _footprints_closest(fa, fb, pa, pb):
    """The closest points of two footprints on the ground (each (3, 3): centre, half-extent
    vectors u and e, z = 0) into pa, pb: the 4 × 4 edge pairs, then a centre inside the other
    rectangle, the first of equally near ones (``geometry.closest_points_coplanar_rectangles``).
    """
    best = np.inf
    for k in range(4):
        g0, g1, h0, h1 = _footprint_edge(fa, k)
        for j in range(4):
            k0, k1, m0, m1 = _footprint_edge(fb, j)
            s, t = _segment_segment_s(g0 - k0, g1 - k1, 0.0, h0, h1, 0.0, m0, m1, 0.0)
            q0, q1 = g0 + s * h0, g1 + s * h1
            r0, r1 = k0 + t * m0, k1 + t * m1
            dist2 = (q0 - r0) ** 2 + (q1 - r1) ** 2
            if dist2 < best:
                best = dist2
                pa[0], pa[1], pb[0], pb[1] = q0, q1, r0, r1
    pa[2] = pb[2] = 0.0
    for which in range(2):  # the centre of b inside a, then the centre of a inside b
        f, g = (fa, fb) if which == 0 else (fb, fa)
        w0, w1 = g[0, 0] - f[0, 0], g[0, 1] - f[0, 1]
        uu = f[1, 0] * f[1, 0] + f[1, 1] * f[1, 1]
        ee = f[2, 0] * f[2, 0] + f[2, 1] * f[2, 1]
        if (0.0 < best and abs(w0 * f[1, 0] + w1 * f[1, 1]) <= uu
                and abs(w0 * f[2, 0] + w1 * f[2, 1]) <= ee):
            best = 0.0
            pa[0], pa[1], pb[0], pb[1] = g[0, 0], g[0, 1], g[0, 0], g[0, 1]


@_compiled(inline="always")
def _add_point_force(acc, link_f, own, link, p, g, x0, y0, joints, udir, lengths):
    """Adds the force g (3,) at the point p (3,) of a robot's body — its platform (link −1)
    or link ``link`` — to its accumulators, as :func:`_kernel`'s loop does: acc = (fx, fy,
    the platform's torque, the arm's), and per link its force and moment λ g."""
    acc[0] += g[0]
    acc[1] += g[1]
    tq = (p[1] - y0) * g[0] - (p[0] - x0) * g[1]
    if link < 0:
        acc[2] += tq
        return
    acc[3] += tq
    lam = 0.0
    for k in range(3):
        lam += (p[k] - joints[link, k]) * udir[link, k]
    lam /= lengths[link]
    for k in range(3):
        link_f[link, k] += g[k]
        own[link, k] += lam * g[k]


@_compiled(inline="always")
def _link_face(joints, i, centers, half_u, half_e, sd, on_link, on_face):
    """The closest points of link i (between ``joints[i]`` and ``joints[i + 1]``) and side
    face ``sd`` (:func:`_frame`'s) into on_link and on_face."""
    _, s0, s1, s2, q0, q1, q2 = _segment_rectangle_s(
        joints[i, 0], joints[i, 1], joints[i, 2], joints[i + 1, 0], joints[i + 1, 1],
        joints[i + 1, 2], centers[sd, 0], centers[sd, 1], centers[sd, 2], half_u[sd, 0],
        half_u[sd, 1], half_u[sd, 2], half_e[sd, 0], half_e[sd, 1], half_e[sd, 2])
    on_link[0], on_link[1], on_link[2] = s0, s1, s2
    on_face[0], on_face[1], on_face[2] = q0, q1, q2


@_compiled()
def _pair_gradients(a_frame, b_frame, foot_a, foot_b, radii, gain, cut, grad_a, grad_b):
    """The terms between two robots' bodies (``model.team``): returns (A_ab, the smallest
    d − r, Q's minimum per kind (4,)) and writes ∂A_ab/∂(x0, y0, ϑ, θ0..θn) of each robot
    into grad_a, grad_b. A frame is (x, n, lengths, joints, udir, uprime, centres, half_u,
    half_e) of :func:`_frame`."""
    xa, na, la_, ja, ua, upa, ca, hua, hea = a_frame
    xb, nb, lb_, jb, ub, upb, cb, hub, heb = b_frame
    count = 1 + 4 * nb + 4 * na + na * nb
    pa = np.empty((count, 3))
    pb = np.empty((count, 3))
    kind = np.empty(count, dtype=np.int64)
    link_a = np.full(count, -1, dtype=np.int64)
    link_b = np.full(count, -1, dtype=np.int64)
    _footprints_closest(foot_a, foot_b, pa[0], pb[0])
    kind[0] = 0
    r = 1
    for sd in range(4):  # a's side faces against b's links
        for j in range(nb):
            _link_face(jb, j, ca, hua, hea, sd, pb[r], pa[r])
            kind[r], link_b[r] = 1, j
            r += 1
    for i in range(na):  # a's links against b's side faces
        for sd in range(4):
            _link_face(ja, i, cb, hub, heb, sd, pa[r], pb[r])
            kind[r], link_a[r] = 2, i
            r += 1
    for i in range(na):  # link against link
        d0, d1, d2 = ja[i + 1, 0] - ja[i, 0], ja[i + 1, 1] - ja[i, 1], ja[i + 1, 2] - ja[i, 2]
        for j in range(nb):
            e0 = jb[j + 1, 0] - jb[j, 0]
            e1 = jb[j + 1, 1] - jb[j, 1]
            e2 = jb[j + 1, 2] - jb[j, 2]
            s, t = _segment_segment_s(ja[i, 0] - jb[j, 0], ja[i, 1] - jb[j, 1],
                                      ja[i, 2] - jb[j, 2], d0, d1, d2, e0, e1, e2)
            pa[r, 0], pa[r, 1], pa[r, 2] = ja[i, 0] + s * d0, ja[i, 1] + s * d1, ja[i, 2] + s * d2
            pb[r, 0], pb[r, 1], pb[r, 2] = jb[j, 0] + t * e0, jb[j, 1] + t * e1, jb[j, 2] + t * e2
            kind[r], link_a[r], link_b[r] = 3, i, j
            r += 1
    A, clearance = 0.0, np.inf
    q_min = np.full(4, np.inf)
    acc_a, acc_b = np.zeros(4), np.zeros(4)
    force_a, moment_a = np.zeros((na, 3)), np.zeros((na, 3))
    force_b, moment_b = np.zeros((nb, 3)), np.zeros((nb, 3))
    g = np.empty(3)
    minus_g = np.empty(3)
    for r in range(count):
        rad = radii[kind[r]]
        d = math.sqrt((pa[r, 0] - pb[r, 0]) ** 2 + (pa[r, 1] - pb[r, 1]) ** 2
                      + (pa[r, 2] - pb[r, 2]) ** 2)
        Q = 0.5 * (d * d - rad * rad)
        q_min[kind[r]] = min(q_min[kind[r]], Q)
        clearance = min(clearance, d - rad)
        if cut > 0.0:  # ERRATA E22, as the obstacles' terms
            chi, dchi = _cutoff(d - rad, cut)
            if chi == 0.0:
                continue
            A += gain * chi / Q
            k = -chi / (Q * Q)
            if dchi != 0.0:
                k += dchi / (Q * d)
            k *= gain
        else:
            A += gain / Q
            k = -gain / (Q * Q)
        for c in range(3):  # ∇_a = k (p_a − p_b), ∇_b = k (p_b − p_a)
            g[c] = k * (pa[r, c] - pb[r, c])
            minus_g[c] = -g[c]
        _add_point_force(acc_a, force_a, moment_a, link_a[r], pa[r], g, xa[0], xa[1], ja, ua,
                         la_)
        _add_point_force(acc_b, force_b, moment_b, link_b[r], pb[r], minus_g, xb[0], xb[1],
                         jb, ub, lb_)
    for grad, acc, n, lengths, up, force, moment in (
            (grad_a, acc_a, na, la_, upa, force_a, moment_a),
            (grad_b, acc_b, nb, lb_, upb, force_b, moment_b)):
        grad[0], grad[1] = acc[0], acc[1]
        grad[2] = -acc[2] - acc[3]
        grad[3] = -acc[3]
        _joint_levers(grad, n, lengths, up, force, moment)
    return A, clearance, q_min


@_compiled()
def _robot_frame(x, p):
    """(x, n, lengths, joints, udir, uprime, centres, half_u, half_e) of a robot with packed
    parameters p (:class:`FastParameters`), and its footprint (3, 3)."""
    n = int(p[1])
    half_len, half_wid, a_h = p[6], p[7], p[8]
    lengths = p[10 : 10 + n]
    joints, udir, uprime, centers, half_u, half_e = _frame(x, n, lengths, half_len, half_wid,
                                                           a_h)
    foot = np.zeros((3, 3))
    ch, sh = math.cos(x[2]), math.sin(x[2])
    foot[0, 0], foot[0, 1] = x[0], x[1]
    foot[1, 0], foot[1, 1] = half_len * ch, half_len * sh
    foot[2, 0], foot[2, 1] = half_wid * sh, -half_wid * ch
    return (x, n, lengths, joints, udir, uprime, centers, half_u, half_e), foot


@_compiled()
def _team_packed(xs, phases, packed, layout, pair):
    """The team's L, gradients and law (13) (``model.team``) in one array.

    ``xs`` and ``packed`` are the robots' states and :class:`FastParameters` packs end to end;
    ``layout`` = (K, the K+1 offsets of the states in xs, the K+1 of the packs in packed);
    ``pair`` = (ξ_p, r_p, r_l, barrier range). Returns, robot by robot, its control (n+3),
    (L_a + G_a Σ_b A_ab, its share of dL_team/dt, its dissipation, in its own domain, G_a),
    ∂L_team/∂(x0, y0, ϑ, θ0..θn) (n+4) and the gradient law (13) reads (n+4); then per pair
    a < b, (A_ab, the smallest d − r, Q's minimum per kind (4)).
    """
    K = layout[0]
    xo = layout[1 : K + 2]
    po = layout[K + 2 : 2 * K + 3]
    gain, r_p, r_l, cut = pair[0], pair[1], pair[2], pair[3]
    radii = np.array([2.0 * r_p, r_p + r_l, r_p + r_l, 2.0 * r_l])
    frames = []
    feet = []
    ns = np.empty(K, dtype=np.int64)
    for k in range(K):
        frame, foot = _robot_frame(xs[xo[k] : xo[k + 1]], packed[po[k] : po[k + 1]])
        frames.append(frame)
        feet.append(foot)
        ns[k] = frame[1]
    nmax = ns.max()
    pairs = K * (K - 1) // 2
    pair_out = np.empty((pairs, 6))
    pair_grads = np.zeros((pairs, 2, nmax + 4))
    extra = np.zeros(K)
    ip = 0
    for a in range(K):
        for b in range(a + 1, K):
            A, clearance, q_min = _pair_gradients(frames[a], frames[b], feet[a], feet[b], radii,
                                                  gain, cut, pair_grads[ip, 0], pair_grads[ip, 1])
            pair_out[ip, 0], pair_out[ip, 1] = A, clearance
            pair_out[ip, 2:] = q_min
            extra[a] += A
            extra[b] += A
            ip += 1
    # every robot's own terms, its share of the pairs' A multiplying its G
    G = np.empty(K)
    grads = np.zeros((K, 2, nmax + 4))
    dens = np.zeros((K, nmax + 3))
    lyaps = np.empty((K, 3))
    inside = np.empty(K)
    for k in range(K):
        n = ns[k]
        _, lyap, _, info, grad, den = _unpacked_kernel(xs[xo[k] : xo[k + 1]], phases[k],
                                                       packed[po[k] : po[k + 1]], extra[k])
        G[k] = info[2]
        grads[k, :, : n + 4] = grad
        dens[k, : n + 3] = den
        lyaps[k] = lyap
        inside[k] = info[10]
    # the pairs' forces, weighted by G_a + G_b (they hold no h_c gradient: both rows alike)
    ip = 0
    for a in range(K):
        for b in range(a + 1, K):
            w = G[a] + G[b]
            for side, k in ((0, a), (1, b)):
                for c in range(ns[k] + 4):
                    grads[k, 0, c] += w * pair_grads[ip, side, c]
                    grads[k, 1, c] += w * pair_grads[ip, side, c]
            ip += 1
    size = 0
    for k in range(K):
        size += 3 * ns[k] + 16
    out = np.empty(size + 6 * pairs)
    o = 0
    for k in range(K):
        n = ns[k]
        p = packed[po[k] : po[k + 1]]
        q, m = int(p[2]), int(p[3])
        delta = p[22 + 2 * n + 4 * q + 7 * m]  # gains[0], δ (FastParameters' order)
        tg, lg = grads[k, 0, : n + 4], grads[k, 1, : n + 4]
        control, rate = _law_and_rate(xs[xo[k] : xo[k + 1]], n, tg[0], tg[1], lg[0], lg[1], tg,
                                      dens[k, : n + 3], delta, 0.5 * p[5])
        out[o : o + n + 3] = control
        o += n + 3
        out[o], out[o + 1], out[o + 2], out[o + 3], out[o + 4] = (lyaps[k, 0], rate, lyaps[k, 2],
                                                                  inside[k], G[k])
        o += 5
        out[o : o + n + 4] = tg
        out[o + n + 4 : o + 2 * n + 8] = lg
        o += 2 * n + 8
    out[o:] = pair_out.ravel()
    return out


@_compiled()
def _dynamics(x, u, half):
    """ẋ = f(x, u), system (3), for the double plant: :func:`kinematics.dynamics` (the
    reference, for every scalar type) in scalar code. ``half`` is ℓ0/2 [ft]."""
    size = x.shape[0]
    n = (size - 7) // 2
    xdot = np.empty(size)
    c, s = math.cos(x[2]), math.sin(x[2])
    xdot[0] = x[3] * c - half * x[4] * s
    xdot[1] = x[3] * s + half * x[4] * c
    xdot[2] = x[4]
    xdot[3] = u[0]
    xdot[4] = u[1]
    for i in range(n + 1):
        xdot[5 + i] = x[6 + n + i]
        xdot[6 + n + i] = u[2 + i]
    return xdot


class FastParameters:
    """The arrays the kernel takes, built once from :class:`potentials.LbcsParameters`."""

    def __init__(self, P):
        r = P.robot
        self.args = (
            MODES[P.two_step],
            np.array([r.axle_distance, r.half_length, r.half_width, r.base_height,
                      P.switch_distance]),
            np.asarray(r.link_lengths, dtype=float),
            np.array([P.v_max, P.varpi_max, P.u_max]),
            np.asarray(P.theta_initial, dtype=float),
            np.asarray(P.pseudo_target, dtype=float),
            np.asarray(P.target, dtype=float),
            np.asarray(P.eta, dtype=float),
            bool(P.bound_all_corners),
            np.ascontiguousarray(P.sphere_centers, dtype=float).reshape(-1, 3),
            np.asarray(P.sphere_radii, dtype=float),
            np.ascontiguousarray(P.rod_starts, dtype=float).reshape(-1, 3),
            np.ascontiguousarray(P.rod_ends, dtype=float).reshape(-1, 3),
            np.asarray(P.rod_radii, dtype=float),
            np.array([P.convergence, P.angle_restoring, P.velocity_limits, P.joint_limits,
                      P.sphere_avoidance, P.rod_avoidance, P.arm_workspace,
                      P.platform_workspace, P.end_effector_attraction]),
            float(getattr(P, "barrier_range", 0.0)),
            float(getattr(P, "speed_floor", 0.0)),
        )
        (mode, geom, lengths, *rest, bound_all, sph_c, sph_r, rod_a, rod_b, rod_r, gains,
         cut, floor) = self.args
        #: the same, packed for :func:`_kernel_packed`
        self.packed = np.concatenate([
            [mode, len(lengths), len(sph_r), len(rod_r), float(bound_all)], geom, lengths,
            *rest, sph_c.ravel(), sph_r, rod_a.ravel(), rod_b.ravel(), rod_r, gains, [cut, floor],
        ]).astype(float)
        #: where the packed result splits: (n + 3, n + 6 + q + m)
        self.sizes = (len(lengths) + 3, len(lengths) + 6 + len(sph_r) + len(rod_r))


def evaluate_fast(x, fast: FastParameters, phase: int = 1):
    """(control, (L, dL/dt, dissipation), clearance, info) at x; ``info`` as :data:`INFO`:
    read-only views of :func:`evaluate_packed`'s array."""
    out = evaluate_packed(x, fast, phase)
    c, k = fast.sizes
    return out[:c], out[c : c + 3], out[c + 3 : k], out[k:]


class KernelEvaluation(LawEvaluation):
    """A :class:`potentials.LawEvaluation` over the kernel's packed result (control | L,
    dL/dt, dissipation | clearance | :data:`INFO`): ``control`` a view of it, every other
    field decoded when read. The plant's derivative reads the control only, the run's monitor
    a few fields once per step."""

    __slots__ = ("_c", "_k", "_out")

    def __init__(self, out, sizes):
        """``out``: :func:`evaluate_packed`'s read-only array; ``sizes``: FastParameters.sizes."""
        self._c, self._k = sizes
        self._out = out
        self.control = out[: self._c]

    @property
    def lyapunov(self):
        return self._out[self._c]

    @property
    def lyapunov_rate(self):
        return self._out[self._c + 1]

    @property
    def dissipation(self):
        return self._out[self._c + 2]

    @property
    def clearance(self):
        return self._out[self._c + 3 : self._k]

    @property
    def pseudo_target_distance(self):
        return self._out[self._k]

    @property
    def end_effector_error(self):
        return self._out[self._k + 1]

    @property
    def in_domain(self):
        return bool(self._out[self._k + 10]) and math.isfinite(self._out[self._c])

    @property
    def min_joint_margin(self):
        return self._out[self._k + 5]

    @property
    def min_workspace_margin(self):
        return min(self._out[self._k + 8], self._out[self._k + 9])

    @property
    def barrier_margins(self):
        return self._out[self._k + _BARRIER_INFO]


def evaluate_packed(x, fast: FastParameters, phase: int = 1) -> np.ndarray:
    """The kernel's packed result at x (control | L, dL/dt, dissipation | clearance |
    :data:`INFO`), read-only: a memo shares it between the contexts whose state it is. The
    control is its first ``fast.sizes[0]`` entries."""
    out = (_entry or _resolve())(np.ascontiguousarray(x, dtype=float), int(phase), fast.packed)
    out.flags.writeable = False
    return out


def FastEvaluation(x, fast: FastParameters, phase: int = 1) -> KernelEvaluation:
    """The kernel's results at x as a :class:`potentials.LawEvaluation` (a
    :class:`KernelEvaluation`), the type the controller's outputs and the run's monitor read,
    with or without the kernel."""
    return KernelEvaluation(evaluate_packed(x, fast, phase), fast.sizes)


def team_function():
    """The compiled team's law, :func:`_team_packed` on contiguous arrays (``model.team``'s
    fast path), from the kernel's module."""
    if _team_entry is None:
        _resolve()
    return _team_entry


def dynamics_function():
    """The compiled ẋ = f(x, u) of system (3), ``f(x, u, ℓ0/2)`` on contiguous float arrays:
    :func:`kinematics.dynamics` (the reference) in scalar code, from the kernel's module."""
    if _dynamics_entry is None:
        _resolve()
    return _dynamics_entry


# ---- the compiled entry point: ahead-of-time module, numba's JIT, or none -------------------
#
# Loading a numba function from its cache costs about 0.5 s in a fresh process although
# nothing is compiled: numba's first dispatch imports its whole CPU target (NumPy support,
# linalg and with it scipy.linalg) and its typing registries, and importing numba is 0.4 s
# more. So :func:`_kernel_packed` is also compiled ahead of time (numba.pycc) into a small
# extension module in a cache folder, once per source and numba version; importing that is a
# few milliseconds and needs no numba. The same LLVM compiles the same typed code, and the
# tests hold the two to each other bit for bit.
#
# Building that module is numba's compilation of the kernel, then pycc's of the module and a C
# compiler's link, in a child process: about a quarter more CPU time than the JIT's alone (the
# CHANGELOG has the numbers). A first run therefore does not wait for it: it compiles the JIT,
# which fills numba's cache, and leaves the module to a background process that starts there.

#: Which implementation :func:`evaluate_fast` uses: ``LBCS_KERNEL=aot`` (default: the
#: ahead-of-time module, built on first use, else numba's JIT), ``jit`` or ``reference``.
KERNEL_ENV = "LBCS_KERNEL"

#: The kernel's notes at INFO: the build about to start, a JIT fallback. Silent for a library
#: user without a handler (Python shows WARNING and above); the command line prints them.
log = logging.getLogger(__name__)

#: The note logged just before the kernel is compiled; never when a compiled one loads.
BUILD_NOTE = "building the compiled kernel once (about 20 s); later runs start at once"

_SIGNATURE = "f8[::1](f8[::1], i8, f8[::1])"
_DYNAMICS_SIGNATURE = "f8[::1](f8[::1], f8[::1], f8)"
_TEAM_SIGNATURE = "f8[::1](f8[::1], i8[::1], f8[::1], i8[::1], f8[::1])"

_entry = None  # the resolved compiled function
_dynamics_entry = None  # the compiled system (3), from the same module
_team_entry = None  # the compiled team's law (:func:`_team_packed`), from the same module
BACKEND = None  # "aot" or "jit" once resolved
_builder = None  # the background process building the ahead-of-time module, once started


def _numba_spec():
    import importlib.util

    try:
        return importlib.util.find_spec("numba")
    except (ImportError, ValueError):  # pragma: no cover
        return None


def _pycc_missing() -> str:
    """Why numba.pycc cannot build here ("" if it can): numba is retiring it. Imports numba
    (0.4 s), so only asked before a build."""
    import importlib.util

    try:
        if importlib.util.find_spec("numba.pycc") is not None:
            return ""
    except (ImportError, ValueError):
        pass
    return "numba.pycc is not available"


def _choice() -> str:
    choice = os.environ.get(KERNEL_ENV, "aot").strip().lower() or "aot"
    if choice not in ("aot", "jit", "reference"):
        raise ValueError(f"{KERNEL_ENV} must be aot, jit or reference, got {choice!r}")
    return choice


def _aot_location():
    """(folder, module name) of the ahead-of-time module for this source, numba and Python."""
    import hashlib
    import importlib.metadata
    import platform
    import sys
    from pathlib import Path

    here = Path(__file__).resolve()
    try:
        numba_version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        numba_version = "none"
    key = hashlib.sha1(here.read_bytes())
    key.update(f"{numba_version} {sys.version} {platform.machine()}".encode())
    name = f"_lbcs_kernel_{key.hexdigest()[:12]}"
    folder = here.parent / "__pycache__"
    if not os.access(folder if folder.exists() else here.parent, os.W_OK):
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        folder = Path(base) / "lbcs_drake"
    return folder, name


def _find_aot(folder, name):
    import importlib.machinery

    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / (name + suffix)
        if path.exists():
            return path
    return None


def _import_aot(path, name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.kernel, module.dynamics, module.team


def _failed(folder, name):
    """The file where a background build left the reason it failed (the module is then not
    tried again for this source; :func:`ensure_compiled` does)."""
    return folder / f"{name}.failed"


def _lock(folder):
    """The builders' lock file, opened (one builder at a time: sweep workers start together)."""
    folder.mkdir(parents=True, exist_ok=True)
    return open(folder / "_lbcs_kernel.lock", "w")


def _builder_command(function: str, folder, name):
    """(argv, env) of a child process running ``function(folder, name)`` of this module."""
    import sys
    from pathlib import Path

    env = dict(os.environ, **{KERNEL_ENV: "jit"})
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_root, env.get("PYTHONPATH")]))
    code = f"from lbcs_drake.model.kernel import {function}; {function}({str(folder)!r}, {name!r})"
    return [sys.executable, "-c", code], env


def _build_aot_locked(folder, name):
    """Builds the module in a child process and waits; returns its path, or None with the
    reason warned."""
    import fcntl
    import subprocess
    import warnings

    with _lock(folder) as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        path = _find_aot(folder, name)
        if path is not None:  # another process built it meanwhile
            return path
        log.info(BUILD_NOTE)
        argv, env = _builder_command("build_aot", folder, name)
        try:
            done = subprocess.run(argv, check=False, env=env, capture_output=True, text=True,
                                  timeout=900)
        except (OSError, subprocess.TimeoutExpired) as error:
            warnings.warn(f"the kernel was not compiled ahead of time ({error}); using numba's "
                          "JIT", RuntimeWarning, stacklevel=4)
            return None
        if done.returncode != 0:
            reason = (done.stderr.strip().splitlines() or ["unknown error"])[-1]
            warnings.warn(f"the kernel was not compiled ahead of time ({reason}); using "
                          "numba's JIT", RuntimeWarning, stacklevel=4)
            return None
        _failed(folder, name).unlink(missing_ok=True)
        return _find_aot(folder, name)


def _start_background_build(folder, name) -> str:
    """Starts building the module for the next runs in a detached child at low priority;
    returns why not ("" when started, or under way in another process)."""
    import fcntl
    import subprocess

    global _builder
    with _lock(folder) as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return ""  # a builder holds it: the module is under way
    argv, env = _builder_command("_build_detached", folder, name)
    try:
        _builder = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True)  # outlives a short run, and Ctrl-C
    except OSError as error:
        return str(error)
    return ""


def _build_detached(folder, name) -> None:
    """The background builder: under the lock, at low priority, builds the module unless it
    is there, or leaves the reason it could not in :func:`_failed`'s file."""
    import fcntl
    from pathlib import Path

    folder = Path(folder)
    os.nice(10)  # the run that started it goes on beside it
    with _lock(folder) as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _find_aot(folder, name) is not None:
            return
        try:
            build_aot(folder, name)
        except Exception as error:  # noqa: BLE001 -- whatever it was, the runs use the JIT
            _failed(folder, name).write_text(f"{type(error).__name__}: {error}\n")


def build_aot(folder, name) -> None:
    """Compiles :func:`_kernel_packed` ahead of time into ``folder/name<suffix>`` (numba.pycc),
    written to a temporary name and renamed into place."""
    import shutil
    import tempfile
    import warnings
    from pathlib import Path

    folder = Path(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
        from numba.pycc import CC

        _jit()
        staging = Path(tempfile.mkdtemp(prefix=".build-", dir=folder))
        try:
            cc = CC(name)
            cc.output_dir = str(staging)
            cc.verbose = False
            cc.export("kernel", _SIGNATURE)(_kernel_packed.py_func)
            cc.export("dynamics", _DYNAMICS_SIGNATURE)(_dynamics.py_func)
            cc.export("team", _TEAM_SIGNATURE)(_team_packed.py_func)
            cc.compile()
            (built,) = [p for p in staging.iterdir() if p.name.startswith(name)]
            os.replace(built, folder / built.name)
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def _jit():
    """Replaces the marked functions by numba dispatchers (``cache=True``); returns the three
    entries (the packed kernel, the dynamics, the team's law)."""
    from numba import njit

    namespace = globals()
    for fname, options in _COMPILED.items():
        if not hasattr(namespace[fname], "py_func"):
            namespace[fname] = njit(cache=True, **options)(namespace[fname])
    return namespace["_kernel_packed"], namespace["_dynamics"], namespace["_team_packed"]


def _in_numba_cache(dispatcher) -> bool:
    """Whether numba's cache holds code of this very source for a dispatcher (its index file;
    False where that cannot be read, e.g. a numba that keeps it elsewhere)."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 -- numba's private cache API: assume a compilation
        return False


def _compile_jit(why: str = ""):
    """numba's JIT of the three entries, compiled now or loaded from numba's cache, with
    :data:`BUILD_NOTE` (and ``why`` the module is not used) first where it compiles."""
    kernel_entry, dynamics_entry, team_entry = _jit()
    if not all(_in_numba_cache(e) for e in (kernel_entry, dynamics_entry, team_entry)):
        log.info(BUILD_NOTE + (f" ({why}; numba's JIT compiles it into its cache)" if why else ""))
    elif why:
        log.debug("numba's JIT serves the kernel from its cache (%s)", why)
    kernel_entry.compile(_SIGNATURE)  # the types every call passes (evaluate_packed)
    dynamics_entry.compile(_DYNAMICS_SIGNATURE)
    team_entry.compile(_TEAM_SIGNATURE)
    return kernel_entry, dynamics_entry, team_entry


def _resolve():
    """The compiled entry point, chosen once per process (:data:`KERNEL_ENV`): the module
    built ahead of time, else numba's JIT, starting the module's build for the next runs."""
    global _entry, _dynamics_entry, _team_entry, BACKEND
    choice = _choice()
    if choice == "reference" or _numba_spec() is None and choice == "jit":
        raise RuntimeError(f"the compiled kernel is off ({KERNEL_ENV}={choice}) or numba is "
                           "not installed")
    why = ""
    if choice == "aot":
        folder, name = _aot_location()
        path = _find_aot(folder, name)
        if path is not None:
            (_entry, _dynamics_entry, _team_entry), BACKEND = _import_aot(path, name), "aot"
            return _entry
        if _numba_spec() is not None:
            why = _pycc_missing() or _failed_reason(folder, name)
    (_entry, _dynamics_entry, _team_entry), BACKEND = _compile_jit(why), "jit"
    if choice == "aot" and not why:  # numba's cache is full now: the module starts from it
        why = _start_background_build(folder, name)
        if why:
            log.debug("the kernel is not compiled ahead of time: %s", why)
    return _entry


def _failed_reason(folder, name) -> str:
    """Why an earlier build of the module failed ("" if none did)."""
    failed = _failed(folder, name)
    if not failed.exists():
        return ""
    return "not compiled ahead of time: " + (failed.read_text().strip() or "the build failed")


def ensure_compiled() -> str:
    """Compiles the kernel now if no run has (the ahead-of-time module, waiting for it; numba's
    cache of its JIT where the module cannot be built), e.g. in an install step or before a
    test session. Returns the implementation later runs load: ``"aot"``, ``"jit"`` or
    ``"reference"`` (:data:`KERNEL_ENV`, or no numba)."""
    choice = _choice()
    if choice == "aot":
        folder, name = _aot_location()
        if _find_aot(folder, name) is None and _numba_spec() is not None and not _pycc_missing():
            _build_aot_locked(folder, name)
        if _find_aot(folder, name) is not None:
            return "aot"
    if choice == "reference" or _numba_spec() is None:
        return "reference"
    _compile_jit(_pycc_missing() if choice == "aot" else "")
    return "jit"


def _available() -> bool:
    choice = _choice()
    if choice == "reference":
        return False
    if _numba_spec() is not None:
        return True
    return choice == "aot" and _find_aot(*_aot_location()) is not None


#: Whether the compiled kernel can run here (numba installed, or its ahead-of-time module
#: built); False under ``LBCS_KERNEL=reference``. The controller uses the reference otherwise.
AVAILABLE = _available()
