"""The goal pose: the robot with its platform at the pseudo-target e0 and its end-effector on
the target ea, kept a margin from every obstacle; and the choice of e0 itself.

- :func:`search_pose`: a search for such a pose by planar inverse kinematics of the arm in
  the vertical plane through e0 and ea, and a ring of platform headings (θ0 makes up the
  arm's azimuth). The arm's avoidance functions do not depend on the heading, nor the
  platform's on the arm, so the two are searched apart: a pose is the best arm with the best
  heading. ``validation.reach_problems`` is its margin-0 case (the pose inside D).
- :func:`pose_verdict`: why no pose with the platform at e0 reaches the target: no room for
  the platform there (w/2 beside it on the floor plan, :mod:`lbcs_drake.model.route`), or no
  pose inside D, with the best pose's worst constraint. A run with a planned route ends ``unreachable`` at t = 0 with it.
- :func:`choose_pseudo_target`: ``goal: {pseudo_target: auto}``: rings round the target's
  (p1, p2) at several radii within the reach of 𝒩 (definition 4.1, ERRATA E14), several
  directions each; the candidate whose best pose has the largest clearance (capped at
  :data:`CLEARANCE_CAP`), the nearest to the start among equals. Deterministic.

Pure NumPy, no Drake systems.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from lbcs_drake.model import potentials
from lbcs_drake.model.geometry import closest_point_on_segment, closest_points_segment_segment
from lbcs_drake.model.kinematics import SIDE_NAMES, StateIndex, joint_positions
from lbcs_drake.model.route import FloorPlan, floor_plan, nearest_name

#: The auto choice prefers a larger clearance up to this much [ft]; beyond it, the nearer.
CLEARANCE_CAP = 2.0
#: The auto choice's rings, as fractions of the reach of 𝒩 at the target's height [-].
RING_FRACTIONS = (0.3, 0.5, 0.7, 0.85)
#: Directions per ring, and platform headings per candidate (over [0, π): the platform's
#: rectangle is symmetric under a half turn) [-].
RING_DIRECTIONS = 16
AUTO_HEADINGS = 12


# ---- helpers shared with validation -------------------------------------------------------


def point(p) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in p) + ")"


def obstacle_names(P: potentials.LbcsParameters) -> list[str]:
    q, m = len(P.sphere_radii), len(P.rod_radii)
    return [f"sphere {k + 1}" for k in range(q)] + [f"rod {k + 1}" for k in range(m)]


def body_name(j: int) -> str:
    return f"platform side '{SIDE_NAMES[j]}'" if j < len(SIDE_NAMES) else f"link {j - 3}"


def segment_cylinder_distance(a, b, centre, radius, height) -> float:
    """Distance from the segment a–b to the vertical cylinder {‖xy − centre‖ ≤ radius,
    0 ≤ z ≤ height}.

    The distance from a point to a convex set is convex along a segment, so a golden-section
    search on the segment's parameter finds its minimum.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)

    def distance(t):
        p = a + t * (b - a)
        horizontal = max(0.0, math.hypot(p[0] - centre[0], p[1] - centre[1]) - radius)
        vertical = max(0.0, p[2] - height, -p[2])
        return math.hypot(horizontal, vertical)

    lo, hi = 0.0, 1.0
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(80):
        t1, t2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        if distance(t1) <= distance(t2):
            hi = t2
        else:
            lo = t1
    return min(distance(0.0), distance(1.0), distance(0.5 * (lo + hi)))


def neighbourhood_reach(P: potentials.LbcsParameters) -> float:
    """The radius of 𝒩 (definition 4.1, ERRATA E14): √((Σℓ)² − (p3 − a)²), nan when empty
    [ft]."""
    reach2 = float(sum(P.robot.link_lengths)) ** 2 - (P.target[2] - P.robot.base_height) ** 2
    return math.sqrt(reach2) if reach2 >= 0.0 else math.nan


