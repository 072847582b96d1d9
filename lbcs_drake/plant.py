"""MobileManipulatorPlant: system (3) of the paper as a Drake LeafSystem."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from lbcs_drake.kinematics import RobotGeometry, StateIndex, dynamics


class MobileManipulatorPlant(LeafSystem):
    """The car-like platform with an n-link arm on a rotatable base, system (3).

    State (continuous, 2n+7): x = (x0, y0, ϑ, v, ϖ, θ0..θn, ω0..ωn), the paper's order.
    Input ``control`` (n+3): the accelerations (ρ1, ρ2, σ0..σn).
    Output ``state``: x itself (no direct feedthrough from ``control``).

    .. pydrake_system::

        name: MobileManipulatorPlant
        input_ports:
        - control
        output_ports:
        - state
    """

    def __init__(self, robot: RobotGeometry, initial_state=None):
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

    @property
    def robot(self) -> RobotGeometry:
        return self._robot

    @property
    def index(self) -> StateIndex:
        return self._index

    def set_state(self, context, x) -> None:
        """Writes the state x (2n+7,) into this plant's context."""
        context.SetContinuousState(np.asarray(x, dtype=float))

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector()
        u = self._control_port.Eval(context)
        derivatives.get_mutable_vector().SetFromVector(dynamics(x, u, self._robot))
