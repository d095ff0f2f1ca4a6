"""Beating between arm and array modes: predictor and the paper's design rule
(model.md §11.6-7, the paper's Eq. 83-85 and Fig. 20).

Two component modes, an arm mode ``φ_m`` (computed with the arrays held rigid) and an array
mode ``φ_s`` (arms held rigid), both mass-normalized on the free-floating base, share no elastic
coordinate, so in the basis ``[φ_m, φ_s]`` the stiffness is ``diag(ω_m², ω_s²)`` and the mass
``[[1, μ], [μ, 1]]`` with the inertial coupling ``μ = φ_mᵀ M φ_s`` (through the base).  For
weak coupling the two coupled frequencies split by ``sqrt(ε² + Γ²)`` with the detuning
``ε = ω_s - ω_m`` and the coupling strength ``Γ = μ (ω_m + ω_s)/2``; energy started in the arm
mode beats into the array with period ``2π / sqrt(ε² + Γ²)`` and reaches at most the fraction
``Γ² / (ε² + Γ²)`` (the two-level formula).  The edge amplitude for given initial velocities
follows from the exact solution of that two-mode model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..config import ModelConfig, with_overrides
from ..system import CMSRSystem
from . import linear

BEATING_FRACTION = 0.25  # "beating": a quarter or more of the arm mode's energy can reach the array (|ε| <= √3 Γ)
WEAK_FRACTION = 0.1  # below this the exchange is negligible
MAX_DETUNING = 0.5  # pairs farther apart than 50 % of their mean frequency are not considered


@dataclass
class BeatingPair:
    """Prediction for one (arm mode, array mode) pair; frequencies in Hz, ε and Γ in rad/s."""

    arm_hz: float
    array_hz: float
    epsilon: float
    gamma: float
    coupling: float
    period: float
    energy_fraction: float
    edge_amplitude: float | None
    verdict: str

    def as_dict(self) -> dict:
        return {"arm_hz": self.arm_hz, "array_hz": self.array_hz, "epsilon": self.epsilon, "gamma": self.gamma,
                "coupling": self.coupling, "period_s": self.period, "energy_fraction": self.energy_fraction,
                "edge_amplitude_m": self.edge_amplitude, "verdict": self.verdict}


def verdict(fraction: float) -> str:
    if fraction >= BEATING_FRACTION:
        return "beating"
    return "weak exchange" if fraction >= WEAK_FRACTION else "no beating"


def two_mode_prediction(w_m: float, w_s: float, mu: float) -> tuple[float, float, float, float]:
    """``(ε, Γ, period, largest energy fraction)`` of two weakly coupled modes."""
    eps = w_s - w_m
    gamma = mu * 0.5 * (w_m + w_s)
    split = np.hypot(eps, gamma)
    return eps, gamma, 2 * np.pi / split, gamma**2 / split**2 if split > 0 else 1.0


def two_mode_response(w_m: float, w_s: float, mu: float, p0: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Coordinates ``c(t) (2, n_t)`` of the undamped two-mode model ``M2 c'' + K2 c = 0`` started
    from rest with modal momenta ``p0 = [φ_mᵀ M v0, φ_sᵀ M v0]`` (exact, by its eigenmodes)."""
    M2 = np.array([[1.0, mu], [mu, 1.0]])
    K2 = np.diag([w_m**2, w_s**2])
    w2, psi = sla.eigh(K2, M2)  # psiᵀ M2 psi = I
    w = np.sqrt(w2)
    modal_velocity = psi.T @ p0  # psiᵀ M2 c'(0) with M2 c'(0) = p0
    return psi @ (modal_velocity[:, None] * np.sin(np.outer(w, times)) / w[:, None])


def _edge_value(system: CMSRSystem, shape: np.ndarray) -> float:
    """Deflection of array 1's free-edge middle in a mode shape (per unit modal coordinate)."""
    return float(system.edge_deflections(shape)[0, 0])


def _tip_value(system: CMSRSystem, shape: np.ndarray) -> float:
    """Arm 1's tip displacement along its largest component in a mode shape."""
    tip = shape[system.tip_dofs(0)[:3]]
    return float(tip[np.argmax(np.abs(tip))])


def predict(analysis: linear.ModalAnalysis, v0: np.ndarray | None = None, *, duration: float | None = None
            ) -> list[BeatingPair]:
    """Beating predictions for every pair of symmetric arm and array bending modes closer than
    ``MAX_DETUNING``; with initial velocities ``v0`` also the array edge amplitude they cause."""
    system, q = analysis.point.system, analysis.point.q
    zero = np.zeros(system.n_q)
    M = system.iteration_matrices(q, zero, zero, np.zeros(system.n_c), system.make_inputs())[0]
    out = []
    for arm in analysis.symmetric_bending("arms"):
        for arr in analysis.symmetric_bending("arrays"):
            w_m, w_s = 2 * np.pi * arm.frequency, 2 * np.pi * arr.frequency
            if abs(w_s - w_m) > MAX_DETUNING * 0.5 * (w_m + w_s):
                continue
            # signs fixed so that Γ's sign is the model's, not the eigensolver's: the array mode with
            # a positive edge deflection, the arm mode with arm 1's tip moving toward + (largest component)
            phi_s = (np.sign(_edge_value(system, arr.shape)) or 1.0) * arr.shape
            phi_m = (np.sign(_tip_value(system, arm.shape)) or 1.0) * arm.shape
            mu = float(phi_m @ (M @ phi_s))
            eps, gamma, period, frac = two_mode_prediction(w_m, w_s, mu)
            amp = None
            if v0 is not None:
                p0 = np.array([phi_m @ (M @ v0), phi_s @ (M @ v0)])
                t = np.linspace(0.0, duration or 3 * period, 4000)
                amp = float(np.abs(two_mode_response(w_m, w_s, mu, p0, t)[1]).max() * _edge_value(system, phi_s))
            out.append(BeatingPair(arm_hz=arm.frequency, array_hz=arr.frequency, epsilon=eps, gamma=gamma,
                                   coupling=mu, period=period, energy_fraction=frac, edge_amplitude=amp,
                                   verdict=verdict(frac)))
    return out


def design_sweep(cfg: ModelConfig, key: str, values, *, tensions=None) -> list[dict]:
    """The paper's Fig. 20 flow chart over one parameter: for each value the arms' symmetric
    bending frequencies and the most dangerous arm/array pair (largest energy fraction) with its
    ε, fraction and verdict."""
    rows = []
    for value in values:
        c = with_overrides(cfg, {key: float(value)})
        system = CMSRSystem(c)
        u = system.make_inputs(tensions=c.tension_table() if tensions is None else tensions)
        analysis = linear.modal_analysis(system, u)
        pairs = predict(analysis)
        worst = max(pairs, key=lambda p: p.energy_fraction, default=None)
        rows.append({
            key: float(value),
            "arms_symmetric_bending_hz": [m.frequency for m in analysis.symmetric_bending("arms")[:2]],
            "arrays_symmetric_bending_hz": [m.frequency for m in analysis.symmetric_bending("arrays")[:2]],
            "closest_pair": worst.as_dict() if worst else None,
            "verdict": worst.verdict if worst else "no beating",
        })
    return rows
