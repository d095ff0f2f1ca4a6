"""The controller-in-the-loop test bench as one SSP package: CMSR.fmu, the arm controller FMU
(``cmsr build-controller``) and the PD attitude controller FMU (examples/attitude_controller.py),
``ArmLoop.ssp``, run by OSP libcosim (and OMSimulator: benchmarks/omsimulator_check.py).

    cmsr ─ CMSR outputs it reads (by name) ─────────────▶ arm controller
    cmsr ◀ arm[i].cable[j].tension (by name) ──────────── arm controller
    cmsr ─ base.quaternion.*, base.angular_velocity.* ──▶ attitude controller ─ torque.* ─▶ cmsr base.torque.*

The arm controller's connections are made by name, the rule that lets any master wire it: each
of its inputs is the CMSR output of the same name, each output the CMSR input of the same name.
The attitude controller is slow (bandwidth 0.1 rad/s): it takes out the angular momentum the
arms' initial motion gives the robot, without holding the base against the arms while they are
caught (docs/control.md).

    python examples/ssp_arm_loop.py [--stop-time 30] [--ssp ArmLoop.ssp]

Needs ``pip install libcosimpy pyssp-standard``.  The FMUs are built into a temporary directory.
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

from libcosim_attitude_loop import NS, build_controller, gains, variable_references  # noqa: E402
from libcosim_attitude_loop import connections as attitude_connections  # noqa: E402
from ssp_attitude_loop import check_ssp, write_system  # noqa: E402

ATTITUDE = {"inertia": 1300.0, "bandwidth": 0.1, "damping": 0.9}  # kg m2, rad/s, 1: the despin loop
TIPS = ["1=2.98,-0.5,0.2", "2=2.98,0.5,0.2"]


def wiring(controller_fmu: Path) -> list[tuple[str, str, str, str]]:
    """The system's connections: the arm controller's by name, the attitude controller's as in
    examples/libcosim_attitude_loop.py (instance ``attitude``)."""
    from fmpy import read_model_description

    variables = read_model_description(str(controller_fmu)).modelVariables
    rows = [("cmsr", v.name, "arm", v.name) for v in variables
            if v.causality == "input" and ".tip.target." not in v.name]
    rows += [("arm", v.name, "cmsr", v.name) for v in variables if v.causality == "output"]
    rename = {"controller": "attitude"}
    rows += [(rename.get(a, a), b, rename.get(c, c), d) for a, b, c, d in attitude_connections()]
    return rows


def attitude_values() -> dict[str, float]:
    kp, kd = gains(**ATTITUDE)
    return {"Kp": kp, "Kd": kd}


def write_ssp(cmsr_fmu: Path, controller_fmu: Path, attitude_fmu: Path, output: Path, *, stop_time: float,
              step: float) -> Path:
    return write_system(output, "ArmLoop", {"cmsr": cmsr_fmu, "arm": controller_fmu, "attitude": attitude_fmu},
                        wiring(controller_fmu), {"attitude": attitude_values()}, stop_time=stop_time, step=step)


def run_ssp(ssp: Path, names: list[str], *, stop_time: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Run the package in libcosim; CMSR's outputs ``names`` after every communication step: times
    ``(n,)`` (``step`` to ``stop_time``) and values ``(n, len(names))`` (libcosim's observer has
    values once stepping started)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    robot = execution.slave_index_from_instance_name("cmsr")
    ref = variable_references(execution, "cmsr")
    refs = [ref[n] for n in names]
    n = round(stop_time / step)
    rows = []
    for k in range(1, n + 1):
        if not execution.step(1):
            raise RuntimeError(f"libcosim step failed at step {k}: {execution.status()}")
        if execution.status().current_time != k * round(step * NS):
            raise RuntimeError(f"the execution's step is not {step} s: at {execution.status().current_time} ns")
        rows.append(observer.last_real_values(robot, refs))
    execution.stop()
    return np.arange(1, n + 1) * step, np.array(rows)


def build_all(model: Path, out_dir: Path, tips: list[str]) -> tuple[Path, Path, Path, object]:
    """CMSR.fmu, ArmController.fmu (designed for ``tips``) and AttitudeController.fmu in ``out_dir``;
    returns them and the design."""
    from cmsr_fmu import config
    from cmsr_fmu.cli.control import parse_tips
    from cmsr_fmu.control.design import design_controller
    from cmsr_fmu.fmu.build import build_fmu
    from cmsr_fmu.fmu.controller_build import build_controller_fmu

    cfg = config.load(model)
    design = design_controller(cfg, parse_tips(tips, cfg.arm.count))
    return (build_fmu(model, out_dir / "CMSR.fmu"), build_controller_fmu(design, out_dir / "ArmController.fmu"),
            build_controller(out_dir), design)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(HERE.parent / "models" / "paper_case.toml"))
    parser.add_argument("--stop-time", type=float, default=30.0)
    parser.add_argument("--ssp", help="where to keep ArmLoop.ssp (default: a temporary directory)")
    args = parser.parse_args(argv)
    from cmsr_fmu.control.measurements import measurements

    with tempfile.TemporaryDirectory() as tmp:
        cmsr, arm, attitude, design = build_all(Path(args.model), Path(tmp), TIPS)
        ssp = write_ssp(cmsr, arm, attitude, Path(args.ssp or Path(tmp) / "ArmLoop.ssp"), stop_time=args.stop_time,
                        step=design.step)
        problems = check_ssp(ssp)
        if problems:
            raise SystemExit(f"{ssp}: " + "; ".join(problems))
        names = design.layout.outputs()
        times, values = run_ssp(ssp, names, stop_time=args.stop_time, step=design.step)
    print(f"{'time/s':>8} {'arm 1 tip error/mm':>20} {'arm 2 tip error/mm':>20}")
    for k in range(round(1.0 / design.step) - 1, len(values), round(1.0 / design.step)):
        tips = measurements(values[k], design.layout)[design.layout.slices()["position"]].reshape(-1, 3)
        errors = 1e3 * np.linalg.norm(tips - design.targets, axis=1)
        print(f"{times[k]:8.2f} " + " ".join(f"{e:20.3f}" for e in errors))
    if args.ssp:
        print(f"wrote {ssp}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
