"""The reference arm controller designed from the linear plant (model.md §12.3): LQG with
integral action about an inverse-statics operating point, discrete at the communication step.

1. **Operating point**: the tensions ``T*`` of :func:`~cmsr_fmu.analysis.statics.inverse_statics`
   that hold the targeted tips at their targets (every tension at least the pretension floor,
   at most the maximum); untargeted arms stay at the floor, and their tips at that pose are their
   targets.
2. **Plant**: :func:`~cmsr_fmu.analysis.statespace.linearize` at ``T*`` in modal coordinates,
   the elastic modes below ``max_frequency`` kept; the six rigid-body modes are dropped: cable
   tensions are internal forces (no generalized force on a rigid motion, ``B`` rows zero) and the
   base-frame measurements do not see a rigid motion (``C`` columns zero), both checked.  Zero-order
   hold at the sample time ``h``: ``x⁺ = A x + B u``, ``m = C x`` (deviations from the point).
3. **Integral action** on every arm's base-frame tip position: ``z⁺ = z + h (p* - p)``.
4. **LQR** on ``[x; z]`` (``scipy.linalg.solve_discrete_are``), Bryson's weights: tip
   position ``/ tip_scale²``, tip velocity ``/ velocity_scale²``, array edge deflections
   ``/ edge_scale²`` (the coupled arm/array modes that beat), integral ``/ (tip_scale·integral_time)²``,
   tensions ``/ tension_scale²``.
5. **Kalman predictor** (steady state, same Riccati solver): process noise on the tensions
   (``tension_noise`` N) plus a small white acceleration of every mode, measurement noise
   ``position_noise``, ``velocity_noise``, ``edge_noise``.  The prediction form ``x̂(k+1|k)``
   makes the command of step ``k+1`` from the measurements of step ``k``: no direct feedthrough,
   the one-step delay of a co-simulation master is part of the design.
6. **Feedforward** for a commanded target ``p* + δp``: the steady state ``(x_ss, u_ss)`` of the
   sampled plant with ``C_p x_ss = δp`` and the least-squares ``u_ss`` (minimum norm, as the
   inverse statics chooses).

The runtime law, saturation and anti-windup are in :mod:`cmsr_fmu.control.controller`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import scipy.linalg as sla

from .. import config as config_mod
from ..analysis.statespace import StateSpace, linearize
from ..analysis.statics import StaticsResult, inverse_statics
from ..system import CMSRSystem
from .law import ControllerDesign, DesignError, _augmented, model_digest
from .measurements import Layout, measurement_jacobian, measurements

__all__ = ["DesignSettings", "design_controller"]

RIGID_TOLERANCE = 1e-9  # relative size of a rigid mode's B row that counts as zero

@dataclass(frozen=True)
class DesignSettings:
    """The designer's choices; every one has a unit and a reason (docs/control.md)."""

    step: float = 0.01  # s: sample time = the master's communication step
    max_frequency: float = 10.0  # Hz: elastic modes kept in the design model (the rest: residual flexibility)
    min_tension: float = 5.0  # N: pretension floor of the operating point (every cable can pull less)
    max_tension: float = 100.0  # N: the largest tension a cable and its motor take
    tip_scale: float = 0.005  # m: tip position error across the arm of unit cost
    axial_scale: float = 0.05  # m: tip position error along the arm of unit cost
    velocity_scale: float = 0.05  # m/s: tip velocity of unit cost
    edge_scale: float = 0.002  # m: array edge deflection of unit cost
    integral_time: float = 2.0  # s: the integral of the tip error of unit cost is its scale times this
    tension_scale: float = 50.0  # N: bending pull of unit cost
    tension_rate_scale: float = 200.0  # N/s: slew of the bending pull of unit cost (the loop's roll-off)
    tension_noise: float = 2.0  # N: process noise on every tension (model error)
    mode_noise: float = 1e-3  # modal acceleration noise, relative to the tension noise's
    position_noise: float = 1e-4  # m
    velocity_noise: float = 1e-3  # m/s
    bend_noise: float = 1e-5  # m: cable lengths, each module's mean removed (motor encoders)
    edge_noise: float = 1e-4  # m

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value > 0) and f.name != "min_tension":
                raise DesignError(f"{f.name} = {value!r}: must be a finite number > 0")
        if not (np.isfinite(self.min_tension) and 0 <= self.min_tension < self.max_tension):
            raise DesignError(f"min_tension = {self.min_tension!r}: need 0 <= min_tension < max_tension "
                              f"= {self.max_tension!r} N")


