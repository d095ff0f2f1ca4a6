"""Reliability, part 1: the bad-input matrix (issue 6).

Every case does something a user or a master may get wrong - through the FMU (FMPy
``FMU2Slave``), the CLI (``cmsr_fmu.cli.main``, in-process, so an escaping exception fails the
case) or the Python API - and checks what the user sees: the status (FMI status, CLI exit
code or exception class), words of the message naming the variable or call and the rule, and
no traceback / "a bug in cmsr-fmu" for user error.  Cases marked with ``defect`` are real
defects, kept as strict xfails until the core is fixed; ``fixed`` records the defects found and
since fixed (see docs/reliability.md).

FMI statuses: pythonfmu 0.7 cannot return fmi2Error, so an invalid parameter at
fmi2ExitInitializationMode is fmi2Fatal (after logging every violated rule) and bad inputs or
calls in fmi2DoStep are fmi2Discard.  The fmi2Fatal cases run in one subprocess (a fatal
status must not be able to take the test session down; the subprocess also checks that the
host process survives them).

``python -m tests.test_reliability_matrix`` prints the matrix with the messages actually seen
(the table of docs/reliability.md).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import config, pages
from cmsr_fmu.cli import main as cli_main
from cmsr_fmu.simulation import InputError, NewtonDivergence, Simulation

from .test_fmu_support import CANTILEVER, PAPER, Driver, built_fmu, extracted

REPO = Path(__file__).resolve().parent.parent
STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal"}
FORBIDDEN = ("Traceback", "a bug in cmsr-fmu", "RuntimeWarning")
STILL = {"arm.initial_tip_velocity.z": 0.0}  # the cantilever starts with a tip velocity of 0.2 m/s
ABSURD = 400.0  # N on the 10 mm cantilever rod: Newton (even the full-Newton retry) cannot follow it in 5 ms,
RETRY_STEP = 0.00025  # s: it can in 0.25 ms steps, which the solver's halving of a failing step reaches
IMPOSSIBLE = 1e6  # N: no step size follows it (the Newton matrix turns singular)


@dataclass(frozen=True)
class Case:
    """One row of the matrix: ``run()`` returns ``(status, message)``; FMU initialization cases
    give ``init`` instead (start values etc., run in the fatal batch)."""

    id: str
    surface: str  # FMU | CLI | API | model file
    what: str
    expect: str  # status the user must see ("a|b": either)
    words: tuple[str, ...]  # must appear in the message
    run: Callable[[], tuple[str, str]] | None = None
    init: dict | None = None
    defect: str | None = None  # a real defect: strict xfail with this reason
    fixed: str | None = None  # a defect this matrix found and that has been fixed (for the docs)
    forbid: tuple[str, ...] = FORBIDDEN
    note: str = ""  # for the docs table
    extra: dict = field(default_factory=dict)


# ----- FMU helpers --------------------------------------------------------------------------------------
def fmu_status(d: Driver, call: Callable[[], object]) -> tuple[str, str]:
    """Status of one FMI call and the messages it logged."""
    from fmpy.fmi1 import FMICallException

    n = len(d.messages)
    try:
        call()
        status = "OK"
    except FMICallException as exc:
        status = STATUS[exc.status]
    return status, " | ".join(m for _, m in d.messages[n:])


@contextlib.contextmanager
def driver(model: Path = CANTILEVER, start: dict | None = None, initialize: bool = True, name: str = "matrix"):
    d = Driver(built_fmu(model), name, start_values={**STILL, **(start or {})} if initialize else None,
               initialize=initialize)
    try:
        yield d
    finally:
        d.free()


def bundled_module(model: Path, name: str):
    """A module of the renamed cmsr_fmu copy inside a built (and loaded) FMU."""
    resources = Path(extracted(built_fmu(model))[0]) / "resources"
    package = next(p.name for p in resources.iterdir() if p.is_dir() and p.name.startswith("cmsr_fmu_"))
    return sys.modules[f"{package}.{name}"]


@contextlib.contextmanager
def internal_step_limit(model: Path, limit: int):
    """Count the internal steps of the FMU's integrator; the ``limit``-th one raises (a bounded
    stand-in for a hang).  Yields the call counter."""
    cls = bundled_module(model, "integrator").GeneralizedAlpha
    real = cls.step
    calls = [0]

    def counting(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] >= limit:
            raise RuntimeError(f"test stop: {limit} internal steps in one fmi2DoStep")
        return real(self, *args, **kwargs)

    cls.step = counting
    try:
        yield calls
    finally:
        cls.step = real


def fmu_bad_input(name: str, value: float) -> Callable[[], tuple[str, str]]:
    def run():
        with driver() as d:
            d.step(0.01)
            before = d.output_vector()
            d.set({name: value})
            status, message = fmu_status(d, lambda: d.slave.doStep(0.01, 0.01))
            assert np.array_equal(d.output_vector(), before), "a refused step changed the outputs"
            d.set({name: 0.0})  # the master fixes the input and retries the same step
            d.slave.doStep(0.01, 0.01)
            return status, message
    return run


def fmu_negative_tension():
    with driver() as d, driver(name="reference") as ref:
        d.set({"arm[1].cable[2].tension": -5.0})
        status, message = fmu_status(d, lambda: d.step(0.01))
        ref.step(0.01)
        assert np.array_equal(d.output_vector(), ref.output_vector()), "not clamped to 0 N"
        return status, message


def fmu_fixed_parameter():
    with driver() as d:
        d.step(0.01)
        status, message = fmu_status(d, lambda: d.set({"arm.backbone.E": 90e6}))
        assert d.get("arm.backbone.E") == 45e6
        d.step(0.01)
        return status, message


def fmu_set_output():
    with driver() as d:
        before = d.get("base.position.x")
        status, message = fmu_status(d, lambda: d.set({"arm[1].tip.position.z": 3.0}))
        assert d.get("base.position.x") == before and d.get("arm[1].tip.position.z") != 3.0
        return status, message


def fmu_before_init():
    with driver(initialize=False) as d:
        d.slave.setupExperiment(startTime=0.0)
        return fmu_status(d, lambda: d.slave.doStep(0.0, 0.01))


def fmu_step(t: float, h: float, limit: int = 50) -> Callable[[], tuple[str, str]]:
    def run():
        with driver() as d:
            d.step(0.01)
            before = d.output_vector()
            with internal_step_limit(CANTILEVER, limit) as calls:
                status, message = fmu_status(d, lambda: d.slave.doStep(t, h))
            assert calls[0] == 0, f"{calls[0]} internal steps taken before giving up"
            assert np.array_equal(d.output_vector(), before)
            d.slave.doStep(0.01, 0.01)  # the instance still works at its own time
            return status, message
    return run


def fmu_substeps():
    with driver() as d, driver() as retry:
        d.set({"arm[1].cable[1].tension": ABSURD})
        status, message = fmu_status(d, lambda: d.slave.doStep(0.0, 0.005))
        retry.set({"arm[1].cable[1].tension": ABSURD})
        for k in range(round(0.005 / RETRY_STEP)):  # the same interval in the short steps a master would retry
            retry.slave.doStep(k * RETRY_STEP, RETRY_STEP)
        z, z_retry = d.get("arm[1].tip.position.z"), retry.get("arm[1].tip.position.z")
        # the accepted sub-steps are as long as Newton allows (down to 1.25 ms here), so the result
        # has their discretization error: 36 % of this violent 5 ms transient (0.25 ms steps: 1.5 %)
        assert np.all(np.isfinite(d.output_vector())) and z == pytest.approx(z_retry, rel=0.5), (z, z_retry)
        return status, message


def fmu_absurd_tension():
    with driver() as d:
        d.set({"arm[1].cable[1].tension": IMPOSSIBLE})
        before = d.output_vector()
        status, message = fmu_status(d, lambda: d.slave.doStep(0.0, 0.005))
        assert np.array_equal(d.output_vector(), before)
        return status, message


def fmu_reinitialize():
    with driver() as d:
        d.set({"arm[1].cable[1].tension": 0.2})
        d.run(0.05, 0.01)
        before = d.output_vector()
        status1, m1 = fmu_status(d, d.slave.enterInitializationMode)
        status2, m2 = fmu_status(d, d.slave.exitInitializationMode)
        assert np.array_equal(d.output_vector(), before), "the simulation was restarted"
        d.slave.doStep(0.05, 0.01)  # continues from where it was
        return (status2 if status1 == "OK" else status1), f"{m1} | {m2}"


def fmu_unknown_reference():
    with driver() as d:
        return fmu_status(d, lambda: d.slave.getReal([10**6]))


# ----- CLI and API helpers ---------------------------------------------------------------------------
def cli(*args: str, model: Path | None = CANTILEVER) -> Callable[[], tuple[str, str]]:
    def run():
        err, out = io.StringIO(), io.StringIO()
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            argv = ["simulate", *([str(model)] if model else []), "--quiet", "--output", f"{tmp}/r.csv", *args]
            try:
                code = cli_main(argv)
            except SystemExit as exc:  # argparse usage errors
                code = exc.code
        return f"exit {code}", err.getvalue()
    return run


def cli_divergence():
    return cli("--stop-time", "0.005", "--output-interval", "0.005", "--set",
               f"inputs.tensions=[[{IMPOSSIBLE:g},0,0,0]]")()


def model_file(text: str) -> Callable[[], tuple[str, str]]:
    """A bad model file through the CLI (exit code) and build_fmu (the same ConfigError)."""
    def run():
        from cmsr_fmu.fmu.build import build_fmu

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "bad.toml"
            path.write_text(textwrap.dedent(text))
            status, message = cli("--stop-time", "0.01", model=path)()
            with pytest.raises(config.ConfigError) as info:
                build_fmu(path, Path(tmp) / "CMSR.fmu")
            assert str(info.value).split("\n", 1)[1] in message
            return status, message
    return run


def api(call: Callable[[], object]) -> Callable[[], tuple[str, str]]:
    def run():
        try:
            call()
        except (InputError, config.ConfigError, NewtonDivergence, ValueError) as exc:
            return type(exc).__name__, str(exc)
        return "OK", ""
    return run


def cantilever(**overrides) -> Simulation:
    return Simulation(config.load(CANTILEVER, {"arm.initial_tip_velocity": [0.0, 0.0, 0.0], **overrides}))


def api_substeps():
    sim, retry = cantilever(), cantilever()
    for x in (sim, retry):
        x.set_inputs(tensions=[[ABSURD, 0, 0, 0]])
    status, message = api(lambda: sim.advance(0.005))()
    retry.advance(0.005, max_step=RETRY_STEP)
    assert sim.time == 0.005 and sim.substeps > 0
    # as coarse as Newton allows: see fmu_substeps
    assert sim.outputs()["arm[1].tip.position.z"] == pytest.approx(retry.outputs()["arm[1].tip.position.z"], rel=0.5)
    return status, message


def api_absurd_tension():
    sim = cantilever()
    sim.set_inputs(tensions=[[IMPOSSIBLE, 0, 0, 0]])
    q = sim.state.q.copy()
    status, message = api(lambda: sim.advance(0.02))()
    assert sim.time == 0.0 and np.array_equal(sim.state.q, q), "state not restored"
    return status, message


def inputs_of(**kwargs) -> Callable[[], tuple[str, str]]:
    return api(lambda: cantilever().set_inputs(**kwargs))


# ----- the matrix ------------------------------------------------------------------------------------
def _init(id_, what, start, words, model="cantilever", **kw) -> Case:
    return Case(id_, "FMU", what, "Fatal", tuple(words), init={"model": model, "start": start}, **kw)


PARAMETERS = [
    _init("fmu-modulus-negative", "arm.backbone.E = -1 (Young's modulus)", {"arm.backbone.E": -1.0},
          ["arm.backbone.E = -1.0: must be > 0", "Young's modulus"]),
    _init("fmu-array-modulus-zero", "array.E = 0", {"array.E": 0.0}, ["array.E = 0.0: must be > 0"], "paper"),
    _init("fmu-poisson-0.5", "arm.backbone.nu = 0.5", {"arm.backbone.nu": 0.5},
          ["arm.backbone.nu = 0.5", "Poisson ratio must lie in (-1, 0.5)"]),
    _init("fmu-array-poisson", "array.nu = -1.5", {"array.nu": -1.5}, ["array.nu = -1.5", "(-1, 0.5)"], "paper"),
    _init("fmu-length-zero", "arm.module_length = 0", {"arm.module_length": 0.0},
          ["arm.module_length = 0.0: must be > 0"]),
    _init("fmu-array-length-negative", "array.length = -5", {"array.length": -5.0},
          ["array.length = -5.0: must be > 0"], "paper"),
    _init("fmu-diameter-negative", "arm.backbone.diameter = -0.01", {"arm.backbone.diameter": -0.01},
          ["arm.backbone.diameter = -0.01: must be > 0"]),
    _init("fmu-mass-zero", "arm.tip.mass = 0", {"arm.tip.mass": 0.0}, ["arm.tip.mass = 0.0: must be > 0"]),
    _init("fmu-base-mass-negative", "base.mass = -576", {"base.mass": -576.0}, ["base.mass = -576.0: must be > 0"],
          "paper"),
    _init("fmu-inertia-not-positive", "base.inertia.y = -1 (not positive definite)", {"base.inertia.y": -1.0},
          ["base.inertia = (384.0, -1.0, 384.0)", "must be > 0", "base.inertia.y"], "paper"),
    _init("fmu-inertia-triangle", "base.inertia.x = 1000 (> Jy + Jz)", {"base.inertia.x": 1000.0},
          ["base.inertia = (1000.0, 384.0, 384.0)", "triangle inequality", "base.inertia.x"], "paper"),
    _init("fmu-disk-inertia-triangle", "arm.disk.inertia_axial = 1 (> 2 x transverse)",
          {"arm.disk.inertia_axial": 1.0}, ["arm.disk.inertia_axial = 1.0", "triangle inequality"], "paper"),
    _init("fmu-routing-outside-disk", "arm.routing_radius = 0.02 > disk radius 0.012",
          {"arm.routing_radius": 0.02}, ["arm.routing_radius = 0.02", "inside the disk", "arm.disk.radius = 0.012"]),
    _init("fmu-routing-inside-backbone", "arm.routing_radius = 0.004 < backbone radius 0.005",
          {"arm.routing_radius": 0.004}, ["arm.routing_radius = 0.004", "outside the backbone"]),
    _init("fmu-damping-negative", "array.damping_ratio = -0.01", {"array.damping_ratio": -0.01},
          ["array.damping_ratio = -0.01: must be >= 0"], "paper"),
    _init("fmu-solver-step-zero", "solver.step = 0", {"solver.step": 0.0}, ["solver.step = 0.0: must be > 0"]),
    _init("fmu-solver-step-negative", "solver.step = -0.005", {"solver.step": -0.005}, ["solver.step = -0.005"]),
    _init("fmu-rho-above-one", "solver.rho_inf = 1.5", {"solver.rho_inf": 1.5},
          ["solver.rho_inf = 1.5: must lie in [0, 1]"]),
    _init("fmu-rho-negative", "solver.rho_inf = -0.1", {"solver.rho_inf": -0.1}, ["solver.rho_inf = -0.1"]),
    _init("fmu-tolerance-zero", "solver.tolerance = 0", {"solver.tolerance": 0.0},
          ["solver.tolerance = 0.0: must be > 0"]),
    _init("fmu-parameter-nan", "arm.backbone.E = NaN", {"arm.backbone.E": math.nan},
          ["arm.backbone.E = nan: must be a finite number"]),
    _init("fmu-parameter-inf", "base.mass = inf", {"base.mass": math.inf}, ["base.mass = inf: must be a finite number"],
          "paper"),
    _init("fmu-vector-parameter-nan", "arm.initial_tip_velocity.z = NaN", {"arm.initial_tip_velocity.z": math.nan},
          ["arm.initial_tip_velocity", "components must be finite", "arm.initial_tip_velocity.z"]),
    _init("fmu-several-at-once", "E = -1 and rho_inf = 2 together: every rule is logged",
          {"arm.backbone.E": -1.0, "solver.rho_inf": 2.0}, ["arm.backbone.E = -1.0", "solver.rho_inf = 2.0"]),
    _init("fmu-input-nan-at-init", "arm[1].cable[1].tension = NaN at initialization",
          {"arm[1].cable[1].tension": math.nan}, ["input arm[1].cable[1].tension = nan: must be a finite number"]),
    _init("fmu-input-inf-at-init", "base.torque.x = inf at initialization", {"base.torque.x": math.inf},
          ["input base.torque.x = inf"]),
    Case("fmu-start-time-nan", "FMU", "fmi2SetupExperiment(startTime = NaN)", "Fatal", ("startTime",),
         init={"model": "cantilever", "start": {}, "start_time": math.nan},
         fixed="a NaN start time is accepted (fmi2OK); the FMU then refuses every doStep with 'FMU is at t = nan'"),
    Case("fmu-start-time-inf", "FMU", "fmi2SetupExperiment(startTime = inf)", "Fatal", ("startTime",),
         init={"model": "cantilever", "start": {}, "start_time": math.inf},
         fixed="accepted; the first doStep ended in a 'a bug in cmsr-fmu' traceback"),
    Case("fmu-start-time-huge", "FMU", "fmi2SetupExperiment(startTime = 1e300): t + h == t", "Fatal",
         ("startTime",), init={"model": "cantilever", "start": {}, "start_time": 1e300},
         fixed="accepted; every doStep returned fmi2OK without advancing time"),
    Case("fmu-state-other-build", "FMU", "fmi2SetFMUstate with a state serialized by another FMU build", "Fatal",
         ("fmi2SetFMUstate",), init={"state": "other build"}),
    Case("fmu-state-corrupt", "FMU", "fmi2DeSerializeFMUstate of garbage bytes, then fmi2SetFMUstate", "Fatal",
         ("the serialized state cannot be read", "too short", "the instance is unchanged"), init={"state": "garbage"},
         fixed="the bytes were unpickled: a crafted state ran code in the host (issue 15)"),
]

NON_FINITE_INPUTS = [("fmu-tension-nan", "arm[1].cable[3].tension", math.nan),
                     ("fmu-tension-inf", "arm[1].cable[1].tension", math.inf),
                     ("fmu-force-nan", "base.force.y", math.nan), ("fmu-force-inf", "base.force.x", -math.inf),
                     ("fmu-torque-nan", "base.torque.z", math.nan), ("fmu-torque-inf", "base.torque.x", math.inf)]
STEPPING = [
    Case(id_, "FMU", f"{name} = {value!r} in fmi2DoStep", "Discard",
         (f"input {name} = {value!r}: must be a finite number", "no step taken"), run=fmu_bad_input(name, value),
         note="outputs unchanged; the same step succeeds once the input is fixed")
    for id_, name, value in NON_FINITE_INPUTS
] + [
    Case("fmu-tension-negative", "FMU", "arm[1].cable[2].tension = -5 N", "OK",
         ("arm[1].cable[2].tension = -5.0 N < 0: a cable cannot push, clamped to 0 N",), run=fmu_negative_tension,
         note="documented: clamped, warning logged once per excursion"),
    Case("fmu-fixed-parameter-after-init", "FMU", "fmi2SetReal(arm.backbone.E) after initialization", "OK",
         ("arm.backbone.E is a fixed parameter", "ignored"), run=fmu_fixed_parameter,
         note="pythonfmu 0.7 cannot return fmi2Error from fmi2SetReal: ignored with a warning"),
    Case("fmu-set-output", "FMU", "fmi2SetReal on an output", "OK", ("is an output and cannot be set",),
         run=fmu_set_output, note="ignored, error logged"),
    Case("fmu-dostep-before-init", "FMU", "fmi2DoStep before fmi2ExitInitializationMode", "Discard",
         ("fmi2DoStep called before fmi2ExitInitializationMode",), run=fmu_before_init),
    Case("fmu-dostep-h-negative", "FMU", "fmi2DoStep(t, h = -0.01)", "Discard",
         ("communication step -0.01 must be",), run=fmu_step(0.01, -0.01)),
    Case("fmu-dostep-h-nan", "FMU", "fmi2DoStep(t, h = NaN)", "Discard", ("communication step nan",),
         run=fmu_step(0.01, math.nan)),
    Case("fmu-dostep-h-inf", "FMU", "fmi2DoStep(t, h = inf)", "Discard", ("communication step inf",),
         run=fmu_step(0.01, math.inf)),
    Case("fmu-dostep-h-zero", "FMU", "fmi2DoStep(t, h = 0)", "Discard", ("communication step 0.0",),
         run=fmu_step(0.01, 0.0),
         fixed="h = 0 is accepted as a no-op (fmi2OK); FMI practice (Reference FMUs) refuses h <= 0"),
    Case("fmu-dostep-h-huge", "FMU", "fmi2DoStep(t, h = 1e6 s)", "Discard", ("communication step 1000000.0",),
         run=fmu_step(0.01, 1e6),
         fixed="hang: doStep starts 2e8 internal steps (days of wall time) instead of refusing the step"),
    Case("fmu-dostep-h-1e308", "FMU", "fmi2DoStep(t, h = 1e308)", "Discard", ("communication step 1e+308",),
         run=fmu_step(0.01, 1e308),
         fixed="OverflowError in Simulation.advance reported as 'a bug in cmsr-fmu' with a traceback"),
    Case("fmu-dostep-wrong-time", "FMU", "fmi2DoStep(t = 0.5) while the FMU is at 0.01", "Discard",
         ("communication point t = 0.5 but the FMU is at t = 0.01",), run=fmu_step(0.5, 0.01)),
    Case("fmu-dostep-time-nan", "FMU", "fmi2DoStep(t = NaN)", "Discard", ("communication point t = nan",),
         run=fmu_step(math.nan, 0.01)),
    Case("fmu-substeps", "FMU", f"tension {ABSURD:g} N, doStep of 5 ms (a 5 ms step cannot follow it)", "OK", (),
         run=fmu_substeps, note=f"the step is halved until Newton converges; as in {1e3 * RETRY_STEP:g} ms steps",
         fixed="fmi2Discard: the master had to retry with shorter communication steps"),
    Case("fmu-absurd-tension-1e6", "FMU", "tension 1e6 N (singular Newton matrix)", "Discard",
         ("Newton", "also after halving the step 6 times", "state restored to t = 0.0"),
         run=fmu_absurd_tension,
         fixed="scipy's 'Factor is exactly singular' RuntimeError is reported as 'a bug in cmsr-fmu' with a "
                "traceback instead of a Newton divergence"),
    Case("fmu-reinitialize", "FMU", "fmi2EnterInitializationMode / fmi2ExitInitializationMode again after stepping",
         "OK", ("InitializationMode",), run=fmu_reinitialize,
         fixed="silently restarts the simulation from the start time with fmi2OK (exit rebuilds the simulation)"),
    Case("fmu-unknown-value-reference", "FMU", "fmi2GetReal with an unknown value reference", "OK",
         ("value reference 1000000",), run=fmu_unknown_reference,
         fixed="returns NaN with the message 'unexpected error (a bug in cmsr-fmu)' and an IndexError traceback "
                "instead of naming the unknown value reference"),
]

CLI = [
    Case("cli-poisson", "CLI", "--set arm.backbone.nu=0.7", "exit 2", ("arm.backbone.nu = 0.7", "(-1, 0.5)"),
         run=cli("--set", "arm.backbone.nu=0.7")),
    Case("cli-element-count-zero", "CLI", "--set arm.elements_per_interval=0", "exit 2",
         ("arm.elements_per_interval = 0: must be between 1 and 10000",), run=cli("--set", "arm.elements_per_interval=0")),  # noqa: E501
    Case("cli-array-elements-zero", "CLI", "--set array.elements_span=0 (paper case)", "exit 2",
         ("array.elements_span = 0: must be between 1 and 200",), run=cli("--set", "array.elements_span=0", model=PAPER)),  # noqa: E501
    Case("cli-element-count-not-integer", "CLI", "--set arm.elements_per_interval=2.5", "exit 2",
         ("arm.elements_per_interval = 2.5: wrong type, expected an integer",),
         run=cli("--set", "arm.elements_per_interval=2.5")),
    Case("cli-element-count-huge", "CLI", "--set arm.elements_per_interval=10^30", "exit 2",
         ("arm.elements_per_interval",), run=cli("--set", f"arm.elements_per_interval={10**30}"),
         fixed="passes validation (only >= 1 is checked), then numpy's 'Maximum allowed size exceeded' escapes "
                "as a traceback; moderately large counts exhaust the memory instead"),
    Case("cli-parameter-huge-integer", "CLI", "--set arm.backbone.E=<a 400-digit integer>", "exit 2",
         ("arm.backbone.E",), run=cli("--set", "arm.backbone.E=1" + "0" * 400),
         fixed="OverflowError 'int too large to convert to float' in config._coerce escapes as a traceback"),
    Case("cli-parameter-nan", "CLI", "--set solver.tolerance=nan", "exit 2",
         ("solver.tolerance = nan: must be a finite number",), run=cli("--set", "solver.tolerance=nan")),
    Case("cli-tension-inf", "CLI", "--set inputs.tensions=[[inf,0,0,0]]", "exit 2",
         ("inputs.tensions[0][0] = inf: a cable tension must be finite and >= 0",),
         run=cli("--set", "inputs.tensions=[[inf,0,0,0]]")),
    Case("cli-tension-negative", "CLI", "--set inputs.tensions=[[-1,0,0,0]]", "exit 2",
         ("inputs.tensions[0][0] = -1.0", "cannot push"), run=cli("--set", "inputs.tensions=[[-1,0,0,0]]")),
    Case("cli-force-nan", "CLI", "--set inputs.base_force=[0,nan,0]", "exit 2",
         ("inputs.base_force", "components must be finite"), run=cli("--set", "inputs.base_force=[0,nan,0]")),
    Case("cli-step-nan", "CLI", "--step nan", "exit 2", ("solver.step = nan: must be a finite number",),
         run=cli("--step", "nan")),
    Case("cli-stop-time-negative", "CLI", "--stop-time -1", "exit 2", ("--stop-time -1.0", "must be a finite time > 0 s"),  # noqa: E501
         run=cli("--stop-time", "-1")),
    Case("cli-stop-time-inf", "CLI", "--stop-time inf", "exit 2", ("--stop-time inf",), run=cli("--stop-time", "inf"),
         fixed="OverflowError traceback in Simulation.run (only > 0 is checked, not finiteness)"),
    Case("cli-output-interval-tiny", "CLI", "--output-interval 1e-300", "exit 2", ("--output-interval 1e-300",),
         run=cli("--stop-time", "0.01", "--output-interval", "1e-300"),
         fixed="numpy 'Maximum allowed size exceeded' traceback (1e298 output rows are attempted)"),
    Case("cli-override-syntax", "CLI", "--set foo (no =)", "exit 2", ("override 'foo': expected KEY=VALUE",),
         run=cli("--set", "foo")),
    Case("cli-unknown-option", "CLI", "--no-such-flag", "exit 2", ("unrecognized arguments: --no-such-flag",),
         run=cli("--no-such-flag")),
    Case("cli-divergence", "CLI", f"--set inputs.tensions=[[{IMPOSSIBLE:g},0,0,0]] (no step size follows it)",
         "exit 1", ("simulation failed", "Newton failed", "also after halving the step 6 times"), run=cli_divergence),
    Case("cli-singular", "CLI", "--set arm.backbone.diameter=1e-300 (valid by the rules)", "exit 1",
         ("simulation failed", "singular mass/constraint matrix at the initial state", "degenerate section"),
         run=cli("--set", "arm.backbone.diameter=1e-300"),
         fixed="RuntimeError 'Factor is exactly singular' (scipy splu) escapes as a traceback"),
]

MODEL_FILES = [
    Case("model-unknown-key", "model file", "unknown key 'young' in [arm.backbone]", "exit 2",
         ("arm.backbone.young: unknown key", "known keys of [arm.backbone]"),
         run=model_file("[arm.backbone]\nE = 45e6\nyoung = 1.0\n")),
    Case("model-wrong-type", "model file", "arm.modules = \"two\"", "exit 2",
         ("arm.modules = 'two': wrong type, expected an integer",), run=model_file('[arm]\nmodules = "two"\n')),
    Case("model-missing-section", "model file", "[arm.backbone] header missing: E lands in [arm]", "exit 2",
         ("arm.E: unknown key", "known keys of [arm]"), run=model_file("[arm]\ncount = 1\nE = 45e6\n"),
         note="a section left out entirely takes the documented defaults (the shipped models rely on it)"),
    Case("model-section-is-a-value", "model file", "arm = 3 instead of a table", "exit 2",
         ("arm = 3: wrong type, expected a table [arm]",), run=model_file("arm = 3\n")),
    Case("model-not-toml", "model file", "unparsable TOML", "exit 2", ("not valid TOML",), run=model_file("[arm\n")),
    Case("model-tension-table", "model file", "[inputs] tensions of the wrong shape", "exit 2",
         ("inputs.tensions: expected 1 rows (arms) of 4 values",), run=model_file(
             "[arm]\ncount = 1\nmodules = 1\n[inputs]\ntensions = [[1.0, 2.0]]\n")),
    Case("model-not-found", "model file", "model file does not exist", "exit 2", ("model file not found",),
         run=cli(model=Path("/nonexistent/model.toml"))),
]

API = [
    Case("api-tension-nan", "API", "set_inputs(tensions with NaN)", "InputError",
         ("cable tension arm[1].cable[1] = nan: must be finite",), run=inputs_of(tensions=[[math.nan, 0, 0, 0]])),
    Case("api-force-inf", "API", "set_inputs(base_force with inf)", "InputError", ("base force y = inf",),
         run=inputs_of(base_force=[0, math.inf, 0])),
    Case("api-torque-nan", "API", "set_inputs(base_torque with NaN)", "InputError", ("base torque z = nan",),
         run=inputs_of(base_torque=[0, 0, math.nan])),
    Case("api-tension-negative", "API", "set_inputs(tension -1)", "InputError",
         ("arm[1].cable[2].tension = -1.0: a cable cannot push",), run=inputs_of(tensions=[[0, -1.0, 0, 0]])),
    Case("api-tension-shape", "API", "set_inputs(tensions of the wrong shape)", "InputError",
         ("tensions: expected shape (1, 4)",), run=inputs_of(tensions=[[0, 0]])),
    Case("api-advance-nan", "API", "advance(NaN)", "ValueError", ("cannot advance from t = 0.0 to t = nan",),
         run=api(lambda: cantilever().advance(math.nan))),
    Case("api-advance-backwards", "API", "advance to an earlier time", "ValueError", ("cannot advance",),
         run=api(lambda: (s := cantilever(), s.advance(0.01), s.advance(0.005)))),
    Case("api-max-step-zero", "API", "advance(t, max_step=0)", "ValueError", ("max_step",),
         run=api(lambda: cantilever().advance(0.01, max_step=0.0)),
         fixed="ZeroDivisionError 'float division by zero' instead of a ValueError naming max_step"),
    Case("api-config-override", "API", "config.load(..., {'solver.rho_inf': 2})", "ConfigError",
         ("solver.rho_inf = 2.0: must lie in [0, 1]",),
         run=api(lambda: config.load(CANTILEVER, {"solver.rho_inf": 2}))),
    Case("api-substeps", "API", f"tension {ABSURD:g} N, advance 5 ms (a 5 ms step cannot follow it)", "OK", (),
         run=api_substeps, note=f"the step is halved until Newton converges; result as with max_step={RETRY_STEP:g}",
         fixed="NewtonDivergence: the caller had to retry with a smaller max_step"),
    Case("api-absurd-tension-1e6", "API", "tension 1e6 N (singular Newton matrix)", "NewtonDivergence",
         ("Newton", "also after halving the step 6 times"),
         run=api_absurd_tension,
         fixed="RuntimeError 'Factor is exactly singular' escapes Simulation.advance (not a NewtonDivergence; "
                "advance restores its state only for NewtonDivergence)"),
]

CASES = PARAMETERS + STEPPING + CLI + MODEL_FILES + API


# ----- the fatal batch ------------------------------------------------------------------------------------
FATAL_SCRIPT = """
import json, math, sys
from pathlib import Path
from fmpy.fmi1 import FMICallException
from tests.test_fmu_support import Driver
STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal"}
fmus = json.loads(sys.argv[1])
cases = json.loads(sys.stdin.read())
out = {}

