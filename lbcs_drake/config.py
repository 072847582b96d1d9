"""A scenario as dataclasses, loaded strictly from and saved to Drake YAML (section 7).

A scenario file maps names to scenarios (see ``scenarios/paper.yaml``). A file may leave
keys out (the dataclass defaults fill them) but may not add unknown ones. Every problem is
reported as a one-line :class:`ScenarioError` naming the file, the scenario and the field.
Angles are degrees in files and radians inside the controller; lengths are feet.
"""

import copy
import copyreg
import dataclasses
import functools
import math
import re
import typing
import warnings
from collections.abc import Callable, Iterator
from dataclasses import field
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_data, yaml_load_typed
from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

from lbcs_drake.model.route import PLANNERS as ROUTE_PLANNERS  # ERRATA E23, E26

TWO_STEP_MODES = ("exact", "gain_scheduled", "latched")  # ERRATA E11
ESCAPE_MODES = ("none", "landmark")  # ERRATA E16
ROUTE_MODES = ("none", "plan")  # ERRATA E23
DEFAULT_SCENARIO_FILE = Path(__file__).resolve().parent.parent / "scenarios" / "paper.yaml"
DEFAULT_SCENARIO_NAME = "scenario1"


class ScenarioError(ValueError):
    """A scenario file or scenario that cannot be used; the message is one line."""


class ScenarioWarning(UserWarning):
    """A scenario that can run but probably not succeed; the message is one line."""


class EnergeticStartWarning(ScenarioWarning):
    """A start whose L(0) takes long to shed at the speed limits (ERRATA E19): the run can
    succeed, slowly. Random fields do not reject it (``random_workspace.is_feasible``)."""


class IgnoredOptionWarning(ScenarioWarning):
    """An option the run will not act on (a team's escape, say): said once at the load, and
    not a reason for a random field to reject its obstacles (``fields.is_feasible``)."""


@dataclasses.dataclass
class Robot:
    axle_distance: float = 5.0  # ℓ0, distance between the axles [ft]
    axle_length: float = 4.3  # w, length of each axle [ft]
    safety_margin: float = 1.0  # ε, clearance around the platform [ft]
    base_height: float = 1.0  # a, height of the arm's anchor point [ft]
    link_lengths: list[float] = field(default_factory=lambda: [6.0, 6.0])  # ℓ1..ℓn [ft]


@dataclasses.dataclass
class Limits:
    max_speed: float = 5.0  # v_max, platform speed bound [ft/s]
    max_steering_angle_deg: float = 70.0  # φ_max, steering angle bound [deg]
    max_joint_speed: float = 1.0  # u_max, base and link rate bound [rad/s]


@dataclasses.dataclass
class Start:
    position: list[float] = field(default_factory=lambda: [-15.0, 10.0])  # (x0, y0) [ft]
    heading_deg: float = 0.0  # ϑ(0), platform heading [deg]
    base_angle_deg: float = 0.0  # θ0(0), base yaw relative to the platform [deg]
    link_angles_deg: list[float] = field(default_factory=lambda: [90.0, -45.0])  # θi(0) [deg]


@dataclasses.dataclass
class Goal:
    """The goal. A file may say ``pseudo_target: auto``: the loader then chooses e0 near ea
    (:func:`lbcs_drake.model.goal.choose_pseudo_target`), writes it here and sets
    ``pseudo_target_auto``, so a saved scenario shows the point it ran with."""

    pseudo_target: list[float] = field(default_factory=lambda: [10.0, -10.0])  # e0 [ft]
    end_effector_target: list[float] = field(default_factory=lambda: [15.0, -10.0, 8.8])  # ea [ft]
    switch_distance: float = 1.0  # c, two-step switch radius around e0 [ft]
    # true: e0 was chosen by the loader from `pseudo_target: auto`; left out (null) otherwise,
    # so a scenario that gives its e0 is written as before [-]
    pseudo_target_auto: typing.Optional[bool] = None  # noqa: UP045 (Drake's YAML reads Optional)


@dataclasses.dataclass
class Workspace:
    half_length: float = 20.0  # η1, |z1| ≤ η1 [ft]
    half_width: float = 20.0  # η2, |z2| ≤ η2 [ft]
    height: float = 10.0  # η3, 0 ≤ z3 ≤ η3 [ft]
    bound_all_corners: bool = False  # also bound the left-hand corners (ERRATA E5) [-]


@dataclasses.dataclass
class Sphere:
    """A spherical obstacle (definition 5.1). A list element: a file gives every field."""

    center: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # [ft]
    radius: float = 1.0  # [ft]


@dataclasses.dataclass
class Rod:
    """A rod obstacle (definition 5.2). A list element: a file gives every field."""

    start: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # end point [ft]
    end: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])  # end point [ft]
    radius: float = 1.0  # half the cross-sectional diameter (ERRATA E8) [ft]


@dataclasses.dataclass
class Gains:
    """One value per family applies to every index (ERRATA E4)."""

    convergence: float = 10.0  # δ [-]
    angle_restoring: float = 5.0  # κ [-]
    velocity_limits: float = 0.01  # α [-]
    joint_limits: float = 0.01  # β [-]
    sphere_avoidance: float = 0.5  # ζ [-]
    rod_avoidance: float = 0.5  # ξ [-]
    arm_workspace: float = 0.1  # ς [-]
    platform_workspace: float = 0.1  # μ [-]
    end_effector_attraction: float = 0.1  # h, phase-2 weight of `latched` (ERRATA E11) [-]


def _default_simulator_config() -> SimulatorConfig:
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-6)


def _simulator_config_from_yaml(text: str) -> SimulatorConfig:
    return yaml_load_typed(schema=SimulatorConfig, data=text)


# SimulatorConfig has no pickling of its own; with this a Scenario (and a SimulationResult)
# can be sent to another process, as the figures' worker is (plotting.FigureWorker).
copyreg.pickle(SimulatorConfig, lambda c: (_simulator_config_from_yaml, (yaml_dump_typed(c),)))


