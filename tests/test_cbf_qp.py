"""The CBF-QP baseline: its barriers, the QP's solution, the fallback, the phase, a short run."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import random_scenario, random_state
from pydrake.systems.analysis import Simulator

from lbcs_drake import config
from lbcs_drake.config import ScenarioError, load_scenario
from lbcs_drake.model import barriers, nominal, qp
from lbcs_drake.model.kinematics import dynamics, joint_positions
from lbcs_drake.model.potentials import LbcsParameters, minimum_distances
from lbcs_drake.systems.cbf_qp import (
    INFEASIBLE,
    SOLVED,
    CbfQpController,
    CbfQpSettings,
    SafetyFilter,
    brake,
    build_cbf_qp_diagram,
)
from lbcs_drake.systems.controller import LbcsController


def _settings(scenario, **gains):
    scenario = dataclasses.replace(scenario, cbf_qp=dataclasses.replace(scenario.cbf_qp, **gains))
    return scenario, CbfQpSettings.from_scenario(scenario)


def _evaluate(settings, x, phase=1):
    controller = CbfQpController(settings)
    context = controller.CreateDefaultContext()
    controller.GetInputPort("state").FixValue(context, x)
    if phase == 2:
        context.SetDiscreteState(0, np.array([2.0, 0.0]))
    return controller, context


def _rk4(x, u, robot, dt):
    def f(y):
        return dynamics(y, u, robot)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _near_obstacle_states(rng, scenario, count):
    """States of the platform close to an obstacle and moving, inside every barrier."""
    params = LbcsParameters.from_scenario(scenario)
    _, settings = _settings(scenario)
    centres = np.concatenate([params.sphere_centers[:, :2], params.rod_starts[:, :2]])
    states = []
    while len(states) < count:
        x = params.initial_state(scenario)
        n = params.n
        centre = centres[rng.integers(len(centres))]
        angle = rng.uniform(0, 2 * math.pi)
        x[0:2] = centre + rng.uniform(4.5, 7.0) * np.array([math.cos(angle), math.sin(angle)])
        x[2] = angle + math.pi + rng.normal(0, 0.5)  # roughly towards the obstacle
        x[3] = rng.uniform(0.5, 0.9) * params.v_max
        x[4] = rng.uniform(-0.5, 0.5) * params.varpi_max
        x[5 : 6 + n] += rng.normal(0, 0.1, size=n + 1)
        x[6 + n :] = rng.uniform(-0.6, 0.6, size=n + 1) * params.u_max
        if barriers.position_barriers(x, settings.barriers).h.min() > 0.02:
            states.append(x)
    return states


# ---- the barriers alone ------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 4])
def test_compiled_barriers_are_the_numpy_reference(rng, n):
    scenario = random_scenario(rng, n, spheres=2, rods=2)
    params = LbcsParameters.from_scenario(scenario)
    B = barriers.BarrierParameters.from_scheme(params, 0.1, 0.02, 0.9)
    for _ in range(5):
        x = random_state(rng, params, scenario)
        fast = barriers.position_barriers(x, B, compiled=True)
        ref = barriers.position_barriers(x, B, compiled=False)
        np.testing.assert_allclose(fast.h, ref.h, atol=1e-12)
        np.testing.assert_allclose(fast.gradient, ref.gradient, atol=1e-12)
        np.testing.assert_allclose(fast.clearance, ref.clearance, atol=1e-12)
    assert len(ref.h) == B.num_position_barriers == len(barriers.position_barrier_names(B))


def _case(rng, name):
    """A scenario of the file, or a random obstacle field with n links (``random n``)."""
    if name.startswith("random"):
        return random_scenario(rng, int(name.split()[1]), spheres=3, rods=2)
    return load_scenario(name=name)


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "random 1", "random 2",
                                  "random 4"])
def test_compiled_constraints_are_the_reference_by_parts(rng, name):
    """One compiled call per state gives the rows of position_barriers, barrier_rate and
    drift_of_rate: to rounding, and L_f ḣ to the rounding of its difference quotient,
    u Σ|∂h/∂q_j q̇_j| / ε (the two compute ∇_q h · q̇ in a different order)."""
    scenario = _case(rng, name)
    params = LbcsParameters.from_scenario(scenario)
    _, s = _settings(scenario)
    B = s.barriers
    fast = barriers.CompiledConstraints(B, s.alpha1, s.alpha2, s.alpha_speed)
    states = [random_state(rng, params, scenario) for _ in range(25)]
    states.append(params.initial_state(scenario))  # at rest: no drift
    for x in states:
        new = fast(x)
        ref = barriers.constraints_by_parts(x, B, s.alpha1, s.alpha2, s.alpha_speed,
                                            compiled=True)
        for field in ("A", "lower", "upper", "h", "rate"):
            np.testing.assert_allclose(getattr(new, field), getattr(ref, field), rtol=0,
                                       atol=1e-12, err_msg=field)
        for field in ("gradient", "clearance"):
            np.testing.assert_allclose(getattr(new.barriers, field),
                                       getattr(ref.barriers, field), rtol=0, atol=1e-12)
        assert new.barriers.pseudo_target_distance == pytest.approx(
            ref.barriers.pseudo_target_distance, abs=1e-12)
        f0 = dynamics(x, np.zeros(params.n + 3), params.robot)
        scale = np.max(np.abs(f0))
        if scale == 0.0:
            assert not new.drift.any() and not ref.drift.any()
            continue
        qdot = barriers.velocity_map(x, params.robot) @ barriers.speeds(x, params.n)
        terms = np.abs(ref.barriers.gradient) @ np.abs(qdot)
        floor = np.finfo(float).eps * (1.0 + terms) * scale / barriers.FD_STEP
        assert np.all(np.abs(new.drift - ref.drift) <= 4.0 * floor)
        assert np.all(np.abs(new.b - ref.b) <= 4.0 * floor + 1e-12)
    # the default path of constraints() is the compiled one
    c = barriers.constraints(states[0], B, s.alpha1, s.alpha2, s.alpha_speed)
    np.testing.assert_array_equal(c.b, fast(states[0]).b)


@pytest.mark.parametrize("name", ["scenario1", "random 3"])
def test_compiled_nominal_law_is_the_numpy_law(rng, name):
    scenario = _case(rng, name)
    params = LbcsParameters.from_scenario(scenario)
    _, s = _settings(scenario)
    P = params
    law = nominal.NominalLaw(P.robot, P.pseudo_target, P.theta_initial, P.target, s.nominal)
    for k in range(20):
        x = random_state(rng, params, scenario)
        if k % 2:  # near e0, below the caps (far from it, capped)
            x[:2] = P.pseudo_target + rng.normal(0.0, 0.3, size=2)
        for phase in (1, 2):
            ref = nominal.control(x, P.robot, P.pseudo_target, P.theta_initial, P.target,
                                  phase, s.nominal)
            np.testing.assert_allclose(law(x, phase), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 3])
def test_barrier_gradient_is_the_finite_difference_of_h(rng, n):
    """∇_q h (envelope theorem, ERRATA E6) against central differences of h; generic states
    (ERRATA E7)."""
    scenario = random_scenario(rng, n, spheres=1, rods=2)
    params = LbcsParameters.from_scenario(scenario)
    B = barriers.BarrierParameters.from_scheme(params, 0.0, 0.0, 1.0)
    q_index = [0, 1, 2, *range(5, 6 + n)]
    for _ in range(3):
        x = random_state(rng, params, scenario)
        grad = barriers.position_barriers(x, B).gradient
        eps = 1e-6
        for j, k in enumerate(q_index):
            xp, xm = x.copy(), x.copy()
            xp[k] += eps
            xm[k] -= eps
            slope = (barriers.position_barriers(xp, B).h - barriers.position_barriers(xm, B).h) / (
                2 * eps
            )
            np.testing.assert_allclose(grad[:, j], slope, atol=1e-6)


def test_clearance_is_the_lbcs_controllers(rng):
    scenario = random_scenario(rng, 2, spheres=2, rods=2, two_step="latched")
    params = LbcsParameters.from_scenario(scenario)
    _, settings = _settings(scenario)
    lbcs = LbcsController(params)
    lbcs_context = lbcs.CreateDefaultContext()
    for _ in range(3):
        x = random_state(rng, params, scenario)
        controller, context = _evaluate(settings, x)
        lbcs.GetInputPort("state").FixValue(lbcs_context, x)
        np.testing.assert_allclose(
            controller.GetOutputPort("clearance").Eval(context),
            lbcs.GetOutputPort("clearance").Eval(lbcs_context),
            atol=1e-12,
        )


# ---- the QP's solution satisfies every barrier condition -----------------------------------


@pytest.mark.parametrize("name", ["scenario1", "scenario3"])
def test_qp_solution_satisfies_every_barrier_condition_along_the_trajectory(rng, name):
    """At states moving towards an obstacle: ḣ and ḧ of every barrier from h along the plant's
    trajectory under the QP's u (finite differences of h(x(t)), system (3) integrated by RK4),
    match the module's, and ψ2 = ḧ + (α1 + α2) ḣ + α1 α2 h ≥ 0; the speed barriers satisfy
    ḣ + α h ≥ 0."""
    scenario = load_scenario(name=name)
    _, settings = _settings(scenario)
    robot = settings.scheme.robot
    a1, a2, a_speed = settings.alpha1, settings.alpha2, settings.alpha_speed
    active = solved = 0
    for x in _near_obstacle_states(rng, scenario, 10):
        controller, context = _evaluate(settings, x)
        ev = controller.cached_evaluation(context)
        if ev.status != SOLVED:  # moving fast at an obstacle, the conditions can conflict
            continue
        solved += 1
        u = controller.GetOutputPort("control").Eval(context)
        eps = 2e-4
        x_plus, x_minus = _rk4(x, u, robot, eps), _rk4(x, u, robot, -eps)

        def h(y):
            return barriers.position_barriers(y, settings.barriers, compiled=False).h

        h0, hp, hm = h(x), h(x_plus), h(x_minus)
        rate = (hp - hm) / (2 * eps)
        accel = (hp - 2 * h0 + hm) / eps**2
        c = ev.constraints
        np.testing.assert_allclose(c.rate, rate, atol=1e-5)
        np.testing.assert_allclose(c.drift + c.A @ u, accel, atol=1e-3)
        psi2 = accel + (a1 + a2) * rate + a1 * a2 * h0
        assert psi2.min() >= -1e-3
        active += int(np.any(np.abs(c.A @ u - c.b) < 1e-5 * np.maximum(1, np.abs(c.b))))
        # the speed barriers, along the same trajectory
        s0, sp, sm = (barriers.speed_barriers(y, settings.barriers) for y in (x, x_plus, x_minus))
        assert ((sp - sm) / (2 * eps) + a_speed * s0).min() >= -1e-6
    assert solved >= 5
    assert active >= 1  # the filter did something at some of the states


def test_unconstrained_states_get_the_nominal_law(rng):
    scenario = load_scenario(name="scenario1", text="{rods: []}")
    _, settings = _settings(scenario)
    P = settings.scheme
    x = P.initial_state(scenario)
    x[0:3] = [0.0, 0.0, -math.pi / 4]  # at rest, far from the walls, facing e0
    controller, context = _evaluate(settings, x)
    u_nom = nominal.control(x, P.robot, P.pseudo_target, P.theta_initial, P.target, 1,
                            settings.nominal)
    np.testing.assert_allclose(controller.GetOutputPort("control").Eval(context), u_nom, atol=1e-6)


def test_osqp_and_clarabel_agree(rng):
    scenario = load_scenario(name="scenario1")
    _, clarabel = _settings(scenario)
    _, osqp = _settings(scenario, solver="osqp")
    for x in _near_obstacle_states(rng, scenario, 3):
        u = []
        for settings in (clarabel, osqp):
            controller, context = _evaluate(settings, x)
            u.append(controller.GetOutputPort("control").Eval(context))
        np.testing.assert_allclose(u[0], u[1], atol=1e-4)


# ---- the fallback ----------------------------------------------------------------------


def _infeasible_case():
    """Link 1 falling fast onto its lower limit with a joint acceleration bound too small to
    stop it: ψ2 ≥ 0 needs σ1 ≥ (α1 + α2)|ω1| − α1 α2 h, far above the bound."""
    scenario = load_scenario(name="scenario1")
    scenario, settings = _settings(scenario, max_angular_acceleration=0.05)
    x = settings.scheme.initial_state(scenario)
    n = settings.scheme.n
    x[6], x[7] = math.radians(6.0), math.radians(-10.0)  # θ1 5° above its margin
    x[6 + n + 1] = -0.9  # ω1
    return scenario, settings, x


def test_fallback_brakes_on_an_infeasible_qp():
    _, settings, x = _infeasible_case()
    controller, context = _evaluate(settings, x)
    assert controller.GetOutputPort("qp_status").Eval(context)[0] == INFEASIBLE
    u = controller.GetOutputPort("control").Eval(context)
    np.testing.assert_allclose(u, brake(x, settings))
    nu = barriers.speeds(x, settings.scheme.n)
    assert np.all(u * nu <= 0)  # every speed decelerates
    assert np.all(np.abs(u) <= settings.input_bound)
    assert controller.statistics["fallbacks"] == 1


def test_fallbacks_are_counted_on_their_output():
    scenario, _, x = _infeasible_case()
    diagram, plant, controller = build_cbf_qp_diagram(scenario)
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    plant.set_state(plant.GetMyMutableContextFromRoot(root), x)
    simulator.AdvanceTo(0.2)
    ctx = controller.GetMyContextFromRoot(root)
    steps, fallbacks = controller.step_counts(ctx)
    assert steps > 0 and fallbacks >= 1
    assert diagram.GetOutputPort("qp_fallbacks").Eval(root)[0] == fallbacks


# ---- ports, phase ----------------------------------------------------------------------


def test_no_direct_feedthrough_to_the_phase_and_fallback_count():
    _, settings = _settings(load_scenario(name="scenario1"))
    controller = CbfQpController(settings)
    state = controller.GetInputPort("state").get_index()
    for name, feedthrough in (("control", True), ("clearance", True), ("qp_status", True),
                              ("qp_fallbacks", False), ("phase", False)):
        port = controller.GetOutputPort(name).get_index()
        assert controller.HasDirectFeedthrough(state, port) is feedthrough


def test_phase_latches_when_the_run_starts_inside_the_disc():
    scenario = load_scenario(name="scenario1", text="{start: {position: [10.3, -10.2]}}")
    diagram, _plant, controller = build_cbf_qp_diagram(scenario)
    simulator = Simulator(diagram)
    simulator.Initialize()
    ctx = controller.GetMyContextFromRoot(simulator.get_context())
    assert controller.phase(ctx) == 2 and controller.switch_time(ctx) == 0.0


def test_phase_two_moves_the_end_effector_towards_its_target():
    scenario = load_scenario(name="scenario1")
    _, settings = _settings(scenario)
    P = settings.scheme
    x = P.initial_state(scenario)
    x[0:2] = P.pseudo_target
    controller, context = _evaluate(settings, x, phase=2)
    assert controller.GetOutputPort("phase").Eval(context)[0] == 2.0
    u = controller.GetOutputPort("control").Eval(context)
    # from rest the joint accelerations set the first joint rates: the end-effector's velocity
    # after a short time is J_θ σ dt, which must point towards ea (J_θ by central differences
    # of the forward kinematics, not the controller's own Jacobian)
    J = _finite_difference_jacobian(x, P.robot, -1)[:, 3:]
    p_E = joint_positions(x, P.robot)[-1]
    assert (J @ u[2:]) @ (P.target - p_E) > 0


def _finite_difference_jacobian(x, robot, row, step=1e-6):
    """∂/∂q of joint_positions(x)[row], q = (x0, y0, ϑ, θ0..θn), by central differences."""
    n = robot.n
    indices = [0, 1, 2, *range(5, 6 + n)]
    J = np.zeros((3, len(indices)))
    for k, i in enumerate(indices):
        e = np.zeros_like(x)
        e[i] = step
        J[:, k] = (joint_positions(x + e, robot)[row] - joint_positions(x - e, robot)[row]) / (
            2 * step)
    return J


@pytest.mark.parametrize("n", [1, 2, 4])
def test_arm_jacobians_are_finite_differences_of_the_kinematics(rng, n):
    """nominal.arm_jacobian (phase 2's law) and barriers.point_jacobians (every link end's
    barrier rows) against central differences of kinematics.joint_positions."""
    scenario = random_scenario(rng, n)
    P = LbcsParameters.from_scenario(scenario)
    for _ in range(5):
        x = random_state(rng, P, scenario)
        ends = joint_positions(x, P.robot)[1:]
        points = barriers.point_jacobians(x, P.robot, ends, np.arange(1, n + 1), np.ones(n))
        for j in range(1, n + 1):
            J = _finite_difference_jacobian(x, P.robot, j)
            np.testing.assert_allclose(points[j - 1], J, atol=1e-7)
        np.testing.assert_allclose(nominal.arm_jacobian(x, P.robot),
                                   _finite_difference_jacobian(x, P.robot, -1)[:, 3:], atol=1e-7)


# ---- a short closed-loop run -----------------------------------------------------------


def test_short_run_of_scenario1_is_safe_and_makes_progress():
    scenario = load_scenario(name="scenario1")
    diagram, _plant, controller = build_cbf_qp_diagram(scenario)
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    P = controller.settings.scheme
    d0 = float(np.hypot(*(P.initial_state(scenario)[:2] - P.pseudo_target)))
    min_clearance = np.inf
    for t in np.arange(0.25, 12.01, 0.25):
        simulator.AdvanceTo(t)
        clearance = diagram.GetOutputPort("clearance").Eval(root)
        # the clearance from the geometry, independently of the controller
        x = diagram.GetOutputPort("state").Eval(root)
        _spheres, rods = minimum_distances(x, P)
        np.testing.assert_allclose(clearance, (rods.distance - P.rod_radii).min(axis=0))
        min_clearance = min(min_clearance, clearance.min())
    x = diagram.GetOutputPort("state").Eval(root)
    d = float(np.hypot(*(x[:2] - P.pseudo_target)))
    assert min_clearance > 0
    assert d < 0.5 * d0
    assert controller.step_counts(controller.GetMyContextFromRoot(root))[1] == 0


# ---- config ----------------------------------------------------------------------------


def test_default_controller_is_lbcs_and_the_section_loads():
    scenario = load_scenario()
    assert scenario.controller == "lbcs"
    assert scenario.cbf_qp == config.CbfQpGains()
    s = load_scenario(text="{controller: cbf_qp, cbf_qp: {alpha1: 3.0, solver: osqp}}")
    assert (s.controller, s.cbf_qp.alpha1, s.cbf_qp.solver) == ("cbf_qp", 3.0, "osqp")
    assert s.cbf_qp.alpha2 == config.CbfQpGains().alpha2


@pytest.mark.parametrize(
    "text, match",
    [
        ("{controller: mpc}", r"controller: must be one of lbcs, cbf_qp, got 'mpc'"),
        ("{cbf_qp: {alpha1: 0}}", r"cbf_qp.alpha1: must be positive, got 0"),
        ("{cbf_qp: {safety_margin: -0.1}}", r"cbf_qp.safety_margin: must be non-negative"),
        ("{cbf_qp: {limit_fraction: 1.5}}", r"cbf_qp.limit_fraction: must be in \(0, 1\]"),
        ("{cbf_qp: {solver: gurobi}}", r"cbf_qp.solver: must be one of dense, clarabel, osqp"),
        ("{cbf_qp: {alpha3: 1.0}}", r"cbf_qp.alpha3: unknown key"),
        ("{cbf_qp: {alpha2: .nan}}", r"cbf_qp.alpha2: must be finite"),
        ("{cbf_qp: {brake_gain: fast}}", r"cbf_qp.brake_gain: expected a number"),
    ],
)
def test_a_bad_cbf_qp_value_is_one_clear_line(text, match):
    with pytest.raises(ScenarioError, match=match) as info:
        load_scenario(text=text)
    assert "\n" not in str(info.value)


# ---- the dense solver (model.qp) -------------------------------------------------------


def _clarabel(weights, u_nom, A, b, lower, upper):
    """The reference: the same program through Drake's Clarabel at tight tolerances."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

    prog = MathematicalProgram()
    u = prog.NewContinuousVariables(len(weights))
    prog.AddQuadraticCost(np.diag(2 * weights), -2 * weights * u_nom, u, is_convex=True)
    if len(b):
        prog.AddLinearConstraint(A, b, np.full(len(b), np.inf), u)
    prog.AddBoundingBoxConstraint(lower, upper, u)
    solver = ClarabelSolver()
    options = SolverOptions()
    for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
        options.SetOption(solver.solver_id(), key, 1e-12)
    result = solver.Solve(prog, None, options)
    return (result.GetSolution(u), SOLVED) if result.is_success() else (None, INFEASIBLE)


