"""The closed loop linearized at the goal: its eigenvalues and its equilibrium set (ERRATA E17).

:func:`build_closed_loop` is system (3) and law (13) alone (no loggers, no escape, no barrier
ratchet), with the latched mode's phase fixed when asked (``fixed_phase``), so that the
controller has no discrete state: Drake's ``Linearize`` refuses a context with continuous and
discrete state together. Both blocks convert to AutoDiffXd (:mod:`lbcs_drake.systems.plant`,
:mod:`lbcs_drake.systems.controller`), so :func:`linearize` is Drake's ``Linearize`` on exact
derivatives, in every mode: ``exact``, ``gain_scheduled`` and each phase of ``latched``.

:func:`stability` runs a scenario (or takes a state), refines the state it reached to an
equilibrium by a few Gauss–Newton steps on ẋ = f(x) (least-squares steps: the Jacobian is
singular along the equilibrium set), and reports the eigenvalues of A = ∂f/∂x there, the
directions of its null space and the slowest decay rate. In phase 2 the goal is a continuum
of equilibria: the platform's heading ϑ and the base angle θ0 trade against each other
(ϑ + θ0 fixed), so A has one zero eigenvalue along (1, −1) in (ϑ, θ0) (ERRATA E17); the
asymptotic stability is that of the set, and the other eigenvalues say how fast it attracts.
"""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
from pydrake.systems.framework import (
    Diagram,
    DiagramBuilder,
    InputPortSelection,
    OutputPortSelection,
)
from pydrake.systems.primitives import FirstOrderTaylorApproximation

from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.controller import LbcsController
from lbcs_drake.systems.plant import MobileManipulatorPlant


class ClosedLoop(typing.NamedTuple):
    """The blocks of :func:`build_closed_loop`."""

    diagram: Diagram
    plant: MobileManipulatorPlant
    controller: LbcsController
    params: LbcsParameters


def build_closed_loop(scenario, fixed_phase: int | None = None, *,
                      params: LbcsParameters | None = None) -> ClosedLoop:
    """System (3) and law (13) in a loop, without loggers, escape or barrier ratchet.

    Args:
        scenario: a ``config.Scenario``.
        fixed_phase: the latched mode's phase held for good (1 or 2): the controller then has
            no discrete state and the loop can be linearized. None: the latched switch (or
            the geometric phase of ``exact`` and ``gain_scheduled``, which takes no
            ``fixed_phase``).
        params: the scenario's parameters, if at hand.

    Returns:
        The :class:`ClosedLoop`; the diagram exports the plant's ``state``.
    """
    params = LbcsParameters.from_scenario(scenario) if params is None else params
    builder = DiagramBuilder()
    # the robot, system (3), starting at the scenario's pose at rest
    plant = builder.AddNamedSystem(
        "plant", MobileManipulatorPlant(params.robot, params.initial_state(scenario))
    )
    # law (13), in the phase asked for
    controller = builder.AddNamedSystem("controller", LbcsController(params, fixed_phase=fixed_phase))
    # close the loop: state -> controller -> control -> plant
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    diagram = builder.Build()
    diagram.set_name("lbcs_closed_loop")
    return ClosedLoop(diagram, plant, controller, params)


def _context(loop: ClosedLoop, x):
    context = loop.diagram.CreateDefaultContext()
    loop.plant.set_state(loop.plant.GetMyMutableContextFromRoot(context), x)
    return context


def derivatives(loop: ClosedLoop, x) -> np.ndarray:
    """ẋ = f(x) of the double closed loop at state x."""
    context = _context(loop, x)
    return loop.diagram.EvalTimeDerivatives(context).CopyToVector()


