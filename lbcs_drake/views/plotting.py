"""The paper's figures (Figures 3-13, sections 7.1-7.3) from a :class:`SimulationResult`.

- :func:`plot_trajectory`: the 3D trajectory (Figures 3, 7, 11): platform-centre path in blue,
  end-effector path in red, obstacles in grey, the robot at a few instants;
- :func:`plot_controls`: (a) ρ1 black, ρ2 red; (b) σ0 black, σ1 blue, σ2 red (Figures 4, 8);
- :func:`plot_angles`: θ0 black, θ1 blue, θ2 red, θ3 dashed red, θ4 dashed blue [rad]
  (Figures 5, 9, 12);
- :func:`plot_lyapunov`: L and dL/dt, with the dissipation overlaid (Figures 6, 10, 13);
- :func:`plot_clearance`: the clearance of every obstacle (not in the paper);
- a run with a route (ERRATA E23) has it drawn in :func:`plot_trajectory` and
  :func:`plot_stall`: the waypoints and the dashed polyline through them (:func:`route_view`);
- :func:`save_figures`: all of them as PNG files.

matplotlib is imported inside the functions, so importing this module is cheap; the Agg
backend is selected unless a backend has been chosen already.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import warnings
from pathlib import Path

import numpy as np

from lbcs_drake.model.kinematics import RobotGeometry, joint_positions, platform_corners

#: The paper's colours and line styles, by index: black, blue, red, dashed red, dashed blue.
PAPER_STYLES = (("black", "-"), ("blue", "-"), ("red", "-"), ("red", "--"), ("blue", "--"))
#: Colours and line styles for the indices past the paper's five.
_EXTRA_COLOURS = ("green", "darkorange", "purple", "brown", "teal")
_EXTRA_LINESTYLES = ("-", "-.", ":")
_OBSTACLE_COLOUR = "grey"
_ROBOT_COLOUR = "dimgrey"
_ARM_COLOUR = "darkorange"
_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def line_style(i: int) -> dict:
    """The colour and line style of curve i (θi, σi) in the paper's cycle, as plot kwargs."""
    if i < len(PAPER_STYLES):
        colour, linestyle = PAPER_STYLES[i]
    else:
        j = i - len(PAPER_STYLES)
        colour = _EXTRA_COLOURS[j % len(_EXTRA_COLOURS)]
        linestyle = _EXTRA_LINESTYLES[(j // len(_EXTRA_COLOURS)) % len(_EXTRA_LINESTYLES)]
    return {"color": colour, "linestyle": linestyle}


def _sub(symbol: str, i: int) -> str:
    """``symbol`` with the subscript i, e.g. θ₃."""
    return symbol + str(i).translate(_SUBSCRIPTS)


def _pyplot():
    """matplotlib.pyplot, with the Agg backend unless a backend was chosen already."""
    import matplotlib

    if matplotlib.rcParams._get_backend_or_none() is None:  # neither rc file nor MPLBACKEND
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(result, what: str) -> str:
    return f"{what} — {result.scenario_name} ({result.summary.get('outcome', 'unknown')})"


def _stacked(result, what: str, ylabels):
    """A figure of len(ylabels) axes stacked over a shared time axis."""
    fig, axes = _pyplot().subplots(
        len(ylabels), 1, sharex=True, figsize=(8, 2.8 * len(ylabels) + 0.6), squeeze=False
    )
    axes = axes[:, 0]
    for ax, ylabel in zip(axes, ylabels):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    if result.time[-1] > result.time[0]:
        axes[0].set_xlim(result.time[0], result.time[-1])
    fig.suptitle(_title(result, what))
    return fig, axes


def _mark_switch(ax, result) -> None:
    """A vertical line at the two-step switch, if there was one."""
    switch_time = result.summary.get("switch_time")
    if switch_time is not None:
        ax.axvline(
            switch_time, color="grey", linestyle=":", label=f"switch, t = {switch_time:.1f} s"
        )


_SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _power_of_ten(value, _position=None) -> str:
    """A major tick label of a log axis as plain text, 10⁻³ (matplotlib's default typesets
    every label with mathtext, which cost half of a figure's drawing time)."""
    if not value > 0:
        return ""
    exponent = math.log10(value)
    if abs(exponent - round(exponent)) > 1e-9:
        return f"{value:g}"
    return "10" + str(round(exponent)).translate(_SUPERSCRIPTS)


def _log_scale(ax) -> None:
    """A logarithmic y axis, labelled at the decades with plain-text powers of ten."""
    from matplotlib import ticker

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(_power_of_ten))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def _legend(ax) -> None:
    """The legend to the right of the axes, clear of the curves; ten entries a column."""
    ncols = 1 + (len(ax.get_legend_handles_labels()[0]) - 1) // 10
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", ncols=ncols)


# --- Figures 3, 7, 11: the trajectory in 3D ------------------------------------------------


def _workspace_box(result) -> np.ndarray:
    """(2, 3) lower and upper corners: the workspace, grown to hold every drawn path."""
    ws = result.scenario.workspace
    box = np.array(
        [[-ws.half_length, -ws.half_width, 0.0], [ws.half_length, ws.half_width, ws.height]]
    )
    paths = np.vstack(
        [box, result.end_effector, np.c_[result.state[:, :2], 0 * result.state[:, 0]]]
    )
    paths = paths[np.isfinite(paths).all(axis=1)]  # a run that failed may end in NaN
    return np.array([paths.min(axis=0), paths.max(axis=0)])


def _surface(ax, points, box, colour: str = _OBSTACLE_COLOUR, alpha: float = 0.35) -> None:
    """A translucent surface (grey unless told) through an (P, A, 3) grid of points, clipped
    to the box."""
    x, y, z = np.moveaxis(np.clip(points, box[0], box[1]), -1, 0)
    ax.plot_surface(x, y, z, color=colour, alpha=alpha, linewidth=0, shade=True)


def _sphere_points(center, radius, resolution: int = 16) -> np.ndarray:
    """A (resolution, 2·resolution, 3) grid on the sphere."""
    polar = np.linspace(0.0, np.pi, resolution)[:, None]
    azimuth = np.linspace(0.0, 2.0 * np.pi, 2 * resolution)[None, :]
    unit = np.stack(
        np.broadcast_arrays(
            np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)
        ),
        axis=-1,
    )
    return np.asarray(center) + radius * unit


def _capsule_points(start, end, radius, resolution: int = 16) -> np.ndarray:
    """A grid on the capsule of the given radius around the segment start-end (a rod)."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = np.linalg.norm(end - start)
    axis = (end - start) / length
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    # Profile of the surface of revolution: a half-sphere cap at each end, a cylinder between.
    half = resolution // 2
    cap = np.linspace(0.0, 0.5 * np.pi, half)
    latitude = np.concatenate([cap - 0.5 * np.pi, cap])
    along = radius * np.sin(latitude) + np.repeat([0.0, length], half)
    around = np.linspace(0.0, 2.0 * np.pi, 2 * resolution)[None, :, None]
    ring = np.cos(around) * e1 + np.sin(around) * e2  # (1, A, 3)
    return start + along[:, None, None] * axis + radius * np.cos(latitude)[:, None, None] * ring


def _instants(result, instants: int) -> np.ndarray:
    """Indices of the samples nearest to ``instants`` evenly spaced times."""
    times = np.linspace(result.time[0], result.time[-1], max(instants, 0))
    return np.unique(np.clip(np.searchsorted(result.time, times), 0, len(result.time) - 1))


def _box_edges(x, robot: RobotGeometry) -> list[np.ndarray]:
    """The platform's safety box, from z = 0 to the base height, as six polylines."""
    footprint = platform_corners(x, robot)[[0, 1, 3, 2, 0]]  # FR, RR, RL, FL, FR
    floor = np.c_[footprint, np.zeros(5)]
    top = np.c_[footprint, np.full(5, robot.base_height)]
    return [floor, top, *np.stack([floor[:4], top[:4]], axis=1)]


