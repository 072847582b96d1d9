"""The controller's mode groups: one class per hybrid feature (STYLE pattern 11).

- :class:`~lbcs_drake.systems.modes.latch.Latch`: the latched two-step phase (ERRATA E11);
- :class:`~lbcs_drake.systems.modes.escape.Escape`: the escape from nonholonomic stalls
  (ERRATA E16);
- :class:`~lbcs_drake.systems.modes.boost.DampingBoost`: the damping boost (ERRATA E20);
- :class:`~lbcs_drake.systems.modes.ratchet.BarrierRatchet`: the barrier ratchet (ERRATA E13);
- :class:`~lbcs_drake.systems.modes.route.Route`: a route of waypoints (ERRATA E23).

Each is a :class:`~lbcs_drake.systems.modes.base.ModeGroup`; :func:`scheme_groups` gives
those a controller's options switch on, in the order they are declared (Drake applies
simultaneous events in that order).
"""

from __future__ import annotations

from lbcs_drake.model.damping import DampingSettings
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.modes.base import Change, Law, ModeGroup, PseudoTarget
from lbcs_drake.systems.modes.boost import DampingBoost
from lbcs_drake.systems.modes.escape import Escape
from lbcs_drake.systems.modes.latch import Latch
from lbcs_drake.systems.modes.ratchet import BarrierRatchet
from lbcs_drake.systems.modes.route import Route

__all__ = ["BarrierRatchet", "Change", "DampingBoost", "Escape", "Latch", "Law", "ModeGroup",
           "PseudoTarget", "Route", "scheme_groups"]


def scheme_groups(params: LbcsParameters, latched: bool, escape_settings: EscapeSettings,
                  damping_settings: DampingSettings, barrier_ratchet: float,
                  route=None) -> list[ModeGroup]:
    """The mode groups of the scheme's options, undeclared, in the order of declaration:
    the route (its waypoint is the nominal L's target, on which the escape's replacement
    builds), the latch, the escape, the damping boost, the barrier ratchet.

    Args:
        params: the scheme's parameters.
        latched: whether the phase is the latched discrete state (ERRATA E11).
        escape_settings: the escape; none unless enabled.
        damping_settings: the damping boost; none unless enabled.
        barrier_ratchet: the ratchet's ratio r in [0, 1); 0: none.
        route: (RouteSettings, waypoints (K, 2)) of a planned route (ERRATA E23); None: none.
    """
    groups = []
    if route is not None:
        groups.append(Route(params, *route))
    if latched:
        groups.append(Latch(params))
    if escape_settings.enabled:
        groups.append(Escape(params, escape_settings))
    if damping_settings.enabled:
        groups.append(DampingBoost(params, damping_settings))
    if barrier_ratchet > 0.0:
        groups.append(BarrierRatchet(params, barrier_ratchet))
    return groups
