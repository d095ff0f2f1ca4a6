"""The FMI 3.0 CMSR.fmu (pythonfmu3, ``build_fmu.py --fmi-version 3``) run by FMPy's FMI 3
support: validation, the model description against the FMI 2.0 FMU's, simulate_fmu, results
equal to the FMI 2.0 FMU's, FMU state round trips and refusals, statuses (Discard, Error,
Fatal).  On the cantilever model (fast)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import config, variables
from cmsr_fmu.fmu import build

from .test_fmu_support import CANTILEVER, Driver, block_installed, built_fmu, run_python

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi3 import fmi3Discard, fmi3Error, fmi3Fatal  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
IMPOSSIBLE = 1e6  # N on one cable: no step size follows it (tests/test_reliability_matrix.py)


def fmu3() -> Path:
    return built_fmu(CANTILEVER, fmi_version=3)


class Driver3(Driver):
    """A CMSR.fmu (FMI 3.0) instance driven by hand through FMPy's ``FMU3Slave``."""

    INTEGER = "Int32"

    def _instantiate(self, unzipdir: str, md, instance_name: str):
        from fmpy.fmi3 import FMU3Slave

        def log(_env, status, _category, message):
            self.messages.append((status, message.decode()))

        slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=instance_name)
        slave.instantiate(loggingOn=True, logMessage=log)
        return slave

    def initialize(self, start_values: dict[str, float]) -> None:
        self.slave.enterInitializationMode(startTime=self.start_time)
        self.set(start_values)
        self.slave.exitInitializationMode()

    def set(self, values: dict[str, float]) -> None:
        if values:
            self.slave.setFloat64([self.vr[k] for k in values], [float(x) for x in values.values()])

    def _readers(self) -> tuple:
        return self.slave.getFloat64, self.slave.getInt32

    def _do_step(self, t: float, h: float) -> None:
        self.slave.doStep(t, h)



# ----- the artifact ------------------------------------------------------------------------------
def test_fmpy_validate_reports_no_problems():
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu3())) == []


