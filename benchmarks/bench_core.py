"""Core benchmark: time per step, Newton iterations per step and real-time factor of the direct
Python API for the cantilever and the paper case, with the compiled kernels and with the
reference numpy kernels (``CMSR_FMU_COMPILED=0``), runs of the two interleaved; and the scaling
with the element count.

    python benchmarks/bench_core.py [--stop-time T] [--scaling 1,2,4,8] [--json core.json]

Prints a table; every figure is the median of repeated runs on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

MODELS = Path(__file__).resolve().parent.parent / "models"


def measure(model: str, stop_time: float, repeats: int, overrides=None, compiled: bool = True):
    os.environ["CMSR_FMU_COMPILED"] = "1" if compiled else "0"
    times, iters = [], []
    for _ in range(repeats):
        sim = Simulation(config.load(MODELS / model, overrides or {}))
        sim.advance(min(0.05, stop_time))  # warm-up: first factorization and patterns
        n0 = sim.steps_taken
        it = []
        t = time.perf_counter()
        t_end = sim.time + stop_time
        while sim.time < t_end - 1e-12:
            sim.advance(min(t_end, sim.time + sim.cfg.solver.step))
            it.append(sim.last_step.iterations)
        times.append(time.perf_counter() - t)
        steps = sim.steps_taken - n0
        iters.append(np.mean(it))
    wall = statistics.median(times)
    return {"wall": wall, "per_step_ms": 1e3 * wall / steps, "iterations": statistics.median(iters),
            "rtf": stop_time / wall, "n_q": sim.system.n_q, "n_el": len(sim.system.element_lengths),
            "spread_ms": [1e3 * min(times) / steps, 1e3 * max(times) / steps], "repeats": repeats}


def interleaved(runs: dict, repeats: int) -> dict:
    """``{key: figures}``, the median of ``repeats`` single runs ``runs[key]()`` (:func:`measure` with one
    repeat), taken in rounds of one run of each key in turn, so that a change of the machine's load
    hits every key alike."""
    results = {key: [] for key in runs}
    for _ in range(repeats):
        for key, run in runs.items():
            results[key].append(run())
    out = {}
    for key, rs in results.items():
        ms = [r["per_step_ms"] for r in rs]
        out[key] = dict(rs[0], per_step_ms=statistics.median(ms), spread_ms=[min(ms), max(ms)], repeats=repeats,
                        iterations=statistics.median(r["iterations"] for r in rs),
                        rtf=statistics.median(r["rtf"] for r in rs), wall=statistics.median(r["wall"] for r in rs))
    return out


def measure_both(model: str, stop_time: float, repeats: int) -> dict:
    """Compiled and reference kernels, interleaved (:func:`interleaved`); the compiled figures with
    ``reference`` = the numpy path's."""
    out = interleaved({flag: lambda flag=flag: measure(model, stop_time, 1, compiled=flag) for flag in (True, False)},
                      repeats)
    out[True]["reference"] = out[False]
    out[True]["speedup"] = out[False]["per_step_ms"] / out[True]["per_step_ms"]
    return out[True]


PROFILED = {  # where a step's time goes: function name -> label
    "newton_iterations": "Newton iterations (compiled runs of them: residual, constraints, triangular solves, "
                         "update, stop rule)",
    "_factorize": "Newton matrix: complex-step tangents, assembly, sparse LU in the kept pivot order",
    "_project_momentum": "momentum projection",
}


def profile(model: str, stop_time: float) -> dict:
    """Share of the stepping time spent in the main parts of a Newton iteration (cProfile)."""
    import cProfile
    import pstats

    sim = Simulation(config.load(MODELS / model))
    sim.advance(0.05)
    prof = cProfile.Profile()
    prof.enable()
    sim.advance(sim.time + stop_time)
    prof.disable()
    stats = pstats.Stats(prof).stats
    total = max(ct for (_, _, name), (_, _, _, ct, _) in stats.items() if name == "advance")
    shares = {}
    for (_, _, name), (_, _, _, ct, _) in stats.items():
        if name in PROFILED:
            shares[PROFILED[name]] = shares.get(PROFILED[name], 0.0) + ct / total
    shares["Python around them: predictor, step bookkeeping, calls (the rest)"] = max(0.0, 1.0 - sum(shares.values()))
    return shares


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop-time", type=float, default=2.0, help="simulated time per run in s (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per case, the median is reported")
    ap.add_argument("--scaling", default="1,2,4,8", help="elements per disk interval of the scaling rows")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
               f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"# cmsr-fmu core benchmark  ({machine})")
    print(f"# simulated {args.stop_time} s per run, median of {args.repeats}, h = 5 ms\n")
    print(f"{'case':<28}{'n_q':>6}{'elements':>10}{'ms/step':>10}{'Newton it/step':>16}{'real-time x':>13}"
          f"{'reference ms/step':>19}{'speed-up':>10}")
    figures = {"machine": machine, "date": time.strftime("%Y-%m-%d"), "stop_time_s": args.stop_time,
               "repeats": args.repeats, "cases": {}, "scaling": []}
    for label, model in (("cantilever (16 el.)", "cantilever_arm.toml"), ("paper case (1x)", "paper_case.toml")):
        r = measure_both(model, args.stop_time, args.repeats)
        figures["cases"][label] = r
        print(f"{label:<28}{r['n_q']:>6}{r['n_el']:>10}{r['per_step_ms']:>10.3f}{r['iterations']:>16.2f}"
              f"{r['rtf']:>13.2f}{r['reference']['per_step_ms']:>19.3f}{r['speedup']:>10.2f}")
    print("\n# scaling: paper case with k elements per disk interval")
    print(f"{'k':<6}{'elements':>10}{'n_q':>8}{'ms/step':>10}{'Newton it/step':>16}{'ratio':>8}")
    base = None
    ks = [int(x) for x in args.scaling.split(",")]
    scaling = interleaved({k: lambda k=k: measure("paper_case.toml", args.stop_time / 2, 1,
                                                  {"arm.elements_per_interval": k}) for k in ks},
                          max(1, args.repeats - 1))
    for k, r in scaling.items():
        base = base or r["per_step_ms"]
        r.update(k=k, ratio=r["per_step_ms"] / base)
        figures["scaling"].append(r)
        print(f"{k:<6}{r['n_el']:>10}{r['n_q']:>8}{r['per_step_ms']:>10.3f}{r['iterations']:>16.2f}{r['ratio']:>8.2f}")
    print("\n# where the time of a paper-case step goes (cProfile, shares of the stepping time)")
    figures["profile"] = profile("paper_case.toml", min(1.0, args.stop_time))
    for label, share in figures["profile"].items():
        print(f"{100 * share:6.1f} %  {label}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
