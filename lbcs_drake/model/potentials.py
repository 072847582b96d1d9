"""The LbCS potentials (4)–(11), the Lyapunov function L (12), its analytic gradient and law (13).

Pure NumPy. One call of :func:`evaluate` computes, at a state x, everything the controller
and the run's bookkeeping need: L, ∇L, the acceleration-based control (13), dL/dt = ∇L·f and
the dissipation −(δ1 v² + δ2 ϖ² + Σ δ ωi²), the closest points of the minimum-distance
technique and every avoidance function (for the domain check).

The gradient is analytic. Obstacle terms use the envelope theorem (ERRATA E6): the gradient
of a minimum distance is its partial derivative with the closest-point parameters held fixed,
i.e. (p − o)ᵀ ∂p/∂x for the closest point p on a body and o on the obstacle. Every term of
∇L is therefore a "force" g at a point p of a body, mapped to the configuration by the
body's Jacobian (:func:`_configuration_gradient`).

The two-step switch (ERRATA E11) enters through the weight h of the end-effector terms and
the factor k3 of V3:

=================  ==========================  ====================================
mode               h                           k3 (V3 = κ/2 · k3 · Σ(θi − θi(0))²)
=================  ==========================  ====================================
exact              h_c(d²) (E3)                1 − h_c/c⁴ (E2)
gain_scheduled     h_c(d²), ∇h_c dropped       1 − h_c/c⁴, ∇ dropped
latched, phase 1   0                           1
latched, phase 2   end_effector_attraction     0
=================  ==========================  ====================================
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lbcs_drake.model import geometry
from lbcs_drake.model.kinematics import (
    CORNER_NAMES,
    SIDE_NAMES,
    RobotGeometry,
    StateIndex,
    dynamics,
    joint_positions,
    link_direction_derivatives,
    link_directions,
    platform_corners,
    platform_sides,
)

TWO_STEP_MODES = ("exact", "gain_scheduled", "latched")
#: The families of avoidance functions that L (12) bounds, in the order of
#: ``Evaluation.barrier_margins``.
BARRIERS = ("U", "S", "W", "R", "B", "H")


@dataclasses.dataclass(frozen=True)
class LbcsParameters:
    """Everything law (13) needs, as numbers and arrays (from a scenario).

    One value per gain family applies to every index (ERRATA E4).
    """

    robot: RobotGeometry
    v_max: float  # [ft/s]
    varpi_max: float  # v_max |tan φ_max| / ℓ0 [rad/s] (section 5.1, item 3)
    u_max: float  # [rad/s]
    theta_initial: np.ndarray  # θ0(0)..θn(0) [rad], (n+1,)
    pseudo_target: np.ndarray  # e0 = (τ1, τ2) [ft]
    target: np.ndarray  # ea = (p1, p2, p3) [ft]
    switch_distance: float  # c [ft]
    eta: np.ndarray  # (η1, η2, η3) [ft]
    bound_all_corners: bool  # ERRATA E5
    sphere_centers: np.ndarray  # (q, 3) [ft]
    sphere_radii: np.ndarray  # (q,) [ft]
    rod_starts: np.ndarray  # (m, 3) [ft]
    rod_ends: np.ndarray  # (m, 3) [ft]
    rod_radii: np.ndarray  # (m,) [ft]
    convergence: float  # δ
    angle_restoring: float  # κ
    velocity_limits: float  # α
    joint_limits: float  # β
    sphere_avoidance: float  # ζ
    rod_avoidance: float  # ξ
    arm_workspace: float  # ς
    platform_workspace: float  # μ
    end_effector_attraction: float  # h (latched, phase 2)
    two_step: str  # one of TWO_STEP_MODES
    #: obstacle terms cut off smoothly beyond this clearance (ERRATA E22); 0: the paper's L
    #: (12), every obstacle everywhere [ft]
    barrier_range: float = 0.0
    #: γ: the speed barriers weigh G + γ, less their value at rest (ERRATA E25); 0: the
    #: paper's L (12), whose speed barriers fade with G at the goal (E13) [-]
    speed_floor: float = 0.0

    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def speed_limits(self) -> np.ndarray:
        """(n+3,) the limits of v, ϖ and ω0..ωn: v_max, ϖ_max and u_max each [ft/s, rad/s]."""
        return np.array([self.v_max, self.varpi_max] + [self.u_max] * (self.n + 1))

    @property
    def num_obstacles(self) -> int:
        return len(self.sphere_radii) + len(self.rod_radii)

    @property
    def max_dissipation(self) -> float:
        """The dissipation's least upper bound in D, δ (v_max² + ϖ_max² + (n+1) u_max²).

        Inside D every speed is below its limit, so within one mode L falls by less than
        ``max_dissipation`` per second and shedding L takes at least L / max_dissipation
        seconds (ERRATA E19).
        """
        return self.convergence * (
            self.v_max**2 + self.varpi_max**2 + (self.n + 1) * self.u_max**2
        )

    def drain_time(self, lyapunov: float) -> float:
        """The least time law (13) needs to bring L from ``lyapunov`` to 0 in one mode [s]
        (ERRATA E19)."""
        return float(lyapunov) / self.max_dissipation

    @classmethod
    def from_scenario(cls, scenario) -> LbcsParameters:
        """Builds the parameters of a ``config.Scenario``."""
        robot = RobotGeometry.from_config(scenario.robot)
        lim, goal, ws, g = scenario.limits, scenario.goal, scenario.workspace, scenario.gains
        if scenario.two_step not in TWO_STEP_MODES:
            raise ValueError(f"two_step must be one of {TWO_STEP_MODES}, got {scenario.two_step!r}")
        spheres, rods = scenario.spheres, scenario.rods
        start = scenario.start
        return cls(
            robot=robot,
            v_max=float(lim.max_speed),
            varpi_max=float(
                lim.max_speed * abs(math.tan(math.radians(lim.max_steering_angle_deg)))
                / robot.axle_distance
            ),
            u_max=float(lim.max_joint_speed),
            theta_initial=np.radians([start.base_angle_deg, *start.link_angles_deg]),
            pseudo_target=np.array(goal.pseudo_target, dtype=float),
            target=np.array(goal.end_effector_target, dtype=float),
            switch_distance=float(goal.switch_distance),
            eta=np.array([ws.half_length, ws.half_width, ws.height], dtype=float),
            bound_all_corners=bool(ws.bound_all_corners),
            sphere_centers=np.array([s.center for s in spheres], dtype=float).reshape(-1, 3),
            sphere_radii=np.array([s.radius for s in spheres], dtype=float),
            rod_starts=np.array([r.start for r in rods], dtype=float).reshape(-1, 3),
            rod_ends=np.array([r.end for r in rods], dtype=float).reshape(-1, 3),
            rod_radii=np.array([r.radius for r in rods], dtype=float),
            convergence=float(g.convergence),
            angle_restoring=float(g.angle_restoring),
            velocity_limits=float(g.velocity_limits),
            joint_limits=float(g.joint_limits),
            sphere_avoidance=float(g.sphere_avoidance),
            rod_avoidance=float(g.rod_avoidance),
            arm_workspace=float(g.arm_workspace),
            platform_workspace=float(g.platform_workspace),
            end_effector_attraction=float(g.end_effector_attraction),
            two_step=scenario.two_step,
            barrier_range=float(getattr(getattr(scenario, "barriers", None), "range", 0.0)),
            speed_floor=float(getattr(getattr(scenario, "barriers", None), "speed_floor", 0.0)),
        )

    def initial_state(self, scenario) -> np.ndarray:
        """x(0): the start pose at rest."""
        index = StateIndex(self.n)
        x = np.zeros(index.size)
        x[0:2] = scenario.start.position
        x[2] = math.radians(scenario.start.heading_deg)
        x[index.theta] = self.theta_initial
        return x


@dataclasses.dataclass
class AvoidanceFunctions:
    """Every avoidance function of (6)–(11) at one state; all must be > 0 in the domain D.

    Attributes:
        U: (n+3,) velocity limits (6a–c): v, ϖ, ω0..ωn.
        S: (2n,) joint-angle limits (7a–d).
        W: (n+4, q) sphere avoidance (8), bodies front, rear, right, left, link 1..n.
        R: (n+4, m) rod avoidance (9), same bodies.
        B: (n, 6) arm workspace (10a–f) for the ends of links 1..n.
        H: (4, 4) platform workspace (11) for the corners front-right, rear-right,
           front-left, rear-left, each (x + η1, η1 − x, y + η2, η2 − y). The paper's eight
           functions H1..H8 are the first two rows (ERRATA E5).
    """

    U: np.ndarray
    S: np.ndarray
    W: np.ndarray
    R: np.ndarray
    B: np.ndarray
    H: np.ndarray


@dataclasses.dataclass
class Evaluation:
    """Everything computed at one state (see :func:`evaluate`)."""

    lyapunov: float  # L (12)
    gradient: np.ndarray  # ∇L, (2n+7,): the true gradient of the L in force
    law_gradient: np.ndarray  # the gradient law (13) uses (≠ gradient only in gain_scheduled)
    control: np.ndarray  # (ρ1, ρ2, σ0..σn), law (13)
    lyapunov_rate: float  # dL/dt = ∇L · f(x, u)
    dissipation: float  # −(δ1 v² + δ2 ϖ² + Σ δ ωi²)
    auxiliary: float  # G
    h: float  # the weight of the end-effector terms in force (h_c, or h in latched)
    pseudo_target_distance: float  # d = ‖(x0, y0) − e0‖ [ft]
    end_effector: np.ndarray  # p_WE (3,) [ft]
    end_effector_error: float  # ‖p_WE − ea‖ [ft]
    joints: np.ndarray  # (n+1, 3) anchor and link ends [ft]
    avoidance: AvoidanceFunctions
    spheres: geometry.ClosestPoints
    rods: geometry.ClosestPoints
    clearance: np.ndarray  # (q+m,) min over bodies of distance − radius, spheres then rods
    bounded_corners: int = 2  # the corners whose H are in L: 2, or 4 (ERRATA E5)

    @property
    def barrier_margins(self) -> np.ndarray:
        """The smallest avoidance function of each family that L bounds (:data:`BARRIERS`):
        U, S, W, R, B and H of the bounded corners; inf for an empty family."""
        a = self.avoidance
        families = (a.U, a.S, a.W, a.R, a.B, a.H[: self.bounded_corners])
        return np.array([float(f.min()) if f.size else math.inf for f in families])

    @property
    def in_domain(self) -> bool:
        """Every avoidance function positive and finite (all four corners, ERRATA E5)."""
        return is_in_domain(self)

    @property
    def min_joint_margin(self) -> float:
        """The smallest joint-angle avoidance function S [rad]."""
        return float(self.avoidance.S.min())

    @property
    def min_workspace_margin(self) -> float:
        """The smallest of B (link ends) and H (all four platform corners) [ft]."""
        return float(min(self.avoidance.B.min(), self.avoidance.H.min()))


def body_names(n: int) -> list[str]:
    """Names of the n+4 bodies of the minimum-distance technique."""
    return list(SIDE_NAMES) + [f"link {i}" for i in range(1, n + 1)]


def cutoff(clearance, barrier_range: float):
    """χ and dχ/dc of the obstacle terms' cut-off (ERRATA E22) at clearance c [ft]: 1 up to
    c = R/2, 0 from c = R on, the quintic smoothstep between (C² everywhere).

    Written with NumPy operations only (AutoDiffXd arrays too).
    """
    half = 0.5 * barrier_range
    s = (clearance - half) / half
    s = np.where(s < 0.0, 0.0 * s, np.where(s > 1.0, 0.0 * s + 1.0, s))
    chi = 1.0 - s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    dchi = -30.0 * s * s * (1.0 - s) * (1.0 - s) / half
    return chi, dchi


def _obstacle_terms(points, radii, W, barrier_range: float):
    """(χ/W, its derivative's coefficient k) per body–obstacle pair: the pair's term of A and
    the factor of (p_body − p_obstacle) in its gradient, ∇(χ/W) = k (p_body − p_obstacle)
    with k = χ'/(W d) − χ/W² (ERRATA E22)."""
    d = points.distance
    chi, dchi = cutoff(d - radii, barrier_range)
    band = dchi != 0.0  # χ' ≠ 0 in the band only, where d > r > 0 (d = 0 on a rod's axis)
    return chi / W, np.where(band, dchi, 0.0 * dchi) / np.where(band, W * d, 1.0) - chi / W**2


def _weights(h_c_mode: str, phase: int, d2: float, P: LbcsParameters):
    """The end-effector weight h, V3's factor k3, and their derivatives wrt d²."""
    c2 = P.switch_distance**2
    if h_c_mode == "latched":
        if phase >= 2:
            return P.end_effector_attraction, 0.0, 0.0, 0.0
        return 0.0, 1.0, 0.0, 0.0
    if d2 > c2:  # ERRATA E3: h_c = 0 outside the disc
        return 0.0, 1.0, 0.0, 0.0
    h = (c2 - d2) ** 2
    # ∂h_c/∂(x0, y0) = −4 (c² − d²) (x0 − τ1, y0 − τ2), assembled by the caller
    dh_dd2 = -2.0 * (c2 - d2)
    c4 = c2 * c2
    return h, 1.0 - h / c4, dh_dd2, -dh_dd2 / c4  # ERRATA E2: V3's factor 1 − h_c/c⁴


def minimum_distances(x, P: LbcsParameters, joints=None, sides=None):
    """The minimum-distance technique at x: closest points of every body to every obstacle.

    Args:
        x: the state (floats or AutoDiffXd).
        joints, sides: ``joint_positions(x)`` and ``platform_sides(x)`` if already at hand.

    Returns:
        (spheres, rods), each a :class:`geometry.ClosestPoints` with rows front, rear, right,
        left, link 1..n (ERRATA E6).
    """
    joints = joint_positions(x, P.robot) if joints is None else joints
    sides = platform_sides(x, P.robot) if sides is None else sides
    spheres = geometry.closest_points_to_spheres(
        *sides, joints[:-1], joints[1:], P.sphere_centers
    )
    rods = geometry.closest_points_to_rods(
        *sides, joints[:-1], joints[1:], P.rod_starts, P.rod_ends
    )
    return spheres, rods


def _point_gradient(x, P, joints, u_prime, plat_p, plat_g, link_p, link_g, link_lam, end_g):
    """Maps point forces to the gradient wrt (x0, y0, ϑ, θ0..θn).

    Each force g at a point p contributes gᵀ ∂p/∂q (ERRATA E6, envelope theorem).

    Args:
        joints: (n+1, 3) the anchor and the link ends (``joint_positions``).
        plat_p, plat_g: (K, 3) points on the platform and forces there.
        link_p, link_g: (n, N, 3) points on link i and forces there; link_lam: (n, N), their
            fraction along the link.
        end_g: (n, 3) forces at the far end of each link.

    Returns:
        (n+4,) gradient wrt (x0, y0, ϑ, θ0, ..., θn).
    """
    n = P.n
    out = np.zeros(n + 4, dtype=np.result_type(x, plat_g))
    # the centre of rotation of ϑ and θ0 is the vertical axis through (x0, y0)
    torque_p = (plat_p[:, 1] - x[1]) * plat_g[:, 0] - (plat_p[:, 0] - x[0]) * plat_g[:, 1]
    link_f = link_g.sum(axis=1)  # (n, 3)
    link_r = link_p[..., :2] - x[:2]
    torque_arm = (link_r[..., 1] * link_g[..., 0] - link_r[..., 0] * link_g[..., 1]).sum()
    ends = joints[1:]
    torque_arm += ((ends[:, 1] - x[1]) * end_g[:, 0] - (ends[:, 0] - x[0]) * end_g[:, 1]).sum()
    force = plat_g.sum(axis=0) + link_f.sum(axis=0) + end_g.sum(axis=0)
    out[0], out[1] = force[0], force[1]
    out[2] = -torque_p.sum() - torque_arm
    out[3] = -torque_arm
    # θj moves link j and everything beyond it: link j's points by λ ℓj u'_j, later ones by ℓj u'_j
    beyond = np.cumsum((link_f + end_g)[::-1], axis=0)[::-1]  # Σ_{i ≥ j}
    own = (link_lam[..., None] * link_g).sum(axis=1) + end_g
    lever = beyond - link_f - end_g + own
    out[4:] = np.asarray(P.robot.link_lengths) * np.einsum("jk,jk->j", u_prime, lever)
    return out


@dataclasses.dataclass
class _Terms:
    """The values of the potentials at one state (floats, or AutoDiffXd objects)."""

    joints: np.ndarray
    sides: tuple
    corners: np.ndarray
    dxy: np.ndarray
    d2: object
    e_E: np.ndarray
    E2: object
    h: object
    k3: object
    dh_dd2: object
    dk3_dd2: object
    dtheta: np.ndarray
    sum_dtheta2: object
    G: object
    U: np.ndarray
    S: np.ndarray
    rel: np.ndarray
    W: np.ndarray
    R: np.ndarray
    B: np.ndarray
    H: np.ndarray
    n_corners: int
    sphere_terms: np.ndarray  # (n+4, q): each pair's 1/W (χ/W with a barrier range)
    rod_terms: np.ndarray  # (n+4, m): 1/R, or χ/R
    #: with a barrier range, each pair's gradient factor k of ∇(χ/W) = k (p_body − p_obstacle),
    #: spheres and rods (:func:`_obstacle_terms`); None without one (the paper's −1/W²)
    obstacle_factors: tuple | None
    A: object
    L: object
    spheres: geometry.ClosestPoints
    rods: geometry.ClosestPoints


def _terms(x, P: LbcsParameters, phase: int) -> _Terms:
    """Every potential of (4)–(12) at x.

    Written with NumPy operations only, so that it runs on arrays of AutoDiffXd as well
    (``pydrake.autodiffutils``): the tests and benchmarks differentiate L through it.
    """
    n = P.n
    idx = StateIndex(n)
    v, varpi = x[3], x[4]
    theta, omega = x[idx.theta], x[idx.omega]

    joints = joint_positions(x, P.robot)
    sides = platform_sides(x, P.robot)
    corners = platform_corners(x, P.robot)

    # attraction (4), (5), G, with the two-step weights (ERRATA E1–E3, E11)
    dxy = x[:2] - P.pseudo_target
    d2 = dxy @ dxy
    e_E = joints[-1] - P.target
    E2 = e_E @ e_E
    h, k3, dh_dd2, dk3_dd2 = _weights(P.two_step, phase, d2, P)
    dtheta = theta - P.theta_initial
    sum_dtheta2 = dtheta @ dtheta
    G = 0.5 * d2 + 0.5 * h * E2

    # artificial obstacles (6), (7)
    U = 0.5 * np.concatenate(
        [[P.v_max**2 - v * v, P.varpi_max**2 - varpi * varpi], P.u_max**2 - omega * omega]
    )
    rel = theta[2:] - theta[1:-1]  # θi − θi−1, i = 2..n
    abs_rel = np.abs(rel)
    S = np.concatenate([[theta[1], math.pi - theta[1]], abs_rel, math.pi - abs_rel])

    # fixed obstacles (8), (9) by the minimum-distance technique (ERRATA E6)
    sph, rod = minimum_distances(x, P, joints, sides)
    W = 0.5 * (sph.distance**2 - P.sphere_radii**2)
    R = 0.5 * (rod.distance**2 - P.rod_radii**2)

    # workspace (10), (11); ERRATA E5: the printed H bound the two right-hand corners
    ends = joints[1:]
    zero = 0.0 * ends[:, 2]
    B = np.stack(
        [ends[:, 0] + P.eta[0], P.eta[0] - ends[:, 0], ends[:, 1] + P.eta[1],
         P.eta[1] - ends[:, 1], ends[:, 2] + zero, P.eta[2] - ends[:, 2]],
        axis=1,
    )
    H = np.concatenate([corners + P.eta[:2], P.eta[:2] - corners], axis=1)[:, [0, 2, 1, 3]]
    n_corners = 4 if P.bound_all_corners else 2

    if P.barrier_range > 0.0:  # ERRATA E22: each pair's term fades out beyond the range
        sphere_terms, kW = _obstacle_terms(sph, P.sphere_radii, W, P.barrier_range)
        rod_terms, kR = _obstacle_terms(rod, P.rod_radii, R, P.barrier_range)
        factors = (kW, kR)
    else:
        sphere_terms, rod_terms, factors = 1.0 / W, 1.0 / R, None
    A = (
        P.velocity_limits * np.sum(1.0 / U)
        + P.joint_limits * np.sum(1.0 / S)
        + P.sphere_avoidance * np.sum(sphere_terms)
        + P.rod_avoidance * np.sum(rod_terms)
        + P.arm_workspace * np.sum(1.0 / B)
        + P.platform_workspace * np.sum(1.0 / H[:n_corners])
    )
    L = (
        0.5 * d2
        + 0.5 * (v * v + varpi * varpi)
        + 0.5 * h * E2
        + 0.5 * (omega @ omega)
        + 0.5 * P.angle_restoring * k3 * sum_dtheta2
        + G * A
    )
    if P.speed_floor > 0.0:  # ERRATA E25: speed barriers that do not fade with G
        L = L + speed_floor_term(U, P)
    return _Terms(joints, sides, corners, dxy, d2, e_E, E2, h, k3, dh_dd2, dk3_dd2, dtheta,
                  sum_dtheta2, G, U, S, rel, W, R, B, H, n_corners, sphere_terms, rod_terms,
                  factors, A, L, sph, rod)


def rest_speed_barriers(P: LbcsParameters) -> np.ndarray:
    """U (6) at rest, ½ (v_max², ϖ_max², u_max², …): each speed barrier's largest value."""
    return 0.5 * P.speed_limits**2


class SpeedRatio:
    """max(|v|/v_max, |ϖ|/ϖ_max, |ωi|/u_max) of a state (an array or a list of its floats):
    the largest ratio of a speed to its limit, with the limits read once."""

    def __init__(self, P: LbcsParameters):
        self._omega = slice(6 + P.n, 7 + 2 * P.n)  # StateIndex(n).omega
        self._v_max, self._varpi_max, self._u_max = (float(P.v_max), float(P.varpi_max),
                                                     float(P.u_max))

    def __call__(self, x) -> float:
        return max(abs(x[3]) / self._v_max, abs(x[4]) / self._varpi_max,
                   max(map(abs, x[self._omega])) / self._u_max)


def speed_floor_term(U, P: LbcsParameters):
    """γ α Σ (1/U − 1/U(rest)) (ERRATA E25): zero at rest, positive in motion, unbounded at
    a speed limit, and free of the position, so it adds no force; its ∂/∂v is γ α v/U²."""
    return P.speed_floor * P.velocity_limits * np.sum(1.0 / U - 1.0 / rest_speed_barriers(P))


def speed_weight(G, P: LbcsParameters):
    """What the speed barriers' 1/U weigh in L: G (12), or G + γ with a speed floor (E25)."""
    return G + P.speed_floor if P.speed_floor > 0.0 else G


def lyapunov(x, P: LbcsParameters, phase: int = 1):
    """L (12) alone. Accepts an array of AutoDiffXd as well as floats."""
    x = np.asarray(x)
    if x.dtype != object:
        x = x.astype(float)
    return _terms(x, P, phase).L


def _law(x, P: LbcsParameters, t: _Terms):
    """∇L, the law's gradient, law (13), dL/dt and the dissipation from the terms at x.

    Generic in the scalar type: NumPy operations only, arrays of x's dtype (float, or object
    for AutoDiffXd), no casts to float, so :func:`control_law` differentiates through it.

    Returns:
        (gradient, law_gradient, control, lyapunov_rate, dissipation).
    """
    n = P.n
    idx = StateIndex(n)
    robot = P.robot
    dtype = x.dtype
    v, varpi = x[3], x[4]
    theta, omega = x[idx.theta], x[idx.omega]
    yaw = x[2] + theta[0]
    joints, corners, dxy, e_E = t.joints, t.corners, t.dxy, t.e_E
    E2, h, k3, G, A = t.E2, t.h, t.k3, t.G, t.A
    dh_dd2, dk3_dd2, dtheta, sum_dtheta2 = t.dh_dd2, t.dk3_dd2, t.dtheta, t.sum_dtheta2
    U, S, rel, W, R, B, H, n_corners = t.U, t.S, t.rel, t.W, t.R, t.B, t.H, t.n_corners
    sph, rod = t.spheres, t.rods
    u_prime = link_direction_derivatives(yaw, theta[1:])
    alpha, beta = P.velocity_limits, P.joint_limits
    zeta, xi, vsig, mu = P.sphere_avoidance, P.rod_avoidance, P.arm_workspace, P.platform_workspace
    kappa = P.angle_restoring

    # ---- the gradient ----
    grad = np.zeros(idx.size, dtype=dtype)
    # velocities: ∂L/∂v = v (1 + G α/U1²), likewise ϖ and ωi (ERRATA E1); G + γ with a
    # speed floor (E25)
    denominators = 1.0 + speed_weight(G, P) * alpha / U**2
    grad[3] = v * denominators[0]
    grad[4] = varpi * denominators[1]
    grad[idx.omega] = omega * denominators[2:]

    # point forces: G ∇A for the obstacle and workspace terms, (1 + A) ∇(h/2 E²) at p_WE
    if t.obstacle_factors is not None:  # ERRATA E22
        kW, kR = t.obstacle_factors
        gW = (zeta * G * kW)[..., None] * (sph.body_points - sph.obstacle_points)
        gR = (xi * G * kR)[..., None] * (rod.body_points - rod.obstacle_points)
    else:
        gW = (-zeta * G / W**2)[..., None] * (sph.body_points - sph.obstacle_points)
        gR = (-xi * G / R**2)[..., None] * (rod.body_points - rod.obstacle_points)
    inv_B2 = 1.0 / B**2
    end_g = -vsig * G * (inv_B2[:, 0::2] - inv_B2[:, 1::2])
    end_g[-1] += (1.0 + A) * h * e_E
    inv_H2 = 1.0 / H[:n_corners] ** 2
    corner_g = np.zeros((n_corners, 3), dtype=dtype)
    corner_g[:, :2] = -mu * G * (inv_H2[:, 0::2] - inv_H2[:, 1::2])
    corner_p = np.zeros((n_corners, 3), dtype=dtype)
    corner_p[:, :2] = corners[:n_corners]

    plat_p = np.concatenate([sph.body_points[:4].reshape(-1, 3), rod.body_points[:4].reshape(-1, 3), corner_p])
    plat_g = np.concatenate([gW[:4].reshape(-1, 3), gR[:4].reshape(-1, 3), corner_g])
    link_p = np.concatenate([sph.body_points[4:], rod.body_points[4:]], axis=1)
    link_g = np.concatenate([gW[4:], gR[4:]], axis=1)
    u = link_directions(yaw, theta[1:])
    lengths = np.asarray(robot.link_lengths)
    link_lam = np.einsum("jnk,jk->jn", link_p - joints[:-1, None, :], u) / lengths[:, None]
    q_grad = _point_gradient(x, P, joints, u_prime, plat_p, plat_g, link_p, link_g, link_lam,
                             end_g)

    # (1 + A) ∇(½ d²): V1 and A ∇G
    q_grad[0:2] += (1.0 + A) * dxy
    # V3: κ k3 (θ − θ(0))
    q_grad[3:] += kappa * k3 * dtheta
    # G ∇(β Σ 1/S), (7a–d)
    inv_S2 = 1.0 / S**2
    q_grad[4] += beta * G * (inv_S2[1] - inv_S2[0])
    if n > 1:
        k_rel = beta * G * np.sign(rel) * (inv_S2[n + 1 :] - inv_S2[2 : n + 1])
        q_grad[5:] += k_rel  # θi, i = 2..n
        q_grad[4:-1] -= k_rel  # θi−1
    grad[0:3] = q_grad[0:3]
    grad[idx.theta] = q_grad[3:]

    # ∂L/∂h · ∇h: ∂L/∂h = E²/2 (1 + A) + κ/2 Σ(θ−θ(0))² ∂k3/∂h; ∇h = dh/d(d²) · 2 (x0−τ1, y0−τ2)
    grad_h = np.zeros(2)
    if dh_dd2 != 0.0:
        dL_dd2 = 0.5 * E2 * (1.0 + A) * dh_dd2 + 0.5 * kappa * sum_dtheta2 * dk3_dd2
        grad_h = dL_dd2 * 2.0 * dxy
    grad[0:2] += grad_h
    if P.two_step == "gain_scheduled":  # h_c is a gain in the law (ERRATA E11)
        law_grad = grad.copy()
        law_grad[0:2] -= grad_h
    else:
        law_grad = grad

    # ---- law (13) ----
    delta = P.convergence
    c, s = np.cos(x[2]), np.sin(x[2])
    half = 0.5 * robot.axle_distance
    control = np.empty(idx.control_size, dtype=dtype)
    control[0] = -(delta * v + law_grad[0] * c + law_grad[1] * s) / denominators[0]
    control[1] = -(
        delta * varpi - law_grad[0] * half * s + law_grad[1] * half * c + law_grad[2]
    ) / denominators[1]
    control[2:] = -(delta * omega + law_grad[idx.theta]) / denominators[2:]

    rate = grad @ dynamics(x, control, robot)
    dissipation = -delta * (v * v + varpi * varpi + omega @ omega)
    return grad, law_grad, control, rate, dissipation


def _as_state(x) -> np.ndarray:
    """x as an array: float, or object (AutoDiffXd, Expression) as given."""
    x = np.asarray(x)
    return x if x.dtype == object else x.astype(float)


def _clearance(t: _Terms, P: LbcsParameters) -> np.ndarray:
    """(q+m,) per obstacle, the minimum over bodies of distance − radius [ft]."""
    return np.concatenate(
        [
            (t.spheres.distance - P.sphere_radii).min(axis=0, initial=np.inf),
            (t.rods.distance - P.rod_radii).min(axis=0, initial=np.inf),
        ]
    )


def control_law(x, P: LbcsParameters, phase: int = 1):
    """Law (13) for any scalar type: (control, L, dL/dt, dissipation) at state x.

    The same code as :func:`evaluate` (:func:`_terms` and :func:`_law`), without the
    bookkeeping; on an array of AutoDiffXd every result carries the derivatives.

    Args:
        x: the state (2n+7,): floats, or an object array of AutoDiffXd.
        P: the parameters.
        phase: the latched mode's phase; ignored by the other modes.

    Returns:
        (control (n+3,), L, dL/dt = ∇L·f(x, u), dissipation), of x's scalar type.
    """
    x = _as_state(x)
    t = _terms(x, P, phase)
    _, _, control, rate, dissipation = _law(x, P, t)
    return control, t.L, rate, dissipation


def evaluate(x, P: LbcsParameters, phase: int = 1) -> Evaluation:
    """L (12), ∇L, law (13) and the bookkeeping at state x.

    Args:
        x: the state (2n+7,) in the paper's order.
        P: the parameters.
        phase: the latched mode's discrete phase (1 before the switch, 2 after); ignored by
            the other modes.
    """
    x = np.asarray(x, dtype=float)
    t = _terms(x, P, phase)
    grad, law_grad, control, rate, dissipation = _law(x, P, t)
    return Evaluation(
        lyapunov=float(t.L),
        gradient=grad,
        law_gradient=law_grad,
        control=control,
        lyapunov_rate=float(rate),
        dissipation=float(dissipation),
        auxiliary=float(t.G),
        h=float(t.h),
        pseudo_target_distance=math.sqrt(t.d2),
        end_effector=t.joints[-1],
        end_effector_error=math.sqrt(t.E2),
        joints=t.joints,
        avoidance=AvoidanceFunctions(U=t.U, S=t.S, W=t.W, R=t.R, B=t.B, H=t.H),
        spheres=t.spheres,
        rods=t.rods,
        clearance=_clearance(t, P),
        bounded_corners=t.n_corners,
    )


class LawEvaluation:
    """What the controller's outputs and the run's monitor read at one state: the one type
    of ``LbcsController.cached_evaluation``, from the compiled kernel
    (:func:`kernel.FastEvaluation`: its subclass :class:`kernel.KernelEvaluation` decodes the
    fields from the kernel's packed result when they are read), from :func:`evaluate` or, for
    AutoDiffXd, from :func:`law_evaluation`.

    ``control``, ``lyapunov``, ``lyapunov_rate``, ``dissipation`` and ``clearance`` have the
    state's scalar type; the diagnostics (``pseudo_target_distance``, ``end_effector_error``,
    ``in_domain``, ``min_joint_margin``, ``min_workspace_margin``, ``barrier_margins``) are
    floats, of the state's values.
    """

    __slots__ = ("barrier_margins", "clearance", "control", "dissipation", "end_effector_error",
                 "in_domain", "lyapunov", "lyapunov_rate", "min_joint_margin",
                 "min_workspace_margin", "pseudo_target_distance")

    def __init__(self, **fields):
        for name in self.__slots__:
            setattr(self, name, fields.pop(name))
        if fields:
            raise TypeError(f"LawEvaluation: unknown fields {sorted(fields)}")

    @classmethod
    def from_evaluation(cls, ev: Evaluation, **outputs) -> LawEvaluation:
        """The fields of a full :class:`Evaluation`; ``outputs`` replace its control, L, dL/dt,
        dissipation or clearance."""
        fields = {
            "control": ev.control, "lyapunov": ev.lyapunov, "lyapunov_rate": ev.lyapunov_rate,
            "dissipation": ev.dissipation, "clearance": ev.clearance,
            "pseudo_target_distance": ev.pseudo_target_distance,
            "end_effector_error": ev.end_effector_error,
            "in_domain": bool(ev.in_domain and math.isfinite(ev.lyapunov)),
            "min_joint_margin": ev.min_joint_margin, "min_workspace_margin": ev.min_workspace_margin,
            "barrier_margins": ev.barrier_margins,
        }
        fields.update(outputs)
        return cls(**fields)


def law_evaluation(x, P: LbcsParameters, phase: int = 1) -> LawEvaluation:
    """The :class:`LawEvaluation` at x for any scalar type, from the NumPy reference.

    On floats, the fields of :func:`evaluate`. On an object array (AutoDiffXd) the outputs
    come from :func:`control_law` with their derivatives, the diagnostics from
    :func:`evaluate` at the values.
    """
    x = _as_state(x)
    if x.dtype != object:
        return LawEvaluation.from_evaluation(evaluate(x, P, phase))
    values = np.array([_value(a) for a in x])
    t = _terms(x, P, phase)
    _, _, control, rate, dissipation = _law(x, P, t)
    return LawEvaluation.from_evaluation(
        evaluate(values, P, phase), control=control, lyapunov=t.L, lyapunov_rate=rate,
        dissipation=dissipation, clearance=_clearance(t, P),
    )


def _value(a) -> float:
    """The value of a scalar: a float, or an AutoDiffXd's value."""
    return float(a.value()) if hasattr(a, "value") else float(a)


def phase_of(x, P: LbcsParameters) -> int:
    """The geometric phase: 2 inside the switch disc d ≤ c, else 1 (exact, gain_scheduled)."""
    d2 = (x[0] - P.pseudo_target[0]) ** 2 + (x[1] - P.pseudo_target[1]) ** 2
    return 2 if d2 <= P.switch_distance**2 else 1  # any scalar type: compares its value


# ---- the domain D (section 6.1) and its margins, by name ----


def constraint_families(ev: Evaluation, P: LbcsParameters):
    """Every avoidance function with a readable name, as (names, values) per family.

    The platform's four corners are always checked against the walls, whatever
    ``bound_all_corners`` (ERRATA E5).
    """
    n = P.n
    a = ev.avoidance
    bodies = body_names(n)
    speed_names = ["U1 (|v| < v_max)", "U2 (|ϖ| < ϖ_max)"] + [
        f"U{3 + i} (|ω{i}| < u_max)" for i in range(n + 1)
    ]
    angle_names = ["S1 (θ1 > 0)", "S2 (θ1 < π)"]
    angle_names += [f"S{i + 1} (links {i - 1} and {i} fully stretched)" for i in range(2, n + 1)]
    angle_names += [f"S{i + n} (links {i - 1} and {i} fold back)" for i in range(2, n + 1)]
    q, m = a.W.shape[1], a.R.shape[1]
    sphere_names = [f"W (platform side '{b}' / sphere {k + 1})" if j < 4 else f"W ({b} / sphere {k + 1})"
                    for j, b in enumerate(bodies) for k in range(q)]
    rod_names = [f"R (platform side '{b}' / rod {k + 1})" if j < 4 else f"R ({b} / rod {k + 1})"
                 for j, b in enumerate(bodies) for k in range(m)]
    walls = ["x ≥ −η1", "x ≤ η1", "y ≥ −η2", "y ≤ η2", "z ≥ 0", "z ≤ η3"]
    arm_names = [f"B (end of link {i + 1}: {w})" for i in range(n) for w in walls]
    corner_names = [f"H ({c} corner: {w})" for c in CORNER_NAMES for w in walls[:4]]
    return [
        ("speed", speed_names, a.U),
        ("joint angle", angle_names, a.S),
        ("sphere", sphere_names, a.W.ravel()),
        ("rod", rod_names, a.R.ravel()),
        ("arm workspace", arm_names, a.B.ravel()),
        ("platform workspace", corner_names, a.H.ravel()),
    ]


def worst_constraint(ev: Evaluation, P: LbcsParameters):
    """The smallest avoidance function: (name, value)."""
    best = ("", math.inf)
    for _, names, values in constraint_families(ev, P):
        if len(values):
            k = int(np.argmin(values))
            if values[k] < best[1]:
                best = (names[k], float(values[k]))
    return best


def is_in_domain(ev: Evaluation) -> bool:
    """True when every avoidance function is positive and finite."""
    a = ev.avoidance
    return all(
        (arr.size == 0) or (np.all(np.isfinite(arr)) and arr.min() > 0.0)
        for arr in (a.U, a.S, a.W, a.R, a.B, a.H)
    )
