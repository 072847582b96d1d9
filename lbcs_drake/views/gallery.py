"""The gallery: the paper's figures for all its scenarios, and our outcomes beside the paper's.

:func:`run_gallery` simulates every run of :data:`RUNS` and writes into one folder (by
default ``docs/figures/``):

- ``<run>_<figure>.png`` for each figure of :data:`lbcs_drake.views.plotting.FIGURES` (the paper's
  Figures 3–13, plus the clearance);
- ``lyapunov_illustration.png`` (Figure 1), ``scenario1_modes.png`` (the three two-step modes
  of ERRATA E11 side by side) and ``scenario1_exact_radial.png`` (the ring trap);
- ``summary.json`` (one row per run) and ``summary.md`` (the comparison table);

and writes ``gallery.md`` beside the folder: the table and every figure, with the paper's
figure numbers. ``lbcs-drake gallery`` is the command line for it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from lbcs_drake import config

#: Where ``lbcs-drake gallery`` writes by default.
DEFAULT_GALLERY_DIR = Path(__file__).resolve().parents[2] / "docs" / "figures"
#: The simulated duration of every run with ``short=True`` (smoke tests, CI) [s].
SHORT_DURATION = 3.0
#: The figure resolution [dots per inch]; keeps docs/figures small.
DPI = 100

_PAPER_2LINK = (
    "converges; the arm distorts near the obstacle(s) (θ changes at t ≈ {window}) and is "
    "restored after; the end-effector converges after t ≈ 300"
)


@dataclasses.dataclass(frozen=True)
class GalleryRun:
    """One run of the gallery."""

    label: str  # file prefix and row name
    scenario_name: str  # the scenario in the scenario file
    two_step: str | None  # overrides the scenario's two_step (ERRATA E11); None keeps it
    figures: str  # the paper's figures it reproduces
    paper: str  # what the paper reports


RUNS = (
    GalleryRun("scenario1", "scenario1", None, "3–6", _PAPER_2LINK.format(window="40–60")),
    GalleryRun("scenario2", "scenario2", None, "7–10", _PAPER_2LINK.format(window="30–70")),
    GalleryRun(
        "scenario3",
        "scenario3",
        None,
        "11–13",
        "converges with Table 2's gains: the platform passes the sphere, the end-effector comes "
        "from under the shelf to its target above it",
    ),
    GalleryRun("scenario3_tuned", "scenario3_tuned", None, "11–13", "(as scenario 3)"),
    GalleryRun("scenario1_exact", "scenario1", "exact", "3–6", "law (13) as printed: converges"),
    GalleryRun(
        "scenario1_gain_scheduled",
        "scenario1",
        "gain_scheduled",
        "3–6",
        "(not in the paper; L must not rise)",
    ),
)

#: Why our runs differ from the paper's, for gallery.md.
DIFFERENCES = """\
- **Time scale.** The paper's end-effector converges "after about t = 300" (Figures 5, 9);
  our law (13) reaches the pseudo-target and the end-effector target in tens of seconds of
  simulated time (the table). The paper does not say what its time unit is, nor how it
  integrated; the shapes of its curves (distortion of the arm near the obstacle, then
  restoration, then the end-effector's motion after the switch) are what compares.
- **ERRATA E11 (the two-step switch).** With the exact gradient of L (12) the platform stops
  on a ring just inside d = c (`scenario1_exact`: `stalled`; see the radial plot of L),
  because entering the disc raises V2 while V3 still holds the arm. The paper's figures show
  convergence, so its computation must differ from (12)–(13) as printed. Our default is the
  `latched` switch (L jumps once, at the switch, and falls within each phase);
  `gain_scheduled` also converges but L rises inside the disc (column "L rise").
- **ERRATA E12 (local minima).** With Table 2's gains scenario 3's platform stops in front of
  the sphere (`scenario3`: `stalled`); `scenario3_tuned` (δ = 15, ζ = 2) passes it and
  converges.
- **ERRATA E13 (fading velocity barriers).** A run that crosses a speed barrier ends
  `constraint_violated`, never silently.
"""


def _load(run: GalleryRun, scenario_file, short: bool):
    """The run's scenario, with its two_step override and, if short, a short duration."""
    overrides = {}
    if run.two_step is not None:
        overrides["two_step"] = run.two_step
    if short:
        overrides["simulation"] = {"duration": SHORT_DURATION}
    return config.load_scenario(scenario_file, run.scenario_name, json.dumps(overrides))


def arm_distortion(result) -> tuple[float, float | None]:
    """How far the links leave their start angles before the switch, and how far at it.

    Returns:
        (max over t ≤ switch of max_i |θi(t) − θi(0)|, the same at the switch instant) [deg],
        i = 1..n (the links, not the base). Without a switch: the whole run, and None.
    """
    n = len(result.scenario.robot.link_lengths)
    theta = result.state[:, 6 : 6 + n]
    deviation = np.degrees(np.abs(theta - theta[0])).max(axis=1)
    switch = result.summary.get("switch_time")
    if switch is None:
        return float(deviation.max()), None
    k = min(int(np.searchsorted(result.time, switch)), len(result.time) - 1)
    return float(deviation[: k + 1].max()), float(deviation[k])


def summary_row(run: GalleryRun, result) -> dict:
    """One row of the comparison table, from a run's result."""
    from lbcs_drake.views.plotting import lyapunov_rise

    s = result.summary
    distortion, at_switch = arm_distortion(result)
    rise, _, _ = lyapunov_rise(result)
    return {
        "run": run.label,
        "scenario": run.scenario_name,
        "two_step": s["two_step"],
        "paper_figures": run.figures,
        "paper": run.paper,
        "outcome": s["outcome"],
        "message": s["message"],
        "final_time": s["final_time"],
        "time_to_converge": s["time_to_converge"],
        "switch_time": s["switch_time"],
        "platform_error": s["platform_error"],
        "end_effector_error": s["end_effector_error"],
        "min_clearance": s["min_clearance"],
        "arm_distortion_deg": distortion,
        "arm_deviation_at_switch_deg": at_switch,
        "lyapunov_initial": s["lyapunov_initial"],
        "lyapunov_rise": rise,
        "lyapunov_jump": s["lyapunov_jump"],
        "wall_time_s": s["wall_time_s"],
    }


def _number(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}g}"


