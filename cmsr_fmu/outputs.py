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
    """Outputs computed together: ``value(system, q, v, step_info)`` returns all of them, in order."""

    outputs: tuple[Output, ...]
    value: Callable


def _vector(prefix: str, components, unit: str, text: str, value: Callable) -> OutputGroup:
    """A vector output ``prefix.<component>``; ``text`` may use ``{c}`` for the component."""
    return OutputGroup(tuple(Output(f"{prefix}.{c}", unit, text.format(c=c)) for c in components), value)


def _arm_groups(i: int) -> list[OutputGroup]:
    a = i + 1
    return [
        _vector(f"arm[{a}].tip.position", XYZ, "m",
                f"position of the tip of arm {a} (end connector), inertial frame, {{c}}",
                lambda s, q, v, info: q[s.tip_dofs(i)[:3]]),
        _vector(f"arm[{a}].tip.velocity", XYZ, "m/s", f"velocity of the tip of arm {a}, inertial frame, {{c}}",
                lambda s, q, v, info: v[s.tip_dofs(i)[:3]]),
        _vector(f"arm[{a}].tip.quaternion", QUAT, "1",
                f"attitude of the tip frame of arm {a} (first axis = backbone tangent), unit quaternion, "
                "inertial, {c}", lambda s, q, v, info: q[s.tip_dofs(i)[3:7]]),
    ]


def output_groups(cfg: ModelConfig) -> list[OutputGroup]:
    """The output groups of a model, in output order."""
    groups = [
        _vector("base.position", XYZ, "m", "position of the base centroid, inertial frame, {c}",
                lambda s, q, v, info: q[:3]),
        _vector("base.velocity", XYZ, "m/s", "velocity of the base centroid, inertial frame, {c}",
                lambda s, q, v, info: v[:3]),
        _vector("base.quaternion", QUAT, "1",
                "attitude of the base, unit quaternion (scalar first, rotates body to inertial), {c}",
                lambda s, q, v, info: q[3:7]),
        _vector("base.angular_velocity", XYZ, "rad/s", "angular velocity of the base, body frame, {c}",
                lambda s, q, v, info: s.body_angular_velocity(q, v)),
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
        groups.append(OutputGroup(tuple(edge), lambda s, q, v, info: s.edge_deflections(q).ravel()))
    groups.append(OutputGroup(tuple(Output(f"energy.{key}", "J", text) for key, text in ENERGIES),
                              lambda s, q, v, info: _energies(s.energies(q, v))))
    momentum = [Output(f"momentum.linear.{c}", "N.s", f"total linear momentum, inertial frame, {c}") for c in XYZ]
    momentum += [Output(f"momentum.angular.{c}", "N.m.s",
                        f"total angular momentum about the inertial origin, inertial frame, {c}") for c in XYZ]
    groups.append(OutputGroup(tuple(momentum), lambda s, q, v, info: s.momentum_vector(q, v)))
    if cfg.arm.count and cfg.cables_per_arm:
        cables = tuple(Output(f"arm[{i}].cable[{j}].length", "m", f"path length of cable {j} of arm {i} through its "
                              "routing holes (the controller's sensor)")
                       for i in range(1, cfg.arm.count + 1) for j in range(1, cfg.cables_per_arm + 1))
        groups.append(OutputGroup(cables, lambda s, q, v, info: s.cable_lengths(q).ravel()))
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
