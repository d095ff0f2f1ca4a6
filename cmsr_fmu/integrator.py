"""Generalized-α for index-3 constrained mechanical systems (model.md §10).

Arnold & Brüls (2007), Multibody System Dynamics 18:185-202, in the form of their
Algorithm 1, with the Newton system scaled as in Bottasso, Bauchau & Cardona (2007):
the dynamic rows are multiplied by ``β h²`` and the unknown multiplier step is
``β h² Δλ``, which makes the iteration matrix independent of ``h`` as ``h -> 0``.

The integrator works on any *system* object providing

- ``n_q``, ``n_c``: numbers of coordinates and constraints,
- ``residual(q, v, dv, u) -> (n_q,)``: ``M(q) dv - Q(q, v, u)`` (inertia minus applied forces),
- ``constraint(q) -> (n_c,)``, ``constraint_jacobian(q) -> sparse (n_c, n_q)`` and
  ``constraint_terms(q) -> (Φ, Φ_q)`` with ``Φ_q`` any operator supporting ``@`` and ``.T @``,
- ``iteration_matrices(q, v, dv, lam, u) -> (M, C_t, K_t)``: sparse ``∂r/∂dv``, ``∂r/∂v`` and
  ``∂(r + Φ_qᵀ λ)/∂q`` (the constraint Hessian weighted by ``λ`` included),
- optionally ``iteration_blocks(q, v, dv, lam, u)`` and ``assemble(blocks, shape)``: the same
  matrices and ``Φ_q``, ``Z`` as local blocks, and their sparse assembly (faster Newton matrices),
- ``constraint_velocity_jacobian(q, v) -> sparse (n_c, n_q)``: ``Z = ∂(Φ_q v)/∂q``,
- optionally ``packed_model(u)``: the whole system for the compiled Newton iteration
  (cmsr_fmu/compiled/iteration.py), or None; without it the numpy iteration runs (the reference).

Index-3 generalized-α with ``ρ∞ = 1`` (``α_m = α_f = 1/2``, the trapezoidal rule) is only
weakly stable: on a plain pendulum its multipliers and accelerations grow without bound after
~10³ steps.  This integrator therefore uses the stabilized index-2 (Gear-Gupta-Leimkuhler)
form of Arnold, Brüls & Cardona (2015), Numer. Math. 129:149-179: position *and* velocity
constraints are imposed, with a second multiplier ``μ`` entering only the position update

    q+ = q + h v + h² (1/2 - β) a + h² β a+ + Φ_q(q+)ᵀ μ+,   Φ(q+) = 0,   Φ_q(q+) v+ = 0,

which is second order in all variables and stable for every ``ρ∞ ∈ [0, 1]``.  Newton solves
for ``[Δq, β h² Δλ, Δμ]`` with ``Δv = γ' (Δq - Φ_qᵀ Δμ + r1)`` eliminated (the curvature term
``∂(Φ_qᵀ μ)/∂q`` is left out of the matrix: ``μ`` is O(h³) and the iteration stays exact at its
fixed point).  The matrix is assembled with ``w = Φ_qᵀ Δμ`` as a fourth, auxiliary unknown, so that
it is a sum of the local blocks of the kernels, and factorized with ``w`` eliminated again
(:class:`Elimination`: the products ``(γ' C + β' M) Φ_qᵀ`` and ``Φ_q Φ_qᵀ`` from a plan made
once per sparsity pattern), which leaves fewer unknowns and factor entries for the triangular
solves of every iteration.  A kept matrix is transported to the iterate by the bodies' rotations
(:func:`transported`): the equations are frame indifferent, so that is the matrix a rigid rotation
of the whole system would give.

``u`` is the system's input record, held constant over a step.  A step is a pure function of
the previous :class:`GAState`: on failure it raises :class:`NewtonDivergence` and the caller
still holds the untouched old state, so it can retry with a smaller step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import compiled
from .rotations import left_product_matrix, quat_conj, quat_mul, rotation_matrix


class NewtonDivergence(RuntimeError):
    """Newton's method failed in a step; the state before the step is unchanged."""

    def __init__(self, time: float, iteration: int, residual: float, reason: str):
        self.time = time
        self.iteration = iteration
        self.residual = residual
        self.reason = reason
        super().__init__(f"Newton failed in the step to t = {time:.9g} s at iteration {iteration}: "
                         f"{reason} (correction norm {residual:.3e})")


@dataclass(frozen=True)
class GAState:
    """Everything the next step needs: time, positions, velocities, true accelerations,
    acceleration-like vector ``a`` and multipliers ``lam`` (treat arrays as immutable)."""

    t: float
    q: np.ndarray
    v: np.ndarray
    dv: np.ndarray
    a: np.ndarray
    lam: np.ndarray
    # (3, 6) momentum record [p, p_a, F] of the projection (None: no projection): the momentum
    # the step must end with, its acceleration-like variable and the external rate at t
    momentum: np.ndarray | None = None


@dataclass(frozen=True)
class StepInfo:
    """Diagnostics of the last step (immutable: a checkpoint holds it by reference)."""

    iterations: int = 0
    correction: float = 0.0
    constraint_residual: float = 0.0
    refactorizations: int = 0
    # the re-form rule's record of the kept Newton matrix (GeneralizedAlpha): the iterations of the
    # first step it served from the step's predictor (0 while unknown: a matrix re-formed within a
    # step starts closer to the solution, its next step sets it), and the steps it has served (this
    # one included) with their iterations
    matrix_first: int = 0
    matrix_steps: int = 0
    matrix_iterations: int = 0


@dataclass(frozen=True)
class GAParameters:
    """Coefficients of the method for a given ``rho_inf`` (model.md §10)."""

    rho_inf: float
    alpha_m: float = field(init=False)
    alpha_f: float = field(init=False)
    gamma: float = field(init=False)
    beta: float = field(init=False)

    def __post_init__(self):
        r = self.rho_inf
        am = (2.0 * r - 1.0) / (r + 1.0)
        af = r / (r + 1.0)
        g = 0.5 + af - am
        object.__setattr__(self, "alpha_m", am)
        object.__setattr__(self, "alpha_f", af)
        object.__setattr__(self, "gamma", g)
        object.__setattr__(self, "beta", 0.25 * (g + 0.5) ** 2)


