"""Reliability, part 4: FMU state and isolation (issue 6).

- fmi2GetFMUstate / fmi2SetFMUstate / fmi2SerializeFMUstate round trips at random times (random
  communication steps, so the snapshots fall between internal steps): the continuation is bitwise
  identical - from the live state, from the deserialized bytes, in another instance of the same
  FMU (other parameters, or only instantiated).
- Two instances driven from two threads (FMPy, and OSP libcosim stepping its slaves from worker
  threads) give bitwise the same results as sequential runs.
- Two or three FMUs built from different model files (also two with the same variables and
  different numbers) in one process, driven concurrently, each compute their own model (equal to
  the direct API of their model file).
"""

from __future__ import annotations

import contextlib
import threading
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

from .test_fmu_support import CANTILEVER, Driver, built_fmu, extracted
from .test_reliability_fuzz import _TMP, PHASES, TINY_MODEL, time_limit, tiny_fmu, tiny_model

INPUT_NAMES = ["arm[1].cable[1].tension", "arm[2].cable[3].tension", "base.torque.z", "base.force.x"]


def drive(d: Driver, schedule: list[tuple[float, list[float]]]) -> np.ndarray:
    """``schedule``: (communication step, input values) pairs from the driver's current time;
    returns the output rows after every step."""
    rows = []
    for h, values in schedule:
        d.set(dict(zip(INPUT_NAMES, values, strict=True)))
        d.slave.doStep(currentCommunicationPoint=d.time, communicationStepSize=h)
        d.time += h
        rows.append(d.output_vector())
    return np.array(rows)


@st.composite
def schedules(draw):
    n = draw(st.integers(4, 10))
    steps = [draw(st.sampled_from([0.003, 0.005, 0.0071, 0.01, 0.0123, 0.02])) for _ in range(n)]
    values = [[draw(st.sampled_from([0.0, 0.1, 0.4])), draw(st.sampled_from([0.0, 0.3])),
               draw(st.sampled_from([0.0, 0.01])), draw(st.sampled_from([0.0, 0.2]))] for _ in range(n)]
    split = draw(st.integers(1, n - 1))
    return list(zip(steps, values, strict=True)), split


@pytest.fixture(scope="module")
def compiled_tiny_fmu() -> Path:
    """The tiny FMU, instantiated once before the timed runs: the first instance of a new build
    compiles its kernels (up to a minute on a fresh machine), which the 60 s limit of a run is not
    about."""
    fmu = tiny_fmu()
    Driver(fmu, "warm-up").free()
    return fmu


@settings(derandomize=True, database=None, deadline=timedelta(seconds=60), max_examples=12, phases=PHASES)
@given(schedules(), st.sampled_from([45e6, 90e6]))
def test_state_round_trips_at_random_times_continue_bitwise(compiled_tiny_fmu, plan, modulus):
    schedule, split = plan
    with time_limit(60):
        fmu = compiled_tiny_fmu
        d = Driver(fmu, "original", start_values={"arm.backbone.E": modulus})
        other = Driver(fmu, "other", start_values={"arm.backbone.E": 60e6, "base.mass": 33.0})
        bare = Driver(fmu, "bare", initialize=False)  # instantiated only: the state brings everything
        try:
            drive(d, schedule[:split])
            t_snap = d.time
            state = d.slave.getFMUstate()
            data = d.slave.serializeFMUstate(state)
            reference = drive(d, schedule[split:])
            for target, restore in ((d, lambda x: x.slave.setFMUstate(state)),  # back in time, live state
                                    (d, lambda x: x.slave.setFMUstate(x.slave.deSerializeFMUstate(data))),
                                    (other, lambda x: x.slave.setFMUstate(x.slave.deSerializeFMUstate(data))),
                                    (bare, lambda x: x.slave.setFMUstate(x.slave.deSerializeFMUstate(data)))):
                restore(target)
                target.time = t_snap
                assert target.get("arm.backbone.E") == modulus  # the parameters come with the state
                np.testing.assert_array_equal(drive(target, schedule[split:]), reference)
            d.slave.freeFMUstate(state)
        finally:
            for x in (d, other):
                x.free()
            bare.slave.terminate()
            bare.slave.freeInstance()


def test_a_state_survives_reset_and_repeated_restores():
    """Call order: restore after fmi2Reset, restore twice in a row, restore the initial state."""
    d = Driver(tiny_fmu(), "reset")
    initial = d.slave.getFMUstate()
    plan = [(0.01, [0.2, 0.1, 0.0, 0.0])] * 5
    first = drive(d, plan)
    mid = d.slave.getFMUstate()
    later = drive(d, plan)
    d.slave.reset()
    for _ in range(2):
        d.slave.setFMUstate(mid)
    d.time = 0.05
    np.testing.assert_array_equal(drive(d, plan), later)
    d.slave.setFMUstate(initial)
    d.time = 0.0
    np.testing.assert_array_equal(drive(d, plan), first)
    for s in (initial, mid):
        d.slave.freeFMUstate(s)
    d.free()


# ----- threads -------------------------------------------------------------------------------------
PLANS = {"a": [(0.01, [0.3, 0.0, 0.01, 0.0])] * 15, "b": [(0.0123, [0.0, 0.5, -0.01, 0.1])] * 12}
STARTS = {"a": {"arm.backbone.E": 45e6}, "b": {"arm.backbone.E": 120e6, "base.mass": 30.0}}


def run_instance(name: str, results: dict) -> None:
    d = Driver(tiny_fmu(), name, start_values=STARTS[name])
    try:
        results[name] = drive(d, PLANS[name])
    finally:
        d.free()


