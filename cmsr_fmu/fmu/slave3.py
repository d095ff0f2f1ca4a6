"""FMI 3.0 co-simulation slave (pythonfmu3): the FMI 3 adapter of :class:`CMSRSlaveCore`.

Same variables, value references and semantics as the FMI 2.0 slave (``slave_core.py``), with
FMI 3's types (``Float64``, ``Int32`` for the count ``solver.iterations``) and statuses.  What
FMI 3 and pythonfmu3 change:

- a step returns its status: Discard for a step that can be retried (Newton divergence, a
  non-finite input, a step too long), **fmi3Error** for a call the FMU cannot accept (wrong
  communication point, step <= 0, before initialization) and after a bug (state restored);
- FMI 3 requires an independent variable: ``time`` [s], value reference = the table's length
  (after every table variable), read-only;
- pythonfmu3 0.3 does not pass ``fmi3EnterInitializationMode``'s ``startTime`` to Python.  FMI 3
  requires the first ``fmi3DoStep`` to start at ``startTime``, so its communication point is
  taken as the start time (the dynamics do not depend on absolute time);
- pythonfmu3 imports the entry script as a module (no namespace to hold, unlike pythonfmu 0.7).
"""

from __future__ import annotations

import math

import numpy as np
from pythonfmu3 import (
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Slave,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
)

from ..variables import Variable
from . import model_description
from .slave_core import CMSRSlaveCore, Status

TIME = Variable("time", "independent", "continuous", "s", None,
                "simulation time: the start time, then the end of the last successful step", "time")
_FMI_TYPES = {"Real": Float64, "Integer": Int32}  # variables.Variable.type -> pythonfmu3 variable


class CMSRSlave3(CMSRSlaveCore, Fmi3Slave):
    """The CMSR FMI 3.0 co-simulation slave; the FMU's script subclasses it as ``CMSR``."""

    fmi_version = "3.0"
    fmi_prefix = "fmi3"
    fmi_renamed = {"GetFMUstate": "GetFMUState", "SetFMUstate": "SetFMUState"}
    fmi_type_names = model_description.FMI3_TYPES
    # behind the native-host loader (build.attach_native_loader) pythonfmu3's wrapper is CMSR.pythonfmu.so
    wrapper_binaries = ("x86_64-linux/CMSR.pythonfmu.so", "x86_64-linux/CMSR.so")
    fmi_experiment = DefaultExperiment

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._time_vr = len(self._table)
        self.register_variable(Float64(TIME.name, description=TIME.description, causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous, getter=self._time), nested=False)
        self._start_time_open = False  # initialized, not stepped yet: the first step fixes the start time

    def _fmi_variable(self, var, getter, setter):
        return _FMI_TYPES[var.type](
            var.name, start=var.start, description=var.description, causality=getattr(Fmi3Causality, var.causality),
            variability=getattr(Fmi3Variability, var.variability),
            initial=None if var.initial is None else getattr(Fmi3Initial, var.initial), getter=getter, setter=setter)

    def to_xml(self, model_options: dict[str, str] | None = None):
        return model_description.decorate_fmi3(super().to_xml(model_options or {}), [*self._table, TIME],
                                               self._model_cfg.simulation.initial_equilibrium)

    # ----- values ----------------------------------------------------------------------------------
    def _time(self) -> float:
        return self._start_time if self._sim is None else self._sim.time

    def get_float64(self, vrs: list[int]) -> list[float]:
        others = iter(self.get_real([vr for vr in vrs if vr != self._time_vr]))
        return [self._time() if vr == self._time_vr else next(others) for vr in vrs]

    def set_float64(self, vrs: list[int], values: list[float]) -> None:
        if self._time_vr in vrs:
            self._report("fmi3SetFloat64: time is the independent variable and cannot be set, ignored", Status.error)
        kept = [(vr, x) for vr, x in zip(vrs, values, strict=True) if vr != self._time_vr]
        self.set_real([vr for vr, _ in kept], [x for _, x in kept])

    def get_int32(self, vrs: list[int]) -> list[int]:
        return self.get_integer(vrs)

    # ----- initialization, stepping, state -------------------------------------------------------
    def exit_initialization_mode(self):
        first = not self._initialized
        super().exit_initialization_mode()
        if first:
            self._start_time_open = True

    def _start_at(self, t: float) -> None:
        """Move the initial state to time ``t`` (the first step's communication point)."""
        sim = self._sim
        if sim is None or not math.isfinite(t) or t == sim.time:
            return
        record = sim.get_state()
        record["t"] = np.array([float(t)])
        sim.set_state(record)
        self._start_time = float(t)

    def do_step(self, current_time: float, step_size: float) -> Fmi3StepResult:
        if self._start_time_open:
            self._start_time_open = False
            self._start_at(current_time)
        return Fmi3StepResult(status=Fmi3Status(self._step(current_time, step_size)))

    def _set_fmu_state(self, state) -> None:
        super()._set_fmu_state(state)
        self._start_time_open = False  # the state brings its own time
