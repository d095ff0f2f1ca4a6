"""Linearization about an equilibrium, natural frequencies and mode classification
(model.md §11.1-5, the paper's Sec. 4).

``M* ddx + C dx + K* x + Φ_x*ᵀ λ = 0``, ``Φ_x* x = 0``: ``K*`` is the exact tangent of the
assembled residual, which contains the cable-force Jacobian and the multiplier-weighted
constraint Hessian (geometric stiffness).  The dependent coordinates are eliminated with an
orthonormal basis ``N`` of the null space of ``Φ_x*`` (``x = N z``), or with a basis of a
subspace of it when parts are held rigid (component frequencies).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from ..rotations import quat_mul
from ..system import CMSRSystem, Inputs
from ..threads import single_threaded
from .equilibrium import solve_equilibrium

RIGID_TOL_HZ = 1e-4  # |f| below this is a rigid-body (zero) mode


@dataclass
class ReducedModel:
    """Linear model in minimal coordinates ``z`` (``x = N z``)."""

    N: np.ndarray  # (n_q, n_z)
    M: np.ndarray  # (n_z, n_z)
    C: np.ndarray
    K: np.ndarray


@dataclass
class Mode:
    """One natural mode: frequency (Hz), mass-normalized shape in full coordinates, kinetic
    energy fractions per component, mirror symmetry and the dominant component."""

    frequency: float
    shape: np.ndarray = field(repr=False)
    energy: dict[str, float]
    symmetry: str  # "symmetric" | "antisymmetric" | "mixed"
    component: str  # "base" | "arrays" | "arms"
    tip_direction: str  # dominant direction of the arm tips' motion: "x" | "y" | "z" | "-"
    deformation: str = "-"  # the backbones' dominant strain: "bending" | "torsion" | "axial" | "-" (no arms)
    strain: dict[str, float] = field(default_factory=dict)  # fractions of the backbones' modal strain energy

    def as_dict(self) -> dict:
        return {"frequency_hz": self.frequency, "energy_fractions": self.energy, "symmetry": self.symmetry,
                "component": self.component, "tip_direction": self.tip_direction,
                "deformation": self.deformation, "backbone_strain_fractions": self.strain}


@dataclass
class OperatingPoint:
    """Equilibrium of the free-floating system: positions and the multipliers of *its* constraints."""

    system: CMSRSystem
    inputs: Inputs
    q: np.ndarray
    lam: np.ndarray


def operating_point(system: CMSRSystem, u: Inputs | None = None, *, load_steps: int = 4) -> OperatingPoint:
    """Static equilibrium under constant inputs (base held while solving; its reaction vanishes for
    cable tensions) with the multipliers mapped to the free-floating system's constraint rows."""
    u = system.make_inputs() if u is None else u
    if not np.any(u.tensions) and not np.any(u.base_force) and not np.any(u.base_torque) and not system.dead_loads:
        q = system.initial_positions()
        return OperatingPoint(system, u, q, np.zeros(system.n_c))
    eq = solve_equilibrium(system, u, load_steps=load_steps)
    held = eq.held_system
    lam = np.zeros(system.n_c)
    rows = {g.name: g.rows for g in held.constraint_groups}
    for g in system.constraint_groups:
        if g.name in rows:  # node norms and clamps carry over unchanged
            lam[g.rows] = eq.lam[rows[g.name]]
        elif g.name == "base norm":
            # internal loads leave no body torque on the held base, so the holder's quaternion
            # force λ_a is parallel to a0 and equals the norm constraint's 2 a0 λ_n
            lam[g.rows] = 0.5 * eq.q[3:7] @ eq.lam[rows["base fixed"][0, 3:7]]
    return OperatingPoint(system, u, eq.q, lam)