def planar_inverse_kinematics(lengths, goal, starts, iterations: int = 60):
    """Damped least squares for the planar chain Σ ℓi (cos θi, sin θi) = goal, batched.

    Args:
        lengths: (n,) link lengths [ft].
        goal: (2,) horizontal reach and height above the anchor [ft].
        starts: (K, n) initial absolute link angles [rad].

    Returns:
        (theta (K, n), residual (K,)) [rad], [ft].
    """
    theta = np.array(starts, dtype=float)
    damping = 1e-2 * float(np.sum(lengths))
    for _ in range(iterations):
        reach = np.stack([np.cos(theta) @ lengths, np.sin(theta) @ lengths], axis=-1)
        error = goal - reach  # (K, 2)
        J = np.stack([-np.sin(theta) * lengths, np.cos(theta) * lengths], axis=1)  # (K, 2, n)
        JJt = J @ J.transpose(0, 2, 1) + damping**2 * np.eye(2)
        theta += np.einsum("kin,ki->kn", J, np.linalg.solve(JJt, error[..., None])[..., 0])
    reach = np.stack([np.cos(theta) @ lengths, np.sin(theta) @ lengths], axis=-1)
    return theta, np.linalg.norm(goal - reach, axis=-1)


def random_arm_angles(rng, n: int, count: int) -> np.ndarray:
    """Absolute link angles with 0 < θ1 < π and 0 < |θi − θi−1| < π."""
    steps = rng.choice([-1.0, 1.0], size=(count, n - 1)) * rng.uniform(0.1, math.pi - 0.1,
                                                                      size=(count, n - 1))
    first = rng.uniform(0.1, math.pi - 0.1, size=(count, 1))
    return np.cumsum(np.concatenate([first, steps], axis=1), axis=1)


def arm_in_domain(ev: potentials.Evaluation) -> bool:
    """Whether the arm's own avoidance functions (S, B and the links' W, R) are positive."""
    a = ev.avoidance
    arm = [a.S, a.B, a.W[len(SIDE_NAMES):], a.R[len(SIDE_NAMES):]]
    return all(values.size == 0 or values.min() > 0.0 for values in arm)


def platform_in_domain(ev: potentials.Evaluation) -> bool:
    """Whether the platform's own avoidance functions (H of all four corners and the sides'
    W, R) are positive."""
    a = ev.avoidance
    platform = [a.H, a.W[: len(SIDE_NAMES)], a.R[: len(SIDE_NAMES)]]
    return all(values.size == 0 or values.min() > 0.0 for values in platform)


def body_clearance(ev: potentials.Evaluation, P: potentials.LbcsParameters) -> np.ndarray:
    """(n+4, q+m): each body's distance − radius to each obstacle [ft]."""
    return np.concatenate(
        [ev.spheres.distance - P.sphere_radii, ev.rods.distance - P.rod_radii], axis=1
    )


# ---- the pose at e0 -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GoalPose:
    """The best pose :func:`search_pose` found with the platform at e0.

    Attributes:
        found: whether it is inside D with every clearance at least the margin.
        state: the pose (2n+7,) at rest; None when the arm cannot reach ea.
        clearance: its smallest body–obstacle clearance (inf without obstacles) [ft].
        miss: the arm's best miss of ea [ft].
        worst: (name, value) of its worst constraint: an avoidance function outside D, else
            the clearance short of the margin, else the smallest clearance.
        reason: not found: why, in words; "" when found.
    """

    found: bool
    state: np.ndarray | None
    clearance: float
    miss: float
    worst: tuple[str, float]
    reason: str = ""


