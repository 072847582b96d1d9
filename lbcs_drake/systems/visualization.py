"""Meshcat: the live view and the closest-point overlay.

The geometry comes from SceneGraph (:mod:`lbcs_drake.systems.scene`) through a MeshcatVisualizer. The
:class:`ClosestPointOverlay` system draws what the minimum-distance technique sees: for every
robot body (the platform's four side faces, links 1..n) and every obstacle, the segment from
the body's closest point to the obstacle's closest point, coloured by the pair's clearance
(red at contact, through yellow, to green at :data:`CLEARANCE_GREEN` feet and beyond), and
turns the target from grey to green when the two-step phase switches to 2.

The replay after a run (:mod:`lbcs_drake.views.replay`) draws with the same pieces; among many
obstacles it gives overlays only to the few nearest the robot (:func:`nearest_obstacles`), and
shows at each frame only those nearest then. The camera (:func:`camera_pose`) frames the whole
workspace, whatever its size.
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

#: At each frame the closest-point segments of only this many obstacles, the nearest the
#: robot, are drawn; a scene of this many or fewer draws every obstacle's at every frame.
NEAREST_OVERLAYS = 8

#: Radius of the closest-point segments and of their end dots [ft].
SEGMENT_RADIUS = 0.04
DOT_RADIUS = 0.12

#: Meshcat paths.
VISUALIZER_PREFIX = "/drake/visualizer"
OVERLAY_PREFIX = "/lbcs"
TARGET_PATH = f"{VISUALIZER_PREFIX}/target"
CAMERA_PATH = "/Cameras/default/rotated/<object>"

#: Meshcat's default camera: vertical field of view [deg], far plane [m, here ft].
CAMERA_FOV_DEG = 75.0
CAMERA_FAR = 100.0
#: The window shape the camera frames the workspace for (width / height), and the share of
#: the view's half-height (and half-width) the workspace may fill [-].
CAMERA_ASPECT = 4.0 / 3.0
CAMERA_FILL = 0.95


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
    """``sphere1``, ... then ``rod1``, ...: the obstacles' names in Meshcat paths."""
    return [f"sphere{k + 1}" for k in range(len(params.sphere_radii))] + [
        f"rod{k + 1}" for k in range(len(params.rod_radii))
    ]


def nearest_obstacles(clearance, count: int) -> np.ndarray:
    """The indices of the ``count`` obstacles nearest the robot, in index order.

    Args:
        clearance: (B, N) the clearance of each body from each obstacle
            (:func:`closest_pairs`), or (N,) each obstacle's least [ft].
        count: how many; every obstacle when there are no more than this.

    Returns:
        (min(count, N),) indices into the obstacles (spheres, then rods); a tie goes to the
        lower index.
    """
    clearance = np.asarray(clearance, dtype=float)
    least = clearance.min(axis=0) if clearance.ndim == 2 else clearance
    if len(least) <= count:
        return np.arange(len(least))
    return np.sort(np.argsort(least, kind="stable")[:max(count, 0)])


def overlay_paths(params, obstacles=None) -> list[list[str]]:
    """The overlay's Meshcat path of each body's pair with each obstacle drawn.

    Args:
        obstacles: the obstacles given an overlay (indices, spheres then rods); None: all.

    Returns:
        paths[b][j]: body b (front, rear, right, left, links 1..n) with obstacle
        ``obstacles[j]``, e.g. ``/lbcs/closest/link1/rod3``.
    """
    names = obstacle_names(params)
    drawn = range(len(names)) if obstacles is None else obstacles
    return [[f"{OVERLAY_PREFIX}/closest/{body.replace(' ', '')}/{names[k]}" for k in drawn]
            for body in body_names(params.n)]


def add_overlay_objects(meshcat: Meshcat, paths) -> None:
    """A segment (a unit cylinder, scaled along z) and a body dot under each pair's path."""
    for row in paths:
        for path in row:
            meshcat.SetObject(f"{path}/segment", Cylinder(SEGMENT_RADIUS, 1.0), Rgba(0, 1, 0, 1))
            meshcat.SetObject(f"{path}/body_dot", Sphere(DOT_RADIUS), Rgba(0.1, 0.1, 0.1, 1))


