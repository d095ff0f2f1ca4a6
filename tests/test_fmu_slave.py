"""The pythonfmu slave in-process (no FMU build): FMI semantics and the failure mapping of
cmsr_fmu/fmu/slave.py.  Mostly on the cantilever model (cheap to build, small tensions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pythonfmu.enums import Fmi2Status

from cmsr_fmu import config
from cmsr_fmu.fmu.slave import CMSRSlave, ParameterError
from cmsr_fmu.simulation import Simulation

from .conftest import MODELS

PAPER = MODELS / "paper_case.toml"
MODEL = MODELS / "cantilever_arm.toml"


class Slave:
    """A CMSRSlave driven the way pythonfmu's wrapper does, with names instead of value references."""

    def __init__(self, model=MODEL, start_values=None, initialize=True):
        self.slave = CMSRSlave(instance_name="test", model_file=model)
        self.vr = {v.name: i for i, v in enumerate(self.slave._table)}
        self.outputs = [v.name for v in self.slave._table if v.causality == "output"]
        self.slave.setup_experiment(0.0, None, None)
        self.slave.enter_initialization_mode()
        self.set(start_values or {})
        if initialize:
            self.slave.exit_initialization_mode()
        self.time = 0.0

    def set(self, values):
        self.slave.set_real([self.vr[k] for k in values], [float(x) for x in values.values()])

    def get(self, name):
        return self.values([name])[0]

    def values(self, names):
        """Values by name, each read with get_real or get_integer as its type says."""
        out = np.empty(len(names))
        for kind, read in (("Real", self.slave.get_real), ("Integer", self.slave.get_integer)):
            at = [i for i, k in enumerate(names) if self.slave._table[self.vr[k]].type == kind]
            if at:
                out[at] = read([self.vr[names[i]] for i in at])
        return out

    def output_vector(self):
        return self.values(self.outputs)

    def step(self, h):
        ok = self.slave.do_step(self.time, h)
        if ok:
            self.time += h
        return ok

    def messages(self, status=None):
        return [m.msg for m in self.slave.log_queue if status is None or m.status == status]


def test_init_registers_variables_and_builds_nothing():
    s = CMSRSlave(instance_name="cheap", model_file=PAPER)
    assert s._sim is None
    assert [v.name for v in s.vars.values()] == [v.name for v in s._table]
    assert s.modelName == "CMSR"


def test_parameters_take_effect_on_leaving_initialization_mode():
    s = Slave(start_values={"arm.backbone.E": 120e6, "base.inertia.z": 400.0}, initialize=False)
    assert s.slave._sim is None and not s.slave._initialized  # setting values builds nothing
    s.slave.exit_initialization_mode()
    cfg = s.slave._sim.cfg
    assert cfg.arm.backbone.E == 120e6 and cfg.base.inertia == (384.0, 384.0, 400.0)
    s.set({"arm.backbone.E": 45e6})  # fixed: ignored after initialization, with a warning
    assert s.get("arm.backbone.E") == 120e6
    assert any("fixed parameter" in m for m in s.messages(Fmi2Status.warning))


def test_invalid_parameters_name_the_variable_and_the_rule():
    s = Slave(start_values={"arm.backbone.E": -1.0, "base.inertia.x": 1000.0}, initialize=False)
    with pytest.raises(ParameterError) as info:
        s.slave.exit_initialization_mode()
    text = " ".join(info.value.messages)
    assert "arm.backbone.E = -1.0: must be > 0" in text
    assert "triangle inequality" in text and "base.inertia.x" in text
    errors = s.messages(Fmi2Status.error)
    assert len(errors) == 2 and all(m.startswith("fmi2ExitInitializationMode") for m in errors)


def test_outputs_are_available_in_initialization_mode():
    s = Slave(start_values={"arm.module_length": 0.6}, initialize=False)
    tip_x = config.load(MODEL).arm.root_x + 0.6  # one module
    assert s.get("arm[1].tip.position.x") == pytest.approx(tip_x)
    s.slave.exit_initialization_mode()
    assert s.get("arm[1].tip.position.x") == pytest.approx(tip_x)


@pytest.mark.parametrize("name, value", [("base.force.x", math.nan), ("arm[1].cable[3].tension", math.inf)])
def test_non_finite_input_discards_without_stepping(name, value):
    s = Slave()
    assert s.step(0.01)
    before = s.output_vector()
    s.set({name: value})
    assert not s.step(0.01)
    assert s.slave._sim.time == pytest.approx(0.01)
    np.testing.assert_array_equal(s.output_vector(), before)
    assert any(name in m and "finite" in m for m in s.messages(Fmi2Status.error))
    s.set({name: 0.0})  # the master fixes the input and retries the same step
    assert s.step(0.01)