def reduce(system: CMSRSystem, q: np.ndarray, lam: np.ndarray, u: Inputs, basis: np.ndarray | None = None
           ) -> ReducedModel:
    """Reduced mass, damping and stiffness at ``q`` with multipliers ``lam``; ``basis`` defaults
    to an orthonormal basis of the null space of ``Φ_q(q)``."""
    zero = np.zeros(system.n_q)
    M, C, K = system.iteration_matrices(q, zero, zero, lam, u)
    N = sla.null_space(system.constraint_jacobian(q).toarray()) if basis is None else basis
    return ReducedModel(N=N, M=N.T @ M.toarray() @ N, C=N.T @ C.toarray() @ N, K=N.T @ K.toarray() @ N)


def modes(model: ReducedModel) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies (Hz, ascending) and mode shapes in full coordinates
    (columns, mass-normalized).  ``K*`` is not symmetric under follower cable loads, so the
    general eigenproblem is solved; an unstable direction gets a negative "frequency"
    ``sign(ω²) sqrt(|ω²|)``."""
    w2, z = sla.eig(model.K, model.M)
    w2 = np.real(w2)
    order = np.argsort(w2)
    w2, z = w2[order], np.real(z[:, order])
    z = z / np.sqrt(np.abs(np.einsum("ij,ik,kj->j", z, model.M, z)))
    freq = np.sign(w2) * np.sqrt(np.abs(w2)) / (2 * np.pi)
    return freq, model.N @ z


# ----- subspaces for component frequencies (model.md §11.5) -----------------------------------
def rigid_arrays_basis(system: CMSRSystem, q: np.ndarray) -> np.ndarray:
    """Null space of ``[Φ_q; η-rows]``: everything free except the arrays' modal coordinates."""
    rows = np.zeros((system.n_eta, system.n_q))
    rows[np.arange(system.n_eta), system.eta_offset + np.arange(system.n_eta)] = 1.0
    return sla.null_space(np.vstack([system.constraint_jacobian(q).toarray(), rows]))


def rigid_arms_basis(system: CMSRSystem, q: np.ndarray) -> np.ndarray:
    """Base rigid motions carrying the arms rigidly, plus the arrays' modal coordinates
    (orthonormalized); the arms' elastic coordinates are frozen."""
    cols = []
    r0 = q[:3]
    nodes = system.node_dofs
    for i in range(3):
        t = np.zeros(system.n_q)
        t[i] = 1.0
        t[nodes[:, i]] = 1.0
        cols.append(t)
    for i in range(3):
        w = np.zeros(3)
        w[i] = 1.0
        d = np.zeros(system.n_q)
        spin = np.concatenate([[0.0], w])
        d[3:7] = 0.5 * quat_mul(spin, q[3:7])  # inertial rotation of every frame
        d[nodes[:, :3]] = np.cross(w, q[nodes[:, :3]] - r0)
        d[nodes[:, 3:7]] = 0.5 * quat_mul(np.broadcast_to(spin, (len(nodes), 4)), q[nodes[:, 3:7]])
        cols.append(d)
    for k in range(system.n_eta):
        e = np.zeros(system.n_q)
        e[system.eta_offset + k] = 1.0
        cols.append(e)
    return sla.orth(np.column_stack(cols))


# ----- classification (model.md §11.4) ------------------------------------------------------
def chord_symmetry(system: CMSRSystem) -> np.ndarray:
    """Per plate mode: +1 if symmetric across the chord (bending), -1 if antisymmetric (torsion)."""
    pm = system.plate_modes
    probe = np.array([[pm.length, 0.3 * pm.width], [0.7 * pm.length, 0.4 * pm.width]])
    sign = np.sign(np.sum(pm.deflection(probe) * pm.deflection(probe * [1.0, -1.0]), axis=0))
    sign[sign == 0] = 1.0
    return sign


