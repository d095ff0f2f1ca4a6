"""What the FMI 2.0 and FMI 3.0 slaves share: everything but the FMI version's names and types.

:class:`CMSRSlaveCore` is a mixin placed before pythonfmu's base class: ``class CMSRSlave(
CMSRSlaveCore, Fmi2Slave)`` (``slave.py``, pythonfmu 0.7) and ``class CMSRSlave3(CMSRSlaveCore,
Fmi3Slave)`` (``slave3.py``, pythonfmu3).  An adapter supplies the FMI variable objects
(:meth:`CMSRSlaveCore._fmi_variable`), the FMI function and type names used in messages and the
mapping of a step's outcome to its FMI status; the core holds the semantics:

The variables come from :func:`cmsr_fmu.variables.table` of the model file bundled in the FMU
(``resources/model.toml``); value reference = table position.  ``__init__`` only registers
them with the model file's values as start values (pythonfmu instantiates the class at build
time and again on reset).  Leaving initialization mode builds the configuration from the
parameter values (``config.with_overrides``) and the :class:`Simulation`; parameters are
``fixed`` afterwards.  The initial accelerations are consistent with the inputs' values at
initialization.

A step from ``t`` by ``h`` (:meth:`CMSRSlaveCore._step`) checks that ``t`` is the FMU's time,
holds the inputs constant and calls ``Simulation.advance(t + h)`` (internal steps of at most
``solver.step``, the last one landing on ``t + h``).  Its outcome is a :class:`Status`:

=========================================  =======  ==================================================
Newton divergence at the smallest sub-step  discard  state restored to ``t`` (retry smaller)
a step Newton cannot take                   ok       halved up to 6 times inside the step (docs/solver.md)
NaN/inf input                               discard  no step taken, error logged naming it
a step of more than MAX_INTERNAL_STEPS      discard  no step taken, error logged
negative cable tension                      ok       clamped to 0, warning logged (once per excursion)
wrong communication point, step <= 0,       error    nothing changed, error logged
step before initialization
unexpected exception in the step (a bug)    error    state restored, traceback logged
=========================================  =======  ==================================================

Invalid parameters (or non-finite inputs) on leaving initialization mode, and a bad state given
to set-FMU-state, raise out of the FMI call (every problem logged first, the instance unchanged):
pythonfmu turns that into Fatal, the only failure status a Python slave can give there.  Setting
an output or, after initialization, a parameter is ignored with an error / warning logged.

Messages go to the FMU logger and to the Python logger ``cmsr_fmu.fmu`` (warnings and errors
then reach stderr of in-process masters).  Before re-raising, :meth:`_raise_fatal` compensates
pythonfmu's double release of the instance after a Python exception (both versions), so a
master that still frees the instance after Fatal does not corrupt the interpreter.

FMU state: named float64/int64 arrays, the variable values plus ``Simulation.get_state()``
(integrator vectors incl. the acceleration-like ``a`` and the multipliers, momentum record,
Newton-matrix point, last step info), serialized as the data-only, checksummed container of
:mod:`state_format` (never pickle: serialized states are files that may come from others).  A
state is checked in full before any of it is used (format, checksum, build, kind and size of
every array, finite values, unit quaternions) and refused otherwise, the instance unchanged.
Restore-and-continue is bitwise identical, also in another process with the same FMU.
"""

from __future__ import annotations

import atexit
import ctypes
import enum
import logging
import math
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import compiled
from .. import config as config_mod
from .. import variables as variables_mod
from ..simulation import InputError, NewtonDivergence, Simulation
from . import state_format

MODEL_FILE = "model.toml"
MAX_INTERNAL_STEPS = 10**6  # one step beyond this would run for hours: refused, not attempted
LOGGER = logging.getLogger("cmsr_fmu.fmu")
DESCRIPTION = ("Continuum-manipulator space robot: rigid base, flexible solar arrays and cable-driven "
               "continuum arms (generalized-alpha, FMI {} co-simulation)")


class Status(enum.IntEnum):
    """FMI status codes (the same numbers in FMI 2.0 and 3.0; the names give pythonfmu's log categories)."""

    ok = 0
    warning = 1
    discard = 2
    error = 3
    fatal = 4