@dataclasses.dataclass
class Simulation:
    duration: float = 500.0  # longest simulated time [s]
    convergence_tolerance: float = 0.1  # distance counted as arrived [ft]
    stall_time: float = 20.0  # time at rest away from the goal that is a stall (E12) [s]
    log_period: float = 0.1  # sampling period of the logs [s]
    # ratio r of the barrier ratchet: a step is cut where the smallest bounded avoidance
    # function of a family falls to r times its last mark; 0: off (ERRATA E13) [-]
    barrier_ratchet: float = 0.0
    # the smallest step simulate() lets the error-controlled integrator take where no barrier
    # can be reached within it (a kink of the minimum distance, ERRATA E7); 0: none [s]
    minimum_step_size: float = 0.0
    # simulate() rejects a step that ends outside D across a barrier L bounds and redoes it
    # from the step's start with a shorter maximum step (ERRATA E21); false: the run ends
    # constraint_violated at such a step
    reject_crossing_steps: bool = False
    simulator_config: SimulatorConfig = field(default_factory=_default_simulator_config)

    def __eq__(self, other):
        # SimulatorConfig has no __eq__ of its own (it compares by identity).
        if not isinstance(other, Simulation):
            return NotImplemented
        return list(_leaves(self)) == list(_leaves(other))


CONTROLLERS = ("lbcs", "cbf_qp")  # the `controller` key
CBF_QP_SOLVERS = ("dense", "clarabel", "osqp")  # lbcs_drake.model.qp; the others bundled with pydrake


@dataclasses.dataclass
class CbfQpGains:
    """The CBF-QP baseline (``controller: cbf_qp``, lbcs_drake.systems.cbf_qp): nominal law and filter."""

    platform_gain: float = 1.0  # k_p, centre velocity asked per ft from e0 [1/s]
    speed_gain: float = 2.0  # k_v, ρ1, ρ2 per unit of speed and turn-rate error [1/s]
    arm_gain: float = 1.0  # k_a, joint rate per rad from θ(0); end-effector speed per ft [1/s]
    joint_speed_gain: float = 4.0  # k_ω, σi per rad/s of joint-rate error [1/s]
    damping: float = 0.5  # λ of the damped least squares on the arm's Jacobian [ft]
    cruise_fraction: float = 0.8  # the nominal law's speed caps, a fraction of the limits [-]
    end_effector_speed: float = 2.0  # cap of the end-effector speed asked in phase 2 [ft/s]
    alpha1: float = 0.5  # first class-K gain of the HOCBFs [1/s]
    alpha2: float = 1.0  # second class-K gain of the HOCBFs [1/s]
    alpha_speed: float = 2.0  # gain of the first-order speed barriers [1/s]
    safety_margin: float = 0.1  # added to every obstacle radius, taken off every wall [ft]
    joint_margin_deg: float = 1.0  # taken off every joint-angle limit [deg]
    limit_fraction: float = 0.98  # speed barriers at this fraction of v_max, ϖ_max, u_max [-]
    weight_speed: float = 10.0  # QP weight of (ρ1 − ρ1_nom)² [-]
    weight_turn: float = 0.1  # QP weight of (ρ2 − ρ2_nom)² [-]
    weight_joint: float = 1.0  # QP weight of each (σi − σi_nom)² [-]
    max_platform_acceleration: float = 0.0  # |ρ1| bound in the QP; 0: none [ft/s²]
    max_angular_acceleration: float = 0.0  # |ρ2|, |σi| bound in the QP; 0: none [rad/s²]
    brake_gain: float = 2.0  # the fallback u = −k ν (brake), when the QP fails [1/s]
    solver: str = "dense"  # one of CBF_QP_SOLVERS


@dataclasses.dataclass
class Escape:
    """The hybrid escape from nonholonomic stalls of law (13) (ERRATA E16).

    With ``mode: landmark`` the controller watches its own progress every ``check_period``;
    when L has fallen by less than 0.1 % for ``stall_time`` at rest and the stall is
    nonholonomic (not a critical point of L, unless ``critical_points``), it drives, by the
    same LbCS, to a landmark beside the platform where L is lower, and returns to the
    pseudo-target when L has fallen below its value at the stall, at the landmark, or after
    ``max_duration``. Near the goal, where no pose has a lower L, it parks: backs up to a
    point behind the pseudo-target on the heading line and comes in straight
    (lbcs_drake.model.escape).
    """

    mode: str = "none"  # none | landmark (ESCAPE_MODES); none: law (13) alone [-]
    stall_time: float = 5.0  # no 0.1 % fall of L for this long at rest starts an escape [s]
    check_period: float = 0.5  # period of the controller's progress check [s]
    distance: float = 4.0  # landmark ring radius: candidates at 1, 1.5 and 2 times it [ft]
    margin: float = 0.5  # clearance of a landmark pose from every barrier [ft]
    arrival_radius: float = 0.5  # within this of the landmark an escape ends [ft]
    max_duration: float = 20.0  # the longest escape [s]
    max_escapes: int = 5  # escapes per run at most (finite switching) [-]
    #: a parking landmark keeps ``margin`` from every barrier, or as much as the platform
    #: keeps where it stalled if that is less (a niche that never had the margin) [-]
    park_in_niche: bool = False
    #: at most this many escapes in one leg of a route (from a waypoint reached or a new plan
    #: to the next) while the route can still plan again: the next stall gives up, and the
    #: route plans again from there (ERRATA E29); 0: no limit [-]
    max_per_leg: int = 0
    #: a stall at a critical point of L is escaped like a nonholonomic one (a landmark, or
    #: near the goal a parking), not the end of the run (ERRATA E32) [-]
    critical_points: bool = False


@dataclasses.dataclass
class Damping:
    """The damping boost for energetic starts (ERRATA E20).

    Law (13) sheds L at most D_max = δ(v_max² + ϖ_max² + (n+1)u_max²) per second (ERRATA E19),
    so a start next to an obstacle spends L(0)/D_max seconds with its speeds pinned at their
    limits. With ``boost`` > 1 the controller multiplies δ by ``boost`` while L is energetic: it
    enters the boosted mode when L/D_max exceeds ``enter_drain_time`` and leaves it when L/D_max
    falls to ``leave_drain_time``, checked every ``check_period``. L does not depend on δ, so it
    is continuous at these switches, and within each mode dL/dt equals that mode's dissipation.
    """

    boost: float = 1.0  # factor on δ while L is energetic; 1: off, law (13) as printed [-]
    enter_drain_time: float = 10.0  # boost when L / D_max exceeds this [s]
    leave_drain_time: float = 2.0  # back to δ when L / D_max falls to this [s]
    check_period: float = 0.5  # period of the controller's check [s]


