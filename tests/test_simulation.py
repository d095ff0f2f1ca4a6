"""The plain-Python model API: inputs, time keeping, failure semantics, state round trips."""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.outputs import output_groups, output_values
from cmsr_fmu.simulation import InputError, NewtonDivergence, Simulation

from .conftest import MODELS


@pytest.fixture
def sim():
    return Simulation(config.load(MODELS / "cantilever_arm.toml"))


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"tensions": [[np.nan, 0, 0, 0]]}, ["arm[1].cable[1]", "finite"]),
    ({"tensions": [[0, -1.0, 0, 0]]}, ["arm[1].cable[2].tension = -1.0", "cannot push"]),
    ({"tensions": [[0, 0, 0]]}, ["expected shape (1, 4)"]),
    ({"base_force": [0, np.inf, 0]}, ["base force y", "finite"]),
    ({"base_torque": [0, 0, np.nan]}, ["base torque z", "finite"]),
])
def test_bad_inputs_are_rejected(sim, kwargs, words):
    with pytest.raises(InputError) as exc:
        sim.set_inputs(**kwargs)
    for w in words:
        assert w in str(exc.value)


def test_lands_exactly_on_the_target_time(sim):
    sim.advance(0.0123)  # not a multiple of the 5 ms step: the last step is shortened
    assert sim.time == 0.0123
    assert sim.steps_taken == 3
    sim.advance(0.1)
    assert sim.time == 0.1


def test_changing_step_sizes_agree_to_solver_accuracy():
    # the same 0.3 s with a regular 5 ms grid and with irregular communication points: second-order
    # scheme, h <= 5 ms, so the trajectories differ by O(h²) relative to the motion (tolerance 1e-3)
    a = Simulation(config.load(MODELS / "cantilever_arm.toml"))
    b = Simulation(config.load(MODELS / "cantilever_arm.toml"))
    a.advance(0.3)
    for t in (0.0071, 0.013, 0.1, 0.1004, 0.23, 0.3):
        b.advance(t)
    za, zb = a.outputs()["arm[1].tip.position.z"], b.outputs()["arm[1].tip.position.z"]
    assert abs(za - zb) < 1e-3 * abs(za)


def test_a_step_newton_cannot_take_is_split_into_substeps():
    # a sudden pull that a 5 ms step cannot follow within 4 iterations: the interval is halved
    # (docs/solver.md) and still lands exactly on the requested time
    cfg = config.load(MODELS / "cantilever_arm.toml", {"solver.max_iterations": 4})
    sim = Simulation(cfg)
    sim.advance(0.05)
    sim.set_inputs(tensions=[[5.0, 0, 0, 0]])
    with pytest.raises(NewtonDivergence):  # the same step taken whole fails
        sim.integrator.step(sim.state, 0.005, sim.inputs)
    sim.advance(0.1)
    assert sim.substeps > 0 and sim.time == 0.1
    ref = Simulation(cfg)
    ref.advance(0.05)
    ref.set_inputs(tensions=[[5.0, 0, 0, 0]])
    ref.advance(0.1, max_step=0.000625)  # the same interval in steps no longer than the sub-steps
    za, zb = sim.outputs()["arm[1].tip.position.z"], ref.outputs()["arm[1].tip.position.z"]
    assert za == pytest.approx(zb, rel=1e-2)


def test_divergence_after_every_halving_restores_state():
    sim = Simulation(config.load(MODELS / "cantilever_arm.toml"))
    sim.advance(0.05)
    before = sim.get_state()
    q, v = sim.state.q.copy(), sim.state.v.copy()
    sim.set_inputs(tensions=[[1e6, 0, 0, 0]])  # absurd: no step size follows it
    with pytest.raises(NewtonDivergence) as exc:
        sim.advance(0.1)
    assert "Newton failed" in str(exc.value) and "also after halving the step 6 times" in str(exc.value)
    assert sim.time == 0.05 and np.array_equal(sim.state.q, q) and np.array_equal(sim.state.v, v)
    assert sim.substeps == before["counters"][3]
    sim.set_state(before)
    assert np.array_equal(sim.state.q, q)


