"""Why a run of law (13) stopped: the kind of a stall from the gradient of L (ERRATA E16).

Law (13) is at rest (v = ϖ = ω = 0 and ρ1 = ρ2 = σ = 0) exactly where

- the heading component of the platform's position gradient vanishes,
  g_h = ∇_(x0,y0) L · h = 0 with h = (cos ϑ, sin ϑ),
- the steering component vanishes, (ℓ0/2) ∇_(x0,y0) L · n + ∂L/∂ϑ = 0 with
  n = (−sin ϑ, cos ϑ), and
- every joint's component vanishes, ∂L/∂θi = 0.

That is a critical point of L only if ∇_(x0,y0) L itself vanishes. Otherwise the position
gradient points along n, sideways, where the car cannot move: a *nonholonomic* stall, which a
sideways step would leave downhill, but no smooth static feedback can (Brockett's condition).

Which term holds the robot: :func:`family_gradients` splits ∇L into the shares of the families
of L (12) = V1 + V2 + V3 + G·A, A = Σ_f A_f, with family f's share ∇(G·A_f) = A_f ∇G + G ∇A_f,
in one AutoDiffXd pass through :func:`potentials._terms`; the shares add up to ∇L exactly.
:func:`diagnose` turns the final state of a stalled run into the summary's ``stall_kind``,
``stall_forces`` and ``stall_dominant``.

What holds the robot where it is not at rest under law (13) (ERRATA E16): far from the
pseudo-target G multiplies every avoidance term, so the pushes of many obstacles can cancel the
target's pull on the platform (``balanced``, the pushing families named), or the robot moves
while L falls too slowly to pass the stall test (``creeping``); :func:`describe_motion` says
from the run's last ``stall_time`` how it moved (an oscillation in place, a slow orbit, a
drift, or only the arm), and every message names the largest shares.

Pure NumPy and AutoDiffXd, no Drake systems.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, InitializeAutoDiff

from lbcs_drake.model import potentials
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.stall import (  # noqa: F401 (the rest forces and the stall's kinds, re-exported)
    BALANCE_FRACTION,
    CREEP_RATE,
    CRITICAL_GRADIENT,
    REST_SPEED,
    STALL_KINDS,
    STEERING_REACH,
    RestForces,
    joints_unbalanced,
    open_space_kind,
    platform_balanced,
    pull_balanced,
    rest_forces,
    stall_kind,
    steering_kink,
)

# ---- which term of L holds the robot: ∇L split by family ----

#: The families of L (12) that are not obstacles, in the order of :func:`family_gradients`
#: (spheres "sphere k" and rods "rod k" come between the joint limits and the workspace).
ATTRACTION = "attraction"  # V1 + V2 (4): pseudo-target, end-effector and kinetic terms
ANGLE_RESTORING = "angle restoring"  # V3 (5)
VELOCITY_LIMITS = "velocity limits"  # G·α Σ 1/U (6)
JOINT_LIMITS = "joint limits"  # G·β Σ 1/S (7)
ARM_WORKSPACE = "arm workspace"  # G·ς Σ 1/B (10)
PLATFORM_WORKSPACE = "platform workspace"  # G·μ Σ 1/H (11), the bounded corners (ERRATA E5)


def family_names(num_spheres: int, num_rods: int) -> list[str]:
    """The names of the families of L, in the order of :func:`family_gradients`."""
    return (
        [ATTRACTION, ANGLE_RESTORING, VELOCITY_LIMITS, JOINT_LIMITS]
        + [f"sphere {k + 1}" for k in range(num_spheres)]
        + [f"rod {k + 1}" for k in range(num_rods)]
        + [ARM_WORKSPACE, PLATFORM_WORKSPACE]
    )


def is_obstacle(name: str) -> bool:
    """True for the families of the fixed obstacles, "sphere k" and "rod k"."""
    return name.startswith(("sphere ", "rod "))


@dataclasses.dataclass(frozen=True)
class FamilyGradients:
    """Each family's share of L (12) and of its gradient at one state.

    Attributes:
        names: the families (:func:`family_names`).
        values: (F,) each family's share of L; they add up to L.
        gradients: (F, 2n+7) the gradient of each share; they add up to ∇L (or, with
            ``law=True``, to the gradient law (13) uses).
    """

    names: list[str]
    values: np.ndarray
    gradients: np.ndarray

    @property
    def total(self) -> np.ndarray:
        """Σ_f of the shares' gradients: ∇L."""
        return self.gradients.sum(axis=0)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.gradients[self.names.index(name)]


