"""The figures of a team run (ERRATA E24) from a :class:`~lbcs_drake.run.team.TeamResult`.

- :func:`team_paths_figure`: the workspace seen from above: each robot's platform-centre path,
  its start, its pseudo-target e0 and its platform's outline at the start and at the end, in
  the robot's colour (:func:`robot_colour`); the obstacles' footprints in grey, the walls;
- :func:`team_clearance_figure`: the clearance of every pair of robots over time, and each
  robot's smallest clearance to the obstacles;
- :func:`team_lyapunov_figure`: L_team over time, and dL_team/dt with the dissipation
  overlaid (the identity dL/dt = dissipation);
- :func:`save_team_figures`: all of them as PNG files, ``team_<name>.png``.

The single robot's figures are :mod:`lbcs_drake.views.plotting`; these share its style and
its helpers. matplotlib is imported inside the functions, not with this module; the Agg
backend is selected unless a backend has been chosen already.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lbcs_drake import config
from lbcs_drake.model.kinematics import RobotGeometry, platform_corners
from lbcs_drake.systems import scene
from lbcs_drake.systems.team import pair_indices
from lbcs_drake.views.plotting import (
    _OBSTACLE_COLOUR,
    _legend,
    _log_scale,
    _pyplot,
    _spans_decades,
    _stacked,
    _title,
    save_figure,
)

#: The robots' colours, robot k in colour k modulo their number: matplotlib's tab10 without
#: its grey, which is the obstacles'.
ROBOT_COLOURS = scene.ROBOT_RGB


def robot_colour(k: int) -> tuple[float, float, float]:
    """The colour of robot k in every view of a team (RGB, as Meshcat shows it)."""
    return ROBOT_COLOURS[k % len(ROBOT_COLOURS)]


def _last_finite(states: np.ndarray) -> np.ndarray:
    """The last row of ``states`` without a NaN (a run that failed may end in NaN); the first
    row if none is finite."""
    finite = np.flatnonzero(np.isfinite(states).all(axis=1))
    return states[finite[-1] if finite.size else 0]


def _outline(ax, x, robot: RobotGeometry, colour: str, linestyle: str) -> None:
    """The platform's safety rectangle at state x, unfilled."""
    from matplotlib.patches import Polygon

    footprint = platform_corners(x, robot)[[0, 1, 3, 2]]  # FR, RR, RL, FL
    ax.add_patch(Polygon(footprint, closed=True, fill=False, edgecolor=colour,
                         linestyle=linestyle, linewidth=1.5))


