"""Plain-Python model API: initial conditions, inputs, ``advance(t)``, outputs, state.

This is what tests, scripts, the CLI and the FMU slave drive; it knows nothing of FMI.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis.equilibrium import solve_equilibrium
from .config import ModelConfig
from .integrator import GAState, GeneralizedAlpha, NewtonDivergence, PivotOrder, StepInfo
from .outputs import XYZ, OutputPlan, output_groups, output_names
from .system import CMSRSystem, Inputs
from .threads import single_threaded

__all__ = ["Simulation", "SimulationResult", "NewtonDivergence", "InputError", "StateError", "output_names"]

MAX_STEPS_PER_CALL = 10**7  # one advance() beyond this is a user error (hours of wall time), not a job
MAX_OUTPUT_ROWS = 10**7
STATE_QUATERNION_TOLERANCE = 1e-8  # a restored state's quaternions must be unit to this (the solver keeps 1e-10)
MAX_HALVINGS = 6  # a failing internal step is retried as 2, 4, ... up to 64 sub-steps (docs/solver.md)


class InputError(ValueError):
    """An input value is not admissible (names the input and the rule)."""


class StateError(ValueError):
    """A saved state that does not fit this simulation (names every problem)."""


RESULT_FORMATS = {  # suffix -> what is written
    ".csv": "CSV text: a header row (time and every output name), one row per output time, 17 digits",
    ".mat": "MATLAB file (scipy.io.savemat): time (n x 1), values (n x outputs), names (outputs x 1 cell)",
    ".npz": "NumPy archive (numpy.load): time (n,), values (n, outputs), names (outputs,)",
}


@dataclass
class SimulationResult:
    """Time histories: ``time (n,)``, ``values (n, n_outputs)`` with column ``names``."""

    names: list[str]
    time: np.ndarray
    values: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        return self.values[:, self.names.index(name)]

    def to_csv(self, path: str | Path) -> None:
        header = ",".join(["time"] + self.names)
        np.savetxt(path, np.column_stack([self.time, self.values]), delimiter=",", header=header,
                   comments="", fmt="%.17g")

    def save(self, path: str | Path) -> None:
        """Write in the format of the file's suffix (:data:`RESULT_FORMATS`); ValueError otherwise."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            self.to_csv(path)
        elif suffix == ".npz":
            np.savez(path, time=self.time, values=self.values, names=np.array(self.names))
        elif suffix == ".mat":
            import scipy.io

            scipy.io.savemat(path, {"time": self.time[:, None], "values": self.values,
                                    "names": np.array(self.names, dtype=object)[:, None]}, oned_as="column")
        else:
            raise ValueError(f"{path}: unknown result format {path.suffix!r} (use {', '.join(RESULT_FORMATS)})")


