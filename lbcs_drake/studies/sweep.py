"""Parameter sweeps and random-workspace studies over one base scenario.

A sweep is planned, then run:

- :func:`plan_sweep` turns ``--grid KEY=V1,V2,...`` options (dotted scenario keys, values
  parsed as YAML scalars; the cartesian product) and ``--random_workspaces N --seed S``
  (:mod:`lbcs_drake.studies.fields`) into a list of :class:`Run`. Every run is loaded and
  validated here, so an unknown key or an infeasible scenario is a one-line
  :class:`config.ScenarioError` before any run starts.
- :func:`run_sweep` sends the runs to a local process pool or to a Dask distributed cluster
  and appends one row per finished run to ``results.csv``: ``run_id``, the parameters,
  ``scenario_text``, then the fields of ``summary.json`` and ``retries``. A run is plain data
  (the scenario file, its name and the YAML text merged over it); each worker loads the
  scenario and builds its own diagram, since Drake diagrams do not pickle. ``run_id`` is a
  hash of the resolved scenario, so ``--resume`` skips exactly the rows already written.

A run whose worker process dies (the OOM killer, a crash in native code) is started again on
another worker (``retries`` 1); if that one dies too, its row is outcome ``worker_lost``, with
how the workers ended in ``message``, and the sweep goes on. Dask retries such a task itself.

Ctrl-C cancels the runs not yet started and waits for the running ones (a second Ctrl-C
abandons them); ``results.csv`` only ever holds complete rows. Any row can be re-run with
``lbcs-drake simulate --scenario_file F --scenario_name N --scenario_text '<scenario_text>'``.
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import yaml

from lbcs_drake import config
from lbcs_drake.views import plotting
from lbcs_drake.views.plotting import save_figure

if TYPE_CHECKING:
    import numpy as np

RESULTS = "results.csv"
#: The outcome of a run stopped by ``max_wall_time``.
WALL_TIME_LIMIT = "wall_time_limit"
#: The outcome of a run whose worker process died on every attempt (the sweep's, not a run's).
WORKER_LOST = "worker_lost"
#: The columns that differ between two runs of the same scenario (wall-clock timings).
TIMING_FIELDS = ("wall_time_s", "realtime_factor", "wall_us_per_derivative_evaluation",
                 "qp_us_per_evaluation")
_WORKSPACE_COLUMNS = ("seed", "workspace", "spheres", "rods")
_OUTCOME_COLOURS = {
    "converged": "tab:green",
    "stalled": "tab:orange",
    "constraint_violated": "tab:red",
    "time_limit": "tab:grey",
    "integrator_failure": "tab:purple",
    "interrupted": "black",
    WALL_TIME_LIMIT: "tab:brown",
    "unreachable": "tab:blue",
    WORKER_LOST: "tab:pink",
}


class SweepError(ValueError):
    """A sweep that cannot start (bad --grid, an output folder in the way); one line."""


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of a sweep, as plain data a worker can receive."""

    run_id: str  # hash of the resolved scenario
    parameters: dict  # column -> value: the grid keys, then seed/workspace/spheres/rods
    scenario_file: str  # absolute path of the base scenario file
    scenario_name: str
    scenario_text: str  # YAML merged over the named scenario (one line)
    keep_dir: str | None = None  # where to write the run's full output folder, if kept
    max_wall_time: float | None = None  # stop the run after this wall time (local pool) [s]
    crosscheck: str = "closest"  # the run's distance cross-check: closest, full or off


@dataclasses.dataclass
class Plan:
    scenario_name: str
    grid: list[tuple[str, list]]  # (dotted key, values) in command-line order
    random_workspaces: int
    runs: list[Run]

    @property
    def parameter_columns(self) -> list[str]:
        return list(self.runs[0].parameters) if self.runs else []


# ---- planning ---------------------------------------------------------------------------


