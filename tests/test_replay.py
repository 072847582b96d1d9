"""Meshcat: the live view, replay.html, and the replay rendered by headless Chromium."""

from __future__ import annotations

import base64
import itertools
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from browser import needs_chromium, screenshot
from conftest import random_scenario, random_state

from lbcs_drake import config
from lbcs_drake.model.kinematics import joint_positions, platform_sides
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run.simulate import simulate
from lbcs_drake.systems import scene, visualization
from lbcs_drake.views import replay as replays


@pytest.fixture(scope="module")
def meshcat():
    return visualization.start_meshcat()


@pytest.fixture(scope="module")
def short_run(meshcat):
    """Ten seconds of scenario 1, shown live in the (headless) Meshcat."""
    scenario = config.load_scenario(None, "scenario1", "{simulation: {duration: 10.0}}")
    return simulate(scenario, "scenario1", meshcat=meshcat)


@pytest.fixture(scope="module")
def replay(short_run, tmp_path_factory):
    return replays.save_replay(short_run, tmp_path_factory.mktemp("replay") / "replay.html")


def _commands(html: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)]


def test_meshcat_runs_headless_on_a_local_port(meshcat, short_run):
    assert re.match(r"http://localhost:\d+", meshcat.web_url())
    assert short_run.outcome == "time_limit"
    for path in ("platform/platform", "link1/link1", "link2/link2", "rod1", "target"):
        assert meshcat.HasPath(f"{visualization.VISUALIZER_PREFIX}/{path}"), path
    assert meshcat.HasPath(f"{visualization.OVERLAY_PREFIX}/closest/link1/rod1/segment")


def test_live_view_keeps_the_run_unchanged(short_run):
    scenario = config.load_scenario(None, "scenario1", "{simulation: {duration: 10.0}}")
    plain = simulate(scenario, "scenario1")
    np.testing.assert_allclose(plain.state, short_run.state, atol=1e-12)


def test_replay_is_self_contained_and_animated(replay):
    html = replay.read_text()
    assert not re.search(r"<script[^>]*\bsrc=", html), "the replay loads an external script"
    assert not re.search(r"""<(link|img|iframe)\b[^>]*(src|href)=["']?https?://""", html)
    commands = b"".join(_commands(html))
    assert b"set_animation" in commands
    for path in (b"/drake/visualizer/platform", b"/drake/visualizer/target",
                 b"/lbcs/paths/end_effector", b"/lbcs/closest/front/rod1/segment"):
        assert path in commands, path
    size = replay.stat().st_size
    assert 1.5e6 < size < 4e6, size  # about 2 MB of viewer plus a modest animation


def test_replay_frames_hold_the_phase():
    class Run:
        time = np.array([0.0, 1.0, 2.0])
        state = np.zeros((3, 11))
        phase = np.array([1.0, 2.0, 2.0])

    times, _, phases = replays._frames(Run, 2.0)
    np.testing.assert_allclose(times, [0, 0.5, 1, 1.5, 2])
    np.testing.assert_array_equal(phases, [1, 1, 2, 2, 2])
    assert visualization.clearance_rgba(0.0)[:2] == [1.0, 0.0]
    assert visualization.clearance_rgba(100.0)[:2] == [0.0, 0.8]




@needs_chromium
def test_replay_renders_in_a_browser(replay):
    """The replay is a web page: render it in headless Chromium (software WebGL) and look for
    the platform's orange and the links' blue in the screenshot."""
    from matplotlib.image import imread

    shot = Path(tempfile.mkdtemp()) / "replay.png"
    screenshot(replay, shot)
    rgb = imread(shot)[..., :3]
    assert rgb.std() > 0.05, "blank screenshot"

    def near(rgba, tol=0.12):
        """Pixels within tol of the colour at any shade (lighting darkens and lightens it)."""
        colour = np.asarray(rgba[:3])
        scale = (rgb @ colour) / (colour @ colour)
        return (np.abs(rgb - scale[..., None] * colour).max(axis=-1) < tol) & (scale > 0.3)

    assert near(scene.PLATFORM_RGBA).sum() > 200, "the platform's orange is missing"
    assert near(scene.LINK_RGBA).sum() > 50, "the links' blue is missing"


# --- what the overlay draws, against a brute-force search ----------------------------------


class RecordingMeshcat:
    """Stands in for Meshcat: keeps the last transform and property sent to each path."""

    def __init__(self):
        self.transforms, self.properties = {}, {}

    def SetTransform(self, path, X, time=None):
        self.transforms[path] = X

    def SetProperty(self, path, name, value, time=None):
        self.properties[(path, name)] = value