def attempt(d, call):
    n = len(d.messages)
    try:
        call()
        status = "OK"
    except FMICallException as exc:
        status = STATUS[exc.status]
    return status, " | ".join(m for _, m in d.messages[n:])

for case in cases:
    init = case["init"]
    if "state" in init:
        source = Driver(Path(fmus["cantilever"]), "source")
        source.step(0.01)
        data = source.slave.serializeFMUstate(source.slave.getFMUstate())
        target = Driver(Path(fmus["paper"]), "target")
        if init["state"] == "garbage":
            data = b"not a state at all"
        state = target.slave.deSerializeFMUstate(data)
        out[case["id"]] = attempt(target, lambda: target.slave.setFMUstate(state))
        target.slave.freeInstance()
        source.free()
        continue
    d = Driver(Path(fmus[init["model"]]), "fatal", initialize=False, start_time=init.get("start_time", 0.0))
    status, message = attempt(d, lambda: d.initialize(init["start"]))
    if status == "OK":
        extra = attempt(d, lambda: d.slave.doStep(d.start_time, 0.01))
        message += " | doStep: " + extra[0] + " " + extra[1]
        d.slave.terminate()
    out[case["id"]] = (status, message)
    d.slave.freeInstance()
survivor = Driver(Path(fmus["cantilever"]), "survivor")
survivor.step(0.01)
survivor.free()
print("RESULT " + json.dumps(out))
"""


@cache
def fatal_outcomes() -> dict[str, tuple[str, str]]:
    """Run every FMU initialization case in one subprocess; ``{id: (status, message)}``."""
    fmus = {"paper": str(built_fmu(PAPER)), "cantilever": str(built_fmu(CANTILEVER))}
    cases = [{"id": c.id, "init": c.init} for c in CASES if c.init is not None]
    done = subprocess.run([sys.executable, "-c", FATAL_SCRIPT, json.dumps(fmus)], input=json.dumps(cases),
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]  # and the host process survived every fmi2Fatal
    line = next(x for x in done.stdout.splitlines() if x.startswith("RESULT "))
    return {k: tuple(v) for k, v in json.loads(line[len("RESULT "):]).items()}


def outcome(case: Case) -> tuple[str, str]:
    return fatal_outcomes()[case.id] if case.init is not None else case.run()


def _param(case: Case):
    marks = [pytest.mark.xfail(strict=True, reason=case.defect)] if case.defect else []
    return pytest.param(case, id=case.id, marks=marks)


def test_the_matrix_has_enough_distinct_cases():
    assert len({c.id for c in CASES}) == len(CASES) >= 20
    assert {c.surface for c in CASES} == {"FMU", "CLI", "API", "model file"}


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input(case: Case):
    status, message = outcome(case)
    assert status in case.expect.split("|"), f"{case.id}: status {status}, message: {message}"
    for word in case.words:
        assert word in message, f"{case.id}: {word!r} not in {message!r}"
    for word in case.forbid:
        assert word not in message, f"{case.id}: {word!r} in {message!r}"


# ----- the table of docs/reliability.md ----------------------------------------------------------------
def _short(message: str, limit: int = 260) -> str:
    parts = []
    for part in message.split(" | "):
        if "Traceback" in part:
            part = part.split("\n")[0]
        if part.startswith("Fatal py exception encountered"):
            continue  # pythonfmu's own line after every fmi2Fatal
        part = part.replace("invalid model configuration:", "").replace("cmsr simulate: ", "")
        part = " ".join(part.split())
        if part and part not in parts:
            parts.append(part)
    text = " / ".join(parts)
    return (text[: limit - 3] + "...") if len(text) > limit else text


def markdown() -> str:
    rows = ["| case | surface | what the user does | status | message (abridged) |", "|---|---|---|---|---|"]
    for case in CASES:
        try:
            status, message = outcome(case)
        except BaseException as exc:  # noqa: B036 - a defect that escapes: show it
            status, message = f"exception {type(exc).__name__}", str(exc)
        flag = f" **defect** (expected {case.expect})" if case.defect else ""
        text = _short(message).replace("|", "\\|")
        if case.note:
            text += f" - *{case.note}*"
        rows.append(f"| `{case.id}` | {case.surface} | {case.what.replace('|', '/')} | {status}{flag} | {text} |")
    return "\n".join(rows)


def write(path: Path) -> None:
    """Replace the table between ``<!-- matrix:begin -->`` and ``<!-- matrix:end -->`` in ``path``."""
    path.write_text(pages.replace_block(path.read_text(), "<!-- matrix:begin -->", "<!-- matrix:end -->",
                                        markdown() + "\n"))


if __name__ == "__main__":
    import logging
    import sys

    logging.disable(logging.CRITICAL)
    if sys.argv[1:2] == ["--write"]:
        write(Path(sys.argv[2]))
    else:
        print(markdown())
