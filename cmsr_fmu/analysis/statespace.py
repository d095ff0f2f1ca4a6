"""Linear state-space model of the CMSR for controller design (model.md §11.1-3).

``linearize(cfg)`` returns the plant linearized about its static equilibrium under constant
cable tensions, base at rest, in minimal coordinates:

    dx/dt = A x + B u,   y = C x + D u,   x = [z, dz/dt],   q = q* + N z  (to first order),

- ``u`` are deviations of the FMU's inputs from the operating point, in the FMU's order and
  units: every ``arm[i].cable[j].tension`` (N), then ``base.force.x|y|z`` (N) and
  ``base.torque.x|y|z`` (N.m), body frame.  At zero pretension a cable cannot be pulled
  negative: only ``u >= -T*`` is physical for a tension input.
- ``y`` are deviations of the FMU's outputs from their values at the operating point
  (``x0_outputs``), in the FMU's order, names and units, for every output that has a
  first-order (linear) part: base position, velocity, quaternion and body angular velocity, arm
  tip position, velocity and quaternion, array edge deflections, total linear and angular
  momentum and cable lengths.  The energies (quadratic in the state) and the solver
  diagnostics are left out.
- ``N`` is an orthonormal basis of the null space of the constraint Jacobian of the
  free-floating system at ``q*`` (``linear.reduce``), so the state is minimal: the six
  rigid-body modes of the free-floating plant are kept (double integrators: 12 zero
  eigenvalues of ``A``), the quaternion norms are satisfied to first order.
- ``M z'' + C z' + K z = Nᵀ (∂Q/∂u) u`` with the exact sparse tangents of the assembled
  residual (``CMSRSystem.iteration_matrices``), ``K`` including the cable-force Jacobian and the
  multiplier-weighted constraint Hessian (geometric stiffness of the pretension), so

      A = [[0, I], [-M⁻¹K, -M⁻¹C]],  B = [[0], [M⁻¹ Nᵀ ∂Q/∂u]],  D = 0.

  The inputs enter the residual linearly, so ``∂Q/∂u`` is exactly a difference of two
  residuals; ``C`` is the exact output Jacobian (selections of ``q``/``v``, ``2 G(a0*)`` for
  the body angular velocity, the momentum map evaluated on the columns of ``N`` - momentum is
  linear in ``v`` - and the cable-length gradients, which are the cable columns of
  ``-∂Q/∂u``: a cable's length sensor is collocated with its tension actuator).

Quaternions: the linearized quaternion ``a0* + N_a z`` is first-order accurate; because the
norm constraint is linearized, the scalar part ``a0`` of a quaternion that is at rest at
``[1, 0, 0, 0]`` has no first-order response (its change is second order, ``-|θ|²/8``), and
the vector part is half the small rotation vector.  The body angular velocity output is
``2 G(a0*) da0``.

Multipliers at the operating point.  The equilibrium is solved with the base held
(``equilibrium.solve_equilibrium``), whose node-norm and clamp multipliers carry over to the
free-floating system.  The free system's *base-norm* multiplier is not zero in general: cable
tension pulls on the root node's quaternion radially (the hole offset ``A(a) h`` scales with
``|a|²``), the clamp passes that on to ``a0``, and the held system absorbs it in its fixed-pose
rows.  All free-system multipliers are therefore recomputed here from the exact static
balance ``Φ_qᵀ λ = -r(q*, 0, 0, u*)`` (least squares; ``Φ_q`` has full row rank), and the
balance is checked: it is what keeps the rigid-body modes at zero frequency under an
asymmetric pretension.

Optional modal truncation (``n_modes``): coordinates ``z = Φ ξ`` with the rigid-body modes
(the six rigid motions of the whole system, M-orthonormalized; none for a fixed base) and the
lowest ``n_modes`` elastic modes of the undamped problem ``K φ = ω² M φ`` in the M-orthogonal
complement of the rigid motions.  The damping is projected (``Φᵀ C Φ``, not diagonal: the
arrays' modal damping couples the modes), no static correction is added, so the truncated
model loses the quasi-static contribution of the dropped modes.

The command line ``cmsr linearize`` is in ``cmsr_fmu/cli/analysis.py``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.io
import scipy.linalg as sla

from ..config import ModelConfig
from ..integrator import StepInfo
from ..outputs import output_groups, output_names, output_table
from ..outputs import output_values as all_output_values
from ..rotations import E_matrix, G_matrix
from ..system import CMSRSystem
from ..threads import single_threaded
from ..variables import input_variables
from . import linear
from .equilibrium import EquilibriumError

__all__ = ["StateSpace", "linearize", "linear_output_names", "rigid_body_motions", "output_values",
           "parse_tensions"]

NONLINEAR_OUTPUTS = ("energy.", "solver.")  # no first-order part (energies) or not physical
EQUILIBRIUM_TOLERANCE = 1e-7  # static balance of the free system, relative to its force scale


def linear_output_names(cfg: ModelConfig) -> list[str]:
    """The FMU outputs the state-space model has, in the FMU's order."""
    return [n for n in output_names(cfg) if not n.startswith(NONLINEAR_OUTPUTS)]


# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StateSpace:
    """``dx/dt = A x + B u``, ``y = C x + D u`` (deviations from the operating point).

    ``x0_outputs`` are the outputs at the operating point (total output = ``x0_outputs + y``),
    ``u0`` the inputs there (total input = ``u0 + u``), ``q_eq`` the equilibrium coordinates and
    ``N`` the basis of the first half of the state: ``q = q_eq + N x[:n]``, ``v = N x[n:]``
    (for a modal model ``N`` already contains the mode shapes).  ``frequencies`` are the
    undamped natural frequencies (Hz, rigid-body modes 0) of all modes of the model
    (ascending); ``n_rigid`` how many rigid-body modes it has.  ``mass``, ``damping`` and
    ``stiffness`` are the second-order form ``mass z'' + damping z' + stiffness z = B_2 u`` of
    the same model (``A`` and ``B`` are built from them).  Arrays are read-only.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_names: tuple[str, ...]
    output_units: tuple[str, ...]
    x0_outputs: np.ndarray
    q_eq: np.ndarray
    N: np.ndarray
    u0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frequencies: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mass: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    damping: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    n_rigid: int = 0
    model: str = ""

    _ARRAYS = ("A", "B", "C", "D", "x0_outputs", "q_eq", "N", "u0", "frequencies", "mass", "damping", "stiffness")
    _NAMES = ("state_names", "input_names", "input_units", "output_names", "output_units")

    def __post_init__(self):
        for name in self._ARRAYS:
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in self._NAMES:
            object.__setattr__(self, name, tuple(str(s) for s in getattr(self, name)))
        n_x, n_u, n_y = self.A.shape[0], len(self.input_names), len(self.output_names)
        shapes = {"A": (n_x, n_x), "B": (n_x, n_u), "C": (n_y, n_x), "D": (n_y, n_u)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"StateSpace.{name}: shape {getattr(self, name).shape}, expected {shape}")
        if len(self.state_names) != n_x or len(self.input_units) != n_u or len(self.output_units) != n_y:
            raise ValueError("StateSpace: names and units must match the matrix dimensions")

    # ----- sizes and look-up -------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    def input_index(self, name: str | int) -> int:
        if isinstance(name, (int, np.integer)):
            return int(name)
        try:
            return self.input_names.index(name)
        except ValueError:
            raise KeyError(f"no input {name!r}; inputs are {', '.join(self.input_names)}") from None

    def output_index(self, name: str | int) -> int:
        if isinstance(name, (int, np.integer)):
            return int(name)
        try:
            return self.output_names.index(name)
        except ValueError:
            raise KeyError(f"no output {name!r}") from None

    # ----- responses ---------------------------------------------------------------------------
    def step_response(self, input_name: str | int, amplitude: float, times) -> np.ndarray:
        """Output deviations ``y(t) (len(times), n_outputs)`` for a step of ``amplitude`` on one
        input at ``t = 0`` from the operating point (``x(0) = 0``); exact for the linear model
        (matrix exponential of the augmented system ``[[A, b], [0, 0]]``, one per distinct time
        increment, ``scipy.linalg.expm``)."""
        u = np.zeros(self.n_inputs)
        u[self.input_index(input_name)] = amplitude
        return self.constant_input_response(u, times)

    def constant_input_response(self, u, times) -> np.ndarray:
        """``y(t)`` for the constant input deviation vector ``u`` applied from ``t = 0``, ``x(0) = 0``;
        ``times`` ascending, ``>= 0``."""
        return self.state_response(u, times) @ self.C.T + np.asarray(u, dtype=float) @ self.D.T

    def state_response(self, u, times) -> np.ndarray:
        """States ``x(t) (len(times), n_states)`` for the constant input ``u`` from ``x(0) = 0``."""
        times = np.asarray(times, dtype=float)
        u = np.asarray(u, dtype=float)
        if times.ndim != 1 or np.any(np.diff(times) < 0) or (times.size and times[0] < 0):
            raise ValueError("times must be a 1-D ascending array of values >= 0")
        n = self.n_states
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = self.A
        aug[:n, n] = self.B @ u
        x = np.zeros(n)
        xs = np.empty((len(times), n))
        t_prev, dt_prev, step = 0.0, None, None
        for k, t in enumerate(times):
            dt = t - t_prev
            if dt > 0:
                if dt_prev is None or not np.isclose(dt, dt_prev, rtol=1e-12, atol=0.0):
                    step = sla.expm(aug * dt)
                    dt_prev = dt
                x = step[:n, :n] @ x + step[:n, n]
            xs[k] = x
            t_prev = t
        return xs

    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def to_scipy(self):
        """A ``scipy.signal.StateSpace`` (continuous) of the same matrices (names not carried)."""
        import scipy.signal
        return scipy.signal.StateSpace(np.array(self.A), np.array(self.B), np.array(self.C), np.array(self.D))

    # ----- files -----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` (numpy) or ``.mat`` (MATLAB, ``scipy.io.savemat``: matrices ``A..D``,
        names and units as cell arrays of strings, vectors as columns)."""
        path = Path(path)
        data = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS}
        data["n_rigid"] = np.array(self.n_rigid)
        if path.suffix == ".npz":
            names = {k: np.array(getattr(self, k), dtype=str) for k in self._NAMES}
            np.savez(path, **data, **names, model=np.array(self.model))
        elif path.suffix == ".mat":
            names = {k: _cell(getattr(self, k)) for k in self._NAMES}
            scipy.io.savemat(path, {**data, **names, "model": self.model}, oned_as="column")
        else:
            raise ValueError(f"{path}: unknown state-space file type {path.suffix!r} (use .npz or .mat)")
        return path

    @classmethod
    def load(cls, path: str | Path) -> StateSpace:
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as f:
                raw = {k: f[k] for k in f.files}
            names = {k: [str(s) for s in raw[k]] for k in cls._NAMES}
            model = str(raw["model"])
        elif path.suffix == ".mat":
            raw = scipy.io.loadmat(path)
            names = {k: _uncell(raw[k]) for k in cls._NAMES}
            model = _uncell(raw["model"])[0] if raw["model"].size else ""
        else:
            raise ValueError(f"{path}: unknown state-space file type {path.suffix!r} (use .npz or .mat)")
        arrays = {k: np.asarray(raw[k], dtype=float) for k in cls._ARRAYS}
        n_x = arrays["A"].shape[0]
        for k in ("x0_outputs", "q_eq", "u0", "frequencies"):
            arrays[k] = arrays[k].reshape(-1)
        for k, rows in (("B", n_x), ("C", len(names["output_names"])), ("N", arrays["q_eq"].size),
                        ("mass", n_x // 2), ("damping", n_x // 2), ("stiffness", n_x // 2)):
            arrays[k] = arrays[k].reshape(rows, -1)
        arrays["D"] = arrays["D"].reshape(len(names["output_names"]), len(names["input_names"]))
        return cls(**arrays, **names, n_rigid=int(np.asarray(raw["n_rigid"]).reshape(-1)[0]), model=model)


def _cell(strings) -> np.ndarray:
    out = np.empty((len(strings),), dtype=object)
    out[:] = list(strings)
    return out


def _uncell(arr) -> list[str]:
    arr = np.asarray(arr)
    if arr.dtype.kind == "U":  # a char matrix or a single string
        return [str(s).rstrip() for s in arr.reshape(-1)]
    return [str(np.asarray(x).reshape(-1)[0]) if np.asarray(x).size else "" for x in arr.reshape(-1)]


# ------------------------------------------------------------------------------------------------
# the pieces of the linearization
def parse_tensions(cfg: ModelConfig, tensions) -> np.ndarray:
    """Operating-point tension table ``(n_arms, cables_per_arm)`` from ``None`` (the model file's
    ``[inputs] tensions``), a scalar (every cable), a table, or a mapping
    ``{"arm[i].cable[j]": T}`` / ``{"arm[i].cable[j].tension": T}`` (others 0)."""
    shape = (cfg.arm.count, cfg.cables_per_arm)
    if tensions is None:
        table = np.array(cfg.tension_table(), dtype=float).reshape(shape)
    elif isinstance(tensions, dict):
        table = np.zeros(shape)
        for name, value in tensions.items():
            m = re.fullmatch(r"arm\[(\d+)\]\.cable\[(\d+)\](?:\.tension)?", str(name).strip())
            if not m or not (1 <= int(m[1]) <= shape[0] and 1 <= int(m[2]) <= shape[1]):
                raise ValueError(f"tension {name!r}: expected arm[i].cable[j] with 1 <= i <= {shape[0]}, "
                                 f"1 <= j <= {shape[1]}")
            table[int(m[1]) - 1, int(m[2]) - 1] = float(value)
    elif np.ndim(tensions) == 0:
        table = np.full(shape, float(tensions))
    else:
        table = np.asarray(tensions, dtype=float)
        if table.shape != shape:
            raise ValueError(f"tensions: expected shape {shape} (arms x cables), got {table.shape}")
    if not np.all(np.isfinite(table)) or np.any(table < 0):
        raise ValueError("cable tensions must be finite and >= 0 (a cable cannot push)")
    return table


def static_multipliers(system: CMSRSystem, q: np.ndarray, u) -> np.ndarray:
    """Multipliers of ``system``'s own constraints that balance the static forces at ``q``:
    ``Φ_qᵀ λ = -r(q, 0, 0, u)`` (least squares); raises if the balance fails, i.e. ``q`` is not
    an equilibrium of ``system`` (e.g. a free base with a net external load)."""
    zero = np.zeros(system.n_q)
    r = system.residual(q, zero, zero, u)
    Pq = system.constraint_jacobian(q).toarray()
    lam = np.linalg.lstsq(Pq.T, -r, rcond=None)[0]
    reaction = Pq.T @ lam
    scale = max(1.0, float(np.max(np.abs(reaction))) if reaction.size else 0.0, float(np.max(np.abs(r))))
    err = float(np.max(np.abs(r + reaction)))
    if err > EQUILIBRIUM_TOLERANCE * scale:
        raise EquilibriumError(f"the operating point is not a static equilibrium of the free-floating system "
                               f"(force balance residual {err:.3e}, scale {scale:.3e})")
    return lam


def rigid_body_motions(system: CMSRSystem, q: np.ndarray) -> np.ndarray:
    """``(n_q, 6)``: coordinate increments of a rigid translation along x, y, z and a rigid
    rotation about the inertial x, y, z axes through the origin of the whole system (every
    position ``r -> r + w x r``, every quaternion ``a -> a + 1/2 E(a)ᵀ w``, modal coordinates
    and strains unchanged).  They lie in the null space of ``Φ_q``; ``(M v) · column`` is the
    total linear / angular momentum component."""
    nodes = system.node_dofs
    cols = np.zeros((system.n_q, 6))
    pos = [np.arange(3)] + [nodes[k, :3] for k in range(len(nodes))]
    quats = [np.arange(3, 7)] + [nodes[k, 3:7] for k in range(len(nodes))]
    for i in range(3):
        w = np.eye(3)[i]
        for p in pos:
            cols[p, i] = w
            cols[p, 3 + i] = np.cross(w, q[p])
        for a in quats:
            cols[a, 3 + i] = 0.5 * E_matrix(q[a]).T @ w
    return cols


def _output_maps(system: CMSRSystem, names: list[str], q: np.ndarray, N: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Output Jacobians with respect to ``z`` and ``dz/dt`` at the rest state ``(q, v = 0)``."""
    n_y, n_q = len(names), system.n_q
    Cq = np.zeros((n_y, n_q))
    Cv_full = np.zeros((n_y, n_q))
    Cv_z = np.zeros((n_y, N.shape[1]))  # rows given directly in z (momentum)
    index = {n: k for k, n in enumerate(names)}

    def rows(prefix, comps):
        return [index[f"{prefix}{c}"] for c in comps]

    xyz, quat = ("x", "y", "z"), ("a0", "a1", "a2", "a3")
    Cq[rows("base.position.", xyz), np.arange(3)] = 1.0
    Cv_full[rows("base.velocity.", xyz), np.arange(3)] = 1.0
    Cq[rows("base.quaternion.", quat), np.arange(3, 7)] = 1.0
    # w' = 2 G(a0) da0: its q-derivative 2 G(da0) vanishes at rest
    Cv_full[np.ix_(rows("base.angular_velocity.", xyz), np.arange(3, 7))] = 2.0 * G_matrix(q[3:7])
    for i in range(system.n_arms):
        d = system.tip_dofs(i)
        Cq[rows(f"arm[{i + 1}].tip.position.", xyz), d[:3]] = 1.0
        Cv_full[rows(f"arm[{i + 1}].tip.velocity.", xyz), d[:3]] = 1.0
        Cq[rows(f"arm[{i + 1}].tip.quaternion.", quat), d[3:7]] = 1.0
    if system.n_arrays:  # edge deflections are linear in eta: evaluate on unit vectors
        edge_rows = [index[f"array[{k + 1}].edge.{p}"] for k in range(system.n_arrays)
                     for p in ("middle", "corner1", "corner2")]
        for j in range(system.n_eta):
            e = np.zeros(n_q)
            e[system.eta_offset + j] = 1.0
            Cq[edge_rows, system.eta_offset + j] = system.edge_deflections(e).ravel()
    # momentum is linear in v: its Jacobian column for z_j is the momentum of v = N e_j
    mom_rows = rows("momentum.linear.", xyz) + rows("momentum.angular.", xyz)
    for j in range(N.shape[1]):
        lin, ang = system.momentum(q, N[:, j])
        Cv_z[mom_rows, j] = np.concatenate([lin, ang])
    # cable lengths: residual of the cable group = T ∂ℓ/∂x, linear in T
    zero = np.zeros(n_q)
    base_r = system.residual(q, zero, zero, system.make_inputs())
    for i in range(system.n_arms):
        for j in range(system.cfg.cables_per_arm):
            t = np.zeros((system.n_arms, system.cfg.cables_per_arm))
            t[i, j] = 1.0
            Cq[index[f"arm[{i + 1}].cable[{j + 1}].length"]] = system.residual(q, zero, zero,
                                                                               system.make_inputs(t)) - base_r
    return Cq @ N, Cv_full @ N + Cv_z


def output_values(system: CMSRSystem, q: np.ndarray, v: np.ndarray, names: list[str]) -> np.ndarray:
    """The outputs ``names`` (a subset of the model's outputs) at ``(q, v)``, from the output
    table (``cmsr_fmu.outputs``) as ``Simulation.output_vector`` computes them."""
    everything = all_output_values(output_groups(system.cfg), system, q, v, StepInfo())
    index = {name: k for k, name in enumerate(output_names(system.cfg))}
    return everything[[index[n] for n in names]]


def _modal_basis(M, K, rigid_z: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Mode shapes ``Φ (n_z, n_z)`` (M-orthonormal: rigid motions first, then elastic modes by
    ascending ``ω²``) and ``ω² (n_z,)`` of the undamped problem (rigid: exactly 0)."""
    Ms = 0.5 * (M + M.T)
    Ks = 0.5 * (K + K.T)
    if rigid_z is not None and rigid_z.shape[1]:
        L = np.linalg.cholesky(rigid_z.T @ Ms @ rigid_z)
        R = np.linalg.solve(L, rigid_z.T).T  # M-orthonormal rigid modes
        Y = sla.null_space(R.T @ Ms)  # M-orthogonal complement
    else:
        R = np.zeros((M.shape[0], 0))
        Y = np.eye(M.shape[0])
    w2, phi = sla.eigh(Y.T @ Ks @ Y, Y.T @ Ms @ Y)
    return np.hstack([R, Y @ phi]), np.concatenate([np.zeros(R.shape[1]), w2])


# ------------------------------------------------------------------------------------------------
@single_threaded
def linearize(cfg: ModelConfig, *, tensions=None, n_modes: int | str | None = None, load_steps: int = 4,
              system: CMSRSystem | None = None) -> StateSpace:
    """The linear state-space plant about the static equilibrium under constant ``tensions``
    (default: the model file's ``[inputs] tensions``; see :func:`parse_tensions`), base at rest.
    ``n_modes``: keep the rigid-body modes and the lowest ``n_modes`` elastic modes (modal
    coordinates; ``"all"``: every mode); ``None`` keeps every coordinate of the null-space basis.  ``load_steps``: load
    increments of the static solve; ``system``: an assembled ``CMSRSystem(cfg)`` to reuse (it
    must have no dead loads).  See the module docstring for the formulation."""
    if not cfg.base.fixed and (np.any(cfg.inputs.base_force) or np.any(cfg.inputs.base_torque)):
        raise ValueError("a free-floating base under a constant base force or torque has no equilibrium: "
                         "set inputs.base_force and inputs.base_torque to 0 (the state-space inputs are "
                         "deviations from zero base force/torque)")
    if system is None:
        system = CMSRSystem(cfg)
    elif system.cfg != cfg or system.dead_loads:
        raise ValueError("linearize: `system` must be CMSRSystem(cfg) of the same configuration, without dead loads")
    table = parse_tensions(cfg, tensions)
    u_op = system.make_inputs(table)
    point = linear.operating_point(system, u_op, load_steps=load_steps)
    q = point.q
    lam = static_multipliers(system, q, u_op)
    red = linear.reduce(system, q, lam, u_op)
    N = red.N
    n_z = N.shape[1]

    # input matrix: the residual is linear in the inputs
    zero = np.zeros(system.n_q)
    r0 = system.residual(q, zero, zero, system.make_inputs())
    in_vars = input_variables(cfg)
    Qu = np.zeros((system.n_q, len(in_vars)))
    for k, var in enumerate(in_vars):
        t, f, tau = np.zeros_like(table), np.zeros(3), np.zeros(3)
        {"tensions": t, "base_force": f, "base_torque": tau}[var.source][var.index] = 1.0
        Qu[:, k] = -(system.residual(q, zero, zero, system.make_inputs(t, f, tau)) - r0)

    names = linear_output_names(cfg)
    units = {o.name: o.unit for o in output_table(cfg)}
    Cz, Cdz = _output_maps(system, names, q, N)

    n_rigid = 0 if cfg.base.fixed else 6
    rigid_z = N.T @ rigid_body_motions(system, q) if n_rigid else None
    Phi, w2 = _modal_basis(red.M, red.K, rigid_z)
    freqs = np.sign(w2) * np.sqrt(np.abs(w2)) / (2.0 * np.pi)  # an unstable direction shows as < 0

    if n_modes == "all":
        n_modes = n_z - n_rigid
    if n_modes is None:
        T = np.eye(n_z)
        coord = [f"z[{k + 1}]" for k in range(n_z)]
        frequencies = freqs
    else:
        if not 0 <= n_modes <= n_z - n_rigid:
            raise ValueError(f"n_modes = {n_modes}: the model has {n_z - n_rigid} elastic modes")
        keep = n_rigid + n_modes
        T = Phi[:, :keep]
        coord = [f"rigid[{k + 1}]" for k in range(n_rigid)] + [f"mode[{k + 1}]" for k in range(n_modes)]
        frequencies = freqs[:keep]
    Mm, Cm, Km = T.T @ red.M @ T, T.T @ red.C @ T, T.T @ red.K @ T
    n = T.shape[1]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.linalg.solve(Mm, Km)
    A[n:, n:] = -np.linalg.solve(Mm, Cm)
    B = np.vstack([np.zeros((n, len(in_vars))), np.linalg.solve(Mm, T.T @ (N.T @ Qu))])
    C = np.hstack([Cz @ T, Cdz @ T])
    D = np.zeros((len(names), len(in_vars)))
    u0 = np.concatenate([table.ravel(), np.zeros(6)])
    return StateSpace(
        A=A, B=B, C=C, D=D,
        state_names=coord + [f"der({c})" for c in coord],
        input_names=[v.name for v in in_vars], input_units=[v.unit for v in in_vars],
        output_names=names, output_units=[units[nm] for nm in names],
        x0_outputs=output_values(system, q, zero, names), q_eq=q, N=N @ T, u0=u0,
        frequencies=frequencies, mass=Mm, damping=Cm, stiffness=Km, n_rigid=n_rigid, model=cfg.name)
