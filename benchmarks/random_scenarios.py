"""Runs N random feasible scenarios and counts outcomes, undetected penetrations, NaNs and
rises of L (the large sample behind ``tests/test_properties.py``, which the CI runs small).

    python benchmarks/random_scenarios.py --count 1000 --workers 2 --duration 20

The generator and the independent checks are those of ``tests/test_properties.py``. Scenario
k is drawn from ``numpy.random.default_rng([seed, k])``, so any one can be re-run alone with
``--only k``. The two-step mode cycles exact, gain_scheduled, latched.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_properties as tp

from lbcs_drake import config

MODES = config.TWO_STEP_MODES


def run_one(args) -> dict:
    """Draws scenario k (re-drawing until feasible) and runs and checks it."""
    k, seed, duration = args
    from lbcs_drake.run.simulate import simulate

    rng = np.random.default_rng([seed, k])
    mode = MODES[k % len(MODES)]
    for draws in range(1, 101):
        scenario = tp.random_scenario(tp.NumpyDraws(rng), mode, duration)
        if scenario is not None:
            break
    else:
        return {"k": k, "mode": mode, "outcome": "no_feasible_draw"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = simulate(scenario, f"random{k}", crosscheck=False)
    report = tp.check_run(result)
    return {
        "k": k,
        "mode": mode,
        "draws": draws,
        "n": len(scenario.robot.link_lengths),
        "spheres": len(scenario.spheres),
        "rods": len(scenario.rods),
        "outcome": result.outcome,
        "message": result.summary["message"],
        "min_clearance": result.summary["min_clearance"],
        **report,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="how many scenarios")
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    parser.add_argument("--seed", type=int, default=2021)
    parser.add_argument("--first", type=int, default=0, help="index of the first scenario")
    parser.add_argument("--only", type=int, default=None, help="re-run scenario k alone")
    parser.add_argument("--json", type=Path, default=None, help="write every record here")
    args = parser.parse_args(argv)

    jobs = [(k, args.seed, args.duration) for k in
            ([args.only] if args.only is not None else range(args.first, args.first + args.count))]
    start = time.perf_counter()
    records = []
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            records = list(pool.map(run_one, jobs, chunksize=4))
    else:
        records = [run_one(job) for job in jobs]
    wall = time.perf_counter() - start

    outcomes = collections.Counter((r["mode"], r["outcome"]) for r in records)
    bad = [r for r in records if r.get("problems")]
    counts = {
        "scenarios": len(records),
        "undetected_penetrations": sum(r.get("undetected", 0) > 0 for r in records),
        "clearance_mismatches": sum(r.get("clearance_mismatch", 0) > 0 for r in records),
        "misnamed_violations": sum(r.get("misnamed", 0) for r in records),
        "runs_with_non_finite_values": sum(r.get("non_finite", 0) for r in records),
        "lyapunov_rises_exact_latched": sum(
            r.get("lyapunov_rise", 0.0) > tp.LYAPUNOV_RISE_TOLERANCE for r in records
        ),
        "largest_relative_rise_exact_latched": max(
            (r.get("lyapunov_rise", 0.0) for r in records if r["mode"] != "gain_scheduled"),
            default=0.0,
        ),
        "wall_time_s": round(wall, 1),
    }
    print(f"{len(records)} random scenarios, {args.duration:g} s each, seed {args.seed}")
    for mode in MODES:
        row = {o: c for (m, o), c in sorted(outcomes.items()) if m == mode}
        print(f"  {mode:15s} " + ", ".join(f"{o} {c}" for o, c in row.items()))
    for key, value in counts.items():
        print(f"  {key}: {value}")
    for r in bad[:20]:
        print(f"  scenario {r['k']} ({r['mode']}, {r['outcome']}): {r['problems'][:3]}")
    if args.json:
        args.json.write_text(json.dumps({"counts": counts, "records": records}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
