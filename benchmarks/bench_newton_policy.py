"""When to re-form the Newton matrix: iterations, factorizations and time per step for pairs of
thresholds of the modified Newton iteration (docs/solver.md, "modified Newton").

    python benchmarks/bench_newton_policy.py [--model paper_case.toml] [--stop-time 2]
        [--policies 40:0.5,55:0.5,80:0.5]

A policy ``R:θ`` re-forms the matrix after a step that needed more iterations than the matrix's
average per step so far, its formation counted as ``R`` iterations (``refresh_cost``), and when an
iteration contracts by less than ``1/θ`` (the guards on the matrix's first step unchanged).  One
thread; prints a table.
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


def measure(model: str, stop_time: float, refresh_cost: float, contraction_limit: float) -> dict:
    saved = GeneralizedAlpha.refresh_cost, GeneralizedAlpha.contraction_limit
    GeneralizedAlpha.refresh_cost, GeneralizedAlpha.contraction_limit = refresh_cost, contraction_limit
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
        GeneralizedAlpha.refresh_cost, GeneralizedAlpha.contraction_limit = saved
    return {"ms_per_step": 1e3 * wall / (sim.steps_taken - n0), "iterations": float(np.mean(iterations)),
            "factorizations": float(np.mean(factorizations)), "max_iterations": int(max(iterations))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="paper_case.toml")
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--policies", default="25:0.5,40:0.5,55:0.5,80:0.5,120:0.5,55:0.25")
    args = p.parse_args()
    print(f"{args.model}, {args.stop_time:g} s\n")
    print("| a new matrix counted as R iterations | contraction limit | iterations / step | "
          "factorizations / step | max iterations | ms / step |\n|---|---|---|---|---|---|")
    with threads.one_thread():
        for policy in args.policies.split(","):
            n, theta = policy.split(":")
            r = measure(args.model, args.stop_time, float(n), float(theta))
            print(f"| {n} | {theta} | {r['iterations']:.2f} | {r['factorizations']:.3f} | {r['max_iterations']} | "
                  f"{r['ms_per_step']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
