"""FMU benchmark: the paper case through CMSR.fmu under FMPy (issue 5, benchmarks 2 and 4).

    python benchmarks/bench_fmu.py [--stop-time 200] [--comm-step 0.01] [--repeats 5] [--json fmu.json]

Builds CMSR.fmu from ``models/paper_case.toml`` into a temporary folder, then, each in a fresh
process on one BLAS thread and ``--repeats`` times (the figures are medians, with the range;
the runs of the FMU and of the API alternate, so that a change of the machine's load hits both):

- the FMU start (instantiate to the end of the first doStep), with an empty user cache (each
  repeat its own: compilation and plate modes) and warm;

- ``fmpy.simulate_fmu`` for ``--stop-time`` s with ``--comm-step`` communication steps (case (a)
  initial tip velocity of the model file, no inputs), end to end; then the same run driven by
  hand through FMPy's ``FMU2Slave`` with the doStep loop (doStep + reading every output) timed
  on its own: wall time, real-time factor, peak RSS (``ru_maxrss``), the end outputs;
- the same run through the plain Python API (``Simulation.advance`` to every communication
  point and every output evaluated there, as the FMU does for the master): wall time, internal
  steps, Newton iterations per step.

The FMU's overhead per ``doStep`` is the wall-time difference of the two runs divided by the
number of communication steps.  The API run advances to the doStep loop's communication points
``t_k + h`` float for float, so both runs do the same arithmetic (the script prints the end-state
difference, 0 when they do); ``fmpy.simulate_fmu`` computes its points differently (ulps apart),
which over 200 s of this tumbling motion grows into a visible difference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_case.toml"
ONE_THREAD = {v: "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
COMPARED = ("arm[1].tip.position.z", "array[1].edge.middle", "base.position.z")


def run_fmu(fmu: str, stop_time: float, comm_step: float) -> dict:
    """``fmpy.simulate_fmu`` end to end, then the same run driven by hand through ``FMU2Slave``
    with the doStep loop (doStep + reading every output) timed on its own."""
    import resource

    import fmpy
    from fmpy.fmi2 import FMU2Slave

    t = time.perf_counter()
    res = fmpy.simulate_fmu(fmu, stop_time=stop_time, step_size=comm_step, output_interval=comm_step,
                            output=list(COMPARED) + ["solver.iterations"])
    simulate_wall = time.perf_counter() - t
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    t = time.perf_counter()
    slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    init_wall = time.perf_counter() - t
    n_comm = round(stop_time / comm_step)
    t = time.perf_counter()
    for k in range(n_comm):
        slave.doStep(currentCommunicationPoint=k * comm_step, communicationStepSize=comm_step)
        values = slave.getReal(outputs)
    loop_wall = time.perf_counter() - t
    end = dict(zip(outputs, values, strict=True))
    slave.terminate()
    slave.freeInstance()
    return {"simulate_fmu_wall_s": simulate_wall, "load_init_wall_s": init_wall, "wall_s": loop_wall,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "end": {n: float(end[vr[n]]) for n in COMPARED},
            "simulate_fmu_end": {n: float(res[n][-1]) for n in COMPARED},
            "mean_sampled_iterations": float(res["solver.iterations"][1:].mean())}


def run_api(stop_time: float, comm_step: float) -> dict:
    import resource

    from cmsr_fmu import config
    from cmsr_fmu.simulation import Simulation

    sim = Simulation(config.load(MODEL))
    n_comm = round(stop_time / comm_step)
    iterations = []
    step = sim.integrator.step

    def counted_step(*a, **kw):  # records the Newton iterations of every internal step
        new = step(*a, **kw)
        iterations.append(sim.integrator.last_info.iterations)
        return new

    sim.integrator.step = counted_step
    t = time.perf_counter()
    for k in range(n_comm):  # the FMU2Slave loop's communication points, t_k + h, float for float
        sim.advance(k * comm_step + comm_step)
        sim.output_vector()  # what the FMU computes for the master's fmi2GetReal of every output
    wall = time.perf_counter() - t
    iterations = sum(iterations)
    out = dict(zip(sim.output_names, sim.output_vector(), strict=True))
    return {"wall_s": wall, "steps": sim.steps_taken, "iterations_per_step": iterations / sim.steps_taken,
            "solver_step_s": sim.cfg.solver.step, "n_q": sim.system.n_q, "n_c": sim.system.n_c,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "end": {n: float(out[n]) for n in COMPARED}}


def start(fmu: str, comm_step: float) -> dict:
    """An FMU start in this (fresh) process: instantiate to the end of the first doStep."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(fmu)
    folder = fmpy.extract(fmu)
    t = time.perf_counter()
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="start")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=comm_step)
    wall = time.perf_counter() - t
    slave.terminate()
    slave.freeInstance()
    return {"start_s": wall}


def spread(values) -> list[float]:
    values = list(values)
    return [min(values), max(values)]


