"""Drake's distance queries against the minimum-distance technique (lbcs_drake.run.crosscheck)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake import config
from lbcs_drake.model import kinematics
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run import crosscheck


def _unit(v):
    return v / np.linalg.norm(v)


def _near_contact(rng, scenario, x, gap):
    """The scenario with a sphere and a rod placed `gap` ft from a random point of each body."""
    params = LbcsParameters.from_scenario(scenario)
    robot = params.robot
    joints = kinematics.joint_positions(x, robot)
    centers, half_u, half_e = kinematics.platform_sides(x, robot)
    spheres, rods = [], []
    for b in range(4 + robot.n):
        if b < 4:  # a point inside a side face, pushed out along the face's outward normal
            s, t = rng.uniform(-0.8, 0.8, size=2)
            p = centers[b] + s * half_u[b] + t * half_e[b]
            normal = _unit(centers[b] - np.array([x[0], x[1], centers[b][2]]))
            along = _unit(half_u[b])
        else:  # a point inside link b - 3, pushed out perpendicular to the link
            lam = rng.uniform(0.2, 0.8)
            p = joints[b - 4] + lam * (joints[b - 3] - joints[b - 4])
            along = _unit(joints[b - 3] - joints[b - 4])
            normal = _unit(np.cross(along, rng.normal(size=3)))
        r = float(rng.uniform(0.2, 1.0))
        spheres.append(config.Sphere(center=list(p + (r + gap) * normal), radius=r))
        axis = _unit(np.cross(normal, along))  # the rod crosses the body's direction
        mid = p + (r + gap) * normal
        rods.append(config.Rod(start=list(mid - 1.5 * axis), end=list(mid + 1.5 * axis), radius=r))
    return dataclasses.replace(scenario, spheres=spheres, rods=rods)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_random_generic_states(rng, n):
    scenario = random_scenario(rng, n, spheres=2, rods=2)
    params = LbcsParameters.from_scenario(scenario)
    states = np.array([random_state(rng, params, scenario) for _ in range(20)])
    report = crosscheck.crosscheck_states(scenario, states)
    assert report.samples == 20 and report.pairs == (1 + n) * 4
    assert report.max_error_sphere <= crosscheck.SPHERE_TOLERANCE, report.message()
    assert report.max_error_capsule <= crosscheck.CAPSULE_TOLERANCE, report.message()
    assert report.ok, report.message()


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("gap", [1e-3, 0.05])
def test_near_contact(rng, n, gap):
    base = random_scenario(rng, n, spheres=0, rods=0)
    params = LbcsParameters.from_scenario(base)
    x = random_state(rng, params, base)
    scenario = _near_contact(rng, base, x, gap)
    check = crosscheck.DistanceCrosscheck(scenario)
    ours = check.ours(x)
    drake, on_side = check.drake(x)
    q = len(scenario.spheres)
    # an obstacle placed `gap` from its body: both methods see it there (unless another body
    # overlaps it, which the cross-check counts and leaves out)
    clear = (ours >= 0).all(axis=0) & (drake >= 0).all(axis=0) & on_side
    assert clear.sum() >= 4
    np.testing.assert_allclose(ours.min(axis=0)[clear], gap, atol=1e-9)
    sphere = clear & (np.arange(ours.shape[1]) < q)
    np.testing.assert_allclose(ours[:, sphere], drake[:, sphere], atol=crosscheck.SPHERE_TOLERANCE)
    report = check.compare(x[None])
    assert report.ok, report.message()
    np.testing.assert_allclose(ours[:, :2], drake[:, :2], atol=crosscheck.SPHERE_TOLERANCE)


@pytest.mark.parametrize("exact", [True, False])
def test_a_top_face_pair_that_the_pairwise_query_puts_too_far_is_refined(rng, exact):
    """A rod pair on the box's top face is not compared, but ours below Drake's is a
    violation (a side face is no nearer than the box). The pairwise capsule query can be
    3e-4 ft too far, here put in by hand: the pair is refined by the point query, and only if
    that agrees with the pairwise value does the violation stand, named after the top-face
    count it belongs to."""
    base = random_scenario(rng, 2, spheres=0, rods=1)
    check = crosscheck.DistanceCrosscheck(base)
    x = LbcsParameters.from_scenario(base).initial_state(base)
    shape = (1 + 2, 1)
    ours = np.full(shape, 5.0)
    ours[0, 0] = 1.0
    drake = ours.copy()
    drake[0, 0] = 1.0 + 3e-4  # the pairwise query's error
    check.ours = lambda state: ours.copy()
    check.drake = lambda state: (drake.copy(), np.array([False]))
    refined = 1.0 + 1e-6 if exact else drake[0, 0]
    check.refine = lambda row, col: refined
    report = check.compare(x[None])
    assert report.top_face == 1 and report.refined == 1
    if exact:
        assert report.top_face_violations == 0 and report.ok
        assert "MISMATCH" not in report.message()
    else:
        assert report.top_face_violations == 1 and not report.ok
        assert ("1 platform pairs closest to the box's top face, not compared, 1 of them "
                "with ours below Drake's") in report.message()


def test_obstacle_above_the_platform_is_not_compared_with_the_top_face(rng):
    """A sphere over the platform: Drake's box distance is to the top face, ours to the side
    faces' top edges; ours is larger, and the pair is counted, not compared."""
    base = random_scenario(rng, 2, spheres=0, rods=0)
    params = LbcsParameters.from_scenario(base)
    x = params.initial_state(base)
    x[6], x[7] = np.radians(80), np.radians(60)  # the arm out of the way, up
    a = params.robot.base_height
    scenario = dataclasses.replace(
        base, spheres=[config.Sphere(center=[x[0] + 0.5, x[1], a + 1.5], radius=0.5)]
    )
    check = crosscheck.DistanceCrosscheck(scenario)
    drake, on_side = check.drake(x)
    assert not on_side[0]
    assert drake[0, 0] == pytest.approx(1.0, abs=1e-12)  # 1.5 − 0.5 above the top face
    assert check.ours(x)[0, 0] > drake[0, 0] + 0.5
    report = check.compare(x[None])
    assert report.top_face == 1 and report.top_face_violations == 0 and report.ok


