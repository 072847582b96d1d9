"""Runs per minute of ``lbcs-drake sweep`` with 1 and 2 local workers (or more).

    python benchmarks/sweep_scaling.py                 # 16 runs of scenario1, 1 and 2 workers
    python benchmarks/sweep_scaling.py --workers 1 2 4 --runs 16

A fixed batch: scenario 1 (converges in 43 s simulated) over a grid of ``--runs`` values of
the convergence gain δ around the paper's 10. Each worker count runs the whole batch in a
fresh output folder; the time includes starting the worker processes, as a real sweep does.
Prints a table and writes ``benchmarks/sweep_scaling.json``. Figures, not pass/fail: other
processes on the machine share its cores (the load average is recorded; "s per run", the
runs' own mean ``wall_time_s`` (the simulator's AdvanceTo), rises when they do; "busy" is
the share of the workers' time spent there, the rest being the workers' start-up, building
each diagram and the summary's distance cross-check).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from lbcs_drake.studies import sweep

HERE = Path(__file__).resolve().parent


def measure(plan: sweep.Plan, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        report = sweep.run_sweep(plan, folder, workers=workers, figures=False, progress=False)
        wall = time.perf_counter() - start
        _, rows = sweep.read_rows(report.results)
    busy = sum(float(r["wall_time_s"]) for r in rows)
    return {
        "workers": workers,
        "runs": len(rows),
        "wall_s": wall,
        "runs_per_minute": 60.0 * len(rows) / wall,
        "simulation_s": busy,  # the runs' wall_time_s (AdvanceTo), summed over the workers
        "outcomes": dict(report.counts),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--output", type=Path, default=HERE / "sweep_scaling.json")
    args = parser.parse_args()

    gains = ",".join(f"{g:.3g}" for g in np.linspace(9.0, 12.5, args.runs))
    plan = sweep.plan_sweep(None, "scenario1", None, [f"gains.convergence={gains}"])
    load_before = os.getloadavg()
    results = [measure(plan, w) for w in args.workers]
    base = results[0]["runs_per_minute"] / results[0]["workers"]
    print(f"{len(plan.runs)} runs of scenario1 (δ = {gains}); load average {load_before[0]:.2f}")
    print("| workers | wall [s] | runs / min | speed-up | efficiency | s per run | busy |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        r["speedup"] = r["runs_per_minute"] / results[0]["runs_per_minute"]
        r["efficiency"] = r["runs_per_minute"] / (base * r["workers"])
        r["seconds_per_run"] = r["simulation_s"] / r["runs"]  # rises when cores are shared
        r["busy"] = r["simulation_s"] / (r["wall_s"] * r["workers"])  # share in AdvanceTo
        print(
            f"| {r['workers']} | {r['wall_s']:.1f} | {r['runs_per_minute']:.1f} | "
            f"{r['speedup']:.2f} | {100 * r['efficiency']:.0f} % | "
            f"{r['seconds_per_run']:.2f} | {100 * r['busy']:.0f} % |"
        )
    args.output.write_text(
        json.dumps(
            {
                "machine": {
                    "cpus": os.cpu_count(),
                    "python": platform.python_version(),
                    "load_average_before": load_before,
                    "load_average_after": os.getloadavg(),
                },
                "batch": {"scenario": "scenario1", "grid": f"gains.convergence={gains}"},
                "results": results,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"written {args.output}")


if __name__ == "__main__":
    main()
