"""Tests of lbcs_drake.views.rendering: diagrams/ holds the diagrams the code builds."""

import shutil
from pathlib import Path

import pytest

from lbcs_drake import cli, config
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.views import rendering

DIAGRAM_DIR = Path(__file__).resolve().parent.parent / "diagrams"
SCENARIOS = list(config.load_scenarios(config.DEFAULT_SCENARIO_FILE))
REGENERATE = "regenerate with: lbcs-drake diagram --all"


@pytest.mark.parametrize("name", SCENARIOS)
def test_committed_dot_is_what_the_code_builds(name):
    committed = DIAGRAM_DIR / f"{name}.dot"
    assert committed.exists(), f"{committed} is missing; {REGENERATE}"
    built = rendering.scenario_graphviz(config.load_scenario(name=name))
    assert committed.read_text(encoding="utf-8") == built, f"{committed} is stale; {REGENERATE}"


@pytest.mark.parametrize("name", SCENARIOS)
def test_committed_svg_exists(name):
    svg = DIAGRAM_DIR / f"{name}.svg"
    assert svg.exists() and "<svg" in svg.read_text(encoding="utf-8")


def test_text_does_not_depend_on_the_systems_built_before():
    scenario = config.load_scenario()
    first = rendering.scenario_graphviz(scenario)
    for _ in range(3):  # every build takes new system ids and new addresses
        build_diagram(scenario)
        assert rendering.scenario_graphviz(scenario) == first


def test_text_names_the_blocks_and_the_loop():
    diagram, _ = build_diagram(config.load_scenario())
    text = rendering.graphviz_text(diagram)
    assert text.startswith("digraph _")
    for name in ("name=plant", "name=controller", "name=state_logger", "lbcs_mobile_manipulator"):
        assert name in text
    # the renumbered ids are 1..k, and the closed loop is there both ways
    edges = [line for line in text.splitlines() if " -> " in line]
    assert edges == sorted(edges)
    plant = next(line for line in text.splitlines() if "name=plant" in line)
    assert plant and any(line.startswith("s1:y0:e -> s2:") for line in edges)
    assert any(line.startswith("s2:y0:e -> s1:") for line in edges)


def test_cli_writes_dot_and_svg(tmp_path, capsys):
    args = ["--scenario_name", "scenario2", "--output_dir", str(tmp_path)]
    if shutil.which("dot") is None:
        args.append("--no_svg")
    assert cli.main(["diagram", *args]) == 0
    dot = tmp_path / "scenario2.dot"
    assert dot.read_text() == rendering.scenario_graphviz(config.load_scenario(name="scenario2"))
    if shutil.which("dot"):
        assert "<svg" in (tmp_path / "scenario2.svg").read_text()
    assert "scenario2" in capsys.readouterr().out


def test_cli_all_writes_every_scenario(tmp_path):
    assert cli.main(["diagram", "--all", "--no_svg", "--output_dir", str(tmp_path)]) == 0
    assert sorted(p.stem for p in tmp_path.glob("*.dot")) == sorted(SCENARIOS)


def test_cli_unknown_scenario_is_an_error(tmp_path, capsys):
    assert cli.main(["diagram", "--scenario_name", "nope", "--output_dir", str(tmp_path)]) == 2
    assert "no scenario 'nope'" in capsys.readouterr().err


def test_missing_dot_program_is_reported(tmp_path, monkeypatch):
    monkeypatch.setattr(rendering.shutil, "which", lambda _: None)
    with pytest.raises(RuntimeError, match="graphviz"):
        rendering.write_diagram(config.load_scenario(), "scenario1", tmp_path)
