"""Checks of a scenario that need the potentials: the start in D, a reachable goal.

``config.validate`` calls these after its own checks of sizes, numbers and choices, so every
list here has the right length and every number is finite. Each check yields
``(dotted.field, problem)`` pairs; the problem is one human sentence.

- :func:`start_problems`: the start x(0) must lie in the domain D of section 6.1: every
  avoidance function (6)–(11) positive, with the platform's four corners inside the walls
  (ERRATA E5).
- :func:`goal_problems`: the end-effector target inside the workspace and below a + Σℓ
  (section 4), the pseudo-target in the neighbourhood 𝒩 of definition 4.1 (with (p3 − a)²,
  ERRATA E14) and inside the walls, the pseudo-target disc (radius c, from the ground to the
  platform's height a) and the target clear of every obstacle.
- :func:`reach_problems`: warnings, not errors: no pose of the robot with its platform at the
  pseudo-target puts the end-effector on the target (to within the convergence tolerance,
  ERRATA E15) inside D (a search, not a proof).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from lbcs_drake.model import goal, potentials
from lbcs_drake.model.goal import body_name as _body_name  # shared with the goal pose's search
from lbcs_drake.model.goal import obstacle_names as _obstacle_names
from lbcs_drake.model.goal import point as _point
from lbcs_drake.model.goal import segment_cylinder_distance as _segment_cylinder_distance
from lbcs_drake.model.kinematics import CORNER_NAMES, StateIndex

_WALLS = (  # (name, axis, side): side −1 is the lower wall −η, +1 the upper wall +η
    ("x = −η1", 0, -1),
    ("x = η1", 0, 1),
    ("y = −η2", 1, -1),
    ("y = η2", 1, 1),
)


def _ft(value: float) -> str:
    return f"{value:.3g} ft"


def _deg(value: float) -> str:
    return f"{math.degrees(value):.4g}°"


# ---- the start in D ---------------------------------------------------------------------


def _angle_problems(theta: np.ndarray) -> Iterator[tuple[str, str]]:
    """S (7a–d): 0 < θ1 < π and 0 < |θi − θi−1| < π, i = 2..n."""
    if not 0.0 < theta[1] < math.pi:
        yield "start.link_angles_deg[0]", f"θ1(0) = {_deg(theta[1])} is outside (0°, 180°)"
    for i in range(2, len(theta)):
        rel = abs(theta[i] - theta[i - 1])
        if rel <= 0.0:
            yield (
                f"start.link_angles_deg[{i - 1}]",
                (
                    f"links {i - 1} and {i} are fully stretched: θ{i}(0) = θ{i - 1}(0) = "
                    f"{_deg(theta[i])} (|θ{i} − θ{i - 1}| must be in (0°, 180°))"
                ),
            )
        elif rel >= math.pi:
            yield (
                f"start.link_angles_deg[{i - 1}]",
                (
                    f"links {i - 1} and {i} fold back: |θ{i}(0) − θ{i - 1}(0)| = {_deg(rel)} "
                    "is not below 180°"
                ),
            )


def _obstacle_problems(ev: potentials.Evaluation, P) -> Iterator[tuple[str, str]]:
    """W (8), R (9): every body clear of every obstacle; how far inside from distance − radius."""
    depth = np.concatenate(
        [P.sphere_radii - ev.spheres.distance, P.rod_radii - ev.rods.distance], axis=1
    )  # (n+4, q+m): > 0 inside
    names = _obstacle_names(P)
    for j, k in zip(*np.nonzero(depth >= 0.0)):
        inside = f"is {_ft(depth[j, k])} inside" if depth[j, k] > 0 else "touches"
        yield "start", f"{_body_name(j)} {inside} {names[k]}"


def _workspace_problems(ev: potentials.Evaluation, P) -> Iterator[tuple[str, str]]:
    """B (10), H (11): link ends between the walls, floor and ceiling; all four corners inside."""
    for i, end in enumerate(ev.joints[1:], start=1):
        for name, axis, side in _WALLS:
            beyond = side * end[axis] - P.eta[axis]
            if beyond >= 0.0:
                yield "start", f"the end of link {i} is {_ft(beyond)} beyond the wall {name}"
        if end[2] <= 0.0:
            yield "start", f"the end of link {i} is {_ft(-end[2])} below the floor z = 0"
        if end[2] >= P.eta[2]:
            yield "start", f"the end of link {i} is {_ft(end[2] - P.eta[2])} above z = η3"
    corners = ev.avoidance.H  # (4, 4): x + η1, η1 − x, y + η2, η2 − y
    for c, name in enumerate(CORNER_NAMES):
        for w, (wall, _, _) in enumerate(_WALLS):
            if corners[c, w] <= 0.0:
                yield (
                    "start.position",
                    f"the platform's {name} corner is {_ft(-corners[c, w])} beyond the wall {wall}",
                )


def _speed_problems(ev: potentials.Evaluation) -> Iterator[tuple[str, str]]:
    """U (6): the start is at rest, so only a non-positive limit could fail (config checks it)."""
    if np.any(ev.avoidance.U <= 0.0):
        yield "limits", "a speed limit is not positive, so the start at rest is outside D"


def start_problems(scenario) -> Iterator[tuple[str, str]]:
    """Every avoidance function that is not positive at x(0), as one sentence each.

    Args:
        scenario: a ``config.Scenario`` whose sizes and numbers are already checked.

    Yields:
        ``(dotted.field, problem)``.
    """
    P = potentials.LbcsParameters.from_scenario(scenario)
    x0 = P.initial_state(scenario)
    with np.errstate(all="ignore"):  # outside D, L divides by zero
        ev = potentials.evaluate(x0, P)
    yield from _angle_problems(x0[StateIndex(P.n).theta])
    yield from _workspace_problems(ev, P)
    yield from _obstacle_problems(ev, P)
    yield from _speed_problems(ev)


#: A start whose L(0) takes longer than this to shed at the speed limits is warned about [s]
#: (ERRATA E19).
ENERGETIC_START_TIME = 10.0


def energy_problems(scenario) -> Iterator[tuple[str, str]]:
    """A warning when L(0) is so large that law (13) needs a long time at the speed limits to
    shed it (ERRATA E19): L falls by at most ``max_dissipation`` per second.

    Args:
        scenario: a ``config.Scenario`` whose start is in D.

    Yields:
        ``("start", problem)`` at most once.
    """
    if scenario.controller != "lbcs":
        return  # the bound is law (13)'s
    P = potentials.LbcsParameters.from_scenario(scenario)
    with np.errstate(all="ignore"):  # on the boundary of D, L divides by zero
        ev = potentials.evaluate(P.initial_state(scenario), P)
    drain = P.drain_time(ev.lyapunov)
    if not drain > ENERGETIC_START_TIME or not math.isfinite(drain):
        return  # short, or L(0) undefined on the boundary of D: the errors say so
    near = ""
    if ev.clearance.size:
        k = int(np.argmin(ev.clearance))
        near = f"; the start is {_ft(ev.clearance[k])} from {_obstacle_names(P)[k]}"
    yield "start", (
        f"L(0) = {ev.lyapunov:.4g} takes at least {drain:.3g} s to shed, since law (13) "
        f"dissipates at most {P.max_dissipation:.4g} per second (ERRATA E19): expect a long "
        f"transient with the speeds near their limits{near}"
    )


# ---- a reachable goal -------------------------------------------------------------------


def _point_segment_distance(p, a, b) -> float:
    d = b - a
    t = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


def goal_problems(scenario) -> Iterator[tuple[str, str]]:
    """The goal's problems: a target out of the workspace or of reach, a pseudo-target
    outside 𝒩 (definition 4.1, ERRATA E14), a pseudo-target disc or target in an obstacle.

    Args:
        scenario: a ``config.Scenario`` whose sizes and numbers are already checked.

    Yields:
        ``(dotted.field, problem)``.
    """
    P = potentials.LbcsParameters.from_scenario(scenario)
    ea, e0, eta, c = P.target, P.pseudo_target, P.eta, P.switch_distance
    a, total = P.robot.base_height, float(sum(P.robot.link_lengths))
    target, pseudo = "goal.end_effector_target", "goal.pseudo_target"
    for name, axis, side in _WALLS:
        if side * ea[axis] >= eta[axis]:
            yield target, f"{_point(ea)} is outside the workspace (beyond the wall {name})"
    if not 0.0 < ea[2] < eta[2]:
        yield target, f"height p3 = {_ft(ea[2])} is outside the workspace (0, η3 = {_ft(eta[2])})"
    if ea[2] >= a + total:
        yield target, (
            f"height p3 = {_ft(ea[2])} is not below a + Σℓ = {_ft(a + total)} "
            "(section 4: the arm cannot reach it without fully stretching)"
        )
    for name, axis, side in _WALLS:
        if side * e0[axis] >= eta[axis]:
            yield pseudo, f"{_point(e0)} is outside the workspace (beyond the wall {name})"
    reach2 = total**2 - (ea[2] - a) ** 2  # ERRATA E14: (p3 − a)², the arm's anchor is at a
    offset = float(np.linalg.norm(e0 - ea[:2]))
    if reach2 < 0.0 or offset**2 > reach2:
        reach = _ft(math.sqrt(reach2)) if reach2 >= 0.0 else "nothing (𝒩 is empty)"
        yield pseudo, (
            f"{_point(e0)} is outside the neighbourhood 𝒩 of the end-effector target "
            f"(definition 4.1, ERRATA E14): it is {_ft(offset)} from (p1, p2) = {_point(ea[:2])}, "
            f"but at the height p3 the arm reaches at most √((Σℓ)² − (p3 − a)²) = {reach}"
        )
    names = _obstacle_names(P)
    q = len(P.sphere_radii)
    disc = f"the pseudo-target disc (radius c = {_ft(c)} about {_point(e0)}, 0 ≤ z ≤ a = {_ft(a)})"
    for k, (centre, radius) in enumerate(zip(P.sphere_centers, P.sphere_radii)):
        gap = _segment_cylinder_distance(centre, centre, e0, c, a) - radius
        if gap < 0.0:
            yield pseudo, f"{disc} overlaps {names[k]} by {_ft(-gap)}"
        inside = radius - float(np.linalg.norm(ea - centre))
        if inside >= 0.0:
            yield target, f"{_point(ea)} is {_ft(inside)} inside {names[k]}"
    for k, (start, end, radius) in enumerate(zip(P.rod_starts, P.rod_ends, P.rod_radii)):
        gap = _segment_cylinder_distance(start, end, e0, c, a) - radius
        if gap < 0.0:
            yield pseudo, f"{disc} overlaps {names[q + k]} by {_ft(-gap)}"
        inside = radius - _point_segment_distance(ea, start, end)
        if inside >= 0.0:
            yield target, f"{_point(ea)} is {_ft(inside)} inside {names[q + k]}"


# ---- reaching the target from the pseudo-target (a warning) ------------------------------


def reach_problems(scenario, attempts: int = 48, headings: int = 12) -> Iterator[tuple[str, str]]:
    """A warning when no pose found with the platform at e0 and the end-effector at ea is in D.

    The arm may miss ea by up to ``simulation.convergence_tolerance``: the outcome
    ``converged`` allows that error, so only a larger best miss is a warning (ERRATA E15; for
    n = 1 only the sphere of radius ℓ1 about the anchor is reachable).

    The search (:func:`lbcs_drake.model.goal.search_pose` with margin 0) tries ``attempts``
    inverse-kinematics solutions of the arm in the vertical plane through e0 and ea, and
    ``headings`` platform headings (θ0 makes up the arm's azimuth). Deterministic.

    Args:
        scenario: a ``config.Scenario`` that passed every other check.

    Yields:
        At most one ``("goal", problem)``.
    """
    P = potentials.LbcsParameters.from_scenario(scenario)
    convergence = scenario.simulation.convergence_tolerance
    pose = goal.search_pose(P, P.pseudo_target, margin=0.0, convergence=convergence,
                            attempts=attempts, headings=headings)
    if pose.found:
        return
    if pose.state is None:
        yield "goal", (
            f"the arm cannot reach the end-effector target {_point(P.target)} from the "
            f"pseudo-target {_point(P.pseudo_target)}: the best miss found, {pose.miss:.3g} ft, "
            f"exceeds simulation.convergence_tolerance = {convergence:.3g} ft (ERRATA E15); "
            "the run cannot converge"
        )
        return
    yield "goal", (
        f"no pose found with the platform at the pseudo-target {_point(P.pseudo_target)} and "
        f"the end-effector at its target {_point(P.target)} inside D (best: {pose.worst[0]} = "
        f"{pose.worst[1]:.3g}); the run may stop short of the target"
    )
