"""Drake's distance queries as a cross-check of the minimum-distance technique (ERRATA E6).

For a state, the plant poses its geometry in a SceneGraph (:mod:`lbcs_drake.systems.scene`) and
``QueryObject.ComputeSignedDistancePairwiseClosestPoints`` gives the signed distance of every
robot body × obstacle pair (robot–robot pairs are filtered out). Our value for the pair is the
minimum-distance technique's: the distance from the body to the obstacle's axis minus the
obstacle's radius (:mod:`lbcs_drake.model.geometry`), with the platform's four side faces merged
into the box they bound. Drake's is corrected by the link capsule's radius (our links are
segments): ours = Drake's + r_link for a link, Drake's for the platform.

The platform box. Our distance is to the four *side* faces (z from 0 to a), Drake's to the
whole box. They agree whenever Drake's witness point on the box lies on a side face (its
edges included); where it lies inside the top (or bottom) face — an obstacle above the
platform, e.g. a bar the platform drives under — ours is legitimately larger. Such pairs are
counted (``top_face``) and checked only for ours ≥ Drake's, not compared for equality.

Penetration. Where a body overlaps an obstacle (either distance negative), Drake's signed
distance is minus the penetration depth and ours the (negative) distance of the axis minus the
radius: different measures, not compared, counted (``penetrating``). A run inside the
domain D never has such a pair; only the last sample of a ``constraint_violated`` run can.

Tolerances: Drake computes sphere pairs in closed form (about 1e-15) and box–capsule and
capsule–capsule pairs iteratively (GJK, typically 1e-6), so sphere pairs are held to
:data:`SPHERE_TOLERANCE` and capsule (rod) pairs to :data:`CAPSULE_TOLERANCE`.

GJK outliers. Along the paper's runs a few capsule pairs come back from the pairwise query
up to 2.5e-4 ft too far (always too far: the query's witness points lie on the two shapes, so
its distance is an upper bound). Such a pair is refined with Drake's exact point query: the
body's signed distance to a point of the rod's axis, ``ComputeSignedDistanceToPoint``, is
convex along the axis, and its minimum (golden-section search) minus the rod's radius is the
pair's distance. Drake's value for the pair is then the smaller of the two upper bounds. The
raw pairwise error and the number of refined pairs are reported as well.

Which states. ``full`` compares every logged state (what :func:`crosscheck_states` does for
any array it is given). ``closest``, the default after a run, compares the same pairs with the
same tolerances at fewer states (:func:`select_samples`): for every obstacle the sample of its
closest approach over the run (the one ``min_clearance_by_obstacle`` comes from, within the
log) and :data:`CLOSEST_NEIGHBOURS` samples either side; a sparse grid of
:data:`GRID_SAMPLES` states spread evenly over the run (the first and the last among them);
and the final state. What it no longer checks: the states between grid points away from
every obstacle's closest approach, i.e. the pairs of bodies that are not the closest to their
obstacle there. Those pairs pass through the same closed forms and the same GJK, and their
clearance is larger than the closest pair's, so an error there does not change any reported
figure; ``full`` checks them on request.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lbcs_drake.model import potentials
from lbcs_drake.model.potentials import body_names
from lbcs_drake.model.problem import resolve

#: Largest accepted |ours − Drake's| for a sphere pair [ft].
SPHERE_TOLERANCE = 1e-9

#: Largest accepted |ours − Drake's| for a rod (capsule) pair [ft].
CAPSULE_TOLERANCE = 1e-4

#: Golden-section iterations of the refinement (0.618^80 ≈ 2e-17 of the rod's length).
REFINE_ITERATIONS = 80

#: ``closest`` mode: samples either side of each obstacle's closest approach.
CLOSEST_NEIGHBOURS = 2

#: ``closest`` mode: states of the sparse grid over the whole run.
GRID_SAMPLES = 16

#: The cross-check's modes: every logged state, or the closest approaches and a sparse grid.
MODES = ("full", "closest")

#: How far inside a side face Drake's witness on the box may lie and still count as on it [ft].
SIDE_FACE_SLACK = 1e-4


@dataclasses.dataclass
class CrosscheckReport:
    """The comparison over a set of states.

    Errors are max |ours − Drake's| over the compared pairs [ft] (0 where none).
    """

    samples: int  # states compared
    pairs: int  # robot body × obstacle pairs per state: (1 + n) × (q + m)
    max_error: float  # max over every compared pair
    max_error_sphere: float
    max_error_capsule: float
    top_face: int  # platform pairs with Drake's witness on the box's top/bottom face
    top_face_violations: int  # of those, pairs where ours < Drake's − tolerance
    worst: str  # the pair and sample of max_error
    pairwise_max_error: float = 0.0  # max error of the pairwise query alone, unrefined
    refined: int = 0  # capsule pairs refined by the point query
    penetrating: int = 0  # pairs overlapping (a distance < 0), not compared
    mode: str = "full"  # which states: every one given, or select_samples' (MODES)
    logged: int | None = None  # states of the run the samples were chosen from

    @property
    def ok(self) -> bool:
        return (
            self.max_error_sphere <= SPHERE_TOLERANCE
            and self.max_error_capsule <= CAPSULE_TOLERANCE
            and self.top_face_violations == 0
        )

    def message(self) -> str:
        """One line for the outcome message."""
        verdict = "agrees" if self.ok else "MISMATCH"
        text = (
            f"distance cross-check {verdict}: max error {self.max_error:.2g} ft over "
            f"{self.samples} samples{self._of_logged()} × {self.pairs} pairs (sphere pairs "
            f"{self.max_error_sphere:.2g} ≤ {SPHERE_TOLERANCE:g}, capsule pairs "
            f"{self.max_error_capsule:.2g} ≤ {CAPSULE_TOLERANCE:g})"
        )
        if self.top_face:
            text += f"; {self.top_face} platform pairs closest to the box's top face, not compared"
            if self.top_face_violations:
                text += f", {self.top_face_violations} of them with ours below Drake's"
        if self.refined:
            text += (
                f"; {self.refined} capsule pairs refined by Drake's point query (pairwise query "
                f"alone: {self.pairwise_max_error:.2g} ft)"
            )
        if self.penetrating:
            text += f"; {self.penetrating} overlapping pairs, not compared"
        if not self.ok:
            text += f"; worst: {self.worst}"
        return text

    def _of_logged(self) -> str:
        if self.logged is None or self.logged == self.samples:
            return ""
        return f" ({self.mode}: of {self.logged} logged)"

    def summary_fields(self) -> dict:
        """The fields of ``summary.json``."""
        return {
            "distance_crosscheck_max_error": float(self.max_error),
            "distance_crosscheck_pairs": int(self.pairs),
            "distance_crosscheck_samples": int(self.samples),
            "distance_crosscheck_max_error_sphere": float(self.max_error_sphere),
            "distance_crosscheck_max_error_capsule": float(self.max_error_capsule),
            "distance_crosscheck_top_face_pairs": int(self.top_face),
            "distance_crosscheck_pairwise_max_error": float(self.pairwise_max_error),
            "distance_crosscheck_refined_pairs": int(self.refined),
            "distance_crosscheck_penetrating_pairs": int(self.penetrating),
            "distance_crosscheck_ok": bool(self.ok),
            "distance_crosscheck_mode": self.mode,
            "distance_crosscheck_logged_samples": int(
                self.samples if self.logged is None else self.logged
            ),
        }


class DistanceCrosscheck:
    """A plant + SceneGraph diagram of a scenario, queried state by state.

    Args:
        scenario: a ``config.Scenario``, or its resolved ``problem.Problem``.
    """

    def __init__(self, scenario):
        from lbcs_drake.systems.builders import build_scene_diagram

        self._diagram, handles = build_scene_diagram(scenario)
        self._plant, self._scene_graph = handles.plant, handles.scene_graph
        self._params = params = handles.params
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = self._plant.GetMyContextFromRoot(self._context)
        self._scene_context = self._scene_graph.GetMyContextFromRoot(self._context)
        robot, env = self._plant.geometry, handles.environment
        self._link_radius = robot.link_radius
        # geometry id -> row (0 the platform, i link i) or column (spheres, then rods)
        self._rows = {gid: i for i, gid in enumerate(robot.bodies)}
        self._cols = {gid: k for k, gid in enumerate((*env.spheres, *env.rods))}
        self._platform = robot.platform
        self._num_spheres = len(env.spheres)
        self._half = np.array([params.robot.half_length, params.robot.half_width])
        self._names = ["platform", *body_names(params.n)[4:]]
        self._obstacles = [f"sphere {k + 1}" for k in range(len(env.spheres))] + [
            f"rod {k + 1}" for k in range(len(env.rods))
        ]

    @property
    def pairs(self) -> int:
        return len(self._rows) * len(self._cols)

    def ours(self, x) -> np.ndarray:
        """The minimum-distance technique's clearance per pair, (1 + n, q + m) [ft]."""
        P = self._params
        sph, rod = potentials.minimum_distances(x, P)
        distance = np.concatenate([sph.distance - P.sphere_radii, rod.distance - P.rod_radii], axis=1)
        return np.vstack([distance[:4].min(axis=0), distance[4:]])

    def refine(self, row: int, col: int) -> float:
        """Drake's distance of a body × rod pair from its exact point query (link radius added
        back), at the state last passed to :meth:`drake`."""
        P = self._params
        k = col - self._num_spheres
        a, b = P.rod_starts[k], P.rod_ends[k]
        body = next(gid for gid, r in self._rows.items() if r == row)
        query = self._scene_graph.get_query_output_port().Eval(self._scene_context)

        best = segment_distance_to_body(query, a, b, body)
        return best - P.rod_radii[k] + (self._link_radius if row > 0 else 0.0)

    def drake(self, x):
        """Drake's signed distance per pair, link radius added back, and where the box's
        witness point lies.

        Returns:
            (distance, on_side): (1 + n, q + m) [ft] and a (q + m,) boolean, True where
            Drake's closest point on the platform box lies on one of its side faces.
        """
        self._plant.set_state(self._plant_context, x)
        query = self._scene_graph.get_query_output_port().Eval(self._scene_context)
        distance = np.full((len(self._rows), len(self._cols)), np.nan)
        on_side = np.ones(len(self._cols), dtype=bool)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints():
            if pair.id_A in self._rows:
                body, obstacle, p_body = pair.id_A, pair.id_B, pair.p_ACa
            else:
                body, obstacle, p_body = pair.id_B, pair.id_A, pair.p_BCb
            row, col = self._rows[body], self._cols[obstacle]
            distance[row, col] = pair.distance + (self._link_radius if row > 0 else 0.0)
            if body == self._platform:
                # p_body is in the box's frame, centred: a side face has |x| = lh or |y| = hw
                on_side[col] = bool(np.any(np.abs(p_body[:2]) >= self._half - SIDE_FACE_SLACK))
        if np.isnan(distance).any():
            raise RuntimeError("SceneGraph did not report every robot body × obstacle pair")
        return distance, on_side

    def compare(self, states) -> CrosscheckReport:
        """Compares ours with Drake's at every state of a (T, 2n+7) array."""
        states = np.atleast_2d(np.asarray(states, dtype=float))
        sphere = np.arange(len(self._cols)) < self._num_spheres
        max_sphere = max_capsule = 0.0
        top_face = violations = refined = penetrating = 0
        max_pairwise = 0.0
        worst, worst_error = "", -1.0
        for t, x in enumerate(states):
            ours = self.ours(x)
            drake, on_side = self.drake(x)
            compared = np.ones_like(drake, dtype=bool)
            compared[0] = on_side
            overlap = (ours < 0.0) | (drake < 0.0)
            penetrating += int(overlap.sum())
            compared &= ~overlap
            tolerance = np.where(sphere, SPHERE_TOLERANCE, CAPSULE_TOLERANCE)
            error = np.abs(ours - drake)
            max_pairwise = max(max_pairwise, float(np.where(compared, error, 0.0).max(initial=0)))
            top = ~on_side & ~overlap[0]  # the platform's pairs on the box's top face
            # a pair the pairwise query puts too far from ours is refined: one compared, or
            # one on the top face that ours would come below (ours cannot: a side face is no
            # nearer than the box)
            suspect = compared & (error > CAPSULE_TOLERANCE)
            suspect[0] |= top & (ours[0] < drake[0] - CAPSULE_TOLERANCE)
            for row, col in zip(*np.nonzero(suspect & ~sphere)):
                drake[row, col] = min(drake[row, col], self.refine(row, col))
                refined += 1
            error = np.abs(ours - drake)
            top_face += int(top.sum())
            violations += int((ours[0] < drake[0] - tolerance)[top].sum())
            error = np.where(compared, error, 0.0)
            if error[:, sphere].size:
                max_sphere = max(max_sphere, float(error[:, sphere].max()))
            if error[:, ~sphere].size:
                max_capsule = max(max_capsule, float(error[:, ~sphere].max()))
            k = int(np.argmax(error)) if error.size else 0
            if error.size and error.flat[k] > worst_error:
                row, col = np.unravel_index(k, error.shape)
                worst_error = float(error.flat[k])
                worst = (
                    f"{self._names[row]} / {self._obstacles[col]} at sample {t}: ours "
                    f"{ours[row, col]:.9g} ft, Drake's {drake[row, col]:.9g} ft"
                )
        return CrosscheckReport(
            samples=len(states),
            pairs=self.pairs,
            max_error=max(max_sphere, max_capsule),
            max_error_sphere=max_sphere,
            max_error_capsule=max_capsule,
            top_face=top_face,
            top_face_violations=violations,
            worst=worst,
            pairwise_max_error=max_pairwise,
            refined=refined,
            penetrating=penetrating,
        )


