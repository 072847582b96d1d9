"""A route that respects the platform's heading: a search over poses (ERRATA E26).

The grid route (:mod:`lbcs_drake.model.route`) plans the platform *centre*'s way with
w/2 + ε beside it; it knows nothing of the platform's length or heading. A platform 7 ft long
(with its margin) that arrives at a waypoint facing along one passage and must leave along
another needs room to turn there, and a centre line through a gap says nothing about it. This
module searches the poses themselves.

*The lattice.* A pose is the rear axle's midpoint on a grid (``RESOLUTION``) and one of 16
headings, those of the grid steps (1, 0), (2, 1), (1, 1), (1, 2), ... System (3) turns the
platform about that point when v = 0, so a turn in place keeps the cell and changes the
heading by one step; a move goes one step forward or back along the heading. A pose is free
when the platform's safety box — half-length ℓ0/2 + ε, with w/2 + ε beside its centre line
(the grid route's clearance) — keeps off every footprint and inside the walls; within the
platform's half-length of the start the box may shrink to what the platform has where it
stands (:func:`start_margin`), and of the goal give up its margin to
:data:`~lbcs_drake.model.route.NARROW_SLACK`, as the grid route's ends may. A Dijkstra search
(compiled with numba) costs a move its length, a reverse move :data:`REVERSE_COST` times
that and a turn step :data:`TURN_COST`, each times the grid route's weight near the
footprints, and stops at the first pose whose centre is within :data:`GOAL_TOLERANCE` of the
goal.

*The waypoints.* Law (13) drives the centre straight at a waypoint, so the path becomes
straight legs along which the heading stays within :data:`ALIGN` of the leg and the box keeps
off every footprint, each at most ``max_leg`` long, and where the path turns the platform
in place the turn's end is a waypoint of its own. A waypoint after which the platform turns
or reverses is one it must reach (:data:`TURN_RADIUS`), not merely pass near: that is where
the search found room to turn.

Pure NumPy and numba, no Drake systems.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time

import numpy as np

from lbcs_drake.model import route as grid

try:  # this module is imported only where a pose route is asked for
    import numba

    _jit = numba.njit(cache=True)
except ImportError:  # the same functions in Python
    def _jit(function):
        return function

#: The lattice's cell [ft].
RESOLUTION = 0.5
#: The 16 headings: the directions of these grid steps (dx, dy), counter-clockwise from +x.
STEPS = ((1, 0), (2, 1), (1, 1), (1, 2), (0, 1), (-1, 2), (-1, 1), (-2, 1),
         (-1, 0), (-2, -1), (-1, -1), (-1, -2), (0, -1), (1, -2), (1, -1), (2, -1))
HEADINGS = len(STEPS)
ANGLES = np.array([math.atan2(dy, dx) for dx, dy in STEPS])
#: A reverse move costs this many times a forward one [-].
REVERSE_COST = 2.0
#: A turn in place by one heading step costs as much as a move of this length [ft].
TURN_COST = 2.0
#: Along a leg the heading stays within this of the leg's line [rad].
ALIGN = math.radians(10.0)
#: A waypoint the platform turns or reverses at must be reached within this [ft].
TURN_RADIUS = 1.0
#: The search ends at a pose whose centre is within this of the goal [ft]; law (13) drives
#: the last waypoint, the goal itself, home.
GOAL_TOLERANCE = 1.0
#: Half a cell's diagonal [ft]: for each heading the pose centres make a grid of
#: ``RESOLUTION`` (the axle's, shifted by ℓ0/2 along the heading), so every point has a pose
#: of every heading within this of it; ``route.replan_goal_tolerance`` of the preset.
HALF_DIAGONAL = RESOLUTION * math.sqrt(0.5)
#: Moves of the path: forward, reverse, a turn in place.
FORWARD, REVERSE, TURN = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class PosePath:
    """The search's path: the platform centre (K, 2) [ft], heading (K,) [rad] and the move into
    each pose (K,) (FORWARD, REVERSE or TURN; the first pose's is −1)."""

    centres: np.ndarray
    headings: np.ndarray
    moves: np.ndarray


@dataclasses.dataclass(frozen=True)
class LatticePlan:
    """The result of :func:`plan_poses`: the path (None: none found), the waypoints (K, 2) and
    the radius within which each takes over (K,) [ft], whether the box kept its margin."""

    path: PosePath | None
    waypoints: np.ndarray
    radii: np.ndarray
    margin_kept: bool
    plan_time: float

    @property
    def found(self) -> bool:
        return self.path is not None


def box(params, *, margin: float | None = None) -> tuple[float, float]:
    """The platform's box for the lattice: (half-length, half-width) [ft], with ``margin``
    fore, aft and beside (default its safety margin ε)."""
    robot = params.robot
    margin = float(robot.safety_margin) if margin is None else margin
    return 0.5 * robot.axle_distance + margin, robot.half_width + margin


def start_margin(params, start, heading, *, prints=None) -> float:
    """The margin of the box near the start: :data:`~lbcs_drake.model.route.NARROW_SLACK`,
    or less where the platform stands closer than that to a footprint or a wall [ft]
    (``prints``: the footprints, if found already)."""
    margin = grid.NARROW_SLACK
    smallest = -0.5 * min(params.robot.axle_distance, params.robot.axle_length)
    while margin > smallest:
        clearance = float(pose_clearance(params, start, heading, margin=margin,
                                         prints=prints)[0])
        if clearance >= 0.0:
            break
        margin = max(smallest, margin + clearance - 0.02)
    return margin


def pose_clearance(params, centres, headings, *, margin: float | None = None,
                   prints=None) -> np.ndarray:
    """The distance of the box (:func:`box`, with ``margin``) at each pose (centre (K, 2),
    heading (K,)) to the nearest footprint or wall [ft]: negative where it overlaps one (the
    walls: by how far a corner is out). ``prints``: the footprints, if found already."""
    centres = np.atleast_2d(np.asarray(centres, float))
    headings = np.atleast_1d(np.asarray(headings, float))
    return _pose_clearance(centres, headings, *box(params, margin=margin),
                           *_obstacles(params, prints))


def free_poses(params, resolution: float = RESOLUTION, margin: float | None = None, *,
               prints=None) -> tuple[np.ndarray, np.ndarray]:
    """The lattice over the workspace's floor: (the (x, y) of cell (0, 0) [ft], and
    free[h, row, col]: whether the box (:func:`box`, with ``margin``) keeps off every
    footprint and inside the walls with the rear axle's midpoint at the cell and heading
    ``ANGLES[h]``). ``prints``: the footprints, if found already."""
    segments, radii, eta = _obstacles(params, prints)
    xs = np.arange(-eta[0], eta[0] + 0.5 * resolution, resolution)
    ys = np.arange(-eta[1], eta[1] + 0.5 * resolution, resolution)
    origin = np.array([xs[0], ys[0]])
    free = _free_map(origin, resolution, len(ys), len(xs),
                     0.5 * params.robot.axle_distance, *box(params, margin=margin),
                     segments, radii, eta)
    return origin, free.astype(bool)


def _obstacles(params, prints=None):
    """(segments (F, 4), radii (F,), the walls' half-extents (2,)) of the footprints
    (``prints``, else found here) for the compiled functions."""
    prints = grid.footprints(params) if prints is None else prints
    segments = np.array([[*f.a, *f.b] for f in prints], float).reshape(-1, 4)
    radii = np.array([f.radius for f in prints], float)
    return segments, radii, np.asarray(params.eta[:2], float)


@_jit
def _pose_clearance(centres, headings, half_length, half_width, segments, radii, eta):
    c, s = np.cos(headings), np.sin(headings)
    reach_x = np.abs(centres[:, 0]) + half_length * np.abs(c) + half_width * np.abs(s)
    reach_y = np.abs(centres[:, 1]) + half_length * np.abs(s) + half_width * np.abs(c)
    best = np.minimum(eta[0] - reach_x, eta[1] - reach_y)
    for k in range(len(segments)):
        for i in range(len(centres)):
            d = _segment_box(segments[k], centres[i], c[i], s[i], half_length, half_width)
            best[i] = min(best[i], d - radii[k])
    return best


@_jit
def _segment_box(segment, centre, c, s, half_length, half_width):
    """Distance from the segment (ax, ay, bx, by) to the box centred at ``centre`` with
    heading (c, s) and these half-extents (0 where they meet)."""
    ax, ay = segment[0] - centre[0], segment[1] - centre[1]
    bx, by = segment[2] - centre[0], segment[3] - centre[1]
    px, py = c * ax + s * ay, -s * ax + c * ay  # in the box's frame
    qx, qy = c * bx + s * by, -s * bx + c * by
    if _meets(px, py, qx, qy, half_length, half_width):
        return 0.0
    best = min(_point_box(px, py, half_length, half_width),
               _point_box(qx, qy, half_length, half_width))
    for cx in (-half_length, half_length):
        for cy in (-half_width, half_width):
            best = min(best, _point_segment(cx, cy, px, py, qx, qy))
    return best


@_jit
def _point_box(x, y, half_length, half_width):
    return math.hypot(max(abs(x) - half_length, 0.0), max(abs(y) - half_width, 0.0))


@_jit
def _point_segment(x, y, px, py, qx, qy):
    dx, dy = qx - px, qy - py
    dd = dx * dx + dy * dy
    t = 0.0 if dd == 0.0 else min(max(((x - px) * dx + (y - py) * dy) / dd, 0.0), 1.0)
    return math.hypot(x - px - t * dx, y - py - t * dy)


@_jit
def _meets(px, py, qx, qy, half_length, half_width):
    """Whether the segment p–q meets the box [−L, L] × [−W, W] (Liang–Barsky)."""
    dx, dy = qx - px, qy - py
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, px + half_length), (dx, half_length - px),
                 (-dy, py + half_width), (dy, half_width - py)):
        if p == 0.0:
            if q < 0.0:
                return False
        else:
            r = q / p
            if p < 0.0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return False
    return True