def linearize(loop: ClosedLoop, x) -> np.ndarray:
    """A = ∂f/∂x at state x, by Drake's ``FirstOrderTaylorApproximation`` (AutoDiffXd
    through both blocks; unlike ``Linearize`` it does not require x to be an equilibrium)."""
    linear = FirstOrderTaylorApproximation(
        loop.diagram, _context(loop, x),
        input_port_index=InputPortSelection.kNoInput,
        output_port_index=OutputPortSelection.kNoOutput,
    )
    return np.asarray(linear.A())


def equilibrium(loop: ClosedLoop, x, steps: int = 5, tolerance: float = 1e-12):
    """Refines x towards an equilibrium f(x*) = 0 by Gauss–Newton steps.

    Each step is the least-squares (minimum-norm) solution of A δ = −f, so along the
    equilibrium set (A singular) it moves to the nearest equilibrium, not along the set.

    Args:
        loop: the closed loop.
        x: the start state (2n+7,).
        steps: at most this many steps.
        tolerance: stop when |f(x)| ≤ tolerance.

    Returns:
        (x*, the residuals |f| before each step and at x*, as a list).
    """
    x = np.array(x, dtype=float)
    residuals = [float(np.linalg.norm(derivatives(loop, x)))]
    for _ in range(steps):
        if residuals[-1] <= tolerance:
            break
        f = derivatives(loop, x)
        step = np.linalg.lstsq(linearize(loop, x), -f, rcond=1e-10)[0]
        trial = x + step
        residual = float(np.linalg.norm(derivatives(loop, trial)))
        if not residual < residuals[-1]:  # a step that does not help ends the refinement
            break
        x = trial
        residuals.append(residual)
    return x, residuals


@dataclasses.dataclass
class StabilityReport:
    """The linearization of the closed loop at an equilibrium (see :func:`stability`)."""

    two_step: str  # the mode
    phase: int | None  # the latched phase held (2 at the goal); None in the other modes
    state: np.ndarray  # x*, the equilibrium (2n+7,)
    residuals: list  # |f(x)| before each refinement step and at x*
    A: np.ndarray  # ∂f/∂x at x*, (2n+7, 2n+7)
    eigenvalues: np.ndarray  # of A, sorted by real part, most negative first
    null_directions: np.ndarray  # (k, 2n+7): unit vectors spanning the null space of A
    slowest_decay_rate: float  # min of −Re λ over the eigenvalues that are not zero [1/s]
    zero_tolerance: float  # |λ| (and singular values) below this count as zero
    outcome: str | None = None  # the run's outcome, when stability ran one

    @property
    def residual(self) -> float:
        """|f(x*)|, how far x* is from an equilibrium."""
        return self.residuals[-1]

    def zero_eigenvalues(self) -> np.ndarray:
        """The eigenvalues counted as zero."""
        return self.eigenvalues[np.abs(self.eigenvalues) <= self.zero_tolerance]

    def table(self) -> str:
        """A text table: the equilibrium's residual, the eigenvalues, the null directions."""
        n = (self.state.size - 7) // 2
        names = state_names(n)
        mode = self.two_step + (f", phase {self.phase}" if self.phase is not None else "")
        lines = [f"linearization at the goal ({mode})"]
        if self.outcome is not None:
            lines[0] += f" reached by a run that ended {self.outcome}"
        lines.append(f"  |f(x*)| = {self.residual:.3g} (start {self.residuals[0]:.3g}, "
                     f"{len(self.residuals) - 1} Newton steps)")
        lines.append(f"  {'k':>3}  {'Re λ':>12}  {'Im λ':>12}")
        for k, lam in enumerate(self.eigenvalues, 1):
            zero = "  (zero)" if abs(lam) <= self.zero_tolerance else ""
            lines.append(f"  {k:>3}  {lam.real:12.5g}  {lam.imag:12.5g}{zero}")
        lines.append(f"  slowest decay rate: {self.slowest_decay_rate:.4g} 1/s")
        if len(self.null_directions) == 0:
            lines.append("  null space of A: none (an isolated equilibrium)")
        for d in self.null_directions:
            big = [f"{names[i]} {d[i]:+.4f}" for i in np.flatnonzero(np.abs(d) > 1e-3)]
            lines.append("  null direction (equilibrium set): " + ", ".join(big))
        return "\n".join(lines)


