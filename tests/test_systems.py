"""MobileManipulatorPlant and LbcsController, each alone through its ports."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import random_scenario, random_state
from pydrake.autodiffutils import (
    AutoDiffXd,
    ExtractGradient,
    ExtractValue,
    InitializeAutoDiff,
    InitializeAutoDiffTuple,
)
from pydrake.geometry import SceneGraph
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.analysis import Simulator

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.kinematics import RobotGeometry
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.plant import MobileManipulatorPlant, MobileManipulatorPlant_


def test_plant_derivatives_are_system_3():
    robot = RobotGeometry(5.0, 4.3, 1.0, 1.0, (6.0, 6.0))
    x = np.array([1.0, 2.0, 0.3, 1.5, -0.2, 0.1, 1.2, -0.4, 0.05, -0.1, 0.2])
    u = np.array([0.5, -0.3, 0.1, 0.2, -0.4])
    plant = MobileManipulatorPlant(robot, x)
    context = plant.CreateDefaultContext()
    plant.GetInputPort("control").FixValue(context, u)
    xdot = plant.EvalTimeDerivatives(context).CopyToVector()
    c, s = math.cos(0.3), math.sin(0.3)
    expected = [1.5 * c + 2.5 * 0.2 * s, 1.5 * s - 2.5 * 0.2 * c, -0.2, 0.5, -0.3,
                0.05, -0.1, 0.2, 0.1, 0.2, -0.4]
    np.testing.assert_allclose(xdot, expected, atol=1e-14)
    np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(context), x)
    assert not plant.HasDirectFeedthrough(
        plant.GetInputPort("control").get_index(), plant.GetOutputPort("state").get_index()
    )


@pytest.mark.skipif(not kernel.AVAILABLE, reason="the compiled kernel is not available")
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_compiled_plant_derivatives_are_the_numpy_ones(rng, n):
    """The double plant's compiled f(x, u) against the plant on the NumPy reference."""
    robot, _, _ = _random_plant_point(rng, n)
    compiled = MobileManipulatorPlant(robot, compiled=True)
    reference = MobileManipulatorPlant(robot, compiled=False)
    for _ in range(5):
        _, x, u = _random_plant_point(rng, n)
        np.testing.assert_allclose(_double_derivatives(compiled, x, u),
                                   _double_derivatives(reference, x, u), rtol=1e-12, atol=1e-12)
    assert compiled.Clone()._compiled and not reference.Clone()._compiled


def _double_derivatives(plant, x, u):
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x)
    plant.GetInputPort("control").FixValue(context, u)
    return plant.EvalTimeDerivatives(context).CopyToVector()


def _random_plant_point(rng, n):
    robot = RobotGeometry(5.0, 4.3, 1.0, 1.0, tuple(rng.uniform(2.0, 6.0, n)))
    x = rng.uniform(-1.5, 1.5, 2 * n + 7)
    u = rng.uniform(-1.0, 1.0, n + 3)
    return robot, x, u


@pytest.mark.parametrize("n", [1, 2, 4])
def test_autodiff_plant_jacobian_matches_central_differences(rng, n):
    """∂f/∂(x, u) of ToAutoDiffXd() against central differences of the double plant."""
    robot, x, u = _random_plant_point(rng, n)
    plant = MobileManipulatorPlant(robot, x)
    plant_ad = plant.ToAutoDiffXd()
    assert plant_ad.num_input_ports() == 1 and plant_ad.num_output_ports() == 1
    context = plant_ad.CreateDefaultContext()
    x_ad, u_ad = InitializeAutoDiffTuple(x, u)
    context.SetContinuousState(x_ad.ravel())
    plant_ad.GetInputPort("control").FixValue(context, u_ad.ravel())
    xdot_ad = plant_ad.EvalTimeDerivatives(context).CopyToVector()
    jacobian = ExtractGradient(xdot_ad)

    z, step = np.concatenate([x, u]), 1e-6
    columns = []
    for k in range(z.size):
        e = np.zeros(z.size)
        e[k] = step
        plus, minus = z + e, z - e
        columns.append((_double_derivatives(plant, plus[: x.size], plus[x.size :])
                        - _double_derivatives(plant, minus[: x.size], minus[x.size :]))
                       / (2 * step))
    np.testing.assert_allclose(ExtractValue(xdot_ad).ravel(), _double_derivatives(plant, x, u),
                               atol=1e-14)
    np.testing.assert_allclose(jacobian, np.stack(columns, axis=1), atol=1e-8)


def test_symbolic_plant_derivatives_evaluate_to_the_double_ones(rng):
    robot, x, u = _random_plant_point(rng, 3)
    plant = MobileManipulatorPlant(robot, x)
    plant_sym = plant.ToSymbolic()
    context = plant_sym.CreateDefaultContext()
    x_var, u_var = MakeVectorVariable(x.size, "x"), MakeVectorVariable(u.size, "u")
    context.SetContinuousState([Expression(v) for v in x_var])
    plant_sym.GetInputPort("control").FixValue(context, [Expression(v) for v in u_var])
    xdot = plant_sym.EvalTimeDerivatives(context).CopyToVector()
    assert any(len(e.GetVariables()) > 0 for e in xdot)  # expressions of x and u, not numbers
    env = dict(zip([*x_var, *u_var], [*x, *u]))
    values = np.array([e.Evaluate(env) for e in xdot])
    np.testing.assert_allclose(values, _double_derivatives(plant, x, u), rtol=1e-15, atol=1e-15)


