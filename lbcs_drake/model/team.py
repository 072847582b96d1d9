"""A team of mobile manipulators under one Lyapunov function: the robots avoid each other.

Pure NumPy, generic in the scalar type like :mod:`potentials` (floats, or object arrays of
AutoDiffXd). Robot a has its own state x_a, parameters P_a (its goal, obstacles, gains) and
phase, and its own L_a (12). The team adds, for every two robots a < b, avoidance terms
between their bodies, built as (8)–(9) build the obstacle terms (the minimum-distance
technique, ERRATA E6):

===================  ==========================================  ==========
bodies               closest points                              r of Q
===================  ==========================================  ==========
platform–platform    the two footprints in the plane (one term)   2 r_p
side face–link       segment–rectangle, as a rod against a side   r_p + r_l
link–link            segment–segment, as a rod against a link     2 r_l
===================  ==========================================  ==========

Both platforms stand on the ground, from z = 0 to their heights a, so their vertical extents
always overlap and the distance between the two boxes is the planar distance between their
safety rectangles (ℓ0 + 2ε by w): one term per pair of robots, not sixteen side–side terms
that would count the near corner up to four times. A link against the other robot's
platform is a rod against it: one term per side face (4 per link), so, as for a rod, only
the faces are seen, not the open top of the box. Each pair of bodies at distance d has the
avoidance function Q = ½ (d² − r²), like W (8) and R (9), with r_p and r_l the platforms'
and the links' radii of :class:`PairParameters`, and the term ξ_p/Q (ξ_p χ/Q with a barrier
range, ERRATA E22). Where two edges or links are parallel the minimum distance has a kink
(ERRATA E7: two platforms side by side with one heading); any minimiser is taken, and the
gradient there is one of the one-sided slopes.

The team's Lyapunov function is

    L_team = Σ_a L_a(x_a) + Σ_{a<b} (G_a + G_b) A_ab,   A_ab = ξ_p Σ_{bodies} 1/Q,

the pair's terms multiplied by the sum of the two robots' auxiliary functions G. Why the
sum: L_team = Σ_a [L_a + G_a Σ_{b≠a} A_ab], so each robot simply counts the other robots'
bodies among the obstacles of its own (12), multiplied by its own G, and every property of
the single-robot argument carries over robot by robot: L_team ≥ 0 on the team's domain (every
own avoidance function and every Q positive); L_team = 0 exactly where every L_a = 0, i.e.
at the team's goal, provided the robots' goal poses keep their bodies apart (Q > 0, A_ab
finite), for then G_a = G_b = 0 there; and L_team grows without bound as two bodies meet
while either robot is away from its goal. A product G_a G_b would vanish as soon as one robot
reached its goal, and a parked robot would become transparent to the other; the sum keeps
the barrier up while either robot still has somewhere to go (both at their goals, nothing is
left to move). The two robots see the same pair with the same weight, so the terms are
symmetric in a and b.

The team's law is law (13) for each robot with the gradient of L_team with respect to that
robot's state: ∂L_team/∂x_a = ∇L_a with A_a replaced by A_a + Σ_b A_ab (the ∇G_a part),
plus (G_a + G_b) ξ_p ∇_a(1/Q) at every pair of bodies, a force at the closest point on
robot a mapped by its body's Jacobian (envelope theorem, E6; ``potentials._point_gradient``).
The pair terms depend on positions only, so ∂L_team/∂v_a = v_a (1 + G_a α/U1²) as before and
law (13)'s denominators are robot a's own. Then, exactly as in theorem 6.1,

    dL_team/dt = Σ_a ∇_a L_team · f(x_a, u_a) = −Σ_a (δ v_a² + δ ϖ_a² + Σ δ ω_ai²).

A team of one robot is the plain scheme: the same L, gradient and law (13) as
:func:`potentials.evaluate`, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from lbcs_drake.model import geometry, potentials
from lbcs_drake.model.kinematics import (
    StateIndex,
    dynamics,
    joint_positions,
    link_direction_derivatives,
    link_directions,
    platform_axes,
    platform_sides,
)
from lbcs_drake.model.potentials import (
    LbcsParameters,
    _as_state,
    _law,
    _obstacle_terms,
    _point_gradient,
    _terms,
    speed_weight,
)

#: The kinds of body pairs between two robots a and b, in the order of
#: :class:`PairDistances`' fields: a's platform–b's platform, a's side faces–b's links,
#: a's links–b's side faces, a's links–b's links.
PAIR_KINDS = ("platforms", "sides_links", "links_sides", "links_links")


@dataclasses.dataclass(frozen=True)
class PairParameters:
    """The terms between two robots' bodies (one set of values for every pair, ERRATA E4)."""

    gain: float  # ξ_p, the gain of every pair term (the family of ζ and ξ in (12))
    platform_radius: float = 0.0  # r_p, kept clear around each safety rectangle [ft]
    link_radius: float = 0.0  # r_l, each link's radius [ft]
    #: the pair terms fade out beyond this clearance (ERRATA E22); 0: every pair everywhere [ft]
    barrier_range: float = 0.0

    def __post_init__(self):
        if not self.gain > 0.0:
            raise ValueError(f"the pair gain must be positive, got {self.gain}")
        if self.platform_radius < 0.0 or self.link_radius < 0.0:
            raise ValueError(
                f"radii must be ≥ 0, got platform {self.platform_radius}, link {self.link_radius}"
            )

    @classmethod
    def from_parameters(cls, P: LbcsParameters, platform_radius: float = 0.0,
                        link_radius: float = 0.0) -> PairParameters:
        """The pair terms with a robot's rod gain ξ and barrier range."""
        return cls(gain=P.rod_avoidance, platform_radius=platform_radius,
                   link_radius=link_radius, barrier_range=P.barrier_range)

    def radii(self) -> tuple[float, float, float, float]:
        """r of Q = ½ (d² − r²) for each of :data:`PAIR_KINDS` [ft]."""
        side_link = self.platform_radius + self.link_radius
        return 2.0 * self.platform_radius, side_link, side_link, 2.0 * self.link_radius


