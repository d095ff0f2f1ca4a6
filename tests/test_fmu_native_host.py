"""FMUs in a host without Python: a C program (tests/native_host.c, compiled here with ``cc``)
loads the FMU's binary with dlopen and steps it.  The native loader (cmsr_fmu/fmu/native_loader.c,
attached by build.attach_native_loader) brings libpython in (docs/fmu.md, "Hosts"): CMSR.fmu's
results, FMI 2.0 and FMI 3.0, match FMPy's to 1e-12, and the loader serves any pythonfmu FMU (the
attitude-loop example's controller; the arm controller of ``cmsr build-controller``, whose slave
imports numpy, bit for bit as in FMPy).  The loader's functions are checked against the FMI
standard's own declarations."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu.fmu import build

from .test_fmu_support import PAPER, Driver, built_fmu, extracted

HOST_SOURCE = Path(__file__).with_name("native_host.c")
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
STEP, STOP = 0.01, 0.2
INPUT = "arm[1].cable[1].tension"
OUTPUTS = ["base.position.x", "base.quaternion.a3", "arm[1].tip.position.z", "arm[2].tip.position.y"]


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (cc) on this machine")
    return cc


@pytest.fixture(scope="module")
def native_host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("native") / "native_host"
    subprocess.run([compiler(), "-O1", "-o", str(exe), str(HOST_SOURCE), "-ldl"], check=True)
    return exe


def host_env(**extra: str) -> dict[str, str]:
    """The environment of a plain native program: no preloaded or pointed-to Python."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "CMSR_FMU_LIBPYTHON")}
    env.update(extra)
    return env


def run_host(exe: Path, fmu: Path, unzipdir: str, env: dict[str, str], inputs: tuple[str, float] = (INPUT, 20.0),
             outputs: list[str] = OUTPUTS) -> subprocess.CompletedProcess:
    vr = {v.name: v.valueReference for v in extracted(fmu)[1].modelVariables}
    return subprocess.run([str(exe), unzipdir, str(STOP), str(STEP), str(vr[inputs[0]]), repr(inputs[1]),
                           *(str(vr[n]) for n in outputs)], env=env, capture_output=True, text=True, timeout=600)


def rows_of(proc: subprocess.CompletedProcess) -> np.ndarray:
    assert proc.returncode == 0, proc.stderr
    return np.array([[float(x) for x in line.split()] for line in proc.stdout.splitlines()])


