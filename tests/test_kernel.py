"""The compiled kernel against the NumPy reference of potentials.evaluate."""

from __future__ import annotations

import fcntl
import json
import logging
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import random_scenario, random_state

from lbcs_drake.model import kernel, potentials
from lbcs_drake.model.potentials import LbcsParameters

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not installed")


def _law_agrees(x, params, fast, phase):
    """Asserts the kernel's law (13), L, dL/dt and dissipation are the reference's; returns
    both evaluations."""
    ref = potentials.evaluate(x, params, phase)
    got = kernel.FastEvaluation(x, fast, phase)
    np.testing.assert_allclose(got.control, ref.control, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        [got.lyapunov, got.lyapunov_rate, got.dissipation],
        [ref.lyapunov, ref.lyapunov_rate, ref.dissipation],
        rtol=1e-10, atol=1e-12,
    )
    return ref, got


@pytest.mark.parametrize("trial", range(8))
def test_the_kernel_with_a_speed_floor_is_the_reference(trial):
    """The speed floor γ (ERRATA E25), with and without a barrier range."""
    import dataclasses

    rng = np.random.default_rng(70 + trial)
    mode = ("exact", "gain_scheduled", "latched")[trial % 3]
    scenario = random_scenario(rng, 1 + trial % 4, spheres=trial % 3, rods=1, two_step=mode)
    params = dataclasses.replace(LbcsParameters.from_scenario(scenario),
                                 speed_floor=0.25 * (trial + 1), barrier_range=6.0 * (trial % 2))
    x = random_state(rng, params, scenario, inside_disc=bool(trial % 2))
    for phase in (1, 2):
        _law_agrees(x, params, kernel.FastParameters(params), phase)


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
        ref, got = _law_agrees(x, params, fast, phase)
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
            control, lyap, clearance, info, _, _ = kernel._kernel(x, phase, *fast.args, 0.0)
            unpacked = np.concatenate([control, lyap, clearance, info])
            np.testing.assert_array_equal(entry(x, phase, fast.packed), unpacked)
            np.testing.assert_array_equal(jit(x, phase, fast.packed), unpacked)
            got = kernel.evaluate_fast(x, fast, phase)
            np.testing.assert_array_equal(np.concatenate(got), unpacked)


def test_the_first_call_in_a_fresh_process_needs_no_numba():
    """With the ahead-of-time module built, a run's first kernel call imports nothing of numba."""
    import subprocess
    import sys

    if kernel.ensure_compiled() != "aot":  # builds the module here if it is missing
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
        _, jit, _ = kernel._jit()  # numba's JIT of the same source, bit for bit
        np.testing.assert_array_equal(jit(x, u, 0.5 * robot.axle_distance), got)


# ---- how the compiled code is found: the module, numba's JIT, a build in the background ----

#: A run of scenario 1 in a child process, printed as JSON (the backend, the outcome, whether
#: a background build started) with its trajectory saved; ``argv``: the results' folder, then
#: ``aot`` (the kernel as it is) or a folder for the module where numba.pycc is missing, or is
#: there (``build:FOLDER``). The kernel's notes go to stderr.
_RUN = """
import json, logging, sys
from pathlib import Path
out, how = Path(sys.argv[1]), sys.argv[2]
if how.startswith("nopycc:"):
    sys.modules["numba.pycc"] = None  # as a numba without pycc: `import numba.pycc` fails
logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
import numpy as np
from lbcs_drake import config
from lbcs_drake.model import kernel
from lbcs_drake.run.simulate import simulate
if how != "aot":  # no module built for this source in that folder
    folder = Path(how.split(":", 1)[1])
    kernel._aot_location = lambda: (folder, "_lbcs_kernel_test")
scenario = config.load_scenario(name="scenario1", text="{simulation: {duration: 3.0}}")
result = simulate(scenario, "scenario1", crosscheck="off")
np.savez(out / "run.npz", time=result.time, state=result.state, control=result.control)
print(json.dumps({"backend": kernel.BACKEND, "outcome": result.outcome,
                  "message": result.summary["message"],
                  "builder": None if kernel._builder is None else kernel._builder.pid}))
"""


