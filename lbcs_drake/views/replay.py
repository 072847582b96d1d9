"""The self-contained HTML replay of a run: ``replay.html``.

The replay (:func:`save_replay`) is made after the run from the logs, never inside the
simulation loop: the logged states are set, at a modest frame rate, in a second diagram (the
plant, a SceneGraph, the visualizer and the overlay of :mod:`lbcs_drake.systems.visualization`,
from :func:`lbcs_drake.systems.builders.build_scene_diagram`), published into a Meshcat
recording, and written with ``Meshcat.StaticHtml()``: one file that opens with no network.
The platform-centre and end-effector paths are drawn as lines; a run with a route (ERRATA E23)
also has the route's polyline and its waypoints (small spheres) under ``/lbcs/route``, and a
run that found none its start and the obstacles that close the way.

What keeps a long run among many obstacles small: a frame whose pose differs by less than
:data:`REPLAY_TOLERANCE` from the last one kept is dropped (:func:`kept_frames`), and only
the :data:`NEAREST_OVERLAYS` obstacles nearest the robot at a frame have their closest-point
segments drawn then (an obstacle never among them has none at all). The camera frames the
whole workspace and every path (:func:`lbcs_drake.systems.visualization.camera_pose`).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Capsule, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.systems import visualization
from lbcs_drake.systems.builders import build_scene_diagram
from lbcs_drake.systems.visualization import OVERLAY_PREFIX, VISUALIZER_PREFIX, start_meshcat
from lbcs_drake.views.plotting import route_view

#: The replay's frame rate [frames per simulated second]: modest, to keep the file small.
REPLAY_FRAME_RATE = 5.0

#: At most this many frames in a replay: long runs are recorded at a lower frame rate.
REPLAY_MAX_FRAMES = 240

#: A frame whose pose (x0, y0, ϑ, θ0..θn) differs by less than this from the last frame kept
#: is dropped (:func:`kept_frames`) [ft, rad].
REPLAY_TOLERANCE = 0.01

#: At each frame the closest-point segments of only this many obstacles, the nearest the
#: robot, are drawn (the live view's number).
NEAREST_OVERLAYS = visualization.NEAREST_OVERLAYS

PLATFORM_PATH_RGBA = Rgba(0.93, 0.45, 0.08, 1.0)
END_EFFECTOR_PATH_RGBA = Rgba(0.10, 0.35, 0.85, 1.0)
#: The route's polyline and waypoints, the first plan when a replan replaced it, and the
#: obstacles that close the way when there is no route.
ROUTE_RGBA = Rgba(0.55, 0.0, 0.55, 1.0)  # the figures' darkmagenta
FIRST_PLAN_RGBA = Rgba(0.55, 0.0, 0.55, 0.35)
BLOCKING_RGBA = Rgba(0.86, 0.08, 0.24, 0.6)
#: Where the route is drawn, the height of its line above the floor [ft], the radius of a
#: waypoint's sphere (the one in force: twice that) [ft], and how much a closing obstacle's
#: highlight is larger than the obstacle [ft].
ROUTE_PATH = f"{OVERLAY_PREFIX}/route"
ROUTE_HEIGHT = 0.05
WAYPOINT_RADIUS = 0.25
BLOCKING_MARGIN = 0.05


def _frames(result, frame_rate: float):
    """(times, states, phases) of the replay: the logs interpolated at frame_rate."""
    return _sampled(result.time, result.state, result.phase, frame_rate)


def _sampled(time, states, phases, frame_rate: float):
    """(times, states, phases) of logs (times (T,), states (T, S), phases (T, ...))
    interpolated at frame_rate, the last sample's time included."""
    t = np.asarray(time)
    states = np.asarray(states)
    if len(t) == 0:
        return t, np.zeros((0, states.shape[1])), np.zeros((0, *np.shape(phases)[1:]))
    count = max(1, math.floor((t[-1] - t[0]) * frame_rate + 1e-9) + 1)
    times = t[0] + np.arange(count) / frame_rate
    if times[-1] < t[-1]:
        times = np.append(times, t[-1])
    states = np.stack([np.interp(times, t, column) for column in states.T], axis=1)
    # the phase holds from one sample to the next
    phases = np.asarray(phases)[np.clip(np.searchsorted(t, times, side="right") - 1, 0,
                                        len(t) - 1)]
    return times, states, phases


