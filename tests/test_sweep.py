"""lbcs_drake.studies.sweep and lbcs_drake.studies.fields: planning, the pools, resume, the fields."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lbcs_drake import cli, config
from lbcs_drake.studies import fields as random_workspace
from lbcs_drake.studies import sweep
from lbcs_drake.studies.sweep import TIMING_FIELDS, read_rows

SHORT = "{simulation: {duration: 3.0}}"
GRID = ["gains.convergence=10,15", "two_step=exact,latched"]


def _without_timings(rows):
    return {r["run_id"]: {k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rows}


# ---- planning -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, key, values",
    [
        ("gains.convergence=10,12.5,15", "gains.convergence", [10, 12.5, 15]),
        ("two_step=exact,latched", "two_step", ["exact", "latched"]),
        ("start.position=[-15, 10],[-10,5]", "start.position", [[-15, 10], [-10, 5]]),
        (
            "simulation.simulator_config.accuracy=1.0e-4",
            "simulation.simulator_config.accuracy",
            [1e-4],
        ),
    ],
)
def test_parse_grid(spec, key, values):
    assert sweep.parse_grid(spec) == (key, values)


@pytest.mark.parametrize(
    "spec, match",
    [
        ("gains.convergence", "expected KEY=V1"),
        ("=1,2", "expected KEY=V1"),
        ("spheres[0].radius=1,2", "dotted field names"),
        ("gains.convergence=1,,2", "empty value"),
    ],
)
def test_parse_grid_rejects(spec, match):
    with pytest.raises(sweep.SweepError, match=match):
        sweep.parse_grid(spec)


def test_plan_is_the_cartesian_product_merged_over_the_text():
    plan = sweep.plan_sweep(None, "scenario1", SHORT, GRID)
    assert [tuple(r.parameters.values()) for r in plan.runs] == [
        (10, "exact"),
        (10, "latched"),
        (15, "exact"),
        (15, "latched"),
    ]
    assert len({r.run_id for r in plan.runs}) == 4
    # Each run's text loads, on its own, to the scenario its id names.
    for run in plan.runs:
        scenario = config.load_scenario(None, "scenario1", run.scenario_text)
        assert scenario.simulation.duration == 3.0
        assert scenario.gains.convergence == run.parameters["gains.convergence"]
        assert scenario.two_step == run.parameters["two_step"]
        assert sweep.run_id("scenario1", scenario) == run.run_id


def test_unknown_key_is_one_line_before_any_run(tmp_path, capsys):
    out = tmp_path / "sweep"
    code = cli.main(["sweep", "--grid", "gains.convergenc=1,2", "--output_dir", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "gains.convergenc: unknown key" in err
    assert not out.exists()


def test_existing_results_need_resume_or_overwrite(tmp_path, capsys):
    (tmp_path / "results.csv").write_text("run_id\n")
    code = cli.main(["sweep", "--grid", "gains.convergence=10", "--output_dir", str(tmp_path)])
    assert code == 2 and "--resume" in capsys.readouterr().err


# ---- random workspaces ------------------------------------------------------------------


def test_same_seed_same_workspaces():
    base = config.load_scenario(None, "scenario1")
    first = [random_workspace.draw_field(base, 7, i) for i in range(4)]
    again = [random_workspace.draw_field(base, 7, i) for i in range(4)]
    other = [random_workspace.draw_field(base, 8, i) for i in range(4)]
    text = random_workspace.obstacles_text
    assert [text(f) for f in first] == [text(f) for f in again]
    assert [text(f) for f in first] != [text(f) for f in other]
    plan = sweep.plan_sweep(None, "scenario1", None, [], random_workspaces=4, seed=7)
    assert [r.parameters["workspace"] for r in plan.runs] == [0, 1, 2, 3]
    for field, run in zip(first, plan.runs):
        assert field.spheres or field.rods
        assert random_workspace.is_feasible(field)  # start in D, goal clear, no warning
        # The row's text re-creates exactly the field drawn.
        loaded = config.load_scenario(None, "scenario1", run.scenario_text)
        assert (loaded.spheres, loaded.rods) == (field.spheres, field.rods)
        assert (loaded.start, loaded.goal) == (base.start, base.goal)


def test_the_published_study_fields_are_drawn_again():
    """Seed 1's fields are those of the studies in docs/sweeps: among them the energetic starts
    53 and 165 (a warning of their own, ERRATA E19, that the generator does not reject) and
    field 0."""
    import csv
    import warnings

    path = config.DEFAULT_SCENARIO_FILE.parent.parent / "docs/sweeps/escape200_all_corners/results.csv"
    rows = {int(r["workspace"]): r for r in csv.DictReader(path.open(encoding="utf-8"))}
    base = config.load_scenario(None, "scenario1")
    for index in (0, 53, 165):
        field = random_workspace.draw_field(base, 1, index)
        published = config.load_scenario(None, "scenario1", rows[index]["scenario_text"])
        assert (field.spheres, field.rods) == (published.spheres, published.rods), index
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        config.validate(random_workspace.draw_field(base, 1, 53))
    assert [w.category for w in caught] == [config.EnergeticStartWarning]


def test_workspace_obstacles_stay_inside_the_walls():
    base = config.load_scenario(None, "scenario1")
    w = base.workspace
    for i in range(10):
        field = random_workspace.draw_field(base, 3, i)
        points = [s.center for s in field.spheres] + [
            p for r in field.rods for p in (r.start, r.end)
        ]
        xy = np.abs(np.array(points)[:, :2])
        assert np.all(xy <= [w.half_length, w.half_width])


# ---- running ------------------------------------------------------------------------------


def test_local_pool_and_dask_give_the_same_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    plan = sweep.plan_sweep(None, "scenario1", SHORT, GRID)
    local = sweep.run_sweep(plan, tmp_path / "local", workers=2, progress=False)
    assert local.exit_code == 0 and sum(local.counts.values()) == 4
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        dask = sweep.run_sweep(
            plan,
            tmp_path / "dask",
            dask_scheduler=cluster.scheduler_address,
            keep_runs=True,
            progress=False,
        )
    assert dask.exit_code == 0
    header_local, rows_local = read_rows(local.results)
    header_dask, rows_dask = read_rows(dask.results)
    assert header_local == header_dask
    assert header_local[:4] == ["run_id", "gains.convergence", "two_step", "scenario_text"]
    assert [r["run_id"] for r in rows_local] == [r.run_id for r in plan.runs]  # plan order
    assert _without_timings(rows_local) == _without_timings(rows_dask)
    assert {p.name for p in local.figures} == {
        "success_rate.png",
        "time_to_converge.png",
        "heatmap.png",
    }
    for run in plan.runs:  # --keep_runs: every run's own output folder
        assert (tmp_path / "dask" / "runs" / run.run_id / "summary.json").is_file()


def _wait_for_rows(path, count, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and len(read_rows(path)[1]) >= count:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path}: fewer than {count} rows after {timeout} s")


def test_resume_after_ctrl_c_neither_repeats_nor_loses_a_row(tmp_path, capsys):
    out = tmp_path / "sweep"
    grid = ["gains.convergence=10,12,15,20", "two_step=exact,latched"]  # 8 runs
    args = [
        "sweep",
        "--scenario_text",
        SHORT,
        *[a for g in grid for a in ("--grid", g)],
        "--output_dir",
        str(out),
        "--workers",
        "1",
        "--no_figures",
        "--quiet",
    ]
    planned = [r.run_id for r in sweep.plan_sweep(None, "scenario1", SHORT, grid).runs]
    command = [sys.executable, "-m", "lbcs_drake.cli", *args]
    # Ctrl-C on a terminal signals the whole process group: the sweep and its workers.
    process = subprocess.Popen(command, start_new_session=True, stderr=subprocess.PIPE)
    _wait_for_rows(out / "results.csv", 1)
    os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err.decode()
    assert "interrupted" in err.decode()
    # How many runs finished before Ctrl-C took effect depends on timing; what was written
    # is complete rows of distinct runs of the plan.
    _, before = read_rows(out / "results.csv")
    assert (out / "results.csv").read_text().count("\n") == len(before) + 1  # complete rows
    ids = [r["run_id"] for r in before]
    assert len(ids) >= 1 and len(set(ids)) == len(ids) and set(ids) <= set(planned)

    capsys.readouterr()
    assert cli.main([*args, "--resume"]) == 0
    assert f"({len(planned) - len(before)} new)" in capsys.readouterr().out  # only the missing
    _, after = read_rows(out / "results.csv")
    assert [r["run_id"] for r in after] == planned  # each run once, in plan order
    kept = {r["run_id"]: r for r in after}
    for row in before:  # the rows of the first call are kept as written (timings too)
        assert kept[row["run_id"]] == row


def test_resume_drops_a_cut_off_line(tmp_path):
    plan = sweep.plan_sweep(None, "scenario1", SHORT, GRID[:1])
    first = sweep.run_sweep(plan, tmp_path, workers=1, progress=False, figures=False)
    _, complete = read_rows(first.results)
    lines = first.results.read_text().splitlines(keepends=True)
    first.results.write_text("".join(lines[:2]) + lines[2][:30])  # header, one row, a fragment
    with pytest.raises(sweep.SweepError, match="--resume"):
        sweep.run_sweep(plan, tmp_path, progress=False)
    again = sweep.run_sweep(plan, tmp_path, workers=1, resume=True, progress=False, figures=False)
    assert again.new == 1
    _, rows = read_rows(again.results)
    assert rows[0] == complete[0]
    assert _without_timings(rows) == _without_timings(complete)


def test_max_wall_time_stops_a_run_and_keeps_it(tmp_path):
    # Without stall detection, Table 2's gains run the whole 500 s (seconds of wall time).
    text = "{simulation: {stall_time: 1000.0}}"
    plan = sweep.plan_sweep(None, "scenario3", text, ["gains.convergence=10"])
    report = sweep.run_sweep(
        plan, tmp_path, workers=1, progress=False, figures=False, max_wall_time=0.5
    )
    (row,) = read_rows(report.results)[1]
    assert row["outcome"] == sweep.WALL_TIME_LIMIT, row["message"]
    assert row["message"].startswith("wall-time limit 0.5 s reached at t = ")
    assert 0.0 < float(row["final_time"]) < 500.0


def test_run_one_takes_the_run_s_crosscheck_mode():
    import dataclasses

    from lbcs_drake.studies import sweep

    plan = sweep.plan_sweep(scenario_text="{simulation: {duration: 2.0}}",
                            grid=["gains.convergence=10"])
    (run,) = plan.runs
    assert run.crosscheck == "closest"
    row = sweep.run_one(run)
    assert row["distance_crosscheck_mode"] == "closest" and row["distance_crosscheck_ok"]
    row = sweep.run_one(dataclasses.replace(run, crosscheck="off"))
    assert "distance_crosscheck_ok" not in row


# ---- figures: the numbers drawn, from hand-made rows ---------------------------------------

FIGURE_GRID = [("gains.convergence", [10, 12.5]), ("two_step", ["exact", "latched"])]


def _figures(monkeypatch, tmp_path, plan, rows) -> dict:
    """The figures ``save_figures`` draws from ``rows``, by file name (written as usual)."""
    drawn = {}
    save = sweep.save_figure

    def keep(fig, path):
        drawn[path.name] = fig
        return save(fig, path)

    monkeypatch.setattr(sweep, "save_figure", keep)
    written = sweep.save_figures(tmp_path, plan, rows)
    assert sorted(p.name for p in written) == sorted(drawn)
    assert all(p.is_file() for p in written)
    return drawn


def _grid_row(convergence: str, two_step: str, outcome: str, time_to_converge: str = ""):
    """A row as read from results.csv (every cell a string)."""
    return {
        "run_id": f"{convergence}-{two_step}-{outcome}-{time_to_converge}",
        "gains.convergence": convergence,
        "two_step": two_step,
        "outcome": outcome,
        "time_to_converge": time_to_converge,
    }


def _cell_texts(ax) -> dict:
    """(column, row) -> the text written there."""
    return {tuple(np.round(t.get_position()).astype(int)): t.get_text() for t in ax.texts}


def test_grid_figures_show_the_success_rates_counted_by_hand(monkeypatch, tmp_path):
    plan = sweep.Plan("hand", FIGURE_GRID, 0, [])
    rows = [
        _grid_row("10", "exact", "converged", "20.0"),
        _grid_row("10", "exact", "converged", "40.0"),
        _grid_row("10", "exact", "stalled"),
        _grid_row("12.5", "exact", "stalled"),
        _grid_row("10", "latched", "converged", "31.6"),
        # (12.5, latched): no run yet
    ]
    # By hand: convergence 10 has 3 of 4 converged, 12.5 none of 1; exact 2 of 4, latched 1/1.
    # The heat map: rows two_step (exact, latched), columns convergence (10, 12.5).
    by_hand = np.array([[2 / 3, 0.0], [1.0, np.nan]])
    table = sweep._grid_table(plan, rows)
    np.testing.assert_allclose(table.rate, by_hand)
    assert table.text == [["2/3", "stalled"], ["32 s", ""]]
    assert not table.single

    drawn = _figures(monkeypatch, tmp_path, plan, rows)
    assert set(drawn) == {"success_rate.png", "time_to_converge.png", "heatmap.png"}
    rate_convergence, rate_two_step = drawn["success_rate.png"].axes
    assert [b.get_height() for b in rate_convergence.patches] == pytest.approx([3 / 4, 0.0])
    assert [b.get_height() for b in rate_two_step.patches] == pytest.approx([2 / 4, 1.0])
    times = drawn["time_to_converge.png"].axes[0]  # against gains.convergence
    points, median = times.lines[0], times.lines[1]
    assert sorted(points.get_ydata()) == [20.0, 31.6, 40.0]
    assert list(median.get_ydata()) == [31.6, 31.6]
    ax = drawn["heatmap.png"].axes[0]
    np.testing.assert_allclose(np.ma.filled(ax.images[0].get_array(), np.nan), by_hand)
    assert _cell_texts(ax) == {(0, 0): "2/3", (1, 0): "stalled", (0, 1): "32 s"}
    assert [t.get_text() for t in ax.get_xticklabels()] == ["10", "12.5"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["exact", "latched"]


def test_heatmap_of_one_run_a_cell_shows_each_outcome(monkeypatch, tmp_path):
    from matplotlib.colors import to_rgb

    plan = sweep.Plan("hand", FIGURE_GRID, 0, [])
    rows = [
        _grid_row("10", "exact", "converged", "25.4"),
        _grid_row("12.5", "exact", sweep.WORKER_LOST),
        _grid_row("10", "latched", "stalled"),
    ]
    del rows[1]["time_to_converge"]  # a worker_lost row has no summary fields
    table = sweep._grid_table(plan, rows)
    assert table.single
    assert table.outcome == [["converged", sweep.WORKER_LOST], ["stalled", ""]]

    ax = _figures(monkeypatch, tmp_path, plan, rows)["heatmap.png"].axes[0]
    image = ax.images[0].get_array()

    def light(name):  # the outcome's colour, lightened as the cells are
        return 0.45 + 0.55 * np.array(to_rgb(name))

    np.testing.assert_allclose(image[0, 0], light("tab:green"))  # converged
    np.testing.assert_allclose(image[0, 1], light("tab:pink"))  # worker_lost
    np.testing.assert_allclose(image[1, 0], light("tab:orange"))  # stalled
    np.testing.assert_allclose(image[1, 1], [1.0, 1.0, 1.0])  # no run: white
    assert _cell_texts(ax) == {(0, 0): "25 s", (1, 0): "worker\nlost", (0, 1): "stalled"}
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["converged", "stalled", sweep.WORKER_LOST]


def test_workspace_figures_count_the_outcomes_by_hand(monkeypatch, tmp_path):
    plan = sweep.Plan("hand", [], 6, [])
    clearances = {"converged": ["0.5", "1.0", "2.0"], "stalled": ["-0.1"]}
    rows = [
        {"run_id": f"{o}{i}", "outcome": o, "min_clearance": c}
        for o, cs in clearances.items()
        for i, c in enumerate(cs)
    ]
    rows += [{"run_id": f"lost{i}", "outcome": sweep.WORKER_LOST} for i in range(2)]
    assert sweep._outcome_counts(rows) == {"converged": 3, "stalled": 1, sweep.WORKER_LOST: 2}

    drawn = _figures(monkeypatch, tmp_path, plan, rows)
    assert set(drawn) == {"outcomes.png", "clearance.png"}
    ax = drawn["outcomes.png"].axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["converged", "stalled", "worker_lost"]
    assert [b.get_height() for b in ax.patches] == [3, 1, 2]
    assert [t.get_text() for t in ax.texts] == ["3", "1", "2"]  # the bars' labels
    assert ax.get_title() == "hand: 6 random workspaces"
    ax = drawn["clearance.png"].axes[0]
    stacked = [sum(b.get_height() for b in bars) for bars in ax.containers]
    assert stacked == [3, 1, 0]  # the finite clearances of each outcome (none for lost runs)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(sweep._outcome_counts(rows))