def _segment_pose(p, q):
    d = q - p
    length = float(np.linalg.norm(d))
    R = RotationMatrix.MakeFromOneVector(d, 2) if length > 1e-12 else RotationMatrix()
    return RigidTransform(R, 0.5 * (p + q)), length


class ClosestPointOverlay(LeafSystem):
    """Draws the minimum-distance technique's pairs and the phase in Meshcat.

    Input ``state`` (2n+7): the plant's state. Input ``phase`` (1, optional): the two-step
    phase; when unconnected, the target stays grey. Publishes every ``publish_period`` and on
    ``ForcedPublish``, with the context time as the time in a Meshcat recording. Among more
    than ``nearest`` obstacles, only the ``nearest`` nearest the robot are drawn at a time.

    .. pydrake_system::

        name: ClosestPointOverlay
        input_ports:
        - state
        - phase
    """

    def __init__(self, meshcat: Meshcat, params, publish_period: float,
                 nearest: int | None = NEAREST_OVERLAYS):
        super().__init__()
        self._meshcat = meshcat
        self._params = params
        self._nearest = nearest
        self._state_port = self.DeclareVectorInputPort("state", 2 * params.n + 7)
        self._phase_port = self.DeclareVectorInputPort("phase", 1)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        # what was last sent to Meshcat, to send colours only when they change (a cache of
        # the viewer's state, like MeshcatVisualizer's, not the system's state)
        self._colours = {}
        self._paths = overlay_paths(params)
        add_overlay_objects(meshcat, self._paths)

    def _publish(self, context):
        x = self._state_port.Eval(context)
        phase = self._phase_port.Eval(context)[0] if self._phase_port.HasValue(context) else 1
        draw_frame(self._meshcat, self._params, self._paths, x, int(phase), context.get_time(),
                   self._colours, nearest=self._nearest)


def draw_frame(meshcat: Meshcat, params, paths, x, phase: int, time: float,
               colours: dict | None = None, obstacles=None, nearest: int | None = None) -> None:
    """Poses the closest-point segments at state x and colours the target by phase.

    Args:
        paths: :func:`overlay_paths` of ``obstacles``.
        colours: what was last sent for each path (colours, and visibility with ``shown``);
            a value is only sent again when it changes (a replay then holds far fewer
            keyframes). None sends every value.
        obstacles: the obstacles ``paths`` draws (indices, spheres then rods); None: all.
        nearest: draw only the segments of the ``nearest`` obstacles nearest the robot at x
            (:func:`nearest_obstacles`); the others are hidden (``visible`` false) and not
            posed. None, or no more obstacles than this: every one, and no visibility sent.
    """
    body, surface, clearance = closest_pairs(x, params)
    sent = {} if colours is None else colours
    drawn = range(surface.shape[1]) if obstacles is None else obstacles
    visible = None
    if nearest is not None and surface.shape[1] > nearest:
        visible = set(nearest_obstacles(clearance, nearest).tolist())

    def send(path, key, value, setter):
        if sent.get((path, key)) != value:
            sent[(path, key)] = value
            setter()

    def colour(path, rgb):
        send(path, "colour", rgb,
             lambda: meshcat.SetProperty(f"{path}/<object>", "material.color", rgb, time))

    for b, row in enumerate(paths):
        for path, k in zip(row, drawn):
            if visible is not None:
                show = k in visible
                send(path, "visible", show,
                     lambda p=path, v=show: meshcat.SetProperty(p, "visible", v, time))
                if not show:
                    continue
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


def add_team_view(builder, scene_graph, params, meshcat, publish_period):
    """A MeshcatVisualizer of a team's illustration geometry (every robot in its colour, the
    shared obstacles), the camera on the workspace of ``params`` (any robot's). A team has no
    closest-point overlay yet. Returns the visualizer."""
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(publish_period=publish_period, role=Role.kIllustration,
                                prefix=VISUALIZER_PREFIX),
    )
    _set_camera(meshcat, params)
    return visualizer