def _shares(t, x, P: potentials.LbcsParameters):
    """Each family's share of L from the terms of :func:`potentials._terms`, in name order."""
    idx = StateIndex(P.n)
    v, varpi, omega = x[3], x[4], x[idx.omega]
    G = t.G
    attraction = 0.5 * t.d2 + 0.5 * (v * v + varpi * varpi) + 0.5 * t.h * t.E2 + 0.5 * (omega @ omega)
    restoring = 0.5 * P.angle_restoring * t.k3 * t.sum_dtheta2
    # A_f per avoidance family; W and R are (bodies, obstacles): obstacle k sums column k
    avoidance = [
        P.velocity_limits * np.sum(1.0 / t.U),
        P.joint_limits * np.sum(1.0 / t.S),
        *(P.sphere_avoidance * np.sum(t.sphere_terms, axis=0)),
        *(P.rod_avoidance * np.sum(t.rod_terms, axis=0)),
        P.arm_workspace * np.sum(1.0 / t.B),
        P.platform_workspace * np.sum(1.0 / t.H[: t.n_corners]),
    ]
    weighted = [G * A_f for A_f in avoidance]
    if P.speed_floor > 0.0:  # ERRATA E25: the floor's term belongs to the velocity limits
        weighted[0] = weighted[0] + potentials.speed_floor_term(t.U, P)
    shares = [attraction, restoring] + weighted
    # each share's derivative with respect to the end-effector weight h: G = ½ d² + ½ h E²,
    # so ∂(G·A_f)/∂h = ½ E² A_f; V3's k3 = 1 − h/c⁴ (ERRATA E2)
    half_E2 = 0.5 * t.E2
    d_dh = [half_E2, -0.5 * P.angle_restoring * t.sum_dtheta2 / P.switch_distance**4]
    d_dh += [half_E2 * A_f for A_f in avoidance]
    return shares, d_dh


def _gradient_of(value, size: int) -> np.ndarray:
    """The derivatives of an AutoDiffXd (zeros for a constant or a plain float)."""
    if isinstance(value, AutoDiffXd):
        derivatives = value.derivatives()
        return derivatives if derivatives.size else np.zeros(size)
    return np.zeros(size)


def family_gradients(x, P: potentials.LbcsParameters, phase: int = 1,
                     law: bool = False) -> FamilyGradients:
    """Splits L (12) and ∇L at x into the shares of its families, by AutoDiffXd.

    L = V1 + V2 + V3 + G·A with A = Σ_f A_f: "attraction" is V1 + V2 (pseudo-target,
    end-effector and kinetic terms, ERRATA E1), "angle restoring" V3 (ERRATA E2), and every
    avoidance family f (velocity limits U, joint limits S, each sphere k over all bodies, each
    rod k over all bodies, arm workspace B, platform workspace H for the bounded corners,
    ERRATA E5) has the share G·A_f, whose gradient is A_f ∇G + G ∇A_f.

    Args:
        x: the state (2n+7,).
        P: the parameters.
        phase: the latched mode's phase (ignored by the other modes).
        law: in ``gain_scheduled``, split the gradient law (13) uses instead, in which h_c is
            a gain (ERRATA E11): each share's ∂/∂h_c · ∇h_c is dropped. Identical to ∇L in the
            other modes and outside the switch disc.

    Returns:
        The :class:`FamilyGradients`; its gradients add up to
        ``potentials.evaluate(x, P, phase).gradient`` (``.law_gradient`` with ``law=True``).
    """
    x = np.asarray(x, dtype=float)
    size = len(x)
    xa = InitializeAutoDiff(x).ravel()
    t = potentials._terms(xa, P, phase)
    shares, d_dh = _shares(t, xa, P)
    values = np.array([_float(s) for s in shares])
    gradients = np.array([_gradient_of(s, size) for s in shares])
    if law and P.two_step == "gain_scheduled":
        grad_h = _gradient_of(t.h, size)
        if np.any(grad_h):
            gradients -= np.outer([_float(w) for w in d_dh], grad_h)
    return FamilyGradients(family_names(len(P.sphere_radii), len(P.rod_radii)), values, gradients)


