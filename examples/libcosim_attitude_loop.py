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


def build_controller(out_dir: Path) -> Path:
    """Build ``AttitudeController.fmu`` from examples/attitude_controller.py, with pythonfmu's
    command line in a fresh process: once an FMU is loaded in this process, ``import pythonfmu``
    finds the FMU's bundled copy, which builds FMUs without binaries."""
    out_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-P", "-m", "pythonfmu", "build", "-f", str(HERE / "attitude_controller.py"),
                    "-d", str(out_dir)], check=True, capture_output=True, text=True)
    fmu = out_dir / "AttitudeController.fmu"
    with zipfile.ZipFile(fmu) as z:
        if not any(name.startswith("binaries/") for name in z.namelist()):
            raise RuntimeError(f"{fmu} has no binaries/")
    return fmu


def gains(inertia: float, bandwidth: float, damping: float) -> tuple[float, float]:
    """PD gains ``(Kp, Kd)`` placing the rigid-body poles at ``bandwidth`` rad/s with ``damping``."""
    return inertia * bandwidth**2, 2.0 * damping * inertia * bandwidth


def run(cmsr_fmu: Path, controller_fmu: Path, *, yaw: float = 0.05, stop_time: float = 8.0, step: float = 0.05,
        sample: float = 0.5, inertia: float = 1300.0, bandwidth: float = 1.6, damping: float = 0.9) -> list[tuple]:
    """Run the loop; returns ``(time, yaw angle, attitude error angle)`` rows every ``sample`` s."""
    from libcosimpy.CosimEnums import CosimVariableType  # noqa: F401  (libcosimpy present?)
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ns = 1_000_000_000
    execution = CosimExecution.from_step_size(round(step * ns))
    robot = execution.add_local_slave(CosimLocalSlave(fmu_path=str(cmsr_fmu), instance_name="cmsr"))
    pd = execution.add_local_slave(CosimLocalSlave(fmu_path=str(controller_fmu), instance_name="controller"))
    ref = {i: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for i in (robot, pd)}
    for k in range(4):
        execution.connect_real_variables(robot, ref[robot][f"base.quaternion.a{k}"], pd, ref[pd][f"attitude.a{k}"])
    for c in XYZ:
        execution.connect_real_variables(robot, ref[robot][f"base.angular_velocity.{c}"],
                                         pd, ref[pd][f"angular_velocity.{c}"])
        execution.connect_real_variables(pd, ref[pd][f"torque.{c}"], robot, ref[robot][f"base.torque.{c}"])
    kp, kd = gains(inertia, bandwidth, damping)
    for name, value in (("Kp", kp), ("Kd", kd), ("command.z", yaw)):
        execution.real_initial_value(pd, ref[pd][name], value)
    execution.real_initial_value(robot, ref[robot]["arm.initial_tip_velocity.z"], 0.0)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    quaternion = [ref[robot][f"base.quaternion.a{k}"] for k in range(4)]
    rows = []
    steps_per_sample = max(1, round(sample / step))
    for n in range(1, round(stop_time / sample) + 1):  # the observer has values once stepping started
        if not execution.step(steps_per_sample):
            raise RuntimeError(f"libcosim step failed: {execution.status()}")
        a0, a1, a2, a3 = observer.last_real_values(robot, quaternion)
        angle = 2.0 * math.atan2(a3, a0)  # yaw of a rotation about z
        # attitude error: angle of conj(q_command) * q
        c, s = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        e0 = c * a0 + s * a3
        error = 2.0 * math.acos(min(1.0, abs(e0)))
        rows.append((n * sample, angle, error))
    execution.stop()
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(HERE.parent / "models" / "paper_case.toml"))
    parser.add_argument("--stop-time", type=float, default=8.0)
    parser.add_argument("--step", type=float, default=0.05, help="communication step in s")
    parser.add_argument("--yaw", type=float, default=0.05, help="commanded yaw in rad")
    args = parser.parse_args(argv)
    from cmsr_fmu.fmu.build import build_fmu

    with tempfile.TemporaryDirectory() as tmp:
        cmsr = build_fmu(args.model, Path(tmp) / "CMSR.fmu")
        controller = build_controller(Path(tmp))
        rows = run(cmsr, controller, yaw=args.yaw, stop_time=args.stop_time, step=args.step)
    print(f"{'time/s':>8} {'yaw/rad':>10} {'error/rad':>10}")
    for t, angle, error in rows:
        print(f"{t:8.2f} {angle:10.5f} {error:10.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