class GeneralizedAlpha:
    """Generalized-α with modified Newton: the factorized iteration matrix is kept across
    iterations and steps and re-formed (at the current iterate) when the step size changes,
    when an iteration contracts by less than ``contraction_limit``, after a step that needed more
    iterations than the matrix has cost per step so far (its formation counted as
    ``refresh_cost`` iterations) and more than ``refresh_noise`` over its first step, and after a
    step that needed more than ``refresh_margin`` iterations more than the matrix's first step
    (more than ``refresh_after`` while that is not known); the record is
    ``StepInfo.matrix_first``, ``matrix_steps``, ``matrix_iterations``.  A step that fails is
    retried once with full Newton.
    The matrix is always a deterministic function of the recorded point ``jacobian_point``, so a
    restored state continues bitwise identically."""

    # A new matrix (complex-step tangents, assembly, sparse LU) costs as much as 50-56 compiled
    # iterations on the paper case, under 50 N and on the shared beam (measured, docs/solver.md).
    # The kept matrix (transported by the bodies' rotations, _solve) is re-formed before a step
    # when the last step needed more iterations than the matrix's average per step so far, its
    # formation counted as refresh_cost: while a matrix's cost per step grows with its age,
    # re-forming once a step costs more than that average keeps the average lowest (the
    # replacement rule of renewal theory), whatever a fresh matrix needs on the model (4-5
    # iterations on the paper case, 6-7 under 50 N, 9 on a beam at ρ∞ = 1).  A step counts as a
    # sign of age only with more than refresh_noise iterations over the matrix's first step: the
    # counts also vary by one without ageing (at rest 1-2 per step, where the average alone
    # re-formed 8x as often).
    refresh_cost = 55
    refresh_noise = 1
    # Guards: within a step when an iteration contracts by less than contraction_limit; before a
    # step after one that needed refresh_margin iterations more than the matrix's first step, or
    # refresh_after while that is not known (a matrix re-formed within a hard step starts near that
    # step's solution: its next step sets it).  In hard dynamics (the sudden pull of
    # tests/test_reliability_long.py) a matrix kept by the average alone aged into failing steps.
    contraction_limit = 0.5
    refresh_margin = 8
    refresh_after = 10
    # the constraints (unit quaternion norms, clamps in m) must also hold to this at the last
    # iterate: the position tolerance alone left norm errors of a few 1e-10 under modified Newton
    constraint_tolerance = 1e-10

    def __init__(self, system: Any, *, rho_inf: float, tolerance: float, max_iterations: int):
        self.system = system
        self.par = GAParameters(rho_inf)
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        # coordinate groups of the stop rule (positions, rotations, strains, modal coordinates...)
        groups = getattr(system, "coordinate_groups", None)
        self._groups = [np.arange(system.n_q)] if groups is None else [np.asarray(g) for g in groups.values() if len(g)]
        self._group_of = np.full(system.n_q, -1, dtype=np.int64)  # the stop rule's group of each coordinate
        for k, g in enumerate(self._groups):
            self._group_of[g] = k
        self._kernels = compiled.iteration_kernels()  # None: the reference numpy iteration
        self._lu = None
        self._order: PivotOrder | None = None  # the pivot order kept for the next factorizations
        self._structure: tuple | None = None  # (a Newton matrix, its entries not zero by structure)
        self._elimination: Elimination | None = None  # the plan of the w elimination (_eliminated)
        self._reduced_structure: tuple = (None, None)  # (structure, that of the reduced matrix)
        self._shifts: dict = {}  # index arrays of the Newton matrix's blocks (_shifted)
        self._coordinates = np.arange(system.n_q)[:, None]  # one row per coordinate (the w rows)
        self._frames = _frames(system)  # what turns with which body when the kept matrix follows them (_solve)
        self.jacobian_point: tuple | None = None  # (q, v, dv, lam, h, u, pivot order) of the current matrix
        self.last_info = StepInfo()

    # ----- consistent initial conditions -----
    def initial_state(self, t0: float, q0: np.ndarray, v0: np.ndarray, u: Any) -> GAState:
        """Project ``v0`` onto ``Φ_q v = 0`` in the mass metric and solve the index-1
        acceleration problem for ``dv0`` and ``λ0`` (model.md §10)."""
        sys_ = self.system
        q0 = np.asarray(q0, dtype=float)
        zero = np.zeros_like(q0)
        M, _, _ = sys_.iteration_matrices(q0, zero, zero, np.zeros(sys_.n_c), u)
        Pq = sys_.constraint_jacobian(q0)
        try:
            kkt = spla.splu(sp.bmat([[M, Pq.T], [Pq, None]], format="csc"))
        except RuntimeError as exc:
            raise NewtonDivergence(float(t0), 0, float(np.nan),
                                   f"singular mass/constraint matrix at the initial state ({exc}): a node or "
                                   "body without mass or inertia, or a degenerate section") from None
        v = kkt.solve(np.concatenate([M @ v0, np.zeros(sys_.n_c)]))[: sys_.n_q]
        # M dv + Φ_qᵀ λ = -r(q, v, 0);  Φ_q dv = -(Φ_q v)_q v
        rhs = np.concatenate([-sys_.residual(q0, v, zero, u), -(sys_.constraint_velocity_jacobian(q0, v) @ v)])
        sol = kkt.solve(rhs)
        dv, lam = sol[: sys_.n_q], sol[sys_.n_q:]
        self._lu = None
        self._order = None
        self.jacobian_point = None
        momentum = None
        if self._conserves_momentum(q0):
            rate = sys_.external_momentum_rate(q0, u)
            momentum = np.array([sys_.momentum_vector(q0, v), rate, rate])
        return GAState(t=float(t0), q=q0.copy(), v=v, dv=dv, a=dv.copy(), lam=lam, momentum=momentum)

    # ----- inputs that jump -----
    def restart(self, state: GAState, u_old: Any, u_new: Any, h: float) -> GAState:
        """The state at the same ``t, q, v`` when the held inputs jump from ``u_old`` to ``u_new``
        before a step of ``h`` (docs/solver.md).

        Without it the ``α_f``-weighted old acceleration in the recurrences applies the new load
        a fraction of a step late: a first-order error in time for every change of a held input.
        The accelerations ``dv`` and ``a`` (and ``λ``) are shifted by the jump *as the step's own
        iteration matrix sees it*: ``S [Δq; β h² Δλ; Δμ] = [β h² ΔQ; 0; 0]``, ``Δdv = β' Δq``.  For
        the modes the step resolves (``β h² K << M``) that is the consistent jump ``M⁻¹ ΔQ`` on the
        constraint manifold; for the stiff ones it is the acceleration that takes them to their
        static response within the step, not the huge consistent value that the scheme would turn
        into a spurious overshoot."""
        p, sys_ = self.par, self.system
        load_jump = sys_.residual(state.q, state.v, state.dv, u_old) - sys_.residual(state.q, state.v, state.dv, u_new)
        if not np.any(load_jump):
            return state
        if not self._matrix_for_step(h):
            self._factorize(state.q, state.v, state.dv, state.lam, h, u_new)  # a new matrix: a new record
            self.last_info = replace(self.last_info, matrix_first=0, matrix_steps=0, matrix_iterations=0)
        bh2 = p.beta * h * h
        sol = self._solve(np.concatenate([bh2 * load_jump, np.zeros(2 * sys_.n_c)]), state.q)
        jump = (1.0 - p.alpha_m) / ((1.0 - p.alpha_f) * bh2) * sol[: sys_.n_q]
        momentum = state.momentum
        if momentum is not None:  # the momentum's recurrences restart from the new external rate
            rate = sys_.external_momentum_rate(state.q, u_new)
            momentum = np.array([momentum[0], rate, rate])
        return GAState(t=state.t, q=state.q, v=state.v, dv=state.dv + jump, a=state.a + jump,
                       lam=state.lam + sol[sys_.n_q:sys_.n_q + sys_.n_c] / bh2, momentum=momentum)

    # ----- momentum projection -----
    def _conserves_momentum(self, q) -> bool:
        return hasattr(self.system, "rigid_velocity_basis") and self.system.rigid_velocity_basis(q) is not None

    def _project_momentum(self, state: GAState, q, v, u, h) -> tuple[np.ndarray, np.ndarray | None]:
        """The velocity with exactly the momentum the external loads give (docs/solver.md).

        Target: the momentum ``p`` integrated by the same generalized-α recurrences as the
        coordinates, driven by the external rate ``F`` (base force and its moment, base torque):
        ``(1-α_m) p_a+ + α_m p_a = (1-α_f) F+ + α_f F``, ``p+ = p + h (1-γ) p_a + h γ p_a+``
        (no input: ``p+ = p``).  Correction: the smallest change of ``v`` in the mass metric
        with that momentum and the velocity constraints kept.  Since ``momentum = Rᵀ M v`` for
        the rigid-motion fields ``R``, which satisfy every velocity constraint, it is
        ``Δv = R Λ⁻¹ (p+ - Rᵀ M v)`` with the locked inertia ``Λ = Rᵀ M R`` (6x6)."""
        sys_, par = self.system, self.par
        if state.momentum is None:
            return v, None
        rate1 = sys_.external_momentum_rate(q, u)
        compiled_step = getattr(sys_, "momentum_step", None)
        projected = None if compiled_step is None else compiled_step(q, v, state.momentum, rate1,
                                                                     (par.alpha_m, par.alpha_f, par.gamma, h))
        if projected is not None:
            return projected
        p, p_a, rate = state.momentum
        p_a1 = ((1.0 - par.alpha_f) * rate1 + par.alpha_f * rate - par.alpha_m * p_a) / (1.0 - par.alpha_m)
        p1 = p + h * ((1.0 - par.gamma) * p_a + par.gamma * p_a1)
        basis = sys_.rigid_velocity_basis(q)
        moments = sys_.momentum_vector(q, np.vstack([basis.T, v]))  # of the six fields and of v, one call
        return v + basis @ np.linalg.solve(moments[:6].T, p1 - moments[6]), np.array([p1, p_a1, rate1])

    # ----- iteration matrix -----
    def _factorize(self, q, v, dv, lam, h, u, order: PivotOrder | None = None) -> None:
        """Scaled Newton matrix of the stabilized index-2 (GGL) form, unknowns
        ``[Δq, β h² Δλ, Δμ, w]``; rows: dynamics x β h², position constraints, velocity
        constraints / γ', ``w = Φ_qᵀ Δμ`` (see the module docstring), with ``w`` eliminated
        (:meth:`_eliminated`) factorized in ``order`` or else the kept pivot order
        (:class:`SparseLU`).  The order used is part of the recorded
        point, so that a restored state factorizes the same matrix the same way."""
        p = self.par
        coefficients = ((1.0 - p.alpha_m) / (1.0 - p.alpha_f), p.gamma * h, p.beta * h * h, p.gamma / (p.beta * h))
        S, damping_mass = self._newton_matrix(q, v, dv, lam, u, coefficients)
        S, structure = self._eliminated(S, self._structure_of(S, coefficients))
        try:
            self._lu = SparseLU(S, self._kernels, self._order if order is None else order, structure)
        except RuntimeError as exc:  # scipy: "Factor is exactly singular"
            self._lu = self._order = None
            raise NewtonDivergence(float(np.nan), 0, float(np.nan), f"singular iteration matrix ({exc})") from None
        self._order = self._lu.order
        self._damping_mass = damping_mass.tocsr()
        self.jacobian_point = (q.copy(), v.copy(), dv.copy(), lam.copy(), float(h), u, self._order)

    def _eliminated(self, S: sp.csc_matrix, structure: np.ndarray | None) -> tuple[sp.csc_matrix, np.ndarray | None]:
        """The Newton matrix over ``[Δq, β h² Δλ, Δμ]`` (:class:`Elimination`, planned once per
        pattern) and its structure (the same array while ``S``'s structure is the same)."""
        if self._elimination is None or not _same_pattern(self._elimination.pattern, S):
            self._elimination = Elimination(S, self.system.n_q + 2 * self.system.n_c)
            self._reduced_structure = (None, None)
        if structure is not None and structure is not self._reduced_structure[0]:
            self._reduced_structure = (structure, self._elimination.reduced_structure(structure))
        return self._elimination.reduced(S), None if structure is None else self._reduced_structure[1]

    def _newton_matrix(self, q, v, dv, lam, u, coefficients) -> tuple[sp.csc_matrix, sp.spmatrix]:
        sys_ = self.system
        if hasattr(sys_, "iteration_blocks"):
            return self._newton_matrix_from_blocks(sys_.iteration_blocks(q, v, dv, lam, u), *coefficients)
        S, damping_mass = _newton_matrix(*sys_.iteration_matrices(q, v, dv, lam, u), sys_.constraint_jacobian(q),
                                         sys_.constraint_velocity_jacobian(q, v), *coefficients)
        return S.tocsc(), damping_mass

    def _structure_of(self, S: sp.csc_matrix, coefficients) -> np.ndarray | None:
        """The stored entries of the Newton matrix that are not zero by structure (:class:`SparseLU`):
        those nonzero at the system's ``generic_point()`` (a random state, rates and inputs), found
        once per pattern, so that the factors are a function of the matrix alone; None (all entries)
        on the reference path or without a generic point."""
        generic = getattr(self.system, "generic_point", None)
        if self._kernels is None or generic is None:
            return None
        if self._structure is None or not _same_pattern(self._structure[0], S):
            probe, _ = self._newton_matrix(*generic(), coefficients)
            if not _same_pattern(probe, S):  # another block structure: no shared pattern
                return None
            self._structure = (S, probe.data != 0.0)
        stray = np.flatnonzero((S.data != 0.0) & ~self._structure[1])
        if stray.size:
            # mathematically zero entries that round-off makes nonzero (1e-40 seen) are left out of the
            # factors; a real one (not expected at a generic point) joins the structure, in a new order
            real = stray[np.abs(S.data[stray]) > 1e-12 * _column_max(S, stray)]
            if real.size:
                self._structure = (S, self._structure[1].copy())
                self._structure[1][real] = True
                self._order = None
        return self._structure[1]

    def _newton_matrix_from_blocks(self, blocks, c_m, gamma_h, beta_h2, gamma_p):
        """:func:`_newton_matrix` assembled from the system's local blocks in one pass (the system
        keeps the sparsity pattern of a block structure, so no sparse-matrix algebra is left)."""
        sys_ = self.system
        n_q, n_c = sys_.n_q, sys_.n_c
        lam0, mu0, w0 = n_q, n_q + n_c, n_q + 2 * n_c  # first unknown of β h² Δλ, Δμ, w
        force, constraints = blocks
        out, damping = [], []
        for dofs, K_e, C_e, M_e in force:
            D_e = sum(c * x for c, x in ((c_m, M_e), (gamma_h, C_e)) if x is not None)
            out.append((dofs, dofs, beta_h2 * K_e + D_e))
            if M_e is not None or C_e is not None:
                damping.append((dofs, dofs, D_e))
                out.append((dofs, self._shifted(dofs, w0), -D_e))
        for rows, dofs, P_e, Z_e in constraints:
            PT = np.swapaxes(P_e, 1, 2)
            out += [(self._shifted(rows, lam0), dofs, P_e), (dofs, self._shifted(rows, lam0), PT),
                    (self._shifted(rows, mu0), dofs, P_e + Z_e / gamma_p),
                    (self._shifted(rows, mu0), self._shifted(dofs, w0), -P_e),
                    (self._shifted(dofs, w0), self._shifted(rows, mu0), -PT)]
        w = self._shifted(self._coordinates, w0)
        out.append((w, w, np.ones((n_q, 1, 1))))  # the w rows: w - Φ_qᵀ Δμ = 0
        n = w0 + n_q
        return sys_.assemble(out, (n, n), compressed="column"), sys_.assemble(damping, (n_q, n_q))

    def _shifted(self, index: np.ndarray, offset: int) -> np.ndarray:
        """``index + offset``, the same array object every time (the system keys its sparsity
        patterns by the index arrays)."""
        key = (id(index), offset)
        if key not in self._shifts:
            self._shifts[key] = (index, index + offset)  # the original kept alive: its id stays unique
        return self._shifts[key][1]

    def _matrix_for_step(self, h: float) -> bool:
        """A factorized matrix is held, formed for this step size (to 1e-6 relative)."""
        return self._lu is not None and abs(self.jacobian_point[4] - h) <= 1e-6 * abs(h)

    def _solve(self, b: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The Newton correction ``T S⁻¹ Tᵀ b`` of the kept matrix ``S`` transported to the iterate
        ``q`` (:func:`transported`; compiled/iteration.py ``transport``)."""
        rotations = body_rotations(self._frames[0], self.jacobian_point[0], q)
        return transported(self._frames, rotations, self._lu.solve(transported(self._frames, rotations, b, True)))

    def restore_jacobian(self, point: tuple | None) -> None:
        """Re-form the iteration matrix at a recorded point (state restore), in its pivot order."""
        self._lu = self._order = None
        self.jacobian_point = None
        if point is not None:
            self._factorize(*point)

    # ----- stop rule -----
    def _converged(self, dq: np.ndarray, q: np.ndarray) -> bool:
        """The last correction below ``tolerance`` relative to the coordinates' own size, group
        by group (docs/solver.md): in every coordinate group ``g``,
        ``max |Δq_g| <= tolerance · max(1, max |q_g|)`` (SI units)."""
        return all(np.abs(dq[g]).max() <= self.tolerance * max(1.0, np.abs(q[g]).max()) for g in self._groups)

    def _iteration(self, state: GAState, u, h):
        """The predictor and the algebra of the Newton iterations of the step from ``state``:
        compiled when the system packs into one model (cmsr_fmu/compiled/iteration.py), else the
        reference numpy form."""
        packed = getattr(self.system, "packed_model", None)
        model = packed(u) if packed is not None and self._kernels is not None else None
        if model is None:
            return _NumpyIteration(self, state, u, h)
        return _CompiledIteration(self, state, model, h)

    # ----- one step -----
    def step(self, state: GAState, h: float, u: Any, t_new: float | None = None) -> GAState:
        """Advance from ``state`` by ``h`` with inputs ``u``; returns the new state, stamped
        ``t_new`` when given (callers keep time as ``t0 + n h`` instead of accumulating)."""
        if not (h > 0 and np.isfinite(h)):
            raise ValueError(f"step size must be positive and finite, got {h!r}")
        t1 = state.t + h if t_new is None else float(t_new)
        # an iterate far off (a diverging step) can overflow or divide by zero in the kernels: the
        # non-finite correction is detected and reported, so numpy's warnings would only be noise
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            try:
                return self._step(state, h, u, t1)
            except NewtonDivergence:
                # the modified iteration may stall where Newton converges: retry once with full
                # Newton (the matrix re-formed at every iteration, in a new pivot order)
                self._lu = self._order = None
            try:
                return self._step(state, h, u, t1, full_newton=True)
            except NewtonDivergence as exc:
                self._lu = self._order = None
                if np.isnan(exc.time):  # raised while factorizing: stamp the step's time
                    raise NewtonDivergence(t1, exc.iteration, exc.residual, exc.reason) from None
                raise

    def _step(self, state: GAState, h: float, u: Any, t1: float, full_newton: bool = False) -> GAState:
        sys_ = self.system
        n_c = sys_.n_c
        # the predictor (Arnold & Brüls, Algorithm 1; μ = 0) with Φ, Φ_q and the accelerations there
        iteration = self._iteration(state, u, h)
        q, v = iteration.first_iterate  # q, v, λ, μ: the step's own arrays, which the iteration updates in place
        lam = state.lam.copy()
        mu = np.zeros(n_c)
        refactorizations = 0
        info = self.last_info
        fresh, steps, total = info.matrix_first, info.matrix_steps, info.matrix_iterations  # the kept matrix's record
        limit = fresh + self.refresh_margin if fresh else self.refresh_after
        aged = info.iterations > fresh + self.refresh_noise and info.iterations * steps > self.refresh_cost + total
        stale = not self._matrix_for_step(h) or info.iterations > limit or aged
        # the constraints are checked at the new iterate rather than by one more iteration: with a
        # stale matrix they are off by (Φ_q - Φ_q,stale) Δq
        policy = (self.constraint_tolerance, self.contraction_limit, full_newton)
        first, previous = 1, np.inf
        while True:
            if stale:
                self._factorize(q, v, iteration.dv, lam, h, u)
                refactorizations, fresh, steps, total = refactorizations + 1, 0, 0, 0
            # iterations in place until converged, failed, or the matrix must be re-formed
            status, iterations, norm, constraint_residual, previous = iteration.run(
                q, v, lam, mu, first, self.max_iterations, previous, policy)
            if status == compiled.CONVERGED:
                break
            if status == compiled.NON_FINITE:
                raise NewtonDivergence(t1, iterations, norm, "non-finite correction")
            if status == compiled.GROWING:
                raise NewtonDivergence(t1, iterations, norm, "correction growing")
            if status == compiled.EXHAUSTED:
                raise NewtonDivergence(t1, self.max_iterations, norm,
                                       f"no convergence to {self.tolerance:g} in {self.max_iterations} iterations")
            stale, first = True, iterations + 1  # REFACTOR
        a1, dv = iteration.a1, iteration.dv
        if not fresh and first == 1:  # the first step the matrix served from its predictor
            fresh = iterations
        self.last_info = StepInfo(iterations, norm, constraint_residual, refactorizations, fresh, steps + 1,
                                  total + iterations)
        v, momentum = self._project_momentum(state, q, v, u, h)
        return GAState(t=t1, q=q, v=v, dv=dv, a=a1, lam=lam, momentum=momentum)


class PivotOrder:
    """The row and column permutations ``Pr A Pc = L U`` of one SuperLU factorization, kept to
    factorize later matrices of the same pattern without a new ordering (compiled/sparse_lu.py):
    row ``i`` and column ``j`` of ``A`` become row ``perm_r[i]`` and column ``perm_c[j]`` of
    ``B = Pr A Pc`` (scipy's convention)."""

    def __init__(self, perm_r: np.ndarray, perm_c: np.ndarray):
        self.perm_r = np.ascontiguousarray(perm_r, dtype=np.int32)
        self.perm_c = np.ascontiguousarray(perm_c, dtype=np.int32)
        self._plan: tuple | None = None  # (A, structure), the columns of B, the factors' patterns

    def record(self) -> np.ndarray:
        """``[perm_r, perm_c]`` as a (2, n) int64 array (the state record)."""
        return np.array([self.perm_r, self.perm_c], dtype=np.int64)

    def factorize(self, matrix: sp.csc_matrix, structure: np.ndarray, kernels, threshold: float) -> tuple | None:
        """The factors of ``matrix`` over its stored entries ``structure`` (the others are zero) in
        this order, in ``iteration.lu_solve``'s argument order, or None when a pivot fails the
        threshold test (a new order is needed)."""
        b_indptr, b_rows, b_source, patterns = self._plan_for(matrix, structure, kernels)
        l_indptr, l_indices, u_indptr, u_indices = patterns
        l_data, u_data = np.empty(l_indices.size), np.empty(u_indices.size)
        failed = kernels.lu_numeric(b_indptr, b_rows, b_source, matrix.data, l_indptr, l_indices, u_indptr,
                                    u_indices, threshold, l_data, u_data, np.zeros(matrix.shape[0]))
        if failed >= 0:
            return None
        return l_data, l_indices, l_indptr, u_data, u_indices, u_indptr, self.perm_r, self.perm_c

    def _plan_for(self, matrix: sp.csc_matrix, structure: np.ndarray, kernels) -> tuple:
        """The columns of ``B`` (rows, sources in ``matrix.data``) over ``structure`` and the factors'
        patterns (:func:`compiled.sparse_lu.symbolic`), kept while pattern and structure hold."""
        indptr, indices = matrix.indptr, matrix.indices
        plan = self._plan
        if plan is not None and _same_pattern(plan[0], matrix) and (plan[1] is structure
                                                                   or np.array_equal(plan[1], structure)):
            return plan[2:]
        entries = np.flatnonzero(structure)
        b_column = self.perm_c[_column_of(indptr)[entries]]  # column perm_c[j] of B is column j of A
        b_source = entries[np.argsort(b_column, kind="stable")]
        b_indptr = np.concatenate([[0], np.cumsum(np.bincount(b_column, minlength=matrix.shape[1]))]).astype(np.int32)
        b_rows = self.perm_r[indices[b_source]]
        self._plan = (matrix, structure, b_indptr, b_rows, b_source, kernels.lu_symbolic(b_indptr, b_rows,
                                                                                         matrix.shape[0]))
        return self._plan[2:]


class Elimination:
    """The Newton matrix with its auxiliary unknowns ``w = Φ_qᵀ Δμ`` eliminated.

    The assembled matrix is ``S = [[A, B], [C, I]]`` over ``[x, w]``, ``x = [Δq, β h² Δλ, Δμ]``
    (:func:`_newton_matrix`): its ``w`` rows say ``w = -C x`` and have a zero right-hand side, so
    ``x`` solves ``(A - B C) x = b`` and ``w`` is never needed.  The reduced matrix has 42 % fewer
    factor entries on the paper case (12158 -> 7034, cantilever 4194 -> 2358), and the triangular
    solves of every Newton iteration shrink with them.  Assembling ``S`` from the kernels' local
    blocks and forming ``A - B C`` here keeps the assembly free of block products: this plan
    lists, once per sparsity pattern of ``S``, where every entry of ``A`` and every product
    ``B_ik C_kj`` lands in the reduced matrix (a structural product: its pattern never depends on
    the values), so a new matrix costs one gather and one weighted count."""

    def __init__(self, S: sp.csc_matrix, m: int):
        n = S.shape[0]
        # every stored entry's number + 1 (no zero, which slicing could drop), as a matrix of S's pattern
        at = sp.csc_matrix((np.arange(1.0, S.nnz + 1.0), S.indices, S.indptr), shape=S.shape)
        tail = at[m:, m:].tocoo()
        if (S.shape != (n, n) or tail.nnz != n - m or np.any(tail.row != tail.col)
                or np.any(S.data[tail.data.astype(np.intp) - 1] != 1.0)):
            raise ValueError("not a Newton matrix [[A, B], [C, I]]: its w block must be the identity")
        a, b, c = at[:m, :m].tocoo(), at[:m, m:].tocsc(), at[m:, :m].tocsr()
        pairs_row, pairs_col, pairs_b, pairs_c = [], [], [], []
        for k in range(n - m):  # B_ik C_kj over every k: column k of B times row k of C
            rows, b_entries = b.indices[b.indptr[k]:b.indptr[k + 1]], b.data[b.indptr[k]:b.indptr[k + 1]]
            cols, c_entries = c.indices[c.indptr[k]:c.indptr[k + 1]], c.data[c.indptr[k]:c.indptr[k + 1]]
            pairs_row.append(np.repeat(rows, cols.size))
            pairs_col.append(np.tile(cols, rows.size))
            pairs_b.append(np.repeat(b_entries, cols.size))
            pairs_c.append(np.tile(c_entries, rows.size))
        row, col = (np.concatenate(x).astype(np.int64) for x in (pairs_row, pairs_col))
        keys = np.concatenate([a.col.astype(np.int64) * m + a.row, col * m + row])  # column-major: CSC order
        pattern, position = np.unique(keys, return_inverse=True)
        self.m, self.pattern = m, S
        self._a_source, self._a_position = a.data.astype(np.intp) - 1, position[:a.nnz]
        self._b, self._c = (np.concatenate(x).astype(np.intp) - 1 for x in (pairs_b, pairs_c))
        self._pair_position = position[a.nnz:]
        self._indices = (pattern % m).astype(np.int32)
        self._indptr = np.searchsorted(pattern // m, np.arange(m + 1)).astype(np.int32)

    def reduced(self, S: sp.csc_matrix) -> sp.csc_matrix:
        """``A - B C`` (CSC, sorted) of a matrix with this plan's pattern."""
        size = self._indices.size
        data = np.zeros(size)
        data[self._a_position] = S.data[self._a_source]
        data -= np.bincount(self._pair_position, weights=S.data[self._b] * S.data[self._c], minlength=size)
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(self.m, self.m))

    def reduced_structure(self, structure: np.ndarray) -> np.ndarray:
        """The entries of the reduced matrix that are not zero by structure, from those of ``S``:
        an entry of ``A`` or a product of two such entries."""
        out = np.zeros(self._indices.size, dtype=bool)
        out[self._a_position] = structure[self._a_source]
        out[self._pair_position[structure[self._b] & structure[self._c]]] = True
        return out


def _same_pattern(a: sp.csc_matrix, b: sp.csc_matrix) -> bool:
    """Two CSC matrices store the same entries."""
    return all(x is y or np.array_equal(x, y) for x, y in ((a.indptr, b.indptr), (a.indices, b.indices)))


def _column_of(indptr: np.ndarray) -> np.ndarray:
    """The column of every stored entry of a CSC matrix."""
    return np.repeat(np.arange(indptr.size - 1), np.diff(indptr))


def _column_max(S: sp.csc_matrix, entries: np.ndarray) -> np.ndarray:
    """``max |S_ij|`` over the column of each of the stored ``entries`` (indices into ``S.data``; a
    handful: the round-off entries outside a structure)."""
    columns = np.searchsorted(S.indptr, entries, side="right") - 1
    return np.array([np.abs(S.data[S.indptr[c]:S.indptr[c + 1]]).max() for c in columns.tolist()])


class SparseLU:
    """The LU factorization of a sparse matrix (``Pr A Pc = L U``) and its solve.  On the reference
    path (``kernels`` None) SuperLU's own factorization and solves.  With the compiled iteration
    module as ``kernels``: the compiled factorization in a kept :class:`PivotOrder` (a new one from
    SuperLU when none is given or a pivot of the given one fails the threshold test) and the
    compiled triangular solves (compiled/iteration.py ``lu_solve``).

    ``structure`` (bool over the stored entries, default all) marks the entries that can be
    nonzero: the dense local blocks of the kernels store many entries that are zero for every
    state (a clamped base, a constraint's unused coordinates; on the cantilever half of them, which
    would triple the factors), and SuperLU orders and the factors cover only the marked ones: the
    others are taken as zero."""

    # threshold partial pivoting: a kept order is used while every multiplier |l_ij| <= 1 / 0.01 (the
    # usual u = 0.01 of sparse codes, e.g. HSL MA48; measured: the iteration counts equal those with
    # SuperLU's own factors, and a new order is needed every ~25 factorizations on the cantilever)
    pivot_threshold = 0.01
    # SuperLU's ordering for a new pivot order: minimum degree on the pattern of A + Aᵀ (the Newton
    # matrix is nearly structurally symmetric), diagonal pivots preferred at the same threshold;
    # measured: 28 % (paper case) and 35 % (cantilever) fewer factor entries than its default, COLAMD
    ordering = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": pivot_threshold}

    def __init__(self, matrix: sp.spmatrix, kernels=None, order: PivotOrder | None = None,
                 structure: np.ndarray | None = None):
        self._kernels = kernels
        self.order = None
        if kernels is None:
            self.lu = spla.splu(matrix)
            return
        matrix = sp.csc_matrix(matrix)
        if structure is None:
            structure = np.ones(matrix.nnz, dtype=bool)
        factors = None if order is None else order.factorize(matrix, structure, kernels, self.pivot_threshold)
        if factors is None:  # a new order, of the structure's entries
            columns = np.bincount(_column_of(matrix.indptr)[structure], minlength=matrix.shape[1])
            lu = spla.splu(sp.csc_matrix((matrix.data[structure], matrix.indices[structure],
                                          np.concatenate([[0], np.cumsum(columns)])), shape=matrix.shape),
                           **self.ordering)
            order = PivotOrder(lu.perm_r, lu.perm_c)
            factors = order.factorize(matrix, structure, kernels, self.pivot_threshold)
            if factors is None:  # SuperLU's own pivots fail only on a zero or non-finite pivot
                raise RuntimeError("Factor is exactly singular or not finite")
        self.order = order
        self._factors = factors

    def solve(self, b: np.ndarray) -> np.ndarray:
        if self._kernels is None:
            return self.lu.solve(b)
        n = self._factors[6].size
        if b.shape != (n,):  # the compiled solves do not check sizes
            raise ValueError(f"right-hand side of shape {b.shape} for a matrix of {n} unknowns")
        x = np.empty(n)
        self._kernels.lu_solve(*self._factors, np.ascontiguousarray(b, dtype=float), x)
        return x


def body_rotations(quats: np.ndarray, q_matrix: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``(B, 4)``: the rotation ``p_b = a_b ⊗ a_b,S*`` (normalized) of every body ``b`` (quaternion
    dofs ``quats[b]``) from the Newton matrix's point ``q_matrix`` to the iterate ``q``."""
    p = quat_mul(q[quats], quat_conj(q_matrix[quats]))
    return p / np.linalg.norm(p, axis=-1, keepdims=True)


def _frames(system: Any) -> tuple[np.ndarray, ...]:
    """What turns with which body in the Newton unknowns ``x = [Δq, β h² Δλ, Δμ]`` (:func:`transported`):
    ``(body quaternions (B, 4), points (K, 3), their body (K,), quaternions (J, 4), their body (J,))``,
    indices into ``x``.  From the system's optional ``body_frames`` (the position (B, 3) and quaternion
    (B, 4) dofs of each body: the base and the nodes) and ``turning_rows`` (constraint rows that are
    global vectors and quaternions of body ``k``: the root clamps'), whose multipliers turn alike in
    both multiplier blocks; none: nothing turns."""
    empty = np.zeros((0, 3), np.int64), np.zeros((0, 4), np.int64)
    points, quats = getattr(system, "body_frames", None) or empty
    row_points, row_quats, row_body = getattr(system, "turning_rows", None) or (*empty, np.zeros(0, np.int64))
    bodies = np.arange(len(quats))
    first = (system.n_q, system.n_q + system.n_c)  # the first unknown of β h² Δλ and of Δμ
    return (np.asarray(quats, np.int64),
            np.concatenate([points, *(row_points + f for f in first)]).astype(np.int64),
            np.concatenate([bodies, row_body, row_body]).astype(np.int64),
            np.concatenate([quats, *(row_quats + f for f in first)]).astype(np.int64),
            np.concatenate([bodies, row_body, row_body]).astype(np.int64))


def transported(frames: tuple, rotations: np.ndarray, x: np.ndarray, transposed: bool = False) -> np.ndarray:
    """``T x`` (or ``Tᵀ x``) of Newton unknowns or right-hand sides ``x`` (:func:`_frames`): ``T``
    turns body ``b``'s points by ``A(p_b)`` and its quaternions by ``p_b ⊗ .`` (``L(p_b)``), and
    leaves the rest (strains, modal coordinates, the other multipliers) alone.

    Why: the system is invariant under a rigid rotation of all bodies (``U(g q) = U(q)``, the
    kinetic energy alike; the clamps' constraint vectors turn with the base), so its Newton matrix
    at the turned point is exactly ``T S Tᵀ``, with ``T`` orthogonal.  When every body has turned
    by its own rotation since the matrix was formed, ``T S Tᵀ`` is the kept matrix carried along
    with the arms' large rotation; it misses only the change of shape (the relative rotation of
    neighbouring nodes).  Solving with it leaves the iteration's fixed point unchanged
    (docs/solver.md, "modified Newton")."""
    _, points, point_body, quats, quat_body = frames
    p = quat_conj(rotations) if transposed else rotations  # A(p)ᵀ = A(p*), L(p)ᵀ = L(p*)
    out = x.copy()
    out[points] = np.einsum("bij,bj->bi", rotation_matrix(p)[point_body], x[points])
    out[quats] = np.einsum("bij,bj->bi", left_product_matrix(p)[quat_body], x[quats])
    return out


def _accelerations(p: GAParameters, state: GAState, v_hat, h, v) -> tuple[np.ndarray, np.ndarray]:
    """``a1`` from ``v = v̂ + γ h a1`` and ``dv`` from ``(1-α_m) a1 + α_m a = (1-α_f) dv + α_f dv_old``."""
    a1 = (v - v_hat) / (h * p.gamma)
    return a1, ((1.0 - p.alpha_m) * a1 + p.alpha_m * state.a - p.alpha_f * state.dv) / (1.0 - p.alpha_f)


class _NumpyIteration:
    """The reference algebra of the GGL Newton iterations of one step over the system protocol
    (module docstring).  :meth:`iterate` forms the scaled right-hand side at the iterate, solves,
    applies the correction to ``q, v, λ, μ`` in place, and evaluates the constraints, the stop rule
    and the accelerations ``a1``, ``dv`` at the new iterate."""

    def __init__(self, integrator: GeneralizedAlpha, state: GAState, u, h):
        p = integrator.par
        self.integrator, self.state, self.u, self.h = integrator, state, u, h
        self.bh2, self.gamma_p = p.beta * h * h, p.gamma / (p.beta * h)
        self.n_q, self.n_c = integrator.system.n_q, integrator.system.n_c
        # the predictor (Arnold & Brüls, Algorithm 1): dv = 0, so (1-α_m) a1 + α_m a = α_f dv_old
        a1 = (p.alpha_f * state.dv - p.alpha_m * state.a) / (1.0 - p.alpha_m)
        self.q_hat = state.q + h * state.v + h * h * (0.5 - p.beta) * state.a
        self.v_hat = state.v + h * (1.0 - p.gamma) * state.a
        self.first_iterate = (self.q_hat + self.bh2 * a1, self.v_hat + h * p.gamma * a1)
        self.start(*self.first_iterate)

    def start(self, q, v):
        self.r3, self.Pq = self.integrator.system.constraint_terms(q)
        self.a1, self.dv = _accelerations(self.integrator.par, self.state, self.v_hat, self.h, v)

    def run(self, q, v, lam, mu, first, last, previous, policy):
        """Iterations ``first ... last`` with the integrator's policy until converged, failed or the
        matrix must be re-formed: the reference of compiled/iteration.py ``newton_iterations``
        (same arguments and result)."""
        constraint_tolerance, contraction_limit, full_newton = policy
        norm = residual = np.nan
        for it in range(first, last + 1):
            norm, residual, converged = self.iterate(q, v, lam, mu)
            if not np.isfinite(norm):
                return compiled.NON_FINITE, it, norm, residual, previous
            if residual <= constraint_tolerance and converged:
                return compiled.CONVERGED, it, norm, residual, previous
            if norm > 1e3 * previous and it > 2:
                return compiled.GROWING, it, norm, residual, previous
            stale = full_newton or (it > 1 and norm > contraction_limit * previous)
            previous = norm
            if stale and it < last:
                return compiled.REFACTOR, it, norm, residual, previous
        return compiled.EXHAUSTED, last, norm, residual, previous

    def iterate(self, q, v, lam, mu):
        n_q, n_c, Pq, bh2, gamma_p = self.n_q, self.n_c, self.Pq, self.bh2, self.gamma_p
        Pq_mu, Pq_lam = (Pq.T @ np.column_stack([mu, lam])).T
        r1 = q - Pq_mu - self.q_hat - bh2 * self.a1  # GGL position relation
        r2 = self.integrator.system.residual(q, v, self.dv, self.u) + Pq_lam
        r4, Pq_r1 = (Pq @ np.column_stack([v, r1])).T
        c_mat = self.integrator._damping_mass  # γ' C + β' M, scaled by β h²
        rhs = np.concatenate([bh2 * r2 + c_mat @ r1, self.r3, (r4 + gamma_p * Pq_r1) / gamma_p])
        sol = self.integrator._solve(-rhs, q)
        dq, dmu = sol[:n_q], sol[n_q + n_c:n_q + 2 * n_c]
        norm = float(np.max(np.abs(dq))) if n_q else 0.0
        if not np.isfinite(norm) or not np.all(np.isfinite(sol)):
            return np.nan, np.nan, False
        v += gamma_p * (dq - Pq.T @ dmu + r1)
        q += dq
        lam += sol[n_q:n_q + n_c] / bh2
        mu += dmu
        self.start(q, v)
        constraint_residual = float(np.max(np.abs(self.r3))) if n_c else 0.0
        return norm, constraint_residual, self.integrator._converged(dq, q)


class _CompiledIteration:
    """:class:`_NumpyIteration` as one compiled call per iteration on the system's packed model
    (compiled/iteration.py ``newton_iteration``)."""

    def __init__(self, integrator: GeneralizedAlpha, state: GAState, model, h):
        p = integrator.par
        self.integrator, self.model, self.kernels = integrator, model, model.kernels
        self.state, self.h = state, h
        self.coefficients = (p.alpha_m, p.alpha_f, p.gamma, h, p.beta * h * h, p.gamma / (p.beta * h))
        n_q, n_c = integrator.system.n_q, integrator.system.n_c
        # the step's vectors in one block (q, v, a1 and dv become the new state's)
        self.q_hat, self.v_hat, q, v, self.a1, self.dv, self.r1 = np.empty((7, n_q))
        self.phi, self.jac, self.rhs = np.empty(n_c), np.empty(model.jac_size), np.empty(n_q + 2 * n_c)
        self.kernels.predictor(state.q, state.v, state.a, state.dv, p.alpha_m, p.alpha_f, p.gamma, p.beta, h,
                               self.q_hat, self.v_hat, q, v, self.a1, self.dv, model.cons, self.phi, self.jac)
        self.first_iterate = (q, v)

    def start(self, q, v):
        p = self.integrator.par
        self.kernels.constraint_terms(self.model.cons, q, self.phi, self.jac)
        self.a1, self.dv = np.empty(q.size), np.empty(q.size)
        self.kernels.accelerations(p.alpha_m, p.alpha_f, p.gamma, self.h, v, self.v_hat, self.state.a, self.state.dv,
                                   self.a1, self.dv)

    def iterate(self, q, v, lam, mu):
        """One iteration: a run of one, without the constraint check in the verdict."""
        status, _, norm, residual, _ = self.run(q, v, lam, mu, 1, 1, np.inf, (np.inf, np.inf, False))
        return norm, residual, status == compiled.CONVERGED

    def run(self, q, v, lam, mu, first, last, previous, policy):
        """:meth:`_NumpyIteration.run` in one compiled call (``newton_iterations``)."""
        integrator = self.integrator
        d = integrator._damping_mass
        return self.kernels.newton_iterations(
            self.model.force, self.model.cons, self.jac, self.phi, integrator._lu._factors,
            (d.data, d.indices, d.indptr), (integrator._frames, integrator.jacobian_point[0]), q, v, self.dv, self.a1,
            lam, mu, self.q_hat, self.v_hat, self.state.a, self.state.dv, self.coefficients, integrator._group_of,
            len(integrator._groups), integrator.tolerance, self.r1, self.rhs, first, last, previous, policy)


def _newton_matrix(M, C, K, Pq, Z, c_m, gamma_h, beta_h2, gamma_p) -> tuple[sp.csc_matrix, sp.spmatrix]:
    """The scaled GGL Newton matrix over ``[Δq, β h² Δλ, Δμ, w = Φ_qᵀ Δμ]`` from sparse matrices,
    with ``c_m = (1 - α_m)/(1 - α_f)``, ``γ h``, ``β h²`` and ``γ' = γ/(β h)``, and its damping-mass
    block ``D = c_m M + γ h C``::

        [[D + β h² K, Φ_qᵀ, 0,     -D],
         [Φ_q,        0,    0,      0],
         [Φ_q + Z/γ', 0,    0,   -Φ_q],
         [0,          0,   -Φ_qᵀ,   I]]
    """
    damping_mass = c_m * M + gamma_h * C
    identity = sp.identity(M.shape[0], format="csr")
    S = sp.bmat([[damping_mass + beta_h2 * K, Pq.T, None, -damping_mass],
                 [Pq, None, None, None],
                 [Pq + Z / gamma_p, None, None, -Pq],
                 [None, None, -Pq.T, identity]], format="csc")
    return S, damping_mass
