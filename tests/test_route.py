"""The platform's route through the floor plan (lbcs_drake.model.route): footprints against
closed forms, routes against brute-force distances, and the verdict when the way is closed."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import route
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.problem import plan_way


def _params(spheres=(), rods=(), **workspace) -> LbcsParameters:
    s = config.load_scenario(name="scenario1")
    s = dataclasses.replace(
        s, spheres=[config.Sphere(center=list(c), radius=r) for c, r in spheres],
        rods=[config.Rod(start=list(a), end=list(b), radius=r) for a, b, r in rods],
        workspace=dataclasses.replace(s.workspace, **workspace),
    )
    return LbcsParameters.from_scenario(s)


def _post(x, y, radius=0.5, height=6.0):
    return ((x, y, 0.0), (x, y, height), radius)


def _brute_slack(params, points) -> np.ndarray:
    """The slack at points, one obstacle at a time by the closed form of a point–segment
    distance in the plane, and the walls."""
    need = params.robot.axle_length / 2 + params.robot.safety_margin
    out = []
    for p in points:
        best = min(params.eta[0] - abs(p[0]), params.eta[1] - abs(p[1]))
        for f in route.footprints(params):
            a, b = np.array(f.a), np.array(f.b)
            t = 0.0 if np.allclose(a, b) else np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)),
                                                      0, 1)
            best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))) - f.radius)
        out.append(best - need)
    return np.array(out)


def test_footprints_of_spheres_and_rods_match_their_cross_sections():
    a = 1.0  # scenario 1's base height
    params = _params(
        spheres=[((0, 0, 0.5), 2.0),  # centre below the box's top: full radius
                 ((5, 0, 2.0), 1.5),  # centre 1 ft above the top: sqrt(1.5² − 1²)
                 ((-5, 0, 4.0), 1.0)],  # wholly above the box: no footprint
        rods=[_post(3, 3, 0.4),
              ((0, -5, 0.5), (4, -5, 0.5), 0.3),  # a low bar: its whole projection
              ((0, 8, 0.0), (0, 12, 4.0), 0.2),  # a slanted rod: the part below a + r
              ((0, -8, 5.0), (4, -8, 5.0), 0.3)],  # a high bar: none
    )
    prints = {f.name: f for f in route.footprints(params)}
    assert sorted(prints) == ["rod 1", "rod 2", "rod 3", "sphere 1", "sphere 2"]
    assert prints["sphere 1"].radius == pytest.approx(2.0)
    assert prints["sphere 2"].radius == pytest.approx(math.sqrt(1.5**2 - 1.0**2))
    assert prints["rod 2"].a == pytest.approx((0, -5)) and prints["rod 2"].b == pytest.approx((4, -5))
    # z rises 1 ft per ft along the slanted rod: it leaves the box's reach at z = a + r
    assert prints["rod 3"].b == pytest.approx((0, 8 + a + 0.2))


def test_anchor_footprints_are_where_the_anchor_keeps_its_margin_from_a_low_obstacle():
    """ERRATA E28: an obstacle wholly above the box but within ε of the anchor height a leaves
    an anchor footprint whose edge is where the anchor (the centre at height a) is ε from the
    obstacle: checked by the closed-form 3D distance, not the footprint's formula."""
    params = _params(
        spheres=[((5, 0, 2.0), 0.8),  # 1 ft above a, radius 0.8: 0.2 ft above the box
                 ((-5, 0, 2.0), 1.5)],  # reaches below a: the box's own footprint
        rods=[((0, -5, 1.7), (4, -5, 1.7), 0.36),  # bottom 0.34 ft above a: within ε = 1
              ((0, 5, 2.5), (4, 5, 2.5), 0.36),  # bottom 1.14 ft above a: none
              ((0, 8, 1.2), (4, 8, 1.2), 0.36)],  # reaches below a: the box's own
    )
    a, margin = params.robot.base_height, params.robot.safety_margin
    assert margin == pytest.approx(1.0)  # scenario 1's ε
    uppers = {f.name: f for f in route.anchor_footprints(params)}
    assert sorted(uppers) == ["rod 1", "sphere 1"]
    assert not set(uppers) & {f.name for f in route.footprints(params) if f.name != "sphere 1"}
    for name, centre, radius in (("sphere 1", np.array([5.0, 0.0, 2.0]), 0.8),):
        edge = np.array([centre[0] + uppers[name].radius, centre[1], a])
        assert np.linalg.norm(edge - centre) - radius == pytest.approx(margin, abs=1e-12)
    p, q = np.array([0.0, -5.0, 1.7]), np.array([4.0, -5.0, 1.7])
    for s in (0.0, 0.3, 1.0):  # the edge beside the bar, anywhere along it
        point = p + s * (q - p)
        edge = point + np.array([0.0, uppers["rod 1"].radius, a - 1.7])
        assert np.linalg.norm(edge - point) - 0.36 == pytest.approx(margin, abs=1e-12)


def _low_bar(anchor_margin: bool):
    """A bar 0.34 ft above the anchor height across the straight way from the start, with room
    for the platform beneath it (the floor plan leaves it out) and round its ends."""
    params = _params(rods=[((-2.0, -6.0, 1.7), (-2.0, 14.0, 1.7), 0.36)])
    plan = route.floor_plan(params, anchor=anchor_margin)
    return params, plan


