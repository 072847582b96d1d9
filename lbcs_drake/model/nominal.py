"""The CBF-QP baseline's nominal law: a two-step go-to-goal with no regard for obstacles.

Pure NumPy, with a compiled twin (:class:`NominalLaw`, numba) that the controller calls,
held to :func:`control` by the tests. The safety filter (:mod:`cbf_qp`) keeps it inside the
domain; this module only says where the robot wants to go.

**Platform, both phases: go to the pseudo-target e0.** The paper's platform centre (x0, y0)
lies ℓ0/2 ahead of the rear axle, so its velocity (system (3))

    ṗ = M(ϑ) (v, ϖ),   M = [[cos ϑ, −(ℓ0/2) sin ϑ], [sin ϑ, (ℓ0/2) cos ϑ]]

is an invertible map of the speed and turning rate (the look-ahead-point linearisation of a
car-like robot). The law asks the centre for ṗ_d = −k_p (p − e0), capped at the cruise
speed, i.e. in distance d and bearing β of e0 from the heading,

    v_d = k_p d cos β,   ϖ_d = (2 k_p / ℓ0) d sin β,

which reverses when e0 is behind, and tracks them with accelerations
ρ1 = k_v (v_d − v), ρ2 = k_v (ϖ_d − ϖ). The heading is left free (it settles wherever the
approach leaves it).

**Arm, phase 1: hold the start angles**: ω_d = −k_a (θ − θ(0)), σ = k_ω (ω_d − ω).

**Arm, phase 2: the end-effector to ea** by damped least squares on the arm's Jacobian
J_θ = ∂p_WE/∂(θ0..θn): ω_d = J_θᵀ (J_θ J_θᵀ + λ² I)⁻¹ (ṗ_d − ṗ_platform) with
ṗ_d = −k_a (p_WE − ea), capped, minus the end-effector's motion due to the platform's
(a feed-forward while the platform settles), and σ = k_ω (ω_d − ω). The joint-rate
targets are scaled down together to stay below the cruise fraction of u_max.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lbcs_drake.model.compiled import NumbaFunctions
from lbcs_drake.model.kinematics import joint_positions, link_direction_derivatives


@dataclasses.dataclass(frozen=True)
class NominalGains:
    """The nominal law's gains (``config.CbfQpGains``)."""

    platform: float  # k_p [1/s]
    speed: float  # k_v [1/s]
    arm: float  # k_a [1/s]
    joint_speed: float  # k_ω [1/s]
    damping: float  # λ [ft]
    cruise_speed: float  # cap of ‖ṗ_d‖ [ft/s]
    cruise_turn: float  # cap of |ϖ_d| [rad/s]
    cruise_joint: float  # cap of |ω_d| [rad/s]
    cruise_end_effector: float  # cap of ‖ṗ_d‖ of the end-effector [ft/s]


def _cap(vector, limit):
    """vector scaled down to norm ≤ limit (direction kept)."""
    norm = float(np.linalg.norm(vector))
    return vector if norm <= limit else vector * (limit / norm)


def platform_control(x, robot, pseudo_target, g: NominalGains):
    """(ρ1, ρ2) driving the platform centre to e0 (look-ahead-point law)."""
    c, s = math.cos(x[2]), math.sin(x[2])
    half = 0.5 * robot.axle_distance
    p_dot = _cap(-g.platform * (x[:2] - pseudo_target), g.cruise_speed)
    v_d = c * p_dot[0] + s * p_dot[1]
    varpi_d = (-s * p_dot[0] + c * p_dot[1]) / half
    if abs(varpi_d) > g.cruise_turn:  # keep the direction of (v_d, ϖ_d)
        v_d, varpi_d = v_d * g.cruise_turn / abs(varpi_d), math.copysign(g.cruise_turn, varpi_d)
    return np.array([g.speed * (v_d - x[3]), g.speed * (varpi_d - x[4])])


