"""Meshcat: the live view, replay.html, and the replay rendered by headless Chromium."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from lbcs_drake import config
from lbcs_drake.run.simulate import simulate
from lbcs_drake.systems import scene, visualization
from lbcs_drake.views import replay as replays

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def meshcat():
    return visualization.start_meshcat()


@pytest.fixture(scope="module")
def short_run(meshcat):
    """Ten seconds of scenario 1, shown live in the (headless) Meshcat."""
    scenario = config.load_scenario(None, "scenario1", "{simulation: {duration: 10.0}}")
    return simulate(scenario, "scenario1", meshcat=meshcat)


@pytest.fixture(scope="module")
def replay(short_run, tmp_path_factory):
    return replays.save_replay(short_run, tmp_path_factory.mktemp("replay") / "replay.html")


def _commands(html: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)]


def test_meshcat_runs_headless_on_a_local_port(meshcat, short_run):
    assert re.match(r"http://localhost:\d+", meshcat.web_url())
    assert short_run.outcome == "time_limit"
    for path in ("platform/platform", "link1/link1", "link2/link2", "rod1", "target"):
        assert meshcat.HasPath(f"{visualization.VISUALIZER_PREFIX}/{path}"), path
    assert meshcat.HasPath(f"{visualization.OVERLAY_PREFIX}/closest/link1/rod1/segment")


def test_live_view_keeps_the_run_unchanged(short_run):
    scenario = config.load_scenario(None, "scenario1", "{simulation: {duration: 10.0}}")
    plain = simulate(scenario, "scenario1")
    np.testing.assert_allclose(plain.state, short_run.state, atol=1e-12)


def test_replay_is_self_contained_and_animated(replay):
    html = replay.read_text()
    assert not re.search(r"<script[^>]*\bsrc=", html), "the replay loads an external script"
    assert not re.search(r"""<(link|img|iframe)\b[^>]*(src|href)=["']?https?://""", html)
    commands = b"".join(_commands(html))
    assert b"set_animation" in commands
    for path in (b"/drake/visualizer/platform", b"/drake/visualizer/target",
                 b"/lbcs/paths/end_effector", b"/lbcs/closest/front/rod1/segment"):
        assert path in commands, path
    size = replay.stat().st_size
    assert 1.5e6 < size < 4e6, size  # about 2 MB of viewer plus a modest animation


def test_replay_frames_hold_the_phase():
    class Run:
        time = np.array([0.0, 1.0, 2.0])
        state = np.zeros((3, 11))
        phase = np.array([1.0, 2.0, 2.0])

    times, _, phases = replays._frames(Run, 2.0)
    np.testing.assert_allclose(times, [0, 0.5, 1, 1.5, 2])
    np.testing.assert_array_equal(phases, [1, 1, 2, 2, 2])
    assert visualization.clearance_rgba(0.0)[:2] == [1.0, 0.0]
    assert visualization.clearance_rgba(100.0)[:2] == [0.0, 0.8]


#: Headless Chromium's time limit per attempt [s], and the attempts.
BROWSER_TIMEOUT, BROWSER_ATTEMPTS = 180, 2


@pytest.mark.skipif(not Path(CHROMIUM).exists(),
                    reason="headless Chromium not installed (.ci/run installs Debian's chromium)")
def test_replay_renders_in_a_browser(replay):
    """The replay is a web page: render it in headless Chromium (software WebGL) and look for
    the platform's orange and the links' blue in the screenshot."""
    from matplotlib.image import imread

    shot = Path(tempfile.mkdtemp()) / "replay.png"
    for attempt in range(BROWSER_ATTEMPTS):
        # Chromium's start-up on a loaded machine without a session bus varies from seconds to
        # minutes; a hung browser is retried once, and a page that fails to load is not
        try:
            subprocess.run(
                [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tempfile.mkdtemp()}", "--use-gl=swiftshader",
                 "--enable-unsafe-swiftshader", f"--screenshot={shot}", "--window-size=1024,768",
                 "--virtual-time-budget=5000", replay.resolve().as_uri()],
                check=True, capture_output=True, timeout=BROWSER_TIMEOUT,
            )
            break
        except subprocess.TimeoutExpired:
            if attempt == BROWSER_ATTEMPTS - 1:
                raise
    rgb = imread(shot)[..., :3]
    assert rgb.std() > 0.05, "blank screenshot"

    def near(rgba, tol=0.12):
        """Pixels within tol of the colour at any shade (lighting darkens and lightens it)."""
        colour = np.asarray(rgba[:3])
        scale = (rgb @ colour) / (colour @ colour)
        return (np.abs(rgb - scale[..., None] * colour).max(axis=-1) < tol) & (scale > 0.3)

    assert near(scene.PLATFORM_RGBA).sum() > 200, "the platform's orange is missing"
    assert near(scene.LINK_RGBA).sum() > 50, "the links' blue is missing"
