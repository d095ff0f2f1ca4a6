"""Linearization about an equilibrium and natural frequencies (model.md §11.2-3).

``M* ddx + C dx + K* x + Φ_x*ᵀ λ = 0``, ``Φ_x* x = 0``: ``K*`` is the exact tangent of the
assembled residual, which contains the cable-force Jacobian and the multiplier-weighted
constraint Hessian (geometric stiffness).  The dependent coordinates are eliminated with an
orthonormal basis ``N`` of the null space of ``Φ_x*`` (``x = N z``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .system import CMSRSystem, Inputs


@dataclass
class ReducedModel:
    """Linear model in minimal coordinates ``z`` (``x = N z``)."""

    N: np.ndarray  # (n_q, n_z)
    M: np.ndarray  # (n_z, n_z)
    C: np.ndarray
    K: np.ndarray


def reduce(system: CMSRSystem, q: np.ndarray, lam: np.ndarray, u: Inputs) -> ReducedModel:
    """Reduced mass, damping and stiffness at the configuration ``q`` with multipliers ``lam``."""
    zero = np.zeros(system.n_q)
    M, C, K = system.iteration_matrices(q, zero, zero, lam, u)
    N = sla.null_space(system.constraint_jacobian(q).toarray())
    return ReducedModel(N=N, M=N.T @ M.toarray() @ N, C=N.T @ C.toarray() @ N, K=N.T @ K.toarray() @ N)


def modes(model: ReducedModel) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies (Hz, ascending) and mode shapes in full coordinates
    (columns, mass-normalized).  ``K*`` is not symmetric under follower cable loads, so the
    general eigenproblem is solved; frequencies of unstable or rigid-body modes come out as
    ``sign(ω²) sqrt(|ω²|)``."""
    w2, z = sla.eig(model.K, model.M)
    w2 = np.real(w2)
    order = np.argsort(w2)
    w2, z = w2[order], np.real(z[:, order])
    z = z / np.sqrt(np.abs(np.einsum("ij,ik,kj->j", z, model.M, z)))
    freq = np.sign(w2) * np.sqrt(np.abs(w2)) / (2 * np.pi)
    return freq, model.N @ z
