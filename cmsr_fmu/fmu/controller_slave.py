"""The arm controller as an FMI 2.0 co-simulation slave (pythonfmu 0.7): a thin adapter of
:class:`cmsr_fmu.control.controller.TipController` (docs/control.md, "The controller FMU").

Its design (``resources/design.json``: the gains, the observer and the operating point of
``cmsr build-controller``) is read when the instance is made.  Variables, named so that any
master connects them to CMSR.fmu by name:

- inputs: every CMSR.fmu output the controller reads (``base.position.x`` ...,
  ``arm[i].cable[j].length``, ``array[k].edge.middle`` ...: ``ControllerDesign.layout.outputs``),
  start values the outputs at the operating point; and the targets ``arm[i].tip.target.x|y|z``
  (base frame, m), start values the design's, so that a master can command a trajectory;
- outputs: every CMSR.fmu tension input ``arm[i].cable[j].tension`` (N), the command over the
  next communication step: no output depends directly on an input (the command of a step is
  made from the inputs at the start of the step before, as in a Jacobi master), and before the
  first step they are the operating point's tensions;
- parameters: ``max_tension`` (N, the saturation, at most the design's) and, read-only,
  ``step`` (s, the sample time designed for), the operating point ``operating_point.arm[i].cable[j]``
  (N) and ``design.digest`` (the model the design is for).

A communication step other than the design's sample time, a non-finite input or a target far
from the operating point are logged with the variable's name (the first two fail the step).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String
from pythonfmu.enums import Fmi2Status

from ..control.controller import ControllerInputError, TipController
from ..control.law import ControllerDesign
from ..variables import Variable
from . import model_description
from .pythonfmu_support import hold_namespace

__all__ = ["ArmControllerSlave", "DESIGN_FILE", "hold_namespace", "variable_table"]

DESIGN_FILE = "design.json"
MODEL_IDENTIFIER = "ArmController"


def _unit(name: str) -> str:
    if name.startswith("base.quaternion"):
        return "1"
    if name.startswith("base.angular_velocity"):
        return "rad/s"
    return "m/s" if ".velocity." in name else "m"


def variable_table(design: ControllerDesign) -> list[Variable]:
    """The controller's variables in value-reference order (the Real ones; ``design.digest``, a
    String, follows them)."""
    table = [Variable(name, "input", "continuous", _unit(name), float(value),
                      f"CMSR.fmu output {name} (connect by name)", "measurement", (k,))
             for k, (name, value) in enumerate(zip(design.layout.outputs(), design.y0, strict=True))]
    table += [Variable(name, "input", "continuous", "m", float(value), f"commanded tip position {name[-1]}, "
                       "base frame (default: the design's target)", "target", (k,))
              for k, (name, value) in enumerate(zip(design.input_names[len(design.y0):], design.targets.ravel(),
                                                    strict=True))]
    table += [Variable(name, "output", "continuous", "N", None, f"command for CMSR.fmu input {name}", "command", (k,))
              for k, name in enumerate(design.output_names)]
    table.append(Variable("max_tension", "parameter", "fixed", "N", design.max_tension,
                          "largest tension commanded (saturation); at most the design's", "max_tension",
                          min=0.0, max=design.max_tension))
    return table


class ArmControllerSlave(Fmi2Slave):
    """The controller FMU's slave; its entry script subclasses it as ``ArmController``."""

    author = "cmsr-fmu"
    description = "Arm controller of CMSR.fmu: LQG with integral action about an inverse-statics operating point"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.design = ControllerDesign.load(Path(self.resources) / DESIGN_FILE)
        self.controller = TipController(self.design, warn=lambda message: self.log(message, Fmi2Status.warning))
        self._table = variable_table(self.design)
        self._measured = np.array(self.design.y0, dtype=float)
        self._targets = self.design.targets.ravel().copy()
        self._max_tension = float(self.design.max_tension)
        for var in self._table:
            getter, setter = self._accessors(var)
            self.register_variable(Real(var.name, causality=getattr(Fmi2Causality, var.causality),
                                        variability=getattr(Fmi2Variability, var.variability),
                                        start=var.start, description=var.description, getter=getter, setter=setter),
                                   nested=False)
        self.register_variable(String("design.digest", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, start=self.design.digest,
                                      description=f"digest of the {self.design.model} model parameters designed for",
                                      getter=lambda: self.design.digest, setter=lambda _: None), nested=False)

    def _accessors(self, var: Variable):
        k = var.index[0] if var.index else 0
        if var.source == "measurement":
            return (lambda: float(self._measured[k])), (lambda v: self._measured.__setitem__(k, v))
        if var.source == "target":
            return (lambda: float(self._targets[k])), (lambda v: self._targets.__setitem__(k, v))
        if var.source == "command":
            return (lambda: float(self.controller.command[k])), None
        return (lambda: self._max_tension), (lambda v: setattr(self, "_max_tension", float(v)))

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        scalars = root.find("ModelVariables").findall("ScalarVariable")
        strings = [node for node in scalars if node.find("String") is not None]
        for node in strings:  # annotate the Real ones; the String keeps pythonfmu's form
            root.find("ModelVariables").remove(node)
        model_description.decorate(root, self._table)
        for node in strings:
            root.find("ModelVariables").append(node)
        return root

    def exit_initialization_mode(self):
        if not (math.isfinite(self._max_tension) and 0.0 < self._max_tension <= self.design.max_tension):
            self.log(f"max_tension = {self._max_tension!r}: must be in (0, {self.design.max_tension}] N (the design's "
                     "saturation); kept at the design's", Fmi2Status.error)
            self._max_tension = float(self.design.max_tension)
        self.controller.max_tension = self._max_tension  # before the reset, which clips the first command
        self.controller.reset()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not math.isclose(step_size, self.design.step, rel_tol=1e-9, abs_tol=0.0):
            self.log(f"communication step {step_size!r} s at t = {current_time!r}: the controller is designed for "
                     f"{self.design.step!r} s (its gains and observer are for that sample time); step refused",
                     Fmi2Status.error)
            return False
        try:
            self.controller.update(self._measured, self._targets)
        except ControllerInputError as exc:
            self.log(f"t = {current_time!r}: {exc}; step refused", Fmi2Status.error)
            return False
        return True
