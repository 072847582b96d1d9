"""The ``lbcs-drake`` command line: parse, load, call — nothing else."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import warnings
from pathlib import Path

from lbcs_drake import config


def _add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario_file",
        type=Path,
        default=None,
        help=f"YAML file of named scenarios (default: {config.DEFAULT_SCENARIO_FILE})",
    )
    parser.add_argument(
        "--scenario_name",
        default=config.DEFAULT_SCENARIO_NAME,
        help="which scenario of the file (default: %(default)s)",
    )
    parser.add_argument(
        "--scenario_text",
        default=None,
        help="YAML merged over the named scenario, e.g. "
        "'{two_step: exact, simulation: {duration: 50}}'",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lbcs-drake",
        description="The Lyapunov-based control scheme for a 3D mobile manipulator, in Drake.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    simulate = commands.add_parser(
        "simulate", help="run a scenario and write its summary, trajectory and figures"
    )
    _add_scenario_arguments(simulate)
    simulate.add_argument(
        "--output_dir",
        type=Path,
        default=None,
        help="where to write the results (default: output/<scenario_name>)",
    )
    simulate.add_argument(
        "--overwrite", action="store_true", help="replace an existing output folder"
    )
    simulate.add_argument("--no_figures", action="store_true", help="skip the PNG figures")
    simulate.add_argument(
        "--quiet", action="store_true", help="no progress line or notes on stderr"
    )
    simulate.add_argument(
        "--meshcat", action="store_true",
        help="show the run live in Meshcat (prints the URL; from a terminal, keeps serving "
        "after the run until Enter or Ctrl-C)",
    )
    simulate.add_argument(
        "--no_replay", action="store_true", help="skip replay.html, the Meshcat recording"
    )
    simulate.add_argument(
        "--max_wall_time", type=float, default=None, metavar="SECONDS",
        help="end the run after this wall time, as outcome wall_time_limit (default: no limit)",
    )
    simulate.add_argument(
        "--crosscheck", choices=("closest", "full", "off"), default="closest",
        help="compare our distances with Drake's at every obstacle's closest approach and a sparse grid of the logged states (closest, the default), at every logged state (full), or not at all (off)"
    )
    _add_diagram_and_gallery(commands)
    _add_sweep(commands)
    _add_stability(commands)
    return parser


def _add_stability(commands) -> None:
    stability = commands.add_parser(
        "stability",
        help="run a scenario and linearize the closed loop at the goal it reaches: "
        "eigenvalues, the equilibrium set's directions, the slowest decay rate",
    )
    _add_scenario_arguments(stability)


def _add_sweep(commands) -> None:
    sweep = commands.add_parser(
        "sweep", help="run a grid of parameters or random workspaces over one scenario"
    )
    _add_scenario_arguments(sweep)
    sweep.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a dotted scenario key and its values, e.g. gains.convergence=10,12.5,15; "
        "repeat for the cartesian product",
    )
    sweep.add_argument(
        "--random_workspaces", type=int, default=0, metavar="N",
        help="also draw N random feasible obstacle fields (crossed with the grid)",
    )
    sweep.add_argument("--seed", type=int, default=0, help="seed of the random fields")
    sweep.add_argument(
        "--field", default=None, metavar="YAML",
        help="the fields' kind and sizes, e.g. '{max_spheres: 8, max_rods: 20}' or "
        "'{kind: corridor, fill: 0.1}' (default: the random kind's sizes)",
    )
    sweep.add_argument(
        "--output_dir", type=Path, default=None,
        help="where results.csv and the figures go (default: output/sweep-<scenario_name>)",
    )
    sweep.add_argument("--resume", action="store_true", help="skip the rows already written")
    sweep.add_argument("--overwrite", action="store_true", help="start results.csv again")
    sweep.add_argument(
        "--keep_runs", action="store_true", help="keep each run's output folder in runs/<run_id>"
    )
    sweep.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: the cores)"
    )
    sweep.add_argument(
        "--dask_scheduler", default=None, metavar="ADDRESS",
        help="run on this Dask distributed scheduler, e.g. tcp://10.0.0.5:8786",
    )
    sweep.add_argument("--no_figures", action="store_true", help="skip the PNG figures")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    sweep.add_argument(
        "--max_wall_time", type=float, default=None, metavar="SECONDS",
        help="stop a run after this wall time, as outcome wall_time_limit",
    )
    sweep.add_argument(
        "--crosscheck", choices=("closest", "full", "off"), default="closest",
        help="each run's distance cross-check, as for simulate (default: closest)"
    )


def _add_diagram_and_gallery(commands) -> None:
    diagram = commands.add_parser(
        "diagram", help="write the system diagram as diagrams/<scenario_name>.dot and .svg"
    )
    _add_scenario_arguments(diagram)
    diagram.add_argument(
        "--all", action="store_true", help="every scenario of the file, not only the named one"
    )
    diagram.add_argument(
        "--output_dir", type=Path, default=None, help="where to write (default: diagrams/)"
    )
    diagram.add_argument("--no_svg", action="store_true", help="only the .dot text")
    gallery = commands.add_parser(
        "gallery", help="regenerate the figures of every paper scenario and docs/gallery.md"
    )
    gallery.add_argument(
        "--scenario_file", type=Path, default=None, help="YAML file of the paper's scenarios"
    )
    gallery.add_argument(
        "--output_dir", type=Path, default=None, help="the figures' folder (default: docs/figures)"
    )
    gallery.add_argument("--short", action="store_true", help="3 s runs, for a smoke test")


def _error(message: str) -> None:
    print(f"lbcs-drake: error: {' '.join(str(message).split())}", file=sys.stderr)


class _NoteHandler(logging.Handler):
    """The library's notes at INFO (e.g. the compiled kernel's build, before its wait) as
    ``lbcs-drake: <note>`` lines on the stderr of the moment (a test's capture too)."""

    def emit(self, record):
        print(f"lbcs-drake: {record.getMessage()}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _showing_notes(enabled: bool):
    """Shows the ``lbcs_drake`` loggers' INFO notes on stderr for the block, unless not
    ``enabled`` (``--quiet``)."""
    if not enabled:
        yield
        return
    logger = logging.getLogger("lbcs_drake")
    handler, level = _NoteHandler(logging.INFO), logger.level
    logger.addHandler(handler)
    if not logger.isEnabledFor(logging.INFO):
        logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


class _CtrlC:
    """Ctrl-C (SIGINT) during a run and its output, so that an interrupt loses nothing.

    The first Ctrl-C while the simulation runs stops it (``simulate`` keeps everything up to
    then). A Ctrl-C after that, or any while the outputs are written (``writing``), is
    deferred until the output folder is complete; one more abandons the folder.
    """

    def __init__(self):
        self.writing = False
        self.stopped = False  # the run was stopped by a Ctrl-C
        self.deferred = False  # a Ctrl-C came while finishing; the exit code says so

    def __call__(self, signum, frame):
        if not (self.writing or self.stopped):
            self.stopped = True
            raise KeyboardInterrupt
        if not self.deferred:
            self.deferred = True
            print("lbcs-drake: finishing the output folder (Ctrl-C again to abandon it)",
                  file=sys.stderr)
            return
        raise KeyboardInterrupt


@contextlib.contextmanager
def _handling_ctrl_c():
    """Installs a :class:`_CtrlC` as the SIGINT handler for the block (main thread only)."""
    handler = _CtrlC()
    if threading.current_thread() is not threading.main_thread():
        yield handler
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield handler
    finally:
        signal.signal(signal.SIGINT, previous)


def _write_folder(output_dir: Path, overwrite: bool, fill) -> Path:
    """Writes a run's folder into a hidden temporary sibling folder, then moves it into place.

    A half-written folder therefore never bears the output's name: a failure, or a second
    Ctrl-C (the first is deferred until the folder is complete), removes the temporary folder.

    Args:
        output_dir: where the folder goes.
        overwrite: replace an existing ``output_dir``. Otherwise, when one has appeared since
            the run began, the results go to a new sibling folder instead of being lost.
        fill: called with the temporary folder; writes the run's files into it.

    Returns:
        The folder written: ``output_dir``, or the new sibling.
    """
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.", dir=output_dir.parent))
    try:
        umask = os.umask(0)
        os.umask(umask)
        staging.chmod(0o777 & ~umask)  # mkdtemp's folder is private (0700); a folder is not
        fill(staging)
        if output_dir.exists() and not overwrite:
            output_dir = Path(tempfile.mkdtemp(prefix=f"{output_dir.name}-", dir=output_dir.parent))
            output_dir.rmdir()
        if output_dir.exists():  # move the old folder aside first: one rename replaces it
            old = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.old.", dir=output_dir.parent))
            old.rmdir()
            output_dir.rename(old)
            staging.rename(output_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            staging.rename(output_dir)
        return output_dir
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def _write_outputs(
    result, output_dir: Path, figures: bool, overwrite: bool = True, replay: bool = False,
    worker=None,
) -> Path:
    """Writes a single robot's run as :func:`_write_folder` does.

    Args:
        result: the SimulationResult.
        output_dir: where the folder goes.
        figures: also write the PNG figures.
        overwrite: replace an existing ``output_dir`` (:func:`_write_folder`).
        replay: also write ``replay.html``, the self-contained Meshcat recording.
        worker: a ``plotting.FigureWorker`` started before the run to draw the figures; None:
            one is started here on a machine with two cores or more.

    Returns:
        The folder written: ``output_dir``, or the new sibling.
    """

    def fill(staging: Path) -> None:
        if not figures:
            _write_data_and_replay(result, staging, replay)
            return
        from lbcs_drake.views import plotting

        # the figures in forked processes while the replay and the data are written here
        with plotting.drawing_figures(result, staging, processes=FIGURE_PROCESSES,
                                      worker=worker):
            _write_data_and_replay(result, staging, replay)
        if result.summary.get("outcome") == "stalled" and plotting.has_lyapunov(result):
            # what holds the robot (E16); a controller without L has no such forces
            plotting.save_figure(plotting.plot_stall(result), staging / "stall.png")

    return _write_folder(output_dir, overwrite, fill)


def _write_team_outputs(result, output_dir: Path, figures: bool, overwrite: bool,
                        replay: bool = False) -> Path:
    """Writes a team's run (``TeamResult.save``, ``replay.html`` if ``replay``, and the
    team's figures if ``figures``) as :func:`_write_folder` does; returns the folder
    written."""

    def fill(staging: Path) -> None:
        _write_data_and_replay(result, staging, replay)
        if figures:
            from lbcs_drake.views import team

            team.save_team_figures(result, staging)

    return _write_folder(output_dir, overwrite, fill)


#: How many processes draw the figures of ``simulate`` (one per core, at most two: on two
#: cores the replay is written beside them).
FIGURE_PROCESSES = min(2, os.cpu_count() or 1)


def _write_data_and_replay(result, folder: Path, replay: bool) -> None:
    """The summary, trajectory and scenario, and ``replay.html`` if asked for."""
    result.save(folder)
    if replay:
        from lbcs_drake.views import replay as replays

        replays.save_replay(result, folder / "replay.html")


def _simulate(args) -> int:
    scenario = config.load_scenario(args.scenario_file, args.scenario_name, args.scenario_text)
    output_dir = args.output_dir or Path("output") / args.scenario_name
    if output_dir.exists() and not output_dir.is_dir():
        _error(f"{output_dir} exists and is not a folder")
        return 2
    if output_dir.exists() and not args.overwrite:
        _error(f"{output_dir} exists; pass --overwrite to replace it")
        return 2
    if scenario.robots:
        return _simulate_team(args, scenario, output_dir)
    from lbcs_drake.run.simulate import simulate

    worker = _figure_worker(not args.no_figures)
    try:
        return _simulate_and_write(args, scenario, output_dir, simulate, worker)
    finally:
        if worker is not None:
            worker.close()


def _figure_worker(figures: bool):
    """A process that imports matplotlib while the run simulates, to draw its figures; None
    without figures, on one core, or where processes cannot be forked."""
    if not figures:
        return None
    from lbcs_drake.views import plotting

    return plotting.FigureWorker.start(FIGURE_PROCESSES)


def _simulate_and_write(args, scenario, output_dir: Path, simulate, worker) -> int:
    meshcat = _live_meshcat() if args.meshcat else None
    try:
        with _handling_ctrl_c() as ctrl_c:
            result = simulate(
                scenario, args.scenario_name, progress=not args.quiet, meshcat=meshcat,
                max_wall_time=args.max_wall_time, crosscheck=args.crosscheck,
            )
            ctrl_c.writing = True
            written = _write_outputs(
                result, output_dir, not args.no_figures, args.overwrite, not args.no_replay,
                worker=worker,
            )
    except OSError as error:
        _error(f"cannot write the results to {output_dir}: {error}")
        return 1
    summary = result.summary
    return _report(f"{args.scenario_name} ({summary['two_step']})", result, written,
                   output_dir, meshcat, ctrl_c)


def _report(label: str, result, written: Path, output_dir: Path, meshcat, ctrl_c) -> int:
    """Prints a run's outcome line, serves its replay with ``--meshcat``, and returns the exit
    code: 1 if the results went elsewhere, 130 if interrupted, else 0."""
    summary = result.summary
    print(f"{label}: {summary['outcome']} — {summary['message']}; results in {written}")
    if meshcat is not None:
        _keep_serving(result, meshcat)
    if written != output_dir:
        _error(f"{output_dir} appeared during the run; the results are in {written} instead")
        return 1
    return 130 if ctrl_c.deferred or summary["outcome"] == "interrupted" else 0


def _simulate_team(args, scenario, output_dir: Path) -> int:
    """Runs a scenario's ``robots:`` with ``simulate_team`` and writes its folder: the
    summary, trajectory and scenario, and the team's figures unless ``--no_figures``.

    ``--crosscheck full`` is refused (exit code 2, nothing run); ``replay.html`` is written
    unless ``--no_replay``; ``--meshcat`` shows the run live, then serves its replay.
    """
    if args.crosscheck == "full":
        _error("--crosscheck full: a team's distances are compared at the closest approaches "
               "and a sparse grid only; use --crosscheck closest or off")
        return 2
    from lbcs_drake.run.team import simulate_team

    meshcat = _live_meshcat() if args.meshcat else None
    try:
        with _handling_ctrl_c() as ctrl_c:
            result = simulate_team(scenario, args.scenario_name, max_wall_time=args.max_wall_time,
                                   crosscheck=args.crosscheck != "off", meshcat=meshcat)
            ctrl_c.writing = True
            written = _write_team_outputs(result, output_dir, not args.no_figures,
                                          args.overwrite, not args.no_replay)
    except OSError as error:
        _error(f"cannot write the results to {output_dir}: {error}")
        return 1
    summary = result.summary
    return _report(f"{args.scenario_name} ({summary['robots']} robots, "
                   f"{summary['converged_robots']} converged)", result, written, output_dir,
                   meshcat, ctrl_c)


def _live_meshcat():
    """A Meshcat server for ``--meshcat``, its URL printed."""
    from lbcs_drake.systems import visualization

    meshcat = visualization.start_meshcat()
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    return meshcat


def _keep_serving(result, meshcat) -> None:
    """Loads the replay into the live Meshcat and, from a terminal, waits for Enter or Ctrl-C.

    Never blocks when standard input is not a terminal.
    """
    from lbcs_drake.views import replay

    if hasattr(result, "robot_count"):  # a team's run.team.TeamResult
        replay.record_team_replay(result, meshcat)
    else:
        replay.record_replay(result, meshcat)
    if not sys.stdin.isatty():
        return
    print(f"Meshcat is serving the replay at {meshcat.web_url()}; press Enter (or Ctrl-C) to quit.")
    try:
        sys.stdin.readline()
    except KeyboardInterrupt:
        pass


def _diagram(args) -> int:
    from lbcs_drake.views import rendering

    if args.all:
        scenarios = config.load_scenarios(args.scenario_file or config.DEFAULT_SCENARIO_FILE)
    else:
        scenario = config.load_scenario(args.scenario_file, args.scenario_name, args.scenario_text)
        scenarios = {args.scenario_name: scenario}
    for name, scenario in scenarios.items():
        paths = rendering.write_diagram(scenario, name, args.output_dir, svg=not args.no_svg)
        print(f"{name}: " + ", ".join(map(str, paths)))
    return 0


def _gallery(args) -> int:
    from lbcs_drake.views.gallery import run_gallery

    run_gallery(args.output_dir, args.scenario_file, short=args.short, progress=True)
    return 0


def _sweep(args) -> int:
    from lbcs_drake.studies import sweep

    try:
        plan = sweep.plan_sweep(args.scenario_file, args.scenario_name, args.scenario_text,
                                args.grid, args.random_workspaces, args.seed, args.field)
        report = sweep.run_sweep(
            plan, args.output_dir or Path("output") / f"sweep-{args.scenario_name}",
            workers=args.workers, dask_scheduler=args.dask_scheduler, resume=args.resume,
            overwrite=args.overwrite, keep_runs=args.keep_runs, figures=not args.no_figures,
            progress=not args.quiet, max_wall_time=args.max_wall_time,
            crosscheck=args.crosscheck,
        )
    except sweep.SweepError as error:
        _error(error)
        return 2
    for failure in report.failures:
        _error(failure)
    outcomes = ", ".join(f"{k} {v}" for k, v in report.counts.most_common())
    print(f"sweep {args.scenario_name}: {sum(report.counts.values())}/{report.total} runs "
          f"({report.new} new): {outcomes or 'none'}; results in {report.results}")
    return report.exit_code


def _stability(args) -> int:
    from lbcs_drake.run.stability import stability

    scenario = config.load_scenario(args.scenario_file, args.scenario_name, args.scenario_text)
    print(f"{args.scenario_name}: " + stability(scenario).table())
    return 0


def main(argv=None) -> int:
    """Entry point of the ``lbcs-drake`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["simulate", *(argv or [])])
    with warnings.catch_warnings(), _showing_notes(not getattr(args, "quiet", False)):
        warnings.showwarning = _one_line_warnings(warnings.showwarning)
        try:
            if args.command == "simulate":
                return _simulate(args)
            if args.command == "diagram":
                return _diagram(args)
            if args.command == "gallery":
                return _gallery(args)
            if args.command == "sweep":
                return _sweep(args)
            if args.command == "stability":
                return _stability(args)
        except config.ScenarioError as error:
            _error(error)
            return 2
        except KeyboardInterrupt:
            print("lbcs-drake: interrupted; nothing written", file=sys.stderr)
            return 130
    parser.print_help()
    return 2


def _one_line_warnings(show):
    """A ``warnings.showwarning`` printing a ScenarioWarning as one line, others with ``show``."""

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, config.ScenarioWarning):
            print(f"lbcs-drake: warning: {message}", file=sys.stderr)
        else:
            show(message, category, filename, lineno, file, line)

    return showwarning


if __name__ == "__main__":
    sys.exit(main())