def _split_values(text: str) -> list[str]:
    """Splits at the commas outside brackets: ``1,[2, 3],x`` -> ``1``, ``[2, 3]``, ``x``."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [*parts, current]


def parse_grid(spec: str) -> tuple[str, list]:
    """Parses ``KEY=V1,V2,...``: a dotted scenario key and its values as YAML scalars.

    Raises:
        SweepError: for a malformed spec.
    """
    key, equals, values = spec.partition("=")
    key = key.strip()
    if not equals or not key or not values.strip():
        raise SweepError(f"--grid {spec!r}: expected KEY=V1,V2,... e.g. gains.convergence=10,15")
    if "[" in key or any(not part for part in key.split(".")):
        raise SweepError(f"--grid {spec!r}: a key is dotted field names (a list is given whole)")
    try:
        parsed = [yaml.safe_load(v) for v in _split_values(values)]
    except yaml.YAMLError as e:
        raise SweepError(f"--grid {spec!r}: {' '.join(str(e).split())}") from None
    if any(v is None for v in parsed):
        raise SweepError(f"--grid {spec!r}: an empty value")
    return key, parsed


def _nested(key: str, value) -> dict:
    """``gains.convergence``, 12.5 -> ``{gains: {convergence: 12.5}}``."""
    for part in reversed(key.split(".")):
        value = {part: value}
    return value


def _text(data: dict) -> str:
    if not data:
        return ""
    return yaml.safe_dump(data, default_flow_style=True, width=math.inf, sort_keys=False).strip()


def run_id(scenario_name: str, scenario: config.Scenario) -> str:
    """A 12-hex-digit hash of the resolved scenario: equal ids, equal runs.

    The CBF-QP's ``solver`` is hashed as ``clarabel``, the value the first ids were made with,
    unless the run is a CBF-QP run: an LbCS run never reads it, so two LbCS runs that differ
    in it alone are the same run (and keep the ids they had before ``dense`` became the
    default).
    """
    from pydrake.common.yaml import yaml_dump_typed

    if scenario.controller != "cbf_qp" and scenario.cbf_qp.solver != _FIRST_SOLVER:
        scenario = dataclasses.replace(
            scenario, cbf_qp=dataclasses.replace(scenario.cbf_qp, solver=_FIRST_SOLVER))
    text = yaml_dump_typed(scenario, schema=config.Scenario, child_name=scenario_name)
    return hashlib.sha1(_without_later_defaults(text).encode()).hexdigest()[:12]


def _later_default(section: str, line: str) -> bool:
    """Whether ``line`` of a section is one of its :data:`_LATER_SUBKEYS` at its default
    (a key of the section's mapping is indented by four spaces)."""
    later = _LATER_SUBKEYS.get(section)
    if not later or not line.startswith("    ") or line.startswith("     "):
        return False
    item = yaml.safe_load(line)
    return isinstance(item, dict) and any(
        name in item and item[name] == value for name, value in later.items())


def _without_later_defaults(text: str) -> str:
    """The typed dump of a scenario without the sections of :data:`_LATER_DEFAULTS` that
    hold their defaults: the text (and so the id) a run had before those keys existed."""
    lines = text.splitlines(keepends=True)
    sections, current = [], None
    for line in lines:  # the scenario's keys are indented by two spaces
        if line.startswith("  ") and not line.startswith("   "):
            current = [line]
            sections.append(current)
        elif current is not None:
            current.append(line)
        else:
            sections.append([line])
    kept = []
    for section in sections:
        key = section[0].strip().split(":", 1)[0]
        section = [line for line in section if not _later_default(key, line)]
        if key in _LATER_DEFAULTS:
            value = yaml.safe_load("".join(s[2:] for s in section)).get(key)
            if isinstance(value, dict):  # the later keys left out above, at their defaults
                value = {**_LATER_SUBKEYS.get(key, {}), **value}
            if value == _LATER_DEFAULTS[key]:
                continue
        kept.extend(section)
    return "".join(kept)


#: The CBF-QP solver of the first studies (hashed for every run that does not use it).
_FIRST_SOLVER = "clarabel"

#: The scenario keys added after the first studies, at their defaults: a run that leaves them
#: so hashes as it did before they existed (``--resume`` of an older results.csv).
_LATER_DEFAULTS = {"preset": "none", "barriers": dataclasses.asdict(config.Barriers()),
                   "route": dataclasses.asdict(config.Route()), "robots": []}
#: The keys added later inside a section, at their defaults: left out of the section's text
#: for the same reason (``barriers.speed_floor``, ERRATA E25; ``route.switch_speed``, E23;
#: ``escape.park_in_niche``, E16; ``route.anchor_margin``, E28; ``escape.max_per_leg``, E29;
#: ``route.replan_legs``, E30; ``route.avoid_stalled``, E31; ``escape.critical_points``, E32;
#: ``route.replan_goal_tolerance``, E33).
_LATER_SUBKEYS = {"barriers": {"speed_floor": 0.0},
                  "route": {"switch_speed": 1.0, "planner": "grid", "replanner": "grid",
                            "anchor_margin": False, "replan_legs": False,
                            "avoid_stalled": False, "replan_goal_tolerance": 1.0},
                  "escape": {"park_in_niche": False, "max_per_leg": 0,
                             "critical_points": False}}


def plan_sweep(
    scenario_file=None,
    scenario_name: str | None = None,
    scenario_text: str | None = None,
    grid: list[str] = (),
    random_workspaces: int = 0,
    seed: int = 0,
    field: str | dict | None = None,
) -> Plan:
    """Every run of a sweep, each loaded and validated.

    Args:
        scenario_file, scenario_name, scenario_text: the base scenario, as for ``simulate``.
        grid: ``KEY=V1,V2,...`` specs; the runs are their cartesian product.
        random_workspaces: N > 0 crosses the grid with N random obstacle fields.
        seed: the seed of the random fields.
        field: the fields' kind and sizes, a YAML mapping (``--field``, see
            :func:`lbcs_drake.studies.fields.field_config`); default: the random kind's.

    Returns:
        The plan; its scenario warnings are re-issued once each.

    Raises:
        SweepError: for a malformed or repeated --grid key, or two identical runs.
        config.ScenarioError: for an unknown key or an infeasible scenario.
    """
    from lbcs_drake.studies import fields as random_workspace

    path = str(Path(scenario_file or config.DEFAULT_SCENARIO_FILE).resolve())
    name = scenario_name or config.DEFAULT_SCENARIO_NAME
    if random_workspaces < 0:
        raise SweepError(f"--random_workspaces must be ≥ 0, got {random_workspaces}")
    try:
        kind = random_workspace.field_config(field)
    except ValueError as error:
        raise SweepError(str(error)) from None
    axes = [parse_grid(spec) for spec in grid]
    keys = [key for key, _ in axes]
    if repeated := next((k for k in keys if keys.count(k) > 1), None):
        raise SweepError(f"--grid {repeated} is given twice")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", config.ScenarioWarning)
        base = config.load_scenario(path, name, scenario_text)
        base_data = yaml.safe_load(scenario_text or "") or {}
        if not isinstance(base_data, dict):
            raise SweepError("--scenario_text must be a YAML mapping")
        try:
            fields = [random_workspace.draw(base, seed, i, kind) for i in range(random_workspaces)]
        except ValueError as error:  # a corridor configuration too dense for a passage
            raise SweepError(str(error)) from None
        runs, seen = [], {}
        for values in itertools.product(*[values for _, values in axes]):
            overrides = base_data
            for key, value in zip(keys, values):
                overrides = config.merge_mappings(overrides, _nested(key, value))
            point = config.load_scenario(path, name, _text(overrides))
            for i, drawn in enumerate(fields or [None]):
                parameters = dict(zip(keys, values))
                scenario, data = point, overrides
                if drawn is not None:
                    data = config.merge_mappings(overrides,
                                  yaml.safe_load(random_workspace.field_text(drawn, kind)))
                    if isinstance(kind, (random_workspace.CorridorConfig,  # more than obstacles
                                         random_workspace.TeamFieldConfig)):
                        scenario = config.load_scenario(path, name, _text(data))
                    else:
                        scenario = dataclasses.replace(point, spheres=drawn.spheres,
                                                       rods=drawn.rods)
                    config.validate(scenario, f"{path}: scenario '{name}': random workspace {i}")
                    parameters.update(
                        seed=seed, workspace=i, spheres=len(drawn.spheres), rods=len(drawn.rods)
                    )
                rid = run_id(name, scenario)
                if rid in seen:
                    raise SweepError(f"runs {seen[rid]} and {parameters} are the same scenario")
                seen[rid] = parameters
                runs.append(Run(rid, parameters, path, name, _text(data)))
    for message in dict.fromkeys(str(w.message) for w in caught):
        warnings.warn(message, config.ScenarioWarning, stacklevel=2)
    return Plan(name, axes, random_workspaces, runs)


# ---- one run, in a worker ---------------------------------------------------------------


def _row(run: Run, fields: dict) -> dict:
    """A row of ``results.csv``: the run's id, parameters and text, then ``fields``."""
    return {"run_id": run.run_id, **run.parameters, "scenario_text": run.scenario_text, **fields}


def run_one(run: Run) -> dict:
    """Loads and simulates one run; returns its row (``run_id``, parameters, summary)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", config.ScenarioWarning)  # the plan reported them
        scenario = config.load_scenario(run.scenario_file, run.scenario_name, run.scenario_text)
    if run_id(run.scenario_name, scenario) != run.run_id:
        raise SweepError(f"run {run.run_id}: {run.scenario_file} changed since the sweep began")
    if scenario.robots:  # a team (ERRATA E24): its summary, one row
        return _row(run, _team_run(run, scenario))
    from lbcs_drake.run.simulate import simulate

    result = simulate(
        scenario, run.scenario_name, progress=False, max_wall_time=run.max_wall_time,
        crosscheck=run.crosscheck,
    )
    if run.keep_dir:
        result.save(run.keep_dir)
        plotting.save_figures(result, run.keep_dir)
    return _row(run, result.summary)


def _team_run(run: Run, scenario) -> dict:
    """A team's run (``simulate_team``): its summary, ``robots_summary`` kept as one JSON
    cell; ``--crosscheck full`` compares as ``closest`` (a team has only that)."""
    from lbcs_drake.run.team import simulate_team

    result = simulate_team(scenario, run.scenario_name, max_wall_time=run.max_wall_time,
                           crosscheck=run.crosscheck != "off")
    if run.keep_dir:
        from lbcs_drake.views import team as team_views

        result.save(run.keep_dir)
        team_views.save_team_figures(result, run.keep_dir)
    return result.summary


def _lost_row(run: Run, message: str, retries: int) -> dict:
    """The row of a run whose workers died on every attempt: outcome ``worker_lost``."""
    return _row(run, {"outcome": WORKER_LOST, "message": message, "retries": retries})


def _death(exitcode: int | None) -> str:
    """How a worker process ended, from its exit code: ``killed by SIGKILL (signal 9)``."""
    if exitcode is None:
        return "gone (exit code unknown)"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "a signal"
        return f"killed by {name} (signal {-exitcode})"
    return f"exited with code {exitcode}"


def _work(connection):
    """A local worker's loop: runs each :class:`Run` received on ``connection`` and sends back
    its row, or the exception it raised; ends at ``None`` or when the sweep is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    try:
        while (run := connection.recv()) is not None:
            try:
                reply = run_one(run)
            except Exception as error:  # noqa: BLE001 - reported like any run that raised
                reply = error
            try:
                connection.send(reply)
            except (pickle.PicklingError, TypeError, AttributeError):  # it does not pickle
                connection.send(SweepError(" ".join(str(reply).split())))
    except (EOFError, OSError):  # the sweep ended without a word
        pass


_TICK = 5.0  # seconds between redraws of the progress bar while no run finishes
#: How many times a run is started on the local pool before it is written ``worker_lost``.
_ATTEMPTS = 2


class _LocalPool:
    """``spawn``ed worker processes (no Drake state is forked), fed one run per idle worker,
    so that the runs in flight are the runs actually running.

    Each worker has its own pipe, so the pool knows which run each holds. A worker that dies
    (the OOM killer, a crash in native code) is charged to that run alone: the run is started
    again on another worker (a new one, unless one is idle), and written as outcome
    ``worker_lost`` (with how the workers ended) if that one dies too. The other workers run
    on undisturbed.
    """

    def __init__(self, runs: list[Run], workers: int):
        self._context = multiprocessing.get_context("spawn")
        self._size = min(workers, len(runs))
        self._queue = collections.deque(runs)
        self._running = {}  # connection -> (process, run)
        self._idle = []  # (connection, process) of the workers without a run
        self._deaths = collections.defaultdict(list)  # run_id -> how its workers ended
        self._cancelled = False
        self._fill()

    def _fill(self):
        """Gives the queued runs to the idle workers, then to new ones up to the pool's size."""
        while self._queue and self._idle:
            connection, process = self._idle.pop()
            if process.is_alive():  # one that died idle takes no run with it
                self._give(connection, process, self._queue.popleft())
            else:
                connection.close()
        while self._queue and len(self._running) < self._size:
            ours, theirs = self._context.Pipe()
            # A daemon: ended with the sweep, should it leave without closing the pool.
            process = self._context.Process(target=_work, args=(theirs,), daemon=True)
            process.start()
            theirs.close()  # the worker's end is the worker's only: its death closes the pipe
            self._give(ours, process, self._queue.popleft())

    def _give(self, connection, process, run: Run):
        self._running[connection] = (process, run)  # from here on, its death is the run's
        try:
            connection.send(run)
        except OSError:  # already dead: the next wait reads the end of its pipe
            pass

    def results(self, tick: float = _TICK):
        """Yields (run, row or exception) as runs finish, skipping those already yielded,
        and (None, None) after ``tick`` seconds without one."""
        while self._running:
            ready = multiprocessing.connection.wait(list(self._running), tick)
            if not ready:
                yield None, None
            for connection in ready:
                process, run = self._running.pop(connection)
                reply = self._reply(connection, process, run)
                self._fill()
                if reply is not None:
                    yield run, reply

    def _reply(self, connection, process, run: Run):
        """The run's row (with ``retries``) or exception; ``None`` when it is started again."""
        try:
            reply = connection.recv()
        except (EOFError, OSError):  # the worker died with the run
            connection.close()
            return self._lost(process, run)
        except (pickle.UnpicklingError, TypeError, AttributeError, ImportError) as error:
            # sent, but it does not unpickle here
            reply = SweepError(f"its result could not be read: {' '.join(str(error).split())}")
        self._idle.append((connection, process))
        if isinstance(reply, dict):
            reply["retries"] = len(self._deaths[run.run_id])
        return reply

    def _lost(self, process, run: Run):
        """Charges a dead worker to its run: ``None`` (queued again), or the run's row or
        exception when it has had its attempts or the sweep was interrupted."""
        process.join(5.0)  # its exit code
        if process.exitcode is None:  # its pipe closed, but it lives on: end it
            process.kill()
            process.join()
        deaths = self._deaths[run.run_id]
        deaths.append(_death(process.exitcode))
        if self._cancelled:
            return SweepError(f"the worker running it was lost after Ctrl-C: {deaths[-1]}")
        if len(deaths) < _ATTEMPTS:
            self._queue.appendleft(run)  # next, on another worker
            return None
        message = f"the worker running it was lost on {len(deaths)} attempts: {'; '.join(deaths)}"
        return _lost_row(run, message, retries=len(deaths) - 1)

    def cancel(self) -> int:
        """Drops the runs not started; returns how many are still running."""
        self._cancelled = True
        self._queue.clear()
        return len(self._running)

    def close(self, abandon: bool = False):
        """Ends the workers: after their runs, or at once (``abandon``, SIGTERM)."""
        workers = [*self._idle, *((c, process) for c, (process, _) in self._running.items())]
        for connection, process in workers:
            if abandon:
                process.terminate()
            else:
                try:
                    connection.send(None)
                except OSError:  # already gone
                    pass
        for connection, process in workers:
            process.join()
            connection.close()
        self._running.clear()
        self._idle.clear()


class _DaskPool:
    """The same runs on an existing Dask distributed cluster (``distributed.Client``).

    Dask starts a task whose worker died again on another worker, up to the scheduler's
    ``allowed-failures``; a task it then gives up on (``KilledWorker``) becomes a
    ``worker_lost`` row. ``retries`` is the scheduler's count of the deaths.
    """

    def __init__(self, runs: list[Run], address: str):
        from distributed import Client

        self._client = Client(address, timeout="30s")
        futures = self._client.map(run_one, runs, pure=False)
        self._futures = dict(zip(futures, runs))

    def results(self, tick: float = _TICK):
        from distributed import wait

        while self._futures:
            try:
                done = wait(list(self._futures), tick, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                yield None, None
                continue
            deaths = self._deaths(done)
            for future in done:
                run = self._futures.pop(future)
                if future.status != "cancelled":
                    yield run, self._reply(future, run, deaths.get(future.key, 0))

    def _deaths(self, futures) -> dict:
        """How many workers died running each future's task (the scheduler's ``suspicious``
        count); empty if the scheduler does not say."""

        # Defined here, so that it is pickled by value: the scheduler needs no lbcs_drake.
        def suspicious(dask_scheduler, keys):
            tasks = dask_scheduler.tasks
            return {key: tasks[key].suspicious for key in keys if key in tasks}

        try:
            return self._client.run_on_scheduler(suspicious, keys=[f.key for f in futures])
        except Exception:  # noqa: BLE001 - a count only: a scheduler that refuses leaves 0
            return {}

    @staticmethod
    def _reply(future, run: Run, deaths: int):
        from distributed import KilledWorker

        error = future.exception()
        if isinstance(error, KilledWorker):
            attempts = error.allowed_failures + 1
            message = (
                f"the Dask worker running it was lost on {attempts} attempt(s) (the last "
                f"{error.last_worker.address}; its nanny's log has the signal)"
            )
            return _lost_row(run, message, retries=attempts - 1)
        if error is not None:
            return error
        return {**future.result(), "retries": deaths}

    def cancel(self) -> int:
        self._client.cancel(list(self._futures))  # running tasks cannot be stopped: drop them
        self._futures.clear()
        return 0

    def close(self, abandon: bool = False):
        self._client.close()


# ---- results.csv --------------------------------------------------------------------------


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return repr(value) if isinstance(value, float) else str(value)


def read_rows(path) -> tuple[list[str], list[dict]]:
    """The header and the complete rows of a results file (a cut-off last line is dropped)."""
    text = Path(path).read_text(encoding="utf-8") if Path(path).exists() else ""
    text = text[: text.rfind("\n") + 1]  # a row is complete only with its newline
    reader = csv.DictReader(text.splitlines(keepends=True))
    header = reader.fieldnames or []
    rows = [r for r in reader if None not in r.values() and None not in r]
    return list(header), rows


class _ResultsFile:
    """``results.csv``: one flushed line per finished run, complete rows only."""

    def __init__(self, path: Path, leading: list[str], resume: bool):
        self.path = path
        self.header, self.rows = read_rows(path) if resume else ([], [])
        if self.header and self.header[: len(leading)] != leading:
            raise SweepError(
                f"{path} was written by another sweep (columns {', '.join(self.header[:6])}, "
                "...); use another --output_dir, or --overwrite"
            )
        self._rewrite(self.rows)  # drops a cut-off line; starts a fresh file otherwise
        self._file = path.open("a", newline="", encoding="utf-8")
        self._writer = None

    def _rewrite(self, rows: list[dict]):
        partial = self.path.with_name(f".{self.path.name}.partial")
        with partial.open("w", newline="", encoding="utf-8") as f:
            if self.header:
                writer = csv.DictWriter(f, self.header, restval="", extrasaction="ignore")
                writer.writeheader()
                writer.writerows(rows)
        os.replace(partial, self.path)

    def append(self, row: dict):
        """Writes a row; one with new columns (a run's summary after a ``worker_lost`` row, or
        ``retries`` on resuming an older file) rewrites the file with them added at the end."""
        row = {key: _cell(value) for key, value in row.items()}
        if not self.header:
            self.header = list(row)
            csv.writer(self._file).writerow(self.header)
        elif new := [key for key in row if key not in self.header]:
            self._file.close()
            self.header += new
            self._rewrite(self.rows)
            self._file = self.path.open("a", newline="", encoding="utf-8")
            self._writer = None
        if self._writer is None:
            self._writer = csv.DictWriter(
                self._file, self.header, restval="", extrasaction="ignore"
            )
        self._writer.writerow(row)
        self._file.flush()
        self.rows.append(row)

    def close(self, order: list[str]):
        """Closes the file, rewritten in plan order (rows not in the plan last)."""
        self._file.close()
        rank = {rid: i for i, rid in enumerate(order)}
        self.rows.sort(key=lambda r: rank.get(r["run_id"], len(rank)))
        self._rewrite(self.rows)


# ---- the progress bar ---------------------------------------------------------------------


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, s = divmod(round(seconds), 60)
    hours, m = divmod(minutes, 60)
    return f"{hours}:{m:02d}:{s:02d}" if hours else f"{m}:{s:02d}"


class _Progress:
    """``sweep 12/20 [######....] converged 9, stalled 3 | 0:41 elapsed, ~0:27 left`` on
    stderr: redrawn in place on a terminal, a line every 10 % (or 30 s) otherwise."""

    def __init__(self, total: int, counts: collections.Counter, enabled: bool, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and self.stream.isatty()
        self.total, self.counts = total, counts
        self.before = sum(counts.values())
        self.start = self._last_line = time.monotonic()
        self._next_fraction = 0.0
        if enabled:
            self._draw()

    def update(self, outcome: str):
        self.counts[outcome] += 1
        if self.enabled:
            self._draw()

    def refresh(self):
        """Redraws the elapsed time; off a terminal, a line only every 30 s."""
        if self.enabled:
            self._draw()

    def _draw(self):
        done = sum(self.counts.values())
        now = time.monotonic()
        new = done - self.before
        left = (now - self.start) / new * (self.total - done) if new else math.inf
        width = 20
        filled = int(width * done / self.total) if self.total else width
        outcomes = ", ".join(f"{k} {v}" for k, v in self.counts.most_common()) or "-"
        line = (
            f"sweep {done}/{self.total} [{'#' * filled}{'.' * (width - filled)}] {outcomes} | "
            f"{_duration(now - self.start)} elapsed, ~{_duration(left)} left"
        )
        if self.tty:
            self.stream.write(f"\r\033[K{line}")
        elif done >= self._next_fraction * self.total or now - self._last_line > 30.0:
            self.stream.write(line + "\n")
            self._last_line = now
            self._next_fraction = done / max(self.total, 1) + 0.1
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
            self.tty = self.enabled = False


# ---- the sweep ----------------------------------------------------------------------------


@dataclasses.dataclass
class SweepReport:
    results: Path
    total: int  # runs in the plan
    counts: collections.Counter  # outcome -> rows of the plan in results.csv
    new: int  # rows written by this call
    failures: list[str]  # one line per run that raised (not written; --resume retries it)
    interrupted: bool
    figures: list[Path]

    @property
    def exit_code(self) -> int:
        return 130 if self.interrupted else 1 if self.failures else 0


def run_sweep(
    plan: Plan,
    output_dir,
    workers: int | None = None,
    dask_scheduler: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    keep_runs: bool = False,
    figures: bool = True,
    progress: bool = True,
    max_wall_time: float | None = None,
    crosscheck: str = "closest",
) -> SweepReport:
    """Runs the plan's runs not yet in ``output_dir/results.csv``; writes the figures.

    Args:
        plan: from :func:`plan_sweep`.
        output_dir: the sweep's folder.
        workers: local worker processes; default the number of cores.
        dask_scheduler: the address of a Dask scheduler; then ``workers`` is unused.
        resume: keep the rows of an existing ``results.csv`` and skip their runs.
        overwrite: start an existing ``results.csv`` again.
        keep_runs: also write each run's full output folder into ``output_dir/runs/<run_id>``.
        figures: write the PNG figures.
        progress: show the progress bar on stderr.
        max_wall_time: stop a run after this many seconds of wall time, as outcome
            ``wall_time_limit`` (checked by the run's monitor after every step).
        crosscheck: each run's distance cross-check: ``closest`` (every obstacle's closest
            approach and a sparse grid), ``full`` (every logged state) or ``off``.

    Returns:
        The report; a run whose local workers died on both its attempts (or that Dask gave up
        on) is a row of outcome ``worker_lost``, not a failure.

    Raises:
        SweepError: ``results.csv`` exists and neither ``resume`` nor ``overwrite`` is given,
            or ``workers`` is below 1.
    """
    out = Path(output_dir)
    path = out / RESULTS
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be at least 1, got {workers}")
    if path.exists() and not (resume or overwrite):
        raise SweepError(f"{path} exists; pass --resume to finish it, or --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    leading = ["run_id", *plan.parameter_columns, "scenario_text"]
    results = _ResultsFile(path, leading, resume)
    planned = {run.run_id for run in plan.runs}
    done = {row["run_id"] for row in results.rows} & planned
    counts = collections.Counter(r["outcome"] for r in results.rows if r["run_id"] in planned)
    todo = [run for run in plan.runs if run.run_id not in done]
    if keep_runs:
        runs_dir = (out / "runs").resolve()
        todo = [dataclasses.replace(r, keep_dir=str(runs_dir / r.run_id)) for r in todo]
    if max_wall_time:
        todo = [dataclasses.replace(r, max_wall_time=max_wall_time) for r in todo]
    if crosscheck != "closest":
        todo = [dataclasses.replace(r, crosscheck=crosscheck) for r in todo]
    bar = _Progress(len(plan.runs), counts, progress)
    failures, new, interrupted, pool = [], 0, False, None

    def record(run, row):
        nonlocal new
        if run is None:  # no run finished for a while
            bar.refresh()
        elif isinstance(row, BaseException):
            failures.append(f"run {run.run_id} {run.parameters}: {' '.join(str(row).split())}")
            bar.update("failed")
        elif row["outcome"] != "interrupted":
            results.append(row)
            new += 1
            bar.update(row["outcome"])

    try:
        if todo:
            pool = (
                _DaskPool(todo, dask_scheduler)
                if dask_scheduler
                else _LocalPool(todo, workers or os.cpu_count() or 1)
            )
            for run, row in pool.results():
                record(run, row)
    except KeyboardInterrupt:
        interrupted = True
        running = pool.cancel() if pool else 0
        bar.close()
        if running:
            print(
                f"lbcs-drake: interrupted; finishing {running} running "
                f"run{'s' if running > 1 else ''} (Ctrl-C again to abandon)",
                file=sys.stderr,
            )
        try:
            for run, row in pool.results() if pool else ():
                record(run, row)
        except KeyboardInterrupt:
            pool.close(abandon=True)
            pool = None
    finally:
        if pool is not None:
            pool.close()
        bar.close()
        results.close([run.run_id for run in plan.runs])
    counts = +collections.Counter(r["outcome"] for r in results.rows if r["run_id"] in planned)
    written = []
    if figures and counts:
        written = save_figures(out, plan, [r for r in results.rows if r["run_id"] in planned])
    return SweepReport(path, len(plan.runs), counts, new, failures, interrupted, written)


# ---- figures ------------------------------------------------------------------------------


def _number(cell: str | None) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


_pyplot = plotting._pyplot  # matplotlib.pyplot, Agg unless a backend was chosen already


def _outcome_order(found) -> list[str]:
    """The outcomes among ``found`` in the order of the figures' legends: a run's outcomes
    (:data:`lbcs_drake.run.simulate.OUTCOMES`), ``worker_lost``, then any other."""
    from lbcs_drake.run.simulate import OUTCOMES

    order = [*OUTCOMES, WORKER_LOST]
    return [o for o in order if o in found] + sorted(set(found) - set(order))


def _colour(outcome: str, light: bool = False):
    """An outcome's colour (grey for one not known here); ``light``: as the heat map's cells."""
    import numpy as np
    from matplotlib.colors import to_rgb

    rgb = np.array(to_rgb(_OUTCOME_COLOURS.get(outcome, "tab:grey")))
    return 0.45 + 0.55 * rgb if light else rgb


def _success_rate(rows: list[dict]) -> float:
    """The share of the rows converged; NaN for none."""
    return sum(r["outcome"] == "converged" for r in rows) / len(rows) if rows else math.nan


def _converge_time(row: dict) -> float:
    """A row's time to converge [s]; NaN for a run that did not converge (or has no summary)."""
    return _number(row.get("time_to_converge"))


def _grid_labels(plan: Plan) -> list[list[str]]:
    """Each swept key's values as they read in ``results.csv``."""
    return [[_cell(v) for v in values] for _, values in plan.grid]


def _per_value(plan: Plan, rows: list[dict]) -> list[list[list[dict]]]:
    """For each swept key, for each of its values, the rows with that value."""
    return [
        [[r for r in rows if r[key] == value] for value in values]
        for (key, _), values in zip(plan.grid, _grid_labels(plan))
    ]


class _GridTable(NamedTuple):
    """What the heat map of two swept keys shows: axis 0 runs over the second key's values,
    axis 1 over the first's (the image's rows and columns)."""

    rate: np.ndarray  # share of the cell's runs converged; NaN for a cell without runs
    outcome: list[list[str]]  # the outcome of a cell's only run; "" for none or several
    text: list[list[str]]  # the label written in the cell
    single: bool  # no cell has more than one run: the cells are coloured by outcome


def _cell_text(here: list[dict]) -> str:
    """A heat-map cell's label: one run's time to converge or outcome; n runs' converged/n."""
    if len(here) == 1:
        t = _converge_time(here[0])
        return f"{t:.0f} s" if math.isfinite(t) else here[0]["outcome"].replace("_", "\n")
    if here:
        return f"{sum(r['outcome'] == 'converged' for r in here)}/{len(here)}"
    return ""


def _grid_table(plan: Plan, rows: list[dict]) -> _GridTable:
    """The heat map's cells (``plan.grid`` holds two keys)."""
    import numpy as np

    (kx, _), (ky, _) = plan.grid
    xs, ys = _grid_labels(plan)
    cells = [[[r for r in rows if r[kx] == x and r[ky] == y] for x in xs] for y in ys]
    rate = np.array([[_success_rate(here) for here in line] for line in cells]).reshape(
        len(ys), len(xs)
    )
    outcome = [[here[0]["outcome"] if len(here) == 1 else "" for here in line] for line in cells]
    text = [[_cell_text(here) for here in line] for line in cells]
    single = all(len(here) <= 1 for line in cells for here in line)
    return _GridTable(rate, outcome, text, single)


def _grid_figures(out: Path, plan: Plan, rows: list[dict]) -> list[Path]:
    """Success rate and time to converge against each swept key; a heat map for two keys."""
    import numpy as np

    plt = _pyplot()
    written = []
    labels = _grid_labels(plan)
    per_value = _per_value(plan, rows)

    fig, axes = plt.subplots(1, len(plan.grid), figsize=(4.5 * len(plan.grid), 3.6), squeeze=False)
    for ax, (key, _), names, groups in zip(axes[0], plan.grid, labels, per_value):
        ax.bar(range(len(names)), [_success_rate(g) for g in groups], color="tab:green")
        ax.set(
            xticks=range(len(names)),
            xticklabels=names,
            ylim=(0, 1.05),
            xlabel=key,
            ylabel="success rate",
        )
    fig.suptitle(f"{plan.scenario_name}: share of runs converged")
    fig.tight_layout()
    written.append(save_figure(fig, out / "success_rate.png"))

    fig, axes = plt.subplots(1, len(plan.grid), figsize=(4.5 * len(plan.grid), 3.6), squeeze=False)
    for ax, (key, _), names, groups in zip(axes[0], plan.grid, labels, per_value):
        for i, group in enumerate(groups):
            t = [x for x in map(_converge_time, group) if math.isfinite(x)]
            ax.plot([i] * len(t), t, "o", color="tab:blue", alpha=0.6)
            if t:
                ax.plot([i - 0.3, i + 0.3], [np.median(t)] * 2, color="black")
        ax.set(
            xticks=range(len(names)),
            xticklabels=names,
            xlim=(-0.5, len(names) - 0.5),
            xlabel=key,
            ylabel="time to converge [s]",
        )
    fig.suptitle(f"{plan.scenario_name}: time to converge (converged runs; bar: median)")
    fig.tight_layout()
    written.append(save_figure(fig, out / "time_to_converge.png"))

    if len(plan.grid) == 2:
        written.append(_heatmap(out, plan, rows, labels))
    return written


def _heatmap(out: Path, plan: Plan, rows: list[dict], labels: list[list[str]]) -> Path:
    """Two swept keys: a cell per pair, coloured by its outcome (one run) or success rate."""
    import numpy as np
    from matplotlib.patches import Patch

    plt = _pyplot()
    (kx, _), (ky, _) = plan.grid
    table = _grid_table(plan, rows)
    shape = table.rate.shape
    fig, ax = plt.subplots(figsize=(1.3 * shape[1] + 3.0, 0.9 * shape[0] + 1.8))
    if table.single:  # one run per cell: its outcome's colour, lightened
        image = np.ones((*shape, 3))
        for (j, i), outcome in np.ndenumerate(np.array(table.outcome, dtype=object)):
            if outcome:
                image[j, i] = _colour(outcome, light=True)
        ax.imshow(image, origin="lower", aspect="auto")
        present = _outcome_order({o for line in table.outcome for o in line if o})
        handles = [Patch(color=_colour(o, light=True), label=o) for o in present]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        shown = ax.imshow(table.rate, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        fig.colorbar(shown, ax=ax, label="success rate")
    for (j, i), text in np.ndenumerate(np.array(table.text, dtype=object)):
        if text:
            ax.text(i, j, text, ha="center", va="center", fontsize=8)
    ax.set(
        xticks=range(shape[1]),
        xticklabels=labels[0],
        xlabel=kx,
        yticks=range(shape[0]),
        yticklabels=labels[1],
        ylabel=ky,
        title=f"{plan.scenario_name}: outcome (converged: time to converge)",
    )
    fig.tight_layout()
    path = out / "heatmap.png"
    save_figure(fig, path)
    return path


def _outcome_counts(rows: list[dict]) -> dict[str, int]:
    """The number of rows of each outcome present, in the legends' order."""
    counts = collections.Counter(r["outcome"] for r in rows)
    return {o: counts[o] for o in _outcome_order(counts)}


def _clearances(rows: list[dict], outcomes: list[str]) -> list[list[float]]:
    """For each outcome, the finite minimum clearances of its rows [ft]."""
    values = {o: [] for o in outcomes}
    for r in rows:
        c = _number(r.get("min_clearance"))
        if r["outcome"] in values and math.isfinite(c):
            values[r["outcome"]].append(c)
    return list(values.values())


def _workspace_figures(out: Path, plan: Plan, rows: list[dict]) -> list[Path]:
    """The outcome counts and the distribution of the minimum clearance."""
    plt = _pyplot()
    counts = _outcome_counts(rows)
    names = list(counts)
    colours = [_colour(o) for o in names]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    bars = ax.bar(names, list(counts.values()), color=colours)
    ax.bar_label(bars)
    ax.margins(y=0.12)
    ax.set(ylabel="runs", title=f"{plan.scenario_name}: {len(rows)} random workspaces")
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    written = [save_figure(fig, out / "outcomes.png")]

    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.hist(_clearances(rows, names), bins=25, stacked=True, label=names, color=colours)
    ax.axvline(0.0, color="black", linewidth=0.8)
    ax.set(
        xlabel="minimum clearance over the run [ft]",
        ylabel="runs",
        title=f"{plan.scenario_name}: closest approach to an obstacle",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(save_figure(fig, out / "clearance.png"))
    return written


def save_figures(out: Path, plan: Plan, rows: list[dict]) -> list[Path]:
    """The sweep's figures from its rows (strings, as read from ``results.csv``)."""
    written = _grid_figures(out, plan, rows) if plan.grid else []
    if plan.random_workspaces:
        written += _workspace_figures(out, plan, rows)
    return written
