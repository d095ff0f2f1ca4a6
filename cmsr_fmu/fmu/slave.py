"""FMI 2.0 co-simulation slave (pythonfmu 0.7): the FMI 2 adapter of :class:`CMSRSlaveCore`.

The semantics (variables, initialization, stepping, FMU state, logging) are the core's
(``slave_core.py``); this module gives them FMI 2's types (``Real``, ``Integer``) and statuses.
pythonfmu 0.7 turns every Python exception into fmi2Fatal and ``do_step`` returning False into
fmi2Discard; fmi2Error cannot be returned from Python, so every failed step (the core's
``discard`` and ``error`` outcomes alike) is an fmi2Discard with the reason logged.
"""

from __future__ import annotations

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real

from . import model_description
from .pythonfmu_support import hold_namespace
from .slave_core import CMSRSlaveCore, ParameterError, Status

__all__ = ["CMSRSlave", "ParameterError", "hold_namespace"]

_FMI_TYPES = {"Real": Real, "Integer": Integer}  # variables.Variable.type -> pythonfmu variable


class CMSRSlave(CMSRSlaveCore, Fmi2Slave):
    """The CMSR FMI 2.0 co-simulation slave; the FMU's script subclasses it as ``CMSR``."""

    fmi_version = "2.0"
    fmi_prefix = "fmi2"
    fmi_type_names = {"Real": "Real", "Integer": "Integer"}
    # behind the native-host loader (build.attach_native_loader) pythonfmu's wrapper is CMSR.pythonfmu.so
    wrapper_binaries = ("linux64/CMSR.pythonfmu.so", "linux64/CMSR.so")
    fmi_experiment = DefaultExperiment

    def _fmi_variable(self, var, getter, setter):
        return _FMI_TYPES[var.type](
            var.name, start=var.start, description=var.description, causality=getattr(Fmi2Causality, var.causality),
            variability=getattr(Fmi2Variability, var.variability),
            initial=None if var.initial is None else getattr(Fmi2Initial, var.initial), getter=getter, setter=setter)

    def to_xml(self, model_options: dict[str, str] | None = None):
        return model_description.decorate(super().to_xml(model_options or {}), self._table,
                                          self._model_cfg.simulation.initial_equilibrium)

    def do_step(self, current_time: float, step_size: float) -> bool:
        return self._step(current_time, step_size) is Status.ok
