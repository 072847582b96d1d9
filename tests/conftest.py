"""Shared fixtures: the compiled kernel built before the first test, random generic
scenarios and states inside the domain D."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel():
    """The compiled kernel built, once, before the first test (about 20 s on a fresh clone):
    every run of the session, in this process or a child, then starts at once, and its stderr
    begins with its progress line (tests/test_cli.py reads it), not with the build's note."""
    return kernel.ensure_compiled()


def random_scenario(rng, n: int, spheres: int = 1, rods: int = 1, two_step: str = "exact"):
    """A scenario with n links of random lengths and obstacles at random places.

    Obstacles are placed around the start so that they are near the robot (the avoidance
    terms are then large and their gradients matter) but not touching it.
    """
    lengths = list(rng.uniform(1.5, 4.0, size=n))
    while True:  # every link end above the floor
        angles = [float(rng.uniform(30, 150))]
        for _ in range(n - 1):
            angles.append(float(angles[-1] + rng.choice([-1, 1]) * rng.uniform(20, 160)))
        heights = 1.0 + np.cumsum(np.array(lengths) * np.sin(np.radians(angles)))
        if heights.min() > 0.3:
            break
    base = config.Scenario()
    start = config.Start(
        position=[float(v) for v in rng.uniform(-5, 5, size=2)],
        heading_deg=float(rng.uniform(-180, 180)),
        base_angle_deg=float(rng.uniform(-180, 180)),
        link_angles_deg=angles,
    )
    centre = np.array(start.position)

    def around(height):
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        xy = centre + direction * rng.uniform(8.0, 12.0)
        return [float(xy[0]), float(xy[1]), float(height)]

    sphere_list = [
        config.Sphere(center=around(rng.uniform(0, 6)), radius=float(rng.uniform(0.5, 1.5)))
        for _ in range(spheres)
    ]
    rod_list = []
    for _ in range(rods):
        a = np.array(around(rng.uniform(0, 6)))
        b = a + rng.normal(size=3) * 2.0
        rod_list.append(config.Rod(start=list(map(float, a)), end=list(map(float, b)),
                                   radius=float(rng.uniform(0.2, 1.0))))
    goal = config.Goal(
        pseudo_target=[float(v) for v in centre + rng.uniform(-0.7, 0.7, size=2)],
        end_effector_target=[float(centre[0] + 2), float(centre[1]), 3.0],
        switch_distance=1.0,
    )
    return dataclasses.replace(
        base,
        robot=dataclasses.replace(base.robot, link_lengths=lengths),
        start=start,
        goal=goal,
        spheres=sphere_list,
        rods=rod_list,
        two_step=two_step,
        workspace=config.Workspace(half_length=40.0, half_width=40.0, height=40.0),
    )


def random_state(rng, params, scenario, inside_disc: bool | None = None):
    """A random generic state inside D, with moderate speeds."""
    for attempt in range(1000):
        x = params.initial_state(scenario)
        if attempt >= 10:  # the start pose touches an obstacle: turn the arm elsewhere
            x[5] = rng.uniform(-math.pi, math.pi)
        n = params.n
        x[3] = rng.uniform(-0.8, 0.8) * params.v_max
        x[4] = rng.uniform(-0.8, 0.8) * params.varpi_max
        x[6 + n :] = rng.uniform(-0.8, 0.8, size=n + 1) * params.u_max
        x[5 : 6 + n] += rng.normal(0, 0.05, size=n + 1)
        if inside_disc is not None:
            c = params.switch_distance
            radius = rng.uniform(0.1, 0.9) * c if inside_disc else rng.uniform(1.2, 3.0) * c
            angle = rng.uniform(0, 2 * math.pi)
            x[0:2] = params.pseudo_target + radius * np.array([math.cos(angle), math.sin(angle)])
        if potentials.is_in_domain(potentials.evaluate(x, params, 1)):
            return x
    raise RuntimeError("no random state inside the domain")


def central_difference(f, x, step=1e-4):
    """Fourth-order central differences of a scalar function."""
    grad = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = step
        grad[i] = (-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * step)
    return grad


@pytest.fixture
def rng():
    return np.random.default_rng(20211)
