"""Property-based tests: random feasible scenarios run briefly, and a fuzzed scenario loader.

A random scenario has n = 1..5 links, up to four spheres and four rods placed off the straight
path from the start to the pseudo-target, a random workspace, a random start and a target the
arm reaches from the pseudo-target. Every run is checked against quantities computed here,
independently of the controller:

- no non-finite number anywhere in the logs or the summary;
- the logged clearance against a brute-force distance over points sampled densely on the
  platform's side faces and the links: never above it, and within the sampling spacing of it;
- no avoidance function ≤ 0 on a logged sample (brute-force clearance, speeds, joint angles,
  link ends, all four platform corners) unless the run ended ``constraint_violated`` naming
  a violated family — never a silent penetration;
- under ``exact`` and ``latched``, L never rises between logged samples of one phase.

``benchmarks/random_scenarios.py`` runs the same generator and checks on a thousand scenarios;
the CI runs a few per two-step mode.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lbcs_drake import config
from lbcs_drake.model.kinematics import (
    RobotGeometry,
    StateIndex,
    joint_positions,
    platform_corners,
    platform_sides,
)

#: Relative tolerance on a rise of L between logged samples of one phase (integration error).
LYAPUNOV_RISE_TOLERANCE = 1e-6
#: Points per edge of a platform side face, and per link, for the brute-force distance.
SAMPLES_PER_EDGE = 41


# ---- the generator ----------------------------------------------------------------------


class NumpyDraws:
    """Draws from a NumPy generator (the benchmark's source of randomness)."""

    def __init__(self, rng: np.random.Generator):
        self._rng = rng

    def uniform(self, lo: float, hi: float) -> float:
        return float(self._rng.uniform(lo, hi))

    def integer(self, lo: int, hi: int) -> int:
        return int(self._rng.integers(lo, hi + 1))


class HypothesisDraws:
    """Draws from hypothesis (the tests' source: shrinkable, reproducible)."""

    def __init__(self, data):
        self._data = data

    def uniform(self, lo: float, hi: float) -> float:
        return self._data.draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))

    def integer(self, lo: int, hi: int) -> int:
        return self._data.draw(st.integers(lo, hi))


def _arm_angles(draw, n: int, base_height: float, lengths, ceiling: float, tries: int = 20):
    """Absolute link angles [deg] in D (7a–d) with every link end within 0.3 ft of neither
    the floor nor the ceiling; None if ``tries`` draws all failed."""
    for _ in range(tries):
        angles = [draw.uniform(25.0, 155.0)]
        for _ in range(n - 1):
            sign = 1.0 if draw.integer(0, 1) else -1.0
            angles.append(angles[-1] + sign * draw.uniform(25.0, 155.0))
        heights = base_height + np.cumsum(np.asarray(lengths) * np.sin(np.radians(angles)))
        if heights.min() > 0.3 and heights.max() < ceiling - 0.3:
            return angles
    return None


