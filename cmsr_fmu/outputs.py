"""The outputs of a model: one table of names, units, descriptions and how each value is
computed.  The simulation (``Simulation.output_vector``), the FMU's variables
(``variables.output_variables``, documented in docs/variables.md) and the state-space model
(``analysis.statespace``) all read it.  Indices in names are 1-based (``arm[1]``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .config import ModelConfig

XYZ = ("x", "y", "z")
QUAT = ("a0", "a1", "a2", "a3")
ENERGIES = (("base", "kinetic energy of the rigid base"),
            ("arrays.kinetic", "kinetic energy of the solar arrays"),
            ("arrays.elastic", "elastic (strain) energy of the solar arrays"),
            ("arms.kinetic", "kinetic energy of the arms (backbones, disks, connectors)"),
            ("arms.strain", "strain energy of the backbones"),
            ("total", "total mechanical energy (cable work and damping change it)"))


@dataclass(frozen=True)
class Output:
    name: str
    unit: str
    description: str
    integer: bool = False  # a count (an FMI Integer)


@dataclass(frozen=True)
class OutputGroup:
    """Outputs computed together: ``value(system, q, v, step_info)`` returns all of them, in order.
    A group of coordinates or velocities says which: ``picks = ("q" or "v", dofs(system))``, and
    :class:`OutputPlan` gathers all of those at once.  A ``diagnostic`` group is also part of the
    system's ``diagnostics(q, v)``, which gives all such groups in one compiled call, in output order."""

    outputs: tuple[Output, ...]
    value: Callable
    picks: tuple[str, Callable] | None = None
    diagnostic: bool = False


def _vector(prefix: str, components, unit: str, text: str, value: Callable, diagnostic: bool = False) -> OutputGroup:
    """A vector output ``prefix.<component>``; ``text`` may use ``{c}`` for the component."""
    return OutputGroup(tuple(Output(f"{prefix}.{c}", unit, text.format(c=c)) for c in components), value,
                       diagnostic=diagnostic)


def _picked(prefix: str, components, unit: str, text: str, vector: str, dofs: Callable) -> OutputGroup:
    """A vector output that is the coordinates (``vector`` "q") or velocities ("v") ``dofs(system)``."""
    def value(s, q, v, info):
        return (q if vector == "q" else v)[dofs(s)]
    return OutputGroup(_vector(prefix, components, unit, text, value).outputs, value, (vector, dofs))


def _arm_groups(i: int) -> list[OutputGroup]:
    a = i + 1
    return [
        _picked(f"arm[{a}].tip.position", XYZ, "m",
                f"position of the tip of arm {a} (end connector), inertial frame, {{c}}",
                "q", lambda s: s.tip_dofs(i)[:3]),
        _picked(f"arm[{a}].tip.velocity", XYZ, "m/s", f"velocity of the tip of arm {a}, inertial frame, {{c}}",
                "v", lambda s: s.tip_dofs(i)[:3]),
        _picked(f"arm[{a}].tip.quaternion", QUAT, "1",
                f"attitude of the tip frame of arm {a} (first axis = backbone tangent), unit quaternion, "
                "inertial, {c}", "q", lambda s: s.tip_dofs(i)[3:7]),
    ]