def with_loader(fmi_version: int = 2) -> tuple[Path, str]:
    """The paper FMU and its unzip folder; skip where the build could not add the loader (it says why)."""
    fmu = built_fmu(PAPER, fmi_version=fmi_version)
    unzipdir, _ = extracted(fmu)
    if not (Path(unzipdir) / build.wrapper_path("CMSR", fmi_version)).is_file():
        pytest.skip("the FMU was built without the native loader (no C compiler or no shared libpython)")
    return fmu, unzipdir


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_the_fmu_binary_is_the_native_loader(fmi_version):
    _, unzipdir = with_loader(fmi_version)
    record = (Path(unzipdir) / "resources" / "python.txt").read_text()
    assert "libpython=" in record and "home=" in record and "path=" in record
    binaries = Path(unzipdir) / build.LINUX_BINARIES[fmi_version]
    assert sorted(p.name for p in binaries.iterdir()) == ["CMSR.pythonfmu.so", "CMSR.so"]


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_the_loader_defines_the_standard_functions(fmi_version, tmp_path):
    """Every function the loader exports has the signature of the FMI standard's header (FMPy's
    copy, included first: a differing parameter list is a compile error), and it exports all of
    the version's functions that pythonfmu's wrapper exports."""
    headers = Path(pytest.importorskip("fmpy").__file__).parent / "c-code"
    library = tmp_path / "loader.so"
    subprocess.run([compiler(), "-shared", "-fPIC", "-fvisibility=hidden", "-Wall", "-Werror", "-D_GNU_SOURCE",
                    f"-DFMI_VERSION={fmi_version}", f"-I{headers}", "-include", f"fmi{fmi_version}Functions.h",
                    "-o", str(library), str(build.NATIVE_LOADER_SOURCE), "-ldl", "-lpthread"], check=True)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm on this machine")
    _, unzipdir = with_loader(fmi_version)

    def exported(path) -> set[str]:
        out = subprocess.run([nm, "-D", "--defined-only", str(path)], capture_output=True, text=True, check=True)
        return {f[2] for f in (line.split() for line in out.stdout.splitlines())
                if len(f) == 3 and f[1] == "T" and f[2].startswith(f"fmi{fmi_version}")}

    wrapper = exported(Path(unzipdir) / build.wrapper_path("CMSR", fmi_version))
    assert exported(library) == wrapper and len(wrapper) == {2: 34, 3: 75}[fmi_version]


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_a_c_host_without_python_matches_fmpy(native_host, fmi_version):
    fmu, unzipdir = with_loader(fmi_version)
    rows = rows_of(run_host(native_host, fmu, unzipdir, host_env()))
    assert rows.shape == (round(STOP / STEP), 1 + len(OUTPUTS))

    if fmi_version == 3:
        from .test_fmu3 import Driver3 as driver
    else:
        driver = Driver
    d = driver(fmu, start_values={INPUT: 20.0})
    reference = d.run(STOP, STEP)[1:]
    columns = [d.outputs.index(n) for n in OUTPUTS]
    d.free()
    np.testing.assert_allclose(rows[:, 0], STEP * np.arange(1, len(rows) + 1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(rows[:, 1:], reference[:, columns], rtol=1e-12, atol=1e-15)
    assert abs(rows[-1, 3]) > 1e-6  # the tension moved the tip


def test_a_missing_python_is_a_clear_instantiate_error(native_host, tmp_path):
    fmu, unzipdir = with_loader()
    copy = tmp_path / "fmu"
    shutil.copytree(unzipdir, copy)
    (copy / "resources" / "python.txt").unlink()
    proc = run_host(native_host, fmu, str(copy), host_env())
    assert proc.returncode == 1
    assert "CMSR.fmu native loader: no Python library: set CMSR_FMU_LIBPYTHON" in proc.stderr
    assert "fmi2Instantiate returned NULL" in proc.stderr

    proc = run_host(native_host, fmu, str(copy), host_env(CMSR_FMU_LIBPYTHON=str(tmp_path / "libpython3.99.so")))
    assert proc.returncode == 1
    assert "cannot load the Python library" in proc.stderr and "libpython3.99.so" in proc.stderr


# ----- the loader on another pythonfmu FMU: the attitude controller --------------------------------
@pytest.fixture(scope="module")
def controller(tmp_path_factory) -> Path:
    """AttitudeController.fmu as the example builds it (pythonfmu, then attach_native_loader)."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        import libcosim_attitude_loop
    finally:
        sys.path.remove(str(EXAMPLES))
    return libcosim_attitude_loop.build_controller(tmp_path_factory.mktemp("controller"))


def test_attach_native_loader_serves_any_pythonfmu_fmu(native_host, controller, tmp_path):
    with zipfile.ZipFile(controller) as z:
        names = set(z.namelist())
    if "binaries/linux64/AttitudeController.pythonfmu.so" not in names:
        pytest.skip("the controller was built without the native loader (no C compiler or no shared libpython)")
    assert {"binaries/linux64/AttitudeController.so", "resources/python.txt"} <= names
    assert not any("__pycache__" in n for n in names)  # only the loader's members were added
    before = controller.read_bytes()
    assert build.attach_native_loader(controller, "AttitudeController") == "native-host loader: already attached"
    assert controller.read_bytes() == before
    with pytest.raises(ValueError, match="its model identifier is AttitudeController, not 'CMSR'"):
        build.attach_native_loader(controller, "CMSR")

    unzipdir = tmp_path / "controller"
    with zipfile.ZipFile(controller) as z:
        z.extractall(unzipdir)
    kd = next(float(v.start) for v in extracted(controller)[1].modelVariables if v.name == "Kd")
    rows = rows_of(run_host(native_host, controller, str(unzipdir), host_env(), inputs=("angular_velocity.z", 0.1),
                            outputs=["torque.x", "torque.y", "torque.z"]))
    np.testing.assert_array_equal(rows[:, 1:], np.tile([0.0, 0.0, -kd * 0.1], (len(rows), 1)))


def test_the_controller_declares_no_direct_feedthrough(controller):
    """examples/attitude_controller.py holds the torque computed at the start of each step: its
    outputs depend on no input, and start at zero (``dependencies=""`` in both lists)."""
    from fmpy.validation import validate_fmu

    md = extracted(controller)[1]
    torques = [v.name for v in md.modelVariables if v.causality == "output"]
    assert torques == ["torque.x", "torque.y", "torque.z"]
    for unknowns in (md.outputs, md.initialUnknowns):
        assert [u.variable.name for u in unknowns] == torques
        assert all(u.dependencies == [] for u in unknowns)
    assert validate_fmu(str(controller)) == []


# ----- and on the arm controller (cmsr build-controller): numpy in the embedded Python ------------
def test_the_arm_controller_runs_in_a_c_host_as_in_fmpy(native_host, tmp_path):
    """ArmController.fmu (its slave imports numpy from the site-packages resources/python.txt
    names) in the C host, a measured tip 1 mm off the operating point (held): the tensions it
    commands at every step are FMPy's, bit for bit."""
    from cmsr_fmu import config
    from cmsr_fmu.control.design import design_controller
    from cmsr_fmu.fmu.controller_build import build_controller_fmu

    design = design_controller(config.load(PAPER), {0: [2.98, -0.5, 0.2], 1: [2.98, 0.5, 0.2]})
    assert design.step == STEP  # the host steps with STEP: the controller refuses another
    fmu = build_controller_fmu(design, tmp_path / "ArmController.fmu")
    unzipdir, md = extracted(fmu)
    if not (Path(unzipdir) / build.wrapper_path("ArmController", 2)).is_file():
        pytest.skip("the controller was built without the native loader (no C compiler or no shared libpython)")
    name = "arm[1].tip.position.x"
    offset = (name, float(design.y0[design.layout.outputs().index(name)]) + 1e-3)  # repr: a plain float
    tensions = list(design.output_names)
    rows = rows_of(run_host(native_host, fmu, unzipdir, host_env(), inputs=offset, outputs=tensions))
    assert rows.shape == (round(STOP / STEP), 1 + len(tensions))

    d = Driver(fmu, start_values=dict([offset]))
    reference = d.run(STOP, STEP)
    d.free()
    assert d.outputs == tensions
    np.testing.assert_array_equal(rows[:, 1:], reference[1:])
    assert np.abs(rows[-1, 1:] - reference[0]).max() > 1e-3  # the controller acted on the offset (N)
