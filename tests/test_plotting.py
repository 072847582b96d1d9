"""Tests of lbcs_drake.views.plotting on hand-made SimulationResults (no simulation)."""

import dataclasses
import struct

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba

from lbcs_drake.config import Rod, Sphere, load_scenario
from lbcs_drake.model.kinematics import RobotGeometry, end_effector_trajectory
from lbcs_drake.run.simulate import SimulationResult
from lbcs_drake.views import plotting

FIGURE_NAMES = ["trajectory", "controls", "angles", "lyapunov", "clearance"]
SWITCH_TIME = 80.0  # [s]


def make_result(n=2, obstacles=True, lyapunov=None, samples=101, duration=100.0):
    """A straight run of the platform from its start to e0, arm angles interpolated.

    θ0 goes 0 → 0.5 rad, θi goes from ±60° to 0; L decays over six decades unless given.
    """
    base = load_scenario()
    robot = dataclasses.replace(
        base.robot, link_lengths=[8.0 / n] * n
    )  # reach 8 ft: inside the box
    start_angles = [60.0 * (-1) ** i for i in range(n)]
    scenario = dataclasses.replace(
        base,
        robot=robot,
        start=dataclasses.replace(base.start, link_angles_deg=start_angles),
        spheres=[Sphere(center=[0.0, -6.0, 1.0], radius=2.0)] if obstacles else [],
        rods=[Rod(start=[0.0, 3.0, 0.0], end=[0.0, 3.0, 4.0], radius=2.0)] if obstacles else [],
    )
    t = np.linspace(0.0, duration, samples)
    s = t / duration
    p0, e0 = np.asarray(base.start.position), np.asarray(base.goal.pseudo_target)
    path = p0 + s[:, None] * (e0 - p0)
    theta_start = np.concatenate([[0.0], np.radians(start_angles)])
    theta_end = np.concatenate([[0.5], np.zeros(n)])
    theta = theta_start + s[:, None] * (theta_end - theta_start)
    omega = np.tile((theta_end - theta_start) / duration, (samples, 1))
    delta = e0 - p0
    heading = np.full(samples, np.arctan2(delta[1], delta[0]))
    speed = np.full(samples, np.linalg.norm(delta) / duration)
    state = np.column_stack([path, heading, speed, np.zeros(samples), theta, omega])
    control = np.column_stack([np.sin(t / 10.0 + k) for k in range(n + 3)])
    if lyapunov is None:
        lyapunov = 1e4 * np.exp(-t / 5.0) + 1e-2
    rate = np.gradient(lyapunov, t) if samples > 1 else np.zeros(samples)
    q_m = len(scenario.spheres) + len(scenario.rods)
    clearance = 3.0 + np.cos(t[:, None] / 20.0 + np.arange(q_m))
    return SimulationResult(
        scenario=scenario,
        scenario_name=f"synthetic_n{n}",
        time=t,
        state=state,
        control=control,
        lyapunov=lyapunov,
        lyapunov_rate=rate,
        dissipation=1.1 * rate,
        end_effector=end_effector_trajectory(state, RobotGeometry.from_config(robot)),
        clearance=clearance,
        phase=np.where(t < SWITCH_TIME, 1.0, 2.0),
        summary={"outcome": "converged", "switch_time": SWITCH_TIME},
    )


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def png_size(path):
    """(width, height) in pixels, from the PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def lines_of_colour(ax, colour):
    return [line for line in ax.get_lines() if to_rgba(line.get_color()) == to_rgba(colour)]


def style(line):
    return to_rgba(line.get_color()), line.get_linestyle()


@pytest.mark.parametrize("n", [2, 4])
def test_save_figures_writes_five_pngs(tmp_path, n):
    before = plt.get_fignums()
    paths = plotting.save_figures(make_result(n), tmp_path / "figures")
    assert [p.name for p in paths] == [f"{name}.png" for name in FIGURE_NAMES]
    for path in paths:
        assert path.stat().st_size > 10_000
        width, height = png_size(path)
        assert 600 <= width <= 1600 and 300 <= height <= 1400, (path.name, width, height)
    assert plt.get_fignums() == before  # every figure closed


@pytest.mark.parametrize("n", [2, 4])
def test_trajectory_draws_the_platform_and_end_effector_paths(n):
    result = make_result(n)
    ax = plotting.plot_trajectory(result).axes[0]
    (blue,) = lines_of_colour(ax, "blue")
    (red,) = lines_of_colour(ax, "red")
    x0, y0 = result.state[:, 0], result.state[:, 1]
    np.testing.assert_allclose(np.array(blue.get_data_3d()), [x0, y0, np.zeros_like(x0)])
    np.testing.assert_allclose(np.array(red.get_data_3d()).T, result.end_effector)
    ws = result.scenario.workspace
    np.testing.assert_allclose(ax.get_xlim(), [-ws.half_length, ws.half_length])
    np.testing.assert_allclose(ax.get_zlim(), [0.0, ws.height])
    assert "synthetic" in ax.get_title() and "converged" in ax.get_title()


def test_trajectory_limits_grow_to_hold_a_path_outside_the_workspace():
    result = make_result(2)
    result.end_effector[10] = [30.0, 0.0, 12.0]  # outside the 20 × 20 × 10 ft box
    result.end_effector[-1] = np.nan  # a failed run's last sample
    ax = plotting.plot_trajectory(result).axes[0]
    np.testing.assert_allclose(ax.get_xlim(), [-20.0, 30.0])
    np.testing.assert_allclose(ax.get_zlim(), [0.0, 12.0])
    np.testing.assert_allclose(ax.get_box_aspect() / ax.get_box_aspect()[0], [1.0, 0.8, 0.24])


def test_trajectory_draws_the_arm_at_evenly_spaced_instants():
    result = make_result(2)
    ax = plotting.plot_trajectory(result, instants=3).axes[0]
    arms = lines_of_colour(ax, plotting._ARM_COLOUR)
    assert len(arms) == 3
    a = result.scenario.robot.base_height
    for arm, k in zip(arms, [0, 50, 100]):  # t = 0, 50, 100 s
        xs, ys, zs = arm.get_data_3d()
        assert len(xs) == 3  # anchor and two link ends
        np.testing.assert_allclose([xs[0], ys[0], zs[0]], [*result.state[k, :2], a])
        np.testing.assert_allclose([xs[-1], ys[-1], zs[-1]], result.end_effector[k])


@pytest.mark.parametrize("n", [2, 4])
def test_controls_have_one_line_per_control_in_the_papers_colours(n):
    ax_a, ax_b = plotting.plot_controls(make_result(n)).axes
    lines = ax_a.get_lines() + ax_b.get_lines()
    assert len(lines) == n + 3
    assert [style(line) for line in ax_a.get_lines()] == [
        (to_rgba("black"), "-"),
        (to_rgba("red"), "-"),
    ]
    expected = [("black", "-"), ("blue", "-"), ("red", "-"), ("red", "--"), ("blue", "--")]
    assert [style(line) for line in ax_b.get_lines()] == [
        (to_rgba(c), ls) for c, ls in expected[: n + 1]
    ]
    np.testing.assert_allclose(ax_b.get_lines()[1].get_ydata(), make_result(n).control[:, 3])


def test_angles_plot_theta_in_radians_with_distinct_styles_up_to_eight_links():
    result = make_result(8)
    (ax,) = plotting.plot_angles(result).axes
    lines = ax.get_lines()
    assert len(lines) == 9
    assert len({style(line) for line in lines}) == 9
    assert "rad" in ax.get_ylabel()
    np.testing.assert_allclose(lines[3].get_ydata(), result.state[:, 8])  # θ3
    assert style(lines[3]) == (to_rgba("red"), "--")


@pytest.mark.parametrize(
    "lyapunov, scale",
    [
        (None, "log"),  # six decades
        (np.linspace(10.0, 1.0, 101), "linear"),
        (np.linspace(1e4, 0.0, 101), "linear"),  # reaches zero: no log scale
    ],
)
def test_lyapunov_scale_and_switch_marker(lyapunov, scale):
    result = make_result(2, lyapunov=lyapunov)
    ax_l, ax_rate = plotting.plot_lyapunov(result).axes
    assert ax_l.get_yscale() == scale
    np.testing.assert_allclose(ax_l.get_lines()[0].get_ydata(), result.lyapunov)
    for ax in (ax_l, ax_rate):
        verticals = [line for line in ax.get_lines() if np.ptp(line.get_xdata()) == 0]
        assert [line.get_xdata()[0] for line in verticals] == [SWITCH_TIME]
    dashed = [line for line in ax_rate.get_lines() if line.get_linestyle() == "--"]
    np.testing.assert_allclose(dashed[0].get_ydata(), result.dissipation)


def test_no_switch_marker_without_a_switch():
    result = make_result(2)
    result.summary["switch_time"] = None
    for fig in (plotting.plot_lyapunov(result), plotting.plot_clearance(result)):
        for ax in fig.axes:
            assert all(np.ptp(line.get_xdata()) > 0 for line in ax.get_lines())


def test_clearance_has_a_line_per_obstacle_and_a_zero_line():
    result = make_result(2)
    (ax,) = plotting.plot_clearance(result).axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels[:2] == ["sphere 1", "rod 1"]
    np.testing.assert_allclose(ax.get_lines()[1].get_ydata(), result.clearance[:, 1])
    assert any(np.all(np.asarray(line.get_ydata()) == 0.0) for line in ax.get_lines())


def test_zero_obstacles(tmp_path):
    result = make_result(4, obstacles=False)
    (ax,) = plotting.plot_clearance(result).axes
    assert "no obstacles" in [text.get_text() for text in ax.texts]
    assert len(plotting.save_figures(result, tmp_path)) == 5


def test_single_sample_and_no_instants(tmp_path):
    result = make_result(1, samples=1, duration=1.0)
    result.summary["switch_time"] = None
    assert len(plotting.save_figures(result, tmp_path)) == 5
    ax = plotting.plot_trajectory(result, instants=0).axes[0]
    assert not lines_of_colour(ax, plotting._ARM_COLOUR)


def test_line_style_follows_the_paper_then_stays_distinct():
    styles = [plotting.line_style(i) for i in range(20)]
    assert styles[:5] == [{"color": c, "linestyle": ls} for c, ls in plotting.PAPER_STYLES]
    assert len({(s["color"], s["linestyle"]) for s in styles}) == 20


# --- Figure 1, the ring trap and the mode comparison ---------------------------------------


def test_illustrative_lyapunov_matches_its_closed_form():
    f = plotting.IllustrativeLyapunov()
    x, y = 4.0, -1.0
    V = 0.5 * ((x - f.target[0]) ** 2 + (y - f.target[1]) ** 2)
    W = [0.5 * ((x - a) ** 2 + (y - b) ** 2 - r**2) for (a, b), r in zip(f.centres, f.radii)]
    expected = V * (1.0 + sum(al / w for al, w in zip(f.alphas, W)))
    np.testing.assert_allclose(f(x, y), expected, rtol=1e-12)
    assert f(*f.target) == 0.0
    assert np.isnan(f(*f.centres[1]))  # undefined inside a disc
    (a, b), r = f.centres[0], f.radii[0]
    near = f(a + r * 1.0001, b)
    assert near > 100 * f(a + 2 * r, b)  # the barrier at the disc's edge
    grid = f(*np.meshgrid(np.linspace(-5, 5, 41), np.linspace(-5, 5, 41)))
    assert np.nanmin(grid) >= 0.0


def test_lyapunov_illustration_has_a_surface_and_a_contour_plot():
    fig = plotting.plot_lyapunov_illustration(resolution=41)
    ax3, ax2 = fig.axes[:2]
    assert ax3.name == "3d" and ax3.collections  # the surface
    assert ax2.collections and len(ax2.patches) == 3  # contours and the three discs
    assert "V = ½((x − 1)² + (y − 1)²)" in plotting.IllustrativeLyapunov().describe()


def test_radial_lyapunov_has_the_ring_minimum_just_inside_the_disc():
    scenario = load_scenario(text="{two_step: exact}")
    c = scenario.goal.switch_distance
    s = np.array([-3.0, 0.5, 0.9, 0.99, 1.0, 1.5, 3.0]) * c
    exact = plotting.radial_lyapunov(scenario, s)
    free = plotting.radial_lyapunov(scenario, s, two_step="latched", phase=1)
    outside = np.abs(s) >= c
    np.testing.assert_allclose(exact[outside], free[outside], rtol=1e-12)
    assert np.all(exact[~outside] > free[~outside])  # h_c E² > 0 inside the disc
    ring_s, ring_L = plotting._ring_minimum(scenario, None, c)
    assert 0.9 * c < ring_s < c
    assert ring_L < exact[s == 0.9 * c][0] and ring_L < exact[s == 1.5 * c][0]
    # the closed form at the centre: L = ½ d² (1 + A) + ... with h_c = c⁴ there
    assert exact[1] > 0.5 * c**2


def test_plot_radial_lyapunov_marks_the_ring_and_the_stop():
    result = make_result(2)
    result.state[-1, :2] = np.asarray(result.scenario.goal.pseudo_target) + [0.0, 0.7]
    fig = plotting.plot_radial_lyapunov(result.scenario, result)
    for ax in fig.axes[:2]:
        labels = [line.get_label() for line in ax.get_lines()]
        assert any(label.startswith("ring: local min at d = 0.9") for label in labels)
        assert "exact run stopped, d = 0.700 ft" in labels


def test_lyapunov_rise_finds_the_largest_rise_and_ignores_the_latched_jump():
    result = make_result(2, lyapunov=np.concatenate([np.linspace(10, 1, 51), np.linspace(1, 4, 50)]))
    result.phase[:] = 1.0
    result.scenario = dataclasses.replace(result.scenario, two_step="gain_scheduled")
    rise, t_from, t_peak = plotting.lyapunov_rise(result)
    assert rise == pytest.approx(3.0) and t_from == pytest.approx(50.0)
    assert t_peak == pytest.approx(100.0)
    latched = make_result(2, lyapunov=np.concatenate([np.linspace(10, 1, 50), np.linspace(5, 0, 51)]))
    latched.phase = np.where(np.arange(101) < 50, 1.0, 2.0)
    latched.scenario = dataclasses.replace(latched.scenario, two_step="latched")
    assert plotting.lyapunov_rise(latched)[0] == 0.0


def test_mode_comparison_draws_each_mode_in_its_colour():
    results = {}
    for mode in ("exact", "gain_scheduled", "latched"):
        result = make_result(2)
        result.scenario = dataclasses.replace(result.scenario, two_step=mode)
        result.summary = {"outcome": "converged", "switch_time": SWITCH_TIME, "lyapunov_jump": 1.0}
        results[mode] = result
    ax_l, ax_d, _ = plotting.plot_mode_comparison(results).axes
    for mode, colour in plotting.MODE_COLOURS.items():
        (line,) = [ln for ln in ax_d.get_lines() if ln.get_label() == mode]
        assert to_rgba(line.get_color()) == to_rgba(colour)
        e0 = np.asarray(results[mode].scenario.goal.pseudo_target)
        np.testing.assert_allclose(line.get_ydata(),
                                   np.linalg.norm(results[mode].state[:, :2] - e0, axis=1))
    assert any("L jumps by +1" in line.get_label() for line in ax_l.get_lines())


def test_save_figure_writes_and_closes(tmp_path):
    before = plt.get_fignums()
    path = plotting.save_figure(plotting.plot_angles(make_result(2)), tmp_path / "a" / "x.png", 80)
    assert path.exists() and png_size(path)[0] > 300
    assert plt.get_fignums() == before


@pytest.mark.parametrize("n", [2, 3])
def test_stall_view_draws_the_gradient_and_its_largest_shares(n):
    """At the run's end: −∇_(x0,y0) L and the largest family shares as arrows from the
    platform centre, in the legend by name and magnitude, largest first; one circle per
    sphere and the platform's four corners."""
    from matplotlib.patches import Circle, Polygon
    from matplotlib.quiver import Quiver

    from lbcs_drake.model import potentials
    from lbcs_drake.run import diagnosis

    result = make_result(n)
    params = potentials.LbcsParameters.from_scenario(result.scenario)
    result.state[-1, 0:2] += [0.0, 4.0]  # off the pseudo-target: a gradient worth drawing
    result.state[-1, 5 : 6 + n] = params.theta_initial  # the end of make_result is on S = 0
    fig = plotting.plot_stall(result, families=3)
    _, zoom = fig.axes[:2]
    x = result.state[-1]
    ev = potentials.evaluate(x, params, int(result.phase[-1]))
    arrows = [c for c in zoom.collections if isinstance(c, Quiver)]
    assert len(arrows) == 4
    for arrow in arrows:
        np.testing.assert_allclose(arrow.get_offsets()[0], x[:2])
    # the first arrow is −∇_(x0,y0) L (the analytic gradient), drawn on the arrows' scale
    lengths = np.hypot([a.U[0] for a in arrows], [a.V[0] for a in arrows])
    scale = lengths[0] / np.linalg.norm(ev.gradient[:2])
    np.testing.assert_allclose([arrows[0].U[0], arrows[0].V[0]], -scale * ev.gradient[:2],
                               rtol=1e-9)
    labels = [text.get_text() for text in zoom.get_legend().get_texts()]
    shares = diagnosis.family_gradients(x, params, int(result.phase[-1]))
    norms = {name: np.linalg.norm(shares[name][:2]) for name in shares.names}
    largest = sorted(norms, key=norms.get, reverse=True)[:3]
    assert labels[0].startswith("−∇_(x₀,y₀) L: ")
    assert [label.split(":")[0] for label in labels[1:]] == largest
    np.testing.assert_allclose(lengths[1:], scale * np.array([norms[k] for k in largest]),
                               rtol=1e-9)
    circles = [p for p in zoom.patches if isinstance(p, Circle)]
    assert len(circles) == len(result.scenario.spheres) + 1  # and the switch disc
    platform = [p for p in zoom.patches if isinstance(p, Polygon)
                and len(p.get_xy()) == 5]  # four corners, closed
    assert len(platform) == 1


