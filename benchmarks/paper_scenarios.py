"""Every paper scenario in every two-step mode: prints the summary table (Markdown).

    python benchmarks/paper_scenarios.py [--json benchmarks/paper_scenarios.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lbcs_drake.config import TWO_STEP_MODES, load_scenario
from lbcs_drake.run.simulate import simulate

SCENARIOS = ("scenario1", "scenario2", "scenario3", "scenario3_tuned")
COLUMNS = [
    ("scenario", "scenario", "{}"),
    ("two_step", "two_step", "{}"),
    ("outcome", "outcome", "{}"),
    ("final_time", "t_final [s]", "{:.1f}"),
    ("platform_error", "platform err [ft]", "{:.3g}"),
    ("end_effector_error", "end-effector err [ft]", "{:.3g}"),
    ("min_clearance", "min clearance [ft]", "{:.3g}"),
    ("max_speed_ratio", "max speed ratio", "{:.3g}"),
    ("lyapunov_initial", "L(0)", "{:.1f}"),
    ("lyapunov_max_rise", "max rise of L in a phase", "{:.2g}"),
    ("lyapunov_identity_error", "identity error", "{:.2g}"),
    ("switch_time", "switch t [s]", "{:.4g}"),
    ("lyapunov_jump", "L jump", "{:.3g}"),
    ("steps", "steps", "{}"),
    ("wall_time_s", "wall [s]", "{:.2f}"),
]


def table(rows) -> str:
    lines = ["| " + " | ".join(title for _, title, _ in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    for row in rows:
        cells = ["—" if row[key] is None else fmt.format(row[key]) for key, _, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the summaries here")
    args = parser.parse_args()
    rows = []
    for name in SCENARIOS:
        for mode in ("latched", "gain_scheduled", "exact"):
            assert mode in TWO_STEP_MODES
            result = simulate(load_scenario(name=name, text=f"{{two_step: {mode}}}"), name)
            rows.append(result.summary)
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