@dataclasses.dataclass
class Barriers:
    """Obstacles that act where they are (ERRATA E22).

    With ``range`` R > 0 each body–obstacle term of L (12) is multiplied by a cut-off χ of the
    pair's clearance c: χ = 1 for c ≤ R/2 (the paper's term, unchanged near contact), χ = 0
    for c ≥ R, a C² quintic between. L stays a smooth Lyapunov function on the same domain D,
    law (13) its gradient law, and the compiled kernel skips the obstacles out of range.

    With ``speed_floor`` γ > 0 the barriers of the speed limits (6) no longer fade with G at
    the goal (ERRATA E13, E25): they weigh G + γ, less their value at rest, so a robot that has
    arrived still brakes before its limits while something (its arm, another robot) still
    moves it.
    """

    range: float = 0.0  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    #: the speed barriers' weight never falls below this (ERRATA E25): L gains
    #: γ α Σ (1/U − 1/U(rest)) and law (13)'s denominators read G + γ; 0: the paper's L [-]
    speed_floor: float = 0.0


@dataclasses.dataclass
class Route:
    """A route through free space (ERRATA E23).

    With ``mode: plan`` the run plans the platform's way from its start to the pseudo-target
    through the floor plan's free space (the obstacles' footprints grown by w/2 + ε) before it
    starts, and drives it as a sequence of waypoints: the nominal L's phase-1 target is the
    current waypoint, and the next takes over within ``waypoint_radius`` (a Drake witness
    event). Where there is no way, the run ends at t = 0 as ``unreachable``. When the escape
    gives up, the route is planned again from where the robot stands, ``replans`` times at most.
    """

    mode: str = "none"  # none | plan (ROUTE_MODES); none: the single pseudo-target [-]
    waypoint_radius: float = 2.0  # within this of a waypoint the next one takes over [ft]
    max_leg: float = 8.0  # the longest straight leg between two waypoints [ft]
    resolution: float = 0.25  # the planning grid's cell [ft]
    replans: int = 3  # plans again from where the robot stands, at most this often [-]
    check_period: float = 0.5  # period of the check for an escape that gave up [s]
    #: the next waypoint takes over only once every speed is at most this fraction of its
    #: limit, so a switch does not multiply the energy held in the speed barriers; 1: at once
    switch_speed: float = 1.0
    #: grid: the platform centre's way on the floor plan; poses: a search over the platform's
    #: poses (its length and heading), whose waypoints it turns at where it has room (E26)
    planner: str = "grid"
    #: the planner of the plans made again from where the robot stands when the escape gives
    #: up (grid or poses)
    replanner: str = "grid"
    #: a way that keeps the margin keeps it for the arm's anchor too: no closer to an obstacle
    #: just above the platform (which the floor plan leaves out) than ε (E28)
    anchor_margin: bool = False
    #: a plan made again when the escape gives up is searched and cut into legs of at most
    #: ``max_leg`` even where the way from there is straight, so far from the goal its first
    #: waypoint, not the pseudo-target, sets G (E30)
    replan_legs: bool = False
    #: a plan made again keeps off the waypoints the route stalled on where the search can
    #: (a cost within 2 ft of each), so it does not lead the platform back to them (E31)
    avoid_stalled: bool = False
    #: a plan made again over poses ends at a pose whose centre is within this of the
    #: pseudo-target, not the first plan's 1 ft: near the goal it is a manoeuvre that brings
    #: the platform in, not the pseudo-target alone (E33) [ft]
    replan_goal_tolerance: float = 1.0


#: The presets (``preset: NAME``): the keys each sets, under the scenario's own (a key given
#: explicitly, in the file or in the text override, wins). ``cluttered`` is the configuration
#: for a workspace of many obstacles: a planned route (E23) over the platform's poses, its
#: legs at most 4 ft, its plans made again when the escape gives up over poses too (E26), cut
#: into legs even where the way is straight (E30), kept off the waypoints stalled on (E31)
#: and ending within 0.36 ft of the pseudo-target (E33), its way kept off obstacles just
#: above the platform for the arm's anchor (E28), its waypoints waiting for speeds of at most
#: 0.7 × their limits (E23), obstacles that act near the robot (E22), speed barriers that do
#: not fade (E25), the escape (E16), parking in niches too, at most 3 escapes per leg of the
#: route (E29), critical points of L escaped too (E32), the damping boost (E20), the minimum
#: step (E7), the step rejection (E21) and every platform corner bounded (E5).
PRESETS = {
    "none": {},
    "cluttered": {
        "route": {"mode": "plan", "switch_speed": 0.7, "planner": "poses", "replanner": "poses",
                  "max_leg": 4.0, "anchor_margin": True, "replan_legs": True,
                  "avoid_stalled": True, "replan_goal_tolerance": 0.36},
        "barriers": {"range": 4.0, "speed_floor": 1.0},
        "escape": {"mode": "landmark", "max_escapes": 10, "park_in_niche": True,
                   "max_per_leg": 3, "critical_points": True},
        "damping": {"boost": 10.0},
        "simulation": {"minimum_step_size": 0.001, "reject_crossing_steps": True},
        "workspace": {"bound_all_corners": True},
    },
}


@dataclasses.dataclass
class TeamMember:
    """One robot of a team (``robots:``, ERRATA E24): its own robot, limits, start, goal and
    gains; the workspace, the obstacles and every other section are the scenario's. A file's
    entry gives only the keys that differ: it is merged over the scenario's own sections as a
    text override is (a mapping updates its keys, a list replaces); the loaded entry holds
    every value, so a saved scenario reloads to the same robots."""

    robot: Robot = field(default_factory=Robot)
    limits: Limits = field(default_factory=Limits)
    start: Start = field(default_factory=Start)
    goal: Goal = field(default_factory=Goal)
    gains: Gains = field(default_factory=Gains)


#: The sections a ``robots:`` entry may give (:class:`TeamMember`'s fields).
MEMBER_SECTIONS = ("robot", "limits", "start", "goal", "gains")


