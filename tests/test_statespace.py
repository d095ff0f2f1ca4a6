"""Linear state-space model (cmsr_fmu.analysis.statespace) against the nonlinear simulation and against
the rigid-body physics of the free-floating plant (model.md §9, §11)."""


import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.analysis.statespace import StateSpace, linearize, output_values, rigid_body_motions
from cmsr_fmu.cli import main
from cmsr_fmu.simulation import Simulation

from .conftest import MODELS

# Comparison runs: ρ∞ = 1 (no numerical damping: generalized-α is then the trapezoidal rule,
# period error (ω h)²/12) at the default Newton tolerance, tight enough for responses of 1e-6..1e-3 m.
STILL = {"arm.initial_tip_velocity": [0.0, 0.0, 0.0], "solver.rho_inf": 1.0}


@pytest.fixture(scope="module")
def paper():
    cfg = config.load(MODELS / "paper_case.toml", {**STILL, "solver.step": 0.00125})
    sim = Simulation(cfg)
    ss = linearize(cfg, system=sim.system)
    return cfg, ss, sim


@pytest.fixture(scope="module")
def cantilever():
    cfg = config.load(MODELS / "cantilever_arm.toml", {**STILL, "solver.step": 0.0025})
    return cfg, Simulation(cfg)


def nonlinear_step(sim: Simulation, ss: StateSpace, input_name: str, amplitude: float, times,
                   h: float | None = None) -> np.ndarray:
    """Restart ``sim`` at the operating point of ``ss`` (at rest) and record the deviations of the
    state-space outputs for a step of one input."""
    u = ss.u0.copy()
    u[ss.input_index(input_name)] += amplitude
    n_t = sim.system.n_arms * sim.cfg.cables_per_arm
    sim.set_inputs(tensions=u[:n_t].reshape(sim.system.n_arms, -1), base_force=u[n_t:n_t + 3],
                   base_torque=u[n_t + 3:])
    sim.start_from(ss.q_eq, np.zeros_like(ss.q_eq))
    cols = [sim.output_names.index(n) for n in ss.output_names]
    rows = [sim.output_vector()[cols]]
    for t in times[1:]:
        sim.advance(t, max_step=h)
        rows.append(sim.output_vector()[cols])
    return np.array(rows) - ss.x0_outputs


def group_errors(ss: StateSpace, y_lin, y_nl, groups: dict[str, list[str]]) -> dict[str, float]:
    """Per output group (a scalar or the components of one vector): the largest deviation between
    the two responses over time and components, relative to the peak magnitude (vector norm) of
    the nonlinear response."""
    out = {}
    for label, names in groups.items():
        k = [ss.output_index(n) for n in names]
        peak = np.max(np.linalg.norm(y_nl[:, k], axis=1))
        assert peak > 0, label
        out[label] = float(np.max(np.abs(y_lin[:, k] - y_nl[:, k])) / peak)
    return out


def vec(prefix, comps="xyz"):
    return [f"{prefix}.{c}" for c in comps]


PAPER_GROUPS = {
    "arm[1].tip.position.z": ["arm[1].tip.position.z"],
    "arm[2].tip.position.z": ["arm[2].tip.position.z"],
    "base.quaternion (a1..a3)": vec("base.quaternion", ("a1", "a2", "a3")),
    "base.angular_velocity": vec("base.angular_velocity"),
    "array[1].edge": vec("array[1].edge", ("middle", "corner1", "corner2")),
    "array[2].edge": vec("array[2].edge", ("middle", "corner1", "corner2")),
}


# ------------------------------------------------------------------------------------------------
# small-signal step responses: state space vs. the nonlinear FMU model