def _float(value) -> float:
    return float(value.value()) if isinstance(value, AutoDiffXd) else float(value)


# ---- the diagnosis of a stalled run, for its summary ----

#: The summary fields :func:`summarise_stall` adds (null unless the run stalled).
STALL_FIELDS = ("stall_kind", "stall_forces", "stall_dominant")


def forces_dict(forces: RestForces) -> dict:
    """A :class:`RestForces` as plain JSON: floats and a list per joint."""
    return {
        "position": [float(v) for v in forces.position],
        "heading": float(forces.heading),
        "normal": float(forces.normal),
        "heading_derivative": float(forces.heading_derivative),
        "steering": float(forces.steering),
        "joints": [float(v) for v in forces.joints],
    }


def _acted_on(forces: RestForces) -> np.ndarray:
    """The components law (13) acts on: g_h (ρ1), the steering balance (ρ2), ∂L/∂θi (σi)."""
    return np.concatenate([[forces.heading, forces.steering], forces.joints])


@dataclasses.dataclass(frozen=True)
class StallDiagnosis:
    """Why law (13) is at rest at a state: the kind, the forces by family, the dominant one.

    Attributes:
        kind: one of :data:`STALL_KINDS` (:func:`stall_kind` of ``forces``).
        forces: the rest forces of the gradient law (13) uses.
        family_forces: the rest forces of each family's share, by name; they add up to
            ``forces`` (:func:`family_gradients`).
        dominant: the family that holds the robot (:func:`dominant_family`).
        kinks: the joints that rest on a kink of L (ERRATA E7), as (i, left slope, right
            slope) of L along θi: L rises both ways although ∂L/∂θi is not balanced.
        speeds: (v, ϖ, ω0..ωn) at the state [ft/s, rad/s] (None: not given).
        lyapunov: L at the state (None: not given).
        dissipation: δ (v² + ϖ² + Σ ωi²) at the state [L per s] (None: not given).
        motion: how the robot moved before the state (:func:`describe_motion`), or None.
    """

    kind: str
    forces: RestForces
    family_forces: dict
    dominant: str
    kinks: tuple = ()
    speeds: np.ndarray | None = None
    lyapunov: float | None = None
    dissipation: float | None = None
    motion: Motion | None = None

    def summary_fields(self) -> dict:
        """``stall_kind``, ``stall_forces`` (total and by family) and ``stall_dominant``."""
        return {
            "stall_kind": self.kind,
            "stall_forces": {
                "total": forces_dict(self.forces),
                "by_family": {name: forces_dict(f) for name, f in self.family_forces.items()},
            },
            "stall_dominant": self.dominant,
        }

    def message(self) -> str:
        """One clause for the run's message, naming the kind and the dominant term; it ends
        with the largest shares of ∇_(x0,y0) L (:func:`largest_shares`)."""
        return f"{self._kind_text()}; {_largest_text(self.family_forces)}"

    def _kind_text(self) -> str:
        f = self.forces
        position = float(np.linalg.norm(f.position))
        if self.kind == "balanced":
            return self._balanced_text()
        if self.kind == "creeping":
            return self._creeping_text()
        if self.kind == "steering_kink":
            return (
                f"steering kink stall (E7, E16): g_h = {f.heading:.3g} is balanced and L rises "
                f"both ways along the steering within {STEERING_REACH:g} rad although the "
                f"steering balance is {f.steering:.3g}: the steering chatters across a kink "
                f"of the minimum distance; {self.dominant} holds the platform"
                f"{self._motion_text()}{_kinks_text(self.kinks)}"
            )
        if self.kind == "nonholonomic":
            text = (
                f"nonholonomic stall (E16): the position gradient {position:.3g} is normal to "
                f"the heading; {self.dominant} holds the platform"
            )
            creeping = [i for i in joints_unbalanced(f)
                        if i not in {kink[0] for kink in self.kinks}]
            if creeping:
                i = max(creeping, key=lambda i: abs(f.joints[i]))
                text += f"; the arm still creeps (∂L/∂θ{i} = {f.joints[i]:.3g})"
            return text + _kinks_text(self.kinks)
        if self.kind == "critical_point":
            largest = float(np.abs(np.concatenate([f.position, [f.heading_derivative],
                                                   f.joints])).max())
            return (
                f"critical point of L (E11): no component of ∇L exceeds {largest:.2g}; "
                f"largest share: {self.dominant}"
            )
        text = f"unresolved stall: not at rest under law (13), {_unbalanced(f)}"
        return f"{text}{_kinks_text(self.kinks)}; largest share: {self.dominant}"

    def _balanced_text(self) -> str:
        f = self.forces
        pull = self.family_forces.get(ATTRACTION)
        pushing = balancing_families(self.family_forces)
        named = pushing[:BALANCING_NAMED]
        shares = ", ".join(f"{float(np.linalg.norm(self.family_forces[name].position)):.3g}"
                           for name in named)
        text = (
            f"balanced stall (E16): the platform is held where the pull of the target "
            f"(share {float(np.linalg.norm(pull.position)):.3g}) is balanced by the push of "
            f"{', '.join(named) or 'nothing'} (shares {shares or '–'})"
        )
        obstacles = [name for name in pushing if is_obstacle(name)]
        if len(obstacles) > len([name for name in named if is_obstacle(name)]):
            push = sum(self.family_forces[name].position for name in obstacles)
            text += f" ({len(obstacles)} obstacles push, together {np.linalg.norm(push):.3g})"
        text += f"; net g_h = {f.heading:.3g}, steering balance = {f.steering:.3g}"
        text += self._motion_text()
        creeping = [i for i in joints_unbalanced(f) if i not in {k[0] for k in self.kinks}]
        if creeping:
            i = max(creeping, key=lambda i: abs(f.joints[i]))
            text += f"; the arm still creeps (∂L/∂θ{i} = {f.joints[i]:.3g})"
        return text + _kinks_text(self.kinks)

    def _creeping_text(self) -> str:
        rate = (100.0 * abs(self.dissipation) / self.lyapunov
                if self.lyapunov and self.dissipation is not None else float("nan"))
        text = (
            f"creeping stall (E16): the robot moves while L falls by {rate:.2g} % per s"
            f"{self._motion_text()}; law (13) still acts on {_unbalanced(self.forces)}"
        )
        return f"{text}{_kinks_text(self.kinks)}; largest share: {self.dominant}"

    def _motion_text(self) -> str:
        if self.motion is not None:
            return f"; {self.motion.text()}"
        if self.speeds is not None and np.abs(self.speeds).max(initial=0.0) > REST_SPEED:
            v, varpi = self.speeds[0], self.speeds[1]
            omega = float(np.abs(self.speeds[2:]).max(initial=0.0))
            return f"; speeds v = {v:.2g} ft/s, ϖ = {varpi:.2g} rad/s, max |ω| = {omega:.2g} rad/s"
        return ""


