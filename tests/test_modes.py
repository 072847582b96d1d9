"""The controller's mode groups (lbcs_drake.systems.modes): what each declares, that a group
defined here plugs in beside them without touching them, and the structure's own rules."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from lbcs_drake import config
from lbcs_drake.model import damping, potentials
from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems import modes
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.modes.base import ModeGroup, PseudoTarget
from lbcs_drake.systems.modes.escape import ESCAPING, MARK_LYAPUNOV, MARK_TIME, Escape
from lbcs_drake.systems.modes.latch import PHASE, Latch

PAPER = config.DEFAULT_SCENARIO_FILE
SYSTEMS = Path(__file__).resolve().parent.parent / "lbcs_drake" / "systems"


def _params(text=None) -> LbcsParameters:
    return LbcsParameters.from_scenario(config.load_scenario(PAPER, "scenario1", text))


def _all_on(params, **kwargs):
    return LbcsController(params, escape_settings=EscapeSettings(mode="landmark", max_escapes=3),
                          barrier_ratchet=0.5, damping_settings=DampingSettings(boost=4.0),
                          **kwargs)


def _inside_disc(params):
    """The start pose moved to the pseudo-target, at rest: inside the switch disc."""
    x = params.initial_state(config.load_scenario(PAPER, "scenario1"))
    x[0:2] = params.pseudo_target
    return x


# ---- the scheme's groups ----------------------------------------------------------------------


def test_every_group_declares_its_discrete_state_in_order():
    P = _params()
    controller = _all_on(P)
    context = controller.CreateDefaultContext()
    assert [type(g) for g in controller.mode_groups] == [
        Latch, Escape, modes.DampingBoost, modes.BarrierRatchet]
    # the layouts the modules document: (phase, switch time, L before, L after); the escape's
    # mode (7) and bookkeeping (9 + room for 2 records of 6 fields per escape); the boost's
    # (3 + room for 2 records of 3 fields per boost); one ratchet mark per barrier family
    sizes = [4, 7, 9 + 2 * 3 * 6, 3 + 2 * damping.MAX_BOOSTS * 3, 6]
    assert context.num_discrete_state_groups() == len(sizes)
    assert [context.get_discrete_state(i).size() for i in range(5)] == sizes
    latch, escape, boost, ratchet = controller.mode_groups
    assert (latch.index, escape.mode_index, escape.book_index, boost.index, ratchet.index) == (
        0, 1, 2, 3, 4)
    np.testing.assert_array_equal(context.get_discrete_state(0).CopyToVector()[:1], [1.0])
    assert np.all(np.isinf(context.get_discrete_state(4).CopyToVector()))
    assert controller.phase(context) == 1 and not controller.escaping(context)
    assert not controller.boosted(context) and controller.escape_log(context) == []


SPHERE = "{center: [-10.0, 12.0, 1.0], radius: 1.0}"


@pytest.mark.parametrize("obstacles, families", [  # scenario 1 has one rod and no sphere
    (f"{{spheres: [{SPHERE}]}}", 6), (None, 5), (f"{{spheres: [{SPHERE}], rods: []}}", 5),
    ("{rods: []}", 4)])
def test_the_active_witnesses_follow_the_modes(obstacles, families):
    """Phase 1: the switch disc and one ratchet witness per family present (the sphere and
    rod families only with such obstacles); escaping: the escape's two returns instead of the
    disc; phase 2, not escaping: the ratchet's alone."""
    P = _params(obstacles)
    controller = _all_on(P)
    latch, escape, _, _ratchet = controller.mode_groups
    context = controller.CreateDefaultContext()
    ratchets = controller.GetWitnessFunctions(context)[1:]
    assert len(ratchets) == families

    def active():
        return controller.GetWitnessFunctions(context)

    assert active()[0] is latch.witness and len(active()) == 1 + families
    mode = context.get_discrete_state(escape.mode_index).CopyToVector()
    mode[ESCAPING] = 1.0
    context.SetDiscreteState(escape.mode_index, mode)
    descended, arrived = escape.return_witnesses
    assert active()[0] is descended and active()[1] is arrived
    assert len(active()) == 2 + families
    mode[ESCAPING] = 0.0
    context.SetDiscreteState(escape.mode_index, mode)
    phase = context.get_discrete_state(latch.index).CopyToVector()
    phase[PHASE] = 2.0
    context.SetDiscreteState(latch.index, phase)
    assert len(active()) == families and all(w in ratchets for w in active())


