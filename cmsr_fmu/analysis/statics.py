"""Inverse statics: the cable tensions whose static equilibrium puts arm tips at target
positions (model.md §12.1).

The base is held at its initial pose, as ``cmsr linearize`` holds it, and targets are tip
positions in the base frame.  With more cables than target coordinates (8 cables, 3 coordinates
per arm in the paper case) the tensions are not unique; the solution is chosen by

    minimize   Σ (T_c - T_min)²   over the cables of the targeted arms
    subject to p_i(T) = p_i*      for every targeted arm i (the static tip position),
               T_min <= T_c <= T_max,

the least squares of the tensions above a pretension floor ``T_min`` (untargeted arms stay at
``T_min``).  It is solved by sequential quadratic programming with the exact tip sensitivity
``S = dp/dT`` of the equilibrium (implicit-function theorem on ``F(q, λ; T) = 0``:
``[K_t Φ_qᵀ; Φ_q 0] [dq; dλ] = -∂F/∂T dT``, with ``∂F/∂T_c`` the residual of a unit tension,
since the residual is linear in the tensions).  Each iteration solves the quadratic program
linearized at the current equilibrium (:func:`min_norm_in_box`), limits the predicted tip move
to ``max_tip_step`` (load stepping from the straight pose for large targets) and continues the
equilibrium from the last one (``solve_equilibrium`` with ``q0``, ``u0``).

A target that the linearized program cannot meet within the bounds gets the bounded
least-squares step instead (the nearest tip motion the bounds allow); when that no longer
brings the tip closer, the target is out of reach and :class:`UnreachableTarget` names the arm,
the distance left, the nearest tip position reached and the bound that stops it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as sopt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..rotations import rotation_matrix
from ..system import CMSRSystem, Inputs
from ..threads import single_threaded
from ..variables import input_variables
from .equilibrium import Equilibrium, EquilibriumError, held_base_system, solve_equilibrium

__all__ = ["StaticsResult", "UnreachableTarget", "inverse_statics", "min_norm_in_box", "tip_sensitivity"]

TIP_TOLERANCE = 1e-9  # m: a target is met when every targeted tip is this close (far below any rig's sensor)


class UnreachableTarget(EquilibriumError):
    """No tensions within the bounds put the tip there: ``arm`` (1-based), ``distance`` left (m),
    ``nearest`` tip position reached (base frame), ``tensions`` there and the ``reason``."""

    def __init__(self, message: str, *, arm: int, distance: float, nearest: np.ndarray, tensions: np.ndarray,
                 reason: str):
        super().__init__(message)
        self.arm, self.distance, self.nearest, self.tensions, self.reason = arm, distance, nearest, tensions, reason


@dataclass
class StaticsResult:
    """Tensions ``(n_arms, cables_per_arm)`` [N], reached tip positions ``(n_arms, 3)`` (base frame,
    every arm), the targets ``{arm index (0-based): (3,)}``, the equilibrium (base held) and the
    iteration record."""

    tensions: np.ndarray
    tips: np.ndarray
    targets: dict[int, np.ndarray]
    equilibrium: Equilibrium = field(repr=False)
    iterations: int
    min_tension: float
    max_tension: float

    def error(self, arm: int) -> float:
        """Distance (m) of arm ``arm``'s tip (0-based) from its target."""
        return float(np.linalg.norm(self.tips[arm] - self.targets[arm]))

    @property
    def max_error(self) -> float:
        return max((self.error(a) for a in self.targets), default=0.0)

    def tension_table(self) -> dict[str, float]:
        """``{"arm[i].cable[j].tension": T}`` under the FMU's input names."""
        names = [v.name for v in input_variables(self.equilibrium.held_system.cfg) if v.source == "tensions"]
        return dict(zip(names, self.tensions.ravel().tolist(), strict=True))

    def as_dict(self) -> dict:
        return {"tensions": self.tension_table(),
                "tips": {f"arm[{a + 1}]": self.tips[a].tolist() for a in range(len(self.tips))},
                "targets": {f"arm[{a + 1}]": t.tolist() for a, t in sorted(self.targets.items())},
                "errors_m": {f"arm[{a + 1}]": self.error(a) for a in sorted(self.targets)},
                "min_tension_n": self.min_tension, "max_tension_n": self.max_tension,
                "iterations": self.iterations}


