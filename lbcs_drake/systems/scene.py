"""Geometry registration: the robot and the scenario's world as SceneGraph geometry.

The shapes are the bodies of the minimum-distance technique (section 5.2), so that Drake's
distance queries can check our closest points (:mod:`lbcs_drake.run.crosscheck`):

- the platform: a box of length ℓ0 + 2ε, width w, from the ground to the height a — the
  safety box whose four side faces the technique uses;
- link i: a capsule of radius ``link_radius`` along the link (our distances are to the link's
  segment, so Drake's distance plus the radius is ours);
- a sphere obstacle: a sphere; a rod: a capsule of the rod's radius (definition 5.2's set).

Robot bodies and obstacles have the proximity and illustration roles, with robot–robot pairs
filtered out. The rotatable base, the target, the pseudo-target, the switch disc and the
workspace's walls and floor are illustration only (no HalfSpace anywhere: SceneGraph's
pairwise signed-distance query throws on a HalfSpace against anything but a sphere).

Frames (monogram notation): P the platform, at (x0, y0, 0) turned by ϑ about z; A the arm's
base, at (x0, y0, a) turned by ϑ + θ0; L_i link i, at the link's start with its z axis along
the link.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    CollisionFilterDeclaration,
    Cylinder,
    FrameId,
    GeometryFrame,
    GeometryId,
    GeometryInstance,
    GeometrySet,
    MakePhongIllustrationProperties,
    ProximityProperties,
    SceneGraph,
    SourceId,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from lbcs_drake.model.kinematics import RobotGeometry, joint_positions, link_directions

#: Radius of the link capsules [ft]: thin, so that the link is nearly its segment.
LINK_RADIUS = 0.1

#: RGBA colours of the scene.
PLATFORM_RGBA = (0.93, 0.45, 0.08, 1.0)  # orange
BASE_RGBA = (0.25, 0.25, 0.28, 1.0)
LINK_RGBA = (0.10, 0.35, 0.85, 1.0)  # blue
OBSTACLE_RGBA = (0.55, 0.35, 0.25, 1.0)  # brown
TARGET_RGBA = (0.55, 0.55, 0.55, 0.8)  # grey; turns TARGET_REACHED_RGBA in phase 2
TARGET_REACHED_RGBA = (0.1, 0.8, 0.2, 0.8)  # green
PSEUDO_TARGET_RGBA = (0.2, 0.5, 1.0, 0.35)
SWITCH_DISC_RGBA = (1.0, 0.85, 0.2, 0.3)
WALL_RGBA = (0.6, 0.7, 0.85, 0.15)
FLOOR_RGBA = (0.85, 0.85, 0.8, 0.5)

#: A team's robots' colours (RGB), robot k the k-th, cycling: matplotlib's "tab10" without
#: its grey (the obstacles' colour in the figures); every view of a team uses them.
ROBOT_RGB = ((0.122, 0.467, 0.706), (1.0, 0.498, 0.055), (0.173, 0.627, 0.173),
             (0.839, 0.153, 0.157), (0.580, 0.404, 0.741), (0.549, 0.337, 0.294),
             (0.890, 0.467, 0.761), (0.737, 0.741, 0.133), (0.090, 0.745, 0.812))


def robot_rgba(k: int, shade: float = 1.0) -> tuple[float, float, float, float]:
    """Robot k's colour (:data:`ROBOT_RGB`), opaque, each channel times ``shade`` (< 1:
    darker, e.g. its links)."""
    r, g, b = ROBOT_RGB[k % len(ROBOT_RGB)]
    return (shade * r, shade * g, shade * b, 1.0)


#: Sizes of the illustration-only markers [ft].
TARGET_RADIUS = 0.4
PSEUDO_TARGET_SIZE = (0.3, 3.0)  # radius, height of a post
BASE_SIZE = (0.8, 0.4)  # radius, height of the rotatable base
WALL_THICKNESS = 0.05
DISC_THICKNESS = 0.02


@dataclasses.dataclass(frozen=True)
class RobotIds:
    """SceneGraph identifiers of the robot's geometry.

    ``bodies`` lists the proximity geometry in the minimum-distance technique's body order
    after merging the four side faces into one box: (platform box, link 1, ..., link n).
    """

    source: SourceId
    platform_frame: FrameId
    base_frame: FrameId
    link_frames: tuple[FrameId, ...]
    platform: GeometryId
    base: GeometryId
    links: tuple[GeometryId, ...]
    link_radius: float

    @property
    def frames(self) -> tuple[FrameId, ...]:
        """Every frame, in the order of :func:`robot_frame_poses`."""
        return (self.platform_frame, self.base_frame, *self.link_frames)

    @property
    def bodies(self) -> tuple[GeometryId, ...]:
        return (self.platform, *self.links)


@dataclasses.dataclass(frozen=True)
class EnvironmentIds:
    """SceneGraph identifiers of the anchored geometry."""

    source: SourceId
    spheres: tuple[GeometryId, ...]
    rods: tuple[GeometryId, ...]
    target: GeometryId
    pseudo_target: GeometryId
    switch_disc: GeometryId
    walls: tuple[GeometryId, ...]


def _instance(X, shape, name, rgba, proximity: bool):
    instance = GeometryInstance(X, shape, name)
    instance.set_illustration_properties(MakePhongIllustrationProperties(np.asarray(rgba)))
    if proximity:
        instance.set_proximity_properties(ProximityProperties())
    return instance


def _axis_pose(start, end) -> RigidTransform:
    """The pose of a shape centred between start and end with its z axis along end − start."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    d = end - start
    R = RotationMatrix.MakeFromOneVector(d, 2) if d @ d > 0 else RotationMatrix()
    return RigidTransform(R, 0.5 * (start + end))


