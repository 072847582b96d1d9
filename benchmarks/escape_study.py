"""Tables of the escape study: the 200 random fields (seed 1) with the escape on, against the
same fields without it.

    python benchmarks/escape_study.py [--write docs/sweeps/escape200.md]

``--write`` replaces what follows the document's ``## Tables`` heading and keeps its prose.

Reads the ``results.csv`` of the sweeps (``lbcs-drake sweep --random_workspaces 200 --seed 1``
around scenario 1; the commands are in ``docs/sweeps.md``):

- ``docs/sweeps/random200`` and ``docs/sweeps/random200_all_corners``: escape off;
- ``docs/sweeps/escape200`` and ``docs/sweeps/escape200_all_corners``: ``escape: {mode:
  landmark}``;
- ``docs/sweeps/escape200_hybrid``: all corners bounded, the escape, ``damping: {boost: 10}``
  and ``simulation: {minimum_step_size: 0.001}``;
- ``docs/sweeps/escape200_rejection``: the same with ``reject_crossing_steps: true`` as well;
- ``docs/sweeps/escape200_rejection_printed``: the same with the H functions as printed;
- ``docs/sweeps/escape200_rk5``: ``escape200_rejection`` integrated by ``runge_kutta5``.

Prints, per sweep with the escape, the counts by outcome and by stall kind, the time to
converge, the minimum clearance, the escapes per run and the worst identity error within a
mode, and what the runs that neither converged nor stalled have in common (an energetic start,
ERRATA E19; a left corner E5 leaves unbounded); then what each run that stalled without the
escape became with it.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import math
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "docs" / "sweeps"
#: The heading after which ``--write`` puts the tables (the prose above it is kept).
TABLES = "## Tables\n"
#: ERRATA E19: the validation's threshold on L(0) / D_max [s]
ENERGETIC_START_TIME = 10.0


def _max_dissipation() -> float:
    """D_max of scenario 1's gains, the base of every field (ERRATA E19)."""
    import sys

    sys.path.insert(0, str(ROOT))
    from lbcs_drake import config
    from lbcs_drake.model import potentials

    return potentials.LbcsParameters.from_scenario(config.load_scenario(None, "scenario1")).max_dissipation


def _drain_time(row, max_dissipation: float) -> float:
    """L(0) / D_max of a row: its own field, or from L(0) for rows written before it."""
    drain = _float(row.get("lyapunov_drain_time"))
    return drain if math.isfinite(drain) else _float(row.get("lyapunov_initial")) / max_dissipation


def left_over(after: dict, max_dissipation: float) -> list[str]:
    """The runs that neither converged nor stalled, by what they have in common."""
    groups = collections.defaultdict(list)
    for field, row in sorted(after.items(), key=lambda kv: int(kv[0])):
        if row["outcome"] in ("converged", "stalled"):
            continue
        drain = _drain_time(row, max_dissipation)
        if drain > ENERGETIC_START_TIME:
            cause = "energetic start (L(0)/D_max > 10 s, ERRATA E19)"
        elif "carries no barrier" in row["message"]:
            cause = "a left corner, unbounded as printed (ERRATA E5)"
        elif row["outcome"] == "constraint_violated":
            cause = "a bounded barrier stepped across (ERRATA E13)"
        else:
            cause = "cut by the wall-time limit (small steps or a long run)"
        groups[cause].append(f"{field} ({row['outcome']}, {drain:.0f} s)"
                             if "E19" in cause else f"{field} ({row['outcome']})")
    return [f"- {cause}: {len(runs)} — " + ", ".join(runs) for cause, runs in groups.items()]
PAIRS = (
    ("E5 as printed (right corners)", "random200", "escape200"),
    ("all four corners bounded", "random200_all_corners", "escape200_all_corners"),
    ("all four corners bounded, with the damping boost and the minimum step (ERRATA E20, E7)",
     "random200_all_corners", "escape200_hybrid"),
    (("all four corners bounded, the boost, the minimum step and the step rejection "
      "(ERRATA E20, E7, E21)"), "random200_all_corners", "escape200_rejection"),
    ("E5 as printed, the boost, the minimum step and the step rejection (ERRATA E20, E7, E21)",
     "random200", "escape200_rejection_printed"),
    ("all four corners bounded, every option, integrated by runge_kutta5",
     "random200_all_corners", "escape200_rk5"),
)


