"""System-level co-simulation in OSP libcosim: CMSR.fmu + a PD attitude controller FMU.

CMSR's ``base.quaternion.*`` and ``base.angular_velocity.*`` outputs are wired to the
controller's inputs, its ``torque.*`` outputs to CMSR's ``base.torque.*`` inputs; libcosim's
fixed-step algorithm exchanges them every communication step (a one-step delay).  The base is
commanded to a small yaw rotation and settles on it while the arms and arrays flex.

    python examples/libcosim_attitude_loop.py [--stop-time 8] [--yaw 0.05] [--step 0.05]

Needs ``pip install libcosimpy``.  Both FMUs are built into a temporary directory.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

XYZ = ("x", "y", "z")
NS = 1_000_000_000  # libcosim's time unit


def build_controller(out_dir: Path) -> Path:
    """Build ``AttitudeController.fmu`` from examples/attitude_controller.py, with pythonfmu's
    command line in a fresh process (once an FMU is loaded in this process, ``import pythonfmu``
    finds the FMU's bundled copy, which builds FMUs without binaries), and attach the native-host
    loader (:func:`cmsr_fmu.fmu.build.attach_native_loader`) so that hosts without Python
    (OMSimulator) run it too."""
    from cmsr_fmu.fmu.build import attach_native_loader

    out_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-P", "-m", "pythonfmu", "build", "-f", str(HERE / "attitude_controller.py"),
                    "-d", str(out_dir)], check=True, capture_output=True, text=True)
    fmu = out_dir / "AttitudeController.fmu"
    with zipfile.ZipFile(fmu) as z:
        if not any(name.startswith("binaries/") for name in z.namelist()):
            raise RuntimeError(f"{fmu} has no binaries/")
    attach_native_loader(fmu, "AttitudeController")
    return fmu


def gains(inertia: float, bandwidth: float, damping: float) -> tuple[float, float]:
    """PD gains ``(Kp, Kd)`` placing the rigid-body poles at ``bandwidth`` rad/s with ``damping``."""
    return inertia * bandwidth**2, 2.0 * damping * inertia * bandwidth


def connections() -> list[tuple[str, str, str, str]]:
    """The loop's wiring: ``(source instance, output, target instance, input)`` rows."""
    rows = [("cmsr", f"base.quaternion.a{k}", "controller", f"attitude.a{k}") for k in range(4)]
    for c in XYZ:
        rows.append(("cmsr", f"base.angular_velocity.{c}", "controller", f"angular_velocity.{c}"))
        rows.append(("controller", f"torque.{c}", "cmsr", f"base.torque.{c}"))
    return rows


def parameters(*, yaw: float = 0.05, inertia: float = 1300.0, bandwidth: float = 1.6,
               damping: float = 0.9) -> dict[str, dict[str, float]]:
    """Start values the loop sets, per instance: the controller's gains and yaw command, and CMSR's
    arm tip velocity (0: the arms start at rest relative to the base)."""
    kp, kd = gains(inertia, bandwidth, damping)
    return {"controller": {"Kp": kp, "Kd": kd, "command.z": yaw}, "cmsr": {"arm.initial_tip_velocity.z": 0.0}}


def variable_references(execution, instance: str) -> dict[str, int]:
    """``{variable name: value reference}`` of an instance of a libcosim execution."""
    index = execution.slave_index_from_instance_name(instance)
    return {v.name.decode(): v.reference for v in execution.slave_variables(index)}


def build_execution(cmsr_fmu: Path, controller_fmu: Path, values: dict[str, dict[str, float]], *,
                    step: float = 0.05):
    """The loop wired by script in a libcosim execution with fixed step ``step`` s and the start
    values ``values`` (as :func:`parameters` returns them)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(round(step * NS))
    index = {name: execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name=name))
             for name, fmu in (("cmsr", cmsr_fmu), ("controller", controller_fmu))}
    ref = {name: variable_references(execution, name) for name in index}
    for source, output, target, input_ in connections():
        execution.connect_real_variables(index[source], ref[source][output], index[target], ref[target][input_])
    for name, start in values.items():
        for variable, value in start.items():
            execution.real_initial_value(index[name], ref[name][variable], value)
    return execution


def run_execution(execution, *, yaw: float = 0.05, stop_time: float = 8.0, step: float = 0.05,
                  sample: float = 0.5) -> list[tuple]:
    """Step a wired execution (instances ``cmsr`` and ``controller``, fixed step ``step`` s) to
    ``stop_time``; returns ``(time, yaw angle, attitude error angle)`` rows every ``sample`` s."""
    from libcosimpy.CosimObserver import CosimObserver

    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    robot = execution.slave_index_from_instance_name("cmsr")
    ref = variable_references(execution, "cmsr")
    quaternion = [ref[f"base.quaternion.a{k}"] for k in range(4)]
    rows = []
    steps_per_sample = max(1, round(sample / step))
    for n in range(1, round(stop_time / sample) + 1):  # the observer has values once stepping started
        if not execution.step(steps_per_sample):
            raise RuntimeError(f"libcosim step failed: {execution.status()}")
        if execution.status().current_time != n * steps_per_sample * round(step * NS):
            raise RuntimeError(f"the execution's step is not {step} s: at {execution.status().current_time} ns")
        a0, a1, a2, a3 = observer.last_real_values(robot, quaternion)
        angle = 2.0 * math.atan2(a3, a0)  # yaw of a rotation about z
        # attitude error: angle of conj(q_command) * q
        c, s = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        e0 = c * a0 + s * a3
        error = 2.0 * math.acos(min(1.0, abs(e0)))
        rows.append((n * sample, angle, error))
    execution.stop()
    return rows


def run(cmsr_fmu: Path, controller_fmu: Path, *, yaw: float = 0.05, stop_time: float = 8.0, step: float = 0.05,
        sample: float = 0.5, inertia: float = 1300.0, bandwidth: float = 1.6, damping: float = 0.9) -> list[tuple]:
    """Run the loop; returns ``(time, yaw angle, attitude error angle)`` rows every ``sample`` s."""
    values = parameters(yaw=yaw, inertia=inertia, bandwidth=bandwidth, damping=damping)
    execution = build_execution(cmsr_fmu, controller_fmu, values, step=step)
    return run_execution(execution, yaw=yaw, stop_time=stop_time, step=step, sample=sample)


def print_rows(rows: list[tuple]) -> None:
    print(f"{'time/s':>8} {'yaw/rad':>10} {'error/rad':>10}")
    for t, angle, error in rows:
        print(f"{t:8.2f} {angle:10.5f} {error:10.2e}")


def loop_options(description: str) -> argparse.ArgumentParser:
    """The command line of the attitude-loop examples (this one and the SSP one)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--model", default=str(HERE.parent / "models" / "paper_case.toml"))
    parser.add_argument("--stop-time", type=float, default=8.0)
    parser.add_argument("--step", type=float, default=0.05, help="communication step in s")
    parser.add_argument("--yaw", type=float, default=0.05, help="commanded yaw in rad")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = loop_options(__doc__.splitlines()[0]).parse_args(argv)
    from cmsr_fmu.fmu.build import build_fmu

    with tempfile.TemporaryDirectory() as tmp:
        cmsr = build_fmu(args.model, Path(tmp) / "CMSR.fmu")
        controller = build_controller(Path(tmp))
        rows = run(cmsr, controller, yaw=args.yaw, stop_time=args.stop_time, step=args.step)
    print_rows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