def random_scenario(draw, two_step: str, duration: float = 3.0) -> config.Scenario | None:
    """A random scenario that passes ``config.validate``, or None.

    Args:
        draw: a :class:`NumpyDraws` or :class:`HypothesisDraws`.
        two_step: the two-step mode.
        duration: the simulated time [s].
    """
    n = draw.integer(1, 5)
    lengths = [draw.uniform(1.5, 4.0) for _ in range(n)]
    a = draw.uniform(0.8, 1.5)
    total = sum(lengths)
    eta = np.array([draw.uniform(18.0, 30.0), draw.uniform(18.0, 30.0),
                    a + draw.uniform(0.7, 1.0) * total + draw.uniform(0.5, 3.0)])
    robot = config.Robot(base_height=a, link_lengths=lengths)
    start_angles = _arm_angles(draw, n, a, lengths, eta[2])
    goal_angles = _arm_angles(draw, n, a, lengths, eta[2])
    if start_angles is None or goal_angles is None:
        return None
    start_xy = np.array([draw.uniform(-eta[0] + 6, eta[0] - 6), draw.uniform(-eta[1] + 6, eta[1] - 6)])
    goal_xy = np.array([draw.uniform(-eta[0] + 6, eta[0] - 6), draw.uniform(-eta[1] + 6, eta[1] - 6)])
    path = goal_xy - start_xy
    if np.linalg.norm(path) < 8.0:
        return None
    # the end-effector target: where the arm reaches from the pseudo-target (feasible for n = 1)
    azimuth = draw.uniform(-math.pi, math.pi)
    theta = np.radians(goal_angles)
    reach = np.sum(np.asarray(lengths) * np.cos(theta))
    target = [goal_xy[0] + reach * math.cos(azimuth), goal_xy[1] + reach * math.sin(azimuth),
              a + float(np.sum(np.asarray(lengths) * np.sin(theta)))]
    # obstacles off the straight path, in vertical planes parallel to it
    along = path / np.linalg.norm(path)
    lateral = np.array([-along[1], along[0]])
    clear = math.hypot(3.5, 2.15) + 0.5  # the platform's half-diagonal (default size) + 0.5 ft

    def off_path(radius):
        side = 1.0 if draw.integer(0, 1) else -1.0
        xy = (start_xy + draw.uniform(0.15, 0.85) * path
              + side * (clear + radius + draw.uniform(0.5, 6.0)) * lateral)
        return np.array([xy[0], xy[1], 0.0])

    spheres = []
    for _ in range(draw.integer(0, 4)):
        radius = draw.uniform(0.3, 1.5)
        centre = off_path(radius) + [0.0, 0.0, draw.uniform(0.0, 5.0)]
        spheres.append(config.Sphere(center=[float(v) for v in centre], radius=radius))
    rods = []
    for _ in range(draw.integer(0, 4)):
        radius = draw.uniform(0.1, 1.0)
        first = off_path(radius) + [0.0, 0.0, draw.uniform(0.0, 5.0)]
        tilt = draw.uniform(0.0, math.pi)  # 0: along the path, π/2: vertical
        direction = np.array([*(math.cos(tilt) * along), math.sin(tilt)])
        second = first + draw.uniform(1.0, 6.0) * direction
        rods.append(config.Rod(start=[float(v) for v in first], end=[float(v) for v in second],
                               radius=radius))
    base = config.Scenario()
    scenario = dataclasses.replace(
        base,
        robot=robot,
        start=config.Start(position=[float(v) for v in start_xy],
                           heading_deg=draw.uniform(-180.0, 180.0),
                           base_angle_deg=draw.uniform(-180.0, 180.0),
                           link_angles_deg=start_angles),
        goal=config.Goal(pseudo_target=[float(v) for v in goal_xy],
                         end_effector_target=[float(v) for v in target], switch_distance=1.0),
        two_step=two_step,
        workspace=config.Workspace(half_length=float(eta[0]), half_width=float(eta[1]),
                                   height=float(eta[2])),
        spheres=spheres,
        rods=rods,
        gains=dataclasses.replace(base.gains, convergence=draw.uniform(5.0, 15.0)),
        simulation=dataclasses.replace(base.simulation, duration=duration, log_period=0.05),
    )
    scenario.simulation.simulator_config.max_step_size = 0.1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", config.ScenarioWarning)
            config.validate(scenario)
    except config.ScenarioError:
        return None
    return scenario


# ---- the independent checks -------------------------------------------------------------


def _grid(k: int) -> np.ndarray:
    return np.linspace(-1.0, 1.0, k)


