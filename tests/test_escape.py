"""The escape from nonholonomic stalls (ERRATA E16) and the barrier ratchet (ERRATA E13)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.systems.analysis import Simulator

from lbcs_drake import config
from lbcs_drake.model import escape, potentials
from lbcs_drake.model.kinematics import dynamics
from lbcs_drake.run import diagnosis
from lbcs_drake.run.simulate import simulate, unbounded_note
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.modes.escape import (
    ARRIVAL,
    ESCAPE_START,
    ESCAPING,
    LANDMARK_X,
    LANDMARK_Y,
    LYAPUNOV_STAR,
    RETURN_LEVEL,
    Escape,
)

PAPER = config.DEFAULT_SCENARIO_FILE

#: Field 2 of the 200-field study around scenario 1 (seed 1, all corners bounded): law (13)
#: alone stalls there at t = 33 s, 7 ft from the pseudo-target.
FIELD_2 = (
    "{workspace: {bound_all_corners: true}, spheres: [{center: [-2.98, -8.31, 2.47], radius: "
    "1.36}, {center: [-15.79, 14.55, 1.98], radius: 0.6}], rods: [{start: [10.17, -7.2, 1.25], "
    "end: [15.32, -3.82, 1.25], radius: 0.47}]}"
)


def _field(escape_text="{mode: landmark}", extra=""):
    text = FIELD_2[:-1] + f", escape: {escape_text}" + (f", {extra}" if extra else "") + "}"
    return config.load_scenario(PAPER, "scenario1", text)


def _field_start():
    """Field 2 at its start: the parameters, x(0), L(x(0)) and the landmark escape's settings."""
    scenario = _field()
    params = potentials.LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    return params, x, potentials.lyapunov(x, params, 1), escape.EscapeSettings(mode="landmark")


# ---- the scenario section ------------------------------------------------------------------


@pytest.mark.parametrize("text,match", [
    ("{escape: {mode: sideways}}", "escape.mode: must be one of none, landmark"),
    ("{escape: {distance: 0.0}}", "escape.distance: must be positive"),
    ("{escape: {stall_time: -1.0}}", "escape.stall_time: must be positive"),
    ("{escape: {max_escapes: 0}}", "escape.max_escapes: must be positive"),
    ("{escape: {max_escapes: 1.5}}", "escape.max_escapes: expected an integer"),
    ("{escape: {speed: 1.0}}", "escape.speed: unknown key"),
    ("{simulation: {barrier_ratchet: 1.0}}", r"simulation.barrier_ratchet: must be in \[0, 1\)"),
])
def test_bad_escape_settings_are_one_line_errors(text, match):
    with pytest.raises(config.ScenarioError, match=match) as error:
        config.load_scenario(text=text)
    assert "\n" not in str(error.value)


def test_escape_defaults_to_none_and_the_escape_scenario_turns_it_on():
    assert config.load_scenario().escape == config.Escape()
    assert config.Escape().mode == "none"
    s3, s3e = (config.load_scenario(PAPER, n) for n in ("scenario3", "scenario3_escape"))
    assert s3e.escape.mode == "landmark"
    s3e.escape = s3.escape
    assert s3e == s3


@pytest.mark.parametrize("two_step", ["exact", "gain_scheduled", "latched"])
def test_escape_none_adds_no_state_and_no_event(two_step):
    scenario = config.load_scenario(text=f"{{two_step: {two_step}}}")
    params = potentials.LbcsParameters.from_scenario(scenario)
    plain = LbcsController(params)
    with_escape = LbcsController(
        params, escape_settings=escape.EscapeSettings(mode="landmark")
    )
    groups = 1 if two_step == "latched" else 0
    assert plain.CreateDefaultContext().num_discrete_state_groups() == groups
    assert with_escape.CreateDefaultContext().num_discrete_state_groups() == groups + 2
    # no periodic event: alone, with its input fixed, the plain controller's Simulator has
    # nothing to stop for; the escape's check stops it every check_period
    steps = {}
    for name, controller in (("plain", plain), ("escape", with_escape)):
        simulator = Simulator(controller)
        controller.GetInputPort("state").FixValue(
            simulator.get_mutable_context(), params.initial_state(scenario)
        )
        simulator.AdvanceTo(2.0)
        steps[name] = simulator.get_num_steps_taken()
    assert steps == {"plain": 1, "escape": 4}  # escape: steps end at t = 0.5, 1.0, 1.5, 2.0
    context = plain.CreateDefaultContext()
    plain.GetInputPort("state").FixValue(context, params.initial_state(scenario))
    assert len(plain.GetWitnessFunctions(context)) == (1 if two_step == "latched" else 0)


# ---- switches through the Simulator --------------------------------------------------------


