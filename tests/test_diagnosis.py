"""The stall classifier and the family decomposition of ∇L, against independent truths."""

import csv
import dataclasses
import json
import math
import types
from pathlib import Path

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake import config
from lbcs_drake.model import potentials
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run import diagnosis
from lbcs_drake.run.simulate import simulate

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
    ],
)
def test_states_law_13_would_leave_are_unresolved(g_xy, d_heading, joints):
    forces = diagnosis.rest_forces(_gradient(2, g_xy, d_heading, joints), np.zeros(11), ELL0)
    assert diagnosis.stall_kind(forces) == "unresolved"


def test_a_balanced_platform_with_a_joint_pulled_is_nonholonomic_and_the_arm_named():
    """The kind is about the platform: held by a sideways gradient it is nonholonomic
    whatever the arm does; the creeping joint is named in the message only."""
    g_n = 5.0
    forces = diagnosis.rest_forces(_gradient(2, [0.0, g_n], -0.5 * ELL0 * g_n, [0, 3.0, 0]),
                                   np.zeros(11), ELL0)
    assert forces.steering == pytest.approx(0.0, abs=1e-12)
    assert diagnosis.stall_kind(forces) == "nonholonomic"
    assert diagnosis.joints_unbalanced(forces) == [1]
    found = diagnosis.StallDiagnosis("nonholonomic", forces, {"sphere 1": forces}, "sphere 1")
    assert "the arm still creeps (∂L/∂θ1 = 3)" in found.message()
    # the same platform with its joints balanced: no clause about the arm
    balanced = dataclasses.replace(forces, joints=np.zeros(3))
    assert "arm" not in diagnosis.StallDiagnosis("nonholonomic", balanced, {}, "x").message()


# ---- the family decomposition of ∇L ----

# (mode, phase, where the platform is relative to the switch disc)
CASES = [
    ("exact", 1, False),
    ("exact", 1, True),
    ("gain_scheduled", 1, True),
    ("gain_scheduled", 1, False),
    ("latched", 1, True),
    ("latched", 2, False),
    ("latched", 2, True),
]


def _setup(rng, n, mode, inside, spheres=2, rods=2, all_corners=False):
    scenario = random_scenario(rng, n, spheres=spheres, rods=rods, two_step=mode)
    if all_corners:
        scenario = dataclasses.replace(
            scenario, workspace=dataclasses.replace(scenario.workspace, bound_all_corners=True))
    params = LbcsParameters.from_scenario(scenario)
    return params, random_state(rng, params, scenario, inside_disc=inside)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("mode,phase,inside", CASES)
def test_family_shares_add_up_to_the_analytic_gradient(rng, n, mode, phase, inside):
    params, x = _setup(rng, n, mode, inside, all_corners=(n % 2 == 0))
    if n == 3:  # the speed floor's term is the velocity limits' (ERRATA E25)
        params = dataclasses.replace(params, speed_floor=2.0)
    ev = potentials.evaluate(x, params, phase)
    shares = diagnosis.family_gradients(x, params, phase)
    assert shares.names == (
        ["attraction", "angle restoring", "velocity limits", "joint limits", "sphere 1",
         "sphere 2", "rod 1", "rod 2", "arm workspace", "platform workspace"]
    )
    scale = max(1.0, float(np.abs(ev.gradient).max()))
    np.testing.assert_allclose(shares.total, ev.gradient, rtol=0, atol=1e-9 * scale)
    assert shares.values.sum() == pytest.approx(ev.lyapunov, rel=1e-12)
    law = diagnosis.family_gradients(x, params, phase, law=True)
    np.testing.assert_allclose(law.total, ev.law_gradient, rtol=0, atol=1e-9 * scale)
    if mode == "gain_scheduled" and inside:  # the law drops ∇h_c (ERRATA E11): it differs
        assert np.abs(ev.law_gradient - ev.gradient).max() > 1e-6 * scale


