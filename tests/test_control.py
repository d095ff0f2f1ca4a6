"""The arm controller designed from the plant (cmsr_fmu/control, model.md §12): the design's own
consistency (rigid modes, the design loop, the runtime law against the loop matrices), the
measurement map, saturation and anti-windup, files, bad input, and the closed loop on the
model API against the design's predicted poles."""

import json

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.analysis.statics import UnreachableTarget
from cmsr_fmu.control.controller import ControllerInputError, TipController
from cmsr_fmu.control.design import DesignSettings, bending_map, design_controller
from cmsr_fmu.control.law import ControllerDesign, DesignError
from cmsr_fmu.control.loop import closed_loop, identify_poles
from cmsr_fmu.control.measurements import Layout, measurement_jacobian, measurements
from cmsr_fmu.rotations import quat_from_rotvec, quat_mul, rotation_matrix
from cmsr_fmu.system import CMSRSystem

from .conftest import MODELS

TIPS = {0: [2.98, -0.5, 0.2], 1: [2.98, 0.5, 0.2]}


@pytest.fixture(scope="module")
def paper():
    cfg = config.load(MODELS / "paper_case.toml")
    return cfg, CMSRSystem(cfg)


@pytest.fixture(scope="module")
def design(paper):
    cfg, system = paper
    return design_controller(cfg, TIPS, system=system)


def test_measurements_are_blind_to_a_rigid_motion_of_the_whole_robot():
    # tips and their velocities relative to the base, in the base frame: turning and shifting
    # everything (r -> R r + d) while superposing a rigid spin w and drift u (v -> R v + w x r + u,
    # body rate -> body rate + R_b^T w) leaves them unchanged
    layout = Layout(2, 2, 4, 2)
    rng = np.random.default_rng(1)
    y = rng.normal(size=len(layout.outputs()))
    y[6:10] = quat_from_rotvec(rng.normal(size=3))
    a = quat_from_rotvec(np.array([0.3, -0.2, 0.5]))
    R, d, w, u = rotation_matrix(a), np.array([0.2, -1.0, 3.0]), np.array([0.1, 0.4, -0.2]), np.array([1.0, 2.0, 0.5])
    moved = y.copy()
    moved[6:10] = quat_mul(a, y[6:10])
    moved[10:13] = y[10:13] + rotation_matrix(moved[6:10]).T @ w
    for r, v in [(slice(0, 3), slice(3, 6))] + [(slice(13 + 6 * i, 16 + 6 * i), slice(16 + 6 * i, 19 + 6 * i))
                                                for i in range(2)]:
        moved[r] = R @ y[r] + d
        moved[v] = R @ y[v] + np.cross(w, moved[r]) + u
    np.testing.assert_allclose(measurements(moved, layout), measurements(y, layout), atol=1e-12)
    # the complex-step Jacobian against central differences
    J = measurement_jacobian(y, layout)
    e = 1e-6
    fd = np.column_stack([(measurements(y + e * np.eye(y.size)[j], layout)
                           - measurements(y - e * np.eye(y.size)[j], layout)) / (2 * e) for j in range(y.size)])
    np.testing.assert_allclose(J, fd, atol=1e-8)


def test_bending_map_pulls_without_axial_load():
    # a unit pull of a module puts the moment rho toward y or z on it and no net tension
    G = bending_map(Layout(1, 2, 4, 0))
    phi = 0.5 * np.pi + 2 * np.pi * np.arange(4) / 4
    for module in range(2):
        for axis, direction in enumerate((np.cos(phi), np.sin(phi))):
            column = G[4 * module:4 * module + 4, 2 * module + axis]
            assert column.sum() == pytest.approx(0.0, abs=1e-15)
            assert column @ direction == pytest.approx(1.0)  # moment rho * 1 along the axis
            assert column @ (np.sin(phi) if axis == 0 else np.cos(phi)) == pytest.approx(0.0, abs=1e-15)