def test_controller_paths_draw_each_run_in_its_own_colour():
    """One workspace, two runs: each run's platform path and end-effector path are the run's
    own data, in one colour per run, the outcome in the legend, the platform drawn where each
    run ended."""
    from matplotlib.patches import Polygon

    from lbcs_drake.model.kinematics import platform_corners

    first, second = make_result(2), make_result(2)
    second.state[:, 1] += 1.5  # another path
    first.summary = {"outcome": "converged"}
    second.summary = {"outcome": "stalled"}
    fig = plotting.plot_controller_paths({"LbCS": first, "CBF-QP": second}, title="field 7")
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.get_lines()}
    for label, result, outcome in (("LbCS", first, "converged"), ("CBF-QP", second, "stalled")):
        (path,) = [ln for name, ln in lines.items()
                   if name.startswith(f"{label}: platform") and outcome in name]
        np.testing.assert_allclose(path.get_xydata(), result.state[:, :2])
        (effector,) = [ln for name, ln in lines.items() if name == f"{label}: end-effector (xy)"]
        np.testing.assert_allclose(effector.get_xydata(), result.end_effector[:, :2])
        assert to_rgba(effector.get_color()) == to_rgba(path.get_color())
        assert effector.get_linestyle() == "--"
    assert to_rgba(lines[next(k for k in lines if k.startswith("LbCS: platform"))].get_color()) != \
        to_rgba(lines[next(k for k in lines if k.startswith("CBF-QP: platform"))].get_color())
    robot = RobotGeometry.from_config(first.scenario.robot)
    outlines = [p.get_xy()[:4] for p in ax.patches if isinstance(p, Polygon) and not p.get_fill()]
    for result in (first, second):
        end = platform_corners(result.state[-1], robot)[[0, 1, 3, 2]]
        assert any(np.allclose(o, end) for o in outlines)
    assert ax.get_title() == "field 7"
    plt.close(fig)