def test_held_inputs_are_applied_once_and_a_change_at_the_next_step(monkeypatch):
    """A master sets the same inputs at every step: they are checked and handed to the simulation
    once; a new value is applied at the next step, and a state restore applies its own again."""
    s = Slave()
    applied = []
    set_inputs = Simulation.set_inputs
    monkeypatch.setattr(Simulation, "set_inputs", lambda sim, **kw: (applied.append(kw), set_inputs(sim, **kw))[1])
    for _ in range(3):
        s.set({"arm[1].cable[1].tension": 0.2})
        assert s.step(0.01)
    assert len(applied) == 1 and s.slave._sim.inputs.tensions[0, 0] == 0.2
    state = s.slave._get_fmu_state()
    s.set({"arm[1].cable[1].tension": 0.3})
    assert s.step(0.01)
    assert len(applied) == 2 and s.slave._sim.inputs.tensions[0, 0] == 0.3
    s.slave._set_fmu_state(state)  # back to 0.2 N: the restored simulation holds its own inputs
    s.time = 0.03
    assert s.step(0.01)
    assert len(applied) == 3 and s.slave._sim.inputs.tensions[0, 0] == 0.2


def test_an_unexpected_error_in_a_step_is_an_error_and_the_fmu_stays_at_its_time():
    s, reference = Slave(), Slave()
    for x in (s, reference):
        assert x.step(0.01)
    before = s.output_vector()
    step = s.slave._sim.integrator.step
    s.slave._sim.integrator.step = lambda *a, **k: (_ for _ in ()).throw(IndexError("a bug"))
    assert not s.step(0.02)
    errors = s.messages(Fmi2Status.error)
    assert any("a bug in cmsr-fmu" in m and "IndexError" in m for m in errors)
    assert any("the FMU is at t = 0.01, as before the step" in m for m in errors)
    np.testing.assert_array_equal(s.output_vector(), before)
    s.slave._sim.integrator.step = step
    for x in (s, reference):
        assert x.step(0.02)
    np.testing.assert_array_equal(s.output_vector(), reference.output_vector())


def test_negative_tension_is_clamped_to_zero_with_one_warning():
    clamped, reference = Slave(), Slave()
    clamped.set({"arm[1].cable[2].tension": -5.0})
    for _ in range(3):
        assert clamped.step(0.01) and reference.step(0.01)
    np.testing.assert_array_equal(clamped.output_vector(), reference.output_vector())
    warnings = clamped.messages(Fmi2Status.warning)
    assert len(warnings) == 1 and "arm[1].cable[2].tension" in warnings[0] and "clamped" in warnings[0]


def test_newton_divergence_discards_restores_and_a_retry_continues_identically():
    s, reference = Slave(), Slave()
    for x in (s, reference):
        x.set({"arm[1].cable[1].tension": 0.2})
        assert x.step(0.02)
    before = s.output_vector()
    s.slave._sim.integrator.max_iterations = 1  # Newton cannot converge in one iteration
    assert not s.step(0.02)
    assert any("Newton failed" in m and "restored" in m for m in s.messages(Fmi2Status.discard))
    np.testing.assert_array_equal(s.output_vector(), before)
    s.slave._sim.integrator.max_iterations = reference.slave._sim.integrator.max_iterations
    for x in (s, reference):
        assert x.step(0.02)
    np.testing.assert_array_equal(s.output_vector(), reference.output_vector())


def test_unreachable_tolerance_is_a_discard_not_an_exception():
    s = Slave(start_values={"solver.tolerance": 1e-300})
    assert not s.step(0.01)
    assert s.slave._sim.time == 0.0