@pytest.mark.parametrize("planner", route.PLANNERS)
def test_with_the_anchor_margin_a_way_keeps_the_anchor_off_a_bar_just_above_the_platform(
        planner):
    start, goal = (-15.0, 10.0), (10.0, -10.0)
    params, plain = _low_bar(False)
    settings = route.RouteSettings(mode="plan", planner=planner, max_leg=4.0)
    before = plan_way(params, start, 0.0, settings, planner, plan=plain)
    assert before.found and np.array_equal(before.waypoints, [[10.0, -10.0]])  # beneath it
    _, anchored = _low_bar(True)
    after = plan_way(params, start, 0.0, dataclasses.replace(settings, anchor_margin=True),
                     planner, plan=anchored)
    assert after.found and after.margin_kept and len(after.waypoints) > 1
    legs = np.vstack([start, after.waypoints])
    points = np.vstack([a + np.linspace(0, 1, 60)[:, None] * (b - a)
                        for a, b in itertools.pairwise(legs)])
    half = params.robot.half_length
    far = ((np.hypot(*(points - start).T) > half) & (np.hypot(*(points - goal).T) > half))
    keep = math.sqrt((0.36 + params.robot.safety_margin) ** 2 - 0.7**2)  # beside its axis
    off_axis = np.hypot(points[far, 0] + 2.0,  # from the axis x = −2, −6 ≤ y ≤ 14
                        np.maximum(np.abs(points[far, 1] - 4.0) - 10.0, 0.0))
    assert np.all(off_axis >= keep - 1e-9)
    crossing = start[1] + (goal[1] - start[1]) * (-2.0 - start[0]) / (goal[0] - start[0])
    assert -6.0 < crossing < 14.0  # the straight way passed beneath the bar
    if planner == "poses":  # the pose search's own map keeps off them, without the cost too
        from lbcs_drake.model import lattice

        bare = dataclasses.replace(anchored, anchor=None)  # the footprints, not their cost
        path = lattice.plan_poses(params, start, 0.0, goal, max_leg=4.0, plan=bare).path
        away = ((np.hypot(*(path.centres - start).T) > half)
                & (np.hypot(*(path.centres - goal).T) > half))
        assert np.min(anchored.anchor_at(path.centres[away])) >= 0.0
    # the verdicts stand: the anchor footprints bind only a way that keeps the margin
    assert route.plan_route(params, start, goal, plan=anchored).found
    # built inside from the settings when no plan is passed
    assert np.array_equal(
        plan_way(params, start, 0.0, dataclasses.replace(settings, anchor_margin=True),
                 planner).waypoints, after.waypoints)


@pytest.mark.parametrize("planner", route.PLANNERS)
def test_a_straight_way_searched_all_the_same_is_cut_into_legs_of_at_most_max_leg(planner):
    """ERRATA E30: where the straight way keeps the margin, the route is the goal alone; with
    ``straight=False`` (``route.replan_legs``, for plans made again) the way is searched and
    cut into legs of at most ``max_leg``, each clear of the post beside the straight way."""
    start, goal = (-15.0, 10.0), (10.0, -10.0)
    params = _params(rods=[_post(-2.8, 6.0, 0.6)])  # 4.5 ft beside the straight way
    settings = route.RouteSettings(mode="plan", planner=planner, max_leg=4.0)
    whole = plan_way(params, start, 0.0, settings, planner)
    assert whole.found and np.array_equal(whole.waypoints, [goal])
    legs = plan_way(params, start, 0.0, settings, planner, straight=False)
    assert legs.found and legs.margin_kept
    assert np.array_equal(legs.waypoints[-1], goal)
    corners = np.vstack([start, legs.waypoints])
    lengths = np.hypot(*np.diff(corners, axis=0).T)
    length = math.hypot(goal[0] - start[0], goal[1] - start[1])
    assert len(legs.waypoints) >= math.ceil(length / 4.0)
    assert np.all(lengths <= 4.0 + 1e-9), lengths
    # no longer than the detour the margin asks round the post allows
    assert length <= lengths.sum() <= 1.1 * length
    points = np.vstack([a + np.linspace(0, 1, 40)[:, None] * (b - a)
                        for a, b in itertools.pairwise(corners)])
    need = params.robot.half_width + params.robot.safety_margin
    assert np.min(np.hypot(points[:, 0] + 2.8, points[:, 1] - 6.0)) >= 0.6 + need - 0.05
    # from within a foot of the goal (the pose search's tolerance) the goal alone, not no way
    near = plan_way(params, (9.6, -9.4), -0.5, settings, planner, straight=False)
    assert near.found and np.array_equal(near.waypoints, [goal])


def test_the_cost_near_a_stalled_waypoint_is_its_closed_form():
    """ERRATA E31: AVOID_COST per avoided waypoint within AVOID_RADIUS of it, none beyond,
    none within AVOID_RADIUS of the start."""
    r, c = route.AVOID_RADIUS, route.AVOID_COST
    avoid = [(0.0, 0.0), (1.0, 0.0)]
    points = np.array([[0.5, 0.0], [-1.9, 0.0], [2.9, 0.0], [0.0, 2.1], [8.0, 8.0]])
    np.testing.assert_array_equal(route.avoid_cost(points, (20.0, 20.0), avoid),
                                  [2 * c, c, c, 0.0, 0.0])
    assert route.avoid_cost(points, (0.5, 0.5), avoid)[0] == 0.0  # beside the start
    assert route.avoid_cost(points[None], (20.0, 20.0), avoid).shape == (1, 5)
    assert not np.any(route.avoid_cost(points, (20.0, 20.0), ()))
    assert r == 2.0 and c > route.PROXIMITY_COST