def _kinks_text(kinks) -> str:
    """The clauses naming the joints that rest on a kink (ERRATA E7), "" if none."""
    return "".join(
        f"; θ{i} rests on a kink of the minimum distance (E7), one-sided slopes "
        f"{left:.3g} and {right:.3g}"
        for i, left, right in kinks
    )


def _unbalanced(forces: RestForces) -> str:
    """Names the largest component law (13) still acts on, for an unresolved stall."""
    acted = _acted_on(forces)
    names = ["g_h", "the steering balance"] + [f"∂L/∂θ{i}" for i in range(len(forces.joints))]
    k = int(np.argmax(np.abs(acted)))
    text = f"{names[k]} = {acted[k]:.3g}"
    return text


#: How many of the pushing families a balanced stall's message names.
BALANCING_NAMED = 4

#: How many shares every stall's message names (:func:`largest_shares`).
LARGEST_NAMED = 3


def balancing_families(family_forces: dict) -> list[str]:
    """The families whose share of ∇_(x0,y0) L pushes against the target's pull, the largest
    push first: those with a component −∇_(x0,y0)(share) · p̂ > 0 along the attraction's
    p̂ = ∇_(x0,y0) V / |∇_(x0,y0) V| (the attraction's gradient points away from the target, so
    a share against it pushes the platform away from the target). [] without an attraction."""
    pull = family_forces.get(ATTRACTION)
    if pull is None or not np.any(pull.position):
        return []
    direction = pull.position / np.linalg.norm(pull.position)
    against = {name: -float(f.position @ direction) for name, f in family_forces.items()
               if name != ATTRACTION}
    return sorted((name for name, push in against.items() if push > 0.0),
                  key=against.get, reverse=True)


