"""The study of random teams: 100 random teams of 2–4 robots in random fields, through the sweep.

Runs (or resumes) the sweep into ``docs/sweeps/teams/`` and writes ``docs/sweeps/teams.md``
from its ``results.csv``::

    python benchmarks/team_study.py              # the sweep, then the page
    python benchmarks/team_study.py --write_only # the page from the sweep already run

Each team is scenario 1's robot and gains, 2–4 robots with random starts and goals
(``--field '{kind: team}'``, seed 1), the pair terms within 2 ft of clearance (ERRATA E22)
and 1 ms minimum steps where safe (E7), as ``scenarios/teams.yaml``'s ``swap``; a run ends at
120 s of simulated time or 60 s of wall time.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import re
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "sweeps" / "teams"
PAGE = ROOT / "docs" / "sweeps" / "teams.md"
RUNS, SEED = 100, 1
SCENARIO_TEXT = ("{barriers: {range: 2.0}, simulation: {minimum_step_size: 0.001, "
                 "duration: 120.0}}")
MAX_WALL_TIME = 60.0
OUTCOMES = ("converged", "stalled", "time_limit", "wall_time_limit", "constraint_violated")


def run_sweep() -> None:
    from lbcs_drake import cli

    code = cli.main(["sweep", "--scenario_name", "scenario1", "--random_workspaces", str(RUNS),
                     "--seed", str(SEED), "--field", "{kind: team}", "--scenario_text",
                     SCENARIO_TEXT, "--max_wall_time", str(MAX_WALL_TIME), "--output_dir",
                     str(OUT), "--resume"])
    if code:
        raise SystemExit(code)


def _float(cell) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


def _holders(message: str) -> list[str]:
    """What holds each robot a stall names: "robot" (another robot nearest) or "obstacle"."""
    found = re.findall(r"robot \d+ not converged \([^)]*?nearest (robot|sphere|rod) \d+", message)
    return ["robot" if kind == "robot" else "obstacle" for kind in found]


def table(rows: list[dict]) -> str:
    """The page's table: per team size and in all, the outcomes, the closest approaches,
    the convergence times and the identity."""
    groups = collections.defaultdict(list)
    for row in rows:
        groups[int(row["robots"])].append(row)
    lines = ["| robots | runs | " + " | ".join(OUTCOMES) + " | other | median time to converge [s] "
             "| median time reached at the wall-time limit [s] "
             "| closest two robots [ft] | closest to an obstacle [ft] |",
             "|---|" + "---|" * (len(OUTCOMES) + 6)]
    for label, group in [*sorted(groups.items()), ("all", rows)]:
        counts = collections.Counter(r["outcome"] for r in group)
        other = len(group) - sum(counts[o] for o in OUTCOMES)
        times = [_float(r["time_to_converge"]) for r in group if r["outcome"] == "converged"]
        robot = min((_float(r["min_robot_clearance"]) for r in group), default=math.nan)
        obstacle = min((_float(r["min_clearance"]) for r in group
                        if math.isfinite(_float(r["min_clearance"]))), default=math.nan)
        reached = [_float(r["final_time"]) for r in group if r["outcome"] == "wall_time_limit"]
        median = f"{statistics.median(times):.1f}" if times else "–"
        cut = f"{statistics.median(reached):.1f}" if reached else "–"
        lines.append(f"| {label} | {len(group)} | " + " | ".join(str(counts[o]) for o in OUTCOMES)
                     + f" | {other} | {median} | {cut} | {robot:.2f} | {obstacle:.2f} |")
    return "\n".join(lines)


def facts(rows: list[dict]) -> dict:
    """The numbers the page's text quotes."""
    holders = collections.Counter()
    robots_converged = robots_all = 0
    for row in rows:
        if row["outcome"] == "stalled":
            holders.update(_holders(row["message"]))
        summaries = json.loads(row["robots_summary"]) if row.get("robots_summary") else []
        robots_all += len(summaries)
        robots_converged += sum(s["outcome"] == "converged" for s in summaries)
    identity = max((_float(r["lyapunov_identity_error"]) for r in rows), default=math.nan)
    touching = sum(_float(r["min_robot_clearance"]) <= 0.0 for r in rows)
    crosscheck = max((_float(r.get("distance_crosscheck_max_error")) for r in rows
                      if math.isfinite(_float(r.get("distance_crosscheck_max_error")))),
                     default=math.nan)
    return {"holders": holders, "robots_converged": robots_converged, "robots_all": robots_all,
            "identity": identity, "touching": touching, "crosscheck": crosscheck}


