"""Inverse statics (cmsr_fmu/analysis/statics.py, model.md §12.1): against the pure-bending arc
of a follower cable moment, the forward equilibrium, and an independent quadratic-program solver."""

import json

import numpy as np
import pytest
import scipy.optimize as sopt

from cmsr_fmu import config
from cmsr_fmu.analysis.equilibrium import solve_equilibrium
from cmsr_fmu.analysis.statics import (
    UnreachableTarget,
    base_frame_tips,
    inverse_statics,
    min_norm_in_box,
    tip_sensitivity,
)
from cmsr_fmu.cli import main
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS


@pytest.fixture(scope="module")
def paper():
    return CMSRSystem(config.load(MODELS / "paper_case.toml"))


def arc_arm(disks: int) -> CMSRSystem:
    """The cantilever with a massless disk at every node, so that the cables follow the backbone;
    routing radius 50 mm: the cable's axial compression (T / EA) stays below 3e-4 of the bend."""
    cfg = config.load(MODELS / "cantilever_arm.toml", {"arm.disks_per_module": disks, "arm.elements_per_interval": 1,
                                                       "arm.disk.mass": 1e-9, "arm.disk.inertia_axial": 0.0,
                                                       "arm.disk.inertia_transverse": 0.0, "arm.routing_radius": 0.05,
                                                       "arm.disk.radius": 0.06})
    return CMSRSystem(cfg)