class Simulation:
    """One CMSR simulation: ``Simulation(cfg)``, ``set_inputs(...)``, ``advance(t)``, ``outputs()``.

    Time is kept as ``t_start + n h`` within each call of :meth:`advance` (internal steps of at
    most ``solver.step``, the last one shortened to land on the target), never accumulated.
    A failing step raises :class:`NewtonDivergence` and leaves the simulation exactly in its
    state before the call.
    """

    @single_threaded
    def __init__(self, cfg: ModelConfig, *, t0: float = 0.0):
        self.cfg = cfg
        self.system = CMSRSystem(cfg)
        s = cfg.solver
        self.integrator = GeneralizedAlpha(self.system, rho_inf=s.rho_inf, tolerance=s.tolerance,
                                           max_iterations=s.max_iterations)
        groups = output_groups(cfg)
        self.output_names = [o.name for g in groups for o in g.outputs]
        self._outputs = OutputPlan(groups, self.system)
        table = cfg.tension_table()
        self.inputs = self.system.make_inputs(table, cfg.inputs.base_force, cfg.inputs.base_torque)
        q0 = self.system.initial_positions()
        start_inputs = self.system.make_inputs()
        if cfg.simulation.initial_equilibrium:
            q0 = solve_equilibrium(self.system, self.inputs, load_steps=4).q
            start_inputs = self.inputs  # the equilibrium holds only under them
        v0 = self.system.initial_velocities(q0)
        # Inputs given at the start act as a step at t0: the state starts with the accelerations
        # without them, and the first step shifts them by the load jump as any later change of
        # the inputs does (GeneralizedAlpha.restart: the consistent accelerations of the stiff,
        # light node rotations are filtered out).  From an equilibrium they are included.
        self.state: GAState = self.integrator.initial_state(t0, q0, v0, start_inputs)
        self._state_inputs = start_inputs  # the inputs the state's accelerations belong to
        self.steps_taken = 0
        self.substeps = 0  # internal steps that were split after a Newton failure

    def start_from(self, q: np.ndarray, v: np.ndarray, t0: float = 0.0) -> None:
        """Start over at ``t0`` from positions ``q`` and velocities ``v`` (projected onto the
        velocity constraints), with accelerations consistent with the current inputs."""
        self.state = self.integrator.initial_state(t0, q, v, self.inputs)
        self._state_inputs = self.inputs

    @property
    def time(self) -> float:
        return self.state.t

    # ----- inputs -------------------------------------------------------------------------
    def set_inputs(self, *, tensions=None, base_force=None, base_torque=None) -> None:
        """Set constant inputs (held until changed); ``None`` keeps the current value.
        Tensions ``(n_arms, cables_per_arm)`` in N (>= 0); force N, torque N m, body frame."""
        cur = self.inputs
        t = cur.tensions if tensions is None else np.array(tensions, dtype=float)
        f = cur.base_force if base_force is None else np.array(base_force, dtype=float)
        tau = cur.base_torque if base_torque is None else np.array(base_torque, dtype=float)
        if (cur.load_scale == 1.0 and np.array_equal(t, cur.tensions) and np.array_equal(f, cur.base_force)
                and np.array_equal(tau, cur.base_torque)):
            return  # held: the same (checked) inputs object, so what was packed from it stays valid
        expected = (self.system.n_arms, self.cfg.cables_per_arm)
        if t.shape != expected:
            raise InputError(f"tensions: expected shape {expected} (arms x cables), got {t.shape}")
        for name, arr in (("cable tension", t), ("base force", f), ("base torque", tau)):
            bad = np.argwhere(~np.isfinite(arr))
            if bad.size:
                raise InputError(f"{name} {self._input_label(name, bad[0])} = {float(arr[tuple(bad[0])])!r}: "
                                 "must be finite")
        neg = np.argwhere(t < 0)
        if neg.size:
            i, j = neg[0]
            raise InputError(f"arm[{i + 1}].cable[{j + 1}].tension = {float(t[i, j])!r}: a cable cannot push "
                             "(tension must be >= 0)")
        if f.shape != (3,) or tau.shape != (3,):
            raise InputError("base force and torque must have 3 components")
        self.inputs = Inputs(t, f, tau)

    @staticmethod
    def _input_label(name: str, index) -> str:
        if name == "cable tension":
            return f"arm[{index[0] + 1}].cable[{index[1] + 1}]"
        return XYZ[int(index[0])]

    # ----- time stepping --------------------------------------------------------------------
    @single_threaded
    def advance(self, t_end: float, *, max_step: float | None = None) -> None:
        """Integrate to ``t_end`` with the current inputs.  If it raises (``NewtonDivergence``, or
        any other error) the simulation is back where it was: nothing of a failed call is kept."""
        h_max = self.cfg.solver.step if max_step is None else max_step
        if not (math.isfinite(h_max) and h_max > 0):
            raise ValueError(f"max_step = {h_max!r}: must be a finite step > 0 s")
        t_start = self.state.t
        span = t_end - t_start
        if not (math.isfinite(span) and span >= 0):
            raise ValueError(f"cannot advance from t = {t_start!r} to t = {t_end!r}")
        if span <= 1e-12 * max(1.0, abs(t_end)):
            return
        if span / h_max > MAX_STEPS_PER_CALL:
            raise ValueError(f"advancing by {span!r} s needs {span / h_max:.3g} steps of {h_max!r} s, more than "
                             f"{MAX_STEPS_PER_CALL:.0e} in one call: split it")
        n = max(1, math.ceil(span / h_max - 1e-9))
        h = span / n
        saved = self.checkpoint()
        try:
            if not self._state_inputs.same_as(self.inputs):  # a held input changed: a step in the load
                self.state = self.integrator.restart(self.state, self._state_inputs, self.inputs, h)
            self._state_inputs = self.inputs  # (equal values: the same record from now on, compared by identity)
            for k in range(1, n + 1):
                self._step_to(t_end if k == n else t_start + k * h, h)
        except Exception:  # Newton divergence, or a bug: the state stays at t_start, never half-advanced
            self.rollback(saved)
            raise

    def checkpoint(self) -> tuple:
        """What :meth:`advance` changes, held by reference (the states, inputs, Newton-matrix point
        and step info are never modified in place): :meth:`rollback` returns to it.  Cheaper than
        :meth:`get_state`, for an undo within this process."""
        return (self.state, self.inputs, self._state_inputs, self.integrator.jacobian_point,
                self.integrator.last_info, self.steps_taken, self.substeps)

    def rollback(self, checkpoint: tuple) -> None:
        """Return to a :meth:`checkpoint` of this simulation (the Newton matrix re-formed at its point)."""
        (self.state, self.inputs, self._state_inputs, point, self.integrator.last_info, self.steps_taken,
         self.substeps) = checkpoint
        self.integrator.restore_jacobian(point)

    def _step_to(self, t_new: float, h: float, halvings: int = 0) -> None:
        """One internal step of ``h`` to ``t_new``; if Newton fails (after its full-Newton retry)
        the interval is split into two half steps, recursively, at most ``MAX_HALVINGS`` times
        (docs/solver.md); the interval still ends exactly on ``t_new``."""
        try:
            self.state = self.integrator.step(self.state, h, self.inputs, t_new=t_new)
            self.steps_taken += 1
            return
        except NewtonDivergence as exc:
            if halvings == MAX_HALVINGS:
                raise NewtonDivergence(exc.time, exc.iteration, exc.residual, f"{exc.reason}, also after halving "
                                       f"the step {MAX_HALVINGS} times to {h:.3g} s") from None
        self.substeps += 1
        t_mid = self.state.t + 0.5 * h
        self._step_to(t_mid, 0.5 * h, halvings + 1)
        self._step_to(t_new, t_new - t_mid, halvings + 1)

    @property
    def last_step(self) -> StepInfo:
        return self.integrator.last_info

    # ----- outputs --------------------------------------------------------------------------
    def output_vector(self) -> np.ndarray:
        """All outputs in the order of :attr:`output_names` (the table of ``cmsr_fmu.outputs``)."""
        return self._outputs.values(self.state.q, self.state.v, self.integrator.last_info)

    def outputs(self) -> dict[str, float]:
        return dict(zip(self.output_names, self.output_vector().tolist(), strict=True))

    # ----- state ----------------------------------------------------------------------------
    def state_layout(self) -> dict[str, tuple[str, tuple[int, ...]]]:
        """Name -> (dtype, shape) of every array of :meth:`get_state` for this model."""
        n_q, n_c, n_in = self.system.n_q, self.system.n_c, self.inputs.tensions.size + 7
        layout = {name: ("f8", (n_q,)) for name in ("q", "v", "dv", "a", "jacobian.q", "jacobian.v", "jacobian.dv")}
        layout.update({"t": ("f8", (1,)), "lam": ("f8", (n_c,)), "jacobian.lam": ("f8", (n_c,)),
                       "momentum": ("f8", (3, 6)), "inputs": ("f8", (n_in,)), "state_inputs": ("f8", (n_in,)),
                       "jacobian.h": ("f8", (1,)), "jacobian.inputs": ("f8", (n_in,)),
                       # the Newton matrix's pivot order [perm_r, perm_c] (identity: none kept)
                       "jacobian.order": ("i8", (2, n_q + 2 * n_c)),
                       "flags": ("i8", (2,)),  # [momentum record present, Newton matrix point present]
                       "info": ("f8", (2,)),  # last step: correction, constraint residual
                       # last step: iterations, re-formed matrices; steps, split steps; the Newton matrix's
                       # record (StepInfo.matrix_first, matrix_steps, matrix_iterations)
                       "counters": ("i8", (7,))})
        return layout

    def get_state(self) -> dict[str, np.ndarray]:
        """The complete state as named arrays (:meth:`state_layout`): integrator vectors,
        multipliers, momentum record, inputs, the Newton matrix point and the counters.  Restoring it
        with :meth:`set_state` continues bitwise identically."""
        s, ga = self.state, self.integrator
        n_q, n_c = self.system.n_q, self.system.n_c
        q_p, v_p, dv_p, lam_p, h_p, u_p, order = ga.jacobian_point or (np.zeros(n_q), np.zeros(n_q), np.zeros(n_q),
                                                                    np.zeros(n_c), 1.0, self.inputs, None)
        identity = np.arange(n_q + 2 * n_c)
        info = ga.last_info
        record = {"t": np.array([s.t]), "q": s.q, "v": s.v, "dv": s.dv, "a": s.a, "lam": s.lam,
                  "momentum": np.zeros((3, 6)) if s.momentum is None else s.momentum,
                  "inputs": self._input_vector(self.inputs), "state_inputs": self._input_vector(self._state_inputs),
                  "jacobian.q": q_p, "jacobian.v": v_p, "jacobian.dv": dv_p, "jacobian.lam": lam_p,
                  "jacobian.h": np.array([h_p]), "jacobian.inputs": self._input_vector(u_p),
                  "jacobian.order": np.array([identity, identity]) if order is None else order.record(),
                  "flags": np.array([s.momentum is not None, ga.jacobian_point is not None], dtype=np.int64),
                  "info": np.array([info.correction, info.constraint_residual]),
                  "counters": np.array([info.iterations, info.refactorizations, self.steps_taken, self.substeps,
                                        info.matrix_first, info.matrix_steps, info.matrix_iterations],
                                       dtype=np.int64)}
        return {name: np.array(value) for name, value in record.items()}

    def state_problems(self, record: Mapping[str, np.ndarray]) -> list[str]:
        """What makes ``record`` unusable as a state of this simulation (empty: usable)."""
        layout = self.state_layout()
        problems = [f"{name}: missing" for name in layout if name not in record]
        problems += [f"{name}: not part of a CMSR state" for name in record if name not in layout]
        for name, (dtype, shape) in layout.items():
            value = record.get(name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.dtype != np.dtype(dtype) or value.shape != shape:
                problems.append(f"{name}: {value.dtype}{list(value.shape)}, this model needs "
                                f"{np.dtype(dtype).name}{list(shape)}")
            elif value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                problems.append(f"{name}: not every value is finite")
        if problems:
            return problems
        flags, counters = record["flags"], record["counters"]
        if not np.all((flags == 0) | (flags == 1)):
            problems.append(f"flags = {flags.tolist()}: must be 0 or 1")
        elif bool(flags[0]) != (self.state.momentum is not None):
            problems.append("momentum record " + ("present" if flags[0] else "missing") + " (the base is "
                            + ("fixed" if self.cfg.base.fixed else "free-floating") + " in this model)")
        if np.any(counters < 0):
            problems.append(f"counters = {counters.tolist()}: must be >= 0")
        order = np.sort(record["jacobian.order"], axis=1)
        if not np.array_equal(order, np.broadcast_to(np.arange(order.shape[1]), order.shape)):
            problems.append("jacobian.order: each row must be a permutation of 0 ... n - 1")
        if not record["jacobian.h"][0] > 0:
            problems.append(f"jacobian.h = {record['jacobian.h'][0]!r}: must be > 0")
        n_t = self.inputs.tensions.size
        for name in ("inputs", "state_inputs", "jacobian.inputs"):
            if np.any(record[name][:n_t] < 0) or not record[name][-1] > 0:
                problems.append(f"{name}: cable tensions must be >= 0 and the load scale > 0")
        # (the Newton matrix point is an iterate, off the constraints: it only has to be finite)
        quaternions = np.concatenate([[3], self.system.node_dofs[:, 3]])[:, None] + np.arange(4)
        norm_error = np.abs(np.linalg.norm(record["q"][quaternions], axis=1) - 1.0).max()
        if norm_error > STATE_QUATERNION_TOLERANCE:
            problems.append(f"q: a quaternion is {norm_error:.2e} off unit length (at most "
                            f"{STATE_QUATERNION_TOLERANCE:g})")
        return problems

    def set_state(self, record: Mapping[str, np.ndarray]) -> None:
        """Restore a state of :meth:`get_state`; raises StateError naming every problem (the
        simulation is then unchanged)."""
        problems = self.state_problems(record)
        if problems:
            raise StateError("; ".join(problems))
        r = {name: np.array(value) for name, value in record.items()}
        has_momentum, has_point = (bool(x) for x in r["flags"])
        self.state = GAState(t=float(r["t"][0]), q=r["q"], v=r["v"], dv=r["dv"], a=r["a"], lam=r["lam"],
                             momentum=r["momentum"] if has_momentum else None)
        self.inputs = self._inputs_from(r["inputs"])
        self._state_inputs = self._inputs_from(r["state_inputs"])
        iterations, refactorizations, self.steps_taken, self.substeps, *record = (int(x) for x in r["counters"])
        self.integrator.last_info = StepInfo(iterations=iterations, correction=float(r["info"][0]),
                                             constraint_residual=float(r["info"][1]), refactorizations=refactorizations,
                                             matrix_first=record[0], matrix_steps=record[1],
                                             matrix_iterations=record[2])
        point = None
        if has_point:
            point = (r["jacobian.q"], r["jacobian.v"], r["jacobian.dv"], r["jacobian.lam"], float(r["jacobian.h"][0]),
                     self._inputs_from(r["jacobian.inputs"]), PivotOrder(*r["jacobian.order"]))
        self.integrator.restore_jacobian(point)

    @staticmethod
    def _input_vector(u: Inputs) -> np.ndarray:
        return np.concatenate([u.tensions.ravel(), u.base_force, u.base_torque, [u.load_scale]])

    def _inputs_from(self, vector: np.ndarray) -> Inputs:
        n_t = self.inputs.tensions.size
        return Inputs(vector[:n_t].reshape(self.inputs.tensions.shape), vector[n_t:n_t + 3].copy(),
                      vector[n_t + 3:n_t + 6].copy(), float(vector[n_t + 6]))

    # ----- whole runs -----------------------------------------------------------------------
    def run(self, stop_time: float, output_interval: float, *,
            inputs: Callable[[float], Mapping[str, Any]] | None = None,
            progress: bool | None = None) -> SimulationResult:
        """Simulate to ``stop_time``, recording outputs every ``output_interval``.  ``inputs(t)``
        (optional) returns keyword arguments of :meth:`set_inputs`, evaluated at the start of
        each interval and held over it."""
        t0 = self.state.t
        if not (math.isfinite(stop_time) and stop_time > t0):
            raise ValueError(f"stop time {stop_time!r} must be finite and after the current time {t0!r}")
        if not (math.isfinite(output_interval) and output_interval > 0):
            raise ValueError(f"output interval {output_interval!r} must be finite and > 0")
        if (stop_time - t0) / output_interval > MAX_OUTPUT_ROWS:
            raise ValueError(f"output interval {output_interval!r} gives more than {MAX_OUTPUT_ROWS:.0e} rows")
        n = max(1, round((stop_time - t0) / output_interval))
        times = t0 + (stop_time - t0) * np.arange(n + 1) / n
        show = sys.stderr.isatty() if progress is None else progress
        rows = []
        for k, t in enumerate(times):
            if k:
                if inputs is not None:
                    self.set_inputs(**inputs(times[k - 1]))
                self.advance(t)
                if show:
                    _progress(k, n)
            rows.append(self.output_vector())
        if show:
            sys.stderr.write("\n")
        return SimulationResult(self.output_names, times, np.array(rows))


def _progress(k: int, n: int) -> None:
    width = 40
    done = int(width * k / n)
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {100 * k / n:5.1f} %")
    sys.stderr.flush()
