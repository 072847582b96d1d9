"""The CBF-QP baseline's gains, tuned on random obstacle fields by a documented grid.

    python benchmarks/tune_cbf_qp.py [--fields 50] [--seed 1] [--workers W] [--resume]
        [--max_wall_time 60] [--out_dir benchmarks/cbf_qp_tuning]

The baseline's defaults (``cbf_qp`` in the scenario, docs/cbf_qp.md) were never tuned, while
LbCS runs with the paper's tuned gains; a comparison of the two is fair only once both have
had the same chance. This script gives the CBF-QP that chance, in two stages, each a sweep of
the first ``--fields`` random fields of ``--seed`` (scenario 1, every platform corner bounded,
as the comparison's fields):

1. the class-K gains of the position barriers, ``alpha1`` × ``alpha2`` (:data:`STAGE_1`):
   how close to an obstacle the filter lets the platform come, and how hard it brakes there;
2. at the first stage's winner, the nominal law's ``platform_gain`` × ``cruise_fraction``
   (:data:`STAGE_2`): how hard the go-to-goal law pulls and how fast it cruises.

A grid point's score is its number of converged runs; ties go to the smaller median time to
converge. The winner (the best point of the second stage, which holds the first stage's
winner) is written to ``<out_dir>/winner.yaml`` (the ``cbf_qp`` mapping to merge over a
scenario) and both stages' tables to ``<out_dir>/tuning.md``, which
``benchmarks/compare_controllers.py --tuned <out_dir>/winner.yaml`` puts in
docs/comparison.md. The rows are in ``<out_dir>/stage<k>/results.csv`` (``--resume``
finishes them).
"""

from __future__ import annotations

import argparse
import collections
import math
import statistics
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lbcs_drake import config
from lbcs_drake.studies import sweep

#: The first stage: the HOCBF's class-K gains [1/s] (defaults 0.5 and 1.0).
STAGE_1 = {"alpha1": (0.25, 0.5, 1.0, 2.0), "alpha2": (0.5, 1.0, 2.0, 4.0)}
#: The second stage, at the first stage's winner: the nominal law (defaults 1.0 and 0.8).
STAGE_2 = {"platform_gain": (0.5, 1.0, 2.0), "cruise_fraction": (0.5, 0.8)}
BASE = "scenario1"
BASE_TEXT = {"controller": "cbf_qp", "workspace": {"bound_all_corners": True}}


def _text(data: dict) -> str:
    return yaml.safe_dump(data, default_flow_style=True, width=10**6).strip()


def _grid(axes: dict) -> list[str]:
    return [f"cbf_qp.{k}={','.join(str(v) for v in values)}" for k, values in axes.items()]


def score(rows: list[dict], axes: dict) -> list[dict]:
    """One entry per grid point: its values, runs, converged runs, median time to converge,
    outcome counts; best first (most converged, then the sooner median)."""
    points = collections.defaultdict(list)
    for row in rows:
        points[tuple(float(row[f"cbf_qp.{k}"]) for k in axes)].append(row)
    table = []
    for values, group in points.items():
        converged = [r for r in group if r["outcome"] == "converged"]
        times = [sweep._number(r["time_to_converge"]) for r in converged]
        times = [t for t in times if math.isfinite(t)]
        table.append({
            "values": dict(zip(axes, values)),
            "runs": len(group),
            "converged": len(converged),
            "time_to_converge": statistics.median(times) if times else math.nan,
            "outcomes": collections.Counter(
                r["outcome"] + (f" ({r['stall_kind']})" if r.get("stall_kind") else "")
                for r in group if r["outcome"] != "converged"),
        })
    table.sort(key=lambda p: (-p["converged"], p["time_to_converge"]
                              if math.isfinite(p["time_to_converge"]) else math.inf))
    return table


def markdown(table: list[dict], axes: dict) -> list[str]:
    lines = ["| " + " | ".join(axes) + " | runs | converged | median time to converge [s] "
             "| the other outcomes |",
             "|" + "---|" * (len(axes) + 4)]
    for i, p in enumerate(table):
        mark = " **(best)**" if i == 0 else ""
        others = ", ".join(f"{k} {v}" for k, v in sorted(p["outcomes"].items())) or "none"
        lines.append("| " + " | ".join(f"{p['values'][k]:g}" for k in axes)
                     + f" | {p['runs']} | {p['converged']}{mark} | "
                     f"{p['time_to_converge']:.1f} | {others} |")
    return lines