def _body_points(x, robot: RobotGeometry, k: int = SAMPLES_PER_EDGE):
    """Points sampled on the four side faces and the n links, and the sampling bound [ft]:
    every point of a body lies within ``bound`` of a sampled point."""
    centers, half_u, half_e = platform_sides(x, robot)
    s, t = np.meshgrid(_grid(k), _grid(k), indexing="ij")
    faces = (centers[:, None, :] + s.reshape(1, -1, 1) * half_u[:, None, :]
             + t.reshape(1, -1, 1) * half_e[:, None, :]).reshape(-1, 3)
    joints = joint_positions(x, robot)
    lam = np.linspace(0.0, 1.0, k)[None, :, None]
    links = (joints[:-1, None, :] + lam * (joints[1:] - joints[:-1])[:, None, :]).reshape(-1, 3)
    cell_u = 2.0 * np.linalg.norm(half_u, axis=1).max() / (k - 1)
    cell_e = 2.0 * np.linalg.norm(half_e, axis=1).max() / (k - 1)
    link_step = max(robot.link_lengths) / (k - 1)
    bound = max(0.5 * math.hypot(cell_u, cell_e), 0.5 * link_step)
    return np.concatenate([faces, links]), bound


def _point_segment_distances(points, starts, ends):
    """(P, m) distances from points (P, 3) to segments (m, 3)–(m, 3)."""
    d = ends - starts
    rel = points[:, None, :] - starts[None, :, :]
    t = np.clip(np.einsum("pmk,mk->pm", rel, d) / np.einsum("mk,mk->m", d, d), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * d[None], axis=-1)


def brute_force_clearance(x, scenario, robot: RobotGeometry):
    """(q+m,) min over sampled body points of distance − radius (spheres, then rods), and the
    sampling bound [ft]."""
    points, bound = _body_points(x, robot)
    out = []
    for sphere in scenario.spheres:
        out.append(np.linalg.norm(points - np.asarray(sphere.center), axis=1).min() - sphere.radius)
    if scenario.rods:
        starts = np.array([r.start for r in scenario.rods], dtype=float)
        ends = np.array([r.end for r in scenario.rods], dtype=float)
        radii = np.array([r.radius for r in scenario.rods])
        out.extend(_point_segment_distances(points, starts, ends).min(axis=0) - radii)
    return np.array(out), bound


def violated_families(x, scenario, robot: RobotGeometry, clearance) -> set[str]:
    """The families of avoidance functions ≤ 0 at x, from the state directly: U, S, B, H, and
    W or R from the given (brute-force) clearance."""
    n = robot.n
    idx = StateIndex(n)
    lim = scenario.limits
    varpi_max = lim.max_speed * abs(math.tan(math.radians(lim.max_steering_angle_deg))) / robot.axle_distance
    families = set()
    speeds = np.abs(np.concatenate([[x[3] / lim.max_speed, x[4] / varpi_max],
                                    x[idx.omega] / lim.max_joint_speed]))
    if speeds.max() >= 1.0:
        families.add("U")
    theta = x[idx.theta]
    rel = np.abs(np.diff(theta[1:]))
    if not 0.0 < theta[1] < math.pi or np.any(rel <= 0.0) or np.any(rel >= math.pi):
        families.add("S")
    ws = scenario.workspace
    ends = joint_positions(x, robot)[1:]
    if (np.any(np.abs(ends[:, 0]) >= ws.half_length) or np.any(np.abs(ends[:, 1]) >= ws.half_width)
            or np.any(ends[:, 2] <= 0.0) or np.any(ends[:, 2] >= ws.height)):
        families.add("B")
    corners = platform_corners(x, robot)
    if np.any(np.abs(corners[:, 0]) >= ws.half_length) or np.any(np.abs(corners[:, 1]) >= ws.half_width):
        families.add("H")
    q = len(scenario.spheres)
    if np.any(clearance[:q] <= 0.0):
        families.add("W")
    if np.any(clearance[q:] <= 0.0):
        families.add("R")
    return families


def _non_finite(summary) -> list[str]:
    bad = []
    for key, value in summary.items():
        values = value.values() if isinstance(value, dict) else value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                bad.append(key)
    return bad


