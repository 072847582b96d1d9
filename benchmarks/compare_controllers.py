"""LbCS, LbCS with the escape, and the CBF-QP baseline head to head (docs/comparison.md).

    python benchmarks/compare_controllers.py [--fields 200] [--seed 1] [--workers W]
        [--contenders lbcs,lbcs_escape,cbf_qp] [--tuned benchmarks/cbf_qp_tuning/winner.yaml]
        [--max_wall_time 60] [--paper_max_wall_time 600] [--duration SECONDS] [--no_paper]
        [--resume] [--crosscheck closest|full|off]
        [--out_dir benchmarks/comparison] [--doc docs/comparison.md]

The contenders (``--contenders``, by default the first three), each on the paper's scenarios (scenario1, scenario2, scenario3, their own
durations) and on ``--fields`` random obstacle fields of scenario 1 (``--seed``, every platform
corner bounded: ``workspace: {bound_all_corners: true}``, ERRATA E5):

- ``lbcs``: law (13), no escape;
- ``lbcs_escape``: law (13) with ``escape: {mode: landmark}`` (ERRATA E16);
- ``cbf_qp``: the CBF-QP safety filter (``controller: cbf_qp``, docs/cbf_qp.md);
- ``lbcs_cluttered``: law (13) with ``preset: cluttered`` (the route, the barriers' range,
  the escape, the damping boost; docs/guide/route.md);
- ``cbf_qp_tuned``: the CBF-QP with the gains of ``--tuned`` (the winner.yaml written by
  ``benchmarks/tune_cbf_qp.py``, whose tables the page then shows).

Every run goes through ``lbcs_drake.studies.sweep`` (one ``results.csv`` per controller and group under
``--out_dir``; ``--resume`` finishes them) and the same monitor, so the outcomes are decided
alike: ``converged``, ``stalled`` (LbCS: L did not fall, ERRATA E12; CBF-QP, which has no L: at
rest away from the goal, ``stall_kind`` ``at_rest``), ``constraint_violated``, ... The script
writes the table and ``docs/figures/comparison.png`` (outcome counts and clearance
distributions side by side). Then it picks one random field where LbCS with the escape wins
and one where CBF-QP wins (:func:`pick_wins`), runs both controllers on each again and draws
their paths (``docs/figures/comparison_<winner>_wins.png``). Timings are wall-clock on
whatever machine runs it.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import statistics
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lbcs_drake import config
from lbcs_drake.studies import sweep

#: The contenders: name -> YAML merged over every scenario.
CONTROLLERS = {
    "lbcs": {"controller": "lbcs"},
    "lbcs_escape": {"controller": "lbcs", "escape": {"mode": "landmark"}},
    "cbf_qp": {"controller": "cbf_qp"},
    "lbcs_cluttered": {"controller": "lbcs", "preset": "cluttered"},
    "cbf_qp_tuned": {"controller": "cbf_qp"},  # and the cbf_qp mapping of --tuned
}
LABELS = {"lbcs": "LbCS", "lbcs_escape": "LbCS + escape", "cbf_qp": "CBF-QP",
          "lbcs_cluttered": "LbCS, preset cluttered", "cbf_qp_tuned": "CBF-QP, tuned"}
DEFAULT_CONTENDERS = ("lbcs", "lbcs_escape", "cbf_qp")
DESCRIPTIONS = {
    "lbcs": "law (13), no escape",
    "lbcs_escape": "`escape: {mode: landmark}`, ERRATA E16",
    "cbf_qp": "`controller: cbf_qp` with its default gains, docs/cbf_qp.md",
    "lbcs_cluttered": "law (13) with `preset: cluttered`: route, barriers' range, escape, "
                      "damping boost, ERRATA E16, E22",
    "cbf_qp_tuned": "`controller: cbf_qp` with the gains tuned below",
}
PAPER = ("scenario1", "scenario2", "scenario3")
FIELDS_BASE = "scenario1"
FIELDS_TEXT = {"workspace": {"bound_all_corners": True}}


def _text(*mappings, duration=None) -> str:
    data = {}
    for m in mappings:
        data = config.merge_mappings(data, m)
    if duration is not None:
        data = config.merge_mappings(data, {"simulation": {"duration": duration}})
    return yaml.safe_dump(data, default_flow_style=True, width=10**6).strip()


def plans(fields: int, seed: int, duration, paper: bool, contenders=None):
    """{(controller, group): Plan}; group "paper" or "fields"."""
    out = {}
    for name in contenders or CONTROLLERS:
        overrides = CONTROLLERS[name]
        if paper:
            runs = []
            for scenario in PAPER:
                runs += sweep.plan_sweep(
                    scenario_name=scenario, scenario_text=_text(overrides, duration=duration)
                ).runs
            out[name, "paper"] = sweep.Plan("paper", [], 0, runs)
        if fields:
            out[name, "fields"] = sweep.plan_sweep(
                scenario_name=FIELDS_BASE, scenario_text=_text(overrides, FIELDS_TEXT, duration=duration),
                random_workspaces=fields, seed=seed,
            )
    return out


def _num(row, key) -> float:
    return sweep._number(row.get(key, ""))


def _finite(values):
    return [v for v in values if math.isfinite(v)]


def _median(values) -> float:
    values = _finite(values)
    return statistics.median(values) if values else math.nan


def metrics(rows: list[dict]) -> dict:
    """The table's figures over one controller's runs of one group."""
    n = len(rows)
    converged = [r for r in rows if r["outcome"] == "converged"]
    stalls = collections.Counter(r.get("stall_kind") or "?" for r in rows if r["outcome"] == "stalled")
    clearances = _finite(_num(r, "min_clearance") for r in rows)
    qp = _finite(_num(r, "qp_fallbacks") for r in rows)
    return {
        "runs": n,
        "outcomes": collections.Counter(r["outcome"] for r in rows),
        "success": len(converged) / n if n else math.nan,
        "time_to_converge": _median(_num(r, "time_to_converge") for r in converged),
        "platform_path": _median(_num(r, "platform_path_length") for r in converged),
        "end_effector_path": _median(_num(r, "end_effector_path_length") for r in converged),
        "min_clearance": min(clearances) if clearances else math.nan,
        "median_min_clearance": _median(clearances),
        "max_speed_ratio": max(_finite(_num(r, "max_speed_ratio") for r in rows), default=math.nan),
        "stalls": stalls,
        "qp_failures": (int(sum(qp)), sum(1 for q in qp if q > 0)) if qp else None,
        "us_per_evaluation": _median(_num(r, "wall_us_per_derivative_evaluation") for r in rows),
        "qp_us": _median(_num(r, "qp_us_per_evaluation") for r in rows),
        "clearances": clearances,
    }


def _f(value, digits=3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}g}"


def table(results: dict, group: str) -> list[str]:
    lines = [
        ("| controller | runs | success | time to converge [s] | platform path [ft] | "
        "end-effector path [ft] | min clearance [ft] (median) | max speed ratio | stalls by kind "
        "| QP failures (steps / runs) | µs per derivative evaluation (CBF-QP evaluation) |"),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in CONTROLLERS:
        m = results.get((name, group))
        if m is None:
            continue
        stalls = ", ".join(f"{k} {v}" for k, v in sorted(m["stalls"].items())) or "none"
        qp = "—" if m["qp_failures"] is None else f"{m['qp_failures'][0]} / {m['qp_failures'][1]}"
        per_eval = _f(m["us_per_evaluation"], 4)
        if math.isfinite(m["qp_us"]):
            per_eval += f" ({_f(m['qp_us'], 4)})"
        lines.append(
            f"| {LABELS[name]} | {m['runs']} | {100 * m['success']:.0f} % | "
            f"{_f(m['time_to_converge'])} | {_f(m['platform_path'])} | "
            f"{_f(m['end_effector_path'])} | {_f(m['min_clearance'])} "
            f"({_f(m['median_min_clearance'])}) | {_f(m['max_speed_ratio'])} | {stalls} | {qp} | "
            f"{per_eval} |"
        )
    return lines


def paper_rows(rows_by: dict) -> list[str]:
    lines = [("| scenario | controller | outcome | t [s] | platform path [ft] | end-effector path [ft] "
             "| min clearance [ft] | max speed ratio |"), "|---|---|---|---|---|---|---|---|"]
    for scenario in PAPER:
        for name in CONTROLLERS:
            for r in rows_by.get((name, "paper"), []):
                if r["scenario"] == scenario:
                    lines.append(
                        f"| {scenario} | {LABELS[name]} | {r['outcome']}"
                        f"{' (' + r['stall_kind'] + ')' if r.get('stall_kind') else ''} | "
                        f"{_f(_num(r, 'final_time'), 4)} | {_f(_num(r, 'platform_path_length'))} | "
                        f"{_f(_num(r, 'end_effector_path_length'))} | {_f(_num(r, 'min_clearance'))} | "
                        f"{_f(_num(r, 'max_speed_ratio'))} |"
                    )
    return lines


def _won(row_a, row_b) -> float | None:
    """How clearly run a beat run b of the same field: None if it did not (a must converge);
    then b's failure ranks first, else how much sooner a converged [s]."""
    if row_a["outcome"] != "converged":
        return None
    if row_b["outcome"] != "converged":
        return math.inf
    margin = _num(row_b, "time_to_converge") - _num(row_a, "time_to_converge")
    return margin if margin > 0 else None