@pytest.mark.parametrize("planner", route.PLANNERS)
def test_a_plan_that_avoids_a_stalled_waypoint_keeps_off_it(planner):
    """ERRATA E31: round a post on the straight way, a plan that avoids the waypoint of the
    first plan nearest the post keeps every waypoint more than AVOID_RADIUS from it; a
    waypoint to avoid far from the first plan's way costs nothing on it, and the plan is the
    first plan again."""
    start = (-15.0, 10.0)
    params = _params(rods=[_post(-2.5, 0.0, 1.5)])
    settings = route.RouteSettings(mode="plan", planner=planner, max_leg=4.0)
    first = plan_way(params, start, 0.0, settings, planner)
    assert first.found and len(first.waypoints) > 2
    stalled = first.waypoints[np.argmin(np.hypot(*(first.waypoints - (-2.5, 0.0)).T))]
    again = plan_way(params, start, 0.0, settings, planner, avoid=[stalled])
    assert again.found and again.margin_kept
    assert np.min(np.hypot(*(again.waypoints - stalled).T)) > route.AVOID_RADIUS
    far = np.array([10.0, 10.0])
    way = np.vstack([start, first.waypoints])  # its legs, each a straight line
    a, d = way[:-1], np.diff(way, axis=0)
    s = np.clip(np.einsum("ij,ij->i", far - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    assert np.min(np.hypot(*(a + s[:, None] * d - far).T)) > 3.0 * route.AVOID_RADIUS
    np.testing.assert_array_equal(
        plan_way(params, start, 0.0, settings, planner, avoid=[far]).waypoints, first.waypoints)


def test_a_route_through_a_gap_in_a_wall_of_posts_keeps_its_clearance():
    # a wall of posts across the workspace at x = 0 with one gap near y = 12
    posts = [_post(0.0, y) for y in np.arange(-19.5, 20.0, 1.0) if abs(y - 12.0) > 3.5]
    params = _params(rods=posts)
    r = route.plan_route(params, (-15.0, -10.0), (15.0, -10.0))
    assert r.found, r.reason
    assert np.allclose(r.waypoints[-1], (15.0, -10.0))
    legs = np.vstack([[-15.0, -10.0], r.waypoints])
    # every leg is free by the brute-force distances, sampled finely
    samples = np.vstack([p + s * (q - p) for p, q in itertools.pairwise(legs)
                         for s in np.linspace(0, 1, 200)[:, None]])
    assert _brute_slack(params, samples).min() >= -1e-9
    # the route goes through the gap, and is longer than the straight line
    crossing = samples[np.argmin(np.abs(samples[:, 0]))]
    assert abs(crossing[1] - 12.0) < 2.5
    assert r.length > 30.0
    assert max(np.linalg.norm(np.diff(legs, axis=0), axis=1)) <= route.MAX_LEG + 1e-9


def test_a_walled_off_goal_has_no_route_and_names_the_wall():
    # a ring of posts round the goal, too tight for the platform to pass between them, with
    # room for the platform between the ring and the walls
    centre = np.array([6.0, -6.0])
    ring = [_post(*(centre + 5.0 * np.array([math.cos(a), math.sin(a)])), radius=0.6)
            for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
    params = _params(rods=ring)
    r = route.plan_route(params, (-15.0, 10.0), centre)
    assert not r.found and math.isinf(r.length)
    # the ring separates the two regions, the walls do not
    assert set(r.blocked_by) == {f"rod {k + 1}" for k in range(24)}
    assert "closed by" in r.reason
    # six posts fewer open the ring wide enough (a 7.9 ft chord): a route again
    opened = _params(rods=ring[:5] + ring[11:])
    assert route.plan_route(opened, (-15.0, 10.0), centre).found


def test_a_goal_with_no_room_for_the_platform_is_named():
    # 1.5 ft from the goal, a post of radius 1 leaves 0.5 ft for a half-width of 2.15 ft
    params = _params(rods=[_post(11.5, -10.0, radius=1.0)])
    r = route.plan_route(params, (-15.0, 10.0), (10.0, -10.0))
    assert not r.found and r.blocked_by == ("rod 1",)
    assert "no room at its goal" in r.reason and "rod 1 is 1.65 ft too close" in r.reason
    # a post the platform can rest beside with its side, giving up its margin there
    beside = _params(rods=[_post(13.5, -10.0, radius=1.0)])  # 2.5 ft from the centre
    r = route.plan_route(beside, (-15.0, 10.0), (10.0, -10.0))
    assert r.found and r.clearance >= -beside.robot.safety_margin


def test_the_compiled_search_and_the_python_search_agree():
    posts = [_post(x, y) for x, y in np.random.default_rng(3).uniform(-15, 15, (40, 2))]
    plan = route.floor_plan(_params(rods=posts))
    free = plan.slack >= 0
    weight = 1.0 + route.PROXIMITY_COST * np.clip(1.0 - plan.slack / route.COMFORT, 0, 1)
    rows, cols = free.shape
    source = int(np.flatnonzero(free.ravel())[0])
    args = (free.ravel(), weight.ravel(), rows, cols, source)
    compiled = route._compiled_dijkstra()
    if compiled is None:
        pytest.skip("numba is not installed")
    d1, _ = compiled(*args)
    d2, _ = route._dijkstra_python(*args)
    np.testing.assert_allclose(d1, d2, rtol=1e-12)


def test_the_grid_slack_is_the_brute_force_slack_at_the_cell_centres():
    posts = [_post(x, y, r) for (x, y), r in zip(np.random.default_rng(5).uniform(-15, 15, (8, 2)),
                                                np.linspace(0.3, 1.2, 8))]
    params = _params(rods=posts, spheres=[((2, 2, 0.8), 1.5)])
    plan = route.floor_plan(params, resolution=1.0)
    rows, cols = plan.slack.shape
    cells = [(r, c) for r in range(0, rows, 7) for c in range(0, cols, 5)]
    points = np.array([plan.centre(r, c) for r, c in cells])
    brute = np.minimum(_brute_slack(params, points), route.SLACK_CAP)
    np.testing.assert_allclose([plan.slack[c] for c in cells], brute, atol=1e-12)
    assert (brute < route.SLACK_CAP).any() and (brute == route.SLACK_CAP).any()


def test_corridor_maps_have_walls_a_passage_and_are_the_same_for_a_seed():
    from lbcs_drake.studies import fields

    base = config.load_scenario(name="scenario1")
    c = fields.CorridorConfig()
    a = fields.draw_corridor(base, 1, 0)
    assert a == fields.draw_corridor(base, 1, 0)
    assert a != fields.draw_corridor(base, 1, 1)
    posts = np.array([r.start for r in a.rods])
    assert 150 <= len(posts) <= 300
    assert all(r.start[:2] == r.end[:2] and r.radius == c.post_radius for r in a.rods)
    # a wall of touching posts along each long side, both ends open
    hy = a.workspace.half_width
    for side in (-1, 1):
        wall = np.sort(posts[np.isclose(posts[:, 1], side * (hy - 0.5 * c.cell), atol=0.01), 0])
        assert len(wall) >= a.workspace.half_length * 2 / c.cell - 1
        assert np.diff(wall).max() <= 2 * c.post_radius + 1e-9
    ends = np.abs(posts[:, 0]) > a.workspace.half_length - c.open_ends + c.cell
    assert not (ends & (np.abs(posts[:, 1]) < hy - c.cell)).any()
    params = LbcsParameters.from_scenario(a)
    way = route.plan_route(params, a.start.position, a.goal.pseudo_target)
    assert way.found and way.plan_time < 5.0


def _walled_scenario(duration=120.0):
    """Scenario 1 behind a wall of posts across x = 0 from y = −19.5 to 11.5: the straight
    way to the goal is closed, the way round the wall's end is open."""
    posts = ", ".join(f"{{start: [0.0, {y}, 0.0], end: [0.0, {y}, 6.0], radius: 0.5}}"
                      for y in np.arange(-19.5, 12.0, 1.0))
    return config.load_scenario(name="scenario1", text=(
        f"{{rods: [{posts}], workspace: {{bound_all_corners: true}}, "
        f"simulation: {{duration: {duration}}}}}"))


@pytest.mark.parametrize("planner", route.PLANNERS)
def test_the_route_group_drives_the_platform_round_a_wall_in_a_plain_simulator(planner):
    """The route as Drake events only: a user's own Simulator, no monitor; with the pose
    planner (ERRATA E26) each waypoint takes over within its own radius."""
    from pydrake.systems.analysis import Simulator

    from lbcs_drake.systems.builders import build_diagram
    from lbcs_drake.systems.controller import LbcsController

    s = _walled_scenario()
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    settings = route.RouteSettings(mode="plan", waypoint_radius=2.0)
    plan = plan_way(P, x0[:2], x0[2], settings, planner)
    radii = np.full(len(plan.waypoints), 2.0) if plan.radii is None else plan.radii
    assert (planner == "poses") == (radii.min() < 2.0)  # some waypoints to turn at
    controller = LbcsController(P, route=(settings, plan.waypoints, plan.radii))
    diagram, handles = build_diagram(s, controller=controller)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    simulator.AdvanceTo(60.0 if planner == "grid" else 120.0)
    root = simulator.get_context()
    context = controller.GetMyContextFromRoot(root)
    log = controller.summary_records(context)["route_log"]
    # every waypoint after the first reached in order, the pseudo-target last
    assert [r["waypoint"] for r in log] == list(range(1, len(plan.waypoints)))
    states = handles.loggers["state"].FindLog(root)
    time, xy = states.sample_times(), states.data()[:2].T
    for r in log:  # the switch is where the platform comes within the radius of the last one
        previous = plan.waypoints[r["waypoint"] - 1]
        distance = np.hypot(*(np.array([np.interp(r["time"], time, xy[:, 0]),
                                        np.interp(r["time"], time, xy[:, 1])]) - previous))
        assert distance == pytest.approx(radii[r["waypoint"] - 1], abs=0.05)
        if planner == "grid":  # the next waypoint is farther (a pose route's turns are near)
            assert r["lyapunov_after"] > r["lyapunov_before"]
    # the goal: phase 2 (the latch at the pseudo-target) and the platform there, at rest
    assert controller.phase(context) == 2
    assert np.hypot(*(xy[-1] - P.pseudo_target)) < s.simulation.convergence_tolerance
    # within every mode dL/dt is the dissipation; no obstacle touched
    lyapunov = handles.loggers["lyapunov"].FindLog(root).data()
    assert np.max(np.abs(lyapunov[1] - lyapunov[2])) <= 1e-9 * np.max(np.abs(lyapunov[2]))
    assert handles.loggers["clearance"].FindLog(root).data().min() > 0.0
    # L never rises within a mode (the segment splits the log at every switch)
    segment = handles.loggers["mode"].FindLog(root).data()[2]
    for k in np.unique(segment):
        L = lyapunov[0][segment == k]
        assert np.all(np.diff(L) <= 1e-9 * max(1.0, L.max())), k


def _routed_run(switch_speed: float, until: float = 40.0, waypoints=None):
    """The walled scenario's route in a plain Simulator: (P, settings, plan, route_log, the
    plant's state at each switch, from a second run stopped at the switch times); the plan's
    waypoints and radii replaced by ``waypoints(plan's waypoints)`` if given."""
    from pydrake.systems.analysis import Simulator

    from lbcs_drake.systems.builders import build_diagram
    from lbcs_drake.systems.controller import LbcsController

    s = _walled_scenario()
    P = LbcsParameters.from_scenario(s)
    plan = route.plan_route(P, s.start.position, s.goal.pseudo_target)
    if waypoints is not None:
        points, radii = waypoints(plan.waypoints)
        plan = dataclasses.replace(plan, waypoints=points, radii=radii)
    settings = route.RouteSettings(mode="plan", waypoint_radius=2.0, switch_speed=switch_speed)

    def simulator():
        controller = LbcsController(P, route=(settings, plan.waypoints, plan.radii))
        diagram, handles = build_diagram(s, controller=controller)
        sim = Simulator(diagram)
        sim.get_mutable_context().SetAccuracy(1e-6)
        plant = handles.plant
        return sim, controller, lambda: plant.GetMyContextFromRoot(
            sim.get_context()).get_continuous_state_vector().CopyToVector()

    sim, controller, _ = simulator()
    sim.AdvanceTo(until)
    log = controller.summary_records(controller.GetMyContextFromRoot(sim.get_context()))[
        "route_log"]
    sim, _, state = simulator()
    at_switch = []
    for r in log:
        sim.AdvanceTo(r["time"])
        at_switch.append(state())
    return P, settings, plan, log, at_switch


def _speed_ratio(x, P) -> float:
    limits = np.array([P.v_max, P.varpi_max] + [P.u_max] * (P.n + 1))
    return float(np.max(np.abs(np.concatenate([x[3:5], x[StateIndex(P.n).omega]])) / limits))


def test_a_waypoint_waits_for_the_speeds_to_fall_to_the_switch_speed():
    """route.switch_speed f: the next waypoint takes over within the radius and only once
    every speed is at most f × its limit, as a Drake witness event in a plain Simulator."""
    P, settings, plan, at_once, states = _routed_run(1.0)
    fast = [_speed_ratio(x, P) for x in states]
    f = 0.15
    assert max(fast) > f + 0.05  # at once, the platform switches faster than f × its limits
    P, settings, plan, waiting, states = _routed_run(f)
    assert [r["waypoint"] for r in waiting] == list(range(1, len(waiting) + 1))
    assert len(waiting) >= 2
    for r, x in zip(waiting, states, strict=True):
        previous = plan.waypoints[r["waypoint"] - 1]
        assert np.hypot(*(x[:2] - previous)) <= settings.waypoint_radius + 1e-6
        assert _speed_ratio(x, P) <= f + 1e-6
    # the same switches until the first one made too fast at once, which now comes later
    first = next(j for j, ratio in enumerate(fast) if ratio > f)
    for j in range(first):
        assert waiting[j]["time"] == pytest.approx(at_once[j]["time"], abs=1e-9)
    assert waiting[first]["time"] > at_once[first]["time"] + 0.01


def test_a_waypoint_already_within_its_radius_at_a_switch_is_passed_over():
    """A witness sees its guard fall only from above: a waypoint whose guard is already met
    where the platform stands when it takes over would hold the platform there for good, so
    the switch passes it over (ERRATA E26)."""
    def doubled(waypoints):  # the second waypoint twice, the copy with a radius of 3 ft
        radii = np.full(len(waypoints) + 1, 2.0)
        radii[2] = 3.0
        return np.insert(waypoints, 2, waypoints[1], axis=0), radii

    _, _, plan, log, states = _routed_run(1.0, until=40.0, waypoints=doubled)
    assert [r["waypoint"] for r in log][:2] == [1, 3]  # the copy (2) passed over
    assert np.hypot(*(states[1][:2] - plan.waypoints[1])) == pytest.approx(2.0, abs=0.05)


def test_simulate_drives_the_route_and_records_it():
    from lbcs_drake.run.simulate import simulate

    s = _walled_scenario(duration=200.0)
    plain = simulate(dataclasses.replace(s, simulation=dataclasses.replace(
        s.simulation, duration=60.0)), "walled", crosscheck=False).summary
    assert plain["outcome"] == "stalled" and plain["route"] is None  # the wall holds it
    routed = config.load_scenario(name="scenario1", text="{route: {mode: plan}}")
    s = dataclasses.replace(s, route=routed.route)
    summary = simulate(s, "walled").summary
    assert summary["outcome"] == "converged", summary["message"]
    plan = summary["route"]
    assert plan["found"] and plan["waypoints"][-1] == pytest.approx(list(s.goal.pseudo_target))
    assert [r["waypoint"] for r in summary["route_log"]] == list(range(1, len(plan["waypoints"])))
    assert summary["lyapunov_identity_error"] < 1e-9
    assert summary["min_clearance"] > 0.0 and summary["distance_crosscheck_ok"]


def test_a_walled_off_goal_ends_unreachable_at_t_0_naming_the_posts():
    from lbcs_drake.run.simulate import simulate

    centre = (6.0, -6.0)
    ring = ", ".join(
        f"{{start: [{centre[0] + 5 * math.cos(a):.3f}, {centre[1] + 5 * math.sin(a):.3f}, 0.0],"
        f" end: [{centre[0] + 5 * math.cos(a):.3f}, {centre[1] + 5 * math.sin(a):.3f}, 6.0],"
        " radius: 0.6}" for a in np.linspace(0, 2 * math.pi, 24, endpoint=False))
    s = config.load_scenario(name="scenario1", text=(
        f"{{route: {{mode: plan}}, goal: {{pseudo_target: [{centre[0]}, {centre[1]}], "
        f"end_effector_target: [8.0, -6.0, 6.0]}}, rods: [{ring}]}}"))
    result = simulate(s, "ring")
    summary = result.summary
    assert summary["outcome"] == "unreachable" and summary["final_time"] == 0.0
    assert summary["message"].startswith("no way for the platform")
    assert all(f"rod {k}" in summary["message"] for k in range(1, 25))
    assert summary["route"]["found"] is False and len(summary["route"]["blocked_by"]) == 24
    assert len(result.time) == 1 and np.array_equal(result.state[0], _start_state(s))


def _start_state(s):
    return LbcsParameters.from_scenario(s).initial_state(s)


def _giving_up():
    """A mode group (defined here) that has given up from the start."""
    from lbcs_drake.systems.modes.base import ModeGroup

    class GivesUp(ModeGroup):
        def gave_up(self, context) -> bool:
            return True

    return GivesUp()


def _planned_again_at_the_start(s, P, settings, waypoints):
    """A controller with the route (``settings``, ``waypoints``) and a group that has given
    up, in a plain Drake Simulator advanced past the route's first check (t = 0, so the plan
    made again starts at x(0)): (the controller, its context)."""
    from pydrake.systems.analysis import Simulator

    from lbcs_drake.systems.builders import build_diagram
    from lbcs_drake.systems.controller import LbcsController

    controller = LbcsController(P, route=(settings, waypoints), extra_groups=[_giving_up()])
    diagram, _ = build_diagram(s, controller=controller)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    simulator.AdvanceTo(0.25)
    return controller, controller.GetMyContextFromRoot(simulator.get_context())


def test_the_route_plans_again_while_another_group_has_given_up_and_then_lets_the_run_end():
    """A group that gives up from the start (defined here): the route plans again from where
    the platform stands at each check, ``replans`` times, and the controller says the run may
    go on until then."""
    from pydrake.systems.analysis import Simulator

    from lbcs_drake.systems.builders import build_diagram
    from lbcs_drake.systems.controller import LbcsController

    s = _walled_scenario()
    P = LbcsParameters.from_scenario(s)
    plan = route.plan_route(P, s.start.position, s.goal.pseudo_target)
    settings = route.RouteSettings(mode="plan", replans=3, check_period=0.5)
    controller = LbcsController(P, route=(settings, plan.waypoints), extra_groups=[_giving_up()])
    diagram, handles = build_diagram(s, controller=controller)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    context = controller.GetMyContextFromRoot(simulator.get_context())
    verdicts = []
    for t in (0.25, 0.75, 1.25, 1.75):
        simulator.AdvanceTo(t)
        verdicts.append(controller.escape_gave_up(context))
    log = controller.summary_records(context)["route_log"]
    replans = [r for r in log if r["kind"] == "replan"]
    assert [r["time"] for r in replans] == pytest.approx([0.0, 0.5, 1.0])
    assert all(r["waypoint"] == 0 for r in replans)
    assert verdicts == [False, False, True, True]  # recovers while plans are left
    assert controller.any_gave_up(context)
    # the last plan is the plan from where the platform stood at t = 1 s
    states = handles.loggers["state"].FindLog(simulator.get_context())
    at = np.argmin(np.abs(states.sample_times() - 1.0))
    assert states.sample_times()[at] == pytest.approx(1.0)
    expected = route.plan_route(P, states.data()[:2, at], P.pseudo_target)
    waypoints = np.array(controller.query("route_waypoints", context))
    np.testing.assert_allclose(waypoints, expected.waypoints)
    assert not np.allclose(waypoints[0], plan.waypoints[0])  # not the first plan's


@pytest.mark.parametrize("planner", route.PLANNERS)
def test_with_replan_legs_a_plan_made_again_on_a_straight_way_is_cut_into_legs(planner):
    """ERRATA E30, in a plain Simulator: in an open workspace the way from the start is
    straight, and a plan made again (another group has given up) is the pseudo-target alone;
    with ``replan_legs`` it is the way searched from where the platform stands, in legs of at
    most ``max_leg``, so L falls with G to the first waypoint's."""
    s = config.load_scenario(name="scenario1", text="{spheres: [], rods: []}")
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    runs = {}
    for legs in (False, True):
        settings = route.RouteSettings(mode="plan", replans=1, max_leg=4.0, planner=planner,
                                       replanner=planner, replan_legs=legs)
        controller, context = _planned_again_at_the_start(
            s, P, settings, np.array([P.pseudo_target]))
        (replan,) = controller.summary_records(context)["route_log"]
        runs[legs] = replan, np.array(controller.query("route_waypoints", context))
    (plain, whole), (cut, waypoints) = runs[False], runs[True]
    assert plain["time"] == cut["time"] == 0.0 and plain["kind"] == cut["kind"] == "replan"
    np.testing.assert_array_equal(whole, [P.pseudo_target])
    expected = plan_way(P, x0[:2], float(x0[2]), settings, planner, straight=False)
    np.testing.assert_allclose(waypoints, expected.waypoints)
    lengths = np.hypot(*np.diff(np.vstack([x0[:2], waypoints]), axis=0).T)
    assert len(waypoints) >= 8 and np.all(lengths <= 4.0 + 1e-9)
    np.testing.assert_allclose(waypoints[-1], P.pseudo_target)
    # the same L before; after, G of a waypoint within 4 ft instead of e0's, 32 ft away
    assert cut["lyapunov_before"] == pytest.approx(plain["lyapunov_before"], rel=1e-12)
    assert plain["lyapunov_after"] == pytest.approx(plain["lyapunov_before"], rel=1e-12)
    assert cut["lyapunov_after"] < 0.05 * cut["lyapunov_before"]


def test_with_avoid_stalled_a_plan_made_again_keeps_off_the_waypoint_in_force():
    """ERRATA E31, in a plain Simulator: a group gives up at the start, on the way round a
    post; with ``avoid_stalled`` the route stores the waypoint in force in its context and
    the plan made again is the plan that avoids it; without, nothing is stored and the plan
    made again is the first plan."""
    s = config.load_scenario(name="scenario1", text=(
        "{spheres: [], rods: [{start: [-2.5, 0.0, 0.0], end: [-2.5, 0.0, 6.0], radius: 1.5}]}"))
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    runs = {}
    for avoid in (False, True):
        settings = route.RouteSettings(mode="plan", replans=1, max_leg=4.0,
                                       avoid_stalled=avoid)
        first = plan_way(P, x0[:2], float(x0[2]), settings, "grid")
        controller, context = _planned_again_at_the_start(s, P, settings, first.waypoints)
        runs[avoid] = (first, np.array(controller.query("route_waypoints", context)),
                       controller.query("stalled_waypoints", context))
    (first, plain, none), (_, avoided, stored) = runs[False], runs[True]
    assert none == [] and len(first.waypoints) > 2
    np.testing.assert_allclose(plain, first.waypoints)  # the same way from the same spot
    np.testing.assert_allclose(stored, [first.waypoints[0]])
    expected = plan_way(P, x0[:2], float(x0[2]), settings, "grid", avoid=stored)
    np.testing.assert_allclose(avoided, expected.waypoints)
    assert np.min(np.hypot(*(avoided - first.waypoints[0]).T)) > route.AVOID_RADIUS


def test_with_replan_goal_tolerance_a_plan_made_again_beside_the_goal_is_a_manoeuvre():
    """ERRATA E33, in a plain Simulator: the platform starts 1.5 ft beside the pseudo-target,
    across its heading (outside the switch distance c = 1 ft, so in phase 1), and another
    group gives up. The plan made again over poses, ending within 1 ft of e0, is e0 alone
    after a turn in place (L as it was); with ``replan_goal_tolerance`` at half a cell's
    diagonal it is the pose search's way in: a waypoint to back up to, then e0."""
    from lbcs_drake.model import lattice

    s = config.load_scenario(name="scenario1", text=(
        "{spheres: [], rods: [], start: {position: [10.0, -8.5]}}"))
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    runs = {}
    for tolerance in (lattice.GOAL_TOLERANCE, lattice.HALF_DIAGONAL):
        settings = route.RouteSettings(mode="plan", replans=1, max_leg=4.0, planner="poses",
                                       replanner="poses", replan_legs=True,
                                       replan_goal_tolerance=tolerance)
        controller, context = _planned_again_at_the_start(
            s, P, settings, np.array([P.pseudo_target]))
        (replan,) = controller.summary_records(context)["route_log"]
        runs[tolerance] = replan, np.array(controller.query("route_waypoints", context))
    (plain, alone), (near, waypoints) = runs[lattice.GOAL_TOLERANCE], runs[lattice.HALF_DIAGONAL]
    assert plain["kind"] == near["kind"] == "replan" and plain["time"] == near["time"] == 0.0
    np.testing.assert_array_equal(alone, [P.pseudo_target])
    assert plain["lyapunov_after"] == pytest.approx(plain["lyapunov_before"], rel=1e-12)
    expected = plan_way(P, x0[:2], float(x0[2]), settings, "poses", straight=False,
                        goal_tolerance=lattice.HALF_DIAGONAL)
    assert len(expected.waypoints) >= 2
    np.testing.assert_allclose(waypoints, expected.waypoints)
    np.testing.assert_allclose(waypoints[-1], P.pseudo_target)
    assert near["lyapunov_after"] != pytest.approx(near["lyapunov_before"], rel=1e-6)


def test_a_straight_way_with_room_is_the_pseudo_target_alone():
    """Where the straight line from the start keeps w/2 + ε beside the platform, the route is
    the pseudo-target itself: law (13) as without a route (in seed 1's fields the route's legs
    made worse what law (13) and the escape get round themselves)."""
    params = _params(rods=[_post(0.0, 15.0)])  # far off the straight line
    r = route.plan_route(params, (-15.0, 10.0), (10.0, -10.0))
    assert r.found and np.array_equal(r.waypoints, [[10.0, -10.0]])
    assert r.length == pytest.approx(math.hypot(25.0, 20.0))
    assert r.clearance >= 0.0


@pytest.mark.parametrize("tolerance", [0.0, -0.5])
def test_a_replan_goal_tolerance_that_is_not_positive_is_refused(tolerance):
    with pytest.raises(config.ScenarioError,
                       match=f"route.replan_goal_tolerance: must be positive, got {tolerance}"):
        config.load_scenario(name="scenario1",
                             text=f"{{route: {{replan_goal_tolerance: {tolerance}}}}}")


@pytest.mark.parametrize("fraction", [0.0, 1.5])
def test_a_switch_speed_outside_0_1_is_refused(fraction):
    with pytest.raises(config.ScenarioError, match="route.switch_speed"):
        config.load_scenario(name="scenario1", text=f"{{route: {{switch_speed: {fraction}}}}}")


def test_a_stall_on_a_route_is_diagnosed_with_the_waypoint_in_force():
    """The stall is of the nominal L in force, whose e0 is the route's waypoint (E23): the
    diagnosis, the summary's forces and stall.png read that L, not the pseudo-target's.
    Dense field 12 of seed 1 stalls short of one of its route's waypoints."""
    from lbcs_drake.run import diagnosis
    from lbcs_drake.run.simulate import simulate
    from lbcs_drake.studies import fields
    from lbcs_drake.views import plotting

    base = config.load_scenario(name="scenario1", text="{preset: cluttered}")
    s = fields.draw(base, 1, 12, fields.field_config("{max_spheres: 8, max_rods: 20}"))
    result = simulate(s, "dense 12", crosscheck=False)
    summary = result.summary
    assert summary["outcome"] == "stalled", summary["message"]
    view = plotting.route_view(result)
    waypoint = view.waypoints[view.current]
    assert np.hypot(*(waypoint - np.asarray(s.goal.pseudo_target))) > 1.0  # not e0
    P = LbcsParameters.from_scenario(s)
    x, phase = result.state[-1], int(result.phase[-1])
    in_force = diagnosis.diagnose(x, dataclasses.replace(P, pseudo_target=waypoint), phase)
    of_e0 = diagnosis.diagnose(x, P, phase)
    assert summary["stall_kind"] == in_force.kind == "nonholonomic"
    assert of_e0.kind != in_force.kind  # the pseudo-target's L is not at rest there
    recorded, expected = summary["stall_forces"]["total"], diagnosis.forces_dict(in_force.forces)
    assert recorded.keys() == expected.keys()
    for key, value in expected.items():
        np.testing.assert_allclose(recorded[key], value, rtol=1e-9, atol=1e-9)


def _enclosing_scenario(text: str = ""):
    """Scenario 1 with a short post inside the platform's outline at its start (ERRATA E27):
    the start (−15, 10) facing +x, the outline ±3.5 × ±2.15 ft round it."""
    return config.load_scenario(name="scenario1", text=(
        "{rods: [{start: [-15.5, 9.4, 0.0], end: [-15.5, 9.4, 2.0], radius: 0.4}]"
        + (f", {text}" if text else "") + "}"))


def test_a_post_inside_the_platform_outline_is_a_verdict_that_no_face_ever_passes_it():
    """The verdict's premise against the scheme itself: law (13) without a route, pulled
    towards the goal 31 ft away, keeps the post inside the outline (its faces never pass it)
    and the platform's centre within the outline's half-diagonal of it."""
    from lbcs_drake.run.simulate import simulate

    s = _enclosing_scenario("simulation: {duration: 15.0}")
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    verdict = route.enclosure(P, x0[:2], float(x0[2]), P.pseudo_target)
    assert verdict is not None and verdict.blocked_by == ("rod 1",)
    reach = math.hypot(P.robot.half_length, P.robot.half_width)
    assert f"within {reach:.2f} ft of it" in verdict.reason
    for planner in route.PLANNERS:  # either planner gives the verdict first
        way = plan_way(P, x0[:2], float(x0[2]), route.RouteSettings(mode="plan"), planner)
        assert not way.found and way.reason == verdict.reason
    result = simulate(s, "enclosed", crosscheck=False)
    post = np.array([-15.5, 9.4])
    moved = 0.0
    for x in result.state:
        h, n = np.array([math.cos(x[2]), math.sin(x[2])]), np.array([-math.sin(x[2]),
                                                                     math.cos(x[2])])
        local = post - x[:2]
        assert abs(local @ h) < P.robot.half_length and abs(local @ n) < P.robot.half_width
        moved = max(moved, float(np.hypot(*(x[:2] - x0[:2]))))
        assert float(np.hypot(*local)) < reach
    assert moved > 0.1  # the platform did move, pulled at the post from inside
    assert result.summary["min_clearance"] > 0.0


def test_a_post_inside_the_outline_ends_the_run_unreachable_at_t_0_unless_the_goal_is_near():
    from lbcs_drake.run.simulate import simulate

    s = _enclosing_scenario("route: {mode: plan}")
    summary = simulate(s, "enclosed").summary
    assert summary["outcome"] == "unreachable" and summary["final_time"] == 0.0
    assert summary["message"].startswith("rod 1 stands inside the platform's outline")
    assert summary["route"]["blocked_by"] == ["rod 1"]
    P = LbcsParameters.from_scenario(s)
    x0 = P.initial_state(s)
    near = dataclasses.replace(P, pseudo_target=np.array([-13.0, 10.5]))  # 2.9 ft from it
    assert route.enclosure(near, x0[:2], float(x0[2]), near.pseudo_target) is None
    outside = _params(rods=[_post(-19.0, 9.4, radius=0.3)])  # behind the rear face
    assert route.enclosure(outside, x0[:2], float(x0[2]), outside.pseudo_target) is None
