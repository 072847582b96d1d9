"""The escape manoeuvre from nonholonomic stalls of law (13): its settings and its landmark.

Law (13) is a smooth static feedback; at a nonholonomic stall (ERRATA E16) the position
gradient of L points sideways, where the car cannot move, and no such feedback can leave it
(Brockett). The escape is a second mode of a hybrid controller (``controller.LbcsController``):

- **Escape mode.** The same L (12) and law (13) with the pseudo-target e0 replaced by a
  landmark p_k and the end-effector terms in their phase-1 form (h = 0, V3's factor 1): a
  complete LbCS function with every obstacle, limit and workspace term, so within the mode
  dL_k/dt = −(δ1 v² + δ2 ϖ² + Σ δ ωi²) exactly and the robot stays in the domain D.
- **Landmark.** Let L* be the nominal L at the stall. The candidates are rings of
  :data:`DIRECTIONS` points around the platform at :data:`RADII` × ``distance``; a candidate
  is feasible when the nominal L with the platform placed there (heading and arm as now, at
  rest), L_k, is below (1 − 2ε) L* (ε = :data:`DESCENT_FRACTION`) and that pose keeps
  ``margin`` from every barrier. Among the feasible candidates those whose straight line from
  the platform keeps every pose inside D come first, then the lowest L_k: a point downhill and
  to the side, where the car would go if it could move sideways; the escape LbCS gets there
  by a manoeuvre (reverse, turn).
- **Return** at the first of: the nominal L falls to the return level
  L_r = L_k + ½ (L* − L_k), below (1 − ε) L*; arrival within the arrival radius of the
  landmark (``arrival_radius``, at most a quarter of the landmark's initial distance);
  ``max_duration``; the escape mode itself stalling. After a return by descent any later
  nominal stall has an L below L_r < L* (the nominal L never rises within a mode), so the same
  stall is not revisited; ``max_escapes`` bounds the rest: the switching is finite by
  construction. A landmark whose escape returned without lowering the nominal L
  (:func:`failed_landmarks`) is not chosen again.
- **Parking** (:func:`choose_parking`): near the goal, where no pose has a lower L, a landmark
  behind (or ahead of) the pseudo-target on the heading line; the car backs up and comes in
  straight. The rise of L it accepts is bounded and recorded (switch kind ``park``) and
  counted by ``max_escapes``.

Pure NumPy (and the compiled kernel when available); no Drake systems.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.potentials import LbcsParameters

#: Landmark directions around the platform, evenly spaced.
DIRECTIONS = 16
#: Landmark radii, in units of ``escape.distance``: the small ones serve stalls near the goal,
#: where L is small and a far landmark cannot be lower.
RADII = (0.25, 0.5, 1.0, 1.5, 2.0)
#: ε: an escape returns when the nominal L is below (1 − ε) L*; a landmark must offer
#: (1 − 2ε) L*.
DESCENT_FRACTION = 0.01
#: Poses checked along the straight line to a landmark (besides the landmark itself).
PATH_SAMPLES = 4
#: Candidates this near (× ``distance``) a landmark whose escape failed are skipped.
AVOID_RADIUS = 0.5
#: Relative fall of L below which a window of ``stall_time`` counts as a stall (ERRATA E12),
#: for the run's monitor and the escape's own check alike.
STALL_RELATIVE_FALL = 1e-3
#: Speeds below this fraction of their limits (|v|/v_max, |ϖ|/ϖ_max, |ωi|/u_max) are at rest.
REST_SPEED_RATIO = 0.02

#: Kinds of the recorded switches, by code (the code is what the Context holds).
SWITCH_KINDS = ("start", "return_descended", "return_arrived", "return_timeout",
                "return_stalled", "park")
#: Why a stall was not escaped, by code (0: it was, or no stall yet).
REFUSALS = (
    "",
    "the stall is a critical point of L",
    "the platform is still moving",
    "no feasible landmark",
    "the escape cap was reached",
    "two escapes from a stall at this L already failed",
    "the escapes of this leg of the route were spent",
)
(REFUSED_CRITICAL, REFUSED_UNRESOLVED, REFUSED_NO_LANDMARK, REFUSED_CAP, REFUSED_REVISITED,
 REFUSED_LEG) = (1, 2, 3, 4, 5, 6)
#: The refusals of a stall with the platform held that the escape cannot leave: the run ends
#: there (the platform still moving is looked at again), unless a route plans again (ERRATA
#: E23; for :data:`REFUSED_LEG`, only then, E29).
FINAL_REFUSALS = (REFUSED_CRITICAL, REFUSED_NO_LANDMARK, REFUSED_CAP, REFUSED_REVISITED,
                  REFUSED_LEG)
#: A stall whose L is within this fraction of the L* of :data:`MAX_FAILED_REVISITS` failed
#: escapes is the same stall come back: the robot is boxed in, and it is not escaped again.
REVISIT_FRACTION = 0.005
MAX_FAILED_REVISITS = 2


@dataclasses.dataclass(frozen=True)
class EscapeSettings:
    """The escape's numbers (``config.Escape``), in the controller's units."""

    mode: str = "none"
    stall_time: float = 5.0  # [s]
    check_period: float = 0.5  # [s]
    distance: float = 4.0  # [ft]
    margin: float = 0.5  # [ft]
    arrival_radius: float = 0.5  # [ft]
    max_duration: float = 20.0  # [s]
    max_escapes: int = 5
    park_in_niche: bool = False  # a parking keeps no more room than the stall's, if less
    max_per_leg: int = 0  # escapes per leg while a route can plan again; 0: no limit (E29)
    critical_points: bool = False  # a stall at a critical point of L is escaped too (E32)

    @property
    def enabled(self) -> bool:
        return self.mode != "none"

    @classmethod
    def from_config(cls, escape) -> EscapeSettings:
        """From a ``config.Escape``."""
        return cls(**{f.name: getattr(escape, f.name) for f in dataclasses.fields(cls)})


def escape_parameters(params: LbcsParameters, landmark) -> LbcsParameters:
    """The parameters of the escape LbCS towards ``landmark``: e0 replaced, and the two-step
    weights of the latched mode's phase 1 (h = 0, V3's factor 1), whatever the mode."""
    return dataclasses.replace(
        params, pseudo_target=np.array(landmark, dtype=float), two_step="latched"
    )


def candidates(x, settings: EscapeSettings) -> np.ndarray:
    """The landmark candidates (K, 2) around the platform centre (x0, y0) [ft]."""
    angles = np.arange(DIRECTIONS) * (2.0 * math.pi / DIRECTIONS)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.concatenate(
        [np.asarray(x[:2], dtype=float) + radius * settings.distance * ring for radius in RADII]
    )


class _Evaluator:
    """Nominal L and the margins of a pose, by the kernel when available."""

    def __init__(self, params: LbcsParameters, phase: int):
        self._params, self._phase = params, phase
        self._fast = kernel.FastParameters(params) if kernel.AVAILABLE else None

    def __call__(self, y):
        """(L, in D, smallest clearance, smallest workspace margin) at state y."""
        if self._fast is not None:
            ev = kernel.FastEvaluation(y, self._fast, self._phase)
        else:
            ev = potentials.evaluate(y, self._params, self._phase)
        clearance = float(np.min(ev.clearance, initial=math.inf))
        return float(ev.lyapunov), bool(ev.in_domain), clearance, float(ev.min_workspace_margin)


def choose_landmark(x, params: LbcsParameters, phase: int, settings: EscapeSettings,
                    lyapunov_star: float, avoid=()):
    """The landmark of an escape from a stall at x, or None when no candidate is feasible.

    Args:
        x: the state at the stall (2n+7,).
        params: the nominal scheme's parameters.
        phase: the nominal phase in force (latched mode), else 1.
        settings: the escape's settings.
        lyapunov_star: L*, the nominal L at the stall.
        avoid: landmarks (2,) of earlier escapes that failed (:func:`failed_landmarks`):
            candidates within :data:`AVOID_RADIUS` × ``distance`` of one are
            skipped, so a failed escape is not repeated as it was.

    Returns:
        (landmark (2,) or None, L_k: the nominal L at rest there, or nan).
    """
    evaluate = _Evaluator(params, phase)
    rest = _at_rest(x, params.n)

    def feasible(y):
        L, inside, clearance, workspace = evaluate(y)
        return L, inside and clearance >= settings.margin and workspace >= settings.margin

    best, best_key = None, (True, math.inf)
    limit = (1.0 - 2.0 * DESCENT_FRACTION) * lyapunov_star
    avoid = [np.asarray(a, dtype=float) for a in avoid]
    for point in candidates(x, settings):
        if any(math.hypot(*(point - a)) < AVOID_RADIUS * settings.distance for a in avoid):
            continue
        y = rest.copy()
        y[0:2] = point
        L, ok = feasible(y)
        if not (ok and L < limit and (False, L) < best_key):
            continue
        blocked = not _path_clear(evaluate, rest, point)
        if (blocked, L) < best_key:
            best, best_key = point, (blocked, L)
    return best, (best_key[1] if best is not None else math.nan)


def _at_rest(x, n: int) -> np.ndarray:
    """The state x with every speed zero (v, ϖ and ω0..ωn)."""
    rest = np.asarray(x, dtype=float).copy()
    rest[3:5] = 0.0
    rest[6 + n:] = 0.0
    return rest


def _path_clear(evaluate, rest, point) -> bool:
    """Whether the platform stays in D at :data:`PATH_SAMPLES` poses on the straight line
    from the rest state's position to ``point`` (heading and arm as at rest)."""
    y = rest.copy()
    for s in np.arange(1, PATH_SAMPLES + 1) / (PATH_SAMPLES + 1):
        y[0:2] = (1.0 - s) * rest[0:2] + s * point
        if not evaluate(y)[1]:
            return False
    return True