@dataclasses.dataclass
class Scenario:
    preset: str = "none"  # one of PRESETS: keys it sets under the scenario's own [-]
    robot: Robot = field(default_factory=Robot)
    limits: Limits = field(default_factory=Limits)
    start: Start = field(default_factory=Start)
    goal: Goal = field(default_factory=Goal)
    two_step: str = "latched"  # one of TWO_STEP_MODES (ERRATA E11)
    workspace: Workspace = field(default_factory=Workspace)
    spheres: list[Sphere] = field(default_factory=list)
    rods: list[Rod] = field(default_factory=list)
    gains: Gains = field(default_factory=Gains)
    simulation: Simulation = field(default_factory=Simulation)
    controller: str = "lbcs"  # one of CONTROLLERS
    cbf_qp: CbfQpGains = field(default_factory=CbfQpGains)  # used with controller: cbf_qp
    escape: Escape = field(default_factory=Escape)
    damping: Damping = field(default_factory=Damping)  # ERRATA E20
    barriers: Barriers = field(default_factory=Barriers)  # ERRATA E22
    route: Route = field(default_factory=Route)  # ERRATA E23
    #: a team (ERRATA E24): one entry per robot, merged over the scenario's own robot, limits,
    #: start, goal and gains; left out (null) or empty: the scenario's one robot, written as
    #: before (no key)
    robots: typing.Optional[list[TeamMember]] = None  # noqa: UP045 (Drake's YAML reads Optional)


def scenario_n(scenario: Scenario) -> int:
    """Returns n, the number of links of the arm."""
    return len(scenario.robot.link_lengths)


def _fields(schema: type) -> dict[str, type]:
    """The field names and types of a dataclass or of a Drake-bound config struct."""
    if dataclasses.is_dataclass(schema):
        return {f.name: f.type for f in dataclasses.fields(schema)}
    return {f.name: f.type for f in schema.__fields__}


def _leaves(obj, path: str = "") -> Iterator[tuple[str, object]]:
    """Yields (dotted.path, value) for every scalar inside ``obj``."""
    if obj is None:  # an optional key left out
        return
    if isinstance(obj, list):
        for i, item in enumerate(obj):
            yield from _leaves(item, f"{path}[{i}]")
    elif isinstance(obj, (bool, int, float, str)):
        yield path, obj
    else:
        for name in _fields(type(obj)):
            yield from _leaves(getattr(obj, name), f"{path}.{name}" if path else name)


def _yaml_problems(node, schema, path: str, complete: bool = False) -> Iterator[tuple[str, str]]:
    """Checks raw YAML data against a schema, naming the dotted path of each problem.

    Drake's own messages name neither the path nor, in a list, the key. List elements are
    built fresh, not merged over defaults, so they must be ``complete``.
    """
    if typing.get_origin(schema) is typing.Union:  # Optional[X]: null, or an X
        if node is not None:
            (inner,) = [a for a in typing.get_args(schema) if a is not type(None)]
            yield from _yaml_problems(node, inner, path, complete)
    elif typing.get_origin(schema) is list:
        if not isinstance(node, list):
            yield path, f"expected a list, got {node!r}"
            return
        for i, item in enumerate(node):
            yield from _yaml_problems(item, typing.get_args(schema)[0], f"{path}[{i}]", True)
    elif schema is float:
        if not _is_number(node):
            yield path, f"expected a number, got {_short(node)}"
    elif schema in (bool, str):
        if not isinstance(node, schema):
            yield path, f"expected a {schema.__name__}, got {node!r}"
    elif schema is int:
        if not isinstance(node, int) or isinstance(node, bool):
            yield path, f"expected an integer, got {_short(node)}"
    elif not isinstance(node, dict):
        yield path, f"expected a mapping, got {node!r}"
    else:
        fields = _fields(schema)
        for key in node:
            if key not in fields:
                known = ", ".join(fields)
                yield f"{path}.{key}" if path else str(key), f"unknown key (known: {known})"
        missing = [key for key in fields if key not in node]
        if complete and missing:
            yield path, f"missing {', '.join(missing)} (a list element must be given in full)"
        for key, sub_schema in fields.items():
            if key in node:
                yield from _yaml_problems(node[key], sub_schema, f"{path}.{key}" if path else key)


def _short(node, width: int = 40) -> str:
    text = repr(node)
    return text if len(text) <= width else text[: width - 1] + "…"


def _is_number(node) -> bool:
    """Whether Drake reads ``node`` as a float (YAML 1.1 reads `1e-6` as a string)."""
    if isinstance(node, str):
        try:
            return float(node) is not None
        except ValueError:
            return False
    if isinstance(node, int) and not isinstance(node, bool):
        try:
            return math.isfinite(node)
        except OverflowError:  # an integer too large for a float
            return False
    return isinstance(node, float)


def _duplicated_key(node) -> str | None:
    """The first key given twice in one mapping of a composed YAML node tree, if any."""
    if isinstance(node, yaml.MappingNode):
        keys = [key.value for key, _ in node.value if isinstance(key, yaml.ScalarNode)]
        if dup := next((key for key in keys if keys.count(key) > 1), None):
            return dup
        children = [value for _, value in node.value]
    else:
        children = node.value if isinstance(node, yaml.SequenceNode) else []
    return next((dup for child in children if (dup := _duplicated_key(child))), None)


def _depth(node, limit: int = 64) -> None:
    """Raises RecursionError for data nested deeper than ``limit`` (e.g. a recursive alias)."""
    if limit == 0:
        raise RecursionError
    children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
    for child in children:
        _depth(child, limit - 1)


#: PyYAML's loader in C (libyaml) where it is built, about ten times the pure-Python one's speed
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _DataLoader(_SAFE_LOADER):
    """Drake's ``yaml_load_data`` on :data:`_SAFE_LOADER`: a tagged mapping (a variant) gets
    its tag as the extra key ``_tag``."""


def _construct_variant(loader, tag, node):
    result = loader.construct_mapping(node)
    result.update({"_tag": tag})
    return result


_DataLoader.add_multi_constructor("", _construct_variant)


def _parse(text: str, where: str) -> dict:
    """Parses YAML text to a mapping; raises ScenarioError on syntax, duplicates, non-mapping."""
    try:
        try:  # libyaml first; its error messages are terser, so an error is parsed again
            node = yaml.compose(text, Loader=_SAFE_LOADER)
            data = yaml.load(text, Loader=_DataLoader)  # as yaml_load_data(text, private=True)
        except yaml.YAMLError:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
            data = yaml_load_data(text, private=True)
        # PyYAML silently keeps the last of a duplicated key; refuse it instead.
        if dup := _duplicated_key(node):
            raise ScenarioError(f"{where}: duplicated key {dup!r}")
        _depth(data)
    except RecursionError:
        raise ScenarioError(f"{where}: YAML nested too deeply (or a recursive alias)") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(e, "problem", None) or str(e)
        raise ScenarioError(f"{where}: YAML syntax error{at}: {' '.join(problem.split())}")
    if not isinstance(data, dict):
        got = "an empty document" if data is None else type(data).__name__
        raise ScenarioError(f"{where}: expected a mapping, got {got}")
    return data