def markdown_table(rows: list[dict]) -> str:
    """The comparison table (GitHub markdown), one line per run."""
    head = (
        "| run | mode | paper's figures | paper reports | our outcome | end t [s] | switch t [s] "
        "| d, ‖p_WE − eₐ‖ at end [ft] | arm distortion before switch / at switch [°] "
        "| min clearance [ft] | L rise | L jump |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {r['run']} | {r['two_step']} | {r['paper_figures']} | {r['paper']} | "
        f"**{r['outcome']}** | {r['final_time']:.1f} | {_number(r['switch_time'])} | "
        f"{_number(r['platform_error'])}, {_number(r['end_effector_error'])} | "
        f"{r['arm_distortion_deg']:.0f} / {_number(r['arm_deviation_at_switch_deg'], 2)} | "
        f"{_number(r['min_clearance'])} | {_number(r['lyapunov_rise'])} | "
        f"{_number(r['lyapunov_jump'])} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


_FIGURE_CAPTIONS = {
    "trajectory": "trajectory (paper: Figures 3, 7, 11)",
    "controls": "controllers (paper: Figures 4, 8)",
    "angles": "angles (paper: Figures 5, 9, 12)",
    "lyapunov": "L and dL/dt (paper: Figures 6, 10, 13)",
    "clearance": "clearance per obstacle (not in the paper)",
}


def gallery_markdown(rows: list[dict], figures_dir: str, short: bool = False) -> str:
    """The text of gallery.md: the table, the differences and every figure.

    Args:
        rows: the rows of :func:`summary_row`.
        figures_dir: the figures' folder relative to gallery.md.
        short: whether the runs were shortened (said at the top).
    """
    from lbcs_drake.views.plotting import FIGURES

    parts = [
        "# Gallery: the paper's figures, reproduced\n",
        "Generated by `lbcs-drake gallery` (lbcs_drake/views/gallery.py); do not edit by hand.\n",
    ]
    if short:
        parts.append(f"**Short runs ({SHORT_DURATION:g} s simulated): smoke test only.**\n")
    parts += [
        "## Outcomes beside the paper's\n",
        markdown_table(rows),
        (
            "L rise: the largest rise of L along the run, max over t of L(t) − min_{s≤t} L(s) "
            "(within each phase for `latched`). L jump: the latched switch's jump of L. Arm "
            "distortion: max over the links of |θi − θi(0)|.\n"
        ),
        "## Where and why we differ\n",
        DIFFERENCES,
        "## Figure 1: the illustrative Lyapunov function (section 2)\n",
        f"![Figure 1]({figures_dir}/lyapunov_illustration.png)\n",
        "## The two-step modes (ERRATA E11)\n",
        f"![modes]({figures_dir}/scenario1_modes.png)\n",
        f"![ring trap]({figures_dir}/scenario1_exact_radial.png)\n",
    ]
    for r in rows:
        parts.append(f"## {r['run']} ({r['two_step']}): {r['outcome']}\n")
        parts.append(f"{r['message']}.\n")
        for name in FIGURES:
            caption = _FIGURE_CAPTIONS.get(name, name)
            parts.append(f"![{r['run']}: {caption}]({figures_dir}/{r['run']}_{name}.png)\n")
    return "\n".join(parts)


def run_gallery(
    output_dir=None,
    scenario_file=None,
    short: bool = False,
    runs=RUNS,
    progress: bool = False,
    dpi: int = DPI,
) -> list[dict]:
    """Simulates every run and writes its figures, the summaries and gallery.md.

    Args:
        output_dir: the figures' folder; default :data:`DEFAULT_GALLERY_DIR`. gallery.md is
            written into its parent.
        scenario_file: the scenario file; default ``config.DEFAULT_SCENARIO_FILE``.
        short: shorten every run to :data:`SHORT_DURATION` (figures from partial runs).
        runs: the :class:`GalleryRun` s.
        progress: print one line per run on stdout.
        dpi: figure resolution.

    Returns:
        The rows of :func:`summary_row`, in the order of ``runs``.
    """
    from lbcs_drake.run.simulate import simulate
    from lbcs_drake.views import plotting

    out = DEFAULT_GALLERY_DIR if output_dir is None else Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    plotting.save_figure(
        plotting.plot_lyapunov_illustration(), out / "lyapunov_illustration.png", dpi
    )
    rows, results = [], {}
    for run in runs:
        scenario = _load(run, scenario_file, short)
        result = simulate(scenario, run.label)
        results[run.label] = result
        for name, plot in plotting.FIGURES.items():
            plotting.save_figure(plot(result), out / f"{run.label}_{name}.png", dpi)
        rows.append(summary_row(run, result))
        if progress:
            s = result.summary
            print(f"{run.label} ({s['two_step']}): {s['message']} [{s['wall_time_s']:.0f} s wall]")

    modes = {
        r.two_step or results[r.label].scenario.two_step: results[r.label]
        for r in runs
        if r.scenario_name == "scenario1"
    }
    if modes:
        plotting.save_figure(plotting.plot_mode_comparison(modes), out / "scenario1_modes.png", dpi)
    if "exact" in modes:
        fig = plotting.plot_radial_lyapunov(modes["exact"].scenario, modes["exact"])
        plotting.save_figure(fig, out / "scenario1_exact_radial.png", dpi)

    (out / "summary.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    (out / "summary.md").write_text(markdown_table(rows), encoding="utf-8")
    (out.parent / "gallery.md").write_text(
        gallery_markdown(rows, out.name, short), encoding="utf-8"
    )
    return rows


def run_named(label: str) -> GalleryRun:
    """The run of :data:`RUNS` with this label."""
    for run in RUNS:
        if run.label == label:
            return run
    raise KeyError(f"no gallery run {label!r} (runs: {', '.join(r.label for r in RUNS)})")


def simulate_modes(scenario, name: str, modes=config.TWO_STEP_MODES) -> dict:
    """Simulates one scenario in each two-step mode of ERRATA E11.

    Args:
        scenario: a ``config.Scenario`` (its ``two_step`` is replaced).
        name: the scenario's name; the results are named ``<name>_<mode>``.
        modes: the modes to run.

    Returns:
        The SimulationResults keyed by mode, in the order of ``modes``.
    """
    from lbcs_drake.run.simulate import simulate

    return {
        mode: simulate(dataclasses.replace(scenario, two_step=mode), f"{name}_{mode}")
        for mode in modes
    }
