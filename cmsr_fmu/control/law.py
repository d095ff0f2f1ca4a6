"""The designed arm control law as data (model.md §12.3-4): the sampled design model, the gains,
the observer and the operating point of :func:`cmsr_fmu.control.design.design_controller`, saved
as JSON, and the design loop as matrices (poles, step response, dominant poles).  numpy only: this
is what the controller FMU carries."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .measurements import Layout

__all__ = ["ControllerDesign", "DesignError", "model_digest", "target_names"]

FORMAT = "cmsr-fmu arm controller design 1"


class DesignError(ValueError):
    """The controller cannot be designed (names what and why)."""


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
    y0: np.ndarray  # the CMSR outputs the controller reads, at the operating point
    m0: np.ndarray  # their measurement vector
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

    _ARRAYS = ("A", "B", "C", "D", "G", "K", "Kz", "Ku", "L", "Nx", "Nu", "tensions", "targets", "y0", "m0",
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
        return self.layout.tension_inputs()

    def loop_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The design loop (the design model as the plant, no saturation) as ``X⁺ = Φ X + Γ δp``,
        tips ``= H X``: state ``X = [x, x̂, z, v, w]`` (plant, estimate, integrals, bending pulls
        applied, the pulls of the sample before, whose residual flexibility ``D`` the measured tips
        show), ``δp`` the targets' offset from the operating point; the runtime law of
        :class:`~cmsr_fmu.control.controller.TipController` written as matrices."""
        n, nz, nv = self.A.shape[0], self.Kz.shape[1], self.G.shape[1]
        rows = self.layout.slices()["position"]
        Cp, DGp = self.C[rows], self.D[rows] @ self.G
        BG = self.B @ self.G
        # x⁺ = A x + BG v;  x̂⁺ = A x̂ + BG v + L C (x - x̂);  z⁺ = z + h (δp - Cp x - Dp G w);  w⁺ = v
        # v⁺ = v - K (x̂⁺ - Nx δp) - Kz z⁺ - Ku (v - Nu δp)
        size = 2 * n + nz + 2 * nv
        upper = np.block([[self.A, np.zeros((n, n + nz)), BG, np.zeros((n, nv))],
                          [self.L @ self.C, self.A - self.L @ self.C, np.zeros((n, nz)), BG, np.zeros((n, nv))],
                          [-self.step * Cp, np.zeros((nz, n)), np.eye(nz), np.zeros((nz, nv)), -self.step * DGp]])
        upper_in = np.vstack([np.zeros((2 * n, nz)), self.step * np.eye(nz)])
        pick = np.hstack([np.zeros((nv, n)), self.K, self.Kz])  # K x̂⁺ + Kz z⁺
        pulls = np.hstack([np.zeros((nv, 2 * n + nz)), np.eye(nv) - self.Ku, np.zeros((nv, nv))]) - pick @ upper
        keep = np.hstack([np.zeros((nv, 2 * n + nz)), np.eye(nv), np.zeros((nv, nv))])
        Phi = np.vstack([upper, pulls, keep])
        Gamma = np.vstack([upper_in, self.K @ self.Nx + self.Ku @ self.Nu - pick @ upper_in, np.zeros((nv, nz))])
        H = np.hstack([Cp, np.zeros((len(rows), size - n - nv)), DGp])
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

    def check_model(self, cfg) -> list[str]:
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


def model_digest(cfg) -> str:
    """Digest of every parameter value that shapes the plant (the initial state, solver and
    simulation settings excluded: they do not change the linear plant)."""
    from .. import config as config_mod

    data = config_mod.to_dict(cfg)
    for key in ("solver", "simulation", "inputs", "name", "description"):
        data.pop(key, None)
    data.get("arm", {}).pop("initial_tip_velocity", None)
    data.get("arm", {}).pop("initial_velocity_pattern", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:12]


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
