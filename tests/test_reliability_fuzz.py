"""Reliability, part 3: property-based fuzzing (issue 6).

Random *valid* parameter sets and bounded input sequences through the API and through the FMU
(FMPy ``FMU2Slave``): every run either completes with finite outputs that conserve momentum
while no base force (linear) / no base force or torque (angular) acts, or fails with the
documented error (``NewtonDivergence`` / fmi2Discard with the state kept) - never NaN outputs,
never a hang (each run has a hard time limit).  Random *invalid* model overrides only ever
raise ``ConfigError``.

Small models keep a few hundred examples fast: a free-floating base with one or two short arms
(1-2 modules, 1-4 elements per module) and at most one coarse array, ``solver.step`` 5-10 ms,
0.05-0.2 s per run.  The examples are derandomized (the same every run; ``database=None``), so a
failure reproduces: hypothesis prints the falsifying example.  ``CMSR_FUZZ_EXAMPLES`` scales the
example counts (default 1 = CI; e.g. 10 for a longer local hunt).

The helpers here (``tiny_model``, ``time_limit``, ``momentum_checks``) are also used by the
state and long-run tests.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass
from datetime import timedelta
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st

from cmsr_fmu import config
from cmsr_fmu.simulation import NewtonDivergence, Simulation

from .test_fmu_support import Driver, built_fmu

SCALE = float(os.environ.get("CMSR_FUZZ_EXAMPLES", "1"))
RUN_LIMIT = 30.0  # s of wall time per run (hard limit: a run taking longer is a hang)
# Shrinking a failing run can take longer than the whole suite: off unless CMSR_FUZZ_SHRINK=1 (the
# examples are derandomized, so the unshrunk falsifying example reproduces as printed).
PHASES = [Phase.explicit, Phase.reuse, Phase.generate, Phase.target] + (
    [Phase.shrink] if os.environ.get("CMSR_FUZZ_SHRINK") == "1" else [])
FUZZ = settings(derandomize=True, database=None, deadline=timedelta(seconds=RUN_LIMIT), print_blob=True,
                phases=PHASES, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# A free-floating spacecraft small enough for hundreds of runs: light base, two one-module arms
# with one disk, one coarse array.  Built into an FMU once per session (tests/test_fmu_support).
TINY_MODEL = """\
name = "tiny_free"
description = "reliability tests: light free base, two short one-module arms, one coarse array"

[base]
mass = 20.0
inertia = [2.0, 2.5, 3.0]
fixed = false

[array]
count = 1
length = 1.0
width = 0.5
thickness = 0.01
density = 150.0
E = 2.0e9
nu = 0.3
damping_ratio = 0.005
n_modes = 2
elements_span = 2
elements_chord = 1
root_offset = 0.3

[arm]
count = 2
modules = 1
module_length = 0.5
disks_per_module = 1
elements_per_interval = 1
root_x = 0.3
root_spacing = 0.2
routing_radius = 0.008
cables_per_module = 4
initial_tip_velocity = [0.0, 0.0, 0.0]

[arm.backbone]
E = 45e6
nu = 0.4
density = 1200.0
diameter = 0.010

[arm.disk]
mass = 0.02
inertia_axial = 1.0e-6
inertia_transverse = 0.6e-6
radius = 0.012

[arm.connector]
mass = 0.05
inertia_axial = 2.0e-6
inertia_transverse = 1.2e-6

[arm.tip]
mass = 0.05
inertia_axial = 0.0
inertia_transverse = 0.0

[solver]
step = 0.01
rho_inf = 0.9
tolerance = 1e-8
max_iterations = 25

[simulation]
stop_time = 0.2
output_interval = 0.01
"""

_TMP = Path(tempfile.mkdtemp(prefix="cmsr_reliability_"))
atexit.register(shutil.rmtree, _TMP, ignore_errors=True)


@cache
def tiny_model() -> Path:
    path = _TMP / "tiny_free.toml"
    path.write_text(TINY_MODEL)
    return path


def tiny_fmu() -> Path:
    return built_fmu(tiny_model(), "tiny_free")


class RunTimeout(BaseException):
    """A run exceeded its wall-time limit (a BaseException: no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def time_limit(seconds: float = RUN_LIMIT):
    """Hard wall-time limit for the block (SIGALRM; main thread only, a no-op elsewhere)."""
    import threading

    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum, frame):
        raise RunTimeout(f"run exceeded {seconds} s of wall time")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ----- momentum --------------------------------------------------------------------------------
XYZ = "xyz"


def _cols(names: list[str], prefix: str) -> list[int]:
    return [names.index(f"{prefix}.{c}") for c in XYZ]


