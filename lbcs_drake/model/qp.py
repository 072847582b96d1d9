"""The CBF-QP's program solved exactly by a small dense dual active-set method (compiled).

The safety filter of :mod:`lbcs_drake.systems.cbf_qp` solves, at every evaluation,

    min_u  Σ_k w_k (u_k − u_nom,k)²   s.t.   A u ≥ b,   lower ≤ u ≤ upper

with a handful of variables (n+3) and a few dozen rows. With the weights diagonal and positive,
v = W^{1/2} (u − u_nom) makes it the projection of the origin onto a polyhedron,

    min_v  ½ ‖v‖²   s.t.   G v ≥ h,

one row of G per row of A (A W^{-1/2}, scaled to unit norm) and per finite side of the box
(±e_k). This module solves that by the dual active-set method of Goldfarb & Idnani (Math.
Programming 27, 1983), the method of ``quadprog``, specialised to the identity Hessian: start
from the unconstrained minimum v = 0, add the most violated row, step in the primal and dual
spaces until it holds, dropping an active row whose multiplier reaches zero. The active rows
are kept as N = J₁ R (J orthogonal, R upper triangular), updated by Givens rotations. The
solution is exact up to rounding; there are no iterations to converge and no tolerances to
tune. A violated row that no step can satisfy proves the program infeasible (the multipliers
then grow without bound along a ray of the dual): :data:`INFEASIBLE`, as Clarabel reports.

A generic solver through ``pydrake.solvers`` spends most of its time per call in setting the
program up; for these sizes the compiled routine takes a few microseconds.

Rows of A with a norm at most :data:`ROW_NORM_FLOOR` are taken as 0·u ≥ b: dropped when
b ≤ 0, infeasible otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from lbcs_drake.model.compiled import NumbaFunctions

#: Status codes, the same values as ``systems.cbf_qp``'s ``qp_status``.
SOLVED, INFEASIBLE, FAILED = 0, 1, 2

#: A row of A with at most this norm is a constant row (0·u ≥ b).
ROW_NORM_FLOOR = 1e-9

#: A new row whose component outside the active rows' span is below this (relative to its
#: unit norm) is linearly dependent on them: the step is then in the dual space only.
DEPENDENCE_TOLERANCE = 1e-12

#: Row i is violated when Gᵢ v − hᵢ < −(this) · (1 + |hᵢ|).
FEASIBILITY_TOLERANCE = 1e-12

#: This module's functions for numba, compiled on first use by :func:`_jit`.
_numba = NumbaFunctions(globals())
_compiled = _numba.mark


def _jit() -> None:
    """Replaces the marked functions by numba dispatchers, once."""
    _numba.compile()


@_compiled
def _rotate(J, R, d, i, a, b, first, last):
    """Applies the Givens rotation that takes (a, b) to (ρ, 0) to columns i, i+1 of J, rows
    i, i+1 of R's columns first..last−1 and elements i, i+1 of d; returns ρ."""
    rho = math.hypot(a, b)
    c, s = a / rho, b / rho
    for k in range(J.shape[0]):
        t1, t2 = J[k, i], J[k, i + 1]
        J[k, i] = c * t1 + s * t2
        J[k, i + 1] = -s * t1 + c * t2
    for k in range(first, last):
        t1, t2 = R[i, k], R[i + 1, k]
        R[i, k] = c * t1 + s * t2
        R[i + 1, k] = -s * t1 + c * t2
    t1, t2 = d[i], d[i + 1]
    d[i] = c * t1 + s * t2
    d[i + 1] = -s * t1 + c * t2
    return rho


@_compiled
def _drop(J, R, lam, active, is_active, q, k, scratch):
    """Removes the k-th of the q active rows; returns q − 1."""
    is_active[active[k]] = False
    for j in range(k, q - 1):
        active[j] = active[j + 1]
        lam[j] = lam[j + 1]
        for i in range(q):
            R[i, j] = R[i, j + 1]
    for i in range(q):
        R[i, q - 1] = 0.0
    # R is upper Hessenberg from column k: rotate rows (j, j+1) back to triangular
    for j in range(k, q - 1):
        a, b = R[j, j], R[j + 1, j]
        if b != 0.0:
            _rotate(J, R, scratch, j, a, b, j, q - 1)
            R[j + 1, j] = 0.0
    return q - 1


