"""Scalar conversion of the controller and the closed loop, the generic law (13), and the
linearization at the goal (lbcs_drake.run.stability, ERRATA E17).

Truths: law (13) built from AutoDiffXd's gradient of L (12) alone, and L's central difference
along the closed loop's vector field, for the generic law; central differences for every
Jacobian, a closed-form inverse kinematics for the goal, Drake's own queries
(HasDirectFeedthrough, Linearize) for the ports and the equilibrium.
"""

import math

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import Linearize

from lbcs_drake import cli
from lbcs_drake.config import load_scenario
from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.escape import EscapeSettings
from lbcs_drake.model.kinematics import StateIndex, dynamics
from lbcs_drake.model.potentials import LbcsParameters
from lbcs_drake.run import stability
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.systems.controller import LbcsController, LbcsController_
from lbcs_drake.systems.modes.escape import SEGMENT, Escape
from lbcs_drake.systems.modes.latch import PHASE, Latch

#: (two_step, latched phase held): every mode of the closed loop
MODES = [("exact", None), ("gain_scheduled", None), ("latched", 1), ("latched", 2)]


def _scenario(two_step="latched", name="scenario1"):
    return load_scenario(name=name, text=f"{{two_step: {two_step}}}")


def _moving_state(P, scenario, rng, inside_disc=False):
    """The start pose, disturbed and moving (inside the switch disc when asked)."""
    x = P.initial_state(scenario)
    x = x + rng.uniform(-0.05, 0.05, x.size)
    x[3:5] = rng.uniform(-0.5, 0.5, 2) * [P.v_max, P.varpi_max]
    n = P.n
    x[6 + n :] = rng.uniform(-0.3, 0.3, n + 1) * P.u_max
    if inside_disc:
        x[0:2] = P.pseudo_target + 0.5 * P.switch_distance * np.array([0.6, -0.8])
    return x


def _goal_state(P, heading):
    """A goal of phase 2 by closed-form inverse kinematics: the platform at e0 at rest with
    the given heading, the end-effector at ea (n = 2, elbow nearest the start angles)."""
    assert P.n == 2
    l1, l2 = P.robot.link_lengths
    x = np.zeros(2 * P.n + 7)
    x[0:2], x[2] = P.pseudo_target, heading
    dx, dy = P.target[0] - x[0], P.target[1] - x[1]
    x[5] = math.atan2(dy, dx) - heading  # θ0: ϑ + θ0 points the arm at the target
    r, z = math.hypot(dx, dy), P.target[2] - P.robot.base_height
    D = math.hypot(r, z)
    spread = math.acos((l1 * l1 + D * D - l2 * l2) / (2 * l1 * D))
    theta1 = min((math.atan2(z, r) + s * spread for s in (1, -1)),
                 key=lambda t: abs(t - P.theta_initial[1]))
    x[6] = theta1
    x[7] = math.atan2(z - l1 * math.sin(theta1), r - l1 * math.cos(theta1))
    return x


def _central_jacobian(f, x, eps=1e-6):
    columns = []
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = eps
        columns.append((f(x + e) - f(x - e)) / (2 * eps))
    return np.stack(columns, axis=1)


# ---- the generic law (13) ----


def _gradient_of_l(x, P, phase, monkeypatch, hold_h=False):
    """∇L by AutoDiffXd through L (12) alone (:func:`potentials.lyapunov`), not the law's
    analytic gradient. hold_h: the two-step weights h and k3 held at their values at x, as
    gain_scheduled's law takes them (a gain, ERRATA E11)."""
    with monkeypatch.context() as patch:
        if hold_h:
            dxy = x[:2] - P.pseudo_target
            h, k3, _, _ = potentials._weights(P.two_step, phase, float(dxy @ dxy), P)
            patch.setattr(potentials, "_weights", lambda *_: (h, k3, 0.0, 0.0))
        L = potentials.lyapunov(InitializeAutoDiff(x).ravel(), P, phase)
    return ExtractGradient(np.array([L])).ravel()


