"""The CBF-QP's solvers on the QPs of a run: microseconds per solve and agreement with Clarabel.

Runs a scenario (scenario 1 by default) with ``controller: cbf_qp`` and the Clarabel solver,
logs the coefficients (W, u_nom, A, b, lower, upper) of every QP the safety filter solves,
then solves a sample of them again with each solver and prints, per solver, the microseconds
per solve (the call alone, and through ``SafetyFilter.solve`` with its row scaling and
coefficient updates), the largest |u − u_ref| over the QPs both solve and the QPs whose status
differs, against Clarabel at tight tolerances (1e-12; at its defaults Clarabel itself is off by
up to ~1e-4 on some of these QPs). The same QPs with the box shrunk a hundredfold, many of them
infeasible, check that every solver detects infeasibility alike. ``osqp_warm`` is OSQP given the previous QP's solution as its
initial guess (the QPs of a run follow each other closely); ``quadprog`` (Goldfarb–Idnani in
C, not a dependency) runs when the package is importable, and ``dense`` is then compared with
it too: two exact solvers of the same program. Last, the whole ``CbfQpController.evaluate``
(the nominal law, the barriers with their finite-difference drift, the QP by ``dense``) at
every logged state, in CPU and wall µs: as the controller runs it (two compiled calls,
``nominal.NominalLaw`` and ``barriers.CompiledConstraints``) and composed from the parts
(``barriers.constraints_by_parts``, ``nominal.control``), the pipeline before them.

    python benchmarks/cbf_qp_speed.py [--scenario_name scenario1] [--count 3000] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolverOptions

from lbcs_drake.config import CBF_QP_SOLVERS, load_scenario
from lbcs_drake.model import barriers, nominal, qp
from lbcs_drake.run.simulate import simulate
from lbcs_drake.systems.cbf_qp import (
    INFEASIBLE,
    SOLVED,
    CbfQpController,
    CbfQpSettings,
    SafetyFilter,
)


@dataclasses.dataclass
class LoggedQp:
    weights: np.ndarray
    u_nom: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lower: np.ndarray  # the box after the acceleration bounds, as the filter solves it
    upper: np.ndarray
    constraints: barriers.BarrierConstraints


def log_run(scenario) -> tuple[list[LoggedQp], dict, list]:
    """Every QP the filter solves in one run of the scenario, the run's summary and the
    (state, phase) of every evaluation."""
    logged: list[LoggedQp] = []
    states = []
    original = SafetyFilter.solve
    original_evaluate = CbfQpController.evaluate

    def evaluate(self, x, phase):
        states.append((np.array(x, float), int(phase)))
        return original_evaluate(self, x, phase)

    def solve(self, u_nom, c):
        s = self._settings
        logged.append(LoggedQp(s.weights.copy(), np.array(u_nom, float), c.A.copy(), c.b.copy(),
                               np.maximum(c.lower, -s.input_bound),
                               np.minimum(c.upper, s.input_bound), c))
        return original(self, u_nom, c)

    SafetyFilter.solve = solve
    CbfQpController.evaluate = evaluate
    try:
        result = simulate(scenario, "benchmark", crosscheck=False)
    finally:
        SafetyFilter.solve = original
        CbfQpController.evaluate = original_evaluate
    return logged, result.summary, states


def evaluation_times(settings: CbfQpSettings, states, by_parts: bool, repeat: int = 1):
    """(CPU, wall) µs per ``CbfQpController.evaluate`` over the states with ``dense``, the
    median over `repeat` passes; ``by_parts``: the nominal law and the constraints composed
    from their NumPy parts, the closest points compiled."""
    settings = dataclasses.replace(settings, solver="dense")
    controller = CbfQpController(settings)
    if by_parts:
        P = settings.scheme
        controller._nominal = functools.partial(_nominal_by_parts, P=P, g=settings.nominal)
        controller._constraints = functools.partial(
            barriers.constraints_by_parts, B=settings.barriers, alpha1=settings.alpha1,
            alpha2=settings.alpha2, alpha_speed=settings.alpha_speed, compiled=True,
        )
    controller.evaluate(*states[0])
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        for x, phase in states:
            controller.evaluate(x, phase)
        cpu.append(1e6 * (time.process_time() - c0) / len(states))
        wall.append(1e6 * (time.perf_counter() - w0) / len(states))
    return float(np.median(cpu)), float(np.median(wall))


def _nominal_by_parts(x, phase, P, g):
    return nominal.control(x, P.robot, P.pseudo_target, P.theta_initial, P.target, phase, g)


def _program(size, K):
    prog = MathematicalProgram()
    u = prog.NewContinuousVariables(size, "u")
    cost = prog.AddQuadraticCost(np.eye(size), np.zeros(size), u, is_convex=True)
    rows = prog.AddLinearConstraint(np.zeros((K, size)), np.full(K, -np.inf),
                                    np.full(K, np.inf), u)
    box = prog.AddBoundingBoxConstraint(np.full(size, -np.inf), np.full(size, np.inf), u)
    return prog, u, cost, rows, box


def drake_solver(name: str, warm: bool = False, tight: bool = False):
    """A solve(q) -> (u, status, seconds of Solve) through pydrake.solvers, the program kept.

    ``tight``: Clarabel to 1e-12 (gaps, feasibility, KKT ratio), the reference.
    """
    state = {}
    solver = OsqpSolver() if name == "osqp" else ClarabelSolver()
    options = SolverOptions()
    if name == "osqp":
        for key, value in (("eps_abs", 1e-7), ("eps_rel", 1e-7), ("polishing", 1),
                           ("max_iter", 20000)):
            options.SetOption(solver.solver_id(), key, value)
    if tight:
        for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
            options.SetOption(solver.solver_id(), key, 1e-12)

    def solve(q: LoggedQp):
        K, size = q.A.shape
        if state.get("shape") != (K, size):
            state.update(zip(("prog", "u", "cost", "rows", "box"), _program(size, K)))
            state["shape"], state["previous"] = (K, size), None
        norms = np.linalg.norm(q.A, axis=1)
        scale = 1.0 / np.where(norms > 1e-9, norms, 1.0)
        state["rows"].evaluator().UpdateCoefficients(q.A * scale[:, None], q.b * scale,
                                                     np.full(K, np.inf))
        state["box"].evaluator().set_bounds(q.lower, q.upper)
        W = np.diag(q.weights)
        state["cost"].evaluator().UpdateCoefficients(2.0 * W, -2.0 * W @ q.u_nom)
        guess = state["previous"] if warm else None
        start = time.perf_counter()
        result = solver.Solve(state["prog"], guess, options)
        elapsed = time.perf_counter() - start
        if result.is_success():
            u = result.GetSolution(state["u"])
            state["previous"] = u
            return u, SOLVED, elapsed
        return None, INFEASIBLE, elapsed

    return solve


def dense_solver(q: LoggedQp):
    start = time.perf_counter()
    u, status = qp.solve(q.weights, q.u_nom, q.A, q.b, q.lower, q.upper)
    return u, status, time.perf_counter() - start


def quadprog_solver():
    """quadprog.solve_qp on the same program, if the package is importable, else None."""
    try:
        import quadprog
    except ImportError:
        return None

    def solve(q: LoggedQp):
        start = time.perf_counter()
        size = len(q.weights)
        finite_lo, finite_up = np.isfinite(q.lower), np.isfinite(q.upper)
        eye = np.eye(size)
        C = np.concatenate([q.A, eye[finite_lo], -eye[finite_up]]).T
        rhs = np.concatenate([q.b, q.lower[finite_lo], -q.upper[finite_up]])
        try:
            u = quadprog.solve_qp(np.diag(2.0 * q.weights), 2.0 * q.weights * q.u_nom, C, rhs)[0]
            status = SOLVED
        except ValueError:
            u, status = None, INFEASIBLE
        return u, status, time.perf_counter() - start

    return solve


def through_filter(settings: CbfQpSettings, solver: str):
    """SafetyFilter.solve as the controller calls it: (u, status, total seconds)."""
    f = SafetyFilter(dataclasses.replace(settings, solver=solver))

    def solve(q: LoggedQp):
        start = time.perf_counter()
        u, status, _ = f.solve(q.u_nom, q.constraints)
        return u, status, time.perf_counter() - start

    return solve


def measure(solve, qps, repeat: int = 1) -> tuple[list, list, float]:
    """Solutions, statuses and the median over `repeat` passes of µs per solve."""
    solve(qps[0])  # compile / load
    passes = []
    for _ in range(repeat):
        us, status, seconds = [], [], 0.0
        for q in qps:
            u, st, dt = solve(q)
            us.append(u)
            status.append(st)
            seconds += dt
        passes.append(1e6 * seconds / len(qps))
    return us, status, float(np.median(passes))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario_name", default="scenario1")
    parser.add_argument("--count", type=int, default=0,
                        help="QPs sampled evenly from the run; 0: every one")
    parser.add_argument("--repeat", type=int, default=1, help="timed passes; the median is kept")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args(argv)

    scenario = load_scenario(name=args.scenario_name,
                             text="{controller: cbf_qp, cbf_qp: {solver: clarabel}}")
    settings = CbfQpSettings.from_scenario(scenario)
    qp.solve(np.ones(1), np.zeros(1), np.zeros((0, 1)), np.zeros(0), -np.ones(1), np.ones(1))
    logged, summary, states = log_run(scenario)
    count = args.count or len(logged)
    qps = logged[:: max(1, len(logged) // count)][:count]
    print(f"{args.scenario_name}: {len(logged)} QPs in the run ({summary['outcome']}, "
          f"{summary['qp_us_per_evaluation']:.0f} µs per evaluation with Clarabel); "
          f"{len(qps)} sampled, {qps[0].A.shape[0]} rows, {qps[0].A.shape[1]} variables")

    solvers = {
        "clarabel_tight": drake_solver("clarabel", tight=True),
        "clarabel": drake_solver("clarabel"),
        "dense": dense_solver,
        "osqp": drake_solver("osqp"),
        "osqp_warm": drake_solver("osqp", warm=True),
    }
    quadprog = quadprog_solver()
    if quadprog is not None:
        solvers["quadprog"] = quadprog
    filters = {name: through_filter(settings, name) for name in CBF_QP_SOLVERS}
    # the same rows in a box shrunk a hundredfold: many infeasible, for the status
    shrunk = [dataclasses.replace(q, lower=0.01 * q.lower, upper=0.01 * q.upper) for q in qps]

    results, solutions = {}, {}
    reference = shrunk_reference = None
    for name, solve in solvers.items():
        us, status, per = measure(solve, qps, args.repeat)
        shrunk_us, shrunk_status, _ = measure(solve, shrunk)
        solutions[name] = (us, status, shrunk_us, shrunk_status)
        if reference is None:
            reference, shrunk_reference = (us, status), (shrunk_us, shrunk_status)
        shrunk_agreement = agreement(shrunk_us, shrunk_status, *shrunk_reference)
        results[name] = {"us_per_solve": per, **agreement(us, status, *reference),
                         **{f"shrunk_{k}": v for k, v in shrunk_agreement.items()}}
    for name, solve in filters.items():
        _, _, per = measure(solve, qps, args.repeat)
        results[name]["us_per_filter_solve"] = per

    print(f"against clarabel_tight (Clarabel to 1e-12); 'shrunk': the box a hundredth, "
          f"{results['clarabel_tight']['shrunk_infeasible']} of {len(qps)} infeasible")
    print(f"{'solver':<15} {'µs/solve':>9} {'µs/filter':>10} {'max |Δu|':>9} "
          f"{'status ≠':>9} {'shrunk: max |Δu|':>17} {'status ≠':>9}")
    for name, r in results.items():
        per_filter = r.get("us_per_filter_solve")
        per_filter = "" if per_filter is None else f"{per_filter:.1f}"
        print(f"{name:<15} {r['us_per_solve']:9.1f} {per_filter:>10} {r['max_difference']:9.2e} "
              f"{r['status_differs']:9d} {r['shrunk_max_difference']:17.2e} "
              f"{r['shrunk_status_differs']:9d}")
    if "quadprog" in solutions:
        d, g = solutions["dense"], solutions["quadprog"]
        run, box = agreement(d[0], d[1], g[0], g[1]), agreement(d[2], d[3], g[2], g[3])
        results["dense"]["against_quadprog"] = {"run": run, "shrunk": box}
        print(f"dense against quadprog: max |Δu| {run['max_difference']:.2e}, status ≠ "
              f"{run['status_differs']}; shrunk: max |Δu| {box['max_difference']:.2e}, "
              f"status ≠ {box['status_differs']}")
    evaluations = {}
    for name, by_parts in (("compiled", False), ("by_parts", True)):
        cpu, wall = evaluation_times(settings, states, by_parts, args.repeat)
        evaluations[name] = {"cpu_us": cpu, "wall_us": wall}
    print(f"CbfQpController.evaluate with dense, {len(states)} states of the run: "
          + "; ".join(f"{k} {v['cpu_us']:.0f} µs CPU, {v['wall_us']:.0f} µs wall"
                      for k, v in evaluations.items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scenario": args.scenario_name, "qps": len(qps), "logged": len(logged),
                       "solvers": results, "evaluations": evaluations}, f, indent=1)
    return 0


def agreement(us, status, ref_us, ref_status) -> dict:
    both = [i for i, (a, b) in enumerate(zip(status, ref_status)) if a == b == SOLVED]
    diff = max((float(np.abs(us[i] - ref_us[i]).max()) for i in both), default=0.0)
    return {
        "max_difference": diff,
        "status_differs": sum(a != b for a, b in zip(status, ref_status)),
        "infeasible": sum(s == INFEASIBLE for s in status),
    }


if __name__ == "__main__":
    sys.exit(main())
