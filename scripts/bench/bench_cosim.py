"""Benchmark: co-simulation steps/s with four background cars and a scripted ego, and the
per-episode reset cost (remove + re-add cars, vs a full simulation.load).

    python scripts/bench/bench_cosim.py [--runs 7] [--steps 3000]
"""

import argparse
import statistics
import time

import numpy as np

from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.kinematics import EgoState


def four_cars(geometry):
    """Four slow cautious cars far from the crossings: they stay in the network for long."""
    cars = []
    for k in range(4):
        c = geometry.crossings[k % len(geometry.crossings)]
        d = 55.0 - 20.0 * (k // len(geometry.crossings))
        cars.append(
            BackgroundCar(f"car{k}", c, Intention.CAUTIOUS, c.p_cross_own_m - d, 3.0, 3.0, d)
        )
    return cars


def steps_per_second(sim, steps: int) -> float:
    rng = np.random.default_rng(0)
    done, t0 = 0, time.perf_counter()
    while done < steps:
        start = EgoState(sim.geometry.crossings[0].p_cross_ego_m - 60.0, 0.5, 0.0)
        sim.reset(rng, start, four_cars(sim.geometry))
        while done < steps and sim.step(0.0) is Outcome.RUNNING:
            done += 1
    return done / (time.perf_counter() - t0)


def reset_ms(sim, n: int = 200) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        sim.reset(rng)
        times.append(time.perf_counter() - t0)
    load = []
    for _ in range(20):
        t0 = time.perf_counter()
        sim.session.switch(sim.geometry)
        load.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, statistics.median(load) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--scenario", default="double_d8")
    args = ap.parse_args()
    _, geometry = load_scenario(args.scenario)
    sim = CoSimulation(geometry)
    try:
        rates = sorted(steps_per_second(sim, args.steps) for _ in range(args.runs))
        reset, load = reset_ms(sim)
    finally:
        sim.close()
    print(f"scenario {args.scenario}, 4 background cars, scripted ego (constant speed)")
    print(
        f"co-simulation steps/s: median {statistics.median(rates):,.0f} "
        f"(min {rates[0]:,.0f}, max {rates[-1]:,.0f}, {args.runs} runs x {args.steps} steps)"
    )
    print(f"simulated seconds per wall second: {statistics.median(rates) * 0.033:,.0f}")
    print(
        f"episode reset (clear + spawn + insert step): median {reset:.3f} ms; "
        f"full simulation.load for comparison: median {load:.2f} ms"
    )


if __name__ == "__main__":
    main()
