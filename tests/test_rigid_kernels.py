"""The rigid-body kernels (components/bodies.py, components/base.py) against Lagrange's equations
of their kinetic energy, written here from its definition (model.md §2, §4, §5).

Reference: for a Lagrangian ``T(q, q̇) - V(q)`` with dissipation ``D(q̇)`` and the virtual power
``P(q̇)`` of the applied loads, the residual of a kernel at ``(q, q̇, q̈)`` must equal
``d/dt ∂T/∂q̇ - ∂T/∂q + ∂D/∂q̇ + ∂V/∂q - ∂P/∂q̇``.  Nothing here calls the project's rotation
code: the kinetic energies are written with the Hamilton product, ``A(a) x = vec(a ⊗ x ⊗ a*)``
and ``w' = 2 vec(a* ⊗ ȧ)`` (model.md §2, homogeneous in ``a``, so also off the unit sphere, where
the kernels' quaternion equations hold too: the unit-norm constraint is a separate term), and the
floating base with its arrays is a cloud of point masses with mass-orthonormal mode shapes,
``T = 1/2 m_B |u|² + 1/2 wᵀ J_B w + Σ 1/2 m_i |u + w x ρ_i + Φ_i η̇|²`` (the inertia coefficients
at the undeformed arrays, as model.md §5.3 has them).

The derivatives are finite differences of these scalar functions.  The energies are polynomials
of degree <= 4 in each coordinate and 2 in the velocities, for which the five-point and central
stencils are exact up to round-off (~1e-16 / step); along the trajectory
``q(t) = q + q̇ t + q̈ t²/2`` the momentum is a polynomial of degree 5 in ``t``, for which the
five-point stencil's error at ``dt = 1e-3`` is ~1e-12 of the terms.  The tolerance, 1e-9 of the
largest term, is therefore far above the reference's error and far below any wrong coefficient.
"""

import numpy as np
import pytest

from cmsr_fmu.components import base, bodies

RNG = np.random.default_rng(20261217)


# ---- quaternion algebra, written from its definition -------------------------------------
def hamilton(p, q):
    p0, pv, q0, qv = p[0], p[1:], q[0], q[1:]
    return np.concatenate([[p0 * q0 - pv @ qv], p0 * qv + q0 * pv + np.cross(pv, qv)])


def conj(a):
    return np.concatenate([a[:1], -a[1:]])


def rotate(a, x):
    """``vec(a ⊗ (0, x) ⊗ a*)``: the rotation matrix of model.md §2 applied to ``x``."""
    return hamilton(hamilton(a, np.concatenate([[0.0], x])), conj(a))[1:]


def rotate_back(a, x):
    return hamilton(hamilton(conj(a), np.concatenate([[0.0], x])), a)[1:]


def body_rate(a, da):
    """Body-frame angular velocity ``2 vec(a* ⊗ ȧ)``."""
    return 2.0 * hamilton(conj(a), da)[1:]


# ---- Lagrange's equations by finite differences ------------------------------------------
FIVE_POINT = (np.array([-2.0, -1.0, 1.0, 2.0]), np.array([1.0, -8.0, 8.0, -1.0]) / 12.0)


def gradient(f, x, step):
    """Five-point central differences of the scalar ``f`` at ``x``."""
    offsets, weights = FIVE_POINT
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = step
        g[i] = sum(w * f(x + o * e) for o, w in zip(offsets, weights, strict=True)) / step
    return g


def lagrange_residual(T, q, v, dv, dissipation=None, potential=None, power=None):
    """``d/dt ∂T/∂q̇ - ∂T/∂q + ∂D/∂q̇ + ∂V/∂q - ∂P/∂q̇`` at ``(q, v, dv)``."""
    def momentum(t):
        qt, vt = q + v * t + 0.5 * dv * t * t, v + dv * t
        return gradient(lambda x: T(qt, x), vt, 1e-2)

    dt = 1e-3
    offsets, weights = FIVE_POINT
    rate = sum(w * momentum(o * dt) for o, w in zip(offsets, weights, strict=True)) / dt
    out = rate - gradient(lambda x: T(x, v), q, 1e-3)
    if dissipation is not None:
        out += gradient(dissipation, v, 1e-2)
    if potential is not None:
        out += gradient(potential, q, 1e-2)
    if power is not None:
        out -= gradient(lambda x: power(q, x), v, 1e-2)
    return out