def select_samples(clearance, neighbours: int = CLOSEST_NEIGHBOURS,
                   grid: int = GRID_SAMPLES) -> np.ndarray:
    """The sample indices ``closest`` mode compares, sorted: every obstacle's closest approach
    (the minimum of its column of the logged clearance, (T, q + m)) with ``neighbours``
    samples either side, ``grid`` samples evenly spread from the first to the last, and the
    last."""
    clearance = np.asarray(clearance, dtype=float)
    count = len(clearance)
    if count == 0:
        return np.zeros(0, dtype=int)
    chosen = set(np.linspace(0, count - 1, max(2, grid)).round().astype(int).tolist())
    chosen.add(count - 1)
    if clearance.ndim == 2 and clearance.shape[1]:
        finite = np.where(np.isfinite(clearance), clearance, np.inf)
        for k in np.argmin(finite, axis=0):
            chosen.update(range(max(0, k - neighbours), min(count, k + neighbours + 1)))
    return np.array(sorted(chosen), dtype=int)


def crosscheck_states(scenario, states) -> CrosscheckReport:
    """Drake's distances against ours at every state of a (T, 2n+7) array, for a
    ``config.Scenario`` or its resolved ``problem.Problem``."""
    problem = resolve(scenario)
    if not problem.params.num_obstacles:
        return CrosscheckReport(len(np.atleast_2d(states)), 0, 0.0, 0.0, 0.0, 0, 0, "")
    return DistanceCrosscheck(problem).compare(states)


