"""The damping boost for energetic starts (ERRATA E20): its settings and its switching rule.

Along law (13) dL/dt = −δ(v² + ϖ² + Σωi²), and inside the domain D every speed is below its
limit, so L falls by at most D_max = δ(v_max² + ϖ_max² + (n+1)u_max²) per second (ERRATA
E19). A start a hair's breadth from an obstacle has an L(0) of 1e4 and more: the robot flees
the obstacle, the energy moves into the speed-limit barriers, and the speeds stay pinned at
their limits for L(0)/D_max seconds (30–80 s in the random fields), where the integrator
steps in fractions of a millisecond.

The boost is a second mode of the hybrid controller (``controller.LbcsController``) with the
same L and law (13) with δ multiplied by ``boost``:

- **Same L.** L (12) does not depend on δ, so it is continuous at every switch of the boost:
  the boost never raises L, and within each mode dL/dt equals that mode's dissipation
  −(boost · δ)(v² + ϖ² + Σωi²) exactly, so L falls in both modes.
- **Switching.** A periodic check (every ``check_period``) enters the boost when the drain
  time L/D_max (with the nominal δ) exceeds ``enter_drain_time`` and leaves it when the drain
  time falls to ``leave_drain_time``. L never rises within a mode, so after leaving, the boost
  is entered again only after a jump of L at another switch (the latched phase switch, once;
  an escape's start or return, at most 2·``max_escapes``); the hysteresis and
  :data:`MAX_BOOSTS` make the switching finite by construction.

Pure Python; no Drake systems.
"""

from __future__ import annotations

import dataclasses

from lbcs_drake.model.potentials import LbcsParameters

#: The boost is entered at most this many times per run (finite switching).
MAX_BOOSTS = 8
#: Kinds of the recorded switches, by code (the code is what the Context holds).
SWITCH_KINDS = ("leave", "enter")
#: Fields of one switch record in the Context: time, kind code, L (continuous at the switch).
RECORD_FIELDS = ("time", "kind", "lyapunov")


@dataclasses.dataclass(frozen=True)
class DampingSettings:
    """The boost's numbers (``config.Damping``), in the controller's units."""

    boost: float = 1.0  # factor on δ while L is energetic; 1: off [-]
    enter_drain_time: float = 10.0  # [s]
    leave_drain_time: float = 2.0  # [s]
    check_period: float = 0.5  # [s]

    @property
    def enabled(self) -> bool:
        return self.boost > 1.0

    @classmethod
    def from_config(cls, damping) -> DampingSettings:
        """From a ``config.Damping``."""
        return cls(**{f.name: getattr(damping, f.name) for f in dataclasses.fields(cls)})


def boosted_parameters(params: LbcsParameters, boost: float) -> LbcsParameters:
    """The parameters of the boosted mode: δ multiplied by ``boost``, all else the same."""
    return dataclasses.replace(params, convergence=params.convergence * boost)


def boosted_next(boosted: bool, lyapunov: float, params: LbcsParameters,
                 settings: DampingSettings) -> bool:
    """Whether the boost is in force after a check at L = ``lyapunov``, with hysteresis: the
    drain time is measured with the nominal δ of ``params`` (ERRATA E19)."""
    drain = params.drain_time(lyapunov)
    if boosted:
        return drain > settings.leave_drain_time
    return drain > settings.enter_drain_time