def test_design_is_stable_and_its_runtime_is_the_design_loop(design):
    # every pole of the design loop inside the unit circle; the runtime law driven by the design
    # model (measurements synthesized from its C and D through the measurement map's linear
    # inverse, exact to second order: a 1 um step keeps that below 1e-6 of the response) gives
    # the loop's step response
    assert np.abs(design.closed_loop_poles()).max() < 1.0
    offset = np.array([[0.0, 0.0, 1e-6], [0.0, 1e-6, 0.0]])
    expected = design.step_response(offset, 400)
    controller = TipController(design)
    # the tips of the operating point (the design's targets are the ones asked for: within 1e-9 m)
    at_rest = measurements(design.y0, design.layout)[design.layout.slices()["position"]].reshape(-1, 3)
    assert np.abs(at_rest - design.targets).max() < 1e-9
    J = measurement_jacobian(design.y0, design.layout)
    J_inv = np.linalg.pinv(J)
    x = np.zeros(design.A.shape[0])
    previous = np.zeros(design.G.shape[0])
    tips = []
    for _ in range(400):
        applied = controller.command - design.tensions.ravel()
        m = design.C @ x + design.D @ previous  # what the plant's outputs show at this sample
        tips.append(m[design.layout.slices()["position"]])
        controller.update(design.y0 + J_inv @ m, at_rest + offset)
        x = design.A @ x + design.B @ applied
        previous = applied
    # 1e-5: the operating point meets the targets asked for to 2.5e-12 m, which is 2.5e-6 of this step
    np.testing.assert_allclose(np.array(tips), expected, rtol=0, atol=1e-5 * np.abs(expected).max())
    Phi, Gamma, H = design.loop_matrices()  # the steady state: the integrators put the tips on the new targets
    final = H @ np.linalg.solve(np.eye(Phi.shape[0]) - Phi, Gamma @ offset.ravel())
    np.testing.assert_allclose(final, offset.ravel(), rtol=0, atol=1e-9 * 1e-6)


def test_rigid_modes_are_dropped_because_cables_cannot_move_them(paper, design):
    # the design keeps only elastic modes: a rigid motion is not excited by internal cable forces
    # and not seen by the base-frame measurements; both are checked inside design_controller,
    # which raises if the operating point is not an equilibrium of the free robot
    assert design.frequencies.min() > 0.05 and design.frequencies.max() < 10.0
    assert design.A.shape == (2 * design.frequencies.size,) * 2


def test_saturation_keeps_tensions_within_bounds_and_holds_the_integrators(design):
    controller = TipController(design)
    y = design.y0.copy()
    y[design.layout.outputs().index("arm[1].tip.velocity.z")] += 5.0  # a violent measured motion
    for _ in range(5):
        controller.update(y)
        assert controller.command.min() >= 0.0 and controller.command.max() <= design.max_tension
    assert controller.saturated.any()
    held = controller.integral.copy()
    controller.update(y)
    arm1 = slice(0, 3)
    if controller.saturated[:8].any():  # arm 1 saturated: its integrators did not move
        np.testing.assert_array_equal(controller.integral[arm1], held[arm1])


def test_design_file_round_trip_and_model_check(tmp_path, paper, design):
    cfg, _ = paper
    path = design.save(tmp_path / "design.json")
    again = ControllerDesign.load(path)
    for name in ControllerDesign._ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(design, name))
    assert again.check_model(cfg) == []
    stiffer = config.with_overrides(cfg, {"arm.backbone.E": 120e6})
    assert "another parameter set" in again.check_model(stiffer)[0]
    one_arm = config.with_overrides(cfg, {"arm.count": 1})
    assert "structure" in again.check_model(one_arm)[0]
    data = json.loads(path.read_text())
    data["format"] = "something else"
    with pytest.raises(DesignError, match="format"):
        ControllerDesign.from_dict(data)


