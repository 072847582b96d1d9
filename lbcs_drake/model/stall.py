"""Whether law (13) is at rest at a state, and the kind of that rest (ERRATA E16).

Law (13) is at rest (v = ϖ = ω = 0 and ρ1 = ρ2 = σ = 0) exactly where the heading component
of the platform's position gradient vanishes, the steering component (ℓ0/2) ∇_(x0,y0) L · n +
∂L/∂ϑ vanishes, and every joint's component ∂L/∂θi vanishes. That is a critical point of L
only if ∇_(x0,y0) L itself vanishes; otherwise the gradient points sideways, where the car
cannot move: a *nonholonomic* stall.

:func:`rest_forces` splits a gradient into those components and :func:`stall_kind` names the
rest. Pure NumPy: the escape (:mod:`lbcs_drake.systems.modes.escape`) asks it whether a stall
can be left, and :mod:`lbcs_drake.run.diagnosis` builds the summary's stall fields on it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lbcs_drake.model.kinematics import StateIndex

STALL_KINDS = ("nonholonomic", "critical_point", "unresolved")

#: |∇_(x0,y0) L| and every other configuration component below this [L per ft or per rad]:
#: a critical point. L is measured in ft², so moving the platform by the convergence tolerance
#: (0.1 ft) changes it by less than 1e-3 there. The exact mode's ring trap (ERRATA E11) has a
#: position gradient of about 5e-4; the nonholonomic stalls seen so far have 1.1 or more.
CRITICAL_GRADIENT = 1e-2

#: At a nonholonomic stall the heading component g_h and the steering balance
#: (ℓ0/2) g_n + ∂L/∂ϑ are each below this fraction of |∇_(x0,y0) L| (the steering balance
#: relative to the larger of its two terms), and so is every joint component.
BALANCE_FRACTION = 0.05


@dataclasses.dataclass(frozen=True)
class RestForces:
    """The generalised forces that law (13) balances at a state, from a gradient ∇L.

    Attributes:
        position: ∇_(x0,y0) L (2,).
        heading: g_h = ∇_(x0,y0) L · h, what ρ1 acts on.
        normal: g_n = ∇_(x0,y0) L · n, sideways: no input acts on it alone.
        heading_derivative: ∂L/∂ϑ.
        steering: (ℓ0/2) g_n + ∂L/∂ϑ, what ρ2 acts on.
        joints: ∂L/∂θ0..θn (n+1,), what σ0..σn act on.
    """

    position: np.ndarray
    heading: float
    normal: float
    heading_derivative: float
    steering: float
    joints: np.ndarray


def rest_forces(gradient, x, axle_distance: float) -> RestForces:
    """Splits a gradient ∇L (2n+7,) at state x into the components law (13) acts on.

    Args:
        gradient: ∇L in the state's order (only the configuration part is read).
        x: the state (2n+7,).
        axle_distance: ℓ0 [ft].
    """
    gradient = np.asarray(gradient, dtype=float)
    n = (len(gradient) - 7) // 2
    index = StateIndex(n)
    c, s = math.cos(x[2]), math.sin(x[2])
    g = gradient[0:2].copy()
    g_h = float(g[0] * c + g[1] * s)
    g_n = float(-g[0] * s + g[1] * c)
    d_heading = float(gradient[2])
    return RestForces(
        position=g,
        heading=g_h,
        normal=g_n,
        heading_derivative=d_heading,
        steering=0.5 * axle_distance * g_n + d_heading,
        joints=gradient[index.theta].copy(),
    )


def stall_kind(forces: RestForces) -> str:
    """The kind of a stall from its rest forces: one of :data:`STALL_KINDS`. The kind is about
    the platform; what the arm does is said in the message (:meth:`StallDiagnosis.message`).

    - ``critical_point``: every configuration component of ∇L is below
      :data:`CRITICAL_GRADIENT` (a minimum or saddle of L; e.g. the ring trap, ERRATA E11);
    - ``nonholonomic``: ∇_(x0,y0) L is larger, normal to the heading and balanced by ∂L/∂ϑ
      (each within :data:`BALANCE_FRACTION`), whatever the joints' components: the platform
      is held (ERRATA E16) while the arm may still creep or rest on a kink (ERRATA E7);
    - ``unresolved``: neither — the platform is not at an equilibrium of law (13).
    """
    position = float(np.linalg.norm(forces.position))
    largest = max(position, abs(forces.heading_derivative),
                  float(np.abs(forces.joints).max(initial=0.0)))
    if largest <= CRITICAL_GRADIENT:
        return "critical_point"
    if position <= CRITICAL_GRADIENT:
        return "unresolved"
    return "nonholonomic" if platform_balanced(forces) else "unresolved"


def platform_balanced(forces: RestForces) -> bool:
    """g_h and the steering balance (ℓ0/2) g_n + ∂L/∂ϑ each within :data:`BALANCE_FRACTION`
    of their scales (|∇_(x0,y0) L|, the larger of the steering balance's two terms)."""
    position = float(np.linalg.norm(forces.position))
    steering_scale = max(abs(forces.steering - forces.heading_derivative),
                         abs(forces.heading_derivative))
    return bool(
        abs(forces.heading) <= BALANCE_FRACTION * position
        and abs(forces.steering) <= BALANCE_FRACTION * steering_scale
    )


def joints_unbalanced(forces: RestForces) -> list[int]:
    """The joints whose ∂L/∂θi exceeds :data:`BALANCE_FRACTION` of |∇_(x0,y0) L| (at least
    :data:`CRITICAL_GRADIENT`): the arm is not at rest under law (13) there."""
    scale = BALANCE_FRACTION * max(float(np.linalg.norm(forces.position)),
                                   CRITICAL_GRADIENT / BALANCE_FRACTION)
    return [i for i, g in enumerate(forces.joints) if abs(g) > scale]
