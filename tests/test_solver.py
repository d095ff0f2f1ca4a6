"""The solver at the settings the model files ship with (docs/solver.md): refining the step
converges at second order, with the Newton error far below the discretization error; momentum
exact under any cable-tension history; base loads change it by their impulse.

References: Euler's equations with quaternion kinematics (scipy's DOP853 to 1e-12) for the
tumbling body; the same model at a much finer step for the cantilever and the paper case;
the trapezoidal quadrature of the external force and moment (computed here from the outputs).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmsr_fmu import config
from cmsr_fmu.analysis import linear
from cmsr_fmu.rotations import rotation_matrix
from cmsr_fmu.simulation import Simulation

from .conftest import MODELS

XYZ = "xyz"

# ----- a torque-free rigid body tumbling near its intermediate axis ------------------------------
J = np.array([1.0, 2.0, 3.0])
OMEGA0 = np.array([0.01, 1.0, 0.01])  # rad/s, body frame; the intermediate axis flips after ~8 s


def euler_reference(times):
    def rhs(_t, y):
        a, w = y[:4], y[4:]
        da = 0.5 * np.concatenate([[-a[1:] @ w], a[0] * w + np.cross(a[1:], w)])
        return np.concatenate([da, np.cross(J * w, w) / J])

    sol = solve_ivp(rhs, (0.0, times[-1]), np.concatenate([[1.0, 0.0, 0.0, 0.0], OMEGA0]), t_eval=times,
                    method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[:4].T


def attitude_error(qa, qb):
    """Largest rotation angle (rad) between two quaternion histories (normalized first)."""
    qa = qa / np.linalg.norm(qa, axis=1, keepdims=True)
    qb = qb / np.linalg.norm(qb, axis=1, keepdims=True)
    vec = qa[:, :1] * qb[:, 1:] - qb[:, :1] * qa[:, 1:] - np.cross(qa[:, 1:], qb[:, 1:])
    return float(np.max(2.0 * np.arctan2(np.linalg.norm(vec, axis=1), np.abs(np.sum(qa * qb, axis=1)))))


def tumbling(h, stop, **solver):
    cfg = config.from_dict({"arm": {"count": 0}, "array": {"count": 0},
                            "base": {"inertia": J.tolist(), "mass": 2.0, "initial_angular_velocity": OMEGA0.tolist()},
                            "solver": {"step": h, **solver}})
    r = Simulation(cfg).run(stop, 0.1, progress=False)
    return r.time, np.column_stack([r[f"base.quaternion.a{k}"] for k in range(4)])


def observed_order(errors, ratio=2.0):
    return np.log(errors[0] / errors[1]) / np.log(ratio)


def test_tumbling_body_converges_at_second_order_at_the_defaults():
    # Default solver settings (rho_inf 0.9, tolerance 1e-13), 10 s including the flip: the error
    # must fall 4x per halving (order 2 +- 0.2; measured 2.0), and at 5 ms it may exceed the error
    # of a Newton iteration converged to round-off by at most 5 % (measured: equal to 3 digits).
    t, q5 = tumbling(0.005, 10.0)
    _, q25 = tumbling(0.0025, 10.0)
    _, q5_tight = tumbling(0.005, 10.0, tolerance=1e-15)
    ref = euler_reference(t)
    errors = [attitude_error(q5, ref), attitude_error(q25, ref)]
    assert observed_order(errors) == pytest.approx(2.0, abs=0.2), errors
    assert errors[0] <= 1.05 * attitude_error(q5_tight, ref)
    assert errors[0] < 1e-4


@pytest.mark.slow
def test_tumbling_body_60_s_refined_to_a_quarter_step():
    # the case over 60 s at 5, 2.5 and 1.25 ms: second order at both halvings
    t, q5 = tumbling(0.005, 60.0)
    ref = euler_reference(t)
    errors = [attitude_error(q, ref) for q in (q5, tumbling(0.0025, 60.0)[1], tumbling(0.00125, 60.0)[1])]
    assert observed_order(errors[:2]) == pytest.approx(2.0, abs=0.25), errors
    assert observed_order(errors[1:]) == pytest.approx(2.0, abs=0.25), errors


# ----- the cantilever and the paper case against finer steps --------------------------------------
def smooth_cantilever(h):
    """The cantilever released from straight with the velocity of its first two bending modes in
    the xz plane (0.02 m/s at the tip): smooth data.  (The model file's velocity field, linear in
    arc length, has a kink at the clamp, and ten times this amplitude pumps energy into modes the
    step does not resolve: both converge at an apparent order below 2, docs/solver.md.)"""
    sim = Simulation(config.load(MODELS / "cantilever_arm.toml", {"solver.step": h}))
    system, q = sim.system, sim.state.q
    freq, shapes = linear.modes(linear.reduce(system, q, np.zeros(system.n_c), sim.inputs))
    tip_z = system.tip_dofs(0)[2]
    bending_z = np.flatnonzero((freq > 1e-3) & (np.abs(shapes[tip_z]) > 1e-3 * np.abs(shapes[tip_z]).max()))
    v = shapes[:, bending_z[0]] + shapes[:, bending_z[1]]
    sim.start_from(q, 0.02 * v / abs(v[tip_z]))
    return sim


def tip_history(h):
    r = smooth_cantilever(h).run(1.0, 0.01, progress=False)
    return np.column_stack([r[f"arm[1].tip.position.{c}"] for c in XYZ])


def base_history(h):
    r = Simulation(config.load(MODELS / "paper_case.toml", {"solver.step": h})).run(0.2, 0.01, progress=False)
    return np.column_stack([r[n] for n in [f"base.quaternion.a{k}" for k in range(4)]
                            + [f"base.position.{c}" for c in XYZ]])


@pytest.mark.parametrize(("history", "reference_step"), [(tip_history, 0.000625), (base_history, 0.0003125)],
                         ids=["cantilever-tip", "paper-case-base"])
def test_refining_the_step_converges_at_second_order(history, reference_step):
    # h = 5 ms (the default) and 2.5 ms against a reference at h/8 or h/16, at the model files'
    # solver settings: the error of the whole history must fall 4x (order 2 +- 0.25; measured
    # 1.99 and 2.03; the reference's own error is <= 1/16 of the 2.5 ms one)
    ref = history(reference_step)
    errors = [np.abs(history(h) - ref).max() for h in (0.005, 0.0025)]
    assert observed_order(errors) == pytest.approx(2.0, abs=0.25), errors


# ----- momentum -------------------------------------------------------------------------------
def free_arm(**over):
    """A 5 kg free-floating base with one two-module arm at rest, no arrays."""
    o = {"arm.count": 1, "array.count": 0, "base.mass": 5.0, "base.inertia": [0.5, 0.4, 0.3],
         "arm.initial_tip_velocity": [0.0, 0.0, 0.0]}
    o.update(over)
    return Simulation(config.load(MODELS / "paper_case.toml", o))


def momentum(sim):
    return sim.system.momentum_vector(sim.state.q, sim.state.v)


@pytest.mark.parametrize("rho_inf", [0.9, 1.0])
def test_momentum_exact_under_cable_steps_at_any_communication_step(rho_inf):
    # Cable tensions are internal forces: the total momentum must stay at its initial value (zero)
    # to 1e-10 of the momentum the base exchanges with the arm, for steps at t0, steps during the
    # run and communication steps of irregular sizes (without the projection: 1e-6 of it).
    sim = free_arm(**{"solver.rho_inf": rho_inf})
    tensions = np.zeros((1, sim.cfg.cables_per_arm))
    tensions[0, 0] = 4.0
    sim.set_inputs(tensions=tensions)  # a step at t0
    exchanged, worst = 0.0, 0.0
    for k, t in enumerate(np.cumsum([0.0073, 0.005, 0.0121, 0.05, 0.001, 0.0337, 0.08, 0.0049, 0.1, 0.0007])):
        if k in (3, 6):  # steps during the run
            tensions[0, k % sim.cfg.cables_per_arm] += 3.0
            sim.set_inputs(tensions=tensions)
        sim.advance(t)
        worst = max(worst, np.abs(momentum(sim)).max())
        exchanged = max(exchanged, np.linalg.norm(5.0 * sim.state.v[:3]))
    assert exchanged > 1e-3
    assert worst <= 1e-10 * exchanged, (worst, exchanged)


def test_base_loads_change_momentum_by_their_trapezoidal_impulse():
    # rho_inf = 1 is the trapezoidal rule: the momentum must change by sum h/2 (F_n + F_n+1) of
    # the inertial force A(a0) f and the moment r0 x A(a0) f + A(a0) tau about the origin, taken
    # here from the base outputs on the step grid (to round-off); an arm makes the momentum
    # nonlinear in the velocities, so without the projection it would not.
    sim = free_arm(**{"solver.rho_inf": 1.0, "base.initial_angular_velocity": [0.1, -0.2, 0.3]})
    f, tau = np.array([0.5, -0.3, 0.2]), np.array([0.02, 0.05, -0.01])
    sim.set_inputs(base_force=f, base_torque=tau)
    h = sim.cfg.solver.step

    def rate():
        o = sim.outputs()
        A = rotation_matrix(np.array([o[f"base.quaternion.a{k}"] for k in range(4)]))
        r0 = np.array([o[f"base.position.{c}"] for c in XYZ])
        return np.concatenate([A @ f, np.cross(r0, A @ f) + A @ tau])

    # the inputs are held from t0 on: the rate at the start of the first step is the loaded one
    p0, impulse, previous = momentum(sim), np.zeros(6), rate()
    for k in range(1, 101):
        sim.advance(k * h)
        current = rate()
        impulse += 0.5 * h * (previous + current)
        previous = current
    assert np.abs(momentum(sim) - p0 - impulse).max() <= 1e-12 * np.abs(impulse).max()


@pytest.mark.slow
def test_the_fast_cantilever_at_rho_1_completes():
    # the shared cantilever released with 2 m/s at the tip, 16 elements, 5 ms, rho_inf = 1: the
    # steps Newton cannot take are split (it diverged at 3.305 s before the sub-steps existed)
    sim = Simulation(config.load(MODELS / "cantilever_arm.toml", {"arm.initial_tip_velocity": [0.0, 0.0, 2.0],
                                                                   "solver.rho_inf": 1.0}))
    sim.advance(5.0)
    assert sim.time == 5.0 and np.all(np.isfinite(sim.state.q))
