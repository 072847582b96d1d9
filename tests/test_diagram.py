"""The builder functions of lbcs_drake.systems.builders, used as a Drake user would use them."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import ApplySimulatorConfig, ExtractSimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder

import lbcs_drake
from lbcs_drake import config
from lbcs_drake.systems.builders import build_diagram

#: Past scenario 1's latched switch (25.4 s) [s].
PAST_THE_SWITCH = 26.0

README = Path(__file__).resolve().parent.parent / "README.md"


def _users_loop():
    """Runs the README's "Building the diagram yourself" script as it stands there."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("### Building the diagram yourself") :]
    script = re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)
    assert len(script.strip().splitlines()) <= 14  # a short script, not a program
    assert f"AdvanceTo({PAST_THE_SWITCH})" in script
    namespace = {}
    exec(compile(script, str(README), "exec"), namespace)  # noqa: S102 (our own README)
    return namespace["scenario"], namespace["plant"], namespace["controller"], namespace["simulator"]


def _state_and_phase(plant, controller, simulator):
    root = simulator.get_context()
    x = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(root))
    context = controller.GetMyContextFromRoot(root)
    return x, controller.GetOutputPort("phase").Eval(context)[0], controller.switch_record(context)


def test_a_hand_built_loop_runs_past_the_switch_exactly_as_build_diagram():
    scenario, *loop = _users_loop()
    assert scenario == config.load_scenario(name="scenario1") and scenario.two_step == "latched"
    x, phase, (switch_time, _, _) = _state_and_phase(*loop)
    assert phase == 2.0 and 25.0 < switch_time < PAST_THE_SWITCH

    # build_diagram's loop, its loggers publishing only at t = 0 so that their events do not
    # cut the integrator's steps: the same systems and settings must give the same numbers
    diagram, handles = build_diagram(scenario, log_period=10 * PAST_THE_SWITCH)
    simulator = lbcs_drake.make_simulator(diagram, scenario)
    simulator.AdvanceTo(PAST_THE_SWITCH)
    x_ref, phase_ref, (switch_ref, _, _) = _state_and_phase(
        handles.plant, handles.controller, simulator
    )
    assert phase_ref == 2.0
    assert switch_time == pytest.approx(switch_ref, abs=1e-9)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)


def test_without_make_simulator_the_latched_switch_needs_the_accuracy():
    """Drake's witness localisation reads the accuracy from the context: the reason
    make_simulator sets it."""
    scenario = config.load_scenario(name="scenario1")
    builder = DiagramBuilder()
    plant = lbcs_drake.add_mobile_manipulator(builder, scenario)
    controller = lbcs_drake.add_lbcs_controller(builder, scenario)
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(scenario.simulation.simulator_config, simulator)
    with pytest.raises(RuntimeError, match="accuracy is not set in the context"):
        simulator.AdvanceTo(PAST_THE_SWITCH)


def test_add_mobile_manipulator_starts_at_the_scenario_pose_and_poses_its_geometry():
    scenario = config.load_scenario(name="scenario2")
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = lbcs_drake.add_mobile_manipulator(builder, scenario, scene_graph, name="robot")
    diagram = builder.Build()
    assert plant.get_name() == "robot"
    context = diagram.CreateDefaultContext()
    x = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context))
    start = scenario.start
    np.testing.assert_array_equal(x[:2], start.position)
    assert x[2] == pytest.approx(np.radians(start.heading_deg))
    np.testing.assert_allclose(
        x[5 : 7 + len(start.link_angles_deg) - 1],
        np.radians([start.base_angle_deg, *start.link_angles_deg]),
    )
    assert not np.any(x[[3, 4]]) and not np.any(x[plant.index.omega])  # at rest
    # the scene graph sees the platform frame where the state puts it
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    X_WP = query.GetPoseInWorld(plant.geometry.frames[0])
    np.testing.assert_allclose(X_WP.translation()[:2], start.position, atol=1e-12)


def test_add_lbcs_controller_has_the_scenarios_parameters():
    scenario = config.load_scenario(name="scenario3")
    builder = DiagramBuilder()
    controller = lbcs_drake.add_lbcs_controller(builder, scenario, name="law")
    assert controller.get_name() == "law"
    params = controller.params
    np.testing.assert_array_equal(params.target, scenario.goal.end_effector_target)
    assert params.two_step == scenario.two_step and params.n == len(scenario.robot.link_lengths)


def test_make_simulator_applies_the_scenario_config():
    scenario = config.load_scenario(
        name="scenario1",
        text="{simulation: {simulator_config: {integration_scheme: runge_kutta5, "
        "accuracy: 1.0e-5, max_step_size: 0.05}}}",
    )
    diagram, _ = build_diagram(scenario)
    simulator = lbcs_drake.make_simulator(diagram, scenario)
    applied = ExtractSimulatorConfig(simulator)
    assert applied.integration_scheme == "runge_kutta5"
    assert applied.accuracy == 1e-5 and applied.max_step_size == 0.05
    assert simulator.get_context().get_accuracy() == 1e-5


def test_the_package_exports_the_builders_without_matplotlib():
    import subprocess
    import sys

    code = ("import sys, lbcs_drake; from lbcs_drake import add_mobile_manipulator, "
            "add_lbcs_controller, make_simulator, load_scenario, build_diagram; "
            "print('matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "False"
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        lbcs_drake.nothing  # noqa: B018