def return_level(lyapunov_star: float, lyapunov_landmark: float) -> float:
    """L_r: an escape returns when the nominal L falls to it (halfway down to the landmark's
    L_k, and at least ε L* below L*)."""
    level = lyapunov_landmark + 0.5 * (lyapunov_star - lyapunov_landmark)
    return min(level, (1.0 - DESCENT_FRACTION) * lyapunov_star)


def arrival_radius(x, landmark, settings: EscapeSettings) -> float:
    """The arrival radius of an escape from x: ``arrival_radius``, at most a quarter of the
    distance to the landmark [ft] (a near landmark is then still reached, not just touched)."""
    distance = math.hypot(landmark[0] - x[0], landmark[1] - x[1])
    return min(settings.arrival_radius, 0.25 * distance)


def platform_at_rest(x, params: LbcsParameters) -> bool:
    """|v|/v_max and |ϖ|/ϖ_max below :data:`REST_SPEED_RATIO`. The arm may still move: a
    platform held at a nonholonomic stall while the arm creeps or chatters across a kink
    (ERRATA E7; scenario 3 with Table 2's gains) makes no progress either."""
    return bool(max(abs(x[3]) / params.v_max, abs(x[4]) / params.varpi_max) < REST_SPEED_RATIO)


#: A platform that has moved less than this since the progress mark is held [ft].
HELD_DISTANCE = 0.1


