"""Linearization and modes of the full model (model.md §11), against the nonlinear simulation."""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.analysis import linear
from cmsr_fmu.simulation import Simulation
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS
from .test_dynamics import fit_frequencies


def test_free_floating_system_has_exactly_six_rigid_modes():
    s = CMSRSystem(config.load(MODELS / "paper_case.toml"))
    freq, _ = linear.modes(linear.reduce(s, s.initial_positions(), np.zeros(s.n_c), s.make_inputs()))
    assert np.sum(np.abs(freq) < linear.RIGID_TOL_HZ) == 6
    assert freq[6] > 0.05  # the first elastic mode is well separated


def test_paper_case_component_frequencies_match_independent_linear_model():
    # docs/paper_case.md: the independent linear model that chose the parameter set (3D frame
    # elements, ACM plates) gives 0.1030 / 0.4900 Hz (arms, free base, rigid arrays), 0.0907 / 0.4809
    # (fixed base), 0.4913 / 3.0701 (clamped plate) and 0.5056 / 3.0987 (arrays, free base, rigid
    # arms).  Within 1 % (the issue's bound; measured: 0.05 % at most, on the plates' second mode,
    # whose meshes differ), and 0.1 % for the arms on the free base, which the paper prints.
    ma = linear.modal_analysis(CMSRSystem(config.load(MODELS / "paper_case.toml")))
    arms = [m.frequency for m in ma.symmetric_bending("arms")[:2]]
    arrays = [m.frequency for m in ma.symmetric_bending("arrays")[:2]]
    clamped = [f for f in ma.arrays_clamped_hz if f in (ma.arrays_clamped_hz[0], ma.arrays_clamped_hz[2])]
    assert arms == pytest.approx([0.1030, 0.4900], rel=1e-3)
    assert arrays == pytest.approx([0.5056, 3.0987], rel=0.01)
    assert clamped == pytest.approx([0.4913, 3.0701], rel=0.01)
    fixed = linear.modal_analysis(CMSRSystem(config.load(MODELS / "paper_case.toml", {"base.fixed": True})))
    f_fixed = sorted({round(m.frequency, 6) for m in fixed.coupled if m.component == "arms"})
    assert f_fixed[0] == pytest.approx(0.0907, rel=0.01)
    assert min(f for f in f_fixed if f > 0.3) == pytest.approx(0.4809, rel=0.01)


def test_mode_classification():
    ma = linear.modal_analysis(CMSRSystem(config.load(MODELS / "paper_case.toml")))
    for m in ma.coupled:
        assert sum(m.energy.values()) == pytest.approx(1.0)
        assert m.symmetry in ("symmetric", "antisymmetric")  # the straight paper case is mirror symmetric
    first = ma.symmetric_bending("arms")[0]
    assert first.component == "arms" and first.tip_direction == "z"
    assert first.energy["base"] > 0.1  # symmetric z bending drives the base (paper Sec. 4)


def small_amplitude_frequencies(cfg, signal, t_end, n):
    r = Simulation(cfg).run(t_end, 0.02, progress=False)
    return fit_frequencies(r.time, r[signal], n)


def test_linear_frequencies_match_small_amplitude_simulation():
    # Free-floating paper case, tiny symmetric tip velocity (linear regime), ρ∞ = 1, h = 10 ms
    # (period error (ω h)²/12 < 1e-4 at 0.5 Hz): the two dominant frequencies of the tip motion
    # equal the coupled linear frequencies within 1 % (issue).
    cfg = config.load(MODELS / "paper_case.toml", {"arm.initial_tip_velocity": [0, 0, 1e-3], "solver.step": 0.01,
                                                    "solver.rho_inf": 1.0, "array.damping_ratio": 0.0})
    ma = linear.modal_analysis(CMSRSystem(cfg))
    f_sim = small_amplitude_frequencies(cfg, "arm[1].tip.velocity.z", 60.0, 2)
    lin = np.array([m.frequency for m in ma.symmetric_bending("coupled")])
    nearest = np.array([lin[np.argmin(np.abs(lin - f))] for f in f_sim])
    assert f_sim == pytest.approx(nearest, rel=0.01)