def _capped_rate(time, frame_rate: float) -> float:
    """The frame rate, lowered so that a long run has at most :data:`REPLAY_MAX_FRAMES`."""
    duration = float(time[-1] - time[0]) if len(time) else 0.0
    if duration * frame_rate > REPLAY_MAX_FRAMES:
        return REPLAY_MAX_FRAMES / duration
    return frame_rate


def kept_frames(states, phases, n: int, tolerance: float = REPLAY_TOLERANCE) -> np.ndarray:
    """The frames a replay keeps: where something moved.

    A frame is kept when its pose (x0, y0, ϑ, θ0..θn) differs from the last frame kept by
    ``tolerance`` or more in some element, or its phase from the frame before; then the
    frame before it is kept too, so that a still spell stays still up to the motion's start
    (the viewer interpolates between the frames kept). The first and last frames are kept.

    Args:
        states: (F, 2n+7) the frames' states.
        phases: (F,) their phases.
        n: the number of links.
        tolerance: [ft, rad].

    Returns:
        The indices of the frames kept, increasing.
    """
    states = np.asarray(states, dtype=float)
    return _kept_poses(np.column_stack([states[:, :3], states[:, StateIndex(n).theta]]), phases,
                       tolerance)


def _kept_poses(pose, phases, tolerance: float) -> np.ndarray:
    """:func:`kept_frames` of the frames' poses (F, P) (a team's robots' side by side) and
    phases (F,)."""
    phases = np.asarray(phases)
    count = len(pose)
    if count <= 2:
        return np.arange(count)
    keep = np.zeros(count, dtype=bool)
    keep[[0, -1]] = True
    last = pose[0]
    for i in range(1, count):
        moved = not np.all(np.abs(pose[i] - last) < tolerance)  # NaN counts as moved
        if moved or phases[i] != phases[i - 1]:
            keep[i - 1] = keep[i] = True
            last = pose[i]
    return np.flatnonzero(keep)


def record_replay(result, meshcat: Meshcat, frame_rate: float = REPLAY_FRAME_RATE,
                  tolerance: float = REPLAY_TOLERANCE, nearest: int = NEAREST_OVERLAYS) -> None:
    """Records the logged run into meshcat's animation and publishes it.

    Args:
        result: a ``simulate.SimulationResult``.
        meshcat: where to record (its current scene is replaced).
        frame_rate: frames per simulated second.
        tolerance: frames that moved less than this are dropped (:func:`kept_frames`).
        nearest: the closest-point segments of this many obstacles, the nearest the robot,
            are drawn at each frame (:func:`visualization.nearest_obstacles`).
    """
    frame_rate = _capped_rate(result.time, frame_rate)  # long runs: fewer frames per second
    meshcat.Delete(VISUALIZER_PREFIX)
    meshcat.Delete(OVERLAY_PREFIX)
    diagram, handles = build_scene_diagram(
        result.scenario, meshcat=meshcat, publish_period=1.0 / frame_rate
    )
    params = handles.params
    context = diagram.CreateDefaultContext()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    visualizer_context = handles.visualizer.GetMyContextFromRoot(context)
    times, states, phases = _frames(result, frame_rate)
    keep = kept_frames(states, phases, params.n, tolerance)
    times, states, phases = times[keep], states[keep], phases[keep]
    # the overlay is drawn here, not by the diagram's: only the obstacles ever near get one
    near = [visualization.nearest_obstacles(visualization.closest_pairs(x, params)[2], nearest)
            for x in states]
    obstacles = np.unique(np.concatenate(near)) if near else np.arange(0)
    meshcat.Delete(f"{OVERLAY_PREFIX}/closest")
    paths = visualization.overlay_paths(params, obstacles)
    visualization.add_overlay_objects(meshcat, paths)
    _draw_paths(meshcat, result)
    _draw_route(meshcat, result)
    _frame_camera(meshcat, result, params)
    sent = {}
    meshcat.StartRecording(frame_rate, set_visualizations_while_recording=False)
    for t, x, phase in zip(times, states, phases):
        context.SetTime(float(t))
        handles.plant.set_state(plant_context, x)
        handles.visualizer.ForcedPublish(visualizer_context)
        visualization.draw_frame(meshcat, params, paths, x, int(phase), float(t), sent,
                                 obstacles=obstacles, nearest=nearest)
    meshcat.StopRecording()
    animation = meshcat.get_mutable_recording()
    animation.set_autoplay(True)
    meshcat.PublishRecording()


