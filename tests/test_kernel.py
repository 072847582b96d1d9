"""The compiled kernel against the NumPy reference of potentials.evaluate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake import kernel, potentials
from lbcs_drake.potentials import LbcsParameters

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
