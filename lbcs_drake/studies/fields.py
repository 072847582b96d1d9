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
from lbcs_drake.model import potentials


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
    #: an obstacle is kept only if it is at least this far from every body of the robot at
    #: its start; 0: any start inside D (a start touching an obstacle has an L(0) no run
    #: can shed, ERRATA E19) [ft]
    start_clearance: float = 0.0


#: The keys of ``--field`` that may be 0.
_MAY_BE_ZERO = ("fill", "start_clearance")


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
    fields of a seed stay those of the published studies) or
    :class:`config.IgnoredOptionWarning` (nothing to do with the obstacles)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", config.ScenarioWarning)
        warnings.simplefilter("ignore", config.EnergeticStartWarning)
        warnings.simplefilter("ignore", config.IgnoredOptionWarning)
        try:
            config.validate(scenario)
        except (config.ScenarioError, config.ScenarioWarning):
            return False
    return True


def _clear_of_start(scenario: config.Scenario, clearance: float) -> bool:
    """Whether every obstacle is at least ``clearance`` from every body of the robot at its
    start (always, for 0)."""
    if clearance <= 0.0:
        return True
    P = potentials.LbcsParameters.from_scenario(scenario)
    return bool(np.min(potentials.evaluate(P.initial_state(scenario), P).clearance) >= clearance)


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
                if is_feasible(candidate) and _clear_of_start(candidate, c.start_clearance):
                    field = candidate
                    break
        if field.spheres or field.rods:
            return field


@dataclasses.dataclass
class CorridorConfig:
    """A corridor map, made the way navigation benchmarks make theirs: a random occupancy grid
    smoothed by a cellular automaton, a vertical post on every occupied cell, walls of posts
    along the two long sides, both ends open. Sizes in feet."""

    length: float = 142.0  # along x [ft]
    width: float = 56.0  # along y [ft]
    cell: float = 1.7  # the grid's cell, one post per occupied cell [ft]
    post_radius: float = 0.86  # [ft]
    fill: float = 0.12  # chance that a cell starts occupied [-]
    smoothing: int = 2  # cellular-automaton steps [-]
    birth: int = 4  # an empty cell with at least this many occupied neighbours fills [-]
    survival: int = 2  # an occupied cell with fewer occupied neighbours empties [-]
    open_ends: float = 12.0  # the clear strip at each end, start and goal in it [ft]
    safety_margin: float = 0.25  # the robot's ε in these maps [ft]
    attempts: int = 40  # maps drawn before giving up on one with a passage [-]


def occupancy(rng, c: CorridorConfig) -> np.ndarray:
    """The smoothed occupancy grid (rows along y, columns along x), walls in the first and
    last rows, the two end strips clear."""
    rows = round(c.width / c.cell)
    cols = round(c.length / c.cell)
    grid = rng.uniform(size=(rows, cols)) < c.fill
    for _ in range(c.smoothing):
        padded = np.pad(grid, 1).astype(int)
        neighbours = sum(np.roll(np.roll(padded, dr, 0), dc, 1)
                         for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc)[1:-1, 1:-1]
        grid = np.where(grid, neighbours >= c.survival, neighbours >= c.birth)
    ends = math.ceil(c.open_ends / c.cell)
    grid[:, :ends] = grid[:, -ends:] = False
    grid[0, :] = grid[-1, :] = True
    return grid


def corridor_scenario(scenario: config.Scenario, grid: np.ndarray,
                      c: CorridorConfig) -> config.Scenario:
    """The scenario in the corridor map of ``grid``: the workspace round it, a post on every
    occupied cell, the start at the left end heading along x, the pseudo-target at the right
    end and the end-effector target a short reach beyond it."""
    rows, cols = grid.shape
    hx, hy = 0.5 * cols * c.cell, 0.5 * rows * c.cell
    height = scenario.workspace.height
    posts = [
        config.Rod(start=_round([x, y, 0.0]), end=_round([x, y, height]), radius=c.post_radius)
        for r, k in zip(*np.nonzero(grid))
        for x, y in [(-hx + (k + 0.5) * c.cell, -hy + (r + 0.5) * c.cell)]
    ]
    goal = scenario.goal
    reach = np.subtract(goal.end_effector_target[:2], goal.pseudo_target[:2])
    pseudo = np.array([hx - 0.5 * c.open_ends, 0.0])
    return dataclasses.replace(
        scenario,
        workspace=dataclasses.replace(scenario.workspace, half_length=round(hx, 2),
                                      half_width=round(hy, 2), bound_all_corners=True),
        robot=dataclasses.replace(scenario.robot, safety_margin=c.safety_margin),
        start=dataclasses.replace(scenario.start, position=_round([-hx + 0.5 * c.open_ends, 0.0]),
                                  heading_deg=0.0),
        goal=dataclasses.replace(
            goal, pseudo_target=_round(pseudo),
            end_effector_target=_round([*(pseudo + reach), goal.end_effector_target[2]])),
        spheres=[], rods=posts,
    )