def _family_values(x, P, phase):
    """Each family's share of L, from the avoidance functions of potentials.evaluate."""
    ev = potentials.evaluate(x, P, phase)
    a, G, n = ev.avoidance, ev.auxiliary, P.n
    v, varpi, omega = x[3], x[4], x[6 + n:]
    theta = x[5:6 + n]
    k3 = {1: 1.0, 2: 0.0}[phase] if P.two_step == "latched" else 1.0 - ev.h / P.switch_distance**4
    values = {
        "attraction": 0.5 * ev.pseudo_target_distance**2 + 0.5 * (v * v + varpi * varpi)
        + 0.5 * ev.h * ev.end_effector_error**2 + 0.5 * omega @ omega,
        "angle restoring": 0.5 * P.angle_restoring * k3 * np.sum((theta - P.theta_initial) ** 2),
        "velocity limits": G * P.velocity_limits * np.sum(1 / a.U),
        "joint limits": G * P.joint_limits * np.sum(1 / a.S),
        "arm workspace": G * P.arm_workspace * np.sum(1 / a.B),
        "platform workspace": G * P.platform_workspace
        * np.sum(1 / a.H[: 4 if P.bound_all_corners else 2]),
    }
    for k in range(a.W.shape[1]):
        values[f"sphere {k + 1}"] = G * P.sphere_avoidance * np.sum(1 / a.W[:, k])
    for k in range(a.R.shape[1]):
        values[f"rod {k + 1}"] = G * P.rod_avoidance * np.sum(1 / a.R[:, k])
    return values


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("mode,phase,inside", [CASES[1], CASES[2], CASES[4], CASES[6]])
def test_each_share_against_central_differences_of_its_term(rng, n, mode, phase, inside):
    params, x = _setup(rng, n, mode, inside)
    shares = diagnosis.family_gradients(x, params, phase)
    values = _family_values(x, params, phase)
    np.testing.assert_allclose(shares.values, [values[name] for name in shares.names],
                               rtol=1e-12, atol=1e-12)
    step = 1e-5
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = step
        plus, minus = _family_values(x + e, params, phase), _family_values(x - e, params, phase)
        for name in shares.names:
            slope = (plus[name] - minus[name]) / (2 * step)
            scale = max(1.0, abs(shares[name]).max())
            assert shares[name][i] == pytest.approx(slope, abs=1e-5 * scale), (name, i)


# ---- stall_forces at a state with a known gradient ----


def _abeam_state(params, offset):
    """At rest, heading 0.4 rad, the pseudo-target `offset` ft to the platform's left."""
    x = np.zeros(2 * params.n + 7)
    heading = 0.4
    x[2] = heading
    x[0:2] = params.pseudo_target - offset * np.array([-math.sin(heading), math.cos(heading)])
    x[5 : 6 + params.n] = params.theta_initial
    return x


def test_stall_forces_with_the_pseudo_target_abeam_match_the_closed_form():
    """No obstacles and no workspace terms (gains ς = μ = 0): ∇_(x0,y0) L = (1 + A)(x − e0),
    A = A_U + A_S, along the normal n; the attraction gives (x − e0) and the speed and
    joint-limit families, which do not depend on the position, exactly A_f (x − e0)."""
    base = config.load_scenario(name="scenario1")
    scenario = dataclasses.replace(
        base, spheres=[], rods=[],
        gains=dataclasses.replace(base.gains, arm_workspace=0.0, platform_workspace=0.0),
    )
    params = LbcsParameters.from_scenario(scenario)
    ell0 = params.robot.axle_distance
    offset = 6.0
    x = _abeam_state(params, offset)
    g_n = -offset  # (x − e0) · n: e0 is on the left, along +n
    found = diagnosis.diagnose(x, params, 1)
    n = params.n
    lim = scenario.limits
    # A_U with every speed 0: α Σ 2/max² (6a–c); A_S from the start angles (7a–d)
    varpi_max = lim.max_speed * math.tan(math.radians(lim.max_steering_angle_deg)) / ell0
    A_U = params.velocity_limits * (2 / lim.max_speed**2 + 2 / varpi_max**2
                                    + (n + 1) * 2 / lim.max_joint_speed**2)
    th = params.theta_initial
    rel = np.abs(np.diff(th[1:]))
    A_S = params.joint_limits * (1 / th[1] + 1 / (math.pi - th[1]) + np.sum(1 / rel)
                                 + np.sum(1 / (math.pi - rel)))
    families = found.family_forces
    attraction = families["attraction"]
    assert attraction.heading == pytest.approx(0.0, abs=1e-12)
    assert attraction.normal == pytest.approx(g_n, rel=1e-12)
    assert attraction.steering == pytest.approx(0.5 * ell0 * g_n, rel=1e-12)
    for name, A_f in (("velocity limits", A_U), ("joint limits", A_S)):
        assert families[name].normal == pytest.approx(A_f * g_n, rel=1e-12)
        assert families[name].heading == pytest.approx(0.0, abs=1e-12)
        assert families[name].heading_derivative == 0.0
    assert found.forces.normal == pytest.approx((1 + A_U + A_S) * g_n, rel=1e-12)
    assert found.forces.heading == pytest.approx(0.0, abs=1e-12)
    # nothing balances the steering term: law (13) turns the car, this is no rest
    assert found.forces.steering == pytest.approx(0.5 * ell0 * (1 + A_U + A_S) * g_n)
    assert found.kind == "unresolved"
    fields = found.summary_fields()
    json.dumps(fields)  # plain JSON
    assert fields["stall_forces"]["total"]["normal"] == pytest.approx(found.forces.normal)
    assert set(fields["stall_forces"]["by_family"]) == {
        "attraction", "angle restoring", "velocity limits", "joint limits", "arm workspace",
        "platform workspace"}