def arm_jacobian(x, robot):
    """∂p_WE/∂(θ0, θ1..θn), (3, n+1): the base yaw turns the arm about the vertical axis."""
    n = robot.n
    joints = joint_positions(x, robot)
    r = joints[-1] - joints[0]
    J = np.zeros((3, n + 1))
    J[0, 0], J[1, 0] = -r[1], r[0]
    tangents = link_direction_derivatives(x[2] + x[5], x[6 : 6 + n])
    J[:, 1:] = (tangents * np.asarray(robot.link_lengths)[:, None]).T
    return J


def arm_control(x, robot, theta_initial, target, phase: int, g: NominalGains):
    """(σ0..σn): hold the start angles (phase 1) or the end-effector to ea (phase 2)."""
    n = robot.n
    theta, omega = x[5 : 6 + n], x[6 + n :]
    if phase < 2:
        omega_d = -g.arm * (theta - theta_initial)
    else:
        p_E = joint_positions(x, robot)[-1]
        J = arm_jacobian(x, robot)
        # the end-effector's velocity due to the platform: (ẋ0, ẏ0) plus ϖ about the axis
        c, s = math.cos(x[2]), math.sin(x[2])
        half = 0.5 * robot.axle_distance
        r = p_E[:2] - x[:2]
        p_dot_platform = np.array(
            [x[3] * c - half * x[4] * s - x[4] * r[1], x[3] * s + half * x[4] * c + x[4] * r[0], 0.0]
        )
        p_dot = _cap(-g.arm * (p_E - target), g.cruise_end_effector) - p_dot_platform
        omega_d = J.T @ np.linalg.solve(J @ J.T + g.damping**2 * np.eye(3), p_dot)
    peak = float(np.max(np.abs(omega_d), initial=0.0))
    if peak > g.cruise_joint:
        omega_d = omega_d * (g.cruise_joint / peak)
    return g.joint_speed * (omega_d - omega)


def control(x, robot, pseudo_target, theta_initial, target, phase: int, g: NominalGains):
    """u_nom = (ρ1, ρ2, σ0..σn) of the two-step nominal law."""
    x = np.asarray(x, float)
    return np.concatenate(
        [platform_control(x, robot, pseudo_target, g),
         arm_control(x, robot, theta_initial, target, phase, g)]
    )


# ---- the same law, compiled ----------------------------------------------------------------

#: This module's functions for numba, compiled on first use by :func:`_jit`.
_numba = NumbaFunctions(globals())
_compiled = _numba.mark


def _jit() -> None:
    """Replaces the marked functions by numba dispatchers, once."""
    _numba.compile()


@_compiled
def _capped(vector, limit):
    """:func:`_cap` in place."""
    total = 0.0
    for k in range(vector.shape[0]):
        total += vector[k] * vector[k]
    norm = math.sqrt(total)
    if norm > limit:
        factor = limit / norm
        for k in range(vector.shape[0]):
            vector[k] *= factor