def merge_mappings(base: dict, over: dict) -> dict:
    """``over`` merged over ``base`` as a text override is: a mapping updates recursively, a
    list or a value replaces."""
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            value = merge_mappings(merged[key], value)
        merged[key] = value
    return merged


def _expand_preset(where: str, raw: dict) -> dict | None:
    """``raw`` with its preset's keys under its own, or None without a preset key."""
    if "preset" not in raw:
        return None
    name = raw["preset"]
    if not isinstance(name, str) or name not in PRESETS:
        raise ScenarioError(f"{where}: preset: must be one of {', '.join(PRESETS)}, got {name!r}")
    return merge_mappings(PRESETS[name], raw)


#: What ``goal: {pseudo_target: auto}`` asks for.
AUTO = "auto"


def _auto_goal(raw: dict) -> dict | None:
    """``raw`` with ``goal.pseudo_target: auto`` replaced by a point still to choose (NaN) and
    ``pseudo_target_auto: true``, or None when the goal does not say ``auto``."""
    goal = raw.get("goal")
    if not isinstance(goal, dict) or goal.get("pseudo_target") != AUTO:
        return None
    return {**raw, "goal": {**goal, "pseudo_target": [math.nan, math.nan],
                            "pseudo_target_auto": True}}


def _gives_pseudo_target(raw: dict) -> bool:
    """Whether ``raw`` gives e0 as a point and says nothing of ``pseudo_target_auto``."""
    goal = raw.get("goal")
    return (isinstance(goal, dict) and isinstance(goal.get("pseudo_target"), list)
            and "pseudo_target_auto" not in goal)


def _typed(where: str, raw: dict, **kwargs) -> Scenario:
    """Checks ``raw`` against the schema, then loads it with Drake's strict loader; a
    ``preset`` is expanded first (:data:`PRESETS`), and ``goal: {pseudo_target: auto}``
    leaves e0 to choose (:func:`choose_pseudo_target`)."""
    expanded = _expand_preset(where, raw)
    raw = raw if expanded is None else expanded
    auto = _auto_goal(raw)
    raw = raw if auto is None else auto
    entries = None
    if "robots" in raw:  # merged below, over the scenario's own sections
        entries = raw["robots"]
        raw = {key: value for key, value in raw.items() if key != "robots"}
    if expanded is not None or auto is not None or entries is not None:
        kwargs.pop("filename", None)
        kwargs.pop("child_name", None)
        kwargs["data"] = yaml.dump(raw, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper),
                                   default_flow_style=True, width=1 << 30)
    for path, problem in _yaml_problems(raw, Scenario, ""):
        raise ScenarioError(f"{where}: {path}: {problem}")
    scenario = _load_typed(where, **kwargs)
    if _gives_pseudo_target(raw):  # a point given over an `auto` of the defaults is a point
        scenario.goal.pseudo_target_auto = None
    if entries is not None:
        scenario.robots = _members(where, entries, scenario)
    return scenario


def _members(where: str, entries, scenario: Scenario) -> list[TeamMember]:
    """The ``robots:`` entries, each merged over the scenario's own sections."""
    if not isinstance(entries, list):
        raise ScenarioError(f"{where}: robots: expected a list of mappings, got {_short(entries)}")
    members = []
    for i, entry in enumerate(entries):
        at = f"robots[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{where}: {at}: expected a mapping, got {_short(entry)}")
        goal = entry.get("goal")
        if isinstance(goal, dict) and goal.get("pseudo_target") == AUTO:
            raise ScenarioError(f"{where}: {at}.goal.pseudo_target: 'auto' chooses one "
                                f"robot's e0; a team's robot gives its point")
        for path, problem in _yaml_problems(entry, TeamMember, at):
            raise ScenarioError(f"{where}: {path}: {problem}")
        base = TeamMember(**{name: copy.deepcopy(getattr(scenario, name))
                             for name in MEMBER_SECTIONS})
        text = yaml.dump(entry, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper),
                         default_flow_style=True, width=1 << 30)
        try:
            member = yaml_load_typed(schema=TeamMember, data=text, defaults=base,
                                     allow_yaml_with_no_schema=False,
                                     allow_schema_with_no_yaml=True, retain_map_defaults=True)
        except (RuntimeError, ValueError, TypeError, KeyError, AssertionError,
                OverflowError) as e:
            raise ScenarioError(f"{where}: {at}: {' '.join(str(e).split())}") from None
        if _gives_pseudo_target(entry):
            member.goal.pseudo_target_auto = None
        members.append(member)
    return members


def with_robots(scenario: Scenario, entries: list[dict], where: str = "robots") -> Scenario:
    """``scenario`` with its ``robots:`` set from entries as a file gives them (mappings
    merged over the scenario's own robot, limits, start, goal and gains), not validated."""
    return dataclasses.replace(scenario, robots=_members(where, entries, scenario))


def robot_scenario(scenario: Scenario, k: int) -> Scenario:
    """Robot k of a team alone: the scenario with entry k's robot, limits, start, goal and
    gains and no ``robots``; of a scenario without ``robots``, k = 0 is the scenario itself.

    Raises:
        IndexError: for a k that is not one of the team's robots.
    """
    if not scenario.robots:
        if k != 0:
            raise IndexError(f"a scenario without robots has robot 0 only, got {k}")
        return scenario if scenario.robots is None else dataclasses.replace(scenario, robots=None)
    member = scenario.robots[k]
    return dataclasses.replace(scenario, robots=None, **{
        name: getattr(member, name) for name in MEMBER_SECTIONS})


def robot_scenarios(scenario: Scenario) -> list[Scenario]:
    """Every robot of the scenario alone (:func:`robot_scenario`), in order: one for a
    scenario without ``robots``."""
    return [robot_scenario(scenario, k) for k in range(max(1, len(scenario.robots or ())))]


class TeamProblem(typing.NamedTuple):
    """One robot of a team, as the team's law reads it."""

    params: object  # model.potentials.LbcsParameters
    initial_state: object  # x(0), (2n+7,): the start pose at rest


def team_problems(scenario: Scenario) -> list[TeamProblem]:
    """Each robot's parameters and initial state, in the team's order (one for a scenario
    without ``robots``: that of the scenario's own robot)."""
    from lbcs_drake.model.potentials import LbcsParameters  # lazily: it needs NumPy

    problems = []
    for single in robot_scenarios(scenario):
        params = LbcsParameters.from_scenario(single)
        problems.append(TeamProblem(params, params.initial_state(single)))
    return problems


