"""Tests of lbcs_drake.views.gallery: the gallery on shortened runs, into a temporary folder."""

import json

import numpy as np
import pytest

from lbcs_drake import cli
from lbcs_drake.views import gallery
from lbcs_drake.views.plotting import FIGURES


@pytest.fixture(scope="module")
def short_gallery(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs") / "figures"
    assert cli.main(["gallery", "--short", "--output_dir", str(out)]) == 0
    return out


def test_gallery_writes_every_figure_of_every_run(short_gallery):
    names = {p.name for p in short_gallery.glob("*.png")}
    for run in gallery.RUNS:
        for figure in FIGURES:
            assert f"{run.label}_{figure}.png" in names
    extra = {"lyapunov_illustration.png", "scenario1_modes.png", "scenario1_exact_radial.png"}
    assert extra <= names
    assert len(names) == len(gallery.RUNS) * len(FIGURES) + len(extra)
    sizes = [p.stat().st_size for p in short_gallery.glob("*.png")]
    assert min(sizes) > 10_000 and sum(sizes) < 5e6


def test_gallery_summary_and_markdown(short_gallery):
    rows = json.loads((short_gallery / "summary.json").read_text())
    assert [r["run"] for r in rows] == [run.label for run in gallery.RUNS]
    assert {r["two_step"] for r in rows} == {"latched", "exact", "gain_scheduled"}
    for row in rows:
        assert row["final_time"] == pytest.approx(gallery.SHORT_DURATION, abs=1e-6)
        assert row["outcome"] == "time_limit"
    table = (short_gallery / "summary.md").read_text()
    assert table.count("\n") == len(rows) + 2
    markdown = (short_gallery.parent / "gallery.md").read_text()
    assert "Short runs" in markdown and table in markdown
    for name in ("E11", "E12", "E13", "t = 300"):
        assert name in markdown
    # every image gallery.md links to exists
    for link in (part.split(")")[0] for part in markdown.split("](")[1:]):
        assert (short_gallery.parent / link).exists(), link


def test_run_named():
    assert gallery.run_named("scenario1_exact").two_step == "exact"
    with pytest.raises(KeyError, match="no gallery run"):
        gallery.run_named("scenario9")


class _Result:
    """Just what arm_distortion reads."""

    def __init__(self, theta, switch_time):
        from lbcs_drake.config import load_scenario

        self.scenario = load_scenario()
        self.time = np.arange(len(theta), dtype=float)
        self.state = np.zeros((len(theta), 11))
        self.state[:, 6:8] = np.radians(theta)
        self.summary = {"switch_time": switch_time}


def test_arm_distortion_before_and_at_the_switch():
    theta = [[90, -45], [80, -45], [90, -30], [90, -44], [30, 0]]
    distortion, at_switch = gallery.arm_distortion(_Result(theta, switch_time=3.0))
    assert distortion == pytest.approx(15.0)
    assert at_switch == pytest.approx(1.0)
    assert gallery.arm_distortion(_Result(theta, switch_time=None)) == (pytest.approx(60.0), None)


def test_readme_shows_the_current_gallery_table():
    """The README's comparison table is the one `lbcs-drake gallery` last wrote."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    readme = (root / "README.md").read_text()
    table = (root / "docs" / "figures" / "summary.md").read_text().strip()
    start = readme.index("<!-- gallery-table")
    end = readme.index("<!-- /gallery-table -->")
    assert readme[start:end].split("\n", 1)[1].strip() == table
    for line in table.splitlines()[2:]:
        run = line.split("|")[1].strip()
        assert (root / "docs" / "figures" / f"{run}_trajectory.png").exists()