def momentum_scales(names: list[str], rows: np.ndarray, cfg: config.ModelConfig) -> tuple[float, float]:
    """Upper bounds of the momentum carried by the parts (base, arms, arrays) over the samples:
    the yardstick of a conservation error (the total is ~0 when the parts exchange momentum)."""
    v_base = np.linalg.norm(rows[:, _cols(names, "base.velocity")], axis=1).max()
    w_base = np.linalg.norm(rows[:, _cols(names, "base.angular_velocity")], axis=1).max()
    r_base = np.linalg.norm(rows[:, _cols(names, "base.position")], axis=1).max()
    arm = cfg.arm
    area = math.pi * arm.backbone.diameter**2 / 4
    m_arm = (arm.modules * (arm.module_length * area * arm.backbone.density + arm.disks_per_module * arm.disk.mass)
             + max(arm.modules - 1, 0) * arm.connector.mass + arm.tip.mass)
    reach = r_base + abs(arm.root_x) + arm.modules * arm.module_length + arm.count * arm.root_spacing
    p = cfg.base.mass * v_base
    h = max(cfg.base.inertia) * w_base + cfg.base.mass * v_base * r_base
    for i in range(1, arm.count + 1):
        v_tip = np.linalg.norm(rows[:, _cols(names, f"arm[{i}].tip.velocity")], axis=1).max()
        v_arm = v_tip + v_base + w_base * reach
        p += m_arm * v_arm
        h += m_arm * v_arm * reach
    if cfg.array.count:
        a = cfg.array
        m_array = a.length * a.width * a.thickness * a.density
        reach_a = r_base + a.root_offset + a.length + a.width
        edge = max(np.abs(rows[:, names.index(f"array[{k}].edge.{e}")]).max()
                   for k in range(1, a.count + 1) for e in ("middle", "corner1", "corner2"))
        v_array = v_base + w_base * reach_a + edge / 0.01  # elastic velocities: edge / 10 ms, generous
        p += a.count * m_array * v_array
        h += a.count * m_array * v_array * reach_a
    return p, h


@dataclass
class Segment:
    """Inputs held over ``duration`` (tensions >= 0 except where the FMU fuzz tests the clamp)."""

    duration: float
    tensions: np.ndarray
    force: np.ndarray
    torque: np.ndarray


def momentum_checks(names: list[str], rows: np.ndarray, boundaries: list[int], segments: list[Segment],
                    cfg: config.ModelConfig, rel: float) -> list[str]:
    """Conservation over every segment without base force (linear) / without force and torque
    (angular): ``|P_end - P_start| <= rel * scale``; returns the violations."""
    p_scale, h_scale = momentum_scales(names, rows, cfg)
    P, H = rows[:, _cols(names, "momentum.linear")], rows[:, _cols(names, "momentum.angular")]
    tiny = 1e-12
    problems = []
    for k, seg in enumerate(segments):
        if k + 1 >= len(boundaries):
            break
        a, b = boundaries[k], boundaries[k + 1]
        if not np.any(seg.force):
            drift = np.abs(P[a:b + 1] - P[a]).max()
            if drift > rel * p_scale + tiny:
                problems.append(f"segment {k}: linear momentum drift {drift:.3e} > {rel:g} x {p_scale:.3e}")
            if not np.any(seg.torque):
                drift = np.abs(H[a:b + 1] - H[a]).max()
                if drift > rel * h_scale + tiny:
                    problems.append(f"segment {k}: angular momentum drift {drift:.3e} > {rel:g} x {h_scale:.3e}")
    return problems


# The momentum projection (docs/solver.md) keeps the momenta exact to round-off over segments
# without base loads: drift / part momentum at round-off (1e-12 of the scale leaves a margin for
# the sums over many nodes).  A missing reaction force gives a drift of the order of the part
# momenta themselves (ratio ~ 1).
MOMENTUM_REL = 1e-12
# Every run either completes or ends in the documented divergence; most must complete, else the
# fuzz would pass while testing nothing (measured: all complete).
OUTCOMES: dict[str, list[str]] = {"api": [], "fmu": []}
MIN_COMPLETED = 0.8