# Tolerance budget for "within 1 % of the peak" (measured values in the report of the issue):
# - integrator: with ρ∞ = 1 the method is the trapezoidal rule, whose phase error after time T
#   is ω T (ω h)²/12 per mode.  A cable step excites the arms' bending modes of 8-28 Hz that
#   reach the base rate and the arrays' edges; at h = 2.5 ms their phase error over 2 s gives
#   1-1.5 % on those outputs, at h = 1.25 ms about 0.3 % (4x less, second order).  The kHz
#   axial modes of the backbone are not resolved at any affordable h, which is why outputs they
#   dominate (tip x, tip velocity, tip attitude, cable lengths) are not compared: their
#   amplitude in the compared outputs is < 0.1 % of the peak.
# - nonlinearity: relative error of the linear model grows with the step amplitude.  For the
#   paper case (disks every 0.2 m) it is ~1e-3 per N; for the cantilever, whose cable runs in a
#   straight chord from root to tip (no intermediate disks), the cable's lateral pull on the
#   bent rod makes it ~1.6 per N (tension / Euler load of the rod, 0.22 N): hence its 1 mN step.
def test_paper_case_cable_step_matches_nonlinear(paper):
    cfg, ss, sim = paper
    times = np.linspace(0.0, 2.0, 101)
    y_nl = nonlinear_step(sim, ss, "arm[1].cable[1].tension", 0.2, times)
    y_lin = ss.step_response("arm[1].cable[1].tension", 0.2, times)
    err = group_errors(ss, y_lin, y_nl, PAPER_GROUPS)
    print("paper case, 0.2 N on arm[1].cable[1]:", {k: f"{v:.2e}" for k, v in err.items()})
    assert max(err.values()) < 0.01, err
    # the scalar part of the base quaternion has no first-order response; its true change is
    # second order in the rotation (1 - cos(θ/2) ≈ |a_v|²/2)
    a0 = ss.output_index("base.quaternion.a0")
    av = [ss.output_index(n) for n in vec("base.quaternion", ("a1", "a2", "a3"))]
    assert np.all(y_lin[:, a0] == 0.0)
    assert np.max(np.abs(y_nl[:, a0])) <= np.max(np.sum(y_nl[:, av] ** 2, axis=1)) + 1e-12


def test_paper_case_base_torque_step_matches_nonlinear(paper):
    cfg, ss, sim = paper
    times = np.linspace(0.0, 2.0, 101)
    y_nl = nonlinear_step(sim, ss, "base.torque.x", 0.5, times, h=0.0025)
    y_lin = ss.step_response("base.torque.x", 0.5, times)
    groups = {k: v for k, v in PAPER_GROUPS.items() if "position" not in k}
    groups["arm[1].tip.position"] = vec("arm[1].tip.position")
    groups["momentum.angular"] = vec("momentum.angular")
    err = group_errors(ss, y_lin, y_nl, groups)
    print("paper case, 0.5 N m base torque x:", {k: f"{v:.2e}" for k, v in err.items()})
    assert max(err.values()) < 0.01, err


@pytest.mark.parametrize("pretension", [0.0, 0.05])
def test_cantilever_cable_step_matches_nonlinear(cantilever, pretension):
    # With 0.05 N on each of the four cables the first bending frequency drops 8 % (0.469 ->
    # 0.430 Hz): the comparison checks the geometric stiffness of the pretension (cable-force
    # Jacobian and multiplier-weighted constraint Hessian) in the nonlinear and the linear model.
    cfg, sim = cantilever
    ss = linearize(cfg, tensions=pretension, system=sim.system)
    if pretension:  # a regression pin of our model (no independent value): 0.4304 Hz
        assert ss.frequencies[0] == pytest.approx(0.4304, rel=2e-3)
    times = np.linspace(0.0, 2.0, 101)
    y_nl = nonlinear_step(sim, ss, "arm[1].cable[1].tension", 1e-3, times)
    y_lin = ss.step_response("arm[1].cable[1].tension", 1e-3, times)
    err = group_errors(ss, y_lin, y_nl, {"arm[1].tip.position.z": ["arm[1].tip.position.z"]})
    print(f"cantilever, T* = {pretension} N, 1 mN on cable 1:", {k: f"{v:.2e}" for k, v in err.items()})
    assert max(err.values()) < 0.01, err
    # the base is fixed: no rigid-body modes, no base motion
    assert ss.n_rigid == 0
    assert np.all(ss.C[[ss.output_index(n) for n in vec("base.position")]] == 0.0)