def _draw_robot(ax, result, instants: int) -> None:
    """The platform's box and the arm (a polyline through the joints) at a few instants."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    robot = RobotGeometry.from_config(result.scenario.robot)
    boxes = []
    for j, k in enumerate(_instants(result, instants)):
        boxes += _box_edges(result.state[k], robot)
        arm = joint_positions(result.state[k], robot)
        label = "arm" if j == 0 else "_nolegend_"
        ax.plot(*arm.T, color=_ARM_COLOUR, linewidth=2, marker="o", markersize=3, label=label)
    if boxes:
        edges = Line3DCollection(boxes, colors=_ROBOT_COLOUR, linewidths=1.0, label="platform")
        ax.add_collection3d(edges)


def _draw_goal(ax, goal) -> None:
    """The pseudo-target e0 with its switch disc of radius c, and the end-effector target ea."""
    e0, c = np.asarray(goal.pseudo_target, dtype=float), goal.switch_distance
    angle = np.linspace(0.0, 2.0 * np.pi, 64)
    ax.plot(*e0, 0.0, "x", color="navy", markersize=8, label="pseudo-target e₀")
    ax.plot(
        e0[0] + c * np.cos(angle),
        e0[1] + c * np.sin(angle),
        0.0,
        color="navy",
        linestyle=":",
        label=f"switch disc, c = {c:g} ft",
    )
    ax.plot(
        *np.asarray(goal.end_effector_target, dtype=float),
        "*",
        color="darkred",
        markersize=14,
        label="target eₐ",
    )


# --- the route (ERRATA E23) ----------------------------------------------------------------

_ROUTE_COLOUR = "darkmagenta"  # apart from the paths, the arrows and the clearance colours
_BLOCKING_COLOUR = "crimson"


@dataclasses.dataclass(frozen=True)
class RouteView:
    """What the figures and the replay draw of a run's route (``summary["route"]``).

    Attributes:
        start: (2,) where the route in force starts: the run's start, or where the platform
            stood at the last replan [ft].
        waypoints: (K, 2) the route in force at the end, the pseudo-target last [ft]; empty
            when no route was found.
        current: the index of the waypoint in force at the end (those before it were reached).
        first_start: (2,) the run's start [ft].
        first_plan: (K0, 2) the first plan when a replan replaced it, else None [ft].
        blocked_by: no route: the obstacles that close the way ("sphere k", "rod k",
            "the walls"); empty otherwise.
        reason: no route: why, in words.
    """

    start: np.ndarray
    waypoints: np.ndarray
    current: int
    first_start: np.ndarray
    first_plan: np.ndarray | None
    blocked_by: tuple[str, ...]
    reason: str

    @property
    def found(self) -> bool:
        return len(self.waypoints) > 0

    @property
    def polyline(self) -> np.ndarray:
        """(K + 1, 2) the route in force: its start, then the waypoints [ft]."""
        return np.vstack([self.start, self.waypoints])

    @property
    def first_polyline(self) -> np.ndarray | None:
        """(K0 + 1, 2) the first plan from the run's start, or None if it was not replaced."""
        if self.first_plan is None:
            return None
        return np.vstack([self.first_start, self.first_plan])


def route_view(result) -> RouteView | None:
    """The route of a run from its summary (``route``, ``route_log``); None without a route."""
    summary = getattr(result, "summary", None) or {}
    route = summary.get("route")
    if not route:
        return None
    log = summary.get("route_log") or []
    first_start = np.asarray(result.state[0, :2], dtype=float)
    start = first_start
    replans = [entry for entry in log if entry.get("kind") == "replan"]
    if replans:  # the route in force was planned from where the platform stood then
        t = float(replans[-1]["time"])
        start = np.array([np.interp(t, result.time, result.state[:, i]) for i in (0, 1)])
    waypoints = np.asarray(route.get("waypoints") or [], dtype=float).reshape(-1, 2)
    planned = np.asarray(route.get("planned_waypoints") or [], dtype=float).reshape(-1, 2)
    current = int(log[-1]["waypoint"]) if log else 0
    return RouteView(
        start=start,
        waypoints=waypoints,
        current=min(current, max(len(waypoints) - 1, 0)),
        first_start=first_start,
        first_plan=planned if replans and len(planned) else None,
        blocked_by=tuple(route.get("blocked_by") or ()),
        reason=str(route.get("reason") or ""),
    )


def _listing(names, at_most: int = 4) -> str:
    """'a, b, c', or 'a, b, c, d and 7 more'."""
    names = list(names)
    if len(names) <= at_most:
        return ", ".join(names)
    return f"{', '.join(names[:at_most])} and {len(names) - at_most} more"


