"""The system-level example as an SSP package (examples/ssp_attitude_loop.py): the .ssp that
pyssp-standard writes passes pyssp-standard's checks and holds the script example's system, and
libcosim running it from the package gives the rows of the script-wired run."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from .test_fmu_support import PAPER, built_fmu

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
STOP, STEP, YAW = 3.0, 0.05, 0.05  # 60 steps of the example's step: about 15 s a run


def usable(module: str):
    try:
        return importlib.import_module(module)
    except (ImportError, OSError) as exc:  # OSError: a shared library is missing
        pytest.skip(f"{module} not usable: {exc}")


@pytest.fixture(scope="module")
def example():
    usable("pyssp_standard")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import ssp_attitude_loop
    finally:
        sys.path.remove(str(EXAMPLES))
    return ssp_attitude_loop


@pytest.fixture(scope="module")
def libcosim():
    return usable("libcosimpy")


@pytest.fixture(scope="module")
def fmus(example, tmp_path_factory) -> tuple[Path, Path]:
    return built_fmu(PAPER), example.build_controller(tmp_path_factory.mktemp("controller"))


@pytest.fixture(scope="module")
def package(example, fmus, tmp_path_factory) -> Path:
    return example.write_ssp(*fmus, tmp_path_factory.mktemp("ssp") / "AttitudeLoop.ssp", yaw=YAW,
                             stop_time=STOP, step=STEP)


def test_ssp_passes_pyssp_checks_and_holds_the_script_system(example, package):
    from pyssp_standard import SSP

    assert example.check_ssp(package) == []  # schemas (raises if invalid), connections, files present
    script = sys.modules["libcosim_attitude_loop"]
    with SSP(package, mode="r") as ssp:
        assert sorted(ssp.resources) == ["AttitudeController.fmu", "CMSR.fmu", "cmsr.ssv", "controller.ssv"]
        with ssp.system_structure as ssd:
            wired = [(c.start_element, c.start_connector, c.end_element, c.end_connector) for c in ssd.connections()]
            algorithm = ssd.default_experiment.annotations.root.find(
                f".//{{{example.OSP_NAMESPACE}}}FixedStepAlgorithm")
            # OMSimulator's: the system is a co-simulation one with a fixed-step master
            (system_annotation,) = ssd.system.annotations.root
            master = system_annotation.find(f"./{{{example.OMS_NAMESPACE}}}Annotations/"
                                            f"{{{example.OMS_NAMESPACE}}}SimulationInformation/"
                                            f"{{{example.OMS_NAMESPACE}}}FixedStepMaster")
        values = {}
        for ssv in ssp.ssv:
            with ssv:
                values[ssv.ssv_elem.name] = {p["name"]: float(p["type_value"].parameter["value"])
                                             for p in ssv.parameters}
    assert wired == script.connections()
    assert values == script.parameters(yaw=YAW)  # the exact floats (written as repr)
    assert float(algorithm.get("baseStepSize")) == STEP
    assert system_annotation.get("type") == "org.openmodelica" and system_annotation.prefix == "ssc"
    assert master.prefix == "oms" and float(master.get("stepSize")) == STEP  # its reader matches "oms:" literally


def test_ssp_run_gives_the_script_run(libcosim, example, fmus, package):
    script = sys.modules["libcosim_attitude_loop"]
    from_script = np.array(script.run(*fmus, yaw=YAW, stop_time=STOP, step=STEP))
    # run_ssp also checks that libcosim took the package's step and every start value
    from_ssp = np.array(example.run_ssp(package, yaw=YAW, stop_time=STOP, step=STEP))
    assert from_ssp.shape == from_script.shape == (round(STOP / 0.5), 3)
    np.testing.assert_allclose(from_ssp, from_script, rtol=0.0, atol=1e-12)
    time, yaw, error = from_ssp.T
    assert time[-1] == pytest.approx(STOP) and np.all(np.diff(error) < 0)  # the loop closes, as in the script
