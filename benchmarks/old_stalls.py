"""The runs that stalled in a sweep, again with the escape on: what each became.

    python benchmarks/old_stalls.py [--study docs/sweeps/random200] [--workers 1]

Reads the study's ``results.csv``, runs every ``stalled`` row's scenario again with
``escape: {mode: landmark}`` merged over it (a 60 s wall-time limit each) and writes
``<study>/escape_rerun.csv`` (field, outcome, escapes, time, message) and prints a table.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import multiprocessing
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _run(row: dict) -> dict:
    import warnings

    from lbcs_drake import config
    from lbcs_drake.run.simulate import simulate

    text = row["scenario_text"].rstrip().rstrip("}") + ", escape: {mode: landmark}}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = config.load_scenario(config.DEFAULT_SCENARIO_FILE, "scenario1", text)
    s = simulate(scenario, crosscheck=False, max_wall_time=60.0).summary
    return {"field": row["workspace"], "outcome": s["outcome"], "escapes": s["escapes"],
            "time": s["time_to_converge"] or s["final_time"],
            "stall_kind": s["stall_kind"] or "", "message": s["message"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, default=ROOT / "docs" / "sweeps" / "random200")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    with open(args.study / "results.csv", newline="") as f:
        stalled = [r for r in csv.DictReader(f) if r["outcome"] == "stalled"]
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        rows = sorted(pool.map(_run, stalled), key=lambda r: int(r["field"]))
    out = args.study / "escape_rerun.csv"
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print("| field | became | escapes | t [s] |\n|---:|---|---:|---:|")
    for r in rows:
        print(f"| {r['field']} | {r['outcome']} | {r['escapes']} | {float(r['time']):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