# ------------------------------------------------------------------------------------------------
# the output map and the operating point against the FMU's output function
def test_output_matrix_matches_fmu_outputs(paper):
    cfg, ss, sim = paper
    rng = np.random.default_rng(1)
    x = rng.standard_normal(ss.n_states)
    n = ss.n_states // 2
    cols = [sim.output_names.index(nm) for nm in ss.output_names]
    sim.start_from(ss.q_eq, np.zeros_like(ss.q_eq))
    y0 = sim.output_vector()[cols]
    np.testing.assert_allclose(ss.x0_outputs, y0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(output_values(sim.system, ss.q_eq, 0 * ss.q_eq, list(ss.output_names)), y0, atol=0)

    def outputs_at(s):
        from dataclasses import replace
        sim.state = replace(sim.state, q=ss.q_eq + s * (ss.N @ x[:n]), v=s * (ss.N @ x[n:]))
        return sim.output_vector()[cols]

    h = 1e-6  # central difference: error O(h²) on the outputs' curvature
    jac = (outputs_at(h) - outputs_at(-h)) / (2 * h)
    lin = ss.C @ x
    np.testing.assert_allclose(lin, jac, rtol=0, atol=1e-7 * np.max(np.abs(lin)))
    # units follow the FMU's variable table
    assert ss.output_units[ss.output_index("base.angular_velocity.x")] == "rad/s"
    assert ss.input_units[ss.input_index("base.torque.z")] == "N.m"
    assert ss.input_names[:2] == ("arm[1].cable[1].tension", "arm[1].cable[2].tension")
    assert not any(nm.startswith(("energy.", "solver.")) for nm in ss.output_names)


# ------------------------------------------------------------------------------------------------
# rigid-body structure of the free-floating plant
def test_six_rigid_body_modes_at_zero_tension(paper):
    cfg, ss, sim = paper
    s = np.sort(np.abs(ss.eigenvalues()))
    # 6 double integrators (Jordan blocks): their eigenvalues scatter to ~sqrt(eps |A|) ~ 1e-4
    # rad/s numerically; the lowest elastic mode is the arms' 0.09 Hz = 0.57 rad/s
    assert np.all(s[:12] < 1e-3) and s[12] > 0.5, s[:14]
    assert ss.n_rigid == 6 and np.all(ss.frequencies[:6] == 0.0) and ss.frequencies[6] > 0.08


def rigid_rayleigh(ss: StateSpace, system) -> np.ndarray:
    """ω² of the 6 rigid motions of the whole system in the model's stiffness and mass."""
    Z = np.linalg.lstsq(ss.N, rigid_body_motions(system, ss.q_eq), rcond=None)[0]
    return np.abs(np.linalg.eigvals(np.linalg.solve(Z.T @ ss.mass @ Z, Z.T @ ss.stiffness @ Z)))


def test_rigid_body_modes_stay_zero_under_asymmetric_pretension(paper):
    # An asymmetric pretension bends the arms; the cable pulls on the root quaternions radially,
    # the clamp hands that to the base quaternion, and the free system's base-norm multiplier is
    # then not zero (0.008 here).  Leaving it out of the constraint Hessian would give the base a
    # spurious rotational stiffness: "rigid" modes at ~4e-4 Hz.
    cfg, _, sim = paper
    table = np.zeros((2, 8))
    table[0, 0], table[1, 5] = 20.0, 7.0
    ss = linearize(cfg, tensions=table, system=sim.system)
    w_rigid = np.sqrt(rigid_rayleigh(ss, sim.system))
    w_1 = 2 * np.pi * ss.frequencies[6]
    assert np.max(w_rigid) < 1e-5 * w_1, w_rigid / w_1
    # the cables are internal: no net momentum change with or without pretension
    mom = [ss.output_index(n) for n in vec("momentum.linear") + vec("momentum.angular")]
    cables = [k for k, nm in enumerate(ss.input_names) if ".cable[" in nm]
    scale = np.abs(ss.C[mom] @ ss.B[:, ss.input_index("base.force.x")]).max()
    assert np.abs(ss.C[mom] @ ss.B[:, cables]).max() < 1e-9 * scale


def test_input_momentum_projection(paper):
    # d/dt of the total momentum right after a step (x = 0) is C_momentum B: the base force
    # gives F (body frame = inertial at rest), the torque τ and no linear momentum, and the
    # cable tensions nothing at all (internal forces).
    cfg, ss, sim = paper
    lin = [ss.output_index(n) for n in vec("momentum.linear")]
    ang = [ss.output_index(n) for n in vec("momentum.angular")]
    rate_lin, rate_ang = ss.C[lin] @ ss.B, ss.C[ang] @ ss.B
    f = [ss.input_index(n) for n in vec("base.force")]
    tau = [ss.input_index(n) for n in vec("base.torque")]
    cables = [k for k, nm in enumerate(ss.input_names) if ".cable[" in nm]
    np.testing.assert_allclose(rate_lin[:, f], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rate_ang[:, tau], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rate_lin[:, tau], 0.0, atol=1e-9)
    np.testing.assert_allclose(rate_ang[:, f], 0.0, atol=1e-9)  # force through the origin (base centroid)
    np.testing.assert_allclose(np.vstack([rate_lin, rate_ang])[:, cables], 0.0, atol=1e-9)
    # and with no input the momentum stays constant: C_momentum A = 0 (internal stiffness)
    rows = ss.C[lin + ang]
    assert np.abs(rows @ ss.A).max() < 1e-8 * np.abs(rows).max() * np.abs(ss.A).max()


def centre_of_mass(system, q) -> np.ndarray:
    """Centre of mass of the whole CMSR (with the arrays' elastic first moment ``A(a0) P η``)."""
    return system.centers_of_mass(q)["total"][1]


def test_base_force_moves_centre_of_mass_uniformly(paper):
    # a force on the base accelerates the centre of mass by F / m_total whatever the arms and
    # arrays do (exact in the linear model: the force's direction changes only to second order)
    cfg, ss, sim = paper
    s = sim.system
    m_total = s.centers_of_mass(ss.q_eq)["total"][0]
    n = ss.n_states // 2
    h = 1e-6  # Jacobian of the centre of mass along the basis columns (central differences)
    J = np.column_stack([(centre_of_mass(s, ss.q_eq + h * ss.N[:, j]) - centre_of_mass(s, ss.q_eq - h * ss.N[:, j]))
                         / (2 * h) for j in range(n)])
    times = np.linspace(0.0, 2.0, 41)
    force = np.array([0.3, -0.2, 0.5])
    u = np.zeros(ss.n_inputs)
    u[[ss.input_index(nm) for nm in vec("base.force")]] = force
    x = ss.state_response(u, times)
    y = x @ ss.C.T
    com = x[:, :n] @ J.T
    expected = np.outer(times**2, force) / (2 * m_total)
    np.testing.assert_allclose(com, expected, rtol=0, atol=1e-7 * np.abs(expected).max())
    p = y[:, [ss.output_index(nm) for nm in vec("momentum.linear")]]
    # (round-off: the matrix exponential of A, whose kHz axial modes make |A| ~ 4e7, is good to ~1e-9)
    np.testing.assert_allclose(p, np.outer(times, force), rtol=0, atol=1e-7 * np.abs(force).max() * times[-1])


# ------------------------------------------------------------------------------------------------
# modal truncation, files, command line
def test_modal_truncation(paper):
    cfg, ss, sim = paper
    n_z = ss.n_states // 2
    full_modal = linearize(cfg, n_modes=n_z - 6, system=sim.system)
    times = np.linspace(0.0, 2.0, 21)
    for name in ("arm[1].cable[1].tension", "base.torque.y"):
        a, b = ss.step_response(name, 1.0, times), full_modal.step_response(name, 1.0, times)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * np.abs(a).max())  # same model, other basis
    small = linearize(cfg, n_modes=10, system=sim.system)
    assert small.n_states == 2 * 16 and small.state_names[6] == "mode[1]"
    np.testing.assert_allclose(small.frequencies, ss.frequencies[:16], rtol=1e-9, atol=1e-12)
    assert np.sum(np.abs(small.eigenvalues()) < 1e-3) == 12
    # the rigid-body response (base rotation under a torque) is carried by the kept modes
    k = small.output_index("base.quaternion.a2")
    y_full, y_small = ss.step_response("base.torque.y", 1.0, times), small.step_response("base.torque.y", 1.0, times)
    assert np.max(np.abs(y_small[:, k] - y_full[:, k])) < 0.02 * np.max(np.abs(y_full[:, k]))


