"""What a run says while it waits: the compiled kernel's note before its build, printed by the
command line only, and the progress line that moves on a terminal."""

from __future__ import annotations

import io
import logging
import re
import time

import pytest

from lbcs_drake import cli, config
from lbcs_drake.model import kernel
from lbcs_drake.run import monitor
from lbcs_drake.run import simulate as simulate_module


class _Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def test_the_command_line_prints_the_notes_on_stderr(capsys):
    with cli._showing_notes(True):
        kernel.log.info(kernel.BUILD_NOTE)
        logging.getLogger("lbcs_drake.model.kernel").debug("not a note")
    kernel.log.info("after the command")
    out, err = capsys.readouterr()
    assert out == ""  # what tests and scripts read from stdout is untouched
    assert err == f"lbcs-drake: {kernel.BUILD_NOTE}\n"


def test_quiet_silences_the_notes(capsys):
    with cli._showing_notes(False):
        kernel.log.info(kernel.BUILD_NOTE)
    assert capsys.readouterr() == ("", "")


def test_the_progress_line_moves_on_a_terminal_while_a_step_takes_long():
    """Nothing arrives from the monitor for 0.6 s: the line is redrawn meanwhile, and the
    wall time in it grows."""
    stream = _Terminal()
    line = monitor.TickingProgressLine(500.0, stream, tick=0.1)
    line.update(12.5)
    time.sleep(0.6)
    line.end()
    text = stream.getvalue()
    draws = text.split("\r")[1:]
    assert len(draws) >= 4, text
    assert all(re.fullmatch(r"  t =    12\.5 / 500 s +\d+ s wall\n?", d) for d in draws), text
    assert text.endswith("\n") and text.count("\n") == 1


def test_a_line_that_never_started_writes_nothing():
    stream = _Terminal()
    monitor.TickingProgressLine(10.0, stream).end()
    assert stream.getvalue() == ""


_SHORT = "{simulation: {duration: 2.0}}"


@pytest.mark.parametrize("terminal", [True, False])
def test_a_run_draws_its_progress_line(monkeypatch, terminal):
    """On a terminal the redrawn line, in place; elsewhere a line per tenth of the run, as
    before."""
    stream = _Terminal() if terminal else io.StringIO()
    monkeypatch.setattr("sys.stderr", stream)
    scenario = config.load_scenario(name="scenario1", text=_SHORT)
    simulate_module.simulate(scenario, "scenario1", progress=True, crosscheck="off")
    text = stream.getvalue()
    if terminal:
        assert text.startswith("\r  t =     0.0 / 2 s") and text.endswith("\n"), text
        assert text.count("\n") == 1 and "s wall" in text
        assert text.rstrip().split("\r")[-1].startswith("  t =     2.0 / 2 s"), text
    else:
        lines = text.splitlines()
        assert lines[0] == "  t =     0.0 / 2 s" and 5 <= len(lines) <= 12, text
        assert all(re.fullmatch(r"  t = +\d+\.\d / 2 s", line) for line in lines), text
        assert "\r" not in text