@_jit
def _free_map(origin, resolution, rows, cols, half_axle, half_length, half_width,
              segments, radii, eta):
    """free[h, row, col]: whether the box is clear with the axle at that cell and heading h;
    each footprint is checked only in the window of cells it can reach."""
    free = np.ones((HEADINGS, rows, cols), dtype=np.uint8)
    reach = math.hypot(half_length, half_width)
    for h in range(HEADINGS):
        c, s = math.cos(ANGLES[h]), math.sin(ANGLES[h])
        for row in range(rows):
            y = origin[1] + resolution * row + half_axle * s
            for col in range(cols):
                x = origin[0] + resolution * col + half_axle * c
                if (abs(x) + half_length * abs(c) + half_width * abs(s) > eta[0]
                        or abs(y) + half_length * abs(s) + half_width * abs(c) > eta[1]):
                    free[h, row, col] = 0
        for k in range(len(segments)):
            seg = segments[k]
            grow = radii[k] + reach
            lo_x = min(seg[0], seg[2]) - grow - half_axle * c
            hi_x = max(seg[0], seg[2]) + grow - half_axle * c
            lo_y = min(seg[1], seg[3]) - grow - half_axle * s
            hi_y = max(seg[1], seg[3]) + grow - half_axle * s
            c0 = max(0, math.floor((lo_x - origin[0]) / resolution))
            c1 = min(cols - 1, math.ceil((hi_x - origin[0]) / resolution))
            r0 = max(0, math.floor((lo_y - origin[1]) / resolution))
            r1 = min(rows - 1, math.ceil((hi_y - origin[1]) / resolution))
            centre = np.empty(2)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    if free[h, row, col] == 0:
                        continue
                    centre[0] = origin[0] + resolution * col + half_axle * c
                    centre[1] = origin[1] + resolution * row + half_axle * s
                    if _segment_box(seg, centre, c, s, half_length, half_width) < radii[k]:
                        free[h, row, col] = 0
    return free