def test_a_stalled_field_converges_with_the_escape():
    plain = simulate(_field("{mode: none}"), crosscheck=False)
    assert plain.outcome == "stalled"
    result = simulate(_field(), crosscheck=False)
    s = result.summary
    assert s["outcome"] == "converged", s["message"]
    assert 1 <= s["escapes"] <= 5
    kinds = [e["kind"] for e in s["escape_log"]]
    assert kinds[0] == "start" and kinds[1].startswith("return_")
    assert s["min_clearance"] > 0 and s["min_workspace_margin"] > 0
    # every mode is an LbCS: L never rises within a segment, and dL/dt = dissipation
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    assert max(s["lyapunov_identity_error_by_mode"].values()) <= 1e-9
    assert set(s["lyapunov_identity_error_by_mode"]) == {"nominal", "escape"}
    # the mode log: escaping samples, and a segment that counts the switches
    mode = result.mode
    assert mode[:, 0].any() and mode[-1, 1] == s["escapes"]
    switches = 2 * s["escapes"] - int(kinds[-1] == "start") + 1  # + the latched phase switch
    assert mode[-1, 2] == switches
    assert np.all(np.diff(mode[:, 2]) >= 0)
    # the escape's L (independent: AutoDiffXd through potentials with the landmark) is the
    # one the ports report while escaping, and its identity holds there
    params = potentials.LbcsParameters.from_scenario(result.scenario)
    start = s["escape_log"][0]
    inside = np.flatnonzero(mode[:, 0] > 0)
    landmark_params = escape.escape_parameters(params, start["landmark"])
    for k in inside[:: max(1, len(inside) // 5)]:
        x, u = result.state[k], result.control[k]
        value = potentials.lyapunov(InitializeAutoDiff(x).ravel(), landmark_params, 1)
        gradient = ExtractGradient(np.array([value])).ravel()
        assert result.lyapunov[k] == pytest.approx(value.value(), rel=1e-12)
        rate = gradient @ dynamics(x, u, params.robot)
        assert rate == pytest.approx(result.dissipation[k], rel=1e-9, abs=1e-12)


def _escaping_simulator(scenario, landmark_offset, return_level, arrival=0.5):
    """A diagram whose controller starts escaping towards start + offset at t = 0."""
    diagram, handles = build_diagram(scenario)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    simulator.Initialize()
    root = simulator.get_mutable_context()
    controller = handles.controller
    context = controller.GetMyMutableContextFromRoot(root)
    x = handles.plant.GetOutputPort("state").Eval(handles.plant.GetMyContextFromRoot(root))
    mode = np.array([0.0] + [np.nan] * 6)
    mode[ESCAPING] = 1.0
    mode[[LANDMARK_X, LANDMARK_Y]] = x[:2] + np.asarray(landmark_offset)
    mode[LYAPUNOV_STAR] = controller.nominal_evaluation(context).lyapunov
    mode[ESCAPE_START] = 0.0
    mode[RETURN_LEVEL] = return_level(mode[LYAPUNOV_STAR])
    mode[ARRIVAL] = arrival
    (group,) = [g for g in controller.mode_groups if isinstance(g, Escape)]
    context.SetDiscreteState(group.mode_index, mode)
    return simulator, handles


@pytest.mark.parametrize("kind", ["return_arrived", "return_descended", "return_timeout",
                                  "return_stalled"])
def test_an_escape_returns_by_each_guard(kind):
    text = {"return_timeout": "{mode: landmark, max_duration: 2.0}",
            "return_stalled": "{mode: landmark, stall_time: 1.0}",
            "return_arrived": "{mode: landmark, max_duration: 60.0}"}.get(kind, "{mode: landmark}")
    scenario = config.load_scenario(text=f"{{escape: {text}}}")
    offset = {"return_arrived": (1.5, 0.0), "return_descended": (20.0, -15.0),
              "return_timeout": (-6.0, -6.0), "return_stalled": (0.0, 0.0)}[kind]
    level = (lambda star: 0.99 * star) if kind == "return_descended" else (lambda star: -1e9)
    simulator, handles = _escaping_simulator(scenario, offset, level)
    simulator.AdvanceTo(20.0 if kind == "return_arrived" else 4.0)
    context = handles.controller.GetMyContextFromRoot(simulator.get_context())
    log = handles.controller.escape_log(context)
    assert log and log[0]["kind"] == kind, log
    t = log[0]["time"]
    if kind == "return_timeout":
        assert t == pytest.approx(2.0)
    if kind == "return_stalled":
        assert t == pytest.approx(1.0)
    # the state at the instant of the return (re-run to it)
    simulator, handles = _escaping_simulator(scenario, offset, level)
    star = handles.controller.nominal_evaluation(
        handles.controller.GetMyContextFromRoot(simulator.get_context())).lyapunov
    simulator.AdvanceTo(t - 1e-9)
    x = handles.plant.GetOutputPort("state").Eval(
        handles.plant.GetMyContextFromRoot(simulator.get_context())
    )
    nominal = potentials.lyapunov(x, handles.params, 1)  # the reference, not the kernel
    assert log[0]["lyapunov_after"] == pytest.approx(nominal, rel=1e-5)
    if kind == "return_arrived":  # localised on the arrival circle
        assert math.hypot(*(x[:2] - np.array(log[0]["landmark"]))) == pytest.approx(0.5, abs=1e-3)
    if kind == "return_descended":  # localised on the return level
        assert nominal == pytest.approx(0.99 * star, rel=1e-5)


def test_the_cap_ends_the_run_stalled_and_says_so():
    result = simulate(_field("{mode: landmark, max_escapes: 1, distance: 0.5}"), crosscheck=False)
    s = result.summary
    assert s["escapes"] == 1
    assert s["outcome"] == "stalled"
    assert "the escape cap was reached (1 of max_escapes 1)" in s["message"]


# ---- the landmark ------------------------------------------------------------------------


def test_landmark_is_lower_and_inside_the_domain_with_margin(rng):
    params, x, star, settings = _field_start()
    landmark, landmark_L = escape.choose_landmark(x, params, 1, settings, star)
    assert landmark is not None
    y = x.copy()
    y[:2] = landmark
    ev = potentials.evaluate(y, params, 1)
    assert ev.lyapunov == pytest.approx(landmark_L, rel=1e-9)
    assert ev.lyapunov < (1 - 2 * escape.DESCENT_FRACTION) * star
    assert ev.in_domain and ev.clearance.min() >= settings.margin
    assert ev.min_workspace_margin >= settings.margin
    assert escape.return_level(star, landmark_L) < star
    # the best of every candidate by brute force: the lowest L, none path-blocked here
    candidates = _brute_force_candidates(x, params, settings, star)
    best = _brute_force_best(candidates)
    assert not best["blocked"] and sum(c["feasible"] for c in candidates) > 10
    np.testing.assert_allclose(escape.candidates(x, settings), [c["point"] for c in candidates],
                               rtol=0, atol=1e-12)  # the same set as the chooser's
    np.testing.assert_allclose(landmark, best["point"], rtol=0, atol=1e-12)
    assert landmark_L == pytest.approx(best["L"], rel=1e-9)
    # no candidate at all when L* is already the lowest
    assert escape.choose_landmark(x, params, 1, settings, 0.0)[0] is None


def _brute_force_candidates(x, params, settings, star, avoid=()):
    """Every landmark candidate of a stall at x, as the escape's module docstring defines
    them, enumerated and judged here with the NumPy reference (the chooser uses the kernel):
    rings of DIRECTIONS points at RADII × distance around the platform; feasible when the
    pose there (heading and arm as at x, at rest) has L < (1 − 2ε) L*, is in D and keeps
    ``margin`` from every obstacle and workspace bound; blocked when one of PATH_SAMPLES
    evenly spaced poses strictly between x and the candidate is outside D; skipped within
    AVOID_RADIUS × distance of a failed landmark."""
    rest = np.array(x, dtype=float)
    rest[3:5] = 0.0
    rest[6 + params.n:] = 0.0
    start = rest[:2].copy()
    rows = []
    for radius in escape.RADII:
        for k in range(escape.DIRECTIONS):
            angle = 2.0 * math.pi * k / escape.DIRECTIONS
            point = start + radius * settings.distance * np.array([math.cos(angle),
                                                                   math.sin(angle)])
            if any(np.linalg.norm(point - np.asarray(a)) < escape.AVOID_RADIUS
                   * settings.distance for a in avoid):
                continue
            y = rest.copy()
            y[:2] = point
            with np.errstate(divide="ignore"):  # a candidate on a workspace bound: L = inf
                ev = potentials.evaluate(y, params, 1)
                path = [start + (point - start) * j / (escape.PATH_SAMPLES + 1)
                        for j in range(1, escape.PATH_SAMPLES + 1)]
                blocked = not all(
                    potentials.evaluate(np.r_[p, rest[2:]], params, 1).in_domain for p in path)
            feasible = (ev.lyapunov < (1.0 - 2.0 * escape.DESCENT_FRACTION) * star
                        and ev.in_domain and ev.clearance.min() >= settings.margin
                        and ev.min_workspace_margin >= settings.margin)
            rows.append({"point": point, "L": ev.lyapunov, "feasible": bool(feasible),
                         "blocked": blocked})
    return rows


def _brute_force_best(candidates):
    """The feasible candidate the escape claims to choose: a clear path first, then the
    lowest L (None when none is feasible)."""
    feasible = [c for c in candidates if c["feasible"]]
    return min(feasible, key=lambda c: (c["blocked"], c["L"])) if feasible else None


def test_landmark_is_the_best_candidate_by_brute_force():
    """Beside field 2's sphere, moving: the lowest feasible candidates lie behind the sphere,
    so the chosen landmark is the lowest one with a clear path, at rest; a failed landmark is
    skipped with its neighbours."""
    params, x, _, settings = _field_start()
    x = x.copy()
    x[:2] = (-5.0, -9.0)  # heading 0 towards the sphere at (-2.98, -8.31), radius 1.36
    x[3:5] = (0.05 * params.v_max, -0.05 * params.varpi_max)  # creeping: judged at rest
    x[6 + params.n:] = 0.03 * params.u_max
    star = potentials.lyapunov(np.r_[x[:3], 0.0, 0.0, x[5:6 + params.n], np.zeros(params.n + 1)],
                               params, 1)  # L* at the stall, at rest
    candidates = _brute_force_candidates(x, params, settings, star)
    best = _brute_force_best(candidates)
    lowest = min((c for c in candidates if c["feasible"]), key=lambda c: c["L"])
    assert lowest["blocked"] and not best["blocked"] and best["L"] > lowest["L"]
    landmark, landmark_L = escape.choose_landmark(x, params, 1, settings, star)
    np.testing.assert_allclose(landmark, best["point"], rtol=0, atol=1e-12)
    assert landmark_L == pytest.approx(best["L"], rel=1e-9)
    # a failed landmark: the next best away from it
    avoided = _brute_force_best(_brute_force_candidates(x, params, settings, star, [landmark]))
    assert np.linalg.norm(avoided["point"] - landmark) >= escape.AVOID_RADIUS * settings.distance
    again, again_L = escape.choose_landmark(x, params, 1, settings, star, avoid=[landmark])
    np.testing.assert_allclose(again, avoided["point"], rtol=0, atol=1e-12)
    assert again_L == pytest.approx(avoided["L"], rel=1e-9)


def test_the_stall_of_field_2_is_nonholonomic_and_escaped():
    """The controller's trigger: the plain run's last state is a nonholonomic stall
    (diagnosis on the reference gradient), and with the escape the first start is there."""
    plain = simulate(_field("{mode: none}"), crosscheck=False)
    params = potentials.LbcsParameters.from_scenario(plain.scenario)
    x = plain.state[-1]
    forces = diagnosis.rest_forces(potentials.evaluate(x, params, 1).gradient, x,
                                   params.robot.axle_distance)
    assert diagnosis.stall_kind(forces) == "nonholonomic"
    result = simulate(_field(), crosscheck=False)
    start = result.summary["escape_log"][0]
    # the start comes after escape.stall_time without progress, before the monitor's window
    assert start["time"] < plain.summary["final_time"]
    assert start["lyapunov_before"] == pytest.approx(plain.lyapunov[-1], rel=0.01)


# ---- the barrier ratchet ---------------------------------------------------------------------

#: Field 165 of the study: RK3 steps a link end across the ceiling z = η3 at t = 9.19 s.
FIELD_165 = (
    "{workspace: {bound_all_corners: true}, spheres: [{center: [-13.6, -4.17, 0.27], radius: "
    "1.77}, {center: [6.95, 3.51, 1.98], radius: 1.5}, {center: [-9.97, 12.71, 0.39], radius: "
    "1.61}], rods: [{start: [3.63, 11.41, 0.0], end: [3.63, 11.41, 2.71], radius: 1.03}, "
    "{start: [-6.33, -6.31, 0.0], end: [-6.33, -6.31, 2.81], radius: 0.21}], "
    "simulation: {duration: 9.25, barrier_ratchet: RATCHET}}"
)


@pytest.mark.slow
def test_the_ratchet_keeps_a_crossing_step_inside_the_domain():
    outcomes = {}
    for ratchet in ("0.0", "0.5"):
        scenario = config.load_scenario(PAPER, "scenario1", FIELD_165.replace("RATCHET", ratchet))
        outcomes[ratchet] = simulate(scenario, crosscheck=False).summary
    assert outcomes["0.0"]["outcome"] == "constraint_violated"
    assert "z ≤ η3" in outcomes["0.0"]["message"]
    assert outcomes["0.5"]["outcome"] == "time_limit", outcomes["0.5"]["message"]
    assert outcomes["0.5"]["min_workspace_margin"] > 0


def test_scenario3_escape_converges_where_scenario3_stalls():
    """Table 2's gains: law (13) alone stalls in front of the sphere (ERRATA E12, E16)."""
    s = simulate(config.load_scenario(PAPER, "scenario3_escape"), crosscheck=False).summary
    assert s["outcome"] == "converged", s["message"]
    assert s["escapes"] >= 1 and s["min_clearance"] > 0 and s["min_workspace_margin"] > 0
    assert max(s["lyapunov_identity_error_by_mode"].values()) <= 1e-9
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]


# ---- the parking manoeuvre near the goal ----------------------------------------------------


def test_parking_landmark_is_behind_the_pseudo_target_on_the_heading_line():
    """A platform stalled beside e0 (sideways error b, heading along x): the parking landmark
    lies D behind e0 along the heading, shifted by s·b sideways, inside D with margin; the
    nominal L there is higher than at the stall (the accepted rise) and finite."""
    scenario = config.load_scenario(PAPER, "scenario1", "{spheres: [], rods: []}")
    params = potentials.LbcsParameters.from_scenario(scenario)
    settings = escape.EscapeSettings(mode="landmark")
    e0 = np.asarray(params.pseudo_target, dtype=float)
    x = params.initial_state(scenario)
    x[2] = 0.3
    h = np.array([math.cos(0.3), math.sin(0.3)])
    n = np.array([-h[1], h[0]])
    x[:2] = e0 - 0.05 * h - 0.4 * n  # b = (e0 − p)·n = 0.4 ft
    star = potentials.lyapunov(x, params, 2)
    for attempt in range(len(escape.PARK_SHIFT)):
        landmark, landmark_L = escape.choose_parking(x, params, 2, settings, attempt)
        offset = np.asarray(landmark) - e0
        back = escape.PARK_BACK[0] * settings.distance
        assert offset @ h == pytest.approx(-back, abs=1e-12)
        assert offset @ n == pytest.approx(escape.PARK_SHIFT[attempt] * 0.4, abs=1e-12)
        y = x.copy()
        y[:2] = landmark
        y[3:5] = 0.0
        y[6 + params.n:] = 0.0
        ev = potentials.evaluate(y, params, 2)
        assert ev.in_domain and ev.min_workspace_margin >= settings.margin
        assert ev.lyapunov == pytest.approx(landmark_L, rel=1e-9)
        assert star < landmark_L < math.inf
    # far from the goal there is no parking
    x[:2] = e0 - 2 * settings.distance * h
    assert escape.choose_parking(x, params, 2, settings)[0] is None


def test_a_parking_in_a_niche_keeps_the_room_the_platform_has_where_it_stalled():
    """A low rod along the heading line keeps the platform 0.4 ft from it, less than the
    escape's margin of 0.5 ft, wherever it parks on that line: the landmark keeps no less
    than the stall's own clearance (the shift towards the rod would keep 0.3, 0.2 or 0.1 ft),
    and no parking is refused for want of room the platform never had (``park_in_niche``)."""
    rod = "{start: [0.0, -12.65, 0.5], end: [20.0, -12.65, 0.5], radius: 0.2}"
    scenario = config.load_scenario(PAPER, "scenario1", f"{{spheres: [], rods: [{rod}]}}")
    params = potentials.LbcsParameters.from_scenario(scenario)
    settings = escape.EscapeSettings(mode="landmark", park_in_niche=True)
    e0 = np.asarray(params.pseudo_target, dtype=float)
    x = params.initial_state(scenario)
    x[2] = 0.0
    x[:2] = e0 + np.array([-0.05, 0.1])  # b = −0.1 ft: beside e0, away from the rod
    here = potentials.evaluate(x, params, 2)
    assert float(here.clearance[0]) == pytest.approx(0.4, abs=1e-9)
    assert float(here.clearance[0]) < settings.margin
    for attempt in range(len(escape.PARK_SHIFT)):
        landmark, landmark_L = escape.choose_parking(x, params, 2, settings, attempt)
        assert landmark is not None
        y = x.copy()
        y[:2] = landmark
        y[3:5] = 0.0
        y[6 + params.n:] = 0.0
        ev = potentials.evaluate(y, params, 2)
        assert ev.in_domain and float(ev.clearance[0]) >= float(here.clearance[0]) - 1e-12
        assert landmark[1] == pytest.approx(e0[1] + 0.1)  # the shift away from the rod
        assert (e0 - landmark) @ [1.0, 0.0] == pytest.approx(
            escape.PARK_BACK[0] * settings.distance)
        assert ev.lyapunov == pytest.approx(landmark_L, rel=1e-9)
    # without park_in_niche (the default) the margin is the escape's own: no parking here
    fixed = escape.EscapeSettings(mode="landmark")
    assert escape.choose_parking(x, params, 2, fixed)[0] is None


def test_an_unbounded_corner_is_named_as_such_in_a_violation():
    """ERRATA E5: with bound_all_corners false, L (12) has H terms for the two right corners
    only; the message of a left corner's violation says L has no barrier for it."""
    for bound in (False, True):
        scenario = config.load_scenario(
            PAPER, "scenario1", f"{{workspace: {{bound_all_corners: {str(bound).lower()}}}}}")
        params = potentials.LbcsParameters.from_scenario(scenario)
        x = params.initial_state(scenario)
        ev = potentials.evaluate(x, params, 1)
        (names,) = [names for family, names, _ in potentials.constraint_families(ev, params)
                    if family == "platform workspace"]
        noted = [bool(unbounded_note(name, params)) for name in names]  # ERRATA E5: the
        # printed H (11) bound the two right corners; the left ones only when all are bounded
        per_corner = len(names) // 4
        for k, corner in enumerate(("front-right", "rear-right", "front-left", "rear-left")):
            block = noted[k * per_corner:(k + 1) * per_corner]
            assert all(name.startswith(f"H ({corner} corner") for name in
                       names[k * per_corner:(k + 1) * per_corner])
            assert block == [not bound and k >= 2] * per_corner


def test_a_failed_escape_is_not_repeated_as_it_was():
    """An escape that returned with the nominal L not below L* marks its landmark; the next
    choice keeps AVOID_RADIUS × distance away from it, and is still lower than L*."""
    log = [
        {"kind": "start", "lyapunov_before": 50.0, "lyapunov_after": 40.0, "landmark": [1, 2]},
        {"kind": "return_arrived", "lyapunov_before": 1.0, "lyapunov_after": 55.0,
         "landmark": [1, 2]},
        {"kind": "start", "lyapunov_before": 50.0, "lyapunov_after": 40.0, "landmark": [3, 4]},
        {"kind": "return_stalled", "lyapunov_before": 30.0, "lyapunov_after": 20.0,
         "landmark": [3, 4]},
        {"kind": "park", "lyapunov_before": 0.5, "lyapunov_after": 9.0, "landmark": [5, 6]},
        {"kind": "return_arrived", "lyapunov_before": 0.2, "lyapunov_after": 9.0,
         "landmark": [5, 6]},
    ]
    assert escape.failed_landmarks(log) == [[1, 2]]  # the second one lowered L; a park rises
    params, x, star, settings = _field_start()
    first, _ = escape.choose_landmark(x, params, 1, settings, star)
    second, second_L = escape.choose_landmark(x, params, 1, settings, star, [first])
    assert second is not None
    assert math.hypot(*(second - first)) >= escape.AVOID_RADIUS * settings.distance
    assert second_L < (1 - 2 * escape.DESCENT_FRACTION) * star


#: Field 124 of the 200-field study (seed 1): law (13) with the round-1 escape stalls there
#: 0.35 ft beside the pseudo-target with the end-effector on target (no lower pose exists).
FIELD_124 = (
    "{workspace: {bound_all_corners: true}, escape: {mode: landmark}, spheres: [{center: "
    "[1.84, -11.66, 2.62], radius: 1.38}, {center: [0.26, -13.76, 2.32], radius: 1.7}], rods: "
    "[{start: [13.97, -14.62, 1.53], end: [14.19, -8.95, 1.53], radius: 0.58}, {start: "
    "[-2.43, -15.05, 0.0], end: [-2.43, -15.05, 2.2], radius: 0.25}]}"
)


def test_a_stall_beside_the_goal_is_left_by_parking_and_converges():
    result = simulate(config.load_scenario(PAPER, "scenario1", FIELD_124), crosscheck=False,
                      max_wall_time=120)
    s = result.summary
    assert s["outcome"] == "converged", s["message"]
    log = s["escape_log"]
    (k,) = [i for i, e in enumerate(log) if e["kind"] == "park"][:1]
    park, back = log[k], log[k + 1]
    params = potentials.LbcsParameters.from_scenario(result.scenario)
    # the stall it left: platform beside e0 within `distance`, the landmark on the far side
    i = int(np.searchsorted(result.time, park["time"]))
    x = result.state[i]
    e0 = np.asarray(params.pseudo_target)
    assert np.linalg.norm(x[:2] - e0) < 1.0
    h = np.array([math.cos(x[2]), math.sin(x[2])])
    along = (np.asarray(park["landmark"]) - e0) @ h  # D behind (or ahead of) e0
    distance = result.scenario.escape.distance
    assert min(abs(along + b * distance) for b in escape.PARK_BACK) < 0.05
    # the accepted rise of the nominal L is recorded: higher at the return than at the stall
    assert back["lyapunov_after"] > park["lyapunov_before"]
    # within every mode the identity holds and L never rises; D is kept
    assert max(s["lyapunov_identity_error_by_mode"].values()) <= 1e-9
    assert s["lyapunov_max_rise"] <= 1e-9 * s["lyapunov_initial"]
    assert s["min_clearance"] > 0 and s["min_workspace_margin"] > 0


@pytest.mark.parametrize("critical_points", [False, True])
def test_a_critical_point_is_escaped_only_with_critical_points(critical_points):
    """The exact switch's ring trap (ERRATA E11) is a critical point of L 1 ft from e0. By
    default the escape leaves it alone and the run ends there; with ``critical_points``
    (ERRATA E32) it is parked from like a nonholonomic stall, and since the ring is the exact
    switch's own the parking comes back to it: the cap ends the run at the same L."""
    text = (f"{{two_step: exact, escape: {{mode: landmark, max_escapes: 1, "
            f"critical_points: {str(critical_points).lower()}}}}}")
    result = simulate(config.load_scenario(PAPER, "scenario1", text), crosscheck=False,
                      max_wall_time=120)
    s = result.summary
    assert s["outcome"] == "stalled" and s["stall_kind"] == "critical_point", s["message"]
    params = potentials.LbcsParameters.from_scenario(result.scenario)
    gradient = potentials.evaluate(result.state[-1], params, int(result.phase[-1])).gradient
    forces = diagnosis.rest_forces(gradient, result.state[-1], params.robot.axle_distance)
    assert np.linalg.norm(forces.position) < diagnosis.CRITICAL_GRADIENT
    if not critical_points:
        assert s["escapes"] == 0
        assert "not escaped: the stall is a critical point of L" in s["message"]
        return
    (park, back) = s["escape_log"]
    assert park["kind"] == "park" and back["kind"].startswith("return_")
    # it parked from the critical point: ∇L there below the threshold, beside e0
    i = int(np.searchsorted(result.time, park["time"]))
    x = result.state[i]
    at_park = potentials.evaluate(x, params, int(result.phase[i])).gradient
    assert np.linalg.norm(diagnosis.rest_forces(at_park, x, params.robot.axle_distance)
                          .position) < diagnosis.CRITICAL_GRADIENT
    assert np.linalg.norm(x[:2] - params.pseudo_target) < result.scenario.escape.distance
    assert "the escape cap was reached (1 of max_escapes 1)" in s["message"]
    assert s["lyapunov_final"] == pytest.approx(park["lyapunov_before"], rel=1e-3)
    assert max(s["lyapunov_identity_error_by_mode"].values()) <= 1e-9


def test_a_platform_is_held_at_rest_or_near_its_progress_mark():
    scenario = config.load_scenario(PAPER, "scenario1")
    P = potentials.LbcsParameters.from_scenario(scenario)
    x = P.initial_state(scenario)
    assert escape.platform_at_rest(x, P) and escape.platform_held(x, x[:2] + 10.0, P)
    x[3] = 0.3 * P.v_max  # moving, or chattering across a kink (ERRATA E7)
    assert not escape.platform_at_rest(x, P)
    near = x[:2] + [0.6 * escape.HELD_DISTANCE, 0.0]
    far = x[:2] + [0.0, 1.5 * escape.HELD_DISTANCE]
    assert escape.platform_held(x, near, P) and not escape.platform_held(x, far, P)


#: Field 67 of the 200-field study (seed 1, all corners bounded): rod 2 stands parallel to the
#: platform's front face, where the minimum distance has a kink (ERRATA E7); law (13) holds
#: the heading on the kink and its steering chatters there, the error-controlled steps shrink
#: without end, and the run used to crawl into the wall-time limit at t = 3 s.
FIELD_67 = (
    "{workspace: {bound_all_corners: true}, escape: {mode: landmark}, spheres: [{center: [1.48, "
    "-7.07, 2.68], radius: 1.72}, {center: [15.28, 11.34, 1.48], radius: 1.65}], rods: [{start: "
    "[-17.14, -12.57, 0.0], end: [-17.14, -12.57, 9.5], radius: 1.16}, {start: [-9.51, 2.88, "
    "0.75], end: [-7.48, 11.88, 0.75], radius: 1.46}], simulation: {minimum_step_size: 0.001}}"
)


@pytest.mark.slow
def test_a_stall_on_a_kink_ends_stalled_where_the_escape_gives_up():
    """With the minimum step the chattering costs 1 ms steps; the escape's check sees the
    platform held and finds no landmark, and the run ends stalled, not at a time limit."""
    scenario = config.load_scenario(PAPER, "scenario1", FIELD_67)
    result = simulate(scenario, "field67", crosscheck=False, max_wall_time=120.0)
    s = result.summary
    assert s["outcome"] == "stalled", s["message"]
    assert "no feasible landmark" in s["message"]
    # held, not at rest: the steering chatters while the platform stays put
    last = result.time > result.time[-1] - 5.0
    assert np.ptp(result.state[last, 0]) < escape.HELD_DISTANCE
    assert np.ptp(result.state[last, 1]) < escape.HELD_DISTANCE
    varpi_max = potentials.LbcsParameters.from_scenario(scenario).varpi_max
    assert np.abs(result.state[last, 4]).max() > escape.REST_SPEED_RATIO * varpi_max
    assert s["steps"] < 1.2 * s["final_time"] / 1e-3  # steps of 1 ms, nearly all


def test_a_stall_escaped_twice_in_vain_is_not_escaped_again():
    """Failed escapes (the nominal L back at or above L*) from a stall at the same L (within
    0.5 %) are counted; at two the stall is refused for good, which ends the run stalled."""
    def switch(t, kind, before, after):
        return {"time": t, "kind": kind, "lyapunov_before": before, "lyapunov_after": after,
                "landmark": [0.0, 0.0]}

    log = [
        switch(1.0, "start", 100.0, 9.0), switch(5.0, "return_stalled", 8.0, 101.0),
        switch(9.0, "start", 100.3, 9.0), switch(12.0, "return_timeout", 8.5, 100.5),
        switch(20.0, "start", 50.0, 5.0), switch(25.0, "return_descended", 4.0, 40.0),
    ]
    assert escape.failed_escapes_from(log, 100.2) == 2
    assert escape.failed_escapes_from(log, 100.6) == 1  # 100.0 is 0.6 % away
    assert escape.failed_escapes_from(log, 50.0) == 0  # that escape lowered L
    assert escape.MAX_FAILED_REVISITS == 2
    assert escape.REFUSED_REVISITED in escape.FINAL_REFUSALS
    assert escape.REFUSED_UNRESOLVED not in escape.FINAL_REFUSALS  # a moving platform: later


# ---- the escapes of a leg of the route (ERRATA E29) -----------------------------------------


def _leg_controller(params, escape_settings, replans: int, **route) -> LbcsController:
    """A controller with the escape and a route of the pseudo-target alone (law (13) as
    without a route), planned again at most ``replans`` times (``route``: more settings)."""
    from lbcs_drake.model.route import RouteSettings

    settings = RouteSettings(mode="plan", replans=replans, **route)
    return LbcsController(params, escape_settings=escape_settings,
                          route=(settings, np.array([params.pseudo_target])))


def _leg_run(per_leg: int, replans: int, duration: float = 90.0, **route) -> dict:
    """Field 2, where law (13) stalls, with escapes too short to leave the stall (landmarks
    0.5 ft away, 0.5 s each) and :func:`_leg_controller`, in a plain Simulator: the records
    of the route and of the escape at ``duration``, and the waypoints then in force
    (``route_waypoints``)."""
    scenario = _field(f"{{mode: landmark, max_escapes: 5, distance: 0.5, max_duration: 0.5, "
                      f"max_per_leg: {per_leg}}}")
    params = potentials.LbcsParameters.from_scenario(scenario)
    controller = _leg_controller(
        params, escape.EscapeSettings.from_config(scenario.escape), replans, **route)
    diagram, _ = build_diagram(scenario, controller=controller)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    simulator.AdvanceTo(duration)
    context = controller.GetMyContextFromRoot(simulator.get_context())
    records = controller.summary_records(context)
    records["route_waypoints"] = np.array(controller.query("route_waypoints", context))
    return records


def _times(log, *kinds) -> list[float]:
    return [r["time"] for r in log if r["kind"] in kinds]


def _per_leg(records) -> tuple[list[float], list[float], list[int]]:
    """(the times of the plans made again, of the escape starts, the starts in each leg
    between those plans) from a run's records."""
    replans = _times(records["route_log"], "replan")
    starts = _times(records["escape_log"], "start", "park")
    bounds = [0.0, *replans, math.inf]
    return replans, starts, [sum(a <= t < b for t in starts) for a, b in zip(bounds, bounds[1:])]


def test_a_leg_whose_escapes_are_spent_is_planned_again_while_plans_are_left():
    """With ``max_per_leg: 1`` a second stall in one leg is refused and the route plans again
    from there, while plans are left; without the limit a leg has more; with no plan to make
    the limit changes nothing."""
    limited, free = _leg_run(1, 2), _leg_run(0, 2)
    replans, starts, per_leg = _per_leg(limited)
    assert len(replans) == 2, (replans, starts)
    # one escape in each of the first two legs; after the last plan the limit is off
    assert per_leg[:2] == [1, 1] and per_leg[2] >= 2, per_leg
    # each plan made again comes at a stall after its leg's one escape (a check period on)
    for start, replan in zip(starts, replans):
        assert replan > start + 0.5
    # without the limit a leg has two escapes before its plan is made again (two failed
    # escapes from one stall give up, E16)
    free_replans, _, free_per_leg = _per_leg(free)
    assert len(free_replans) == 2 and max(free_per_leg[:2]) >= 2, free_per_leg
    assert free["escape_log"][:2] == limited["escape_log"][:2]  # the same first escape
    # no plan to make again: the limit never refuses, the run is the run without it
    once, plain = _leg_run(1, 0), _leg_run(0, 0)
    assert once["escape_log"] == plain["escape_log"] and once["route_log"] == plain["route_log"]
    assert len(plain["escape_log"]) >= 4


def test_a_leg_limit_gives_up_only_while_a_route_can_plan_again():
    """A leg's spent escapes are a final refusal while the route can plan again; once it
    cannot (its plans made, or no way found) they are not, and the next stall is escaped."""
    from lbcs_drake.systems.modes.escape import REFUSAL

    params = _field_start()[0]
    verdicts = {}
    for replans in (0, 2):
        controller = _leg_controller(
            params, escape.EscapeSettings(mode="landmark", max_per_leg=1), replans)
        context = controller.CreateDefaultContext()
        (group,) = [g for g in controller.mode_groups if isinstance(g, Escape)]
        book = context.get_discrete_state(group.book_index).CopyToVector()
        for refusal in (escape.REFUSED_LEG, escape.REFUSED_CAP):
            book[REFUSAL] = refusal
            context.SetDiscreteState(group.book_index, book)
            verdicts[replans, refusal] = (group.gave_up(context), controller.can_recover(context))
    assert verdicts[2, escape.REFUSED_LEG] == (True, True)
    assert verdicts[0, escape.REFUSED_LEG] == (False, False)
    assert verdicts[0, escape.REFUSED_CAP] == (True, False)  # the cap gives up regardless
    assert escape.REFUSED_LEG in escape.FINAL_REFUSALS
    assert escape.REFUSALS[escape.REFUSED_LEG] == "the escapes of this leg of the route were spent"
    with pytest.raises(config.ScenarioError, match="escape.max_per_leg: must be at least 0"):
        config.load_scenario(text="{escape: {max_per_leg: -1}}")
