"""Reruns every stalled run of the two 200-workspace studies and scenario 3, and names each stall.

    python benchmarks/stall_diagnosis.py --workers 2 --json benchmarks/stall_diagnosis.json

The studies are ``docs/sweeps/random200`` (the platform workspace functions H as printed,
ERRATA E5) and ``docs/sweeps/random200_all_corners`` (all four corners bounded), both around
scenario 1 with seed 1; their ``results.csv`` holds each field's ``scenario_text``. Every row
whose outcome was ``stalled`` is run again and diagnosed (:mod:`lbcs_drake.run.diagnosis`):
the kind of the stall (ERRATA E16), |∇_(x0,y0) L| at the stall and the family that holds
the robot. Scenario 3 with Table 2's gains (ERRATA E12) is added to the list.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STUDIES = ("random200", "random200_all_corners")


def _jobs(max_wall_time: float) -> list[tuple]:
    jobs = []
    for study in STUDIES:
        with (ROOT / "docs" / "sweeps" / study / "results.csv").open(encoding="utf-8") as f:
            for row in csv.DictReader(f):
                if row["outcome"] == "stalled":
                    jobs.append((study, int(row["workspace"]), row["scenario"],
                                 row["scenario_text"], max_wall_time))
    jobs.append(("paper", None, "scenario3", "", max_wall_time))
    return jobs


def run_one(job) -> dict:
    """Runs one field again and diagnoses its end."""
    import numpy as np

    from lbcs_drake import config
    from lbcs_drake.run.simulate import simulate

    study, workspace, name, text, max_wall_time = job
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = config.load_scenario(config.DEFAULT_SCENARIO_FILE, name, text)
        result = simulate(scenario, name, crosscheck=False, max_wall_time=max_wall_time)
    s = result.summary
    record = {
        "study": study,
        "workspace": workspace,
        "scenario": name,
        "outcome": s["outcome"],
        "final_time": s["final_time"],
        "wall_time_s": round(s["wall_time_s"], 2),
        "stall_kind": s["stall_kind"],
        "stall_dominant": s["stall_dominant"],
        "message": s["message"],
    }
    if s["stall_forces"] is not None:
        total = s["stall_forces"]["total"]
        record["position_gradient"] = float(np.linalg.norm(total["position"]))
        record["stall_forces_total"] = total
    return record


def _study_summary(records: list[dict]) -> dict:
    stalled = [r for r in records if r["outcome"] == "stalled"]
    gradients = [r["position_gradient"] for r in stalled]
    by_kind = collections.Counter(r["stall_kind"] for r in stalled)
    return {
        "runs": len(records),
        "outcomes": dict(collections.Counter(r["outcome"] for r in records)),
        "stall_kinds": dict(by_kind),
        "position_gradient_range": [min(gradients), max(gradients)] if gradients else None,
        "position_gradient_range_by_kind": {
            kind: [min(r["position_gradient"] for r in stalled if r["stall_kind"] == kind),
                   max(r["position_gradient"] for r in stalled if r["stall_kind"] == kind)]
            for kind in by_kind
        },
        "dominant": dict(collections.Counter(r["stall_dominant"] for r in stalled).most_common()),
        "dominant_kind": dict(collections.Counter(
            (r["stall_dominant"].split()[0] if r["stall_dominant"] else None) for r in stalled
        ).most_common()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--max_wall_time", type=float, default=400.0,
                        help="wall-time limit of one run [s] (the studies used 400)")
    parser.add_argument("--json", type=Path, default=None, help="write every record here")
    args = parser.parse_args(argv)

    jobs = _jobs(args.max_wall_time)
    start = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            records = list(pool.map(run_one, jobs))
    else:
        records = [run_one(job) for job in jobs]
    wall = time.perf_counter() - start

    summary = {study: _study_summary([r for r in records if r["study"] == study])
               for study in (*STUDIES, "paper")}
    summary["wall_time_s"] = round(wall, 1)
    print(json.dumps(summary, indent=1))
    for r in records:
        if r["stall_kind"] != "nonholonomic":
            print(f"  {r['study']} {r['workspace']}: {r['outcome']}: {r['message']}")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "records": records}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
