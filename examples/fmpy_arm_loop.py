"""CMSR.fmu and the arm controller FMU (``cmsr build-controller``) in a Python loop with FMPy's
``FMU2Slave``, wired by name as a Jacobi master wires them: at every communication point both read
the other's outputs, then both step.

    python examples/fmpy_arm_loop.py [--stop-time 30] [--tip 1=2.98,-0.5,0.2 --tip 2=2.98,0.5,0.2]

Both FMUs are built into a temporary directory (the controller from the paper case's plant);
it prints the tip error of arm 1 and its tensions every second.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from fmpy_controller_loop import Fmu  # noqa: E402


def run(cmsr_fmu: Path, controller_fmu: Path, stop_time: float, step: float, *, attitude_fmu: Path | None = None,
        attitude_values: dict[str, float] | None = None, targets=None,
        start_values: dict[str, float] | None = None) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Run the loop (with the attitude controller FMU ``attitude_fmu`` on the base torque, wired as
    in examples/libcosim_attitude_loop.py, if given); returns the times, CMSR's output names and
    its outputs at every communication point ``(n + 1, n_outputs)``.  ``targets(t)``:
    ``{"arm[i].tip.target.x": value}`` at ``t``."""
    from fmpy import read_model_description
    from libcosim_attitude_loop import connections

    from cmsr_fmu.fmu.controller_build import check_pairing

    problems = check_pairing(cmsr_fmu, controller_fmu)
    if problems:
        raise ValueError("; ".join(problems))
    plant = read_model_description(str(cmsr_fmu))
    control = read_model_description(str(controller_fmu))
    outputs = [v.name for v in plant.modelVariables if v.causality == "output" and v.type == "Real"]
    wiring = [("cmsr", v.name, "arm", v.name) for v in control.modelVariables
              if v.causality == "input" and ".tip.target." not in v.name]
    wiring += [("arm", v.name, "cmsr", v.name) for v in control.modelVariables if v.causality == "output"]
    instances = {"cmsr": Fmu(cmsr_fmu, start_values, instance_name="cmsr"),
                 "arm": Fmu(controller_fmu, instance_name="arm")}
    if attitude_fmu is not None:
        instances["attitude"] = Fmu(attitude_fmu, attitude_values, instance_name="attitude")
        wiring += [(a.replace("controller", "attitude"), b, c.replace("controller", "attitude"), d)
                   for a, b, c, d in connections()]
    n = round(stop_time / step)
    times = np.arange(n + 1) * step
    history = []
    sources = {name: sorted({out for src, out, _, _ in wiring if src == name}) for name in instances}
    for k in range(n + 1):
        history.append(instances["cmsr"].get(outputs))
        if k == n:
            break
        # Jacobi: every output read at t_k (one call per instance), then every input set
        values = {(name, out): v for name, names in sources.items() if names
                  for out, v in zip(names, instances[name].get(names), strict=True)}
        for name, fmu in instances.items():
            fmu.set({input_: values[(src, out)] for src, out, target, input_ in wiring if target == name})
        if targets is not None:
            instances["arm"].set(targets(times[k]))
        for fmu in instances.values():
            fmu.step_to(times[k + 1])
    return times, outputs, np.array(history)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(HERE.parent / "models" / "paper_case.toml"))
    parser.add_argument("--stop-time", type=float, default=30.0)
    parser.add_argument("--tip", action="append", default=None, metavar="I=X,Y,Z")
    args = parser.parse_args(argv)
    from cmsr_fmu import config
    from cmsr_fmu.cli.control import parse_tips
    from cmsr_fmu.control.design import design_controller
    from cmsr_fmu.fmu.build import build_fmu
    from cmsr_fmu.fmu.controller_build import build_controller_fmu

    cfg = config.load(args.model)
    tips = parse_tips(args.tip or ["1=2.98,-0.5,0.2", "2=2.98,0.5,0.2"], cfg.arm.count)
    design = design_controller(cfg, tips)
    with tempfile.TemporaryDirectory() as tmp:
        cmsr = build_fmu(args.model, Path(tmp) / "CMSR.fmu")
        controller = build_controller_fmu(design, Path(tmp) / "ArmController.fmu")
        times, names, y = run(cmsr, controller, args.stop_time, design.step)
    from cmsr_fmu.control.measurements import measurements

    read = [names.index(name) for name in design.layout.outputs()]
    print(f"{'time/s':>8} " + " ".join(f"{f'arm {a + 1} tip error/mm':>20}" for a in range(design.n_arms)))
    for k in range(0, len(times), round(1.0 / design.step)):
        tips = measurements(y[k, read], design.layout)[design.layout.slices()["position"]].reshape(-1, 3)
        errors = np.linalg.norm(tips - design.targets, axis=1)
        print(f"{times[k]:8.2f} " + " ".join(f"{1e3 * e:20.3f}" for e in errors))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
