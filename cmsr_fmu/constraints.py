"""Holonomic constraints of the index-3 DAE (model.md §8).

Each kind is a vectorized kernel on local coordinates returning ``Φ`` and its analytic
Jacobian ``Φ_q``; the system assembles them and takes the multiplier-weighted Hessian and the
velocity Jacobian ``∂(Φ_q v)/∂q`` by complex step of the analytic Jacobian (exact).
"""

from __future__ import annotations

import numpy as np

from .rotations import quat_mul, right_product_matrix, rotate, rotate_derivative


def unit_norm(q):
    """``a·a - 1`` for local ``q = a (..., 4)``; Jacobian ``2 aᵀ``."""
    return (np.sum(q * q, axis=-1) - 1.0)[..., None], 2.0 * q[..., None, :]


_CLAMP_IDENTITY = np.zeros((7, 14))
_CLAMP_IDENTITY[0:3, 0:3] = -np.eye(3)
_CLAMP_IDENTITY[0:3, 7:10] = np.eye(3)
_CLAMP_IDENTITY[3:7, 10:14] = np.eye(4)


def root_clamp(q, mount, mount_quat):
    """Arm root clamped to the base (model.md §8), local ``q = [r0, a0, r1, a1] (..., 14)``:
    ``[r1 - r0 - A(a0) d_m, a1 - a0 ⊗ a_m]`` (7) and its Jacobian (..., 7, 14)."""
    r0, a0, r1, a1 = q[..., 0:3], q[..., 3:7], q[..., 7:10], q[..., 10:14]
    phi = np.concatenate([r1 - r0 - rotate(a0, mount), a1 - quat_mul(a0, mount_quat)], axis=-1)
    jac = np.array(np.broadcast_to(_CLAMP_IDENTITY, q.shape[:-1] + (7, 14)), dtype=q.dtype)
    jac[..., 0:3, 3:7] = -rotate_derivative(a0, mount)
    jac[..., 3:7, 3:7] = -right_product_matrix(mount_quat)  # a0 ⊗ a_m = R(a_m) a0
    return phi, jac


def fixed_pose(q, reference):
    """Base clamped in inertial space: ``[r0, a0] - reference`` (7) and Jacobian ``I``."""
    shape = q.shape[:-1]
    return q - reference, np.broadcast_to(np.eye(7, dtype=q.dtype), shape + (7, 7)).copy()
