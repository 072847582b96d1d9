"""The platform's grid route (``route.plan_route``) beside Drake's convex-decomposition
planning in the plane (Iris regions, a shortest path through them by GCS).

    python benchmarks/planner_comparison.py              # 20 workspaces of each kind
    python benchmarks/planner_comparison.py --maps 5     # a quick look

RESULTS

Method. Each workspace gives the footprints of the obstacles the platform can meet
(``route.footprints``), grown by what it needs beside its centre line (w/2 + ε,
``route.needed_clearance``); the platform's centre must stay outside them and inside the
workspace's box shrunk by the same. Three planners:

- ``grid``: ``route.plan_route`` (0.25 ft grid, numba Dijkstra, thinned into waypoints);
  the path is the polyline start → waypoints, the route the controller follows.
- ``iris_cover``: Iris regions (``pydrake.geometry.optimization.Iris``) seeded at the start,
  the goal, then each time at the uncovered free point farthest from every footprint and
  wall (a 1 ft grid of candidates), until a chain of overlapping regions joins the start to
  the goal or :data:`MAX_REGIONS` regions are grown; then ``GcsTrajectoryOptimization``
  (order 1, ``AddPathLengthCost``, ``SolvePath`` with Clarabel: the convex relaxation and
  rounding, since Clarabel solves no mixed-integer program). Independent of the grid.
- ``iris_route``: the same, with the regions seeded along the grid route (each at the first
  point of the route, every 0.5 ft, that no region holds yet): GCS as a smoother of the grid
  route; its region time comes on top of the grid's plan time.

Obstacles for Iris: a disc footprint as ``Hyperellipsoid.MakeHypersphere``, a capsule as the
convex hull of two circumscribed 16-gons round its ends (``VPolytope`` → ``HPolyhedron``,
so it holds the capsule). Each region grows in the box of :data:`LOCAL_HALF` ft round its
seed (cut by the domain), with only the obstacles that reach into that box: a region inside
the box cannot meet the others, so this changes no region's safety, only its size, and keeps
Iris's cost per region from growing with the map's obstacle count (240 posts: 0.15–0.2 s a
region on the whole map, 0.01–0.03 s in the box). Where Clarabel fails Iris's "minimum
uniform scaling to touch" problem for a disc (it does, with the default options, for the
posts at a corridor map's corners when the domain is the whole map), the region is grown
again with every disc as a circumscribed 16-gon; the count is reported as ``fallbacks``.

Every path is checked independently: sampled every 0.05 ft, its distance to every footprint
(point-to-segment, brute force) and to the walls, minus w/2 + ε, is the *slack*; success
means a path and a smallest slack ≥ −1e-6 ft. Caps: :data:`MAX_REGIONS` regions a map,
:data:`SOLVE_TIME_LIMIT` s for each Clarabel solve.

FIGURES (20 workspaces of each kind, 2 shared cores at load 4–6, 118 s in all with the
drawing of the maps; every number in ``planner_comparison.json``). "success": the whole path
keeps slack ≥ 0; "between": the same outside the platform's half-length round the start and
the goal (where the grid route may give up ε, and where 10 of the 60 workspaces already have
an end inside w/2 + ε of an obstacle). Times in s (median / max; regions and solve apart);
len/grid the median of the path lengths' ratio to the grid route's where both succeed;
slack in ft along the path (median over successes / least of all found).

    kind      planner     success between  time med  max   regions    solve      len/grid slack med  min
    corridor  grid         20/20    20     0.30    0.67                          1.000    1.34     0.84
              iris_cover   20/20    20     1.30    7.76  1.14/4.37  0.14/3.39   0.997    0.05     0.00
              iris_route   20/20    20     0.68    5.31  0.54/2.53  0.14/2.78   0.981    0.15     0.00
    random    grid         18/20    20     0.012   0.021                         1.000    1.85    -0.82
              iris_cover   18/20    20     0.049   0.16  0.02/0.05  0.04/0.12   0.985    1.85    -0.82
              iris_route   18/20    20     0.058   0.22  0.02/0.08  0.04/0.15   0.985    1.85    -0.82
    dense     grid         10/20    17     0.017   0.045                         1.000    1.03    -2.93
              iris_cover   11/20    16     0.51    6.55  0.26/1.20  0.09/5.80   0.982    0.19    -2.26
              iris_route   11/20    16     0.11    0.64  0.06/0.26  0.05/0.41   0.974    0.35    -2.26

Regions: corridor median 13.5 (max 38) covering, 10 (25) along the route; dense 14.5 (40,
the cap, where no chain was found) and 4 (17). 6 + 3 corridor regions were grown again with
polygons after Clarabel's failure on a disc.

What the package should use: the grid planner. It is the fastest in every kind, by 2–30×
(0.30 s against 0.68–1.30 s in a corridor; 17 ms against 0.11–0.51 s in a dense field), it
succeeds as often (every corridor and random field; in the dense fields 17 between the
ends against 16, the two it fails being routes it takes in its narrow mode, w/2 + 0.05 ft,
that no planner with the full w/2 + ε finds), and above all it keeps room: a median smallest
slack of 1.0–1.9 ft, where a GCS path runs along the grown footprints (least slack 0.000 in
every kind: the shortest path through regions touches their boundaries), leaving the
controller's barriers nothing beside w/2 + ε. What GCS buys is 0.3–2.6 % of length
(len/grid 0.974–0.997), less than the grid's proximity cost spends on purpose. Iris's cost
grows with the number of regions a map needs, and GCS's relaxation with their overlaps:
a dense field's cover of 28 regions has 416 edges, whose relaxation takes Clarabel 12–19 s
uncapped (here the 5 s limit cuts it and the plan fails, dense 15). If smoother routes are
wanted, Iris seeded along the grid route with GCS (``iris_route``) is the cheaper form, and
its regions would have to be grown by a comfort margin beyond w/2 + ε to keep the slack.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
from pydrake.geometry.optimization import (
    GraphOfConvexSetsOptions,
    HPolyhedron,
    Hyperellipsoid,
    Iris,
    IrisOptions,
    Point,
    VPolytope,
)
from pydrake.planning import GcsTrajectoryOptimization
from pydrake.solvers import ClarabelSolver

from lbcs_drake import config
from lbcs_drake.model import route
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.studies import fields

HERE = Path(__file__).resolve().parent

#: The path check's sampling step [ft].
CHECK_STEP = 0.05
#: A path is collision-free when its smallest slack is at least this [ft].
TOLERANCE = -1e-6
#: Half the side of the box an Iris region grows in, round its seed [ft].
LOCAL_HALF = 20.0
#: Regions grown at most per map and planner [-].
MAX_REGIONS = 40
#: Clarabel's time limit for each solve of GCS's relaxation and its rounded paths [s].
SOLVE_TIME_LIMIT = 5.0
#: Sides of the polygon that approximates a footprint's end discs from outside [-].
POLYGON_SIDES = 16
#: The coverage seeds' candidate grid [ft], and the least slack a seed keeps [ft] (more than
#: the 16-gons stick out beyond their discs, so a seed is free of them too).
COVER_STEP = 1.0
SEED_SLACK = 0.1
#: The spacing of the seeds tried along the grid route [ft].
ROUTE_STEP = 0.5

PLANNERS = ("grid", "iris_cover", "iris_route")


# --- the independent check ---------------------------------------------------------------

def footprint_arrays(prints):
    """(A, B, R): the footprints' segment ends (N, 2) and radii (N,) [ft]."""
    a = np.array([f.a for f in prints], float).reshape(-1, 2)
    b = np.array([f.b for f in prints], float).reshape(-1, 2)
    return a, b, np.array([f.radius for f in prints], float)