def test_no_group_option_and_a_fixed_phase_leave_no_discrete_state():
    P = _params()
    for phase in (1, 2):
        controller = LbcsController(P, fixed_phase=phase)
        context = controller.CreateDefaultContext()
        assert controller.mode_groups == ()
        assert context.num_discrete_state_groups() == 0
        assert controller.GetWitnessFunctions(context) == []
        assert controller.summary_records(context) == {}
        assert controller.switch_record(context) == pytest.approx((np.nan,) * 3, nan_ok=True)
    assert [type(g) for g in LbcsController(P).mode_groups] == [Latch]
    assert LbcsController(_params("{two_step: exact}")).mode_groups == ()


def test_the_latch_switch_gives_the_escape_a_new_progress_mark():
    """Starting inside the disc, the latch switches at t = 0 and the escape, told of the
    switch, marks its progress at phase 2's L there."""
    P = _params()
    controller = LbcsController(P, escape_settings=EscapeSettings(mode="landmark"))
    x = _inside_disc(P)
    simulator = Simulator(controller)
    context = simulator.get_mutable_context()
    controller.GetInputPort("state").FixValue(context, x)
    simulator.Initialize()
    _, escape = controller.mode_groups
    assert controller.phase(context) == 2
    book = context.get_discrete_state(escape.book_index).CopyToVector()
    assert book[MARK_TIME] == 0.0
    assert book[MARK_LYAPUNOV] == pytest.approx(potentials.lyapunov(x, P, 2), rel=1e-12)
    time, before, _ = controller.switch_record(context)
    assert time == 0.0 and before == pytest.approx(potentials.lyapunov(x, P, 1), rel=1e-12)
    assert controller.mode(context)[2] == 1.0  # one switch of the L in force: the latch's


# ---- a group defined here ---------------------------------------------------------------------


class Counter(ModeGroup):
    """Counts its periodic calls and remembers the last switch of the L in force it heard,
    in a discrete state (count, switch time, L after)."""

    ANSWERS = RECORDS = ("count_log",)

    def __init__(self, period: float):
        self._period = period

    def declare(self, controller):
        super().declare(controller)
        self.index = controller.DeclareDiscreteState(np.array([0.0, np.nan, np.nan]))
        controller.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._tick)

    def _tick(self, context, state):
        vector = state.get_mutable_discrete_state(self.index)
        vector.SetAtIndex(0, vector.GetAtIndex(0) + 1.0)
        return EventStatus.Succeeded()

    def on_switch(self, context, state, time, lyapunov, x):
        state.get_mutable_discrete_state(self.index).SetAtIndex(1, time)
        state.get_mutable_discrete_state(self.index).SetAtIndex(2, lyapunov)

    def count_log(self, context):
        count, time, lyapunov = context.get_discrete_state(self.index).CopyToVector()
        return {"calls": int(count), "switch": (float(time), float(lyapunov))}


class Target(ModeGroup):
    """Moves the pseudo-target to a fixed point, always (no state)."""

    def __init__(self, point):
        self._point = (float(point[0]), float(point[1]))

    def law(self, context, law):
        return law.changed(PseudoTarget(self._point))