def test_the_dominant_family_is_the_largest_steering_share_but_never_the_attraction():
    x = np.zeros(11)
    forces = {name: diagnosis.rest_forces(_gradient(2, [0.0, g_n], d_heading), x, ELL0)
              for name, g_n, d_heading in [("attraction", 10.0, 0.0), ("sphere 1", -1.0, -15.0),
                                           ("rod 1", 0.0, -8.0), ("joint limits", 0.5, 0.0)]}
    assert diagnosis.dominant_family("nonholonomic", forces) == "sphere 1"  # |−17.5| > |−8|
    # elsewhere: the largest rest forces overall (g_h, steering, joints)
    forces["joint limits"] = diagnosis.rest_forces(_gradient(2, [0.0, 0.0], 0.0, [30, 0, 0]),
                                                   x, ELL0)
    assert diagnosis.dominant_family("unresolved", forces) == "joint limits"


def test_the_summary_fields_exist_and_are_null_unless_stalled():
    result = types.SimpleNamespace(summary={"outcome": "converged", "message": "converged"})
    assert diagnosis.summarise_stall(result, None) is None
    assert result.summary == {"outcome": "converged", "message": "converged",
                              "stall_kind": None, "stall_forces": None, "stall_dominant": None}


def test_a_vertical_link_between_two_vertical_rods_rests_on_a_kink():
    """ERRATA E7: link 1 upright midway between two upright rods in its plane. Tilting it
    either way brings its top nearer one rod, so L rises both ways: a kink minimum, where
    the analytic ∂L/∂θ1 is one of two one-sided slopes of opposite sign."""
    base = config.load_scenario(name="scenario1")
    rods = [config.Rod(start=[0.0, y, 0.0], end=[0.0, y, 12.0], radius=0.5) for y in (-4.0, 4.0)]
    scenario = dataclasses.replace(
        base,
        robot=dataclasses.replace(base.robot, link_lengths=[6.0]),
        start=config.Start(position=[0.0, 0.0], heading_deg=0.0, base_angle_deg=90.0,
                           link_angles_deg=[90.0]),
        goal=dataclasses.replace(base.goal, pseudo_target=[10.0, 0.0]),
        spheres=[], rods=rods, two_step="latched",
    )
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    L = [potentials.lyapunov(x + s * np.eye(len(x))[6], params, 1) for s in (-1e-3, 0.0, 1e-3)]
    assert L[0] > L[1] < L[2]  # L rises both ways along θ1
    assert abs(potentials.evaluate(x, params, 1).gradient[6]) > 0.1  # yet ∂L/∂θ1 ≠ 0
    found = diagnosis.diagnose(x, params, 1)
    assert found.kind == "unresolved"
    (kink,) = found.kinks
    assert kink[0] == 1 and kink[1] < 0 < kink[2]
    assert kink[2] == pytest.approx(-kink[1], rel=1e-3)  # the two rods mirror each other
    assert "θ1 rests on a kink of the minimum distance (E7)" in found.message()


# ---- what holds the robot in open space (ERRATA E16) ----