@_jit
def _search(free, weight, goal, rows, cols, dxs, dys, lengths, resolution,
            reverse_cost, turn_cost, source):
    """Dijkstra over the poses (h, row, col), flattened; stops at the first goal pose.
    Returns (the goal pose reached or −1, parent, move)."""
    plane = rows * cols
    n = HEADINGS * plane
    distance = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    move = np.full(n, -1, dtype=np.int64)
    distance[source] = 0.0
    heap = [(0.0, source)]
    while heap:
        d, k = heapq.heappop(heap)
        if d > distance[k]:
            continue
        if goal[k]:
            return k, parent, move
        h = k // plane
        rest = k - h * plane
        r = rest // cols
        c = rest - r * cols
        for kind in range(4):
            if kind < 2:  # forward, reverse
                sign = 1 if kind == 0 else -1
                rr, cc, hh = r + sign * dys[h], c + sign * dxs[h], h
                if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                    continue
                step = lengths[h] * resolution * (1.0 if kind == 0 else reverse_cost)
            else:  # a turn in place, one heading step either way
                rr, cc = r, c
                hh = (h + (1 if kind == 2 else HEADINGS - 1)) % HEADINGS
                step = turn_cost
            j = hh * plane + rr * cols + cc
            if not free[j]:
                continue
            nd = d + step * 0.5 * (weight[k] + weight[j])
            if nd < distance[j]:
                distance[j] = nd
                parent[j] = k
                move[j] = min(kind, TURN)
                heapq.heappush(heap, (nd, j))
    return -1, parent, move


