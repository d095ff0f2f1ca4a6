"""Assembly of the CMSR equations of motion (model.md §3-9).

Coordinate layout ``x = [r0, a0 | eta (arrays) | q_node (8 per backbone node, arm by arm)]``.
Every physical part is a *group* of identical local kernels (one per element / body / cable
segment / constraint) acting on local coordinates gathered by an index table.  Residuals are
scattered with ``bincount``; the tangent matrices ``M = ∂r/∂dv``, ``C_t = ∂r/∂v`` and
``K_t = ∂(r + Φ_qᵀ λ)/∂q`` are the exact complex-step Jacobians of the same kernels,
assembled sparse, so a step costs O(number of elements).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from . import cache, compiled, plate
from . import constraints as con
from .components import backbone as bb
from .components import base as base_body
from .components import bodies, cables
from .config import ArrayConfig, ModelConfig
from .derivatives import STEP
from .rotations import E_matrix, G_matrix, axis_e1, cross, quat_conj, quat_mul, rotate

IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class Inputs:
    """FMU inputs, held constant over a step: cable tensions ``(n_arms, cables_per_arm)`` (N),
    base force (N) and torque (N m) in the body frame."""

    tensions: np.ndarray
    base_force: np.ndarray
    base_torque: np.ndarray
    load_scale: float = 1.0  # factor on the dead loads added with ``add_dead_load`` (load stepping)

    @cached_property
    def base_loaded(self) -> bool:
        """A base force or torque is applied (asked at every step: kept, as the record is immutable)."""
        return bool(self.base_force.any() or self.base_torque.any())

    def same_as(self, other: Inputs) -> bool:
        if other is self:  # held inputs: the same (immutable) record
            return True
        return (self.load_scale == other.load_scale and np.array_equal(self.tensions, other.tensions)
                and np.array_equal(self.base_force, other.base_force)
                and np.array_equal(self.base_torque, other.base_torque))


@dataclass(eq=False)
class ForceGroup:
    """Identical local kernels ``kernel(q_l, v_l, dv_l, *params) -> (..., n_loc)`` giving the
    residual contribution (inertia minus applied force) on local coordinates ``dofs``."""

    name: str
    dofs: np.ndarray  # (N, n_loc)
    kernel: Callable
    params: Callable[[Inputs], tuple]
    uses_v: bool = True
    uses_dv: bool = True
    # the compiled twin (cmsr_fmu/compiled/kernels.py): its kind and its parameters (N, n_p)
    compiled_kind: int | None = None
    packed: Callable[[Inputs], np.ndarray] | None = None
    # the items that contribute at inputs u (bool (N,)); the others are exactly zero there (a slack
    # cable segment): the compiled Newton iteration leaves them out, and a new Newton matrix gives
    # them zero blocks without evaluating their tangents.  None: all of them
    active: Callable[[Inputs], np.ndarray] | None = None

    def items(self, u: Inputs) -> slice | np.ndarray:
        """The items that contribute at inputs ``u`` (:attr:`active`): all of them, or their indices."""
        return slice(None) if self.active is None else np.flatnonzero(self.active(u))


@dataclass(eq=False)
class ConstraintGroup:
    """Identical constraint kernels ``kernel(q_l, *params) -> (Φ (..., m), Φ_q (..., m, n_loc))``."""

    name: str
    dofs: np.ndarray  # (N, n_loc)
    rows: np.ndarray  # (N, m) global constraint rows
    kernel: Callable
    params: tuple = ()
    compiled_kind: int | None = None  # the compiled twin and its parameters (N, n_p)
    packed: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PackedModel:
    """The groups as the compiled iteration takes them (cmsr_fmu/compiled/iteration.py): ``force =
    (kind, n_loc, n_par, count, dofs, params)``, ``cons = (kind, n_loc, n_rows, n_par, count, dofs,
    params)``, index tables and parameters flat, group after group; ``jac_size``: the number of
    entries of all ``Φ_q`` blocks; ``kernels``: the compiled iteration module."""

    force: tuple
    cons: tuple
    jac_size: int
    kernels: object

    @staticmethod
    def of(groups: list[ForceGroup], constraint_groups: list[ConstraintGroup], kernels, u: Inputs) -> PackedModel:
        cons = _table(constraint_groups, lambda c: c.compiled_kind, lambda c: c.dofs.shape[1],
                      lambda c: c.rows.shape[1], lambda c: c.packed.shape[1], lambda c: len(c.dofs))
        dofs = _index(np.concatenate([c.dofs.ravel() for c in constraint_groups] or [np.zeros(0)]))
        params = np.ascontiguousarray(np.concatenate([c.packed.ravel() for c in constraint_groups] or [np.zeros(0)]))
        jac_size = int(sum(c.rows.size * c.dofs.shape[1] for c in constraint_groups))
        return PackedModel(PackedModel._force(groups, u), (*cons, dofs, params), jac_size, kernels)

    def with_inputs(self, groups: list[ForceGroup], u: Inputs) -> PackedModel:
        return replace(self, force=PackedModel._force(groups, u))

    @staticmethod
    def _force(groups: list[ForceGroup], u: Inputs) -> tuple:
        """The force groups' table at inputs ``u``, with only their active items."""
        items = [g.items(u) for g in groups]
        dofs = [g.dofs[i] for g, i in zip(groups, items, strict=True)]
        params = [np.asarray(g.packed(u), dtype=float)[i] for g, i in zip(groups, items, strict=True)]
        table = _table(zip(groups, dofs, params, strict=True), lambda g: g[0].compiled_kind, lambda g: g[1].shape[1],
                       lambda g: g[2].shape[1], lambda g: len(g[1]))
        return (*table, _index(np.concatenate([d.ravel() for d in dofs] or [np.zeros(0)])),
                np.ascontiguousarray(np.concatenate([p.ravel() for p in params] or [np.zeros(0)])))


def _table(items, *columns) -> tuple[np.ndarray, ...]:
    """One int64 column per function of the items (the packed model's group tables)."""
    items = list(items)
    return tuple(np.array([col(g) for g in items], dtype=np.int64) for col in columns)


