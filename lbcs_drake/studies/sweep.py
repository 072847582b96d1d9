"""Parameter sweeps and random-workspace studies over one base scenario.

A sweep is planned, then run:

- :func:`plan_sweep` turns ``--grid KEY=V1,V2,...`` options (dotted scenario keys, values
  parsed as YAML scalars; the cartesian product) and ``--random_workspaces N --seed S``
  (:mod:`lbcs_drake.studies.fields`) into a list of :class:`Run`. Every run is loaded and
  validated here, so an unknown key or an infeasible scenario is a one-line
  :class:`config.ScenarioError` before any run starts.
- :func:`run_sweep` sends the runs to a local process pool or to a Dask distributed cluster
  and appends one row per finished run to ``results.csv``: ``run_id``, the parameters,
  ``scenario_text``, then the fields of ``summary.json``. A run is plain data (the scenario
  file, its name and the YAML text merged over it); each worker loads the scenario and builds
  its own diagram, since Drake diagrams do not pickle. ``run_id`` is a hash of the resolved
  scenario, so ``--resume`` skips exactly the rows already written.

Ctrl-C cancels the runs not yet started and waits for the running ones (a second Ctrl-C
abandons them); ``results.csv`` only ever holds complete rows. Any row can be re-run with
``lbcs-drake simulate --scenario_file F --scenario_name N --scenario_text '<scenario_text>'``.
"""

from __future__ import annotations

import collections
import concurrent.futures
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import signal
import sys
import time
import warnings
from pathlib import Path

import yaml

from lbcs_drake import config
from lbcs_drake.views import plotting
from lbcs_drake.views.plotting import save_figure

RESULTS = "results.csv"
#: The outcome of a run stopped by ``max_wall_time``.
WALL_TIME_LIMIT = "wall_time_limit"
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
    """A 12-hex-digit hash of the resolved scenario: equal ids, equal runs."""
    from pydrake.common.yaml import yaml_dump_typed

    text = yaml_dump_typed(scenario, schema=config.Scenario, child_name=scenario_name)
    return hashlib.sha1(_without_later_defaults(text).encode()).hexdigest()[:12]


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
        if key in _LATER_DEFAULTS and yaml.safe_load("".join(
                s[2:] for s in section)).get(key) == _LATER_DEFAULTS[key]:
            continue
        kept.extend(section)
    return "".join(kept)


#: The scenario keys added after the first studies, at their defaults: a run that leaves them
#: so hashes as it did before they existed (``--resume`` of an older results.csv).
_LATER_DEFAULTS = {"preset": "none", "barriers": {"range": 0.0},
                   "route": dataclasses.asdict(config.Route())}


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
                    if isinstance(kind, random_workspace.CorridorConfig):  # more than obstacles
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


def run_one(run: Run) -> dict:
    """Loads and simulates one run; returns its row (``run_id``, parameters, summary)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", config.ScenarioWarning)  # the plan reported them
        scenario = config.load_scenario(run.scenario_file, run.scenario_name, run.scenario_text)
    if run_id(run.scenario_name, scenario) != run.run_id:
        raise SweepError(f"run {run.run_id}: {run.scenario_file} changed since the sweep began")
    from lbcs_drake.run.simulate import simulate

    result = simulate(
        scenario, run.scenario_name, progress=False, max_wall_time=run.max_wall_time,
        crosscheck=run.crosscheck,
    )
    if run.keep_dir:
        result.save(run.keep_dir)
        plotting.save_figures(result, run.keep_dir)
    return {
        "run_id": run.run_id,
        **run.parameters,
        "scenario_text": run.scenario_text,
        **result.summary,
    }


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C


_TICK = 5.0  # seconds between redraws of the progress bar while no run finishes


class _LocalPool:
    """A process pool of ``spawn``ed workers (no Drake state is forked), fed one run per idle
    worker, so that the runs in flight are the runs actually running."""

    def __init__(self, runs: list[Run], workers: int):
        context = multiprocessing.get_context("spawn")
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=context, initializer=_ignore_sigint
        )
        self._queue = collections.deque(runs)
        self._futures = {}
        for _ in range(min(workers, len(runs))):
            self._submit()

    def _submit(self):
        if self._queue:
            run = self._queue.popleft()
            try:
                self._futures[self._pool.submit(run_one, run)] = run
            except concurrent.futures.BrokenExecutor:  # a worker died: its run reports it
                self._queue.clear()  # the rest stay to do; --resume runs them

    def results(self, tick: float = _TICK):
        """Yields (run, row or exception) as runs finish, skipping those already yielded,
        and (None, None) after ``tick`` seconds without one."""
        while self._futures:
            done, _ = concurrent.futures.wait(
                list(self._futures), tick, return_when=concurrent.futures.FIRST_COMPLETED
            )
            if not done:
                yield None, None
            for future in done:
                run = self._futures.pop(future)
                self._submit()
                yield run, future.exception() or future.result()

    def cancel(self) -> int:
        """Drops the runs not started; returns how many are still running."""
        self._queue.clear()
        return len(self._futures)

    def close(self, abandon: bool = False):
        if abandon:
            # Python 3.14's terminate_workers(); before it, the pool's processes directly.
            terminate = getattr(self._pool, "terminate_workers", None)
            if terminate is not None:
                terminate()
            else:
                for process in list(getattr(self._pool, "_processes", {}).values()):
                    process.terminate()
        self._pool.shutdown(wait=not abandon, cancel_futures=True)


class _DaskPool:
    """The same runs on an existing Dask distributed cluster (``distributed.Client``)."""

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
            for future in done:
                run = self._futures.pop(future)
                if future.status != "cancelled":
                    yield run, future.exception() or future.result()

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
        row = {key: _cell(value) for key, value in row.items()}
        if not self.header:
            self.header = list(row)
            csv.writer(self._file).writerow(self.header)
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

    Raises:
        SweepError: ``results.csv`` exists and neither ``resume`` nor ``overwrite`` is given.
    """
    out = Path(output_dir)
    path = out / RESULTS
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