def in_subprocess(func: str, *args, env=None) -> dict:
    code = f"import json, sys; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import bench_fmu; " \
           f"print(json.dumps(bench_fmu.{func}(*{args!r})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, **ONE_THREAD, **(env or {})}).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop-time", type=float, default=200.0)
    ap.add_argument("--comm-step", type=float, default=0.01)
    ap.add_argument("--repeats", type=int, default=5, help="runs of each; medians are reported (default: %(default)s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)

    from cmsr_fmu.fmu.build import build_fmu

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        fmu = build_fmu(MODEL, Path(tmp) / "CMSR.fmu")
        build_s = time.perf_counter() - t
        # starts with an empty user cache (a new machine: kernels compiled, plate solved), then warm
        caches = [{"CMSR_FMU_CACHE": str(Path(tmp) / f"user-cache-{k}")} for k in range(args.repeats)]
        first = [in_subprocess("start", str(fmu), args.comm_step, env=c)["start_s"] for c in caches]
        cache = caches[-1]
        warm = [in_subprocess("start", str(fmu), args.comm_step, env=cache)["start_s"] for _ in range(args.repeats)]
        # the timed runs with the compiled code in that (now warm) cache: no compilation in them (nor in
        # their peak memory: compiling takes about 150 MB)
        in_subprocess("run_api", args.comm_step, args.comm_step, env=cache)
        fmu_runs, api_runs = [], []
        for _ in range(args.repeats):
            fmu_runs.append(in_subprocess("run_fmu", str(fmu), args.stop_time, args.comm_step, env=cache))
            api_runs.append(in_subprocess("run_api", args.stop_time, args.comm_step, env=cache))
    fmu_run = dict(fmu_runs[0], **{key: statistics.median(r[key] for r in fmu_runs)
                                   for key in ("simulate_fmu_wall_s", "load_init_wall_s", "wall_s")},
                   peak_rss_mb=max(r["peak_rss_mb"] for r in fmu_runs),
                   simulate_fmu_wall_range_s=spread(r["simulate_fmu_wall_s"] for r in fmu_runs),
                   wall_range_s=spread(r["wall_s"] for r in fmu_runs))
    api = dict(api_runs[0], wall_s=statistics.median(r["wall_s"] for r in api_runs),
               peak_rss_mb=max(r["peak_rss_mb"] for r in api_runs), wall_range_s=spread(r["wall_s"] for r in api_runs))
    n_comm = round(args.stop_time / args.comm_step)
    overhead = (fmu_run["wall_s"] - api["wall_s"]) / n_comm
    mismatch = max(abs(fmu_run["end"][n] - api["end"][n]) for n in COMPARED)
    simulate_mismatch = max(abs(fmu_run["simulate_fmu_end"][n] - api["end"][n]) for n in COMPARED)
    figures = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d"), "stop_time_s": args.stop_time, "comm_step_s": args.comm_step,
        "build_s": build_s, "fmu": fmu_run, "api": api,
        "repeats": args.repeats, "first_start_s": statistics.median(first), "first_start_range_s": spread(first),
        "warm_start_s": statistics.median(warm), "warm_start_range_s": spread(warm),
        "fmu_real_time_factor": args.stop_time / fmu_run["wall_s"],
        "simulate_fmu_real_time_factor": args.stop_time / fmu_run["simulate_fmu_wall_s"],
        "api_real_time_factor": args.stop_time / api["wall_s"],
        "ms_per_internal_step_fmu": 1e3 * fmu_run["wall_s"] / api["steps"],
        "ms_per_internal_step_api": 1e3 * api["wall_s"] / api["steps"],
        "overhead_ms_per_dostep": 1e3 * overhead,
        "overhead_percent": 100.0 * (fmu_run["wall_s"] - api["wall_s"]) / api["wall_s"],
        "fmu_api_end_mismatch": mismatch,
        "simulate_fmu_api_end_mismatch": simulate_mismatch,
    }
    print(f"# paper case through CMSR.fmu (fmpy.simulate_fmu), {args.stop_time:g} s, "
          f"communication step {args.comm_step:g} s; {figures['machine']}")
    print(f"build {build_s:.1f} s; {api['steps']} internal steps of {api['solver_step_s'] * 1e3:g} ms, "
          f"n_q = {api['n_q']}, n_c = {api['n_c']}")
    print(f"FMU start (instantiate to the end of the first doStep, fresh process; median of {args.repeats}): "
          f"{figures['first_start_s']:.1f} s ({min(first):.1f}-{max(first):.1f} s) with an empty user cache, "
          f"{figures['warm_start_s']:.2f} s ({min(warm):.2f}-{max(warm):.2f} s) warm")
    print(f"fmpy.simulate_fmu end to end: {fmu_run['simulate_fmu_wall_s']:.2f} s "
          f"({figures['simulate_fmu_real_time_factor']:.2f} x real time); FMU2Slave load + initialization "
          f"{fmu_run['load_init_wall_s']:.2f} s; below: the doStep loop only")
    print(f"{'run':<10}{'wall [s]':>10}{'real-time x':>13}{'ms/step':>10}{'Newton it/step':>16}{'peak RSS [MB]':>15}")
    print(f"{'FMU':<10}{fmu_run['wall_s']:>10.2f}{figures['fmu_real_time_factor']:>13.2f}"
          f"{figures['ms_per_internal_step_fmu']:>10.3f}{'':>16}{fmu_run['peak_rss_mb']:>15.1f}")
    print(f"{'API':<10}{api['wall_s']:>10.2f}{figures['api_real_time_factor']:>13.2f}"
          f"{figures['ms_per_internal_step_api']:>10.3f}{api['iterations_per_step']:>16.2f}{api['peak_rss_mb']:>15.1f}")
    print(f"FMU overhead: {figures['overhead_ms_per_dostep']:.3f} ms per doStep "
          f"({figures['overhead_percent']:.1f} % of the API run); end states: doStep loop vs API differ by "
          f"{mismatch:.1e} (same communication points), fmpy.simulate_fmu vs API by {simulate_mismatch:.1e}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
