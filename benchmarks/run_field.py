"""One field of the escape study (docs/sweeps/escape200_all_corners), wall-time limited:
the per-step cost in a cluttered field.

    python benchmarks/run_field.py 67 15            # field 67, 15 s of wall time
    python benchmarks/run_field.py 67 15 --profile  # the same under cProfile (top 30, tottime)

Prints the outcome, the simulated time reached, the steps, the derivative evaluations and the
wall time per derivative evaluation.
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import os
import pstats
from pathlib import Path

from lbcs_drake.config import load_scenario
from lbcs_drake.run.simulate import simulate

HERE = Path(__file__).resolve().parent
RESULTS = HERE.parent / "docs" / "sweeps" / "escape200_all_corners" / "results.csv"
SCENARIOS = HERE.parent / "scenarios" / "paper.yaml"


def field_scenario(workspace: int, extra: str = ""):
    """Scenario 1 with the obstacles of field ``workspace`` of the escape study."""
    with open(RESULTS, newline="") as f:
        rows = {int(r["workspace"]): r for r in csv.DictReader(f)}
    text = rows[workspace]["scenario_text"]
    if extra:
        text = text[:-1] + ", " + extra + "}"
    return load_scenario(SCENARIOS, "scenario1", text=text)


def run_field(workspace: int, wall: float, extra: str = "") -> dict:
    """The summary of field ``workspace`` run for at most ``wall`` seconds of wall time."""
    return simulate(field_scenario(workspace, extra), f"field{workspace}", crosscheck=False,
                    max_wall_time=wall).summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workspace", type=int)
    parser.add_argument("wall", type=float, help="the wall-time limit [s]")
    parser.add_argument("extra", nargs="?", default="", help="YAML merged into the scenario")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    run_field(args.workspace, 0.5, args.extra)  # load the kernel outside the measurement
    if args.profile:
        profiler = cProfile.Profile()
        s = profiler.runcall(run_field, args.workspace, args.wall, args.extra)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(30)
    else:
        s = run_field(args.workspace, args.wall, args.extra)
    print(args.workspace, s["outcome"], s["message"][:200])
    print(f"t {s['final_time']:.3f} steps {s['steps']} evals {s['derivative_evaluations']} "
          f"wall {s['wall_time_s']:.2f} us/eval {s['wall_us_per_derivative_evaluation']:.1f} "
          f"load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
