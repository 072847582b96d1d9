"""Figures and replays of a workspace of many obstacles: a corridor map of 200 posts and more.

No simulation: the runs are made by hand (a platform driven along the corridor, stopping on
the way), so that a two-minute run among hundreds of obstacles costs a few seconds to draw.
"""

from __future__ import annotations

import base64
import dataclasses
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from browser import needs_chromium, screenshot
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform

from lbcs_drake import config
from lbcs_drake.model.kinematics import RobotGeometry, end_effector_trajectory
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run.simulate import SimulationResult
from lbcs_drake.studies import fields
from lbcs_drake.systems import scene, visualization
from lbcs_drake.views import plotting
from lbcs_drake.views import replay as replays

#: The replay of a two-minute run among 200 obstacles stays under this [bytes].
REPLAY_BUDGET = 10e6


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def corridor(seed: int = 1, index: int = 33) -> config.Scenario:
    """A corridor map (142 × 56 ft) round scenario 1's robot, drawn without planning a way."""
    c = fields.CorridorConfig()
    base = config.load_scenario(None, "scenario1")
    grid = fields.occupancy(np.random.default_rng([seed, index]), c)
    return fields.corridor_scenario(base, grid, c)


def crowded(count: int, seed: int = 0) -> config.Scenario:
    """Scenario 1 in a 100 × 60 ft workspace with ``count`` obstacles, a third of them
    spheres, the rest rods standing, leaning or lying, at random places."""
    rng = np.random.default_rng(seed)
    base = config.load_scenario(None, "scenario1")
    e1, e2 = 50.0, 30.0

    def place(z):
        return [float(rng.uniform(-e1, e1)), float(rng.uniform(-e2, e2)), float(z)]

    spheres = [config.Sphere(center=place(rng.uniform(0, 8)), radius=float(rng.uniform(0.3, 1.5)))
               for _ in range(count // 3)]
    rods = []
    for _ in range(count - len(spheres)):
        a = np.array(place(rng.uniform(0, 5)))
        b = a + rng.normal(size=3) * [3.0, 3.0, 2.0]
        rods.append(config.Rod(start=a.tolist(), end=b.tolist(),
                               radius=float(rng.uniform(0.2, 1.0))))
    return dataclasses.replace(
        base, workspace=dataclasses.replace(base.workspace, half_length=e1, half_width=e2),
        spheres=spheres, rods=rods)


def driven(scenario: config.Scenario, duration: float, waypoints, stops=(),
           log_period: float = 0.1, outcome: str = "converged") -> SimulationResult:
    """A run of ``duration`` seconds: the platform along the polyline ``waypoints`` at a steady
    speed, standing still over each (start, end) of ``stops`` [s], the arm swinging while it
    drives; phase 2 over the last tenth."""
    t = np.arange(0.0, duration + 1e-9, log_period)
    moving = np.ones_like(t, dtype=bool)
    for start, end in stops:
        moving &= ~((t >= start) & (t < end))
    progress = np.concatenate([[0.0], np.cumsum(moving[1:] * np.diff(t))])
    progress /= progress[-1]
    points = np.asarray(waypoints, dtype=float)
    legs = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    along = progress * legs[-1]
    xy = np.column_stack([np.interp(along, legs, points[:, i]) for i in (0, 1)])
    heading = np.unwrap(np.arctan2(*np.gradient(xy, axis=0)[:, ::-1].T))
    n = len(scenario.robot.link_lengths)
    theta = np.column_stack([0.2 * np.sin(along / 10.0)]
                            + [np.full_like(t, 0.8 * (-1) ** i) + 0.1 * np.sin(along / 7.0 + i)
                               for i in range(n)])
    state = np.column_stack([xy, heading, np.zeros((len(t), 2)), theta,
                             np.zeros((len(t), n + 1))])
    obstacles = len(scenario.spheres) + len(scenario.rods)
    return SimulationResult(
        scenario=scenario, scenario_name="crowded", time=t, state=state,
        control=np.zeros((len(t), n + 3)), lyapunov=np.exp(-t / 10.0),
        lyapunov_rate=-np.exp(-t / 10.0) / 10.0, dissipation=-np.exp(-t / 10.0) / 10.0,
        end_effector=end_effector_trajectory(state, RobotGeometry.from_config(scenario.robot)),
        clearance=np.ones((len(t), obstacles)), phase=np.where(t < 0.9 * duration, 1.0, 2.0),
        summary={"outcome": outcome})


def along_corridor(scenario: config.Scenario, duration: float, **kwargs) -> SimulationResult:
    """From the start at the left end to the pseudo-target at the right, weaving."""
    start = np.asarray(scenario.start.position, dtype=float)
    goal = np.asarray(scenario.goal.pseudo_target, dtype=float)
    middle = np.linspace(start, goal, 7)[1:-1] + [[0, 6], [0, -6], [0, 6], [0, -6], [0, 3]]
    return driven(scenario, duration, [start, *middle, goal], **kwargs)


# --- the figures: which obstacles are named -------------------------------------------------


def _brute_force_path_distance(scenario, path) -> np.ndarray:
    """Each obstacle's distance from the path seen from above, one obstacle and one path
    point at a time: to a sphere's disc, or to the rod's floor projection widened by its
    radius (the closest point of a segment by its foot, clamped to the ends)."""
    out = []
    for sphere in scenario.spheres:
        c = np.asarray(sphere.center[:2], dtype=float)
        out.append(min(float(np.hypot(*(p - c))) for p in path) - sphere.radius)
    for rod in scenario.rods:
        a, b = np.asarray(rod.start[:2], dtype=float), np.asarray(rod.end[:2], dtype=float)
        best = np.inf
        for p in path:
            d = b - a
            s = 0.0 if d @ d == 0 else min(1.0, max(0.0, float((p - a) @ d / (d @ d))))
            best = min(best, float(np.hypot(*(p - (a + s * d)))))
        out.append(best - rod.radius)
    return np.array(out)


def test_path_distances_are_a_brute_force_search():
    scenario = crowded(300)
    run = driven(scenario, 60.0, [[-45, -20], [0, 25], [45, -10]], log_period=0.5)
    np.testing.assert_allclose(plotting.path_distances(scenario, run.state[:, :2]),
                               _brute_force_path_distance(scenario, run.state[:, :2]),
                               atol=1e-9)


@pytest.mark.parametrize("limit", [1, 10, 12])
def test_labelled_obstacles_are_the_nearest_to_the_path(limit):
    scenario = crowded(300, seed=3)
    run = driven(scenario, 60.0, [[-45, 20], [40, -25]], log_period=0.5)
    truth = _brute_force_path_distance(scenario, run.state[:, :2])
    names = plotting._obstacle_labels(scenario)
    chosen = plotting.labelled_obstacles(run, limit)
    assert len(chosen) == limit
    assert chosen == [names[k] for k in np.argsort(truth, kind="stable")[:limit]]
    # the ones the diagnosis names come first, whatever their distance; not obstacles: ignored
    farthest = names[int(np.argmax(truth))]
    named = plotting.labelled_obstacles(run, limit, named=["attraction", farthest, "the walls"])
    assert named[0] == farthest and named[1:] == chosen[: limit - 1]


def test_labelled_obstacles_apart_pass_over_a_name_on_another():
    """With ``apart``, the nearest obstacles one by one, each taken only when no name taken
    before is within the box (w, h) of its point: a greedy pass over the brute-force order."""
    scenario = crowded(300, seed=4)
    run = driven(scenario, 60.0, [[-45, 20], [40, -25]], log_period=0.5)
    truth = _brute_force_path_distance(scenario, run.state[:, :2])
    names = plotting._obstacle_labels(scenario)
    points = [np.asarray(s.center[:2]) for s in scenario.spheres]
    points += [0.5 * np.add(r.start[:2], r.end[:2]) for r in scenario.rods]
    w, h = 9.0, 3.0
    expected = []
    for k in np.argsort(truth, kind="stable"):
        if len(expected) < 10 and all(abs(points[k][0] - points[j][0]) >= w
                                      or abs(points[k][1] - points[j][1]) >= h
                                      for j in expected):
            expected.append(int(k))
    chosen = plotting.labelled_obstacles(run, 10, apart=(w, h))
    assert chosen == [names[k] for k in expected]
    assert chosen != plotting.labelled_obstacles(run, 10)  # some nearest ones overlap


def test_a_small_scene_names_every_obstacle():
    scenario = crowded(12)
    run = driven(scenario, 10.0, [[-45, 20], [40, -25]])
    names = plotting._obstacle_labels(scenario)
    assert plotting.labelled_obstacles(run) == names
    assert plotting.labelled_obstacles(run, named=["rod 3"]) == names


def _obstacle_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.texts if re.fullmatch(r"(sphere|rod) \d+", t.get_text())]


def test_a_stall_among_300_obstacles_names_a_few_the_diagnosis_first():
    """stall.png of a run ending among 300 obstacles: at most LABEL_LIMIT obstacle labels on
    each map, those of the largest shares (the arrows) among them."""
    scenario = crowded(300, seed=5)
    run = driven(scenario, 40.0, [[-45, 20], [10, -5]], outcome="stalled")
    fig = plotting.plot_stall(run, families=4)
    ax_all, ax_zoom = fig.axes[:2]
    labels = _obstacle_texts(ax_all)
    assert 0 < len(labels) <= plotting.LABEL_LIMIT
    assert _obstacle_texts(ax_zoom) == labels
    arrows = [t.get_text().split(":")[0] for t in ax_zoom.get_legend().get_texts()]
    shares = [name for name in arrows if re.fullmatch(r"(sphere|rod) \d+", name)]
    assert shares and set(shares) <= set(labels)


def test_a_paper_scene_stall_names_every_obstacle():
    scenario = config.load_scenario(None, "scenario3")
    run = driven(scenario, 20.0, [scenario.start.position, scenario.goal.pseudo_target], outcome="stalled")
    fig = plotting.plot_stall(run)
    expected = sorted(plotting._obstacle_labels(scenario))
    assert sorted(_obstacle_texts(fig.axes[0])) == expected


# --- the replay: its size ------------------------------------------------------------------


def _overlaid(html: str) -> set[str]:
    """The obstacles with a closest-point overlay in a replay."""
    commands = b"".join(base64.b64decode(b)
                        for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html))
    return {m.decode() for m in re.findall(rb"/lbcs/closest/front/((?:sphere|rod)\d+)/segment",
                                           commands)}