@dataclasses.dataclass
class PairDistances:
    """The minimum-distance technique between robots a and b.

    Each field is a :class:`geometry.ClosestPoints` whose ``body_points`` lie on robot a and
    ``obstacle_points`` on robot b.

    Attributes:
        platforms: (1, 1) the two safety rectangles, in the plane z = 0.
        sides_links: (4, n_b) a's side faces (front, rear, right, left) against b's links.
        links_sides: (n_a, 4) a's links against b's side faces.
        links_links: (n_a, n_b) a's links against b's links.
    """

    platforms: geometry.ClosestPoints
    sides_links: geometry.ClosestPoints
    links_sides: geometry.ClosestPoints
    links_links: geometry.ClosestPoints

    def kinds(self) -> tuple[geometry.ClosestPoints, ...]:
        """The four fields in :data:`PAIR_KINDS` order."""
        return self.platforms, self.sides_links, self.links_sides, self.links_links

    def swapped(self) -> PairDistances:
        """The same pairs seen from robot b (its points first)."""

        def swap(cp, transpose):
            axes = (1, 0, 2)
            body, obstacle = cp.obstacle_points, cp.body_points
            if transpose:
                body, obstacle = body.transpose(axes), obstacle.transpose(axes)
            return geometry.ClosestPoints(body, obstacle, cp.distance.T if transpose
                                          else cp.distance)

        return PairDistances(swap(self.platforms, False), swap(self.links_sides, True),
                             swap(self.sides_links, True), swap(self.links_links, True))


def _distance(body, other):
    diff = body - other
    dist2 = np.einsum("...k,...k->...", diff, diff)
    # np.sqrt of an object array calls each element's .sqrt(), which floats lack.
    return np.sqrt(dist2) if dist2.dtype != object else dist2**0.5


def _closest(body, other) -> geometry.ClosestPoints:
    return geometry.ClosestPoints(body, other, _distance(body, other))