def _number(cell: str) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


_pyplot = plotting._pyplot  # matplotlib.pyplot, Agg unless a backend was chosen already


def _grid_figures(out: Path, plan: Plan, rows: list[dict]) -> list[Path]:
    """Success rate and time to converge against each swept key; a heat map for two keys."""
    import numpy as np

    plt = _pyplot()
    written = []
    labels = [[_cell(v) for v in values] for _, values in plan.grid]

    def cells(key, value):
        return [r for r in rows if r[key] == value]

    fig, axes = plt.subplots(1, len(plan.grid), figsize=(4.5 * len(plan.grid), 3.6), squeeze=False)
    for ax, (key, _), names in zip(axes[0], plan.grid, labels):
        rate = [
            np.mean([r["outcome"] == "converged" for r in cells(key, v)] or [np.nan]) for v in names
        ]
        ax.bar(range(len(names)), rate, color="tab:green")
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
    for ax, (key, _), names in zip(axes[0], plan.grid, labels):
        for i, v in enumerate(names):
            t = [_number(r["time_to_converge"]) for r in cells(key, v)]
            t = [x for x in t if math.isfinite(x)]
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
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    plt = _pyplot()
    (kx, _), (ky, _) = plan.grid
    shape = (len(labels[1]), len(labels[0]))
    cells = {
        (j, i): [r for r in rows if r[kx] == vx and r[ky] == vy]
        for (j, vy), (i, vx) in itertools.product(enumerate(labels[1]), enumerate(labels[0]))
    }
    single = all(len(here) <= 1 for here in cells.values())
    fig, ax = plt.subplots(figsize=(1.3 * shape[1] + 3.0, 0.9 * shape[0] + 1.8))
    if single:  # one run per cell: its outcome's colour, lightened
        image = np.ones((*shape, 3))
        for (j, i), here in cells.items():
            if here:
                image[j, i] = 0.45 + 0.55 * np.array(to_rgb(_OUTCOME_COLOURS[here[0]["outcome"]]))
        ax.imshow(image, origin="lower", aspect="auto")
        from lbcs_drake.run.simulate import OUTCOMES

        found = {here[0]["outcome"] for here in cells.values() if here}
        present = [o for o in OUTCOMES if o in found]
        handles = [
            Patch(color=0.45 + 0.55 * np.array(to_rgb(_OUTCOME_COLOURS[o])), label=o)
            for o in present
        ]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        rate = np.full(shape, np.nan)
        for (j, i), here in cells.items():
            if here:
                rate[j, i] = np.mean([r["outcome"] == "converged" for r in here])
        shown = ax.imshow(rate, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        fig.colorbar(shown, ax=ax, label="success rate")
    for (j, i), here in cells.items():
        if len(here) == 1:
            t = _number(here[0]["time_to_converge"])
            text = f"{t:.0f} s" if math.isfinite(t) else here[0]["outcome"].replace("_", "\n")
        else:
            text = f"{sum(r['outcome'] == 'converged' for r in here)}/{len(here)}"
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


def _workspace_figures(out: Path, plan: Plan, rows: list[dict]) -> list[Path]:
    """The outcome counts and the distribution of the minimum clearance."""
    from lbcs_drake.run.simulate import OUTCOMES

    plt = _pyplot()
    counts = collections.Counter(r["outcome"] for r in rows)
    names = [o for o in OUTCOMES if counts[o]]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    bars = ax.bar(names, [counts[o] for o in names], color=[_OUTCOME_COLOURS[o] for o in names])
    ax.bar_label(bars)
    ax.margins(y=0.12)
    ax.set(ylabel="runs", title=f"{plan.scenario_name}: {len(rows)} random workspaces")
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    written = [save_figure(fig, out / "outcomes.png")]

    fig, ax = plt.subplots(figsize=(6, 3.6))
    values = [
        [c for r in rows if r["outcome"] == o if math.isfinite(c := _number(r["min_clearance"]))]
        for o in names
    ]
    ax.hist(values, bins=25, stacked=True, label=names, color=[_OUTCOME_COLOURS[o] for o in names])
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
