"""Controllers designed from the linear plant (model.md §12): the measurement set, the LQG design
with integral action about an inverse-statics operating point, and its runtime."""

from .controller import ControllerInputError, TipController
from .design import ControllerDesign, DesignError, DesignSettings, design_controller

__all__ = ["ControllerDesign", "ControllerInputError", "DesignError", "DesignSettings", "TipController",
           "design_controller"]