def platform_held(x, mark, params: LbcsParameters) -> bool:
    """The platform is held at a stall: at rest (:func:`platform_at_rest`), or, with its speeds
    chattering across a kink of the minimum distance (ERRATA E7), within
    :data:`HELD_DISTANCE` of where it was at the progress mark ``mark`` = (x0, y0)."""
    if platform_at_rest(x, params):
        return True
    moved = math.hypot(float(x[0]) - float(mark[0]), float(x[1]) - float(mark[1]))
    return bool(moved < HELD_DISTANCE)


#: Parking (a stall near the goal with no lower pose): the landmark is this far behind the
#: pseudo-target along the heading, in units of ``escape.distance``, first that fits; the
#: negative ones are ahead of it (the nominal law then comes in reversing).
PARK_BACK = (0.75, 1.0, 0.5, 1.25, -0.75, -1.0, -0.5, -1.25)
#: Lateral shifts of a parking landmark from the line through the pseudo-target along the
#: heading, in units of the residual sideways error b: on the line, then past it (the
#: approach drifts back towards the side it came from), then short of it. The k-th parking of
#: a run starts at the k-th shift, so a parking that led back to the same stall is not
#: repeated as it was.
PARK_SHIFT = (0.0, 1.0, 2.0, -1.0)
#: A stall is "near the goal" for parking when the platform is within this many
#: ``escape.distance`` of the pseudo-target.
PARK_RANGE = 1.0


