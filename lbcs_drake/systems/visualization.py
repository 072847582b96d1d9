"""Meshcat: the live view and the closest-point overlay.

The geometry comes from SceneGraph (:mod:`lbcs_drake.systems.scene`) through a MeshcatVisualizer. The
:class:`ClosestPointOverlay` system draws what the minimum-distance technique sees: for every
robot body (the platform's four side faces, links 1..n) and every obstacle, the segment from
the body's closest point to the obstacle's closest point, coloured by the pair's clearance
(red at contact, through yellow, to green at :data:`CLEARANCE_GREEN` feet and beyond), and
turns the target from grey to green when the two-step phase switches to 2.

The replay after a run (:mod:`lbcs_drake.views.replay`) draws with the same pieces.
"""

from __future__ import annotations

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

from lbcs_drake.model import potentials
from lbcs_drake.model.potentials import body_names
from lbcs_drake.systems import scene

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