@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_save_load_round_trip(paper, tmp_path, suffix):
    ss = paper[1]
    path = ss.save(tmp_path / f"plant{suffix}")
    back = StateSpace.load(path)
    for name in StateSpace._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(ss, name), err_msg=name)
    for name in StateSpace._NAMES:
        assert getattr(back, name) == getattr(ss, name), name
    assert back.n_rigid == ss.n_rigid and back.model == ss.model
    if suffix == ".mat":
        import scipy.io
        raw = scipy.io.loadmat(path)
        assert raw["A"].shape == ss.A.shape and raw["output_names"].dtype == object


def test_cli_linearize(tmp_path, capsys):
    out = tmp_path / "ss.mat"
    rc = main(["linearize", str(MODELS / "cantilever_arm.toml"), "--tension", "0.05", "--tension",
               "arm[1].cable[2]=0.02", "--modes", "4", "--out", str(out)])
    assert rc == 0 and out.is_file()
    ss = StateSpace.load(out)
    assert ss.n_states == 8 and list(ss.u0[:4]) == [0.05, 0.02, 0.05, 0.05]
    assert "wrote" in capsys.readouterr().out
    assert main(["linearize", str(MODELS / "cantilever_arm.toml"), "--out", str(tmp_path / "ss.csv")]) == 2
    assert main(["linearize", str(MODELS / "cantilever_arm.toml"), "--tension", "abc"]) == 2
    assert "--tension 'abc'" in capsys.readouterr().err
