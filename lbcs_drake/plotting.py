"""The paper's figures (Figures 3-13, sections 7.1-7.3) from a :class:`SimulationResult`.

- :func:`plot_trajectory`: the 3D trajectory (Figures 3, 7, 11): platform-centre path in blue,
  end-effector path in red, obstacles in grey, the robot at a few instants;
- :func:`plot_controls`: (a) ρ1 black, ρ2 red; (b) σ0 black, σ1 blue, σ2 red (Figures 4, 8);
- :func:`plot_angles`: θ0 black, θ1 blue, θ2 red, θ3 dashed red, θ4 dashed blue [rad]
  (Figures 5, 9, 12);
- :func:`plot_lyapunov`: L and dL/dt, with the dissipation overlaid (Figures 6, 10, 13);
- :func:`plot_clearance`: the clearance of every obstacle (not in the paper);
- :func:`save_figures`: all of them as PNG files.

matplotlib is imported inside the functions, so importing this module is cheap; the Agg
backend is selected unless a backend has been chosen already.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lbcs_drake.kinematics import RobotGeometry, joint_positions, platform_corners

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


def _surface(ax, points, box) -> None:
    """A grey translucent surface through an (P, A, 3) grid of points, clipped to the box."""
    x, y, z = np.moveaxis(np.clip(points, box[0], box[1]), -1, 0)
    ax.plot_surface(x, y, z, color=_OBSTACLE_COLOUR, alpha=0.35, linewidth=0, shade=True)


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


def plot_trajectory(result, instants: int = 5):
    """The trajectory in 3D (Figures 3, 7, 11).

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
    for sphere in scenario.spheres:
        _surface(ax, _sphere_points(sphere.center, sphere.radius), box)
    for rod in scenario.rods:
        _surface(ax, _capsule_points(rod.start, rod.end, rod.radius), box)
        ax.plot(*np.c_[rod.start, rod.end], color=_OBSTACLE_COLOUR, linewidth=1.5)  # thin rods
    x0, y0 = result.state[:, 0], result.state[:, 1]
    ax.plot(x0, y0, np.zeros_like(x0), color="blue", linewidth=1.5, label="platform centre")
    ax.plot(*result.end_effector.T, color="red", linewidth=1.5, label="end-effector")
    _draw_robot(ax, result, instants)
    _draw_goal(ax, scenario.goal)
    ax.set(xlim=box[:, 0], ylim=box[:, 1], zlim=box[:, 2])
    ax.set_box_aspect(np.ptp(box, axis=0))
    ax.set_xlabel("z₁ [ft]")
    ax.set_ylabel("z₂ [ft]")
    ax.set_zlabel("z₃ [ft]")
    ax.set_title(_title(result, "trajectory"))
    handles, _ = ax.get_legend_handles_labels()
    if scenario.spheres or scenario.rods:
        handles.append(Patch(color=_OBSTACLE_COLOUR, alpha=0.35, label="obstacles"))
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

    L is on a log scale when it spans more than three decades.

    Returns:
        The matplotlib Figure.
    """
    fig, (ax_l, ax_rate) = _stacked(
        result, "Lyapunov function", ["(a) L(x) [-]", "(b) dL/dt [1/s]"]
    )
    t = result.time
    ax_l.plot(t, result.lyapunov, color="black", label="L")
    if _spans_decades(result.lyapunov):
        ax_l.set_yscale("log")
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


def save_figures(result, output_dir, dpi: int = 120) -> list[Path]:
    """Draws every figure of :data:`FIGURES` and writes it as ``<name>.png``.

    Args:
        result: a SimulationResult.
        output_dir: the directory to write into (created if missing).
        dpi: resolution of the PNG files [dots per inch].

    Returns:
        The paths written, in the order of :data:`FIGURES`.
    """
    plt = _pyplot()
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, plot in FIGURES.items():
        fig = plot(result)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths
