"""Performance figures of lbcs-drake: prints tables and writes benchmarks/results.json.

    python benchmarks/run.py            # everything (a few minutes)
    python benchmarks/run.py --quick    # fewer repetitions, no integrator study
    python benchmarks/run.py --only_fields   # only table 5, the fields of the escape study

Figures, not pass/fail:

1. microseconds per controller evaluation (L, gradient and law (13)) — the compiled kernel, the
   NumPy reference with its analytic gradient, and the naive Drake baseline: the same NumPy
   code on AutoDiffXd for the gradient — and per full diagram derivative evaluation, for
   n = 2, 4, 8 links × 1, 8, 32 obstacles (half spheres, half rods);
2. the paper's scenarios end to end, with the share of the wall time spent in our math;
3. the integrator and accuracy trade-off on scenario 1 against a tight reference run;
4. what a user waits for (the issue's table): ``import lbcs_drake.run.simulate``, scenario 1's
   first ``simulate`` in a fresh process (its ``wall_time_s`` and the whole process), scenario
   1 warm, beside it the floor of Drake's framework for as many steps
   (``benchmarks/framework_floor.py``), the whole ``lbcs-drake simulate`` command with figures
   and replay, and a sweep of
   scenario 1 on 2 workers with the cross-check on. Medians of several fresh processes; the
   load average is recorded, since other processes share the cores;
5. the per-step cost in clutter: fields 67 and 53 of the escape study
   (``benchmarks/run_field.py``), which crawl with steps down to 1e-5 s: µs of wall time per
   derivative evaluation in 15 s, and the simulated time reached in 30 s of wall time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from lbcs_drake import config
from lbcs_drake.model import kernel, potentials
from lbcs_drake.systems.builders import build_diagram
from lbcs_drake.model.kinematics import StateIndex
from lbcs_drake.run.simulate import simulate

HERE = Path(__file__).resolve().parent


def _median_us(f, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return 1e6 * statistics.median(times)


def _scenario(n: int, obstacles: int):
    """scenario1 with n links (total length 12 ft) and obstacles spread over the workspace."""
    base = config.load_scenario()
    rng = np.random.default_rng(n * 100 + obstacles)
    spheres, rods = [], []
    for k in range(obstacles):
        angle = 2 * np.pi * k / obstacles + 0.3
        centre = [6.0 * np.cos(angle) + 2.0, 6.0 * np.sin(angle) - 2.0]
        if k % 2 == 0 and obstacles > 1:
            spheres.append(config.Sphere(center=[*centre, float(rng.uniform(1, 5))], radius=0.8))
        else:
            rods.append(config.Rod(start=[*centre, 0.0], end=[*centre, 4.0], radius=0.5))
    angles = [90.0] + [(-45.0 if i % 2 else 45.0) for i in range(1, n)]
    return dataclasses.replace(
        base,
        robot=dataclasses.replace(base.robot, link_lengths=[12.0 / n] * n),
        start=dataclasses.replace(base.start, link_angles_deg=angles),
        spheres=spheres,
        rods=rods,
    )


def _autodiff_law(x, params):
    """Law (13) with ∇L from AutoDiffXd through potentials.lyapunov (the naive baseline)."""
    value = potentials.lyapunov(InitializeAutoDiff(x).ravel(), params, 1)
    grad = ExtractGradient(np.array([value])).ravel()
    idx = StateIndex(params.n)
    # the law needs G and U as well; take them from the same evaluation's values
    G = 0.5 * float((x[:2] - params.pseudo_target) @ (x[:2] - params.pseudo_target))
    U = 0.5 * np.concatenate([[params.v_max**2 - x[3] ** 2, params.varpi_max**2 - x[4] ** 2],
                              params.u_max**2 - x[idx.omega] ** 2])
    den = 1.0 + G * params.velocity_limits / U**2
    c, s, half = np.cos(x[2]), np.sin(x[2]), 0.5 * params.robot.axle_distance
    d = params.convergence
    return np.concatenate([
        [-(d * x[3] + grad[0] * c + grad[1] * s) / den[0],
         -(d * x[4] - grad[0] * half * s + grad[1] * half * c + grad[2]) / den[1]],
        -(d * x[idx.omega] + grad[idx.theta]) / den[2:],
    ])


def evaluation_table(repeats: int):
    rows = []
    for n in (2, 4, 8):
        for obstacles in (1, 8, 32):
            scenario = _scenario(n, obstacles)
            params = potentials.LbcsParameters.from_scenario(scenario)
            fast = kernel.FastParameters(params)
            x = params.initial_state(scenario)
            x[3], x[4] = 1.0, 0.1
            kernel.evaluate_fast(x, fast)  # compile outside the timing
            diagram, _ = build_diagram(scenario)
            context = diagram.CreateDefaultContext()
            derivatives = diagram.AllocateTimeDerivatives()

            def derivative(x=x, context=context, diagram=diagram, derivatives=derivatives):
                x[0] += 1e-12  # a new state each call: the cache must recompute
                context.SetContinuousState(x)
                diagram.CalcTimeDerivatives(context, derivatives)

            row = {
                "n": n,
                "obstacles": obstacles,
                "pairs": (n + 4) * obstacles,
                "kernel_us": _median_us(lambda x=x, f=fast: kernel.evaluate_fast(x, f), 20 * repeats),
                "diagram_derivative_us": _median_us(derivative, 10 * repeats),
                "numpy_analytic_us": _median_us(lambda x=x, p=params: potentials.evaluate(x, p), repeats),
                "autodiff_us": _median_us(lambda x=x, p=params: _autodiff_law(x, p),
                                          max(5, repeats // 10)),
            }
            np.testing.assert_allclose(_autodiff_law(x, params), potentials.evaluate(x, params).control,
                                       rtol=1e-8, atol=1e-10)
            row["autodiff_over_kernel"] = row["autodiff_us"] / row["kernel_us"]
            row["autodiff_over_derivative"] = row["autodiff_us"] / row["diagram_derivative_us"]
            rows.append(row)
            print(
                f"  n={n} obstacles={obstacles:2d}: kernel {row['kernel_us']:7.1f} µs, "
                f"diagram derivative {row['diagram_derivative_us']:7.1f} µs, NumPy "
                f"{row['numpy_analytic_us']:7.0f} µs, AutoDiffXd {row['autodiff_us']:8.0f} µs",
                flush=True,
            )
    return rows


def scenario_table():
    rows = []
    calls = {"n": 0, "s": 0.0}
    original = kernel.FastEvaluation  # what the controller calls, once per new state

    def timed(*args):
        t = time.perf_counter()
        out = original(*args)
        calls["s"] += time.perf_counter() - t
        calls["n"] += 1
        return out

    for name in ("scenario1", "scenario2", "scenario3", "scenario3_tuned"):
        scenario = config.load_scenario(name=name)
        simulate(config.load_scenario(name=name, text="{simulation: {duration: 1}}"), name)
        calls.update(n=0, s=0.0)
        kernel.FastEvaluation = timed
        try:
            s = simulate(scenario, name).summary
        finally:
            kernel.FastEvaluation = original
        row = {key: s[key] for key in ("scenario", "outcome", "final_time", "steps",
                                       "derivative_evaluations", "wall_time_s", "realtime_factor")}
        row["kernel_calls"] = calls["n"]
        row["math_share"] = calls["s"] / s["wall_time_s"]
        row["us_per_derivative"] = 1e6 * s["wall_time_s"] / s["derivative_evaluations"]
        rows.append(row)
        print(f"  {name}: {row['outcome']} at t = {row['final_time']:.1f} s in "
              f"{row['wall_time_s']:.2f} s wall ({row['realtime_factor']:.0f}× real time), "
              f"{row['steps']} steps, {row['derivative_evaluations']} derivatives, "
              f"{100 * row['math_share']:.0f} % in the kernel", flush=True)
    return rows


def integrator_table():
    """Error against a tight reference (runge_kutta5, accuracy 1e-10) versus cost, scenario1."""

    def run(scheme, accuracy):
        text = (f"{{simulation: {{duration: 60, simulator_config: "
                f"{{integration_scheme: {scheme}, accuracy: {accuracy}}}}}}}")
        return simulate(config.load_scenario(text=text), "scenario1")

    reference = run("runge_kutta5", 1e-10)
    rows = []
    for scheme, accuracy in [("runge_kutta2", 1e-3), ("runge_kutta3", 1e-3), ("runge_kutta3", 1e-4),
                             ("runge_kutta3", 1e-5), ("runge_kutta3", 1e-6), ("runge_kutta3", 1e-8),
                             ("runge_kutta5", 1e-6), ("radau3", 1e-6)]:
        result = run(scheme, accuracy)
        t = reference.time[reference.time <= result.time[-1]]
        error = max(
            np.max(np.abs(np.interp(t, result.time, result.state[:, k])
                          - np.interp(t, reference.time, reference.state[:, k])))
            for k in (0, 1)
        )
        s = result.summary
        rows.append({
            "integration_scheme": scheme,
            "accuracy": accuracy,
            "outcome": s["outcome"],
            "time_to_converge": s["time_to_converge"],
            "max_platform_path_error_ft": float(error),
            "derivative_evaluations": s["derivative_evaluations"],
            "wall_time_s": s["wall_time_s"],
            "identity_error": s["lyapunov_identity_error"],
        })
        print(f"  {scheme:13s} {accuracy:7.0e}: {s['outcome']:9s} t_conv "
              f"{s['time_to_converge'] or float('nan'):5.1f} s, path error {error:8.2e} ft, "
              f"{s['derivative_evaluations']:6d} derivatives, {s['wall_time_s']:.2f} s", flush=True)
    return {"reference_time_to_converge": reference.summary["time_to_converge"], "runs": rows}


def _fresh(code: str, repeats: int):
    """Runs ``code`` in fresh interpreters (this checkout first on the path); the medians of
    the whole process's wall time and of the float the code prints last."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(HERE.parent), os.environ.get("PYTHONPATH")])))
    whole, printed = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True, cwd=HERE.parent)
        whole.append(time.perf_counter() - start)
        lines = out.stdout.split()
        printed.append(float(lines[-1]) if lines else float("nan"))
    return statistics.median(whole), statistics.median(printed)


