"""The constraint kernels (cmsr_fmu/constraints.py) against finite differences.

Each kernel returns ``Φ`` and an analytic ``Φ_q``; the Newton matrix also needs the derivatives
of ``Φ_qᵀ λ`` (the multiplier-weighted Hessian) and of ``Φ_q v``, which the system takes by complex
step of the analytic Jacobian, so a kernel must carry a complex argument through unchanged.  Both
are checked against central differences of the real functions.  The constraints are at most
quadratic in the coordinates (a quaternion product, a rotation of a fixed vector), so a central
difference is exact up to round-off: tolerance 1e-8 of the largest entry at step 1e-6.
"""

from __future__ import annotations

import numpy as np
import pytest

from cmsr_fmu.constraints import fixed_pose, root_clamp, unit_norm
from cmsr_fmu.derivatives import STEP as COMPLEX_STEP
from cmsr_fmu.rotations import quat_mul, rotate

RNG = np.random.default_rng(17)
STEP = 1e-6
TOL = 1e-8


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


MOUNT, MOUNT_QUAT = RNG.standard_normal((3, 3)), _unit(RNG.standard_normal((3, 4)))
KERNELS = {  # name -> (kernel of local q (N, n), n)
    "unit norm": (unit_norm, 4),
    "root clamp": (lambda q: root_clamp(q, MOUNT, MOUNT_QUAT), 14),
    "fixed pose": (lambda q: fixed_pose(q, np.linspace(0.1, 0.7, 7)), 7),
}


def central_jacobian(f, x):
    """``∂f/∂x`` (N, m, n) of ``f (N, n) -> (N, m)`` by central differences."""
    n = x.shape[-1]
    columns = [(f(x + STEP * e) - f(x - STEP * e)) / (2.0 * STEP) for e in np.eye(n)]
    return np.stack(columns, axis=-1)


def complex_step_jacobian(f, x):
    """``∂f/∂x`` (N, m, n) by complex step, as the system takes the constraint Hessians."""
    return np.stack([f(x + 1j * COMPLEX_STEP * e).imag / COMPLEX_STEP for e in np.eye(x.shape[-1])], axis=-1)


def assert_close(value, reference, what):
    scale = max(np.max(np.abs(reference)), 1.0)
    err = np.max(np.abs(value - reference))
    assert err <= TOL * scale, f"{what}: differs from central differences by {err:.2e} (scale {scale:.2e})"


@pytest.mark.parametrize("name", list(KERNELS))
def test_jacobian_is_the_derivative_of_the_constraint(name):
    kernel, n = KERNELS[name]
    q = RNG.standard_normal((2, 3, n))  # a batch of batches, as the system's complex steps pass them
    assert_close(kernel(q)[1], central_jacobian(lambda x: kernel(x)[0], q), f"{name}: Φ_q")


@pytest.mark.parametrize("name", list(KERNELS))
def test_complex_step_of_the_jacobian_gives_the_constraint_hessians(name):
    """``∂(Φ_qᵀ λ)/∂q`` and ``∂(Φ_q v)/∂q`` as the system takes them (complex step of the kernel's
    Jacobian) against central differences: a kernel that dropped the imaginary part of a complex
    argument would lose the constraint forces' geometric stiffness from the Newton matrix."""
    kernel, n = KERNELS[name]
    q = RNG.standard_normal((2, 3, n))
    m = kernel(q)[0].shape[-1]
    lam, v = RNG.standard_normal((2, 3, m)), RNG.standard_normal((2, 3, n))
    products = {"Φ_qᵀ λ": lambda x: np.einsum("...mi,...m->...i", kernel(x)[1], lam),
                "Φ_q v": lambda x: np.einsum("...mi,...i->...m", kernel(x)[1], v)}
    for what, product in products.items():
        assert_close(complex_step_jacobian(product, q), central_jacobian(product, q), f"{name}: {what}")


def test_constraints_vanish_on_their_manifold_only():
    """``Φ = 0`` for unit quaternions, for an arm root at its mount (``r1 = r0 + A(a0) d_m``,
    ``a1 = a0 ⊗ a_m``) and for the base at its reference pose; off them, the value the definition
    gives."""
    a = _unit(RNG.standard_normal((2, 3, 4)))
    assert np.max(np.abs(unit_norm(a)[0])) < 1e-15
    assert np.allclose(unit_norm(1.1 * a)[0], 0.21, rtol=1e-13)
    r0, a0 = RNG.standard_normal((2, 3, 3)), _unit(RNG.standard_normal((2, 3, 4)))
    at_mount = np.concatenate([r0, a0, r0 + rotate(a0, MOUNT), quat_mul(a0, MOUNT_QUAT)], axis=-1)
    assert np.max(np.abs(KERNELS["root clamp"][0](at_mount)[0])) < 1e-14
    moved = at_mount.copy()
    moved[..., 7] += 0.01  # the root moved 1 cm along x
    assert np.allclose(KERNELS["root clamp"][0](moved)[0], np.r_[0.01, np.zeros(6)], atol=1e-14)
    reference = np.linspace(0.1, 0.7, 7)
    assert np.max(np.abs(KERNELS["fixed pose"][0](np.broadcast_to(reference, (2, 3, 7)))[0])) == 0.0