def assert_matches(actual, reference, scale):
    np.testing.assert_allclose(actual, reference, rtol=0.0, atol=1e-9 * scale)


def random_quaternion(unit=True):
    a = RNG.normal(size=4)
    return a / np.linalg.norm(a) if unit else a


# ---- bodies on nodes ---------------------------------------------------------------------
MASS, INERTIA = 0.37, np.array([2.1e-3, 1.3e-3, 1.3e-3])  # a disk: axial moment twice the transverse


def node_body_energy(q, v):
    w = body_rate(q[3:7], v[3:7])
    return 0.5 * MASS * v[:3] @ v[:3] + 0.5 * w @ (INERTIA * w)


def node_body_state(unit):
    q = np.concatenate([RNG.normal(size=3), random_quaternion(unit)])
    return q, RNG.normal(size=7), RNG.normal(size=7)


@pytest.mark.parametrize("unit", [True, False], ids=["unit_quaternion", "off_the_sphere"])
def test_node_body_inertia_force_is_lagrange(unit):
    for _ in range(3):
        q, v, dv = node_body_state(unit)
        reference = lagrange_residual(node_body_energy, q, v, dv)
        force = bodies.rigid_body_inertia_force(q, v, dv, np.array(MASS), INERTIA)
        assert force.shape == (7,)
        assert_matches(force, reference, np.abs(reference).max())