def test_a_counting_group_plugs_in_and_its_records_are_merged():
    P = _params()
    counter = Counter(0.25)
    controller = LbcsController(P, extra_groups=[counter])
    plain = LbcsController(P)
    assert controller.mode_groups[-1] is counter and type(controller.mode_groups[0]) is Latch
    assert counter.index == plain.CreateDefaultContext().num_discrete_state_groups()
    x = _inside_disc(P)
    simulator = Simulator(controller)
    context = simulator.get_mutable_context()
    controller.GetInputPort("state").FixValue(context, x)
    simulator.AdvanceTo(1.1)
    records = controller.summary_records(context)
    assert records["count_log"]["calls"] == 5  # t = 0, 0.25, 0.5, 0.75, 1
    # it heard the latch's switch at the start: L of phase 2 at x
    assert records["count_log"]["switch"] == pytest.approx((0.0, potentials.lyapunov(x, P, 2)),
                                                           rel=1e-12)
    assert records["switch_record"][0] == 0.0 and controller.phase(context) == 2
    assert controller.query("count_log", context) == records["count_log"]
    # the scalar conversion and Clone declare copies of it
    for other in (controller.ToAutoDiffXd(), controller.Clone()):
        assert type(other.mode_groups[-1]) is Counter and other.mode_groups[-1] is not counter
        assert (other.CreateDefaultContext().num_discrete_state_groups()
                == context.num_discrete_state_groups())
    with pytest.raises(ValueError, match="declared on a controller already"):
        LbcsController(P, extra_groups=[counter])
    with pytest.raises(ValueError, match="two mode groups answer 'count_log'"):
        LbcsController(P, extra_groups=[Counter(1.0), Counter(2.0)])


def test_a_group_that_moves_the_pseudo_target_changes_the_law_in_force_and_the_nominal():
    """The control and L against the NumPy reference with e0 replaced; with the damping boost
    after it, δ is boosted as well."""
    P = _params()
    point = P.pseudo_target + np.array([-3.0, 2.0])
    moved = dataclasses.replace(P, pseudo_target=point)
    x = _moving(P)
    for boost in (None, DampingSettings(boost=3.0)):
        controller = LbcsController(P, damping_settings=boost, extra_groups=[Target(point)])
        context = controller.CreateDefaultContext()
        controller.GetInputPort("state").FixValue(context, x)
        expected = moved
        if boost is not None:  # enter the boost by hand
            group = controller.mode_groups[1]
            vector = context.get_discrete_state(group.index).CopyToVector()
            vector[0] = 1.0
            context.SetDiscreteState(group.index, vector)
            expected = dataclasses.replace(moved, convergence=3.0 * P.convergence)
        reference = potentials.evaluate(x, expected, 1)
        control = controller.GetOutputPort("control").Eval(context)
        np.testing.assert_allclose(control, reference.control, rtol=1e-9, atol=1e-12)
        assert controller.nominal_evaluation(context).lyapunov == pytest.approx(
            potentials.lyapunov(x, moved, 1), rel=1e-12)
        np.testing.assert_array_equal(controller.params_in_force(context).pseudo_target, point)
    plain = LbcsController(P)
    context = plain.CreateDefaultContext()
    plain.GetInputPort("state").FixValue(context, x)
    assert not np.allclose(plain.GetOutputPort("control").Eval(context), reference.control)


class Route(ModeGroup):
    """A route of waypoints: the pseudo-target is the current waypoint until the platform
    comes within ``radius`` of it; the last one is the scheme's e0. State: (index, the
    switch times)."""

    ANSWERS = RECORDS = ("route_log",)

    def __init__(self, waypoints, radius: float):
        self._waypoints = [(float(w[0]), float(w[1])) for w in waypoints]
        self._radius = radius

    def declare(self, controller):
        super().declare(controller)
        self._index = controller.DeclareDiscreteState(
            np.array([0.0] + [np.nan] * len(self._waypoints)))
        self._witness = self._make_witness("route: platform at the waypoint", self._guard,
                                           self._next)

    def law_tickets(self):
        return {self._controller.discrete_state_ticket(self._index)}

    def _current(self, context) -> int:
        return int(context.get_discrete_state(self._index).GetAtIndex(0))

    def law(self, context, law):
        k = self._current(context)
        return law.changed(PseudoTarget(self._waypoints[k])) if k < len(self._waypoints) else law

    def witnesses(self, context):
        return [self._witness] if self._current(context) < len(self._waypoints) else []

    def switches(self, context):
        return float(self._current(context))

    def _guard(self, context):
        x = self._state_port.Eval(context)
        w = self._waypoints[self._current(context)]
        return math.hypot(x[0] - w[0], x[1] - w[1]) - self._radius

    def _next(self, context, event, state):
        k = self._current(context)
        vector = state.get_mutable_discrete_state(self._index)
        vector.SetAtIndex(0, k + 1.0)
        vector.SetAtIndex(1 + k, context.get_time())
        return EventStatus.Succeeded()

    def route_log(self, context):
        vector = context.get_discrete_state(self._index).CopyToVector()
        return [{"time": float(t), "waypoint": list(w)}
                for t, w in zip(vector[1:], self._waypoints) if math.isfinite(t)]