def run_stage(k: int, axes: dict, fixed: dict, args) -> list[dict]:
    text = _text(config.merge_mappings(BASE_TEXT, {"cbf_qp": fixed}) if fixed else BASE_TEXT)
    plan = sweep.plan_sweep(scenario_name=BASE, scenario_text=text, grid=_grid(axes),
                            random_workspaces=args.fields, seed=args.seed)
    out = args.out_dir / f"stage{k}"
    print(f"stage {k}: {len(plan.runs)} runs ({' × '.join(axes)} × {args.fields} fields)",
          file=sys.stderr, flush=True)
    report = sweep.run_sweep(plan, out, workers=args.workers, resume=args.resume,
                             overwrite=not args.resume, figures=False,
                             max_wall_time=args.max_wall_time, crosscheck="off")
    for failure in report.failures:
        print(f"  failed: {failure}", file=sys.stderr)
    planned = {run.run_id for run in plan.runs}
    return [r for r in sweep.read_rows(out / sweep.RESULTS)[1] if r["run_id"] in planned]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", type=int, default=50, help="random fields per grid point")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--max_wall_time", type=float, default=60.0, help="per run [s]")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--out_dir", type=Path, default=ROOT / "benchmarks" / "cbf_qp_tuning")
    args = parser.parse_args(argv)
    start = time.perf_counter()

    rows_1 = run_stage(1, STAGE_1, {}, args)
    first = score(rows_1, STAGE_1)
    winner_1 = first[0]["values"]
    rows_2 = run_stage(2, STAGE_2, winner_1, args)
    second = score(rows_2, STAGE_2)
    winner = {**winner_1, **second[0]["values"]}
    wall = time.perf_counter() - start
    run_seconds = math.fsum(t for r in rows_1 + rows_2
                            if math.isfinite(t := sweep._number(r.get("wall_time_s"))))

    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "winner.yaml").write_text(
        yaml.safe_dump({"cbf_qp": winner}, default_flow_style=False), encoding="utf-8")
    defaults = ", ".join(f"`{k}: {v:g}`" for k, v in winner.items())
    command = " ".join(["python benchmarks/tune_cbf_qp.py", *(argv or sys.argv[1:])])
    lines = [
        (f"Tuned by `{command}` on the first {args.fields} random fields of seed {args.seed} "
        f"(scenario 1, `bound_all_corners: true`, {args.max_wall_time:g} s of wall time per "
        "run), in two stages; a grid point's score is its number of converged runs, ties to "
        "the sooner median time to converge."),
        "",
        (f"**Stage 1, the class-K gains** (`alpha1` × `alpha2`, the nominal law at its "
        f"defaults; {sum(p['runs'] for p in first)} runs):"),
        "",
        *markdown(first, STAGE_1),
        "",
        (f"**Stage 2, the nominal law** (`platform_gain` × `cruise_fraction`, at stage 1's "
        f"winner; {sum(p['runs'] for p in second)} runs):"),
        "",
        *markdown(second, STAGE_2),
        "",
        f"**The winner**: {defaults} (the other gains at their defaults), "
        f"{second[0]['converged']} of {second[0]['runs']} converged; the defaults "
        "(`alpha1: 0.5`, `alpha2: 1`, `platform_gain: 1`, `cruise_fraction: 0.8`) converged "
        + str(next((p["converged"] for p in first
                    if p["values"] == {"alpha1": 0.5, "alpha2": 1.0}), "?"))
        + f". The runs took {run_seconds / 3600:.1f} h of wall time in all (each run's own, "
        f"summed; this invocation {wall / 60:.0f} min).",
        "",
    ]
    (args.out_dir / "tuning.md").write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))
    print(f"wrote {args.out_dir / 'winner.yaml'} and {args.out_dir / 'tuning.md'}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