def test_build_script_writes_an_fmi3_fmu_under_its_own_build_id(tmp_path):
    out = tmp_path / "CMSR.fmu"
    done = subprocess.run([sys.executable, "build_fmu.py", "--config", str(CANTILEVER), "--output", str(out),
                           "--fmi-version", "3"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr
    ident = build.build_id(CANTILEVER, 3)
    assert ident != build.build_id(CANTILEVER)  # caches never mix the two FMI versions
    assert build.check_fmu(out, ident, CANTILEVER.read_bytes(), 3) is None
    assert "binaries/linux64/CMSR.so is missing" in build.check_fmu(out, ident, fmi_version=2)
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
    bundled = {n.split("/", 2)[2] for n in names
               if n.startswith(f"resources/cmsr_fmu_{build.code_id(3)}/") and "/__pycache__/" not in n}
    assert bundled == {str(p.relative_to(build.PACKAGE_DIR)) for p in build.runtime_sources(3)}
    assert {"fmu/slave3.py", "fmu/slave_core.py", "fmu/state_format.py"} <= bundled and "fmu/slave.py" not in bundled
    assert "binaries/x86_64-linux/CMSR.so" in names and not any(n.startswith("binaries/linux64/") for n in names)
    # the native-host loader (pythonfmu3's wrapper renamed behind it), as for FMI 2.0
    assert {"binaries/x86_64-linux/CMSR.pythonfmu.so", "resources/python.txt"} <= names
    assert not any(n.startswith("resources/pythonfmu/") for n in names)  # pythonfmu3's Python part only
    assert {"terminalsAndIcons/icon.png", "documentation/index.html",
            "documentation/licenses/pythonfmu3.txt"} <= names


def test_model_description_matches_the_fmi2_fmus():
    from fmpy import read_model_description

    md2, md3 = (read_model_description(str(built_fmu(CANTILEVER, fmi_version=v))) for v in (2, 3))
    assert md3.fmiVersion == "3.0"
    cs = md3.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.canHandleVariableCommunicationStepSize
    by_name = {v.name: v for v in md3.modelVariables}
    for v2 in md2.modelVariables:  # the same table: value references, units, starts, ranges
        v3 = by_name[v2.name]
        assert (v3.valueReference, v3.causality, v3.variability) == (v2.valueReference, v2.causality, v2.variability)
        assert v3.type == {"Real": "Float64", "Integer": "Int32"}[v2.type]
        for attribute in ("unit", "displayUnit", "start", "min", "max", "description"):
            assert getattr(v3, attribute) == getattr(v2, attribute), (v2.name, attribute)
    time = by_name["time"]
    assert (time.causality, time.type, time.unit, time.start) == ("independent", "Float64", "s", None)
    assert time.valueReference == len(md2.modelVariables)
    units = {u.name: {d.name: d.factor for d in u.displayUnits} for u in md3.unitDefinitions}
    assert units["Pa"] == {"MPa": 1e-6} and units["m"] == {"mm": 1000.0}
    outputs = [v.valueReference for v in md2.modelVariables if v.causality == "output"]
    assert [u.variable.valueReference for u in md3.outputs] == outputs
    assert all(u.dependencies == [] for u in md3.outputs)  # no direct feedthrough ("": [], absent: None)
    assert [u.variable.valueReference for u in md3.initialUnknowns] == outputs
    parameters = [v.valueReference for v in md2.modelVariables if v.causality == "parameter"]
    assert all([d.valueReference for d in u.dependencies] == parameters for u in md3.initialUnknowns)
    assert [[d.valueReference for d in u.dependencies] for u in md3.initialUnknowns] == \
        [[d.valueReference for d in u.dependencies] for u in md2.initialUnknowns]  # the same as FMI 2.0's
    assert md3.description.endswith("(generalized-alpha, FMI 3.0 co-simulation)")


# ----- simulation ----------------------------------------------------------------------------------
def test_simulate_fmu_with_an_input_step_and_a_start_time():
    signal = np.array([(1.0, 0.0), (1.05, 0.0), (1.05, 0.2), (1.2, 0.2)],
                      dtype=[("time", float), ("arm[1].cable[1].tension", float)])
    result = fmpy.simulate_fmu(str(fmu3()), start_time=1.0, stop_time=1.2, output_interval=0.01, input=signal,
                               start_values={"arm.initial_tip_velocity.z": 0.0},
                               output=["arm[1].tip.position.z", "solver.iterations"])
    assert result["time"][0] == 1.0 and result["time"][-1] == pytest.approx(1.2)
    z = result["arm[1].tip.position.z"]
    assert np.all(z[result["time"] <= 1.05] == 0.0) and z[-1] > 1e-4  # the +z cable lifts the tip
    assert result["solver.iterations"].dtype.kind == "i" and result["solver.iterations"][-1] > 0


def test_fmpy_simulate_from_the_command_line(tmp_path):
    out = tmp_path / "out.csv"
    done = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu3()), "--stop-time", "0.05",
                           "--output-file", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr  # also: no crash in pythonfmu3's teardown at exit
    assert out.read_text().splitlines()[-1].startswith("0.05,")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
def test_no_use_after_free_in_pythonfmu3_teardown(tmp_path):
    # pythonfmu3's binary has pythonfmu 0.7's static shared_ptr reset after its destructor ran
    # (without the slave's atexit guard valgrind shows invalid reads in finalizePythonInterpreter)
    # the reference kernels: this checks the teardown, and numba's LLVM compiler under valgrind takes hours
    env = dict(os.environ, PYTHONMALLOC="malloc", CMSR_FMU_COMPILED="0")
    p = subprocess.run(["valgrind", "--num-callers=8", sys.executable, "-m", "fmpy", "simulate", str(fmu3()),
                        "--stop-time", "0.02", "--output-file", str(tmp_path / "o.csv")],
                       capture_output=True, text=True, timeout=900, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "finalizePythonInterpreter" not in p.stderr  # (the invalid reads were there)
    assert "Invalid free" not in p.stderr and "Invalid write" not in p.stderr


def test_results_equal_the_fmi2_fmus():
    """The same inputs and communication steps through both FMUs: equal to 1e-12 (in fact bitwise)."""
    params = {"arm.backbone.E": 60e6, "solver.rho_inf": 0.6}
    d2, d3 = Driver(built_fmu(CANTILEVER), "fmi2", params), Driver3(fmu3(), "fmi3", params)
    assert d3.outputs == d2.outputs
    worst = np.abs(d3.output_vector() - d2.output_vector()).max()
    for k, h in enumerate([0.01, 0.013, 0.005, 0.02, 0.011, 0.007, 0.03, 0.01]):
        inputs = {"arm[1].cable[1].tension": 0.05 * k, "arm[1].cable[3].tension": 0.02 * (k % 3),
                  "base.torque.z": 0.01 * k, "base.force.y": -0.1 * (k % 2)}
        for d in (d2, d3):
            d.set(inputs)
            d.step(h)
        worst = max(worst, np.abs(d3.output_vector() - d2.output_vector()).max())
        assert d3.get(["time"])[0] == d3.time
    assert d2.get(["arm[1].tip.position.z"])[0] > 1e-4  # the inputs did move the arm
    assert worst <= 1e-12, worst
    d2.free()
    d3.free()


# ----- FMU state -------------------------------------------------------------------------------------
def test_get_set_and_serialized_state_continue_bitwise_identically():
    d = Driver3(fmu3(), start_values={"arm.backbone.E": 50e6})
    d.set({"arm[1].cable[1].tension": 0.2, "arm[1].cable[2].tension": 0.1})
    d.run(0.05, 0.01)
    state = d.slave.getFMUState()
    data = d.slave.serializeFMUState(state)
    reference = d.run(0.1, 0.01)
    copy = d.slave.deserializeFMUState(data)
    assert d.slave.serializeFMUState(copy) == data  # serialize(deserialize(x)) == x
    for saved in (state, copy):
        d.slave.setFMUState(saved)
        d.time = 0.05
        np.testing.assert_array_equal(d.run(0.1, 0.01), reference)
    d.slave.freeFMUState(state)
    d.slave.freeFMUState(copy)
    d.free()


def test_corrupted_or_foreign_serialized_states_are_refused_and_the_instance_is_unchanged():
    d, reference = Driver3(fmu3()), Driver3(fmu3(), "reference")
    for x in (d, reference):
        x.set({"arm[1].cable[2].tension": 0.2})
        x.run(0.02, 0.01)
    good = d.slave.serializeFMUState(d.slave.getFMUState())
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x01
    fmi2 = Driver(built_fmu(CANTILEVER), "fmi2")
    from_fmi2 = fmi2.slave.serializeFMUstate(fmi2.slave.getFMUstate())
    fmi2.free()
    d.run(0.03, 0.01)  # the instance moves on from the saved point
    for data, reason in ((bytes(flipped), "checksum mismatch"), (from_fmi2, "another CMSR.fmu build"),
                         (b"\x80\x04not a pickle", "too short")):
        state = d.slave.deserializeFMUState(data)
        with pytest.raises(FMICallException) as info:
            d.slave.setFMUState(state)
        d.slave.freeFMUState(state)
        assert info.value.status == fmi3Fatal
        assert any("fmi3SetFMUState: refused, the instance is unchanged" in m and reason in m for _, m in d.messages)
    reference.run(0.03, 0.01)
    np.testing.assert_array_equal(d.run(0.05, 0.01), reference.run(0.05, 0.01))
    d.free()
    reference.free()


# ----- statuses ------------------------------------------------------------------------------------------
def test_newton_divergence_is_a_discard_with_the_state_restored_and_a_retry_works():
    d = Driver3(fmu3())
    d.step(0.01)
    before = d.output_vector()
    d.set({"arm[1].cable[1].tension": IMPOSSIBLE})
    with pytest.raises(FMICallException) as info:
        d.slave.doStep(0.01, 0.005)
    assert info.value.status == fmi3Discard
    assert any("Newton" in m and "state restored to t = 0.01" in m for _, m in d.messages)
    np.testing.assert_array_equal(d.output_vector(), before)
    assert d.get(["time"])[0] == 0.01
    d.set({"arm[1].cable[1].tension": 0.2})  # the master changes the input and retries the same step
    d.slave.doStep(0.01, 0.005)
    d.free()


def test_calls_the_fmu_cannot_accept_are_errors_and_a_nan_input_a_discard():
    d = Driver3(fmu3())
    d.step(0.01)  # (the first step's communication point is the start time: pythonfmu3 does not pass it)
    for t, h, words in ((0.5, 0.01, "communication point t = 0.5 but the FMU is at t = 0.01"),
                        (0.01, -0.01, "communication step -0.01 must be finite and > 0")):
        with pytest.raises(FMICallException) as info:
            d.slave.doStep(t, h)
        assert info.value.status == fmi3Error and any(words in m for _, m in d.messages)
    d.set({"base.force.x": float("nan")})
    with pytest.raises(FMICallException) as info:
        d.slave.doStep(0.01, 0.01)
    assert info.value.status == fmi3Discard
    assert any("base.force.x = nan: must be a finite number" in m for _, m in d.messages)
    d.set({"base.force.x": 0.0})
    d.slave.setFloat64([d.vr["time"]], [5.0])  # the independent variable is read-only
    assert any("time is the independent variable" in m for _, m in d.messages)
    d.step(0.01)
    assert d.get(["time"])[0] == 0.02
    d.free()


def test_invalid_parameters_are_fatal_naming_them_and_the_process_survives():
    """pythonfmu3 releases the instance after a Python exception and again in fmi3FreeInstance;
    the slave compensates (CMSRSlaveCore._raise_fatal).  Also: reset and repeated instances."""
    code = """
        import sys
        from pathlib import Path
        from fmpy.fmi1 import FMICallException
        from tests.test_fmu3 import Driver3
        fmu = Path(sys.argv[1])
        d = Driver3(fmu, initialize=False)
        try:
            d.initialize({"arm.backbone.E": -1.0, "solver.rho_inf": 2.0})
        except FMICallException as e:
            print("STATUS", e.status)
        for status, message in d.messages:
            print("LOG", status, message)
        d.slave.freeInstance()
        for k in range(4):
            ok = Driver3(fmu, f"after{k}", {"arm.backbone.E": 90e6})
            first = ok.run(0.02, 0.01)
            ok.slave.reset()
            ok.time = 0.0
            ok.initialize({"arm.backbone.E": 90e6})
            assert (ok.run(0.02, 0.01) == first).all()
            ok.free()
        print("SURVIVED")
    """
    done = run_python(code, str(fmu3()))
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"STATUS {fmi3Fatal}" in done.stdout
    assert "fmi3ExitInitializationMode: arm.backbone.E = -1.0: must be > 0" in done.stdout
    assert "solver.rho_inf = 2.0: must lie in [0, 1]" in done.stdout
    assert "SURVIVED" in done.stdout


def test_the_host_needs_no_pythonfmu3():
    """The FMU brings pythonfmu3's Python part in resources/; block the installed one."""
    code = block_installed("pythonfmu", "pythonfmu3") + textwrap.dedent("""
        import fmpy
        result = fmpy.simulate_fmu(sys.argv[1], stop_time=0.03, output_interval=0.01)
        print("END", result["time"][-1])
        print("PYTHONFMU3", sys.modules["pythonfmu3"].__file__)
        print("PYTHONFMU", "pythonfmu" in sys.modules)
    """)
    done = run_python(code, str(fmu3()))
    assert done.returncode == 0, done.stderr[-3000:]
    assert "END 0.03" in done.stdout and "/resources/pythonfmu3/" in done.stdout
    assert "PYTHONFMU False" in done.stdout  # the FMI 3.0 FMU runs without pythonfmu 0.7


def test_documentation_page_names_the_fmi3_functions():
    with zipfile.ZipFile(fmu3()) as z:
        page = z.read("documentation/index.html").decode()
    assert "FMI 3.0 co-simulation" in page and "fmi3DoStep" in page and "fmi2" not in page
    n = len(variables.table(config.load(CANTILEVER)))
    assert f"<code>time</code> (s, read-only) has value reference {n}" in page
