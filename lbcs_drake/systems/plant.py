"""MobileManipulatorPlant: system (3) of the paper as a Drake LeafSystem, for every scalar type.

The plant is a Drake system template (:class:`pydrake.systems.scalar_conversion.TemplateSystem`):
``MobileManipulatorPlant_[T]`` for T in float, AutoDiffXd and symbolic Expression, with
``MobileManipulatorPlant = MobileManipulatorPlant_[None]`` the double instantiation, so
``MobileManipulatorPlant(robot, x0)`` is the double plant as always, and ``ToAutoDiffXd()``,
``ToSymbolic()`` and ``Clone()`` work. The ``geometry_pose`` output exists only for double (the
SceneGraph here is double-only): a plant built with a ``scene_graph`` converts only to double.

The double plant evaluates f(x, u) with the compiled dynamics of :mod:`lbcs_drake.model.kernel` when
it is available (the ahead-of-time module that holds the controller's kernel); the NumPy
:func:`kinematics.dynamics` is the reference the tests hold it to, and the one AutoDiffXd and
Expression run. The ``state`` output is Drake's own state output port (no Python per call).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from lbcs_drake.model import kernel
from lbcs_drake.model.kinematics import RobotGeometry, StateIndex, dynamics
from lbcs_drake.systems import scene


def _geometry_error() -> RuntimeError:
    return RuntimeError(
        "MobileManipulatorPlant: a plant with geometry (built with a scene_graph) converts "
        "only to double; build it without scene_graph for AutoDiffXd or Expression"
    )


@TemplateSystem.define("MobileManipulatorPlant_")
def MobileManipulatorPlant_(T):
    """The plant for the scalar type T (float, AutoDiffXd or Expression)."""

    class Impl(LeafSystem_[T]):
        """The car-like platform with an n-link arm on a rotatable base, system (3).

        State (continuous, 2n+7): x = (x0, y0, ϑ, v, ϖ, θ0..θn, ω0..ωn), the paper's order.
        Input ``control`` (n+3): the accelerations (ρ1, ρ2, σ0..σn).
        Output ``state``: x itself (no direct feedthrough from ``control``).
        Output ``geometry_pose`` (double only, when constructed with a ``scene_graph``): the
        FramePoseVector of the platform, base and link frames (:mod:`lbcs_drake.systems.scene`), for
        ``scene_graph.get_source_pose_port(plant.geometry.source)``.

        .. pydrake_system::

            name: MobileManipulatorPlant
            input_ports:
            - control
            output_ports:
            - state
            - geometry_pose
        """

        def _construct(self, robot: RobotGeometry, initial_state=None, scene_graph=None,
                       link_radius: float = scene.LINK_RADIUS, converter=None,
                       compiled: bool | None = None, source_name: str = "robot",
                       platform_rgba=None, link_rgba=None):
            """
            Args:
                robot: the robot's dimensions.
                initial_state: x(0), (2n+7,) numbers; zeros by default.
                scene_graph: if given (double only), the robot's geometry is registered with
                    it and the ``geometry_pose`` output is declared.
                link_radius: the radius of the link capsules [ft] (with ``scene_graph``).
                converter: Drake's scalar converter (passed by the template machinery).
                compiled: evaluate f(x, u) with the compiled dynamics (:mod:`kernel`) rather
                    than the NumPy reference :func:`kinematics.dynamics`; default: when the
                    compiled kernel is available. Double only.
                source_name: the geometry source's name (with ``scene_graph``), unique within
                    the SceneGraph: one per robot of a team.
                platform_rgba, link_rgba: the platform's and the links' colours (with
                    ``scene_graph``); None: the scene's defaults.
            """
            if scene_graph is not None and T is not float:
                raise _geometry_error()
            geometry = None
            if scene_graph is not None:
                geometry = scene.register_robot(scene_graph, robot, link_radius, source_name,
                                                platform_rgba, link_rgba)
            Impl._declare(self, robot, initial_state, geometry, link_radius, converter,
                          compiled)

        def _construct_copy(self, other, converter=None):
            """The same plant for another scalar type (Drake's scalar conversion, Clone)."""
            if other._geometry is not None and T is not float:
                raise _geometry_error()
            Impl._declare(self, other._robot, other._initial, other._geometry,
                          other._link_radius, converter, other._compiled_option)

        def _declare(self, robot, initial_state, geometry, link_radius, converter, compiled):
            LeafSystem_[T].__init__(self, converter=converter)
            self._robot = robot
            self._compiled_option = compiled
            use = kernel.AVAILABLE if compiled is None else compiled
            # the compiled f(x, u, ℓ0/2), resolved on the first derivative (None: NumPy)
            self._compiled = bool(use) and T is float
            self._f = None
            self._half_axle = 0.5 * robot.axle_distance
            self._index = StateIndex(robot.n)
            size = self._index.size
            initial = (np.zeros(size) if initial_state is None
                       else np.asarray(initial_state, dtype=float))
            if initial.shape != (size,):
                raise ValueError(f"initial state must have {size} entries, got {initial.shape}")
            self._initial = initial
            self._link_radius = link_radius
            self._control_port = self.DeclareVectorInputPort("control", self._index.control_size)
            # The paper's order interleaves positions and velocities, so Drake sees it all as
            # "miscellaneous" continuous state z (q and v must be contiguous blocks).
            xc = self.DeclareContinuousState(BasicVector_[T](initial))
            # Drake's own port: its value is the state, with no Python call per evaluation
            self._state_port = self.DeclareStateOutputPort("state", xc)
            # the SceneGraph identifiers are shared by every copy (Clone keeps the port)
            self._geometry = geometry
            if geometry is not None:
                self._pose_port = self.DeclareAbstractOutputPort(
                    "geometry_pose",
                    lambda: AbstractValue.Make(FramePoseVector()),
                    self._calc_geometry_pose,
                    prerequisites_of_calc={self.xc_ticket()},
                )

        @property
        def robot(self) -> RobotGeometry:
            return self._robot

        @property
        def index(self) -> StateIndex:
            return self._index

        @property
        def geometry(self) -> scene.RobotIds | None:
            """The robot's SceneGraph identifiers (None without a scene graph)."""
            return self._geometry

        def Clone(self):
            """A copy of this plant: same scalar type, name, robot, x(0) and geometry port.

            Drake's own ``Clone`` converts through another scalar type and hands a Python
            system back wrapped; this returns the plant itself, and keeps ``geometry_pose``.
            """
            clone = Impl(self)
            clone.set_name(self.get_name())
            return clone

        def set_state(self, context, x) -> None:
            """Writes the state x (2n+7,) into this plant's context."""
            x = np.asarray(x, dtype=float) if T is float else np.asarray(x)
            context.SetContinuousState(x)

        def _calc_geometry_pose(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            poses = output.get_mutable_value()
            poses.clear()
            frames = self._geometry.frames
            for frame, X_WF in zip(frames, scene.robot_frame_poses(x, self._robot)):
                poses.set_value(frame, X_WF)

        def DoCalcTimeDerivatives(self, context, derivatives):
            if self._compiled:  # the double plant: the state port's cached copy, compiled f
                f = self._f or self._resolve_dynamics()
                derivatives.SetFromVector(f(self._state_port.Eval(context),
                                            self._control_port.Eval(context), self._half_axle))
                return
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._control_port.Eval(context)
            derivatives.get_mutable_vector().SetFromVector(dynamics(x, u, self._robot))

        def _resolve_dynamics(self):
            self._f = kernel.dynamics_function()
            return self._f

    return Impl


#: The double plant, ``MobileManipulatorPlant(robot, initial_state, scene_graph=None,
#: compiled=None)``.
MobileManipulatorPlant = MobileManipulatorPlant_[None]