# ------------------------------------------------------------------------------------------------
def min_norm_in_box(J: np.ndarray, b: np.ndarray, upper: np.ndarray, *, tolerance: float = 1e-12,
                    max_iterations: int = 200) -> np.ndarray | None:
    """``argmin ½|x|²`` subject to ``J x = b``, ``0 <= x <= upper``, or None if no such ``x`` exists.

    Feasibility first (bounded least squares, ``scipy.optimize.lsq_linear``); then the concave
    dual ``θ(μ) = b·μ + Σ_i min_{0<=x_i<=u_i} (½ x_i² - (Jᵀμ)_i x_i)`` is maximized by
    semismooth Newton with backtracking: ``x(μ) = clip(Jᵀ μ, 0, u)``, ``∇θ = b - J x(μ)``, the
    Newton matrix ``J_F J_Fᵀ`` over the cables strictly inside their bounds."""
    J, b, upper = (np.asarray(a, dtype=float) for a in (J, b, upper))
    scale = 1.0 + float(np.linalg.norm(b))
    fit = sopt.lsq_linear(J, b, bounds=(np.zeros_like(upper), upper), method="bvls", tol=1e-14)
    if np.linalg.norm(J @ fit.x - b) > 1e3 * tolerance * scale:
        return None

    def dual(mu):
        s = J.T @ mu
        x = np.clip(s, 0.0, upper)
        return b @ mu + np.sum(0.5 * x * x - s * x), x, s

    mu = np.linalg.lstsq(J @ J.T, b, rcond=None)[0]
    value, x, s = dual(mu)
    for _ in range(max_iterations):
        gradient = b - J @ x
        if np.linalg.norm(gradient) <= tolerance * scale:
            return x
        free = (s > 0.0) & (s < upper)
        H = J[:, free] @ J[:, free].T
        direction = np.linalg.lstsq(H, gradient, rcond=None)[0] if free.any() else gradient
        if gradient @ direction <= 0.0:  # a singular Newton matrix: fall back to the gradient
            direction = gradient
        t = 1.0
        while True:
            trial = dual(mu + t * direction)
            if trial[0] >= value + 1e-4 * t * (gradient @ direction) or t < 1e-12:
                break
            t *= 0.5
        mu = mu + t * direction
        value, x, s = trial
    # the feasible point of the least-squares fit, if the dual iteration stalls (degenerate boxes)
    return x if np.linalg.norm(J @ x - b) <= 1e3 * tolerance * scale else fit.x


# ------------------------------------------------------------------------------------------------
def base_frame_tips(held: CMSRSystem, q: np.ndarray) -> np.ndarray:
    """``(n_arms, 3)``: tip positions in the frame of the (held) base."""
    R = rotation_matrix(q[3:7])
    return np.array([R.T @ (q[held.tip_dofs(a)[:3]] - q[:3]) for a in range(held.n_arms)])


def tip_sensitivity(held: CMSRSystem, eq: Equilibrium, u: Inputs) -> np.ndarray:
    """``(n_arms, 3, n_arms * cables_per_arm)``: derivative of every base-frame tip position with
    respect to every cable tension at the equilibrium ``eq`` of the held system (implicit-function
    theorem; exact up to the linear solve)."""
    zero = np.zeros(held.n_q)
    q, lam = eq.q, eq.lam
    Pq = held.constraint_jacobian(q)
    _, _, K = held.iteration_matrices(q, zero, zero, lam, u)
    kkt = spla.splu(sp.bmat([[K, Pq.T], [Pq, None]], format="csc"))
    r0 = held.residual(q, zero, zero, held.make_inputs())
    n_cables = u.tensions.size
    dF = np.zeros((held.n_q + held.n_c, n_cables))
    for c in range(n_cables):
        unit = np.zeros(n_cables)
        unit[c] = 1.0
        dF[:held.n_q, c] = held.residual(q, zero, zero, held.make_inputs(unit.reshape(u.tensions.shape))) - r0
    dq = -kkt.solve(dF)[:held.n_q]
    R = rotation_matrix(q[3:7])
    return np.array([R.T @ dq[held.tip_dofs(a)[:3]] for a in range(held.n_arms)])


# ------------------------------------------------------------------------------------------------
def _targets(system: CMSRSystem, targets: Mapping[int, object]) -> dict[int, np.ndarray]:
    out = {}
    for arm, position in targets.items():
        if not 0 <= int(arm) < system.n_arms:
            raise ValueError(f"tip target for arm {int(arm) + 1}: the model has {system.n_arms} arm(s)")
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"tip target for arm {int(arm) + 1}: expected three finite coordinates, got {position!r}")
        out[int(arm)] = p
    if not out:
        raise ValueError("inverse statics needs at least one tip target")
    if system.cables is None:
        raise ValueError("the model has no cables: its tips cannot be moved by tension")
    return out