def pick_wins(rows_by: dict, a: str, b: str) -> dict:
    """{winner: workspace index}: for each of a and b, the field it wins most clearly.

    A win is a field the winner converges in and the other does not (the first such field by
    index); where there is none, the field where both converge and the winner is sooner by the
    most. A controller that wins nowhere is left out.
    """
    by_field = {name: {int(_num(r, "workspace")): r for r in rows_by.get((name, "fields"), [])}
                for name in (a, b)}
    common = sorted(set(by_field[a]) & set(by_field[b]))
    out = {}
    for winner, loser in ((a, b), (b, a)):
        scored = [(k, _won(by_field[winner][k], by_field[loser][k])) for k in common]
        scored = [(k, s) for k, s in scored if s is not None]
        if scored:
            out[winner] = max(scored, key=lambda ks: (ks[1], -ks[0]))[0]
    return out


#: The two contenders of "where each wins": the first pair of these both run.
RIVAL_PAIRS = (("lbcs_cluttered", "cbf_qp_tuned"), ("lbcs_escape", "cbf_qp_tuned"),
               ("lbcs_cluttered", "cbf_qp"), ("lbcs_escape", "cbf_qp"))
RIVALS = RIVAL_PAIRS[-1]


def rivals(contenders) -> tuple[str, str] | None:
    return next((pair for pair in RIVAL_PAIRS if set(pair) <= set(contenders)), None)