def _run(tmp_path, how: str, env=None):
    """(what the child printed, its stderr, its arrays) of :data:`_RUN`."""
    out = tmp_path / f"run{len(list(tmp_path.glob('run*')))}"
    out.mkdir()
    done = subprocess.run([sys.executable, "-c", _RUN, str(out), how], capture_output=True,
                          text=True, timeout=900, env={**os.environ, **(env or {})}, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr, np.load(out / "run.npz")


def _kernel_notes(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("lbcs_drake.model.kernel:")]


def test_without_pycc_the_cached_jit_serves_the_same_run(tmp_path):
    """numba.pycc is retiring: where `import numba.pycc` fails, numba's JIT (from its cache)
    runs the kernel, without a traceback or a warning, and the run is the one the module
    built ahead of time gives, bit for bit."""
    if kernel.ensure_compiled() != "aot":
        pytest.skip("the kernel could not be compiled ahead of time here")
    aot, aot_err, aot_run = _run(tmp_path, "aot")
    assert aot["backend"] == "aot" and aot["builder"] is None
    assert not _kernel_notes(aot_err), aot_err  # the module loads: nothing is built, no note
    folder = tmp_path / "modules"
    jit, jit_err, jit_run = _run(tmp_path, f"nopycc:{folder}")
    assert jit["backend"] == "jit" and jit["builder"] is None  # no build without pycc
    assert "Traceback" not in jit_err and "Warning" not in jit_err, jit_err
    for note in _kernel_notes(jit_err):  # only where numba's cache had to compile it
        assert kernel.BUILD_NOTE in note and "numba.pycc is not available" in note, note
    assert not folder.exists() or not list(folder.glob("_lbcs_kernel_test*"))
    assert (jit["outcome"], jit["message"]) == (aot["outcome"], aot["message"])
    for name in ("time", "state", "control"):
        np.testing.assert_array_equal(jit_run[name], aot_run[name], err_msg=name)


def test_the_build_note_comes_only_before_a_compilation(caplog, monkeypatch):
    """numba's cache holds the kernel: no note; it does not: the note, with the reason the
    module built ahead of time is not used."""
    caplog.set_level(logging.INFO, logger=kernel.log.name)
    monkeypatch.setattr(kernel, "_in_numba_cache", lambda dispatcher: True)
    kernel._compile_jit()
    kernel._compile_jit("numba.pycc is not available")
    assert not [r for r in caplog.records if r.levelno >= logging.INFO]
    monkeypatch.setattr(kernel, "_in_numba_cache", lambda dispatcher: False)
    kernel._compile_jit("numba.pycc is not available")
    (record,) = caplog.records
    assert record.levelno == logging.INFO and record.name == "lbcs_drake.model.kernel"
    assert record.getMessage().startswith(kernel.BUILD_NOTE)
    assert "numba.pycc is not available" in record.getMessage()


def test_the_note_is_silent_for_a_library_user(capsys):
    """At INFO, without a handler (the command line adds one), Python prints nothing."""
    kernel.log.info(kernel.BUILD_NOTE)
    assert capsys.readouterr() == ("", "")


@pytest.mark.slow
def test_a_first_run_uses_the_jit_and_builds_the_module_for_the_next(tmp_path):
    """Without the module, a run goes on numba's JIT while a background process builds the
    module (from numba's cache); the next run loads it and runs the same, bit for bit."""
    if kernel.ensure_compiled() != "aot":
        pytest.skip("the kernel could not be compiled ahead of time here")
    folder = tmp_path / "modules"
    first, first_err, first_run = _run(tmp_path, f"build:{folder}")
    assert first["backend"] == "jit" and first["builder"] is not None, first_err
    deadline = time.monotonic() + 900
    while not list(folder.glob("_lbcs_kernel_test.*")) and time.monotonic() < deadline:
        assert not (folder / "_lbcs_kernel_test.failed").exists(), \
            (folder / "_lbcs_kernel_test.failed").read_text()
        time.sleep(1.0)
    with open(folder / "_lbcs_kernel.lock") as lock:  # the builder has let go of it
        fcntl.flock(lock, fcntl.LOCK_EX)
    second, second_err, second_run = _run(tmp_path, f"again:{folder}")
    assert second["backend"] == "aot" and second["builder"] is None, second_err
    assert not _kernel_notes(second_err), second_err
    for name in ("time", "state", "control"):
        np.testing.assert_array_equal(second_run[name], first_run[name], err_msg=name)
