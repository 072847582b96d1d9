"""The interface of the controller's mode groups, and the helpers they share.

A mode group is one hybrid feature of :class:`lbcs_drake.systems.controller.LbcsController`:
the discrete state it declares, its periodic events and witness functions, what it changes in
the law in force (:class:`Law`), and the records it adds to the run's summary. The controller
holds a list of them and knows none by name, as Drake's ``Simulator`` knows a system's witness
functions only through the ``System`` interface.

Groups meet through the controller only: a group that switches the L in force tells every
other group (:meth:`ModeGroup.on_switch`), a group that stops replacing the L in force tells
them too (:meth:`ModeGroup.on_return`), and a group reads what the others decided through the
controller's own queries (``phase``, ``escaping``, ``cached_evaluation``,
``nominal_evaluation``, ``nominal_phase``).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import NamedTuple

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import UnrestrictedUpdateEvent_, WitnessFunctionDirection

from lbcs_drake.model.potentials import LbcsParameters


@dataclasses.dataclass(frozen=True)
class Change:
    """One change of the scheme's parameters (hashable: the controller builds the parameters,
    and the compiled kernel's arguments, of each tuple of changes once)."""

    def apply(self, params: LbcsParameters) -> LbcsParameters:
        """The parameters with this change made."""
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class PseudoTarget(Change):
    """The platform's pseudo-target e0 replaced by ``point`` (x, y) [ft]: the phase-1 target."""

    point: tuple[float, float]

    def apply(self, params: LbcsParameters) -> LbcsParameters:
        return dataclasses.replace(params, pseudo_target=np.array(self.point, dtype=float))


class Law(NamedTuple):
    """The law in force, as the groups make it from the scheme's, in the groups' order.

    Each group's :meth:`ModeGroup.law` receives the law the groups before it made and returns
    it, changed or not. The controller applies the changes in order to the scheme's
    parameters, once per distinct tuple.

    Attributes:
        changes: the changes giving the parameters of the L in force.
        nominal: the changes giving the nominal L's parameters (a replacement of the L in
            force, like the escape's, leaves the nominal L alone).
        phase: the two-step phase the L in force is evaluated in; None: the nominal phase.
    """

    changes: tuple[Change, ...] = ()
    nominal: tuple[Change, ...] = ()
    phase: int | None = None

    def changed(self, change: Change) -> Law:
        """This law with ``change`` made to the L in force and to the nominal L (the damping
        boost's δ, a route's pseudo-target)."""
        return Law(self.changes + (change,), self.nominal + (change,), self.phase)

    def replaced(self, change: Change, phase: int | None) -> Law:
        """This law with the L in force replaced: ``change`` made to it alone, evaluated in
        ``phase`` (the escape LbCS to a landmark, in phase 1)."""
        return Law(self.changes + (change,), self.nominal, phase)