def test_bad_measurements_and_targets_are_named(design):
    controller = TipController(design)
    y = design.y0.copy()
    y[3] = np.nan
    with pytest.raises(ControllerInputError, match="base.velocity.x"):
        controller.update(y)
    named = dict(zip(design.layout.outputs(), design.y0, strict=True))
    del named["arm[2].tip.position.y"]
    with pytest.raises(ControllerInputError, match=r"arm\[2\].tip.position.y.*another structure"):
        controller.update(named)
    with pytest.raises(ControllerInputError, match="not a target input"):
        controller.update(design.y0, {"arm[3].tip.target.x": 1.0})


def test_a_target_far_from_the_design_point_is_warned_once(design):
    warnings = []
    controller = TipController(design, warn=warnings.append)
    far = design.targets.copy()
    far[0, 2] += 0.2
    for _ in range(3):
        controller.update(design.y0, far)
    assert len(warnings) == 1 and "arm[1].tip.target" in warnings[0] and "operating point" in warnings[0]


def test_bad_designs_are_refused(paper):
    cfg, system = paper
    with pytest.raises(UnreachableTarget, match="arm 1"):
        design_controller(cfg, {0: [2.5, -0.5, 0.0]}, system=system)  # needs more than 100 N
    with pytest.raises(DesignError, match="step"):
        DesignSettings(step=0.0)
    with pytest.raises(DesignError, match="min_tension"):
        DesignSettings(min_tension=200.0)


def test_closed_loop_poles_from_rest_match_the_design(paper, design):
    # From the operating point at rest (no initial motion, base free), a 1 mm step of both tip
    # targets: the linear regime.  (1) The tip response of the closed loop on the nonlinear model
    # against the design loop's: within 2 % (L2 over 15 s; measured 0.9 %; a 1 cm step gives 6 %,
    # the bend's nonlinearity).  (2) The dominant poles of the design loop (largest share in the
    # tip response) against those the eigensystem realization algorithm identifies from the model's
    # response: within 10 % in frequency and damping, the slow real pole (the integrators) in
    # decay rate.  The real poles faster than 1 s decay within the first 100 samples, where the
    # unmodelled fast dynamics also sit, and are not separable by the identification; they are
    # covered by (1).  The same identification of the design's own response recovers every
    # dominant pole to 1e-6, so a difference is the plant's, not the method's.
    cfg, _ = paper
    rest = config.with_overrides(cfg, {"arm.initial_tip_velocity": [0.0, 0.0, 0.0],
                                       "simulation.initial_equilibrium": True,
                                       "inputs.tensions": design.tensions.tolist()})
    offset = np.full((2, 3), 0.0)
    offset[:, 2] = 1e-3
    start = 100
    result, commands = closed_loop(rest, TipController(design), 16.0,
                                   targets=lambda t: design.targets + (offset if t >= start * design.step else 0.0))
    read = [result.names.index(n) for n in design.layout.outputs()]
    tips = np.array([measurements(y[read], design.layout)[design.layout.slices()["position"]] for y in result.values])
    response = tips[start:] - (design.targets + offset).ravel()
    predicted = design.step_response(offset, len(response)) - offset.ravel()
    assert np.linalg.norm(response - predicted) < 0.02 * np.linalg.norm(predicted)
    poles, _ = identify_poles(response, design.step, 40)
    own, _ = identify_poles(predicted, design.step, 40)
    checked = 0
    for pole in design.dominant_poles(offset, 6):
        w, zeta = 2 * np.pi * pole["frequency_hz"], pole["damping"]
        s = -zeta * w + 1j * w * np.sqrt(max(0.0, 1 - zeta**2))
        assert np.abs(own - s).min() < 1e-6 * abs(s)
        found = poles[np.argmin(np.abs(poles - s))]
        if zeta > 1 - 1e-9:
            if w > 1.0:
                continue  # a fast real pole (see above)
            assert -found.real == pytest.approx(w, rel=0.1)
        else:
            assert abs(found) == pytest.approx(w, rel=0.1)
            assert -found.real / abs(found) == pytest.approx(zeta, rel=0.1)
        checked += 1
    assert checked >= 4
    assert commands.min() >= 0.0 and commands.max() <= design.max_tension
