"""A PD attitude controller as an FMI 2.0 co-simulation FMU (pythonfmu), for CMSR.fmu's base.

Inputs: the base attitude quaternion ``attitude.a0..a3`` (scalar first, body -> inertial) and
the body angular velocity ``angular_velocity.x|y|z``; outputs: the body-frame torque
``torque.x|y|z``; parameters: gains ``Kp`` [N.m/rad], ``Kd`` [N.m.s/rad] and the commanded
attitude as a rotation vector ``command.x|y|z`` [rad] (axis times angle, inertial frame).

    torque = -Kp * 2 sign(e0) (e1, e2, e3) - Kd * omega,   e = conj(q_command) * q

The torque is computed in ``do_step`` from the inputs at the start of the step and held over it
(zero before the first step), so no output depends directly on an input: the model description
says so (``to_xml``: ``Outputs`` and ``InitialUnknowns`` with ``dependencies=""``; pythonfmu 0.7
itself writes outputs that depend on every input and no ``InitialUnknowns``), and a master sees
no algebraic loop when the controller and CMSR.fmu are wired in a loop.
Build: ``python -m pythonfmu build -f examples/attitude_controller.py`` (or
:func:`examples.libcosim_attitude_loop.build_controller`).  Pure Python, no numpy.
"""

from __future__ import annotations

import math
from xml.etree.ElementTree import SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

XYZ = ("x", "y", "z")


def quat_mul(p, q):
    """Hamilton product of scalar-first quaternions."""
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    return (p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0)


def rotation_quaternion(r):
    """Unit quaternion of the rotation vector ``r`` (axis times angle)."""
    angle = math.sqrt(sum(c * c for c in r))
    if angle == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * r[0], s * r[1], s * r[2])


def pd_torque(q, omega, q_command, kp, kd):
    """Body torque of the PD law above."""
    e = quat_mul((q_command[0], -q_command[1], -q_command[2], -q_command[3]), q)
    sign = 1.0 if e[0] >= 0.0 else -1.0
    return tuple(-kp * 2.0 * sign * e[k + 1] - kd * omega[k] for k in range(3))


class AttitudeController(Fmi2Slave):
    author = "cmsr-fmu examples"
    description = "PD attitude controller: base torque from the base quaternion and angular velocity"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values = {f"attitude.a{k}": float(k == 0) for k in range(4)}
        self.values.update({f"angular_velocity.{c}": 0.0 for c in XYZ})
        self.values.update({f"torque.{c}": 0.0 for c in XYZ})
        self.values.update({"Kp": 830.0, "Kd": 1870.0, **{f"command.{c}": 0.0 for c in XYZ}})
        for k in range(4):
            self._register(f"attitude.a{k}", Fmi2Causality.input, Fmi2Variability.continuous,
                           f"base attitude quaternion, component a{k}")
        for c in XYZ:
            self._register(f"angular_velocity.{c}", Fmi2Causality.input, Fmi2Variability.continuous,
                           f"base angular velocity, body frame, {c} [rad/s]")
        for c in XYZ:
            self._register(f"torque.{c}", Fmi2Causality.output, Fmi2Variability.continuous,
                           f"commanded base torque, body frame, {c} [N.m]")
        self._register("Kp", Fmi2Causality.parameter, Fmi2Variability.fixed, "attitude gain [N.m/rad]")
        self._register("Kd", Fmi2Causality.parameter, Fmi2Variability.fixed, "rate gain [N.m.s/rad]")
        for c in XYZ:
            self._register(f"command.{c}", Fmi2Causality.parameter, Fmi2Variability.fixed,
                           f"commanded attitude as a rotation vector, {c} [rad]")

    def _register(self, name, causality, variability, description):
        start = self.values[name] if causality != Fmi2Causality.output else None
        self.register_variable(Real(name, causality=causality, variability=variability, description=description,
                                    start=start, getter=lambda: self.values[name],
                                    setter=lambda v: self.values.__setitem__(name, float(v))), nested=False)

    def to_xml(self, model_options=None):
        """pythonfmu's model description with the structure do_step has: every output (the torque)
        depends on no input directly, and starts at zero whatever the inputs and parameters."""
        root = super().to_xml(model_options or {})
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for unknown in structure.find("Outputs"):
            unknown.set("dependencies", "")
            SubElement(initial, "Unknown", {"index": unknown.get("index"), "dependencies": ""})
        return root

    def do_step(self, current_time, step_size):
        v = self.values
        q = [v[f"attitude.a{k}"] for k in range(4)]
        omega = [v[f"angular_velocity.{c}"] for c in XYZ]
        q_command = rotation_quaternion([v[f"command.{c}"] for c in XYZ])
        for c, tau in zip(XYZ, pd_torque(q, omega, q_command, v["Kp"], v["Kd"]), strict=True):
            v[f"torque.{c}"] = tau
        return True
