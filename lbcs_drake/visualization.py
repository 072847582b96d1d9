"""Meshcat: the live view, the closest-point overlay and the self-contained HTML replay.

The geometry comes from SceneGraph (:mod:`lbcs_drake.scene`) through a MeshcatVisualizer. The
:class:`ClosestPointOverlay` system draws what the minimum-distance technique sees: for every
robot body (the platform's four side faces, links 1..n) and every obstacle, the segment from
the body's closest point to the obstacle's closest point, coloured by the pair's clearance
(red at contact, through yellow, to green at :data:`CLEARANCE_GREEN` feet and beyond), and
turns the target from grey to green when the two-step phase switches to 2.

The replay (:func:`save_replay`) is made after the run from the logs, never inside the
simulation loop: the logged states are set, at a modest frame rate, in a second diagram (the
plant, a SceneGraph, the visualizer and the overlay), published into a Meshcat recording, and
written with ``Meshcat.StaticHtml()``: one file that opens with no network. The
platform-centre and end-effector paths are drawn as lines.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Cylinder,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from lbcs_drake import potentials, scene
from lbcs_drake.potentials import body_names

#: The replay's frame rate [frames per simulated second]: modest, to keep the file small.
REPLAY_FRAME_RATE = 5.0

#: At most this many frames in a replay: long runs are recorded at a lower frame rate.
REPLAY_MAX_FRAMES = 240

#: Clearance at and beyond which a closest-point segment is drawn green [ft].
CLEARANCE_GREEN = 4.0

#: Number of colour levels of the segments (fewer levels, fewer keyframes).
COLOUR_LEVELS = 8

#: Radius of the closest-point segments and of their end dots [ft].
SEGMENT_RADIUS = 0.04
DOT_RADIUS = 0.12

#: Meshcat paths.
VISUALIZER_PREFIX = "/drake/visualizer"
OVERLAY_PREFIX = "/lbcs"
TARGET_PATH = f"{VISUALIZER_PREFIX}/target"

PLATFORM_PATH_RGBA = Rgba(0.93, 0.45, 0.08, 1.0)
END_EFFECTOR_PATH_RGBA = Rgba(0.10, 0.35, 0.85, 1.0)


def clearance_rgba(clearance) -> list[float]:
    """The segment colour for a clearance [ft]: red at ≤ 0, yellow midway, green at
    :data:`CLEARANCE_GREEN` or more, quantised to :data:`COLOUR_LEVELS` levels."""
    s = min(max(float(clearance) / CLEARANCE_GREEN, 0.0), 1.0)
    s = round(s * (COLOUR_LEVELS - 1)) / (COLOUR_LEVELS - 1)
    return [min(1.0, 2.0 * (1.0 - s)), min(1.0, 2.0 * s) * 0.8, 0.1, 1.0]


def closest_pairs(x, params):
    """The minimum-distance technique's pairs at x (ERRATA E6).

    Returns:
        (body_points, obstacle_points, clearance): (B, N, 3), (B, N, 3), (B, N), with B = n+4
        bodies (front, rear, right, left, links 1..n) and N = q+m obstacles (spheres, then
        rods). The obstacle point is moved from the axis to the obstacle's surface, and the
        clearance is the distance minus the radius [ft].
    """
    sph, rod = potentials.minimum_distances(x, params)
    body = np.concatenate([sph.body_points, rod.body_points], axis=1)
    axis = np.concatenate([sph.obstacle_points, rod.obstacle_points], axis=1)
    radii = np.concatenate([params.sphere_radii, params.rod_radii])
    distance = np.concatenate([sph.distance, rod.distance], axis=1)
    towards = body - axis
    unit = towards / np.maximum(distance, 1e-12)[..., None]
    surface = axis + np.minimum(radii, distance)[..., None] * unit
    return body, surface, distance - radii


def obstacle_names(params) -> list[str]:
    return [f"sphere{k + 1}" for k in range(len(params.sphere_radii))] + [
        f"rod{k + 1}" for k in range(len(params.rod_radii))
    ]


def _segment_pose(p, q):
    d = q - p
    length = float(np.linalg.norm(d))
    R = RotationMatrix.MakeFromOneVector(d, 2) if length > 1e-12 else RotationMatrix()
    return RigidTransform(R, 0.5 * (p + q)), length


class ClosestPointOverlay(LeafSystem):
    """Draws the minimum-distance technique's pairs and the phase in Meshcat.

    Input ``state`` (2n+7): the plant's state. Input ``phase`` (1, optional): the two-step
    phase; when unconnected, the target stays grey. Publishes every ``publish_period`` and on
    ``ForcedPublish``, with the context time as the time in a Meshcat recording.

    .. pydrake_system::

        name: ClosestPointOverlay
        input_ports:
        - state
        - phase
    """

    def __init__(self, meshcat: Meshcat, params, publish_period: float):
        super().__init__()
        self._meshcat = meshcat
        self._params = params
        self._state_port = self.DeclareVectorInputPort("state", 2 * params.n + 7)
        self._phase_port = self.DeclareVectorInputPort("phase", 1)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        # what was last sent to Meshcat, to send colours only when they change (a cache of
        # the viewer's state, like MeshcatVisualizer's, not the system's state)
        self._colours = {}
        self._paths = [
            [f"{OVERLAY_PREFIX}/closest/{body.replace(' ', '')}/{obstacle}"
             for obstacle in obstacle_names(params)]
            for body in body_names(params.n)
        ]
        for row in self._paths:
            for path in row:
                meshcat.SetObject(f"{path}/segment", Cylinder(SEGMENT_RADIUS, 1.0), Rgba(0, 1, 0, 1))
                meshcat.SetObject(f"{path}/body_dot", Sphere(DOT_RADIUS), Rgba(0.1, 0.1, 0.1, 1))

    def _publish(self, context):
        x = self._state_port.Eval(context)
        phase = self._phase_port.Eval(context)[0] if self._phase_port.HasValue(context) else 1
        draw_frame(self._meshcat, self._params, self._paths, x, int(phase), context.get_time(),
                   self._colours)


def draw_frame(meshcat: Meshcat, params, paths, x, phase: int, time: float,
               colours: dict | None = None) -> None:
    """Poses the closest-point segments at state x and colours the target by phase.

    Args:
        colours: the colour last sent for each path; a colour is only sent again when it
            changes (a replay then holds far fewer keyframes). None sends every colour.
    """
    body, surface, clearance = closest_pairs(x, params)
    sent = {} if colours is None else colours

    def colour(path, rgb):
        if sent.get(path) != rgb:
            sent[path] = rgb
            meshcat.SetProperty(f"{path}/<object>", "material.color", rgb, time)

    for b, row in enumerate(paths):
        for k, path in enumerate(row):
            X, length = _segment_pose(body[b, k], surface[b, k])
            meshcat.SetTransform(f"{path}/segment", X, time)
            meshcat.SetProperty(f"{path}/segment", "scale", [1.0, 1.0, max(length, 1e-6)], time)
            colour(f"{path}/segment", clearance_rgba(clearance[b, k])[:3])
            meshcat.SetTransform(f"{path}/body_dot", RigidTransform(body[b, k]), time)
    rgba = scene.TARGET_REACHED_RGBA if phase >= 2 else scene.TARGET_RGBA
    colour(TARGET_PATH, list(rgba)[:3])


def add_live_view(builder, scene_graph, plant, environment, params, meshcat, publish_period):
    """Adds a MeshcatVisualizer of the illustration geometry and the closest-point overlay.

    Returns:
        (visualizer, overlay); connect the overlay's ``phase`` input where a phase exists.
    """
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(publish_period=publish_period, role=Role.kIllustration,
                                prefix=VISUALIZER_PREFIX),
    )
    overlay = builder.AddNamedSystem(
        "closest_point_overlay", ClosestPointOverlay(meshcat, params, publish_period)
    )
    builder.Connect(plant.GetOutputPort("state"), overlay.GetInputPort("state"))
    _set_camera(meshcat, params)
    return visualizer, overlay


def _set_camera(meshcat: Meshcat, params) -> None:
    """A view of the whole workspace from its (−x, −y) corner, above."""
    e1, e2 = params.eta[:2]
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetCameraPose(np.array([-1.3 * e1, -1.6 * e2, 1.2 * max(e1, e2)]),
                          np.array([0.0, 0.0, 0.0]))


def start_meshcat() -> Meshcat:
    """A Meshcat server on a free local port (no browser needed)."""
    return Meshcat(MeshcatParams(host="localhost", port=0))


def _frames(result, frame_rate: float):
    """(times, states, phases) of the replay: the logs interpolated at frame_rate."""
    t = np.asarray(result.time)
    if len(t) == 0:
        return t, np.zeros((0, result.state.shape[1])), np.zeros(0)
    count = max(1, math.floor((t[-1] - t[0]) * frame_rate + 1e-9) + 1)
    times = t[0] + np.arange(count) / frame_rate
    if times[-1] < t[-1]:
        times = np.append(times, t[-1])
    states = np.stack([np.interp(times, t, column) for column in result.state.T], axis=1)
    # the phase holds from one sample to the next
    phases = result.phase[np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)]
    return times, states, phases


def record_replay(result, meshcat: Meshcat, frame_rate: float = REPLAY_FRAME_RATE) -> None:
    """Records the logged run into meshcat's animation and publishes it.

    Args:
        result: a ``simulate.SimulationResult``.
        meshcat: where to record (its current scene is replaced).
        frame_rate: frames per simulated second.
    """
    from lbcs_drake.diagram import build_scene_diagram

    duration = float(result.time[-1] - result.time[0]) if len(result.time) else 0.0
    if duration * frame_rate > REPLAY_MAX_FRAMES:
        frame_rate = REPLAY_MAX_FRAMES / duration  # long runs: fewer frames per second
    meshcat.Delete(VISUALIZER_PREFIX)
    meshcat.Delete(OVERLAY_PREFIX)
    diagram, handles = build_scene_diagram(
        result.scenario, meshcat=meshcat, publish_period=1.0 / frame_rate
    )
    overlay = handles.overlay
    context = diagram.CreateDefaultContext()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    phase_port = overlay.GetInputPort("phase")
    overlay_context = overlay.GetMyContextFromRoot(context)
    times, states, phases = _frames(result, frame_rate)
    _draw_paths(meshcat, result)
    meshcat.StartRecording(frame_rate, set_visualizations_while_recording=False)
    for t, x, phase in zip(times, states, phases):
        context.SetTime(float(t))
        handles.plant.set_state(plant_context, x)
        phase_port.FixValue(overlay_context, [float(phase)])
        diagram.ForcedPublish(context)
    meshcat.StopRecording()
    animation = meshcat.get_mutable_recording()
    animation.set_autoplay(True)
    meshcat.PublishRecording()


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


def save_replay(result, path, frame_rate: float = REPLAY_FRAME_RATE) -> Path:
    """Writes ``replay.html``: the run as a self-contained Meshcat recording.

    Args:
        result: a ``simulate.SimulationResult``.
        path: the HTML file to write.
        frame_rate: frames per simulated second.

    Returns:
        The path written.
    """
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)  # a private server for the recording: no URL to show
    try:
        meshcat = start_meshcat()
    finally:
        drake_log.setLevel(level)
    record_replay(result, meshcat, frame_rate)
    path = Path(path)
    path.write_text(meshcat.StaticHtml())
    return path