def register_robot(
    scene_graph: SceneGraph, robot: RobotGeometry, link_radius: float = LINK_RADIUS,
    source_name: str = "robot", platform_rgba=None, link_rgba=None,
) -> RobotIds:
    """Registers the platform, the base and the links as frames with geometry.

    Args:
        scene_graph: the SceneGraph (before the diagram is built).
        robot: the robot's dimensions.
        link_radius: the radius of the link capsules [ft].
        source_name: the geometry source's name (unique within the SceneGraph); other than
            the default "robot", the frames' names begin with it ("robot_1/platform"), so
            that Meshcat shows every robot of a team.
        platform_rgba, link_rgba: the platform's and the links' colours (a team's robots each
            in its own, :func:`robot_rgba`); None: :data:`PLATFORM_RGBA` and
            :data:`LINK_RGBA`, read at the call.
    """
    platform_rgba = PLATFORM_RGBA if platform_rgba is None else platform_rgba
    link_rgba = LINK_RGBA if link_rgba is None else link_rgba
    source = scene_graph.RegisterSource(source_name)
    # Meshcat's paths are the frames' names: a team's robots' frames under their sources'
    prefix = "" if source_name == "robot" else f"{source_name}/"
    platform_frame = scene_graph.RegisterFrame(source, GeometryFrame(f"{prefix}platform"))
    base_frame = scene_graph.RegisterFrame(source, GeometryFrame(f"{prefix}base"))
    link_frames = tuple(
        scene_graph.RegisterFrame(source, GeometryFrame(f"{prefix}link{i}"))
        for i in range(1, robot.n + 1)
    )
    a = robot.base_height
    box = Box(2.0 * robot.half_length, robot.axle_length, a)
    platform = scene_graph.RegisterGeometry(
        source, platform_frame,
        _instance(RigidTransform([0.0, 0.0, 0.5 * a]), box, "platform", platform_rgba, True),
    )
    radius, height = BASE_SIZE
    base = scene_graph.RegisterGeometry(
        source, base_frame,
        _instance(RigidTransform([0.0, 0.0, 0.5 * height]), Cylinder(radius, height), "base",
                  BASE_RGBA, False),
    )
    links = tuple(
        scene_graph.RegisterGeometry(
            source, frame,
            _instance(RigidTransform([0.0, 0.0, 0.5 * ell]), Capsule(link_radius, ell),
                      f"link{i}", link_rgba, True),
        )
        for i, (frame, ell) in enumerate(zip(link_frames, robot.link_lengths), start=1)
    )
    # robot-robot pairs are not obstacles
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(GeometrySet([platform, *links]))
    )
    return RobotIds(source, platform_frame, base_frame, link_frames, platform, base, links,
                    float(link_radius))


def robot_frame_poses(x, robot: RobotGeometry) -> list[RigidTransform]:
    """X_WP, X_WA, X_WL1..X_WLn at state x (kinematics' conventions, section 3)."""
    x = np.asarray(x, dtype=float)
    n = robot.n
    heading, yaw = x[2], x[2] + x[5]
    X_WP = RigidTransform(RotationMatrix.MakeZRotation(heading), [x[0], x[1], 0.0])
    X_WA = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x[0], x[1], robot.base_height])
    joints = joint_positions(x, robot)
    theta = x[6 : 6 + n]
    # z axis along u_i = (cos θi cos ψ, cos θi sin ψ, sin θi): yaw ψ after a pitch of π/2 − θi
    links = [
        RigidTransform(RollPitchYaw(0.0, 0.5 * np.pi - t, yaw), joints[i])
        for i, t in enumerate(theta)
    ]
    return [X_WP, X_WA, *links]


