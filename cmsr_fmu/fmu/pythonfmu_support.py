"""What every pythonfmu 0.7 FMU entry script of the project needs (CMSR.fmu and the arm controller)."""

from __future__ import annotations

import ctypes

__all__ = ["hold_namespace"]


def hold_namespace(namespace: dict) -> None:
    """Keep the FMU entry script's namespace alive; called at the script's top level.

    pythonfmu 0.7's C wrapper executes the script once more on every ``fmi2Instantiate`` (to
    find the slave class) and then releases a *borrowed* reference to the module's namespace,
    so after the first instance the namespace is freed and the next ``fmi2Instantiate`` fails or
    crashes.  Taking one reference per execution of the script balances that release.
    """
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(namespace))
