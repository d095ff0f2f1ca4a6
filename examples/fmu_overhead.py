"""Per-doStep cost of CMSR.fmu in FMPy against the direct Python API, same steps and outputs.

    python examples/fmu_overhead.py [--model models/paper_case.toml ...] [--steps 200] [--step 0.005]
                                    [--json overhead.json]

(``arm[1].cable[1].tension`` = 0.2 N on both sides.)

Both sides take the same communication steps (one internal step each by default), set the same
inputs and read every output after each step; the difference is the FMI adapter (ctypes,
pythonfmu's C wrapper, value-reference lists) plus the slave's own bookkeeping.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing


def measure(model: Path, fmu: Path, steps: int = 200, step: float = 0.005,
            tension_value: float = 0.2) -> dict[str, float]:
    """Seconds per step: ``fmu``, ``direct`` and the ``overhead`` (their difference); ``difference``:
    the largest difference of the two sides' final outputs (they do the same work: 0)."""
    import numpy as np
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from cmsr_fmu import config
    from cmsr_fmu.simulation import Simulation

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    real_outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    outputs = [vr[v.name] for v in real_outputs]  # every output but the Integer solver.iterations
    tension = vr["arm[1].cable[1].tension"]
    unzipdir = extract(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="CMSR", instanceName="overhead")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    sim = Simulation(config.load(model))
    tensions = np.zeros((sim.system.n_arms, sim.cfg.cables_per_arm))

    fmu_time = direct_time = 0.0
    for k in range(steps):  # interleaved, so that load from other processes hits both alike
        start = time.perf_counter()
        slave.setReal([tension], [tension_value])
        slave.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
        slave.getReal(outputs)
        middle = time.perf_counter()
        tensions[0, 0] = tension_value
        sim.set_inputs(tensions=tensions)
        sim.advance((k + 1) * step)
        sim.output_vector()
        fmu_time += middle - start
        direct_time += time.perf_counter() - middle
    fmu_time /= steps
    direct_time /= steps
    direct = dict(zip(sim.output_names, sim.output_vector(), strict=True))
    difference = float(np.max(np.abs(np.array(slave.getReal(outputs)) - [direct[v.name] for v in real_outputs])))
    slave.terminate()
    slave.freeInstance()
    return {"fmu": fmu_time, "direct": direct_time, "overhead": fmu_time - direct_time, "difference": difference}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", action="append", default=None,
                        help="model file; repeat for several (default: models/paper_case.toml)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--step", type=float, default=0.005, help="communication step in s")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    from cmsr_fmu.fmu.build import build_fmu

    rows = []
    for model in args.model or [str(HERE.parent / "models" / "paper_case.toml")]:
        with tempfile.TemporaryDirectory() as tmp:
            r = measure(Path(model), build_fmu(model, Path(tmp) / "CMSR.fmu"), args.steps, args.step)
        rows.append({"model": Path(model).name, "steps": args.steps, "step_s": args.step,
                     "fmu_ms": 1e3 * r["fmu"], "direct_ms": 1e3 * r["direct"], "overhead_ms": 1e3 * r["overhead"],
                     "overhead_percent": 100 * r["overhead"] / r["direct"], "output_difference": r["difference"]})
        print(f"{rows[-1]['model']}: per step FMU {rows[-1]['fmu_ms']:.3f} ms, direct API "
              f"{rows[-1]['direct_ms']:.3f} ms, overhead {rows[-1]['overhead_ms']:.3f} ms "
              f"({rows[-1]['overhead_percent']:.1f} %)")
    if args.json is not None:
        args.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