def test_a_bug_in_the_step_is_logged_with_traceback_and_the_state_restored(monkeypatch):
    s = Slave()
    assert s.step(0.01)
    before, integrator = s.output_vector(), s.slave._sim.integrator
    calls = []
    real_step = integrator.step

    def failing_step(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise ZeroDivisionError("injected")
        return real_step(*args, **kwargs)

    monkeypatch.setattr(integrator, "step", failing_step)
    assert not s.step(0.02)  # two internal steps: the second one fails
    errors = s.messages(Fmi2Status.error)
    assert any("Traceback" in m and "ZeroDivisionError: injected" in m for m in errors)
    assert s.slave._sim.time == pytest.approx(0.01)
    np.testing.assert_array_equal(s.output_vector(), before)


def test_wrong_communication_point_and_negative_step_are_refused():
    s = Slave()
    assert not s.slave.do_step(0.5, 0.01)
    assert not s.slave.do_step(0.0, -0.01)
    assert s.slave._sim.time == 0.0
    assert len(s.messages(Fmi2Status.error)) == 2


def test_do_step_before_initialization_is_refused():
    s = Slave(initialize=False)
    assert not s.slave.do_step(0.0, 0.01)


def test_setting_an_output_is_ignored_with_an_error():
    s = Slave()
    before = s.get("base.position.x")
    s.set({"base.position.x": 3.0})
    assert s.get("base.position.x") == before
    assert any("output" in m for m in s.messages(Fmi2Status.error))


def test_time_lands_on_the_communication_points():
    s = Slave()
    t, h = 0.0, 0.0123  # not a multiple of solver.step
    for n in range(1, 4):
        assert s.slave.do_step(t, h)
        t = n * h
        assert s.slave._sim.time == t


def test_outputs_equal_the_direct_api():
    tension = {"arm[1].cable[4].tension": 0.1, "base.torque.z": 0.5}
    s = Slave(start_values={"arm.backbone.E": 60e6})
    cfg = config.with_overrides(config.load(MODEL), {"arm.backbone.E": 60e6})
    sim = Simulation(cfg)
    s.set(tension)
    tensions = np.zeros((1, 4))
    tensions[0, 3] = 0.1
    sim.set_inputs(tensions=tensions, base_torque=[0.0, 0.0, 0.5])
    for k in range(1, 4):
        assert s.step(0.01)
        sim.advance(0.01 * k)
        np.testing.assert_array_equal(s.output_vector(), sim.output_vector())


def test_state_round_trip_is_bitwise_identical():
    s = Slave()
    s.set({"arm[1].cable[2].tension": 0.2})
    assert s.step(0.01)
    state = s.slave._get_fmu_state()
    restored = CMSRSlave._fmu_state_from_bytes(CMSRSlave._fmu_state_to_bytes(state))
    rows = []
    for saved in (state, restored, None):
        if saved is not None:
            s.slave._set_fmu_state(saved)
            s.time = 0.01
        for _ in range(2):
            assert s.step(0.01)
        rows.append(s.output_vector())
    np.testing.assert_array_equal(rows[0], rows[1])
    assert not np.array_equal(rows[1], rows[2])  # the third run continued from t = 0.03


def test_state_restores_into_an_instance_with_other_parameters():
    a, b = Slave(), Slave(start_values={"arm.backbone.E": 100e6})
    a.set({"arm[1].cable[1].tension": 0.2})
    assert a.step(0.01)
    b.slave._set_fmu_state(a.slave._get_fmu_state())
    assert b.slave._sim.cfg.arm.backbone.E == a.slave._sim.cfg.arm.backbone.E
    b.time = a.time
    assert a.step(0.01) and b.step(0.01)
    np.testing.assert_array_equal(a.output_vector(), b.output_vector())


def test_foreign_or_corrupt_states_are_refused():
    s = Slave()
    state = s.slave._get_fmu_state()
    with pytest.raises(ValueError, match="another CMSR.fmu build"):
        s.slave._set_fmu_state({**state, "build": "0123456789"})
    garbage = CMSRSlave._fmu_state_from_bytes(b"not a state")
    assert "too short" in garbage["refused"]
    with pytest.raises(ValueError, match="the serialized state cannot be read: 11 bytes: too short"):
        s.slave._set_fmu_state(garbage)


def test_two_instances_are_independent():
    a, b = Slave(start_values={"arm.backbone.E": 45e6}), Slave(start_values={"arm.backbone.E": 120e6})
    a.set({"arm[1].cable[1].tension": 0.2})
    b.set({"arm[1].cable[1].tension": 0.2})
    for _ in range(3):
        assert a.step(0.01) and b.step(0.01)
    alone = Slave(start_values={"arm.backbone.E": 45e6})
    alone.set({"arm[1].cable[1].tension": 0.2})
    for _ in range(3):
        assert alone.step(0.01)
    np.testing.assert_array_equal(a.output_vector(), alone.output_vector())
    assert not np.array_equal(a.output_vector(), b.output_vector())


def test_start_time_of_setup_experiment_is_the_initial_time():
    s = CMSRSlave(instance_name="t0", model_file=MODEL)
    s.setup_experiment(2.5, None, None)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert s._sim.time == 2.5
    assert not s.do_step(0.0, 0.01)
    assert s.do_step(2.5, 0.01) and s._sim.time == 2.51
