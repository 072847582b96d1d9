"""The team's figures (views.team) and a team scenario on the command line (cli simulate)."""

from __future__ import annotations

import dataclasses
import io
import json
import struct

import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.patches import Circle, Polygon

from lbcs_drake import cli, config
from lbcs_drake.model.kinematics import RobotGeometry
from lbcs_drake.run.team import simulate_team
from lbcs_drake.views import team as views

TEAMS = config.DEFAULT_SCENARIO_FILE.parent / "teams.yaml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def swap():
    """The first 3 s of ``swap``: the two robots on their lanes, not yet in the gap."""
    scenario = config.load_scenario(TEAMS, "swap")
    scenario = dataclasses.replace(
        scenario, simulation=dataclasses.replace(scenario.simulation, duration=3.0))
    return simulate_team(scenario, "swap", crosscheck=False)


def _png_size(path) -> tuple[int, int]:
    """(width, height) of a PNG file from its IHDR chunk [pixels]."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR", path
    return struct.unpack(">II", data[16:24])


def _lines(ax, label: str):
    return [line for line in ax.get_lines() if line.get_label() == label]


def _same_colour(a, b) -> bool:
    return to_rgba(a) == to_rgba(b)


# ---- the figures ----


def test_save_team_figures_writes_three_pngs(swap, tmp_path):
    paths = views.save_team_figures(swap, tmp_path / "figures")
    assert [p.name for p in paths] == ["team_paths.png", "team_clearance.png",
                                       "team_lyapunov.png"]
    for path in paths:
        width, height = _png_size(path)
        assert 500 < width < 3000 and 300 < height < 3000, (path.name, width, height)


def test_team_paths_are_the_platform_centres_in_each_robots_colour(swap):
    fig = views.team_paths_figure(swap)
    (ax,) = fig.axes
    singles = config.robot_scenarios(swap.scenario)
    assert len(singles) == swap.robot_count == 2
    for k, single in enumerate(singles):
        (path,) = _lines(ax, f"robot {k}")
        np.testing.assert_array_equal(path.get_xydata(), swap.states[k][:, :2])
        assert _same_colour(path.get_color(), views.robot_colour(k))
        ours = [line for line in ax.get_lines() if _same_colour(line.get_color(), path.get_color())]
        # the start and the pseudo-target as the scenario gives them, not as the run logged
        (start,) = [line for line in ours if line.get_marker() == "o"]
        np.testing.assert_allclose(start.get_xydata()[0], single.start.position, atol=1e-9)
        (target,) = [line for line in ours if line.get_marker() == "x"]
        np.testing.assert_allclose(target.get_xydata()[0], single.goal.pseudo_target)
        # the outline at the start: a rectangle of the safety box's size around the start
        robot = RobotGeometry.from_config(single.robot)
        outlines = [p for p in ax.patches if isinstance(p, Polygon)
                    and _same_colour(p.get_edgecolor(), views.robot_colour(k))]
        assert len(outlines) == 2
        corners = outlines[0].get_xy()[:4]
        np.testing.assert_allclose(corners.mean(axis=0), single.start.position, atol=1e-9)
        sides = np.linalg.norm(np.diff(corners[[0, 1, 2]], axis=0), axis=1)
        np.testing.assert_allclose(sorted(sides), sorted([2 * robot.half_width,
                                                          2 * robot.half_length]))
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[:2] == ["robot 0", "robot 1"]
    circles = sorted((tuple(c.center), c.radius) for c in ax.patches if isinstance(c, Circle))
    assert circles == [((0.0, -10.0), 2.0), ((0.0, 10.0), 2.0)]  # swap's two spheres
    fig.clf()


def test_team_clearance_draws_each_pair_and_each_robots_nearest_obstacle(swap):
    fig = views.team_clearance_figure(swap)
    (ax,) = fig.axes
    (pair,) = _lines(ax, "robots 0–1")
    np.testing.assert_array_equal(pair.get_xdata(), swap.time)
    np.testing.assert_array_equal(pair.get_ydata(), swap.pair_clearance[:, 0])
    for k in range(swap.robot_count):
        (nearest,) = _lines(ax, f"robot {k}: nearest obstacle")
        assert _same_colour(nearest.get_color(), views.robot_colour(k))
        assert nearest.get_linewidth() < pair.get_linewidth()
        # the nearer of swap's two spheres, whichever column it is
        np.testing.assert_array_equal(nearest.get_ydata(),
                                      np.minimum(*swap.clearances[k].T))
    assert any(np.all(np.asarray(line.get_ydata()) == 0.0) for line in ax.get_lines())
    fig.clf()


def test_team_lyapunov_overlays_the_rate_and_the_dissipation(swap):
    fig = views.team_lyapunov_figure(swap)
    ax_l, ax_rate = fig.axes[:2]
    (L,) = _lines(ax_l, "L_team")
    np.testing.assert_array_equal(L.get_ydata(), swap.lyapunov)
    (rate,) = _lines(ax_rate, "dL_team/dt")
    (dissipation,) = _lines(ax_rate, "dissipation")
    np.testing.assert_array_equal(rate.get_ydata(), swap.lyapunov_rate)
    np.testing.assert_array_equal(dissipation.get_ydata(), swap.dissipation)
    # the identity the figure shows: along a run of the law, dL/dt is the dissipation
    scale = np.abs(swap.dissipation).max()
    np.testing.assert_allclose(swap.lyapunov_rate, swap.dissipation, atol=1e-6 * scale)
    assert ax_l.get_yscale() == "linear"  # 3 s: L_team falls by less than a decade
    fig.clf()


@pytest.mark.parametrize("values, scale", [
    (np.geomspace(1e3, 1e-2, 31), "log"),
    (np.linspace(1e3, -1.0, 31), "linear"),
])
def test_team_lyapunov_is_on_a_log_scale_only_when_positive_over_decades(swap, values, scale):
    fig = views.team_lyapunov_figure(dataclasses.replace(swap, lyapunov=values))
    assert fig.axes[0].get_yscale() == scale
    fig.clf()


def test_robot_colours_are_distinct_and_not_the_obstacles():
    colours = [to_rgba(views.robot_colour(k)) for k in range(len(views.ROBOT_COLOURS))]
    assert len(set(colours)) == len(colours)
    assert to_rgba("grey") not in colours and to_rgba("tab:gray") not in colours
    assert views.robot_colour(len(colours) + 1) == views.robot_colour(1)


# ---- the command line ----


def _simulate(capsys, *argv):
    code = cli.main(["simulate", "--scenario_file", str(TEAMS), "--scenario_name", "swap",
                     *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_runs_a_team_scenario_and_writes_its_folder(tmp_path, capsys):
    out_dir = tmp_path / "out"
    code, out, err = _simulate(capsys, "--output_dir", out_dir,
                               "--scenario_text", "{simulation: {duration: 3.0}}")
    assert code == 0, err
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["robots"] == 2 and summary["outcome"] == "time_limit"
    assert summary["final_time"] == pytest.approx(3.0)
    assert "distance_crosscheck_ok" in summary  # --crosscheck closest, the default
    assert len(np.load(out_dir / "trajectory.npz")["state_1"]) == 31  # 0 to 3 s every 0.1 s
    for name in views.TEAM_FIGURES:
        assert _png_size(out_dir / f"{name}.png")[0] > 500
    assert (out_dir / "replay.html").stat().st_size > 100_000  # Meshcat's page and frames
    assert out.startswith("swap (2 robots, 0 converged): time_limit — time limit 3 s reached")


def test_simulate_maps_the_team_options(tmp_path, capsys):
    out_dir = tmp_path / "out"
    code, out, err = _simulate(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay",
                               "--crosscheck", "off", "--max_wall_time", "1e-9")
    assert code == 0 and err == "" and ": wall_time_limit — wall-time limit" in out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["outcome"] == "wall_time_limit" and summary["final_time"] < 1.0
    assert "distance_crosscheck_ok" not in summary
    assert sorted(p.name for p in out_dir.iterdir()) == ["scenario.yaml", "summary.json",
                                                         "trajectory.npz"]
    # the folder exists now: refused without --overwrite, as for one robot
    code, _, err = _simulate(capsys, "--output_dir", out_dir, "--no_figures")
    assert code == 2 and "exists; pass --overwrite" in err


@pytest.mark.parametrize("option, message", [
    (["--crosscheck", "full"], "--crosscheck full: a team's distances are compared"),
])
def test_what_a_team_run_cannot_do_yet_is_refused_in_one_line(tmp_path, capsys, option,
                                                              message):
    code, out, err = _simulate(capsys, "--output_dir", tmp_path / "out", *option)
    assert code == 2 and out == ""
    (line,) = err.strip().splitlines()
    assert line.startswith(f"lbcs-drake: error: {message}"), line
    assert not (tmp_path / "out").exists()


def test_simulate_shows_a_team_live_in_meshcat(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO())  # not a terminal: no wait at the end
    code, out, err = _simulate(capsys, "--output_dir", tmp_path / "out", "--meshcat",
                               "--no_figures", "--no_replay", "--crosscheck", "off",
                               "--scenario_text", "{simulation: {duration: 0.5}}")
    assert code == 0, err
    assert out.startswith("Meshcat: http://localhost:")


# ---- the replay ----


def test_the_team_replay_shows_every_robot(swap):
    """Each robot's bodies in Meshcat under its own source (the frames of two robots would
    otherwise share one path, and one robot would hide the other), and its path drawn."""
    from lbcs_drake.systems.visualization import OVERLAY_PREFIX, VISUALIZER_PREFIX, start_meshcat
    from lbcs_drake.views import replay

    meshcat = start_meshcat()
    replay.record_team_replay(swap, meshcat)
    for k in range(len(swap.states)):
        for body in ("platform", "base", "link1", "link2"):
            assert meshcat.HasPath(f"{VISUALIZER_PREFIX}/robot_{k}/{body}"), (k, body)
        assert meshcat.HasPath(f"{OVERLAY_PREFIX}/paths/platform_centre_{k}")
    assert not meshcat.HasPath(f"{VISUALIZER_PREFIX}/platform")