def test_a_mismatch_is_reported(rng, monkeypatch):
    scenario = random_scenario(rng, 2, spheres=1, rods=1)
    params = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, params, scenario)
    check = crosscheck.DistanceCrosscheck(scenario)
    honest = check.ours
    monkeypatch.setattr(check, "ours", lambda x: honest(x) + 1e-6)
    report = check.compare(x[None])
    assert not report.ok and "MISMATCH" in report.message()
    assert report.max_error_sphere == pytest.approx(1e-6, rel=1e-3)
    assert report.summary_fields()["distance_crosscheck_ok"] is False


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3_tuned"])
def test_along_paper_scenarios(name):
    """Along the first 20 s of each paper scenario (the full runs: see the note)."""
    from lbcs_drake.run.simulate import simulate

    scenario = config.load_scenario(None, name, "{simulation: {duration: 20.0, log_period: 0.2}}")
    result = simulate(scenario, name, crosscheck="full")
    s = result.summary
    assert s["distance_crosscheck_mode"] == "full"
    assert s["distance_crosscheck_ok"], s["message"]
    assert s["distance_crosscheck_max_error"] <= crosscheck.CAPSULE_TOLERANCE
    assert s["distance_crosscheck_max_error_sphere"] <= crosscheck.SPHERE_TOLERANCE
    assert s["distance_crosscheck_samples"] == len(result.time)


def test_select_samples_takes_each_closest_approach_its_neighbours_and_a_grid():
    rng = np.random.default_rng(5)
    clearance = rng.uniform(1.0, 5.0, size=(300, 3))
    clearance[57, 0], clearance[200, 1], clearance[299, 2] = 0.1, 0.2, 0.3
    chosen = crosscheck.select_samples(clearance, neighbours=2, grid=10)
    for k in (57, 200, 299):
        assert set(range(max(0, k - 2), min(300, k + 3))) <= set(chosen)
    assert {0, 299} <= set(chosen)
    assert np.all(np.diff(chosen) > 0)
    assert len(chosen) <= 10 + 3 * 5 + 1


@pytest.fixture(scope="module")
def scenario1_run():
    from lbcs_drake.run.simulate import simulate

    scenario = config.load_scenario(None, "scenario1", "{simulation: {duration: 30.0}}")
    return simulate(scenario, "scenario1", crosscheck=False)


def _plant_mismatch(monkeypatch, where, error=2e-4):
    """Ours is off by ``error`` ft at the states where ``where(x)`` holds, for the rod pairs."""
    honest = crosscheck.DistanceCrosscheck.ours

    def ours(self, x):
        value = honest(self, x)
        return value + error if where(x) else value

    monkeypatch.setattr(crosscheck.DistanceCrosscheck, "ours", ours)


def test_closest_mode_finds_a_mismatch_at_the_closest_approach(scenario1_run, monkeypatch):
    result = scenario1_run
    k = int(np.argmin(result.clearance[:, 0]))
    closest = result.state[k]
    _plant_mismatch(monkeypatch, lambda x: np.array_equal(x, closest))
    full = crosscheck.crosscheck_result(result, mode="full")
    cheap = crosscheck.crosscheck_result(result, mode="closest")
    for report in (full, cheap):
        assert not report.ok and "MISMATCH" in report.message()
        assert f"at sample {k}:" in report.worst  # named by its index in the run
    assert cheap.samples < full.samples / 5 and cheap.logged == full.samples
    assert cheap.summary_fields()["distance_crosscheck_mode"] == "closest"
    assert cheap.max_error_capsule == pytest.approx(full.max_error_capsule, rel=1e-9)


def test_closest_mode_does_not_see_a_mismatch_away_from_every_approach(scenario1_run, monkeypatch):
    """What closest mode gives up: a state neither near a closest approach nor on the grid."""
    result = scenario1_run
    chosen = set(crosscheck.select_samples(result.clearance).tolist())
    k = next(i for i in range(len(result.state)) if i not in chosen)
    far = result.state[k]
    _plant_mismatch(monkeypatch, lambda x: np.array_equal(x, far))
    assert not crosscheck.crosscheck_result(result, mode="full").ok
    assert crosscheck.crosscheck_result(result, mode="closest").ok


def test_closest_mode_agrees_on_the_paper_run(scenario1_run):
    cheap = crosscheck.crosscheck_result(scenario1_run, mode="closest")
    assert cheap.ok, cheap.message()
    assert cheap.samples == len(crosscheck.select_samples(scenario1_run.clearance))
    with pytest.raises(ValueError, match="full, closest"):
        crosscheck.crosscheck_result(scenario1_run, mode="some")
