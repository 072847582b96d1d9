"""Building the closed loop in the Drake idiom, and build_diagram: the loop with loggers.

The builder functions add one block each to a user's ``DiagramBuilder`` from a scenario:
:func:`add_mobile_manipulator` (system (3) at the start pose, with its geometry when given a
SceneGraph), :func:`add_lbcs_controller` (law (13)), :func:`add_controller` (the one the
scenario's ``controller`` key names: LbCS or the CBF-QP baseline) and, once the diagram is built,
:func:`make_simulator` (the scenario's ``SimulatorConfig`` and the accuracy the latched switch's
witness function needs). :func:`build_diagram` and :func:`lbcs_drake.run.simulate.simulate` use
them too, so a hand-built loop runs exactly as ``simulate`` does.

Each takes a ``config.Scenario`` or the scenario's resolved
:class:`~lbcs_drake.model.problem.Problem` (:func:`lbcs_drake.model.problem.resolve`): given a
scenario, a builder resolves it itself; given the problem, it converts nothing, so a run
that resolves its scenario once hands the same problem to every builder.

Geometry is optional. The default diagram has no SceneGraph, so the simulation's derivative
evaluations never pay for it; ``scene_graph=True`` adds one (the plant's ``geometry_pose``
into it, the scenario's world as anchored geometry), and a ``meshcat`` adds a
MeshcatVisualizer and the closest-point overlay for the live view. :func:`build_scene_diagram`
is the plant and the SceneGraph alone, for replaying logged states (cross-check, replay).

Any controller closes the loop in :func:`build_diagram`: a system with an input port ``state``
(2n+7) and an output port ``control`` (n+3). Every one of its outputs named in
:data:`LOGGED_SIGNALS` or :data:`OPTIONAL_SIGNALS` is logged and exported; the run's monitor
(:mod:`lbcs_drake.run.simulate`) needs nothing else.
"""

from __future__ import annotations

import typing

from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.model.problem import Problem, resolve
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.plant import MobileManipulatorPlant
from lbcs_drake.systems.scene import EnvironmentIds, register_environment

#: The logged signals: the plant's state and the LbCS controller's outputs.
LOGGED_SIGNALS = ("state", "control", "lyapunov", "clearance", "phase", "mode")
#: Further controller outputs logged when a controller has them (the CBF-QP baseline's).
OPTIONAL_SIGNALS = ("qp_status", "qp_fallbacks")
#: The ports every controller must have.
REQUIRED_INPUT, REQUIRED_OUTPUT = "state", "control"


class DiagramHandles(typing.NamedTuple):
    """The blocks of the diagram that callers need to reach."""

    plant: MobileManipulatorPlant
    controller: object  # the LbcsController, the CbfQpController or a user's system
    loggers: dict[str, VectorLogSink]  # "state" and the controller's outputs it has
    params: LbcsParameters
    scene_graph: SceneGraph | None = None  # with scene_graph=True or a meshcat
    environment: EnvironmentIds | None = None
    visualizer: object = None  # the MeshcatVisualizer, with a meshcat
    overlay: object = None  # the visualization.ClosestPointOverlay, with a meshcat
    problem: Problem | None = None  # the resolved scenario the diagram was built from


class SceneHandles(typing.NamedTuple):
    """The blocks of :func:`build_scene_diagram`."""

    plant: MobileManipulatorPlant
    scene_graph: SceneGraph
    environment: EnvironmentIds
    params: LbcsParameters
    visualizer: object = None
    overlay: object = None
    problem: Problem | None = None  # the resolved scenario the diagram was built from


def add_mobile_manipulator(
    builder: DiagramBuilder, scenario, scene_graph: SceneGraph | None = None, name: str = "plant",
    *, params: LbcsParameters | None = None,
) -> MobileManipulatorPlant:
    """Adds system (3), at rest at the scenario's start pose, to a DiagramBuilder.

    Args:
        builder: the DiagramBuilder.
        scenario: a ``config.Scenario``, or its resolved :class:`Problem`.
        scene_graph: a SceneGraph already in ``builder``; if given, the robot's geometry is
            registered with it and the plant's ``geometry_pose`` is connected to it.
        name: the plant's name in the diagram.
        params: the scenario's :class:`LbcsParameters`, if the caller has them already;
            default those of ``resolve(scenario)``.

    Returns:
        The :class:`MobileManipulatorPlant` (input ``control``, output ``state``).
    """
    problem = resolve(scenario, params=params)
    plant = builder.AddNamedSystem(
        name,
        MobileManipulatorPlant(problem.robot, problem.initial_state, scene_graph=scene_graph),
    )
    if scene_graph is not None:
        # the robot's frames posed in the scene graph
        builder.Connect(
            plant.GetOutputPort("geometry_pose"),
            scene_graph.get_source_pose_port(plant.geometry.source),
        )
    return plant