def _law_13(x, P, grad):
    """Law (13) from a gradient of L: each speed's acceleration is the one that makes the
    terms of ∇L·f(x, u) it multiplies sum to −δ speed², with system (3)'s f:
    (ẋ0, ẏ0) = v (cos ϑ, sin ϑ) + ℓ0/2 ϖ (−sin ϑ, cos ϑ), ϑ̇ = ϖ, θ̇i = ωi, ν̇ = u."""
    idx = StateIndex(P.n)
    delta, half = P.convergence, 0.5 * P.robot.axle_distance
    c, s = math.cos(x[2]), math.sin(x[2])
    v, varpi, omega = x[3], x[4], x[idx.omega]
    u = np.empty(idx.control_size)
    # v (δ v + Lx cos ϑ + Ly sin ϑ) + Lv ρ1 = 0, likewise ϖ (with Lϑ) and each ωi (with Lθi)
    u[0] = -(delta * v + grad[0] * c + grad[1] * s) * v / grad[3]
    u[1] = -(delta * varpi - grad[0] * half * s + grad[1] * half * c + grad[2]) * varpi / grad[4]
    u[2:] = -(delta * omega + grad[idx.theta]) * omega / grad[idx.omega]
    return u


@pytest.mark.parametrize("two_step, phase", MODES)
@pytest.mark.parametrize("inside", [False, True])
# 16 ft: the rod's cut-off band at the start (E22); a speed floor of 2 (E25)
@pytest.mark.parametrize("barrier_range,speed_floor", [(0.0, 0.0), (16.0, 0.0), (0.0, 2.0)])
def test_control_law_is_the_gradient_law_of_l(two_step, phase, inside, barrier_range,
                                              speed_floor, monkeypatch):
    scenario = load_scenario(name="scenario1", text=(
        f"{{two_step: {two_step}, barriers: {{range: {barrier_range}, "
        f"speed_floor: {speed_floor}}}}}"))
    P = LbcsParameters.from_scenario(scenario)
    idx = StateIndex(P.n)
    rng = np.random.default_rng(3)
    phase = phase or 1
    for _ in range(5):
        x = _moving_state(P, scenario, rng, inside)
        control, L, rate, dissipation = potentials.control_law(x, P, phase)
        grad = _gradient_of_l(x, P, phase, monkeypatch)
        law_grad = _gradient_of_l(x, P, phase, monkeypatch, hold_h=two_step == "gain_scheduled")
        # law (13) built from AutoDiffXd's ∇L (h a gain in gain_scheduled)
        np.testing.assert_allclose(control, _law_13(x, P, law_grad), rtol=1e-10,
                                   atol=1e-10 * np.abs(control).max())
        assert L == pytest.approx(potentials.lyapunov(x, P, phase), rel=1e-14)
        # dL/dt: L's central difference along the closed loop's vector field f(x, u(x))
        f = dynamics(x, control, P.robot)
        step = 1e-6
        along = (potentials.lyapunov(x + step * f, P, phase)
                 - potentials.lyapunov(x - step * f, P, phase)) / (2 * step)
        assert rate == pytest.approx(along, rel=1e-6, abs=1e-6)
        assert rate == pytest.approx(grad @ f, rel=1e-10)
        # the dissipation by hand; dL/dt is it but for gain_scheduled's ∇h term
        omega = x[idx.omega]
        by_hand = -P.convergence * (x[3] ** 2 + x[4] ** 2 + omega @ omega)
        assert dissipation == pytest.approx(by_hand, rel=1e-14)
        assert rate - dissipation == pytest.approx((grad - law_grad) @ f, abs=1e-9 * abs(rate))
        if two_step != "gain_scheduled" or not inside:
            assert rate == pytest.approx(dissipation, rel=1e-10)
        else:  # the term law (13) leaves out here
            assert abs(rate - dissipation) > 1.0
        # on AutoDiffXd the values are the same
        values = potentials.control_law(InitializeAutoDiff(x).ravel(), P, phase)
        np.testing.assert_allclose(ExtractValue(values[0]).ravel(), control, rtol=1e-14,
                                   atol=1e-14)
        assert values[2].value() == pytest.approx(rate, rel=1e-14)