def arc_tensions(s: CMSRSystem, angle: float, direction: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse statics of the tip of a circular arc bent by ``angle`` toward ``direction`` (from
    +z toward -y), and the tensions of the exact elastica (see the test below)."""
    L, rho = s.cfg.arm.module_length, s.cfg.arm.routing_radius
    total = s.section.EI * angle / (rho * L)
    expected = np.array([total * np.cos(direction), total * np.sin(direction), 0.0, 0.0])
    arc = L * (1.0 - expected.sum() / s.section.EA)  # the cables' pull shortens the backbone by ΣT / EA
    plane = np.array([0.0, -np.sin(direction), np.cos(direction)])
    tip = arc * np.sin(angle) / angle * np.array([1.0, 0.0, 0.0]) + arc * (1 - np.cos(angle)) / angle * plane
    result = inverse_statics(s, {0: tip}, max_tension=1e3)
    assert result.max_error < 1e-9
    return result.tensions[0], expected


@pytest.mark.parametrize("seed", range(6))
def test_min_norm_in_box_matches_an_independent_qp_solver(seed):
    # argmin |x|² with J x = b, 0 <= x <= u, against scipy's SLSQP on the same program
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(3, 8))
    x_feasible = rng.uniform(0, 1, size=8)
    b = J @ x_feasible
    upper = np.full(8, 1.2)
    x = min_norm_in_box(J, b, upper)
    ref = sopt.minimize(lambda z: z @ z, x_feasible, jac=lambda z: 2 * z, method="SLSQP",
                        bounds=[(0, 1.2)] * 8, constraints=[{"type": "eq", "fun": lambda z: J @ z - b,
                                                              "jac": lambda z: J}],
                        options={"ftol": 1e-15, "maxiter": 500})
    assert ref.success
    np.testing.assert_allclose(J @ x, b, atol=1e-10)
    assert x.min() >= 0 and x.max() <= 1.2
    assert x @ x <= ref.x @ ref.x + 1e-9  # at least as small as the reference optimum
    np.testing.assert_allclose(x, ref.x, atol=1e-6)


def test_min_norm_in_box_reports_an_infeasible_program():
    J = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert min_norm_in_box(J, np.array([3.0, 0.5]), np.ones(3)) is None  # needs x1 + x2 = 3 with both <= 1
    assert min_norm_in_box(J, np.array([-0.1, 0.5]), np.ones(3)) is None  # needs a negative x


@pytest.mark.parametrize("angle, direction", [(0.8, 0.0), (0.6, np.deg2rad(30.0))])
def test_target_on_a_pure_bending_arc_needs_the_arc_tension(angle, direction):
    # A frictionless cable ending at the tip puts the follower moment T rho on the module, which
    # bends into a circular arc of curvature kappa = T rho / EI (exact for the elastica).  Its tip
    # at angle theta lies at L (sin(theta)/theta, (1 - cos(theta))/theta) in the bending plane.
    # Bending toward a direction psi between the +z (cable 1) and -y (cable 2) holes, the least
    # squares of nonnegative tensions with the moment T_total = EI theta / (rho L) along psi is
    # (T_total cos psi, T_total sin psi, 0, 0): the pull splits onto the two holes on that side.
    # Tolerance 1e-3: with 31 disks the straight cable chords between them make 6e-4 at 0.8 rad
    # (second order in the disk spacing: next test).
    tensions, expected = arc_tensions(arc_arm(31), angle, direction)
    np.testing.assert_allclose(tensions, expected, rtol=1e-3, atol=1e-3 * expected.max())


def test_arc_tension_converges_at_second_order_in_the_disk_spacing():
    errors = [arc_tensions(arc_arm(n), 0.8, 0.0) for n in (15, 31)]
    ratio = (errors[0][0][0] / errors[0][1][0] - 1) / (errors[1][0][0] / errors[1][1][0] - 1)
    assert ratio == pytest.approx(4.0, rel=0.1)  # spacing halved: a quarter of the error


def test_two_arms_round_trip_and_mirror_symmetry(paper):
    # the forward equilibrium of the tensions found, solved from the straight pose with its own
    # load stepping, puts both tips on their targets; the mirror-image targets give the same
    # tensions to both arms, and each arm's +y and -y cables carry equal tension (the target
    # lies in the arm's own x-z plane)
    targets = {0: [2.9, -0.5, 0.3], 1: [2.9, 0.5, 0.3]}
    result = inverse_statics(paper, targets, min_tension=0.0, max_tension=100.0)
    eq = solve_equilibrium(paper, paper.make_inputs(result.tensions), load_steps=4)
    tips = base_frame_tips(paper, eq.q)
    for arm, target in targets.items():
        np.testing.assert_allclose(tips[arm], target, atol=1e-8)
    np.testing.assert_allclose(result.tensions[0], result.tensions[1], atol=1e-6)
    for module in range(2):
        t = result.tensions[0, 4 * module:4 * module + 4]
        assert t[1] == pytest.approx(t[3], abs=1e-6)
    assert result.tensions.min() >= 0.0 and result.tensions.max() <= 100.0


def test_pretension_floor_is_kept_and_reached(paper):
    result = inverse_statics(paper, {0: [2.95, -0.5, 0.25]}, min_tension=5.0)
    assert result.tensions.min() >= 5.0 - 1e-12
    assert np.isclose(result.tensions[0], 5.0).any()  # the floor is active: least squares above it
    np.testing.assert_array_equal(result.tensions[1], 5.0)  # the untargeted arm stays at the floor
    assert result.max_error < 1e-9


def test_tip_sensitivity_is_the_derivative_of_the_equilibrium(paper):
    # implicit-function theorem against central differences of the forward equilibrium
    T = np.zeros((2, 8))
    T[0, [0, 5]] = [12.0, 7.0]
    u = paper.make_inputs(T)
    eq = solve_equilibrium(paper, u, load_steps=2)
    S = tip_sensitivity(eq.held_system, eq, u)[0]
    for c in (0, 2, 5):
        d = np.zeros_like(T)
        d[0, c] = 1e-3
        tips = [base_frame_tips(paper, solve_equilibrium(paper, paper.make_inputs(T + s * d), q0=eq.q,
                                                         lam0=eq.lam, u0=u).q)[0] for s in (1, -1)]
        np.testing.assert_allclose(S[:, c], (tips[0] - tips[1]) / 2e-3, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("target, reason", [
    ([3.05, -0.5, 0.0], "negative tension"),  # farther than the straight arm reaches: a cable would push
    ([2.5, -0.5, 0.0], "more than the maximum tension"),  # straight but 0.5 m shorter: axial compression
])
def test_unreachable_target_names_arm_distance_and_reason(paper, target, reason):
    with pytest.raises(UnreachableTarget) as info:
        inverse_statics(paper, {0: target})
    exc = info.value
    assert exc.arm == 1 and reason in exc.reason and reason in str(exc)
    assert exc.distance == pytest.approx(np.linalg.norm(exc.nearest - target))
    assert exc.distance > 0.01
    assert "arm 1" in str(exc) and "nearest tip position reached" in str(exc)


def test_bad_targets_and_bounds_are_rejected(paper):
    with pytest.raises(ValueError, match="arm 3"):
        inverse_statics(paper, {2: [3, 0, 0]})
    with pytest.raises(ValueError, match="finite"):
        inverse_statics(paper, {0: [3, np.nan, 0]})
    with pytest.raises(ValueError, match="min_tension < max_tension"):
        inverse_statics(paper, {0: [3, -0.5, 0.1]}, min_tension=50, max_tension=20)


def test_cli_statics_json_and_unreachable_exit_code(capsys):
    assert main(["statics", "--tip", "1=2.95,-0.5,0.2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["tensions"]) == {f"arm[{a}].cable[{c}].tension" for a in (1, 2) for c in range(1, 9)}
    assert data["errors_m"]["arm[1]"] < 1e-9
    assert main(["statics", "--tip", "1=3.2,-0.5,0"]) == 1
    err = capsys.readouterr().err
    assert "arm 1" in err and "out of reach" in err and "m left" in err
    assert main(["statics", "--tip", "5=3,0,0"]) == 2
    assert "arm 5 does not exist" in capsys.readouterr().err
    assert main(["statics", "--tip", "1=a,b"]) == 2