def plan_pose_route(params, start, heading: float, goal, *,
                    resolution: float = grid.RESOLUTION, max_leg: float = grid.MAX_LEG,
                    waypoint_radius: float = 2.0,
                    plan: grid.FloorPlan | None = None, straight: bool = True,
                    avoid=(), goal_tolerance: float = GOAL_TOLERANCE) -> grid.Route:
    """The route over the platform's poses (``route: {planner: poses}``): the grid route's
    verdict and length (:func:`lbcs_drake.model.route.plan_route`), with the waypoints and
    radii of :func:`plan_poses` where the pose search finds a way (else the grid's). Where
    the grid's route is the pseudo-target alone (a straight way with room, on which law (13)
    needs no waypoint) it stands as it is, unless ``straight`` is false (``route.replan_legs``,
    ERRATA E30: the poses are searched all the same, and the grid's fallback searched too).

    Args:
        params: the scheme's parameters.
        start, goal: (x, y) of the platform centre [ft].
        heading: the platform's heading at the start [rad].
        resolution: the grid route's cell [ft].
        max_leg: the longest straight leg [ft].
        waypoint_radius: the radius of a waypoint passed straight on [ft].
        plan: the grid route's floor plan, else built here.
        straight: whether a straight way with room stands as the pseudo-target alone.
        avoid: (K, 2) waypoints to keep off where the search can (ERRATA E31).
        goal_tolerance: the pose search ends within this of the goal [ft] (ERRATA E33).
    """
    clock = time.perf_counter()
    plan = grid.floor_plan(params, resolution) if plan is None else plan
    way = grid.plan_route(params, start, goal, resolution=resolution, max_leg=max_leg,
                          plan=plan, avoid=avoid)
    if not way.found or (straight and len(way.waypoints) == 1):  # no way, or straight
        return way
    poses = plan_poses(params, start, heading, goal, max_leg=max_leg,
                       waypoint_radius=waypoint_radius, plan=plan, avoid=avoid,
                       goal_tolerance=goal_tolerance)
    if not poses.found:
        return way if straight else grid.plan_route(
            params, start, goal, resolution=resolution, max_leg=max_leg, plan=plan,
            straight=False, avoid=avoid)
    return dataclasses.replace(way, waypoints=poses.waypoints, radii=poses.radii,
                               margin_kept=way.margin_kept and poses.margin_kept,
                               plan_time=time.perf_counter() - clock, planner="poses")