class ModeGroup:
    """One hybrid feature of the controller (STYLE pattern 11).

    A group is built from its settings, then declared on one controller
    (:meth:`declare`), which sets every handle it keeps; :meth:`copy` gives an undeclared one
    for another controller (scalar conversion, ``Clone``). Its state lives in the controller's
    Context, never on the group.

    The defaults are those of a group that declares nothing and changes nothing.
    """

    #: Names of the group's answers: its methods ``name(context)`` that the controller's
    #: ``query(name, context)`` reaches (two groups may not answer the same name).
    ANSWERS: tuple[str, ...] = ()
    #: Of its answers, those the run's summary records (:meth:`records`).
    RECORDS: tuple[str, ...] = ()
    #: Whether the group holds the two-step phase (:meth:`phase`); one group at most.
    HOLDS_PHASE = False
    #: Whether the group may replace the L in force (:meth:`Law.replaced`): the controller
    #: then evaluates the nominal L apart from the L in force.
    MAY_REPLACE = False

    def declare(self, controller) -> None:
        """Declares the group's discrete state, events and witness functions on
        ``controller``, whose ``state`` input port exists. Drake applies simultaneous
        events in the order of declaration. A subclass declares after calling this."""
        if getattr(self, "_controller", None) is not None:
            raise ValueError(f"{type(self).__name__} is declared on a controller already: "
                             "declare a copy()")
        self._controller = controller
        self._state_port = controller.GetInputPort("state")

    def copy(self) -> ModeGroup:
        """An undeclared group with the same settings."""
        clone = copy.copy(self)
        clone._controller = None
        return clone

    def law_tickets(self) -> set:
        """The dependency tickets of what :meth:`law` and :meth:`phase` read."""
        return set()

    def mode_tickets(self) -> set:
        """The dependency tickets of what :meth:`replacing`, :meth:`replacements`,
        :meth:`switches` and :meth:`gave_up` read."""
        return set()

    def phase(self, context) -> int:
        """The two-step phase held in this context (1 or 2), if :attr:`HOLDS_PHASE`."""
        raise NotImplementedError

    def law(self, context, law: Law) -> Law:
        """The law in force after this group, from ``law`` (the groups' before it)."""
        return law

    def witnesses(self, context) -> list:
        """The group's witness functions active in this context."""
        return []

    def replacing(self, context) -> bool:
        """Whether the group replaces the L in force in this context."""
        return False

    def replacements(self, context) -> float:
        """How many replacements of the L in force the group has started (the ``mode``
        port's escapes)."""
        return 0.0

    def switches(self, context) -> float:
        """How many switches of the L in force the group has made (the ``mode`` port's
        segment is their sum over the groups)."""
        return 0.0

    def gave_up(self, context) -> bool:
        """Whether the group found a state it cannot leave, where the run should end unless
        another group :meth:`recovers`."""
        return False

    def recovers(self, context) -> bool:
        """Whether the group can still change the law when another has given up (a route that
        can be planned again): the run goes on while one can."""
        return False

    def on_switch(self, context, state, time: float, lyapunov: float, x) -> None:
        """Another group switched the L in force at ``time``, to ``lyapunov`` at state x, by
        an update of ``state`` (of this instant)."""

    def on_leg(self, context, state) -> None:
        """A route began a new leg (a waypoint reached or a new plan, ERRATA E23), by an
        update of ``state``; it also announced the switch (:meth:`on_switch`)."""

    def on_return(self, context, state) -> None:
        """Another group stopped replacing the L in force, by an update of ``state``."""

    def records(self, context) -> dict:
        """The group's records for the run's summary: {name: value} of :attr:`RECORDS`."""
        return {name: getattr(self, name)(context) for name in self.RECORDS}

    # ---- for the groups ----

    def _make_witness(self, description: str, guard, handler):
        """A witness function of the controller, positive then non-positive, whose event is
        an unrestricted update calling ``handler(context, event, state)``."""
        controller = self._controller
        return controller.MakeWitnessFunction(
            description, WitnessFunctionDirection.kPositiveThenNonPositive, guard,
            UnrestrictedUpdateEvent_[controller.scalar_type](handler),
        )


class SingleGroupMode(ModeGroup):
    """A mode group whose state is one discrete group (``self._index``, set by its
    :meth:`declare`), which both its law and its mode read."""

    @property
    def index(self) -> int:
        """The index of the group's discrete state in the controller's context."""
        return self._index

    def law_tickets(self) -> set:
        return {self._controller.discrete_state_ticket(self._index)}

    def mode_tickets(self) -> set:
        return self.law_tickets()


def append_record(group, count_at: int, first_at: int, values) -> None:
    """Appends one switch record to a discrete group (its count at ``count_at``, the records
    from ``first_at`` on); a full group keeps the records it has."""
    k = int(group.GetAtIndex(count_at))
    width = len(values)
    if first_at + (k + 1) * width > group.size():
        return
    for j, value in enumerate(values):
        group.SetAtIndex(first_at + k * width + j, float(value))
    group.SetAtIndex(count_at, k + 1.0)


def read_records(vector: np.ndarray, count_at: int, first_at: int, width: int):
    """The switch records of a discrete group's values, as :func:`append_record` wrote them."""
    for k in range(int(vector[count_at])):
        yield vector[first_at + k * width : first_at + (k + 1) * width]


def record_group(first_at: int, capacity: int, width: int) -> np.ndarray:
    """The initial values of a discrete group whose switch records start at ``first_at``:
    room for ``capacity`` records of ``width`` values, NaN (the caller zeroes its counts)."""
    return np.full(first_at + capacity * width, np.nan)


def value(a) -> float:
    """The value of a scalar: itself for floats, the value of an AutoDiffXd."""
    return float(a.value()) if isinstance(a, AutoDiffXd) else float(a)
