"""The route (ERRATA E23) where a person looks: trajectory.png, stall.png and replay.html.

Short runs of scenario 1: with a planned route, with none, and one whose goal no route reaches
(a rod across the whole floor: ``unreachable`` at t = 0). The route drawn is compared with the
route planned here by :func:`lbcs_drake.model.route.plan_route`, not with the summary alone.
"""

from __future__ import annotations

import base64
import copy
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.patches import Polygon

from lbcs_drake import config
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.route import plan_route
from lbcs_drake.run.simulate import simulate
from lbcs_drake.views import plotting
from lbcs_drake.views import replay as replays

SHORT = "simulation: {duration: 15.0}"
#: A rod lying across the floor from wall to wall, at x = 0: no way from start to e0.
WALL_ROD = "rods: [{start: [0.0, -25.0, 0.0], end: [0.0, 25.0, 0.0], radius: 1.0}]"


def _run(text: str):
    return simulate(config.load_scenario(name="scenario1", text=text), "scenario1")


@pytest.fixture(scope="module")
def routed():
    return _run(f"{{route: {{mode: plan}}, {SHORT}}}")


@pytest.fixture(scope="module")
def plain():
    return _run(f"{{{SHORT}}}")


@pytest.fixture(scope="module")
def unreachable():
    return _run(f"{{route: {{mode: plan}}, {WALL_ROD}}}")


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def _planned(result) -> np.ndarray:
    """(K + 1, 2) the route from the start planned here: start, then the waypoints."""
    params = LbcsParameters.from_scenario(result.scenario)
    start = np.asarray(result.scenario.start.position, dtype=float)
    way = plan_route(params, start, params.pseudo_target)
    assert way.found
    return np.vstack([start, way.waypoints])


def _xy(line) -> np.ndarray:
    """(P, 2) a Line2D's or a Line3D's xy data; for a Line3D, z must be the floor."""
    if hasattr(line, "get_data_3d"):
        x, y, z = (np.asarray(v, dtype=float) for v in line.get_data_3d())
        np.testing.assert_allclose(z, 0.0)
        return np.c_[x, y]
    return np.asarray(line.get_xydata(), dtype=float)


def _lines_through(ax, points) -> list:
    """The lines in the route's colour whose data are the (P, 2) points."""
    points = np.asarray(points, dtype=float)
    return [line for line in ax.get_lines()
            if to_rgba(line.get_color()) == to_rgba(plotting._ROUTE_COLOUR)
            and len(line.get_xdata()) == len(points) and np.allclose(_xy(line), points)]


def _route_artists(fig) -> list:
    """Every line or patch in the route's or the closing obstacles' colours."""
    colours = {to_rgba(plotting._ROUTE_COLOUR), to_rgba(plotting._BLOCKING_COLOUR)}
    found = []
    for ax in fig.axes:
        found += [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) in colours]
        found += [p for p in ax.patches
                  if to_rgba(p.get_edgecolor())[:3] in {c[:3] for c in colours}]
    return found


def _legend_texts(ax) -> list[str]:
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


# --- the figures ---------------------------------------------------------------------------


def test_the_route_runs_from_the_start_through_the_planned_waypoints(routed):
    expected = _planned(routed)
    np.testing.assert_allclose(routed.summary["route"]["waypoints"], expected[1:], atol=1e-9)
    view = plotting.route_view(routed)
    np.testing.assert_allclose(view.polyline, expected, atol=1e-9)
    assert view.first_plan is None  # not replanned
    reached = [r["waypoint"] for r in routed.summary["route_log"] if r["kind"] == "waypoint"]
    assert view.current == (reached[-1] if reached else 0)