def largest_shares(family_forces: dict, count: int = LARGEST_NAMED) -> list[tuple[str, float]]:
    """The ``count`` families with the largest |∇_(x0,y0)| of their share, with it, largest
    first (the attraction included: it is the pull the others balance)."""
    sizes = {name: float(np.linalg.norm(f.position)) for name, f in family_forces.items()}
    return sorted(sizes.items(), key=lambda item: item[1], reverse=True)[:count]


def _largest_text(family_forces: dict) -> str:
    shares = ", ".join(f"{name} {size:.3g}" for name, size in largest_shares(family_forces))
    return f"largest shares of ∇_(x0,y0) L: {shares or 'none'}"


def dominant_family(kind: str, family_forces: dict) -> str:
    """The family that holds the robot at a stall.

    The attraction (V1 + V2) is the pull the others balance, so it is never the answer.
    At a nonholonomic stall the robot is held where the sideways part of the pull,
    (ℓ0/2) g_n, is balanced by ∂L/∂ϑ: the steering balance is what makes such a state a rest
    of law (13) (ERRATA E16), so the dominant family is the one with the largest share
    |(ℓ0/2) g_n,f + ∂L/∂ϑ_f| of it; so at a steering kink, where that balance chatters
    across the kink. At a balanced stall it is the family that pushes hardest
    against the target's pull (the first of :func:`balancing_families`). At any other stall
    it is the family with the largest rest forces overall, |(g_h, steering, ∂L/∂θ0..θn)_f|.
    """
    candidates = {name: f for name, f in family_forces.items() if name != ATTRACTION}
    if not candidates:
        return ATTRACTION
    if kind == "balanced":
        pushing = balancing_families(family_forces)
        if pushing:
            return pushing[0]
    if kind in ("nonholonomic", "steering_kink"):
        measure = {name: abs(f.steering) for name, f in candidates.items()}
    else:
        measure = {name: float(np.linalg.norm(_acted_on(f))) for name, f in candidates.items()}
    return max(measure, key=measure.get)


def diagnose(x, P: potentials.LbcsParameters, phase: int = 1,
             history=None) -> StallDiagnosis:
    """The kind of rest law (13) is at in state x, and the family that holds it there.

    The forces are those of the gradient law (13) uses (``law=True`` of
    :func:`family_gradients`; ∇L itself except in ``gain_scheduled``). The kind is
    :func:`stall_kind` of them; where that is ``unresolved``, :func:`open_space_kind` of the
    shares and of the speeds in x (``balanced``, ``creeping`` or still ``unresolved``). The
    kind depends on x alone; ``history`` only describes the motion in the message.

    Args:
        x: the state (2n+7,).
        P: the parameters.
        phase: the latched mode's phase.
        history: (times (T,), states (T, 2n+7)) before x, e.g. the run's last
            ``stall_time`` (:func:`describe_motion`); None: the message gives the speeds.
    """
    x = np.asarray(x, dtype=float)
    shares = family_gradients(x, P, phase, law=True)
    ell0 = P.robot.axle_distance
    family_forces = {name: rest_forces(g, x, ell0) for name, g in zip(shares.names,
                                                                         shares.gradients)}
    forces = rest_forces(shares.total, x, ell0)
    index = StateIndex(P.n)
    speeds = np.concatenate([x[3:5], x[index.omega]])
    lyapunov = float(shares.values.sum())
    dissipation = -P.convergence * float(speeds @ speeds)
    kind = stall_kind(forces)
    if kind == "unresolved":
        ordered = [family_forces[ATTRACTION]] + [f for name, f in family_forces.items()
                                                 if name != ATTRACTION]
        slopes = steering_slopes(x, P, phase)
        kind = open_space_kind(forces, ordered, speeds, dissipation, lyapunov, slopes)
    kinks = _joint_kinks(x, P, phase, forces) if kind != "critical_point" else ()
    motion = describe_motion(*history, P.n) if history is not None else None
    return StallDiagnosis(kind, forces, family_forces, dominant_family(kind, family_forces),
                          kinks, speeds, lyapunov, dissipation, motion)