def _frame_camera(meshcat: Meshcat, result, params) -> None:
    """The camera on the workspace, grown to hold every logged path (a run that left it)."""
    points = np.vstack([np.column_stack([result.state[:, :2], np.zeros(len(result.state))]),
                        result.end_effector]) if len(result.time) else np.zeros((0, 3))
    _frame_points(meshcat, params, points)


def _frame_points(meshcat: Meshcat, params, points) -> None:
    """The camera on the workspace of ``params``, grown to hold the finite ``points`` (P, 3)."""
    lower, upper = visualization.workspace_box(params)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points):
        lower, upper = np.minimum(lower, points.min(axis=0)), np.maximum(upper, points.max(axis=0))
    visualization.set_camera(meshcat, lower, upper)


def _draw_paths(meshcat: Meshcat, result) -> None:
    """The platform centre's path (on the ground) and the end-effector's path, as lines."""
    if len(result.time) == 0:
        return
    centre = np.column_stack([result.state[:, 0], result.state[:, 1],
                              np.full(len(result.state), 0.02)])
    meshcat.SetLine(f"{OVERLAY_PREFIX}/paths/platform_centre", centre.T.copy(), 3.0,
                    PLATFORM_PATH_RGBA)
    meshcat.SetLine(f"{OVERLAY_PREFIX}/paths/end_effector", result.end_effector.T.copy(), 3.0,
                    END_EFFECTOR_PATH_RGBA)


def _on_floor(points) -> np.ndarray:
    """(3, P) the (P, 2) points at the route's height, as Meshcat's lines take them."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.vstack([points.T, np.full(len(points), ROUTE_HEIGHT)])


def _draw_route(meshcat: Meshcat, result) -> None:
    """The route (nothing for a run without one): ``route/line`` through the start and the
    waypoints, ``route/waypoints/k`` a sphere at waypoint k (the one in force at the end
    larger), ``route/first_plan`` faint when a replan replaced it; with no route found,
    ``route/start`` and ``route/blocking/<obstacle>`` round each obstacle closing the way."""
    view = route_view(result)
    if view is None or len(result.time) == 0:
        return
    if view.first_polyline is not None:
        meshcat.SetLine(f"{ROUTE_PATH}/first_plan", _on_floor(view.first_polyline), 2.0,
                        FIRST_PLAN_RGBA)
    if not view.found:
        meshcat.SetObject(f"{ROUTE_PATH}/start", Sphere(2 * WAYPOINT_RADIUS), ROUTE_RGBA)
        meshcat.SetTransform(f"{ROUTE_PATH}/start", RigidTransform(_on_floor(view.start)[:, 0]))
        _draw_blocking(meshcat, result.scenario, view.blocked_by)
        return
    meshcat.SetLine(f"{ROUTE_PATH}/line", _on_floor(view.polyline), 3.0, ROUTE_RGBA)
    for k, p in enumerate(_on_floor(view.waypoints).T):
        path = f"{ROUTE_PATH}/waypoints/{k}"
        scale = 2.0 if k == view.current else 1.0
        meshcat.SetObject(path, Sphere(scale * WAYPOINT_RADIUS), ROUTE_RGBA)
        meshcat.SetTransform(path, RigidTransform(p))


def _draw_blocking(meshcat: Meshcat, scenario, names) -> None:
    """A translucent crimson shell round each sphere or rod named in ``names`` (``sphere k``,
    ``rod k``, 1-based), and the walls' outline on the floor if ``the walls`` close the way."""
    for name in names:
        kind, _, number = name.partition(" ")
        k = int(number) - 1 if number.isdigit() else -1
        path = f"{ROUTE_PATH}/blocking/{name.replace(' ', '')}"
        if kind == "sphere" and 0 <= k < len(scenario.spheres):
            sphere = scenario.spheres[k]
            meshcat.SetObject(path, Sphere(sphere.radius + BLOCKING_MARGIN), BLOCKING_RGBA)
            meshcat.SetTransform(path, RigidTransform(np.asarray(sphere.center, dtype=float)))
        elif kind == "rod" and 0 <= k < len(scenario.rods):
            rod = scenario.rods[k]
            a, b = np.asarray(rod.start, dtype=float), np.asarray(rod.end, dtype=float)
            d = b - a
            R = RotationMatrix.MakeFromOneVector(d, 2) if d @ d > 0 else RotationMatrix()
            meshcat.SetObject(path, Capsule(rod.radius + BLOCKING_MARGIN,
                                            float(np.linalg.norm(d))), BLOCKING_RGBA)
            meshcat.SetTransform(path, RigidTransform(R, 0.5 * (a + b)))
        elif "wall" in name:
            ws = scenario.workspace
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=float)
            meshcat.SetLine(f"{ROUTE_PATH}/blocking/walls",
                            _on_floor(corners * [ws.half_length, ws.half_width]), 5.0,
                            BLOCKING_RGBA)