def plan_poses(params, start, heading: float, goal, *, resolution: float = RESOLUTION,
               max_leg: float = grid.MAX_LEG, waypoint_radius: float = 2.0,
               plan: grid.FloorPlan | None = None, avoid=(),
               goal_tolerance: float = GOAL_TOLERANCE) -> LatticePlan:
    """The platform's path from ``start`` (its centre (x, y) [ft], facing ``heading`` [rad])
    to a pose with its centre at ``goal``, and its waypoints (see the module's text).

    Args:
        params: the scheme's parameters (obstacles, workspace, robot).
        start, goal: (x, y) of the platform centre [ft].
        heading: the platform's heading ϑ at the start [rad].
        resolution: the lattice's cell [ft].
        max_leg: the longest straight leg [ft].
        waypoint_radius: the radius of a waypoint the platform passes straight on [ft].
        plan: the grid route's floor plan (its weights near the footprints), else built here.
        avoid: (K, 2) waypoints to keep off where the search can
            (:func:`lbcs_drake.model.route.avoid_cost`, ERRATA E31).
        goal_tolerance: the search ends at the first pose whose centre is within this of
            ``goal`` [ft]; from :data:`HALF_DIAGONAL` up every heading has such a pose.

    Returns:
        A :class:`LatticePlan`; ``found`` false where no pose path was found (which does not
        prove that there is no way: the grid route decides that).
    """
    clock = time.perf_counter()
    plan = grid.floor_plan(params) if plan is None else plan
    robot = params.robot
    half_axle = 0.5 * robot.axle_distance
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    heading = float(heading)
    prints = plan.prints
    origin, tight = free_poses(params, resolution, prints=prints)
    _, loose = free_poses(params, resolution, margin=grid.NARROW_SLACK, prints=prints)
    at_start = start_margin(params, start, heading, prints=prints)
    begin = loose if at_start == grid.NARROW_SLACK else free_poses(  # the same map, once
        params, resolution, margin=at_start, prints=prints)[1]
    _, rows, cols = tight.shape
    # every pose's centre, and its distance to the start and to the goal
    col_grid, row_grid = np.meshgrid(np.arange(cols), np.arange(rows))
    axle = origin + resolution * np.stack([col_grid, row_grid], axis=-1)  # (rows, cols, 2)
    centres = (axle[None, :, :, :]
               + half_axle * np.stack([np.cos(ANGLES), np.sin(ANGLES)], -1)[:, None, None, :])
    to_start = np.hypot(*(centres - start).transpose(3, 0, 1, 2))
    to_goal = np.hypot(*(centres - goal).transpose(3, 0, 1, 2))
    # near the start the box may keep as little as where the platform stands, near the goal
    # (where it rests) the narrow slack
    ends = ((to_start <= robot.half_length) & begin) | ((to_goal <= robot.half_length) & loose)
    if plan.anchor_prints:  # with the margin, the arm's anchor keeps it too (ERRATA E28)
        tight = tight & (plan.anchor_at(centres.reshape(-1, 2)) >= 0.0).reshape(tight.shape)
    weight = 1.0 + grid.PROXIMITY_COST * np.clip(
        1.0 - plan.comfort[plan.cells(centres)] / grid.COMFORT, 0.0, 1.0)
    weight = weight + grid.avoid_cost(centres, start, avoid)
    goal_poses = to_goal <= goal_tolerance
    h0 = int(np.argmin(np.abs(np.angle(np.exp(1j * (ANGLES - heading))))))
    source_axle = start - half_axle * np.array([math.cos(heading), math.sin(heading)])
    r0 = min(max(round((source_axle[1] - origin[1]) / resolution), 0), rows - 1)
    c0 = min(max(round((source_axle[0] - origin[0]) / resolution), 0), cols - 1)
    source = (h0 * rows + r0) * cols + c0
    dxs = np.array([dx for dx, _ in STEPS], np.int64)
    dys = np.array([dy for _, dy in STEPS], np.int64)
    lengths = np.hypot(dxs, dys).astype(float)
    for margin_kept, free in ((True, tight | ends), (False, loose | ends)):
        free = free.astype(np.uint8).ravel()
        free[source] = 1
        reached = free.astype(bool) & goal_poses.ravel()
        found, parent, move = _search(free, weight.ravel(), reached.astype(np.uint8), rows, cols,
                                     dxs, dys, lengths, resolution, REVERSE_COST, TURN_COST,
                                     source)
        if found >= 0:
            break
    else:
        return LatticePlan(None, np.zeros((0, 2)), np.zeros(0), False,
                           time.perf_counter() - clock)
    states = np.array(grid.parent_chain(parent, found))
    h = states // (rows * cols)
    path = PosePath(centres.reshape(-1, 2)[states].copy(), ANGLES[h].copy(), move[states].copy())
    path.centres[0], path.centres[-1] = start, goal
    path.headings[0] = heading
    along = box(params, margin=None if margin_kept else grid.NARROW_SLACK)  # the search's box
    obstacles = _obstacles(params, prints)

    def box_at(points, angles):
        clearance = _pose_clearance(points, angles, *along, *obstacles)
        if margin_kept and plan.anchor_prints:  # the anchor's margin, as the search kept it
            clearance = np.minimum(clearance, plan.anchor_at(points))
        return clearance

    waypoints, radii_out = _waypoints(path, max_leg, waypoint_radius, box_at,
                                      ends_near=(start, goal, robot.half_length))
    return LatticePlan(path, waypoints, radii_out, margin_kept, time.perf_counter() - clock)