def mirror_matrix(system: CMSRSystem) -> np.ndarray:
    """Linear map of coordinate increments under the mirror y -> -y of the base x-z plane:
    vectors (x, -y, z), quaternions (a0, -a1, a2, -a3) (a reflection keeps rotations about the
    normal y and reverses those about x and z), arms and arrays swapped with their mirror images;
    an array mode that is antisymmetric across the chord changes sign when the arrays swap."""
    n = system.n_q
    S = np.zeros((n, n))
    vec = np.array([1.0, -1.0, 1.0])
    quat = np.array([1.0, -1.0, 1.0, -1.0])
    S[np.arange(3), np.arange(3)] = vec
    S[np.arange(3, 7), np.arange(3, 7)] = quat
    if system.n_arrays:
        chord_sign = chord_symmetry(system)
        for k in range(system.n_arrays):
            partner = {0: 1, 1: 0}[k] if system.n_arrays == 2 else k
            rows = system.eta_offset + k * system.n_modes + np.arange(system.n_modes)
            cols = system.eta_offset + partner * system.n_modes + np.arange(system.n_modes)
            S[rows, cols] = chord_sign
    lay = system.layout
    for a in range(system.n_arms):
        b = system.n_arms - 1 - a
        for k in range(lay.n_nodes):
            r, c = system.node_dofs[system.node(a, k)], system.node_dofs[system.node(b, k)]
            S[r, c] = np.concatenate([vec, quat, [1.0]])
    return S


def classify(system: CMSRSystem, q: np.ndarray, freq: np.ndarray, shapes: np.ndarray,
             symmetric_config: bool = True) -> list[Mode]:
    """Kinetic-energy fractions, mirror symmetry, dominant component and tip direction."""
    S = mirror_matrix(system) if symmetric_config else None
    zero = np.zeros(system.n_q)
    M = system.iteration_matrices(q, zero, zero, np.zeros(system.n_c), system.make_inputs())[0]
    out = []
    tip_rows = [system.tip_dofs(a)[:3] for a in range(system.n_arms)]
    strains = backbone_strain_fractions(system, q, shapes) if system.n_arms else [{} for _ in freq]
    for f, phi, strain in zip(freq, shapes.T, strains, strict=True):
        e = system.energies(q, phi)
        kin = {"base": e["base.kinetic"], "arrays": e["arrays.kinetic"], "arms": e["arms.kinetic"]}
        total = sum(kin.values()) or 1.0
        frac = {k: max(v, 0.0) / total for k, v in kin.items()}
        if S is None:
            sym = "mixed"
        else:
            c = float(phi @ (M @ (S @ phi))) / float(phi @ (M @ phi))
            sym = "symmetric" if c > 0.9 else "antisymmetric" if c < -0.9 else "mixed"
        if tip_rows:
            tip = np.abs(np.concatenate([phi[r] for r in tip_rows]).reshape(-1, 3)).sum(0)
            direction = "xyz"[int(np.argmax(tip))] if tip.max() > 0 else "-"
        else:
            direction = "-"
        out.append(Mode(frequency=float(f), shape=phi, energy=frac, symmetry=sym,
                        component=max(frac, key=frac.get), tip_direction=direction,
                        deformation=max(strain, key=strain.get) if strain else "-", strain=strain))
    return out


def backbone_strain_fractions(system: CMSRSystem, q: np.ndarray, shapes: np.ndarray) -> list[dict[str, float]]:
    """How each mode's (column of ``shapes``) backbone strain energy divides into axial, bending and
    torsion: the second difference of each term along the mode, ``U(q + sφ) + U(q - sφ) - 2 U(q)``,
    with the quaternions renormalized (the mode is tangent to their unit spheres); all modes in
    one evaluation of the energies."""
    phi = np.asarray(shapes, dtype=float).T  # (modes, n_q)
    s = 1e-5 / np.maximum(np.abs(phi).max(axis=1), 1e-300)
    quats = system.node_dofs[:, 3:7]
    x = q + np.stack([s, -s])[:, :, None] * phi  # (2, modes, n_q): q + sφ, q - sφ
    x[..., quats] /= np.linalg.norm(x[..., quats], axis=-1, keepdims=True)
    along, here = system.backbone_strain_energy_parts(x), system.backbone_strain_energy_parts(q)
    second = np.column_stack([np.maximum(along[k][0] + along[k][1] - 2.0 * here[k], 0.0) for k in here])
    total = second.sum(axis=1)
    return [{k: float(v) for k, v in zip(here, row / t, strict=True)} if t > 0 else {}
            for row, t in zip(second, total, strict=True)]