def test_log_axes_are_labelled_with_plain_text_powers_of_ten():
    from lbcs_drake.views.plotting import _power_of_ten

    assert [_power_of_ten(v) for v in (1e-3, 1.0, 100.0, 1e12)] == ["10⁻³", "10⁰", "10²", "10¹²"]
    assert _power_of_ten(3.0) == "3" and _power_of_ten(0.0) == ""


def test_figures_drawn_by_forked_processes_are_the_ones_drawn_here(tmp_path):
    if not plotting.FigureWorker.available():
        pytest.skip("processes cannot be forked here")
    result = make_result(3)
    here = plotting.save_figures(result, tmp_path / "here")
    worker = plotting.FigureWorker(processes=2)  # started first, as the command line does
    with plotting.drawing_figures(result, tmp_path / "forked", worker=worker) as forked:
        pass
    assert [p.name for p in forked] == [p.name for p in here]
    for a, b in zip(here, forked):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert not worker._process.is_alive()  # wait() stopped it


def test_what_a_failed_worker_did_not_draw_is_drawn_here(tmp_path):
    if not plotting.FigureWorker.available():
        pytest.skip("processes cannot be forked here")
    result = make_result(2)
    worker = plotting.FigureWorker(processes=2)
    worker._process.kill()  # dies before it draws anything
    worker._process.join()
    with plotting.drawing_figures(result, tmp_path, worker=worker) as paths:
        pass
    assert [p.name for p in paths] == [f"{name}.png" for name in FIGURE_NAMES]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_a_failing_body_stops_the_worker_and_raises(tmp_path):
    if not plotting.FigureWorker.available():
        pytest.skip("processes cannot be forked here")
    worker = plotting.FigureWorker(processes=2)
    with (pytest.raises(RuntimeError, match="the replay failed"),
          plotting.drawing_figures(make_result(2), tmp_path / "out", worker=worker)):
        raise RuntimeError("the replay failed")
    assert not worker._process.is_alive()