def _footprint(x, P: LbcsParameters):
    """The platform's safety rectangle on the ground: centre and half-extent vectors, (3,)."""
    h, r = platform_axes(x[2])
    robot = P.robot
    return np.array([x[0], x[1], 0.0 * x[0]]), robot.half_length * h, robot.half_width * r


@dataclasses.dataclass
class _Robot:
    """One robot's state, parameters and terms (:func:`potentials._terms`)."""

    x: np.ndarray
    P: LbcsParameters
    terms: object


def _pair_distances(a: _Robot, b: _Robot) -> PairDistances:
    return _closest_pairs(a.x, a.P, a.terms.joints, a.terms.sides,
                          b.x, b.P, b.terms.joints, b.terms.sides)


def _closest_pairs(xa, Pa, ja, sides_a, xb, Pb, jb, sides_b) -> PairDistances:
    (sca, sua, sea), (scb, sub, seb) = sides_a, sides_b
    pa, pb = geometry.closest_points_coplanar_rectangles(*_footprint(xa, Pa),
                                                         *_footprint(xb, Pb))
    on_b_link, on_a_side = geometry.closest_points_segment_rectangle(
        jb[None, :-1], jb[None, 1:], sca[:, None], sua[:, None], sea[:, None]
    )
    on_a_link, on_b_side = geometry.closest_points_segment_rectangle(
        ja[:-1, None], ja[1:, None], scb[None], sub[None], seb[None]
    )
    la, lb, _, _ = geometry.closest_points_segment_segment(
        ja[:-1, None], ja[1:, None], jb[None, :-1], jb[None, 1:]
    )
    return PairDistances(
        platforms=_closest(pa.reshape(1, 1, 3), pb.reshape(1, 1, 3)),
        sides_links=_closest(on_a_side, on_b_link),
        links_sides=_closest(on_a_link, on_b_side),
        links_links=_closest(la, lb),
    )


def pair_distances(x_a, P_a: LbcsParameters, x_b, P_b: LbcsParameters) -> PairDistances:
    """The closest points between the bodies of robots a and b (states x_a, x_b).

    Args:
        x_a, x_b: the robots' states: floats, or object arrays of AutoDiffXd.
        P_a, P_b: their parameters (only the robots' dimensions are read).
    """
    x_a, x_b = _as_state(x_a), _as_state(x_b)
    return _closest_pairs(
        x_a, P_a, joint_positions(x_a, P_a.robot), platform_sides(x_a, P_a.robot),
        x_b, P_b, joint_positions(x_b, P_b.robot), platform_sides(x_b, P_b.robot),
    )


@dataclasses.dataclass
class PairTerms:
    """The avoidance terms between robots a < b.

    Attributes:
        a, b: the robots' indices in the team.
        distances: the closest points, robot a's first.
        avoidance: Q = ½ (d² − r²) for each of :data:`PAIR_KINDS`, shaped as the distances;
            all must be > 0 in the team's domain.
        terms: ξ_p/Q (ξ_p χ/Q with a barrier range) for each kind.
        factors: for each kind, k of ∇(ξ_p χ/Q) = k (p_a − p_b) at a's point (−ξ_p/Q²
            without a barrier range).
        A: A_ab = the sum of ``terms``; the pair adds (G_a + G_b) A_ab to L.
        radii: r of each kind [ft] (:meth:`PairParameters.radii`).
    """

    a: int
    b: int
    distances: PairDistances
    avoidance: tuple
    terms: tuple
    factors: tuple
    A: object
    radii: tuple

    @property
    def clearance(self) -> float:
        """The smallest d − r over the pair's bodies [ft], of the values."""
        return min(
            min(_value(c) for c in np.ravel(cp.distance - r))
            for cp, r in zip(self.distances.kinds(), self.radii, strict=True)
            if cp.distance.size
        )


