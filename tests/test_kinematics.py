"""Forward kinematics and system (3) against the paper's closed forms and AutoDiffXd."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from lbcs_drake.model.kinematics import (
    RobotGeometry,
    StateIndex,
    dynamics,
    end_effector,
    end_effector_trajectory,
    joint_positions,
    platform_corners,
    platform_sides,
)


def _robot(n):
    return RobotGeometry(5.0, 4.3, 1.0, 1.0, tuple(np.linspace(6.0, 3.0, n)))


def _state(rng, n):
    x = rng.normal(size=2 * n + 7)
    x[5 : 6 + n] = rng.uniform(-math.pi, math.pi, size=n + 1)
    return x


@pytest.mark.parametrize("n", [1, 2, 5])
def test_end_effector_matches_the_papers_remark(n):
    rng = np.random.default_rng(n)
    robot, x = _robot(n), _state(rng, n)
    theta, yaw = x[6 : 6 + n], x[2] + x[5]
    ell = np.array(robot.link_lengths)
    expected = [
        x[0] + np.sum(ell * np.cos(theta)) * math.cos(yaw),
        x[1] + np.sum(ell * np.cos(theta)) * math.sin(yaw),
        robot.base_height + np.sum(ell * np.sin(theta)),
    ]
    np.testing.assert_allclose(end_effector(x, robot), expected, atol=1e-12)
    np.testing.assert_allclose(end_effector_trajectory(x[None], robot)[0], expected, atol=1e-12)
    joints = joint_positions(x, robot)
    np.testing.assert_allclose(np.linalg.norm(np.diff(joints, axis=0), axis=1), ell)


def test_platform_faces_and_corners():
    robot = _robot(2)
    x = np.zeros(11)
    x[:3] = [1.0, 2.0, math.pi / 2]  # heading +y: right is +x
    corners = platform_corners(x, robot)
    # front-right, rear-right, front-left, rear-left
    np.testing.assert_allclose(
        corners, [[3.15, 5.5], [3.15, -1.5], [-1.15, 5.5], [-1.15, -1.5]], atol=1e-12
    )
    centers, half_u, half_e = platform_sides(x, robot)
    np.testing.assert_allclose(centers[0], [1.0, 5.5, 0.5], atol=1e-12)  # front
    np.testing.assert_allclose(centers[2], [3.15, 2.0, 0.5], atol=1e-12)  # right
    np.testing.assert_allclose(np.linalg.norm(half_u, axis=1), [2.15, 2.15, 3.5, 3.5])
    np.testing.assert_allclose(half_e[:, 2], 0.5)


def test_system_3():
    rng = np.random.default_rng(3)
    n = 3
    robot, x = _robot(n), _state(rng, n)
    u = rng.normal(size=n + 3)
    f = dynamics(x, u, robot)
    c, s, half = math.cos(x[2]), math.sin(x[2]), 2.5
    np.testing.assert_allclose(f[0], x[3] * c - half * x[4] * s)
    np.testing.assert_allclose(f[1], x[3] * s + half * x[4] * c)
    np.testing.assert_allclose(f[2:5], [x[4], u[0], u[1]])
    idx = StateIndex(n)
    np.testing.assert_allclose(f[idx.theta], x[idx.omega])
    np.testing.assert_allclose(f[idx.omega], u[2:])


def test_nonholonomic_constraints_hold():
    """Section 3: no lateral slip of the rear axle (centre − ℓ0/2 · heading)."""
    rng = np.random.default_rng(4)
    robot, x = _robot(2), _state(rng, 2)
    rear = lambda y: y[:2] - 2.5 * np.array([np.cos(y[2]), np.sin(y[2])])
    xa = InitializeAutoDiff(x).ravel()
    rear_velocity = ExtractGradient(rear(xa)) @ dynamics(x, np.zeros(5), robot)
    assert rear_velocity[0] * math.sin(x[2]) - rear_velocity[1] * math.cos(x[2]) == pytest.approx(
        0.0, abs=1e-12
    )