def _plot_xy(ax, points, three_d: bool, **kwargs):
    """ax.plot of (P, 2) points, on the floor (z = 0) of a 3D axes."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if three_d:
        return ax.plot(points[:, 0], points[:, 1], np.zeros(len(points)), **kwargs)
    return ax.plot(points[:, 0], points[:, 1], **kwargs)


def _draw_route(ax, view: RouteView, three_d: bool, legend: bool = True) -> None:
    """The route: the first plan faint (if replaced), the route in force dashed through its
    waypoints, the waypoints reached filled, the one in force ringed; without a route, the
    start. Obstacles closing the way are drawn by the caller (:func:`_blocking`)."""

    def label(text):
        return text if legend else "_nolegend_"

    first = view.first_polyline
    if first is not None:
        _plot_xy(ax, first, three_d, color=_ROUTE_COLOUR, alpha=0.35, linestyle=":",
                 linewidth=1.2, marker="o", markersize=3, markevery=list(range(1, len(first))),
                 label=label(f"first plan, replaced ({len(view.first_plan)} waypoints)"))
    if not view.found:
        _plot_xy(ax, view.start, three_d, color=_ROUTE_COLOUR, linestyle="none", marker="s",
                 markersize=7, label=label("start: no route to e₀"))
        return
    line = view.polyline
    count = len(view.waypoints)
    _plot_xy(ax, line, three_d, color=_ROUTE_COLOUR, linestyle="--", linewidth=1.6,
             marker="o", markersize=4, markevery=list(range(1, len(line))),
             label=label(f"route ({count} waypoint{'s' if count > 1 else ''})"))
    if view.current > 0:
        _plot_xy(ax, view.waypoints[: view.current], three_d, color=_ROUTE_COLOUR,
                 linestyle="none", marker="o", markersize=7, label=label("waypoints reached"))
    _plot_xy(ax, view.waypoints[view.current], three_d, color=_ROUTE_COLOUR, linestyle="none",
             marker="o", markersize=12, markerfacecolor="none", markeredgewidth=1.8,
             label=label(f"waypoint in force at the end ({view.current + 1} of {count})"))


def _blocking(view: RouteView | None) -> tuple[set[int], set[int], bool]:
    """(sphere indices, rod indices, whether the walls) of the obstacles closing the way,
    0-based; all empty with a route or without one."""
    spheres, rods, walls = set(), set(), False
    for name in view.blocked_by if view is not None else ():
        kind, _, number = name.partition(" ")
        if kind == "sphere" and number.isdigit():
            spheres.add(int(number) - 1)
        elif kind == "rod" and number.isdigit():
            rods.add(int(number) - 1)
        elif "wall" in name:
            walls = True
    return spheres, rods, walls


def _blocking_label(view: RouteView) -> str:
    return f"closing the way: {_listing(view.blocked_by)}"


def plot_trajectory(result, instants: int = 5):
    """The trajectory in 3D (Figures 3, 7, 11).

    A run with a route (ERRATA E23) also shows it on the floor (:func:`_draw_route`); a run
    that found none (``unreachable``) shows its start and, in crimson, the obstacles that
    close the way.

    Args:
        result: a SimulationResult.
        instants: how many evenly spaced instants the robot is drawn at (0: none).

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.patches import Patch

    fig = _pyplot().figure(figsize=(9, 7.5))
    ax = fig.add_subplot(projection="3d")
    box = _workspace_box(result)
    scenario = result.scenario
    route = route_view(result)
    blocking_spheres, blocking_rods, blocking_walls = _blocking(route)

    def colour(k, blocking):
        return (_BLOCKING_COLOUR, 0.5) if k in blocking else (_OBSTACLE_COLOUR, 0.35)

    for k, sphere in enumerate(scenario.spheres):
        _surface(ax, _sphere_points(sphere.center, sphere.radius), box,
                 *colour(k, blocking_spheres))
    for k, rod in enumerate(scenario.rods):
        _surface(ax, _capsule_points(rod.start, rod.end, rod.radius), box,
                 *colour(k, blocking_rods))
        ax.plot(*np.c_[rod.start, rod.end], color=colour(k, blocking_rods)[0],
                linewidth=1.5)  # thin rods
    if blocking_walls:
        ws = scenario.workspace
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=float)
        _plot_xy(ax, corners * [ws.half_length, ws.half_width], True, color=_BLOCKING_COLOUR,
                 linewidth=2.5)
    x0, y0 = result.state[:, 0], result.state[:, 1]
    ax.plot(x0, y0, np.zeros_like(x0), color="blue", linewidth=1.5, label="platform centre")
    ax.plot(*result.end_effector.T, color="red", linewidth=1.5, label="end-effector")
    if route is not None:
        _draw_route(ax, route, three_d=True)
    _draw_robot(ax, result, instants)
    _draw_goal(ax, scenario.goal)
    ax.set(xlim=box[:, 0], ylim=box[:, 1], zlim=box[:, 2])
    ax.set_box_aspect(np.ptp(box, axis=0))
    ax.set_xlabel("z₁ [ft]")
    ax.set_ylabel("z₂ [ft]")
    ax.set_zlabel("z₃ [ft]")
    ax.set_title(_title(result, "trajectory"))
    handles, _ = ax.get_legend_handles_labels()
    if len(scenario.spheres) + len(scenario.rods) > len(blocking_spheres) + len(blocking_rods):
        handles.append(Patch(color=_OBSTACLE_COLOUR, alpha=0.35, label="obstacles"))
    if route is not None and route.blocked_by:
        handles.append(Patch(color=_BLOCKING_COLOUR, alpha=0.5, label=_blocking_label(route)))
    ax.legend(
        handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.06), ncols=4, fontsize="small"
    )
    return fig


# --- Figures 4, 8: the controllers ---------------------------------------------------------


def plot_controls(result):
    """The controllers of law (13) (Figures 4, 8): (a) ρ1, ρ2; (b) σ0..σn.

    Returns:
        The matplotlib Figure.
    """
    fig, (ax_a, ax_b) = _stacked(
        result, "controllers", ["(a) ρ₁ [ft/s²], ρ₂ [rad/s²]", "(b) σᵢ [rad/s²]"]
    )
    t, u = result.time, result.control
    ax_a.plot(t, u[:, 0], color="black", label="ρ₁ [ft/s²]")
    ax_a.plot(t, u[:, 1], color="red", label="ρ₂ [rad/s²]")
    for i in range(u.shape[1] - 2):
        ax_b.plot(t, u[:, 2 + i], label=_sub("σ", i), **line_style(i))
    _legend(ax_a)
    _legend(ax_b)
    return fig


# --- Figures 5, 9, 12: the angles ----------------------------------------------------------


def plot_angles(result):
    """The base and link angles θ0..θn in radians (Figures 5, 9, 12).

    Returns:
        The matplotlib Figure.
    """
    fig, (ax,) = _stacked(result, "orientations of the base and links", ["angle [rad]"])
    n = len(result.scenario.robot.link_lengths)
    for i in range(n + 1):
        label = _sub("θ", i) + (" (base)" if i == 0 else "")
        ax.plot(result.time, result.state[:, 5 + i], label=label, **line_style(i))
    _legend(ax)
    return fig


# --- Figures 6, 10, 13: the Lyapunov function ----------------------------------------------


def _spans_decades(values, decades: float = 3.0) -> bool:
    """Whether positive, finite values span more than ``decades`` powers of ten."""
    values = np.asarray(values)
    if values.size == 0 or not np.all(np.isfinite(values)) or not np.all(values > 0.0):
        return False
    return bool(np.log10(values.max() / values.min()) > decades)


def plot_lyapunov(result):
    """L(t) and dL/dt, with the dissipation −(δ1 v² + δ2 ϖ² + Σ δ ωi²) dashed (Figures 6, 10, 13).

    L is on a log scale when it spans more than three decades. A run whose controller has no
    Lyapunov function gets a figure that says so.

    Returns:
        The matplotlib Figure.
    """
    if not has_lyapunov(result):
        fig = _pyplot().figure(figsize=(8, 3))
        fig.text(0.5, 0.5, f"{_title(result, 'Lyapunov function')}:\nno Lyapunov function "
                 f"(controller {result.summary.get('controller', '?')})",
                 ha="center", va="center")
        return fig
    fig, (ax_l, ax_rate) = _stacked(
        result, "Lyapunov function", ["(a) L(x) [-]", "(b) dL/dt [1/s]"]
    )
    t = result.time
    ax_l.plot(t, result.lyapunov, color="black", label="L")
    if _spans_decades(result.lyapunov):
        _log_scale(ax_l)
    ax_rate.plot(t, result.lyapunov_rate, color="black", label="dL/dt")
    ax_rate.plot(t, result.dissipation, color="red", linestyle="--", label="dissipation")
    for ax in (ax_l, ax_rate):
        _mark_switch(ax, result)
        _legend(ax)
    return fig


# --- Clearance -----------------------------------------------------------------------------


def _obstacle_labels(scenario) -> list[str]:
    """'sphere k' then 'rod k', numbered from 1, in the order of the clearance columns."""
    spheres = [f"sphere {k + 1}" for k in range(len(scenario.spheres))]
    return spheres + [f"rod {k + 1}" for k in range(len(scenario.rods))]


def plot_clearance(result):
    """The clearance of each obstacle (distance to the nearest robot body minus radii).

    Returns:
        The matplotlib Figure.
    """
    fig, (ax,) = _stacked(result, "clearance", ["clearance [ft]"])
    labels = _obstacle_labels(result.scenario)
    if not labels:
        ax.text(0.5, 0.5, "no obstacles", transform=ax.transAxes, ha="center", va="center")
        return fig
    for i, label in enumerate(labels):
        ax.plot(result.time, result.clearance[:, i], label=label, **line_style(i))
    ax.axhline(0.0, color="black", linewidth=0.8)
    _mark_switch(ax, result)
    _legend(ax)
    return fig


# --- All of them ---------------------------------------------------------------------------

#: The files :func:`save_figures` writes, and the function drawing each.
FIGURES = {
    "trajectory": plot_trajectory,
    "controls": plot_controls,
    "angles": plot_angles,
    "lyapunov": plot_lyapunov,
    "clearance": plot_clearance,
}


#: The figures of :data:`FIGURES` that draw L.
NEEDS_LYAPUNOV = ("lyapunov",)


