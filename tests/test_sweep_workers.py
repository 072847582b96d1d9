"""lbcs_drake.studies.sweep: a sweep whose worker processes are killed (SIGKILL, as the OOM
killer or a crash in native code would end them) writes every row and exits 0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from lbcs_drake.studies import sweep
from lbcs_drake.studies.sweep import WORKER_LOST, read_rows

psutil = pytest.importorskip("psutil")  # a dependency of distributed

#: A short run, two longer ones (a second or more of wall time each) and a short one.
DURATIONS = "simulation.duration=2,20,21,3"
#: Two short runs, for Dask.
GAINS = "gains.convergence=10,15"
SHORT = "{simulation: {duration: 3.0}}"


def _sweep_command(out, grid, *options):
    return [
        sys.executable, "-m", "lbcs_drake.cli", "sweep", "--grid", grid,
        "--output_dir", str(out), "--no_figures", "--quiet", *options,
    ]


def _rows(path) -> list[dict]:
    return read_rows(path)[1] if path.exists() else []


def _wait(condition, what: str, timeout: float = 120.0):
    """Polls ``condition`` every 20 ms; returns its first true value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := condition():
            return value
        time.sleep(0.02)
    raise AssertionError(f"no {what} after {timeout} s")


def _local_workers(pid: int) -> set[int]:
    """The live worker processes of the sweep ``pid`` (``spawn``ed; not its resource tracker)."""
    workers = set()
    for child in psutil.Process(pid).children():
        try:
            if child.status() != psutil.STATUS_ZOMBIE and "spawn_main" in " ".join(child.cmdline()):
                workers.add(child.pid)
        except psutil.NoSuchProcess:
            pass
    return workers


def _kill_new_worker(pid: int, killed: set[int]) -> int:
    """SIGKILLs the sweep's first live worker not among ``killed``; returns its pid."""
    worker = _wait(lambda: sorted(_local_workers(pid) - killed), "new worker")[0]
    os.kill(worker, signal.SIGKILL)
    killed.add(worker)
    return worker


def test_local_pool_retries_a_killed_run_once_then_writes_it_worker_lost(tmp_path):
    """One worker takes the runs in plan order and is given the next run before the row of
    the last is written; a worker started after a death is started for the run it lost. So,
    with a reaction of milliseconds against runs and worker starts of a second or more:
    killed once after the first row, the worker holds run 2 (retried, then converges or runs
    out its time); killed after the second row, it holds run 3, and killed again on the new
    worker, run 3 is lost."""
    out = tmp_path / "sweep"
    plan = sweep.plan_sweep(None, "scenario1", None, [DURATIONS])
    command = _sweep_command(out, DURATIONS, "--workers", "1")
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path, killed = out / "results.csv", set()
        _wait(lambda: len(_rows(path)) >= 1, "first row")
        _kill_new_worker(process.pid, killed)  # run 2, first attempt
        _wait(lambda: len(_rows(path)) >= 2, "second row")
        _kill_new_worker(process.pid, killed)  # run 3, first attempt (run 2's second worker)
        _kill_new_worker(process.pid, killed)  # run 3, second attempt
        stdout, stderr = process.communicate(timeout=180)
    finally:
        process.kill()
    assert process.returncode == 0, stderr
    rows = _rows(path)
    assert [r["run_id"] for r in rows] == [r.run_id for r in plan.runs]  # every run, once
    assert [r["retries"] for r in rows] == ["0", "1", "1", "0"]
    assert [r["outcome"] == WORKER_LOST for r in rows] == [False, False, True, False]
    assert rows[1]["outcome"] in ("converged", "time_limit") and rows[1]["final_time"]
    lost = rows[2]["message"]
    assert lost.count("killed by SIGKILL (signal 9)") == 2, lost
    assert rows[2]["final_time"] == ""  # no summary: the run never finished
    assert "worker_lost 1" in stdout and "4/4 runs" in stdout


@pytest.fixture
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster, distributed.Client(cluster) as client:
        client.wait_for_workers(2, timeout=60)
        yield cluster, client