def arm_solutions(P: potentials.LbcsParameters, e0, convergence: float, attempts: int = 48,
                  distance: float | None = None):
    """The arm's poses (absolute angles θ1..θn) that put the end-effector on ea from an anchor
    above e0, by :func:`planar_inverse_kinematics` from ``attempts`` seeded starts.

    Returns:
        (solutions (K, n), best miss [ft]): those within min(tolerance / 2, 0.05 ft), else
        those within the convergence tolerance (ERRATA E15); K = 0 when the best misses more.
    """
    delta = P.target - np.array([*e0, P.robot.base_height])
    horizontal = math.hypot(delta[0], delta[1]) if distance is None else distance
    rng = np.random.default_rng(0)
    theta, residual = planar_inverse_kinematics(
        np.asarray(P.robot.link_lengths), np.array([horizontal, delta[2]]),
        random_arm_angles(rng, P.n, attempts),
    )
    best = float(residual.min())
    # ERRATA E15: a miss within the convergence tolerance is made up by the platform's
    # tolerance, so the closest poses stand for the goal when none is closer than `tolerance`
    solutions = theta[residual < min(0.5 * convergence, 0.05)]
    if len(solutions) == 0:
        solutions = theta[residual <= convergence]
    return solutions, best


def _arm_margins(P, e0, azimuth, solutions):
    """For each arm pose (K, n) with its anchor above e0 and its plane at ``azimuth``: whether
    the arm's own avoidance functions are positive (S, B and the links' W, R, as
    :func:`arm_in_domain`), and the links' clearance from every obstacle, (K,) each [ft]. The
    platform's heading moves neither, so all poses are measured at once."""
    index = StateIndex(P.n)
    joints = np.array([joint_positions(_pose(P, index, e0, 0.0, azimuth, arm), P.robot)
                       for arm in solutions])  # (K, n+1, 3)
    starts, ends = joints[:, :-1, None, :], joints[:, 1:, None, :]  # (K, n, 1, 3)
    spheres = np.linalg.norm(
        closest_point_on_segment(P.sphere_centers, starts, ends)[0] - P.sphere_centers, axis=-1
    ) - P.sphere_radii  # (K, n, q)
    on_link, on_rod, _, _ = closest_points_segment_segment(starts, ends, P.rod_starts, P.rod_ends)
    rods = np.linalg.norm(on_link - on_rod, axis=-1) - P.rod_radii  # (K, n, m)
    clear = np.concatenate([spheres, rods], axis=2).reshape(len(solutions), -1)
    clearance = clear.min(axis=1, initial=math.inf)
    rel = np.abs(np.diff(solutions, axis=1))
    tips, eta = joints[:, 1:, :], P.eta
    ok = (
        (solutions[:, 0] > 0.0) & (solutions[:, 0] < math.pi)
        & np.all((rel > 0.0) & (rel < math.pi), axis=1)
        & np.all((np.abs(tips[..., 0]) < eta[0]) & (np.abs(tips[..., 1]) < eta[1])
                 & (tips[..., 2] > 0.0) & (tips[..., 2] < eta[2]), axis=1)
        & (clearance > 0.0)
    )
    return ok, clearance


def _pose(P, index, e0, heading, azimuth, arm) -> np.ndarray:
    x = np.zeros(index.size)
    x[0:2], x[2] = e0, heading
    x[index.theta] = [azimuth - heading, *arm]
    return x


def _evaluate(x, P):
    with np.errstate(all="ignore"):  # outside D, L divides by zero
        return potentials.evaluate(x, P)


def _best(P, states, rows, in_domain, margin, enough):
    """The index of the best of a sequence of states by (in its part of D, the clearance of
    its bodies ``rows`` capped at ``enough``), stopping at the first that reaches ``enough``;
    and whether that part keeps ``margin``."""
    best, key = None, (False, -math.inf)
    for k, x in enumerate(states):
        ev = _evaluate(x, P)
        clear = body_clearance(ev, P)[rows]
        value = float(clear.min()) if clear.size else math.inf
        ok = in_domain(ev)
        candidate = (ok, min(value, enough))
        if best is None or candidate > key:
            best, key = k, candidate
        if ok and value >= enough:
            break
    return best, key[0] and key[1] >= margin