def _random_qp(rng, feasible: bool):
    n = int(rng.integers(2, 7))
    K = int(rng.integers(0, 25))
    weights = rng.uniform(0.1, 10.0, n)
    u_nom = rng.normal(0.0, 3.0, n)
    A = rng.normal(size=(K, n))
    x0 = rng.normal(0.0, 1.0, n)  # inside every row and the box: feasible
    b = A @ x0 - rng.uniform(0.0, 2.0, K)
    if K > 3:
        A[1], b[1] = A[0], b[0] + rng.choice([0.0, 0.1])  # a duplicate, or a parallel row
        A[2], b[2] = 2.0 * A[0], 2.0 * b[0]  # the same half-space, scaled
        A[3] *= 1e-12  # a (nearly) constant row, 0·u ≥ b
        b[3] = -abs(b[3])
    lower = np.minimum(-rng.uniform(0.5, 5.0, n), x0 - 0.1)
    upper = np.maximum(rng.uniform(0.5, 5.0, n), x0 + 0.1)
    if rng.random() < 0.3:
        lower[0] = -np.inf
    if not feasible:
        if K and rng.random() < 0.5:
            b[-1] += 100.0  # beyond the box
        else:
            A = np.vstack([A, A[:1] if K else np.eye(n)[:1], -(A[:1] if K else np.eye(n)[:1])])
            b = np.concatenate([b, [1.0], [-0.5]])  # a·u ≥ 1 and a·u ≤ 0.5
    return weights, u_nom, A, b, lower, upper