def add_lbcs_controller(
    builder: DiagramBuilder, scenario, name: str = "controller",
    *, params: LbcsParameters | None = None,
) -> LbcsController:
    """Adds law (13) for the scenario to a DiagramBuilder.

    Args:
        builder: the DiagramBuilder.
        scenario: a ``config.Scenario``, or its resolved :class:`Problem`.
        name: the controller's name in the diagram.
        params: the scenario's :class:`LbcsParameters`, if the caller has them already;
            default those of ``resolve(scenario)``.

    Returns:
        The :class:`LbcsController` (input ``state``; outputs ``control``, ``lyapunov``,
        ``clearance``, ``phase``, ``mode``), with the scenario's escape (``escape``), damping
        boost (``damping``), barrier ratchet (``simulation.barrier_ratchet``), the route
        planned through free space (``route``, ERRATA E23) and the problem's fixed phase, if
        any.
    """
    problem = resolve(scenario, params=params)
    return builder.AddNamedSystem(
        name,
        LbcsController(
            problem.params,
            escape_settings=problem.escape,
            barrier_ratchet=problem.barrier_ratchet,
            fixed_phase=problem.fixed_phase,
            damping_settings=problem.damping,
            route=problem.route_waypoints,
        ),
    )


def add_controller(
    builder: DiagramBuilder, scenario, name: str = "controller",
    *, params: LbcsParameters | None = None,
):
    """Adds the controller the scenario's ``controller`` key names to a DiagramBuilder.

    Args:
        builder: the DiagramBuilder.
        scenario: a ``config.Scenario`` (or its resolved :class:`Problem`); ``controller:
            lbcs`` (default) adds law (13) as :func:`add_lbcs_controller` does, ``controller:
            cbf_qp`` the CBF-QP baseline (:class:`lbcs_drake.systems.cbf_qp.CbfQpController`,
            with the ``cbf_qp`` section).
        name: the controller's name in the diagram.
        params: the scenario's :class:`LbcsParameters`, if the caller has them already.

    Returns:
        The controller (input ``state``, output ``control`` and the others it has).
    """
    problem = resolve(scenario, params=params)
    if problem.controller == "cbf_qp":
        from lbcs_drake.systems.cbf_qp import CbfQpController, CbfQpSettings

        return builder.AddNamedSystem(
            name, CbfQpController(CbfQpSettings.from_scenario(problem.scenario, problem.params))
        )
    return add_lbcs_controller(builder, problem, name)


def controller_outputs(controller) -> list[str]:
    """The controller's outputs that :func:`build_diagram` logs, in a fixed order."""
    names = LOGGED_SIGNALS[1:] + OPTIONAL_SIGNALS
    return [name for name in names if controller.HasOutputPort(name)]


def _check_controller(controller, params: LbcsParameters) -> None:
    """A clear error for a system that cannot close the loop."""
    index = StateIndex(params.n)
    for kind, port, size, has, get in (
        ("input", REQUIRED_INPUT, index.size, controller.HasInputPort, controller.GetInputPort),
        ("output", REQUIRED_OUTPUT, index.control_size, controller.HasOutputPort,
         controller.GetOutputPort),
    ):
        if not has(port):
            raise ValueError(
                f"the controller {controller.get_name() or type(controller).__name__!r} has no "
                f"{kind} port {port!r}; a controller needs input 'state' and output 'control'"
            )
        if get(port).size() != size:
            raise ValueError(
                f"the controller's {kind} port {port!r} has size {get(port).size()}, "
                f"the robot needs {size}"
            )


def make_simulator(diagram: Diagram, scenario) -> Simulator:
    """A Simulator of the diagram, configured as the scenario says.

    Applies ``scenario.simulation.simulator_config`` (integrator, accuracy, step limits) and
    sets the accuracy in the root context as well: the latched switch's witness function
    (ERRATA E11) localises the switch to it, and the run fails at the switch without it.

    Args:
        diagram: the built diagram.
        scenario: a ``config.Scenario``, or its resolved :class:`Problem`.

    Returns:
        The Simulator, not yet initialized.
    """
    simulator = Simulator(diagram)
    settings = scenario.run if isinstance(scenario, Problem) else scenario.simulation
    config = settings.simulator_config
    ApplySimulatorConfig(config, simulator)
    simulator.get_mutable_context().SetAccuracy(config.accuracy)
    return simulator