def search_pose(P: potentials.LbcsParameters, e0, *, margin: float, convergence: float,
                attempts: int = 48, headings: int = 12, half_turn: bool = False,
                enough: float | None = None, arms=None) -> GoalPose:
    """The best pose found with the platform at e0, the end-effector on ea (within the
    convergence tolerance, ERRATA E15), inside D and every clearance at least ``margin``.

    Args:
        P: the scheme's parameters (their pseudo-target is not read: e0 is).
        e0: (x, y) of the platform centre [ft].
        margin: the least clearance of every body from every obstacle [ft]; 0: inside D.
        convergence: the run's convergence tolerance [ft].
        attempts: inverse-kinematics starts.
        headings: platform headings tried, over [−π, π) (or [0, π) with ``half_turn``).
        enough: stop searching arms, or headings, at one this clear [ft]; default margin.
        arms: :func:`arm_solutions` if already at hand (they depend only on ‖e0 − ea‖).

    Returns:
        The :class:`GoalPose`. Deterministic.
    """
    e0 = np.asarray(e0, float)
    enough = margin if enough is None else max(enough, margin)
    index = StateIndex(P.n)
    solutions, miss = arm_solutions(P, e0, convergence, attempts) if arms is None else arms
    if len(solutions) == 0:
        return GoalPose(False, None, math.nan, miss, ("miss", miss), (
            f"the arm cannot reach the end-effector target {point(P.target)} from the "
            f"pseudo-target {point(e0)}: the best miss found, {miss:.3g} ft, exceeds "
            f"simulation.convergence_tolerance = {convergence:.3g} ft (ERRATA E15)"))
    solutions = np.unique(np.round(solutions, 9), axis=0)
    delta = P.target[:2] - e0
    azimuth = math.atan2(delta[1], delta[0]) if np.any(delta != 0.0) else 0.0
    ring = (np.linspace(0.0, math.pi, headings, endpoint=False) if half_turn
            else np.linspace(-math.pi, math.pi, headings, endpoint=False))
    ok, clear = _arm_margins(P, e0, azimuth, solutions)
    keys = list(zip(ok, np.minimum(clear, enough)))
    arm_k = max(range(len(keys)), key=keys.__getitem__)  # the first of the best
    arm_ok = bool(ok[arm_k] and clear[arm_k] >= margin)
    arm = solutions[arm_k]
    sides = slice(0, len(SIDE_NAMES))
    # the heading moves only the platform: without an arm that keeps the margin, one will do
    tried = ring if arm_ok else ring[:1]
    heading_k, platform_ok = _best(
        P, (_pose(P, index, e0, heading, azimuth, arm) for heading in tried), sides,
        platform_in_domain, margin, enough)
    x = _pose(P, index, e0, ring[heading_k], azimuth, arm)
    ev = _evaluate(x, P)
    clear = body_clearance(ev, P)
    clearance = float(clear.min()) if clear.size else math.inf
    found = arm_ok and platform_ok
    if not potentials.is_in_domain(ev):
        worst = potentials.worst_constraint(ev, P)
    else:
        j, k = np.unravel_index(int(np.argmin(clear)), clear.shape) if clear.size else (0, 0)
        name = (f"clearance of {body_name(j)} from {obstacle_names(P)[k]}" if clear.size
                else "clearance")
        worst = (name, clearance)
    reason = "" if found else (
        f"no pose found with the platform at {point(e0)} and the end-effector at its target "
        f"{point(P.target)} inside D with every clearance at least {margin:.3g} ft "
        f"(best: {worst[0]} = {worst[1]:.3g})")
    return GoalPose(found, x, clearance, miss, worst, reason)