def _between_two_posts():
    """The platform on the x axis heading for a pseudo-target 60 ft ahead, the arm upright in
    the vertical plane of the heading, two posts at (0, ±6): the robot is mirror symmetric, so
    ∂L/∂y0 = ∂L/∂ϑ = 0, and the posts' push along x balances the pull at one x0."""
    base = config.load_scenario(name="scenario1")
    rods = [config.Rod(start=[0.0, y, 0.0], end=[0.0, y, 12.0], radius=0.5) for y in (-6.0, 6.0)]
    scenario = dataclasses.replace(
        base, spheres=[], rods=rods,
        workspace=dataclasses.replace(base.workspace, half_length=200.0, half_width=200.0),
        gains=dataclasses.replace(base.gains, arm_workspace=0.0, platform_workspace=0.0),
        start=config.Start(position=[-10.0, 0.0], heading_deg=0.0, base_angle_deg=0.0,
                           link_angles_deg=[90.0, -45.0]),
        goal=dataclasses.replace(base.goal, pseudo_target=[60.0, 0.0],
                                 end_effector_target=[62.0, 0.0, 8.0]),
    )
    params = LbcsParameters.from_scenario(scenario)
    return params, params.initial_state(scenario)


def _slope(x, params, i, step=1e-5):
    """∂L/∂x_i by central differences of L itself."""
    e = np.zeros_like(x)
    e[i] = step
    plus, minus = potentials.lyapunov(x + e, params, 1), potentials.lyapunov(x - e, params, 1)
    return (plus - minus) / (2 * step)


def _at(x, x0, v=0.0):
    y = x.copy()
    y[0], y[3] = x0, v
    return y


def test_the_pull_balanced_by_two_posts_is_a_balanced_stall_naming_both():
    params, x = _between_two_posts()
    # L along x0 falls into the balance from behind and rises past it: bracket the root of
    # ∂L/∂x0 by differences of L and stand 0.2 ft behind it
    grid = np.linspace(-12.0, -7.0, 51)
    slopes = np.array([_slope(_at(x, x0), params, 0) for x0 in grid])
    k = int(np.flatnonzero((slopes[:-1] < 0) & (slopes[1:] > 0))[0])
    state = _at(x, grid[k] - 0.2)
    net = _slope(state, params, 0)
    assert abs(net) < 0.1 * abs(state[0] - params.pseudo_target[0])  # nearly cancelled
    assert abs(_slope(state, params, 1)) < 1e-6 and abs(_slope(state, params, 2)) < 1e-6
    found = diagnosis.diagnose(state, params, 1)
    assert diagnosis.stall_kind(found.forces) == "unresolved"  # g_h ≠ 0: no rest of law (13)
    assert found.kind == "balanced"
    assert found.forces.heading == pytest.approx(net, rel=1e-4)
    # the attraction's pull is ∂(½ d²)/∂x0 = x0 − τ1 (h = 0 outside the switch disc)
    pull = state[0] - params.pseudo_target[0]
    assert found.family_forces["attraction"].heading == pytest.approx(pull, rel=1e-9)
    assert found.dominant in ("rod 1", "rod 2")
    assert diagnosis.balancing_families(found.family_forces)[:2] in (["rod 1", "rod 2"],
                                                                      ["rod 2", "rod 1"])
    text = found.message()
    assert "balanced stall (E16)" in text and "rod 1" in text and "rod 2" in text
    assert "largest shares of ∇_(x0,y0) L: attraction" in text
    # the same state farther back is pulled, not balanced, and at rest: still unresolved
    far = diagnosis.diagnose(_at(x, -40.0), params, 1)
    assert far.kind == "unresolved"
    assert "largest shares of ∇_(x0,y0) L" in far.message()


def test_a_slow_motion_far_from_the_target_is_creeping():
    params, x = _between_two_posts()
    state = _at(x, -40.0, v=0.01)  # pulled hard, moving at 0.01 ft/s
    ev = potentials.evaluate(state, params, 1)
    assert abs(ev.dissipation) < diagnosis.CREEP_RATE * ev.lyapunov  # L barely falls
    found = diagnosis.diagnose(state, params, 1)
    assert found.kind == "creeping"
    assert found.dissipation == pytest.approx(ev.dissipation, rel=1e-12)
    assert found.lyapunov == pytest.approx(ev.lyapunov, rel=1e-12)
    assert "creeping stall (E16)" in found.message() and "v = 0.01 ft/s" in found.message()
    # with a log of the last seconds the message says how it moved: back and forth
    times = np.linspace(0.0, 20.0, 401)
    states = np.repeat(state[None], len(times), axis=0)
    states[:, 0] += 0.3 * np.sin(times)
    states[:, 3] = 0.3 * np.cos(times)
    found = diagnosis.diagnose(state, params, 1, (times, states))
    assert found.kind == "creeping"  # the kind depends on the state alone
    assert "oscillates in place" in found.message()
    # the same state moving fast enough is not a stall of this kind
    fast = _at(x, -40.0, v=3.0)
    ev = potentials.evaluate(fast, params, 1)
    assert abs(ev.dissipation) > diagnosis.CREEP_RATE * ev.lyapunov
    assert diagnosis.diagnose(fast, params, 1).kind == "unresolved"