def has_lyapunov(result) -> bool:
    """Whether a run has an L to draw (its summary's ``lyapunov_available``; else whether any
    logged L is finite)."""
    available = getattr(result, "summary", {}).get("lyapunov_available")
    if available is None:
        return bool(np.isfinite(result.lyapunov).any())
    return bool(available)


def save_figures(result, output_dir, dpi: int = 120, processes: int = 1) -> list[Path]:
    """Draws every figure of :data:`FIGURES` and writes it as ``<name>.png``.

    Args:
        result: a SimulationResult.
        output_dir: the directory to write into (created if missing).
        dpi: resolution of the PNG files [dots per inch].
        processes: draw the figures in this many forked processes (:func:`drawing_figures`);
            1: here, one after the other.

    Returns:
        The paths written, in the order of :data:`FIGURES`; ``lyapunov.png`` only for a run
        with an L (a controller without a ``lyapunov`` output has no Lyapunov function).
    """
    with drawing_figures(result, output_dir, dpi, processes) as paths:
        pass
    return paths


def _figure_names(result) -> list[str]:
    return [name for name in FIGURES if name not in NEEDS_LYAPUNOV or has_lyapunov(result)]


def _draw(result, out: Path, names, dpi: int) -> None:
    for name in names:
        save_figure(FIGURES[name](result), out / f"{name}.png", dpi)


class FigureWorker:
    """A forked process that imports pyplot at once, and later draws a result's figures.

    Started before a run, it pays matplotlib's import (about 0.7 s) while the caller
    simulates; given a result (:meth:`draw`, sent by pickle) it deals the figures out to
    ``processes`` processes (itself and forks of itself, which inherit pyplot) and writes
    them; :meth:`wait` returns the names written. It ignores Ctrl-C (the caller decides what
    to keep) and ends with the caller: it is a daemon, and :meth:`close` stops it.
    """

    def __init__(self, processes: int = 2):
        context = multiprocessing.get_context("fork")
        self._connection, theirs = context.Pipe()
        with warnings.catch_warnings():  # Python ≥ 3.12 warns of fork with threads running
            warnings.simplefilter("ignore", DeprecationWarning)
            self._process = context.Process(target=_serve_figures, args=(theirs, processes),
                                            daemon=True)
            self._process.start()
        theirs.close()

    @staticmethod
    def available() -> bool:
        """Whether processes can be forked here (not on Windows)."""
        return "fork" in multiprocessing.get_all_start_methods()

    @classmethod
    def start(cls, processes: int):
        """A worker drawing with ``processes`` processes; None for fewer than two, or where
        processes cannot be forked (the figures are then drawn in the caller)."""
        return cls(processes) if processes > 1 and cls.available() else None

    def draw(self, result, output_dir, names, dpi: int = 120) -> None:
        """Starts drawing the figures ``names`` of :data:`FIGURES` into ``output_dir``."""
        with contextlib.suppress(OSError):  # a dead worker: :meth:`wait` then returns none
            self._connection.send((result, Path(output_dir), list(names), dpi))

    def wait(self) -> set[str]:
        """The names of the figures written (none if the worker failed); stops the worker."""
        try:
            written = set(self._connection.recv())
        except (EOFError, OSError):
            written = set()
        self.close()
        return written

    def close(self, now: bool = False) -> None:
        """Stops the worker (idempotent); ``now``: without letting it finish its figures."""
        if self._process.is_alive():
            with contextlib.suppress(OSError, ValueError):
                self._connection.send(None)
            self._process.join(timeout=0.0 if now else 2.0)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join()
        self._connection.close()