@pytest.mark.parametrize("feasible", [True, False])
def test_dense_solver_is_clarabel_on_random_qps(rng, feasible):
    active = 0
    for _ in range(150):
        problem = _random_qp(rng, feasible)
        u, status = qp.solve(*problem)
        u_ref, status_ref = _clarabel(*problem)
        assert status == status_ref
        if status_ref == SOLVED:
            np.testing.assert_allclose(u, u_ref, atol=1e-6)
            _, _, A, b, lower, upper = problem
            assert np.all(A @ u >= b - 1e-9)
            assert np.all((lower - 1e-12 <= u) & (u <= upper + 1e-12))
            active += np.count_nonzero(np.abs(A @ u - b) < 1e-8)
    if feasible:
        assert active > 50  # the rows bind: these are not just u_nom


def test_dense_solver_projects_onto_one_half_space():
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(1, 6))
        w, u_nom, a = rng.uniform(0.1, 10.0, n), rng.normal(size=n), rng.normal(size=n)
        b = a @ u_nom + rng.normal()
        # the W-weighted projection: u = u_nom + max(0, b − a·u_nom) W⁻¹a / (aᵀW⁻¹a)
        expected = u_nom + max(0.0, b - a @ u_nom) * (a / w) / (a @ (a / w))
        free = np.full(n, np.inf)
        u, status = qp.solve(w, u_nom, a[None, :], [b], -free, free)
        assert status == SOLVED
        np.testing.assert_allclose(u, expected, atol=1e-12)