def team_paths_figure(result):
    """The workspace seen from above, robot by robot.

    Each robot k in :func:`robot_colour` (k): its platform-centre path (x0, y0), labelled
    ``robot k``; its start (a dot) and its pseudo-target e0 (a cross); its platform's outline
    at the start (dashed) and at the end (solid). The obstacles' footprints in grey: a sphere
    as the disc of its radius, a rod as a thick segment along its axis; the workspace's walls.

    Args:
        result: a TeamResult (its scenario gives each robot's geometry and goal, through
            ``config.robot_scenarios``).

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Rectangle

    scenario = result.scenario
    fig, ax = _pyplot().subplots(figsize=(9.0, 8.0))
    ws = scenario.workspace
    ax.add_patch(Rectangle((-ws.half_length, -ws.half_width), 2 * ws.half_length,
                           2 * ws.half_width, fill=False, edgecolor="black", linewidth=2.0))
    for sphere in scenario.spheres:
        ax.add_patch(Circle(sphere.center[:2], sphere.radius, facecolor=_OBSTACLE_COLOUR,
                            alpha=0.45, edgecolor="black", linewidth=0.8))
    for rod in scenario.rods:
        ax.plot([rod.start[0], rod.end[0]], [rod.start[1], rod.end[1]], color=_OBSTACLE_COLOUR,
                linewidth=4.0, solid_capstyle="round")
    for k, (single, states) in enumerate(zip(config.robot_scenarios(scenario), result.states,
                                             strict=True)):
        colour = robot_colour(k)
        robot = RobotGeometry.from_config(single.robot)
        ax.plot(states[:, 0], states[:, 1], color=colour, linewidth=1.6, label=f"robot {k}")
        ax.plot(*states[0, :2], "o", color=colour, markersize=7)
        ax.plot(*single.goal.pseudo_target, "x", color=colour, markersize=10,
                markeredgewidth=2.0)
        _outline(ax, states[0], robot, colour, "--")
        _outline(ax, _last_finite(states), robot, colour, "-")
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Line2D([], [], color="black", marker="o", linestyle="none", label="start"),
        Line2D([], [], color="black", marker="x", linestyle="none", label="pseudo-target e₀"),
        Line2D([], [], color="black", linestyle="--", label="platform at the start"),
        Line2D([], [], color="black", label="platform at the end"),
    ]
    if len(scenario.spheres) + len(scenario.rods):
        handles.append(Patch(color=_OBSTACLE_COLOUR, alpha=0.45, label="obstacles"))
    margin = 0.05 * max(ws.half_length, ws.half_width)
    ax.set_xlim(-ws.half_length - margin, ws.half_length + margin)
    ax.set_ylim(-ws.half_width - margin, ws.half_width + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("z₁ [ft]")
    ax.set_ylabel("z₂ [ft]")
    ax.grid(True, alpha=0.3)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    ax.set_title(_title(result, f"paths of a team of {result.robot_count}"))
    return fig


def team_clearance_figure(result):
    """The clearance between every two robots, and of each robot to the obstacles.

    One thick line per pair a < b (in :func:`~lbcs_drake.systems.team.pair_indices` order),
    ``robots a–b``, dashed in robot a's and robot b's colours: the smallest distance between
    their bodies minus the pair radii (``pair_clearance``); a thin line per robot in its
    colour, ``robot k: nearest obstacle``: its smallest clearance over the obstacles. The
    bodies touch below the black line at 0.

    Returns:
        The matplotlib Figure.
    """
    fig, (ax,) = _stacked(result, "clearance of the team", ["clearance [ft]"])
    t = result.time
    for j, (a, b) in enumerate(pair_indices(result.robot_count)):
        ax.plot(t, result.pair_clearance[:, j], color=robot_colour(a), gapcolor=robot_colour(b),
                linestyle="--", linewidth=2.2, label=f"robots {a}–{b}")
    for k, clearance in enumerate(result.clearances):
        if clearance.shape[1]:
            ax.plot(t, clearance.min(axis=1), color=robot_colour(k), linewidth=0.9,
                    label=f"robot {k}: nearest obstacle")
    ax.axhline(0.0, color="black", linewidth=0.8)
    _legend(ax)
    return fig


def team_lyapunov_figure(result):
    """(a) L_team over time, on a log scale when it is positive and spans more than a decade
    (a log axis within one decade has no labelled tick); (b) dL_team/dt and the team's
    dissipation dashed over it: they coincide where the identity dL/dt = dissipation holds.

    Returns:
        The matplotlib Figure.
    """
    fig, (ax_l, ax_rate) = _stacked(
        result, "Lyapunov function of the team", ["(a) L_team [-]", "(b) dL_team/dt [1/s]"]
    )
    t, L = result.time, result.lyapunov
    ax_l.plot(t, L, color="black", label="L_team")
    if _spans_decades(L, decades=1.0):
        _log_scale(ax_l)
    ax_rate.plot(t, result.lyapunov_rate, color="black", label="dL_team/dt")
    ax_rate.plot(t, result.dissipation, color="red", linestyle="--", label="dissipation")
    for ax in (ax_l, ax_rate):
        _legend(ax)
    return fig


#: The files :func:`save_team_figures` writes, and the function drawing each.
TEAM_FIGURES = {
    "team_paths": team_paths_figure,
    "team_clearance": team_clearance_figure,
    "team_lyapunov": team_lyapunov_figure,
}


def save_team_figures(result, output_dir, dpi: int = 120) -> list[Path]:
    """Draws every figure of :data:`TEAM_FIGURES` and writes it as ``<name>.png``.

    Args:
        result: a TeamResult.
        output_dir: the directory to write into (created if missing).
        dpi: resolution of the PNG files [dots per inch].

    Returns:
        The paths written, in the order of :data:`TEAM_FIGURES`.
    """
    out = Path(output_dir)
    return [save_figure(draw(result), out / f"{name}.png", dpi)
            for name, draw in TEAM_FIGURES.items()]
