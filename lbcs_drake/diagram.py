"""build_diagram: the plant and the controller in a closed loop, with loggers."""

from __future__ import annotations

import typing

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from lbcs_drake.controller import LbcsController
from lbcs_drake.kinematics import RobotGeometry
from lbcs_drake.plant import MobileManipulatorPlant
from lbcs_drake.potentials import LbcsParameters

#: The logged signals: the controller's outputs and the plant's state.
LOGGED_SIGNALS = ("state", "control", "lyapunov", "clearance", "phase")


class DiagramHandles(typing.NamedTuple):
    """The blocks of the diagram that callers need to reach."""

    plant: MobileManipulatorPlant
    controller: LbcsController
    loggers: dict[str, VectorLogSink]  # keyed by LOGGED_SIGNALS
    params: LbcsParameters


def build_diagram(scenario, log_period: float | None = None) -> tuple[Diagram, DiagramHandles]:
    """Wires system (3) and law (13) in a DiagramBuilder, with a logger on every signal.

    Args:
        scenario: a ``config.Scenario``.
        log_period: the loggers' publish period [s]; defaults to the scenario's
            ``simulation.log_period``.

    Returns:
        (diagram, handles).
    """
    params = LbcsParameters.from_scenario(scenario)
    period = scenario.simulation.log_period if log_period is None else log_period
    builder = DiagramBuilder()

    # the robot, system (3), starting at the scenario's pose at rest
    plant = builder.AddNamedSystem(
        "plant",
        MobileManipulatorPlant(
            RobotGeometry.from_config(scenario.robot), params.initial_state(scenario)
        ),
    )
    # the Lyapunov-based controller, law (13)
    controller = builder.AddNamedSystem("controller", LbcsController(params))
    # close the loop: state -> controller -> control -> plant
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))

    # loggers, at the log period only
    loggers = {"state": LogVectorOutput(plant.GetOutputPort("state"), builder, period)}
    for name in LOGGED_SIGNALS[1:]:
        loggers[name] = LogVectorOutput(controller.GetOutputPort(name), builder, period)
    for name, logger in loggers.items():
        logger.set_name(f"{name}_logger")

    # the exported ports, for a diagram used inside a larger one
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    for name in LOGGED_SIGNALS[1:]:
        builder.ExportOutput(controller.GetOutputPort(name), name)

    diagram = builder.Build()
    diagram.set_name("lbcs_mobile_manipulator")
    return diagram, DiagramHandles(plant, controller, loggers, params)