@pytest.mark.parametrize("figure", ["trajectory", "stall"])
def test_a_routed_figure_draws_the_route_dashed_with_its_waypoints(routed, figure):
    fig = plotting.plot_trajectory(routed) if figure == "trajectory" else \
        plotting.plot_stall(routed)
    ax = fig.axes[0]
    expected = _planned(routed)
    (line,) = _lines_through(ax, expected)
    assert line.get_linestyle() == "--" and line.get_marker() == "o"
    assert to_rgba(line.get_color()) != to_rgba("blue")  # not the platform's path
    assert line.get_label().startswith(f"route ({len(expected) - 1} waypoints")
    assert line.get_label() in _legend_texts(ax)
    view = plotting.route_view(routed)
    (ringed,) = _lines_through(ax, expected[1:][[view.current]])
    assert ringed.get_markerfacecolor() == "none"
    assert f"({view.current + 1} of {len(expected) - 1})" in ringed.get_label()
    if view.current > 0:
        assert _lines_through(ax, expected[1 : 1 + view.current])  # the waypoints reached


def test_the_stall_zoom_draws_the_route_without_legend_entries(routed):
    _, zoom = plotting.plot_stall(routed).axes[:2]
    (line,) = _lines_through(zoom, _planned(routed))
    assert line.get_label() == "_nolegend_"
    assert not any("route" in text for text in _legend_texts(zoom))


@pytest.mark.parametrize("figure", ["trajectory", "stall"])
def test_a_run_without_a_route_draws_none(plain, figure):
    assert plain.summary["route"] is None and plain.summary["route_log"] == []
    assert plotting.route_view(plain) is None
    fig = plotting.plot_trajectory(plain) if figure == "trajectory" else \
        plotting.plot_stall(plain)
    assert _route_artists(fig) == []
    for ax in fig.axes:
        assert not any("route" in text or "closing" in text for text in _legend_texts(ax))


def test_a_replanned_route_draws_the_first_plan_faint(routed):
    """A replan at t = 5 s (written into a copy of the summary): the route in force starts
    where the platform stood then; the first plan from the start is drawn faint."""
    result = copy.copy(routed)
    first = _planned(routed)
    t = 5.0
    here = np.array([np.interp(t, routed.time, routed.state[:, i]) for i in (0, 1)])
    e0 = np.asarray(routed.scenario.goal.pseudo_target, dtype=float)
    new = np.array([0.5 * (here + e0), e0])
    result.summary = {
        **routed.summary,
        "route": {**routed.summary["route"], "waypoints": new.tolist(),
                  "planned_waypoints": first[1:].tolist()},
        "route_log": [
            {"time": 2.0, "kind": "waypoint", "waypoint": 1},
            {"time": t, "kind": "replan", "waypoint": 0},
            {"time": 9.0, "kind": "waypoint", "waypoint": 1},
        ],
    }
    for fig in (plotting.plot_trajectory(result), plotting.plot_stall(result)):
        ax = fig.axes[0]
        (faint,) = _lines_through(ax, first)
        assert faint.get_alpha() < 0.5 and faint.get_linestyle() == ":"
        assert "first plan" in faint.get_label()
        (line,) = _lines_through(ax, np.vstack([here, new]))
        assert line.get_linestyle() == "--"
        (reached,) = _lines_through(ax, new[:1])  # waypoint 0 of the new plan, reached
        assert reached.get_linestyle() == "None"
        (ringed,) = _lines_through(ax, new[1:])  # waypoint 1, in force at the end
        assert ringed.get_markerfacecolor() == "none"