def _add_geometry(builder, problem: Problem, meshcat, publish_period):
    """The plant with its geometry, a SceneGraph with the world, and an optional visualizer."""
    params = problem.params
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    # the robot, system (3), starting at the scenario's pose at rest, posing its geometry
    plant = add_mobile_manipulator(builder, problem, scene_graph)
    # the world: walls, spheres and rods as anchored geometry
    environment = register_environment(scene_graph, params)
    visualizer = overlay = None
    if meshcat is not None:
        from lbcs_drake.systems import visualization

        # illustration geometry to Meshcat, and the minimum-distance technique's pairs
        visualizer, overlay = visualization.add_live_view(
            builder, scene_graph, plant, environment, params, meshcat, publish_period
        )
    return plant, scene_graph, environment, visualizer, overlay


def build_scene_diagram(scenario, meshcat=None, publish_period: float = 0.1):
    """The plant posing its geometry in a SceneGraph, with no controller (its ``control``
    input is left unconnected: the diagram is for setting states and querying geometry).

    Args:
        scenario: a ``config.Scenario``, or its resolved :class:`Problem`.
        meshcat: an optional ``pydrake.geometry.Meshcat`` for a MeshcatVisualizer.
        publish_period: the visualizer's period [s].

    Returns:
        (diagram, SceneHandles).
    """
    problem = resolve(scenario)
    builder = DiagramBuilder()
    plant, scene_graph, environment, visualizer, overlay = _add_geometry(
        builder, problem, meshcat, publish_period
    )
    diagram = builder.Build()
    diagram.set_name("lbcs_scene")
    return diagram, SceneHandles(plant, scene_graph, environment, problem.params, visualizer,
                                 overlay, problem)


def build_diagram(
    scenario, log_period: float | None = None, scene_graph: bool = False, meshcat=None,
    controller=None,
) -> tuple[Diagram, DiagramHandles]:
    """Wires system (3) and a controller in a DiagramBuilder, with a logger on every signal.

    Args:
        scenario: a ``config.Scenario``, or its resolved :class:`Problem`.
        log_period: the loggers' publish period [s]; defaults to the scenario's
            ``simulation.log_period``.
        scene_graph: add a SceneGraph with the robot's and the world's geometry.
        meshcat: a ``pydrake.geometry.Meshcat`` for a live view (implies ``scene_graph``).
        controller: a system not yet in any builder, with an input port ``state`` and an
            output port ``control`` (a ``LeafSystem`` or a ``Diagram``); None: the one the
            scenario's ``controller`` key names (:func:`add_controller`). Its outputs among
            :data:`LOGGED_SIGNALS` and :data:`OPTIONAL_SIGNALS` are logged and exported.

    Returns:
        (diagram, handles).

    Raises:
        ValueError: the controller lacks the ``state`` input or the ``control`` output, or
            their sizes do not fit the robot.
    """
    problem = resolve(scenario)
    params = problem.params
    period = problem.run.log_period if log_period is None else log_period
    builder = DiagramBuilder()

    geometry = None, None, None, None
    if scene_graph or meshcat is not None:
        plant, *geometry = _add_geometry(builder, problem, meshcat, period)
    else:
        # the robot, system (3), starting at the scenario's pose at rest
        plant = add_mobile_manipulator(builder, problem)
    if controller is None:
        # the scenario's controller: the Lyapunov-based law (13), or the CBF-QP baseline
        controller = add_controller(builder, problem)
    else:
        _check_controller(controller, params)
        if not controller.get_name():
            controller.set_name("controller")
        builder.AddSystem(controller)
    outputs = controller_outputs(controller)
    # close the loop: state -> controller -> control -> plant
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    if geometry[3] is not None and "phase" in outputs:
        # the live view colours the target by the two-step phase
        builder.Connect(controller.GetOutputPort("phase"), geometry[3].GetInputPort("phase"))

    # loggers, at the log period only
    loggers = {"state": LogVectorOutput(plant.GetOutputPort("state"), builder, period)}
    for name in outputs:
        loggers[name] = LogVectorOutput(controller.GetOutputPort(name), builder, period)
    for name, logger in loggers.items():
        logger.set_name(f"{name}_logger")

    # the exported ports, for a diagram used inside a larger one
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    for name in outputs:
        builder.ExportOutput(controller.GetOutputPort(name), name)

    diagram = builder.Build()
    diagram.set_name("lbcs_mobile_manipulator")
    return diagram, DiagramHandles(plant, controller, loggers, params, *geometry, problem)
