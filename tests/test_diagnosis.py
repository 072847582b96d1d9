"""The stall classifier, on gradients with a known decomposition."""

import math

import numpy as np
import pytest

from lbcs_drake import diagnosis

ELL0 = 5.0


def _gradient(n, g_xy, d_heading=0.0, joints=None):
    gradient = np.zeros(2 * n + 7)
    gradient[0:2] = g_xy
    gradient[2] = d_heading
    if joints is not None:
        gradient[5 : 6 + n] = joints
    return gradient


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_rest_forces_project_on_heading_and_normal(heading):
    x = np.zeros(11)
    x[2] = heading
    g = np.array([3.0, -4.0])
    forces = diagnosis.rest_forces(_gradient(2, g, 1.5), x, ELL0)
    h = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-math.sin(heading), math.cos(heading)])
    assert forces.heading == pytest.approx(g @ h)
    assert forces.normal == pytest.approx(g @ n)
    assert forces.steering == pytest.approx(0.5 * ELL0 * (g @ n) + 1.5)
    # h and n are an orthonormal basis: the two components rebuild g
    np.testing.assert_allclose(forces.heading * h + forces.normal * n, g, atol=1e-12)


def test_sideways_gradient_balanced_by_heading_term_is_nonholonomic():
    heading = 0.3
    x = np.zeros(11)
    x[2] = heading
    n = np.array([-math.sin(heading), math.cos(heading)])
    g_n = 7.0
    forces = diagnosis.rest_forces(_gradient(2, g_n * n, -0.5 * ELL0 * g_n), x, ELL0)
    assert forces.steering == pytest.approx(0.0, abs=1e-12)
    assert diagnosis.stall_kind(forces) == "nonholonomic"


def test_flat_gradient_is_a_critical_point():
    forces = diagnosis.rest_forces(_gradient(2, [4e-4, -3e-4], 1e-4, [1e-4, 0, 0]),
                                   np.zeros(11), ELL0)
    assert diagnosis.stall_kind(forces) == "critical_point"


@pytest.mark.parametrize(
    "g_xy, d_heading, joints",
    [
        ([5.0, 0.0], 0.0, None),  # along the heading: ρ1 would act, not at rest
        ([0.0, 5.0], 0.0, None),  # sideways but unbalanced: ρ2 would act
        ([0.0, 5.0], -12.5, [0, 3.0, 0]),  # balanced platform, a joint pulled
    ],
)
def test_states_law_13_would_leave_are_unresolved(g_xy, d_heading, joints):
    forces = diagnosis.rest_forces(_gradient(2, g_xy, d_heading, joints), np.zeros(11), ELL0)
    assert diagnosis.stall_kind(forces) == "unresolved"