# ----- strategies ----------------------------------------------------------------------------------
def floats(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec3(bound: float):
    return st.tuples(floats(-bound, bound), floats(-bound, bound), floats(-bound, bound)).map(list)


@st.composite
def inertia(draw, lo: float, hi: float):
    a, b = draw(floats(lo, hi)), draw(floats(lo, hi))
    c = draw(floats(max(abs(a - b), lo), min(a + b, hi)))  # the triangle inequality holds
    return [a, b, c]


@st.composite
def numeric_parameters(draw, array: bool = True) -> dict:
    """Valid values for every numeric parameter that is also an FMU parameter of the tiny model."""
    d = draw(floats(0.006, 0.014))
    disk_r = draw(floats(d / 2 + 0.004, 0.03))
    routing = draw(floats(d / 2 + 0.001, disk_r - 0.001))
    disk_t = draw(floats(1e-7, 1e-5))
    conn_t = draw(floats(1e-7, 1e-5))
    tip_t = draw(floats(0.0, 1e-5))
    over = {
        "base.mass": draw(floats(5.0, 100.0)),
        "base.inertia": draw(inertia(0.5, 10.0)),
        "base.initial_velocity": draw(vec3(0.05)),
        "base.initial_angular_velocity": draw(vec3(0.3)),
        "arm.module_length": draw(floats(0.3, 0.8)),
        "arm.root_x": draw(floats(0.2, 0.5)),
        "arm.root_spacing": draw(floats(0.1, 0.5)),
        "arm.routing_radius": routing,
        "arm.initial_tip_velocity": draw(vec3(0.1)),
        "arm.backbone.E": draw(floats(20e6, 200e6)),
        "arm.backbone.nu": draw(floats(0.3, 0.49)),
        "arm.backbone.density": draw(floats(800.0, 2000.0)),
        "arm.backbone.diameter": d,
        "arm.disk.mass": draw(floats(0.005, 0.05)),
        "arm.disk.inertia_transverse": disk_t,
        "arm.disk.inertia_axial": draw(floats(0.0, 2.0)) * disk_t,
        "arm.disk.radius": disk_r,
        "arm.connector.mass": draw(floats(0.01, 0.2)),
        "arm.connector.inertia_transverse": conn_t,
        "arm.connector.inertia_axial": draw(floats(0.0, 2.0)) * conn_t,
        "arm.tip.mass": draw(floats(0.02, 0.2)),
        "arm.tip.inertia_transverse": tip_t,
        "arm.tip.inertia_axial": draw(floats(0.0, 2.0)) * tip_t,
        "solver.step": draw(st.sampled_from([0.005, 0.01])),
        "solver.rho_inf": draw(floats(0.5, 1.0)),
        "solver.tolerance": draw(st.sampled_from([1e-10, 1e-9, 1e-8])),
    }
    if array:
        over |= {"array.length": draw(floats(0.5, 1.5)), "array.width": draw(floats(0.3, 0.8)),
                 "array.thickness": draw(floats(0.005, 0.02)), "array.density": draw(floats(50.0, 200.0)),
                 "array.E": draw(floats(1e9, 1e10)), "array.nu": draw(floats(0.2, 0.4)),
                 "array.damping_ratio": draw(floats(0.0, 0.02)), "array.root_offset": draw(floats(0.3, 0.6))}
    return over


@st.composite
def structure(draw) -> dict:
    """Model-file-only (integer / switch) settings of a small model, for the API fuzz."""
    n_array = draw(st.integers(0, 1))
    over = {"arm.count": draw(st.integers(1, 2)), "arm.modules": draw(st.integers(1, 2)),
            "arm.disks_per_module": draw(st.integers(0, 1)), "arm.elements_per_interval": draw(st.integers(1, 2)),
            "arm.cables_per_module": draw(st.sampled_from([0, 2, 3, 4])),
            "arm.initial_velocity_pattern": draw(st.sampled_from(["same", "opposite"])),
            "arm.backbone.rotary_inertia": draw(st.booleans()),
            "array.count": n_array}
    if n_array:
        over |= {"array.elements_span": draw(st.integers(1, 2)), "array.elements_chord": 1,
                 "array.n_modes": draw(st.integers(1, 2))}
    return over


def bend_limited_tension(over: dict) -> float:
    """A tension bound bending a module by at most ~0.5 rad statically (T r L / EI)."""
    ei = over["arm.backbone.E"] * math.pi * over["arm.backbone.diameter"] ** 4 / 64
    return 0.5 * ei / (over["arm.routing_radius"] * over["arm.module_length"])


@st.composite
def segments(draw, n_arms: int, n_cables: int, t_max: float, inertia_scale: float, negative: bool = False,
             max_segments: int = 3) -> list[Segment]:
    out = []
    for _ in range(draw(st.integers(1, max_segments))):
        lo = -t_max if negative else 0.0
        cable = st.one_of(st.just(0.0), floats(lo, t_max))
        tensions = np.array(draw(st.lists(cable, min_size=n_arms * n_cables, max_size=n_arms * n_cables)),
                            dtype=float).reshape(n_arms, n_cables)
        force = np.array(draw(st.one_of(st.just([0.0] * 3), vec3(0.5))))
        torque = np.array(draw(st.one_of(st.just([0.0] * 3), vec3(0.02 * inertia_scale))))
        out.append(Segment(draw(st.sampled_from([0.02, 0.03, 0.04])), tensions, force, torque))
    return out


@st.composite
def api_runs(draw):
    over = draw(structure()) | draw(numeric_parameters())
    n_cables = over["arm.modules"] * over["arm.cables_per_module"]
    segs = draw(segments(over["arm.count"], n_cables, bend_limited_tension(over), max(over["base.inertia"])))
    return over, segs


# ----- the API fuzz --------------------------------------------------------------------------------
def run_api(over: dict, segs: list[Segment]) -> dict:
    """Drive a Simulation through the segments; returns what happened (asserts the properties)."""
    base = config.load(tiny_model())
    cfg = config.with_overrides(base, over)  # valid by construction: a ConfigError here is a test bug
    sim = Simulation(cfg)
    rows, boundaries = [sim.output_vector()], [0]
    outcome = "completed"
    for seg in segs:
        sim.set_inputs(tensions=seg.tensions, base_force=seg.force, base_torque=seg.torque)
        t_end = sim.time + seg.duration
        for k in (1, 2):  # two samples per segment
            q, t = sim.state.q.copy(), sim.time
            try:
                sim.advance(t + (t_end - t) / (3 - k))
            except NewtonDivergence as exc:  # the documented failure: state restored exactly
                assert sim.time == t and np.array_equal(sim.state.q, q), "state not restored"
                assert "Newton failed" in str(exc)
                outcome = "diverged"
                break
            out = sim.output_vector()
            assert np.all(np.isfinite(out)), f"non-finite outputs at t = {sim.time}: " + ", ".join(
                n for n, x in zip(sim.output_names, out, strict=True) if not np.isfinite(x))
            rows.append(out)
        if outcome != "completed":
            break
        boundaries.append(len(rows) - 1)
    rows = np.array(rows)
    problems = momentum_checks(sim.output_names, rows, boundaries, segs, cfg, MOMENTUM_REL)
    assert not problems, problems
    return {"outcome": outcome, "steps": sim.steps_taken}


@settings(FUZZ, max_examples=max(1, int(100 * SCALE)))
@given(api_runs())
def test_api_random_models_and_inputs(run):
    over, segs = run
    with time_limit():
        start = time.perf_counter()
        result = run_api(over, segs)
        assert time.perf_counter() - start < RUN_LIMIT
    event(result["outcome"])
    OUTCOMES["api"].append(result["outcome"])


# ----- the FMU fuzz --------------------------------------------------------------------------------
def fmu_start_values(over: dict) -> dict[str, float]:
    """Dotted config overrides -> FMU parameter names (a 3-vector key k becomes k.x, k.y, k.z)."""
    out = {}
    for key, value in over.items():
        if isinstance(value, list):
            out |= {f"{key}.{c}": float(x) for c, x in zip(XYZ, value, strict=True)}
        else:
            out[key] = float(value)
    return out


@st.composite
def fmu_runs(draw):
    over = draw(numeric_parameters())
    segs = draw(segments(2, 4, bend_limited_tension(over), max(over["base.inertia"]), negative=True, max_segments=3))
    steps = [draw(st.sampled_from([0.004, 0.005, 0.01, 0.0123, 0.025])) for _ in segs]
    return over, segs, steps


def run_fmu(over: dict, segs: list[Segment], comm_steps: list[float]) -> dict:
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2Discard

    cfg = config.with_overrides(config.load(tiny_model()), over)
    d = Driver(tiny_fmu(), "fuzz", start_values=fmu_start_values(over))
    try:
        rows, boundaries = [d.output_vector()], [0]
        outcome = "completed"
        t = 0.0
        negative = np.zeros((2, 4), dtype=bool)
        for seg, h in zip(segs, comm_steps, strict=True):
            values = {f"arm[{i + 1}].cable[{j + 1}].tension": seg.tensions[i, j] for i in range(2) for j in range(4)}
            values |= {f"base.force.{c}": x for c, x in zip(XYZ, seg.force, strict=True)}
            values |= {f"base.torque.{c}": x for c, x in zip(XYZ, seg.torque, strict=True)}
            n_messages = len(d.messages)
            d.set(values)
            n = max(1, round(seg.duration / h))
            t_end = t + seg.duration
            for k in range(1, n + 1):
                t_next = t_end if k == n else t + h
                before = d.output_vector()
                try:
                    d.slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
                except FMICallException as exc:  # the documented failure: Discard, outputs kept
                    assert exc.status == fmi2Discard, exc.status
                    assert np.array_equal(d.output_vector(), before), "outputs changed by a discarded step"
                    assert any("Newton failed" in m and "state restored" in m for _, m in d.messages[n_messages:])
                    outcome = "discarded"
                    break
                t = t_next
                out = d.output_vector()
                assert np.all(np.isfinite(out)), f"non-finite outputs at t = {t}"
                if k == n or k == n // 2:
                    rows.append(out)
            if outcome != "completed":
                break
            for i, j in np.argwhere((seg.tensions < 0) & ~negative):  # clamped, warned once per excursion
                name = f"arm[{i + 1}].cable[{j + 1}].tension"
                assert any(name in m and "clamped to 0 N" in m for _, m in d.messages[n_messages:]), name
            negative = seg.tensions < 0
            boundaries.append(len(rows) - 1)
        clamped = [Segment(s.duration, np.maximum(s.tensions, 0.0), s.force, s.torque) for s in segs]
        problems = momentum_checks(d.outputs, np.array(rows), boundaries, clamped, cfg, MOMENTUM_REL)
        assert not problems, problems
        return {"outcome": outcome}
    finally:
        d.free()


@settings(FUZZ, max_examples=max(1, int(60 * SCALE)))
@given(fmu_runs())
def test_fmu_random_parameters_and_inputs(run):
    over, segs, steps = run
    with time_limit():
        start = time.perf_counter()
        result = run_fmu(over, segs, steps)
        assert time.perf_counter() - start < RUN_LIMIT
    event(result["outcome"])
    OUTCOMES["fmu"].append(result["outcome"])


@pytest.mark.parametrize("surface", ["api", "fmu"])
def test_most_fuzzed_runs_complete(surface):
    # runs after the fuzz tests above (file order); alone it has nothing to judge
    outcomes = OUTCOMES[surface]
    if not outcomes:
        pytest.skip("the fuzz test of this surface did not run in this session")
    completed = outcomes.count("completed") / len(outcomes)
    assert completed >= MIN_COMPLETED, f"{surface}: only {completed:.0%} of {len(outcomes)} runs completed"


# ----- invalid overrides: only ConfigError -----------------------------------------------------------
KEYS = [k for k, _, _ in config.iter_parameters()]
SECTIONS = sorted({k.rsplit(".", 1)[0] for k in KEYS if "." in k})
_scalars = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(), st.text(max_size=4))
VALUES = st.recursive(_scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                     st.dictionaries(st.text(max_size=3), c, max_size=2)),
                      max_leaves=5)