def _serve_figures(connection, processes: int) -> None:
    """The body of :class:`FigureWorker`."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _pyplot()
    try:
        job = connection.recv()
    except (EOFError, OSError):
        return
    if job is None:
        return
    result, out, names, dpi = job
    shares = [names[k::processes] for k in range(processes)]
    forks = []
    for share in shares[1:]:
        if not share:
            continue
        pid = os.fork()
        if pid == 0:  # the fork: its share, and out without running anything of the parent's
            code = 1
            try:
                _draw(result, out, share, dpi)
                code = 0
            finally:
                os._exit(code)
        forks.append(pid)
    with contextlib.suppress(Exception):  # what is not written is drawn by the caller
        _draw(result, out, shares[0], dpi)
    for pid in forks:
        os.waitpid(pid, 0)
    connection.send([name for name in names if (out / f"{name}.png").exists()])


@contextlib.contextmanager
def drawing_figures(result, output_dir, dpi: int = 120, processes: int = 1, worker=None):
    """Draws the figures of :func:`save_figures` while the ``with`` body runs.

    With a :class:`FigureWorker` (``worker``, started earlier), or with ``processes`` > 1
    where processes can be forked (a worker is started here), the figures are drawn in other
    processes while the body runs (the command line writes the replay there); on leaving, a
    figure the worker did not write is drawn here. Otherwise they are drawn here after the
    body. If the body raises, the worker is stopped and nothing more is drawn.

    Yields:
        The paths that will have been written on leaving, as :func:`save_figures` returns them.
    """
    out = Path(output_dir)
    names = _figure_names(result)
    if worker is None and len(names) > 1:
        worker = FigureWorker.start(processes)
    if worker is not None:
        worker.draw(result, out, names, dpi)
    try:
        yield [out / f"{name}.png" for name in names]
    except BaseException:
        if worker is not None:
            worker.close(now=True)
        raise
    written = worker.wait() if worker is not None else set()
    _draw(result, out, [name for name in names if name not in written], dpi)


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Writes one figure as a PNG (tight bounding box) and closes it.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    _pyplot().close(fig)
    return path


# --- Figure 1: the illustrative Lyapunov function of section 2 -----------------------------


@dataclasses.dataclass(frozen=True)
class IllustrativeLyapunov:
    """L(x, y) = V (1 + Σ_l α_l / W_l) of section 2, with the V and the three W we chose.

    - V(x, y) = ½ ((x − x_t)² + (y − y_t)²), the attraction to the target (x_t, y_t);
    - W_l(x, y) = ½ ((x − a_l)² + (y − b_l)² − r_l²), the avoidance of the disc l of centre
      (a_l, b_l) and radius r_l, positive outside the disc (definition 5.1 in the plane);
    - α_l > 0, the tuning parameters.

    L is 0 at the target, positive elsewhere and tends to +∞ on the boundary of each disc
    (L is undefined inside, NaN here). All lengths are in the plot's units.
    """

    target: tuple[float, float] = (1.0, 1.0)  # (x_t, y_t)
    centres: tuple[tuple[float, float], ...] = ((-2.0, 2.0), (0.5, -2.5), (3.0, 3.0))
    radii: tuple[float, ...] = (1.0, 1.2, 0.8)  # r_l
    alphas: tuple[float, ...] = (0.5, 0.5, 0.5)  # α_l
    extent: tuple[float, float] = (-5.0, 5.0)  # the square plotted, in x and in y

    def attraction(self, x, y) -> np.ndarray:
        """V(x, y)."""
        return 0.5 * ((np.asarray(x) - self.target[0]) ** 2 + (np.asarray(y) - self.target[1]) ** 2)

    def avoidance(self, x, y) -> np.ndarray:
        """W_l(x, y), stacked on a last axis of length 3."""
        centres = np.asarray(self.centres, dtype=float)
        dx = np.asarray(x)[..., None] - centres[:, 0]
        dy = np.asarray(y)[..., None] - centres[:, 1]
        return 0.5 * (dx**2 + dy**2 - np.asarray(self.radii) ** 2)

    def __call__(self, x, y) -> np.ndarray:
        """L(x, y); NaN inside a disc (W_l ≤ 0)."""
        W = self.avoidance(x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            L = self.attraction(x, y) * (1.0 + np.sum(np.asarray(self.alphas) / W, axis=-1))
        return np.where(np.all(W > 0.0, axis=-1), L, np.nan)

    def describe(self) -> str:
        """The functions as text, for a caption."""
        xt, yt = self.target
        discs = "; ".join(
            f"W{k + 1} = ½({_shifted('x', a)}² + {_shifted('y', b)}² − {r:g}²), α{k + 1} = {al:g}"
            for k, ((a, b), r, al) in enumerate(zip(self.centres, self.radii, self.alphas))
        )
        return f"V = ½({_shifted('x', xt)}² + {_shifted('y', yt)}²);\n{discs}"


def _shifted(symbol: str, value: float) -> str:
    """'(x − 2)', '(x + 2)' or 'x'."""
    if value == 0:
        return symbol
    return f"({symbol} {'−' if value > 0 else '+'} {abs(value):g})"


def plot_lyapunov_illustration(
    function: IllustrativeLyapunov | None = None, resolution: int = 241, cap: float = 60.0
):
    """Figure 1: (a) L(x, y) of section 2 as a 3D surface, (b) its contour plot.

    Args:
        function: the L drawn; default :class:`IllustrativeLyapunov` ().
        resolution: grid points per axis.
        cap: the surface and the contours go up to this value of L (L is infinite on the
            discs' boundaries).

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Circle

    f = IllustrativeLyapunov() if function is None else function
    axis = np.linspace(*f.extent, resolution)
    x, y = np.meshgrid(axis, axis)
    L = f(x, y)
    fig = _pyplot().figure(figsize=(13, 5.6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    capped = np.minimum(np.nan_to_num(L, nan=cap), cap)
    ax3.plot_surface(x, y, capped, cmap="viridis", linewidth=0, antialiased=True, rcount=120,
                     ccount=120)
    ax3.set(xlabel="x", ylabel="y", zlabel=f"L(x, y) (capped at {cap:g})")
    ax3.set_title("(a) 3D visualisation of L")
    ax3.view_init(elev=35, azim=-125)

    ax2 = fig.add_subplot(1, 2, 2)
    positive = np.where(L > 0, L, np.nan)
    levels = np.geomspace(max(np.nanmin(positive), 1e-2), cap, 20)
    contours = ax2.contour(x, y, positive, levels=levels, norm=LogNorm(), cmap="viridis")
    ticks = 10.0 ** np.arange(np.ceil(np.log10(levels[0])), np.log10(cap) + 1e-9)
    fig.colorbar(contours, ax=ax2, label="L(x, y), log levels", ticks=ticks, format="%g")
    for k, (centre, radius) in enumerate(zip(f.centres, f.radii)):
        ax2.add_patch(Circle(centre, radius, color=_OBSTACLE_COLOUR, alpha=0.6))
        ax2.annotate(f"W{k + 1}", centre, ha="center", va="center")
    ax2.plot(*f.target, "*", color="darkred", markersize=14, label="target: L = 0")
    ax2.set(xlabel="x", ylabel="y", aspect="equal", xlim=f.extent, ylim=f.extent)
    ax2.set_title("(b) contour plot of L")
    ax2.legend(loc="lower right", fontsize="small")
    fig.suptitle("Figure 1 (section 2): L(x, y) = V (1 + Σ αₗ / Wₗ)")
    fig.text(0.5, 0.0, f.describe(), ha="center", va="top", fontsize="small")
    return fig


# --- ERRATA E11: the ring trap of the exact two-step switch --------------------------------


def radial_lyapunov(scenario, offsets, direction=None, two_step: str = "exact", phase: int = 1):
    """L (12) along the radial line through the pseudo-target e0 (ERRATA E11).

    The platform is at e0 + s·u for each offset s, facing e0 (heading −u), with the arm at
    its start configuration θ(0) and every speed zero.

    Args:
        scenario: a ``config.Scenario``.
        offsets: (K,) signed offsets s along the line [ft]; s > 0 on the side of u.
        direction: the unit vector u in the plane; default from e0 towards the start.
        two_step: the mode whose L is evaluated (``exact``: h_c of ERRATA E3 inside the disc).
        phase: the latched mode's phase (ignored by the other modes).

    Returns:
        (K,) L at each offset; NaN where the state is outside the domain D.
    """
    from lbcs_drake.model import potentials

    P = potentials.LbcsParameters.from_scenario(dataclasses.replace(scenario, two_step=two_step))
    e0 = P.pseudo_target
    u = np.asarray(scenario.start.position, float) - e0 if direction is None else direction
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    x = P.initial_state(scenario)
    x[2] = math.atan2(-u[1], -u[0])  # facing e0
    x[3:5] = 0.0
    x[5 + P.n + 1 :] = 0.0
    values = []
    for s in np.asarray(offsets, dtype=float):
        x[0:2] = e0 + s * u
        ev = potentials.evaluate(x, P, phase)
        values.append(ev.lyapunov if potentials.is_in_domain(ev) else np.nan)
    return np.array(values)


def _ring_minimum(scenario, direction, c: float) -> tuple[float, float]:
    """(s, L) of the local minimum of the exact L on 0 < s ≤ c, found on a fine grid."""
    s = np.linspace(0.5 * c, c, 2001)
    L = radial_lyapunov(scenario, s, direction)
    k = int(np.nanargmin(L))
    return float(s[k]), float(L[k])


def plot_radial_lyapunov(scenario, result=None, span: float = 3.0, samples: int = 601):
    """The ring trap of the exact mode (ERRATA E11): L along the radial line through e0.

    (a) L of the exact mode and L with h_c ≡ 0 (the latched mode's phase 1) on
    −span·c ≤ s ≤ span·c; (b) a zoom on the disc's edge, with the local minimum of L (the
    ring) and, if an exact-mode run is given, the distance at which it stopped.

    Args:
        scenario: a ``config.Scenario`` (its ``two_step`` is ignored).
        result: optionally, a SimulationResult of the exact mode; its final platform position
            also sets the line's direction.
        span: the half-length of the line, in units of c.
        samples: points along the line in (a).

    Returns:
        The matplotlib Figure.
    """
    c = scenario.goal.switch_distance
    e0 = np.asarray(scenario.goal.pseudo_target, dtype=float)
    direction = None
    stop = None
    if result is not None:
        stop = float(np.linalg.norm(result.state[-1, :2] - e0))
        if stop > 1e-9:
            direction = result.state[-1, :2] - e0
    s = np.linspace(-span * c, span * c, samples)
    exact = radial_lyapunov(scenario, s, direction)
    free = radial_lyapunov(scenario, s, direction, two_step="latched", phase=1)
    ring_s, ring_L = _ring_minimum(scenario, direction, c)

    fig, (ax_a, ax_b) = _pyplot().subplots(2, 1, figsize=(8, 7.2))
    ax_a.plot(s, exact, color="black", label="L, exact mode (h_c inside the disc)")
    ax_a.plot(s, free, color="blue", linestyle="--", label="L with h_c ≡ 0 (latched, phase 1)")
    _log_scale(ax_a)
    zoom = (ring_s - 0.15 * c, min(ring_s + 0.15 * c, span * c))
    fine = np.linspace(*zoom, 401)
    ax_b.plot(fine, radial_lyapunov(scenario, fine, direction), color="black", label="L, exact")
    ax_b.plot(
        fine,
        radial_lyapunov(scenario, fine, direction, two_step="latched", phase=1),
        color="blue",
        linestyle="--",
        label="L with h_c ≡ 0",
    )
    for ax in (ax_a, ax_b):
        for edge in (-c, c):
            ax.axvline(edge, color="navy", linestyle=":", label="d = c" if edge > 0 else None)
        ax.plot(ring_s, ring_L, "o", color="red", label=f"ring: local min at d = {ring_s:.3f} ft")
        if stop is not None:
            ax.axvline(stop, color="red", linestyle="--", label=f"exact run stopped, d = {stop:.3f} ft")
        ax.set_xlabel("signed distance s from e₀ along the line [ft] (s > 0: approach side)")
        ax.set_ylabel("L [-]")
        ax.grid(True, alpha=0.3)
        _legend(ax)
    ax_b.set_xlim(*zoom)
    ax_a.set_title("(a) along the line")
    ax_b.set_title("(b) the edge of the disc")
    name = result.scenario_name if result is not None else "scenario"
    fig.suptitle(
        f"ERRATA E11, the ring trap — {name}: L along the radial line through e₀,\n"
        "arm at its start configuration, speeds zero"
    )
    fig.tight_layout()
    return fig


# --- ERRATA E11: the three modes side by side ----------------------------------------------


def lyapunov_rise(result) -> tuple[float, float, float]:
    """The largest rise of L along a run: max over t of L(t) − min_{s ≤ t} L(s).

    In the latched mode the jump at the switch is not a rise: each phase is taken alone.

    Returns:
        (rise, t of the minimum before it, t of the peak) [-, s, s]; (0, nan, nan) if none.
    """
    t, L, phase = result.time, result.lyapunov, result.phase
    if result.scenario.two_step == "latched":
        cuts = np.flatnonzero(np.diff(phase) != 0) + 1
    else:
        cuts = np.zeros(0, dtype=int)
    best = (0.0, math.nan, math.nan)
    for segment in np.split(np.arange(len(t)), cuts):
        values = L[segment]
        finite = np.isfinite(values)
        if not finite.any():
            continue
        running_min = np.minimum.accumulate(np.where(finite, values, np.inf))
        rises = np.where(finite, values - running_min, -np.inf)
        k = int(np.argmax(rises))
        if rises[k] > best[0]:
            j = int(np.argmax(values[: k + 1] == running_min[k]))
            best = (float(rises[k]), float(t[segment[j]]), float(t[segment[k]]))
    return best


#: The colour of each two-step mode in :func:`plot_mode_comparison`.
MODE_COLOURS = {"exact": "black", "gain_scheduled": "blue", "latched": "red"}


def plot_mode_comparison(results: dict):
    """The two-step modes of ERRATA E11 side by side on one scenario.

    (a) L(t), with the rise of L under ``gain_scheduled`` and the jump of ``latched`` in the
    legend; (b) the platform's distance d to e0, with the switch radius c; (c) the
    end-effector's distance to its target.

    Args:
        results: SimulationResults keyed by mode (``exact``, ``gain_scheduled``, ``latched``).

    Returns:
        The matplotlib Figure.
    """
    fig, (ax_l, ax_d, ax_e) = _pyplot().subplots(3, 1, sharex=True, figsize=(9, 9.5))
    for mode, result in results.items():
        colour = MODE_COLOURS.get(mode, None)
        summary = result.summary
        label = f"{mode}: {summary.get('outcome', '?')} at t = {result.time[-1]:.1f} s"
        rise, _, t_peak = lyapunov_rise(result)
        if rise > 0 and mode != "latched":
            label += f"; L rises by {rise:.3g}"
        ax_l.plot(result.time, result.lyapunov, color=colour, label=label)
        if rise > 0 and mode == "gain_scheduled":
            k = int(np.argmin(np.abs(result.time - t_peak)))
            ax_l.plot(result.time[k], result.lyapunov[k], "^", color=colour,
                      label=f"peak of the rise, t = {t_peak:.1f} s")
        jump = summary.get("lyapunov_jump")
        switch = summary.get("switch_time")
        if mode == "latched" and switch is not None and jump is not None:
            k = int(np.argmin(np.abs(result.time - switch)))
            ax_l.plot(result.time[k], result.lyapunov[k], "o", color=colour,
                      label=f"latched switch, t = {switch:.1f} s: L jumps by {jump:+.3g}")
        e0 = np.asarray(result.scenario.goal.pseudo_target, dtype=float)
        ax_d.plot(result.time, np.linalg.norm(result.state[:, :2] - e0, axis=1), color=colour,
                  label=mode)
        ax_e.plot(result.time, np.linalg.norm(result.end_effector - result.scenario.goal
                                              .end_effector_target, axis=1), color=colour,
                  label=mode)
    if _spans_decades(np.concatenate([r.lyapunov for r in results.values()])):
        _log_scale(ax_l)
    if results:
        c = next(iter(results.values())).scenario.goal.switch_distance
        ax_d.axhline(c, color="navy", linestyle=":", label=f"switch radius c = {c:g} ft")
        _log_scale(ax_d)
    ax_l.set_ylabel("(a) L [-]")
    ax_d.set_ylabel("(b) d = ‖(x₀, y₀) − e₀‖ [ft]")
    ax_e.set_ylabel("(c) ‖p_WE − eₐ‖ [ft]")
    ax_e.set_xlabel("time t [s]")
    for ax in (ax_l, ax_d, ax_e):
        ax.grid(True, alpha=0.3)
        _legend(ax)
    name = next(iter(results.values())).scenario_name if results else ""
    fig.suptitle(f"ERRATA E11: the two-step modes side by side — {name}")
    fig.subplots_adjust(top=0.94)
    return fig


# --- which obstacles the top views name ---------------------------------------------------

#: A workspace of more obstacles than this names only the ones that matter on its maps
#: (:func:`labelled_obstacles`); one of this many or fewer names every obstacle.
LABEL_LIMIT = 12


def path_distances(scenario, path) -> np.ndarray:
    """(q + m,) each obstacle's distance from a path on the floor, seen from above [ft].

    The distance, in the floor's plane, from the nearest point of ``path`` to the obstacle's
    footprint: the disc of a sphere (its centre, its radius), the stadium of a rod (its axis
    projected on the floor, its radius); negative where the path enters the footprint.

    Args:
        scenario: a ``config.Scenario``: its spheres, then its rods, as
            :func:`_obstacle_labels` orders them.
        path: (T, 2) points (x, y) [ft], e.g. the logged platform centres; rows that are not
            finite are ignored.
    """
    starts = [s.center[:2] for s in scenario.spheres] + [r.start[:2] for r in scenario.rods]
    ends = [s.center[:2] for s in scenario.spheres] + [r.end[:2] for r in scenario.rods]
    radii = np.array([s.radius for s in scenario.spheres] + [r.radius for r in scenario.rods],
                     dtype=float)
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    path = path[np.isfinite(path).all(axis=1)]
    if len(radii) == 0 or len(path) == 0:
        return np.full(len(radii), np.inf)
    a = np.asarray(starts, dtype=float).reshape(-1, 2)
    axis = np.asarray(ends, dtype=float).reshape(-1, 2) - a
    length2 = np.maximum(np.einsum("ij,ij->i", axis, axis), 1e-300)  # a sphere's axis is 0
    nearest = np.full(len(radii), np.inf)
    for chunk in np.array_split(path, max(1, len(path) * len(radii) // 500_000)):
        p = chunk[:, None, :] - a  # (T, N, 2), a few MB at a time
        s = np.clip(np.einsum("tnj,nj->tn", p, axis) / length2, 0.0, 1.0)
        gap = np.linalg.norm(p - s[..., None] * axis, axis=-1)
        nearest = np.minimum(nearest, gap.min(axis=0))
    return nearest - radii


def label_points(scenario) -> np.ndarray:
    """(q + m, 2) where each obstacle's name is written on a map: a sphere's centre, the
    middle of a rod's axis, seen from above [ft]."""
    points = [np.asarray(s.center[:2], dtype=float) for s in scenario.spheres]
    points += [0.5 * (np.asarray(r.start[:2], dtype=float) + np.asarray(r.end[:2], dtype=float))
               for r in scenario.rods]
    return np.asarray(points, dtype=float).reshape(-1, 2)


def _nearest_labels(scenario, distances, limit: int, named=(), apart=None) -> list[str]:
    """:func:`labelled_obstacles` given each obstacle's distance from the path(s)."""
    labels = _obstacle_labels(scenario)
    if len(labels) <= limit:
        return labels
    index = {name: k for k, name in enumerate(labels)}
    chosen = list(dict.fromkeys(name for name in named if name in index))[:max(limit, 0)]
    points = label_points(scenario)
    box = None if apart is None else np.asarray(apart, dtype=float)
    for k in np.argsort(distances, kind="stable"):
        if len(chosen) >= limit:
            break
        if labels[k] in chosen:
            continue
        if box is not None and chosen:  # not over a name written already
            taken = points[[index[name] for name in chosen]]
            if np.any(np.all(np.abs(taken - points[k]) < box, axis=1)):
                continue
        chosen.append(labels[k])
    return chosen


def labelled_obstacles(result, limit: int = LABEL_LIMIT, named=(), apart=None) -> list[str]:
    """The obstacles a top view names on its map ("sphere k", "rod k", numbered from 1).

    Every obstacle when the workspace has at most ``limit`` (the paper's scenarios: their
    maps are drawn as they always were). Otherwise at most ``limit`` of them: first those of
    ``named`` that are obstacles, in their order (those the stall's diagnosis names, those
    closing the way), then the nearest to the platform-centre path (:func:`path_distances`),
    the nearest first; a tie goes to spheres before rods, then to the lower number. With
    ``apart``, an obstacle whose name would be written within (w, h) of a name chosen
    before it (:func:`label_points`) is passed over: a cluster of posts gets one name.

    Args:
        result: a SimulationResult (its scenario's obstacles and its logged states).
        limit: the most obstacles named [-].
        named: names of families or obstacles to name first; the others are ignored.
        apart: (w, h), how far apart in x and y two names' points must be (in one or the
            other) [ft]; None: names may be written on each other.

    Returns:
        The names: every obstacle's in the order of :func:`_obstacle_labels`, or those
        chosen, in the order chosen.
    """
    distances = path_distances(result.scenario, np.asarray(result.state)[:, :2])
    return _nearest_labels(result.scenario, distances, limit, named, apart)


def _label_box(params) -> tuple[float, float]:
    """(w, h) about the size of an obstacle's name on a top view of the whole workspace [ft]:
    a tenth of the map's larger side wide, a thirtieth high."""
    side = 2.2 * float(max(params.eta[0], params.eta[1]))
    return 0.1 * side, side / 30.0


# --- ERRATA E16: what holds the robot at a stall -------------------------------------------

#: Colours of the family arrows of :func:`plot_stall`, largest first.
_FAMILY_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown", "tab:olive")


def _stadium(start, end, radius, resolution: int = 24) -> np.ndarray:
    """(K, 2) outline of the set of points within ``radius`` of the segment start–end (xy)."""
    start, end = np.asarray(start, float)[:2], np.asarray(end, float)[:2]
    axis = end - start
    angle = math.atan2(axis[1], axis[0]) if np.linalg.norm(axis) > 1e-12 else 0.0
    half = np.linspace(-0.5 * math.pi, 0.5 * math.pi, resolution)
    cap_end = end + radius * np.c_[np.cos(angle + half), np.sin(angle + half)]
    cap_start = start + radius * np.c_[np.cos(angle + math.pi + half),
                                       np.sin(angle + math.pi + half)]
    return np.vstack([cap_end, cap_start, cap_end[:1]])


def _draw_top_view(ax, result, x, params, context: bool, labelled=None) -> None:
    """Walls, obstacles, goal, platform (box and heading) and arm at state x, seen from above.

    With ``context``, also the platform-centre path, and legend labels for everything.
    ``labelled``: the obstacles named on the map ("sphere k", "rod k"); None: every one.
    """
    from matplotlib.patches import Circle, Polygon, Rectangle

    def label(text):
        return text if context else "_nolegend_"

    eta = params.eta
    ax.add_patch(Rectangle((-eta[0], -eta[1]), 2 * eta[0], 2 * eta[1], fill=False,
                           edgecolor="black", linewidth=2.0, label=label("workspace walls")))
    style = {"facecolor": _OBSTACLE_COLOUR, "alpha": 0.45, "edgecolor": "black",
             "linewidth": 0.8}
    shapes = [Circle(centre[:2], radius, **style)
              for centre, radius in zip(params.sphere_centers, params.sphere_radii)]
    shapes += [Polygon(_stadium(a, b, radius), closed=True, **style)
               for a, b, radius in zip(params.rod_starts, params.rod_ends, params.rod_radii)]
    axes = [[a[:2], b[:2]] for a, b in zip(params.rod_starts, params.rod_ends)]
    if len(shapes) > LABEL_LIMIT:  # many: one collection each (a patch apiece costs 25 ms)
        from matplotlib.collections import LineCollection, PatchCollection

        ax.add_collection(PatchCollection(shapes, match_original=True))
        ax.add_collection(LineCollection(axes, colors="black", linewidths=1.0))
    else:
        spheres = len(params.sphere_radii)
        for k, shape in enumerate(shapes):
            ax.add_patch(shape)
            if k >= spheres:  # a rod's axis over its stadium
                (a, b) = axes[k - spheres]
                ax.plot([a[0], b[0]], [a[1], b[1]], color="black", linewidth=1.0)
    centres = [c[:2] for c in params.sphere_centers] + [0.5 * (a + b) for a, b in axes]
    for name, centre in zip(_obstacle_labels(result.scenario), centres):
        if labelled is None or name in labelled:
            ax.annotate(name, centre, ha="center", va="center", fontsize="small")
    if context:
        ax.plot(result.state[:, 0], result.state[:, 1], color="blue", linewidth=1.0,
                label="platform-centre path")
    e0, c = params.pseudo_target, params.switch_distance
    ax.add_patch(Circle(e0, c, fill=False, edgecolor="navy", linestyle=":"))
    ax.plot(*e0, "x", color="navy", markersize=9, label=label("pseudo-target e₀"))
    ax.plot(*params.target[:2], "*", color="darkred", markersize=13, label=label("target eₐ (xy)"))
    footprint = platform_corners(x, params.robot)[[0, 1, 3, 2]]  # FR, RR, RL, FL
    ax.add_patch(Polygon(footprint, closed=True, facecolor="lightsteelblue", alpha=0.8,
                         edgecolor=_ROBOT_COLOUR, linewidth=1.5, label=label("platform")))
    heading = np.array([math.cos(x[2]), math.sin(x[2])])
    ax.annotate("", xy=x[:2] + 0.75 * params.robot.axle_distance * heading, xytext=x[:2],
                arrowprops={"arrowstyle": "-|>", "color": _ROBOT_COLOUR, "lw": 1.5})
    arm = joint_positions(x, params.robot)
    ax.plot(arm[:, 0], arm[:, 1], color=_ARM_COLOUR, linewidth=2.5, marker="o", markersize=3,
            label=label("arm (projection)"))


def _draw_blocking_top(ax, params, route: RouteView, legend: bool) -> None:
    """The obstacles (and walls) that close the way, in crimson over the top view."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    spheres, rods, walls = _blocking(route)
    style = {"facecolor": _BLOCKING_COLOUR, "alpha": 0.55, "edgecolor": _BLOCKING_COLOUR,
             "linewidth": 1.2}
    patches = [Circle(params.sphere_centers[k][:2], params.sphere_radii[k], **style)
               for k in sorted(spheres) if k < len(params.sphere_radii)]
    patches += [Polygon(_stadium(params.rod_starts[k], params.rod_ends[k], params.rod_radii[k]),
                        closed=True, **style)
                for k in sorted(rods) if k < len(params.rod_radii)]
    if walls:
        eta = params.eta
        patches.append(Rectangle((-eta[0], -eta[1]), 2 * eta[0], 2 * eta[1], fill=False,
                                 edgecolor=_BLOCKING_COLOUR, linewidth=3.0))
    for j, patch in enumerate(patches):
        patch.set_label(_blocking_label(route) if legend and j == 0 else "_nolegend_")
        ax.add_patch(patch)


def plot_stall(result, families: int = 4, radius: float | None = None):
    """What holds the robot where the run ended (ERRATA E16), seen from above.

    (a) the whole workspace: walls, obstacles, the platform-centre path, the pseudo-target and
    the target, the robot at the end; (b) a zoom on the robot with the arrow of
    −∇_(x0,y0) L and of the largest family shares of it (:func:`diagnosis.family_gradients`),
    all on one scale, their magnitudes in the legend. A run with a route (ERRATA E23) has
    it in both: the waypoints, the dashed polyline, the waypoint in force; a run that found
    none, its start and the obstacles that close the way in crimson.

    Args:
        result: a SimulationResult (normally one that stalled; any run's end can be drawn).
        families: how many of the largest family shares are drawn.
        radius: the zoom's half-width [ft]; default: the platform's size and the arrows fit.

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.patches import Rectangle

    from lbcs_drake.model.potentials import LbcsParameters
    from lbcs_drake.run import diagnosis

    x = result.state[-1]
    phase = int(result.phase[-1])
    route = route_view(result)
    params = LbcsParameters.from_scenario(result.scenario)
    if route is not None and route.found and phase == 1:  # the waypoint in force as e0 (E23)
        params = dataclasses.replace(params, pseudo_target=route.waypoints[route.current].copy())
    found = diagnosis.diagnose(x, params, phase)
    shares = diagnosis.family_gradients(x, params, phase, law=True)
    total = found.forces.position
    position = shares.gradients[:, 0:2]
    order = np.argsort(-np.linalg.norm(position, axis=1))[:max(families, 0)]

    named = [found.dominant, *(shares.names[k] for k in order)]
    labelled = labelled_obstacles(result, named=named + list(route.blocked_by if route else ()),
                                  apart=_label_box(params))
    fig, (ax_all, ax_zoom) = _pyplot().subplots(1, 2, figsize=(14, 6.8))
    _draw_top_view(ax_all, result, x, params, context=True, labelled=labelled)
    _draw_top_view(ax_zoom, result, x, params, context=False, labelled=labelled)
    if route is not None:
        for ax, legend in ((ax_all, True), (ax_zoom, False)):
            _draw_blocking_top(ax, params, route, legend)
            _draw_route(ax, route, three_d=False, legend=legend)
    ell = params.robot.axle_distance
    half = radius or 2.2 * ell
    largest = max(float(np.linalg.norm(total)), float(np.linalg.norm(position, axis=1).max()))
    scale = 0.8 * half / largest if largest > 0 else 1.0  # arrow length [ft] per unit of ∇L
    arrows = [("−∇_(x₀,y₀) L", total, "black", 3.0)]
    arrows += [(shares.names[k], position[k], _FAMILY_COLOURS[j % len(_FAMILY_COLOURS)], 1.8)
               for j, k in enumerate(order)]
    for label, g, colour, width in arrows:
        ax_zoom.quiver(x[0], x[1], -scale * g[0], -scale * g[1], angles="xy", scale_units="xy",
                       scale=1.0, color=colour, width=0.004 * width, zorder=5,
                       label=f"{label}: {np.linalg.norm(g):.3g}")
    ax_zoom.set_xlim(x[0] - half, x[0] + half)
    ax_zoom.set_ylim(x[1] - half, x[1] + half)
    eta = params.eta
    margin = 0.05 * max(eta[0], eta[1])
    ax_all.set_xlim(-eta[0] - margin, eta[0] + margin)
    ax_all.set_ylim(-eta[1] - margin, eta[1] + margin)
    ax_all.add_patch(Rectangle((x[0] - half, x[1] - half), 2 * half, 2 * half, fill=False,
                               edgecolor="grey", linestyle="--"))
    for ax, what in ((ax_all, "(a) the workspace"), (ax_zoom, "(b) at the robot")):
        ax.set_aspect("equal")
        ax.set_xlabel("z₁ [ft]")
        ax.set_ylabel("z₂ [ft]")
        ax.set_title(what)
        ax.grid(True, alpha=0.3)
    ax_all.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=3, fontsize="small")
    ax_zoom.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize="small",
                   title=f"−∇_(x₀,y₀) L and its largest shares ({scale:.2g} ft per unit)")
    kind = found.kind.replace("_", " ")
    fig.suptitle(
        f"{_title(result, 'stall')} at t = {result.time[-1]:.1f} s: {kind}; "
        f"|∇_(x₀,y₀) L| = {np.linalg.norm(total):.3g}; held by {found.dominant}"
    )
    return fig


# --- controllers side by side on one workspace (docs/comparison.md) ------------------------

#: Colours of the controllers of :func:`plot_controller_paths`, in the order given.
_CONTROLLER_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


def plot_controller_paths(results: dict, title: str = ""):
    """Runs of one workspace by different controllers, seen from above.

    The walls, obstacles, pseudo-target and target of the first run's scenario; for each run
    the platform-centre path (solid), the end-effector path (dashed, its xy projection), the
    platform where the run ended, and the outcome in the legend.

    Args:
        results: SimulationResults of one workspace, keyed by the controller's label.
        title: the figure's title.

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.patches import Polygon

    from lbcs_drake.model.potentials import LbcsParameters

    fig, ax = _pyplot().subplots(figsize=(8.5, 8.0))
    first = next(iter(results.values()))
    params = LbcsParameters.from_scenario(first.scenario)
    # the obstacles nearest to any run's path are named, when there are many
    distances = np.min([path_distances(first.scenario, np.asarray(r.state)[:, :2])
                        for r in results.values()], axis=0)
    labelled = _nearest_labels(first.scenario, distances, LABEL_LIMIT, apart=_label_box(params))
    _draw_top_view(ax, first, first.state[0], params, context=False, labelled=labelled)
    for k, (label, result) in enumerate(results.items()):
        colour = _CONTROLLER_COLOURS[k % len(_CONTROLLER_COLOURS)]
        summary = result.summary
        ended = f"{summary['outcome'].replace('_', ' ')} at t = {result.time[-1]:.1f} s"
        ax.plot(result.state[:, 0], result.state[:, 1], color=colour, linewidth=1.8,
                label=f"{label}: platform centre ({ended})")
        ax.plot(result.end_effector[:, 0], result.end_effector[:, 1], color=colour,
                linestyle="--", linewidth=1.0, label=f"{label}: end-effector (xy)")
        footprint = platform_corners(result.state[-1], params.robot)[[0, 1, 3, 2]]
        ax.add_patch(Polygon(footprint, closed=True, fill=False, edgecolor=colour,
                             linewidth=1.5))
    eta = params.eta
    margin = 0.05 * max(eta[0], eta[1])
    ax.set_xlim(-eta[0] - margin, eta[0] + margin)
    ax.set_ylim(-eta[1] - margin, eta[1] + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("z₁ [ft]")
    ax.set_ylabel("z₂ [ft]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncols=1, fontsize="small")
    ax.set_title(title or "controllers side by side")
    return fig