def _elastic_plant(ss: StateSpace, layout: Layout, n_kept: int) -> tuple[np.ndarray, ...]:
    """Continuous ``(A, B, C, D, y0)`` of the lowest ``n_kept`` elastic modes of the modal model
    ``ss`` (all modes) with the base-frame measurements and the tension inputs.  ``D`` is the
    residual flexibility of the modes left out (their quasi-static response ``C_d K_dd⁻¹ B_d``):
    the cable lengths see the stiff axial and local modes as an instantaneous compliance, which a
    loop closed at the sample rate must not ignore.  Checks that the rigid modes are
    uncontrollable by the cables and unseen by the measurements."""
    rows = [ss.output_index(n) for n in layout.outputs()]
    y0 = ss.x0_outputs[rows]
    Cm = measurement_jacobian(y0, layout) @ ss.C[rows]
    B = ss.B[:, :ss.n_inputs - 6]  # the tension inputs (the base force and torque follow them)
    n, r = ss.n_states // 2, ss.n_rigid
    rigid = np.r_[np.arange(r), n + np.arange(r)]
    if r and (np.abs(B[rigid]).max() > RIGID_TOLERANCE * np.abs(B).max()
              or np.abs(Cm[:, rigid]).max() > 1e-7 * np.abs(Cm).max()):
        raise DesignError("the rigid-body modes are not decoupled from the cables and the base-frame measurements "
                          f"(|B| {np.abs(B[rigid]).max():.2e}, |C| {np.abs(Cm[:, rigid]).max():.2e}): the "
                          "operating point is not an equilibrium of the free robot")
    kept = r + np.arange(n_kept)
    dropped = np.arange(r + n_kept, n)
    keep = np.r_[kept, n + kept]
    Kdd = ss.stiffness[np.ix_(dropped, dropped)]
    D = Cm[:, dropped] @ np.linalg.solve(Kdd, B[n + dropped]) if dropped.size else np.zeros((len(rows), B.shape[1]))
    return ss.A[np.ix_(keep, keep)], B[keep], Cm[:, keep], D, y0


def bending_map(layout: Layout) -> np.ndarray:
    """``G (n_arms cables_per_arm, 2 n_arms modules)``: the tensions of a unit bending pull of
    each module toward its y and z axes, ``ΔT_c = (2/n) (v_y cos φ_c + v_z sin φ_c)`` on its ``n``
    cables (hole angles ``φ_c`` of model.md §9): a moment ``ρ v`` on the module with no change of
    the cables' total (no axial load).  The regulator acts through these; the axial and the
    higher (saddle) tension patterns stay at the operating point's."""
    n = layout.cables_per_module
    phi = 0.5 * np.pi + 2.0 * np.pi * np.arange(n) / n
    module = (2.0 / n) * np.column_stack([np.cos(phi), np.sin(phi)])
    return sla.block_diag(*[module] * (layout.n_arms * layout.modules))


def _arm_axes(system: CMSRSystem, tips: np.ndarray) -> list[np.ndarray]:
    """Unit vectors from each arm's root to its tip at the operating point (base frame)."""
    return [(tip - root) / np.linalg.norm(tip - root) for root, tip in zip(system.mounts, tips, strict=True)]


def _tip_weights(system: CMSRSystem, tips: np.ndarray, transverse: float, axial: float) -> np.ndarray:
    """Block-diagonal weight ``(3 n_arms)²`` of the base-frame tip positions: ``1/transverse²``
    across each arm and ``1/axial²`` along it (from its root to its tip at the operating point):
    along the arm the cables have little authority (the backbone's axial stiffness), and a large
    bend moves the tip along the axis by geometry alone (the chord shortens), which a linear
    design must not chase."""
    blocks = []
    for a in _arm_axes(system, tips):
        blocks.append((np.eye(3) - np.outer(a, a)) / transverse**2 + np.outer(a, a) / axial**2)
    return sla.block_diag(*blocks)


def _sampled(A, B, h):
    """Zero-order hold: ``expm([[A, B], [0, 0]] h)``."""
    n, m = B.shape
    E = sla.expm(np.block([[A, B], [np.zeros((m, n)), np.zeros((m, m))]]) * h)
    return E[:n, :n], E[:n, n:]