def check_run(result) -> dict:
    """The independent checks of one run; every count 0 means it passed.

    Returns:
        ``non_finite`` (arrays or summary fields with NaN/inf), ``clearance_mismatch`` (logged
        samples where the logged clearance exceeds the brute force, or falls short of it by
        more than the sampling bound), ``undetected`` (samples outside D in a run that did not
        end ``constraint_violated``), ``misnamed`` (1 when a constraint_violated message names
        no violated family), ``lyapunov_rise`` (the largest relative rise of L within a phase)
        and ``problems`` (a readable list).
    """
    scenario, summary = result.scenario, result.summary
    robot = RobotGeometry.from_config(scenario.robot)
    problems = []
    arrays = result.arrays()
    non_finite = [name for name, arr in arrays.items() if not np.all(np.isfinite(arr))]
    non_finite += _non_finite(summary)
    violated = result.outcome == "constraint_violated"
    if non_finite and not (violated and "non-finite" in summary["message"]):
        problems.append(f"non-finite values in {non_finite}")
    mismatches, undetected, final_families = 0, 0, set()
    for k, x in enumerate(result.state):
        if not np.all(np.isfinite(x)):
            continue
        brute, bound = brute_force_clearance(x, scenario, robot)
        logged = result.clearance[k]
        if brute.size and (np.any(logged > brute + 1e-9) or np.any(brute - logged > bound + 1e-9)):
            mismatches += 1
            problems.append(f"t = {result.time[k]:.3f} s: clearance {logged} vs brute force {brute}")
        families = violated_families(x, scenario, robot, np.minimum(brute, logged))
        if families and not violated:
            undetected += 1
            problems.append(f"t = {result.time[k]:.3f} s: outside D ({families}) but {result.outcome}")
        final_families = families
    misnamed = 0
    if violated and "non-finite" not in summary["message"]:
        named = re.search(r"\b([USWRBH])\d* \(", summary["message"])
        if named is None or named.group(1) not in final_families:
            misnamed = 1
            problems.append(f"message {summary['message']!r} vs violated {final_families}")
    rise = 0.0
    if scenario.two_step in ("exact", "latched"):
        L, phase = result.lyapunov, result.phase
        keep = slice(None, -1) if violated else slice(None)  # the last sample is outside D
        L, phase = L[keep], phase[keep]
        same = phase[1:] == phase[:-1]
        if same.any():
            rise = float(max(0.0, np.diff(L)[same].max()) / max(1.0, abs(L[0])))
        if rise > LYAPUNOV_RISE_TOLERANCE:
            problems.append(f"L rose by {rise:.3g} (relative) within a phase")
    return {
        "non_finite": int(bool(non_finite) and not violated),
        "clearance_mismatch": mismatches,
        "undetected": undetected,
        "misnamed": misnamed,
        "lyapunov_rise": rise,
        "problems": problems,
    }


# ---- the tests --------------------------------------------------------------------------


def _run_random(data, mode):
    from lbcs_drake.run.simulate import simulate

    scenario = random_scenario(HypothesisDraws(data), mode, duration=5.0)
    assume(scenario is not None)
    result = simulate(scenario, "random", crosscheck=False)
    report = check_run(result)
    assert report["problems"] == [], report["problems"]
    assert result.outcome in ("time_limit", "converged", "stalled", "constraint_violated")


_RUNS = settings(
    max_examples=15,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)


@pytest.mark.parametrize("mode", config.TWO_STEP_MODES)
@_RUNS
@given(data=st.data())
def test_random_scenarios_never_hide_a_collision(mode, data):
    _run_random(data, mode)


def test_the_checks_catch_a_penetration():
    """The checks themselves: a run faked to end in a rod, or with L rising, is caught."""
    from lbcs_drake.run.simulate import simulate

    scenario = config.load_scenario(text="{simulation: {duration: 0.2}}")
    result = simulate(scenario, "faked", crosscheck=False)
    result.state = result.state.copy()
    result.state[-1, 0:2] = scenario.rods[0].start[:2]  # the platform's centre on the rod's axis
    report = check_run(result)
    assert report["undetected"] >= 1 and report["clearance_mismatch"] >= 1
    result.lyapunov = result.lyapunov.copy()
    result.lyapunov[-1] = result.lyapunov[-2] + 1e-3 * result.lyapunov[0]
    assert check_run(result)["lyapunov_rise"] > LYAPUNOV_RISE_TOLERANCE


