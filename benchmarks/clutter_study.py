"""The clutter study: `preset: cluttered` against today's recommended options, in three kinds of
cluttered workspace, written to docs/sweeps/clutter.md.

    python benchmarks/clutter_study.py                      # every sweep, then the page
    python benchmarks/clutter_study.py --only corridor      # one kind of workspace
    python benchmarks/clutter_study.py --configs cluttered  # one configuration
    python benchmarks/clutter_study.py --write_only         # the page from the sweeps run

Each sweep is ``lbcs-drake sweep`` around scenario 1 (``lbcs_drake.studies.sweep``), into
``docs/sweeps/clutter/<kind>_<configuration>/`` (``results.csv`` and the sweep's figures),
and resumes what an earlier call left (a sweep stopped by Ctrl-C goes on where it stopped):

- ``fields``: seed 1's 200 random fields (``--random_workspaces 200 --seed 1``);
- ``dense``: 200 dense fields of seed 1 (``--field '{max_spheres: 8, max_rods: 20}'``);
- ``corridor``: 100 corridor maps of seed 1 (``--field '{kind: corridor}'``: 56 × 142 ft,
  walls of posts on both long sides and clusters between, the robot's margin 0.25 ft).

The configurations: ``cluttered`` is ``preset: cluttered``; ``today`` is what the guide
recommended for one's own cluttered workspace before the route existed: every corner bounded,
``escape: {mode: landmark, max_escapes: 10}``, ``damping: {boost: 10}``, a minimum step of
1 ms and the step rejection. Every run has a wall-time limit (``--max_wall_time``, default
240 s), an outcome of its own (``wall_time_limit``) that the page counts.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "sweeps" / "clutter"
PAGE = ROOT / "docs" / "sweeps" / "clutter.md"

KINDS = {  # name: (number of workspaces, the --field mapping); no start touching an obstacle
    "fields": (200, "{start_clearance: 0.001}"),
    "dense": (200, "{max_spheres: 8, max_rods: 20, start_clearance: 0.001}"),
    "corridor": (100, "{kind: corridor}"),
}
CONFIGS = {
    "cluttered": "{preset: cluttered}",
    # the preset before its first plan over the platform's poses with legs of at most 4 ft
    # (ERRATA E26): the grid's first plan, plans made again over poses; recorded only
    "replans": ("{route: {mode: plan, switch_speed: 0.7, replanner: poses}, barriers: {range: 4.0,"
                " speed_floor: 1.0}, escape: {mode: landmark, max_escapes: 10}, damping: {boost:"
                " 10.0}, simulation: {minimum_step_size: 0.001, reject_crossing_steps: true},"
                " workspace: {bound_all_corners: true}}"),
    # the preset before its plans made again over the platform's poses (ERRATA E26), and
    # before a switch passed over a waypoint already within reach: recorded only
    "floor": ("{route: {mode: plan, switch_speed: 0.7}, barriers: {range: 4.0, speed_floor: 1.0},"
              " escape: {mode: landmark, max_escapes: 10}, damping: {boost: 10.0}, simulation:"
              " {minimum_step_size: 0.001, reject_crossing_steps: true}, workspace:"
              " {bound_all_corners: true}}"),
    # the preset before its speed floor and switch speed (ERRATA E25, E23): recorded only
    "before": ("{route: {mode: plan}, barriers: {range: 4.0}, escape: {mode: landmark,"
               " max_escapes: 10}, damping: {boost: 10.0}, simulation: {minimum_step_size: 0.001,"
               " reject_crossing_steps: true}, workspace: {bound_all_corners: true}}"),
    "today": ("{workspace: {bound_all_corners: true}, escape: {mode: landmark, max_escapes: 10},"
              " damping: {boost: 10.0}, simulation: {minimum_step_size: 0.001,"
              " reject_crossing_steps: true}}"),
}
TITLES = {"fields": "seed 1's 200 random fields", "dense": "200 dense fields",
          "corridor": "100 corridor maps", "cluttered": "`preset: cluttered`",
          "replans": "`preset: cluttered` before its first plan over poses",
          "floor": "`preset: cluttered` before the pose planner",
          "before": "`preset: cluttered` before the speed floor and the switch speed",
          "today": "today's recommended options"}


def run(kind: str, configuration: str, workers: int | None, max_wall_time: float,
        count: int | None = None) -> None:
    """One sweep, resumed where an earlier call left it."""
    sys.path.insert(0, str(ROOT))
    from lbcs_drake.studies import sweep

    number, field = KINDS[kind]
    plan = sweep.plan_sweep(scenario_name="scenario1", scenario_text=CONFIGS[configuration],
                            random_workspaces=count or number, seed=1, field=field)
    folder = OUT / f"{kind}_{configuration}"
    report = sweep.run_sweep(plan, folder, workers=workers, resume=True,
                             max_wall_time=max_wall_time, progress=True)
    print(f"{kind} {configuration}: {dict(report.counts)} in {folder}", flush=True)


#: Sweeps already published with the same fields and options: read where this study has not
#: run its own (the escape study's last configuration is "today's").
#: The configurations whose sweeps are kept as recorded, not run again by default.
RECORDED = ("replans", "floor", "before")
PUBLISHED = {("fields", "today"): ROOT / "docs" / "sweeps" / "escape200_rejection"}


def _folder(kind: str, configuration: str) -> Path:
    own = OUT / f"{kind}_{configuration}"
    published = PUBLISHED.get((kind, configuration))
    if not (own / "results.csv").exists() and published is not None:
        return published
    return own


def _rows(kind: str, configuration: str) -> list[dict]:
    path = _folder(kind, configuration) / "results.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def _float(cell) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


def _json(cell):
    try:
        return json.loads(cell) if cell else None
    except json.JSONDecodeError:
        return None


def _median_max(values) -> str:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return "–"
    return f"{statistics.median(values):.3g} / {max(values):.3g}"


def _min_median(values) -> str:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return "–"
    return f"{min(values):.3g} / {statistics.median(values):.3g}"


def table(kind: str) -> list[str]:
    """The table of one kind of workspace: a row per configuration."""
    lines = [
        f"### {TITLES[kind]}", "",
        ("| configuration | runs | converged | unreachable | stalled | violated | other "
         "| converge time [s] median / max | min clearance [ft] min / median "
         "| route plan [s] median / max | µs per derivative median |"),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for configuration in CONFIGS:
        rows = _rows(kind, configuration)
        if not rows:
            lines.append(f"| {TITLES[configuration]} | not run | | | | | | | | | |")
            continue
        counts = collections.Counter(r["outcome"] for r in rows)
        other = sum(v for k, v in counts.items()
                    if k not in ("converged", "unreachable", "stalled", "constraint_violated"))
        plans = [(_json(r.get("route")) or {}).get("plan_time_s", math.nan) for r in rows]
        n = len(rows)
        where = _folder(kind, configuration)
        label = TITLES[configuration] + (
            " (the [escape study](escape200.md)'s fourth sweep: a 60 s wall-time limit, the "
            "code and the machine's hour of that study)"
            if where != OUT / f"{kind}_{configuration}" else "")
        lines.append(
            f"| {label} | {n} | {counts['converged']} "
            f"({100 * counts['converged'] / n:.1f} %) | {counts['unreachable']} "
            f"| {counts['stalled']} | {counts['constraint_violated']} | {other} "
            f"| {_median_max([_float(r['time_to_converge']) for r in rows])} "
            f"| {_min_median([_float(r['min_clearance']) for r in rows if r['outcome'] != 'unreachable'])} "
            f"| {_median_max([_float(p) for p in plans])} "
            f"| {_median_max([_float(r['wall_us_per_derivative_evaluation']) for r in rows]).split(' / ')[0]} |")
    return lines + [""]


def left_over(kind: str, configuration: str = "cluttered") -> list[str]:
    """Every run of a configuration that neither converged nor was declared unreachable."""
    rows = [r for r in _rows(kind, configuration)
            if r["outcome"] not in ("converged", "unreachable")]
    if not rows:
        return []
    lines = [(f"#### {TITLES[kind]}, {TITLES[configuration]}: the runs that neither "
              "converged nor were declared unreachable"), ""]
    for r in rows:
        kind_ = f" ({r['stall_kind']})" if r.get("stall_kind") else ""
        lines.append(f"- field {r['workspace']}: {r['outcome']}{kind_} at t = "
                     f"{_float(r['final_time']):.1f} s — {r['message']}")
    return lines + [""]


def unreachable(kind: str, configuration: str = "cluttered") -> list[str]:
    rows = [r for r in _rows(kind, configuration) if r["outcome"] == "unreachable"]
    if not rows:
        return []
    lines = [f"#### {TITLES[kind]}, {TITLES[configuration]}: declared unreachable at t = 0", ""]
    lines += [f"- field {r['workspace']}: {r['message']}" for r in rows]
    return lines + [""]


def write_page() -> None:
    text = PAGE.read_text() if PAGE.exists() else ""
    head = text.split("## Tables\n")[0] if "## Tables\n" in text else (
        "# The clutter study\n\n" + __doc__.split("\n\n", 1)[1].split("\n\nThe configurations")[0]
        + "\n\n")
    body = ["## Tables", ""]
    for kind in KINDS:
        body += table(kind)
    for kind in KINDS:
        body += unreachable(kind) + left_over(kind)
    PAGE.write_text(head + "\n".join(body))
    print(f"wrote {PAGE}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=list(KINDS), action="append", help="kinds to run")
    parser.add_argument("--configs", choices=list(CONFIGS), action="append")
    parser.add_argument("--count", type=int, default=None, help="fewer workspaces per kind")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--max_wall_time", type=float, default=240.0)
    parser.add_argument("--write_only", action="store_true")
    args = parser.parse_args(argv)
    if not args.write_only:
        for configuration in args.configs or [c for c in CONFIGS if c not in RECORDED]:
            for kind in args.only or list(KINDS):
                run(kind, configuration, args.workers, args.max_wall_time, args.count)
    write_page()


if __name__ == "__main__":
    main()
