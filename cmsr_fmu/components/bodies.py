"""Rigid bodies fixed on backbone nodes: disks, connectors, end effector, and the lumped
cross-section twist inertia of the rod (model.md §2, §6, §7).

A body at node ``k`` has position ``r_k``, orientation ``A(a_k)``, mass ``m`` and a diagonal
body inertia ``J = diag(J_axial, J_t, J_t)`` (first axis = backbone axis).  Local coordinates
are ``[r (3), a (4)]``; every kernel broadcasts over leading axes and is complex-safe.
"""

from __future__ import annotations

import numpy as np

from ..rotations import G_matrix, cross, rotate


def rigid_body_inertia_force(q, v, dv, mass, inertia):
    """Lagrangian inertia force of rigid bodies (model.md §2), ``(..., 7)``:
    ``[m r̈, 4 Gᵀ J G ä + 8 G(ȧ)ᵀ J G ȧ]``.  ``mass (...)``, ``inertia (..., 3)`` (diagonal)."""
    a, da, dda = q[..., 3:7], v[..., 3:7], dv[..., 3:7]
    G = G_matrix(a)
    w = 2.0 * np.einsum("...ij,...j->...i", G, da)  # body angular velocity
    dw = 2.0 * np.einsum("...ij,...j->...i", G, dda)  # since G(ȧ) ȧ = 0
    f_r = mass[..., None] * dv[..., :3]
    f_a = (2.0 * np.einsum("...ji,...j->...i", G, inertia * dw)
           + 4.0 * np.einsum("...ji,...j->...i", G_matrix(da), inertia * w))
    return np.concatenate([f_r, f_a], axis=-1)


def body_angular_velocity(a, da):
    """``w' = 2 G(a) ȧ`` (body frame), ``(..., 3)``."""
    return 2.0 * np.einsum("...ij,...j->...i", G_matrix(a), da)


def rigid_body_kinetic_energy(q, v, mass, inertia):
    """``1/2 m |ṙ|² + 1/2 w'ᵀ J w'`` per body."""
    w = body_angular_velocity(q[..., 3:7], v[..., 3:7])
    return 0.5 * mass * np.sum(v[..., :3] ** 2, axis=-1) + 0.5 * np.sum(inertia * w * w, axis=-1)


def rigid_body_momentum(q, v, mass, inertia):
    """Linear momentum and angular momentum about the inertial origin, each ``(..., 3)``."""
    p = mass[..., None] * v[..., :3]
    w = body_angular_velocity(q[..., 3:7], v[..., 3:7])
    return p, cross(q[..., :3], p) + rotate(q[..., 3:7], inertia * w)
