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

import hashlib
import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from .. import config as config_mod
from ..analysis.statespace import StateSpace, linearize
from ..analysis.statics import StaticsResult, inverse_statics, tension_names
from ..system import CMSRSystem
from .measurements import Layout, measurement_jacobian, measurements

__all__ = ["ControllerDesign", "DesignSettings", "DesignError", "design_controller", "model_digest"]

FORMAT = "cmsr-fmu arm controller design 1"
RIGID_TOLERANCE = 1e-9  # relative size of a rigid mode's B row / C column that counts as zero


class DesignError(ValueError):
    """The controller cannot be designed (names what and why)."""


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


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """Everything the runtime controller needs, as plain arrays (saved as JSON): the sampled
    design model ``(A, B, C)``, gains ``K`` (state), ``Kz`` (integral), the predictor gain ``L``,
    the feedforward ``Nx``, ``Nu``, the operating point (``tensions``, ``targets`` base frame
    ``(n_arms, 3)``, measurement ``m0``) and the model it was designed for."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    G: np.ndarray  # (n_cables, 2 modules n_arms): tensions of a unit bending pull of each module
    K: np.ndarray
    Kz: np.ndarray
    Ku: np.ndarray
    L: np.ndarray
    Nx: np.ndarray
    Nu: np.ndarray
    tensions: np.ndarray  # (n_arms, cables_per_arm) N
    targets: np.ndarray  # (n_arms, 3) m, base frame
    m0: np.ndarray
    step: float
    min_tension: float
    max_tension: float
    n_arms: int
    modules: int
    cables_per_module: int
    n_arrays: int
    model: str
    digest: str  # model_digest of the configuration designed for
    frequencies: np.ndarray = field(default_factory=lambda: np.zeros(0))  # Hz, the kept elastic modes
    settings: dict = field(default_factory=dict)

    _ARRAYS = ("A", "B", "C", "D", "G", "K", "Kz", "Ku", "L", "Nx", "Nu", "tensions", "targets", "m0",
               "frequencies")

    def __post_init__(self):
        for name in self._ARRAYS:
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def layout(self) -> Layout:
        return Layout(self.n_arms, self.modules, self.cables_per_module, self.n_arrays)

    @property
    def cables_per_arm(self) -> int:
        return self.tensions.shape[1]

    @property
    def input_names(self) -> list[str]:
        """The controller's inputs: the CMSR.fmu outputs it reads, then the tip targets."""
        return self.layout.outputs() + target_names(self.n_arms)

    @property
    def output_names(self) -> list[str]:
        """The controller's outputs: the CMSR.fmu inputs it drives."""
        return tension_names(self.n_arms, self.cables_per_arm)

    def loop_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The design loop (the design model as the plant, no saturation) as ``X⁺ = Φ X + Γ δp``,
        tips ``= H X``: state ``X = [x, x̂, z, v]`` (plant, estimate, integrals, bending pulls
        applied), ``δp`` the targets' offset from the operating point; the runtime law of
        :class:`~cmsr_fmu.control.controller.TipController` written as matrices."""
        n, nz, nv = self.A.shape[0], self.Kz.shape[1], self.G.shape[1]
        Cp = self.C[self.layout.slices()["position"]]
        BG = self.B @ self.G
        # x⁺ = A x + BG v;  x̂⁺ = A x̂ + BG v + L C (x - x̂);  z⁺ = z + h (δp - Cp x)
        # v⁺ = v - K (x̂⁺ - Nx δp) - Kz z⁺ - Ku (v - Nu δp)
        upper = np.block([[self.A, np.zeros((n, n + nz)), BG],
                          [self.L @ self.C, self.A - self.L @ self.C, np.zeros((n, nz)), BG],
                          [-self.step * Cp, np.zeros((nz, n)), np.eye(nz), np.zeros((nz, nv))]])
        upper_in = np.vstack([np.zeros((2 * n, nz)), self.step * np.eye(nz)])
        pick = np.hstack([np.zeros((nv, n)), self.K, self.Kz, np.zeros((nv, nv))])  # K x̂⁺ + Kz z⁺
        last = np.hstack([np.zeros((nv, 2 * n + nz)), np.eye(nv) - self.Ku])
        Phi = np.vstack([upper, last - pick @ np.vstack([upper, np.zeros((nv, upper.shape[1]))])])
        Gamma = np.vstack([upper_in, self.K @ self.Nx + self.Ku @ self.Nu
                           - pick @ np.vstack([upper_in, np.zeros((nv, nz))])])
        H = np.hstack([Cp, np.zeros((Cp.shape[0], n + nz + nv))])
        return Phi, Gamma, H

    def closed_loop_poles(self) -> np.ndarray:
        """Discrete poles of the design loop, by modulus, slowest first."""
        poles = np.linalg.eigvals(self.loop_matrices()[0])
        return poles[np.argsort(-np.abs(poles))]

    def step_response(self, offset: np.ndarray, samples: int) -> np.ndarray:
        """Tip positions ``(samples, 3 n_arms)`` (deviations) of the design loop after a step
        ``offset`` ``(n_arms, 3)`` of the targets at sample 0."""
        Phi, Gamma, H = self.loop_matrices()
        u = Gamma @ np.asarray(offset, dtype=float).ravel()
        X = np.zeros(Phi.shape[0])
        tips = np.empty((samples, H.shape[0]))
        for k in range(samples):
            tips[k] = H @ X
            X = Phi @ X + u
        return tips

    def dominant_poles(self, offset: np.ndarray, count: int = 4) -> list[dict]:
        """The ``count`` poles with the largest share in the tip response to a step ``offset`` of
        the targets (modal decomposition of the design loop; one of each conjugate pair): continuous
        frequency (Hz), damping ratio and amplitude (m)."""
        Phi, Gamma, H = self.loop_matrices()
        final = np.linalg.solve(np.eye(Phi.shape[0]) - Phi, Gamma @ np.asarray(offset, dtype=float).ravel())
        lam, W = np.linalg.eig(Phi)
        share = np.linalg.norm(H @ W, axis=0) * np.abs(np.linalg.solve(W, -final))
        s = np.log(lam.astype(complex)) / self.step
        keep = s.imag >= 0
        order = np.argsort(-share[keep])[:count]
        return [_pole(z, a) for z, a in zip(s[keep][order], share[keep][order], strict=True)]

    # ----- files -------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        data = {"format": FORMAT}
        for f in fields(self):
            value = getattr(self, f.name)
            data[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return data

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def from_dict(cls, data: dict) -> ControllerDesign:
        if data.get("format") != FORMAT:
            raise DesignError(f"not a controller design of this version (format {data.get('format')!r}, "
                              f"expected {FORMAT!r})")
        names = {f.name for f in fields(cls)}
        missing = names - set(data) - {"frequencies", "settings"}
        if missing:
            raise DesignError(f"controller design lacks {', '.join(sorted(missing))}")
        return cls(**{k: v for k, v in data.items() if k in names})

    @classmethod
    def load(cls, path: str | Path) -> ControllerDesign:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def check_model(self, cfg: config_mod.ModelConfig) -> list[str]:
        """How ``cfg`` differs from the model this design is for (empty: the same): structure
        first (arms, cables, arrays), then the parameter values."""
        problems = []
        if Layout.of(cfg) != self.layout:
            mine, theirs = self.layout, Layout.of(cfg)
            problems.append(f"structure: the design is for {mine.n_arms} arm(s) of {mine.modules} module(s) x "
                            f"{mine.cables_per_module} cables and {mine.n_arrays} array(s), the model has "
                            f"{theirs.n_arms} of {theirs.modules} x {theirs.cables_per_module} and {theirs.n_arrays}")
        elif model_digest(cfg) != self.digest:
            problems.append(f"parameters: the design is for another parameter set of {self.model!r} "
                            f"(model digest {self.digest}, this model {model_digest(cfg)}): its gains belong to "
                            "another operating point")
        return problems


def _pole(s: complex, amplitude: float) -> dict:
    return {"frequency_hz": float(abs(s) / (2 * np.pi)), "damping": float(-s.real / abs(s)),
            "amplitude_m": float(amplitude)}


def target_names(n_arms: int) -> list[str]:
    return [f"arm[{i}].tip.target.{c}" for i in range(1, n_arms + 1) for c in "xyz"]


def model_digest(cfg: config_mod.ModelConfig) -> str:
    """Digest of every parameter value that shapes the plant (the initial state, solver and
    simulation settings excluded: they do not change the linear plant)."""
    data = config_mod.to_dict(cfg)
    for key in ("solver", "simulation", "inputs", "name", "description"):
        data.pop(key, None)
    data.get("arm", {}).pop("initial_tip_velocity", None)
    data.get("arm", {}).pop("initial_velocity_pattern", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------------------
def _augmented(A, B, C, h, layout: Layout):
    """The regulator's plant: state ``[x; z; u]`` (the sampled plant, the integrators of the
    base-frame tip positions ``z⁺ = z - h C_p x`` and the bending pulls of the last sample), input
    the change of the pulls ``δ``: ``u⁺ = u + δ``, ``x⁺ = A x + B (u + δ)``."""
    n, nz, nu = A.shape[0], 3 * layout.n_arms, B.shape[1]
    Cp = C[layout.slices()["position"]]
    Aa = np.block([[A, np.zeros((n, nz)), B], [-h * Cp, np.eye(nz), np.zeros((nz, nu))],
                   [np.zeros((nu, n + nz)), np.eye(nu)]])
    Ba = np.vstack([B, np.zeros((nz, nu)), np.eye(nu)])
    return Aa, Ba


def _elastic_plant(ss: StateSpace, layout: Layout, n_kept: int) -> tuple[np.ndarray, ...]:
    """Continuous ``(A, B, C, D, m0)`` of the lowest ``n_kept`` elastic modes of the modal model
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
    return ss.A[np.ix_(keep, keep)], B[keep], Cm[:, keep], D, measurements(y0, layout)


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
    full = linearize(cfg, tensions=statics.tensions, system=system)
    ss = linearize(cfg, tensions=statics.tensions, system=system, n_modes=full.n_states // 2 - full.n_rigid)
    n_kept = int(np.sum(np.abs(ss.frequencies) < settings.max_frequency)) - ss.n_rigid
    if n_kept <= 0:
        raise DesignError(f"no elastic mode below max_frequency = {settings.max_frequency} Hz")
    Ac, Bc, C, D, m0 = _elastic_plant(ss, layout, n_kept)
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

    tips = statics.tips.copy()
    return ControllerDesign(A=A, B=B, C=C, D=D, G=G, K=K, Kz=Kz, Ku=Ku, L=L, Nx=Nx, Nu=Nu,
                            tensions=statics.tensions, targets=tips,
                            m0=m0, step=h, min_tension=settings.min_tension, max_tension=settings.max_tension,
                            n_arms=layout.n_arms, modules=layout.modules, cables_per_module=layout.cables_per_module,
                            n_arrays=layout.n_arrays, model=cfg.name, digest=model_digest(cfg),
                            frequencies=ss.frequencies[ss.n_rigid:], settings=_settings_dict(settings))


def _settings_dict(settings: DesignSettings) -> dict:
    return {f.name: getattr(settings, f.name) for f in fields(settings)}


def _riccati(A, B, Q, R, what: str) -> np.ndarray:
    try:
        P = sla.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the {what} Riccati equation has no stabilizing solution ({exc}): the design model is not "
                          "stabilizable/detectable with these inputs and measurements") from None
    if not np.all(np.isfinite(P)):
        raise DesignError(f"the {what} Riccati solution is not finite")
    return P

