"""The fields' configurations from the command line (``--field``) and the corridor kind in a
sweep's plan."""

from __future__ import annotations

import pytest

from lbcs_drake import config
from lbcs_drake.studies import fields, sweep


def test_field_config_reads_the_random_kind_by_default():
    c = fields.field_config("{max_spheres: 8, max_rods: 20, rod_radius: [0.3, 0.9]}")
    assert isinstance(c, fields.FieldConfig)
    assert (c.max_spheres, c.max_rods, c.rod_radius) == (8, 20, (0.3, 0.9))
    assert c.sphere_radius == fields.FieldConfig().sphere_radius  # the rest: defaults
    assert fields.field_config(None) == fields.FieldConfig()


def test_field_config_reads_the_corridor_kind():
    c = fields.field_config({"kind": "corridor", "fill": 0.08, "smoothing": 3})
    assert isinstance(c, fields.CorridorConfig) and (c.fill, c.smoothing) == (0.08, 3)


@pytest.mark.parametrize("text, match", [
    ("[1, 2]", "must be a YAML mapping"),
    ("{kind: maze}", "kind must be one of random, corridor"),
    ("{max_rod: 3}", "max_rod: unknown key for kind random"),
    ("{max_rods: 2.5}", "max_rods: expected a int"),
    ("{max_rods: -1}", "max_rods: must be positive"),
    ("{rod_radius: [2, 1]}", r"rod_radius: expected \[low, high\]"),
    ("{kind: corridor, fill: 1.5}", r"fill: must be in \[0, 1\)"),
    ("{kind: corridor, width: yes}", "width: expected a float"),
    ("{start_clearance: -0.1}", "start_clearance: must be positive"),
])
def test_field_config_names_what_is_wrong(text, match):
    with pytest.raises(ValueError, match=match):
        fields.field_config(text)


def _start_clearance(scenario) -> float:
    from lbcs_drake.model import potentials

    P = potentials.LbcsParameters.from_scenario(scenario)
    return float(potentials.evaluate(P.initial_state(scenario), P).clearance.min())


def test_a_start_clearance_keeps_every_obstacle_that_far_from_the_start():
    """Dense field 46 of seed 1 starts 0.01 ft from a rod; with ``start_clearance`` every
    obstacle kept is at least that far from the robot's start pose, and 0 is the field as
    before."""
    base = config.load_scenario(name="scenario1")
    dense = "{max_spheres: 8, max_rods: 20"
    before = fields.draw(base, 1, 46, fields.field_config(dense + "}"))
    assert _start_clearance(before) < 0.05
    assert fields.draw(base, 1, 46, fields.field_config(dense + ", start_clearance: 0}")) == before
    kept = fields.draw(base, 1, 46, fields.field_config(dense + ", start_clearance: 0.05}"))
    assert _start_clearance(kept) >= 0.05
    assert len(kept.spheres) + len(kept.rods) >= 1


def test_a_random_field_follows_its_configuration():
    base = config.load_scenario(name="scenario1")
    c = fields.field_config("{max_spheres: 0, max_rods: 6, post_probability: 1.0}")
    for i in range(3):
        f = fields.draw(base, 4, i, c)
        assert not f.spheres and 1 <= len(f.rods) <= 6
        assert all(r.start[:2] == r.end[:2] for r in f.rods)  # posts only


def test_a_sweep_of_corridor_maps_plans_runs_that_load_to_the_maps():
    plan = sweep.plan_sweep(scenario_name="scenario1", random_workspaces=2, seed=1,
                            field="{kind: corridor}")
    assert len(plan.runs) == 2
    for i, run in enumerate(plan.runs):
        loaded = config.load_scenario(run.scenario_file, run.scenario_name, run.scenario_text)
        drawn = fields.draw_corridor(config.load_scenario(name="scenario1"), 1, i)
        assert loaded.rods == drawn.rods and loaded.workspace == drawn.workspace
        assert loaded.start == drawn.start and loaded.goal == drawn.goal
        assert loaded.robot.safety_margin == fields.CorridorConfig().safety_margin
        assert sweep.run_id("scenario1", loaded) == run.run_id


def test_a_bad_field_is_a_sweep_error():
    with pytest.raises(sweep.SweepError, match="unknown key"):
        sweep.plan_sweep(scenario_name="scenario1", random_workspaces=1, field="{nope: 1}")


def test_run_ids_of_the_published_studies_are_still_their_ids():
    """The keys added since (preset, barriers, route) left at their defaults do not change a
    run's id: --resume of an older results.csv skips the rows it has."""
    import csv
    from pathlib import Path

    # the latest published study, run before those keys existed
    study = Path(__file__).resolve().parent.parent / "docs" / "sweeps" / "escape200_rejection"
    rows = list(csv.DictReader((study / "results.csv").open()))[:6]
    for row in rows:
        scenario = config.load_scenario(name=row["scenario"], text=row["scenario_text"])
        assert sweep.run_id(row["scenario"], scenario) == row["run_id"], row["scenario_text"]
    changed = config.load_scenario(name="scenario1", text="{route: {mode: plan}}")
    assert sweep.run_id("scenario1", changed) != rows[0]["run_id"]


def test_the_cbf_qp_solver_names_only_cbf_qp_runs():
    """An LbCS run never reads cbf_qp.solver: its id is the same for every solver, so the
    published LbCS studies keep their ids; CBF-QP runs with different solvers differ."""

    def run_id(text):
        return sweep.run_id("scenario1", config.load_scenario(name="scenario1", text=text))

    lbcs = {run_id(f"{{cbf_qp: {{solver: {s}}}}}") for s in config.CBF_QP_SOLVERS}
    assert len(lbcs) == 1
    cbf = {run_id(f"{{controller: cbf_qp, cbf_qp: {{solver: {s}}}}}") for s in config.CBF_QP_SOLVERS}
    assert len(cbf) == len(config.CBF_QP_SOLVERS) > 1
    assert lbcs.isdisjoint(cbf)
