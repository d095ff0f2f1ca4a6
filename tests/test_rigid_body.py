"""The base alone (no arms, no arrays) as a torque-free rigid body (model.md §2, §4, §10).

References: Euler's equations conserve the kinetic energy and the inertial angular momentum;
rotation about the axis of the intermediate moment of inertia is unstable, about the largest
and smallest stable (the tennis-racket theorem).
"""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

J = [1.0, 2.0, 3.0]


def bare_base(omega, h, v=(0.0, 0.0, 0.0), rho_inf=1.0):
    cfg = config.from_dict({"arm": {"count": 0}, "array": {"count": 0},
                            "base": {"inertia": J, "mass": 2.0, "initial_angular_velocity": list(omega),
                                     "initial_velocity": list(v)},
                            "solver": {"rho_inf": rho_inf, "step": h}})
    return Simulation(cfg)


def histories(sim, t_end, dt):
    r = sim.run(t_end, dt, progress=False)
    L = np.column_stack([r[f"momentum.angular.{c}"] for c in "xyz"])
    P = np.column_stack([r[f"momentum.linear.{c}"] for c in "xyz"])
    q = np.column_stack([r[f"base.quaternion.a{k}"] for k in range(4)])
    w = np.column_stack([r[f"base.angular_velocity.{c}"] for c in "xyz"])
    return r, L, P, q, w


def test_conservation_and_second_order_drift():
    # A precessing body: the momentum projection keeps linear and angular momentum exact (to
    # round-off); the energy, nonlinear in the quaternion velocities, only to O(h²): its drift must
    # fall ~4x per halving of h (slope 2 ± 0.2) and be small in absolute terms at h = 5 ms.
    drifts_E = []
    hs = [0.02, 0.01, 0.005]
    for h in hs:
        r, L, P, q, _ = histories(bare_base((0.6, 0.3, 1.0), h, v=(0.1, -0.2, 0.05)), 5.0, 0.1)
        E = r["energy.total"]
        drifts_E.append(np.abs(E - E[0]).max() / E[0])
        assert np.abs(P - P[0]).max() < 1e-14 * np.linalg.norm(P[0])
        assert np.abs(L - L[0]).max() < 1e-14 * np.linalg.norm(L[0])
        assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 1e-12
    assert np.polyfit(np.log(hs), np.log(drifts_E), 1)[0] == pytest.approx(2.0, abs=0.2)
    assert drifts_E[-1] < 1e-6


@pytest.mark.parametrize(("axis", "stable"), [(0, True), (1, False), (2, True)])
def test_tennis_racket(axis, stable):
    omega = np.full(3, 0.01)
    omega[axis] = 1.0
    _, L, _, _, w = histories(bare_base(omega, 0.02), 40.0, 0.2)
    swing = np.abs(w[:, axis] - w[0, axis]).max()
    if stable:
        assert swing < 0.01  # stays within the perturbation size
    else:
        assert w[:, axis].min() < -0.9  # the intermediate axis flips over
    assert np.abs(L - L[0]).max() / np.linalg.norm(L[0]) < 1e-3