# ----- the analyses the paper quotes -----------------------------------------------------------
@dataclass
class ModalAnalysis:
    """Coupled modes of the free-floating CMSR (rigid-body modes dropped) and the component
    modes the paper quotes (model.md §11.5)."""

    coupled: list[Mode]
    arms_rigid_arrays: list[Mode]
    arrays_rigid_arms: list[Mode]
    arrays_clamped_hz: np.ndarray
    n_rigid: int
    point: OperatingPoint = field(repr=False)

    def symmetric_bending(self, which: str) -> list[Mode]:
        """"Symmetric bending" in the paper's sense: mirror-symmetric with the arm tips (or
        the arrays) moving along z."""
        modes_ = {"coupled": self.coupled, "arms": self.arms_rigid_arrays, "arrays": self.arrays_rigid_arms}[which]
        if which == "arrays":
            s = self.point.system
            if not s.n_arrays:
                return []
            bending = np.tile(chord_symmetry(s) > 0, s.n_arrays)
            eta = slice(s.eta_offset, s.node_offset)
            return [m for m in modes_ if m.symmetry == "symmetric"
                    and np.sum(m.shape[eta][bending] ** 2) > np.sum(m.shape[eta][~bending] ** 2)]
        return [m for m in modes_ if m.symmetry == "symmetric" and m.deformation != "torsion"
                and self._bends_in_xz_plane(m)]

    def _bends_in_xz_plane(self, mode: Mode) -> bool:
        """Arm tips moving in the arms' x-z plane with a z share: along z for straight arms, and
        still in that plane when cable tension has bent the arms (the 50 N case of Fig. 19)."""
        s = self.point.system
        tip = np.abs(np.concatenate([mode.shape[s.tip_dofs(a)[:3]] for a in range(s.n_arms)]).reshape(-1, 3)).sum(0)
        return bool(tip.sum() > 0 and tip[1] < 0.5 * tip.sum() and tip[2] > 0.1 * tip.sum())

    def as_dict(self) -> dict:
        arms = self.symmetric_bending("arms")
        arrays = self.symmetric_bending("arrays")
        return {
            "rigid_body_modes": self.n_rigid,
            "coupled": [m.as_dict() for m in self.coupled],
            "arms_symmetric_bending_hz": [m.frequency for m in arms],
            "arrays_symmetric_bending_hz": [m.frequency for m in arrays],
            "arrays_clamped_hz": self.arrays_clamped_hz.tolist(),
        }


def _elastic(system, point, basis, symmetric):
    freq, shapes = modes(reduce(system, point.q, point.lam, point.inputs, basis))
    keep = np.abs(freq) > RIGID_TOL_HZ
    return classify(system, point.q, freq[keep], shapes[:, keep], symmetric), int(np.sum(~keep))


@single_threaded
def modal_analysis(system: CMSRSystem, u: Inputs | None = None, *, n_modes: int = 24,
                   point: OperatingPoint | None = None) -> ModalAnalysis:
    """Equilibrium, linearization and the three modal analyses of the paper's Sec. 4."""
    point = operating_point(system, u) if point is None else point
    symmetric = _mirror_symmetric(point)
    coupled, n_rigid = _elastic(system, point, None, symmetric)
    arms, _ = _elastic(system, point, rigid_arrays_basis(system, point.q), symmetric)
    arrays, _ = (_elastic(system, point, rigid_arms_basis(system, point.q), symmetric)
                 if system.n_arrays else ([], 0))
    clamped = system.plate_modes.frequencies / (2 * np.pi) if system.n_arrays else np.zeros(0)
    return ModalAnalysis(coupled=coupled[:n_modes], arms_rigid_arrays=arms[:n_modes],
                         arrays_rigid_arms=arrays[:n_modes], arrays_clamped_hz=clamped, n_rigid=n_rigid,
                         point=point)


def _mirror_symmetric(point: OperatingPoint) -> bool:
    """Whether the operating point is its own mirror image (then modes split into symmetric and
    antisymmetric ones)."""
    S = mirror_matrix(point.system)
    return bool(np.allclose(S @ point.q, point.q, atol=1e-9))
