"""The documentation site: its API reference names the public builders, and the built pages
open in headless Chromium.

The site is the one ``.ci/run`` builds into build/docs; where there is none, it is built here
into a temporary folder when Sphinx is installed (``pip install -e '.[docs]'``), with the
notebooks left unexecuted (tests/test_notebooks.py executes them). Without either the tests
are skipped, saying why.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from html import unescape
from pathlib import Path

import pytest
from browser import chromium, needs_chromium

ROOT = Path(__file__).resolve().parent.parent
BUILT = ROOT / "build" / "docs"

#: Every public builder, and the module whose API page documents it.
PUBLIC_BUILDERS = {
    "add_mobile_manipulator": "lbcs_drake.systems.builders",
    "add_lbcs_controller": "lbcs_drake.systems.builders",
    "add_controller": "lbcs_drake.systems.builders",
    "make_simulator": "lbcs_drake.systems.builders",
    "build_diagram": "lbcs_drake.systems.builders",
    "simulate": "lbcs_drake.run.simulate",
    "load_scenario": "lbcs_drake.config",
}

#: Headless Chromium's time limit per attempt [s], and the attempts (as tests/test_replay.py).


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The folder of the built site: build/docs, or a fresh build."""
    if (BUILT / "index.html").exists():
        return BUILT
    pytest.importorskip("sphinx", reason="Sphinx not installed (pip install -e '.[docs]')")
    pytest.importorskip("myst_nb", reason="myst-nb not installed (pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("docs")
    build = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-D", "nb_execution_mode=off", "-d", str(out / ".doctrees"), str(ROOT / "docs"),
         str(out / "html")],
        capture_output=True, text=True, timeout=900, check=False,
    )
    assert build.returncode == 0, build.stderr[-4000:]
    return out / "html"


def _text(path: Path) -> str:
    """A page's text without its tags."""
    return unescape(re.sub(r"<[^>]+>", " ", path.read_text(encoding="utf-8")))


def test_api_reference_documents_every_public_builder(site):
    api = _text(site / "api" / "index.html")
    for name, module in PUBLIC_BUILDERS.items():
        assert name in api, name
        page = (site / "api" / "generated" / f"{module}.html").read_text(encoding="utf-8")
        # autodoc's anchor of the function's entry: the docstring was rendered, not only named
        assert f'id="{module}.{name}"' in page, f"{module}.{name}"


def test_api_reference_covers_every_subpackage(site):
    generated = {path.stem for path in (site / "api" / "generated").glob("*.html")}
    for package in ("model", "systems", "run", "views", "studies"):
        assert f"lbcs_drake.{package}" in generated, package
        assert any(name.startswith(f"lbcs_drake.{package}.") for name in generated), package
    assert not [name for name in generated if re.search(r"\._", name)], "a private module"


def test_guide_pages_and_existing_pages_are_on_the_site(site):
    for page in ("errata", "gallery", "sweeps", "comparison", "cbf_qp", "sweeps/escape200",
                 "guide/scenarios", "guide/two_step", "guide/escape", "guide/performance"):
        assert (site / f"{page}.html").exists(), page
    assert (site / "notebooks" / "scenario1.html").exists()


@needs_chromium
def test_site_opens_in_a_browser(site):
    """The index and the API reference, as the browser builds them (the theme's scripts run):
    the site's title, the guide's navigation, and the builders on the API page."""
    index = chromium("--dump-dom", (site / "index.html").resolve().as_uri()).stdout
    assert "<title>lbcs-drake" in index
    assert "Getting started" in index and "The scenario format" in index
    api = chromium("--dump-dom", (site / "api" / "index.html").resolve().as_uri()).stdout
    assert "API reference" in api
    for name in ("simulate", "add_lbcs_controller", "add_mobile_manipulator", "load_scenario"):
        assert name in api, name


@needs_chromium
def test_index_renders_with_its_figure(site):
    """A screenshot of the index is not blank: the page is drawn, with its text."""
    from matplotlib.image import imread

    shot = Path(tempfile.mkdtemp()) / "index.png"
    chromium(f"--screenshot={shot}", (site / "index.html").resolve().as_uri())
    rgb = imread(shot)[..., :3]
    assert rgb.std() > 0.05, "blank screenshot"
    dark = (rgb.max(axis=-1) < 0.3).mean()  # text
    assert dark > 0.005, dark