@pytest.mark.parametrize("two_step, phase", MODES)
def test_control_law_autodiff_jacobian_is_central_differences(two_step, phase):
    scenario = _scenario(two_step)
    P = LbcsParameters.from_scenario(scenario)
    x = _moving_state(P, scenario, np.random.default_rng(7), inside_disc=two_step != "latched")
    control, L, rate, _ = potentials.control_law(InitializeAutoDiff(x).ravel(), P, phase or 1)
    assert isinstance(L, AutoDiffXd)

    def outputs(y):
        u, L, rate, _ = potentials.control_law(y, P, phase or 1)
        return np.concatenate([u, [L, rate]])

    expected = _central_jacobian(outputs, x)
    got = np.vstack([ExtractGradient(control), ExtractGradient(np.array([L, rate]))])
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


# ---- one evaluation type; the ports' prerequisites ----


def test_cached_evaluation_is_one_type_with_and_without_the_kernel():
    if not kernel.AVAILABLE:
        pytest.skip("the compiled kernel is not available")
    scenario = _scenario()
    P = LbcsParameters.from_scenario(scenario)
    x = _moving_state(P, scenario, np.random.default_rng(1))
    evaluations = []
    for compiled in (True, False):
        controller = LbcsController(P, compiled=compiled)
        context = controller.CreateDefaultContext()
        controller.GetInputPort("state").FixValue(context, x)
        evaluations.append(controller.cached_evaluation(context))
        assert isinstance(controller.evaluation(context), potentials.Evaluation)
    fast, reference = evaluations
    # one interface: the kernel's is the subclass that decodes its packed result lazily
    assert type(reference) is potentials.LawEvaluation
    assert isinstance(fast, potentials.LawEvaluation)
    for name in potentials.LawEvaluation.__slots__:
        np.testing.assert_allclose(getattr(fast, name), getattr(reference, name),
                                   rtol=1e-9, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("two_step, escape", [("latched", False), ("latched", True),
                                               ("exact", False), ("exact", True)])
def test_phase_and_mode_ports_read_the_state_only_when_geometric(two_step, escape):
    P = LbcsParameters.from_scenario(_scenario(two_step))
    settings = EscapeSettings(mode="landmark") if escape else None
    controller = LbcsController(P, escape_settings=settings)
    state = controller.GetInputPort("state").get_index()

    def feedthrough(name):
        return controller.HasDirectFeedthrough(state, controller.GetOutputPort(name).get_index())

    assert feedthrough("control") and feedthrough("lyapunov")
    assert feedthrough("phase") is (two_step == "exact")  # latched: the discrete state alone
    assert not feedthrough("mode")


@pytest.mark.parametrize("two_step, escape, phase", [
    ("latched", False, None), ("latched", True, None), ("exact", False, None),
    ("exact", True, None), ("latched", False, 2)])
def test_segment_is_the_phase_port_and_the_modes_segment(two_step, escape, phase):
    """segment() (the monitor's, from a cache entry) against the ports, as the discrete
    state and the state change."""
    scenario = _scenario(two_step)
    P = LbcsParameters.from_scenario(scenario)
    settings = EscapeSettings(mode="landmark") if escape else None
    controller = LbcsController(P, escape_settings=settings, fixed_phase=phase)
    context = controller.CreateDefaultContext()
    rng = np.random.default_rng(7)

    def ports():
        return (int(controller.GetOutputPort("phase").Eval(context)[0]),
                float(controller.GetOutputPort("mode").Eval(context)[2]))

    for inside in (False, True, False):
        controller.GetInputPort("state").FixValue(context, _moving_state(P, scenario, rng, inside))
        assert controller.segment(context) == ports()
        groups = {type(group): group for group in controller.mode_groups}
        if two_step == "latched" and phase is None:  # the latched phase switches
            index = groups[Latch].index
            latched = context.get_discrete_state(index).CopyToVector()
            latched[PHASE] = 3.0 - latched[PHASE]
            context.SetDiscreteState(index, latched)
            assert controller.segment(context) == ports()
        if escape:  # the escape's segment moves
            index = groups[Escape].book_index
            values = context.get_discrete_state(index).CopyToVector()
            values[SEGMENT] += 1.0
            context.SetDiscreteState(index, values)
            assert controller.segment(context) == ports()


def test_fixed_phase_has_no_discrete_state_and_refuses_other_modes():
    P = LbcsParameters.from_scenario(_scenario())
    for phase in (1, 2):
        controller = LbcsController(P, fixed_phase=phase)
        context = controller.CreateDefaultContext()
        assert context.num_discrete_state_groups() == 0
        assert controller.GetOutputPort("phase").Eval(context)[0] == phase
    assert LbcsController(P).CreateDefaultContext().num_discrete_state_groups() == 1
    with pytest.raises(ValueError, match="latched mode only"):
        LbcsController(LbcsParameters.from_scenario(_scenario("exact")), fixed_phase=2)
    with pytest.raises(ValueError, match="1 or 2"):
        LbcsController(P, fixed_phase=3)
    with pytest.raises(ValueError, match="escape"):
        LbcsController(P, fixed_phase=2, escape_settings=EscapeSettings(mode="landmark"))


# ---- scalar conversion ----


@pytest.mark.parametrize("two_step, phase", MODES + [("latched", None)])
def test_controller_converts_to_autodiff_and_clones(two_step, phase):
    scenario = _scenario(two_step)
    P = LbcsParameters.from_scenario(scenario)
    x = _moving_state(P, scenario, np.random.default_rng(5))
    controller = LbcsController(P, fixed_phase=phase)
    controller.set_name("law")
    converted = controller.ToAutoDiffXd()
    clone = controller.Clone()
    assert isinstance(converted, LbcsController_[AutoDiffXd])
    assert isinstance(clone, LbcsController) and clone.get_name() == "law"
    back = converted.ToScalarType[float]()
    assert isinstance(back, LbcsController)

    def outputs(system, y):
        context = system.CreateDefaultContext()
        system.GetInputPort("state").FixValue(context, y)
        return [system.GetOutputPort(name).Eval(context)
                for name in ("control", "lyapunov", "clearance", "phase", "mode")]

    expected = outputs(controller, x)
    for system in (clone, back):
        for got, want in zip(outputs(system, x), expected):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    x_ad = InitializeAutoDiff(x).ravel()
    got = outputs(converted, x_ad)
    for value, want in zip(got, expected):
        np.testing.assert_allclose(ExtractValue(value).ravel(), want, rtol=1e-9, atol=1e-9)
    control_jacobian = ExtractGradient(got[0])

    def control(y):
        return outputs(controller, y)[0]

    expected_jacobian = _central_jacobian(control, x)
    np.testing.assert_allclose(control_jacobian, expected_jacobian, rtol=1e-6,
                               atol=1e-6 * np.abs(expected_jacobian).max())


def test_controller_refuses_symbolic_with_a_clear_error():
    controller = LbcsController(LbcsParameters.from_scenario(_scenario()))
    with pytest.raises(RuntimeError, match="does not support scalar conversion"):
        controller.ToSymbolic()


def test_the_logged_diagram_converts_and_clones():
    """build_diagram's loggers (VectorLogSink) convert too: the whole diagram converts."""
    scenario = _scenario()
    diagram, handles = build_diagram(scenario)
    x = _moving_state(handles.params, scenario, np.random.default_rng(2))

    def xdot(system):
        context = system.CreateDefaultContext()
        plant = system.GetSubsystemByName("plant")
        plant.GetMyMutableContextFromRoot(context).SetContinuousState(x)
        return system.EvalTimeDerivatives(context).CopyToVector()

    expected = xdot(diagram)
    np.testing.assert_allclose(xdot(diagram.Clone()), expected, rtol=1e-12)
    got = xdot(diagram.ToAutoDiffXd())
    np.testing.assert_allclose(ExtractValue(got).ravel(), expected, rtol=1e-9, atol=1e-12)


# ---- linearization ----


@pytest.mark.parametrize("two_step, phase", MODES)
@pytest.mark.parametrize("inside", [False, True])
def test_linearization_is_central_differences_in_every_mode(two_step, phase, inside):
    scenario = _scenario(two_step)
    loop = stability.build_closed_loop(scenario, phase)
    x = _moving_state(loop.params, scenario, np.random.default_rng(11), inside)
    A = stability.linearize(loop, x)
    expected = _central_jacobian(lambda y: stability.derivatives(loop, y), x)
    np.testing.assert_allclose(A, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


@pytest.mark.parametrize("two_step, phase", [("exact", None), ("gain_scheduled", None),
                                              ("latched", 2)])
def test_the_goal_is_a_continuum_of_equilibria_along_heading_minus_base(two_step, phase):
    """ERRATA E17: at the goal f = 0, and A has one zero eigenvalue along (1, −1) in (ϑ, θ0);
    the others are stable."""
    scenario = _scenario(two_step)
    loop = stability.build_closed_loop(scenario, phase)
    x_goal = _goal_state(loop.params, heading=0.3)
    assert np.linalg.norm(stability.derivatives(loop, x_goal)) < 1e-9
    # Drake's Linearize, which checks the equilibrium itself
    linear = Linearize(loop.diagram, stability._context(loop, x_goal),
                       input_port_index=InputPortSelection.kNoInput,
                       output_port_index=OutputPortSelection.kNoOutput,
                       equilibrium_check_tolerance=1e-9)
    A = linear.A()
    expected = _central_jacobian(lambda y: stability.derivatives(loop, y), x_goal)
    np.testing.assert_allclose(A, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())

    report = stability.analyse(loop, x_goal)
    assert report.residual < 1e-9
    assert len(report.zero_eigenvalues()) == 1 and len(report.null_directions) == 1
    direction = np.zeros(x_goal.size)
    direction[[2, 5]] = [1.0, -1.0]
    np.testing.assert_allclose(report.null_directions[0], direction / math.sqrt(2), atol=1e-6)
    moving = report.eigenvalues[np.abs(report.eigenvalues) > report.zero_tolerance]
    assert np.all(moving.real < 0) and report.slowest_decay_rate == pytest.approx(
        -moving.real.max())
    # moving along the set stays at an equilibrium
    shifted = x_goal + 0.2 * direction
    assert np.linalg.norm(stability.derivatives(loop, shifted)) < 1e-9


def test_stability_refines_a_state_near_the_goal_to_the_goal_set():
    scenario = _scenario()
    P = LbcsParameters.from_scenario(scenario)
    x_goal = _goal_state(P, heading=-0.4)
    near = x_goal + np.random.default_rng(4).uniform(-0.02, 0.02, x_goal.size)
    report = stability.stability(scenario, near)
    assert report.phase == 2 and report.residuals[0] > 1e-3 and report.residual < 1e-9
    x = report.state
    np.testing.assert_allclose(x[0:2], P.pseudo_target, atol=1e-8)  # the goal: d = 0, E = 0
    np.testing.assert_allclose(potentials.evaluate(x, P, 2).end_effector_error, 0.0, atol=1e-8)
    assert len(report.null_directions) == 1 and "ϑ +0.7071, θ0 -0.7071" in report.table()


def test_stability_command_prints_the_table(monkeypatch, capsys):
    P = LbcsParameters.from_scenario(_scenario())
    x_goal = _goal_state(P, heading=0.1)
    monkeypatch.setattr(stability, "_final_state", lambda scenario, limit: (x_goal, "converged"))
    assert cli.main(["stability", "--scenario_name", "scenario1"]) == 0
    out = capsys.readouterr().out
    assert "scenario1: linearization at the goal (latched, phase 2)" in out
    assert "(zero)" in out and "slowest decay rate" in out


def test_stability_command_bad_scenario_is_one_line_and_exit_code_2(capsys):
    assert cli.main(["stability", "--scenario_text", "{two_step: sideways}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lbcs-drake: error:")