def test_geometric_stiffness_of_cable_tension():
    # Equal tension on all four cables of the cantilever (no disks: each cable is one straight chord
    # from the root hole to the tip) compresses the backbone without bending it; the compression
    # lowers the bending frequencies (0.4686 -> 0.430 Hz at 0.05 N; near 0.2 N the first pair
    # buckles), and the linearization with the tension's Jacobian and the constraint Hessian must
    # predict the small-amplitude simulation about the tensioned equilibrium within 1 %, a
    # tolerance well inside the 8 % shift.
    base = {"solver.rho_inf": 1.0, "arm.initial_tip_velocity": [0, 0, 1e-3]}
    cfg0 = config.load(MODELS / "cantilever_arm.toml", base)
    tension = 0.05
    cfg1 = config.load(MODELS / "cantilever_arm.toml",
                       {**base, "inputs.tensions": [[tension] * 4], "simulation.initial_equilibrium": True})
    # the first bending pair is degenerate (y and z), so take the lowest elastic frequency
    f0 = linear.modal_analysis(CMSRSystem(cfg0)).coupled[0].frequency
    s1 = CMSRSystem(cfg1)
    f1 = linear.modal_analysis(s1, s1.make_inputs(tensions=cfg1.tension_table())).coupled[0].frequency
    assert f1 < 0.95 * f0
    f_sim = small_amplitude_frequencies(cfg1, "arm[1].tip.velocity.z", 20.0, 1)[0]
    assert f_sim == pytest.approx(f1, rel=0.01)


def test_torsion_modes_are_labelled_and_match_the_clamped_free_shaft():
    # The cantilever (tip point mass without rotary inertia): its torsion modes are those of a
    # clamped-free shaft, f_n = (2n - 1) / (4 L) sqrt(GJ / (rho J_p)) (Timoshenko & Young,
    # torsional vibration of shafts), independent of the tip's mass.  The rod's polar inertia is
    # lumped on the 17 nodes (second order in the element size: 0.1 % at 16 elements for the
    # first, 0.5 % for the second), so within 1 %.  Bending and axial modes must not be labelled
    # torsion; every torsion mode has more than 99 % of its strain energy in twist.
    s = CMSRSystem(config.load(MODELS / "cantilever_arm.toml"))
    ma = linear.modal_analysis(s, n_modes=60)
    L, sec = s.cfg.arm.module_length, s.section
    c = np.sqrt(sec.GJ / sec.rho_Jp)
    torsion = [m for m in ma.coupled if m.deformation == "torsion"]
    assert [m.frequency for m in torsion[:2]] == pytest.approx([c / (4 * L), 3 * c / (4 * L)], rel=0.01)
    assert all(m.strain["torsion"] > 0.99 for m in torsion)
    bending = [m for m in ma.coupled if m.deformation == "bending"]
    assert bending[0].frequency < torsion[0].frequency and all(m.strain["bending"] > 0.9 for m in bending[:4])


def test_paper_case_torsion_modes_are_not_symmetric_bending():
    # at 45 MPa the arms' first torsion pair (1.364 Hz) lies among the bending modes; it has no
    # place in "symmetric bending" (the paper's frequencies are bending frequencies)
    ma = linear.modal_analysis(CMSRSystem(config.load(MODELS / "paper_case.toml")))
    torsion = [m for m in ma.coupled if m.deformation == "torsion"]
    assert torsion and torsion[0].frequency == pytest.approx(1.364, abs=1e-3)
    assert not {m.frequency for m in torsion} & {m.frequency for m in ma.symmetric_bending("coupled")}
    assert not any(m.deformation == "torsion" for m in ma.symmetric_bending("arms"))