def crosscheck_result(result, mode: str = "full", *, problem=None) -> CrosscheckReport:
    """The cross-check along a run's logged states (a ``simulate.SimulationResult``): every
    one (``full``) or :func:`select_samples`' (``closest``). ``problem``: the run's resolved
    scenario, if at hand (default: ``result.scenario``, resolved here)."""
    if mode not in MODES:
        raise ValueError(f"cross-check mode must be one of {', '.join(MODES)}, got {mode!r}")
    states = np.atleast_2d(result.state)
    if mode == "closest":
        index = select_samples(result.clearance)
        states = states[index]
    report = crosscheck_states(result.scenario if problem is None else problem, states)
    report.mode, report.logged = mode, len(result.state)
    if mode == "closest" and report.worst:
        # name the sample by its index in the run, as full mode does
        head, _, rest = report.worst.partition(" at sample ")
        k, _, tail = rest.partition(":")
        if k.isdigit():
            report.worst = f"{head} at sample {int(index[int(k)])}:{tail}"
    return report


def segment_distance_to_body(query, a, b, body) -> float:
    """The smallest signed distance from the segment a–b to the geometry ``body``, by Drake's
    point query along the segment: a golden-section search (:data:`REFINE_ITERATIONS` steps)
    and the two ends. Exact where the distance is unimodal along the segment, as it is from a
    segment to a convex body."""

    def f(s):
        for d in query.ComputeSignedDistanceToPoint(a + s * (b - a)):
            if d.id_G == body:
                return d.distance
        raise RuntimeError("the point query did not report the robot body")

    lo, hi, g = 0.0, 1.0, 0.5 * (np.sqrt(5.0) - 1.0)
    s1, s2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(s1), f(s2)
    for _ in range(REFINE_ITERATIONS):
        if f1 <= f2:
            hi, s2, f2 = s2, s1, f1
            s1 = hi - g * (hi - lo)
            f1 = f(s1)
        else:
            lo, s1, f1 = s1, s2, f2
            s2 = lo + g * (hi - lo)
            f2 = f(s2)
    return min(f1, f2, f(0.0), f(1.0))
