"""CbfQpController: a control-barrier-function QP safety filter over a nominal go-to-goal law.

The baseline most of the field uses (Ames et al.), for comparing with LbCS on the same plant,
the same domain D and the same two-step task. At every state

    u* = argmin_u  Σ_k w_k (u_k − u_nom,k)²
         s.t.      ḧ + (α1 + α2) ḣ + α1 α2 h ≥ 0     every position barrier (HOCBF, rel. degree 2)
                   −α (ν_max + ν) ≤ u ≤ α (ν_max − ν)   the speed barriers (rel. degree 1)
                   |u| ≤ the optional acceleration bounds

with u_nom the two-step nominal law of :mod:`nominal` and the barriers of :mod:`barriers`
(obstacles by the minimum-distance technique, the arm's workspace box, all four platform
corners, the joint angles, the speeds). ``cbf_qp.solver: dense`` (the default) solves the
program exactly by the compiled dual active-set method of :mod:`lbcs_drake.model.qp`, in tens
of microseconds with the Python around it; ``clarabel`` and ``osqp`` solve it through
``pydrake.solvers``, the program built once (a quadratic cost, one linear constraint, one
bounding box) and its coefficients rewritten at every evaluation, at about a millisecond a
call (Clarabel's solutions lie within its tolerances of the exact one: up to 4e-4 apart on
scenario 1's QPs, ``benchmarks/cbf_qp_speed.py``).

With numba, an evaluation is two compiled calls and a little Python: the nominal law
(:class:`nominal.NominalLaw`) and the whole barrier pipeline, closest points, h, ḣ, the drift
L_f ḣ by its central difference and the rows (:class:`barriers.CompiledConstraints`), their
arrays gathered once in the constructor; then the QP.

**The fallback.** When the QP is infeasible (status 1) or the solver fails (status 2), the
control is a brake, u = −k_brake ν clipped to the acceleration bounds: every speed decays
towards 0. It is never silent: ``qp_status`` says so at that state and ``qp_fallbacks`` counts
the integration steps that began with a fallback.

**The two-step phase** is discrete state in the Context, switched once, permanently, by a
witness function on d − c (d the platform's distance to e0) and an unrestricted update, as
the LbCS controller's ``latched`` mode (ERRATA E11); an initialization event latches it when
the run starts inside the disc. Phase 1: platform to e0, arm held at θ(0); phase 2: platform
held at e0, end-effector to ea.

CBF-QPs have undesired equilibria too (Reis, Aguiar & Tabuada, arXiv 2003.07819): where a
barrier's constraint balances the nominal law, u* = 0 at rest away from the goal. The runs
report them as they are.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolutionResult,
    SolverOptions,
)
from pydrake.systems.framework import (
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)

from lbcs_drake.model import barriers, kernel, nominal, qp
from lbcs_drake.model.kinematics import RobotGeometry, StateIndex
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.systems.plant import MobileManipulatorPlant

#: Values of the ``qp_status`` output.
SOLVED, INFEASIBLE, SOLVER_FAILED = 0, 1, 2

#: Elements of the phase's discrete state, and of the counter's.
PHASE, SWITCH_TIME = range(2)
STEPS, FALLBACK_STEPS = range(2)


@dataclasses.dataclass(frozen=True)
class CbfQpSettings:
    """Everything the controller needs, from a scenario (``config.CbfQpGains``)."""

    barriers: barriers.BarrierParameters
    nominal: nominal.NominalGains
    alpha1: float  # [1/s]
    alpha2: float  # [1/s]
    alpha_speed: float  # [1/s]
    weights: np.ndarray  # (n+3,) QP weights of (ρ1, ρ2, σ0..σn)
    input_bound: np.ndarray  # (n+3,) |u| bound in the QP, inf where none
    brake_gain: float  # [1/s]
    solver: str  # "dense" | "clarabel" | "osqp"

    @property
    def scheme(self) -> LbcsParameters:
        return self.barriers.scheme

    @classmethod
    def from_scenario(cls, scenario, scheme: LbcsParameters | None = None) -> CbfQpSettings:
        scheme = LbcsParameters.from_scenario(scenario) if scheme is None else scheme
        g = scenario.cbf_qp
        n = scheme.n
        B = barriers.BarrierParameters.from_scheme(
            scheme, g.safety_margin, math.radians(g.joint_margin_deg), g.limit_fraction
        )
        cruise = g.cruise_fraction
        gains = nominal.NominalGains(
            platform=g.platform_gain,
            speed=g.speed_gain,
            arm=g.arm_gain,
            joint_speed=g.joint_speed_gain,
            damping=g.damping,
            cruise_speed=cruise * scheme.v_max,
            cruise_turn=cruise * scheme.varpi_max,
            cruise_joint=cruise * scheme.u_max,
            cruise_end_effector=g.end_effector_speed,
        )

        def bound(value):
            return value if value > 0 else np.inf

        return cls(
            barriers=B,
            nominal=gains,
            alpha1=g.alpha1,
            alpha2=g.alpha2,
            alpha_speed=g.alpha_speed,
            weights=np.concatenate([[g.weight_speed, g.weight_turn], np.full(n + 1, g.weight_joint)]),
            input_bound=np.concatenate(
                [[bound(g.max_platform_acceleration)],
                 np.full(n + 2, bound(g.max_angular_acceleration))]
            ),
            brake_gain=g.brake_gain,
            solver=g.solver,
        )


@dataclasses.dataclass
class CbfQpEvaluation:
    """The cache entry: everything computed at one context."""

    control: np.ndarray  # u* (or the brake), (n+3,)
    nominal: np.ndarray  # u_nom, (n+3,)
    status: int  # SOLVED, INFEASIBLE or SOLVER_FAILED
    constraints: barriers.BarrierConstraints
    solve_time: float  # [s] of the solver call alone

    @property
    def clearance(self) -> np.ndarray:
        return self.constraints.barriers.clearance

    @property
    def pseudo_target_distance(self) -> float:
        return self.constraints.barriers.pseudo_target_distance


class SafetyFilter:
    """The QP, built once; :meth:`solve` rewrites its coefficients and solves it.

    With ``solver: dense`` there is no program: :func:`lbcs_drake.model.qp.solve` takes the
    coefficients. Otherwise the program is scratch space rewritten in full by every call, not
    state: two contexts never share a value through it.
    """

    def __init__(self, settings: CbfQpSettings):
        self._settings = settings
        if settings.solver == "dense":
            # compiled (or loaded from numba's cache) here, not inside the first timed solve
            size = len(settings.weights)
            qp.solve(np.ones(size), np.zeros(size), np.zeros((0, size)), np.zeros(0),
                     np.full(size, -1.0), np.ones(size))
            return
        size = settings.barriers.n + 3
        K = settings.barriers.num_position_barriers
        self._W = np.diag(settings.weights)
        self._prog = MathematicalProgram()
        self._u = self._prog.NewContinuousVariables(size, "u")
        self._cost = self._prog.AddQuadraticCost(
            2.0 * self._W, np.zeros(size), self._u, is_convex=True
        )
        self._rows = self._prog.AddLinearConstraint(
            np.zeros((K, size)), np.full(K, -np.inf), np.full(K, np.inf), self._u
        )
        self._box = self._prog.AddBoundingBoxConstraint(
            np.full(size, -np.inf), np.full(size, np.inf), self._u
        )
        self._options = SolverOptions()
        if settings.solver == "osqp":
            self._solver = OsqpSolver()
            for name, value in (("eps_abs", 1e-7), ("eps_rel", 1e-7), ("polishing", 1),
                                ("max_iter", 20000)):
                self._options.SetOption(self._solver.solver_id(), name, value)
        else:
            self._solver = ClarabelSolver()
        if not self._solver.available():
            raise RuntimeError(f"the QP solver {settings.solver!r} is not available")

    def solve(self, u_nom, c: barriers.BarrierConstraints):
        """(u*, status, solve time [s]); u* is the brake when status ≠ SOLVED."""
        s = self._settings
        lower = np.maximum(c.lower, -s.input_bound)
        upper = np.minimum(c.upper, s.input_bound)
        if (lower > upper).any():
            return None, INFEASIBLE, 0.0
        if s.solver == "dense":
            start = time.perf_counter()
            u, status = qp.solve(s.weights, u_nom, c.A, c.b, lower, upper)
            elapsed = time.perf_counter() - start
            return (u if status == SOLVED else None), status, elapsed
        # rows scaled to unit norm: the same half-spaces, better conditioned
        norms = np.linalg.norm(c.A, axis=1)
        scale = 1.0 / np.where(norms > 1e-9, norms, 1.0)
        self._rows.evaluator().UpdateCoefficients(
            c.A * scale[:, None], c.b * scale, np.full(len(c.b), np.inf)
        )
        self._box.evaluator().set_bounds(lower, upper)
        self._cost.evaluator().UpdateCoefficients(2.0 * self._W, -2.0 * self._W @ u_nom)
        start = time.perf_counter()
        result = self._solver.Solve(self._prog, None, self._options)
        elapsed = time.perf_counter() - start
        if result.is_success():
            return result.GetSolution(self._u), SOLVED, elapsed
        infeasible = result.get_solution_result() in (
            SolutionResult.kInfeasibleConstraints, SolutionResult.kInfeasibleOrUnbounded
        )
        return None, INFEASIBLE if infeasible else SOLVER_FAILED, elapsed


def brake(x, settings: CbfQpSettings) -> np.ndarray:
    """The fallback: u = −k_brake ν, clipped to the acceleration bounds."""
    nu = barriers.speeds(np.asarray(x, float), settings.barriers.n)
    return np.clip(-settings.brake_gain * nu, -settings.input_bound, settings.input_bound)


class CbfQpController(LeafSystem):
    """The CBF-QP safety filter over the two-step nominal law (module docstring).

    Input ``state`` (2n+7): the plant's state in the paper's order.

    Outputs (``control``, ``clearance`` and ``qp_status`` read one cache entry, computed once
    per context):

    - ``control`` (n+3): (ρ1, ρ2, σ0..σn), the QP's solution, or the brake.
    - ``clearance`` (q+m): per obstacle (spheres, then rods), the minimum over the robot's
      bodies of the distance minus the radius [ft]: the LbCS controller's numbers.
    - ``qp_status`` (1): 0 solved, 1 infeasible (brake), 2 solver failure (brake).
    - ``qp_fallbacks`` (1): the number of integration steps that began with status ≠ 0
      (discrete state, counted by a per-step update).
    - ``phase`` (1): the two-step phase, 1 before the switch, 2 after (discrete state,
      latched by a witness function on d − c).

    .. pydrake_system::

        name: CbfQpController
        input_ports:
        - state
        output_ports:
        - control
        - clearance
        - qp_status
        - qp_fallbacks
        - phase
    """

    def __init__(self, settings: CbfQpSettings):
        super().__init__()
        self._settings = settings
        self._filter = SafetyFilter(settings)
        # the nominal law and the barriers' pipeline, their arrays gathered once (compiled
        # when numba is there)
        P = settings.scheme
        if kernel.AVAILABLE:
            self._nominal = nominal.NominalLaw(
                P.robot, P.pseudo_target, P.theta_initial, P.target, settings.nominal
            )
            self._constraints = barriers.CompiledConstraints(
                settings.barriers, settings.alpha1, settings.alpha2, settings.alpha_speed
            )
        else:
            def law(x, phase):
                return nominal.control(
                    x, P.robot, P.pseudo_target, P.theta_initial, P.target, phase,
                    settings.nominal,
                )

            self._nominal = law
            self._constraints = functools.partial(
                barriers.constraints_by_parts, B=settings.barriers, alpha1=settings.alpha1,
                alpha2=settings.alpha2, alpha_speed=settings.alpha_speed, compiled=False,
            )
        scheme = settings.scheme
        index = StateIndex(scheme.n)
        #: Instrumentation, not state: evaluations, fallbacks among them, total seconds of
        #: the evaluations and of the solver calls (for µs per evaluation).
        self.statistics = {"evaluations": 0, "fallbacks": 0, "seconds": 0.0, "solver_seconds": 0.0}
        self._state_port = self.DeclareVectorInputPort("state", index.size)
        self._phase_index = self.DeclareDiscreteState(np.array([1.0, np.nan]))
        self._count_index = self.DeclareDiscreteState(np.zeros(2))
        self._switch_witness = self.MakeWitnessFunction(
            "platform reaches the switch disc (d - c)",
            WitnessFunctionDirection.kPositiveThenNonPositive,
            self._switch_guard,
            UnrestrictedUpdateEvent(self._switch),
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize_phase)
        self.DeclarePerStepDiscreteUpdateEvent(self._count_step)
        prerequisites = {
            self.input_port_ticket(self._state_port.get_index()),
            self.discrete_state_ticket(self._phase_index),
        }
        self._evaluation = self.DeclareCacheEntry(
            "CBF-QP evaluation: barriers, nominal law and the QP's solution",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone, calc=self._calc_evaluation),
            prerequisites_of_calc=prerequisites,
        )
        ticket = {self._evaluation.ticket()}
        self.DeclareVectorOutputPort(
            "control", index.control_size, self._calc_control, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "clearance", scheme.num_obstacles, self._calc_clearance, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "qp_status", 1, self._calc_status, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "qp_fallbacks", 1, self._calc_fallbacks,
            prerequisites_of_calc={self.discrete_state_ticket(self._count_index)},
        )
        self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase,
            prerequisites_of_calc={self.discrete_state_ticket(self._phase_index)},
        )

    @property
    def settings(self) -> CbfQpSettings:
        return self._settings

    def phase(self, context) -> int:
        """The two-step phase in this context (1 or 2)."""
        return int(context.get_discrete_state(self._phase_index).GetAtIndex(PHASE))

    def switch_time(self, context) -> float:
        """The time of the switch to phase 2; NaN before it."""
        return context.get_discrete_state(self._phase_index).GetAtIndex(SWITCH_TIME)

    def step_counts(self, context) -> tuple[int, int]:
        """(integration steps, steps that began with a fallback) so far."""
        value = context.get_discrete_state(self._count_index).CopyToVector()
        return int(value[STEPS]), int(value[FALLBACK_STEPS])

    def cached_evaluation(self, context) -> CbfQpEvaluation:
        return self._evaluation.Eval(context)

    def evaluate(self, x, phase: int) -> CbfQpEvaluation:
        """The evaluation at state x in the given phase (no Context involved)."""
        start = time.perf_counter()
        s = self._settings
        x = np.asarray(x, float)
        u_nom = self._nominal(x, phase)
        c = self._constraints(x)
        u, status, solve_time = self._filter.solve(u_nom, c)
        if status != SOLVED:
            u = brake(x, s)
            self.statistics["fallbacks"] += 1
        self.statistics["evaluations"] += 1
        self.statistics["solver_seconds"] += solve_time
        self.statistics["seconds"] += time.perf_counter() - start
        return CbfQpEvaluation(u, u_nom, status, c, solve_time)

    def _calc_evaluation(self, context, abstract_value):
        x = self._state_port.Eval(context)
        abstract_value.set_value(self.evaluate(x, self.phase(context)))

    # ---- outputs ----

    def _calc_control(self, context, output):
        output.SetFromVector(self.cached_evaluation(context).control)

    def _calc_clearance(self, context, output):
        output.SetFromVector(self.cached_evaluation(context).clearance)

    def _calc_status(self, context, output):
        output.SetAtIndex(0, float(self.cached_evaluation(context).status))

    def _calc_fallbacks(self, context, output):
        output.SetAtIndex(0, float(self.step_counts(context)[1]))

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, float(self.phase(context)))

    # ---- events: the step counter and the two-step switch ----

    def _count_step(self, context, discrete_state):
        steps, fallbacks = self.step_counts(context)
        failed = self.cached_evaluation(context).status != SOLVED
        discrete_state.get_mutable_vector(self._count_index).SetFromVector(
            [steps + 1, fallbacks + int(failed)]
        )
        return EventStatus.Succeeded()

    def DoGetWitnessFunctions(self, context):
        return [self._switch_witness] if self.phase(context) == 1 else []

    def _distance(self, context) -> float:
        x = self._state_port.Eval(context)
        return float(np.hypot(*(x[:2] - self._settings.scheme.pseudo_target)))

    def _switch_guard(self, context):
        return self._distance(context) - self._settings.scheme.switch_distance

    def _latch(self, context, state):
        state.get_mutable_discrete_state(self._phase_index).SetFromVector(
            [2.0, context.get_time()]
        )

    def _switch(self, context, event, state):
        if self.phase(context) == 1:
            self._latch(context, state)
        return EventStatus.Succeeded()

    def _initialize_phase(self, context, state):
        if self._distance(context) <= self._settings.scheme.switch_distance:
            self._latch(context, state)
        return EventStatus.Succeeded()


def build_cbf_qp_diagram(scenario):
    """The plant and the CBF-QP controller in a closed loop.

    Args:
        scenario: a ``config.Scenario`` (its ``cbf_qp`` section; ``controller`` is not read).

    Returns:
        (diagram, plant, controller). The diagram exports ``state`` and the controller's
        outputs.
    """
    scheme = LbcsParameters.from_scenario(scenario)
    builder = DiagramBuilder()
    # the robot, system (3), starting at the scenario's pose at rest
    plant = builder.AddNamedSystem(
        "plant",
        MobileManipulatorPlant(RobotGeometry.from_config(scenario.robot), scheme.initial_state(scenario)),
    )
    # the CBF-QP safety filter over the two-step nominal law
    controller = builder.AddNamedSystem(
        "controller", CbfQpController(CbfQpSettings.from_scenario(scenario, scheme))
    )
    # close the loop: state -> controller -> control -> plant
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    for name in ("control", "clearance", "qp_status", "qp_fallbacks", "phase"):
        builder.ExportOutput(controller.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("cbf_qp_mobile_manipulator")
    return diagram, plant, controller