@pytest.mark.parametrize("model", ["cantilever_arm.toml", "paper_case.toml"])
def test_output_plan_gives_every_output_group_its_own_values(model):
    # the plan's gathered picks and slices against the groups' own value functions, one by one
    sim = Simulation(config.load(MODELS / model))
    sim.advance(0.02)
    plan, q, v, info = sim._outputs, sim.state.q, sim.state.v, sim.last_step
    assert plan.size == len(sim.output_names) and plan.q_slots.size + plan.v_slots.size >= 10
    expected = output_values(output_groups(sim.cfg), sim.system, q, v, info)
    out = sim.output_vector()
    others = np.setdiff1d(np.arange(plan.size), plan.diagnostic_slots)
    np.testing.assert_array_equal(out[others], expected[others])
    # the diagnostic groups come from one compiled call: the same formulas in another order of
    # operations, so equal to round-off (group by group against the reference path: test_compiled.py)
    assert len(plan.diagnostic) >= 4
    for where, _ in plan.diagnostic:
        assert np.max(np.abs(out[where] - expected[where])) <= 1e-12 * np.max(np.abs(expected[where]))
    tip = sim.outputs()["arm[1].tip.position.x"]
    assert tip == q[sim.system.tip_dofs(0)[0]] and tip != 0.0


def test_state_round_trip_is_bitwise(sim):
    sim.advance(0.05)
    saved, info = sim.get_state(), sim.last_step
    assert info.matrix_steps > 0 and info.matrix_iterations > 0  # the re-form rule's record is part of the state
    sim.advance(0.1)
    ref = sim.output_vector()
    sim.set_state(saved)
    assert sim.last_step == info  # every field, so the next step decides on its matrix as before
    sim.advance(0.1)
    assert np.array_equal(sim.output_vector(), ref)


def test_checkpoint_rollback_is_bitwise_and_restores_inputs(sim):
    # the FMU's undo of a failed doStep: back to the time, state, inputs and counters of the
    # checkpoint, and the same steps from there give the same numbers
    sim.advance(0.05)
    mark = sim.checkpoint()
    t, q, steps, inputs = sim.time, sim.state.q.copy(), sim.steps_taken, sim.inputs
    sim.advance(0.1)
    ref = sim.output_vector()
    sim.set_inputs(tensions=np.full_like(sim.inputs.tensions, 0.3))
    sim.advance(0.12)
    sim.rollback(mark)
    assert sim.time == t and np.array_equal(sim.state.q, q) and sim.steps_taken == steps and sim.inputs is inputs
    sim.advance(0.1)
    assert np.array_equal(sim.output_vector(), ref)


def _failing_on_call(integrator, call: int, error: Exception):
    """Make ``integrator.step`` raise ``error`` on its ``call``-th call from now."""
    step, calls = integrator.step, []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            raise error
        return step(*args, **kwargs)
    integrator.step = failing


def test_an_error_inside_advance_leaves_the_simulation_where_it_was(sim):
    # a bug (any exception) in the third of four internal steps: nothing of the call is kept
    sim.advance(0.05)
    t, q, steps, info = sim.time, sim.state.q.copy(), sim.steps_taken, sim.last_step
    _failing_on_call(sim.integrator, 3, IndexError("a bug"))
    with pytest.raises(IndexError, match="a bug"):
        sim.advance(0.05 + 4 * sim.cfg.solver.step)
    assert sim.time == t and np.array_equal(sim.state.q, q) and sim.steps_taken == steps and sim.last_step is info


def test_setting_the_held_inputs_again_keeps_them(sim):
    held = sim.inputs
    sim.set_inputs(tensions=held.tensions.copy(), base_force=held.base_force.copy())
    assert sim.inputs is held  # unchanged values: nothing to re-pack or restart
    sim.set_inputs(base_torque=[0.0, 0.0, 0.1])
    assert sim.inputs is not held and sim.inputs.base_torque[2] == 0.1