def test_a_two_minute_replay_among_200_obstacles_stays_small(tmp_path):
    scenario = corridor()
    assert len(scenario.rods) >= 200
    run = along_corridor(scenario, 120.0, stops=[(30.0, 50.0), (100.0, 112.0)])
    html = replays.save_replay(run, tmp_path / "replay.html").read_text()
    size = len(html.encode())
    assert size < REPLAY_BUDGET, size
    # an overlay for the obstacles that are among the few nearest the robot at some frame
    # (the least clearance of any body), and for no other
    params = LbcsParameters.from_scenario(scenario)
    _, states, phases = replays._frames(run, replays.REPLAY_MAX_FRAMES / 120.0)
    near = set()
    for x in states[replays.kept_frames(states, phases, params.n)]:
        _, _, clearance = visualization.closest_pairs(x, params)
        least = clearance.min(axis=0)
        near |= {k for k in range(len(least))
                 if np.sum(least < least[k]) < replays.NEAREST_OVERLAYS}
    assert _overlaid(html) == {f"rod{k + 1}" for k in near}
    assert replays.NEAREST_OVERLAYS <= len(near) < len(scenario.rods) / 2


def test_a_paper_scene_replay_overlays_every_obstacle_throughout(tmp_path):
    scenario = config.load_scenario(None, "scenario3")
    run = driven(scenario, 20.0, [scenario.start.position, scenario.goal.pseudo_target])
    html = replays.save_replay(run, tmp_path / "replay.html").read_text()
    assert _overlaid(html) == {"sphere1", "rod1", "rod2", "rod3", "rod4"}
    assert b'"visible"' not in b"".join(
        base64.b64decode(b) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html))