def _load_typed(where: str, **kwargs) -> Scenario:
    try:
        return yaml_load_typed(
            schema=Scenario,
            allow_yaml_with_no_schema=False,  # an unknown key is an error
            allow_schema_with_no_yaml=True,  # a missing key keeps its default
            retain_map_defaults=True,  # (no mapping fields yet) merge, do not replace
            **kwargs,
        )
    except (RuntimeError, ValueError, TypeError, KeyError, AssertionError, OverflowError) as e:
        raise ScenarioError(f"{where}: {' '.join(str(e).split())}") from None


def _has_tag(node) -> bool:
    if isinstance(node, dict):
        return "_tag" in node or any(_has_tag(v) for v in node.values())
    return isinstance(node, list) and any(_has_tag(v) for v in node)


def _typed_scenario(where: str, raw: dict, path, name: str) -> Scenario:
    """:func:`_typed` of one scenario of a file: from its parsed mapping, written back as
    YAML by libyaml, rather than by Drake's loader parsing the whole file again (in Python);
    a file with tagged (variant) mappings is read by Drake's loader itself."""
    if _SAFE_LOADER is yaml.SafeLoader or _has_tag(raw):
        return _typed(where, raw, filename=str(path), child_name=name)
    text = yaml.dump(raw, Dumper=yaml.CSafeDumper, default_flow_style=True, width=1 << 30)
    return _typed(where, raw, data=text)


def _read(path) -> dict:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    # Like Drake, ignore top-level names starting with "_" (templates for YAML anchors).
    data = {k: v for k, v in _parse(text, str(path)).items() if not str(k).startswith("_")}
    for name, raw in data.items():
        if not isinstance(raw, dict):
            raise ScenarioError(f"{path}: scenario {name!r}: expected a mapping, got {raw!r}")
    return data


def load_scenarios(path) -> dict[str, Scenario]:
    """Loads and validates every scenario of a file.

    Args:
        path: a YAML file mapping scenario names to scenarios.

    Returns:
        The scenarios by name, in file order.

    Raises:
        ScenarioError: for any problem, naming the file, the scenario and the field.
    """
    scenarios = {}
    for name, raw in _read(path).items():
        where = f"{path}: scenario '{name}'"
        scenarios[name] = choose_pseudo_target(_typed_scenario(where, raw, path, name))
        validate(scenarios[name], where)
    return scenarios


def load_scenario(path=None, name: str | None = None, text: str | None = None) -> Scenario:
    """Loads one scenario, optionally overridden by YAML text, and validates it.

    Args:
        path: the scenario file; default DEFAULT_SCENARIO_FILE.
        name: the scenario's name in the file; default DEFAULT_SCENARIO_NAME.
        text: YAML merged over the scenario, e.g. ``'{simulation: {duration: 50}}'``: a given
            mapping updates only its keys (recursively); a given list replaces the list.

    Returns:
        The scenario.

    Raises:
        ScenarioError: for any problem, naming the file, the scenario and the field.
    """
    path = DEFAULT_SCENARIO_FILE if path is None else path
    name = DEFAULT_SCENARIO_NAME if name is None else name
    data = _read(path)
    if name not in data:
        available = ", ".join(map(str, data)) or "none"
        raise ScenarioError(f"{path}: no scenario {name!r} (available: {available})")
    where = f"{path}: scenario '{name}'"
    scenario = _typed_scenario(where, data[name], path, name)
    if text is not None and text.strip():
        text_where = f"{where}: text override"
        scenario = _typed(text_where, _parse(text, text_where), data=text, defaults=scenario)
    scenario = choose_pseudo_target(scenario)
    validate(scenario, where)
    return scenario


def choose_pseudo_target(scenario: Scenario) -> Scenario:
    """The scenario with the pseudo-target of ``goal: {pseudo_target: auto}`` chosen
    (:func:`lbcs_drake.model.goal.choose_pseudo_target`, deterministic), or as it is when its
    e0 is given (or was chosen already). When no candidate keeps the margin, e0 is the least
    bad one and the run ends ``unreachable`` at t = 0 with the reason (the resolved problem's).

    Args:
        scenario: a scenario as loaded.

    Returns:
        A scenario whose ``goal.pseudo_target`` is a point.
    """
    goal = scenario.goal
    if not goal.pseudo_target_auto or all(map(math.isfinite, goal.pseudo_target)):
        return scenario
    point = [float(v) for v in goal.end_effector_target[:2]]  # a stand-in for the checks
    stand_in = dataclasses.replace(scenario, goal=dataclasses.replace(goal, pseudo_target=point))
    if any(next(check(stand_in), None) for check in (_check_sizes, _check_numbers)):
        return stand_in  # validate names the problem
    from lbcs_drake.model import goal as goal_pose  # lazily: it needs the potentials
    from lbcs_drake.model.potentials import LbcsParameters

    choice = goal_pose.choose_pseudo_target(
        LbcsParameters.from_scenario(scenario), scenario.start.position,
        scenario.simulation.convergence_tolerance)
    return dataclasses.replace(
        scenario, goal=dataclasses.replace(goal, pseudo_target=list(choice.chosen)))


def save_scenario(scenario: Scenario, path, name: str) -> None:
    """Writes ``{name: scenario}`` to ``path``, every field written out.

    Args:
        scenario: the scenario to save.
        path: the YAML file to (over)write.
        name: the scenario's name in the file.
    """
    yaml_dump_typed(scenario, filename=str(path), schema=Scenario, child_name=name)


_Check = Callable[[Scenario], Iterator[tuple[str, str]]]  # yields (dotted.field, problem)
_POSITIVE = (
    "robot.",
    "limits.",
    "gains.",
    "workspace.",
    "goal.switch_distance",
    "spheres.radius",
    "rods.radius",
    "simulation.duration",
    "simulation.convergence_tolerance",
    "simulation.stall_time",
    "simulation.log_period",
    "simulation.simulator_config.accuracy",
    "simulation.simulator_config.max_step_size",
    "escape.",
    "damping.",
    "route.waypoint_radius",
    "route.max_leg",
    "route.resolution",
    "route.check_period",
    "route.replan_goal_tolerance",
)


def _unindexed(path: str) -> str:
    return re.sub(r"\[\d+\]", "", path)  # rods[2].radius -> rods.radius