def _log(xy, heading, theta=None):
    """A log (times, states) of a one-link robot with given platform path and heading."""
    T = len(heading)
    states = np.zeros((T, 9))
    states[:, 0:2], states[:, 2] = xy, heading
    if theta is not None:
        states[:, 6] = theta  # θ1
    velocity = np.gradient(xy, axis=0)
    states[:, 3] = velocity[:, 0] * np.cos(heading) + velocity[:, 1] * np.sin(heading)
    return np.linspace(0.0, 20.0, T), states


@pytest.mark.parametrize("pattern", ["orbit", "oscillation", "drift", "arm", "still"])
def test_the_motion_before_a_stall_is_named(pattern):
    s = np.linspace(0.0, 1.0, 401)
    zero = np.zeros_like(s)
    if pattern == "orbit":  # once round a circle of radius 1 ft, heading along it
        phi = 2 * np.pi * s
        times, states = _log(np.c_[np.cos(phi), np.sin(phi)], phi + np.pi / 2)
    elif pattern == "oscillation":  # 0.5 ft back and forth, three times
        times, states = _log(np.c_[0.5 * np.sin(6 * np.pi * s), zero], zero)
    elif pattern == "drift":
        times, states = _log(np.c_[2.0 * s, zero], zero)
    elif pattern == "arm":
        times, states = _log(np.c_[zero, zero], zero, theta=0.3 * np.sin(6 * np.pi * s))
    else:
        times, states = _log(np.c_[zero, zero], zero)
    motion = diagnosis.describe_motion(times, states, 1)
    assert motion.pattern == pattern
    assert motion.duration == pytest.approx(20.0)
    if pattern == "orbit":
        assert motion.path == pytest.approx(2 * np.pi, rel=1e-3)
        assert motion.net_turn == pytest.approx(2 * np.pi)
    if pattern == "oscillation":
        assert motion.reversals == 6 and motion.path == pytest.approx(6.0, rel=1e-3)
    if pattern == "drift":
        assert "drifts 2 ft" in motion.text()
    if pattern == "arm":
        assert motion.joint_swing[1] == pytest.approx(0.6, rel=1e-3)
        assert "θ1 swung over 0.6 rad" in motion.text()


def test_open_space_kinds_on_hand_made_shares():
    """The target's pull (10, 0) along the heading, two shares pushing back: balanced while
    they cancel it within 5 % of the gross; otherwise creeping when moving slowly."""
    x = np.zeros(11)
    pull = diagnosis.rest_forces(_gradient(2, [10.0, 0.0]), x, ELL0)
    push = [diagnosis.rest_forces(_gradient(2, [-4.9, 1.0], 2.5), x, ELL0),
            diagnosis.rest_forces(_gradient(2, [-4.9, -1.0], -2.5), x, ELL0)]
    total = diagnosis.rest_forces(_gradient(2, [0.2, 0.0]), x, ELL0)
    assert diagnosis.stall_kind(total) == "unresolved"
    speeds = np.zeros(5)
    assert diagnosis.open_space_kind(total, [pull, *push], speeds, 0.0, 1e4) == "balanced"
    lone = diagnosis.rest_forces(_gradient(2, [10.0, 0.0]), x, ELL0)
    assert diagnosis.open_space_kind(lone, [lone], speeds, 0.0, 1e4) == "unresolved"
    moving = np.array([0.02, 0, 0, 0, 0])
    assert diagnosis.open_space_kind(lone, [lone], moving, -0.01, 1e4) == "creeping"
    assert diagnosis.open_space_kind(lone, [lone], moving, -1.0, 1e4) == "unresolved"
    named = {"attraction": pull, "sphere 1": push[0], "rod 3": push[1],
             "joint limits": diagnosis.rest_forces(_gradient(2, [1.0, 0.0]), x, ELL0)}
    assert sorted(diagnosis.balancing_families(named)) == ["rod 3", "sphere 1"]