def rerun_wins(plans_by: dict, wins: dict, max_wall_time: float, figures_dir: Path,
               pair=RIVALS) -> list[str]:
    """Runs both rivals again on each picked field, draws their paths; the doc's lines."""
    from lbcs_drake.run.simulate import simulate
    from lbcs_drake.views import plotting

    lines = []
    for winner, workspace in wins.items():
        results = {}
        for name in pair:
            (run,) = [r for r in plans_by[name, "fields"].runs
                      if r.parameters.get("workspace") == workspace]
            scenario = config.load_scenario(run.scenario_file, run.scenario_name, run.scenario_text)
            results[LABELS[name]] = simulate(scenario, f"field {workspace}", crosscheck=False,
                                             max_wall_time=max_wall_time)
        path = figures_dir / f"comparison_{winner}_wins.png"
        plotting.save_figure(plotting.plot_controller_paths(
            results, title=f"random field {workspace}: {LABELS[winner]} wins"), path)
        said = "; ".join(
            f"{label} {r.summary['outcome'].replace('_', ' ')} at t = {r.time[-1]:.1f} s "
            f"(minimum clearance {r.summary['min_clearance']:.2f} ft)"
            for label, r in results.items())
        lines += [f"**Field {workspace}, where {LABELS[winner]} wins:** {said}.", "",
                  f"![field {workspace}](figures/{path.name})", ""]
    return lines