def _check_sizes(s: Scenario) -> Iterator[tuple[str, str]]:
    n = scenario_n(s)
    if n < 1:
        yield "robot.link_lengths", "must have at least 1 entry, got 0"
    sizes = [
        ("start.link_angles_deg", s.start.link_angles_deg, n),
        ("start.position", s.start.position, 2),
        ("goal.pseudo_target", s.goal.pseudo_target, 2),
        ("goal.end_effector_target", s.goal.end_effector_target, 3),
    ]
    sizes += [(f"spheres[{i}].center", o.center, 3) for i, o in enumerate(s.spheres)]
    sizes += [(f"rods[{i}].start", o.start, 3) for i, o in enumerate(s.rods)]
    sizes += [(f"rods[{i}].end", o.end, 3) for i, o in enumerate(s.rods)]
    for path, value, size in sizes:
        if len(value) != size:
            yield path, f"must have {size} entries, got {len(value)}"


def _check_numbers(s: Scenario) -> Iterator[tuple[str, str]]:
    for path, value in _leaves(s):
        if isinstance(value, float) and not math.isfinite(value):
            yield path, f"must be finite, got {value}"
        elif isinstance(value, float) and value <= 0 and _unindexed(path).startswith(_POSITIVE):
            yield path, f"must be positive, got {value}"
    if not (steering := s.limits.max_steering_angle_deg) < 90.0:
        yield "limits.max_steering_angle_deg", f"must be in (0, 90), got {steering}"
    if (minimum := s.simulation.minimum_step_size) < 0.0:
        yield "simulation.minimum_step_size", f"must be at least 0 (0: none), got {minimum}"
    if not 0.0 <= (ratchet := s.simulation.barrier_ratchet) < 1.0:
        yield "simulation.barrier_ratchet", f"must be in [0, 1), got {ratchet}"
    if (cut := s.barriers.range) < 0.0:
        yield "barriers.range", f"must be at least 0 (0: none, the paper's L), got {cut}"
    if (floor := s.barriers.speed_floor) < 0.0:
        yield "barriers.speed_floor", f"must be at least 0 (0: none, the paper's L), got {floor}"
    if not 0.0 < (fraction := s.route.switch_speed) <= 1.0:
        yield "route.switch_speed", f"must be in (0, 1] (1: at once), got {fraction}"
    if s.route.replans < 0:
        yield "route.replans", f"must be at least 0, got {s.route.replans}"
    if s.escape.max_escapes < 1:
        yield "escape.max_escapes", f"must be positive, got {s.escape.max_escapes}"
    if s.escape.max_per_leg < 0:
        yield "escape.max_per_leg", f"must be at least 0 (0: no limit), got {s.escape.max_per_leg}"
    if s.damping.boost < 1.0:
        yield "damping.boost", f"must be at least 1 (1: off), got {s.damping.boost}"
    if not s.damping.leave_drain_time < s.damping.enter_drain_time:
        enter, leave = s.damping.enter_drain_time, s.damping.leave_drain_time
        yield "damping.leave_drain_time", f"must be below enter_drain_time = {enter}, got {leave}"


def _check_choices(s: Scenario) -> Iterator[tuple[str, str]]:
    if s.two_step not in TWO_STEP_MODES:
        yield "two_step", f"must be one of {', '.join(TWO_STEP_MODES)}, got {s.two_step!r}"
    if s.route.mode not in ROUTE_MODES:
        yield "route.mode", f"must be one of {', '.join(ROUTE_MODES)}, got {s.route.mode!r}"
    for key in ("planner", "replanner"):
        if (planner := getattr(s.route, key)) not in ROUTE_PLANNERS:
            yield f"route.{key}", f"must be one of {', '.join(ROUTE_PLANNERS)}, got {planner!r}"
    if s.escape.mode not in ESCAPE_MODES:
        yield "escape.mode", f"must be one of {', '.join(ESCAPE_MODES)}, got {s.escape.mode!r}"
    scheme, schemes = s.simulation.simulator_config.integration_scheme, GetIntegrationSchemes()
    if scheme not in schemes:
        choices = ", ".join(schemes)
        yield (
            "simulation.simulator_config.integration_scheme",
            f"must be one of {choices}, got {scheme!r}",
        )
    for i, rod in enumerate(s.rods):
        if list(rod.start) == list(rod.end):
            yield f"rods[{i}]", f"start and end coincide at {rod.start}"


def _check_start(s: Scenario) -> Iterator[tuple[str, str]]:
    """x(0) in the domain D of section 6.1 (lbcs_drake.model.validation)."""
    from lbcs_drake.model import validation  # lazily: it needs the potentials, which need NumPy

    yield from validation.start_problems(s)


def _check_goal(s: Scenario) -> Iterator[tuple[str, str]]:
    """A reachable goal: workspace, a + Σℓ, 𝒩 (definition 4.1), obstacles (validation)."""
    from lbcs_drake.model import validation

    for path, problem in validation.goal_problems(s):
        if not (s.goal.pseudo_target_auto and path == "goal.pseudo_target"):
            yield path, problem  # a chosen e0 has none; one chosen in vain ends unreachable


def _warn_reach(s: Scenario) -> Iterator[tuple[str, str]]:
    """A pose at the goal inside D (lbcs_drake.model.validation): a warning when none is found,
    or when the arm misses the target by more than the convergence tolerance (ERRATA E15)."""
    from lbcs_drake.model import validation

    yield from validation.reach_problems(s)


def _warn_energy(s: Scenario) -> Iterator[tuple[str, str]]:
    """A start whose L(0) takes long to shed at the speed limits (ERRATA E19, validation)."""
    from lbcs_drake.model import validation

    yield from validation.energy_problems(s)


_warn_energy.category = EnergeticStartWarning


def _changed(s: Scenario, paths) -> Iterator[str]:
    """The dotted ``paths`` (``section.key`` or ``key``) whose values in ``s`` are not a
    default scenario's."""
    default = Scenario()
    for path in paths:
        names = path.split(".")
        if functools.reduce(getattr, names, s) != functools.reduce(getattr, names, default):
            yield path


#: The options of the LbCS controller and its run (:func:`_warn_lbcs_only`).
LBCS_ONLY = ("escape.mode", "damping.boost", "simulation.barrier_ratchet",
             "simulation.minimum_step_size", "simulation.reject_crossing_steps",
             "barriers.range", "barriers.speed_floor", "route.mode")
#: The options a team does not act on yet (:func:`_warn_not_in_a_team`).
NOT_IN_A_TEAM = ("controller", "escape.mode", "route.mode", "damping.boost",
                 "simulation.barrier_ratchet", "simulation.reject_crossing_steps")