def pose_verdict(P: potentials.LbcsParameters, convergence: float,
                 plan: FloorPlan | None = None) -> GoalPose:
    """Whether a pose with the platform at the pseudo-target keeps its margin while the arm
    reaches the target: first the platform's room (the floor plan's slack, w/2 beside it,
    as the route's goal), then :func:`search_pose` for a pose inside D. Asking ε of every
    body as well refused 13 of seed 1's 200 fields where law (13) converges (the clutter
    study): the verdict says only what no run can reach.

    Args:
        P: the scheme's parameters.
        convergence: the run's convergence tolerance [ft].
        plan: the floor plan of these parameters, if already built.

    Returns:
        The :class:`GoalPose`; not found, its ``reason`` names the obstacle too close to e0
        and by how much, or the best pose's worst constraint.
    """
    e0 = np.asarray(P.pseudo_target, float)
    plan = floor_plan(P) if plan is None else plan
    slack = float(plan.slack_at(e0)[0])
    margin = float(P.robot.safety_margin)
    # the platform rests at e0 and may give up ε beside it there, as the route's goal does
    # (its safety box has ε fore and aft); the pose search below asks for a pose in D
    if slack < -margin:
        name = nearest_name(plan, e0)
        return GoalPose(False, None, math.nan, math.nan, (name, slack), (
            f"no pose at the goal keeps the safety margin: the platform has no room at the "
            f"pseudo-target {point(e0)}, {name} is {-slack - margin:.2f} ft too close "
            f"(w/2 = {plan.need - margin:.2f} ft beside its centre line)"))
    pose = search_pose(P, e0, margin=0.0, convergence=convergence)
    if pose.found:
        return pose
    return dataclasses.replace(pose, reason="no pose at the goal is inside D: " + pose.reason)


# ---- the choice of e0 -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AutoChoice:
    """The result of :func:`choose_pseudo_target`.

    Attributes:
        chosen: (x, y) of e0 [ft]; when none is found, the least bad candidate (or the
            target's (p1, p2) without any), so the scenario stays concrete.
        found: whether a candidate has a pose inside D with every clearance at least ε.
        clearance: the chosen pose's smallest body–obstacle clearance [ft] (nan: none).
        candidates_tried: the candidates whose pose was searched (those with room for the
            platform and the pseudo-target disc clear), of ``candidates``.
        candidates: the ring points inside 𝒩 and the walls.
        choice_time: wall time of the choice [s].
        reason: why this point, or why none, in words.
    """

    chosen: tuple[float, float]
    found: bool
    clearance: float
    candidates_tried: int
    candidates: int
    choice_time: float
    reason: str

    def summary(self) -> dict:
        """The run summary's ``pseudo_target_auto`` field."""
        return {
            "chosen": list(self.chosen),
            "found": self.found,
            "clearance": self.clearance if math.isfinite(self.clearance) else None,
            "candidates_tried": self.candidates_tried,
            "candidates": self.candidates,
            "choice_time_s": self.choice_time,
            "reason": self.reason,
        }


def ring_candidates(P: potentials.LbcsParameters) -> np.ndarray:
    """(K, 2) the ring points round the target's (p1, p2): :data:`RING_FRACTIONS` of the
    reach of 𝒩, :data:`RING_DIRECTIONS` each (every other ring turned by half a step)."""
    reach = neighbourhood_reach(P)
    if not reach > 0.0:
        return np.zeros((0, 2))
    step = 2.0 * math.pi / RING_DIRECTIONS
    out = []
    for i, fraction in enumerate(RING_FRACTIONS):
        angles = step * (np.arange(RING_DIRECTIONS) + 0.5 * (i % 2))
        out.append(P.target[:2] + fraction * reach * np.column_stack([np.cos(angles),
                                                                      np.sin(angles)]))
    return np.concatenate(out)


def _disc_clear(P, e0) -> bool:
    """The pseudo-target disc (radius c about e0, 0 ≤ z ≤ a) clear of every obstacle, as
    ``validation.goal_problems`` asks."""
    c, a = P.switch_distance, P.robot.base_height
    for centre, radius in zip(P.sphere_centers, P.sphere_radii):
        if segment_cylinder_distance(centre, centre, e0, c, a) < radius:
            return False
    for start, end, radius in zip(P.rod_starts, P.rod_ends, P.rod_radii):
        if segment_cylinder_distance(start, end, e0, c, a) < radius:
            return False
    return True


