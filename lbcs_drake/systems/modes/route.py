"""The route: the platform driven along waypoints planned through free space (ERRATA E23).

With ``route: {mode: plan}`` the run plans the platform's way from its start to the
pseudo-target before it starts (:func:`lbcs_drake.model.route.plan_route`). This group makes
the phase-1 target of the nominal L the current waypoint; a witness function switches to the
next one when the platform comes within ``waypoint_radius`` of it, and the last waypoint is the
pseudo-target itself, where the two-step switch applies as without a route. Within each
waypoint's mode L is the paper's L (12) with that waypoint as e0, so dL/dt equals the
dissipation there; every switch is recorded (``route_log``).

When another group gives up (the escape finds a stall it cannot leave) the route plans again
from where the platform stands, at most ``replans`` times: until then it tells the controller
it can still recover (:meth:`Route.recovers`), and the new route is a switch of the L in force
that every group hears.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake.model.potentials import LbcsParameters, SpeedRatio
from lbcs_drake.model.problem import plan_way
from lbcs_drake.model.route import RouteSettings
from lbcs_drake.systems.modes.base import (
    Law,
    PseudoTarget,
    SingleGroupMode,
    append_record,
    read_records,
    value,
)

#: Elements of the route's discrete group: the current waypoint, how many there are, the
#: plans made in the run (the first included), the record count; then the waypoints (x, y)
#: from WAYPOINTS on, the radius of each (ERRATA E26), the switch records, and with
#: ``avoid_stalled`` the waypoints stalled on, one (x, y) per plan made again (NaN where
#: none, ERRATA E31).
CURRENT, COUNT, PLANS, RECORD_COUNT, WAYPOINTS = range(5)
#: Room for this many waypoints in the context (a longer plan is thinned further).
MAX_WAYPOINTS = 96
#: Room for this many switch records.
MAX_RECORDS = 256
#: Fields of one switch record: kind 0 a waypoint reached, 1 a new plan.
RECORD_FIELDS = ("time", "kind", "waypoint", "lyapunov_before", "lyapunov_after")
SWITCH_KINDS = ("waypoint", "replan")


def _fit(waypoints: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most :data:`MAX_WAYPOINTS` waypoints and their radii: evenly dropped from a longer
    plan, the last (the pseudo-target) kept."""
    waypoints = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    if len(waypoints) <= MAX_WAYPOINTS:
        return waypoints, radii
    keep = np.unique(np.linspace(0, len(waypoints) - 1, MAX_WAYPOINTS).round().astype(int))
    return waypoints[keep], radii[keep]


