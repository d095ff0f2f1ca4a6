"""Exact local Jacobians by complex-step differentiation.

Every force kernel of the model is written with polynomial, ``sqrt`` and ``arctan``
operations only, which are analytic, so ``Im f(x + i h e_k) / h`` is its derivative to
machine precision for any tiny ``h`` (no subtractive cancellation).  Kernels broadcast over
leading axes; the Jacobian adds one axis of perturbations.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

STEP = 1e-30


def complex_step_jacobian(f: Callable[..., np.ndarray], x: np.ndarray, *args: np.ndarray) -> np.ndarray:
    """Jacobian ``∂f/∂x`` of a vectorized kernel.

    ``x``: ``(N, n_in)`` real; each ``arg``: ``(N, ...)`` (or anything that broadcasts
    after an axis is inserted at position 1); ``f(x, *args)`` returns ``(N, n_out)`` and
    must broadcast over leading axes.  Returns ``(N, n_out, n_in)``.
    """
    n_in = x.shape[-1]
    perturbed = x[:, None, :] + (1j * STEP) * np.eye(n_in)
    spread = [np.asarray(a)[:, None] if np.ndim(a) > 0 else a for a in args]
    out = f(perturbed, *spread)  # (N, n_in, n_out)
    return np.swapaxes(out.imag, -1, -2) / STEP


def complex_step_directional(f: Callable[..., np.ndarray], x: np.ndarray, direction: np.ndarray, *args) -> np.ndarray:
    """Directional derivative ``(∂f/∂x) direction`` with one complex evaluation."""
    return f(x + (1j * STEP) * direction, *args).imag / STEP
