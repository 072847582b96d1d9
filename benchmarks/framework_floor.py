"""What Drake's framework alone costs for a run the size of scenario 1: the same loop (a plant
and a controller as Python ``LeafSystem``s, the controller's output feeding the plant's
derivative, a Python monitor at every step, explicit RK3) with systems that compute nothing.

    python benchmarks/framework_floor.py      # the floor for scenario 1's steps and evaluations

No controller in Python can run faster than this in Drake's ``Simulator``: each derivative
crosses from C++ into Python twice (the plant's derivative, the controller's output port),
and each step once more (the monitor). It also measures, interleaved, one diagram derivative
of scenario 1 with our plant and with the same f(x, u) as Drake's C++ ``SymbolicVectorSystem``
(what a plant outside Python would save).
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from lbcs_drake import config
from lbcs_drake.model import kinematics
from lbcs_drake.systems.builders import add_lbcs_controller, build_diagram
from lbcs_drake.run.simulate import simulate


class _Plant(LeafSystem):
    """ẋ = 0 after reading the input, like system (3) reads the control."""

    def __init__(self, states: int, inputs: int):
        super().__init__()
        state = self.DeclareContinuousState(states)
        self._input = self.DeclareVectorInputPort("control", inputs)
        self.DeclareStateOutputPort("state", state)
        self._zero = np.zeros(states)

    def DoCalcTimeDerivatives(self, context, derivatives):
        self._input.Eval(context)
        derivatives.SetFromVector(self._zero)


class _Controller(LeafSystem):
    """u = 0 after reading the state."""

    def __init__(self, states: int, inputs: int):
        super().__init__()
        self._state = self.DeclareVectorInputPort("state", states)
        self.DeclareVectorOutputPort("control", inputs, self._calc)
        self._zero = np.zeros(inputs)

    def _calc(self, context, output):
        self._state.Eval(context)
        output.SetFromVector(self._zero)


def floor(states: int, inputs: int, steps: int, repeats: int = 3) -> tuple[float, int]:
    """(median wall time [s], derivative evaluations) of ``steps`` fixed RK3 steps of the
    do-nothing loop, with a monitor that does nothing at every step."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(_Plant(states, inputs))
    controller = builder.AddSystem(_Controller(states, inputs))
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    step = 0.01
    ResetIntegratorFromFlags(simulator, "runge_kutta3", step)
    integrator = simulator.get_mutable_integrator()
    integrator.set_fixed_step_mode(True)
    nothing = EventStatus.DidNothing()
    simulator.set_monitor(lambda context: nothing)
    walls = []
    for _ in range(repeats):
        simulator.get_mutable_context().SetTime(0.0)
        simulator.Initialize()
        start = time.perf_counter()
        simulator.AdvanceTo(steps * step)
        walls.append(time.perf_counter() - start)
    return statistics.median(walls), integrator.get_num_derivative_evaluations()


def scenario1_floor(repeats: int = 3) -> dict:
    """The median of ``repeats`` warm runs of scenario 1, and the floor for its steps: wall
    times and µs per evaluation."""
    scenario = config.load_scenario()
    simulate(scenario, "scenario1", crosscheck=False)  # load the kernel outside the measurement
    summaries = [simulate(scenario, "scenario1", crosscheck=False).summary
                 for _ in range(repeats)]
    s = sorted(summaries, key=lambda summary: summary["wall_time_s"])[len(summaries) // 2]
    n = len(scenario.robot.link_lengths)
    wall, evaluations = floor(2 * n + 7, n + 3, s["steps"], repeats)
    return {
        "steps": s["steps"],
        "evaluations": s["derivative_evaluations"],
        "wall_s": s["wall_time_s"],
        "us_per_evaluation": 1e6 * s["wall_time_s"] / s["derivative_evaluations"],
        "floor_evaluations": evaluations,
        "floor_wall_s": wall,
        "floor_us_per_evaluation": 1e6 * wall / evaluations,
    }


def _symbolic_plant_diagram(scenario, params):
    """Scenario 1's controller driving system (3) as a ``SymbolicVectorSystem`` (C++)."""
    from pydrake.symbolic import MakeVectorVariable
    from pydrake.systems.primitives import SymbolicVectorSystem

    x = MakeVectorVariable(2 * params.n + 7, "x")
    u = MakeVectorVariable(params.n + 3, "u")
    builder = DiagramBuilder()
    plant = builder.AddSystem(SymbolicVectorSystem(
        state=x, input=u, dynamics=kinematics.dynamics(x, u, params.robot), output=x))
    controller = add_lbcs_controller(builder, scenario, params=params)
    builder.Connect(plant.get_output_port(0), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.get_input_port(0))
    return builder.Build()


def plant_comparison(states: int = 1000, rounds: int = 25) -> dict:
    """Fastest µs per diagram derivative of scenario 1 at ``states`` fresh states near the start,
    with our plant and with the symbolic one, in alternating rounds; they must agree."""
    scenario = config.load_scenario()
    ours, handles = build_diagram(scenario)
    diagrams = {"ours": ours, "symbolic": _symbolic_plant_diagram(scenario, handles.params)}
    x0 = ours.CreateDefaultContext().get_continuous_state_vector().CopyToVector()
    rng = np.random.default_rng(0)
    xs = [x0 + 1e-6 * rng.standard_normal(len(x0)) for _ in range(states)]
    slots = {k: (d, d.CreateDefaultContext(), d.AllocateTimeDerivatives())
             for k, d in diagrams.items()}
    first = {}
    for key, (diagram, context, derivatives) in slots.items():
        context.SetContinuousState(xs[0])
        diagram.CalcTimeDerivatives(context, derivatives)
        first[key] = derivatives.CopyToVector()
    np.testing.assert_allclose(first["symbolic"], first["ours"], rtol=1e-12, atol=1e-12)
    best = dict.fromkeys(slots, np.inf)
    for _ in range(rounds):
        for key, (diagram, context, derivatives) in slots.items():
            start = time.perf_counter()
            for x in xs:
                context.SetContinuousState(x)
                diagram.CalcTimeDerivatives(context, derivatives)
            best[key] = min(best[key], 1e6 * (time.perf_counter() - start) / states)
    return best


def main():
    f = scenario1_floor()
    print(f"scenario 1 warm: {f['steps']} steps, {f['evaluations']} evaluations, "
          f"{f['wall_s']:.3f} s ({f['us_per_evaluation']:.1f} µs per evaluation)")
    print(f"the framework's floor for {f['steps']} steps ({f['floor_evaluations']} "
          f"evaluations): {f['floor_wall_s']:.3f} s ({f['floor_us_per_evaluation']:.1f} µs per "
          "evaluation)")
    p = plant_comparison()
    print(f"one diagram derivative of scenario 1: {p['ours']:.1f} µs with our plant, "
          f"{p['symbolic']:.1f} µs with f(x, u) as a C++ SymbolicVectorSystem")


if __name__ == "__main__":
    main()
