"""The run monitor's checks (lbcs_drake.run.monitor), each alone, on hand-made steps."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run import monitor

PAPER = config.DEFAULT_SCENARIO_FILE


@pytest.fixture(scope="module")
def params():
    return LbcsParameters.from_scenario(config.load_scenario(PAPER, "scenario1"))


def _ev(**values):
    fields = {"pseudo_target_distance": 3.0, "end_effector_error": 2.0,
              "clearance": np.ones(0), "min_workspace_margin": 1.0, "min_joint_margin": 1.0}
    fields.update(values)
    return types.SimpleNamespace(**fields)


def _state(params, v=0.0, varpi=0.0, omega=0.0, p=None):
    x = [0.0] * StateIndex(params.n).size
    x[0:2] = list(params.pseudo_target) if p is None else p
    x[3], x[4] = v, varpi
    x[StateIndex(params.n).omega] = [omega] * (params.n + 1)
    return x


def test_a_constant_l_stalls_after_the_stall_time_and_a_switch_restarts_the_window():
    stall = monitor.LyapunovStall(stall_time=2.0)
    ev = _ev()
    for k in range(20):  # 0 … 1.9 s at L = 5, dissipating nothing
        assert stall.check(0.1 * k, 5.0, 0.0, ev, (1, 0.0)) == ""
    assert stall.check(2.0, 5.0, 0.0, ev, (1, 0.0)).startswith("stalled at t = 2.0 s: L = 5")
    assert stall.check(2.1, 5.0, 0.0, ev, (1, 1.0)) == ""  # a new segment: a new window
    assert stall.check(4.0, 5.0, 0.0, ev, (1, 1.0)) == ""  # one sample 1.9 s old
    assert stall.check(4.2, 5.0, 0.0, ev, (1, 1.0)) != ""


def test_a_falling_l_or_a_dissipating_motion_is_no_stall_unless_held():
    falling, dissipating, held = (monitor.LyapunovStall(1.0) for _ in range(3))
    ev = _ev()
    for k in range(12):
        t = 0.1 * k
        # L falls by 1 % per second: 10 times the stall's 0.1 %
        assert falling.check(t, 5.0 * (1 - 0.01 * t), 0.0, ev, (1, 0.0)) == ""
        # L stays, but the motion dissipates 1 per second (20 % of L)
        assert dissipating.check(t, 5.0, -1.0, ev, (1, 0.0)) == ""
        note = held.check(t, 5.0, -1.0, ev, (1, 0.0), True)
    assert note.startswith("stalled")  # held: the dissipation does not count (E16)


def test_a_stall_on_a_route_gives_the_distance_to_the_pseudo_target_and_to_the_e0_in_force(
        params):
    """Where the L in force attracts the platform to a waypoint, the message's platform
    distance is the pseudo-target's (the summary's ``platform_error``), with the waypoint's
    beside it; where they agree it is said once, as before."""
    check = monitor.Convergence(params, 0.1)
    x = _state(params, p=[params.pseudo_target[0] - 6.0, params.pseudo_target[1] + 8.0])
    assert check.platform_error(x) == pytest.approx(10.0)
    messages = []
    for position in (x, [params.pseudo_target[0] + 3.0, params.pseudo_target[1]]):
        stall = monitor.LyapunovStall(1.0, params.pseudo_target)
        for k in range(11):
            note = stall.check(0.1 * k, 5.0, 0.0, _ev(pseudo_target_distance=3.0), (1, 0.0),
                               position=position)
        messages.append(note)
    assert "platform 10 ft from the pseudo-target (3 ft from the e0 of the L in force), " \
        "end-effector 2 ft from the target" in messages[0]
    assert "platform 3 ft from the pseudo-target, end-effector 2 ft" in messages[1]


def test_a_rest_away_from_the_goal_stalls_and_a_motion_resets_it(params):
    omega = StateIndex(params.n).omega
    rest = monitor.RestStall(stall_time=1.0, tolerance=0.1, omega=omega)
    ev = _ev()
    still = _state(params, p=[0.0, 0.0])
    moving = _state(params, v=0.5, p=[0.0, 0.0])
    assert rest.check(0.0, still, ev, 1) == ""
    assert rest.check(0.5, moving, ev, 1) == ""  # a speed above the tolerance: not at rest
    assert rest.check(0.6, still, ev, 1) == ""
    assert rest.check(1.5, still, ev, 1) == ""  # at rest for 0.9 s only
    assert "at rest (every speed below 0.1) for the last 1.0 s" in rest.check(1.6, still, ev, 1)


def test_convergence_asks_for_both_errors_and_every_speed_below_the_tolerance(params):
    tolerance = 0.1
    check = monitor.Convergence(params, tolerance)
    near = _ev(end_effector_error=0.05)
    e0 = list(params.pseudo_target)
    assert check.reached(_state(params, p=[e0[0] + 0.06, e0[1] + 0.07]), near)  # 0.092 ft
    assert not check.reached(_state(params, p=[e0[0] + 0.08, e0[1] + 0.07]), near)  # 0.106
    assert not check.reached(_state(params), _ev(end_effector_error=0.1))
    for speeds in ({"v": -0.1}, {"varpi": 0.1}, {"omega": 0.1}):
        assert not check.reached(_state(params, **speeds), near), speeds
    assert check.time is None
    message = check.arrive(12.5, np.array(_state(params)), near)
    assert check.time == 12.5 and message.startswith("converged at t = 12.5 s: platform error 0 ft")


def test_the_extrema_keep_the_minima_and_the_largest_speed_ratio(params):
    extrema = monitor.Extrema(params)
    q = params.num_obstacles
    extrema.track(_state(params, v=0.5 * params.v_max), _ev(
        clearance=np.arange(1.0, q + 1.0), min_workspace_margin=3.0, min_joint_margin=0.5))
    extrema.track(_state(params, omega=-0.25 * params.u_max), _ev(
        clearance=np.full(q, 1.5), min_workspace_margin=4.0, min_joint_margin=0.2))
    np.testing.assert_array_equal(extrema.min_clearance, np.minimum(np.arange(1.0, q + 1.0), 1.5))
    assert (extrema.min_workspace_margin, extrema.min_joint_margin) == (3.0, 0.2)
    assert extrema.max_speed_ratio == pytest.approx(0.5, abs=1e-15)


def test_the_wall_clock_runs_from_its_start_and_only_with_a_limit():
    assert not monitor.WallClock(None).expired()
    clock = monitor.WallClock(1e-9)
    assert not clock.expired()  # not started
    clock.start()
    while not clock.expired():
        pass
    assert clock.message(3.0) == "wall-time limit 1e-09 s reached at t = 3.0 s"


def test_the_escape_note_says_why_no_escape_left_the_stall():
    status = {"enabled": True, "escapes": 5, "max_escapes": 5, "refusal": ""}
    assert monitor.escape_note(status) == "; the escape cap was reached (5 of max_escapes 5)"
    status.update(escapes=2, refusal="critical point")
    assert monitor.escape_note(status) == "; not escaped: critical point (2 escapes so far)"
    assert monitor.escape_note({**status, "refusal": ""}) == "; 2 escapes so far"
    assert monitor.escape_note({**status, "enabled": False}) == ""


def test_the_largest_speed_reads_lists_and_arrays_alike(params):
    omega = StateIndex(params.n).omega
    x = _state(params, v=-0.3, varpi=0.2, omega=0.1)
    x[omega.start + 1] = -0.7
    assert monitor.largest_speed(x, omega) == monitor.largest_speed(np.array(x), omega) == 0.7
    assert math.isclose(monitor.largest_speed(_state(params, v=-0.3), omega), 0.3)