_FIRST_RUN = (
    "from lbcs_drake import config\n"
    "from lbcs_drake.run.simulate import simulate\n"
    "print(simulate(config.load_scenario(), 'scenario1').summary['wall_time_s'])\n"
)


def _sweep_runs_per_minute(runs: int, workers: int, crosscheck: str) -> float:
    from lbcs_drake.studies import sweep

    gains = ",".join(f"{10 + 0.05 * k:g}" for k in range(runs))
    plan = sweep.plan_sweep(grid=[f"gains.convergence={gains}"])
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        sweep.run_sweep(plan, folder, workers=workers, figures=False, progress=False,
                        crosscheck=crosscheck)
        wall = time.perf_counter() - start
    return 60.0 * runs / wall


def user_table(repeats: int, sweep_runs: int):
    """The issue's table: what a user waits for."""
    rows = []

    def row(figure, value, unit, target):
        rows.append({"figure": figure, "value": value, "unit": unit, "target": target,
                     "load_average": os.getloadavg()[0]})
        print(f"  {figure}: {value:.3g} {unit} (target {target}; load {rows[-1]['load_average']:.1f})",
              flush=True)

    whole, _ = _fresh("import lbcs_drake.run.simulate\nprint(0)", repeats)
    row("python -c 'import lbcs_drake.run.simulate'", whole, "s", "—")
    whole, first = _fresh(_FIRST_RUN, repeats)
    row("scenario 1, first simulate in a fresh process, wall_time_s", first, "s", "≤ 0.25 s")
    row("scenario 1, first simulate in a fresh process, whole process", whole, "s", "—")
    from framework_floor import scenario1_floor  # benchmarks/ is this script's folder

    # the warm runs (their median) and the floor for as many steps, one beside the other
    floor = scenario1_floor(max(3, repeats))
    row("scenario 1, warm, to convergence, wall_time_s", floor["wall_s"], "s", "≤ 0.12 s")
    row(f"the framework's floor for scenario 1's {floor['steps']} steps (two Python systems "
        "that compute nothing, a monitor that does nothing)", floor["floor_wall_s"], "s", "—")
    row("scenario 1 warm over that floor, measured beside it", floor["wall_s"] /
        floor["floor_wall_s"], "×", "—")
    scenario = config.load_scenario()
    for mode in ("closest", "full"):
        result = simulate(scenario, "scenario1", crosscheck=False)
        from lbcs_drake.run.crosscheck import crosscheck_result

        start = time.perf_counter()
        crosscheck_result(result, mode=mode)
        row(f"scenario 1, distance cross-check ({mode})", time.perf_counter() - start, "s", "—")
    with tempfile.TemporaryDirectory() as folder:
        code = ("import sys, time\nfrom lbcs_drake import cli\nt = time.perf_counter()\n"
                f"cli.main(['simulate', '--overwrite', '--quiet', '--output_dir', {folder!r}])\n"
                "print(time.perf_counter() - t)\n")
        whole, _ = _fresh(code, repeats)
    row("lbcs-drake simulate, whole command, with figures and replay", whole, "s", "≤ 2 s")
    for mode in ("closest", "full"):
        rate = _sweep_runs_per_minute(sweep_runs, 2, mode)
        row(f"sweep of scenario 1, 2 workers, cross-check {mode}", rate, "runs/min",
            "≥ 400 runs/min")
    return rows


