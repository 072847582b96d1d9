"""The route over the platform's poses (lbcs_drake.model.lattice, ERRATA E26): the box's
clearance against brute-force distances, the compiled free map against that clearance, and
paths that keep the box clear, leave a dead end in reverse and start where the platform
stands."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import lattice, problem, route
from lbcs_drake.model.potentials import LbcsParameters


def _params(rods=(), spheres=()) -> LbcsParameters:
    s = config.load_scenario(name="scenario1")
    s = dataclasses.replace(
        s, spheres=[config.Sphere(center=list(c), radius=r) for c, r in spheres],
        rods=[config.Rod(start=list(a), end=list(b), radius=r) for a, b, r in rods])
    return LbcsParameters.from_scenario(s)


def _post(x, y, radius=0.5):
    return ((x, y, 0.0), (x, y, 6.0), radius)


def _brute_clearance(centre, heading, half_length, half_width, a, b, radius) -> float:
    """The distance of a solid rectangle to a capsule, from dense samples: 0 where a sample of
    the segment lies inside the rectangle, else the least distance between samples of the
    rectangle's edges and of the segment, minus the capsule's radius."""
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    t = np.linspace(0.0, 1.0, 400)[:, None]
    segment = a + t * (b - a)
    local = np.c_[(segment - centre) @ u, (segment - centre) @ n]
    if np.any((np.abs(local[:, 0]) <= half_length) & (np.abs(local[:, 1]) <= half_width)):
        return -radius
    corners = [centre + sx * half_length * u + sy * half_width * n
               for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    edges = np.concatenate([p + t * (q - p) for p, q in zip(corners, corners[1:] + corners[:1])])
    gaps = np.hypot(*(edges[:, None, :] - segment[None, :, :]).transpose(2, 0, 1))
    return float(gaps.min()) - radius


def test_the_box_clearance_is_the_brute_force_distance_to_each_footprint():
    rng = np.random.default_rng(3)
    params = _params()
    half_length, half_width = lattice.box(params)
    cases = [(rng.uniform(-6, 6, 2), rng.uniform(-4, 4, 2) * (rng.uniform() < 0.7))
             for _ in range(40)]  # some discs (a = b)
    cases += [(np.array([-8.0, y]), np.array([16.0, 0.5])) for y in (-1.0, 0.0, 3.0)]  # across
    for k, (a, step) in enumerate(cases):
        b = a + step
        radius = rng.uniform(0.2, 1.5)
        if k < 40:
            centre, heading = rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi)
        else:  # a long segment through the box, its ends outside
            centre, heading = rng.uniform(-1, 1, 2), rng.uniform(-0.3, 0.3)
        got = lattice._pose_clearance(centre[None, :], np.array([heading]), half_length,
                                      half_width, np.array([[*a, *b]]), np.array([radius]),
                                      np.array([1e3, 1e3]))[0]
        want = _brute_clearance(centre, heading, half_length, half_width, a, b, radius)
        assert got == pytest.approx(want, abs=0.03), (a, b, radius, centre, heading)


def test_the_box_clearance_to_the_walls_is_how_far_its_farthest_corner_is_inside():
    params = _params()
    half_length, half_width = lattice.box(params)
    heading = 0.3
    centre = np.array([params.eta[0] - 5.0, 2.0])
    got = lattice.pose_clearance(params, centre, heading)[0]
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    corners = np.array([centre + sx * half_length * u + sy * half_width * n
                        for sx in (-1, 1) for sy in (-1, 1)])
    want = min(params.eta[0] - np.abs(corners[:, 0]).max(),
               params.eta[1] - np.abs(corners[:, 1]).max())
    assert got == pytest.approx(want, abs=1e-12)


def test_the_compiled_free_map_is_the_box_clearance_at_every_pose():
    params = _params(rods=[_post(x, y, 0.6) for x, y in ((0, 0), (4, -3), (-6, 5), (7, 8))],
                     spheres=[((-8.0, -8.0, 0.5), 2.0)])
    origin, free = lattice.free_poses(params)
    rng = np.random.default_rng(5)
    half_axle = 0.5 * params.robot.axle_distance
    picks = np.c_[rng.integers(0, lattice.HEADINGS, 3000), rng.integers(0, free.shape[1], 3000),
                  rng.integers(0, free.shape[2], 3000)]
    heading = lattice.ANGLES[picks[:, 0]]
    axle = origin + lattice.RESOLUTION * picks[:, [2, 1]]
    centres = axle + half_axle * np.c_[np.cos(heading), np.sin(heading)]
    clearance = lattice.pose_clearance(params, centres, heading)
    decided = np.abs(clearance) > 1e-9
    assert decided.sum() > 2900
    assert np.array_equal(free[tuple(picks.T)][decided], clearance[decided] >= 0.0)
    assert 0.2 < free.mean() < 0.95  # both kinds of pose are there


def _check_path(params, plan, start, goal):
    """Every pose of the path, and every pose along each straight leg between waypoints (with
    the leg's heading), keeps the box clear (away from the ends, where the margin may go)."""
    half = params.robot.half_length
    path = plan.path

    def away(points):
        return ((np.hypot(*(points - start).T) > half) & (np.hypot(*(points - goal).T) > half))

    poses = away(path.centres)
    assert np.all(lattice.pose_clearance(params, path.centres[poses],
                                         path.headings[poses]) >= 0.0)
    points = np.vstack([start, plan.waypoints])
    for p, q in itertools.pairwise(points):
        if np.hypot(*(q - p)) < 1e-9:
            continue
        samples = p + np.linspace(0, 1, 60)[:, None] * (q - p)
        line = math.atan2(*(q - p)[::-1])
        keep = away(samples)
        assert np.all(lattice.pose_clearance(params, samples[keep],
                                             np.full(keep.sum(), line)) >= -1e-9)


def test_a_dead_end_just_wider_than_the_platform_is_left_in_reverse():
    """A pocket of posts 7.6 ft wide, the platform (6.3 ft with its margin) inside facing its
    closed end, the goal behind it: no turn fits in the pocket, so the path backs out."""
    posts = ([_post(x, 3.8) for x in np.arange(-6.0, 6.5, 1.0)]
             + [_post(x, -3.8) for x in np.arange(-6.0, 6.5, 1.0)]
             + [_post(6.0, y) for y in np.arange(-3.0, 3.5, 1.0)])
    params = _params(rods=posts)
    start, goal = np.array([1.5, 0.0]), np.array([-14.0, 0.0])
    plan = lattice.plan_poses(params, start, 0.0, goal)
    assert plan.found and plan.margin_kept
    assert plan.path.moves[1] == lattice.REVERSE
    inside = plan.path.centres[:, 0] > -6.0 - params.robot.half_length
    # in the pocket the platform never turns more than one heading step
    assert np.all(np.abs(np.angle(np.exp(1j * plan.path.headings[inside]))) <= 0.41)
    assert np.allclose(plan.waypoints[-1], goal)
    _check_path(params, plan, start, goal)


def test_a_path_round_a_wall_keeps_the_box_clear_and_turns_where_there_is_room():
    posts = [_post(0.0, y) for y in np.arange(-19.5, 12.0, 1.0)]
    params = _params(rods=posts)
    start, goal = np.array([-10.0, -10.0]), np.array([10.0, -10.0])
    plan = lattice.plan_poses(params, start, 0.0, goal)
    assert plan.found
    _check_path(params, plan, start, goal)
    assert plan.path.centres[:, 1].max() > 11.5 + 0.5 + params.robot.half_width  # round the end
    # the waypoints it turns at are reached within TURN_RADIUS, the others within the radius
    assert set(np.round(plan.radii, 9)) <= {lattice.TURN_RADIUS, 2.0}
    assert plan.radii[-1] == 2.0


def test_a_start_inside_the_margin_is_taken_as_it_stands():
    """The platform starts 0.3 ft from a post (its margin ε = 1 ft given up there): the box
    near the start shrinks to fit, and the path leaves."""
    params = _params(rods=[_post(0.0, 3.15 + 0.5 + 0.3 - 1.0)])
    start = np.array([0.0, 0.0])
    assert lattice.pose_clearance(params, start, 0.0)[0] < 0.0
    margin = lattice.start_margin(params, start, 0.0)
    assert lattice.pose_clearance(params, start, 0.0, margin=margin)[0] >= 0.0
    plan = lattice.plan_poses(params, start, 0.0, np.array([12.0, -6.0]))
    assert plan.found and plan.margin_kept


def test_a_pose_route_keeps_the_grid_verdict_and_replaces_its_waypoints():
    walled = _params(rods=[_post(0.0, y) for y in np.arange(-19.5, 20.0, 1.0)])
    closed = lattice.plan_pose_route(walled, (-10, 0), 0.0, (10, 0))
    assert not closed.found and closed.blocked_by  # no way: the grid's verdict, named
    params = _params(rods=[_post(0.0, y) for y in np.arange(-19.5, 12.0, 1.0)])
    grid = route.plan_route(params, (-10, -10), (10, -10))
    poses = lattice.plan_pose_route(params, (-10, -10), 0.0, (10, -10))
    assert grid.planner == "grid" and grid.radii is None
    assert poses.planner == "poses" and len(poses.radii) == len(poses.waypoints)
    assert poses.length == grid.length and poses.blocked_by == ()
    assert np.allclose(poses.waypoints[-1], (10, -10))


def test_a_straight_way_with_room_stays_the_pseudo_target_alone_over_poses():
    """Where the grid's route is the pseudo-target alone (the straight line keeps w/2 + ε
    beside the platform), the pose route is that route: law (13) needs no waypoint there,
    though the pose search would find a path of its own."""
    params = _params(rods=[_post(0.0, 15.0)])  # far off the straight line
    start, goal = (-15.0, 10.0), (10.0, -10.0)
    grid = route.plan_route(params, start, goal)
    assert np.array_equal(grid.waypoints, [goal])
    way = lattice.plan_pose_route(params, start, 0.0, goal)
    assert np.array_equal(way.waypoints, grid.waypoints) and way.length == grid.length
    assert way.planner == "grid" and way.radii is None
    assert lattice.plan_poses(params, start, 0.0, goal).found  # a pose path there is


def test_a_search_from_beside_the_goal_ends_as_near_as_its_goal_tolerance_asks():
    """ERRATA E33: from a start 0.66 ft beside the goal, across the heading, the search with
    its goal tolerance of 1 ft ends where it starts (the goal alone, which law (13) cannot
    reach sideways). Asked for half a cell's diagonal, it ends at a pose whose centre is
    within it, so the path leaves the start and comes back in; every pose of the path keeps
    the box clear, and the last waypoint is the goal."""
    params = _params()
    goal = np.array([10.0, -10.0])
    start = goal + np.array([0.0, 0.66])
    alone = lattice.plan_poses(params, start, 0.0, goal)
    assert alone.found and np.array_equal(alone.waypoints, [goal])
    tolerance = lattice.HALF_DIAGONAL
    assert tolerance == pytest.approx(0.5 * lattice.RESOLUTION * math.sqrt(2.0))
    near = lattice.plan_poses(params, start, 0.0, goal, goal_tolerance=tolerance)
    assert near.found and near.margin_kept
    path = near.path
    assert len(path.centres) > 2 and len(near.waypoints) >= 2
    np.testing.assert_allclose(near.waypoints[-1], goal)
    assert {int(m) for m in path.moves[1:]} - {lattice.TURN}  # it moves, not only turns
    clear = lattice.pose_clearance(params, path.centres[1:-1], path.headings[1:-1])
    assert np.all(clear >= 0.0)
    # the search's own end (the path's last pose, before the goal replaced its centre) is
    # within the tolerance: it ends at the first such pose, one move after the one before
    assert np.hypot(*(path.centres[-2] - goal)) > tolerance


def test_plan_way_chooses_the_planner_and_refuses_an_unknown_one():
    s = config.load_scenario(name="scenario1", text=(
        "{rods: [" + ", ".join(f"{{start: [0.0, {y}, 0.0], end: [0.0, {y}, 6.0], radius: 0.5}}"
                               for y in np.arange(-19.5, 12.0, 1.0)) + "]}"))
    params = LbcsParameters.from_scenario(s)
    settings = route.RouteSettings(mode="plan")
    start = np.asarray(s.start.position, float)
    for planner in route.PLANNERS:
        way = problem.plan_way(params, start, 0.0, settings, planner)
        assert way.found and way.planner == planner
    with pytest.raises(ValueError, match="planner must be one of grid, poses"):
        problem.plan_way(params, start, 0.0, settings, "lattice")


@pytest.mark.parametrize("key", ["planner", "replanner"])
def test_an_unknown_planner_is_refused_naming_the_choices(key):
    with pytest.raises(config.ScenarioError, match=f"route.{key}.*grid, poses"):
        config.load_scenario(name="scenario1", text=f"{{route: {{{key}: lattice}}}}")