def _pair_terms(a: int, b: int, distances: PairDistances, pair: PairParameters) -> PairTerms:
    radii = pair.radii()
    avoidance, terms, factors = [], [], []
    for cp, r in zip(distances.kinds(), radii, strict=True):
        Q = 0.5 * (cp.distance**2 - r * r)
        if pair.barrier_range > 0.0:  # ERRATA E22
            term, k = _obstacle_terms(cp, r, Q, pair.barrier_range)
        else:
            term, k = 1.0 / Q, -1.0 / Q**2
        avoidance.append(Q)
        terms.append(pair.gain * term)
        factors.append(pair.gain * k)
    A = sum(np.sum(term) for term in terms)
    return PairTerms(a, b, distances, tuple(avoidance), tuple(terms), tuple(factors), A, radii)


def _pair_gradient(robot: _Robot, cps, factors, weight):
    """∂/∂x of weight · Σ (pair terms) at robot's points, as a state-sized vector.

    Args:
        robot: the robot whose points are ``body_points``.
        cps: the pair's :class:`PairDistances`, seen from this robot (its points first).
        factors: k per kind, ∇(term) = k (p_robot − p_other).
        weight: G_a + G_b.
    """
    x, P, t = robot.x, robot.P, robot.terms
    n, idx = P.n, StateIndex(P.n)
    platforms, sides_links, links_sides, links_links = cps.kinds()
    k_pp, k_sl, k_ls, k_ll = factors

    def force(cp, k):
        return (weight * k)[..., None] * (cp.body_points - cp.obstacle_points)

    plat_p = np.concatenate([platforms.body_points.reshape(-1, 3),
                             sides_links.body_points.reshape(-1, 3)])
    plat_g = np.concatenate([force(platforms, k_pp).reshape(-1, 3),
                             force(sides_links, k_sl).reshape(-1, 3)])
    link_p = np.concatenate([links_sides.body_points, links_links.body_points], axis=1)
    link_g = np.concatenate([force(links_sides, k_ls), force(links_links, k_ll)], axis=1)
    theta = x[idx.theta]
    yaw = x[2] + theta[0]
    u = link_directions(yaw, theta[1:])
    lengths = np.asarray(P.robot.link_lengths)
    joints = t.joints
    link_lam = np.einsum("jnk,jk->jn", link_p - joints[:-1, None, :], u) / lengths[:, None]
    end_g = np.zeros((n, 3), dtype=np.result_type(x, plat_g))
    q_grad = _point_gradient(x, P, joints, link_direction_derivatives(yaw, theta[1:]),
                             plat_p, plat_g, link_p, link_g, link_lam, end_g)
    grad = np.zeros(idx.size, dtype=q_grad.dtype)
    grad[0:3] = q_grad[0:3]
    grad[idx.theta] = q_grad[3:]
    return grad


def _law_13(x, P: LbcsParameters, t, law_grad):
    """Law (13) from a gradient, with the robot's own denominators 1 + G α/U² (G + γ with a
    speed floor, E25): the same operations as ``potentials._law``, so a team of one matches
    it bit for bit."""
    idx = StateIndex(P.n)
    v, varpi, omega = x[3], x[4], x[idx.omega]
    denominators = 1.0 + speed_weight(t.G, P) * P.velocity_limits / t.U**2
    delta = P.convergence
    c, s = np.cos(x[2]), np.sin(x[2])
    half = 0.5 * P.robot.axle_distance
    control = np.empty(idx.control_size, dtype=x.dtype)
    control[0] = -(delta * v + law_grad[0] * c + law_grad[1] * s) / denominators[0]
    control[1] = -(
        delta * varpi - law_grad[0] * half * s + law_grad[1] * half * c + law_grad[2]
    ) / denominators[1]
    control[2:] = -(delta * omega + law_grad[idx.theta]) / denominators[2:]
    return control