def _refined_minimum(body, axis, lows, highs, steps=(41, 41, 41)):
    """min over (s, t) × μ of |body(s, t) − axis(μ)|, by a grid search refined four times.

    Args:
        body: (S, T) arrays → (S, T, 3) points; axis: (M,) array → (M, 3) points.
        lows, highs: the parameters' ranges (s, t, μ).

    Returns:
        (distance, body point, axis point).
    """
    lows, highs = np.array(lows, float), np.array(highs, float)
    for _ in range(5):
        grids = [np.linspace(lo, hi, k) for lo, hi, k in zip(lows, highs, steps)]
        s, t = np.meshgrid(grids[0], grids[1], indexing="ij")
        p = body(s, t).reshape(-1, 3)
        q = axis(grids[2])
        d = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        best = (float(d[i, j]), p[i], q[j])
        centre = np.array([grids[0][i // steps[1]], grids[1][i % steps[1]], grids[2][j]])
        span = (highs - lows) / (np.array(steps) - 1) * 2.0
        lows, highs = (np.maximum(lows, centre - span), np.minimum(highs, centre + span))
        lows, highs = np.where(highs > lows, lows, centre), np.where(highs > lows, highs, centre)
    return best


def _bodies(x, params):
    """The technique's bodies as parametrised sets: (function of (s, t), s range, t range)."""
    centres, half_u, half_e = platform_sides(x, params.robot)
    bodies = [
        (lambda s, t, c=c, u=u, e=e: c + s[..., None] * u + t[..., None] * e, (-1, 1), (-1, 1))
        for c, u, e in zip(centres, half_u, half_e)
    ]
    joints = joint_positions(x, params.robot)
    bodies += [
        (lambda s, t, a=a, b=b: a + s[..., None] * (b - a) + 0 * t[..., None], (0, 1), (0, 0))
        for a, b in itertools.pairwise(joints)
    ]
    return bodies


def _obstacles(params):
    """The obstacles' axes as parametrised sets: (function of μ, radius)."""
    axes = [(lambda m, c=c: c + 0 * m[:, None], r)
            for c, r in zip(params.sphere_centers, params.sphere_radii)]
    axes += [(lambda m, a=a, b=b: a + m[:, None] * (b - a), r)
             for a, b, r in zip(params.rod_starts, params.rod_ends, params.rod_radii)]
    return axes


def test_overlay_draws_the_closest_points_a_brute_force_search_finds(rng):
    """Every segment the overlay sends (its pose and length, and the body's dot) joins a point
    on the body to the obstacle's surface at the least distance a grid search over the body
    and the obstacle's axis finds, refined round its best point; where the closest pair is
    unique (a sphere or a slanted rod, against a link) the points themselves agree."""
    scenario = random_scenario(rng, n=3, spheres=2, rods=3)
    params = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, params, scenario)
    viewer = RecordingMeshcat()
    paths = visualization.overlay_paths(params)
    visualization.draw_frame(viewer, params, paths, x, 1, 0.0)
    bodies, obstacles = _bodies(x, params), _obstacles(params)
    assert len(paths) == len(bodies) == 4 + 3 and len(paths[0]) == len(obstacles) == 5
    for b, (body, s_range, t_range) in enumerate(bodies):
        for k, (axis, radius) in enumerate(obstacles):
            distance, p_true, q_true = _refined_minimum(
                body, axis, (s_range[0], t_range[0], 0.0), (s_range[1], t_range[1], 1.0))
            path = paths[b][k]
            X = viewer.transforms[f"{path}/segment"]
            length = viewer.properties[(f"{path}/segment", "scale")][2]
            p = viewer.transforms[f"{path}/body_dot"].translation()
            q = 2.0 * X.translation() - p  # the segment runs from p to q, its centre between
            np.testing.assert_allclose(q - p, length * X.rotation().matrix()[:, 2], atol=1e-9)
            np.testing.assert_allclose(length, distance - radius, atol=2e-4)
            # p is a closest point of the body, q the obstacle's surface point facing it
            _, p_on_body, _ = _refined_minimum(
                body, lambda m, p=p: p + 0 * m[:, None],
                (s_range[0], t_range[0], 0.0), (s_range[1], t_range[1], 1.0), (41, 41, 2))
            np.testing.assert_allclose(p_on_body, p, atol=2e-4)
            axis_distance, _, _ = _refined_minimum(
                lambda s, t, q=q: q + 0 * s[..., None], axis, (0, 0, 0), (0, 0, 1), (2, 2, 401))
            np.testing.assert_allclose(axis_distance, radius, atol=2e-4)
            if b >= 4 or k < len(params.sphere_radii):  # a unique closest pair
                np.testing.assert_allclose(p, p_true, atol=1e-3)
                unit = (p_true - q_true) / np.linalg.norm(p_true - q_true)
                np.testing.assert_allclose(q, q_true + radius * unit, atol=1e-3)


class _Run:
    """A logged run reduced to what the replay's frame choice reads."""

    def __init__(self, time, state, phase):
        self.time, self.state, self.phase = time, state, phase


def test_frames_where_nothing_moves_are_dropped_but_the_ends_and_switches_kept():
    n = 2
    t = np.arange(11.0)
    x0 = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    moving = np.array([0, 0, 0, 0, 1, 2, 3, 3, 3, 3, 3], float)  # still, moving, still
    states = np.tile(np.r_[x0, np.zeros(n + 1)], (11, 1))
    states[:, 0] = moving
    states[:, 6] = 1e-3 * t  # a link creeping below the tolerance
    phases = np.where(t < 8, 1.0, 2.0)  # the switch at frame 8, in the still spell
    kept = replays.kept_frames(states, phases, n, tolerance=0.01)
    # 0 first; 3, 4, 5, 6 where it moves (3 the still frame before); 7, 8 the switch; 10 last
    np.testing.assert_array_equal(kept, [0, 3, 4, 5, 6, 7, 8, 10])
    assert len(replays.kept_frames(states, phases, n, tolerance=0.0)) == 11
    states[5, 1] = np.nan
    assert {4, 5, 6} <= set(replays.kept_frames(states, phases, n).tolist())  # NaN: moved


def test_the_nearest_obstacles_are_the_least_clearances():
    clearance = np.array([[5.0, 1.0, 3.0, 0.5, 9.0], [4.0, 2.0, 0.2, 7.0, 9.0]])
    np.testing.assert_array_equal(visualization.nearest_obstacles(clearance, 2), [2, 3])
    np.testing.assert_array_equal(visualization.nearest_obstacles(clearance, 5), range(5))
    np.testing.assert_array_equal(visualization.nearest_obstacles(clearance[0], 9), range(5))
    np.testing.assert_array_equal(visualization.nearest_obstacles([1.0, 1.0, 0.0], 2), [0, 2])


@pytest.mark.parametrize("half", [(20.0, 20.0, 10.0), (25.0, 25.0, 25.0), (71.0, 28.0, 10.0),
                                  (10.0, 80.0, 10.0), (300.0, 5.0, 3.0)])
def test_the_camera_sees_every_corner_of_the_workspace(half):
    """Every corner of the workspace projects inside a 4:3 window of Meshcat's 75° camera;
    a square workspace is seen from (−1.3, −1.6, 1.2) times its half-side, as it always was."""
    e1, e2, e3 = half
    lower, upper = np.array([-e1, -e2, 0.0]), np.array([e1, e2, e3])
    camera, target, far = visualization.camera_pose(lower, upper)
    np.testing.assert_allclose(target, [0.0, 0.0, 0.0])
    if e1 == e2:
        np.testing.assert_array_equal(camera, [-1.3 * e1, -1.6 * e2, 1.2 * e1])
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0, 0, 1])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    corners = np.array(np.meshgrid(*zip(lower, upper), indexing="ij")).reshape(3, -1).T
    v = corners - camera
    depth = v @ forward
    tan_half = np.tan(np.radians(37.5))
    assert np.all(depth > 0)
    assert np.all(np.abs(v @ up) / depth <= tan_half)
    assert np.all(np.abs(v @ right) / depth <= 4 / 3 * tan_half)
    # a workspace the square view does not hold: no farther than it must, some corner at
    # the window's edge (within the 95 % it may fill)
    assert e1 == e2 or max(np.max(np.abs(v @ up) / depth / tan_half),
               np.max(np.abs(v @ right) / depth / (4 / 3 * tan_half))) > 0.94
    np.testing.assert_allclose(far, np.linalg.norm(v, axis=1).max())


def test_among_many_obstacles_the_overlay_draws_the_nearest_and_hides_the_rest(rng):
    """With ``nearest``, the segments of the obstacles nearest the robot (by the least length
    of their segments when every one is drawn) are posed and shown; the others hidden."""
    scenario = random_scenario(rng, n=2, spheres=5, rods=7)
    params = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, params, scenario)
    paths = visualization.overlay_paths(params)
    every, few = RecordingMeshcat(), RecordingMeshcat()
    visualization.draw_frame(every, params, paths, x, 1, 0.0)
    visualization.draw_frame(few, params, paths, x, 1, 0.0, {}, nearest=3)
    least = np.array([min(every.properties[(f"{row[k]}/segment", "scale")][2] for row in paths)
                      for k in range(12)])
    nearest = set(np.argsort(least)[:3].tolist())
    for k in range(12):
        for row in paths:
            assert few.properties[(row[k], "visible")] == (k in nearest)
            assert (f"{row[k]}/segment" in few.transforms) == (k in nearest)
    assert not any(name == "visible" for _, name in every.properties)
