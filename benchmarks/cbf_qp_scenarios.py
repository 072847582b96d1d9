"""The CBF-QP baseline on the paper's scenarios: outcome, times, clearances, µs per evaluation.

    python benchmarks/cbf_qp_scenarios.py [--duration 300] [--max_wall_time 600]
        [--scenario_text YAML] [--out benchmarks/cbf_qp_scenarios.json] [NAME ...]

Each scenario is run with ``cbf_qp.build_cbf_qp_diagram`` under its own simulator config,
sampled every ``log_period``. A run ends ``converged`` (platform and end-effector errors below
``convergence_tolerance`` and every speed below the same number, as LbCS), ``at_rest`` (every
speed below 1e-3 for ``stall_time`` seconds away from the goal: an undesired equilibrium of the
CBF-QP), ``time_limit``, ``wall_time_limit`` or ``integrator_failure``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from lbcs_drake.model import barriers
from lbcs_drake.systems.cbf_qp import build_cbf_qp_diagram
from lbcs_drake.config import load_scenario
from lbcs_drake.model.kinematics import end_effector

PAPER = ("scenario1", "scenario2", "scenario3", "scenario3_tuned")


def run(scenario, duration: float | None = None, max_wall_time: float = math.inf) -> dict:
    """One closed-loop run of the CBF-QP controller; returns the summary."""
    diagram, plant, controller = build_cbf_qp_diagram(scenario)
    settings = controller.settings
    P = settings.scheme
    sim = scenario.simulation
    duration = sim.duration if duration is None else duration
    simulator = Simulator(diagram)
    config = sim.simulator_config
    ApplySimulatorConfig(config, simulator)
    root = simulator.get_mutable_context()
    root.SetAccuracy(config.accuracy)  # the switch witness's localisation
    plant_ctx = plant.GetMyContextFromRoot(root)
    ctrl_ctx = controller.GetMyContextFromRoot(root)
    tol, period = sim.convergence_tolerance, sim.log_period
    min_clearance = np.full(P.num_obstacles, np.inf)
    min_h = np.inf
    min_speed_margin = np.inf
    rest_since, outcome, message = None, None, ""
    wall = time.perf_counter()
    simulator.Initialize()
    t = 0.0
    while outcome is None:
        x = plant.GetOutputPort("state").Eval(plant_ctx)
        ev = controller.cached_evaluation(ctrl_ctx)
        min_clearance = np.minimum(min_clearance, ev.clearance)
        min_h = min(min_h, float(ev.constraints.h.min()))
        min_speed_margin = min(min_speed_margin, float(barriers.speed_barriers(x, settings.barriers).min()))
        d = ev.pseudo_target_distance
        e = float(np.linalg.norm(end_effector(x, P.robot) - P.target))
        speed = float(np.max(np.abs(barriers.speeds(x, P.n))))
        if d < tol and e < tol and speed < tol:
            outcome = "converged"
        elif speed < 1e-3 and t > 1.0:
            rest_since = t if rest_since is None else rest_since
            if t - rest_since >= sim.stall_time:
                outcome = "at_rest"
        else:
            rest_since = None
        if outcome is None:
            if t >= duration:
                outcome = "time_limit"
            elif time.perf_counter() - wall > max_wall_time:
                outcome = "wall_time_limit"
        if outcome is not None:
            break
        t = min(t + period, duration)
        try:
            simulator.AdvanceTo(t)
        except RuntimeError as exc:
            outcome, message = "integrator_failure", " ".join(str(exc).split())[:200]
    wall = time.perf_counter() - wall
    stats = controller.statistics
    steps, fallback_steps = controller.step_counts(ctrl_ctx)
    x = plant.GetOutputPort("state").Eval(plant_ctx)
    names = barriers.position_barrier_names(settings.barriers)
    ev = controller.cached_evaluation(ctrl_ctx)
    return {
        "outcome": outcome,
        "message": message,
        "final_time": root.get_time(),
        "switch_time": None if math.isnan(controller.switch_time(ctrl_ctx)) else controller.switch_time(ctrl_ctx),
        "platform_error": ev.pseudo_target_distance,
        "end_effector_error": float(np.linalg.norm(end_effector(x, P.robot) - P.target)),
        "min_clearance": float(min_clearance.min(initial=np.inf)),
        "min_clearance_by_obstacle": min_clearance.tolist(),
        "min_barrier": min_h,
        "min_speed_margin": min_speed_margin,
        "closest_barrier_at_end": names[int(np.argmin(ev.constraints.h))],
        "steps": steps,
        "fallback_steps": fallback_steps,
        "evaluations": stats["evaluations"],
        "fallback_evaluations": stats["fallbacks"],
        "us_per_evaluation": 1e6 * stats["seconds"] / max(stats["evaluations"], 1),
        "us_per_solve": 1e6 * stats["solver_seconds"] / max(stats["evaluations"], 1),
        "wall_time_s": wall,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(PAPER))
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--max_wall_time", type=float, default=600.0)
    parser.add_argument("--scenario_text", default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    results = {}
    for name in args.names:
        scenario = load_scenario(name=name, text=args.scenario_text)
        summary = run(scenario, args.duration, args.max_wall_time)
        results[name] = summary
        print(name, json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                for k, v in summary.items() if k != "min_clearance_by_obstacle"}),
              flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