def figure(results: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    group = "fields" if any(g == "fields" for _, g in results) else "paper"
    names = [n for n in CONTROLLERS if (n, group) in results]
    outcomes = sorted({o for n in names for o in results[n, group]["outcomes"]})
    fig, (ax_o, ax_c) = plt.subplots(1, 2, figsize=(13, 4.8))
    width = 0.8 / max(len(names), 1)
    for i, name in enumerate(names):
        counts = [results[name, group]["outcomes"].get(o, 0) for o in outcomes]
        xs = [k + (i - (len(names) - 1) / 2) * width for k in range(len(outcomes))]
        ax_o.bar(xs, counts, width, label=LABELS[name])
    ax_o.set_xticks(range(len(outcomes)), [o.replace("_", " ") for o in outcomes], rotation=20)
    ax_o.set_ylabel("runs")
    ax_o.set_title(f"(a) outcomes ({group})")
    ax_o.legend()
    data = [results[n, group]["clearances"] or [math.nan] for n in names]
    ax_c.boxplot(data, tick_labels=[LABELS[n] for n in names])
    ax_c.set_ylabel("minimum clearance over the run [ft]")
    ax_c.set_title(f"(b) minimum clearance per run ({group})")
    ax_c.grid(True, alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def warm_up(contenders=None) -> None:
    """Builds the compiled kernel and the CBF-QP's compiled barriers once, in this process,
    before any worker starts: otherwise the first run of each worker pays the build (tens of
    seconds) in its wall time per evaluation."""
    import warnings

    from lbcs_drake.run.simulate import simulate

    for overrides in {CONTROLLERS[n]["controller"]: CONTROLLERS[n]
                      for n in contenders or CONTROLLERS}.values():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", config.ScenarioWarning)
            scenario = config.load_scenario(None, FIELDS_BASE, _text(overrides, duration=0.05))
        simulate(scenario, "warm-up", crosscheck=False)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", type=int, default=200, help="random fields (0: none)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--max_wall_time", type=float, default=60.0,
                        help="per random-field run [s]")
    parser.add_argument("--paper_max_wall_time", type=float, default=600.0,
                        help="per paper-scenario run [s] (CBF-QP takes ms per evaluation)")
    parser.add_argument("--duration", type=float, default=None,
                        help="override every run's simulation.duration [s]")
    parser.add_argument("--no_paper", action="store_true", help="skip the paper's scenarios")
    parser.add_argument("--contenders", default=",".join(DEFAULT_CONTENDERS),
                        help=f"comma-separated, of {', '.join(CONTROLLERS)}")
    parser.add_argument("--tuned", type=Path, default=None,
                        help="cbf_qp_tuned's gains: a winner.yaml of benchmarks/tune_cbf_qp.py "
                        "(its tuning.md beside it goes into the page)")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--crosscheck", choices=("closest", "full", "off"), default="closest",
                        help="every run's distance cross-check against Drake's")
    parser.add_argument("--out_dir", type=Path, default=ROOT / "benchmarks" / "comparison")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "comparison.md")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "comparison.png")
    args = parser.parse_args(argv)
    contenders = [c.strip() for c in args.contenders.split(",") if c.strip()]
    if unknown := [c for c in contenders if c not in CONTROLLERS]:
        parser.error(f"unknown contender {unknown[0]!r}; choose from {', '.join(CONTROLLERS)}")
    if "cbf_qp_tuned" in contenders:
        if args.tuned is None or not args.tuned.exists():
            parser.error("cbf_qp_tuned needs --tuned FILE (run benchmarks/tune_cbf_qp.py first)")
        tuned = yaml.safe_load(args.tuned.read_text(encoding="utf-8"))
        CONTROLLERS["cbf_qp_tuned"] = config.merge_mappings(CONTROLLERS["cbf_qp_tuned"], tuned)

    rows_by, results, walls, earlier = {}, {}, {}, {}
    plans_by = plans(args.fields, args.seed, args.duration, not args.no_paper, contenders)
    warm_up(contenders)
    for (name, group), plan in plans_by.items():
        out = args.out_dir / name / group
        start = time.perf_counter()
        print(f"{LABELS[name]}, {group}: {len(plan.runs)} runs", file=sys.stderr, flush=True)
        report = sweep.run_sweep(
            plan, out, workers=args.workers, resume=args.resume, overwrite=not args.resume,
            figures=False, crosscheck=args.crosscheck,
            max_wall_time=args.paper_max_wall_time if group == "paper" else args.max_wall_time,
        )
        walls[name, group] = time.perf_counter() - start
        earlier[name, group] = report.total - report.new
        for failure in report.failures:
            print(f"  failed: {failure}", file=sys.stderr)
        _, rows = sweep.read_rows(out / sweep.RESULTS)
        rows_by[name, group] = rows
        results[name, group] = metrics(rows)

    command = " ".join(["python benchmarks/compare_controllers.py", *(argv or sys.argv[1:])])
    lines = [
        "# LbCS and the CBF-QP baseline, head to head",
        "",
        (f"Written by `{command}` (`benchmarks/compare_controllers.py`; the runs' rows are in "
        f"`{args.out_dir.relative_to(ROOT) if args.out_dir.is_relative_to(ROOT) else args.out_dir}"
        "/<controller>/<group>/results.csv`)."),
        "",
        "Contenders: " + ", ".join(f"**{LABELS[n]}** ({DESCRIPTIONS[n]})" for n in contenders)
        + ". Every run "
        "is decided by the same monitor; a CBF-QP run, having no Lyapunov function, stalls when "
        "it is at rest away from the goal for `stall_time` (`stall_kind` `at_rest`). Times to "
        "converge and path lengths are medians over the converged runs; the minimum clearance "
        "is the smallest over all runs (the median of the runs' minima in brackets); the "
        "compute time is the median over runs of wall time per derivative evaluation (the "
        "control law, the plant and the run's monitor; for CBF-QP the controller's own "
        "evaluation, barriers and QP, in "
        f"brackets). Runs were stopped after {args.paper_max_wall_time:g} s (paper scenarios) "
        f"and {args.max_wall_time:g} s (random fields) of wall time"
        + (f" and {args.duration:g} s simulated" if args.duration else "") + ".",
        "",
    ]
    if "cbf_qp_tuned" in contenders:
        tuning = args.tuned.parent / "tuning.md"
        lines += ["## The CBF-QP's gains, tuned", "",
                  *(tuning.read_text(encoding="utf-8").splitlines() if tuning.exists() else
                    [f"The gains of `{args.tuned}`."]), ""]
    if not args.no_paper:
        lines += ["## The paper's scenarios", "", *table(results, "paper"), "", *paper_rows(rows_by), ""]
    if args.fields:
        lines += [
            f"## {args.fields} random obstacle fields (seed {args.seed}, `bound_all_corners: true`)",
            "", *table(results, "fields"), "",
        ]
    lines += ["![outcomes and clearances](figures/comparison.png)", ""]
    if args.fields:
        pair = rivals(contenders)
        wins = pick_wins(rows_by, *pair) if pair else {}
        lines += ["## Where each wins", "",
                  ("One field each controller wins (it converges and the other does not, or, "
                  "failing that, it converges soonest ahead), both runs repeated and drawn "
                  "from above:"), "",
                  *rerun_wins(plans_by, wins, args.max_wall_time, args.figure.parent, pair)]
    lines += [
              "Wall time of each group: " + ", ".join(
                  f"{LABELS[n]} {g} {w:.0f} s" for (n, g), w in walls.items())
              + f"; load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.", ""]
    if any(earlier.values()):
        lines += ["Rows kept from an earlier invocation (`--resume`), not timed above: " + ", ".join(
            f"{LABELS[n]} {g} {k}" for (n, g), k in earlier.items() if k) + ".", ""]
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text("\n".join(lines), encoding="utf-8")
    figure(results, args.figure)
    print(f"wrote {args.doc} and {args.figure}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