# --- the replay: framed on the whole workspace in a browser --------------------------------

#: The workspace's four floor corners, marked in the screenshot test: (−x, −y), (+x, −y),
#: (−x, +y), (+x, +y); and the robot's platform, in colours found nowhere else in the scene.
CORNER_RGBAS = ((0.0, 1.0, 1.0), (0.5, 0.0, 1.0), (0.0, 1.0, 0.5), (0.0, 0.0, 1.0))
ROBOT_RGBA = (1.0, 0.0, 0.5)
CORNER_RADIUS = 1.5  # [ft]



@needs_chromium
def test_a_long_narrow_workspace_opens_framed_whole(tmp_path, monkeypatch):
    """The replay of a corridor's workspace (142 × 56 ft) in headless Chromium: each of its
    four corners (marked by a ball of its own colour) and the robot (its platform recoloured)
    are in the screenshot, and the corners span most of its width."""
    from matplotlib.image import imread

    monkeypatch.setattr(scene, "PLATFORM_RGBA", (*ROBOT_RGBA, 1.0))
    walls = corridor()  # its workspace and a few of its posts: software WebGL is slow
    scenario = dataclasses.replace(walls, rods=walls.rods[::20])
    run = along_corridor(scenario, 10.0)
    meshcat = visualization.start_meshcat()
    replays.record_replay(run, meshcat)
    ws = scenario.workspace
    for k, rgb in enumerate(CORNER_RGBAS):
        path = f"/corners/{k}"
        meshcat.SetObject(path, Sphere(CORNER_RADIUS), Rgba(*rgb, 1.0))
        meshcat.SetTransform(path, RigidTransform([(-1) ** (k + 1) * ws.half_length,
                                                   (-1) ** (k // 2 + 1) * ws.half_width,
                                                   CORNER_RADIUS]))
    page = tmp_path / "replay.html"
    page.write_text(meshcat.StaticHtml())
    shot = tmp_path / "replay.png"
    screenshot(page, shot)
    rgb = imread(shot)[..., :3]
    assert rgb.std() > 0.05, "blank screenshot"

    def near(colour, tol=0.12):
        """Pixels of the colour at any shade (lighting darkens and lightens it)."""
        colour = np.asarray(colour)
        scale = (rgb @ colour) / (colour @ colour)
        return (np.abs(rgb - scale[..., None] * colour).max(axis=-1) < tol) & (scale > 0.3)

    columns = []
    for k, colour in enumerate(CORNER_RGBAS):
        found = np.argwhere(near(colour))
        assert len(found) > 20, f"corner {k} of the workspace is not in view"
        columns.append(np.median(found[:, 1]))
    assert max(columns) - min(columns) > 0.6 * rgb.shape[1], columns
    assert near(ROBOT_RGBA).sum() > 20, "the robot is not in view"