def test_clone_is_the_same_plant(rng):
    robot, x, u = _random_plant_point(rng, 2)
    plant = MobileManipulatorPlant(robot, x)
    plant.set_name("plant")
    clone = plant.Clone()
    assert isinstance(clone, MobileManipulatorPlant) and clone is not plant
    assert clone.get_name() == "plant" and clone.robot == robot
    np.testing.assert_array_equal(
        clone.CreateDefaultContext().get_continuous_state_vector().CopyToVector(), x
    )
    np.testing.assert_array_equal(_double_derivatives(clone, x, u), _double_derivatives(plant, x, u))
    # back from AutoDiffXd to double gives the same plant again
    back = plant.ToAutoDiffXd().ToScalarType[float]()
    np.testing.assert_array_equal(_double_derivatives(back, x, u), _double_derivatives(plant, x, u))


def test_a_plant_with_geometry_clones_with_its_port_and_converts_only_to_double(rng):
    robot, x, _ = _random_plant_point(rng, 2)
    plant = MobileManipulatorPlant(robot, x, scene_graph=SceneGraph())
    clone = plant.Clone()
    assert clone.geometry == plant.geometry
    poses = [system.GetOutputPort("geometry_pose").Eval(system.CreateDefaultContext())
             for system in (plant, clone)]
    for frame in plant.geometry.frames:
        np.testing.assert_array_equal(poses[1].value(frame).GetAsMatrix4(),
                                      poses[0].value(frame).GetAsMatrix4())
    with pytest.raises(RuntimeError, match="converts only to double"):
        plant.ToAutoDiffXd()
    with pytest.raises(RuntimeError, match="converts only to double"):
        MobileManipulatorPlant_[AutoDiffXd](robot, x, scene_graph=SceneGraph())


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("mode", ["exact", "latched"])
def test_controller_output_dissipates_against_autodiff_gradient(rng, mode, compiled):
    """The control port's value makes ∇L·f = dissipation, with ∇L from AutoDiffXd."""
    scenario = random_scenario(rng, 3, spheres=1, rods=2, two_step=mode)
    params = LbcsParameters.from_scenario(scenario)
    x = random_state(rng, params, scenario, inside_disc=False)
    controller = LbcsController(params, compiled=compiled)
    context = controller.CreateDefaultContext()
    controller.GetInputPort("state").FixValue(context, x)
    u = controller.GetOutputPort("control").Eval(context)
    lyap = controller.GetOutputPort("lyapunov").Eval(context)
    value = potentials.lyapunov(InitializeAutoDiff(x).ravel(), params, 1)
    gradient = ExtractGradient(np.array([value])).ravel()
    from lbcs_drake.model.kinematics import dynamics

    rate = gradient @ dynamics(x, u, params.robot)
    assert lyap[0] == pytest.approx(value.value(), rel=1e-12)
    assert rate == pytest.approx(lyap[2], rel=1e-9)
    assert lyap[1] == pytest.approx(lyap[2], rel=1e-9)
    assert controller.GetOutputPort("phase").Eval(context)[0] == 1.0
    assert controller.GetOutputPort("clearance").size() == 3


@pytest.mark.parametrize("compiled", [False, True])
def test_controller_evaluates_once_per_context(monkeypatch, compiled):
    scenario = config.load_scenario()
    params = LbcsParameters.from_scenario(scenario)
    controller = LbcsController(params, compiled=compiled)
    calls = []
    module, name = (kernel, "evaluate_packed") if compiled else (potentials, "evaluate")
    original = getattr(module, name)
    monkeypatch.setattr(module, name, lambda *a: calls.append(1) or original(*a))
    context = controller.CreateDefaultContext()
    controller.GetInputPort("state").FixValue(context, params.initial_state(scenario))
    for name in ("control", "lyapunov", "clearance", "control"):
        controller.GetOutputPort(name).Eval(context)
    assert len(calls) == 1


def test_latched_switch_happens_once_at_the_disc():
    """The witness function localises d = c; the phase is then 2 for good."""
    scenario = config.load_scenario(text="{simulation: {duration: 40}}")
    diagram, handles = build_diagram(scenario)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-8)
    simulator.AdvanceTo(40.0)
    controller_context = handles.controller.GetMyContextFromRoot(simulator.get_context())
    switch_time, before, after = handles.controller.switch_record(controller_context)
    assert handles.controller.phase(controller_context) == 2
    assert 0 < switch_time < 40
    log = handles.loggers["phase"].FindLog(simulator.get_context())
    phase, times = log.data()[0], log.sample_times()
    assert np.all(np.diff(phase) >= 0) and set(phase) == {1.0, 2.0}
    assert times[phase == 2].min() >= switch_time
    # the platform is on the circle d = c at the switch (re-run to that instant)
    diagram, handles = build_diagram(scenario)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetAccuracy(1e-8)
    simulator.AdvanceTo(switch_time - 1e-9)
    x = handles.plant.GetOutputPort("state").Eval(
        handles.plant.GetMyContextFromRoot(simulator.get_context())
    )
    assert np.linalg.norm(x[:2] - handles.params.pseudo_target) == pytest.approx(1.0, abs=1e-3)
    # the jump is L with phase 2's weights minus L with phase 1's, at that state
    assert after - before == pytest.approx(
        potentials.lyapunov(x, handles.params, 2) - potentials.lyapunov(x, handles.params, 1),
        rel=1e-3,
    )


def test_latched_starts_in_phase_2_inside_the_disc():
    scenario = config.load_scenario()
    scenario = dataclasses.replace(
        scenario, start=dataclasses.replace(scenario.start, position=[10.5, -10.0])
    )
    diagram, handles = build_diagram(scenario)
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = handles.controller.GetMyContextFromRoot(simulator.get_context())
    assert handles.controller.phase(context) == 2
    assert handles.controller.switch_record(context)[0] == 0.0