def draw_corridor(scenario: config.Scenario, seed: int, index: int,
                  corridor_config: CorridorConfig | None = None) -> config.Scenario:
    """Corridor map ``index`` of ``seed`` (see :class:`CorridorConfig`), kept only when the
    platform has a way from the start to the pseudo-target (:func:`route.plan_route`) and the
    scenario is feasible (:func:`is_feasible`).

    Raises:
        ValueError: no such map in ``attempts`` draws (the configuration is too dense).
    """
    from lbcs_drake.model import route
    from lbcs_drake.model.potentials import LbcsParameters

    c = corridor_config or CorridorConfig()
    rng = np.random.default_rng([seed, index])
    for _ in range(c.attempts):
        candidate = corridor_scenario(scenario, occupancy(rng, c), c)
        params = LbcsParameters.from_scenario(candidate)
        way = route.plan_route(params, candidate.start.position, candidate.goal.pseudo_target)
        if way.found and is_feasible(candidate):
            return candidate
    raise ValueError(f"no corridor map with a passage in {c.attempts} draws (seed {seed}, "
                     f"map {index}): lower fill or smoothing")


#: The kinds of field, and their configurations (``--field '{kind: corridor, fill: 0.1}'``).
@dataclasses.dataclass
class TeamFieldConfig(FieldConfig):
    """A random team (ERRATA E24) in a random field: 2–4 robots of the base scenario, each
    with a random start and goal, then obstacles drawn as :class:`FieldConfig`'s, kept when
    every robot stays feasible. Sizes in feet."""

    min_robots: int = 2  # [-]
    max_robots: int = 4  # [-]
    wall_margin: float = 6.0  # starts and pseudo-targets at least this far inside the walls
    min_travel: float = 12.0  # each pseudo-target at least this far from its start
    start_spacing: float = 9.0  # platform centres at the starts at least this far apart
    goal_spacing: float = 9.0  # pseudo-targets at least this far apart


def _team_robot(rng, scenario, c: TeamFieldConfig) -> dict:
    """A robot entry of ``robots:``: a random start (position, heading) and goal, the
    end-effector target at the base scenario's offset from the pseudo-target, turned by a
    random angle."""
    start = _xy(rng, scenario, c.wall_margin)
    while True:
        goal = _xy(rng, scenario, c.wall_margin)
        if np.linalg.norm(goal - start) >= c.min_travel:
            break
    base_goal = scenario.goal
    offset = np.subtract(base_goal.end_effector_target[:2], base_goal.pseudo_target)
    turn = rng.uniform(-math.pi, math.pi)
    rotated = [math.cos(turn) * offset[0] - math.sin(turn) * offset[1],
               math.sin(turn) * offset[0] + math.cos(turn) * offset[1]]
    return {
        "start": {"position": _round(start), "heading_deg": round(float(rng.uniform(-180, 180)), 1)},
        "goal": {"pseudo_target": _round(goal),
                 "end_effector_target": _round([*(goal + rotated),
                                                base_goal.end_effector_target[2]])},
    }


def _apart(points, spacing: float) -> bool:
    points = np.asarray(points, dtype=float)
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return bool(np.all(gaps[np.triu_indices(len(points), 1)] >= spacing))


def draw_team(scenario: config.Scenario, seed: int, index: int,
              c: TeamFieldConfig | None = None) -> config.Scenario:
    """Random team ``index`` of ``seed``: the base scenario with ``robots:`` (2–4, each
    feasible alone and their starts and goals apart, :func:`is_feasible` of the whole team)
    and a random field of obstacles (:func:`draw_field`'s, every robot kept feasible)."""
    c = c or TeamFieldConfig()
    rng = np.random.default_rng([seed, index, 24])  # the team's own stream
    # the size first, kept while its robots are drawn (redrawing it with them would favour
    # the small teams, which are apart more often)
    count = int(rng.integers(c.min_robots, c.max_robots + 1))
    while True:
        entries = [_team_robot(rng, scenario, c) for _ in range(count)]
        starts = [e["start"]["position"] for e in entries]
        goals = [e["goal"]["pseudo_target"] for e in entries]
        if not (_apart(starts, c.start_spacing) and _apart(goals, c.goal_spacing)):
            continue
        team = config.with_robots(dataclasses.replace(scenario, spheres=[], rods=[]), entries)
        if is_feasible(team):
            return draw_field(team, seed, index, c)


