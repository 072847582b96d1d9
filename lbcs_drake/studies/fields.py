"""Random obstacle fields for a scenario: spheres and rods that keep its start and goal feasible.

A field is drawn from ``numpy.random.default_rng([seed, index])``, so workspace ``index`` of a
seed is the same whatever the number of workspaces drawn (10 workspaces are the first 10 of
200). Obstacles are drawn one at a time: a candidate is kept when the scenario with it still
passes :func:`config.validate` — the start inside the domain D, the pseudo-target disc and the
target clear of every obstacle (``lbcs_drake.model.validation``) — and raises no
:class:`config.ScenarioWarning` (a pose at the goal inside D exists). Coordinates are rounded
to 0.01 ft before the check, so the YAML text of a field loads to exactly the field checked.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import yaml

from lbcs_drake import config


@dataclasses.dataclass
class FieldConfig:
    """What a random field is made of; sizes in feet."""

    max_spheres: int = 3  # spheres per field, uniform in 0..max_spheres [-]
    max_rods: int = 3  # rods per field, uniform in 0..max_rods (at least one obstacle) [-]
    sphere_radius: tuple[float, float] = (0.5, 2.5)  # [ft]
    sphere_height: tuple[float, float] = (0.0, 3.0)  # height of the centre [ft]
    rod_radius: tuple[float, float] = (0.2, 1.5)  # half the cross-sectional diameter [ft]
    rod_length: tuple[float, float] = (2.0, 10.0)  # [ft]
    bar_height: tuple[float, float] = (0.5, 5.0)  # height of a horizontal rod [ft]
    post_probability: float = 0.5  # chance that a rod is a vertical post from the floor [-]
    attempts: int = 50  # candidates tried per obstacle before dropping it [-]


def _round(values) -> list[float]:
    return [round(float(v), 2) for v in values]


def _xy(rng, scenario, margin: float) -> np.ndarray:
    """A point of the floor plan at least ``margin`` inside the walls."""
    w = scenario.workspace
    half = np.array([w.half_length, w.half_width]) - margin
    return rng.uniform(-half, half)


def _sphere(rng, scenario, c: FieldConfig) -> config.Sphere:
    radius = rng.uniform(*c.sphere_radius)
    centre = [*_xy(rng, scenario, radius), rng.uniform(*c.sphere_height)]
    return config.Sphere(center=_round(centre), radius=round(float(radius), 2))


def _rod(rng, scenario, c: FieldConfig) -> config.Rod:
    radius = rng.uniform(*c.rod_radius)
    length = rng.uniform(*c.rod_length)
    if rng.uniform() < c.post_probability:  # a post standing on the floor
        xy = _xy(rng, scenario, radius)
        start, end = [*xy, 0.0], [*xy, min(length, scenario.workspace.height)]
    else:  # a horizontal bar of random direction
        middle = _xy(rng, scenario, radius + 0.5 * length)
        yaw = rng.uniform(0.0, math.pi)
        half = 0.5 * length * np.array([math.cos(yaw), math.sin(yaw)])
        z = rng.uniform(*c.bar_height)
        start, end = [*(middle - half), z], [*(middle + half), z]
    return config.Rod(start=_round(start), end=_round(end), radius=round(float(radius), 2))


def is_feasible(scenario: config.Scenario) -> bool:
    """Whether ``scenario`` passes every check of ``config.validate`` and raises no warning
    but :class:`config.EnergeticStartWarning` (a slow start is a field worth running, and the
    fields of a seed stay those of the published studies)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", config.ScenarioWarning)
        warnings.simplefilter("ignore", config.EnergeticStartWarning)
        try:
            config.validate(scenario)
        except (config.ScenarioError, config.ScenarioWarning):
            return False
    return True


def draw_field(
    scenario: config.Scenario, seed: int, index: int, field_config: FieldConfig | None = None
) -> config.Scenario:
    """The scenario with its obstacles replaced by random field ``index`` of ``seed``.

    Args:
        scenario: the base scenario; its start, goal and workspace are kept.
        seed: the study's seed.
        index: which field of the seed (0, 1, ...).
        field_config: sizes and counts; default :class:`FieldConfig`.

    Returns:
        A feasible scenario (see :func:`is_feasible`) with at least one obstacle.
    """
    c = field_config or FieldConfig()
    rng = np.random.default_rng([seed, index])
    while True:  # until at least one obstacle is kept
        counts = rng.integers(0, [c.max_spheres + 1, c.max_rods + 1])
        field = dataclasses.replace(scenario, spheres=[], rods=[])
        for kind in ["spheres"] * int(counts[0]) + ["rods"] * int(counts[1]):
            for _ in range(c.attempts):
                make = _sphere if kind == "spheres" else _rod
                candidate = dataclasses.replace(
                    field, **{kind: [*getattr(field, kind), make(rng, scenario, c)]}
                )
                if is_feasible(candidate):
                    field = candidate
                    break
        if field.spheres or field.rods:
            return field


def obstacles_text(scenario: config.Scenario) -> str:
    """The spheres and rods of ``scenario`` as one line of YAML, e.g. for ``--scenario_text``."""
    data = {
        "spheres": [{"center": s.center, "radius": s.radius} for s in scenario.spheres],
        "rods": [{"start": r.start, "end": r.end, "radius": r.radius} for r in scenario.rods],
    }
    return yaml.safe_dump(data, default_flow_style=True, width=math.inf, sort_keys=False).strip()
