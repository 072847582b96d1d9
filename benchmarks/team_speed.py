"""What a team costs: µs per evaluation of the team's law, compiled and NumPy, and the team
scenarios end to end. Figures, not pass/fail::

    python benchmarks/team_speed.py            # writes benchmarks/team_speed.json
    python benchmarks/team_speed.py --quick    # fewer repetitions, no scenario runs

The teams are K = 1..4 robots of scenario 1 (2 links, the scenario's 2 spheres), placed on a
circle of 7 ft about (5, −5), a quarter-turn apart, facing its centre (every pair term at
every distance): the evaluation is ``model.team.team_evaluate_fast`` (the kernel's team
entry) and ``team_evaluate`` (the NumPy reference). The load average is recorded: other
processes share the cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials, team
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run.team import default_pair_parameters, simulate_team

HERE = Path(__file__).resolve().parent
TEAMS = config.DEFAULT_SCENARIO_FILE.parent / "teams.yaml"


def _median_us(f, repeats: int) -> float:
    samples = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            f()
        samples.append((time.perf_counter() - start) / repeats * 1e6)
    return float(np.median(samples))


def _team(count: int):
    """``count`` robots of scenario 1 round (5, −5), at rest, facing the centre."""
    scenario = config.load_scenario(None, "scenario1")
    P = LbcsParameters.from_scenario(scenario)
    x0 = P.initial_state(scenario)
    xs, params = [], []
    for k in range(count):
        angle = 0.5 * math.pi * k  # the first count of four places a quarter-turn apart
        x = x0.copy()
        x[0:2] = [5.0 + 7.0 * math.cos(angle), -5.0 + 7.0 * math.sin(angle)]
        x[2] = angle + math.pi
        xs.append(x)
        params.append(P)
    return xs, params


def evaluation_table(repeats: int) -> list[dict]:
    rows = []
    for count in (1, 2, 3, 4):
        xs, params = _team(count)
        pair = default_pair_parameters(params)
        assert all(potentials.is_in_domain(potentials.evaluate(x, P)) for x, P in
                   zip(xs, params, strict=True))
        fast = team.TeamFastParameters(params, pair)
        team.team_evaluate_fast(xs, fast)  # compile outside the timing
        row = {
            "robots": count,
            "compiled_us": _median_us(lambda xs=xs, f=fast: team.team_evaluate_fast(xs, f),
                                      20 * repeats),
            "numpy_us": _median_us(lambda xs=xs, p=params, q=pair: team.team_evaluate(xs, p, q),
                                   repeats),
        }
        row["speed_up"] = row["numpy_us"] / row["compiled_us"]
        rows.append(row)
        print(f"  {count} robot(s): compiled {row['compiled_us']:7.1f} µs, NumPy "
              f"{row['numpy_us']:8.1f} µs ({row['speed_up']:.0f}×)", flush=True)
    return rows


def scenario_table() -> list[dict]:
    rows = []
    for name in ("swap", "shelf"):
        s = simulate_team(config.load_scenario(TEAMS, name), name, crosscheck=False).summary
        rows.append({"scenario": name, "outcome": s["outcome"], "final_time": s["final_time"],
                     "steps": s["steps"], "wall_time_s": s["wall_time_s"],
                     "realtime_factor": s["realtime_factor"]})
        print(f"  {name}: {s['outcome']} at t = {s['final_time']:.1f} s, {s['steps']} steps, "
              f"{s['wall_time_s']:.1f} s of wall time ({s['realtime_factor']:.1f}× real time)",
              flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if not kernel.AVAILABLE:
        raise SystemExit("the compiled kernel is off (LBCS_KERNEL, or no numba)")
    print("µs per evaluation of the team's law (L_team, gradients, law (13)):")
    results = {"load_average": os.getloadavg()[0],
               "evaluation": evaluation_table(20 if args.quick else 100)}
    if not args.quick:
        print("the team scenarios, end to end (no cross-check):")
        results["scenarios"] = scenario_table()
    (HERE / "team_speed.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