# ---- how the robot moved before a stall ----

#: A platform whose path over the window is shorter than this has not moved [ft]
#: (the run's default convergence tolerance).
MOTION_TOLERANCE = 0.1

#: A joint whose angle ranged over more than this in the window swung [rad].
SWING_TOLERANCE = 0.05


@dataclasses.dataclass(frozen=True)
class Motion:
    """How the robot moved over a window of the log (:func:`describe_motion`).

    Attributes:
        duration: the window's length [s].
        path: the length of the platform's path [ft].
        displacement: the distance from the window's first position to its last [ft].
        turn: Σ |Δϑ|, how far the heading turned back and forth [rad].
        net_turn: the heading's last value minus its first [rad].
        reversals: how many times v changed sign.
        joint_swing: (n+1,) each joint's range max θi − min θi [rad].
    """

    duration: float
    path: float
    displacement: float
    turn: float
    net_turn: float
    reversals: int
    joint_swing: np.ndarray

    @property
    def pattern(self) -> str:
        """``still`` (the platform did not move, nor did the arm swing), ``arm`` (only the
        arm swung), ``oscillation`` (v reversed at least twice and the platform ended within
        half its path of where it started), ``orbit`` (the heading turned one way by at least
        π, the platform ending within half its path) or ``drift`` (any other motion)."""
        if self.path < MOTION_TOLERANCE:
            swung = self.joint_swing.max(initial=0.0) > SWING_TOLERANCE
            return "arm" if swung else "still"
        back = self.displacement < 0.5 * self.path
        if back and abs(self.net_turn) >= math.pi:
            return "orbit"
        if back and self.reversals >= 2:
            return "oscillation"
        return "drift"

    def text(self) -> str:
        """The motion in words, for the message."""
        i = int(np.argmax(self.joint_swing)) if self.joint_swing.size else 0
        swing = (f"; θ{i} swung over {self.joint_swing[i]:.2g} rad"
                 if self.joint_swing.size and self.joint_swing[i] > SWING_TOLERANCE else "")
        over = f"over the last {self.duration:.3g} s"
        pattern = self.pattern
        if pattern == "still":
            return f"the robot did not move {over}"
        if pattern == "arm":
            return f"the platform did not move {over}{swing}"
        if pattern == "orbit":
            text = (f"the platform orbits slowly {over}: the heading turned {self.net_turn:.2g} "
                    f"rad along a path of {self.path:.2g} ft, ending {self.displacement:.2g} ft "
                    f"from where it was")
        elif pattern == "oscillation":
            text = (f"the platform oscillates in place {over}: v reversed {self.reversals} "
                    f"times along a path of {self.path:.2g} ft, ending {self.displacement:.2g} ft "
                    f"from where it was")
        else:
            text = (f"the platform drifts {self.displacement:.2g} ft {over} "
                    f"({self.displacement / max(self.duration, 1e-12):.2g} ft/s)")
        return text + swing


def describe_motion(times, states, n: int) -> Motion:
    """How the robot moved over logged states (e.g. the run's last ``stall_time``).

    Args:
        times: (T,) [s].
        states: (T, 2n+7).
        n: the number of links.
    """
    times = np.asarray(times, dtype=float)
    states = np.atleast_2d(np.asarray(states, dtype=float))
    theta = states[:, StateIndex(n).theta]
    xy = states[:, 0:2]
    heading = states[:, 2]
    signs = np.sign(states[:, 3])
    signs = signs[signs != 0]
    return Motion(
        duration=float(times[-1] - times[0]) if times.size else 0.0,
        path=float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()),
        displacement=float(np.linalg.norm(xy[-1] - xy[0])),
        turn=float(np.abs(np.diff(heading)).sum()),
        net_turn=float(heading[-1] - heading[0]),
        reversals=int(np.count_nonzero(np.diff(signs))),
        joint_swing=theta.max(axis=0) - theta.min(axis=0),
    )


