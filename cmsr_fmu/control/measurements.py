"""What the arm controller measures: a documented set of CMSR.fmu outputs, turned into quantities
of the base frame (model.md §12.2).

The controller reads, under their FMU names (1-based indices):

- ``base.position.x|y|z``, ``base.velocity.x|y|z`` (inertial), ``base.quaternion.a0..a3`` and
  ``base.angular_velocity.x|y|z`` (body frame);
- ``arm[i].tip.position.x|y|z``, ``arm[i].tip.velocity.x|y|z`` (inertial), every arm;
- ``array[k].edge.middle|corner1|corner2``, every array.

and forms the measurement vector ``m``, per arm the tip position and velocity relative to the
base, in the base frame,

    p_i = Aᵀ (r_tip - r_b),     w_i = Aᵀ (v_tip - v_b) - ω × p_i    (A = A(a_b), ω body frame),

then the array edge deflections.  ``p`` and ``w`` do not change under a rigid motion of the whole
robot, so the free-floating system's drift (its momentum: the paper case starts with some) does
not enter the measurement: what the controller sees is the arms' and arrays' motion relative to
the base.  The functions are written with complex-safe operations, so the exact Jacobian
``∂m/∂y`` comes by complex step (:func:`measurement_jacobian`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

XYZ = ("x", "y", "z")
EDGE_POINTS = ("middle", "corner1", "corner2")


@dataclass(frozen=True)
class Layout:
    """How many arms, modules per arm, cables per module and arrays the measurements cover."""

    n_arms: int
    modules: int
    cables_per_module: int
    n_arrays: int

    @classmethod
    def of(cls, cfg) -> Layout:
        return cls(cfg.arm.count, cfg.arm.modules, cfg.arm.cables_per_module, cfg.array.count)

    @property
    def cables_per_arm(self) -> int:
        return self.modules * self.cables_per_module

    def outputs(self) -> list[str]:
        """The CMSR.fmu outputs the controller reads, in the order :func:`measurements` takes them."""
        names = [f"base.position.{c}" for c in XYZ] + [f"base.velocity.{c}" for c in XYZ]
        names += [f"base.quaternion.a{k}" for k in range(4)] + [f"base.angular_velocity.{c}" for c in XYZ]
        for i in range(1, self.n_arms + 1):
            names += [f"arm[{i}].tip.position.{c}" for c in XYZ] + [f"arm[{i}].tip.velocity.{c}" for c in XYZ]
        for i in range(1, self.n_arms + 1):
            names += [f"arm[{i}].cable[{j}].length" for j in range(1, self.cables_per_arm + 1)]
        for k in range(1, self.n_arrays + 1):
            names += [f"array[{k}].edge.{p}" for p in EDGE_POINTS]
        return names

    def tension_inputs(self) -> list[str]:
        """The CMSR.fmu inputs the controller drives: every cable tension, arm by arm."""
        return [f"arm[{i}].cable[{j}].tension" for i in range(1, self.n_arms + 1)
                for j in range(1, self.cables_per_arm + 1)]

    def slices(self) -> dict[str, np.ndarray]:
        """Rows of ``m`` by kind: ``position``, ``velocity`` (per arm, 3 each), ``bend``, ``edge``."""
        n, c = self.n_arms, self.cables_per_arm
        tips = np.arange(6 * n).reshape(n, 2, 3)
        return {"position": tips[:, 0].ravel(), "velocity": tips[:, 1].ravel(),
                "bend": 6 * n + np.arange(n * c), "edge": 6 * n + n * c + np.arange(3 * self.n_arrays)}


def _rotation_transposed_times(a, x):
    """``A(a)ᵀ x`` for the unit quaternion ``a`` (scalar first), complex-safe."""
    a0, a1, a2, a3 = a
    R = np.array([[a0 * a0 + a1 * a1 - a2 * a2 - a3 * a3, 2 * (a1 * a2 - a0 * a3), 2 * (a1 * a3 + a0 * a2)],
                  [2 * (a1 * a2 + a0 * a3), a0 * a0 - a1 * a1 + a2 * a2 - a3 * a3, 2 * (a2 * a3 - a0 * a1)],
                  [2 * (a1 * a3 - a0 * a2), 2 * (a2 * a3 + a0 * a1), a0 * a0 - a1 * a1 - a2 * a2 + a3 * a3]])
    return R.T @ x


def measurements(y: np.ndarray, layout: Layout) -> np.ndarray:
    """The measurement vector ``m`` from the outputs ``y`` in the order of :meth:`Layout.outputs`."""
    y = np.asarray(y)
    n = layout.n_arms
    r_b, v_b, a_b, omega = y[0:3], y[3:6], y[6:10], y[10:13]
    out = []
    for i in range(n):
        r, v = y[13 + 6 * i: 16 + 6 * i], y[16 + 6 * i: 19 + 6 * i]
        p = _rotation_transposed_times(a_b, r - r_b)
        w = _rotation_transposed_times(a_b, v - v_b) - np.cross(omega, p)
        out += [p, w]
    start = 13 + 6 * n
    lengths = y[start: start + n * layout.cables_per_arm].reshape(n * layout.modules, layout.cables_per_module)
    out.append((lengths - lengths.mean(axis=1, keepdims=True)).ravel())  # the bend: each module's mean removed
    start += n * layout.cables_per_arm
    out.append(y[start: start + 3 * layout.n_arrays])
    return np.concatenate(out)


def measurement_jacobian(y: np.ndarray, layout: Layout) -> np.ndarray:
    """``∂m/∂y`` at ``y``, exact (complex step)."""
    y = np.asarray(y, dtype=float)
    h = 1e-30
    columns = []
    for j in range(y.size):
        dy = y.astype(complex)
        dy[j] += 1j * h
        columns.append(np.imag(measurements(dy, layout)) / h)
    return np.column_stack(columns)
