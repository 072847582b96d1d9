"""The compiled kernel against the NumPy reference of potentials.evaluate."""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.potentials import LbcsParameters

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not installed")


@pytest.mark.parametrize("trial", range(30))
def test_kernel_matches_the_reference(trial):
    rng = np.random.default_rng(1000 + trial)
    n = 1 + trial % 5
    mode = ("exact", "gain_scheduled", "latched")[trial % 3]
    scenario = random_scenario(rng, n, spheres=trial % 3, rods=(trial // 3) % 3, two_step=mode)
    scenario.workspace.bound_all_corners = bool(trial % 2)
    params = LbcsParameters.from_scenario(scenario)
    fast = kernel.FastParameters(params)
    x = random_state(rng, params, scenario, inside_disc=bool(trial % 2))
    for phase in (1, 2):
        ref = potentials.evaluate(x, params, phase)
        got = kernel.FastEvaluation(x, fast, phase)
        np.testing.assert_allclose(got.control, ref.control, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            [got.lyapunov, got.lyapunov_rate, got.dissipation],
            [ref.lyapunov, ref.lyapunov_rate, ref.dissipation],
            rtol=1e-10, atol=1e-12,
        )
        np.testing.assert_allclose(got.clearance, ref.clearance, rtol=1e-12, atol=1e-12)
        assert got.pseudo_target_distance == pytest.approx(ref.pseudo_target_distance, rel=1e-12)
        assert got.end_effector_error == pytest.approx(ref.end_effector_error, rel=1e-12)
        assert got.min_joint_margin == pytest.approx(ref.min_joint_margin, rel=1e-12)
        assert got.min_workspace_margin == pytest.approx(ref.min_workspace_margin, rel=1e-12)
        assert got.in_domain == ref.in_domain
        np.testing.assert_allclose(got.barrier_margins, ref.barrier_margins, rtol=1e-12)


@pytest.mark.parametrize("where", ["speed", "rod", "corner", "angle"])
def test_kernel_domain_check_agrees(where):
    from lbcs_drake import config

    scenario = config.load_scenario()
    params = LbcsParameters.from_scenario(scenario)
    x = params.initial_state(scenario)
    if where == "speed":
        x[3] = 1.001 * params.v_max
    elif where == "rod":
        x[0:2] = [-4.5, 3.0]
    elif where == "corner":
        x[0:2] = [-19.0, 0.0]
        x[2] = 0.5 * np.pi  # a left corner beyond the wall x = −η1
    else:
        x[6] = -0.01  # θ1 below the horizontal
    ref = potentials.evaluate(x, params)
    got = kernel.FastEvaluation(x, kernel.FastParameters(params))
    assert not ref.in_domain and not got.in_domain


def _both_entries():
    """The entry point in use and numba's JIT of the same source."""
    entry = kernel._entry or kernel._resolve()
    return entry, kernel._jit()[0]


@pytest.mark.parametrize("trial", range(12))
def test_compiled_entries_agree_bit_for_bit(trial):
    """The packed entry (ahead-of-time or JIT) gives exactly the numbers of the unpacked
    kernel, which the reference test above holds to the NumPy truth."""
    rng = np.random.default_rng(2000 + trial)
    mode = ("exact", "gain_scheduled", "latched")[trial % 3]
    scenario = random_scenario(rng, 1 + trial % 4, spheres=trial % 3, rods=(trial // 3) % 3,
                               two_step=mode)
    params = LbcsParameters.from_scenario(scenario)
    fast = kernel.FastParameters(params)
    entry, jit = _both_entries()
    for _ in range(5):
        x = random_state(rng, params, scenario, inside_disc=bool(trial % 2))
        for phase in (1, 2):
            unpacked = np.concatenate(kernel._kernel(x, phase, *fast.args))
            np.testing.assert_array_equal(entry(x, phase, fast.packed), unpacked)
            np.testing.assert_array_equal(jit(x, phase, fast.packed), unpacked)
            got = kernel.evaluate_fast(x, fast, phase)
            np.testing.assert_array_equal(np.concatenate(got), unpacked)


def test_the_first_call_in_a_fresh_process_needs_no_numba():
    """With the ahead-of-time module built, a run's first kernel call imports nothing of numba."""
    import subprocess
    import sys

    kernel._entry or kernel._resolve()  # builds the module here if it is missing
    if kernel.BACKEND != "aot":
        pytest.skip("the kernel could not be compiled ahead of time here")
    code = (
        "import sys\n"
        "from lbcs_drake import config\nfrom lbcs_drake.model import kernel, potentials\n"
        "s = config.load_scenario(); p = potentials.LbcsParameters.from_scenario(s)\n"
        "kernel.evaluate_fast(p.initial_state(s), kernel.FastParameters(p))\n"
        "print(kernel.BACKEND, 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, kernel.KERNEL_ENV: "aot"})
    # what the first call costs is a figure of benchmarks/run.py, not a test; here the cause
    # of the cost numba's JIT has (importing numba and its CPU target) must be absent
    assert out.stdout.split() == ["aot", "False"]


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_compiled_dynamics_match_the_reference(n):
    """System (3) compiled (the double plant's) against the NumPy kinematics.dynamics."""
    from lbcs_drake.model.kinematics import RobotGeometry, dynamics

    rng = np.random.default_rng(3000 + n)
    f = kernel.dynamics_function()
    for _ in range(20):
        robot = RobotGeometry(float(rng.uniform(2, 8)), 4.3, 1.0, 1.0,
                              tuple(rng.uniform(1.0, 6.0, n)))
        x = rng.uniform(-10.0, 10.0, 2 * n + 7)
        x[2] = rng.uniform(-4 * np.pi, 4 * np.pi)
        u = rng.uniform(-3.0, 3.0, n + 3)
        got = f(x, u, 0.5 * robot.axle_distance)
        np.testing.assert_allclose(got, dynamics(x, u, robot), rtol=1e-12, atol=1e-12)
        _, jit = kernel._jit()  # numba's JIT of the same source, bit for bit
        np.testing.assert_array_equal(jit(x, u, 0.5 * robot.axle_distance), got)
