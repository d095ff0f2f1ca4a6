"""The reference arm controller at run time (model.md §12.4): one sample per communication step,
plain numpy, no model inside (what the controller FMU runs, and what an FMPy loop calls).

At sample ``k`` the controller holds the command ``u_k`` (what it outputs over ``[t_k, t_k+h]``)
and receives the CMSR outputs ``y_k`` and the targets ``p*_k``; :meth:`TipController.update`
makes the command of the next sample:

    m_k = measurements(y_k) - m0                          (base frame, measurements.py)
    x̂⁺ = A x̂ + B (u_k - T*) + L (m_k - C x̂)               (Kalman predictor, the applied u_k)
    z⁺ = z + h (p*_k - p_k)      for every arm none of whose cables saturated at k (anti-windup)
    v  = T* + Nu δp - K (x̂⁺ - Nx δp) - Kz z⁺,   δp = p*_k - p*_design
    u_{k+1} = clip(v, 0, T_max)                           (saturation)

The bias is the operating point's tensions ``T*``; saturation keeps every tension in
``[0, T_max]``; anti-windup is conditional integration (an arm's integrators hold while one of
its cables is saturated) plus the applied, saturated command in the predictor.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from .law import ControllerDesign, target_names
from .measurements import measurements

__all__ = ["ControllerInputError", "TipController", "OPERATING_RADIUS"]

LOGGER = logging.getLogger("cmsr_fmu.control")
OPERATING_RADIUS = 0.05  # m: a target farther than this from the design's is outside the linear design's reach


class ControllerInputError(ValueError):
    """A measurement or target the controller cannot use (names the variable and why)."""


class TipController:
    """Runtime of a :class:`ControllerDesign`: ``tensions`` (the current command), ``update(y)``."""

    def __init__(self, design: ControllerDesign, *, warn=None):
        self.design = design
        self.inputs = design.layout.outputs()
        self._positions = design.layout.slices()["position"]
        self.target_inputs = target_names(design.n_arms)
        self._warn = warn or LOGGER.warning
        self._warned: set[str] = set()
        self.max_tension = float(design.max_tension)  # the saturation (a master may lower it)
        self.reset()

    def reset(self) -> None:
        d = self.design
        self.estimate = np.zeros(d.A.shape[0])
        self.integral = np.zeros(d.Kz.shape[1])
        self.command = np.clip(d.tensions.ravel().copy(), 0.0, self.max_tension)
        self.pull = np.zeros(d.G.shape[1])  # the command in module bending pulls, applied part
        self.saturated = np.zeros(self.command.size, dtype=bool)
        self.previous = np.zeros(self.command.size)  # the command before the current one, less the bias
        self.samples = 0

    @property
    def tensions(self) -> np.ndarray:
        """The command of the current sample, ``(n_arms, cables_per_arm)`` N."""
        return self.command.reshape(self.design.tensions.shape)

    def outputs(self) -> dict[str, float]:
        """The command under the CMSR.fmu input names (``arm[i].cable[j].tension``)."""
        return dict(zip(self.design.output_names, self.command.tolist(), strict=True))

    def measurement_vector(self, y) -> np.ndarray:
        """The CMSR outputs the controller reads, as a vector: from a mapping by name or a vector
        in :attr:`inputs` order; a missing or non-finite one is a :class:`ControllerInputError`."""
        if isinstance(y, Mapping):
            missing = [n for n in self.inputs if n not in y]
            if missing:
                raise ControllerInputError(f"the controller reads {', '.join(missing[:4])}"
                                           + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
                                           + ": not among the outputs given (a CMSR build of another structure?)")
            y = np.array([y[n] for n in self.inputs], dtype=float)
        y = np.asarray(y, dtype=float)
        if y.shape != (len(self.inputs),):
            raise ControllerInputError(f"expected {len(self.inputs)} measured outputs, got shape {y.shape}")
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            raise ControllerInputError(f"{self.inputs[bad[0]]} = {y[bad[0]]!r}: must be finite")
        return y

    def target_vector(self, targets) -> np.ndarray:
        """``(n_arms * 3,)`` base-frame targets: the design's for ``None``, else a table
        ``(n_arms, 3)`` or a mapping ``{"arm[i].tip.target.x": value}`` (missing: the design's)."""
        d = self.design
        if targets is None:
            return d.targets.ravel().copy()
        if isinstance(targets, Mapping):
            out = d.targets.ravel().copy()
            for name, value in targets.items():
                if name not in self.target_inputs:
                    raise ControllerInputError(f"{name!r} is not a target input ({self.target_inputs[0]} ...)")
                out[self.target_inputs.index(name)] = float(value)
        else:
            out = np.asarray(targets, dtype=float).reshape(-1)
            if out.size != d.targets.size:
                raise ControllerInputError(f"expected {d.targets.size} target coordinates, got {out.size}")
        bad = np.flatnonzero(~np.isfinite(out))
        if bad.size:
            raise ControllerInputError(f"{self.target_inputs[bad[0]]} = {out[bad[0]]!r}: must be finite")
        self._check_reach(out)
        return out

    def _check_reach(self, targets: np.ndarray) -> None:
        """Warn once per arm when a commanded target leaves the neighbourhood of the design's
        operating point, where its gains and feedforward were made."""
        d = self.design
        offset = np.linalg.norm((targets - d.targets.ravel()).reshape(-1, 3), axis=1)
        for arm in np.flatnonzero(offset > OPERATING_RADIUS):
            key = f"reach {arm}"
            if key not in self._warned:
                self._warned.add(key)
                self._warn(f"arm[{arm + 1}].tip.target is {offset[arm]:.3f} m from the design's operating point "
                           f"(more than {OPERATING_RADIUS} m): the gains were made for that point; tracking there "
                           "relies on the integral action and may saturate. Design the controller at that target "
                           "(cmsr build-controller --tip ...)")

    def update(self, y, targets=None) -> np.ndarray:
        """One sample: the measurements ``y`` at the current sample time and the targets there;
        returns (and holds) the command of the next sample, ``(n_arms, cables_per_arm)``."""
        d = self.design
        y = self.measurement_vector(y)
        target = self.target_vector(targets)
        measured = measurements(y, d.layout)
        m = measured - d.m0
        applied = self.command - d.tensions.ravel()
        # the outputs at t_k follow the command of the step before (residual flexibility D)
        innovation = m - d.C @ self.estimate - d.D @ self.previous
        self.estimate = d.A @ self.estimate + d.B @ applied + d.L @ innovation
        self.previous = applied
        tip = measured[self._positions]
        hold = self.saturated.reshape(d.n_arms, -1).any(axis=1).repeat(3)
        self.integral = np.where(hold, self.integral, self.integral + d.step * (target - tip))
        offset = target - d.targets.ravel()
        pull = self.pull - (d.K @ (self.estimate - d.Nx @ offset) + d.Kz @ self.integral
                            + d.Ku @ (self.pull - d.Nu @ offset))
        wanted = d.tensions.ravel() + d.G @ pull
        self.command = np.clip(wanted, 0.0, self.max_tension)
        self.saturated = self.command != wanted
        # the pulls the clipped tensions apply (least squares; the same where nothing clipped)
        self.pull = np.linalg.lstsq(d.G, self.command - d.tensions.ravel(), rcond=None)[0]
        self.samples += 1
        return self.tensions

