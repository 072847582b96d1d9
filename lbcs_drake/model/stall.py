"""Whether law (13) is at rest at a state, and the kind of that rest (ERRATA E16).

Law (13) is at rest (v = ϖ = ω = 0 and ρ1 = ρ2 = σ = 0) exactly where the heading component
of the platform's position gradient vanishes, the steering component (ℓ0/2) ∇_(x0,y0) L · n +
∂L/∂ϑ vanishes, and every joint's component ∂L/∂θi vanishes. That is a critical point of L
only if ∇_(x0,y0) L itself vanishes; otherwise the gradient points sideways, where the car
cannot move: a *nonholonomic* stall.

:func:`rest_forces` splits a gradient into those components and :func:`stall_kind` names the
rest. Pure NumPy: the escape (:mod:`lbcs_drake.systems.modes.escape`) asks it whether a stall
can be left, and :mod:`lbcs_drake.run.diagnosis` builds the summary's stall fields on it.

A stall the monitor finds need not be a rest of law (13) (ERRATA E16, "what holds the robot"):
far from the pseudo-target G multiplies every avoidance term, L is large and its 0.1 % is
more than the motion can dissipate in ``stall_time``, so the robot may still move. For what
:func:`stall_kind` leaves ``unresolved``, :func:`open_space_kind` looks at the shares of ∇L
(:func:`lbcs_drake.run.diagnosis.family_gradients`) and at the speeds: ``balanced`` where the
platform's pull is cancelled by other shares (obstacles, workspace), ``steering_kink`` where
the steering chatters across a kink of L (ERRATA E7) with g_h balanced, ``creeping`` where the
robot moves while L falls by less than :data:`CREEP_RATE`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lbcs_drake.model.kinematics import StateIndex

STALL_KINDS = ("nonholonomic", "critical_point", "balanced", "steering_kink", "creeping",
               "unresolved")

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


# ---- what holds the robot in open space (ERRATA E16) ----

#: A speed (|v| in ft/s, |ϖ| and every |ωi| in rad/s) above this is motion: the robot is
#: not at rest. At the nonholonomic rests seen so far every speed is below 1e-5.
REST_SPEED = 1e-3

#: A moving robot *creeps* while the motion dissipates L, δ (v² + ϖ² + Σ ωi²), at less than
#: this fraction of L per second [1/s]: 0.1 % in 20 s, the default ``stall_time`` of the
#: run's stall test (ERRATA E12), so that L could not fall by the stall threshold anyway.
CREEP_RATE = 1e-3 / 20.0


def pull_balanced(forces: RestForces, shares) -> bool:
    """Whether the platform is held by shares of ∇L that cancel: its g_h and steering
    balance are each within :data:`BALANCE_FRACTION` of their gross scale, the sum over the
    families of |g_h,f| and of |(ℓ0/2) g_n,f + ∂L/∂ϑ_f| (each scale at least
    :data:`CRITICAL_GRADIENT`), while the first share (the attraction, the target's pull) has
    |∇_(x0,y0)| above :data:`CRITICAL_GRADIENT`.

    Unlike :func:`platform_balanced`, which measures the total against its own terms, this
    measures it against what cancels: many shares, each large (G multiplies every avoidance
    term), adding up to a small total.

    Args:
        forces: the rest forces of ∇L.
        shares: the rest forces of each family's share (they add up to ``forces``), the
            attraction first.
    """
    shares = list(shares)
    if not shares or float(np.linalg.norm(shares[0].position)) <= CRITICAL_GRADIENT:
        return False
    gross_h = max(sum(abs(f.heading) for f in shares), CRITICAL_GRADIENT)
    gross_s = max(sum(abs(f.steering) for f in shares), CRITICAL_GRADIENT)
    return bool(abs(forces.heading) <= BALANCE_FRACTION * gross_h
                and abs(forces.steering) <= BALANCE_FRACTION * gross_s)


def creeping(speeds, dissipation: float, lyapunov: float) -> bool:
    """Whether a state moves while L barely falls: some speed above :data:`REST_SPEED` and the
    dissipation δ (v² + ϖ² + Σ ωi²) (given as |dissipation|) at most :data:`CREEP_RATE` · L.

    Args:
        speeds: (v, ϖ, ω0..ωn) [ft/s, rad/s].
        dissipation: the motion's dissipation, of either sign [L per s].
        lyapunov: L at the state.
    """
    speeds = np.asarray(speeds, dtype=float)
    return bool(np.abs(speeds).max(initial=0.0) > REST_SPEED
                and abs(dissipation) <= CREEP_RATE * max(lyapunov, 0.0))


#: How far along the steering direction ((ℓ0/2) n, 1) in (x0, y0, ϑ) a kink of L is looked
#: for on each side of the state [rad]: the steering chatters across one within this reach.
STEERING_REACH = 1e-3


def steering_kink(forces: RestForces, left: float, right: float) -> bool:
    """Whether the platform is held on a kink of L along the steering direction: g_h within
    :data:`BALANCE_FRACTION` of |∇_(x0,y0) L| and the secant slopes of L over
    :data:`STEERING_REACH` on either side of opposite signs, L rising both ways, each beyond
    :data:`BALANCE_FRACTION` of |∇_(x0,y0) L| (at least :data:`CRITICAL_GRADIENT`). The
    steering balance is not zero there, but ρ2 turns the car across the kink and back (a link
    or the platform meeting a rod's minimum distance non-smoothly, ERRATA E7).

    Args:
        forces: the rest forces of ∇L.
        left: (L(x) − L(x − r s)) / r, s = ((ℓ0/2) n, 1), r = :data:`STEERING_REACH`.
        right: (L(x + r s) − L(x)) / r.
    """
    position = float(np.linalg.norm(forces.position))
    scale = BALANCE_FRACTION * max(position, CRITICAL_GRADIENT / BALANCE_FRACTION)
    return bool(abs(forces.heading) <= BALANCE_FRACTION * max(position, CRITICAL_GRADIENT)
                and left < 0.0 < right and min(-left, right) > scale)


def open_space_kind(forces: RestForces, shares, speeds, dissipation: float,
                    lyapunov: float, steering_slopes=None) -> str:
    """The kind of a stall that :func:`stall_kind` leaves ``unresolved``, from the shares of
    ∇L and the speeds; one of ``balanced``, ``steering_kink``, ``creeping``, ``unresolved``.

    - ``balanced``: :func:`pull_balanced` — the target's pull on the platform is cancelled
      by other shares, whatever the speeds (the robot may still oscillate about the balance;
      the arm may creep);
    - ``steering_kink``: :func:`steering_kink` of ``steering_slopes`` — the steering
      chatters across a kink of L with g_h balanced, whatever the speeds;
    - ``creeping``: neither, but moving while L falls slower than :data:`CREEP_RATE`
      (:func:`creeping`);
    - ``unresolved``: none of these (at rest although law (13) would move the platform).

    Args:
        forces: the rest forces of ∇L; :func:`stall_kind` of them is ``unresolved``.
        shares: the rest forces of each family's share, the attraction first.
        speeds: (v, ϖ, ω0..ωn) [ft/s, rad/s].
        dissipation: δ (v² + ϖ² + Σ ωi²), of either sign [L per s].
        lyapunov: L at the state.
        steering_slopes: (left, right) secant slopes of L along the steering direction
            (:func:`steering_kink`), or None: not looked at.
    """
    if pull_balanced(forces, shares):
        return "balanced"
    if steering_slopes is not None and steering_kink(forces, *steering_slopes):
        return "steering_kink"
    if creeping(speeds, dissipation, lyapunov):
        return "creeping"
    return "unresolved"
