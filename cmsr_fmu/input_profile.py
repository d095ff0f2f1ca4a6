"""Time-varying inputs from a CSV file (``cmsr simulate --inputs profile.csv``).

The file has a header row: ``time`` first, then any of the model's FMU input names
(``arm[i].cable[j].tension``, ``base.force.x|y|z``, ``base.torque.x|y|z``); inputs it does not
name keep the model file's values.  As in FMPy's input files, values are interpolated linearly
in time between rows, a time given twice makes a step there, and before the first / after the
last row the first / last values hold.  Like a co-simulation master, the simulation samples the
profile at the start of each output interval and holds that value over the interval
(``Simulation.run(..., inputs=profile)``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .config import ModelConfig
from .variables import input_variables


class InputProfileError(ValueError):
    """A profile file that cannot be used (names the file, the row or column and the rule)."""


class InputProfile:
    """``profile(t)`` -> keyword arguments of ``Simulation.set_inputs`` at time ``t``."""

    def __init__(self, cfg: ModelConfig, time: np.ndarray, columns: dict[str, np.ndarray]):
        self.time = time
        self.columns = columns
        self._inputs = {v.name: v for v in input_variables(cfg)}
        self._start = {"tensions": np.array(cfg.tension_table(), dtype=float),
                       "base_force": np.array(cfg.inputs.base_force, dtype=float),
                       "base_torque": np.array(cfg.inputs.base_torque, dtype=float)}

    @classmethod
    def read(cls, path: str | Path, cfg: ModelConfig) -> InputProfile:
        path = Path(path)
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                rows = list(csv.reader(fh))
        except FileNotFoundError:
            raise InputProfileError(f"{path}: file not found") from None
        except (IsADirectoryError, UnicodeDecodeError, OSError) as exc:
            raise InputProfileError(f"{path}: not a readable CSV file ({type(exc).__name__})") from None
        rows = [r for r in rows if any(cell.strip() for cell in r)]
        if len(rows) < 2:
            raise InputProfileError(f"{path}: needs a header row and at least one row of values")
        header = [h.strip() for h in rows[0]]
        if header[0] != "time":
            raise InputProfileError(f"{path}: the first column must be 'time', not {header[0]!r}")
        known = {v.name for v in input_variables(cfg)}
        unknown = [h for h in header[1:] if h not in known]
        if unknown:
            raise InputProfileError(f"{path}: {', '.join(repr(u) for u in unknown)} "
                                    f"{'is not an input' if len(unknown) == 1 else 'are not inputs'} of this model "
                                    f"(its inputs: {', '.join(sorted(known))})")
        if len(set(header)) != len(header):
            raise InputProfileError(f"{path}: a column name appears twice")
        data = np.empty((len(rows) - 1, len(header)))
        for k, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise InputProfileError(f"{path}, row {k}: {len(row)} values, the header has {len(header)}")
            for j, cell in enumerate(row):
                try:
                    x = float(cell)
                except ValueError:
                    raise InputProfileError(f"{path}, row {k}, column {header[j]!r}: {cell!r} is not a "
                                            "number") from None
                if not math.isfinite(x):
                    raise InputProfileError(f"{path}, row {k}, column {header[j]!r}: {cell!r} is not finite")
                if j and header[j].endswith(".tension") and x < 0:
                    raise InputProfileError(f"{path}, row {k}, column {header[j]!r}: {x!r} N < 0 (a cable cannot "
                                            "push)")
                data[k - 2, j] = x
        time = data[:, 0]
        back = np.flatnonzero(np.diff(time) < 0)
        if back.size:
            raise InputProfileError(f"{path}, row {back[0] + 3}: time {float(time[back[0] + 1])!r} comes after "
                                    f"{float(time[back[0]])!r}: times must not decrease")
        if np.any(time[2:] == time[:-2]):
            raise InputProfileError(f"{path}: a time appears more than twice (twice makes a step)")
        return cls(cfg, time, {h: data[:, j] for j, h in enumerate(header) if j})

    def value(self, name: str, t: float) -> float:
        """The profile's value of input ``name`` at ``t`` (linear, right-continuous at a step)."""
        y, time = self.columns[name], self.time
        k = int(np.searchsorted(time, t, side="right"))  # rows with time <= t
        if k == 0:
            return float(y[0])
        if k == len(time):
            return float(y[-1])
        t0, t1 = time[k - 1], time[k]
        return float(y[k - 1] + (y[k] - y[k - 1]) * (t - t0) / (t1 - t0))

    def __call__(self, t: float) -> dict[str, np.ndarray]:
        out = {key: value.copy() for key, value in self._start.items()}
        for name in self.columns:
            v = self._inputs[name]
            out[v.source][v.index] = self.value(name, t)
        return out