def link_axes(x, robot: RobotGeometry) -> np.ndarray:
    """The unit direction of each link, (n, 3) (what the link frames' z axes must be)."""
    return link_directions(x[2] + x[5], np.asarray(x)[6 : 6 + robot.n])


def register_environment(scene_graph: SceneGraph, params, source_name: str = "world") -> EnvironmentIds:
    """Registers the obstacles, the goal markers and the workspace as anchored geometry.

    Args:
        scene_graph: the SceneGraph.
        params: ``potentials.LbcsParameters`` of the scenario.
        source_name: the geometry source's name.
    """
    source = scene_graph.RegisterSource(source_name)

    def anchored(X, shape, name, rgba, proximity=False):
        return scene_graph.RegisterAnchoredGeometry(
            source, _instance(X, shape, name, rgba, proximity)
        )

    spheres = tuple(
        anchored(RigidTransform(c), Sphere(r), f"sphere{k}", OBSTACLE_RGBA, True)
        for k, (c, r) in enumerate(zip(params.sphere_centers, params.sphere_radii), start=1)
    )
    rods = tuple(
        anchored(_axis_pose(a, b), Capsule(r, float(np.linalg.norm(b - a))), f"rod{k}",
                 OBSTACLE_RGBA, True)
        for k, (a, b, r) in enumerate(zip(params.rod_starts, params.rod_ends, params.rod_radii),
                                      start=1)
    )
    target = anchored(RigidTransform(params.target), Sphere(TARGET_RADIUS), "target", TARGET_RGBA)
    radius, height = PSEUDO_TARGET_SIZE
    tau = np.asarray(params.pseudo_target, float)
    pseudo_target = anchored(
        RigidTransform([tau[0], tau[1], 0.5 * height]), Cylinder(radius, height), "pseudo_target",
        PSEUDO_TARGET_RGBA,
    )
    switch_disc = anchored(
        RigidTransform([tau[0], tau[1], 0.5 * DISC_THICKNESS]),
        Cylinder(params.switch_distance, DISC_THICKNESS), "switch_disc", SWITCH_DISC_RGBA,
    )
    walls = tuple(
        anchored(X, shape, name, rgba) for X, shape, name, rgba in _workspace_shapes(params.eta)
    )
    return EnvironmentIds(source, spheres, rods, target, pseudo_target, switch_disc, walls)


def register_team_goals(scene_graph: SceneGraph, params_list, source_name: str = "team_goals"):
    """Registers the targets and pseudo-target posts of a team's robots 1, 2, ... as anchored
    illustration geometry, each in its robot's colour (:func:`robot_rgba`, translucent); robot
    0's are those of :func:`register_environment`. Returns the geometry ids, two per robot."""
    source = scene_graph.RegisterSource(source_name)
    radius, height = PSEUDO_TARGET_SIZE
    ids = []
    for k, params in enumerate(params_list[1:], start=1):
        rgba = robot_rgba(k)[:3] + (0.6,)
        tau = np.asarray(params.pseudo_target, float)
        for X, shape, name in (
                (RigidTransform(params.target), Sphere(TARGET_RADIUS), f"target_{k}"),
                (RigidTransform([tau[0], tau[1], 0.5 * height]), Cylinder(radius, height),
                 f"pseudo_target_{k}")):
            ids.append(scene_graph.RegisterAnchoredGeometry(
                source, _instance(X, shape, name, rgba, False)))
    return tuple(ids)


def _workspace_shapes(eta):
    """The four walls at x = ±η1, y = ±η2 (height η3) and the floor, as (X, shape, name, rgba)."""
    e1, e2, e3 = (float(v) for v in eta)
    t = WALL_THICKNESS
    return [
        (RigidTransform([-e1, 0.0, 0.5 * e3]), Box(t, 2 * e2, e3), "wall_x_min", WALL_RGBA),
        (RigidTransform([e1, 0.0, 0.5 * e3]), Box(t, 2 * e2, e3), "wall_x_max", WALL_RGBA),
        (RigidTransform([0.0, -e2, 0.5 * e3]), Box(2 * e1, t, e3), "wall_y_min", WALL_RGBA),
        (RigidTransform([0.0, e2, 0.5 * e3]), Box(2 * e1, t, e3), "wall_y_max", WALL_RGBA),
        (RigidTransform([0.0, 0.0, -0.5 * t]), Box(2 * e1, 2 * e2, t), "floor", FLOOR_RGBA),
    ]