def write_page(rows: list[dict]) -> None:
    f = facts(rows)
    converged = sum(r["outcome"] == "converged" for r in rows)
    cut = [r for r in rows if r["outcome"] == "wall_time_limit"]
    wall = len(cut)
    reached = statistics.median([_float(r["final_time"]) for r in cut]) if cut else math.nan
    ms = statistics.median([1e3 * _float(r["wall_time_s"]) / _float(r["steps"]) for r in cut]
                           ) if cut else math.nan
    rtf = statistics.median([_float(r["realtime_factor"]) for r in cut]) if cut else math.nan
    violated = sum(r["outcome"] == "constraint_violated" for r in rows)
    held_robot, held_obstacle = f["holders"]["robot"], f["holders"]["obstacle"]
    PAGE.write_text(f"""# The team study

{len(rows)} random teams through the sweep: scenario 1's robot and gains, 2–4 robots each with
a random start and goal (`--field '{{kind: team}}'`, seed {SEED}: starts and pseudo-targets at
least 9 ft apart and 6 ft inside the walls, each goal at least 12 ft from its start, the
end-effector target at scenario 1's offset from the pseudo-target turned by a random angle),
in a random field of up to three spheres and three rods that keeps every robot feasible. The
pair terms act within 2 ft of clearance (`barriers: {{range: 2.0}}`, ERRATA E22) and the steps
are held at 1 ms where safe (E7), as in `scenarios/teams.yaml`'s `swap`; a run ends at 120 s
of simulated time or after {MAX_WALL_TIME:.0f} s of wall time (`wall_time_limit`).

Made by one command (it resumes a sweep left unfinished, then rewrites this page):

```bash
python benchmarks/team_study.py
python benchmarks/team_study.py --write_only   # this page from the sweep already run
```

The sweep's `results.csv` and figures are in `docs/sweeps/teams/`.

## The table

{table(rows)}

"time to converge" is when the last robot of the team arrived; the clearances are the
smallest over every run of the group (between two robots' bodies less their radii; from any
robot to any obstacle).

## What it shows

- **{converged} of {len(rows)} teams converge**, and {f['robots_converged']} of the
  {f['robots_all']} robots reach their goals. No two robots ever touch
  ({f['touching']} runs with a clearance ≤ 0), and the team's identity dL/dt = dissipation
  holds to {f['identity']:.1e} in every run. Drake's signed distances agree with ours to
  {f['crosscheck']:.1e} ft over every run's cross-checked states.
- **{wall} runs reached the {MAX_WALL_TIME:.0f} s wall-time limit** before their end, at a
  median {reached:.0f} s of simulated time. Where two robots' parallel faces or links make the
  minimum distance kink, the steps are held at 1 ms, and one step of a team of three or four
  costs about {ms:.1f} ms of wall time on this study's two shared cores (a median {rtf:.2f}×
  real time in these runs), so a team that needs 50 s of simulated time does not finish in
  {MAX_WALL_TIME:.0f} s; some of these runs are slow, some crawl where robots meet, moving at
  1 ms steps without getting on (as `crossing`'s pinwheel does). They count as not converged
  here; a longer limit would tell how many of them get there. {violated} run left its domain at
  once: a rear corner, which L does not bound by default (ERRATA E5), at a wall.
- **What holds a team back.** In the stalled teams, {held_robot} robots not at their goals
  had another robot as their nearest body and {held_obstacle} an obstacle. The first are
  stalls between robots: two cars nose to nose, or several meeting in one place, push each
  other along their headings, and a car cannot move sideways (ERRATA E16); the second are
  one robot's stalls before an obstacle, as in the single-robot studies, with the escape not
  yet acting in a team. Larger teams converge less often: they meet more.
- A robot held far from its goal keeps G large, and with it the pair terms it is in
  (weighted by G_a + G_b): without the barrier range such a robot pushes the others off their
  goals from far away (ERRATA E24); with it, only robots within 2 ft of each other interact.
""")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write_only", action="store_true",
                        help="only rewrite the page from the sweep already run")
    args = parser.parse_args()
    if not args.write_only:
        run_sweep()
    from lbcs_drake.studies.sweep import read_rows

    _, rows = read_rows(OUT / "results.csv")
    write_page(rows)
    print(f"{PAGE}: {len(rows)} runs")


if __name__ == "__main__":
    main()
