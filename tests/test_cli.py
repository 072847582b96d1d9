"""Tests of the command line: one-line errors with exit code 2, and runs that lose nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lbcs_drake import cli, config

PAPER = config.DEFAULT_SCENARIO_FILE
FIGURES = ("trajectory.png", "controls.png", "angles.png", "lyapunov.png", "clearance.png")


def _main(capsys, *argv):
    code = cli.main(["simulate", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("lbcs-drake: error: ") and "Traceback" not in err
    return lines[0]


# ---- every class of bad input: exit code 2 and one line naming file, scenario and field ----

_FILE_ERRORS = [
    ("foo: {robot: {axle_distance: 5\n", "foo", "YAML syntax error (line 2"),
    ("", "foo", "expected a mapping, got an empty document"),
    ("foo: {}\n", "bar", "no scenario 'bar' (available: foo)"),
    ("foo: {colour: red}\n", "foo", "scenario 'foo': colour: unknown key"),
    ("foo: {rods: [{start: [0, 0, 0], end: [0, 0, 1]}]}\n", "foo", "scenario 'foo': rods[0]: missing radius"),
    ("foo: {robot: {axle_distance: five}}\n", "foo", "robot.axle_distance: expected a number, got 'five'"),
    ("foo: {robot: {axle_distance: 1%s}}\n" % ("0" * 400), "foo", "robot.axle_distance: expected a number"),
    ("foo: &a {robot: *a}\n", "foo", "YAML nested too deeply (or a recursive alias)"),
]


@pytest.mark.parametrize("text, name, problem", _FILE_ERRORS)
def test_a_bad_file_is_one_line_and_exit_code_2(tmp_path, capsys, text, name, problem):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    code, _out, err = _main(capsys, "--scenario_file", path, "--scenario_name", name,
                           "--output_dir", tmp_path / "out")
    assert code == 2
    line = _one_error_line(err)
    assert line.startswith(f"lbcs-drake: error: {path}: ") and problem in line, line
    assert not (tmp_path / "out").exists()


def test_an_unknown_scenario_lists_the_available_ones(tmp_path, capsys):
    code, _, err = _main(capsys, "--scenario_name", "scenario9", "--output_dir", tmp_path / "o")
    line = _one_error_line(err)
    assert code == 2 and "no scenario 'scenario9' (available: scenario1, scenario2, scenario3" in line


_TEXT_ERRORS = [
    # unknown keys, wrong types, wrong lengths, NaN and infinity
    ("{robot: {axel_distance: 5.0}}", "robot.axel_distance: unknown key"),
    ("{two_step: 3}", "two_step: expected a str, got 3"),
    ("{robot: {link_lengths: [6.0, 6.0, 6.0]}}", "start.link_angles_deg: must have 3 entries, got 2"),
    ("{start: {position: [1.0, 2.0, 3.0]}}", "start.position: must have 2 entries, got 3"),
    ("{goal: {end_effector_target: [1.0, 2.0]}}", "goal.end_effector_target: must have 3 entries"),
    ("{rods: [{start: [0.0, 3.0], end: [0.0, 3.0, 4.0], radius: 2.0}]}", "rods[0].start: must have 3"),
    ("{start: {heading_deg: .nan}}", "start.heading_deg: must be finite, got nan"),
    ("{goal: {end_effector_target: [15.0, -10.0, .inf]}}", "goal.end_effector_target[2]: must be finite"),
    # non-positive lengths, radii, limits, gains, durations; the steering angle; c
    ("{robot: {link_lengths: [6.0, -1.0]}}", "robot.link_lengths[1]: must be positive, got -1.0"),
    ("{robot: {axle_length: 0.0}}", "robot.axle_length: must be positive"),
    ("{rods: [{start: [0.0, 3.0, 0.0], end: [0.0, 3.0, 4.0], radius: 0.0}]}", "rods[0].radius: must be positive"),
    ("{spheres: [{center: [0.0, 0.0, 1.0], radius: -2.0}]}", "spheres[0].radius: must be positive"),
    ("{limits: {max_speed: 0.0}}", "limits.max_speed: must be positive"),
    ("{limits: {max_joint_speed: -1.0}}", "limits.max_joint_speed: must be positive"),
    ("{gains: {rod_avoidance: 0.0}}", "gains.rod_avoidance: must be positive"),
    ("{simulation: {duration: 0.0}}", "simulation.duration: must be positive"),
    ("{simulation: {log_period: -0.1}}", "simulation.log_period: must be positive"),
    ("{limits: {max_steering_angle_deg: 0.0}}", "limits.max_steering_angle_deg: must be positive"),
    ("{limits: {max_steering_angle_deg: 95.0}}", "limits.max_steering_angle_deg: must be in (0, 90)"),
    ("{goal: {switch_distance: 0.0}}", "goal.switch_distance: must be positive"),
    ("{goal: {switch_distance: -1.0}}", "goal.switch_distance: must be positive"),
    ("{two_step: both}", "two_step: must be one of exact, gain_scheduled, latched, got 'both'"),
    ("{simulation: {simulator_config: {integration_scheme: rk4}}}",
     "simulation.simulator_config.integration_scheme: must be one of"),
    # a start outside D
    ("{start: {position: [-2.0, 3.0]}}", "start: platform side 'front' is 0.5 ft inside rod 1"),
    ("{start: {link_angles_deg: [200.0, -45.0]}}",
     "start.link_angles_deg[0]: θ1(0) = 200° is outside (0°, 180°)"),
    ("{robot: {link_lengths: [6.0, 3.0, 3.0]}, start: {link_angles_deg: [90.0, 30.0, 220.0]}}",
     "start.link_angles_deg[2]: links 2 and 3 fold back"),
    ("{start: {position: [-19.0, 10.0]}}", "start.position: the platform's rear-right corner is"),
    ("{start: {link_angles_deg: [10.0, -90.0]}}", "start: the end of link 2 is 3.96 ft below the floor"),
    # an unreachable goal
    ("{goal: {end_effector_target: [25.0, -10.0, 8.8]}}",
     "goal.end_effector_target: (25, -10, 8.8) is outside the workspace"),
    ("{goal: {end_effector_target: [15.0, -10.0, 13.5]}, workspace: {height: 20.0}}",
     "goal.end_effector_target: height p3 = 13.5 ft is not below a + Σℓ = 13 ft"),
    ("{goal: {pseudo_target: [0.0, -10.0]}}", "goal.pseudo_target: (0, -10) is outside the neighbourhood 𝒩"),
    ("{goal: {pseudo_target: [1.0, 3.0], end_effector_target: [4.0, 3.0, 5.0]}}",
     "goal.pseudo_target: the pseudo-target disc (radius c = 1 ft"),
    ("{goal: {pseudo_target: [0.0, -1.0], end_effector_target: [0.0, 3.0, 3.0]}}",
     "goal.end_effector_target: (0, 3, 3) is 2 ft inside rod 1"),
]


@pytest.mark.parametrize("text, problem", _TEXT_ERRORS)
def test_a_bad_scenario_is_one_line_and_exit_code_2(tmp_path, capsys, text, problem):
    code, out, err = _main(capsys, "--scenario_name", "scenario1", "--scenario_text", text,
                           "--output_dir", tmp_path / "out")
    assert code == 2 and out == ""
    line = _one_error_line(err)
    assert line.startswith(f"lbcs-drake: error: {PAPER}: scenario 'scenario1': "), line
    assert problem in line, line
    assert not (tmp_path / "out").exists()


def test_a_reach_warning_is_one_line_and_does_not_stop(tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()  # so that the command stops right after loading
    text = "{goal: {pseudo_target: [19.0, -10.0]}}"
    code, _, err = _main(capsys, "--scenario_text", text, "--output_dir", out_dir)
    warning, error = err.strip().splitlines()
    assert warning.startswith(f"lbcs-drake: warning: {PAPER}: scenario 'scenario1': goal: no pose")
    assert error == f"lbcs-drake: error: {out_dir} exists; pass --overwrite to replace it"
    assert code == 2


# ---- the output folder ---------------------------------------------------------------------


def test_an_existing_output_folder_is_refused_and_left_alone(tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "mine.txt").write_text("keep")
    code, _, err = _main(capsys, "--output_dir", out_dir, "--quiet")
    assert code == 2
    assert _one_error_line(err) == f"lbcs-drake: error: {out_dir} exists; pass --overwrite to replace it"
    assert (out_dir / "mine.txt").read_text() == "keep"


def test_an_output_path_that_is_a_file_is_refused(tmp_path, capsys):
    path = tmp_path / "out"
    path.write_text("a file")
    code, _, err = _main(capsys, "--output_dir", path, "--overwrite", "--quiet")
    assert code == 2 and "exists and is not a folder" in _one_error_line(err)
    assert path.read_text() == "a file"


def _no_staging_left(parent: Path):
    assert [p.name for p in parent.iterdir() if p.name.startswith(".")] == []


def test_overwrite_replaces_the_folder(tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "old.txt").write_text("old")
    code, out, _ = _main(capsys, "--output_dir", out_dir, "--overwrite", "--quiet", "--no_figures",
                         "--no_replay", "--scenario_text", "{simulation: {duration: 0.3}}")
    assert code == 0 and "time_limit" in out
    assert not (out_dir / "old.txt").exists()
    assert json.loads((out_dir / "summary.json").read_text())["outcome"] == "time_limit"
    _no_staging_left(tmp_path)


def _assert_complete(out_dir: Path, outcome: str, figures=True):
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["outcome"] == outcome, summary["message"]
    with np.load(out_dir / "trajectory.npz") as data:
        assert len(data["time"]) >= 1 and data["state"].shape[0] == len(data["time"])
        assert data["time"][-1] == pytest.approx(summary["final_time"])
    assert config.load_scenario(out_dir / "scenario.yaml", summary["scenario"])
    if figures:
        for name in FIGURES:
            assert (out_dir / name).stat().st_size > 0, name
    return summary


@pytest.mark.parametrize(
    "text, outcome",
    [
        # a fixed step of 0.5 s crosses the speed barrier (ERRATA E13)
        (("{simulation: {simulator_config: {integration_scheme: explicit_euler, "
         "use_error_control: false, max_step_size: 0.5}}}"), "constraint_violated"),
        # error control cannot meet this accuracy with any step
        ("{simulation: {simulator_config: {accuracy: 1.0e-300}}}", "integrator_failure"),
    ],
)
def test_a_failed_run_still_writes_everything(tmp_path, capsys, text, outcome):
    out_dir = tmp_path / "out"
    code, out, _ = _main(capsys, "--output_dir", out_dir, "--quiet", "--no_replay",
                         "--scenario_text", text)
    assert code == 0 and outcome in out
    _assert_complete(out_dir, outcome)
    _no_staging_left(tmp_path)


class _FakeResult:
    """A SimulationResult stand-in whose save() misbehaves on cue."""

    def __init__(self, on_save):
        self.summary = {"two_step": "latched", "outcome": "time_limit", "message": "fake"}
        self._on_save = on_save

    def save(self, folder):
        (folder / "summary.json").write_text(json.dumps(self.summary))
        self._on_save()
        (folder / "trajectory.npz").write_bytes(b"complete")


def _fake_run(monkeypatch, on_save):
    import lbcs_drake.run.simulate

    monkeypatch.setattr(lbcs_drake.run.simulate, "simulate", lambda *a, **k: _FakeResult(on_save))


def _interrupt():
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)  # let the handler run


def test_ctrl_c_while_writing_finishes_the_folder(tmp_path, capsys, monkeypatch):
    _fake_run(monkeypatch, _interrupt)
    out_dir = tmp_path / "out"
    code, _, err = _main(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay")
    assert code == 130
    assert "finishing the output folder" in err
    assert (out_dir / "trajectory.npz").read_bytes() == b"complete"
    _no_staging_left(tmp_path)


def test_a_second_ctrl_c_after_the_run_stopped_is_deferred(tmp_path, capsys, monkeypatch):
    """Ctrl-C twice: the first stops the run, the second (while simulate() collects the logs)
    must not lose them."""
    import lbcs_drake.run.simulate

    def fake_simulate(*args, **kwargs):
        try:
            _interrupt()  # inside AdvanceTo, where simulate() catches it
        except KeyboardInterrupt:
            pass
        _interrupt()  # while the logs are collected and summarised
        result = _FakeResult(lambda: None)
        result.summary["outcome"] = "interrupted"
        return result

    monkeypatch.setattr(lbcs_drake.run.simulate, "simulate", fake_simulate)
    out_dir = tmp_path / "out"
    code, out, err = _main(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay")
    assert code == 130 and "finishing the output folder" in err and "interrupted" in out
    assert (out_dir / "trajectory.npz").read_bytes() == b"complete"


def test_a_second_ctrl_c_while_writing_abandons_the_folder(tmp_path, capsys, monkeypatch):
    _fake_run(monkeypatch, lambda: (_interrupt(), _interrupt()))
    out_dir = tmp_path / "out"
    code, _, err = _main(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay")
    assert code == 130 and "interrupted; nothing written" in err
    assert not out_dir.exists()
    _no_staging_left(tmp_path)


def test_a_write_failure_is_one_line_and_leaves_no_half_folder(tmp_path, capsys, monkeypatch):
    def full():
        raise OSError(28, "No space left on device")

    _fake_run(monkeypatch, full)
    out_dir = tmp_path / "out"
    code, _, err = _main(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay")
    assert code == 1
    assert "cannot write the results to" in _one_error_line(err) and "No space left" in err
    assert not out_dir.exists()
    _no_staging_left(tmp_path)


def test_a_folder_that_appears_during_the_run_is_not_overwritten(tmp_path, capsys, monkeypatch):
    out_dir = tmp_path / "out"
    _fake_run(monkeypatch, lambda: (out_dir.mkdir(), (out_dir / "theirs.txt").write_text("x")))
    code, _out, err = _main(capsys, "--output_dir", out_dir, "--no_figures", "--no_replay")
    assert code == 1 and "appeared during the run" in _one_error_line(err)
    assert [p.name for p in out_dir.iterdir()] == ["theirs.txt"]
    (kept,) = [p for p in tmp_path.iterdir() if p.name.startswith("out-")]
    assert (kept / "trajectory.npz").read_bytes() == b"complete"


# ---- a real interrupt ----------------------------------------------------------------------

_CHILD = (
    "import runpy, signal, sys; "
    "signal.signal(signal.SIGINT, signal.default_int_handler); "  # even if the parent ignores it
    "sys.argv = ['lbcs-drake', *sys.argv[1:]]; "
    "runpy.run_module('lbcs_drake.cli', run_name='__main__')"
)


def test_ctrl_c_during_a_long_run_leaves_a_complete_folder(tmp_path):
    """scenario1 paced at real time (about 43 s) and stopped by SIGINT 3 s into the run."""
    out_dir = tmp_path / "out"
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, "simulate", "--scenario_name", "scenario1",
         "--output_dir", str(out_dir), "--no_replay",
         "--scenario_text", "{simulation: {simulator_config: {target_realtime_rate: 1.0}}}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        first = child.stderr.readline()  # the progress line of t = 0: the run has begun
        assert first.strip().startswith("t ="), first
        time.sleep(3.0)
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=120)
    finally:
        child.kill()
    assert child.returncode == 130, err
    assert "interrupted" in out
    summary = _assert_complete(out_dir, "interrupted")
    assert 2.0 < summary["final_time"] < 30.0
    _no_staging_left(tmp_path)


@pytest.mark.parametrize("text, outcome", [("{two_step: exact}", "stalled"), ("{}", "converged")])
def test_stall_png_is_written_for_a_stalled_run_only(tmp_path, capsys, text, outcome):
    out_dir = tmp_path / "out"
    code, out, _ = _main(capsys, "--output_dir", out_dir, "--quiet", "--no_replay",
                         "--scenario_text", text)
    assert code == 0
    summary = _assert_complete(out_dir, outcome)
    stall = out_dir / "stall.png"
    if outcome == "stalled":
        assert summary["stall_kind"] == "critical_point"  # the ring trap (ERRATA E11)
        assert "critical point" in out
        assert stall.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and stall.stat().st_size > 10_000
    else:
        assert summary["stall_kind"] is None and summary["stall_forces"] is None
        assert not stall.exists()


@pytest.mark.parametrize("mode", ["full", "closest", "off"])
def test_crosscheck_option_chooses_the_states_compared(tmp_path, capsys, mode):
    out = tmp_path / mode
    code, _, _ = _main(capsys, "--scenario_text", "{simulation: {duration: 3.0}}", "--quiet",
                       "--no_figures", "--no_replay", "--output_dir", out, "--crosscheck", mode)
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    logged = len(np.load(out / "trajectory.npz")["time"])
    if mode == "off":
        assert "distance_crosscheck_ok" not in s
        return
    assert s["distance_crosscheck_ok"] and s["distance_crosscheck_mode"] == mode
    assert s["distance_crosscheck_logged_samples"] == logged
    if mode == "full":
        assert s["distance_crosscheck_samples"] == logged
    else:
        assert s["distance_crosscheck_samples"] < logged


def test_a_bad_crosscheck_mode_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["simulate", "--crosscheck", "some"])
    assert exit_.value.code == 2
    assert "invalid choice: 'some'" in capsys.readouterr().err