def _private_meshcat() -> Meshcat:
    """A Meshcat server for a recording only: no URL to show."""
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return start_meshcat()
    finally:
        drake_log.setLevel(level)


def save_replay(result, path, frame_rate: float = REPLAY_FRAME_RATE) -> Path:
    """Writes ``replay.html``: the run as a self-contained Meshcat recording.

    Args:
        result: a ``simulate.SimulationResult``, or a team's ``run.team.TeamResult``
            (:func:`record_team_replay`).
        path: the HTML file to write.
        frame_rate: frames per simulated second.

    Returns:
        The path written.
    """
    meshcat = _private_meshcat()
    if hasattr(result, "robot_count"):
        record_team_replay(result, meshcat, frame_rate)
    else:
        record_replay(result, meshcat, frame_rate)
    path = Path(path)
    path.write_text(meshcat.StaticHtml())
    return path


def record_team_replay(result, meshcat: Meshcat, frame_rate: float = REPLAY_FRAME_RATE) -> None:
    """Records a team's run into ``meshcat``: every robot in its colour
    (``scene.robot_rgba``), the obstacles, each robot's platform-centre path as a line in its
    colour, the logs interpolated at the frame rate as for one robot (at most
    :data:`REPLAY_MAX_FRAMES` frames; frames where no robot moved by :data:`REPLAY_TOLERANCE`
    and no phase changed dropped, :func:`kept_frames`). A team has no closest-point overlay
    yet.

    Args:
        result: a ``run.team.TeamResult``.
        meshcat: where to record (its current scene is replaced).
        frame_rate: frames per simulated second.
    """
    from lbcs_drake.run.team import default_pair_parameters, team_robots
    from lbcs_drake.systems import scene
    from lbcs_drake.systems.team import build_team_diagram

    frame_rate = _capped_rate(result.time, frame_rate)
    meshcat.Delete(VISUALIZER_PREFIX)
    meshcat.Delete(OVERLAY_PREFIX)
    robots = team_robots(result.scenario)
    params_list = [r.params for r in robots]
    diagram, handles = build_team_diagram(robots, default_pair_parameters(params_list),
                                          meshcat=meshcat, publish_period=1.0 / frame_rate)
    context = diagram.CreateDefaultContext()
    plant_contexts = [p.GetMyContextFromRoot(context) for p in handles.plants]
    visualizer_context = handles.visualizer.GetMyContextFromRoot(context)
    # every robot's state side by side, its phases as one label per sample
    phase = np.asarray(result.phase) @ (3.0 ** np.arange(len(params_list)))
    times, side_by_side, phases = _sampled(result.time, np.hstack(result.states), phase,
                                           frame_rate)
    sizes = np.cumsum([StateIndex(P.n).size for P in params_list])[:-1]
    states = np.split(side_by_side, sizes, axis=1)
    pose = np.hstack([np.column_stack([s[:, :3], s[:, StateIndex(P.n).theta]])
                      for s, P in zip(states, params_list, strict=True)])
    kept = _kept_poses(pose, phases, REPLAY_TOLERANCE)
    centres = []
    for k, logged in enumerate(result.states):
        centre = np.column_stack([logged[:, 0], logged[:, 1], np.full(len(logged), 0.02)])
        centre = centre[np.isfinite(centre).all(axis=1)]
        centres.append(centre)
        if len(centre):
            meshcat.SetLine(f"{OVERLAY_PREFIX}/paths/platform_centre_{k}", centre.T.copy(), 3.0,
                            Rgba(*scene.robot_rgba(k)))
    _frame_points(meshcat, params_list[0], np.vstack(centres))
    meshcat.StartRecording(frame_rate, set_visualizations_while_recording=False)
    for i in kept:
        context.SetTime(float(times[i]))
        for plant, plant_context, robot_states in zip(handles.plants, plant_contexts, states,
                                                      strict=True):
            plant.set_state(plant_context, robot_states[i])
        handles.visualizer.ForcedPublish(visualizer_context)
    meshcat.StopRecording()
    meshcat.get_mutable_recording().set_autoplay(True)
    meshcat.PublishRecording()