def test_node_body_energy_and_momentum():
    # linear momentum m ṙ; angular momentum about the origin r x m ṙ + A(a) J w' (the body's spin
    # in the inertial frame); the energy of the definition
    for _ in range(3):
        q, v, _ = node_body_state(True)
        w = body_rate(q[3:7], v[3:7])
        np.testing.assert_allclose(bodies.body_angular_velocity(q[3:7], v[3:7]), w, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(bodies.rigid_body_kinetic_energy(q, v, np.array(MASS), INERTIA),
                                   node_body_energy(q, v), rtol=1e-14)
        p, L = bodies.rigid_body_momentum(q, v, np.array(MASS), INERTIA)
        np.testing.assert_allclose(p, MASS * v[:3], rtol=1e-14)
        np.testing.assert_allclose(L, np.cross(q[:3], MASS * v[:3]) + rotate(q[3:7], INERTIA * w),
                                   rtol=1e-13, atol=1e-15)


def test_node_body_kernels_broadcast_over_batches():
    # the system calls the kernels on (bodies, ...) batches and on batches of complex steps
    shape = (2, 3)
    q = np.concatenate([RNG.normal(size=shape + (3,)), RNG.normal(size=shape + (4,))], axis=-1)
    v, dv = RNG.normal(size=shape + (7,)), RNG.normal(size=shape + (7,))
    mass = RNG.uniform(0.1, 1.0, size=shape)
    inertia = RNG.uniform(1e-3, 1e-2, size=shape + (3,))
    force = bodies.rigid_body_inertia_force(q, v, dv, mass, inertia)
    energy = bodies.rigid_body_kinetic_energy(q, v, mass, inertia)
    p, L = bodies.rigid_body_momentum(q, v, mass, inertia)
    assert force.shape == shape + (7,) and energy.shape == shape and p.shape == L.shape == shape + (3,)
    for idx in np.ndindex(*shape):
        one = (q[idx], v[idx], dv[idx], mass[idx], inertia[idx])
        np.testing.assert_allclose(force[idx], bodies.rigid_body_inertia_force(*one), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(energy[idx], bodies.rigid_body_kinetic_energy(*one[:2], *one[3:]), rtol=1e-14)
        p1, L1 = bodies.rigid_body_momentum(*one[:2], *one[3:])
        np.testing.assert_allclose(p[idx], p1, rtol=1e-14)
        np.testing.assert_allclose(L[idx], L1, rtol=1e-14, atol=1e-15)


def complex_step_matches_differences(kernel, x, step=1e-6):
    """``Im f(x + i h e)/h`` (what the Newton matrix uses) against central differences."""
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = 1.0
        cs = kernel(x + 1e-30j * e).imag / 1e-30
        cd = (kernel(x + step * e) - kernel(x - step * e)) / (2 * step)
        np.testing.assert_allclose(cs, cd, rtol=0.0, atol=1e-7 * max(1.0, np.abs(cd).max()))


def test_node_body_kernel_is_complex_safe():
    q, v, dv = node_body_state(True)
    x = np.concatenate([q, v, dv])
    complex_step_matches_differences(
        lambda x: bodies.rigid_body_inertia_force(x[:7], x[7:14], x[14:], np.array(MASS), INERTIA), x)


# ---- the floating base with its arrays ---------------------------------------------------
N_MODES = 3


class PointCloudBase:
    """A base (mass, principal inertia at the centroid) carrying array points ``ρ_i`` of mass
    ``m_i`` with mode shapes ``Φ_i`` (3 x n) orthonormal in the mass, and the FloatingBody that
    has the same inertia integrals."""

    def __init__(self):
        self.base_mass, self.base_inertia = 180.0, np.array([40.0, 55.0, 62.0])
        n_points = 10
        self.m = RNG.uniform(0.5, 2.0, n_points)
        self.rho = RNG.normal(size=(n_points, 3)) * np.array([3.0, 0.8, 0.3]) + np.array([2.0, 0.0, 0.1])
        phi = RNG.normal(size=(n_points, 3, N_MODES))
        gram = np.einsum("i,ika,ikb->ab", self.m, phi, phi)
        self.phi = phi @ np.linalg.inv(np.linalg.cholesky(gram)).T  # Σ m Φᵀ Φ = I
        self.k = np.array([0.9, 4.0, 17.0]) ** 2
        self.c = 2 * 0.02 * np.sqrt(self.k)
        eye = np.eye(3)
        inertia = np.diag(self.base_inertia) + np.einsum(
            "i,iab->ab", self.m, np.einsum("ik,ik->i", self.rho, self.rho)[:, None, None] * eye
            - self.rho[:, :, None] * self.rho[:, None, :])
        self.body = base.FloatingBody(
            base_mass=self.base_mass, base_inertia=self.base_inertia, mass=self.base_mass + self.m.sum(),
            first_moment=self.m @ self.rho, inertia=inertia, P=np.einsum("i,ikn->kn", self.m, self.phi),
            H=np.einsum("i,ikn->kn", self.m, np.cross(self.rho[:, :, None], self.phi, axis=1)),
            modal_stiffness=self.k, modal_damping=self.c)

    def kinetic_energy(self, q, v):
        a = q[3:7]
        u, w, deta = rotate_back(a, v[:3]), body_rate(a, v[3:7]), v[7:]
        speeds = u + np.cross(w, self.rho) + self.phi @ deta
        return (0.5 * self.base_mass * u @ u + 0.5 * w @ (self.base_inertia * w)
                + 0.5 * np.einsum("i,ik,ik->", self.m, speeds, speeds))

    def angular_momentum(self, q, v):
        """``Σ x × m ẋ`` over base and points, at undeformed arrays (η = 0)."""
        a = q[3:7]
        w = body_rate(a, v[3:7])
        base_part = np.cross(q[:3], self.base_mass * v[:3]) + rotate(a, self.base_inertia * w)
        points = 0.0
        for m, rho, phi in zip(self.m, self.rho, self.phi, strict=True):
            x = q[:3] + rotate(a, rho)
            xdot = v[:3] + rotate(a, np.cross(w, rho) + phi @ v[7:])
            points = points + m * np.cross(x, xdot)
        return base_part + points

    def state(self, unit=True, deformed=True):
        eta = RNG.normal(size=N_MODES) * 0.05 if deformed else np.zeros(N_MODES)
        q = np.concatenate([RNG.normal(size=3), random_quaternion(unit), eta])
        return q, RNG.normal(size=7 + N_MODES), RNG.normal(size=7 + N_MODES)


@pytest.fixture(scope="module")
def cloud():
    return PointCloudBase()


@pytest.mark.parametrize("unit", [True, False], ids=["unit_quaternion", "off_the_sphere"])
def test_floating_body_residual_is_lagrange(cloud, unit):
    force, torque = np.array([3.0, -1.0, 2.0]), np.array([-0.5, 0.7, 0.2])  # base frame
    Mb = cloud.body.quasi_mass_matrix()
    for _ in range(3):
        q, v, dv = cloud.state(unit)
        reference = lagrange_residual(
            cloud.kinetic_energy, q, v, dv,
            dissipation=lambda x: 0.5 * np.sum(cloud.c * x[7:] ** 2),
            potential=lambda x: 0.5 * np.sum(cloud.k * x[7:] ** 2),
            power=lambda q, x: force @ rotate_back(q[3:7], x[:3]) + torque @ body_rate(q[3:7], x[3:7]))
        residual = base.floating_body_residual(q, v, dv, cloud.body, Mb, force, torque)
        assert residual.shape == (7 + N_MODES,)
        assert_matches(residual, reference, np.abs(reference).max())


def test_quasi_mass_matrix_is_the_kinetic_energy(cloud):
    # T = 1/2 νᵀ M_b ν with ν = [A0ᵀ ṙ0, w', η̇], against the point cloud's kinetic energy
    Mb = cloud.body.quasi_mass_matrix()
    np.testing.assert_array_equal(Mb, Mb.T)
    for _ in range(3):
        q, v, _ = cloud.state()
        nu = base.quasi_velocities(q, v)
        np.testing.assert_allclose(nu, np.concatenate([rotate_back(q[3:7], v[:3]), body_rate(q[3:7], v[3:7]),
                                                       v[7:]]), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(0.5 * nu @ Mb @ nu, cloud.kinetic_energy(q, v), rtol=1e-13)


def test_floating_body_energies(cloud):
    Mb = cloud.body.quasi_mass_matrix()
    q, v, _ = cloud.state()
    u, w = rotate_back(q[3:7], v[:3]), body_rate(q[3:7], v[3:7])
    kin_base, kin_arrays, elastic = base.floating_body_energies(q, v, cloud.body, Mb)
    own = 0.5 * cloud.base_mass * u @ u + 0.5 * w @ (cloud.base_inertia * w)
    np.testing.assert_allclose(kin_base, own, rtol=1e-13)
    np.testing.assert_allclose(kin_arrays, cloud.kinetic_energy(q, v) - own, rtol=1e-12)
    np.testing.assert_allclose(elastic, 0.5 * np.sum(cloud.k * q[7:] ** 2), rtol=1e-14)


def test_floating_body_momentum(cloud):
    # at undeformed arrays, where the model's inertia coefficients are the cloud's exactly; for a
    # batch of velocities (the momentum projection passes its basis as one)
    Mb = cloud.body.quasi_mass_matrix()
    q, _, _ = cloud.state(deformed=False)
    velocities = RNG.normal(size=(4, 7 + N_MODES))
    lin, ang = base.floating_body_momentum(q, velocities, Mb)
    assert lin.shape == ang.shape == (4, 3)
    for v, p, L in zip(velocities, lin, ang, strict=True):
        np.testing.assert_allclose(p, gradient(lambda x: cloud.kinetic_energy(q, x), v, 1e-2)[:3],
                                   rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(L, cloud.angular_momentum(q, v), rtol=1e-12, atol=1e-12)


def test_floating_body_residual_broadcasts_and_is_complex_safe(cloud):
    Mb = cloud.body.quasi_mass_matrix()
    force, torque = np.array([1.0, 2.0, -1.0]), np.array([0.3, -0.2, 0.1])
    states = [cloud.state() for _ in range(6)]
    q, v, dv = (np.array([s[k] for s in states]).reshape(2, 3, -1) for k in range(3))
    batch = base.floating_body_residual(q, v, dv, cloud.body, Mb, force, torque)
    assert batch.shape == (2, 3, 7 + N_MODES)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(batch[idx], base.floating_body_residual(
            q[idx], v[idx], dv[idx], cloud.body, Mb, force, torque), rtol=1e-14, atol=1e-12)
    n = 7 + N_MODES
    complex_step_matches_differences(
        lambda x: base.floating_body_residual(x[:n], x[n:2 * n], x[2 * n:], cloud.body, Mb, force, torque),
        np.concatenate(states[0]))
