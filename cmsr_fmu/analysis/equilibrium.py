"""Static equilibrium under constant inputs (model.md §11.1).

Solves ``r(q, 0, 0, u) + Φ_qᵀ λ = 0``, ``Φ(q) = 0`` by Newton with the exact tangent
``K_t`` (which includes the multiplier-weighted constraint Hessian), stepping the load from
zero in ``load_steps`` increments, halved where Newton fails, so that large bends converge.  The base is held (the
configuration is solved with ``base.fixed = true``); for internal loads such as cable
tensions its reaction, read from the multipliers of the fixed-pose rows, must come out zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..config import replace
from ..rotations import G_matrix
from ..system import CMSRSystem, Inputs
from ..threads import single_threaded


class EquilibriumError(RuntimeError):
    """Newton did not converge for a load step."""


@dataclass
class Equilibrium:
    """Equilibrium positions ``q`` and multipliers ``lam`` of the held-base system, and the
    reaction the holder exerts on the base: force (inertial) and torque (body frame)."""

    q: np.ndarray
    lam: np.ndarray
    base_reaction_force: np.ndarray
    base_reaction_torque: np.ndarray
    iterations: int
    held_system: CMSRSystem


def held_base_system(system: CMSRSystem) -> CMSRSystem:
    """The same model with the base clamped (identical coordinate numbering, same dead loads)."""
    if system.cfg.base.fixed:
        return system
    held = CMSRSystem(replace(system.cfg, base=replace(system.cfg.base, fixed=True)))
    held.dead_loads = list(system.dead_loads)
    held.groups += held.dead_loads
    return held


@single_threaded
def solve_equilibrium(system: CMSRSystem, u: Inputs, *, q0: np.ndarray | None = None, load_steps: int = 1,
                      tolerance: float = 1e-11, max_iterations: int = 30, max_bisections: int = 8,
                      lam0: np.ndarray | None = None, u0: Inputs | None = None) -> Equilibrium:
    """Static equilibrium of ``system`` under inputs ``u`` (and its dead loads), base held.

    The load goes from ``u0`` (default: no load) to ``u`` in ``load_steps`` equal increments; an
    increment whose Newton iteration fails is halved (restarting from the last converged state),
    at most ``max_bisections`` times in a row, so large bends converge without the caller tuning
    ``load_steps``.  A continuation from a known equilibrium passes its ``q0``, ``lam0`` and
    ``u0``."""
    held = held_base_system(system)
    q = held.initial_positions() if q0 is None else np.array(q0, dtype=float)
    lam = np.zeros(held.n_c) if lam0 is None else np.array(lam0, dtype=float)
    start = Inputs(np.zeros_like(u.tensions), np.zeros(3), np.zeros(3), 0.0) if u0 is None else u0
    total = 0
    done, increment, halvings = 0.0, 1.0 / load_steps, 0
    while done < 1.0:
        s = min(1.0, done + increment)
        us = Inputs(*(a + s * (b - a) for a, b in ((start.tensions, u.tensions), (start.base_force, u.base_force),
                                                   (start.base_torque, u.base_torque),
                                                   (start.load_scale, u.load_scale))))
        converged, q_new, lam_new, iterations, last = _newton(held, q, lam, us, tolerance, max_iterations)
        total += iterations
        if converged:
            q, lam, done, halvings = q_new, lam_new, s, 0
            continue
        halvings += 1
        if halvings > max_bisections:
            raise EquilibriumError(f"no static convergence at load factor {s:.4g} (last correction {last:.2e}) "
                                   f"after halving the load increment {max_bisections} times")
        increment *= 0.5
    fixed = next(g for g in held.constraint_groups if g.name == "base fixed")
    lam_base = lam[fixed.rows[0]]
    # Φ = [r0, a0] - ref: the holder's generalized force on the base is -Φ_qᵀ λ = -λ; a
    # generalized force Q_a on the quaternion is the body torque τ = 1/2 G(a0) Q_a.
    return Equilibrium(q=q, lam=lam, base_reaction_force=-lam_base[:3],
                       base_reaction_torque=-0.5 * G_matrix(q[3:7]) @ lam_base[3:7], iterations=total,
                       held_system=held)


def _newton(held: CMSRSystem, q: np.ndarray, lam: np.ndarray, u: Inputs, tolerance: float, max_iterations: int
            ) -> tuple[bool, np.ndarray, np.ndarray, int, float]:
    """Newton on ``r(q, 0, 0, u) + Φ_qᵀ λ = 0, Φ(q) = 0`` from ``(q, λ)``: (converged, q, λ,
    iterations, last max |Δq|)."""
    zero = np.zeros(held.n_q)
    last = np.inf
    for k in range(1, max_iterations + 1):
        Pq = held.constraint_jacobian(q)
        res = np.concatenate([held.residual(q, zero, zero, u) + Pq.T @ lam, held.constraint(q)])
        _, _, K = held.iteration_matrices(q, zero, zero, lam, u)
        try:
            sol = spla.splu(sp.bmat([[K, Pq.T], [Pq, None]], format="csc")).solve(-res)
        except RuntimeError:  # exactly singular tangent
            return False, q, lam, k, last
        if not np.all(np.isfinite(sol)):
            return False, q, lam, k, last
        dq = sol[:held.n_q]
        q, lam = q + dq, lam + sol[held.n_q:]
        last = float(np.max(np.abs(dq)))
        if last < tolerance:
            return True, q, lam, k, last
    return False, q, lam, max_iterations, last