def steering_slopes(x, P: potentials.LbcsParameters, phase: int = 1,
                    reach: float = STEERING_REACH) -> tuple[float, float]:
    """The secant slopes (left, right) of L along the steering direction s = ((ℓ0/2) n, 1) in
    (x0, y0, ϑ), the motion ρ2 makes, over ``reach`` on either side of x [L per rad]
    (:func:`stall.steering_kink`)."""
    x = np.asarray(x, dtype=float)
    step = np.zeros_like(x)
    half = 0.5 * P.robot.axle_distance
    step[0:3] = (-half * math.sin(x[2]), half * math.cos(x[2]), 1.0)
    here = potentials.lyapunov(x, P, phase)
    right = (potentials.lyapunov(x + reach * step, P, phase) - here) / reach
    left = (here - potentials.lyapunov(x - reach * step, P, phase)) / reach
    return float(left), float(right)


#: The step of the one-sided slopes of :func:`_joint_kinks` [rad].
KINK_STEP = 1e-7


def _joint_kinks(x, P: potentials.LbcsParameters, phase: int, forces: RestForces) -> tuple:
    """The unbalanced joints where L rises on both sides (a kink minimum, ERRATA E7).

    A link parallel to a rod makes the minimum distance, and so L, non-differentiable
    (ERRATA E7): there ∂L/∂θi is one of two one-sided slopes, and law (13) can rest (or
    chatter) at the kink although neither slope is zero.
    """
    x = np.asarray(x, dtype=float)
    index = StateIndex(P.n)
    theta = np.arange(index.size)[index.theta]
    scale = BALANCE_FRACTION * max(float(np.linalg.norm(forces.position)), CRITICAL_GRADIENT)
    here = potentials.lyapunov(x, P, phase)
    kinks = []
    for i, component in enumerate(forces.joints):
        if abs(component) <= scale:
            continue
        step = np.zeros_like(x)
        step[theta[i]] = KINK_STEP
        right = (potentials.lyapunov(x + step, P, phase) - here) / KINK_STEP
        left = (here - potentials.lyapunov(x - step, P, phase)) / KINK_STEP
        if left < 0.0 < right and min(-left, right) > scale:
            kinks.append((i, float(left), float(right)))
    return tuple(kinks)


def summarise_stall(result, params: potentials.LbcsParameters) -> StallDiagnosis | None:
    """Adds :data:`STALL_FIELDS` to a run's summary, and the diagnosis to its message.

    The fields are null for every outcome but ``stalled``, so that they always exist. The
    diagnosis is made at the run's final state and phase, where the stall was detected; the
    log's last ``simulation.stall_time`` (default 20 s) describes the motion before it.

    Args:
        result: a ``simulate.SimulationResult`` whose summary is written.
        params: the run's parameters.

    Returns:
        The :class:`StallDiagnosis`, or None when the run did not stall.
    """
    summary = result.summary
    summary.update(dict.fromkeys(STALL_FIELDS))
    if summary.get("outcome") != "stalled":
        return None
    found = diagnose(result.state[-1], params, int(result.phase[-1]),
                     _last_window(result))
    summary.update(found.summary_fields())
    summary["message"] = f"{summary['message']}; {found.message()}"
    return found


def _last_window(result):
    """(times, states) of the run's log over its last ``stall_time``, or None."""
    simulation = getattr(result.scenario, "simulation", None)
    window = getattr(simulation, "stall_time", None) or MOTION_WINDOW
    time = np.asarray(getattr(result, "time", ()), dtype=float)
    if time.size < 2:
        return None
    keep = time >= time[-1] - window
    return time[keep], np.asarray(result.state)[keep]


#: The window :func:`summarise_stall` describes when the scenario gives no stall_time [s].
MOTION_WINDOW = 20.0