@settings(FUZZ, max_examples=max(1, int(400 * SCALE)))
@given(st.dictionaries(st.sampled_from(KEYS + SECTIONS + ["bogus", "arm.bogus", "arm.backbone.E.x"]), VALUES,
                       min_size=1, max_size=3))
def test_random_overrides_raise_only_config_error(overrides):
    """TOML-range values of any type at any key (integers beyond 64 bits: the matrix case
    cli-parameter-huge-integer).  A valid result must pass validation again."""
    base = config.load(tiny_model())
    try:
        cfg = config.with_overrides(base, overrides)
    except config.ConfigError as exc:
        assert exc.messages and all(isinstance(m, str) and m for m in exc.messages)
        return
    assert config.validate(cfg) == []


# ----- a defect found on the way -----------------------------------------------------------------------
def test_tension_given_at_initialization_does_not_break_the_first_step():
    """An input present at the start (model file [inputs], FMU input set in initialization mode)
    acts as a step from t0 on, exactly like the same input set right after initialization (the
    consistent initial accelerations under it, ~3e5 on light node rotations for 1 N, made the
    first 5 ms step diverge)."""
    import fmpy

    cantilever = Path(__file__).resolve().parent.parent / "models" / "cantilever_arm.toml"
    after = Simulation(config.load(cantilever))
    after.set_inputs(tensions=[[1.0, 0, 0, 0]])
    after.advance(0.05)
    at_init = Simulation(config.load(cantilever, {"inputs.tensions": [[1.0, 0, 0, 0]]}))
    at_init.advance(0.05)
    assert np.array_equal(at_init.state.q, after.state.q)
    result = fmpy.simulate_fmu(str(built_fmu(cantilever)), stop_time=0.05, output_interval=0.01,
                               start_values={"arm[1].cable[1].tension": 1.0})
    assert result["time"][-1] == pytest.approx(0.05)  # it used to end silently at t = 0
    assert result["arm[1].tip.position.z"][-1] == pytest.approx(after.outputs()["arm[1].tip.position.z"], abs=1e-12)