def design_controller(cfg: config_mod.ModelConfig, targets: dict[int, object], settings: DesignSettings | None = None,
                      *, system: CMSRSystem | None = None, statics: StaticsResult | None = None) -> ControllerDesign:
    """Design the reference controller for tip ``targets`` ``{arm index (0-based): (x, y, z)}``
    (base frame) of the model ``cfg``; see the module docstring.  Raises
    :class:`~cmsr_fmu.analysis.statics.UnreachableTarget` if a target is out of reach within the
    tension bounds, :class:`DesignError` if the plant cannot be controlled as designed."""
    settings = DesignSettings() if settings is None else settings
    if cfg.arm.count == 0 or cfg.cables_per_arm == 0:
        raise DesignError("the model has no cable-driven arms to control")
    system = CMSRSystem(cfg) if system is None else system
    if statics is None:
        statics = inverse_statics(system, targets, min_tension=settings.min_tension, max_tension=settings.max_tension)
    layout = Layout.of(cfg)
    ss = linearize(cfg, tensions=statics.tensions, system=system, n_modes="all")
    n_kept = int(np.sum(np.abs(ss.frequencies) < settings.max_frequency)) - ss.n_rigid
    if n_kept <= 0:
        raise DesignError(f"no elastic mode below max_frequency = {settings.max_frequency} Hz")
    Ac, Bc, C, D, y0 = _elastic_plant(ss, layout, n_kept)
    h = settings.step
    A, B = _sampled(Ac, Bc, h)
    G = bending_map(layout)
    Bv = B @ G  # the plant seen by the regulator: module bending pulls instead of single tensions
    n, n_u, n_m = A.shape[0], G.shape[1], C.shape[0]

    # LQR on [x; z; u]: the tension change per sample is the regulator's input
    rows = layout.slices()
    pos, vel, edges = rows["position"], rows["velocity"], rows["edge"]
    along = _tip_weights(system, statics.tips, settings.tip_scale, settings.axial_scale)
    Q = (C[pos].T @ along @ C[pos] + C[vel].T @ C[vel] / settings.velocity_scale**2
         + C[edges].T @ C[edges] / settings.edge_scale**2)
    Aa, Ba = _augmented(A, Bv, C, h, layout)
    Qa = sla.block_diag(Q, along / settings.integral_time**2, np.eye(n_u) / settings.tension_scale**2)
    Qa += 1e-12 * np.trace(Qa) / Qa.shape[0] * np.eye(Qa.shape[0])  # every mode weighted a little
    R = np.eye(n_u) / (settings.tension_rate_scale * h) ** 2
    P = _riccati(Aa, Ba, Qa, R, "regulator")
    gain = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    nz = 3 * layout.n_arms
    K, Kz, Ku = gain[:, :n], gain[:, n:n + nz], gain[:, n + nz:]

    # Kalman predictor: x̂⁺ = A x̂ + B u + L (m - C x̂)
    W = settings.tension_noise**2 * (B @ B.T)
    W += (settings.mode_noise * np.abs(W).max()) * np.eye(n)
    noise = np.zeros(n_m)
    for kind in ("position", "velocity", "bend", "edge"):
        noise[rows[kind]] = getattr(settings, f"{kind}_noise") ** 2
    V = np.diag(noise)
    axial_noise = settings.position_noise * settings.axial_scale / settings.tip_scale
    V[np.ix_(pos, pos)] = np.linalg.inv(_tip_weights(system, statics.tips, settings.position_noise, axial_noise))
    S = _riccati(A.T, C.T, W, V, "predictor")
    L = A @ S @ C.T @ np.linalg.inv(C @ S @ C.T + V)

    # feedforward: x_ss = A x_ss + B u_ss, C_p x_ss = δp, u_ss of least norm
    to_state = np.linalg.solve(np.eye(n) - A, Bv)
    Nu = np.linalg.pinv(C[pos] @ to_state)
    Nx = to_state @ Nu

    tips = statics.tips.copy()  # the untargeted arms' tips at the operating point; the targets as asked
    for arm, target in statics.targets.items():
        tips[arm] = target
    return ControllerDesign(A=A, B=B, C=C, D=D, G=G, K=K, Kz=Kz, Ku=Ku, L=L, Nx=Nx, Nu=Nu,
                            tensions=statics.tensions, targets=tips,
                            y0=y0, m0=measurements(y0, layout), step=h, min_tension=settings.min_tension,
                            max_tension=settings.max_tension,
                            n_arms=layout.n_arms, modules=layout.modules, cables_per_module=layout.cables_per_module,
                            n_arrays=layout.n_arrays, model=cfg.name, digest=model_digest(cfg),
                            frequencies=ss.frequencies[ss.n_rigid:ss.n_rigid + n_kept],
                            settings=asdict(settings))


def _riccati(A, B, Q, R, what: str) -> np.ndarray:
    try:
        P = sla.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the {what} Riccati equation has no stabilizing solution ({exc}): the design model is not "
                          "stabilizable/detectable with these inputs and measurements") from None
    if not np.all(np.isfinite(P)):
        raise DesignError(f"the {what} Riccati solution is not finite")
    return P