@dataclasses.dataclass
class TeamEvaluation:
    """Everything computed at one team state (see :func:`team_evaluate`).

    Per-robot lists are in the team's order; values have the states' scalar type.
    """

    lyapunov: object  # L_team
    gradients: list  # ∂L_team/∂x_a, (2n_a+7,) each
    law_gradients: list  # the gradients law (13) uses (≠ gradients only in gain_scheduled)
    controls: list  # law (13) per robot, (n_a+3,) each
    lyapunov_rates: list  # ∂L_team/∂x_a · f(x_a, u_a) per robot
    dissipations: list  # −(δ v² + δ ϖ² + Σ δ ωi²) per robot
    auxiliaries: list  # G_a
    avoidance: list  # each robot's own avoidance functions (potentials.AvoidanceFunctions)
    pairs: list  # PairTerms for every a < b

    @property
    def lyapunov_rate(self):
        """dL_team/dt = Σ_a ∂L_team/∂x_a · f(x_a, u_a)."""
        return sum(self.lyapunov_rates[1:], self.lyapunov_rates[0])

    @property
    def dissipation(self):
        """The team's dissipation, the sum of the robots'."""
        return sum(self.dissipations[1:], self.dissipations[0])

    @property
    def pair_clearance(self) -> float:
        """The smallest d − r over every pair of bodies of different robots; inf for one
        robot [ft]."""
        return min((p.clearance for p in self.pairs), default=math.inf)

    @property
    def pairs_apart(self) -> bool:
        """Every pair avoidance function Q positive and finite."""
        return all(
            _positive(Q) for p in self.pairs for Q in p.avoidance
        )

    @property
    def in_domain(self) -> bool:
        """Every robot inside its own domain D (every avoidance function of (6)–(11), all
        four corners, ERRATA E5) and every two robots' bodies apart."""
        own = all(_positive(f) for a in self.avoidance for f in dataclasses.astuple(a))
        return own and self.pairs_apart


def _value(a) -> float:
    return float(a.value()) if hasattr(a, "value") else float(a)


def _positive(values) -> bool:
    """Every value (floats or AutoDiffXd) positive and finite."""
    values = np.ravel(values)
    if values.dtype == object:
        values = np.array([_value(a) for a in values])
    return bool(np.all(np.isfinite(values)) and np.all(values > 0.0))


def _check(xs, params_list, phases):
    if len(xs) != len(params_list) or not xs:
        raise ValueError(
            f"one state per robot: {len(xs)} states for {len(params_list)} parameter sets"
        )
    phases = [1] * len(xs) if phases is None else list(phases)
    if len(phases) != len(xs):
        raise ValueError(f"one phase per robot: {len(phases)} phases for {len(xs)} robots")
    robots = []
    for x, P, phase in zip(xs, params_list, phases, strict=True):
        x = _as_state(x)
        if x.shape != (StateIndex(P.n).size,):
            raise ValueError(f"a state of {P.n} links has {StateIndex(P.n).size} entries, "
                             f"got shape {x.shape}")
        robots.append(_Robot(x, P, _terms(x, P, phase)))
    return robots


def _team_pairs(robots, pair: PairParameters):
    return [
        _pair_terms(a, b, _pair_distances(robots[a], robots[b]), pair)
        for a in range(len(robots)) for b in range(a + 1, len(robots))
    ]


def team_lyapunov(xs: Sequence, params_list: Sequence[LbcsParameters],
                  pair_params: PairParameters, phases: Sequence[int] | None = None):
    """L_team = Σ_a L_a + Σ_{a<b} (G_a + G_b) A_ab (see the module's docstring).

    Args:
        xs: one state per robot, (2n_a+7,) each: floats, or object arrays of AutoDiffXd.
        params_list: one :class:`potentials.LbcsParameters` per robot.
        pair_params: the terms between robots.
        phases: each robot's latched phase (1 or 2); None: all 1.

    Returns:
        L_team, of the states' scalar type.
    """
    robots = _check(xs, params_list, phases)
    return _team_L(robots, _team_pairs(robots, pair_params))


def _team_L(robots, pairs):
    """Σ_a L_a + Σ_{a<b} (G_a + G_b) A_ab."""
    L = sum((r.terms.L for r in robots[1:]), robots[0].terms.L)
    for p in pairs:
        L = L + (robots[p.a].terms.G + robots[p.b].terms.G) * p.A
    return L