def state_names(n: int) -> list[str]:
    """Names of the state's elements in the paper's order."""
    return (["x0", "y0", "ϑ", "v", "ϖ"] + [f"θ{i}" for i in range(n + 1)]
            + [f"ω{i}" for i in range(n + 1)])


def _null_directions(A: np.ndarray, tolerance: float) -> np.ndarray:
    """Unit vectors spanning {δ: A δ ≈ 0}, each signed so that its first entry above 1e-6 in
    magnitude is positive (E17's direction then reads (1, −1)/√2 in (ϑ, θ0))."""
    _, singular, vt = np.linalg.svd(A)
    null = vt[singular <= tolerance]
    first = np.argmax(np.abs(null) > 1e-6, axis=1)
    signs = np.sign(null[np.arange(len(null)), first])
    return null * signs[:, None]


def analyse(loop: ClosedLoop, x, newton_steps: int = 5, zero_tolerance: float = 1e-6,
            outcome: str | None = None) -> StabilityReport:
    """Refines x to an equilibrium of the loop and linearizes there (see :func:`stability`)."""
    x_star, residuals = equilibrium(loop, x, newton_steps)
    A = linearize(loop, x_star)
    eigenvalues = np.linalg.eigvals(A)
    eigenvalues = eigenvalues[np.lexsort((eigenvalues.imag, eigenvalues.real))]
    scale = max(1.0, float(np.abs(eigenvalues).max()))
    tolerance = zero_tolerance * scale
    moving = eigenvalues[np.abs(eigenvalues) > tolerance]
    slowest = float(np.min(-moving.real)) if moving.size else float("nan")
    return StabilityReport(
        two_step=loop.params.two_step, phase=loop.controller.fixed_phase, state=x_star,
        residuals=residuals, A=A, eigenvalues=eigenvalues,
        null_directions=_null_directions(A, tolerance), slowest_decay_rate=slowest,
        zero_tolerance=tolerance, outcome=outcome,
    )


def _final_state(scenario, max_wall_time):
    """Runs the scenario (no figures, no cross-check): (its final state, its outcome)."""
    from lbcs_drake.run.simulate import simulate

    result = simulate(scenario, "stability", crosscheck="off", max_wall_time=max_wall_time)
    return result.state[-1], result.summary["outcome"]


def stability(scenario, final_state=None, *, phase: int | None = None, newton_steps: int = 5,
              zero_tolerance: float = 1e-6, max_wall_time: float | None = None,
              ) -> StabilityReport:
    """The closed loop linearized at the goal the scenario reaches.

    Args:
        scenario: a ``config.Scenario``.
        final_state: the state to start from (2n+7,); default: the final state of a run of
            the scenario (``simulate``, without cross-check).
        phase: the latched phase to linearize in; default 2 (the goal's phase). Ignored by
            ``exact`` and ``gain_scheduled``.
        newton_steps: at most this many refinement steps towards f(x*) = 0.
        zero_tolerance: eigenvalues and singular values below this times max(1, max |λ|)
            count as zero.
        max_wall_time: the run's wall-time limit [s] (with no ``final_state``).

    Returns:
        The :class:`StabilityReport`.
    """
    params = LbcsParameters.from_scenario(scenario)
    outcome = None
    if final_state is None:
        final_state, outcome = _final_state(scenario, max_wall_time)
    x = np.asarray(final_state, dtype=float)
    if x.shape != (StateIndex(params.n).size,):
        raise ValueError(f"the state must have {StateIndex(params.n).size} entries, got {x.shape}")
    fixed = (2 if phase is None else phase) if params.two_step == "latched" else None
    loop = build_closed_loop(scenario, fixed, params=params)
    return analyse(loop, x, newton_steps, zero_tolerance, outcome)

