"""The escape from nonholonomic stalls (ERRATA E16, :mod:`lbcs_drake.model.escape`).

With ``escape.mode: landmark``: a periodic unrestricted update checks progress and starts an
escape, which replaces the L in force by the escape LbCS's to a landmark (in phase 1); witness
functions and the same check end it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import EventStatus

from lbcs_drake.model import escape, potentials, stall
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.modes.base import (
    Change,
    Law,
    ModeGroup,
    append_record,
    read_records,
    record_group,
    value,
)

#: Elements of the escape's mode group (what the evaluation depends on).
ESCAPING, LANDMARK_X, LANDMARK_Y, LYAPUNOV_STAR, ESCAPE_START, RETURN_LEVEL, ARRIVAL = range(7)
#: Elements of the escape's bookkeeping group, then the switch records from RECORDS on. Its
#: segment counts the escape's own switches (starts and returns); LEG_START is the escape
#: count when the route's leg in force began (ERRATA E29).
(MARK_TIME, MARK_LYAPUNOV, ESCAPE_COUNT, SEGMENT, REFUSAL, RECORD_COUNT, MARK_X, MARK_Y,
 LEG_START, RECORDS) = range(10)
#: Fields of one switch record.
RECORD_FIELDS = ("time", "kind", "lyapunov_before", "lyapunov_after", "landmark_x",
                 "landmark_y")


@dataclasses.dataclass(frozen=True)
class ToLandmark(Change):
    """The escape LbCS towards ``landmark`` (x, y) [ft] (:func:`escape.escape_parameters`)."""

    landmark: tuple[float, float]

    def apply(self, params: LbcsParameters) -> LbcsParameters:
        return escape.escape_parameters(params, self.landmark)


def _to_landmark(landmark) -> ToLandmark:
    return ToLandmark((value(landmark[0]), value(landmark[1])))


class Escape(ModeGroup):
    """The escape: two discrete groups, the mode (escaping, landmark, L*, start time, return
    level, arrival radius), on which the evaluation depends, and the bookkeeping (progress
    mark, counts, the switch records), on which it does not.

    Args:
        params: the scheme's parameters.
        settings: the escape's settings (enabled).
    """

    ANSWERS = ("landmark", "escape_status", "escape_log")
    RECORDS = ("escape_status", "escape_log")
    MAY_REPLACE = True

    def __init__(self, params: LbcsParameters, settings: EscapeSettings):
        self._params = params
        self._settings = settings

    def declare(self, controller) -> None:
        super().declare(controller)
        cap = int(self._settings.max_escapes)
        self._mode_index = controller.DeclareDiscreteState(np.array([0.0] + [np.nan] * 6))
        book = record_group(RECORDS, 2 * cap, len(RECORD_FIELDS))
        book[[ESCAPE_COUNT, SEGMENT, REFUSAL, RECORD_COUNT, LEG_START]] = 0.0
        self._book_index = controller.DeclareDiscreteState(book)
        controller.DeclarePeriodicUnrestrictedUpdateEvent(
            self._settings.check_period, 0.0, self._check_progress
        )
        self._returns = [
            self._make_witness("escape: nominal L down to the return level",
                               self._descended_guard, self._return_descended),
            self._make_witness("escape: platform at the landmark",
                               self._arrived_guard, self._return_arrived),
        ]

    @property
    def mode_index(self) -> int:
        """The index of the mode's discrete group in the controller's context."""
        return self._mode_index

    @property
    def book_index(self) -> int:
        """The index of the bookkeeping's discrete group in the controller's context."""
        return self._book_index

    @property
    def return_witnesses(self) -> list:
        """The witness functions that end an escape: (descended, arrived)."""
        return list(self._returns)

    def law_tickets(self) -> set:
        return {self._controller.discrete_state_ticket(self._mode_index)}

    def mode_tickets(self) -> set:
        return {self._controller.discrete_state_ticket(i)
                for i in (self._book_index, self._mode_index)}

    def law(self, context, law: Law) -> Law:
        if not self.replacing(context):
            return law
        return law.replaced(_to_landmark(self.landmark(context)), 1)

    def witnesses(self, context) -> list:
        return list(self._returns) if self.replacing(context) else []

    def replacing(self, context) -> bool:
        return bool(context.get_discrete_state(self._mode_index).GetAtIndex(ESCAPING))

    def replacements(self, context) -> float:
        return value(context.get_discrete_state(self._book_index).GetAtIndex(ESCAPE_COUNT))

    def switches(self, context) -> float:
        return value(context.get_discrete_state(self._book_index).GetAtIndex(SEGMENT))

    def gave_up(self, context) -> bool:
        """A final refusal; a leg's spent escapes only while a route can plan again (then the
        next stall is escaped, E29)."""
        refusal = int(value(context.get_discrete_state(self._book_index).GetAtIndex(REFUSAL)))
        if refusal == escape.REFUSED_LEG:
            return self._controller.can_recover(context)
        return refusal in escape.FINAL_REFUSALS

    def on_switch(self, context, state, time, lyapunov, x) -> None:
        """A new progress mark; a final refusal was about the L before the switch, so the
        next stall is looked at afresh."""
        book = state.get_mutable_discrete_state(self._book_index)
        self._set_mark(book, time, lyapunov, x)
        if int(value(book.GetAtIndex(REFUSAL))) in escape.FINAL_REFUSALS:
            book.SetAtIndex(REFUSAL, 0.0)

    def on_leg(self, context, state) -> None:
        """A new leg of the route: its escapes are counted from here (ERRATA E29)."""
        book = state.get_mutable_discrete_state(self._book_index)
        book.SetAtIndex(LEG_START, book.GetAtIndex(ESCAPE_COUNT))

    def _nominal_params(self, context) -> LbcsParameters:
        """The scheme's parameters with the pseudo-target of the nominal L in force (a
        route's waypoint): the L whose stall the escape looks at."""
        e0 = self._controller.nominal_params(context).pseudo_target
        if np.array_equal(e0, self._params.pseudo_target):
            return self._params
        return dataclasses.replace(self._params, pseudo_target=np.array(e0, dtype=float))

    def landmark(self, context):
        """The landmark of the escape in force (2,), else None."""
        if not self.replacing(context):
            return None
        vector = context.get_discrete_state(self._mode_index).CopyToVector()
        return vector[[LANDMARK_X, LANDMARK_Y]]

    def escape_status(self, context) -> dict:
        """The escape's counts and why the last stall was not escaped ("" if it was)."""
        book = context.get_discrete_state(self._book_index).CopyToVector()
        return {
            "enabled": True,
            "escapes": int(book[ESCAPE_COUNT]),
            "max_escapes": int(self._settings.max_escapes),
            "refusal": escape.REFUSALS[int(book[REFUSAL])],
        }

    def escape_log(self, context) -> list[dict]:
        """Every recorded switch of the escape, in order: {time, kind, lyapunov_before,
        lyapunov_after, landmark}."""
        book = context.get_discrete_state(self._book_index).CopyToVector()
        return [
            {
                "time": float(r[0]),
                "kind": escape.SWITCH_KINDS[int(r[1])],
                "lyapunov_before": float(r[2]),
                "lyapunov_after": float(r[3]),
                "landmark": [float(r[4]), float(r[5])],
            }
            for r in read_records(book, RECORD_COUNT, RECORDS, len(RECORD_FIELDS))
        ]

    # ---- the events ----

    @staticmethod
    def _set_mark(book, time, lyapunov, x):
        """The progress mark: the time, L and the platform's position (x0, y0)."""
        for i, v in ((MARK_TIME, time), (MARK_LYAPUNOV, lyapunov), (MARK_X, x[0]),
                     (MARK_Y, x[1])):
            book.SetAtIndex(i, float(v))

    def _record(self, book, time, kind, before, after, landmark):
        append_record(book, RECORD_COUNT, RECORDS,
                      (time, escape.SWITCH_KINDS.index(kind), before, after, *landmark))

    def _check_progress(self, context, state):
        """The periodic check: a progress mark, and the switches it decides."""
        controller, settings = self._controller, self._settings
        t = context.get_time()
        book = state.get_mutable_discrete_state(self._book_index)
        escaping = self.replacing(context)
        if escaping and not self._still_escaping(context, state):  # a witness ended it
            return EventStatus.Succeeded()
        L = float(controller.cached_evaluation(context).lyapunov)
        x = self._state_port.Eval(context)
        mark_t, mark_L = book.GetAtIndex(MARK_TIME), book.GetAtIndex(MARK_LYAPUNOV)
        mark_xy = (book.GetAtIndex(MARK_X), book.GetAtIndex(MARK_Y))
        if not math.isfinite(mark_t) or L < (1.0 - escape.STALL_RELATIVE_FALL) * mark_L:
            self._set_mark(book, t, L, x)
            stalled = False
        else:
            stalled = t - mark_t >= settings.stall_time - 1e-9
        if escaping:
            started = context.get_discrete_state(self._mode_index).GetAtIndex(ESCAPE_START)
            if t - started >= settings.max_duration - 1e-9:
                self._end_escape(context, state, "return_timeout")
            elif stalled:
                self._end_escape(context, state, "return_stalled")
            return EventStatus.Succeeded()
        if not stalled:
            return EventStatus.Succeeded()
        self._set_mark(book, t, L, x)  # a refused stall is looked at again after stall_time
        params = self._nominal_params(context)
        refusal = 0
        if book.GetAtIndex(ESCAPE_COUNT) >= settings.max_escapes:
            refusal = escape.REFUSED_CAP
        else:
            gradient = potentials.evaluate(x, params,
                                           controller.nominal_phase(context)).gradient
            forces = stall.rest_forces(gradient, x, params.robot.axle_distance)
            kind = stall.stall_kind(forces)  # about the platform; the arm may creep (E7)
            if kind == "critical_point" and not settings.critical_points:
                refusal = escape.REFUSED_CRITICAL  # the run ends there (E11), unless E32
            elif not escape.platform_held(x, mark_xy, params):
                refusal = escape.REFUSED_UNRESOLVED
        if not refusal and self._leg_spent(book) and controller.can_recover(context):
            refusal = escape.REFUSED_LEG  # the route plans again from here instead (E29)
        landmark, kind = None, "start"
        log = self.escape_log(context) if not refusal else []
        if not refusal and escape.failed_escapes_from(log, L) >= escape.MAX_FAILED_REVISITS:
            refusal = escape.REFUSED_REVISITED  # boxed in: the same stall, escaped in vain
        if not refusal:
            phase = controller.nominal_phase(context)
            landmark, landmark_L = escape.choose_landmark(
                x, params, phase, settings, L, escape.failed_landmarks(log))
            if landmark is None:  # near the goal: park, accepting a bounded rise of L
                parks = sum(r["kind"] == "park" for r in log)
                landmark, landmark_L = escape.choose_parking(x, params, phase,
                                                             settings, parks)
                kind = "park"
            if landmark is None:
                refusal = escape.REFUSED_NO_LANDMARK
        book.SetAtIndex(REFUSAL, float(refusal))
        if landmark is not None:
            self._start_escape(context, state, x, L, landmark, landmark_L, kind)
        return EventStatus.Succeeded()

    def _leg_spent(self, book) -> bool:
        """Whether this leg's escapes (``max_per_leg``, 0: no limit) have all been made."""
        budget = int(self._settings.max_per_leg)
        return budget > 0 and book.GetAtIndex(ESCAPE_COUNT) - book.GetAtIndex(LEG_START) >= budget

    def _start_escape(self, context, state, x, lyapunov_star, landmark, landmark_L,
                      kind="start"):
        t = context.get_time()
        # the escape LbCS's L, which δ leaves alone
        after = float(self._controller.evaluate_law(x, (_to_landmark(landmark),), 1).lyapunov)
        level = (escape.return_level(lyapunov_star, landmark_L) if kind == "start"
                 else (1.0 - escape.DESCENT_FRACTION) * lyapunov_star)
        state.get_mutable_discrete_state(self._mode_index).SetFromVector(
            [1.0, landmark[0], landmark[1], lyapunov_star, t, level,
             escape.arrival_radius(x, landmark, self._settings)]
        )
        book = state.get_mutable_discrete_state(self._book_index)
        book.SetAtIndex(ESCAPE_COUNT, book.GetAtIndex(ESCAPE_COUNT) + 1.0)
        book.SetAtIndex(SEGMENT, book.GetAtIndex(SEGMENT) + 1.0)
        self._set_mark(book, t, after, x)
        self._record(book, t, kind, lyapunov_star, after, landmark)
        self._controller.announce_switch(self, context, state, t, after, x)

    def _end_escape(self, context, state, kind):
        controller = self._controller
        t = context.get_time()
        mode = context.get_discrete_state(self._mode_index).CopyToVector()
        landmark = mode[[LANDMARK_X, LANDMARK_Y]]
        before = float(controller.cached_evaluation(context).lyapunov)
        after = float(controller.nominal_evaluation(context).lyapunov)
        mode[ESCAPING] = 0.0
        state.get_mutable_discrete_state(self._mode_index).SetFromVector(mode)
        book = state.get_mutable_discrete_state(self._book_index)
        book.SetAtIndex(SEGMENT, book.GetAtIndex(SEGMENT) + 1.0)
        x = self._state_port.Eval(context)
        self._set_mark(book, t, after, x)
        self._record(book, t, kind, before, after, landmark)
        controller.announce_switch(self, context, state, t, after, x)
        controller.announce_return(self, context, state)

    def _descended_guard(self, context):
        level = context.get_discrete_state(self._mode_index).GetAtIndex(RETURN_LEVEL)
        return self._controller.nominal_evaluation(context).lyapunov - level

    def _arrived_guard(self, context):
        x = self._state_port.Eval(context)
        mode = context.get_discrete_state(self._mode_index)
        lx, ly = mode.GetAtIndex(LANDMARK_X), mode.GetAtIndex(LANDMARK_Y)
        return math.hypot(x[0] - lx, x[1] - ly) - mode.GetAtIndex(ARRIVAL)

    def _still_escaping(self, context, state) -> bool:
        """Escaping in the context, and no event of this instant has ended it already (the
        handlers of one instant update one state in turn)."""
        pending = state.get_discrete_state().get_vector(self._mode_index).GetAtIndex(ESCAPING)
        return self.replacing(context) and bool(pending)

    def _return_descended(self, context, event, state):
        if self._still_escaping(context, state):
            self._end_escape(context, state, "return_descended")
        return EventStatus.Succeeded()

    def _return_arrived(self, context, event, state):
        if self._still_escaping(context, state):
            self._end_escape(context, state, "return_arrived")
        return EventStatus.Succeeded()