def _warn_lbcs_only(s: Scenario) -> Iterator[tuple[str, str]]:
    """The options of the LbCS controller and its run, set for another controller: the
    escape (E16), the damping boost (E20), the barrier ratchet (E13), the minimum step (E7),
    the step rejection (E21), the barrier range (E22), the speed floor (E25) and the route
    (E23) act on LbCS's hybrid modes or its L, which CBF-QP has not."""
    if s.controller == "lbcs":
        return
    for path in _changed(s, LBCS_ONLY):
        yield path, f"applies to controller: lbcs only; ignored with controller: {s.controller}"


def _warn_not_in_a_team(s: Scenario) -> Iterator[tuple[str, str]]:
    """The options a team (``robots:``, ERRATA E24) does not act on yet: the escape (E16),
    the route (E23), the damping boost (E20), the barrier ratchet (E13), the step rejection
    (E21), and another controller than LbCS. A team honours the two-step switch per robot,
    the barrier range and the speed floor (E22, E25) and the minimum step (E7)."""
    if not s.robots:
        return
    for path in _changed(s, NOT_IN_A_TEAM):
        yield path, "does not act in a team (robots:) yet; ignored"


_warn_not_in_a_team.category = IgnoredOptionWarning


# The checks `validate` runs, in order; append a function to add one. Each check may assume
# that the checks before it passed (the domain checks need the right sizes and finite numbers).
CHECKS: list[_Check] = [_check_sizes, _check_numbers, _check_choices, _check_start, _check_goal]
# The checks whose problems are warnings (ScenarioWarning, or the check's ``category``), run
# when every check passed.
WARNINGS: list[_Check] = [_warn_reach, _warn_energy, _warn_lbcs_only, _warn_not_in_a_team]


def validate(scenario: Scenario, where: str = "") -> None:
    """Raises ScenarioError for the first problem found by the functions in ``CHECKS``.

    Then warns (:class:`ScenarioWarning`, one line each) for the problems found by the
    functions in ``WARNINGS``; those do not stop a run.

    Args:
        scenario: the scenario to check.
        where: prefix of the message, e.g. ``"scenarios/x.yaml: scenario 'foo'"``.

    Raises:
        ScenarioError: ``<where>: <dotted.field>: <problem>``.
    """

    def line(path, problem):
        return f"{where}: {path}: {problem}" if where else f"{path}: {problem}"

    for check in CHECKS:
        problems = list(check(scenario))
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise ScenarioError(line(*problems[0]) + more)
    for check in WARNINGS:
        category = getattr(check, "category", ScenarioWarning)
        for path, problem in check(scenario):
            warnings.warn(line(path, problem), category, stacklevel=2)


def _check_cbf_qp(s: Scenario) -> Iterator[tuple[str, str]]:
    """The controller's name and the CBF-QP section (lbcs_drake.systems.cbf_qp)."""
    if s.controller not in CONTROLLERS:
        yield "controller", f"must be one of {', '.join(CONTROLLERS)}, got {s.controller!r}"
    g = s.cbf_qp
    if g.solver not in CBF_QP_SOLVERS:
        yield "cbf_qp.solver", f"must be one of {', '.join(CBF_QP_SOLVERS)}, got {g.solver!r}"
    non_negative = ("safety_margin", "joint_margin_deg", "max_platform_acceleration",
                    "max_angular_acceleration")
    for f in dataclasses.fields(CbfQpGains):
        value = getattr(g, f.name)
        if f.name == "solver" or not math.isfinite(value):
            continue  # the finite check is _check_numbers'
        if f.name in non_negative:
            if value < 0:
                yield f"cbf_qp.{f.name}", f"must be non-negative, got {value}"
        elif value <= 0:
            yield f"cbf_qp.{f.name}", f"must be positive, got {value}"
    for name in ("cruise_fraction", "limit_fraction"):
        if getattr(g, name) > 1:
            yield f"cbf_qp.{name}", f"must be in (0, 1], got {getattr(g, name)}"
    if g.joint_margin_deg >= 45:
        yield "cbf_qp.joint_margin_deg", f"must be below 45, got {g.joint_margin_deg}"


CHECKS.append(_check_cbf_qp)


def _each_robot(check: _Check) -> _Check:
    """``check`` run on every robot of a team alone (:func:`robot_scenario`), its fields
    named ``robots[k].…``; nothing for a scenario without ``robots``."""

    def each(s: Scenario) -> Iterator[tuple[str, str]]:
        for k in range(len(s.robots or ())):
            for path, problem in check(robot_scenario(s, k)):
                yield f"robots[{k}].{path}", problem

    each.__name__ = f"{check.__name__}_of_each_robot"
    if hasattr(check, "category"):
        each.category = check.category
    return each


def _check_team_apart(s: Scenario) -> Iterator[tuple[str, str]]:
    """Every two robots of a team start with their bodies apart (model.team)."""
    if len(s.robots or ()) < 2:
        return
    from lbcs_drake.model import team  # lazily: it needs the potentials

    problems = team_problems(s)
    for a in range(len(problems)):
        for b in range(a + 1, len(problems)):
            (Pa, xa), (Pb, xb) = problems[a], problems[b]
            distances = team.pair_distances(xa, Pa, xb, Pb)
            clearance = min(float(cp.distance.min()) for cp in distances.kinds()
                            if cp.distance.size)
            if not clearance > 0.0:
                yield (f"robots[{b}].start", (f"robot {b} starts touching robot {a} "
                                              f"(distance {clearance:.3g} ft between their "
                                              "bodies)"))


def _check_team_goal(s: Scenario) -> Iterator[tuple[str, str]]:
    """A team's robot gives its e0 as a point (``auto`` chooses one robot's)."""
    for k, member in enumerate(s.robots or ()):
        if member.goal.pseudo_target_auto:
            yield (f"robots[{k}].goal.pseudo_target",
                   "a team's robot gives its e0 as a point ('auto' is for one robot)")


# the team's robots, each checked as a scenario of its own, after the scenario's checks
CHECKS.insert(0, _check_team_goal)  # before the finite check meets its NaN
CHECKS.extend(_each_robot(check) for check in
              (_check_sizes, _check_numbers, _check_choices, _check_start, _check_goal))
CHECKS.append(_check_team_apart)
WARNINGS.extend(_each_robot(check) for check in (_warn_reach, _warn_energy))
