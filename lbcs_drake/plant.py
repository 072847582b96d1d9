"""MobileManipulatorPlant: system (3) of the paper as a Drake LeafSystem."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector
from pydrake.systems.framework import BasicVector, LeafSystem

from lbcs_drake import scene
from lbcs_drake.kinematics import RobotGeometry, StateIndex, dynamics


class MobileManipulatorPlant(LeafSystem):
    """The car-like platform with an n-link arm on a rotatable base, system (3).

    State (continuous, 2n+7): x = (x0, y0, ϑ, v, ϖ, θ0..θn, ω0..ωn), the paper's order.
    Input ``control`` (n+3): the accelerations (ρ1, ρ2, σ0..σn).
    Output ``state``: x itself (no direct feedthrough from ``control``).
    Output ``geometry_pose`` (only when constructed with a ``scene_graph``): the
    FramePoseVector of the platform, base and link frames (:mod:`lbcs_drake.scene`), for
    ``scene_graph.get_source_pose_port(plant.geometry.source)``.

    .. pydrake_system::

        name: MobileManipulatorPlant
        input_ports:
        - control
        output_ports:
        - state
        - geometry_pose
    """

    def __init__(self, robot: RobotGeometry, initial_state=None, scene_graph=None,
                 link_radius: float = scene.LINK_RADIUS):
        """
        Args:
            robot: the robot's dimensions.
            initial_state: x(0), (2n+7,); zeros by default.
            scene_graph: if given, the robot's geometry is registered with it and the
                ``geometry_pose`` output is declared.
            link_radius: the radius of the link capsules [ft] (with ``scene_graph``).
        """
        super().__init__()
        self._robot = robot
        self._index = StateIndex(robot.n)
        size = self._index.size
        initial = np.zeros(size) if initial_state is None else np.asarray(initial_state, float)
        if initial.shape != (size,):
            raise ValueError(f"initial state must have {size} entries, got {initial.shape}")
        self._control_port = self.DeclareVectorInputPort("control", self._index.control_size)
        # The paper's order interleaves positions and velocities, so Drake sees it all as
        # "miscellaneous" continuous state z (q and v must be contiguous blocks).
        self.DeclareContinuousState(BasicVector(initial))
        self._state_port = self.DeclareVectorOutputPort(
            "state", size, self._calc_state, prerequisites_of_calc={self.xc_ticket()}
        )
        self._geometry = None
        if scene_graph is not None:
            self._geometry = scene.register_robot(scene_graph, robot, link_radius)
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

    def set_state(self, context, x) -> None:
        """Writes the state x (2n+7,) into this plant's context."""
        context.SetContinuousState(np.asarray(x, dtype=float))

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def _calc_geometry_pose(self, context, output):
        x = context.get_continuous_state_vector().CopyToVector()
        poses = output.get_mutable_value()
        poses.clear()
        for frame, X_WF in zip(self._geometry.frames, scene.robot_frame_poses(x, self._robot)):
            poses.set_value(frame, X_WF)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector()
        u = self._control_port.Eval(context)
        derivatives.get_mutable_vector().SetFromVector(dynamics(x, u, self._robot))