def choose_pseudo_target(P: potentials.LbcsParameters, start, convergence: float,
                         plan: FloorPlan | None = None) -> AutoChoice:
    """A pseudo-target near the end-effector target from which the arm reaches it with every
    clearance at least ε (``goal: {pseudo_target: auto}``).

    The candidates are :func:`ring_candidates` strictly inside the walls; those where the
    platform has room (slack ≥ 0 in the floor plan) and the pseudo-target disc is clear are
    searched (:func:`search_pose`, margin ε, headings over a half turn) in order of their
    distance to the start. The chosen one has the largest clearance, capped at
    :data:`CLEARANCE_CAP`, the nearest to the start among equals; the search ends at the first
    that reaches the cap. Deterministic.

    Args:
        P: the scheme's parameters (their pseudo-target is not read).
        start: (x, y) of the platform's start [ft].
        convergence: the run's convergence tolerance [ft].
        plan: the floor plan of these parameters, if already built.

    Returns:
        The :class:`AutoChoice`.
    """
    clock = time.perf_counter()
    margin = float(P.robot.safety_margin)
    cap = max(CLEARANCE_CAP, margin)
    points = ring_candidates(P)
    inside = np.all(np.abs(points) < P.eta[:2], axis=1)
    points = points[inside]
    order = np.argsort(np.hypot(*(points - np.asarray(start, float)[:2]).T), kind="stable")
    points = points[order]
    plan = floor_plan(P) if plan is None else plan
    slack = plan.slack_at(points) if len(points) else np.zeros(0)
    roomy = [k for k in range(len(points)) if slack[k] >= 0.0 and _disc_clear(P, points[k])]
    arms = {}
    best = None  # (key, k, pose)
    fallback = None  # the least bad searched pose: (key, k, pose)
    for k in roomy:
        distance = round(float(np.hypot(*(P.target[:2] - points[k]))), 9)
        if distance not in arms:
            arms[distance] = arm_solutions(P, points[k], convergence, distance=distance)
        pose = search_pose(P, points[k], margin=margin, convergence=convergence,
                           headings=AUTO_HEADINGS, half_turn=True, enough=cap,
                           arms=arms[distance])
        value = pose.clearance if math.isfinite(pose.clearance) else (
            cap if pose.state is not None else -math.inf)
        key = (pose.found, min(value, cap))
        if pose.found and (best is None or key[1] > best[0][1]):
            best = (key, k, pose)
            if key[1] >= cap:
                break
        if fallback is None or key > fallback[0]:
            fallback = (key, k, pose)
    tried = (roomy.index(best[1]) + 1 if best is not None and best[0][1] >= cap
             else len(roomy))
    elapsed = time.perf_counter() - clock
    reach = neighbourhood_reach(P)
    if best is not None:
        _, k, pose = best
        chosen = tuple(float(v) for v in points[k])
        offset = float(np.hypot(*(P.target[:2] - points[k])))
        return AutoChoice(chosen, True, pose.clearance, tried, len(points), elapsed, (
            f"chosen {offset:.2f} ft from the target's (p1, p2) (𝒩 reaches {reach:.2f} ft): "
            f"its pose keeps {pose.clearance:.2f} ft from every obstacle (ε = {margin:.2f} ft, "
            f"preferred up to {cap:.2f} ft), the nearest to the start of the clearest "
            f"({tried} of {len(points)} candidates searched)"))
    if fallback is not None:
        chosen = tuple(float(v) for v in points[fallback[1]])
        why = fallback[2].reason
    elif len(points):
        k = int(np.argmax(slack))
        chosen = tuple(float(v) for v in points[k])
        name = nearest_name(plan, points[k])
        why = (f"the platform has no room at any candidate (the roomiest, {point(chosen)}, "
               f"is {-slack[k]:.2f} ft short beside {name})" if slack[k] < 0.0 else
               f"the pseudo-target disc (radius c = {P.switch_distance:.3g} ft) meets an "
               "obstacle at every candidate with room for the platform")
    else:
        chosen = (float(P.target[0]), float(P.target[1]))
        why = "no candidate inside 𝒩 and the walls"
    return AutoChoice(chosen, False, math.nan, len(roomy), len(points), elapsed, (
        f"goal: {{pseudo_target: auto}} found no pseudo-target round the end-effector target "
        f"{point(P.target)} from which the arm reaches it with every clearance at least "
        f"ε = {margin:.2f} ft ({len(roomy)} of {len(points)} candidates searched): {why}"))