def test_dense_solver_clips_to_a_box():
    rng = np.random.default_rng(8)
    for _ in range(50):
        n = int(rng.integers(1, 6))
        w, u_nom = rng.uniform(0.1, 10.0, n), rng.normal(0.0, 3.0, n)
        lower, upper = -rng.uniform(0.0, 2.0, n), rng.uniform(0.0, 2.0, n)
        u, status = qp.solve(w, u_nom, np.zeros((0, n)), np.zeros(0), lower, upper)
        assert status == SOLVED
        np.testing.assert_allclose(u, np.clip(u_nom, lower, upper), atol=1e-12)


def test_dense_solver_reports_infeasibility():
    free = np.full(2, np.inf)
    a = np.array([[1.0, 1.0], [-1.0, -1.0]])
    assert qp.solve(np.ones(2), np.zeros(2), a, [1.0, -0.5], -free, free)[1] == INFEASIBLE
    assert qp.solve(np.ones(2), np.zeros(2), a, [1.0, -1.0], -free, free)[1] == SOLVED  # a line
    # a constant row that cannot hold, and a box crossed
    assert qp.solve(np.ones(2), np.zeros(2), np.zeros((1, 2)), [0.1], -free, free)[1] == INFEASIBLE
    assert qp.solve(np.ones(2), np.zeros(2), np.zeros((0, 2)), [], [0.0, 1.0], [1.0, 0.0])[1] \
        == INFEASIBLE


