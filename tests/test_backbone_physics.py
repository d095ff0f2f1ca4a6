"""The backbone element inside the assembled system, against analytic rod mechanics
(model.md §6 "checks any correct element passes"; Euler-Bernoulli and Kirchhoff theory)."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import brentq

from cmsr_fmu import config
from cmsr_fmu.analysis import linear
from cmsr_fmu.analysis.equilibrium import solve_equilibrium
from cmsr_fmu.rotations import quat_from_rotvec, rotation_matrix
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS

L = 0.5


def cantilever(n_el=8, **over):
    base = {"arm.elements_per_interval": n_el, "arm.tip.mass": 1e-12, "arm.tip.inertia_axial": 0.0,
            "arm.tip.inertia_transverse": 0.0, "arm.cables_per_module": 0}
    base.update(over)
    return CMSRSystem(config.load(MODELS / "cantilever_arm.toml", base))


def tip_state(s, q):
    d = s.tip_dofs(0)
    return q[d[:3]], rotation_matrix(q[d[3:7]])


def bend_90(n_el):
    s = cantilever(n_el)
    M = s.section.EI * (np.pi / 2) / L
    s.add_dead_load(0, s.layout.tip_node, moment=(0.0, -M, 0.0))
    eq = solve_equilibrium(s, s.make_inputs(), load_steps=4)
    return s, eq


def test_pure_moment_bends_into_circular_arc():
    # 90° bend under a tip moment: exact arc of curvature M/EI; model.md: tip error < 1e-5 L at 8 elements
    s, eq = bend_90(8)
    tip, R = tip_state(s, eq.q)
    radius = L / (np.pi / 2)
    assert np.linalg.norm(tip - [radius, 0.0, radius]) < 1e-5 * L
    assert np.allclose(R[:, 0], [0.0, 0.0, 1.0], atol=1e-5)


def test_pure_bending_does_not_stretch():
    # With the |r'|⁴ curvature the continuum rod bends without stretching; the |r'|⁶ variant would
    # stretch it by ε ≈ (I/A) κ² (model.md §6).  What remains is discretization error, which must be
    # far below that spurious value and fall at high order with the mesh (>= 8x per halving).
    kappa = (np.pi / 2) / L
    spurious = (0.010**2 / 16) * kappa**2  # I/A = d²/16
    strain = [np.abs(eq.q[s.node_dofs[:, 7]]).max() for s, eq in (bend_90(8), bend_90(16))]
    assert strain[0] < 0.1 * spurious
    assert strain[0] / strain[1] > 8


@pytest.mark.parametrize("angle", [np.pi / 2, np.pi, 2 * np.pi])
def test_tip_torque_twists_by_TL_over_GJ(angle):
    # model.md: twist TL/(GJ) to < 1e-3 relative at 8 elements, up to 360°
    s = cantilever(8)
    T = s.section.GJ * angle / L
    s.add_dead_load(0, s.layout.tip_node, moment=(T, 0.0, 0.0))
    eq = solve_equilibrium(s, s.make_inputs(), load_steps=max(2, int(4 * angle / np.pi)))
    tip, R = tip_state(s, eq.q)
    twist = np.unwrap([0.0, np.arctan2(R[2, 1], R[1, 1])])[1]
    twist += 2 * np.pi * round((angle - twist) / (2 * np.pi))  # the quaternion's full turns
    assert twist == pytest.approx(angle, rel=1e-3)
    assert np.linalg.norm(tip - [L, 0.0, 0.0]) < 1e-9


def test_axial_load_stretches_by_FL_over_EA():
    s = cantilever(8)
    F = 1e-4 * s.section.EA  # strain 1e-4: the linear regime
    s.add_dead_load(0, s.layout.tip_node, force=(F, 0.0, 0.0))
    eq = solve_equilibrium(s, s.make_inputs())
    tip, _ = tip_state(s, eq.q)
    # ε = |r'| - 1 is the engineering strain, so the exact stretch of the model is FL/EA
    assert tip[0] - L == pytest.approx(F * L / s.section.EA, rel=1e-6)


def test_kirchhoff_helix_under_dead_moment():
    # Dead end moment m = M e_z + T e_x on a rod clamped along e_x.  Kirchhoff: the internal moment
    # is constant, the tangent precesses about m at rate |m|/EI and the frame twists at
    # c = (m·e_x)(1/GJ - 1/EI) about the tangent:  R(s) = exp(s [m/EI]x) exp(s c [e_x]x).
    # model.md: matched to < 1e-4 L at 8 elements (bend 90°, twist 90°).
    s = cantilever(8)
    EI, GJ = s.section.EI, s.section.GJ
    m = np.array([GJ * (np.pi / 2) / L, 0.0, EI * (np.pi / 2) / L])
    s.add_dead_load(0, s.layout.tip_node, moment=m)
    eq = solve_equilibrium(s, s.make_inputs(), load_steps=20)
    tip, R = tip_state(s, eq.q)
    k = np.linalg.norm(m) / EI
    n = m / np.linalg.norm(m)
    e1 = np.array([1.0, 0.0, 0.0])
    r_exact = (e1 @ n) * n * L + np.sin(k * L) / k * (e1 - (e1 @ n) * n) + (1 - np.cos(k * L)) / k * np.cross(n, e1)
    c = (m @ e1) * (1 / GJ - 1 / EI)
    R_exact = sla.expm(L * np.cross(np.eye(3), m / EI)) @ sla.expm(L * c * np.cross(np.eye(3), e1))
    assert np.linalg.norm(tip - r_exact) < 1e-4 * L
    assert np.abs(R - R_exact).max() < 1e-4


def test_constraint_null_space_dimension():
    # model.md: a clamped rod with N free nodes has a constraint null space of dimension 7N + 1
    s = cantilever(8)
    q = s.initial_positions()
    rank = np.linalg.matrix_rank(s.constraint_jacobian(q).toarray())
    assert rank == s.n_c
    assert s.n_q - rank == 7 * 8 + 1


def test_quaternion_sign_flip_leaves_energy_unchanged():
    s = CMSRSystem(config.load(MODELS / "paper_case.toml"))
    rng = np.random.default_rng(7)
    q = s.initial_positions()
    for d in s.node_dofs:
        q[d[3:7]] = quat_from_rotvec(0.2 * rng.normal(size=3))
        q[d[:3]] += 0.01 * rng.normal(size=3)
    v = np.zeros(s.n_q)
    e0 = s.energies(q, v)["arms.strain"]
    q[s.node_dofs[5, 3:7]] *= -1
    assert s.energies(q, v)["arms.strain"] == pytest.approx(e0, rel=1e-13)


def tip_mass_roots(mu, n=2):
    """βL of a clamped rod with a tip point mass ratio μ = m_tip / (ρ A L) (Euler-Bernoulli)."""
    f = lambda b: 1 + np.cos(b) * np.cosh(b) + mu * b * (np.cos(b) * np.sinh(b) - np.sin(b) * np.cosh(b))  # noqa
    grid = np.linspace(0.1, 12, 4000)
    vals = f(grid)
    roots = [brentq(f, grid[i], grid[i + 1]) for i in range(len(grid) - 1) if vals[i] * vals[i + 1] < 0]
    return np.array(roots[:n])


def analytic_frequencies(s, m_tip):
    beta_L = tip_mass_roots(m_tip / (s.section.rho_A * L)) if m_tip > 0 else np.array([1.8751040687, 4.6940911330])
    return beta_L**2 * np.sqrt(s.section.EI / (s.section.rho_A * L**4)) / (2 * np.pi)


def bending_frequencies(s, n=2):
    q = s.initial_positions()
    freq, _ = linear.modes(linear.reduce(s, q, np.zeros(s.n_c), s.make_inputs()))
    return freq[freq > 1e-6]


@pytest.mark.parametrize("m_tip", [0.0, 0.05])
def test_linear_bending_frequencies_converge_at_fourth_order(m_tip):
    # model.md: 16 elements give < 1e-4 relative error without bending rotary inertia, and the
    # error converges at fourth order (slope 4 ± 0.5 over 4..16 elements).
    errs = []
    for n_el in (2, 4, 8, 16):
        s = cantilever(n_el, **{"arm.tip.mass": max(m_tip, 1e-12)})
        exact = analytic_frequencies(s, m_tip)
        f = bending_frequencies(s)
        # each bending frequency appears twice (two bending planes) and comes first
        assert f[0] == pytest.approx(f[1], rel=1e-9)
        errs.append(abs(f[2] / exact[1] - 1))
        if n_el == 16:
            assert abs(f[0] / exact[0] - 1) < 1e-4 and errs[-1] < 1e-4
    slope = np.polyfit(np.log([4, 8, 16]), np.log(errs[1:]), 1)[0]  # 2 elements: pre-asymptotic
    assert slope == pytest.approx(-4.0, abs=0.5), errs


def test_no_mode_below_first_bending():
    # the twist and axial modes of the rod lie far above; nothing spurious below bending
    s = cantilever(16, **{"arm.tip.mass": 0.05})
    f = bending_frequencies(s)
    exact = analytic_frequencies(s, 0.05)
    assert f[0] == pytest.approx(exact[0], rel=1e-4)
