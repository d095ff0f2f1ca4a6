"""The closed loop on the plain-Python model API (model.md §12.5): CMSR and the arm controller (and
optionally a PD attitude controller on the base torque) exchanging values every communication
step as a co-simulation master does, with the one-step delay of a Jacobi master: the command of
step ``k`` is what the controller computed from the outputs of step ``k - 1``.

Also the open loop with tensions held, for comparison, and the identification of dominant poles
from a response (:func:`identify_poles`, the eigensystem realization algorithm of Juang & Pappa
1985 on the free response).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import ModelConfig
from ..simulation import Simulation, SimulationResult
from .controller import TipController

__all__ = ["AttitudePD", "closed_loop", "identify_poles", "open_loop"]


@dataclass(frozen=True)
class AttitudePD:
    """The PD attitude law of ``examples/attitude_controller.py`` (body-frame torque toward the
    identity attitude): ``τ = -Kp 2 sign(a0) (a1, a2, a3) - Kd ω``, made from the outputs at the
    start of a step and applied over the next one (its FMU's timing; zero over the first step)."""

    kp: float
    kd: float

    def torque(self, quaternion: np.ndarray, omega: np.ndarray) -> np.ndarray:
        sign = 1.0 if quaternion[0] >= 0.0 else -1.0
        return -self.kp * 2.0 * sign * np.asarray(quaternion[1:]) - self.kd * np.asarray(omega)


def closed_loop(cfg: ModelConfig, controller: TipController, stop_time: float, *,
                attitude: AttitudePD | None = None, targets: Callable[[float], np.ndarray] | None = None,
                simulation: Simulation | None = None) -> tuple[SimulationResult, np.ndarray]:
    """Run CMSR with ``controller`` (reset first) from the model's initial state to ``stop_time``
    at the controller's step; returns the outputs at every step ``(n_steps + 1)`` and the tension
    command applied over each step ``(n_steps, n_cables)``.  ``targets(t)``: the
    commanded tip targets at ``t`` (``(n_arms, 3)``, base frame; default the design's)."""
    controller.reset()
    sim = Simulation(cfg) if simulation is None else simulation
    read = [sim.output_names.index(name) for name in controller.inputs]

    def command(t: float, y: np.ndarray) -> np.ndarray:
        held = controller.tensions.copy()
        controller.update(y[read], None if targets is None else targets(t))
        return held

    return _run(sim, stop_time, controller.design.step, command, attitude)


def open_loop(cfg: ModelConfig, tensions: np.ndarray, stop_time: float, step: float, *,
              attitude: AttitudePD | None = None) -> tuple[SimulationResult, np.ndarray]:
    """CMSR from its initial state with the cable tensions held at ``tensions`` (and the attitude
    law, if given), sampled every ``step``: the comparison for :func:`closed_loop`."""
    held = np.asarray(tensions, dtype=float).reshape(cfg.arm.count, cfg.cables_per_arm)
    return _run(Simulation(cfg), stop_time, step, lambda t, y: held, attitude)


def _run(sim: Simulation, stop_time: float, h: float, command: Callable[[float, np.ndarray], np.ndarray],
         attitude: AttitudePD | None) -> tuple[SimulationResult, np.ndarray]:
    """The master: at every ``t_k = k h`` the outputs ``y_k``, the tensions ``command(t_k, y_k)``
    applied over the next step (a controller returns the command it made at ``t_(k-1)``), the
    attitude torque made from ``y_(k-1)``."""
    n = round(stop_time / h)
    if not np.isclose(n * h, stop_time, rtol=1e-9, atol=0.0):
        raise ValueError(f"stop_time {stop_time} is not a multiple of the step {h}")
    names = sim.output_names
    quaternion = [names.index(f"base.quaternion.a{k}") for k in range(4)]
    omega = [names.index(f"base.angular_velocity.{c}") for c in "xyz"]
    times, values, commands = np.arange(n + 1) * h, [], []
    torque = np.zeros(3)  # the attitude controller's output before its first step
    for k in range(n + 1):
        y = sim.output_vector()
        values.append(y)
        if k == n:
            break
        tensions = command(times[k], y)
        commands.append(np.asarray(tensions, dtype=float).ravel().copy())
        sim.set_inputs(tensions=tensions, base_torque=torque if attitude is not None else None)
        if attitude is not None:  # held over the next step, as its FMU does
            torque = attitude.torque(y[quaternion], y[omega])
        sim.advance(times[k + 1])
    return SimulationResult(list(names), times, np.array(values)), np.array(commands)


def identify_poles(signals: np.ndarray, step: float, order: int, *, rows: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Continuous poles (rad/s, ``order`` of them) of the free response ``signals (n_samples,
    n_channels)`` sampled at ``step``, and each pole's amplitude in the response (the norm of its
    share at the first sample): block Hankel matrices of the samples, their singular value
    decomposition truncated at ``order``, the shifted realization's eigenvalues ``λ`` mapped by
    ``ln(λ) / step`` (the eigensystem realization algorithm, Juang & Pappa 1985)."""
    y = np.asarray(signals, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    n, channels = y.shape
    rows = rows or n // 3
    cols = n - rows - 1
    if cols < order or rows * channels < order:
        raise ValueError(f"{n} samples are too few for {order} poles")
    H0 = np.vstack([y[i:i + cols].T for i in range(rows)])
    H1 = np.vstack([y[i + 1:i + 1 + cols].T for i in range(rows)])
    U, s, Vt = np.linalg.svd(H0, full_matrices=False)
    U, s, Vt = U[:, :order], s[:order], Vt[:order]
    root = np.sqrt(s)
    A = (U.T @ H1 @ Vt.T) / np.outer(root, root)
    output = U[:channels] * root  # y_k = output A^k start
    start = root * Vt[:, 0]
    lam, W = np.linalg.eig(A)
    amplitude = np.linalg.norm(output @ W, axis=0) * np.abs(np.linalg.solve(W, start))
    return np.log(lam.astype(complex)) / step, amplitude