@_compiled
def _control(x, lengths, base_height, half_axle, pseudo_target, theta_initial, target, phase,
             gains):
    """The compiled :func:`control`; gains = (k_p, k_v, k_a, k_ω, λ, the four caps) in
    :class:`NominalGains` order."""
    k_p, k_v, k_a, k_w, damping = gains[0], gains[1], gains[2], gains[3], gains[4]
    cruise_speed, cruise_turn, cruise_joint, cruise_ee = gains[5], gains[6], gains[7], gains[8]
    n = lengths.shape[0]
    u = np.empty(n + 3)
    # the platform: the look-ahead point to e0
    c, s = math.cos(x[2]), math.sin(x[2])
    p_dot = np.empty(2)
    p_dot[0] = -k_p * (x[0] - pseudo_target[0])
    p_dot[1] = -k_p * (x[1] - pseudo_target[1])
    _capped(p_dot, cruise_speed)
    v_d = c * p_dot[0] + s * p_dot[1]
    varpi_d = (-s * p_dot[0] + c * p_dot[1]) / half_axle
    if abs(varpi_d) > cruise_turn:
        v_d, varpi_d = v_d * cruise_turn / abs(varpi_d), math.copysign(cruise_turn, varpi_d)
    u[0] = k_v * (v_d - x[3])
    u[1] = k_v * (varpi_d - x[4])
    # the arm
    omega_d = np.empty(n + 1)
    if phase < 2:
        for i in range(n + 1):
            omega_d[i] = -k_a * (x[5 + i] - theta_initial[i])
    else:
        yaw = x[2] + x[5]
        cy, sy = math.cos(yaw), math.sin(yaw)
        J = np.zeros((3, n + 1))
        p_E = np.empty(3)
        p_E[0], p_E[1], p_E[2] = x[0], x[1], base_height
        for i in range(n):
            ct, st = math.cos(x[6 + i]), math.sin(x[6 + i])
            p_E[0] += lengths[i] * (ct * cy)
            p_E[1] += lengths[i] * (ct * sy)
            p_E[2] += lengths[i] * st
            J[0, 1 + i] = -st * cy * lengths[i]
            J[1, 1 + i] = -st * sy * lengths[i]
            J[2, 1 + i] = ct * lengths[i]
        r0, r1 = p_E[0] - x[0], p_E[1] - x[1]
        J[0, 0], J[1, 0] = -r1, r0
        p_dot_e = np.empty(3)
        for k in range(3):
            p_dot_e[k] = -k_a * (p_E[k] - target[k])
        _capped(p_dot_e, cruise_ee)
        p_dot_e[0] -= x[3] * c - half_axle * x[4] * s - x[4] * r1
        p_dot_e[1] -= x[3] * s + half_axle * x[4] * c + x[4] * r0
        # (J Jᵀ + λ² I) y = ṗ by Gaussian elimination with partial pivoting, ω_d = Jᵀ y
        M = J @ J.T
        for k in range(3):
            M[k, k] += damping**2
        y = p_dot_e.copy()
        for k in range(3):
            pivot = k
            for i in range(k + 1, 3):
                if abs(M[i, k]) > abs(M[pivot, k]):
                    pivot = i
            if pivot != k:
                for j in range(3):
                    M[k, j], M[pivot, j] = M[pivot, j], M[k, j]
                y[k], y[pivot] = y[pivot], y[k]
            for i in range(k + 1, 3):
                factor = M[i, k] / M[k, k]
                for j in range(k, 3):
                    M[i, j] -= factor * M[k, j]
                y[i] -= factor * y[k]
        for k in range(2, -1, -1):
            for j in range(k + 1, 3):
                y[k] -= M[k, j] * y[j]
            y[k] /= M[k, k]
        for i in range(n + 1):
            omega_d[i] = J[0, i] * y[0] + J[1, i] * y[1] + J[2, i] * y[2]
    peak = 0.0
    for i in range(n + 1):
        peak = max(peak, abs(omega_d[i]))
    if peak > cruise_joint:
        for i in range(n + 1):
            omega_d[i] *= cruise_joint / peak
    for i in range(n + 1):
        u[2 + i] = k_w * (omega_d[i] - x[6 + n + i])
    return u


class NominalLaw:
    """:func:`control` for one robot, targets and gains, compiled; its arrays gathered once.

    Within rounding of :func:`control` (the tests hold it to 1e-12).
    """

    def __init__(self, robot, pseudo_target, theta_initial, target, g: NominalGains):
        self._args = (
            np.ascontiguousarray(robot.link_lengths, float), float(robot.base_height),
            0.5 * float(robot.axle_distance), np.ascontiguousarray(pseudo_target, float),
            np.ascontiguousarray(theta_initial, float), np.ascontiguousarray(target, float),
        )
        self._gains = np.array([getattr(g, f.name) for f in dataclasses.fields(g)], float)
        _jit()
        if not _control.signatures:
            # compiled (or loaded from numba's cache) here, not inside the first timed call
            x = np.zeros(2 * robot.n + 7)
            x[5 : 6 + robot.n] = theta_initial
            self(x, 2)

    def __call__(self, x, phase: int) -> np.ndarray:
        """u_nom = (ρ1, ρ2, σ0..σn) at state x in the given phase."""
        lengths, a_h, half, e0, theta0, ea = self._args
        return _control(np.asarray(x, float), lengths, a_h, half, e0, theta0, ea, int(phase),
                        self._gains)
