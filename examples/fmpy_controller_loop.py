"""Controllers in a Python loop around CMSR.fmu, stepped by hand with FMPy's ``FMU2Slave``.

- :func:`attitude_loop`: a PD attitude controller computes the base torque from the base
  quaternion and angular velocity and turns the free-floating base to a commanded attitude.
- :func:`tip_loop`: a PID controller on the tip height drives the +z / -z cables (tension only
  ever pulls: the positive part goes to cable 1, the negative part to cable 3) and moves the
  tip of the cantilever arm to a target.

    python examples/fmpy_controller_loop.py

Both FMUs are built into a temporary directory.  Plotting is left to the reader: the
functions return the time histories.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from attitude_controller import pd_torque, rotation_quaternion  # noqa: E402

XYZ = ("x", "y", "z")


class Fmu:
    """A CMSR.fmu co-simulation instance addressed by variable names."""

    def __init__(self, path: Path, start_values: dict[str, float] | None = None, instance_name: str = "cmsr"):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(path))
        self._unzipdir = extract(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
        self.slave.instantiate()
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.set(start_values or {})
        self.slave.exitInitializationMode()
        self.time = 0.0

    def set(self, values: dict[str, float]) -> None:
        if values:
            self.slave.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, names: list[str]) -> list[float]:
        return self.slave.getReal([self.vr[k] for k in names])

    def step_to(self, t: float) -> None:
        self.slave.doStep(currentCommunicationPoint=self.time, communicationStepSize=t - self.time)
        self.time = t

    def close(self) -> None:
        import shutil

        self.slave.terminate()
        self.slave.freeInstance()
        shutil.rmtree(self._unzipdir, ignore_errors=True)


def attitude_loop(fmu_path: Path, *, rotation=(0.0, 0.0, 0.05), stop_time: float = 4.0, step: float = 0.05,
                  inertia: float = 1300.0, bandwidth: float = 1.6, damping: float = 0.9) -> list[tuple]:
    """PD attitude control of the base; returns ``(time, attitude error angle, |omega|)`` rows."""
    kp, kd = inertia * bandwidth**2, 2.0 * damping * inertia * bandwidth
    q_command = rotation_quaternion(rotation)
    fmu = Fmu(fmu_path, {"arm.initial_tip_velocity.z": 0.0})
    sensors = [f"base.quaternion.a{k}" for k in range(4)] + [f"base.angular_velocity.{c}" for c in XYZ]
    rows = []
    try:
        for n in range(round(stop_time / step) + 1):
            values = fmu.get(sensors)
            q, omega = values[:4], values[4:]
            e0 = sum(a * b for a, b in zip(q_command, (q[0], q[1], q[2], q[3]), strict=True))
            rows.append((fmu.time, 2.0 * math.acos(min(1.0, abs(e0))), math.sqrt(sum(w * w for w in omega))))
            if n == round(stop_time / step):
                break
            torque = pd_torque(q, omega, q_command, kp, kd)
            fmu.set({f"base.torque.{c}": tau for c, tau in zip(XYZ, torque, strict=True)})
            fmu.step_to((n + 1) * step)  # the time grid t0 + n h, never accumulated
    finally:
        fmu.close()
    return rows


def tip_loop(fmu_path: Path, *, target: float = 0.03, stop_time: float = 4.0, step: float = 0.01,
             gains: tuple[float, float, float] = (15.0, 20.0, 15.0)) -> list[tuple]:
    """PID control of ``arm[1].tip.position.z`` with cables 1 (+z) and 3 (-z); returns
    ``(time, tip z, tension 1, tension 3)`` rows."""
    kp, ki, kd = gains
    fmu = Fmu(fmu_path, {"arm.initial_tip_velocity.z": 0.0})
    integral, rows = 0.0, []
    try:
        for n in range(round(stop_time / step)):
            z, vz = fmu.get(["arm[1].tip.position.z", "arm[1].tip.velocity.z"])
            error = target - z
            integral += error * step
            u = kp * error + ki * integral - kd * vz
            tensions = {"arm[1].cable[1].tension": max(u, 0.0), "arm[1].cable[3].tension": max(-u, 0.0)}
            rows.append((fmu.time, z, *tensions.values()))
            fmu.set(tensions)
            fmu.step_to((n + 1) * step)
        rows.append((fmu.time, fmu.get(["arm[1].tip.position.z"])[0], *tensions.values()))
    finally:
        fmu.close()
    return rows


def main() -> int:
    from cmsr_fmu.fmu.build import build_fmu

    models = HERE.parent / "models"
    with tempfile.TemporaryDirectory() as tmp:
        paper = build_fmu(models / "paper_case.toml", Path(tmp) / "paper" / "CMSR.fmu")
        cantilever = build_fmu(models / "cantilever_arm.toml", Path(tmp) / "cantilever" / "CMSR.fmu")
        print("PD attitude control of the base (paper case), command: 0.05 rad about z")
        for t, error, omega in attitude_loop(paper)[::20]:
            print(f"  t = {t:5.2f} s  error = {error:.2e} rad  |omega| = {omega:.2e} rad/s")
        print("PID tip control with cable tensions (cantilever arm), target z = 0.03 m")
        for t, z, t1, t3 in tip_loop(cantilever)[::50]:
            print(f"  t = {t:5.2f} s  tip z = {z:.4f} m  T1 = {t1:.3f} N  T3 = {t3:.3f} N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