def camera_pose(lower, upper, fov_deg: float = CAMERA_FOV_DEG, aspect: float = CAMERA_ASPECT,
                fill: float = CAMERA_FILL):
    """Where the camera stands to see the whole box ``lower``–``upper`` (a workspace).

    It looks at the centre of the box's floor from beyond its (−x, −y) corner and above,
    along d = (−1.3 b, −1.6 a, 1.2 max(a, b)), a and b the box's half-extents along x and y,
    so that a long side faces the camera. It stands at s·d from the target, s = min(a, b) /
    max(a, b) (a square workspace of half-side e: at (−1.3, −1.6, 1.2) e, the paper
    scenarios' view), or farther along d, as far as it must for every corner of the box to be
    inside the view of a window of the given shape, within ``fill`` of its edges.

    Args:
        lower, upper: (3,) the box's corners in W [ft].
        fov_deg: the camera's vertical field of view [deg].
        aspect: the window's width / height the view is fitted to [-].
        fill: the share of the half-height and half-width the box may take [-].

    Returns:
        (p_WC, p_WT, far): the camera's position, its target, and the farthest distance from
        the camera to the box [ft].
    """
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    half = 0.5 * (upper - lower)
    a, b = half[0], half[1]
    target = np.array([0.5 * (lower[0] + upper[0]), 0.5 * (lower[1] + upper[1]), lower[2]])
    offset = np.array([-1.3 * b, -1.6 * a, 1.2 * max(a, b)])
    corners = np.array([[lower[i] if (c >> i) & 1 == 0 else upper[i] for i in range(3)]
                        for c in range(8)])
    forward = -offset / max(float(np.linalg.norm(offset)), 1e-12)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = fill * np.tan(np.radians(0.5 * fov_deg))
    tan_h = aspect * tan_v

    def fits(scale):
        v = corners - (target + scale * offset)
        depth = v @ forward
        return bool(np.all(depth > 0) and np.all(np.abs(v @ up) <= tan_v * depth)
                    and np.all(np.abs(v @ right) <= tan_h * depth))

    scale = min(a, b) / max(a, b, 1e-12)  # 1 for a square: (−1.3, −1.6, 1.2) e
    if not fits(scale):
        near, far = scale, max(scale, 1e-3)
        while not fits(far):
            far *= 2.0
        for _ in range(40):  # bisection: the least distance that fits
            mid = 0.5 * (near + far)
            near, far = (near, mid) if fits(mid) else (mid, far)
        scale = far
    camera = target + scale * offset
    return camera, target, float(np.linalg.norm(corners - camera, axis=1).max())


def set_camera(meshcat: Meshcat, lower, upper) -> None:
    """Frames the box ``lower``–``upper`` (:func:`camera_pose`), the grid and axes hidden; the
    far plane is moved out beyond the box where Meshcat's default would cut it."""
    camera, target, far = camera_pose(lower, upper)
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    if far > CAMERA_FAR:
        meshcat.SetProperty(CAMERA_PATH, "far", 2.0 * far)
        meshcat.SetProperty(CAMERA_PATH, "near", 0.01 * far / CAMERA_FAR)
    meshcat.SetCameraPose(camera, target)


def workspace_box(params) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper): the workspace's corners in W [ft]."""
    e1, e2, e3 = (float(v) for v in params.eta)
    return np.array([-e1, -e2, 0.0]), np.array([e1, e2, e3])


def _set_camera(meshcat: Meshcat, params) -> None:
    """A view of the whole workspace from its (−x, −y) corner, above."""
    set_camera(meshcat, *workspace_box(params))


def start_meshcat() -> Meshcat:
    """A Meshcat server on a free local port (no browser needed)."""
    return Meshcat(MeshcatParams(host="localhost", port=0))