def _line_angle(a: float, b: float) -> float:
    """The angle between two directions as lines (a direction and its reverse alike) [rad]."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def _waypoints(path: PosePath, max_leg, radius, box_at, ends_near):
    """Straight legs along the path (see the module's text): (waypoints (K, 2), radii (K,))."""
    start, goal, half = ends_near
    centres, headings, moves = path.centres, path.headings, path.moves
    last = len(centres) - 1
    if last == 0:  # the start is within the goal tolerance of the goal: the goal alone
        return centres[[0]].reshape(-1, 2), np.full(1, float(radius))
    out = []  # the path's indices of the waypoints
    i = 0
    while i < last:
        j = _farthest_leg(path, i, max_leg, box_at, start, goal, half)
        if j is None:  # a turn in place: to its end
            j = i + 1
            while j < last and moves[j + 1] == TURN:
                j += 1
        out.append(j)
        i = j
    points = centres[out]
    radii = np.full(len(out), float(radius))
    for n, j in enumerate(out[:-1]):
        nxt = out[n + 1]
        leave = moves[j + 1]
        arrive = moves[j]
        turning = leave == TURN or arrive == TURN or leave != arrive
        drift = _line_angle(math.atan2(*(centres[nxt] - centres[j])[::-1]), headings[j])
        if turning or drift > ALIGN:
            radii[n] = min(radius, TURN_RADIUS)
    # a waypoint the platform is already within the radius of, at the start, is passed over
    # (a witness sees its guard fall only from above)
    first = 0
    while first < len(out) - 1 and np.hypot(*(points[first] - start)) <= radii[first]:
        first += 1
    return points[first:].reshape(-1, 2), radii[first:]


def _farthest_leg(path: PosePath, i, max_leg, box_at, start, goal, half):
    """The farthest j > i that a straight leg from pose i reaches with one kind of move
    (forward or reverse), the heading within :data:`ALIGN` of the leg's line all along and the
    box clear along it; None when there is none (the path turns in place at i)."""
    centres, headings, moves = path.centres, path.headings, path.moves
    best = None
    kind = None
    for j in range(i + 1, len(centres)):
        if moves[j] != TURN:
            if kind is None:
                kind = moves[j]
            elif moves[j] != kind:
                break  # a cusp
        length = float(np.hypot(*(centres[j] - centres[i])))
        if length > max_leg or _line_angle(headings[j], headings[i]) > 2.0 * ALIGN:
            break
        line = math.atan2(centres[j, 1] - centres[i, 1], centres[j, 0] - centres[i, 0])
        if max(_line_angle(line, a) for a in headings[i : j + 1]) > ALIGN:
            continue
        count = max(2, math.ceil(length / 0.25) + 1)
        points = centres[i] + np.linspace(0.0, 1.0, count)[:, None] * (centres[j] - centres[i])
        near = grid.near_ends(points, start, goal, half)
        clearance = box_at(points, np.full(count, line))
        if np.all((clearance >= 0.0) | near):
            best = j
    return best