def test_a_route_group_switches_its_waypoint_by_a_witness():
    """The platform heads for a waypoint off the straight line, switches to e0 on the circle
    around it (localised by the witness), and the mode port counts the switch."""
    scenario = config.load_scenario(PAPER, "scenario1", "{simulation: {duration: 30}}")
    P = LbcsParameters.from_scenario(scenario)
    start = P.initial_state(scenario)[:2]
    waypoint = 0.5 * (start + P.pseudo_target) + np.array([4.0, -4.0])
    controller = LbcsController(P, extra_groups=[Route([waypoint], radius=1.0)])
    diagram, handles = build_diagram(scenario, controller=controller)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-6)
    simulator.AdvanceTo(25.0)
    root = simulator.get_context()
    log = controller.summary_records(controller.GetMyContextFromRoot(root))["route_log"]
    assert len(log) == 1, log
    t = log[0]["time"]
    data = handles.loggers["state"].FindLog(root)
    time, xy = data.sample_times(), data.data()[:2].T
    distance = np.hypot(*(xy - waypoint).T)
    before = time < t - 1e-9
    assert distance[before].min() > 1.0 - 1e-6  # not on the circle before the switch
    assert np.interp(t, time, distance) == pytest.approx(1.0, abs=0.05)
    mode = handles.loggers["mode"].FindLog(root)
    after = mode.sample_times() > t + 1e-9
    assert np.all(mode.data()[2][after] >= 1.0) and np.all(mode.data()[2][~after] <= 1.0)
    # after the switch the platform heads for e0
    assert np.hypot(*(xy[-1] - P.pseudo_target)) < np.hypot(*(xy[time <= t][-1] - P.pseudo_target))


def _moving(P):
    x = P.initial_state(config.load_scenario(PAPER, "scenario1"))
    x[3:5] = [0.3 * P.v_max, -0.2 * P.varpi_max]
    return x


# ---- the structure -----------------------------------------------------------------------------


def _classes(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ClassDef):
            yield node.name, node.end_lineno - node.lineno + 1


@pytest.mark.parametrize("path", [SYSTEMS / "controller.py",
                                  *sorted((SYSTEMS / "modes").glob("*.py"))],
                         ids=lambda p: p.name)
def test_no_class_is_over_300_lines(path):
    long = {name: n for name, n in _classes(path) if n > 300}
    assert not long, long


def _imported(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return found


def test_the_controller_names_no_group_and_no_group_names_another():
    groups = {p.stem for p in (SYSTEMS / "modes").glob("*.py")} - {"__init__", "base"}
    assert {"latch", "escape", "boost", "ratchet"} <= groups
    names = {  # every ModeGroup the group modules define
        node.name for g in groups for node in ast.walk(ast.parse(
            (SYSTEMS / "modes" / f"{g}.py").read_text()))
        if isinstance(node, ast.ClassDef) and any(
            getattr(b, "id", None) in ("ModeGroup", "SingleGroupMode") for b in node.bases)}
    assert {"Latch", "Escape", "DampingBoost", "BarrierRatchet"} <= names
    tree = ast.parse((SYSTEMS / "controller.py").read_text())
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    used |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not used & names
    assert not {f"lbcs_drake.systems.modes.{g}" for g in groups} & _imported(
        SYSTEMS / "controller.py")
    for group in groups:
        others = {f"lbcs_drake.systems.modes.{g}" for g in groups - {group}}
        assert not others & _imported(SYSTEMS / "modes" / f"{group}.py"), group