def team_evaluate(xs: Sequence, params_list: Sequence[LbcsParameters],
                  pair_params: PairParameters,
                  phases: Sequence[int] | None = None) -> TeamEvaluation:
    """L_team, its gradient with respect to every robot's state and the team's law (13).

    Args:
        xs: one state per robot, (2n_a+7,) each: floats, or object arrays of AutoDiffXd
            (every result then carries the derivatives).
        params_list: one :class:`potentials.LbcsParameters` per robot.
        pair_params: the terms between robots.
        phases: each robot's latched phase (1 or 2); None: all 1.
    """
    robots = _check(xs, params_list, phases)
    pairs = _team_pairs(robots, pair_params)
    G = [r.terms.G for r in robots]
    # robot a counts the pairs it is in among its obstacles: A_a + Σ_b A_ab multiplies ∇G_a
    pair_A = [0.0] * len(robots)
    for p in pairs:
        pair_A[p.a] = pair_A[p.a] + p.A
        pair_A[p.b] = pair_A[p.b] + p.A
    pair_grads = [None] * len(robots)  # a robot in no pair keeps _law's gradient bit for bit
    for p in pairs:
        weight = G[p.a] + G[p.b]
        forward = _pair_gradient(robots[p.a], p.distances, p.factors, weight)
        # seen from b the points swap and ∇_b(term) = k (p_b − p_a), the same k per body pair
        factors_b = (p.factors[0], p.factors[2].T, p.factors[1].T, p.factors[3].T)
        backward = _pair_gradient(robots[p.b], p.distances.swapped(), factors_b, weight)
        pair_grads[p.a] = forward if pair_grads[p.a] is None else pair_grads[p.a] + forward
        pair_grads[p.b] = backward if pair_grads[p.b] is None else pair_grads[p.b] + backward

    L = _team_L(robots, pairs)
    gradients, law_gradients, controls, rates, dissipations = [], [], [], [], []
    for r, A_pairs, pair_grad in zip(robots, pair_A, pair_grads, strict=True):
        t = r.terms if pair_grad is None else dataclasses.replace(r.terms, A=r.terms.A + A_pairs)
        grad, law_grad, _, _, dissipation = _law(r.x, r.P, t)
        if pair_grad is not None:
            grad = grad + pair_grad
            law_grad = law_grad + pair_grad  # the pair terms hold no h_c gradient (E11)
        control = _law_13(r.x, r.P, r.terms, law_grad)
        gradients.append(grad)
        law_gradients.append(law_grad)
        controls.append(control)
        rates.append(grad @ dynamics(r.x, control, r.P.robot))
        dissipations.append(dissipation)
    avoidance = [
        potentials.AvoidanceFunctions(U=t.U, S=t.S, W=t.W, R=t.R, B=t.B, H=t.H)
        for t in (r.terms for r in robots)
    ]
    return TeamEvaluation(L, gradients, law_gradients, controls, rates, dissipations, G,
                          avoidance, pairs)


def team_control_law(xs: Sequence, params_list: Sequence[LbcsParameters],
                     pair_params: PairParameters, phases: Sequence[int] | None = None):
    """The team's law (13): (controls, L_team, dL_team/dt, dissipation).

    The counterpart of :func:`potentials.control_law` for a team; see :func:`team_evaluate`.
    """
    ev = team_evaluate(xs, params_list, pair_params, phases)
    return ev.controls, ev.lyapunov, ev.lyapunov_rate, ev.dissipation


# ---- the compiled fast path ------------------------------------------------------------------


class TeamFastParameters:
    """The arrays the compiled team's law takes (``kernel._team_packed``), built once: every
    robot's :class:`~lbcs_drake.model.kernel.FastParameters` pack end to end, their offsets,
    and the pair terms' (ξ_p, r_p, r_l, barrier range)."""

    def __init__(self, params_list: Sequence[LbcsParameters], pair_params: PairParameters):
        from lbcs_drake.model import kernel

        if not params_list:
            raise ValueError("a team has at least one robot")
        self.params = tuple(params_list)
        packs = [kernel.FastParameters(P).packed for P in self.params]
        count = len(packs)
        self.state_offsets = np.concatenate(
            [[0], np.cumsum([StateIndex(P.n).size for P in self.params])]).astype(np.int64)
        pack_offsets = np.concatenate([[0], np.cumsum([len(p) for p in packs])])
        self.packed = np.concatenate(packs).astype(float)
        self.layout = np.concatenate([[count], self.state_offsets, pack_offsets]).astype(np.int64)
        self.pair = np.array([pair_params.gain, pair_params.platform_radius,
                              pair_params.link_radius, pair_params.barrier_range], dtype=float)
        #: where each robot's block starts in the result, and where the pairs' start
        sizes = [3 * P.n + 16 for P in self.params]
        self.robot_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)