def test_an_unreachable_run_draws_the_start_and_the_obstacles_closing_the_way(unreachable):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    route = unreachable.summary["route"]
    assert unreachable.summary["outcome"] == "unreachable" and not route["found"]
    assert "rod 1" in route["blocked_by"]
    start = np.asarray(unreachable.scenario.start.position, dtype=float)
    rod = unreachable.scenario.rods[0]

    ax = plotting.plot_trajectory(unreachable).axes[0]
    (marker,) = _lines_through(ax, start[None])
    assert "no route" in marker.get_label()
    # the rod: its axis line in crimson, its surface crimson under the shading (no grey)
    (axis,) = [ln for ln in ax.get_lines() if len(ln.get_data_3d()[0]) == 2
               and np.allclose(np.array(ln.get_data_3d()).T, [rod.start, rod.end])]
    assert to_rgba(axis.get_color()) == to_rgba(plotting._BLOCKING_COLOUR)
    (surface,) = [c for c in ax.collections if isinstance(c, Poly3DCollection)]
    r, g, b = np.mean(surface.get_facecolor()[:, :3], axis=0)
    assert r > 2.0 * g and r > 2.0 * b
    assert any(text.startswith("closing the way: ") and "rod 1" in text
               for text in _legend_texts(ax))

    ax_all = plotting.plot_stall(unreachable).axes[0]
    (marker,) = _lines_through(ax_all, start[None])
    # the rod's footprint, where the platform cannot pass: a crimson stadium round it
    crimson = [p for p in ax_all.patches if isinstance(p, Polygon)
               and to_rgba(p.get_facecolor())[:3] == to_rgba(plotting._BLOCKING_COLOUR)[:3]]
    (stadium,) = crimson
    outline = stadium.get_xy()
    a, b = np.asarray(rod.start)[:2], np.asarray(rod.end)[:2]
    s = np.clip((outline - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    distance = np.linalg.norm(outline - (a + s[:, None] * (b - a)), axis=1)
    np.testing.assert_allclose(distance, rod.radius, atol=1e-9)
    assert any("rod 1" in text for text in _legend_texts(ax_all))


def test_closing_names_are_listed_briefly():
    assert plotting._listing(["the walls", "rod 1"]) == "the walls, rod 1"
    many = [f"rod {k}" for k in range(1, 11)]
    assert plotting._listing(many) == "rod 1, rod 2, rod 3, rod 4 and 6 more"
    view = plotting.RouteView(start=np.zeros(2), waypoints=np.zeros((0, 2)), current=0,
                              first_start=np.zeros(2), first_plan=None, reason="",
                              blocked_by=("the walls", "sphere 2", "rod 3", "rod x"))
    assert plotting._blocking(view) == ({1}, {2}, True)
    assert plotting._blocking(None) == (set(), set(), False)


# --- the replay ----------------------------------------------------------------------------


def _commands(path) -> list[bytes]:
    html = path.read_text()
    return [base64.b64decode(b) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)]


def _vertices(points_xy) -> bytes:
    """The bytes of a line's vertex data in a command: float32 (x, y, z) after one another,
    at the route's height."""
    points = np.c_[np.asarray(points_xy, dtype=float), np.full(len(points_xy), 0.05)]
    return points.astype(np.float32).tobytes()


def test_the_replay_draws_the_route_and_its_waypoints(routed, tmp_path):
    commands = _commands(replays.save_replay(routed, tmp_path / "replay.html"))
    expected = _planned(routed)
    (line,) = [c for c in commands if b"/lbcs/route/line" in c]
    assert _vertices(expected) in line
    everything = b"".join(commands)
    for k in range(len(expected) - 1):
        assert f"/lbcs/route/waypoints/{k}".encode() in everything, k
    assert f"/lbcs/route/waypoints/{len(expected) - 1}".encode() not in everything
    assert b"/lbcs/route/blocking" not in everything


def test_the_replay_of_a_run_without_a_route_has_none(plain, tmp_path):
    commands = b"".join(_commands(replays.save_replay(plain, tmp_path / "replay.html")))
    assert b"/lbcs/paths/platform_centre" in commands
    assert b"/lbcs/route" not in commands


def test_the_replay_of_an_unreachable_run_marks_what_closes_the_way(unreachable, tmp_path):
    commands = b"".join(_commands(replays.save_replay(unreachable, tmp_path / "replay.html")))
    assert b"/lbcs/route/start" in commands and b"/lbcs/route/blocking/rod1" in commands
    assert b"/lbcs/route/line" not in commands