def slack(points, arrays, eta, need) -> np.ndarray:
    """The slack of points (K, 2): distance to the nearest footprint or wall, minus ``need``,
    by brute force over all footprints [ft]."""
    points = np.atleast_2d(points)
    a, b, r = arrays
    walls = np.min(np.column_stack([eta[0] - np.abs(points[:, 0]),
                                    eta[1] - np.abs(points[:, 1])]), axis=1)
    if len(r) == 0:
        return walls - need
    d = b - a  # (N, 2)
    dd = np.einsum("nk,nk->n", d, d)
    rel = points[:, None, :] - a[None]  # (K, N, 2)
    t = np.clip(np.einsum("knj,nj->kn", rel, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    gap = np.linalg.norm(rel - t[..., None] * d[None], axis=2) - r[None]
    return np.minimum(walls, gap.min(axis=1)) - need


def resample(path, step: float) -> np.ndarray:
    """The polyline's vertices and points at most ``step`` apart along each leg."""
    out = [path[:1]]
    for p, q in itertools.pairwise(path):
        n = max(1, math.ceil(np.linalg.norm(q - p) / step))
        out.append(p + np.linspace(0.0, 1.0, n + 1)[1:, None] * (q - p))
    return np.vstack(out)


def path_length(path) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


# --- Iris regions ------------------------------------------------------------------------

class Obstacles:
    """The grown footprints as Drake convex sets, with their bounding boxes."""

    def __init__(self, prints, need: float):
        self.spheres, self.polygons, self.lo, self.hi = [], [], [], []
        th = 2.0 * np.pi * np.arange(POLYGON_SIDES) / POLYGON_SIDES
        ring = np.vstack([np.cos(th), np.sin(th)]) / np.cos(np.pi / POLYGON_SIDES)
        for f in prints:
            a, b, radius = np.array(f.a), np.array(f.b), f.radius + need
            polygon = HPolyhedron(VPolytope(np.hstack([a[:, None] + radius * ring,
                                                       b[:, None] + radius * ring])))
            disc = np.array_equal(a, b)
            self.spheres.append(Hyperellipsoid.MakeHypersphere(radius, a) if disc else polygon)
            self.polygons.append(polygon)
            self.lo.append(np.minimum(a, b) - radius / np.cos(np.pi / POLYGON_SIDES))
            self.hi.append(np.maximum(a, b) + radius / np.cos(np.pi / POLYGON_SIDES))
        self.lo, self.hi = np.array(self.lo).reshape(-1, 2), np.array(self.hi).reshape(-1, 2)
        self.fallbacks = 0

    def region(self, seed, domain_lo, domain_hi, half: float = LOCAL_HALF) -> HPolyhedron:
        """The Iris region round ``seed``, grown in the box of ``half`` round it."""
        lo = np.maximum(seed - half, domain_lo)
        hi = np.minimum(seed + half, domain_hi)
        near = np.flatnonzero(np.all(self.hi > lo, axis=1) & np.all(self.lo < hi, axis=1))
        box = HPolyhedron.MakeBox(lo, hi)
        options = IrisOptions()
        # stop the alternation before a step would lose the seed (else a region seeded
        # near a footprint may drift off it, and the start with it)
        options.require_sample_point_is_contained = True
        try:
            return Iris([self.spheres[i] for i in near], seed, box, options)
        except RuntimeError:
            self.fallbacks += 1
            return Iris([self.polygons[i] for i in near], seed, box, options)


def contains(region: HPolyhedron, points, tol: float = 1e-9) -> np.ndarray:
    return np.all(points @ region.A().T <= region.b() + tol, axis=1)


class Chain:
    """Regions and whether overlapping ones join the start to the goal (union-find).

    An end with no slack (the fields keep the start and the goal feasible for the platform's
    safety box, not for w/2 + ε beside its centre line) gets a region grown in the square
    inscribed in the disc of the platform's half-length round it, where the grid route also
    gives up the margin; from there free regions must join it.
    """

    def __init__(self, obstacles, start, goal, domain, end_half):
        self.start, self.goal = start, goal
        self.regions, self.parent = [], []
        for end, half in zip((start, goal), end_half):
            self.add(obstacles.region(end, *domain, half=half))

    def _root(self, i):
        while self.parent[i] != i:
            self.parent[i] = i = self.parent[self.parent[i]]
        return i

    def add(self, region: HPolyhedron) -> None:
        k = len(self.regions)
        self.regions.append(region)
        self.parent.append(k)
        for j in range(k):
            if self._root(j) != self._root(k) and region.IntersectsWith(self.regions[j]):
                self.parent[self._root(j)] = self._root(k)

    def joined(self) -> bool:
        ends = [{self._root(i) for i, r in enumerate(self.regions) if r.PointInSet(p, 1e-9)}
                for p in (self.start, self.goal)]
        return bool(ends[0] & ends[1])

    def covered(self, points) -> np.ndarray:
        out = np.zeros(len(points), bool)
        for r in self.regions:
            out |= contains(r, points)
        return out


def cover(obstacles, start, goal, domain, end_half, candidates, candidate_slack) -> Chain:
    """Regions at the start, the goal, then at the widest uncovered free point, until they
    join the start to the goal or :data:`MAX_REGIONS` are grown."""
    chain = Chain(obstacles, start, goal, domain, end_half)
    open_ = ~chain.covered(candidates)
    while not chain.joined() and len(chain.regions) < MAX_REGIONS and open_.any():
        k = np.flatnonzero(open_)[np.argmax(candidate_slack[open_])]
        chain.add(obstacles.region(candidates[k], *domain))
        open_ &= ~contains(chain.regions[-1], candidates)
    return chain


def along(obstacles, start, goal, domain, end_half, path, free) -> Chain:
    """Regions seeded along ``path``: each at the first of its free points no region
    holds (``free(points)``: whether they have slack)."""
    chain = Chain(obstacles, start, goal, domain, end_half)
    points = resample(path, ROUTE_STEP)
    for p in points[free(points)]:
        if len(chain.regions) >= MAX_REGIONS or chain.joined():
            break
        if not any(r.PointInSet(p, 1e-9) for r in chain.regions):
            chain.add(obstacles.region(p, *domain))
    return chain


def gcs_path(regions, start, goal):
    """The shortest piecewise-linear path from start to goal through ``regions`` by
    GcsTrajectoryOptimization (Clarabel, relaxation and rounding), or None."""
    gcs = GcsTrajectoryOptimization(2)
    free = gcs.AddRegions(regions, order=1, name="free")
    source = gcs.AddRegions([Point(start)], order=0, name="start")
    target = gcs.AddRegions([Point(goal)], order=0, name="goal")
    gcs.AddEdges(source, free)
    gcs.AddEdges(free, target)
    gcs.AddPathLengthCost()
    options = GraphOfConvexSetsOptions()
    options.convex_relaxation = True
    options.preprocessing = False  # faster here: 0.12 s against 0.20 s (corridor), 12 s against 19 s (a dense cover)
    options.max_rounded_paths = 5
    options.solver = ClarabelSolver()
    options.solver_options.SetOption(ClarabelSolver.id(), "time_limit", SOLVE_TIME_LIMIT)
    trajectory, result = gcs.SolvePath(source, target, options)
    if not result.is_success():
        return None
    points = [start]
    for i in range(trajectory.get_number_of_segments()):
        segment = trajectory.segment(i)
        points.extend(np.asarray(segment.control_points()).T)  # (2, order + 1) → points
    points.append(goal)
    path = np.array(points)
    keep = np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-12]
    return path[keep]


# --- one workspace -----------------------------------------------------------------------

def judge(path, arrays, eta, need, ends, half_length) -> dict:
    """Success, length and smallest slack of ``path`` (None: no path); ``min_slack_between``
    leaves out the points within ``half_length`` of the two ``ends``, where the grid route
    may give up the margin ε."""
    if path is None or len(path) == 0:
        return {"found": False, "success": False, "length": None, "min_slack": None,
                "min_slack_between": None}
    points = resample(path, CHECK_STEP)
    room = slack(points, arrays, eta, need)
    between = np.all([np.linalg.norm(points - e, axis=1) > half_length for e in ends], axis=0)
    low = float(np.min(room))
    return {"found": True, "success": low >= TOLERANCE, "length": path_length(path),
            "min_slack": low,
            "min_slack_between": float(np.min(room[between])) if between.any() else None}


def compare(scenario) -> dict:
    """The three planners in one workspace."""
    params = LbcsParameters.from_scenario(scenario)
    prints = route.footprints(params)
    need = route.needed_clearance(params)
    eta = (float(params.eta[0]), float(params.eta[1]))
    arrays = footprint_arrays(prints)
    start = np.array(scenario.start.position, float)[:2]
    goal = np.array(scenario.goal.pseudo_target, float)[:2]
    domain = (np.array([-eta[0], -eta[1]]) + need, np.array(eta) - need)
    ends = slack(np.array([start, goal]), arrays, eta, need)
    # an end without slack: its region stays within the platform's half-length of it
    end_half = [LOCAL_HALF if e >= 0.0 else params.robot.half_length / math.sqrt(2.0)
                for e in ends]
    out = {"start_slack": float(ends[0]), "goal_slack": float(ends[1]),
           "obstacles": len(prints), "capsules": int(sum(f.a != f.b for f in prints)),
           "need": need}

    way = route.plan_route(params, start, goal)
    path = np.vstack([start, way.waypoints]) if way.found else None
    check = (arrays, eta, need, (start, goal), float(params.robot.half_length))
    out["grid"] = {**judge(path, *check), "plan_time": way.plan_time,
                   "margin_kept": bool(getattr(way, "margin_kept", True)),
                   "grid_length": way.length if way.found else None,
                   "reported_clearance": way.clearance if way.found else None,
                   "waypoints": len(way.waypoints), "reason": way.reason}

    for name in ("iris_cover", "iris_route"):
        obstacles = Obstacles(prints, need)
        clock = time.perf_counter()
        if name == "iris_cover":
            axes = [np.arange(lo, hi + 1e-9, COVER_STEP) for lo, hi in zip(*domain)]
            candidates = np.column_stack([g.ravel() for g in np.meshgrid(*axes)])
            room = slack(candidates, arrays, eta, need)
            chain = cover(obstacles, start, goal, domain, end_half,
                          candidates[room >= SEED_SLACK], room[room >= SEED_SLACK])
        elif path is not None:
            chain = along(obstacles, start, goal, domain, end_half, path,
                          lambda p: slack(p, arrays, eta, need) >= SEED_SLACK)
        else:
            chain = None
        region_time = time.perf_counter() - clock
        record = {"regions": 0 if chain is None else len(chain.regions),
                  "joined": chain is not None and chain.joined(),
                  "fallbacks": obstacles.fallbacks, "region_time": region_time}
        clock = time.perf_counter()
        found = None
        if chain is not None and chain.joined():
            try:
                found = gcs_path(chain.regions, start, goal)
            except RuntimeError as error:
                record["error"] = str(error)[:200]
        record["solve_time"] = time.perf_counter() - clock
        record["plan_time"] = region_time + record["solve_time"]
        out[name] = {**judge(found, *check), **record}
    return out


# --- the study ---------------------------------------------------------------------------

def workspaces(count: int):
    """(kind, index, scenario) of the three kinds of workspace."""
    scenario1 = config.load_scenario(name="scenario1")
    base = config.load_scenario(name="scenario1", text="{workspace: {bound_all_corners: true}}")
    dense = fields.field_config("{max_spheres: 8, max_rods: 20}")
    for i in range(count):
        yield "corridor", i, fields.draw_corridor(scenario1, 1, i)
    for i in range(count):
        yield "random", i, fields.draw_field(base, 1, i)
    for i in range(count):
        yield "dense", i, fields.draw(base, 1, i, dense)


def _median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def summarize(records) -> dict:
    """Per kind and planner: successes, plan times, length ratio to the grid, slack."""
    out = {}
    for kind in dict.fromkeys(r["kind"] for r in records):
        rows = [r for r in records if r["kind"] == kind]
        out[kind] = {"workspaces": len(rows),
                     "grid_reachable": sum(r["grid"]["found"] for r in rows),
                     "ends_without_slack": sum(min(r["start_slack"], r["goal_slack"]) < 0.0
                                               for r in rows)}
        for name in PLANNERS:
            runs = [r[name] for r in rows]
            both = [r for r in rows if r[name]["success"] and r["grid"]["success"]]
            entry = {
                "success": sum(x["success"] for x in runs),
                # the same, leaving out the platform's half-length round the two ends
                "success_between": sum(x["found"] and (x["min_slack_between"] is None
                                                       or x["min_slack_between"] >= TOLERANCE)
                                       for x in runs),
                "found": sum(x["found"] for x in runs),
                "plan_time_median": _median([x["plan_time"] for x in runs]),
                "plan_time_max": max(x["plan_time"] for x in runs),
                "length_ratio_median": _median([r[name]["length"] / r["grid"]["length"]
                                                for r in both]),
                "min_slack_median": _median([x["min_slack"] for x in runs if x["success"]]),
                "min_slack_min": min((x["min_slack"] for x in runs if x["found"]),
                                     default=None),
            }
            if name != "grid":
                entry.update({
                    "region_time_median": _median([x["region_time"] for x in runs]),
                    "region_time_max": max(x["region_time"] for x in runs),
                    "solve_time_median": _median([x["solve_time"] for x in runs]),
                    "solve_time_max": max(x["solve_time"] for x in runs),
                    "regions_median": _median([x["regions"] for x in runs]),
                    "regions_max": max(x["regions"] for x in runs),
                    "joined": sum(x["joined"] for x in runs),
                    "fallbacks": sum(x["fallbacks"] for x in runs),
                })
            out[kind][name] = entry
    return out


def _f(value, fmt="{:.3f}"):
    return "—" if value is None else fmt.format(value)


def print_table(summary) -> None:
    for kind, s in summary.items():
        print(f"\n{kind}: {s['workspaces']} workspaces, the grid finds a way in "
              f"{s['grid_reachable']}; {s['ends_without_slack']} with the start or the goal "
              f"inside w/2 + ε of an obstacle")
        print(f"  {'planner':<11} {'success':>7} {'between':>7} {'time med':>9} {'time max':>9} "
              f"{'regions':>14} {'solve':>14} {'len/grid':>8} {'slack med':>9} "
              f"{'slack min':>9}")
        for name in PLANNERS:
            e = s[name]
            regions = solve = ""
            if name != "grid":
                regions = f"{_f(e['region_time_median'], '{:.2f}')}/" \
                          f"{_f(e['region_time_max'], '{:.2f}')} s"
                solve = f"{_f(e['solve_time_median'], '{:.2f}')}/" \
                        f"{_f(e['solve_time_max'], '{:.2f}')} s"
            print(f"  {name:<11} {e['success']:>3}/{s['workspaces']:<3} "
                  f"{e['success_between']:>7} "
                  f"{_f(e['plan_time_median']):>9} {_f(e['plan_time_max']):>9} "
                  f"{regions:>14} {solve:>14} {_f(e['length_ratio_median']):>8} "
                  f"{_f(e['min_slack_median']):>9} {_f(e['min_slack_min']):>9}")
        for name in PLANNERS[1:]:
            e = s[name]
            print(f"  {name}: regions median {_f(e['regions_median'], '{:g}')}, max "
                  f"{e['regions_max']}; start and goal joined in {e['joined']}; "
                  f"{e['fallbacks']} regions grown again with polygons")


def _code_version() -> dict:
    """The commit, and whether the grid planner's module differs from it."""
    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=HERE, capture_output=True, text=True,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None
    changed = git("status", "--porcelain", "--", "../lbcs_drake/model/route.py")
    return {"commit": git("rev-parse", "HEAD"), "route_py_modified": bool(changed)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=20, help="workspaces of each kind")
    parser.add_argument("--out", type=Path, default=HERE / "planner_comparison.json")
    args = parser.parse_args(argv)
    # compile the grid search once, off the clock
    warm = LbcsParameters.from_scenario(config.load_scenario(name="scenario1"))
    route.plan_route(warm, [0.0, 0.0], [1.0, 1.0])
    records = []
    clock = time.perf_counter()
    for kind, index, scenario in workspaces(args.maps):
        record = {"kind": kind, "index": index, **compare(scenario)}
        records.append(record)
        print(f"{kind} {index:2d}: " + ", ".join(
            f"{name} {'ok' if record[name]['success'] else '--'} "
            f"{record[name]['plan_time']:.2f} s" for name in PLANNERS), flush=True)
    summary = summarize(records)
    print_table(summary)
    total = time.perf_counter() - clock
    print(f"\n{total:.0f} s in all (drawing the workspaces included)")
    args.out.write_text(json.dumps({
        "settings": {"maps": args.maps, "check_step": CHECK_STEP, "local_half": LOCAL_HALF,
                     "max_regions": MAX_REGIONS, "solve_time_limit": SOLVE_TIME_LIMIT,
                     "polygon_sides": POLYGON_SIDES, "cover_step": COVER_STEP,
                     "seed_slack": SEED_SLACK, "route_step": ROUTE_STEP,
                     "grid_resolution": route.RESOLUTION, "max_leg": route.MAX_LEG},
        "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg(),
                    "python": platform.python_version()},
        "code": _code_version(),
        "total_time": total, "summary": summary, "workspaces": records,
    }, indent=1, default=float) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