# ---- real stalls ----


def _field(study: str, workspace: int) -> str:
    path = Path(__file__).resolve().parent.parent / "docs" / "sweeps" / study / "results.csv"
    with path.open(encoding="utf-8") as f:
        row = next(r for r in csv.DictReader(f) if int(r["workspace"]) == workspace)
    assert row["outcome"] == "stalled"
    return row["scenario_text"]


def _check_shares_add_up(summary):
    forces = summary["stall_forces"]
    for key in ("heading", "normal", "heading_derivative", "steering"):
        total = sum(f[key] for f in forces["by_family"].values())
        assert total == pytest.approx(forces["total"][key], abs=1e-9), key
    joints = np.sum([f["joints"] for f in forces["by_family"].values()], axis=0)
    np.testing.assert_allclose(joints, forces["total"]["joints"], atol=1e-9)


def test_a_stalled_random_field_is_nonholonomic_and_held_by_an_obstacle():
    scenario = config.load_scenario(config.DEFAULT_SCENARIO_FILE, "scenario1",
                                    _field("random200", 26))
    result = simulate(scenario, "field26", crosscheck=False, max_wall_time=60)
    s = result.summary
    assert s["outcome"] == "stalled", s["message"]
    assert s["stall_kind"] == "nonholonomic"
    assert diagnosis.is_obstacle(s["stall_dominant"])
    assert "nonholonomic stall (E16)" in s["message"] and s["stall_dominant"] in s["message"]
    _check_shares_add_up(s)
    # the total is the analytic gradient at the final state, split by rest_forces
    params = LbcsParameters.from_scenario(scenario)
    x = result.state[-1]
    expected = diagnosis.rest_forces(potentials.evaluate(x, params, int(result.phase[-1]))
                                     .gradient, x, params.robot.axle_distance)
    total = s["stall_forces"]["total"]
    assert total["normal"] == pytest.approx(expected.normal, rel=1e-9)
    assert total["steering"] == pytest.approx(expected.steering, abs=1e-9)
    # normal to the heading and balanced (ERRATA E16), a large position gradient
    assert abs(total["heading"]) < 0.05 * abs(total["normal"]) and abs(total["normal"]) > 1.0
    json.dumps(s)


def test_the_exact_ring_trap_is_a_critical_point():
    result = simulate(config.load_scenario(name="scenario1", text="{two_step: exact}"),
                      "scenario1_exact", crosscheck=False, max_wall_time=60)
    s = result.summary
    assert s["outcome"] == "stalled", s["message"]
    assert s["stall_kind"] == "critical_point"
    assert "critical point of L (E11)" in s["message"]
    assert np.linalg.norm(s["stall_forces"]["total"]["position"]) < diagnosis.CRITICAL_GRADIENT
    _check_shares_add_up(s)


def test_a_steering_kink_needs_g_h_balanced_and_l_rising_both_ways():
    x = np.zeros(11)
    forces = diagnosis.rest_forces(_gradient(2, [0.0, 10.0], 60.0), x, ELL0)  # steering 85
    assert diagnosis.stall_kind(forces) == "unresolved"
    assert diagnosis.steering_kink(forces, -85.0, 70.0)
    assert not diagnosis.steering_kink(forces, -85.0, -84.0)  # smooth: L falls one way
    pulled = diagnosis.rest_forces(_gradient(2, [5.0, 10.0], 60.0), x, ELL0)  # g_h = 5
    assert not diagnosis.steering_kink(pulled, -85.0, 70.0)
    speeds = np.zeros(5)
    kind = diagnosis.open_space_kind(forces, [forces], speeds, 0.0, 1e3, (-85.0, 70.0))
    assert kind == "steering_kink"


def test_the_steering_slopes_of_a_smooth_state_are_the_steering_balance():
    params, x = _between_two_posts()
    state = _at(x, -20.0)
    state[2] = 0.3  # turned: the posts and the pull have a steering component
    forces = diagnosis.diagnose(state, params, 1).forces
    left, right = diagnosis.steering_slopes(state, params, 1, reach=1e-6)
    assert left == pytest.approx(forces.steering, rel=1e-4)
    assert right == pytest.approx(forces.steering, rel=1e-4)