def _rows(name: str) -> dict[str, dict]:
    path = SWEEPS / name / "results.csv"
    with open(path, newline="") as f:
        return {row["workspace"]: row for row in csv.DictReader(f)}


def _float(cell) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


def _identity_by_mode(row) -> float:
    try:
        return max(json.loads(row.get("lyapunov_identity_error_by_mode") or "{}").values(),
                   default=math.nan)
    except (ValueError, TypeError):
        return math.nan


def _quantiles(values) -> str:
    values = sorted(v for v in values if math.isfinite(v))
    if not values:
        return "–"
    q = statistics.quantiles(values, n=4) if len(values) > 1 else [values[0]] * 3
    return f"{values[0]:.3g} / {q[0]:.3g} / {q[1]:.3g} / {q[2]:.3g} / {values[-1]:.3g}"


def study_table(label: str, before: dict, after: dict, max_dissipation: float) -> list[str]:
    """The markdown lines of one pair of sweeps."""
    outcomes = sorted({r["outcome"] for r in (*before.values(), *after.values())})
    count_b = collections.Counter(r["outcome"] for r in before.values())
    count_a = collections.Counter(r["outcome"] for r in after.values())
    lines = [f"### {label}", "", "| outcome | escape off | escape on |", "|---|---:|---:|"]
    lines += [f"| {o} | {count_b[o]} | {count_a[o]} |" for o in outcomes]
    kinds = collections.Counter(r.get("stall_kind") or "–" for r in after.values()
                                if r["outcome"] == "stalled")
    converged = [r for r in after.values() if r["outcome"] == "converged"]
    escapes = collections.Counter(int(_float(r.get("escapes")) or 0) for r in after.values())
    lines += [
        "",
        f"- stalls by kind (escape on): {dict(kinds) or 'none'}",
        "- time to converge [s], min / quartiles / max: "
        + _quantiles(_float(r["time_to_converge"]) for r in converged),
        "- minimum clearance [ft], min / quartiles / max: "
        + _quantiles(_float(r["min_clearance"]) for r in after.values()),
        "- escapes per run: " + ", ".join(f"{k}: {v}" for k, v in sorted(escapes.items())),
        "- largest dL/dt − dissipation within a mode (relative): "
        + f"{max((_identity_by_mode(r) for r in after.values()), default=math.nan):.2g}",
        "- largest rise of L within a mode, relative to L(0): "
        + f"{max((_float(r.get('lyapunov_max_rise')) / _float(r['lyapunov_initial']) for r in after.values() if _float(r.get('lyapunov_initial')) > 0), default=math.nan):.2g}",
        "- runs that touched an obstacle: "
        + f"{sum(_float(r['min_clearance']) <= 0 for r in after.values())}",
        "",
        "The runs with the escape that neither converged nor stalled:",
        "",
        *left_over(after, max_dissipation),
    ]
    return lines


def became(before: dict, after: dict) -> list[str]:
    """What each run that stalled without the escape became with it."""
    lines = ["| field | escape off | escape on | escapes | t [s] |", "|---:|---|---|---:|---:|"]
    for field in sorted((w for w, r in before.items() if r["outcome"] == "stalled"), key=int):
        a = after.get(field)
        if a is None:
            continue
        t = a["time_to_converge"] or a["final_time"]
        lines.append(f"| {field} | stalled | {a['outcome']} | {a.get('escapes') or 0} | "
                     f"{_float(t):.1f} |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, default=None, help="also write the markdown here")
    args = parser.parse_args(argv)
    lines, max_dissipation = [], _max_dissipation()
    for label, off, on in PAIRS:
        if not (SWEEPS / on / "results.csv").exists():
            lines += [f"### {label}", "", f"(no {on}/results.csv yet)", ""]
            continue
        before, after = _rows(off), _rows(on)
        lines += study_table(label, before, after, max_dissipation) + [""]
        lines += [f"What the stalled runs of `{off}` became with the escape:", ""]
        lines += became(before, after) + [""]
    text = "\n".join(lines)
    print(text)
    if args.write:  # the tables replace what follows the document's "## Tables" heading
        old = args.write.read_text() if args.write.exists() else ""
        head = old[: old.index(TABLES) + len(TABLES)] if TABLES in old else TABLES
        args.write.write_text(head + "\n" + text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