def output_groups(cfg: ModelConfig) -> list[OutputGroup]:
    """The output groups of a model, in output order."""
    groups = [
        _picked("base.position", XYZ, "m", "position of the base centroid, inertial frame, {c}",
                "q", lambda s: np.arange(3)),
        _picked("base.velocity", XYZ, "m/s", "velocity of the base centroid, inertial frame, {c}",
                "v", lambda s: np.arange(3)),
        _picked("base.quaternion", QUAT, "1",
                "attitude of the base, unit quaternion (scalar first, rotates body to inertial), {c}",
                "q", lambda s: np.arange(3, 7)),
        _vector("base.angular_velocity", XYZ, "rad/s", "angular velocity of the base, body frame, {c}",
                lambda s, q, v, info: s.body_angular_velocity(q, v), diagnostic=True),
    ]
    for i in range(cfg.arm.count):
        groups += _arm_groups(i)
    if cfg.array.count:
        edge = []
        for k in range(1, cfg.array.count + 1):
            edge += [Output(f"array[{k}].edge.middle", "m",
                            f"transverse deflection of solar array {k} at the middle of its free edge")]
            edge += [Output(f"array[{k}].edge.corner{n}", "m",
                            f"transverse deflection of solar array {k} at free-edge corner {n}") for n in (1, 2)]
        groups.append(OutputGroup(tuple(edge), lambda s, q, v, info: s.edge_deflections(q).ravel(), diagnostic=True))
    groups.append(OutputGroup(tuple(Output(f"energy.{key}", "J", text) for key, text in ENERGIES),
                              lambda s, q, v, info: _energies(s.energies(q, v)), diagnostic=True))
    momentum = [Output(f"momentum.linear.{c}", "N.s", f"total linear momentum, inertial frame, {c}") for c in XYZ]
    momentum += [Output(f"momentum.angular.{c}", "N.m.s",
                        f"total angular momentum about the inertial origin, inertial frame, {c}") for c in XYZ]
    groups.append(OutputGroup(tuple(momentum), lambda s, q, v, info: s.momentum_vector(q, v), diagnostic=True))
    if cfg.arm.count and cfg.cables_per_arm:
        cables = tuple(Output(f"arm[{i}].cable[{j}].length", "m", f"path length of cable {j} of arm {i} through its "
                              "routing holes (the controller's sensor)")
                       for i in range(1, cfg.arm.count + 1) for j in range(1, cfg.cables_per_arm + 1))
        groups.append(OutputGroup(cables, lambda s, q, v, info: s.cable_lengths(q).ravel(), diagnostic=True))
    groups.append(OutputGroup((
        Output("solver.iterations", "1", "Newton iterations of the last internal step", integer=True),
        Output("solver.constraint_residual", "1",
               "largest constraint violation after the last internal step (m for joints, 1 for normalizations)")),
        lambda s, q, v, info: (info.iterations, info.constraint_residual)))
    return groups


def _energies(e: dict[str, float]) -> list[float]:
    return [e[key] for key, _ in ENERGIES]


def output_table(cfg: ModelConfig) -> list[Output]:
    """Every output of a model, in order."""
    return [o for g in output_groups(cfg) for o in g.outputs]


def output_names(cfg: ModelConfig) -> list[str]:
    """Names of all outputs, in order, as the FMU and the CSV files use them."""
    return [o.name for o in output_table(cfg)]


def output_values(groups: list[OutputGroup], system, q: np.ndarray, v: np.ndarray, info) -> np.ndarray:
    """All outputs of ``groups`` at ``(q, v)`` with the last step's ``info`` (``StepInfo``)."""
    return np.concatenate([np.asarray(g.value(system, q, v, info), dtype=float).ravel() for g in groups])


class OutputPlan:
    """:func:`output_values` of one system, for evaluating them often (a simulation's outputs):
    the groups that pick coordinates or velocities are gathered in one indexing each, the
    diagnostic groups come from one call of the system's ``diagnostics`` (compiled; when it gives
    None, from their own values), the others write their slice of a preallocated vector."""

    def __init__(self, groups: list[OutputGroup], system):
        self.system, self.size = system, sum(len(g.outputs) for g in groups)
        picked: dict[str, tuple[list, list]] = {"q": ([], []), "v": ([], [])}
        self.computed, self.diagnostic = [], []  # (slice, value) of the other groups, of the diagnostic ones
        diagnostic_slots = []
        start = 0
        for g in groups:
            stop = start + len(g.outputs)
            if g.picks is not None:
                slots, dofs = picked[g.picks[0]]
                slots.extend(range(start, stop))
                dofs.extend(np.asarray(g.picks[1](system)).tolist())
            elif g.diagnostic:
                self.diagnostic.append((slice(start, stop), g.value))
                diagnostic_slots.extend(range(start, stop))
            else:
                self.computed.append((slice(start, stop), g.value))
            start = stop
        self.q_slots, self.q_dofs, self.v_slots, self.v_dofs, self.diagnostic_slots = (
            np.array(x, dtype=np.intp) for x in (*picked["q"], *picked["v"], diagnostic_slots))

    def values(self, q: np.ndarray, v: np.ndarray, info) -> np.ndarray:
        out = np.empty(self.size)
        out[self.q_slots] = q[self.q_dofs]
        out[self.v_slots] = v[self.v_dofs]
        diagnostics = self.system.diagnostics(q, v) if self.diagnostic else None
        if diagnostics is not None:
            out[self.diagnostic_slots] = diagnostics
        for where, value in self.computed + (self.diagnostic if diagnostics is None else []):
            out[where] = value(self.system, q, v, info)
        return out
