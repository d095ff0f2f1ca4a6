"""The controller-in-the-loop kit through the FMUs (docs/control.md): the arm controller FMU
(`cmsr build-controller`) validates, is named to fit CMSR.fmu and refuses what it cannot do; from
the paper case's own initial state (1.89 m/s at the tips) CMSR.fmu + ArmController.fmu + the
attitude controller as a slow despin loop meet the tip, tension and vibration targets in FMPy,
and libcosim running the same system from its SSP package gives the same histories."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.cli import main
from cmsr_fmu.control.controller import TipController
from cmsr_fmu.control.design import design_controller
from cmsr_fmu.control.loop import AttitudePD, closed_loop, open_loop
from cmsr_fmu.control.measurements import measurements
from cmsr_fmu.fmu.controller_build import build_controller_fmu, check_pairing

from .test_fmu_support import PAPER, Driver, built_fmu

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TIPS = {0: [2.98, -0.5, 0.2], 1: [2.98, 0.5, 0.2]}
STOP = 30.0


@pytest.fixture(scope="module")
def examples():
    sys.path.insert(0, str(EXAMPLES))
    try:
        return importlib.import_module("fmpy_arm_loop"), importlib.import_module("ssp_arm_loop")
    finally:
        sys.path.remove(str(EXAMPLES))


@pytest.fixture(scope="module")
def design():
    return design_controller(config.load(PAPER), TIPS)


@pytest.fixture(scope="module")
def fmus(design, examples, tmp_path_factory):
    out = tmp_path_factory.mktemp("controllers")
    attitude = sys.modules["libcosim_attitude_loop"].build_controller(out)
    return built_fmu(PAPER), build_controller_fmu(design, out / "ArmController.fmu"), attitude


@pytest.fixture(scope="module")
def fmpy_run(fmus, design, examples):
    loop, ssp = examples
    cmsr, arm, attitude = fmus
    return loop.run(cmsr, arm, STOP, design.step, attitude_fmu=attitude, attitude_values=ssp.attitude_values())


def tip_errors(design, names, values) -> np.ndarray:
    read = [names.index(n) for n in design.layout.outputs()]
    tips = np.array([measurements(y[read], design.layout)[design.layout.slices()["position"]] for y in values])
    return np.linalg.norm(tips.reshape(len(values), -1, 3) - design.targets, axis=2)


def test_controller_fmu_validates_and_is_named_after_cmsr(fmus, design, tmp_path):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    cmsr, arm, attitude = fmus
    for fmu in (arm, attitude):
        assert validate_fmu(str(fmu)) == []
    assert check_pairing(cmsr, arm) == []
    variables = {v.name: v for v in read_model_description(str(arm)).modelVariables}
    assert {n for n, v in variables.items() if v.causality == "output"} == set(design.output_names)
    assert float(variables["arm[1].tip.target.z"].start) == design.targets[0, 2] == 0.2
    assert variables["arm[1].cable[1].length"].unit == "m"
    # a controller for another structure (the paper case with one arm) does not fit the paper
    # case: its names exist there too, but it would read only part of the robot
    one_arm = design_controller(config.load(PAPER, {"arm.count": 1}), {0: [2.98, 0.0, 0.2]})
    problems = check_pairing(cmsr, build_controller_fmu(one_arm, tmp_path / "Other.fmu"))
    assert len(problems) == 2 and all("another structure" in p for p in problems)
    assert "does not read arm[2]" in problems[0] and "does not drive arm[2].cable[1].tension" in problems[1]


def test_closed_loop_from_the_paper_case_initial_state(fmpy_run, design):
    # tip regulation to a target about 0.2 m off the straight pose from the paper case's own
    # initial state (tips at 1.89 m/s): both tips within 1 mm of their targets from 25 s on
    times, names, values = fmpy_run
    errors = tip_errors(design, names, values)
    assert errors[times >= 25.0].max() < 1e-3
    assert errors[times <= 3.0].max() > 0.5  # what it comes from: the initial swing, caught


def test_tensions_stay_within_bounds_and_the_api_gives_the_same_loop(fmpy_run, design):
    # the same loop on the model API (control.loop) gives the FMU histories, and its record of the
    # commands shows every tension within [0, max_tension] throughout.  The catch of the initial
    # swing is a saturated, switching phase that amplifies round-off (the two agree to 1e-19 at
    # first and differ by up to 6e-3 at 30 s: an e-folding every 0.15 s), so the histories are
    # compared over its first second; both then meet the same targets.
    times, names, values = fmpy_run
    result, commands = closed_loop(config.load(PAPER), TipController(design), STOP,
                                   attitude=AttitudePD(*sys.modules["libcosim_attitude_loop"].gains(
                                       **sys.modules["ssp_arm_loop"].ATTITUDE)))
    api = result.values[:, [result.names.index(n) for n in names]]
    first = times <= 1.0
    np.testing.assert_allclose(api[first], values[first], rtol=0, atol=1e-9)
    assert tip_errors(design, names, api)[times >= 25.0].max() < 1e-3
    assert commands.min() >= 0.0 and commands.max() <= design.max_tension
    assert commands.max() == pytest.approx(design.max_tension)  # the catch of the initial swing saturates


def test_vibration_suppression_against_the_operating_point_held(fmpy_run, design):
    # RMS of array[1].edge.middle over 10-30 s at least 3x lower than with the operating-point
    # tensions held open loop (same despin attitude loop)
    times, names, values = fmpy_run
    edge = values[:, names.index("array[1].edge.middle")]
    window = (times >= 10.0) & (times <= 30.0)
    closed = np.sqrt(np.mean(edge[window] ** 2))
    ssp = sys.modules["ssp_arm_loop"]
    held, _ = open_loop(config.load(PAPER), design.tensions, STOP, design.step,
                        attitude=AttitudePD(*sys.modules["libcosim_attitude_loop"].gains(**ssp.ATTITUDE)))
    open_ = np.sqrt(np.mean(held["array[1].edge.middle"][window] ** 2))
    assert open_ > 3.0 * closed


def test_libcosim_runs_the_ssp_system_as_fmpy_does(fmus, design, examples, fmpy_run, tmp_path):
    pytest.importorskip("libcosimpy")
    pytest.importorskip("pyssp_standard")
    _, ssp = examples
    cmsr, arm, attitude = fmus
    stop = 1.0  # the first second, before the catch amplifies round-off (see above)
    package = ssp.write_ssp(cmsr, arm, attitude, tmp_path / "ArmLoop.ssp", stop_time=stop, step=design.step)
    assert ssp.check_ssp(package) == []
    times, names, values = fmpy_run
    read = [names.index(n) for n in design.layout.outputs()]
    t, cosim = ssp.run_ssp(package, design.layout.outputs(), stop_time=stop, step=design.step)
    reference = values[1:len(t) + 1, read]
    np.testing.assert_allclose(cosim, reference, rtol=0, atol=1e-9)


def test_controller_fmu_refuses_another_step_and_bad_inputs(fmus, design):
    _, arm, _ = fmus
    fmu = Driver(arm, instance_name="refusing")
    try:
        fmu.set({"base.velocity.x": float("nan")})
        with pytest.raises(Exception, match="fmi2DoStep"):
            fmu.step(design.step)
        assert any("base.velocity.x" in m and "finite" in m for _, m in fmu.messages)
        fmu.set({"base.velocity.x": 0.0})
        with pytest.raises(Exception, match="fmi2DoStep"):
            fmu.step(2 * design.step)
        assert any("designed for 0.01 s" in m for _, m in fmu.messages)
        fmu.step(design.step)  # the design's step with finite inputs goes through
    finally:
        fmu.free()


def test_cli_build_controller(tmp_path, capsys):
    out = tmp_path / "ctrl.fmu"
    assert main(["build-controller", "--tip", "1=2.98,-0.5,0.2", "--tip", "2=2.98,0.5,0.2", "--output", str(out),
                 "--design", str(tmp_path / "d.json")]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and (tmp_path / "d.json").is_file() and "dominant closed-loop poles" in text
    assert main(["build-controller", "--tip", "1=3.3,-0.5,0.2", "--output", str(tmp_path / "x.fmu")]) == 1
    assert "out of reach" in capsys.readouterr().err