def test_dense_filter_is_clarabels_near_obstacles_and_brakes_when_infeasible(rng):
    scenario = load_scenario(name="scenario1")
    _, dense = _settings(scenario, solver="dense")
    P = dense.scheme
    for x in _near_obstacle_states(rng, scenario, 5):
        u_nom = nominal.control(x, P.robot, P.pseudo_target, P.theta_initial, P.target, 1,
                                dense.nominal)
        c = barriers.constraints(x, dense.barriers, dense.alpha1, dense.alpha2, dense.alpha_speed)
        u, status, _ = SafetyFilter(dense).solve(u_nom, c)
        scale = 1.0 / np.linalg.norm(c.A, axis=1)[:, None]
        u_ref, status_ref = _clarabel(dense.weights, u_nom, c.A * scale, c.b * scale[:, 0],
                                      c.lower, c.upper)
        assert status == status_ref == SOLVED
        np.testing.assert_allclose(u, u_ref, atol=1e-6)
    _, settings, x = _infeasible_case()
    settings = dataclasses.replace(settings, solver="dense")
    controller, context = _evaluate(settings, x)
    assert controller.GetOutputPort("qp_status").Eval(context)[0] == INFEASIBLE
    np.testing.assert_allclose(controller.GetOutputPort("control").Eval(context), brake(x, settings))