class BlockOperator:
    """A sparse matrix kept as its dense local blocks ``(rows (N, m), cols (N, n), data (N, m, n))``:
    products are scatter-adds of small batched mat-vecs, cheaper than building a CSR matrix
    when the blocks change every Newton iteration.  ``.T`` is the transposed operator;
    ``tocsr()`` assembles it for factorization.  ``kernels``: the compiled kernels, which then
    form the products."""

    def __init__(self, blocks, shape, assemble, transposed=False, kernels=None):
        self.blocks, self.shape, self._assemble, self._transposed = blocks, shape, assemble, transposed
        self._kernels = kernels

    @property
    def T(self) -> BlockOperator:
        return BlockOperator(self.blocks, self.shape[::-1], self._assemble, not self._transposed, self._kernels)

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        """Product with a vector ``(n,)`` or with the columns of ``(n, k)`` in one pass."""
        k = x.shape[1] if x.ndim == 2 else 1
        if self._kernels is not None:
            out = np.zeros((self.shape[0], k))
            x2 = np.ascontiguousarray(x.reshape(x.shape[0], k), dtype=float)
            for rows, cols, data in self.blocks:
                self._kernels.add_block_product(rows, cols, data, x2, self._transposed, out)
            return out if x.ndim == 2 else out[:, 0]
        out = np.zeros(self.shape[0] * k)
        for rows, cols, data in self.blocks:
            if self._transposed:
                loc, target = np.einsum("nij,ni...->nj...", data, x[rows]), cols
            else:
                loc, target = np.einsum("nij,nj...->ni...", data, x[cols]), rows
            index = (target.reshape(-1, 1) * k + np.arange(k)).ravel()
            out += np.bincount(index, weights=loc.ravel(), minlength=out.size)
        return out.reshape(self.shape[0], k) if x.ndim == 2 else out

    def tocsr(self) -> sp.csr_matrix:
        m = self._assemble(self.blocks, self.shape[::-1] if self._transposed else self.shape)
        return m.T.tocsr() if self._transposed else m

    def toarray(self) -> np.ndarray:
        return self.tocsr().toarray()


def _index(dofs) -> np.ndarray:
    """An index table as the compiled drivers take it (C-contiguous int64)."""
    return np.ascontiguousarray(dofs, dtype=np.int64)


def _spread(params: tuple) -> list:
    """Insert the complex-step perturbation axis after the item axis."""
    return [np.asarray(p)[:, None] for p in params]


def _local_jacobians(f: Callable, x: np.ndarray) -> np.ndarray:
    """``∂f/∂x`` of a kernel on ``x (N, n)`` -> ``(N, n_out, n)`` by complex step."""
    n = x.shape[-1]
    out = f(x[:, None, :] + (1j * STEP) * np.eye(n))
    return np.swapaxes(out.imag, -1, -2) / STEP


def _kernel_jacobians(kernel: Callable, local: list[np.ndarray], params: list, which: list[int]) -> list[np.ndarray]:
    """``∂kernel/∂(local[k])`` for every ``k`` in ``which`` (0: q, 1: v, 2: dv), each ``(N, n_out, n)``,
    by complex step in *one* kernel call: the perturbations of all differentiated arguments
    are stacked along the perturbation axis (the others held fixed)."""
    n = local[0].shape[-1]
    m = len(which)
    args = [np.repeat(a[:, None, :], m * n, axis=1).astype(complex) for a in local]
    for j, k in enumerate(which):
        args[k][:, j * n:(j + 1) * n, :] += (1j * STEP) * np.eye(n)
    out = kernel(*args, *params).imag / STEP  # (N, m n, n_out)
    return [np.swapaxes(out[:, j * n:(j + 1) * n, :], -1, -2) for j in range(m)]


def _constraint_product(c: ConstraintGroup, weights: np.ndarray, subscripts: str) -> Callable:
    """``x -> Φ_q(x)ᵀ λ`` or ``x -> Φ_q(x) v`` of a constraint group (for complex step)."""
    par = _spread(c.params)
    return lambda x: np.einsum(subscripts, c.kernel(x, *par)[1], weights[:, None])


@lru_cache(maxsize=16)
def _clamped_modes(ac: ArrayConfig) -> plate.PlateModes:
    """Plate modes depend only on the (frozen, hashable) array section of the config: computed
    once per distinct array and process (shared by every system built from it, e.g. the
    held-base copy) and kept across processes in the user cache, keyed by the plate's values
    and the plate code (a second FMU start does not solve the plate again)."""
    kw = dict(length=ac.length, width=ac.width, thickness=ac.thickness, density=ac.density, modulus=ac.E,
              poisson=ac.nu, n_span=ac.elements_span, n_chord=ac.elements_chord, n_modes=ac.n_modes)

    def solve() -> dict[str, np.ndarray]:
        modes = plate.clamped_plate_modes(**kw)
        return {"frequencies": modes.frequencies, "shapes": modes.shapes}

    key = {"plate": kw, "code": _PLATE_CODE}
    arrays = cache.cached_arrays("plate-modes", key, solve)
    return plate.PlateModes(frequencies=arrays["frequencies"], length=ac.length, width=ac.width,
                            thickness=ac.thickness, density=ac.density, modulus=ac.E, poisson=ac.nu,
                            n_span=ac.elements_span, n_chord=ac.elements_chord, shapes=arrays["shapes"])


_PLATE_CODE = hashlib.sha256(Path(plate.__file__).read_bytes()).hexdigest()[:16]


@dataclass(frozen=True)
class ArmLayout:
    """Node numbering of one arm (node 0 = root) and where its disks/connectors sit."""

    n_nodes: int
    element_length: float
    disk_nodes: tuple[int, ...]
    connector_nodes: tuple[int, ...]
    tip_node: int
    module_end_nodes: tuple[int, ...]
    cable_path_nodes: tuple[int, ...]  # root, every disk and connector, in order


def arm_layout(cfg: ModelConfig) -> ArmLayout:
    arm = cfg.arm
    intervals = arm.disks_per_module + 1
    per_module = intervals * arm.elements_per_interval
    n_nodes = arm.modules * per_module + 1
    disks = tuple(m * per_module + k * arm.elements_per_interval
                  for m in range(arm.modules) for k in range(1, intervals))
    ends = tuple((m + 1) * per_module for m in range(arm.modules))
    return ArmLayout(
        n_nodes=n_nodes,
        element_length=arm.module_length / per_module,
        disk_nodes=disks,
        connector_nodes=ends[:-1],
        tip_node=ends[-1],
        module_end_nodes=ends,
        cable_path_nodes=tuple(range(0, n_nodes, arm.elements_per_interval)),
    )


def cable_angles(n: int) -> np.ndarray:
    """Hole angles ``φ_c = π/2 + 2π c / n``: cable 0 at +z of the disk frame (model.md §9)."""
    return 0.5 * np.pi + 2.0 * np.pi * np.arange(n) / max(n, 1)