def field_table(wall_per_derivative: float = 15.0, wall_reach: float = 30.0):
    """Table 5: fields 67 and 53 of the escape study, wall-time limited; then fields 117, 67
    and 53 with the damping boost and the minimum step, to their outcome."""
    from run_field import run_field  # benchmarks/ is this script's folder

    rows = []
    run_field(67, 0.5)  # load the kernel outside the measurement
    s = run_field(67, wall_per_derivative)
    rows.append({"figure": f"field 67, µs per derivative evaluation ({wall_per_derivative:g} s "
                           "wall)", "value": s["wall_us_per_derivative_evaluation"], "unit": "µs",
                 "load_average": os.getloadavg()[0]})
    for field in (67, 53):
        s = run_field(field, wall_reach)
        rows.append({"figure": f"field {field}, simulated time reached in {wall_reach:g} s wall",
                     "value": s["final_time"], "unit": "s", "load_average": os.getloadavg()[0]})
    # the stiff fields with the remedies of ERRATA E20, E7 and E21: an outcome, and how soon
    hybrid = ("damping: {boost: 10}, "
              "simulation: {minimum_step_size: 0.001, reject_crossing_steps: true}")
    for field in (117, 67, 53):
        s = run_field(field, 60.0, hybrid)
        rows.append({"figure": f"field {field} with the damping boost, the 1 ms minimum step "
                               f"and the step rejection, "
                               f"wall time to its outcome ({s['outcome']} at t = "
                               f"{s['final_time']:.1f} s)",
                     "value": s["wall_time_s"], "unit": "s", "load_average": os.getloadavg()[0]})
    for row in rows:
        print(f"  {row['figure']}: {row['value']:.3g} {row['unit']} "
              f"(load {row['load_average']:.1f})", flush=True)
    return rows


