"""Frictionless actuation cables (model.md §9, the paper's Eq. 48).

Cable ``c`` runs through routing holes at offset ``h_c = ρ_c [0, cos φ_c, sin φ_c]`` in the
frames of consecutive disks, from the arm root to the last disk of its module.  A *segment*
joins the holes of two consecutive disks ``k`` and ``k+1``; its local coordinates are
``[r_k, a_k, r_{k+1}, a_{k+1}]`` (14).  Hole position ``p = r + A(a) h``; cable length
``ℓ = Σ |p_{k+1} - p_k|``; generalized force ``Q = -T ∂ℓ/∂x`` (virtual work), which is
internal: zero net force and moment.
"""

from __future__ import annotations

import numpy as np

from ..rotations import dot, rotate, rotate_gradient


def hole_offset(radius: float, angle: float) -> np.ndarray:
    """Routing-hole offset in the disk frame (first axis = backbone axis)."""
    return radius * np.array([0.0, np.cos(angle), np.sin(angle)])


def segment_vector(q, hole):
    """``p_{k+1} - p_k`` (..., 3); ``q (..., 14)``, ``hole (..., 3)``."""
    return (q[..., 7:10] + rotate(q[..., 10:14], hole)) - (q[..., 0:3] + rotate(q[..., 3:7], hole))


def segment_length(q, hole):
    """``|p_{k+1} - p_k|`` (...); complex-safe (sqrt of a dot product)."""
    d = segment_vector(q, hole)
    return np.sqrt(dot(d, d))


def segment_residual(q, tension, hole):
    """Residual contribution ``+T ∂ℓ/∂q`` of a segment (= -Q), ``(..., 14)``."""
    d = segment_vector(q, hole)
    e = d / np.sqrt(dot(d, d))[..., None]  # unit vector from hole k to hole k+1
    t = tension[..., None]
    out = np.empty(e.shape[:-1] + (14,), dtype=np.result_type(q, tension, float))
    out[..., 0:3] = -e
    out[..., 3:7] = -rotate_gradient(q[..., 3:7], hole, e)
    out[..., 7:10] = e
    out[..., 10:14] = rotate_gradient(q[..., 10:14], hole, e)
    return t * out
