"""Whole-system dynamics against independent references: Euler-Bernoulli tip-mass cantilever
frequencies from the free response, and the conservation laws of the free-floating paper case
(model.md §10 checks; paper Fig. 12)."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

from .conftest import MODELS
from .test_backbone_physics import tip_mass_roots

# ------------------------------------------------------------------------------------------------
# cantilever: frequencies of the free response


def fit_frequencies(t, y, n_modes=2):
    """Frequencies (Hz) of a sum of undamped sinusoids: the strongest FFT peaks above the static
    offset (each masking its Hann main lobe, ±2/T), refined by nonlinear least squares on the time signal."""
    y = y - y.mean()
    n_pad = 16 * len(y)
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y)), n_pad))
    freqs = np.fft.rfftfreq(n_pad, t[1] - t[0])
    lobe = 2.0 / (t[-1] - t[0])
    spec[freqs < lobe] = 0.0  # no static offset
    f0 = []
    for _ in range(n_modes):
        i = int(np.argmax(spec))
        f0.append(freqs[i])
        spec[np.abs(freqs - freqs[i]) < 1.5 * lobe] = 0.0
    f0 = np.sort(f0)

    def resid(p):
        f, ab = p[:n_modes], p[n_modes:].reshape(n_modes, 2)
        arg = 2 * np.pi * f[:, None] * t
        return (ab[:, :1] * np.cos(arg) + ab[:, 1:] * np.sin(arg)).sum(0) - y

    p0 = np.concatenate([f0, np.full(2 * n_modes, np.std(y))])
    return np.sort(least_squares(resid, p0, x_scale="jac").x[:n_modes])


def test_cantilever_free_response_frequencies():
    # 16 elements, h = 5 ms, ρ∞ = 1: small tip velocity (linear regime: amplitude/L ~ 1e-3, so the
    # geometric frequency shift is ~1e-6).  Reference: the Euler-Bernoulli tip-mass frequency
    # equation.  Tolerance 0.5 % (the issue's): the generalized-α period error at ω2 h = 0.2 is
    # about (ω h)²/12 = 0.3 %, the spatial error of 16 elements < 1e-4.
    cfg = config.load(MODELS / "cantilever_arm.toml", {"solver.rho_inf": 1.0, "arm.initial_tip_velocity": [0, 0, 0.01]})
    sim = Simulation(cfg)
    r = sim.run(10.0, 0.01, progress=False)
    s = sim.system
    mu = cfg.arm.tip.mass / (s.section.rho_A * cfg.arm.module_length)
    exact = tip_mass_roots(mu) ** 2 * np.sqrt(s.section.EI / (s.section.rho_A * cfg.arm.module_length**4)) / (2 * np.pi)
    # the tip velocity weights mode 2 by ω2/ω1 ~ 10 relative to the displacement, well above leakage
    f = fit_frequencies(r.time, r["arm[1].tip.velocity.z"])
    assert f == pytest.approx(exact, rel=5e-3)


# ------------------------------------------------------------------------------------------------
# free-floating paper case: conservation


def conservative_paper_case(**over):
    # A moderate case (a) excitation (0.1 m/s at the tips); no damping, rho_inf = 1.
    o = {"solver.rho_inf": 1.0, "array.damping_ratio": 0.0, "arm.initial_tip_velocity": [0.0, 0.0, 0.1]}
    o.update(over)
    return Simulation(config.load(MODELS / "paper_case.toml", o))


def drifts(r):
    E = r["energy.total"]
    P = np.column_stack([r[f"momentum.linear.{c}"] for c in "xyz"])
    H = np.column_stack([r[f"momentum.angular.{c}"] for c in "xyz"])
    scale_H = np.linalg.norm(H[0]) or 1.0
    return (np.abs(E - E[0]) / E[0], np.abs(P - P[0]).max() / np.linalg.norm(P[0]),
            np.abs(H - H[0]).max() / scale_H)


@pytest.fixture(scope="module")
def paper_run():
    sim = conservative_paper_case()
    return sim, sim.run(20.0, 0.05, progress=False)


def test_energy_bounded_without_drift(paper_run):
    # ρ∞ = 1, no damping, no input, 20 s: relative energy error < 1e-4, and no trend: the error
    # oscillates with the configuration (an O(h²) effect of the scheme), so we fit a straight line
    # to the signed error and require that even extrapolated to 100x the run it stays below 1e-4.
    _, r = paper_run
    E = r["energy.total"]
    signed = (E - E[0]) / E[0]
    assert np.abs(signed).max() < 1e-4
    slope = np.polyfit(r.time, signed, 1)[0]
    assert abs(slope) * 100 * r.time[-1] < 1e-4, slope


def test_momentum_conserved_to_round_off(paper_run):
    # no external input: the momentum projection (docs/solver.md) keeps linear and angular
    # momentum at their initial values to round-off (1e-12 of their size) over 20 s
    _, r = paper_run
    _, p_rel, h_rel = drifts(r)
    assert p_rel < 1e-12 and h_rel < 1e-12, (p_rel, h_rel)


def test_quaternion_norms(paper_run):
    sim, r = paper_run
    qb = np.column_stack([r[f"base.quaternion.a{k}"] for k in range(4)])
    assert np.abs(np.linalg.norm(qb, axis=1) - 1).max() < 1e-10
    nodes = sim.state.q[sim.system.node_dofs[:, 3:7]]
    assert np.abs(np.linalg.norm(nodes, axis=1) - 1).max() < 1e-10


@pytest.mark.slow
def test_calibrated_excitation_conserves_energy_to_second_order():
    # the model file's own (large) excitation (the tips sweep 3.4 m): energy within 1e-4 over 20 s,
    # falling ~4x when h is halved (the scheme's O(h²) error, not a bug's); momentum exact
    drift = []
    for step in (0.005, 0.0025):
        sim = Simulation(config.load(MODELS / "paper_case.toml", {"solver.rho_inf": 1.0, "array.damping_ratio": 0.0,
                                                                   "solver.step": step}))
        e_rel, p_rel, h_rel = drifts(sim.run(20.0, 0.1, progress=False))
        assert e_rel.max() < 1e-4 and p_rel < 1e-12 and h_rel < 1e-12
        drift.append(e_rel.max())
    assert drift[0] / drift[1] == pytest.approx(4.0, rel=0.25)


def test_case_b_centre_of_mass_stays_while_base_moves_plus_x():
    # Paper Fig. 12(a): opposite initial arm velocities give zero total momentum; the base moves
    # +x while the arms' centre of mass moves -x, and the system's centre of mass stays put.
    sim = conservative_paper_case(**{"arm.initial_velocity_pattern": "opposite"})
    c0 = sim.system.centers_of_mass(sim.state.q)
    sim.advance(4.0)
    c1 = sim.system.centers_of_mass(sim.state.q)
    dx_base = c1["base"][1][0] - c0["base"][1][0]
    dx_arms = c1["arms"][1][0] - c0["arms"][1][0]
    assert dx_base > 0 and dx_arms < 0
    # momentum balance: m_base dx_base + m_arms dx_arms = 0
    assert c1["base"][0] * dx_base == pytest.approx(-c1["arms"][0] * dx_arms, rel=1e-6)
    assert np.linalg.norm(c1["total"][1] - c0["total"][1]) < 1e-9
    # and the base rotates about x (antisymmetric arm motion)
    w = sim.outputs()
    off_axis = max(abs(w["base.angular_velocity.y"]), abs(w["base.angular_velocity.z"]))
    assert abs(w["base.angular_velocity.x"]) > 10 * off_axis
