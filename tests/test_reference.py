"""The paper scenarios' outcomes and figures against values stored from an earlier version of
the code (tests/data/paper_reference.json, written before the start-up and cross-check work):
a faster path must not change what a run does."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lbcs_drake import config
from lbcs_drake.run import crosscheck
from lbcs_drake.run.simulate import simulate

REFERENCE = json.loads((Path(__file__).parent / "data" / "paper_reference.json").read_text())
RUNS = REFERENCE["runs"]
SLOW = {"scenario3/latched", "scenario1/exact"}

#: the integrator's accuracy is 1e-6; times and errors are held to a little more
TIME_TOLERANCE = 1e-6
LENGTH_TOLERANCE = 1e-5


@pytest.mark.parametrize(
    "key", [pytest.param(k, marks=pytest.mark.slow) if k in SLOW else k for k in RUNS]
)
def test_paper_scenario_matches_the_stored_reference(key):
    name, mode = key.split("/")
    expected = RUNS[key]
    s = simulate(config.load_scenario(name=name, text=f"{{two_step: {mode}}}"), name).summary
    assert s["outcome"] == expected["outcome"]
    for field in ("final_time", "time_to_converge", "switch_time"):
        if expected[field] is None:
            assert s[field] is None, field
        else:
            assert s[field] == pytest.approx(expected[field], abs=TIME_TOLERANCE), field
    for field in ("platform_error", "end_effector_error", "min_clearance", "lyapunov_initial",
                  "lyapunov_final", "max_speed_ratio"):
        assert s[field] == pytest.approx(expected[field], abs=LENGTH_TOLERANCE), field
    assert s["min_clearance_by_obstacle"] == pytest.approx(
        expected["min_clearance_by_obstacle"], abs=LENGTH_TOLERANCE
    )
    if expected["lyapunov_jump"] is not None:
        assert s["lyapunov_jump"] == pytest.approx(expected["lyapunov_jump"], abs=1e-4)
    assert abs(s["steps"] - expected["steps"]) <= 0.01 * expected["steps"]
    assert s["distance_crosscheck_ok"] is expected["distance_crosscheck_ok"] is True
    assert s["distance_crosscheck_max_error_sphere"] <= crosscheck.SPHERE_TOLERANCE
    assert s["distance_crosscheck_max_error_capsule"] <= crosscheck.CAPSULE_TOLERANCE