@_compiled
def project(G, h, max_iterations):
    """The point of {v : G v ≥ h} nearest the origin, by Goldfarb–Idnani.

    Args:
        G: (m, n) the rows (of unit norm, for the tolerances to mean what they say).
        h: (m,) the right-hand sides.
        max_iterations: a bound on the active-set changes, against cycling in rounding.

    Returns:
        (v, multipliers, status): v (n,); multipliers (m,), λ ≥ 0 with v = Gᵀ λ and
        λᵢ (Gᵢ v − hᵢ) = 0; status SOLVED, INFEASIBLE or FAILED (v then the last iterate).
    """
    m, n = G.shape
    v = np.zeros(n)
    J = np.eye(n)
    R = np.zeros((n, n))
    active = np.zeros(n, np.int64)
    lam = np.zeros(n)
    is_active = np.zeros(m, np.bool_)
    d = np.zeros(n)
    z = np.zeros(n)
    r = np.zeros(n)
    scratch = np.zeros(n)
    multipliers = np.zeros(m)
    q = 0
    iterations = 0
    while True:
        # the most violated row
        p = -1
        worst = 0.0
        for i in range(m):
            if is_active[i]:
                continue
            s = -h[i]
            for j in range(n):
                s += G[i, j] * v[j]
            if s < -FEASIBILITY_TOLERANCE * (1.0 + abs(h[i])) and s < worst:
                worst, p = s, i
        if p < 0:
            for j in range(q):
                multipliers[active[j]] = lam[j]
            return v, multipliers, SOLVED
        lam_p = 0.0
        while True:
            iterations += 1
            if iterations > max_iterations:
                return v, multipliers, FAILED
            # d = Jᵀ n_p; z = J₂ d₂ the primal direction; r = R⁻¹ d₁ the dual one
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += J[k, j] * G[p, k]
                d[j] = acc
            outside = 0.0
            for j in range(q, n):
                outside += d[j] * d[j]
            for k in range(n):
                acc = 0.0
                for j in range(q, n):
                    acc += J[k, j] * d[j]
                z[k] = acc
            for i in range(q - 1, -1, -1):
                acc = d[i]
                for j in range(i + 1, q):
                    acc -= R[i, j] * r[j]
                r[i] = acc / R[i, i]
            # the partial step: the largest keeping every active multiplier ≥ 0
            t1 = np.inf
            k_drop = -1
            for i in range(q):
                if r[i] > 0.0 and lam[i] / r[i] < t1:
                    t1, k_drop = lam[i] / r[i], i
            # the full step: the one making row p hold with equality
            s_p = -h[p]
            for j in range(n):
                s_p += G[p, j] * v[j]
            t2 = np.inf
            if outside > DEPENDENCE_TOLERANCE * DEPENDENCE_TOLERANCE:
                t2 = -s_p / outside
            t = min(t1, t2)
            if t == np.inf:
                return v, multipliers, INFEASIBLE
            for i in range(q):
                lam[i] -= t * r[i]
            lam_p += t
            if t2 == np.inf:
                # p depends on the active rows: a step in the dual space only
                q = _drop(J, R, lam, active, is_active, q, k_drop, scratch)
                continue
            for k in range(n):
                v[k] += t * z[k]
            if t2 <= t1:
                # add p: rotate d₂ into its first element, R gains the column d₁..d_q
                for j in range(n - 1, q, -1):
                    if d[j] != 0.0:
                        _rotate(J, R, d, j - 1, d[j - 1], d[j], 0, 0)
                        d[j] = 0.0
                for i in range(q + 1):
                    R[i, q] = d[i]
                active[q] = p
                lam[q] = lam_p
                is_active[p] = True
                q += 1
                break
            q = _drop(J, R, lam, active, is_active, q, k_drop, scratch)


@_compiled
def _solve(weights, u_nom, A, b, lower, upper, max_iterations):
    """:func:`solve` in one compiled call."""
    K, size = A.shape
    root = np.sqrt(weights)
    G = np.zeros((K + 2 * size, size))
    h = np.zeros(K + 2 * size)
    m = 0
    for i in range(K):
        norm = 0.0
        for j in range(size):
            norm += A[i, j] * A[i, j]
        norm = math.sqrt(norm)
        if norm <= ROW_NORM_FLOOR:
            if b[i] > 0.0:
                return u_nom.copy(), INFEASIBLE
            continue
        # A u ≥ b with u = u_nom + W^{-1/2} v, in units of the row's norm in v
        row_norm = 0.0
        slack = b[i]
        for j in range(size):
            G[m, j] = A[i, j] / root[j]
            row_norm += G[m, j] * G[m, j]
            slack -= A[i, j] * u_nom[j]
        row_norm = math.sqrt(row_norm)
        for j in range(size):
            G[m, j] /= row_norm
        h[m] = slack / row_norm
        m += 1
    for j in range(size):
        if lower[j] > upper[j]:
            return u_nom.copy(), INFEASIBLE
        if lower[j] > -np.inf:
            G[m, j] = 1.0
            h[m] = root[j] * (lower[j] - u_nom[j])
            m += 1
        if upper[j] < np.inf:
            G[m, j] = -1.0
            h[m] = -root[j] * (upper[j] - u_nom[j])
            m += 1
    v, _, status = project(G[:m], h[:m], max_iterations)
    return u_nom + v / root, status


def solve(weights, u_nom, A, b, lower, upper, max_iterations: int = 1000):
    """min Σ w (u − u_nom)² s.t. A u ≥ b, lower ≤ u ≤ upper (module docstring).

    Args:
        weights: (n,) the positive diagonal of W.
        u_nom: (n,) the nominal control.
        A, b: (K, n), (K,) the rows A u ≥ b.
        lower, upper: (n,) the box; ±inf where a side is free.
        max_iterations: a bound on the active-set changes (status FAILED beyond it).

    Returns:
        (u, status): status SOLVED, INFEASIBLE or FAILED; u is only meaningful when SOLVED.
    """
    if not hasattr(_solve, "py_func"):
        _jit()
    f = np.asarray
    u, status = _solve(f(weights, float), f(u_nom, float), np.ascontiguousarray(A, float),
                       f(b, float), f(lower, float), f(upper, float), max_iterations)
    return u, int(status)