@single_threaded
def inverse_statics(system: CMSRSystem, targets: Mapping[int, object], *, min_tension: float = 0.0,
                    max_tension: float = 100.0, tolerance: float = TIP_TOLERANCE, max_tip_step: float | None = None,
                    max_iterations: int = 200) -> StaticsResult:
    """The tensions of least squares above ``min_tension`` that hold each targeted arm's tip at its
    target (``targets``: ``{arm index (0-based): (x, y, z)}``, base frame), every tension within
    ``[min_tension, max_tension]`` N; see the module docstring.  ``max_tip_step`` (m, default a
    tenth of an arm's length) limits the tip motion one iteration predicts.  Raises
    :class:`UnreachableTarget` when a target cannot be met within the bounds."""
    if not (np.isfinite(min_tension) and np.isfinite(max_tension) and 0.0 <= min_tension < max_tension):
        raise ValueError(f"tension bounds [{min_tension}, {max_tension}] N: need 0 <= min_tension < max_tension "
                         "(a cable cannot push)")
    held = held_base_system(system)
    wanted = _targets(held, targets)
    cfg = held.cfg
    arm_length = cfg.arm.modules * cfg.arm.module_length
    step_limit = 0.1 * arm_length if max_tip_step is None else float(max_tip_step)
    shape = (held.n_arms, cfg.cables_per_arm)
    arms = sorted(wanted)
    columns = np.concatenate([a * shape[1] + np.arange(shape[1]) for a in arms])  # the targeted arms' cables
    goal = np.concatenate([wanted[a] for a in arms])

    tensions = np.full(shape, float(min_tension))
    u = held.make_inputs(tensions)
    eq = solve_equilibrium(held, u, load_steps=4)
    upper = np.full(columns.size, max_tension - min_tension)
    best, stalled = None, 0
    for iteration in range(1, max_iterations + 1):
        tips = base_frame_tips(held, eq.q)
        error = goal - tips[arms].ravel()
        distance = float(np.linalg.norm(error.reshape(-1, 3), axis=1).max())
        S = tip_sensitivity(held, eq, u)[arms].reshape(-1, shape[0] * shape[1])[:, columns]
        if not np.all(np.isfinite(S)):
            raise EquilibriumError(f"the equilibrium at tensions {tensions.round(4).tolist()} N has a singular "
                                   "tangent (the tips' sensitivity to the tensions is not finite): the arm is at a "
                                   "stability limit there")
        x = tensions.ravel()[columns] - min_tension
        if best is None or distance < (1.0 - 1e-6) * best[0]:
            best, stalled = (distance, tips, tensions.copy(), S, error, x), 0
        # the program about the current tensions: minimize |x_new|² with S (x_new - x) = error
        x_new = min_norm_in_box(S, error + S @ x, upper)
        feasible = x_new is not None
        if not feasible:
            x_new = _nearest(S, error, x, np.zeros_like(upper), upper)
        step = x_new - x
        if feasible and distance < tolerance and np.abs(step).max() < 1e-6 * (1.0 + max_tension):
            return StaticsResult(tensions=tensions, tips=tips, targets=wanted, equilibrium=eq, iterations=iteration,
                                 min_tension=min_tension, max_tension=max_tension)
        if not feasible:
            stalled += 1
            if stalled > 8 or np.abs(step).max() < 1e-9 * (1.0 + max_tension):
                _unreachable(arms, wanted, best, min_tension, max_tension)
        predicted = np.linalg.norm((S @ step).reshape(-1, 3), axis=1).max()
        if predicted > step_limit:
            step *= step_limit / predicted
        new = tensions.copy().ravel()
        new[columns] = min_tension + np.clip(x + step, 0.0, max_tension - min_tension)
        new = new.reshape(shape)
        u_new = held.make_inputs(new)
        eq = solve_equilibrium(held, u_new, q0=eq.q, lam0=eq.lam, u0=u)
        tensions, u = new, u_new
    raise EquilibriumError(f"inverse statics did not converge in {max_iterations} iterations "
                           f"(tip error {best[0]:.3e} m)")


def _nearest(S, error, x, lower, upper) -> np.ndarray:
    """The bounded least-squares program ``min |S (x_new - x) - error|`` over ``lower <= x_new <=
    upper`` (with a little Tikhonov toward ``x``: a unique step)."""
    ridge = 1e-9 * np.linalg.norm(S)
    return sopt.lsq_linear(np.vstack([S, ridge * np.eye(x.size)]), np.concatenate([error + S @ x, ridge * x]),
                           bounds=(lower, upper), method="bvls").x


def _unreachable(arms, wanted, best, min_tension, max_tension):
    """Raise :class:`UnreachableTarget` at the nearest pose found; which bound stops the tip is
    read off the linearized program there, each bound relaxed in turn."""
    _, tips, tensions, S, error, x = best
    errors = {a: float(np.linalg.norm(tips[a] - wanted[a])) for a in arms}
    arm = max(errors, key=errors.get)
    span = max_tension - min_tension
    zero, top, free = np.zeros(x.size), np.full(x.size, span), np.full(x.size, np.inf)

    def left(lower, upper):
        return float(np.linalg.norm(S @ (_nearest(S, error, x, lower, upper) - x) - error))

    bounded, above, below = left(zero, top), left(zero, free), left(-free, top)
    if min(above, below) >= 0.5 * bounded:
        reason = "it is outside the arm's workspace"
    elif above <= below:
        reason = f"it needs more than the maximum tension {max_tension:g} N"
    else:
        reason = (f"it needs a tension below the floor {min_tension:g} N" if min_tension > 0 else
                  "it needs a negative tension (a cable would have to push)")
    own = tensions[arm]
    raise UnreachableTarget(
        f"arm {arm + 1}: target {_fmt(wanted[arm])} m (base frame) is out of reach: {reason}; "
        f"{errors[arm]:.4g} m left, nearest tip position reached {_fmt(tips[arm])} m with tensions "
        f"[{', '.join(f'{t:.3g}' for t in own)}] N",
        arm=arm + 1, distance=errors[arm], nearest=tips[arm], tensions=tensions, reason=reason)


def _fmt(v) -> str:
    return "(" + ", ".join(f"{c:.4f}" for c in v) + ")"
