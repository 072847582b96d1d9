"""What one derivative evaluation and one route plan cost in a corridor map, beside scenario 1,
in the same process.

    python benchmarks/clutter_cost.py            # 200-post corridor maps of seed 1
    python benchmarks/clutter_cost.py --maps 5

For each diagram (scenario 1 as the paper gives it; a corridor map with `preset: cluttered`,
whose barrier range lets the kernel skip the posts out of range, ERRATA E22; the same map with
the paper's L) it times ``Diagram.CalcTimeDerivatives`` at states along a straight drive from
the start, each state fresh (no memo hit), fastest of five rounds, interleaved so that the
machine's load falls on every diagram alike. It also times the route's plan in each map
(``lbcs_drake.model.problem.plan_way``, once compiled), on the grid and over the platform's
poses (``planner: poses``, ERRATA E26), and prints one line per figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from lbcs_drake import config
from lbcs_drake.model import route
from lbcs_drake.model.problem import plan_way, resolve
from lbcs_drake.studies import fields
from lbcs_drake.systems.builders import build_diagram


def _states(problem, count: int) -> list[np.ndarray]:
    """States along a drive from the start, the first 40 ft of the way to the pseudo-target,
    with speeds and joint rates on."""
    x0 = np.array(problem.initial_state)
    e0 = problem.params.pseudo_target
    direction = (e0 - x0[:2]) / np.linalg.norm(e0 - x0[:2])
    out = []
    for s in np.linspace(0.0, min(40.0, float(np.linalg.norm(e0 - x0[:2])) - 5.0), count):
        x = x0.copy()
        x[:2] += s * direction
        x[3], x[4] = 1.0 + 1e-3 * s, 0.05
        out.append(x)
    return out


def _timer(scenario, count: int):
    """A function timing one round of derivatives at ``count`` fresh states [µs each]."""
    problem = resolve(scenario)
    diagram, handles = build_diagram(problem)
    context = diagram.CreateDefaultContext()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    derivatives = diagram.AllocateTimeDerivatives()
    states = _states(problem, count)
    rounds = [0]

    def one_round() -> float:
        rounds[0] += 1
        shift = 1e-9 * rounds[0]  # a new state every round: no memo hit
        start = time.perf_counter()
        for x in states:
            handles.plant.set_state(plant_context, x + shift)
            diagram.CalcTimeDerivatives(context, derivatives)
        return 1e6 * (time.perf_counter() - start) / len(states)

    one_round()  # warm: the kernel's arguments, the caches
    return one_round


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=3, help="corridor maps of seed 1")
    parser.add_argument("--states", type=int, default=200, help="states per round")
    args = parser.parse_args(argv)
    base = config.load_scenario(name="scenario1")
    maps = [fields.draw_corridor(base, 1, i) for i in range(args.maps)]
    preset = config.load_scenario(name="scenario1", text="{preset: cluttered}")
    timers = {"scenario 1 (paper)": _timer(base, args.states)}
    for i, m in enumerate(maps):
        cluttered = dataclasses.replace(m, preset="cluttered", route=preset.route,
                                        barriers=preset.barriers, escape=preset.escape,
                                        damping=preset.damping)
        timers[f"corridor {i} ({len(m.rods)} posts), preset cluttered"] = _timer(
            cluttered, args.states)
        timers[f"corridor {i} ({len(m.rods)} posts), the paper's L"] = _timer(m, args.states)
    best = {name: np.inf for name in timers}
    for _ in range(5):
        for name, timer in timers.items():
            best[name] = min(best[name], timer())
    reference = best["scenario 1 (paper)"]
    for name, value in best.items():
        print(f"{name:48s} {value:8.1f} µs per derivative ({value / reference:4.2f} × scenario 1)")
    for i, m in enumerate(maps):
        problem = resolve(m)
        params, heading = problem.params, float(problem.initial_state[2])
        settings = route.RouteSettings.from_config(m.route)
        for planner in route.PLANNERS:
            for _ in range(2):  # the first call compiles
                way = plan_way(params, m.start.position, heading, settings, planner)
            print(f"corridor {i}: route planned ({planner}) in {way.plan_time:.3f} s, "
                  f"{len(way.waypoints)} waypoints, {way.length:.1f} ft (straight line "
                  f"{np.linalg.norm(np.subtract(m.goal.pseudo_target, m.start.position)):.1f}"
                  " ft)")


if __name__ == "__main__":
    main()