@dataclass(eq=False)
class CMSRSystem:
    """The assembled CMSR (model.md §3-9) for one configuration; see the module docstring."""

    cfg: ModelConfig
    groups: list[ForceGroup] = field(init=False)
    constraint_groups: list[ConstraintGroup] = field(init=False)

    def __post_init__(self):
        cfg = self.cfg
        self.kernels = compiled.load()  # None: the reference numpy kernels (compiled/__init__.py)
        self.iteration_kernels = compiled.iteration_kernels() if self.kernels is not None else None
        self.n_arms = cfg.arm.count
        self.layout = arm_layout(cfg)
        self._build_arrays()
        self.base_dofs = np.arange(7)
        self.eta_offset = 7
        self.node_offset = 7 + self.n_eta
        n_nodes = self.n_arms * self.layout.n_nodes
        self.node_dofs = self.node_offset + np.arange(8 * n_nodes).reshape(n_nodes, 8)
        self.n_q = self.node_offset + 8 * n_nodes
        # the base and every node as a rigid body: their position (n, 3) and quaternion (n, 4) dofs
        # (integrator protocol: the bodies whose rotation the kept Newton matrix follows)
        self.body_frames = (np.concatenate([[0], self.node_dofs[:, 0]])[:, None] + np.arange(3),
                            np.concatenate([[3], self.node_dofs[:, 3]])[:, None] + np.arange(4))
        # groups of like coordinates, each with its own scale in the Newton stop rule
        self.coordinate_groups = {
            "base.position": np.arange(3), "base.rotation": np.arange(3, 7),
            "arrays.modal": np.arange(self.eta_offset, self.node_offset),
            "nodes.position": self.node_dofs[:, :3].ravel(), "nodes.rotation": self.node_dofs[:, 3:7].ravel(),
            "nodes.strain": self.node_dofs[:, 7]}
        self.section = bb.BackboneSection.circular(
            modulus=cfg.arm.backbone.E, poisson=cfg.arm.backbone.nu,
            density=cfg.arm.backbone.density, diameter=cfg.arm.backbone.diameter)
        self.mounts = np.array([[cfg.arm.root_x, (k - 0.5 * (self.n_arms - 1)) * cfg.arm.root_spacing, 0.0]
                                for k in range(self.n_arms)])
        self.mount_quats = np.tile(IDENTITY_QUAT, (self.n_arms, 1))
        self.node_bodies = self._node_body_group()
        self.backbone, self.backbone_elastic = self._backbone_groups()
        self.cables = self._cable_group()
        self.groups = [self._base_group()]
        if self.n_arms:
            self.groups += [self.node_bodies, self.backbone, self.backbone_elastic]
        if self.cables is not None:
            self.groups.append(self.cables)
        self.dead_loads: list[ForceGroup] = []
        self._patterns: dict = {}
        self._packed: PackedModel | None = None
        self._with_inputs: tuple[Inputs, PackedModel] | None = None  # the last inputs' packed model
        self._static: PackedModel | None = None
        self._diagnostic_data: tuple | None = None  # the arguments of the compiled diagnostics
        self.constraint_groups = self._constraint_groups()
        # constraint rows that turn with a body (integrator protocol, with body_frames): a root clamp's
        # position and quaternion differences are global vectors, turned by the base's rotation
        clamps = [c.rows for c in self.constraint_groups if c.compiled_kind == compiled.ROOT_CLAMP]
        clamp_rows = np.concatenate(clamps) if clamps else np.zeros((0, 7), dtype=np.int64)
        self.turning_rows = (clamp_rows[:, :3], clamp_rows[:, 3:], np.zeros(len(clamp_rows), dtype=np.int64))
        self.n_c = sum(g.rows.size for g in self.constraint_groups)
        self._no_inputs = self.make_inputs()

    # ----- construction ------------------------------------------------------------------
    def node(self, arm: int, k: int) -> int:
        """Global node number of node ``k`` of arm ``arm``."""
        return arm * self.layout.n_nodes + k

    def _build_arrays(self) -> None:
        cfg, ac = self.cfg, self.cfg.array
        self.n_arrays = ac.count
        self.plate_modes = None
        inertia = []
        if ac.count:
            self.plate_modes = _clamped_modes(ac)
            self.edge_modes = self.plate_modes.deflection(self.plate_modes.edge_points())  # (3, n_modes)
            for k in range(ac.count):
                side = 1.0 if k == 0 else -1.0  # array 0 spans +y, array 1 spans -y (model.md §5)
                inertia.append(plate.array_inertia(
                    self.plate_modes, mount=np.array([0.0, side * ac.root_offset, 0.0]),
                    span=np.array([0.0, side, 0.0]), normal=np.array([0.0, 0.0, 1.0])))
        self.array_inertias = inertia
        self.n_modes = ac.n_modes if ac.count else 0
        self.n_eta = self.n_modes * ac.count
        b = cfg.base
        J_b = np.array(b.inertia, dtype=float)
        mass = b.mass + sum(ai.mass for ai in inertia)
        S = sum((ai.first_moment for ai in inertia), np.zeros(3))
        I_o = np.diag(J_b) + sum((ai.inertia for ai in inertia), np.zeros((3, 3)))
        P = np.hstack([ai.P for ai in inertia]) if inertia else np.zeros((3, 0))
        H = np.hstack([ai.H for ai in inertia]) if inertia else np.zeros((3, 0))
        k = np.concatenate([ai.stiffness for ai in inertia]) if inertia else np.zeros(0)
        c = 2.0 * ac.damping_ratio * np.sqrt(k)  # C0 = diag(2 ζ ω_j), model.md §5.4
        self.floating = base_body.FloatingBody(
            base_mass=b.mass, base_inertia=J_b, mass=mass, first_moment=S, inertia=I_o,
            P=P, H=H, modal_stiffness=k, modal_damping=c)
        self.Mb = self.floating.quasi_mass_matrix()

    def _base_group(self) -> ForceGroup:
        fb, Mb = self.floating, self.Mb

        def kernel(q, v, dv, force, torque):
            return base_body.floating_body_residual(q, v, dv, fb, Mb, force, torque)

        static = np.concatenate([np.zeros(6), Mb.ravel(), fb.modal_damping, fb.modal_stiffness])[None, :]

        def packed(u):
            row = static.copy()
            row[0, :3], row[0, 3:6] = u.base_force, u.base_torque
            return row

        return ForceGroup("base", _index(np.arange(7 + self.n_eta)[None, :]), kernel,
                          lambda u: (u.base_force[None, :], u.base_torque[None, :]), compiled_kind=compiled.BASE,
                          packed=packed)

    def _node_body_group(self) -> ForceGroup:
        """Disks, connectors and tip as rigid bodies, plus the lumped polar (and optionally
        bending) rotary inertia of the rod cross sections (model.md §6, §7)."""
        cfg, lay = self.cfg, self.layout
        n = lay.n_nodes
        mass = np.zeros(n)
        inertia = np.zeros((n, 3))
        sec = self.section
        half = 0.5 * lay.element_length
        inertia[:-1, 0] += sec.rho_Jp * half
        inertia[1:, 0] += sec.rho_Jp * half
        if cfg.arm.backbone.rotary_inertia:
            rho_I = 0.5 * sec.rho_Jp  # ρ I = ρ J_p / 2 for a circular section
            inertia[:-1, 1:] += rho_I * half
            inertia[1:, 1:] += rho_I * half
        for nodes, body in ((lay.disk_nodes, cfg.arm.disk), (lay.connector_nodes, cfg.arm.connector),
                            ((lay.tip_node,), cfg.arm.tip)):
            idx = list(nodes)
            mass[idx] += body.mass
            inertia[idx] += [body.inertia_axial, body.inertia_transverse, body.inertia_transverse]
        self.node_mass = np.tile(mass, self.n_arms)
        self.node_inertia = np.tile(inertia, (self.n_arms, 1))
        dofs = _index(self.node_dofs[:, :7])
        m, J = self.node_mass, self.node_inertia
        packed = np.column_stack([m, J])
        return ForceGroup("node bodies", dofs,
                          lambda q, v, dv, mm, jj: bodies.rigid_body_inertia_force(q, v, dv, mm, jj),
                          lambda u: (m, J), compiled_kind=compiled.NODE_BODIES, packed=lambda u: packed)

    def _backbone_groups(self) -> tuple[ForceGroup, ForceGroup]:
        """The rod elements (model.md §6): inertia (depends on q, v, dv) and elastic force (on q
        only), kept apart so that the damping and mass matrices differentiate the inertia alone."""
        lay = self.layout
        first = np.array([self.node(a, k) for a in range(self.n_arms) for k in range(lay.n_nodes - 1)], dtype=int)
        self.element_nodes = np.stack([first, first + 1], axis=1)
        dofs = _index(self.node_dofs[self.element_nodes].reshape(-1, 16))
        self.element_lengths = np.full(len(first), lay.element_length)
        sec = self.section
        lengths = self.element_lengths
        mass_par = np.column_stack([lengths, np.full_like(lengths, sec.rho_A)])
        elastic_par = np.column_stack([lengths] + [np.full_like(lengths, x) for x in (sec.EA, sec.EI, sec.GJ)])
        inertia = ForceGroup("backbone inertia", dofs,
                             lambda q, v, dv, length: bb.element_inertia_force(q, v, dv, length, sec),
                             lambda u: (lengths,), compiled_kind=compiled.BACKBONE_INERTIA, packed=lambda u: mass_par)
        elastic = ForceGroup("backbone elastic", dofs,
                             lambda q, v, dv, length: -bb.element_elastic_force(q, length, sec),
                             lambda u: (lengths,), uses_v=False, uses_dv=False,
                             compiled_kind=compiled.BACKBONE_ELASTIC, packed=lambda u: elastic_par)
        return inertia, elastic

    def _cable_group(self) -> ForceGroup | None:
        """One segment per pair of consecutive holes of every cable (model.md §9)."""
        cfg, lay = self.cfg, self.layout
        n_c = cfg.arm.cables_per_module
        if n_c == 0 or self.n_arms == 0:
            return None
        angles = cable_angles(n_c)
        seg_nodes, holes, cable_of_seg = [], [], []
        path = np.array(lay.cable_path_nodes)
        for a in range(self.n_arms):
            for m in range(cfg.arm.modules):
                last = int(np.searchsorted(path, lay.module_end_nodes[m]))
                for c in range(n_c):
                    cable = m * n_c + c
                    h = cables.hole_offset(cfg.arm.routing_radius, angles[c])
                    for i in range(last):
                        seg_nodes.append((self.node(a, path[i]), self.node(a, path[i + 1])))
                        holes.append(h)
                        cable_of_seg.append(a * cfg.cables_per_arm + cable)
        seg_nodes = np.array(seg_nodes)
        self.cable_segment_nodes = seg_nodes
        self.cable_holes = np.array(holes)
        self.cable_of_segment = np.array(cable_of_seg)
        dofs = _index(np.concatenate([self.node_dofs[seg_nodes[:, 0], :7], self.node_dofs[seg_nodes[:, 1], :7]],
                                     axis=1))
        holes_arr, which = self.cable_holes, self.cable_of_segment
        return ForceGroup("cables", dofs,
                          lambda q, v, dv, t, h: cables.segment_residual(q, t, h),
                          lambda u: (u.tensions.reshape(-1)[which], holes_arr),
                          uses_v=False, uses_dv=False, compiled_kind=compiled.CABLES,
                          packed=lambda u: np.column_stack([u.tensions.reshape(-1)[which], holes_arr]),
                          active=lambda u: u.tensions.reshape(-1)[which] != 0.0)  # slack segments: zero

    def _constraint_groups(self) -> list[ConstraintGroup]:
        groups = []
        row = 0

        def add(name, dofs, m, kernel, kind, params=()):
            nonlocal row
            if len(dofs) == 0:
                return
            rows = _index(row + np.arange(len(dofs) * m).reshape(len(dofs), m))
            row += rows.size
            packed = np.ascontiguousarray(np.hstack(params) if params else np.zeros((len(dofs), 0)), dtype=float)
            groups.append(ConstraintGroup(name, _index(dofs), rows, kernel, params, kind, packed))

        if self.cfg.base.fixed:
            ref = np.concatenate([np.zeros(3), IDENTITY_QUAT])[None, :]
            add("base fixed", self.base_dofs[None, :], 7, con.fixed_pose, compiled.FIXED_POSE, (ref,))
        else:
            add("base norm", self.base_dofs[None, 3:7], 1, con.unit_norm, compiled.UNIT_NORM)
        roots = [self.node(a, 0) for a in range(self.n_arms)]
        free = np.setdiff1d(np.arange(len(self.node_dofs)), roots)
        add("node norms", self.node_dofs[free, 3:7], 1, con.unit_norm, compiled.UNIT_NORM)
        clamp_dofs = np.concatenate([np.tile(self.base_dofs, (self.n_arms, 1)), self.node_dofs[roots, :7]],
                                    axis=1).astype(int)
        add("root clamps", clamp_dofs, 7, con.root_clamp, compiled.ROOT_CLAMP, (self.mounts, self.mount_quats))
        return groups

    def add_dead_load(self, arm: int, node: int, *, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)) -> None:
        """Apply a constant inertial force (N) and moment (N m) to a backbone node (tests,
        static studies).  The moment enters as the body torque ``A(a)ᵀ M``: ``Q_a = 2 Gᵀ Aᵀ M``
        (model.md §9); both are scaled by ``Inputs.load_scale``."""
        f = np.asarray(force, float)[None, :]
        m = np.asarray(moment, float)[None, :]

        def kernel(q, v, dv, scale, f, m):
            a = q[..., 3:7]
            torque = rotate(quat_conj(a), m)
            return -scale[..., None] * np.concatenate(
                [np.broadcast_to(f, q[..., :3].shape), 2.0 * np.einsum("...ji,...j->...i", G_matrix(a), torque)],
                axis=-1)

        group = ForceGroup(f"dead load arm {arm} node {node}", self.node_dofs[[self.node(arm, node)], :7], kernel,
                           lambda u: (np.array([u.load_scale]), f, m), uses_v=False, uses_dv=False)
        self.dead_loads.append(group)
        self.groups.append(group)

    # ----- inputs ---------------------------------------------------------------------------
    def make_inputs(self, tensions=None, base_force=None, base_torque=None) -> Inputs:
        t = np.zeros((self.n_arms, self.cfg.cables_per_arm)) if tensions is None else np.asarray(tensions, float)
        return Inputs(t.reshape(self.n_arms, self.cfg.cables_per_arm),
                      np.zeros(3) if base_force is None else np.asarray(base_force, float),
                      np.zeros(3) if base_torque is None else np.asarray(base_torque, float))

    # ----- residual and matrices (integrator protocol) -------------------------------------
    def _compiled(self, group):
        """The compiled kernels if ``group`` has a compiled twin and they are in use, else None."""
        return self.kernels if group.compiled_kind is not None else None

    def residual(self, q, v, dv, u: Inputs) -> np.ndarray:
        """``M(q) dv - Q(q, v, u)`` (n_q,)."""
        r = np.zeros(self.n_q)
        q, v, dv = (np.ascontiguousarray(x, dtype=float) for x in (q, v, dv))
        for g in self.groups:
            if (kern := self._compiled(g)) is not None:
                kern.add_group_residual(g.compiled_kind, q, v, dv, g.dofs, g.packed(u), r)
                continue
            loc = g.kernel(q[g.dofs], v[g.dofs], dv[g.dofs], *g.params(u))
            r += np.bincount(g.dofs.ravel(), weights=loc.ravel(), minlength=self.n_q)
        return r

    def packed_model(self, u: Inputs) -> PackedModel | None:
        """Every force and constraint group as flat arrays for the compiled Newton iteration
        (cmsr_fmu/compiled/iteration.py), with the parameters of inputs ``u``; None on the
        reference path or when a group has no compiled twin (a dead load)."""
        if self.kernels is None:
            return None
        if self._packed is None:
            if any(g.compiled_kind is None for g in self.groups):
                return None
            self._packed = PackedModel.of(self.groups, self.constraint_groups, self.iteration_kernels, u)
        if self._with_inputs is None or self._with_inputs[0] is not u:  # Inputs are immutable: one packing each
            self._with_inputs = (u, self._packed.with_inputs(self.groups, u))
        return self._with_inputs[1]

    def assemble(self, blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], shape,
                 compressed: str = "row") -> sp.csr_matrix | sp.csc_matrix:
        """Sparse matrix from dense local blocks ``(rows (N, m), cols (N, n), data (N, m, n))``, CSR
        or, with ``compressed="column"``, CSC.  The scatter pattern depends only on the index tables,
        so it is computed once per distinct block structure and reused (duplicates summed by
        ``bincount``): every matrix of one structure shares the same index arrays."""
        key = (shape, compressed, tuple((id(r), id(c), d.shape) for r, c, d in blocks))
        pattern = self._patterns.get(key)
        if pattern is None:
            rows = np.concatenate([np.broadcast_to(r[:, :, None], d.shape).ravel() for r, c, d in blocks])
            cols = np.concatenate([np.broadcast_to(c[:, None, :], d.shape).ravel() for r, c, d in blocks])
            major, minor, size = (rows, cols, shape[1]) if compressed == "row" else (cols, rows, shape[0])
            unique, slot = np.unique(major.astype(np.int64) * size + minor, return_inverse=True)
            indptr = np.searchsorted(unique // size, np.arange(shape[0 if compressed == "row" else 1] + 1))
            pattern = (slot, (unique % size).astype(np.int32), indptr.astype(np.int32), len(unique))
            self._patterns[key] = pattern
        slot, indices, indptr, nnz = pattern
        data = np.bincount(slot, weights=np.concatenate([d.ravel() for _, _, d in blocks]), minlength=nnz)
        matrix = sp.csr_matrix if compressed == "row" else sp.csc_matrix
        return matrix((data, indices, indptr), shape=shape)

    def iteration_blocks(self, q, v, dv, lam, u: Inputs):
        """The local blocks of the iteration matrices (integrator protocol, optional): ``force``, a list
        of ``(dofs, K_e, C_e, M_e)`` (``∂r/∂q`` with the λ-weighted constraint Hessian, ``∂r/∂v``,
        ``∂r/∂dv``, each ``(N, n, n)`` or None), and ``constraints``, a list of
        ``(rows, dofs, Φ_q,e, Z_e)``; exact (complex step of the kernels)."""
        q, v = (np.ascontiguousarray(x, dtype=float) for x in (q, v))
        constraints = [(c.rows, c.dofs, self._constraint_values(c, q)[1],
                        self._constraint_derivative(c, q, v[c.dofs], transpose=False))
                       for c in self.constraint_groups]
        return self._force_blocks(q, v, dv, lam, u), constraints

    def _force_blocks(self, q, v, dv, lam, u: Inputs) -> list[tuple]:
        """The ``force`` half of :meth:`iteration_blocks`."""
        force = []
        q, v, dv, lam = (np.ascontiguousarray(x, dtype=float) for x in (q, v, dv, lam))
        for g in self.groups:
            which = [0] + [1] * g.uses_v + [2] * g.uses_dv
            if (kern := self._compiled(g)) is not None:
                n, n_loc = g.dofs.shape
                items = g.items(u)  # inactive items (slack cable segments) have zero tangents: not evaluated
                dofs, params = g.dofs[items], g.packed(u)[items]
                tangents = np.empty((len(which), dofs.shape[0], n_loc, n_loc))
                # (a degenerate iterate, a zero length, gives NaN tangents, as numpy does: compiled/backbone_kernels.py)
                kern.group_jacobians(g.compiled_kind, q, v, dv, dofs, params, np.array(which), tangents)
                if g.active is None:
                    jacobians = tangents
                else:  # every item keeps its block: the Newton matrix's sparsity pattern is kept
                    jacobians = np.zeros((len(which), n, n_loc, n_loc))
                    jacobians[:, items] = tangents
            else:
                jacobians = _kernel_jacobians(g.kernel, [q[g.dofs], v[g.dofs], dv[g.dofs]], _spread(g.params(u)),
                                              which)
            by_argument = dict(zip(which, jacobians, strict=True))
            force.append((g.dofs, by_argument[0], by_argument.get(1), by_argument.get(2)))
        for c in self.constraint_groups:  # multiplier-weighted constraint Hessian (geometric stiffness)
            force.append((c.dofs, self._constraint_derivative(c, q, lam[c.rows], transpose=True), None, None))
        return force

    def iteration_matrices(self, q, v, dv, lam, u: Inputs):
        """``(M, C_t, K_t)`` sparse, exact (complex step of the kernels)."""
        force = self._force_blocks(q, v, dv, lam, u)
        shape = (self.n_q, self.n_q)
        return tuple(self.assemble([(dofs, dofs, b[k]) for dofs, *b in force if b[k] is not None], shape)
                     for k in (2, 1, 0))

    def _constraint_values(self, c: ConstraintGroup, q) -> tuple[np.ndarray, np.ndarray]:
        """``Φ`` (N, m) and ``Φ_q`` (N, m, n_loc) of one constraint group."""
        if (kern := self._compiled(c)) is None:
            return c.kernel(q[c.dofs], *c.params)
        phi, jac = np.empty(c.rows.shape), np.empty(c.rows.shape + c.dofs.shape[1:])
        kern.group_constraints(c.compiled_kind, np.ascontiguousarray(q, dtype=float), c.dofs, c.packed, phi, jac)
        return phi, jac

    def _constraint_derivative(self, c: ConstraintGroup, q, weights, transpose: bool) -> np.ndarray:
        """``∂(Φ_qᵀ w)/∂q`` (N, n_loc, n_loc) with ``transpose`` (``w`` (N, m)), else ``∂(Φ_q w)/∂q``
        (N, m, n_loc) (``w`` (N, n_loc)), exact by complex step."""
        if (kern := self._compiled(c)) is None:
            product = _constraint_product(c, weights, "...mi,...m->...i" if transpose else "...mi,...i->...m")
            return _local_jacobians(product, q[c.dofs])
        n, n_loc = c.dofs.shape
        out = np.empty((n, n_loc, n_loc) if transpose else (n, c.rows.shape[1], n_loc))
        kern.group_constraint_derivatives(c.compiled_kind, np.ascontiguousarray(q, dtype=float), c.dofs, c.packed,
                                          np.ascontiguousarray(weights, dtype=float), transpose, out)
        return out

    def constraint(self, q) -> np.ndarray:
        return self.constraint_terms(q)[0]

    def constraint_terms(self, q) -> tuple[np.ndarray, BlockOperator]:
        """``Φ(q)`` and ``Φ_q(q)`` (as a :class:`BlockOperator`) in one pass."""
        phi = np.zeros(self.n_c)
        blocks = []
        for c in self.constraint_groups:
            value, jac = self._constraint_values(c, q)
            phi[c.rows] = value
            blocks.append((c.rows, c.dofs, jac))
        return phi, BlockOperator(blocks, (self.n_c, self.n_q), self.assemble, kernels=self.kernels)

    def constraint_jacobian(self, q) -> sp.csr_matrix:
        return self.constraint_terms(q)[1].tocsr()

    def constraint_velocity_jacobian(self, q, v) -> sp.csr_matrix:
        """``Z = ∂(Φ_q v)/∂q`` (n_c, n_q)."""
        blocks = [(c.rows, c.dofs, self._constraint_derivative(c, q, v[c.dofs], transpose=False))
                  for c in self.constraint_groups]
        return self.assemble(blocks, (self.n_c, self.n_q))

    # ----- initial conditions (model.md §3, paper Fig. 7) ---------------------------------
    def generic_point(self, seed: int = 0) -> tuple:
        """``(q, v, dv, λ, u)`` random (near the initial positions, with positive cable tensions and
        base loads): an entry of the iteration matrices that is zero here is zero by structure
        (integrator protocol, optional: the Newton matrix's sparsity)."""
        rng = np.random.default_rng(seed)
        q = self.initial_positions() + 0.02 * rng.standard_normal(self.n_q)
        v, dv = rng.standard_normal((2, self.n_q))
        u = self.make_inputs(tensions=rng.uniform(0.5, 5.0, (self.n_arms, self.cfg.cables_per_arm)),
                             base_force=rng.standard_normal(3), base_torque=rng.standard_normal(3))
        return q, v, dv, rng.standard_normal(self.n_c), u

    def initial_positions(self) -> np.ndarray:
        """Base at the origin with identity attitude, arrays undeformed, arms straight along
        their mount axes with unstrained backbones."""
        q = np.zeros(self.n_q)
        q[3] = 1.0
        s = np.arange(self.layout.n_nodes) * self.layout.element_length
        for a in range(self.n_arms):
            axis = rotate(self.mount_quats[a], np.array([1.0, 0.0, 0.0]))
            for k in range(self.layout.n_nodes):
                d = self.node_dofs[self.node(a, k)]
                q[d[:3]] = self.mounts[a] + s[k] * axis
                q[d[3:7]] = quat_mul(q[3:7], self.mount_quats[a])
        return q

    def initial_velocities(self, q: np.ndarray) -> np.ndarray:
        """Base velocity/angular velocity from the config plus, per arm, a velocity field linear
        in arc length with the given tip velocity (relative to the base, base frame; arm ``k``
        gets ``(-1)^k`` of it in the 'opposite' pattern).  Not yet projected on the constraints."""
        cfg = self.cfg
        v = np.zeros(self.n_q)
        a0 = q[3:7]
        A0v = lambda x: rotate(a0, np.asarray(x, float))  # noqa: E731  base frame -> inertial
        V, Om = A0v(cfg.base.initial_velocity), A0v(cfg.base.initial_angular_velocity)
        v[:3] = V
        v[3:7] = 0.5 * E_matrix(a0).T @ Om
        L = cfg.arm.modules * cfg.arm.module_length
        s = np.arange(self.layout.n_nodes) * self.layout.element_length
        for a in range(self.n_arms):
            sign = (-1.0) ** a if cfg.arm.initial_velocity_pattern == "opposite" else 1.0
            v_tip = sign * A0v(cfg.arm.initial_tip_velocity)
            for k in range(self.layout.n_nodes):
                d = self.node_dofs[self.node(a, k)]
                r, qa = q[d[:3]], q[d[3:7]]
                t = axis_e1(qa)
                omega = Om + np.cross(t, v_tip) / L  # rotates the tangent by dv/ds
                v[d[:3]] = V + np.cross(Om, r - q[:3]) + v_tip * s[k] / L
                v[d[3:7]] = 0.5 * E_matrix(qa).T @ omega
                v[d[7]] = (t @ v_tip) / L
        return v

    # ----- diagnostics -----------------------------------------------------------------------
    def _arm_locals(self, q, v):
        """Element and node-body coordinates and velocities; ``v`` may carry leading axes."""
        e_dofs = self.backbone.dofs
        return q[e_dofs], v[..., e_dofs], q[self.node_dofs[:, :7]], v[..., self.node_dofs[:, :7]]

    def energies(self, q, v) -> dict[str, float]:
        """Kinetic and strain energies per component (J)."""
        n, fb = 7 + self.n_eta, self.floating
        if (model := self._static_model()) is not None:
            base_T, arrays_T, arrays_U = self.kernels.floating_body_energies(
                *(np.ascontiguousarray(x[:n], dtype=float) for x in (q, v)), self.Mb, fb.base_mass, fb.base_inertia,
                fb.modal_stiffness)
            arms_T, arms_U = model.kernels.arm_energies(model.force, *(np.ascontiguousarray(x, dtype=float)
                                                                       for x in (q, v)))
        else:
            base_T, arrays_T, arrays_U = base_body.floating_body_energies(q[:n], v[:n], fb, self.Mb)
            qe, ve, qn, vn = self._arm_locals(q, v)
            arms_T = float(np.sum(bb.element_kinetic_energy(qe, ve, self.element_lengths, self.section))
                           + np.sum(bodies.rigid_body_kinetic_energy(qn, vn, self.node_mass, self.node_inertia)))
            arms_U = float(np.sum(bb.element_strain_energy(qe, self.element_lengths, self.section)))
        out = {"base.kinetic": float(base_T), "arrays.kinetic": float(arrays_T), "arrays.elastic": float(arrays_U),
               "arms.kinetic": arms_T, "arms.strain": arms_U}
        out["base"] = out["base.kinetic"]
        out["arrays"] = out["arrays.kinetic"] + out["arrays.elastic"]
        out["arms"] = arms_T + arms_U
        out["total"] = out["base"] + out["arrays"] + out["arms"]
        return out

    def backbone_strain_energy_parts(self, q) -> dict[str, np.ndarray]:
        """The backbones' strain energy split into its axial, bending and torsion terms (J), each
        ``(...)`` for coordinates ``q (..., n_q)`` (many configurations in one call)."""
        qe = q[..., self.backbone.dofs]
        zero = dict(EA=0.0, EI=0.0, GJ=0.0)
        return {part: np.sum(bb.element_strain_energy(qe, self.element_lengths, replace(
                    self.section, **{**zero, key: getattr(self.section, key)})), axis=-1)
                for part, key in (("axial", "EA"), ("bending", "EI"), ("torsion", "GJ"))}

    def momentum(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """Total linear momentum and angular momentum about the inertial origin, each ``(..., 3)``
        for velocities ``v (..., n_q)`` (several velocity fields at the same ``q`` in one call)."""
        lin, ang = base_body.floating_body_momentum(q[:7 + self.n_eta], v[..., :7 + self.n_eta], self.Mb)
        qe, ve, qn, vn = self._arm_locals(q, v)
        pe, he = bb.element_momentum(qe, ve, self.element_lengths, self.section)
        pn, hn = bodies.rigid_body_momentum(qn, vn, self.node_mass, self.node_inertia)
        return lin + pe.sum(-2) + pn.sum(-2), ang + he.sum(-2) + hn.sum(-2)

    # ----- momentum (integrator protocol: momentum projection, docs/solver.md) ---------------
    def momentum_vector(self, q, v) -> np.ndarray:
        """``[L, H]`` (..., 6): :meth:`momentum` as one vector; linear in ``v (..., n_q)``."""
        model = self._static_model()
        if model is None:
            return np.concatenate(self.momentum(q, v), axis=-1)
        velocities = np.ascontiguousarray(np.reshape(v, (-1, self.n_q)), dtype=float)
        out = np.empty((velocities.shape[0], 6))
        model.kernels.momentum(model.force, np.ascontiguousarray(q, dtype=float), velocities, out)
        return out.reshape(np.shape(v)[:-1] + (6,))

    def diagnostics(self, q, v) -> np.ndarray | None:
        """The outputs computed from ``(q, v)`` in one compiled call (compiled/iteration.py
        ``diagnostics``), in output order: :meth:`body_angular_velocity`, :meth:`edge_deflections`,
        :meth:`energies` (the outputs' six), :meth:`momentum_vector` and :meth:`cable_lengths` (those
        of the model's outputs: none without arms or cables); None on the reference path."""
        if (model := self._static_model()) is None:
            return None
        if self._diagnostic_data is None:
            self._diagnostic_data = self._diagnostic_arguments()
        size, *arguments = self._diagnostic_data
        out = np.empty(size)
        model.kernels.diagnostics(model.force, *(np.ascontiguousarray(x, dtype=float) for x in (q, v)), *arguments,
                                  out)
        return out

    def _diagnostic_arguments(self) -> tuple:
        """``(size, base, edge, cable)`` of :meth:`diagnostics`, as the kernel takes them."""
        fb, cfg = self.floating, self.cfg
        real = np.ascontiguousarray
        base = (7 + self.n_eta, real(self.Mb, dtype=float), float(fb.base_mass), real(fb.base_inertia, dtype=float),
                real(fb.modal_stiffness, dtype=float))
        modes = self.edge_modes if self.n_arrays else np.zeros((3, 0))
        edge = (self.eta_offset, self.n_arrays, real(modes, dtype=float))
        if self.cables is None:
            cable = (np.zeros((0, 14), dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
        else:
            cable = (self.cables.dofs, real(self.cable_holes, dtype=float), _index(self.cable_of_segment))
        return 3 + 3 * self.n_arrays + 12 + self.n_arms * cfg.cables_per_arm, base, edge, cable  # as cable_lengths

    def _static_model(self) -> PackedModel | None:
        """The packed model without inputs, for what does not depend on them (momentum, energies)."""
        if self._static is None or self.kernels is None:
            self._static = self.packed_model(self._no_inputs)
        return self._static

    def rigid_velocity_basis(self, q) -> np.ndarray | None:
        """``(n_q, 6)``: the velocity fields of a rigid motion of the whole system, translation
        ``δV`` (columns 0-2) and rotation ``δΩ`` about the inertial origin (columns 3-5):
        ``dr = δV + δΩ x r`` at the base and every node, ``da = E(a)ᵀ δΩ / 2`` for every
        quaternion, no change in strains and modal coordinates.  They satisfy every velocity
        constraint (norms, root clamps), and ``momentum_vector(q, R x) = Rᵀ M R x``: the momentum is
        the kinetic energy's derivative along them.  None for a fixed base (momentum is then not
        conserved)."""
        if self.cfg.base.fixed:
            return None
        points, quats = self.body_frames
        basis = np.zeros((self.n_q, 6))
        if self.kernels is not None:
            self.iteration_kernels.rigid_velocity_basis(points, quats, np.ascontiguousarray(q, dtype=float), basis)
            return basis
        basis[points, np.arange(3)] = 1.0
        x, y, z = q[points].T
        for k, (i, j, a, b) in enumerate(((1, 2, z, y), (2, 0, x, z), (0, 1, y, x))):  # δΩ_k e_k x r
            basis[points[:, i], 3 + k] = -a
            basis[points[:, j], 3 + k] = b
        basis[quats, 3:] = 0.5 * np.swapaxes(E_matrix(q[quats]), -1, -2)
        return basis

    def momentum_step(self, q, v, momentum, rate1, coefficients) -> tuple[np.ndarray, np.ndarray] | None:
        """The integrator's momentum projection of one step in one compiled call (integrator
        protocol, optional): the target's recurrences from ``momentum = [p, p_a, F]`` with the new
        external rate ``rate1`` and ``coefficients = (α_m, α_f, γ, h)``, then ``v + R Λ⁻¹ (p+ - Rᵀ M v)``;
        returns the projected ``v`` and ``[p+, p_a+, F+]``.  None on the reference path (the
        integrator then forms both from :meth:`rigid_velocity_basis` and :meth:`momentum_vector`)."""
        if (model := self._static_model()) is None or self.cfg.base.fixed:
            return None
        momentum_new = np.empty((3, 6))
        projected = model.kernels.momentum_step(model.force, *self.body_frames, *(
            np.ascontiguousarray(x, dtype=float) for x in (q, v, momentum, rate1)), *coefficients, momentum_new)
        return projected, momentum_new

    def external_momentum_rate(self, q, u: Inputs) -> np.ndarray:
        """``[dL/dt, dH/dt]`` (6,) of the base force and torque (body frame, at the centroid)."""
        if not u.base_loaded:
            return np.zeros(6)
        force, torque = rotate(q[3:7], np.stack([u.base_force, u.base_torque]))
        return np.concatenate([force, cross(q[:3], force) + torque])

    def tip_dofs(self, arm: int) -> np.ndarray:
        return self.node_dofs[self.node(arm, self.layout.tip_node)]

    def edge_deflections(self, q) -> np.ndarray:
        """``(n_arrays, 3)``: transverse deflection at the middle of the free edge and at both
        free corners (model.md §5.5)."""
        if not self.n_arrays:
            return np.zeros((0, 3))
        eta = q[self.eta_offset:self.node_offset].reshape(self.n_arrays, self.n_modes)
        return eta @ self.edge_modes.T

    def cable_lengths(self, q) -> np.ndarray:
        """``(n_arms, cables_per_arm)`` path lengths through the holes (m)."""
        out = np.zeros(self.n_arms * self.cfg.cables_per_arm)
        if self.cables is not None and self.kernels is not None:
            self.kernels.add_cable_lengths(np.ascontiguousarray(q, dtype=float), self.cables.dofs, self.cable_holes,
                                           self.cable_of_segment, out)
        elif self.cables is not None:
            seg = cables.segment_length(q[self.cables.dofs], self.cable_holes)
            np.add.at(out, self.cable_of_segment, seg)
        return out.reshape(self.n_arms, self.cfg.cables_per_arm)

    def centers_of_mass(self, q) -> dict[str, tuple[float, np.ndarray]]:
        """``{component: (mass, centre of mass)}`` for ``base`` (with the undeformed arrays'
        share, as in the floating-frame kinetic energy), ``arms`` and ``total``; the backbone mass
        is integrated along the Hermite centerline (4-point Gauss, exact for the cubic)."""
        fb = self.floating
        eta = q[self.eta_offset:self.node_offset]
        base_first = fb.mass * q[:3] + rotate(q[3:7], fb.first_moment + fb.P @ eta)  # P η: arrays' deflection
        arm_mass = float(self.node_mass.sum() + self.section.rho_A * self.element_lengths.sum())
        arm_first = (self.node_mass[:, None] * q[self.node_dofs[:, :3]]).sum(0)
        if self.n_arms:
            xi, w = np.polynomial.legendre.leggauss(4)
            pts = bb.centerline(q[self.backbone.dofs], self.element_lengths, 0.5 * (xi + 1.0))
            arm_first = arm_first + self.section.rho_A * np.einsum("e,g,egi->i", self.element_lengths, 0.5 * w, pts)
        m_tot = fb.mass + arm_mass
        return {"base": (fb.mass, base_first / fb.mass),
                "arms": (arm_mass, arm_first / arm_mass if arm_mass else np.zeros(3)),
                "total": (m_tot, (base_first + arm_first) / m_tot)}

    def body_angular_velocity(self, q, v) -> np.ndarray:
        return bodies.body_angular_velocity(q[3:7], v[3:7])

    def tip_quaternion(self, q, arm: int) -> np.ndarray:
        """Tip orientation relative to the base frame would be ``a0* ⊗ a_tip``; this is the
        inertial one."""
        return q[self.tip_dofs(arm)[3:7]]