FIELD_KINDS = {"random": FieldConfig, "corridor": CorridorConfig, "team": TeamFieldConfig}


def field_config(text: str | dict | None) -> FieldConfig | CorridorConfig:
    """The field configuration of a YAML mapping such as ``{max_spheres: 8, max_rods: 20}`` or
    ``{kind: corridor, fill: 0.1}`` (``kind`` defaults to ``random``).

    Raises:
        ValueError: not a mapping, an unknown kind or key, or a value of the wrong type.
    """
    data = yaml.safe_load(text) if isinstance(text, str) else dict(text or {})
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(  # noqa: TRY004 -- a bad option's value, as every other here
            f"--field must be a YAML mapping, e.g. '{{max_rods: 20}}', got {text!r}")
    data = dict(data)
    kind = data.pop("kind", "random")
    if kind not in FIELD_KINDS:
        raise ValueError(f"--field kind must be one of {', '.join(FIELD_KINDS)}, got {kind!r}")
    schema = FIELD_KINDS[kind]
    known = {f.name: f for f in dataclasses.fields(schema)}
    values = {}
    for key, value in data.items():
        if key not in known:
            raise ValueError(f"--field {key}: unknown key for kind {kind} "
                             f"(known: kind, {', '.join(known)})")
        default = getattr(schema(), key)
        if isinstance(default, tuple):
            if not (isinstance(value, (list, tuple)) and len(value) == 2
                    and all(isinstance(v, (int, float)) for v in value) and value[0] <= value[1]):
                raise ValueError(f"--field {key}: expected [low, high], got {value!r}")
            value = (float(value[0]), float(value[1]))
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(default, int) and not float(value).is_integer()):
            raise ValueError(f"--field {key}: expected a {type(default).__name__}, got {value!r}")
        elif value < 0 or (value == 0 and not isinstance(default, int)
                           and key not in _MAY_BE_ZERO):
            raise ValueError(f"--field {key}: must be positive, got {value!r}")
        values[key] = type(default)(value)
    if "fill" in values and not 0.0 <= values["fill"] < 1.0:
        raise ValueError(f"--field fill: must be in [0, 1), got {values['fill']}")
    return schema(**values)


def draw(scenario: config.Scenario, seed: int, index: int,
         field: FieldConfig | CorridorConfig | None = None) -> config.Scenario:
    """Field ``index`` of ``seed`` of the kind ``field`` configures (default: random)."""
    if isinstance(field, CorridorConfig):
        return draw_corridor(scenario, seed, index, field)
    if isinstance(field, TeamFieldConfig):
        return draw_team(scenario, seed, index, field)
    return draw_field(scenario, seed, index, field)


def field_text(field: config.Scenario, kind: FieldConfig | CorridorConfig | None = None) -> str:
    """What a field sets in its scenario, as one line of YAML: the obstacles, for a team also
    its robots' starts and goals, and for a corridor map also its workspace, the robot's
    margin, the start and the goal."""
    if isinstance(kind, TeamFieldConfig):
        data = yaml.safe_load(obstacles_text(field))
        data["robots"] = [
            {"start": {"position": list(m.start.position), "heading_deg": m.start.heading_deg},
             "goal": {"pseudo_target": list(m.goal.pseudo_target),
                      "end_effector_target": list(m.goal.end_effector_target)}}
            for m in field.robots]
        return yaml.safe_dump(data, default_flow_style=True, width=math.inf,
                              sort_keys=False).strip()
    if not isinstance(kind, CorridorConfig):
        return obstacles_text(field)
    data = yaml.safe_load(obstacles_text(field))
    w = field.workspace
    data.update(
        workspace={"half_length": w.half_length, "half_width": w.half_width,
                   "bound_all_corners": w.bound_all_corners},
        robot={"safety_margin": field.robot.safety_margin},
        start={"position": field.start.position, "heading_deg": field.start.heading_deg},
        goal={"pseudo_target": field.goal.pseudo_target,
              "end_effector_target": field.goal.end_effector_target},
    )
    return yaml.safe_dump(data, default_flow_style=True, width=math.inf, sort_keys=False).strip()


def obstacles_text(scenario: config.Scenario) -> str:
    """The spheres and rods of ``scenario`` as one line of YAML, e.g. for ``--scenario_text``."""
    data = {
        "spheres": [{"center": s.center, "radius": s.radius} for s in scenario.spheres],
        "rods": [{"start": r.start, "end": r.end, "radius": r.radius} for r in scenario.rods],
    }
    return yaml.safe_dump(data, default_flow_style=True, width=math.inf, sort_keys=False).strip()