_PY_LEVEL = {Status.ok: logging.INFO, Status.warning: logging.WARNING, Status.discard: logging.WARNING,
             Status.error: logging.ERROR, Status.fatal: logging.CRITICAL}


class ParameterError(ValueError):
    """Invalid parameter or input values at initialization (``messages`` lists each rule)."""

    def __init__(self, messages: list[str]):
        self.messages = list(messages)
        super().__init__("invalid parameters: " + "; ".join(self.messages))


_GUARDED_BINARIES: set[str] = set()


def guard_pythonfmu_teardown(resources: str | None, binaries: Sequence[str]) -> None:
    """Work around a use-after-free in pythonfmu's binary (0.7 and pythonfmu3 alike) at process exit.

    The binary keeps its interpreter state in a static ``std::shared_ptr`` and resets it once more
    from an ``__attribute__((destructor))`` function, which runs after the C++ static destructors
    have already destroyed that pointer: at exit the heap is corrupted (glibc aborts with
    "free(): corrupted unsorted chunks", seen with ``fmpy simulate``; valgrind shows the read in
    ``finalizePythonInterpreter``).  Calling the binary's own ``finalizePythonInterpreter`` from a
    Python ``atexit`` handler, while everything is still alive, drops the static reference cleanly
    and makes both later resets no-ops.  The ``RTLD_NOLOAD`` handle also pins the library so that
    it cannot be unloaded before the handler runs.  ``binaries``: the candidate wrapper paths under
    the FMU's ``binaries/`` folder.  Linux only (on Windows the same reset runs from ``DllMain``
    and was not observed to fail).
    """
    if not sys.platform.startswith("linux") or not resources:
        return
    folder = Path(resources).parent / "binaries"
    for binary in (str(folder / name) for name in binaries):
        if binary in _GUARDED_BINARIES:
            return
        try:
            finalize = ctypes.CDLL(binary, mode=os.RTLD_NOLOAD | os.RTLD_NOW).finalizePythonInterpreter
            break
        except (OSError, AttributeError):  # not loaded by this process (in-process tests) or another wrapper
            continue
    else:
        return
    finalize.restype = None
    finalize.argtypes = []
    atexit.register(finalize)
    _GUARDED_BINARIES.add(binary)