def test_brute_force_clearance_matches_a_closed_form():
    """A sphere straight ahead of the front face: distance − radius in closed form."""
    scenario = config.Scenario(spheres=[config.Sphere(center=[10.0, 0.0, 0.5], radius=1.0)])
    robot = RobotGeometry.from_config(scenario.robot)
    x = np.zeros(2 * robot.n + 7)
    x[6:8] = [math.pi / 2, 0.5]  # the arm up, away from the sphere
    clearance, bound = brute_force_clearance(x, scenario, robot)
    expected = 10.0 - robot.half_length - 1.0
    assert expected <= clearance[0] <= expected + bound


# ---- the loader, fuzzed -----------------------------------------------------------------

_VALID = """\
s:
  robot: {link_lengths: [6.0, 6.0], base_height: 1.0}
  start: {position: [-15.0, 10.0], link_angles_deg: [90.0, -45.0]}
  goal: {pseudo_target: [10.0, -10.0], end_effector_target: [15.0, -10.0, 8.8]}
  two_step: latched
  rods: [{start: [0.0, 3.0, 0.0], end: [0.0, 3.0, 4.0], radius: 2.0}]
  simulation: {duration: 5.0, simulator_config: {integration_scheme: runge_kutta3}}
"""

_YAML_PIECES = list(":{}[],-#&*!|>'\"%@`?\n\t ") + [
    "s:", "robot:", "link_lengths:", "1.0", "-1", ".nan", ".inf", "1e999", "null", "~", "true",
    "<<: *a", "&a", "!!binary", "!!python/object", "10" * 30, "\u00e9", "\x00", "---", "...",
]


def _assert_one_line_or_loads(path, name="s", text=None):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", config.ScenarioWarning)
            scenario = config.load_scenario(path, name, text)
    except config.ScenarioError as error:
        message = str(error)
        assert message.startswith(f"{path}: ") and "\n" not in message, message
    else:
        assert isinstance(scenario, config.Scenario)


_FUZZ = settings(max_examples=150, deadline=None, derandomize=True)


@_FUZZ
@given(edits=st.lists(st.tuples(st.integers(0, len(_VALID)), st.integers(0, 4),
                                st.sampled_from(_YAML_PIECES)), min_size=1, max_size=4))
def test_a_mutated_file_loads_or_gives_the_one_line_error(tmp_path_factory, edits):
    text = _VALID
    for position, deleted, piece in edits:
        text = text[:position] + piece + text[position + deleted:]
    path = tmp_path_factory.mktemp("fuzz") / "s.yaml"
    path.write_text(text, encoding="utf-8")
    _assert_one_line_or_loads(path)


_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8),
    st.sampled_from(config.TWO_STEP_MODES),
)
_NODES = st.recursive(_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8)
_PATHS = st.sampled_from([
    ("robot",), ("robot", "link_lengths"), ("robot", "base_height"), ("start", "position"),
    ("start", "link_angles_deg"), ("goal",), ("goal", "end_effector_target"), ("two_step",),
    ("spheres",), ("rods",), ("simulation", "simulator_config"), ("simulation", "duration"),
    ("gains", "convergence"), ("workspace", "bound_all_corners"), ("limits",),
])


@_FUZZ
@given(path=_PATHS, value=_NODES)
def test_any_value_at_any_key_loads_or_gives_the_one_line_error(tmp_path_factory, path, value):
    data = yaml.safe_load(_VALID)
    node = data["s"]
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    file = tmp_path_factory.mktemp("fuzz") / "s.yaml"
    file.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
    _assert_one_line_or_loads(file)


@_FUZZ
@given(pieces=st.lists(st.sampled_from(_YAML_PIECES), max_size=12))
def test_a_fuzzed_text_override_loads_or_gives_the_one_line_error(tmp_path_factory, pieces):
    path = tmp_path_factory.mktemp("fuzz") / "s.yaml"
    path.write_text(_VALID, encoding="utf-8")
    _assert_one_line_or_loads(path, "s", "".join(pieces))
