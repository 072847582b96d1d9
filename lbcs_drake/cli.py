"""The ``lbcs-drake`` command line: parse, load, call — nothing else."""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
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
    simulate.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    return parser


def _write_outputs(result, output_dir: Path, figures: bool) -> None:
    """Writes into a temporary sibling folder, then moves it into place (never half-written)."""
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.", dir=output_dir.parent))
    try:
        result.save(staging)
        if figures:
            from lbcs_drake import plotting

            plotting.save_figures(result, staging)
        if output_dir.exists():
            shutil.rmtree(output_dir)
        staging.rename(output_dir)
    finally:
        if staging.exists():
            shutil.rmtree(staging)


def _simulate(args) -> int:
    scenario = config.load_scenario(args.scenario_file, args.scenario_name, args.scenario_text)
    output_dir = args.output_dir or Path("output") / args.scenario_name
    if output_dir.exists() and not args.overwrite:
        print(
            f"lbcs-drake: error: {output_dir} exists; pass --overwrite to replace it",
            file=sys.stderr,
        )
        return 2
    from lbcs_drake.simulate import simulate

    result = simulate(scenario, args.scenario_name, progress=not args.quiet)
    _write_outputs(result, output_dir, figures=not args.no_figures)
    summary = result.summary
    print(
        f"{args.scenario_name} ({summary['two_step']}): {summary['outcome']} — "
        f"{summary['message']}; results in {output_dir}"
    )
    return 0


def main(argv=None) -> int:
    """Entry point of the ``lbcs-drake`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["simulate", *(argv or [])])
    try:
        if args.command == "simulate":
            return _simulate(args)
    except config.ScenarioError as error:
        print(f"lbcs-drake: error: {error}", file=sys.stderr)
        return 2
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
