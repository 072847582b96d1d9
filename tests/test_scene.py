"""Geometry in SceneGraph: frame poses against forward kinematics, roles and filters."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_scenario, random_state
from pydrake.geometry import GeometrySet, Role

from lbcs_drake import config
from lbcs_drake.model import kinematics
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.builders import build_diagram, build_scene_diagram


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_geometry_poses_match_forward_kinematics(rng, n):
    scenario = random_scenario(rng, n)
    params = LbcsParameters.from_scenario(scenario)
    diagram, h = build_scene_diagram(scenario)
    context = diagram.CreateDefaultContext()
    plant_context = h.plant.GetMyContextFromRoot(context)
    scene_context = h.scene_graph.GetMyContextFromRoot(context)
    robot = params.robot
    ids = h.plant.geometry
    for _ in range(5):
        x = random_state(rng, params, scenario)
        h.plant.set_state(plant_context, x)
        query = h.scene_graph.get_query_output_port().Eval(scene_context)
        # the box's centre and axes: the centre of the side faces, heading and right-hand axes
        X_WB = query.GetPoseInWorld(ids.platform)
        centers, _, _ = kinematics.platform_sides(x, robot)
        np.testing.assert_allclose(X_WB.translation(), centers.mean(axis=0), atol=1e-12)
        heading, right = kinematics.platform_axes(x[2])
        np.testing.assert_allclose(X_WB.rotation().col(0), heading, atol=1e-12)
        np.testing.assert_allclose(X_WB.rotation().col(1), -right, atol=1e-12)
        # each link capsule: centred on the link, its z axis along it
        joints = kinematics.joint_positions(x, robot)
        for i, gid in enumerate(ids.links):
            X_WL = query.GetPoseInWorld(gid)
            np.testing.assert_allclose(X_WL.translation(), 0.5 * (joints[i] + joints[i + 1]),
                                       atol=1e-12)
            axis = (joints[i + 1] - joints[i]) / robot.link_lengths[i]
            np.testing.assert_allclose(X_WL.rotation().col(2), axis, atol=1e-12)
        X_WA = query.GetPoseInWorld(ids.base_frame)
        np.testing.assert_allclose(X_WA.translation(), joints[0], atol=1e-12)


def test_shapes_roles_and_filters(rng):
    scenario = random_scenario(rng, 3, spheres=2, rods=2)
    params = LbcsParameters.from_scenario(scenario)
    diagram, h = build_scene_diagram(scenario)
    inspector = h.scene_graph.model_inspector()
    robot, env = h.plant.geometry, h.environment
    box = inspector.GetShape(robot.platform)
    r = params.robot
    np.testing.assert_allclose(
        [box.width(), box.depth(), box.height()],
        [r.axle_distance + 2 * r.safety_margin, r.axle_length, r.base_height],
    )
    for gid, length in zip(robot.links, r.link_lengths):
        assert inspector.GetShape(gid).length() == pytest.approx(length)
    for gid, (a, b, radius) in zip(env.rods, zip(params.rod_starts, params.rod_ends, params.rod_radii)):
        shape = inspector.GetShape(gid)
        assert shape.radius() == radius and shape.length() == pytest.approx(np.linalg.norm(b - a))
    everything = GeometrySet(list(inspector.GetAllGeometryIds()))
    proximity = set(inspector.GetGeometryIds(everything, Role.kProximity))
    assert proximity == {*robot.bodies, *env.spheres, *env.rods}
    markers = (env.target, env.pseudo_target, env.switch_disc, *env.walls, robot.base)
    for gid in markers:
        assert inspector.GetIllustrationProperties(gid) is not None
        assert inspector.GetProximityProperties(gid) is None
    # robot-robot pairs are filtered out, robot-obstacle pairs are not
    assert inspector.CollisionFiltered(robot.platform, robot.links[0])
    assert inspector.CollisionFiltered(robot.links[0], robot.links[1])
    assert not inspector.CollisionFiltered(robot.platform, env.rods[0])
    context = diagram.CreateDefaultContext()
    query = h.scene_graph.get_query_output_port().Eval(h.scene_graph.GetMyContextFromRoot(context))
    assert len(query.ComputeSignedDistancePairwiseClosestPoints()) == (1 + 3) * (2 + 2)


def test_default_diagram_has_no_scene_graph():
    scenario = config.load_scenario(None, "scenario1")
    diagram, handles = build_diagram(scenario)
    assert handles.scene_graph is None
    assert not handles.plant.HasOutputPort("geometry_pose")
    names = {s.get_name() for s in diagram.GetSystems()}
    assert "scene_graph" not in names
    diagram, handles = build_diagram(scenario, scene_graph=True)
    assert handles.scene_graph is not None and handles.plant.HasOutputPort("geometry_pose")