class CMSRSlaveCore:
    """The CMSR co-simulation slave without its FMI version (see the module docstring)."""

    build_id = "dev"  # set by the generated FMU script (code, model, FMI version and exporter)
    package_version = "dev"  # cmsr-fmu's version, set by the generated FMU script
    # set by each adapter:
    fmi_version = ""  # "2.0" | "3.0"
    fmi_prefix = ""  # "fmi2" | "fmi3": messages name the FMI functions of this version
    fmi_renamed: dict[str, str] = {}  # FMI 2 function names that this FMI version spells otherwise
    fmi_type_names: dict[str, str] = {}  # variables.Variable.type -> this FMI version's type name
    wrapper_binaries: tuple[str, ...] = ()  # pythonfmu's binary under binaries/ (guard_pythonfmu_teardown)
    fmi_experiment: type  # pythonfmu's DefaultExperiment

    def __init__(self, **kwargs):
        super().__init__(**kwargs)  # pythonfmu's base class
        self.modelName = "CMSR"
        # on the instance: pythonfmu3 reads only these (pythonfmu 0.7 the class's first, then these)
        self.author = "cmsr-fmu"
        self.description = DESCRIPTION.format(self.fmi_version)
        self.version = self.package_version
        # pythonfmu's C wrapper passes ``logger``; then exceptions are turned into Fatal
        self._hosted = "logger" in kwargs
        if self._hosted:
            guard_pythonfmu_teardown(self.resources, self.wrapper_binaries)
        path = kwargs.get("model_file") or Path(self.resources or ".") / MODEL_FILE
        cfg = config_mod.load(path)
        self._model_cfg = cfg
        self.default_experiment = self.fmi_experiment(start_time=0.0, stop_time=cfg.simulation.stop_time,
                                                      step_size=cfg.simulation.output_interval)
        self._table = variables_mod.table(cfg)
        self._values = np.array([math.nan if v.start is None else v.start for v in self._table])
        causality = np.array([v.causality for v in self._table])
        self._is_output = causality == "output"
        self._outputs = np.flatnonzero(self._is_output)
        self._inputs = np.flatnonzero(causality == "input")
        self._parameters = np.flatnonzero(causality == "parameter")
        self._settable = np.flatnonzero(causality != "output")  # what an FMU state records of the values
        by_source: dict[str, list[int]] = {}
        for vr, v in enumerate(self._table):
            by_source.setdefault(v.source, []).append(vr)
        self._tension_vrs = np.array(by_source.get("tensions", []), dtype=int).reshape(
            cfg.arm.count, cfg.cables_per_arm)
        self._force_vrs = np.array(by_source["base_force"])
        self._torque_vrs = np.array(by_source["base_torque"])
        self._parameter_keys = [(key, np.array(vrs), self._table[vrs[0]].index != ())
                                for key, vrs in by_source.items() if self._table[vrs[0]].causality == "parameter"]
        self._types = np.array([v.type for v in self._table])
        # value-reference lists read before, all of them valid: (kind, vrs) -> (index, reads an output);
        # a master reads the same list at every step, so it is checked once
        self._valid_reads: dict[tuple, tuple[np.ndarray, bool]] = {}
        for vr, v in enumerate(self._table):
            self.register_variable(self._fmi_variable(v, getter=lambda vr=vr: self._values[vr],
                                                      setter=lambda x, vr=vr: self.set_real([vr], [x])),
                                   nested=False)
        self._start_time = 0.0
        self._initialized = False
        self._sim: Simulation | None = None
        self._sim_parameters: tuple | None = None  # parameter values the simulation was built with
        self._sim_inputs: tuple | None = None  # and input values (initial accelerations, equilibrium)
        self._outputs_valid = False
        self._clamped: set[int] = set()
        # (simulation, its Inputs) of the last doStep that applied the input values, None after a
        # value changed: held inputs are not checked and converted again (a master sets the same
        # values at every step)
        self._applied: tuple | None = None

    def _fmi_variable(self, var: variables_mod.Variable, getter: Callable[[], float],
                      setter: Callable[[float], None]) -> Any:
        """The pythonfmu variable object of a table row (supplied by the adapter)."""
        raise NotImplementedError

    def _fmi(self, function: str) -> str:
        """This FMI version's name of an FMI 2 function: ``DoStep`` -> ``fmi2DoStep`` / ``fmi3DoStep``."""
        return self.fmi_prefix + self.fmi_renamed.get(function, function)

    # ----- logging ---------------------------------------------------------------------------
    def _report(self, message: str, status: Status = Status.ok) -> None:
        self.log(message, status)
        LOGGER.log(_PY_LEVEL[status], "%s: %s", self.instance_name, message)

    def _raise_fatal(self, exc: BaseException) -> None:
        """Raise ``exc`` out of an FMI call (pythonfmu makes it Fatal).  pythonfmu's exception
        handler releases the instance, its log queue and the class, and freeing the instance
        releases them again: take one extra reference to each first."""
        if self._hosted:
            for obj in (self, self.log_queue, type(self)):
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
        raise exc

    def _bug(self, where: str) -> str:
        text = f"{where}: unexpected error (a bug in cmsr-fmu, please report it):\n{traceback.format_exc()}"
        self._report(text, Status.error)
        return text

    # ----- configuration ---------------------------------------------------------------------
    def _parameter_values(self) -> tuple:
        return tuple(self._values[self._parameters].tolist())

    def _input_values(self) -> tuple:
        return tuple(self._values[self._inputs].tolist())

    def _input_arrays(self, values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = self._values if values is None else values
        return v[self._tension_vrs], v[self._force_vrs], v[self._torque_vrs]

    def _check_inputs(self) -> list[str]:
        """Messages for non-finite inputs; warns about (and clamps later) negative tensions."""
        values = self._values
        bad = [f"input {self._table[vr].name} = {float(values[vr])!r}: must be a finite number"
               for vr in self._inputs[~np.isfinite(values[self._inputs])].tolist()]
        tensions = self._tension_vrs.ravel()
        if self._clamped or (values[tensions] < 0).any():
            for vr in tensions.tolist():
                x = float(values[vr])
                if x < 0 and vr not in self._clamped:
                    self._clamped.add(vr)
                    self._report(f"input {self._table[vr].name} = {x!r} N < 0: a cable cannot push, clamped to "
                                 "0 N (warned once until it is >= 0 again)", Status.warning)
                elif x >= 0:
                    self._clamped.discard(vr)
        return bad

    def _inputs_for_simulation(self, values: np.ndarray | None = None) -> dict[str, Any]:
        tensions, force, torque = self._input_arrays(values)
        return {"tensions": np.maximum(tensions, 0.0), "base_force": force, "base_torque": torque}

    def _config(self, values: np.ndarray) -> config_mod.ModelConfig:
        """The model file's configuration with these parameter and input values."""
        overrides: dict[str, Any] = {}
        for key, vrs, is_vector in self._parameter_keys:
            chosen = values[vrs].tolist()
            overrides[key] = chosen if is_vector else chosen[0]
        inputs = self._inputs_for_simulation(values)
        overrides["inputs.tensions"] = inputs["tensions"].tolist()
        overrides["inputs.base_force"] = inputs["base_force"].tolist()
        overrides["inputs.base_torque"] = inputs["base_torque"].tolist()
        return config_mod.with_overrides(self._model_cfg, overrides)

    def _fmu_names(self, message: str) -> str:
        """Append the FMU names of a 3-vector key that a config message starts with."""
        for key, _, is_vector in self._parameter_keys:
            if is_vector and message.startswith(key + " ="):
                return f"{message} [FMU parameters {key}.x, {key}.y, {key}.z]"
        return message

    def _new_simulation(self, values: np.ndarray) -> Simulation:
        """A simulation for these parameter and input values (raises ParameterError naming every
        violated rule); nothing of the instance changes."""
        bad = [f"input {self._table[vr].name} = {float(values[vr])!r}: must be a finite number"
               for vr in self._inputs[~np.isfinite(values[self._inputs])].tolist()]
        if bad:
            raise ParameterError(bad)
        try:
            cfg = self._config(values)
        except config_mod.ConfigError as exc:
            raise ParameterError([self._fmu_names(m) for m in exc.messages]) from None
        return Simulation(cfg, t0=self._start_time)

    def _build(self) -> Simulation:
        """Build the simulation for the current values (raises ParameterError naming every violated rule)."""
        messages = self._check_inputs()
        if messages:
            raise ParameterError(messages)
        sim = self._new_simulation(self._values)
        if self._sim is None:  # the first model of this instance: say which kernels run it
            self._report(compiled.status())
        self._sim, self._sim_parameters, self._sim_inputs = sim, self._parameter_values(), self._input_values()
        self._outputs_valid = False
        return sim

    # ----- FMI: initialization -----------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None):
        start = float(start_time)
        if not math.isfinite(start) or abs(start) > 1e15:
            exc = ParameterError([f"{self._fmi('SetupExperiment')}: startTime = {start!r} must be a finite time "
                                  "within +-1e15 s (beyond it a time step rounds away: t + h == t)"])
            self._report(exc.messages[0], Status.error)
            self._raise_fatal(exc)
        self._start_time = start

    def enter_initialization_mode(self):
        if self._initialized:
            self._report(f"{self._fmi('EnterInitializationMode')} after initialization is ignored: the simulation "
                         f"continues (use {self._fmi('Reset')} to start over)", Status.warning)

    def exit_initialization_mode(self):
        where = self._fmi("ExitInitializationMode")
        if self._initialized:
            self._report(f"{where}: already initialized, ignored", Status.warning)
            return
        try:
            self._build()
        except ParameterError as exc:
            for message in exc.messages:
                self._report(f"{where}: {message}", Status.error)
            self._raise_fatal(exc)
        except Exception as exc:
            self._bug(where)
            self._raise_fatal(exc)
        self._initialized = True

    def terminate(self):
        pass

    # ----- FMI: values ---------------------------------------------------------------------------
    def _get(self, vrs: list[int], kind: str) -> np.ndarray:
        """Values of ``vrs`` read as ``kind`` ("Real" or "Integer"); a reference that is unknown or
        of the other type is reported as an error and reads as NaN (Real) or 0 (Integer)."""
        key = (kind, tuple(vrs))
        if (checked := self._valid_reads.get(key)) is not None:
            index, reads_output = checked
            if reads_output and not self._outputs_valid:
                self._refresh_outputs()
            return self._values[index]
        index = np.asarray(vrs, dtype=int)
        known = (index >= 0) & (index < len(self._table))
        wrong = known.copy()
        wrong[known] = self._types[index[known]] != kind
        where = self._fmi("Get" + self.fmi_type_names[kind])
        for vr, ok in zip(index[~known | wrong].tolist(), known[~known | wrong].tolist(), strict=True):
            reason = (f"variable {self._table[vr].name} is {self.fmi_type_names[self._table[vr].type]}" if ok else
                      f"unknown value reference {vr} (this FMU has 0..{len(self._table) - 1})")
            self._report(f"{where}: {reason}; {'NaN' if kind == 'Real' else '0'} returned", Status.error)
        good = index[known & ~wrong]
        if good.size == index.size and len(self._valid_reads) < 64:
            self._valid_reads[key] = (good, bool(self._is_output[good].any()))
        if not self._outputs_valid and self._is_output[good].any():
            self._refresh_outputs()
        values = np.full(len(index), math.nan if kind == "Real" else 0.0)
        values[known & ~wrong] = self._values[good]
        return values

    def get_real(self, vrs: list[int]) -> list[float]:
        try:
            return self._get(vrs, "Real").tolist()
        except Exception:
            self._bug(f"{self._fmi('Get' + self.fmi_type_names['Real'])}({list(vrs)})")
            return [math.nan] * len(vrs)

    def get_integer(self, vrs: list[int]) -> list[int]:
        try:
            return [int(x) for x in self._get(vrs, "Integer")]
        except Exception:
            self._bug(f"{self._fmi('Get' + self.fmi_type_names['Integer'])}({list(vrs)})")
            return [0] * len(vrs)

    def _refresh_outputs(self) -> None:
        sim = self._sim
        if sim is None or (not self._initialized and (self._sim_parameters, self._sim_inputs)
                           != (self._parameter_values(), self._input_values())):
            try:  # outputs asked for in initialization mode: a provisional build
                sim = self._build()
            except ParameterError as exc:
                self._report("outputs are not available yet: " + "; ".join(exc.messages), Status.warning)
                self._values[self._outputs] = math.nan
                return
        self._values[self._outputs] = sim.output_vector()
        self._outputs_valid = True

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        where = self._fmi("Set" + self.fmi_type_names["Real"])
        try:
            for vr, x in zip(vrs, values, strict=True):
                if not 0 <= vr < len(self._table):
                    self._report(f"{where}: unknown value reference {vr} (this FMU has 0..{len(self._table) - 1}), "
                                 "ignored", Status.error)
                    continue
                var = self._table[vr]
                if var.causality == "input":
                    if not x == self._values[vr]:  # a new value (NaN never equals): checked at the next step
                        self._applied = None
                    self._values[vr] = x
                    if not self._initialized:  # initial outputs may depend on them (initial_equilibrium)
                        self._outputs_valid = False
                elif var.causality == "parameter":
                    if self._initialized:
                        if x != self._values[vr]:
                            self._report(f"{where}: {var.name} is a fixed parameter, the change to {x!r} after "
                                         "initialization is ignored (reset the FMU to change it)", Status.warning)
                    else:
                        self._values[vr] = x
                        self._outputs_valid = False
                else:
                    self._report(f"{where}: {var.name} is an output and cannot be set", Status.error)
        except Exception:
            self._bug(f"{where}({list(vrs)})")

    # ----- FMI: stepping -------------------------------------------------------------------------
    def _step(self, current_time: float, step_size: float) -> Status:
        """One communication step from ``current_time`` (see the module docstring for the outcomes)."""
        where = self._fmi("DoStep")
        sim = self._sim
        try:
            if not self._initialized or sim is None:
                self._report(f"{where} called before {self._fmi('ExitInitializationMode')}", Status.error)
                return Status.error
            t, h = float(current_time), float(step_size)
            if not (math.isfinite(h) and h > 0.0):
                self._report(f"{where}: communication step {h!r} must be finite and > 0", Status.error)
                return Status.error
            internal = h / sim.cfg.solver.step
            if internal > MAX_INTERNAL_STEPS:
                self._report(f"{where}: communication step {h!r} would take {internal:.3g} internal steps of "
                             f"solver.step = {sim.cfg.solver.step!r} s (more than {MAX_INTERNAL_STEPS:.0e}); use "
                             "shorter communication steps", Status.error)
                return Status.discard
            if not math.isclose(t, sim.time, rel_tol=1e-9, abs_tol=1e-12):
                self._report(f"{where}: communication point t = {t!r} but the FMU is at t = {sim.time!r} "
                             f"(use {self._fmi('SetFMUstate')} to go back in time)", Status.error)
                return Status.error
            if self._applied is None or self._applied[0] is not sim or self._applied[1] is not sim.inputs:
                messages = self._check_inputs()
                if messages:
                    self._report(f"{where} at t = {t!r}: " + "; ".join(messages) + " (no step taken)", Status.error)
                    return Status.discard
                try:
                    sim.set_inputs(**self._inputs_for_simulation())
                except InputError as exc:
                    self._report(f"{where} at t = {t!r}: {exc} (no step taken)", Status.error)
                    return Status.discard
                self._applied = (sim, sim.inputs)
            self._outputs_valid = False
            try:
                sim.advance(t + h)  # on any failure it is back at t
            except NewtonDivergence as exc:
                self._report(f"{where} from t = {t!r} by {h!r}: {exc}; state restored to t = {t!r}, retry with "
                             "a smaller communication step (or smaller solver.step)", Status.discard)
                return Status.discard
            return Status.ok
        except Exception:
            self._bug(f"{where}({current_time!r}, {step_size!r})")
            if sim is not None:
                self._report(f"the FMU is at t = {sim.time!r}, as before the step", Status.error)
            return Status.error

    # ----- FMI: state --------------------------------------------------------------------------
    # An FMU state is a dict of named float64 / int64 arrays: the slave's own ("values" of the
    # inputs and parameters, "start_time", "flags", "parameters", "clamped") and the simulation's
    # (Simulation.get_state, prefixed "sim.").  Serialized, it is the data-only container of
    # state_format (never pickle); a state that comes back is checked in full before any of it
    # is used.
    def _state_layout(self) -> dict[str, tuple[str, tuple[int, ...]]]:
        return {"values": ("f8", (len(self._settable),)), "start_time": ("f8", (1,)),
                "flags": ("i8", (2,)),  # [initialized, has a simulation]
                "parameters": ("f8", (len(self._parameters),)),  # the values the simulation was built with
                "clamped": ("i8", (self._tension_vrs.size,))}  # tensions warned about and clamped to 0

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            blocks = {"values": self._values[self._settable], "start_time": np.array([self._start_time]),
                      "flags": np.array([self._initialized, self._sim is not None], dtype=np.int64),
                      "parameters": np.array(self._sim_parameters if self._sim is not None
                                             else self._parameter_values(), dtype=float),
                      "clamped": np.isin(self._tension_vrs.ravel(), list(self._clamped)).astype(np.int64)}
            if self._sim is not None:
                blocks.update({f"sim.{name}": value for name, value in self._sim.get_state().items()})
            return {"build": self.build_id, "blocks": blocks}
        except Exception as exc:
            self._bug(self._fmi("GetFMUstate"))
            self._raise_fatal(exc)

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        where = self._fmi("SetFMUstate")
        try:
            problem, sim = self._restorable(state)
        except Exception as exc:
            self._bug(where)
            self._raise_fatal(exc)
        if problem:
            self._report(f"{where}: refused, the instance is unchanged: {problem}", Status.error)
            self._raise_fatal(ValueError(problem))
        try:
            blocks = state["blocks"]
            self._values[self._settable] = blocks["values"]  # outputs: recomputed when asked for
            self._applied = None  # the restored inputs are checked and applied at the next step
            self._start_time = float(blocks["start_time"][0])
            self._clamped = set(self._tension_vrs.ravel()[blocks["clamped"] == 1].tolist())
            self._initialized = bool(blocks["flags"][0])
            if sim is None:
                self._sim, self._sim_parameters, self._sim_inputs = None, None, None
            else:
                sim.set_state({name[4:]: value for name, value in blocks.items() if name.startswith("sim.")})
                self._sim, self._sim_parameters = sim, tuple(blocks["parameters"].tolist())
                self._sim_inputs = self._input_values()
            self._outputs_valid = False
        except Exception as exc:
            self._bug(where)
            self._raise_fatal(exc)

    def _restorable(self, state: Any) -> tuple[str | None, Simulation | None]:
        """``(problem, simulation to restore into)``: the whole state is checked (format, build,
        every array's kind, size and values) before the instance is touched."""
        if isinstance(state, dict) and "refused" in state:
            return f"the serialized state cannot be read: {state['refused']}", None
        if not isinstance(state, dict) or "blocks" not in state:
            return f"not a CMSR FMU state ({type(state).__name__})", None
        if state.get("build") != self.build_id:
            return (f"the state comes from another CMSR.fmu build ({state.get('build')}, this is {self.build_id}); "
                    "states can only be restored into the FMU that produced them"), None
        blocks = state["blocks"]
        own = {name: value for name, value in blocks.items() if not name.startswith("sim.")}
        problems = []
        for name, (dtype, shape) in self._state_layout().items():
            value = own.get(name)
            if value is None:
                problems.append(f"{name}: missing")
            elif value.dtype != np.dtype(dtype) or value.shape != shape:
                problems.append(f"{name}: {value.dtype}{list(value.shape)}, this FMU needs "
                                f"{np.dtype(dtype).name}{list(shape)}")
        problems += [f"{name}: not part of a CMSR FMU state" for name in own if name not in self._state_layout()]
        if problems:
            return "; ".join(problems), None
        flags = blocks["flags"]
        if not np.all((flags == 0) | (flags == 1)) or not np.all((blocks["clamped"] == 0) | (blocks["clamped"] == 1)):
            return "flags and clamped marks must be 0 or 1", None
        if not (math.isfinite(blocks["start_time"][0]) and np.all(np.isfinite(blocks["parameters"]))):
            return "the start time and the parameter values must be finite", None
        bad = np.flatnonzero(~np.isfinite(blocks["values"]))
        if bad.size:
            return (f"{self._table[int(self._settable[bad[0]])].name} = {blocks['values'][bad[0]]!r}: must be "
                    "finite"), None
        if not flags[1]:
            has_sim_blocks = any(name.startswith("sim.") for name in blocks)
            return ("a state without a simulation carries simulation arrays" if has_sim_blocks else None), None
        parameters = tuple(blocks["parameters"].tolist())
        if self._sim is not None and self._sim_parameters == parameters:
            sim = self._sim
        else:  # a simulation for the state's parameter values, built aside
            values = self._values.copy()
            values[self._settable] = blocks["values"]
            values[self._parameters] = blocks["parameters"]
            try:
                sim = self._new_simulation(values)
            except ParameterError as exc:
                return "its parameter values are not valid: " + "; ".join(exc.messages), None
        problems = sim.state_problems({name[4:]: value for name, value in blocks.items() if name.startswith("sim.")})
        return ("; ".join(problems) if problems else None), sim

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return state_format.pack(state["build"], state["blocks"])

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict[str, Any]:
        # Never raise here (no instance to compensate pythonfmu's release): set-FMU-state reports it.
        try:
            build, blocks = state_format.unpack(data)
        except state_format.StateFormatError as exc:
            return {"refused": str(exc)}
        except Exception as exc:  # a bug in the reader: still refuse, never crash the host
            return {"refused": f"unreadable ({type(exc).__name__}: {exc})"}
        return {"build": build, "blocks": blocks}