@dataclasses.dataclass(frozen=True)
class PairSummary:
    """What the compiled team's law gives of a pair a < b (the fields :class:`PairTerms` has
    that a run reads): ``avoidance`` holds each kind's smallest Q, shaped (1,)."""

    a: int
    b: int
    A: float
    clearance: float
    avoidance: tuple


class TeamKernelEvaluation:
    """The compiled team's law at one team state, with the fields of :class:`TeamEvaluation`
    a controller and a run read: ``lyapunov``, ``controls``, ``lyapunov_rate``,
    ``dissipation``, ``pairs`` (:class:`PairSummary`), ``pair_clearance``, ``in_domain``;
    ``position_gradients`` and ``law_position_gradients`` are ∂L_team/∂(x0, y0, ϑ, θ0..θn).
    """

    def __init__(self, out: np.ndarray, fast: TeamFastParameters):
        count = len(fast.params)
        offsets = fast.robot_offsets
        self.controls, self.position_gradients, self.law_position_gradients = [], [], []
        rows = []
        for k, P in enumerate(fast.params):
            o, n = offsets[k], P.n
            self.controls.append(out[o : o + n + 3])
            rows.append(out[o + n + 3 : o + n + 8])
            self.position_gradients.append(out[o + n + 8 : o + 2 * n + 12])
            self.law_position_gradients.append(out[o + 2 * n + 12 : o + 3 * n + 16])
        rows = np.array(rows)
        self.lyapunov_shares, self.lyapunov_rates, self.dissipations = rows[:, 0], rows[:, 1], rows[:, 2]
        self._own_domain = bool(np.all(rows[:, 3] != 0.0))
        self.auxiliaries = rows[:, 4]
        self.lyapunov = float(rows[:, 0].sum())
        self.lyapunov_rate = float(rows[:, 1].sum())
        self.dissipation = float(rows[:, 2].sum())
        table = out[offsets[count]:].reshape(-1, 6)
        self.pairs = [
            PairSummary(a, b, float(r[0]), float(r[1]), tuple(r[2:6, None]))
            for (a, b), r in zip(
                ((a, b) for a in range(count) for b in range(a + 1, count)), table, strict=True)
        ]

    @property
    def pair_clearance(self) -> float:
        return min((p.clearance for p in self.pairs), default=math.inf)

    @property
    def pairs_apart(self) -> bool:
        return all(_positive(p.avoidance) for p in self.pairs)

    @property
    def in_domain(self) -> bool:
        return self._own_domain and self.pairs_apart and math.isfinite(self.lyapunov)


def team_evaluate_fast(xs: Sequence, fast: TeamFastParameters,
                       phases: Sequence[int] | None = None) -> TeamKernelEvaluation:
    """:func:`team_evaluate` by the compiled kernel (floats only): the same L_team, gradients
    and law (13) to rounding, some hundred times faster."""
    from lbcs_drake.model import kernel

    count = len(fast.params)
    phases = np.ones(count, dtype=np.int64) if phases is None else np.asarray(phases, np.int64)
    if len(xs) != count or phases.shape != (count,):
        raise ValueError(f"one state and one phase per robot: {len(xs)} states, "
                         f"{phases.size} phases for {count} robots")
    flat = np.concatenate([np.asarray(x, dtype=float) for x in xs])
    if flat.shape != (fast.state_offsets[-1],):
        raise ValueError("the states' sizes are not the robots' (2n+7 each)")
    out = kernel.team_function()(flat, phases, fast.packed, fast.layout, fast.pair)
    out.flags.writeable = False
    return TeamKernelEvaluation(out, fast)
