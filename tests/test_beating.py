"""Beating predictor (model.md §11.6) against the exact two-oscillator problem, and against the
coupled modes of the full model."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmsr_fmu import config
from cmsr_fmu.analysis import beating, linear
from cmsr_fmu.simulation import Simulation
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS


@pytest.mark.parametrize(("w_m", "w_s", "mu"), [(3.0, 3.05, 0.02), (3.0, 3.0, 0.01), (3.0, 3.3, 0.03)])
def test_two_oscillators_period_and_exchange(w_m, w_s, mu):
    # Reference: the exact 2-DOF problem  [[1, μ], [μ, 1]] c'' + diag(ω_m², ω_s²) c = 0, started with
    # all energy in oscillator m (c_m'(0) = 1), integrated by DOP853.  Its beat period is
    # 2π/(ω+ - ω-) of the exact eigenfrequencies; the predictor's weak-coupling formula must match
    # to O(μ) relative (tolerance 5 μ), and the largest energy share of oscillator s to 10 %.
    M2 = np.array([[1.0, mu], [mu, 1.0]])
    K2 = np.diag([w_m**2, w_s**2])
    w_exact = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M2, K2)).real))
    eps, gamma, period, frac = beating.two_mode_prediction(w_m, w_s, mu)
    assert period == pytest.approx(2 * np.pi / (w_exact[1] - w_exact[0]), rel=5 * mu)

    Minv = np.linalg.inv(M2)
    p0 = np.array([1.0, mu])  # M2 c'(0) for c'(0) = [1, 0]
    t = np.linspace(0, 3 * period, 20000)
    sol = solve_ivp(lambda _, y: np.concatenate([y[2:], -Minv @ K2 @ y[:2]]), (0, t[-1]),
                    [0, 0, 1.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853")
    c, dc = sol.y[:2], sol.y[2:]
    e_s = 0.5 * dc[1] ** 2 + 0.5 * w_s**2 * c[1] ** 2  # energy of oscillator s alone
    e_tot = 0.5 * np.einsum("it,ij,jt->t", dc, M2, dc) + 0.5 * np.einsum("it,ij,jt->t", c, K2, c)
    assert (e_s / e_tot).max() == pytest.approx(frac, rel=0.1, abs=0.01)
    # the exact two-mode response used for amplitudes agrees with the integration
    assert np.allclose(beating.two_mode_response(w_m, w_s, mu, p0, t), c, atol=1e-7)


def test_verdict_thresholds():
    assert beating.verdict(0.9) == "beating"
    assert beating.verdict(0.2) == "weak exchange"
    assert beating.verdict(0.01) == "no beating"


def test_predicted_splitting_matches_coupled_modes_of_the_model():
    # The predictor reduces the coupled CMSR to two component modes.  Its coupled frequencies
    # ω̄ ± sqrt(ε² + Γ²)/2 must bracket the full model's coupled symmetric modes near 0.49 Hz to
    # within the neglected couplings (other modes, O(μ²)): 2 % of the splitting scale.
    s = CMSRSystem(config.load(MODELS / "paper_case.toml"))
    ma = linear.modal_analysis(s)
    pair = min(beating.predict(ma), key=lambda p: abs(p.epsilon))
    mean = np.pi * (pair.arm_hz + pair.array_hz)
    split = np.hypot(pair.epsilon, pair.gamma)
    predicted = np.array([mean - split / 2, mean + split / 2]) / (2 * np.pi)
    coupled = sorted(m.frequency for m in ma.symmetric_bending("coupled") if 0.3 < m.frequency < 0.7)
    coupled += sorted(m.frequency for m in ma.coupled if m.symmetry == "symmetric" and m.component == "arrays"
                      and 0.3 < m.frequency < 0.7)
    coupled = np.sort(coupled)[:2]
    assert coupled == pytest.approx(predicted, rel=0.02)


@pytest.mark.slow
def test_predictor_against_nonlinear_simulation():
    # Paper case at 45 MPa, small case (a) excitation: the array edge beats with the predicted period
    # (the time of the first envelope maximum is half a period) and amplitude.  Tolerances: 15 % on
    # the period and 25 % on the amplitude (the two-mode model leaves out the other modes and the
    # arrays' direct coupling to the first arm mode).
    cfg = config.load(MODELS / "paper_case.toml", {"arm.initial_tip_velocity": [0.0, 0.0, 0.05],
                                                    "solver.step": 0.01})
    s = CMSRSystem(cfg)
    sim = Simulation(cfg)
    ma = linear.modal_analysis(s)
    pair = min(beating.predict(ma, sim.state.v), key=lambda p: abs(p.epsilon))
    r = sim.run(1.2 * pair.period, 0.05, progress=False)
    edge = r["array[1].edge.middle"]
    window = int(round(2.0 / 0.05))  # envelope over ~one array period
    env = np.array([np.abs(edge[max(0, i - window):i + window]).max() for i in range(len(edge))])
    t_peak = r.time[int(np.argmax(env[: len(env) * 3 // 4]))]
    assert t_peak == pytest.approx(pair.period / 2, rel=0.15)
    assert env.max() == pytest.approx(pair.edge_amplitude, rel=0.25)