def test_two_instances_in_two_threads_equal_sequential_runs():
    sequential: dict = {}
    for name in PLANS:
        run_instance(name, sequential)
    threaded: dict = {}
    errors: list = []

    def worker(name):
        try:
            run_instance(name, threaded)
        except BaseException as exc:  # noqa: B036 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(name,)) for name in PLANS]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors and not any(t.is_alive() for t in threads), errors
    for name in PLANS:
        np.testing.assert_array_equal(threaded[name], sequential[name])
    assert not np.allclose(threaded["a"][-1], threaded["b"][-1])


def bundled_slave_class(fmu: Path):
    import sys

    resources = Path(extracted(fmu)[0]) / "resources"
    package = next(p.name for p in resources.iterdir() if p.is_dir() and p.name.startswith("cmsr_fmu_"))
    module = f"{package}.fmu.slave"
    if module not in sys.modules:  # no earlier test of this process loaded the FMU: load it once
        Driver(fmu).free()
    return sys.modules[module].CMSRSlave


@contextlib.contextmanager
def record_threads(fmu: Path):
    """Thread idents of every fmi2DoStep of the FMU's slaves in this process."""
    cls = bundled_slave_class(fmu)
    real = cls.do_step
    seen: list[int] = []

    def do_step(self, t, h):
        seen.append(threading.get_ident())
        return real(self, t, h)

    cls.do_step = do_step
    try:
        yield seen
    finally:
        cls.do_step = real


def libcosim_run(instances: dict[str, dict], steps: int, step: float = 0.01) -> dict[str, np.ndarray]:
    """Run instances of the tiny FMU side by side in one libcosim execution (constant inputs)."""
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except (ImportError, OSError) as exc:
        pytest.skip(f"libcosimpy not usable: {exc}")
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(round(step * 1e9))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = {}
    for name, values in instances.items():
        index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=str(tiny_fmu()), instance_name=name))
        ref = {v.name.decode(): v.reference for v in execution.slave_variables(index[name])}
        for key, value in values.items():
            assert execution.real_initial_value(index[name], ref[key], value)
    variables = execution.slave_variables(index[next(iter(instances))])
    outputs = [v.reference for v in variables  # Real outputs (CosimVariableCausality.OUTPUT, CosimVariableType.REAL)
               if v.causality == 2 and v.type == 0]
    rows: dict[str, list] = {name: [] for name in instances}
    for _ in range(steps):
        assert execution.step(1)
        for name in instances:
            rows[name].append(observer.last_real_values(index[name], outputs))
    execution.stop()
    return {name: np.array(r) for name, r in rows.items()}


LIBCOSIM = {"a": {"arm.backbone.E": 45e6, "arm[1].cable[1].tension": 0.3, "base.torque.z": 0.01},
            "b": {"arm.backbone.E": 120e6, "base.mass": 30.0, "arm[2].cable[3].tension": 0.5}}


def test_libcosim_two_slaves_from_worker_threads_equal_single_runs():
    with record_threads(tiny_fmu()) as threads:
        together = libcosim_run(LIBCOSIM, 12)
    alone = {name: libcosim_run({name: values}, 12)[name] for name, values in LIBCOSIM.items()}
    for name in LIBCOSIM:
        np.testing.assert_array_equal(together[name], alone[name])
    assert not np.allclose(together["a"][-1], together["b"][-1])
    assert threading.get_ident() not in set(threads)  # libcosim called doStep from its own threads


# ----- different FMUs in one process ------------------------------------------------------------------
HEAVY = TINY_MODEL.replace("mass = 20.0", "mass = 45.0").replace('name = "tiny_free"', 'name = "tiny_heavy"')


def heavy_model() -> Path:
    path = _TMP / "tiny_heavy.toml"
    if not path.exists():
        path.write_text(HEAVY)
    return path


def test_fmus_of_different_model_files_in_one_process_compute_their_own_model():
    models = {"tiny": tiny_model(), "heavy": heavy_model(), "cantilever": CANTILEVER}
    fmus = {name: built_fmu(path, name) for name, path in models.items()}
    inputs = {"tiny": {"arm[1].cable[1].tension": 0.3}, "heavy": {"arm[1].cable[1].tension": 0.3},
              "cantilever": {"arm[1].cable[1].tension": 0.2}}
    results: dict = {}
    errors: list = []

    def worker(name):
        try:
            d = Driver(fmus[name], name)
            d.set(inputs[name])
            results[name] = (d.outputs, d.run(0.1, 0.02))
            d.free()
        except BaseException as exc:  # noqa: B036 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(name,)) for name in models]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors and len(results) == 3, errors
    for name, path in models.items():
        sim = Simulation(config.load(path))
        names, rows = results[name]
        assert names == sim.output_names
        tensions = np.zeros((sim.system.n_arms, sim.cfg.cables_per_arm))
        tensions[0, 0] = inputs[name]["arm[1].cable[1].tension"]
        sim.set_inputs(tensions=tensions)
        expected = [sim.output_vector()]
        for k in range(1, 6):
            sim.advance(0.02 * k)
            expected.append(sim.output_vector())
        np.testing.assert_allclose(rows, np.array(expected), rtol=1e-12, atol=1e-14, err_msg=name)
    # same variables, different numbers: the two tiny FMUs really run their own model file
    assert results["tiny"][0] == results["heavy"][0]
    assert not np.allclose(results["tiny"][1][-1], results["heavy"][1][-1])