def _markdown(rows, keys):
    head = "| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n"
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
    return head + "".join("| " + " | ".join(fmt(r[k]) for k in keys) + " |\n" for r in rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, no integrator study")
    parser.add_argument("--output", type=Path, default=HERE / "results.json")
    parser.add_argument("--only_user", action="store_true",
                        help="only table 4 (start-up, command, sweep); keep the other tables "
                        "of the output file")
    parser.add_argument("--only_fields", action="store_true",
                        help="only table 5 (fields of the escape study); keep the other tables "
                        "of the output file")
    args = parser.parse_args()
    if args.only_fields:
        results = json.loads(args.output.read_text()) if args.output.exists() else {}
        print("5. the per-step cost in clutter (fields of the escape study)", flush=True)
        results["fields"] = field_table()
        print(_markdown(results["fields"], ["figure", "value", "unit", "load_average"]))
        args.output.write_text(json.dumps(results, indent=1) + "\n")
        print(f"written {args.output}")
        return
    if args.only_user:
        results = json.loads(args.output.read_text()) if args.output.exists() else {}
        print("4. what a user waits for", flush=True)
        results["user"] = user_table(3, 24)
        print(_markdown(results["user"], ["figure", "value", "unit", "target", "load_average"]))
        args.output.write_text(json.dumps(results, indent=1) + "\n")
        print(f"written {args.output}")
        return
    repeats = 50 if args.quick else 200
    results = {"machine": {"python": platform.python_version(), "processor": platform.processor(),
                           "machine": platform.machine()}}
    print("1. evaluation cost (median µs per call)", flush=True)
    results["evaluation"] = evaluation_table(repeats)
    print("2. paper scenarios end to end (latched)", flush=True)
    results["scenarios"] = scenario_table()
    if not args.quick:
        print("3. integrators on scenario1 (60 s simulated) against runge_kutta5 at 1e-10", flush=True)
        results["integrators"] = integrator_table()
    print("4. what a user waits for", flush=True)
    results["user"] = user_table(3 if args.quick else 5, 24 if args.quick else 48)
    print("5. the per-step cost in clutter (fields of the escape study)", flush=True)
    results["fields"] = field_table(*((5.0, 10.0) if args.quick else (15.0, 30.0)))
    print()
    print(_markdown(results["user"], ["figure", "value", "unit", "target", "load_average"]))
    print(_markdown(results["fields"], ["figure", "value", "unit", "load_average"]))
    print(_markdown(results["evaluation"], ["n", "obstacles", "pairs", "kernel_us",
                                            "diagram_derivative_us", "numpy_analytic_us",
                                            "autodiff_us", "autodiff_over_derivative"]))
    print(_markdown(results["scenarios"], ["scenario", "outcome", "final_time", "steps",
                                           "derivative_evaluations", "wall_time_s",
                                           "realtime_factor", "us_per_derivative", "math_share"]))
    if "integrators" in results:
        print(_markdown(results["integrators"]["runs"],
                        ["integration_scheme", "accuracy", "outcome", "time_to_converge",
                         "max_platform_path_error_ft", "derivative_evaluations", "wall_time_s"]))
    args.output.write_text(json.dumps(results, indent=1) + "\n")
    print(f"written {args.output}")


if __name__ == "__main__":
    main()