class Route(SingleGroupMode):
    """The route: one discrete group (current waypoint, count, plans, records, waypoints).

    Args:
        params: the scheme's parameters (obstacles, workspace, the pseudo-target).
        settings: the route's settings (mode ``plan``).
        waypoints: (K, 2) the first plan's waypoints, the pseudo-target last.
        radii: (K,) within this of each waypoint the next takes over [ft]; None: the
            settings' ``waypoint_radius`` for all.
    """

    ANSWERS = ("route_log", "route_waypoints", "stalled_waypoints")
    RECORDS = ("route_log",)

    def __init__(self, params: LbcsParameters, settings: RouteSettings, waypoints, radii=None):
        self._params = params
        self._settings = settings
        self._speed_ratio = SpeedRatio(params)
        self._waypoints, self._radii = _fit(waypoints, self._radii_of(waypoints, radii))
        if len(self._waypoints) == 0:
            raise ValueError("a route needs at least one waypoint (the pseudo-target)")

    def _radii_of(self, waypoints, radii) -> np.ndarray:
        count = len(np.asarray(waypoints).reshape(-1, 2))
        if radii is None:
            return np.full(count, float(self._settings.waypoint_radius))
        return np.asarray(radii, dtype=float)

    def declare(self, controller) -> None:
        super().declare(controller)
        self._radii_at = WAYPOINTS + 2 * MAX_WAYPOINTS
        self._records_at = self._radii_at + MAX_WAYPOINTS
        self._stalled_at = self._records_at + MAX_RECORDS * len(RECORD_FIELDS)
        self._stalled_size = (2 * max(0, int(self._settings.replans))
                              if self._settings.avoid_stalled else 0)
        group = np.full(self._stalled_at + self._stalled_size, np.nan)
        group[[CURRENT, COUNT, PLANS, RECORD_COUNT]] = 0.0, len(self._waypoints), 1.0, 0.0
        group[WAYPOINTS : WAYPOINTS + self._waypoints.size] = self._waypoints.ravel()
        group[self._radii_at : self._radii_at + len(self._radii)] = self._radii
        self._index = controller.DeclareDiscreteState(group)
        self._witness = self._make_witness(
            "route: platform at its waypoint", self._arrived_guard, self._arrived)
        controller.DeclarePeriodicUnrestrictedUpdateEvent(
            self._settings.check_period, 0.0, self._check)

    @property
    def witness(self):
        """The witness function of the waypoint in force."""
        return self._witness

    def _current(self, context) -> tuple[int, int]:
        group = context.get_discrete_state(self._index)
        return int(value(group.GetAtIndex(CURRENT))), int(value(group.GetAtIndex(COUNT)))

    def _point(self, context, k: int) -> tuple[float, float]:
        group = context.get_discrete_state(self._index)
        return (value(group.GetAtIndex(WAYPOINTS + 2 * k)),
                value(group.GetAtIndex(WAYPOINTS + 2 * k + 1)))

    def _leading(self, context) -> bool:
        """Whether a waypoint before the last one is the phase-1 target: the route has not
        reached its last leg, and the two-step phase has not switched."""
        k, count = self._current(context)
        return k < count - 1 and self._controller.phase(context) == 1

    def law(self, context, law: Law) -> Law:
        if not self._leading(context):
            return law
        k, _ = self._current(context)
        return law.changed(PseudoTarget(self._point(context, k)))

    def witnesses(self, context) -> list:
        if self._leading(context) and not self._controller.escaping(context):
            return [self._witness]
        return []

    def switches(self, context) -> float:
        group = context.get_discrete_state(self._index)
        return value(group.GetAtIndex(RECORD_COUNT))

    def recovers(self, context) -> bool:
        """Whether the route can still plan again when another group gives up."""
        plans = value(context.get_discrete_state(self._index).GetAtIndex(PLANS))
        return plans < 1 + self._settings.replans

    def _radius(self, context, k: int) -> float:
        group = context.get_discrete_state(self._index)
        return value(group.GetAtIndex(self._radii_at + k))

    def route_waypoints(self, context) -> list[list[float]]:
        """The waypoints of the route in force, the pseudo-target last."""
        _, count = self._current(context)
        return [list(self._point(context, k)) for k in range(count)]

    def _store_stalled(self, context, group) -> None:
        """With ``avoid_stalled`` (ERRATA E31): the waypoint in force, stored in ``group`` in
        the slot of this plan made again, unless it is the last one (the pseudo-target)."""
        k, count = self._current(context)
        if self._stalled_size and k < count - 1:
            slot = self._stalled_at + 2 * (int(value(group.GetAtIndex(PLANS))) - 1)
            for i, v in enumerate(self._point(context, k)):
                group.SetAtIndex(slot + i, v)

    def _read_stalled(self, group) -> np.ndarray:
        """The stored waypoints (K, 2); none without ``avoid_stalled``."""
        stored = np.array([value(group.GetAtIndex(i)) for i in range(
            self._stalled_at, self._stalled_at + self._stalled_size)])
        stored = stored.reshape(-1, 2)
        return stored[np.all(np.isfinite(stored), axis=1)]

    def stalled_waypoints(self, context) -> list[list[float]]:
        """The waypoints the route stalled on, which its plans made again keep off (ERRATA
        E31)."""
        return self._read_stalled(context.get_discrete_state(self._index)).tolist()

    def route_log(self, context) -> list[dict]:
        """Every switch of the route, in order: {time, kind ("waypoint" or "replan"),
        waypoint (the new one's index), lyapunov_before, lyapunov_after}."""
        group = context.get_discrete_state(self._index).CopyToVector()
        return [
            {"time": float(r[0]), "kind": SWITCH_KINDS[int(r[1])], "waypoint": int(r[2]),
             "lyapunov_before": float(r[3]), "lyapunov_after": float(r[4])}
            for r in read_records(group, RECORD_COUNT, self._records_at, len(RECORD_FIELDS))
        ]

    # ---- the events ----

    def _arrived_guard(self, context):
        """d − radius; with ``switch_speed`` f < 1, max(d − radius, max_i (s_i/limit_i)² − f²):
        negative once the platform is within the radius and every speed at most f × its
        limit (ERRATA E23)."""
        k, _ = self._current(context)
        return self._guard(self._state_port.Eval(context), self._point(context, k),
                           self._radius(context, k))

    def _guard(self, x, point, radius: float):
        guard = math.hypot(x[0] - point[0], x[1] - point[1]) - radius
        fraction = self._settings.switch_speed
        if fraction >= 1.0:
            return guard
        return max(guard, self._speed_ratio(x) ** 2 - fraction * fraction)

    def _switch(self, context, state, kind: int, k: int, waypoints=None, radii=None) -> None:
        """Makes waypoint ``k`` (of ``waypoints`` with their ``radii``, if a new plan) the one
        in force, records the switch and tells the other groups. A waypoint whose guard is
        already met where the platform stands is passed over (its witness would never see
        the guard fall), as far as the last one."""
        controller = self._controller
        t = context.get_time()
        x = self._state_port.Eval(context)
        group = state.get_mutable_discrete_state(self._index)
        if waypoints is not None:
            group.SetAtIndex(COUNT, float(len(waypoints)))
            group.SetAtIndex(PLANS, group.GetAtIndex(PLANS) + 1.0)
            for i, v in enumerate(waypoints.ravel()):
                group.SetAtIndex(WAYPOINTS + i, float(v))
            for i, v in enumerate(radii):
                group.SetAtIndex(self._radii_at + i, float(v))
        count = int(group.GetAtIndex(COUNT))

        def point(i):
            return (float(group.GetAtIndex(WAYPOINTS + 2 * i)),
                    float(group.GetAtIndex(WAYPOINTS + 2 * i + 1)))

        while k < count - 1 and self._guard(
                x, point(k), float(group.GetAtIndex(self._radii_at + k))) <= 0.0:
            k += 1
        group.SetAtIndex(CURRENT, float(k))
        before = float(controller.cached_evaluation(context).lyapunov)
        phase = controller.nominal_phase(context)
        last = k >= count - 1 or controller.phase(context) != 1
        changes = () if last else (PseudoTarget(point(k)),)
        after = float(controller.evaluate_law(x, changes, phase).lyapunov)
        append_record(group, RECORD_COUNT, self._records_at, (t, kind, k, before, after))
        controller.announce_switch(self, context, state, t, after, x)
        controller.announce_leg(self, context, state)

    def _arrived(self, context, event, state):
        k, _ = self._current(context)
        pending = int(state.get_discrete_state().get_vector(self._index).GetAtIndex(CURRENT))
        if pending == k and self._leading(context):
            self._switch(context, state, 0, k + 1)
        return EventStatus.Succeeded()

    def _check(self, context, state):
        """The periodic check: plan again from here when another group has given up."""
        controller = self._controller
        if not controller.any_gave_up(context) or not self.recovers(context):
            return EventStatus.DidNothing()
        x = self._state_port.Eval(context)
        group = state.get_mutable_discrete_state(self._index)
        self._store_stalled(context, group)  # (ERRATA E31)
        plan = plan_way(self._params, (value(x[0]), value(x[1])), value(x[2]),
                        self._settings, self._settings.replanner,
                        straight=not self._settings.replan_legs,  # (ERRATA E30)
                        avoid=self._read_stalled(group),
                        goal_tolerance=self._settings.replan_goal_tolerance)  # (ERRATA E33)
        if not plan.found:  # no way from here: no more plans
            group.SetAtIndex(PLANS, 1.0 + self._settings.replans)
            return EventStatus.Succeeded()
        self._switch(context, state, 1, 0, *_fit(plan.waypoints,
                                                  self._radii_of(plan.waypoints, plan.radii)))
        return EventStatus.Succeeded()
