"""CMSR.fmu built with pythonfmu and run by FMPy: validation, CLI, simulate_fmu with inputs,
hand-stepped FMU2Slave (state, reset, instances), agreement with the direct API, controllers
in the loop, communication-step independence and failure statuses."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

from .test_fmu_support import CANTILEVER, PAPER, Driver, block_installed, built_fmu, run_python

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import fmi2Discard, fmi2Fatal  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"
QUIET = {"arm.initial_tip_velocity.z": 0.0}  # the paper case starts with a tip velocity (Fig. 7a)



# ----- build, validate, inspect, simulate ------------------------------------------------------
@pytest.mark.parametrize("model", [PAPER, CANTILEVER], ids=["paper_case", "cantilever_arm"])
def test_fmpy_validate_reports_no_problems(model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(built_fmu(model))) == []


def test_build_script_writes_an_fmu_and_rejects_a_bad_model(tmp_path):
    out = tmp_path / "CMSR.fmu"
    ok = subprocess.run([sys.executable, "build_fmu.py", "--config", str(CANTILEVER), "--output", str(out)],
                        capture_output=True, text=True, cwd=REPO, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert out.is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm.backbone]\nE = -1.0\n")
    failed = subprocess.run([sys.executable, "build_fmu.py", "--config", str(bad), "--output", str(tmp_path / "x.fmu")],
                            capture_output=True, text=True, cwd=REPO, timeout=120)
    assert failed.returncode == 2 and "arm.backbone.E = -1.0: must be > 0" in failed.stderr


def test_fmu_bundles_the_package_under_its_code_id_and_the_entry_script_under_its_build_id():
    """Two models of one code: the same bundled package (one cache of compiled kernels), their own
    entry scripts (pythonfmu imports the slave module by name)."""
    import zipfile

    from cmsr_fmu.fmu import build

    listings = {model: zipfile.ZipFile(built_fmu(model)).namelist() for model in (PAPER, CANTILEVER)}
    for model, names in listings.items():
        packages = {n.split("/")[1] for n in names if n.startswith("resources/cmsr_fmu_")}
        assert packages == {f"cmsr_fmu_{build.code_id()}"}
        assert f"resources/cmsr_{build.build_id(model)}.py" in names
        assert "resources/model.toml" in names and "documentation/variables.md" in names
    assert build.build_id(PAPER) != build.build_id(CANTILEVER)


def test_fmpy_info_and_simulate_from_the_command_line(tmp_path):
    fmu = str(built_fmu(PAPER))
    info = subprocess.run([sys.executable, "-m", "fmpy", "info", fmu], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "Model Name         CMSR" in info.stdout
    out = tmp_path / "out.csv"
    sim = subprocess.run([sys.executable, "-m", "fmpy", "simulate", fmu, "--stop-time", "0.2",
                          "--output-file", str(out)], capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr
    rows = list(csv.reader(out.open()))
    assert rows[0][0] == "time" and float(rows[-1][0]) == pytest.approx(0.2)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
def test_no_use_after_free_in_pythonfmu_teardown(tmp_path):
    # pythonfmu 0.7's binary resets a static shared_ptr after its destructor ran; whether the heap
    # corruption aborts the process depends on memory layout (it did in a fresh venv), so check
    # deterministically with valgrind that the slave's atexit guard removes the invalid access.
    # the reference kernels: this checks the teardown, and numba's LLVM compiler under valgrind takes hours
    env = dict(os.environ, PYTHONMALLOC="malloc", CMSR_FMU_COMPILED="0")
    p = subprocess.run(["valgrind", "--num-callers=8", sys.executable, "-m", "fmpy", "simulate",
                        str(built_fmu(CANTILEVER)), "--stop-time", "0.02", "--output-file", str(tmp_path / "o.csv")],
                       capture_output=True, text=True, timeout=900, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "finalizePythonInterpreter" not in p.stderr
    assert "Invalid free" not in p.stderr and "Invalid write" not in p.stderr


@pytest.mark.slow
def test_fmpy_simulate_ten_seconds(tmp_path):
    out = tmp_path / "out.csv"
    sim = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(built_fmu(PAPER)), "--stop-time", "10",
                          "--output-file", str(out)], capture_output=True, text=True, timeout=600)
    assert sim.returncode == 0, sim.stderr
    assert float(list(csv.reader(out.open()))[-1][0]) == pytest.approx(10.0)


def test_tension_step_bends_the_arm_toward_the_cable_and_momentum_stays_constant():
    """Cable 1 runs through the +z holes: its tension bends arm 1 up (+z) about -y; the base
    counter-rotates about +y; internal forces leave the total momentum at zero."""
    signal = np.array([(0.0, 0.0), (0.1, 0.0), (0.1, 20.0), (1.0, 20.0)],
                      dtype=[("time", float), ("arm[1].cable[1].tension", float)])
    names = ["arm[1].tip.position.z", "arm[2].tip.position.z", "base.angular_velocity.y"]
    names += [f"momentum.{kind}.{c}" for kind in ("linear", "angular") for c in "xyz"]
    result = fmpy.simulate_fmu(str(built_fmu(PAPER)), stop_time=1.0, output_interval=0.05, start_values=QUIET,
                               input=signal, output=names)
    assert result["time"][-1] == pytest.approx(1.0)  # a Discard would end the result early
    before = result["time"] <= 0.1
    assert np.all(result["arm[1].tip.position.z"][before] == 0.0)
    assert result["arm[1].tip.position.z"][-1] > 0.01
    assert abs(result["arm[2].tip.position.z"][-1]) < 0.1 * result["arm[1].tip.position.z"][-1]
    assert result["base.angular_velocity.y"][-1] > 1e-3
    base_momentum = 384.0 * np.max(np.abs(result["base.angular_velocity.y"]))  # J_y * omega_y, N m s
    for kind in ("linear", "angular"):  # exact to round-off (the momentum projection, docs/solver.md)
        drift = max(np.max(np.abs(result[f"momentum.{kind}.{c}"])) for c in "xyz")
        assert drift < 1e-10 * base_momentum, (kind, drift)


def test_momentum_stays_zero_over_irregular_communication_steps_with_tension_steps():
    rng = np.random.default_rng(7)
    d = Driver(built_fmu(PAPER), start_values=QUIET)
    names = [f"momentum.{kind}.{c}" for kind in ("linear", "angular") for c in "xyz"]
    worst, swing = 0.0, 0.0
    for k in range(25):
        if k % 5 == 0:
            d.set({"arm[1].cable[1].tension": float(rng.uniform(0, 30)), "arm[2].cable[3].tension": 10.0})
        d.step(float(rng.uniform(0.0005, 0.03)))
        worst = max(worst, np.abs(d.get(names)).max())
        swing = max(swing, 576.0 * np.abs(d.get(["base.velocity.z", "base.velocity.y"])).max())
    assert swing > 1e-4 and worst < 1e-10 * swing, (worst, swing)
    d.free()


# ----- the FMU against the direct API ----------------------------------------------------------
def test_fmu_outputs_equal_the_direct_api():
    params = {"arm.backbone.E": 60e6, **QUIET}
    d = Driver(built_fmu(PAPER), start_values=params)
    sim = Simulation(config.with_overrides(config.load(PAPER), {"arm.backbone.E": 60e6,
                                                                 "arm.initial_tip_velocity": [0.0, 0.0, 0.0]}))
    assert d.outputs == sim.output_names
    np.testing.assert_allclose(d.output_vector(), sim.output_vector(), rtol=1e-12, atol=1e-12)
    tensions = np.zeros((2, 8))
    for k in range(1, 11):
        tensions[0, 4] = 2.0 * k  # a ramp on cable 5 of arm 1, held over each step
        d.set({"arm[1].cable[5].tension": tensions[0, 4], "base.torque.z": 0.1 * k})
        sim.set_inputs(tensions=tensions, base_torque=[0.0, 0.0, 0.1 * k])
        d.step(0.02)
        sim.advance(0.02 * k)
        np.testing.assert_allclose(d.output_vector(), sim.output_vector(), rtol=1e-12, atol=1e-12)
    d.free()


# ----- state, reset, instances -------------------------------------------------------------------
def test_get_set_and_serialized_state_continue_bitwise_identically():
    d = Driver(built_fmu(PAPER), start_values=QUIET)
    d.set({"arm[2].cable[2].tension": 15.0})
    d.run(0.1, 0.02)
    state = d.slave.getFMUstate()
    data = d.slave.serializeFMUstate(state)
    reference = d.run(0.2, 0.02)
    copy = d.slave.deSerializeFMUstate(data)
    for saved in (state, copy):
        d.slave.setFMUstate(saved)
        d.time = 0.1
        np.testing.assert_array_equal(d.run(0.2, 0.02), reference)
    d.slave.freeFMUstate(state)
    d.slave.freeFMUstate(copy)
    d.free()


def test_serialized_state_continues_bitwise_in_another_process(tmp_path):
    fmu = built_fmu(CANTILEVER)
    d = Driver(fmu, start_values={"arm.backbone.E": 50e6})
    d.set({"arm[1].cable[1].tension": 0.2, "arm[1].cable[2].tension": 0.1})
    d.run(0.1, 0.02)
    state = d.slave.getFMUstate()
    (tmp_path / "state.bin").write_bytes(d.slave.serializeFMUstate(state))
    d.slave.freeFMUstate(state)
    reference = d.run(0.2, 0.02)
    d.free()
    code = """
        import sys
        import numpy as np
        from pathlib import Path
        from tests.test_fmu_support import Driver
        fmu, tmp = Path(sys.argv[1]), Path(sys.argv[2])
        d = Driver(fmu)  # default parameters: the state brings its own
        state = d.slave.deSerializeFMUstate((tmp / "state.bin").read_bytes())
        d.slave.setFMUstate(state)
        d.time = 0.1
        np.save(tmp / "rows.npy", d.run(0.2, 0.02))
        d.free()
    """
    done = run_python(code, str(fmu), str(tmp_path))
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(np.load(tmp_path / "rows.npy"), reference)


def test_reset_returns_to_the_model_file_values():
    d = Driver(built_fmu(CANTILEVER), start_values={"arm.backbone.E": 90e6})
    first = d.run(0.1, 0.05)
    d.slave.reset()
    assert d.get("arm.backbone.E") == 45e6  # back to the start value
    d.time = 0.0
    d.initialize({"arm.backbone.E": 90e6})
    np.testing.assert_array_equal(d.run(0.1, 0.05), first)
    d.free()


def test_two_instances_with_different_parameters_are_independent():
    fmu = built_fmu(CANTILEVER)
    soft = Driver(fmu, "soft", {"arm.backbone.E": 45e6})
    stiff = Driver(fmu, "stiff", {"arm.backbone.E": 120e6})
    for x in (soft, stiff):
        x.set({"arm[1].cable[1].tension": 0.2})
    rows = {"soft": [], "stiff": []}
    for _ in range(5):  # interleaved
        for name, x in (("soft", soft), ("stiff", stiff)):
            x.step(0.04)
            rows[name].append(x.output_vector())
    stiff.free()
    alone = Driver(fmu, "alone", {"arm.backbone.E": 45e6})
    alone.set({"arm[1].cable[1].tension": 0.2})
    np.testing.assert_array_equal(alone.run(0.2, 0.04)[1:], np.array(rows["soft"]))
    assert not np.allclose(rows["soft"][-1], rows["stiff"][-1])
    soft.free()
    alone.free()


def test_two_fmus_from_different_model_files_run_their_own_models_in_one_process():
    """They share the bundled package (one code) and each reads its own model from its resources."""
    paper, cantilever = Driver(built_fmu(PAPER), "paper", QUIET), Driver(built_fmu(CANTILEVER), "cantilever")
    sims = {"paper": Simulation(config.load(PAPER, {"arm.initial_tip_velocity": [0.0, 0.0, 0.0]})),
            "cantilever": Simulation(config.load(CANTILEVER))}
    assert len(paper.outputs) != len(cantilever.outputs)
    for k in range(1, 4):
        for name, d in (("paper", paper), ("cantilever", cantilever)):
            d.step(0.02)
            sims[name].advance(0.02 * k)
            np.testing.assert_allclose(d.output_vector(), sims[name].output_vector(), rtol=1e-12, atol=1e-12)
    paper.free()
    cantilever.free()


def test_many_instantiations_in_one_process():
    """pythonfmu 0.7 releases a borrowed reference to the slave module on every instantiation;
    the FMU script compensates (cmsr_fmu.fmu.slave.hold_namespace)."""
    fmu = built_fmu(CANTILEVER)
    for k in range(6):
        d = Driver(fmu, f"i{k}")
        d.step(0.01)
        d.free()


# ----- communication steps ----------------------------------------------------------------------
def test_communication_step_size_does_not_change_the_trajectory():
    rows = {}
    for h in (0.005, 0.01, 0.05):
        d = Driver(built_fmu(CANTILEVER), start_values={"arm[1].cable[1].tension": 0.2})
        every = round(0.05 / h)
        rows[h] = d.run(0.25, h)[::every]
        d.free()
    physical = [i for i, name in enumerate(d.outputs) if not name.startswith("solver.")]
    scale = np.max(np.abs(rows[0.005][:, physical]), axis=0)
    for h in (0.01, 0.05):  # internal steps are solver.step in all three: equal up to round-off
        diff = np.abs(rows[h][:, physical] - rows[0.005][:, physical])
        assert np.all(diff <= 1e-9 * scale + 1e-11), h


def test_a_communication_step_that_is_no_multiple_of_the_solver_step():
    start = {"arm[1].cable[1].tension": 0.2, "arm.initial_tip_velocity.z": 0.0}
    d = Driver(built_fmu(CANTILEVER), start_values=start)
    coarse = d.run(0.185, 0.037)[-1]  # 5 steps of 8 internal steps of 0.004625 s
    d.free()
    d = Driver(built_fmu(CANTILEVER), start_values=start)
    fine = d.run(0.185, 0.005)[-1]
    d.free()
    i = d.outputs.index("arm[1].tip.position.z")  # the tip rises under the +z cable
    assert fine[i] > 1e-3 and abs(coarse[i] - fine[i]) < 1e-2 * fine[i]


# ----- controllers in the loop ------------------------------------------------------------------
@pytest.fixture(scope="module")
def controller_loop():
    sys.path.insert(0, str(EXAMPLES))
    try:
        import fmpy_controller_loop
    finally:
        sys.path.remove(str(EXAMPLES))
    return fmpy_controller_loop


def test_pd_attitude_controller_turns_the_base_to_the_commanded_attitude(controller_loop):
    rows = np.array(controller_loop.attitude_loop(built_fmu(PAPER), rotation=(0.0, 0.0, 0.05), stop_time=3.0))
    error = rows[:, 1]
    assert error[0] == pytest.approx(0.05)
    assert error[-1] < 0.1 * error[0]
    assert np.all(np.diff(error[::10]) < 0)  # settles without overshooting the command
    assert rows[-1, 2] < 0.2 * np.max(rows[:, 2])  # and comes to rest


def test_tip_controller_on_cable_tensions_moves_the_tip_to_the_target(controller_loop):
    rows = np.array(controller_loop.tip_loop(built_fmu(CANTILEVER), target=0.03, stop_time=3.0))
    z, t1, t3 = rows[:, 1], rows[:, 2], rows[:, 3]
    assert np.all((t1 >= 0) & (t3 >= 0))
    late = rows[:, 0] >= 2.0
    assert np.max(np.abs(z[late] - 0.03)) < 0.1 * 0.03


def test_overhead_example_measures_both_sides():
    sys.path.insert(0, str(EXAMPLES))
    try:
        import fmu_overhead
    finally:
        sys.path.remove(str(EXAMPLES))
    r = fmu_overhead.measure(CANTILEVER, built_fmu(CANTILEVER), steps=3)
    assert r["difference"] == 0.0  # both sides computed the same steps, bit for bit
    assert r["fmu"] > 0 and r["direct"] > 0 and r["overhead"] == r["fmu"] - r["direct"]


# ----- failures ---------------------------------------------------------------------------------------
def test_newton_divergence_is_a_discard_with_the_state_kept():
    d = Driver(built_fmu(CANTILEVER), start_values={"solver.tolerance": 1e-300})
    before = d.output_vector()
    with pytest.raises(FMICallException) as info:
        d.step(0.01)
    assert info.value.status == fmi2Discard
    assert any("Newton failed" in m and "restored" in m for _, m in d.messages)
    np.testing.assert_array_equal(d.output_vector(), before)
    d.free()
    # simulate_fmu ends such a run early without an error: check the end time
    result = fmpy.simulate_fmu(str(built_fmu(CANTILEVER)), stop_time=0.1, output_interval=0.01,
                               start_values={"solver.tolerance": 1e-300})
    assert result["time"][-1] < 0.1


def test_non_finite_input_is_a_discard_naming_the_input_and_the_instance_recovers():
    d = Driver(built_fmu(CANTILEVER))
    d.set({"base.force.x": float("nan")})
    with pytest.raises(FMICallException) as info:
        d.slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    assert info.value.status == fmi2Discard
    assert any("base.force.x = nan: must be a finite number" in m for _, m in d.messages)
    d.set({"base.force.x": 0.0})
    d.step(0.01)
    d.free()


def test_invalid_parameter_fails_initialization_naming_it_and_the_process_survives():
    code = """
        import sys
        from fmpy.fmi1 import FMICallException
        from tests.test_fmu_support import Driver
        fmu = sys.argv[1]
        d = Driver(fmu, initialize=False)
        try:
            d.initialize({"arm.backbone.E": -1.0, "solver.rho_inf": 2.0})
        except FMICallException as e:
            print("STATUS", e.status)
        for status, message in d.messages:
            print("LOG", status, message)
        d.slave.freeInstance()
        ok = Driver(fmu, "after")  # the interpreter is intact: a new instance runs
        ok.step(0.01)
        ok.free()
        print("SURVIVED")
    """
    done = run_python(code, str(built_fmu(CANTILEVER)))
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert f"STATUS {fmi2Fatal}" in out  # pythonfmu 0.7 can only return fmi2Fatal for a Python error
    assert "arm.backbone.E = -1.0: must be > 0" in out and "solver.rho_inf = 2.0: must lie in [0, 1]" in out
    assert "SURVIVED" in out


def test_the_host_needs_no_pythonfmu():
    """The FMU brings pythonfmu's Python part in resources/; block the installed one."""
    code = block_installed("pythonfmu") + textwrap.dedent("""
        import fmpy
        result = fmpy.simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.01)
        print("END", result["time"][-1])
        print("PYTHONFMU", sys.modules["pythonfmu"].__file__)
        print("CMSR", [m for m in sys.modules if m.startswith("cmsr_fmu")])
    """)
    done = run_python(code, str(built_fmu(CANTILEVER)))
    assert done.returncode == 0, done.stderr
    assert "END 0.05" in done.stdout and "/resources/pythonfmu/" in done.stdout
    assert "'cmsr_fmu'" not in done.stdout  # only the bundled, renamed package is used
