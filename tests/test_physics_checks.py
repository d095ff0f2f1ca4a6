"""Independent checks of physical terms that conservation and self-consistency cannot catch: a
wrong inertia, damping or gyroscopic coefficient agrees with itself (issue 17)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.signal import find_peaks

from cmsr_fmu import config
from cmsr_fmu.analysis import linear
from cmsr_fmu.components import bodies
from cmsr_fmu.constraints import unit_norm
from cmsr_fmu.integrator import GeneralizedAlpha
from cmsr_fmu.simulation import Simulation
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS


# ----- torsion of the rod with a disk at its tip ---------------------------------------------------
def test_rod_torsion_with_a_tip_disk_matches_the_shaft_frequency_equation():
    # Clamped shaft with a rotor of axial inertia J at its free end (Timoshenko & Young, torsional
    # vibration): omega = beta c, c = sqrt(GJ / (rho J_p)), with beta L tan(beta L) = rho J_p L / J.
    # Here J = twice the rod's own polar inertia.  The rod's polar inertia is lumped on the nodes
    # (second order in the element size, < 0.3 % at 16 elements): within 1 %.
    base = config.load(MODELS / "cantilever_arm.toml")
    system = CMSRSystem(base)
    sec, L = system.section, base.arm.module_length
    J_tip = 2.0 * sec.rho_Jp * L
    s = CMSRSystem(config.with_overrides(base, {"arm.tip.inertia_axial": J_tip, "arm.tip.inertia_transverse": 1e-4}))
    ma = linear.modal_analysis(s, n_modes=60)
    torsion = [m.frequency for m in ma.coupled if m.deformation == "torsion"][:2]
    c, ratio = np.sqrt(sec.GJ / sec.rho_Jp), sec.rho_Jp * L / J_tip
    roots = [brentq(lambda b: b * L * np.tan(b * L) - ratio, (k * np.pi + 1e-9) / L, (k * np.pi + np.pi / 2 - 1e-9) / L)
             for k in range(2)]
    assert torsion == pytest.approx([b * c / (2 * np.pi) for b in roots], rel=0.01)


# ----- array damping: logarithmic decrement on a fixed base ------------------------------------------
def test_array_modal_damping_gives_its_logarithmic_decrement():
    # Fixed base, one array, no arms: the array's modal coordinates are exact damped oscillators,
    # eta'' + 2 zeta omega eta' + omega^2 eta = 0.  Started in mode 1, the edge deflection's peaks
    # decay as exp(-zeta omega t): the fitted zeta must equal array.damping_ratio to 1 % (rho_inf = 1:
    # no numerical damping; the period error (omega h)^2/12 = 2e-5 does not enter the decay rate).
    zeta = 0.02
    cfg = config.load(MODELS / "paper_case.toml", {"base.fixed": True, "arm.count": 0, "array.count": 1,
                                                   "array.damping_ratio": zeta, "solver.rho_inf": 1.0})
    sim = Simulation(cfg)
    q, v = sim.state.q.copy(), np.zeros_like(sim.state.q)
    v[sim.system.eta_offset] = 0.1
    sim.start_from(q, v)
    r = sim.run(12.0, 0.005, progress=False)
    e = r["array[1].edge.middle"]
    peaks, _ = find_peaks(e)
    omega = sim.system.plate_modes.frequencies[0]
    rate = -np.polyfit(r.time[peaks], np.log(e[peaks]), 1)[0]
    assert rate / omega == pytest.approx(zeta, rel=0.01)


# ----- a rigid body on a node: gyroscopic terms against Euler's equations ------------------------------
class FreeBody:
    """One node body (the kernel of disks, connectors and tips) floating free, with its unit-norm
    constraint: the integrator protocol over ``bodies.rigid_body_inertia_force``."""

    n_q, n_c = 7, 1

    def __init__(self, mass, inertia):
        self.mass, self.inertia = np.array([mass]), np.array([inertia])

    def residual(self, q, v, dv, u):
        return bodies.rigid_body_inertia_force(q[None], v[None], dv[None], self.mass, self.inertia)[0]

    def constraint_terms(self, q):
        phi, jac = unit_norm(q[None, 3:7])
        full = np.zeros((1, 7))
        full[0, 3:7] = jac[0, 0]
        return phi[0], sp.csr_matrix(full)

    def constraint(self, q):
        return self.constraint_terms(q)[0]

    def constraint_jacobian(self, q):
        return self.constraint_terms(q)[1]

    def iteration_matrices(self, q, v, dv, lam, u):
        def jacobian(which):  # complex step, column by column
            cols = []
            for k in range(7):
                args = [x.astype(complex) for x in (q, v, dv)]
                args[which][k] += 1e-30j
                cols.append(self.residual(*args, u).imag / 1e-30)
            return np.column_stack(cols)

        K = jacobian(0)
        K[3:7, 3:7] += 2.0 * lam[0] * np.eye(4)  # the unit norm's Hessian, weighted
        return sp.csr_matrix(jacobian(2)), sp.csr_matrix(jacobian(1)), sp.csr_matrix(K)

    def constraint_velocity_jacobian(self, q, v):
        full = np.zeros((1, 7))
        full[0, 3:7] = 2.0 * v[3:7]
        return sp.csr_matrix(full)


def test_a_spinning_node_body_precesses_as_eulers_equations_say():
    # J = (1, 2, 3) kg m^2 spinning near its intermediate axis for 10 s: the node-body kernel
    # (4 G^T J G a'' + 8 G(a')^T J G a') integrated by the solver must follow Euler's equations
    # (DOP853); second order in h, so 5 ms leaves ~2e-5 rad.  A gyroscopic term 10 % off flips
    # the body at another time: errors of order 1 rad.
    J = np.array([1.0, 2.0, 3.0])
    w0 = np.array([0.01, 1.0, 0.01])
    body = FreeBody(2.0, J)
    ga = GeneralizedAlpha(body, rho_inf=0.9, tolerance=1e-13, max_iterations=30)
    q0 = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    v0 = np.zeros(7)
    v0[3:7] = 0.5 * np.concatenate([[0.0], w0])  # da = a (x) [0, w]/2 at a = 1
    st = ga.initial_state(0.0, q0, v0, None)
    h, n = 0.005, 2000

    def rhs(t, y):
        a, w = y[:4], y[4:]
        return np.concatenate([0.5 * np.concatenate([[-a[1:] @ w], a[0] * w + np.cross(a[1:], w)]),
                               np.cross(J * w, w) / J])

    times = h * np.arange(1, n + 1)
    ref = solve_ivp(rhs, (0, times[-1]), np.concatenate([q0[3:], w0]), t_eval=times, rtol=1e-12, atol=1e-13,
                    method="DOP853").y[:4].T
    worst = 0.0
    for k in range(n):
        st = ga.step(st, h, None, t_new=times[k])
        a, b = st.q[3:7] / np.linalg.norm(st.q[3:7]), ref[k] / np.linalg.norm(ref[k])
        worst = max(worst, 2.0 * np.arctan2(np.linalg.norm(a[0] * b[1:] - b[0] * a[1:] - np.cross(a[1:], b[1:])),
                                            abs(a @ b)))
    assert worst < 1e-4, worst


# ----- one array on a free base: the base/array coupling without mirror symmetry ---------------------
def test_single_array_on_a_free_base_matches_the_linear_floating_frame_model():
    # One array (no mirror twin to cancel its pull on the base), no arms, free base.  Reference:
    # the linear floating-frame equations built here from scratch, M = [[m I, -[S]x, P], [[S]x,
    # I_o, H], [P^T, H^T, I]], K = diag(0, omega_j^2), with the rigid-plate properties in closed
    # form and the modal integrals int phi dm, int (rho x n) phi dm by a 400 x 160 midpoint grid
    # over the deflection field (not the FE quadrature the model uses; its error ~ (grid step)^2,
    # 1e-5).  The model linearizes its nonlinear floating-frame Lagrangian by complex step on the
    # constraint null space.  Elastic frequencies agree to 1e-4.
    cfg = config.load(MODELS / "paper_case.toml", {"arm.count": 0, "array.count": 1,
                                                   "base.inertia": [300.0, 384.0, 450.0]})
    system = CMSRSystem(cfg)
    got = [m.frequency for m in linear.modal_analysis(system).coupled]
    modes, ac = system.plate_modes, cfg.array
    L, W = ac.length, ac.width
    mu = ac.density * ac.thickness
    nx, ny = 400, 160
    x = (np.arange(nx) + 0.5) * L / nx
    y = (np.arange(ny) + 0.5) * W / ny - W / 2
    X, Y = np.meshgrid(x, y, indexing="ij")
    dm = mu * (L / nx) * (W / ny)
    phi = modes.deflection(np.column_stack([X.ravel(), Y.ravel()]))  # (points, n_modes)
    span, normal = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    chord = np.cross(normal, span)
    rho = np.array([0.0, ac.root_offset, 0.0]) + X.ravel()[:, None] * span + Y.ravel()[:, None] * chord
    P = np.outer(normal, dm * phi.sum(0))
    H = dm * np.cross(rho, normal).T @ phi
    m_s = mu * L * W
    centre = np.array([0.0, ac.root_offset + L / 2, 0.0])
    # thin rectangle: about its centre, (W^2, L^2, L^2 + W^2) m/12 about chord, span, normal
    own = m_s / 12 * np.diag([L**2, W**2, L**2 + W**2])
    shift = m_s * (centre @ centre * np.eye(3) - np.outer(centre, centre))
    m = cfg.base.mass + m_s
    S = m_s * centre
    Io = np.diag(cfg.base.inertia) + own + shift
    skew = np.array([[0, -S[2], S[1]], [S[2], 0, -S[0]], [-S[1], S[0], 0]])
    n = modes.n_modes
    M = np.block([[m * np.eye(3), -skew, P], [skew, Io, H], [P.T, H.T, np.eye(n)]])
    K = np.diag(np.concatenate([np.zeros(6), modes.frequencies**2]))
    w2 = np.sort(np.real(np.linalg.eigvals(np.linalg.solve(M, K))))
    expected = np.sqrt(w2[6:]) / (2 * np.pi)
    assert got == pytest.approx(expected, rel=1e-4)
    # and the coupling is real: a clamped plate's frequencies are not the answer
    assert np.max(np.abs(np.array(got) / (modes.frequencies / (2 * np.pi)) - 1)) > 1e-3