def choose_parking(x, params: LbcsParameters, phase: int, settings: EscapeSettings,
                   attempt: int = 0):
    """The landmark of a parking manoeuvre from a stall at x near the goal, or None.

    Near the pseudo-target e0 a nonholonomic stall (ERRATA E16) leaves the platform a fraction
    of a foot beside e0 with the end-effector on its target: no pose has a lower L, so
    :func:`choose_landmark` finds nothing. A car reaches such a point by backing up and coming
    in straight: the parking landmark is p_k = e0 − D h + s b n (h, n the heading and its
    normal, b = (e0 − p)·n the sideways error, D from :data:`PARK_BACK`, s from
    :data:`PARK_SHIFT` from the ``attempt``-th on), the first that keeps ``margin`` from every
    barrier with a straight path inside D; with ``park_in_niche``, where none does and the
    platform stalled with less than ``margin``, the first that keeps as much as it keeps
    there. The escape LbCS reverses there; the nominal law then approaches e0 along the
    heading. This accepts a rise of the nominal L, bounded by L at the landmark (at most
    ½ (D + |e0 − p|)² above the stall's attraction, plus the barriers at the landmark), and
    recorded (switch kind ``park``); the cap ``max_escapes`` counts it.

    Returns:
        (landmark (2,) or None, the nominal L at rest there, or nan).
    """
    x = np.asarray(x, dtype=float)
    e0 = np.asarray(params.pseudo_target, dtype=float)
    error = e0 - x[:2]
    if math.hypot(*error) > PARK_RANGE * settings.distance:
        return None, math.nan
    h = np.array([math.cos(x[2]), math.sin(x[2])])
    n = np.array([-h[1], h[0]])
    b = float(error @ n)
    evaluate = _Evaluator(params, phase)
    rest = _at_rest(x, params.n)
    margins = [settings.margin]
    if settings.park_in_niche:  # then no more room than the platform keeps where it stalled
        niche = max(0.0, min(evaluate(rest)[2:]))
        if niche < settings.margin:
            margins.append(niche)
    k = attempt % len(PARK_SHIFT)
    shifts = PARK_SHIFT[k:] + PARK_SHIFT[:k]
    for margin, back, shift in itertools.product(margins, PARK_BACK, shifts):
        point = e0 - back * settings.distance * h + shift * b * n
        y = rest.copy()
        y[0:2] = point
        L, inside, clearance, workspace = evaluate(y)
        if not (inside and clearance >= margin and workspace >= margin and math.isfinite(L)):
            continue
        if _path_clear(evaluate, rest, point):
            return point, L
    return None, math.nan


def _failed_starts(log):
    """The start records of the escapes of a switch log (:meth:`LbcsController.escape_log`)
    that failed: they returned (stalled, timed out, or even arrived) with the nominal L not
    below its value L* at their start."""
    return (start for start, end in itertools.pairwise(log)
            if start["kind"] == "start" and end["lyapunov_after"] >= start["lyapunov_before"])


def failed_escapes_from(log, lyapunov: float) -> int:
    """How many failed escapes of a switch log (:func:`_failed_starts`) started from a stall
    whose L* is within :data:`REVISIT_FRACTION` of ``lyapunov``."""
    return sum(1 for start in _failed_starts(log)
               if abs(start["lyapunov_before"] - lyapunov) <= REVISIT_FRACTION * lyapunov)


def failed_landmarks(log) -> list:
    """The landmarks of the failed escapes of a switch log (:func:`_failed_starts`)."""
    return [start["landmark"] for start in _failed_starts(log)]
