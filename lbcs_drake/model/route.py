"""A route for the platform through the free space of the floor plan: a grid search.

The platform's safety box stands from the floor to the arm's anchor height a. An obstacle it
can meet leaves a *footprint* on the floor plan: a sphere whose lowest point is below a leaves
a disc (its cross-section at height a, or its full radius when its centre is lower), a rod
leaves the floor projection of its part below a + r, as a capsule of its radius. Grown by what
the platform needs beside its centre line — its half-width w/2 plus the safety margin ε —
the footprints and the walls bound the free space of the platform's centre.

:func:`plan_route` searches that space on a grid (8-connected, Dijkstra, compiled with numba)
for the shortest path from start to goal that also keeps away from the footprints where it
can (a cost that grows near them), and thins the path into waypoints a straight line apart.
Where no path exists it says which obstacles close the passage: those whose footprints bound
the region reachable from the start.

Pure NumPy and numba, no Drake systems.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time

import numpy as np

#: Grid cell size [ft]: a quarter of a foot resolves a passage with 0.2 ft to spare.
RESOLUTION = 0.25
#: Extra cost of a step in a cell with no slack, relative to one in open space [-]; it falls
#: linearly to zero at :data:`COMFORT` feet of slack, so a route keeps to the middle of a gap.
PROXIMITY_COST = 4.0
COMFORT = 2.0  # [ft]
#: A plan made again keeps off the waypoints the route stalled on (``route.avoid_stalled``,
#: ERRATA E31): a step within this of one [ft], and not within it of the start, costs
#: :data:`AVOID_COST` more, relative to one in open space [-].
AVOID_RADIUS = 2.0
AVOID_COST = 20.0
#: The longest leg between two waypoints [ft].
MAX_LEG = 8.0
#: Where no way keeps the margin ε beside the platform, the route may pass with this much
#: beside its half-width w/2 instead [ft]; with less there is no way.
NARROW_SLACK = 0.05
#: The floor plan stores the slack up to this much [ft]: beyond it a cell is free and costs
#: what open space costs, so each footprint is measured only in a window round it.
SLACK_CAP = COMFORT + 1.0


ROUTE_MODES = ("none", "plan")
#: How a route is planned: ``grid``, the platform centre's way on the floor plan (this
#: module); ``poses``, the platform's poses, its length and heading included
#: (:mod:`lbcs_drake.model.lattice`, ERRATA E26), on the grid route's verdict;
#: :func:`lbcs_drake.model.problem.plan_way` chooses.
PLANNERS = ("grid", "poses")  # also config.ROUTE_PLANNERS


@dataclasses.dataclass(frozen=True)
class RouteSettings:
    """The route's settings (``config.Route``; ERRATA E23)."""

    mode: str = "none"  # none: the single pseudo-target; plan: a planned route [-]
    waypoint_radius: float = 2.0  # within this of a waypoint the next one takes over [ft]
    max_leg: float = MAX_LEG  # the longest straight leg between waypoints [ft]
    resolution: float = RESOLUTION  # the planning grid's cell [ft]
    replans: int = 3  # plans again from where the robot stands, at most this often [-]
    check_period: float = 0.5  # period of the check for a group that gave up [s]
    switch_speed: float = 1.0  # the next waypoint waits for speeds ≤ this × their limits [-]
    planner: str = "grid"  # grid: the centre's way; poses: the platform's poses (E26) [-]
    replanner: str = "grid"  # the planner of the plans made again when the escape gives up [-]
    anchor_margin: bool = False  # the margin kept for the arm's anchor too (ERRATA E28) [-]
    replan_legs: bool = False  # a plan made again is searched, even for a straight way (E30)
    avoid_stalled: bool = False  # a plan made again keeps off the waypoints stalled on (E31)
    replan_goal_tolerance: float = 1.0  # a plan made again over poses ends this near e0 (E33)

    @property
    def enabled(self) -> bool:
        return self.mode == "plan"

    @classmethod
    def from_config(cls, route) -> RouteSettings:
        """From a ``config.Route`` (None: no route)."""
        if route is None:
            return cls()
        return cls(**{f.name: getattr(route, f.name) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class Footprint:
    """An obstacle's footprint on the floor plan: the capsule of radius ``radius`` round the
    segment a–b (a disc when a = b) [ft]."""

    name: str  # "sphere k" or "rod k", 1-based as in the summary's clearances
    a: tuple[float, float]
    b: tuple[float, float]
    radius: float


@dataclasses.dataclass(frozen=True)
class Route:
    """The result of :func:`plan_route`.

    Attributes:
        waypoints: (K, 2) the platform centre's waypoints after the start, the goal last;
            empty when there is no route.
        length: the grid path's length [ft] (inf when there is none).
        clearance: the smallest slack along the path: distance to the nearest footprint
            or wall beyond what the platform needs [ft]; down to −ε within the platform's
            half-length of the start and the goal, where the margin may be given up.
        plan_time: wall time of the search [s].
        blocked_by: no route: the obstacles that close the passage ("walls" among them when
            the walls do); empty when there is a route.
        reason: no route: why, in words; "" when there is one.
        margin_kept: whether the route keeps w/2 + ε beside the platform all the way (away
            from its ends); False: only w/2 + :data:`NARROW_SLACK` where the way is narrower.
    """

    waypoints: np.ndarray
    length: float
    clearance: float
    plan_time: float
    blocked_by: tuple[str, ...] = ()
    reason: str = ""
    margin_kept: bool = True  # False: a way only for the platform without its margin ε
    #: (K,) the radius within which each waypoint takes over [ft]; None: the settings' one
    radii: np.ndarray | None = None
    planner: str = "grid"  # which planner made the waypoints (PLANNERS)

    @property
    def found(self) -> bool:
        return len(self.waypoints) > 0


def footprints(params, *, height: float | None = None) -> list[Footprint]:
    """The footprints of the obstacles the platform's box (floor to height a) can meet.

    Args:
        params: an :class:`lbcs_drake.model.potentials.LbcsParameters` (or anything with its
            obstacle arrays and ``robot.base_height``).
        height: the box's height; default a.
    """
    a = float(params.robot.base_height if height is None else height)
    out = []
    for k, (c, r) in enumerate(zip(params.sphere_centers, params.sphere_radii)):
        above = float(c[2]) - a  # how far the centre is above the box's top
        if float(c[2]) + r <= 0.0 or above >= r:
            continue  # under the floor, or wholly above the box
        radius = float(r) if above <= 0.0 else math.sqrt(r * r - above * above)
        out.append(Footprint(f"sphere {k + 1}", (c[0], c[1]), (c[0], c[1]), radius))
    for k, (p, q, r) in enumerate(zip(params.rod_starts, params.rod_ends, params.rod_radii)):
        part = _below(np.asarray(p, float), np.asarray(q, float), a + float(r))
        if part is None:
            continue
        (ax, ay), (bx, by) = part
        out.append(Footprint(f"rod {k + 1}", (ax, ay), (bx, by), float(r)))
    return out


def anchor_footprints(params) -> list[Footprint]:
    """The footprints of the obstacles wholly above the platform's box that come within ε of
    the arm's anchor, the centre at height a (ERRATA E28): the floor plan leaves them out, but
    a centre beneath one leaves the anchor, and the link that rises from it, less than ε from
    it. Each is the disc (a sphere) or capsule (the part of a rod below a + r + ε) whose
    radius is how far from its axis the anchor keeps ε: √((r + ε)² − h²), h the height of
    the obstacle's centre (a rod's lowest point) above a."""
    a, margin = float(params.robot.base_height), float(params.robot.safety_margin)
    out = []
    for k, (c, r) in enumerate(zip(params.sphere_centers, params.sphere_radii)):
        above = float(c[2]) - a
        if r <= above < r + margin:
            radius = math.sqrt((r + margin) ** 2 - above * above)
            out.append(Footprint(f"sphere {k + 1}", (c[0], c[1]), (c[0], c[1]), radius))
    for k, (p, q, r) in enumerate(zip(params.rod_starts, params.rod_ends, params.rod_radii)):
        p, q, r = np.asarray(p, float), np.asarray(q, float), float(r)
        if _below(p, q, a + r) is not None:
            continue  # a footprint of the box's own
        part = _below(p, q, a + r + margin)
        if part is None:
            continue
        above = min(float(p[2]), float(q[2])) - a
        (ax, ay), (bx, by) = part
        out.append(Footprint(f"rod {k + 1}", (ax, ay), (bx, by),
                             math.sqrt((r + margin) ** 2 - above * above)))
    return out


def _below(p, q, top: float):
    """The floor projection of the part of segment p–q with z ≤ top, or None."""
    if p[2] > q[2]:
        p, q = q, p
    if p[2] > top:
        return None
    if q[2] > top:  # cut where the segment rises through the top
        s = (top - p[2]) / (q[2] - p[2])
        q = p + s * (q - p)
    return (float(p[0]), float(p[1])), (float(q[0]), float(q[1]))


def needed_clearance(params) -> float:
    """What the platform needs beside its centre line: w/2 + ε [ft]."""
    return float(params.robot.half_width + params.robot.safety_margin)


@dataclasses.dataclass(frozen=True)
class FloorPlan:
    """The grid over the workspace's floor: the slack of every cell centre [ft] — its
    distance to the nearest footprint or wall minus :func:`needed_clearance`, capped at
    :data:`SLACK_CAP` — and which footprint (index, or −1 for a wall or none within the cap)
    is nearest."""

    origin: np.ndarray  # (x, y) of cell (0, 0)'s centre [ft]
    resolution: float  # [ft]
    slack: np.ndarray  # (rows along y, columns along x) [ft]
    nearest: np.ndarray  # (rows, columns) int: footprint index, −1 a wall
    prints: tuple[Footprint, ...]
    eta: tuple[float, float]  # (η1, η2): the walls' half-extents [ft]
    need: float  # w/2 + ε: what the slack is measured beyond [ft]
    #: with ``route.anchor_margin`` (ERRATA E28): the footprints the arm's anchor keeps ε
    #: from (:func:`anchor_footprints`), and every cell's distance beyond them (capped at
    #: :data:`SLACK_CAP`); else none
    anchor_prints: tuple[Footprint, ...] = ()
    anchor: np.ndarray | None = None

    def cells(self, points) -> tuple[np.ndarray, np.ndarray]:
        """The (rows, columns) of the cells whose centres are nearest to points (..., 2),
        clipped to the grid."""
        points = np.asarray(points, float)
        rows, cols = self.slack.shape
        col = np.round((points[..., 0] - self.origin[0]) / self.resolution).astype(int)
        row = np.round((points[..., 1] - self.origin[1]) / self.resolution).astype(int)
        return np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)

    def cell(self, xy) -> tuple[int, int]:
        """The (row, column) of the cell whose centre is nearest to xy, clipped to the grid."""
        row, col = self.cells(xy)
        return int(row), int(col)

    def centre(self, row, col) -> np.ndarray:
        return self.origin + self.resolution * np.array([col, row], dtype=float)

    def slack_at(self, points) -> np.ndarray:
        """The exact slack at points (K, 2) [ft] (not the grid's)."""
        points = np.atleast_2d(np.asarray(points, float))
        return _slack(points, self.prints, self.eta, self.need)[0]

    def anchor_at(self, points) -> np.ndarray:
        """The exact distance of the arm's anchor at points (K, 2) beyond the anchor
        footprints [ft]: negative where it keeps less than ε from one; inf without any."""
        points = np.atleast_2d(np.asarray(points, float))
        return _slack(points, self.anchor_prints, (np.inf, np.inf), 0.0)[0]

    @property
    def comfort(self) -> np.ndarray:
        """The slack the route's cost near obstacles is measured by: the slack, and with
        anchor footprints the anchor's distance beyond them where that is less."""
        return self.slack if self.anchor is None else np.minimum(self.slack, self.anchor)


def _slack(points, prints, eta, need):
    """(slack, nearest) of points (K, 2): distance to the nearest footprint or wall minus
    ``need``, and that footprint's index (−1 a wall)."""
    x, y = points[:, 0], points[:, 1]
    best = np.minimum.reduce([eta[0] - x, eta[0] + x, eta[1] - y, eta[1] + y])
    nearest = np.full(len(points), -1)
    for i, f in enumerate(prints):
        dist = _to_axis(points, f) - f.radius
        closer = dist < best
        best = np.where(closer, dist, best)
        nearest = np.where(closer, i, nearest)
    return best - need, nearest


def _to_axis(points, footprint: Footprint) -> np.ndarray:
    """The distance of points (K, 2) to a footprint's axis, the segment a–b [ft]."""
    a, b = np.asarray(footprint.a), np.asarray(footprint.b)
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd == 0.0 else np.clip(((points - a) @ d) / dd, 0.0, 1.0)
    return np.hypot(*(points - (a + t[:, None] * d)).T)


def floor_plan(params, resolution: float = RESOLUTION, *, anchor: bool = False) -> FloorPlan:
    """The grid of the workspace's floor and the slack of every cell (see :class:`FloorPlan`),
    capped at :data:`SLACK_CAP`: each footprint is measured in the window of cells it can
    bring below the cap, so the cost grows with the obstacles' area, not their number times
    the floor's. ``anchor``: the anchor footprints' grid too (``route.anchor_margin``,
    ERRATA E28)."""
    eta = (float(params.eta[0]), float(params.eta[1]))
    need = needed_clearance(params)
    prints = tuple(footprints(params))
    xs = np.arange(-eta[0], eta[0] + 0.5 * resolution, resolution)
    ys = np.arange(-eta[1], eta[1] + 0.5 * resolution, resolution)
    gx, gy = np.meshgrid(xs, ys)
    walls = np.minimum.reduce([eta[0] - gx, eta[0] + gx, eta[1] - gy, eta[1] + gy])
    slack, nearest = _measure(prints, (gx, gy), np.minimum(walls - need, SLACK_CAP), need)
    if not anchor:
        return FloorPlan(np.array([xs[0], ys[0]]), resolution, slack, nearest, prints, eta, need)
    uppers = tuple(anchor_footprints(params))
    beyond, _ = _measure(uppers, (gx, gy), np.full(slack.shape, SLACK_CAP), 0.0)
    return FloorPlan(np.array([xs[0], ys[0]]), resolution, slack, nearest, prints, eta, need,
                     uppers, beyond)


def _measure(prints, grid, slack, need):
    """(slack, nearest): ``slack`` (changed in place) lowered to each footprint's distance
    beyond ``need`` where that is less, in the window of cells it can bring below
    :data:`SLACK_CAP`, and the index of the footprint that sets it (−1: none)."""
    gx, gy = grid
    xs, ys = gx[0], gy[:, 0]
    nearest = np.full(slack.shape, -1)
    for i, f in enumerate(prints):
        reach = f.radius + need + SLACK_CAP
        lo = np.minimum(f.a, f.b) - reach
        hi = np.maximum(f.a, f.b) + reach
        c0, c1 = np.searchsorted(xs, [lo[0], hi[0]])
        r0, r1 = np.searchsorted(ys, [lo[1], hi[1]])
        if c0 >= c1 or r0 >= r1:
            continue
        window = np.column_stack([gx[r0:r1, c0:c1].ravel(), gy[r0:r1, c0:c1].ravel()])
        d, _ = _slack(window, (f,), (np.inf, np.inf), need)
        d = d.reshape(r1 - r0, c1 - c0)
        closer = d < slack[r0:r1, c0:c1]
        slack[r0:r1, c0:c1] = np.where(closer, d, slack[r0:r1, c0:c1])
        nearest[r0:r1, c0:c1] = np.where(closer, i, nearest[r0:r1, c0:c1])
    return slack, nearest


def avoid_cost(points, start, avoid) -> np.ndarray:
    """The extra cost of a step at ``points`` (..., 2) [ft] near the waypoints ``avoid``
    (K, 2) (:data:`AVOID_RADIUS`, :data:`AVOID_COST`; ERRATA E31): zero beyond the radius of
    every one, and within the radius of the ``start``."""
    points = np.asarray(points, float)
    extra = np.zeros(points.shape[:-1])
    if len(avoid) == 0:
        return extra
    away = np.hypot(*np.moveaxis(points - np.asarray(start, float)[:2], -1, 0)) > AVOID_RADIUS
    for a in np.asarray(avoid, float).reshape(-1, 2):
        near = np.hypot(*np.moveaxis(points - a, -1, 0)) <= AVOID_RADIUS
        extra += AVOID_COST * (near & away)
    return extra


def plan_route(params, start, goal, *, resolution: float = RESOLUTION,
               max_leg: float = MAX_LEG, plan: FloorPlan | None = None,
               straight: bool = True, avoid=()) -> Route:
    """The platform centre's route from ``start`` to ``goal`` (x, y) [ft] through free space.

    Args:
        params: the scheme's parameters (obstacles, workspace, robot).
        start, goal: (x, y) of the platform centre [ft].
        resolution: the grid's cell size [ft].
        max_leg: the longest straight leg between two waypoints [ft].
        plan: a floor plan already built for these parameters (else built here).
        straight: where the straight way keeps the margin, the route is the goal alone
            (law (13) needs no waypoint there); False: the way is searched and cut into legs
            of at most ``max_leg`` all the same (``route.replan_legs``, ERRATA E30).
        avoid: (K, 2) waypoints to keep off where the search can (:func:`avoid_cost`,
            ``route.avoid_stalled``, ERRATA E31).

    Returns:
        A :class:`Route`; without a route, ``blocked_by`` and ``reason`` say why. The route
        over the platform's poses is :func:`lbcs_drake.model.lattice.plan_pose_route`.
    """
    clock = time.perf_counter()
    plan = floor_plan(params, resolution) if plan is None else plan
    return _plan_centre(params, start, goal, resolution, max_leg, plan, clock, straight,
                        avoid)


def enclosure(params, start, heading: float, goal, *, prints=None) -> Route | None:
    """The verdict of an obstacle that stands inside the platform's outline at its start
    (ERRATA E27), or None when there is none or the goal is within the platform's reach of it.

    The platform meets obstacles with its four side faces (section 5.2), so D admits a pose
    with a post or a low sphere *inside* the outline, clear of every face: a run whose start
    stands round a footprint (its axis inside the rectangle of half-extents ℓ/2, w/2). No face
    can pass that axis without touching it, so the centre stays within the rectangle's
    half-diagonal of it for good; a goal farther than that is unreachable.

    Args:
        params: the scheme's parameters.
        start, goal: (x, y) of the platform centre [ft].
        heading: the platform's heading at the start [rad].
        prints: the footprints, if found already.
    """
    clock = time.perf_counter()
    robot = params.robot
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    c, s = math.cos(heading), math.sin(heading)
    reach = math.hypot(robot.half_length, robot.half_width)
    for footprint in footprints(params) if prints is None else prints:
        a, b = np.asarray(footprint.a, float), np.asarray(footprint.b, float)
        local = [((p - start) @ (c, s), (p - start) @ (-s, c)) for p in (a, 0.5 * (a + b), b)]
        if not any(abs(u) < robot.half_length and abs(v) < robot.half_width for u, v in local):
            continue
        away = float(_to_axis(goal[None, :], footprint)[0])
        if away > reach:
            return _no_route(clock, (footprint.name,), (
                f"{footprint.name} stands inside the platform's outline at its start, clear "
                f"of the side faces that avoid it (section 5.2): no face can pass it, so the "
                f"centre stays within {reach:.2f} ft of it, and the goal {_xy(goal)} is "
                f"{away:.2f} ft from it"))
    return None


def _plan_centre(params, start, goal, resolution, max_leg, plan, clock,
                 straight: bool = True, avoid=()) -> Route:
    """:func:`plan_route`'s grid search (``planner: grid``)."""
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    margin = float(params.robot.safety_margin)
    # the goal: the platform rests there, and may give up its margin ε beside it (its safety
    # box has ε fore and aft only); the start is where it stands, in D, with the slack it has
    slack = float(plan.slack_at(goal)[0])
    if slack < -margin:
        name = nearest_name(plan, goal)
        return _no_route(clock, (name,), f"the platform has no room at its goal "
                         f"({_xy(goal)}): {name} is {-slack - margin:.2f} ft too close")
    half = params.robot.half_length
    ends_near = (start, goal, half)  # where the anchor, like the box, may keep less
    if straight and _segment_free(plan, start, goal, lambda points: np.zeros(len(points)),
                                  ends_near):
        # the straight way keeps w/2 + ε beside the platform: the pseudo-target alone
        length = float(np.hypot(*(goal - start)))
        return Route(goal[None, :].copy(), length, float(min(plan.slack_at(
            np.linspace(start, goal, max(2, math.ceil(length / plan.resolution)))))),
            time.perf_counter() - clock)
    rows, cols = np.indices(plan.slack.shape)
    centres = plan.origin + plan.resolution * np.stack([cols, rows], axis=-1)
    near = [np.hypot(*(centres - p).transpose(2, 0, 1)) <= params.robot.half_length
            for p in (start, goal)]
    # near the start, no less slack than the start's own where it stands inside the margin
    start_floor = min(0.0, float(plan.slack_at(start)[0]))
    ends = (near[0] & (plan.slack >= start_floor)) | (near[1] & (plan.slack >= -margin))
    s, g = plan.cell(start), plan.cell(goal)
    weight = 1.0 + PROXIMITY_COST * np.clip(1.0 - plan.comfort / COMFORT, 0.0, 1.0)
    weight = weight + avoid_cost(centres, start, avoid)
    target = g[0] * plan.slack.shape[1] + g[1]
    # with the margin beside the platform (and the anchor's, E28) if there is such a way,
    # else with NARROW_SLACK
    for floor in (0.0, NARROW_SLACK - margin):
        kept = plan.slack >= floor
        if floor == 0.0 and plan.anchor is not None:
            kept &= plan.anchor >= 0.0
        free = kept | ends
        free[s] = free[g] = True
        distance, parent = _dijkstra(free, weight, s[0] * free.shape[1] + s[1])
        if math.isfinite(distance.ravel()[target]):
            break
    else:
        from_goal, _ = _dijkstra(free, weight, target)
        blocked = _blocking(plan, np.isfinite(distance), np.isfinite(from_goal), floor)
        names = ", ".join(blocked)
        return _no_route(clock, blocked, f"no way for the platform from {_xy(start)} to "
                         f"{_xy(goal)}, even with only w/2 + {NARROW_SLACK:.2f} ft beside it "
                         f"(its margin ε given up): closed by {names}")
    cells = _path(parent, target, free.shape[1])
    points = np.array([plan.centre(r, c) for r, c in cells])
    points[0], points[-1] = start, goal

    def leg_floor(samples):  # the slack a leg keeps: relaxed as the search was at the ends
        at_start = np.hypot(*(samples - start).T) <= half
        at_goal = np.hypot(*(samples - goal).T) <= half
        return np.where(at_start, min(floor, start_floor),
                        np.where(at_goal, min(floor, -margin), floor))

    waypoints = _thin(plan, points, max_leg, leg_floor, ends_near if floor == 0.0 else None)
    length = float(np.sum(np.hypot(*np.diff(points, axis=0).T)))
    clearance = float(np.min(plan.slack[tuple(np.array(cells).T)]))
    return Route(waypoints, length, clearance, time.perf_counter() - clock,
                 margin_kept=floor == 0.0)


def _xy(point) -> str:
    return f"({point[0]:.2f}, {point[1]:.2f})"


def nearest_name(plan: FloorPlan, point) -> str:
    """The footprint (or "the walls") nearest to the point (x, y)."""
    k = int(_slack(np.atleast_2d(point), plan.prints, plan.eta, plan.need)[1][0])
    return "the walls" if k < 0 else plan.prints[k].name


def _no_route(clock, blocked, reason) -> Route:
    return Route(np.zeros((0, 2)), math.inf, math.nan, time.perf_counter() - clock,
                 tuple(blocked), reason)


def _blocking(plan: FloorPlan, from_start: np.ndarray, from_goal: np.ndarray,
              floor: float = 0.0):
    """What separates the region reached from the start from the one reached from the goal:
    the footprints (and walls) nearest to the blocked cells (slack below ``floor``)
    bordering both."""

    def rim(reached):
        near = np.zeros_like(reached)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            near |= np.roll(reached, (dr, dc), axis=(0, 1))
        return set(plan.nearest[near & ~reached & (plan.slack < floor)].tolist())

    ids = sorted(rim(from_start) & rim(from_goal)) or sorted(rim(from_goal))
    return tuple(("the walls" if k < 0 else plan.prints[k].name) for k in ids)


def parent_chain(parent, target) -> list[int]:
    """The nodes of a search's path to ``target``, from its source, by the search's parent
    links (−1 at the source)."""
    nodes = []
    k = int(target)
    while k >= 0:
        nodes.append(k)
        k = int(parent[k])
    return nodes[::-1]


def _path(parent, target, cols) -> list[tuple[int, int]]:
    return [divmod(k, cols) for k in parent_chain(parent, target)]


def _segment_free(plan: FloorPlan, p, q, floor, ends_near=None) -> bool:
    """Whether the straight leg p–q keeps a slack of at least ``floor(points)`` (sampled at
    a tenth of a cell); with ``ends_near`` = (start, goal, half-length), the arm's anchor its
    margin too (:func:`anchor_clear`)."""
    count = max(2, math.ceil(np.hypot(*(q - p)) / (0.1 * plan.resolution)) + 1)
    points = p + np.linspace(0.0, 1.0, count)[:, None] * (q - p)
    if ends_near is not None and not anchor_clear(plan, points, *ends_near):
        return False
    return bool(np.all(plan.slack_at(points) >= floor(points)))


def anchor_clear(plan: FloorPlan, points, start, goal, half: float) -> bool:
    """Whether the arm's anchor keeps ε from every anchor footprint (ERRATA E28) at the points
    (K, 2) farther than ``half`` from the start and the goal, where the box may keep less
    too; True without anchor footprints."""
    if not plan.anchor_prints:
        return True
    points = np.atleast_2d(np.asarray(points, float))
    return bool(np.all((plan.anchor_at(points) >= 0.0) | near_ends(points, start, goal, half)))


def near_ends(points, start, goal, half: float) -> np.ndarray:
    """Which of the points (K, 2) are within ``half`` of the start or of the goal: where the
    box, and the anchor, may keep less than the margin."""
    return (np.hypot(*(points - start).T) <= half) | (np.hypot(*(points - goal).T) <= half)


def _thin(plan: FloorPlan, points, max_leg: float, floor, ends_near=None) -> np.ndarray:
    """Waypoints along the path: from each one, the farthest path point reachable in a
    straight leg of at most ``max_leg`` whose slack is at least ``floor`` (a function of
    the points, as :func:`plan_route` relaxes it at the ends), and with ``ends_near`` whose
    anchor keeps its margin (:func:`_segment_free`); the goal last."""
    out, i = [], 0
    last = len(points) - 1
    while i < last:
        j = last
        while j > i + 1 and (np.hypot(*(points[j] - points[i])) > max_leg
                             or not _segment_free(plan, points[i], points[j], floor,
                                                  ends_near)):
            j -= 1
        out.append(points[j])
        i = j
    return np.array(out).reshape(-1, 2)


def _dijkstra(free, weight, source):
    search = _compiled_dijkstra() or _dijkstra_python
    rows, cols = free.shape
    distance, parent = search(free.ravel(), weight.ravel().astype(float), rows, cols, source)
    return distance.reshape(rows, cols), parent


def _dijkstra_python(free, weight, rows, cols, source):
    """8-connected Dijkstra over the free cells; a step costs its length times the mean
    weight of its two cells."""
    n = rows * cols
    distance = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    distance[source] = 0.0
    heap = [(0.0, source)]
    diagonal = math.sqrt(2.0)
    steps = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0), (1, 1, diagonal),
             (1, -1, diagonal), (-1, 1, diagonal), (-1, -1, diagonal))
    while heap:
        d, k = heapq.heappop(heap)
        if d > distance[k]:
            continue
        r = k // cols
        c = k - r * cols
        for dr, dc, length in steps:
            rr, cc = r + dr, c + dc
            if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                continue
            j = rr * cols + cc
            if not free[j]:
                continue
            nd = d + length * 0.5 * (weight[k] + weight[j])
            if nd < distance[j]:
                distance[j] = nd
                parent[j] = k
                heapq.heappush(heap, (nd, j))
    return distance, parent


_COMPILED_SEARCH = []


def _compiled_dijkstra():
    """:func:`_dijkstra_python` compiled by numba (cached on disk), or None without numba."""
    if not _COMPILED_SEARCH:
        try:
            import numba
        except ImportError:
            _COMPILED_SEARCH.append(None)
        else:
            _COMPILED_SEARCH.append(numba.njit(cache=True)(_dijkstra_python))
    return _COMPILED_SEARCH[0]
