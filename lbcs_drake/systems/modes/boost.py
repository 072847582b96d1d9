"""The damping boost for energetic starts (ERRATA E20, :mod:`lbcs_drake.model.damping`).

With ``damping.boost`` > 1: a periodic unrestricted update multiplies δ while the drain time
L/D_max of the L in force is large, with hysteresis, at most
:data:`damping.MAX_BOOSTS` times.
"""

from __future__ import annotations

import dataclasses

from pydrake.systems.framework import EventStatus

from lbcs_drake.model import damping
from lbcs_drake.model.damping import DampingSettings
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

#: Elements of the damping boost's group, then its switch records from BOOST_RECORDS on.
BOOSTED, BOOST_COUNT, BOOST_RECORD_COUNT, BOOST_RECORDS = range(4)


@dataclasses.dataclass(frozen=True)
class BoostedDamping(Change):
    """δ multiplied by ``factor`` (:func:`damping.boosted_parameters`)."""

    factor: float

    def apply(self, params: LbcsParameters) -> LbcsParameters:
        return damping.boosted_parameters(params, self.factor)


class DampingBoost(ModeGroup):
    """The damping boost: a discrete group (boosted, entries, record count, the switch
    records); the law in force, nominal or not, has δ boosted while it is on.

    Args:
        params: the scheme's parameters (their δ measures the drain time, ERRATA E19).
        settings: the boost's settings (enabled).
    """

    ANSWERS = ("boosted", "damping_log")
    RECORDS = ("damping_log",)

    def __init__(self, params: LbcsParameters, settings: DampingSettings):
        self._params = params
        self._settings = settings
        self._change = BoostedDamping(settings.boost)

    def declare(self, controller) -> None:
        super().declare(controller)
        group = record_group(BOOST_RECORDS, 2 * damping.MAX_BOOSTS, len(damping.RECORD_FIELDS))
        group[[BOOSTED, BOOST_COUNT, BOOST_RECORD_COUNT]] = 0.0
        self._index = controller.DeclareDiscreteState(group)
        controller.DeclarePeriodicUnrestrictedUpdateEvent(
            self._settings.check_period, 0.0, self._check
        )

    @property
    def index(self) -> int:
        """The index of the group's discrete state in the controller's context."""
        return self._index

    def law_tickets(self) -> set:
        return {self._controller.discrete_state_ticket(self._index)}

    def law(self, context, law: Law) -> Law:
        return law.changed(self._change) if self.boosted(context) else law

    def boosted(self, context) -> bool:
        """Whether the damping boost is in force in this context."""
        return bool(value(context.get_discrete_state(self._index).GetAtIndex(BOOSTED)))

    def damping_log(self, context) -> list[dict]:
        """Every recorded switch of the damping boost, in order: {time, kind ("enter" or
        "leave"), lyapunov} (L is the same on both sides of the switch)."""
        group = context.get_discrete_state(self._index).CopyToVector()
        return [
            {"time": float(r[0]), "kind": damping.SWITCH_KINDS[int(r[1])], "lyapunov": float(r[2])}
            for r in read_records(group, BOOST_RECORD_COUNT, BOOST_RECORDS,
                                  len(damping.RECORD_FIELDS))
        ]

    def _check(self, context, state):
        """The periodic check: enter or leave the boost by the drain time of the L in force."""
        group = state.get_mutable_discrete_state(self._index)
        boosted = bool(group.GetAtIndex(BOOSTED))
        count = int(group.GetAtIndex(BOOST_COUNT))
        L = float(self._controller.cached_evaluation(context).lyapunov)
        after = damping.boosted_next(boosted, L, self._params, self._settings)
        if after == boosted or (after and count >= damping.MAX_BOOSTS):
            return EventStatus.DidNothing()
        group.SetAtIndex(BOOSTED, float(after))
        if after:
            group.SetAtIndex(BOOST_COUNT, count + 1.0)
        append_record(group, BOOST_RECORD_COUNT, BOOST_RECORDS,
                      (context.get_time(), float(after), L))
        return EventStatus.Succeeded()
