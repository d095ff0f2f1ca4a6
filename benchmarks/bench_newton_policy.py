"""When to re-form the Newton matrix: iterations, factorizations and time per step for pairs of
thresholds of the modified Newton iteration (docs/solver.md, "modified Newton").

    python benchmarks/bench_newton_policy.py [--model paper_case.toml] [--stop-time 2]
        [--policies 4:0.25,8:0.5,12:0.5]

A policy ``N:θ`` re-forms the matrix after a step that needed more than ``N`` iterations more than
the matrix's first step and when an iteration contracts by less than ``1/θ``.  One thread; prints a
table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cmsr_fmu import config, threads
from cmsr_fmu.integrator import GeneralizedAlpha
from cmsr_fmu.simulation import Simulation

MODELS = Path(__file__).resolve().parent.parent / "models"


def measure(model: str, stop_time: float, refresh_margin: int, contraction_limit: float) -> dict:
    saved = GeneralizedAlpha.refresh_margin, GeneralizedAlpha.contraction_limit
    GeneralizedAlpha.refresh_margin, GeneralizedAlpha.contraction_limit = refresh_margin, contraction_limit
    try:
        sim = Simulation(config.load(MODELS / model))
        sim.advance(0.1)  # warm-up: the first factorization and the sparsity patterns
        iterations, factorizations = [], []
        start, n0 = time.perf_counter(), sim.steps_taken
        while sim.time < 0.1 + stop_time - 1e-9:
            sim.advance(sim.time + sim.cfg.solver.step)
            iterations.append(sim.last_step.iterations)
            factorizations.append(sim.last_step.refactorizations)
        wall = time.perf_counter() - start
    finally:
        GeneralizedAlpha.refresh_margin, GeneralizedAlpha.contraction_limit = saved
    return {"ms_per_step": 1e3 * wall / (sim.steps_taken - n0), "iterations": float(np.mean(iterations)),
            "factorizations": float(np.mean(factorizations)), "max_iterations": int(max(iterations))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="paper_case.toml")
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--policies", default="1:0.5,2:0.5,3:0.5,4:0.5,6:0.5,3:0.25")
    args = p.parse_args()
    print(f"{args.model}, {args.stop_time:g} s\n")
    print("| re-form after N more iterations than fresh | contraction limit | iterations / step | "
          "factorizations / step | max iterations | ms / step |\n|---|---|---|---|---|---|")
    with threads.one_thread():
        for policy in args.policies.split(","):
            n, theta = policy.split(":")
            r = measure(args.model, args.stop_time, int(n), float(theta))
            print(f"| {n} | {theta} | {r['iterations']:.2f} | {r['factorizations']:.3f} | {r['max_iterations']} | "
                  f"{r['ms_per_step']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