def _kill_a_dask_worker(client) -> str:
    """SIGKILLs a worker the scheduler has given a task; returns the task's key."""

    def busy():
        return next(((address, keys) for address, keys in client.processing().items() if keys),
                    None)

    address, keys = _wait(busy, "task on a worker")
    pid = client.run(os.getpid, workers=[address])[address]  # on the worker's event loop
    os.kill(pid, signal.SIGKILL)
    return keys[0]


def test_dask_retries_a_killed_run_and_writes_a_task_it_gives_up_worker_lost(
    tmp_path, dask_cluster
):
    cluster, client = dask_cluster
    plan = sweep.plan_sweep(None, "scenario1", SHORT, [GAINS])  # a run for each worker
    planned = [r.run_id for r in plan.runs]

    def sweep_killing_a_worker(out):
        """The sweep's rows, a worker SIGKILLed while it runs a task; the sweep exits 0."""
        process = subprocess.Popen(
            _sweep_command(out, GAINS, "--scenario_text", SHORT,
                           "--dask_scheduler", cluster.scheduler_address),
            stderr=subprocess.PIPE, text=True,
        )
        _kill_a_dask_worker(client)
        _, stderr = process.communicate(timeout=180)
        assert process.returncode == 0, stderr
        rows = _rows(out / "results.csv")
        assert [r["run_id"] for r in rows] == planned
        return rows

    # Dask's nanny starts a new worker and the scheduler the task again elsewhere.
    rows = sweep_killing_a_worker(tmp_path / "retried")
    assert all(r["outcome"] != WORKER_LOST for r in rows)
    assert {r["retries"] for r in rows} == {"0", "1"}  # the killed worker's tasks, once each

    # A scheduler that allows no failure gives up at the first death: KilledWorker.
    client.wait_for_workers(2, timeout=60)
    cluster.scheduler.allowed_failures = 0
    rows = sweep_killing_a_worker(tmp_path / "lost")
    lost = [r for r in rows if r["outcome"] == WORKER_LOST]
    assert 1 <= len(lost) < len(rows)
    for row in lost:
        assert row["retries"] == "0"
        assert row["message"].startswith("the Dask worker running it was lost on 1 attempt(s)"), row


# ---- the pieces --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "exitcode, text",
    [
        (-9, "killed by SIGKILL (signal 9)"),
        (-11, "killed by SIGSEGV (signal 11)"),
        (1, "exited with code 1"),
        (None, "gone (exit code unknown)"),
    ],
)
def test_death_names_the_signal_or_the_exit_code(exitcode, text):
    assert sweep._death(exitcode) == text


def test_a_row_with_new_columns_widens_the_file(tmp_path):
    """A worker_lost row first, then a run's summary: every column kept, every row complete;
    and a resumed file of an older sweep takes the new ``retries`` column."""
    path = tmp_path / "results.csv"
    leading = ["run_id", "x", "scenario_text"]
    run = sweep.Run("a", {"x": 1}, "f.yaml", "s", "{}")
    results = sweep._ResultsFile(path, leading, resume=False)
    results.append(sweep._lost_row(run, "the worker running it was lost", retries=1))
    results.append({"run_id": "b", "x": 2, "scenario_text": "{}", "outcome": "converged",
                    "message": "", "final_time": 12.5, "retries": 0})
    results.close(["a", "b"])
    header, rows = read_rows(path)
    assert header == [*leading, "outcome", "message", "retries", "final_time"]
    assert [(r["outcome"], r["retries"], r["final_time"]) for r in rows] == [
        (WORKER_LOST, "1", ""),
        ("converged", "0", "12.5"),
    ]

    path.write_text("run_id,x,scenario_text,outcome\nold,3,{},stalled\n")  # before retries
    results = sweep._ResultsFile(path, leading, resume=True)
    results.append({"run_id": "c", "x": 4, "scenario_text": "{}", "outcome": "converged",
                    "retries": 0})
    results.close(["old", "c"])
    header, rows = read_rows(path)
    assert header == [*leading, "outcome", "retries"]
    assert rows == [
        {"run_id": "old", "x": "3", "scenario_text": "{}", "outcome": "stalled", "retries": ""},
        {"run_id": "c", "x": "4", "scenario_text": "{}", "outcome": "converged", "retries": "0"},
    ]
