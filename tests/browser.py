"""Headless Chromium for the tests that open a page: the binary, the skip mark, and one way
to run it (a hung browser retried once; a page that fails to load is not)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

#: Headless Chromium's time limit per attempt [s], and the attempts.
BROWSER_TIMEOUT, BROWSER_ATTEMPTS = 240, 2

needs_chromium = pytest.mark.skipif(
    not Path(CHROMIUM).exists(),
    reason="headless Chromium not installed (.ci/run installs Debian's chromium)")

#: Software WebGL, for Meshcat's pages.
WEBGL = ("--use-gl=swiftshader", "--enable-unsafe-swiftshader")


def chromium(*args: str) -> subprocess.CompletedProcess:
    """Runs headless Chromium with ``args``; its output as text. Chromium's start-up on a
    loaded machine without a session bus varies from seconds to minutes."""
    for attempt in range(BROWSER_ATTEMPTS):
        try:
            return subprocess.run(
                [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tempfile.mkdtemp()}", "--window-size=1024,768",
                 "--virtual-time-budget=5000", *args],
                check=True, capture_output=True, text=True, timeout=BROWSER_TIMEOUT,
            )
        except subprocess.TimeoutExpired:
            if attempt == BROWSER_ATTEMPTS - 1:
                raise
    raise AssertionError("unreachable")


def screenshot(page: Path, shot: Path) -> None:
    """A 1024 × 768 screenshot of ``page`` (with software WebGL) into ``shot``."""
    chromium(*WEBGL, f"--screenshot={shot}", Path(page).resolve().as_uri())
