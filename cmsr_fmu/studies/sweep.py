"""Parameter sweeps: one simulation (and one linear analysis) per point, metrics per point.

``sweep(config, vary={key: values}, ...)`` runs the full grid over the varied dotted keys (or
an explicit list of points), in a local process pool or on a Dask ``distributed`` cluster,
writes one CSV row per finished point (flushed at once), skips the points an earlier run of
the same sweep already finished (resumable) and records a failing point with its error
instead of stopping.  A point whose worker died is "lost": a :class:`SweepWarning`, or a
:class:`SweepLostError` when no point of the run completed.  The keywords are the
``cmsr sweep`` flags (``docs/cli/sweep.md``).

Metrics (``METRICS``; name -> unit, meaning):

* from the simulation: ``edge_amplitude`` (max |array[1].edge.middle|), ``beat_period`` (period
  of the edge envelope), ``tip_displacement`` (largest tip displacement relative to the base),
  ``array_energy_share`` (max over time of the arrays' energy / total energy);
* from the linear analysis at the initial configuration: ``arm_f1``, ``arm_f2`` (the arms'
  first two symmetric bending frequencies, arrays rigid), ``array_f1`` (the arrays' first
  symmetric bending frequency, arms rigid), ``beat_period_linear`` and ``beat_fraction_linear``
  (the beating predictor's period and energy fraction of the most dangerous arm/array pair).

The per-point work is :func:`run_point`, a plain top-level function of picklable arguments
(the model as a nested dict, the point's overrides), so the same call runs in-process, in a
process pool or on a Dask worker; the time integration goes through :func:`simulate` (direct
API) or, with ``fmu=True`` (``--fmu``), :func:`simulate_fmu` (CMSR.fmu under FMPy).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as pool_as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cmsr_fmu import config as config_mod
from cmsr_fmu.config import ModelConfig
from cmsr_fmu.host import available_cores

__all__ = ["sweep", "run_point", "evaluate", "simulate", "time_metrics", "beat_period", "envelope", "grid",
           "parse_vary", "read_points", "read_results", "sweep_keys", "describe_point", "METRICS",
           "DEFAULT_METRICS", "SweepError", "SweepLostError", "SweepWarning"]


class SweepError(ValueError):
    """A sweep cannot start (bad flag combination, unknown metric, unreachable scheduler, a results
    file of another sweep...) or lost every point (:class:`SweepLostError`)."""


class SweepLostError(SweepError):
    """No point of the run completed: every one was lost (its worker died, the process pool broke,
    the cluster lost it).  ``rows``: the sweep's rows, as :func:`sweep` would return them."""

    def __init__(self, message: str, rows: list[dict[str, Any]]):
        super().__init__(message)
        self.rows = rows


class SweepWarning(UserWarning):
    """Some points of the run were lost, the others completed (their rows are returned)."""


@dataclass(frozen=True)
class Metric:
    unit: str
    doc: str
    kind: str  # "sim" (needs the time history) | "linear" (needs the modal analysis)
    label: str  # axis label (without unit)


METRICS: dict[str, Metric] = {
    "edge_amplitude": Metric("m", "max over time of |array[1].edge.middle|", "sim", "Array edge amplitude"),
    "beat_period": Metric("s", "period of the envelope of array[1].edge.middle (time between its minima)", "sim",
                          "Beat period"),
    "tip_displacement": Metric("m", "max over arms and time of the tip displacement from its initial position, "
                                    "base frame", "sim", "Max tip displacement"),
    "array_energy_share": Metric("", "max over time of (arrays' kinetic + elastic energy) / total energy", "sim",
                                 "Arrays' max energy share"),
    "arm_f1": Metric("Hz", "arms' 1st symmetric bending frequency (arrays rigid, linear analysis)", "linear",
                     "Arms' 1st sym. bending freq."),
    "arm_f2": Metric("Hz", "arms' 2nd symmetric bending frequency (arrays rigid, linear analysis)", "linear",
                     "Arms' 2nd sym. bending freq."),
    "array_f1": Metric("Hz", "arrays' 1st symmetric bending frequency (arms rigid, linear analysis)", "linear",
                       "Arrays' 1st sym. bending freq."),
    "beat_period_linear": Metric("s", "beating predictor: period of the most dangerous arm/array pair", "linear",
                                 "Predicted beat period"),
    "beat_fraction_linear": Metric("", "beating predictor: largest energy fraction of any arm/array pair",
                                   "linear", "Predicted energy fraction"),
}
DEFAULT_METRICS = ("edge_amplitude", "beat_period", "tip_displacement", "array_energy_share", "arm_f1", "arm_f2")

ID_COLUMNS = ("stop_time", "output_interval", "config")  # with the varied keys: what identifies a finished point
STATUS_COLUMNS = ("status", "error")
# ok; failed: the point itself failed (divergence, bad value), not re-run unless retry_failed;
# lost: its worker died or the cluster lost it, re-run by the next run
STATUSES = ("ok", "failed", "lost")


# ---------------------------------------------------------------------------------------------
# Points
# ---------------------------------------------------------------------------------------------
def parse_vary(text: str) -> tuple[str, list[float]]:
    """``"KEY=START:STOP:N"`` (N values, linear) or ``"KEY=V1,V2,..."`` -> ``(key, values)``."""
    if "=" not in text:
        raise SweepError(f"--vary {text!r}: expected KEY=START:STOP:N or KEY=V1,V2,..., "
                         "e.g. arm.backbone.E=30e6:150e6:20")
    key, spec = (s.strip() for s in text.split("=", 1))
    try:
        return key, _values(spec)
    except ValueError:
        raise SweepError(f"--vary {text!r}: expected KEY=START:STOP:N or KEY=V1,V2,..., "
                         "e.g. arm.backbone.E=30e6:150e6:20") from None


def _values(spec: str | Sequence) -> list:
    if not isinstance(spec, str):
        return [_plain(v) for v in spec]
    if ":" in spec:
        start, stop, n = spec.split(":")
        n = int(n)
        if n < 1:
            raise ValueError(spec)
        return [float(v) for v in np.linspace(float(start), float(stop), n)]
    return [float(v) for v in spec.split(",")]


def _plain(v: Any) -> Any:
    """numpy scalars/arrays -> Python floats/lists (for JSON, CSV and the config coercion)."""
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def grid(vary: Mapping[str, Sequence | str]) -> list[dict[str, Any]]:
    """Full factorial grid; the first key varies slowest."""
    keys = list(vary)
    axes = [_values(vary[k]) for k in keys]
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*axes)]


def read_points(path: str | Path) -> list[dict[str, Any]]:
    """A list of points: ``.json`` (a list of ``{key: value}`` objects) or CSV (a header of dotted
    keys, one point per row, each cell a TOML literal such as ``45e6`` or ``"[0, 0, 0.5]"``)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SweepError(f"--points {path}: file not found") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SweepError(f"--points {path}: not valid JSON ({exc})") from None
        if not isinstance(data, list) or not all(isinstance(p, dict) for p in data):
            raise SweepError(f"--points {path}: expected a JSON list of objects {{\"key\": value}}")
        return [{k: _plain(v) for k, v in p.items()} for p in data]
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#")))
    if len(rows) < 2:
        raise SweepError(f"--points {path}: expected a header of dotted keys and at least one row")
    keys = [k.strip() for k in rows[0]]
    points = []
    for n, row in enumerate(rows[1:], 2):
        if len(row) != len(keys):
            raise SweepError(f"--points {path}, line {n}: {len(row)} values for {len(keys)} keys")
        points.append(dict(config_mod.parse_override(f"{k}={v}") for k, v in zip(keys, row, strict=True)))
    return points


def _check_keys(cfg: ModelConfig, keys: Iterable[str]) -> None:
    known = {k for k, _, _ in config_mod.iter_parameters(cfg)}
    bad = [k for k in keys if k not in known]
    if bad:
        raise SweepError(f"unknown parameter key(s) {', '.join(bad)} (dotted keys as in the model file, "
                         "e.g. arm.backbone.E)")


# ---------------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------------
def envelope(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Peak envelope of an oscillating signal: the local maxima of ``|x - mean|`` (one per half
    cycle), refined by a parabola through each peak and its neighbours.  Returns
    ``(times, amplitudes)`` of the peaks."""
    t = np.asarray(t, dtype=float)
    y = np.abs(np.asarray(x, dtype=float) - np.mean(x))
    if y.size < 3:
        return t[:0], y[:0]
    i = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])) + 1
    if i.size == 0:
        return t[:0], y[:0]
    ym, y0, yp = y[i - 1], y[i], y[i + 1]
    den = ym - 2 * y0 + yp
    shift = np.where(den < 0, 0.5 * (ym - yp) / np.where(den < 0, den, -1.0), 0.0)
    dt = np.gradient(t)[i]
    return t[i] + shift * dt, y0 - 0.25 * (ym - yp) * shift


def beat_period(t: np.ndarray, x: np.ndarray, *, depth: float = 0.3) -> float:
    """Period of the envelope of ``x(t)`` (s): the mean spacing of its pronounced minima.

    The envelope is :func:`envelope`, smoothed over three half cycles.  A minimum counts when
    the envelope rises by ``depth`` of its range on both sides of it (the start of the record,
    where the arrays start at rest, counts as a minimum when the envelope starts below
    ``depth`` of its range).  With a single maximum between two such minima that spacing is the
    period; when the record holds only the first rise and fall (zero - peak - below half), the
    period is taken as twice the time from the start to the peak.  NaN when the record shows no
    full beat.
    """
    te, ae = envelope(t, x)
    if te.size < 5:
        return math.nan
    ae = np.convolve(np.pad(ae, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    lo, hi = float(ae.min()), float(ae.max())
    span = hi - lo
    if not span > 0:
        return math.nan
    thresh = depth * span
    minima: list[float] = []
    # walk the envelope, alternating between "looking for a minimum" and "looking for a maximum"
    looking_min = ae[0] - lo > thresh  # the record starts high: first find a minimum
    if not looking_min:
        minima.append(float(t[0]))
    k_ext = 0
    for k in range(1, ae.size):
        if looking_min:
            if ae[k] < ae[k_ext]:
                k_ext = k
            elif ae[k] - ae[k_ext] > thresh:
                minima.append(float(te[k_ext]))
                looking_min, k_ext = False, k
        else:
            if ae[k] > ae[k_ext]:
                k_ext = k
            elif ae[k_ext] - ae[k] > thresh:
                looking_min, k_ext = True, k
    if len(minima) >= 2:
        return float(np.mean(np.diff(minima)))
    # one rise from the start and a fall to below half of the peak: half a beat is visible
    if minima and minima[0] == float(t[0]):
        k_max = int(np.argmax(ae))
        if k_max < ae.size - 1 and ae[k_max:].min() - lo < 0.5 * span:
            return 2.0 * float(te[k_max] - t[0])
    return math.nan


def time_metrics(names: Sequence[str], time_: np.ndarray, values: np.ndarray,
                 wanted: Iterable[str] = DEFAULT_METRICS) -> dict[str, float]:
    """The simulation metrics of one time history (``names``, ``time (n,)``, ``values (n, m)``)."""
    col = {n: i for i, n in enumerate(names)}
    get = lambda n: values[:, col[n]]  # noqa: E731
    out: dict[str, float] = {}
    wanted = [m for m in wanted if METRICS[m].kind == "sim"]
    edge = "array[1].edge.middle"
    if "edge_amplitude" in wanted:
        out["edge_amplitude"] = float(np.max(np.abs(get(edge)))) if edge in col else math.nan
    if "beat_period" in wanted:
        out["beat_period"] = beat_period(time_, get(edge)) if edge in col else math.nan
    if "tip_displacement" in wanted:
        from cmsr_fmu.rotations import rotation_matrix

        rb = np.column_stack([get(f"base.position.{c}") for c in "xyz"])
        A = rotation_matrix(np.column_stack([get(f"base.quaternion.a{i}") for i in range(4)]))
        best, i = 0.0, 1
        while f"arm[{i}].tip.position.x" in col:
            r = np.column_stack([get(f"arm[{i}].tip.position.{c}") for c in "xyz"])
            rel = np.einsum("nji,nj->ni", A, r - rb)  # A^T (r - r_b): base frame
            best = max(best, float(np.max(np.linalg.norm(rel - rel[0], axis=1))))
            i += 1
        out["tip_displacement"] = best if i > 1 else math.nan
    if "array_energy_share" in wanted:
        total = get("energy.total")
        arrays = get("energy.arrays.kinetic") + get("energy.arrays.elastic")
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(total > 0, arrays / total, 0.0)
        out["array_energy_share"] = float(np.max(share)) if edge in col else 0.0  # no arrays: no share
    return out


def simulate(cfg: ModelConfig, stop_time: float, output_interval: float):
    """The time integration of one point (direct API): ``SimulationResult(names, time, values)``."""
    from cmsr_fmu.simulation import Simulation

    return Simulation(cfg).run(stop_time, output_interval, progress=False)


def fmu_start_values(cfg: ModelConfig, keys: Iterable[str]) -> dict[str, float]:
    """The FMU parameters (name -> value in ``cfg``) behind the dotted ``keys``; a key that is
    not an FMU parameter (a structural one such as an element count) raises SweepError."""
    from cmsr_fmu import variables

    keys = list(keys)
    values = {v.name: float(v.start) for v in variables.table(cfg) if v.causality == "parameter" and v.source in keys}
    covered = {v.source for v in variables.table(cfg) if v.causality == "parameter"}
    missing = [k for k in keys if k not in covered]
    if missing:
        what = "is not an FMU parameter" if len(missing) == 1 else "are not FMU parameters"
        raise SweepError(f"--fmu: {', '.join(missing)} {what} "
                         "(the model file fixes them when the FMU is built); sweep without --fmu")
    return values


def simulate_fmu(model_toml: str, start_values: Mapping[str, float], stop_time: float, output_interval: float):
    """The time integration of one point through CMSR.fmu (``fmpy.simulate_fmu``, communication
    step = ``output_interval``), as the same ``SimulationResult`` as :func:`simulate`."""
    import fmpy

    from cmsr_fmu.fmu.build import cached_fmu
    from cmsr_fmu.simulation import SimulationResult

    messages = []

    def logger(*args):  # (component, instance, status, category, message)
        messages.append(args[-1].decode() if isinstance(args[-1], bytes) else str(args[-1]))

    res = fmpy.simulate_fmu(str(cached_fmu(model_toml)), start_values=dict(start_values), stop_time=stop_time,
                            step_size=output_interval, output_interval=output_interval, logger=logger,
                            debug_logging=True)
    if not len(res) or res["time"][-1] < stop_time - 1e-9 * max(1.0, stop_time):
        # FMPy ends a co-simulation quietly when doStep returns fmi2Discard
        reached = float(res["time"][-1]) if len(res) else float("nan")
        raise RuntimeError(f"CMSR.fmu stopped at t = {reached!r} s before {stop_time!r} s: "
                           + (messages[-1] if messages else "doStep was discarded"))
    names = [n for n in res.dtype.names if n != "time"]
    return SimulationResult(names, np.asarray(res["time"]), np.column_stack([res[n] for n in names]))


def evaluate(cfg: ModelConfig, metrics: Sequence[str], stop_time: float, output_interval: float,
             out: dict[str, float] | None = None, history: str | Path | None = None, simulator=None
             ) -> dict[str, float]:
    """Compute ``metrics`` for one configuration into ``out`` (filled as far as it gets: the
    linear metrics come first and survive a failing simulation); ``history``: also write the
    time history to this CSV; ``simulator(cfg, stop_time, output_interval)`` replaces
    :func:`simulate` (the FMU backend)."""
    out = {} if out is None else out
    linear_wanted = [m for m in metrics if METRICS[m].kind == "linear"]
    if linear_wanted:
        out.update(_linear_metrics(cfg, linear_wanted))
    if any(METRICS[m].kind == "sim" for m in metrics):
        res = (simulator or simulate)(cfg, stop_time, output_interval)
        if history is not None:
            Path(history).parent.mkdir(parents=True, exist_ok=True)
            res.to_csv(history)
        out.update(time_metrics(res.names, res.time, res.values, metrics))
    return out


def _linear_metrics(cfg: ModelConfig, wanted: Sequence[str]) -> dict[str, float]:
    from cmsr_fmu.analysis import linear
    from cmsr_fmu.system import CMSRSystem

    system = CMSRSystem(cfg)
    ma = linear.modal_analysis(system, system.make_inputs(tensions=cfg.tension_table()))
    arms = [m.frequency for m in ma.symmetric_bending("arms")]
    arrays = [m.frequency for m in ma.symmetric_bending("arrays")] if system.n_arrays else []
    pick = lambda seq, i: float(seq[i]) if len(seq) > i else math.nan  # noqa: E731
    out = {"arm_f1": pick(arms, 0), "arm_f2": pick(arms, 1), "array_f1": pick(arrays, 0)}
    if {"beat_period_linear", "beat_fraction_linear"} & set(wanted):
        from cmsr_fmu.analysis import beating

        worst = max(beating.predict(ma), key=lambda p: p.energy_fraction, default=None)
        out["beat_period_linear"] = float(worst.period) if worst else math.nan
        out["beat_fraction_linear"] = float(worst.energy_fraction) if worst else 0.0
    return {k: v for k, v in out.items() if k in wanted}


def _one_line(exc: BaseException) -> str:
    text = str(exc).replace("\r", " ").replace("\n", " / ")
    return f"{type(exc).__name__}: {' '.join(text.split())}"


def run_point(model: Mapping[str, Any], point: Mapping[str, Any], metrics: Sequence[str], stop_time: float,
              output_interval: float, history: str | None = None, fmu_model: str | None = None) -> dict[str, Any]:
    """One sweep point: the model (nested dict, :func:`cmsr_fmu.config.to_dict`) with the point's
    dotted overrides (``history``: a CSV path for its time history, on the machine that runs it;
    ``fmu_model``: simulate through CMSR.fmu built from this model file text, the point's values
    as the FMU's parameter start values).
    Never raises for a bad point: returns ``{metric: value, "status": "ok" | "failed", "error":
    text, "wall_s": seconds}`` (metrics not reached are NaN)."""
    t0 = time.perf_counter()
    values: dict[str, float] = {}
    status, error = "ok", ""
    try:
        cfg = config_mod.from_dict(model, dict(point))
        simulator = None
        if fmu_model is not None:
            start = fmu_start_values(cfg, point)
            simulator = lambda _cfg, stop, dt: simulate_fmu(fmu_model, start, stop, dt)  # noqa: E731
        evaluate(cfg, metrics, stop_time, output_interval, values, history, simulator)
    except Exception as exc:  # noqa: BLE001 - a failing point (divergence, bad value, ...) is data
        status, error = "failed", _one_line(exc)
    row: dict[str, Any] = {m: float(values.get(m, math.nan)) for m in metrics}
    row.update(status=status, error=error, wall_s=time.perf_counter() - t0)
    return row


# ---------------------------------------------------------------------------------------------
# The results file
# ---------------------------------------------------------------------------------------------
def _cell(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return v
    return json.dumps(_plain(v))


def _identity_value(v: Any) -> str:
    """Canonical text of a point value (ints and floats alike) for matching finished points."""
    v = _plain(v)
    if isinstance(v, bool) or not isinstance(v, (int, float, list)):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ",".join(_identity_value(x) for x in v) + "]"
    return repr(float(v))


def _parse_cell(text: str) -> Any:
    if text == "":
        return ""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        try:
            return float(text)  # nan, inf
        except ValueError:
            return text


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a sweep results CSV, values parsed (numbers, lists; ``error`` stays text).  A row
    cut short (the sweep was killed while writing it) is left out."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return [{k: (v if k in ("error", "status", "config") else _parse_cell(v)) for k, v in row.items()}
                for row in reader
                if None not in row and None not in row.values() and row.get("status") in STATUSES]


def _existing_rows(path: Path, columns: Sequence[str], ident: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The rows of an existing results file, once it is checked to hold this sweep: the same
    columns, model fingerprint (its API and ``--fmu`` rows alike), stop time and output interval."""
    if not (path.is_file() and path.stat().st_size > 0):
        return []
    with open(path, newline="") as fh:
        header = next(csv.reader(fh), [])
    if header != list(columns):
        raise SweepError(f"--output {path}: it holds a sweep with other columns ({', '.join(header)}); "
                         f"this sweep writes {', '.join(columns)} - use another --output file")
    rows = read_results(path)
    this = _sweep_identity(ident)
    others = Counter(_sweep_identity(r) for r in rows if _sweep_identity(r) != this)
    if others:
        found = "; ".join(f"{_identity_text(i)} ({n} rows)" for i, n in others.items())
        raise SweepError(f"--output {path}: it holds rows of another sweep ({found}); this run is "
                         f"{_identity_text(this)}.  One file holds one sweep (its API and --fmu rows may "
                         "share it): use another --output file, or move this one away to run the sweep afresh")
    return rows


def _sweep_identity(row: Mapping[str, Any]) -> tuple[str, float, float]:
    return str(row["config"]).removesuffix("-fmu"), float(row["stop_time"]), float(row["output_interval"])


def _identity_text(identity: tuple[str, float, float]) -> str:
    config, stop, dt = identity
    return f"model fingerprint {config}, stop time {stop:g} s, output interval {dt:g} s"


class _ResultsFile:
    """Append-only CSV, one flushed row per finished point."""

    def __init__(self, path: Path, columns: list[str]):
        self.path, self.columns = path, columns
        exists = path.is_file() and path.stat().st_size > 0
        if exists:
            with open(path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                cut = fh.read(1) not in (b"\n", b"\r")  # killed while writing a row
        path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(path, "a", newline="")
        if exists and cut:
            self.fh.write("\r\n")  # csv's line terminator: the cut row stays unreadable, the next is whole
        self.writer = csv.writer(self.fh)
        if not exists:
            self.writer.writerow(columns)
            self.fh.flush()

    def write(self, row: Mapping[str, Any]) -> None:
        self.writer.writerow([_cell(row.get(c, "")) for c in self.columns])
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


# ---------------------------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------------------------
class _Progress:
    def __init__(self, total: int, done: int, show: bool, stream=None):
        self.total, self.done, self.failed, self.show = total, done, 0, show
        self.stream = stream or sys.stderr
        self.t0, self.start_done = time.monotonic(), done
        self.draw()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        self.draw()

    def draw(self) -> None:
        if not self.show:
            return
        width = 30
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        elapsed = time.monotonic() - self.t0
        ran = self.done - self.start_done
        left = self.total - self.done
        eta = f", ~{_hms(elapsed / ran * left)} left" if ran and left else ""
        fail = f", {self.failed} failed" if self.failed else ""
        self.stream.write(f"\rsweep [{bar}] {self.done}/{self.total} points{fail}, {_hms(elapsed)}{eta}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.show:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# ---------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------
_BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# set in the local pool's workers: "PID:PATH", the pool owner's process id and where its workers
# leave a mark when they re-run an unguarded script
_WORKER_MARK = "CMSR_FMU_SWEEP_WORKER_MARK"
_NO_GUARD = "outside 'if __name__ == \"__main__\":'"
_GUARD_FIX = """The workers are fresh interpreters that import the main script: put the sweep under the guard,

    if __name__ == "__main__":
        rows = sweep(...)"""


@contextmanager
def _worker_environment(mark: Path):
    """What the pool's workers start with: one BLAS/OpenMP thread each (the pool provides the
    parallelism) and where to leave the mark of a re-run script (:func:`_stop_if_reimported`)."""
    saved = {n: os.environ.get(n) for n in (*_BLAS_THREADS, _WORKER_MARK)}
    for n in _BLAS_THREADS:
        os.environ.setdefault(n, "1")
    os.environ[_WORKER_MARK] = f"{os.getpid()}:{mark}"
    try:
        yield
    finally:
        for n, v in saved.items():
            if v is None:
                os.environ.pop(n, None)
            else:
                os.environ[n] = v


def _stop_if_reimported() -> None:
    """sweep() called in a worker of the local pool: the worker, importing the main script as
    spawned workers do, ran a sweep() call that lacks the ``__main__`` guard.  Leave the mark
    for the pool's owner, which reports it, and end the worker quietly."""
    owner, _, mark = os.environ.get(_WORKER_MARK, "").partition(":")
    if owner == str(os.getppid()):
        Path(mark).touch()
        raise SystemExit(1)


def _run_local(tasks, workers: int):
    """Yield ``(index, row)`` as points finish.  Always worker processes, even for one worker:
    they run with one BLAS thread, which on small sparse systems is faster than OpenBLAS's
    threads (2.5x on the paper case on a busy 2-core machine) and makes the results the same
    bits whatever the number of workers."""
    if not tasks:
        return
    # spawn: fresh interpreters (no forked locks or BLAS thread pools); they import the main
    # script, so a script calling sweep() needs the ``if __name__ == "__main__":`` guard
    with tempfile.TemporaryDirectory(prefix="cmsr-sweep-") as tmp:
        mark = Path(tmp) / "script-rerun"
        with _worker_environment(mark):
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
            futures = {_submit(pool, args): i for i, args in tasks}
        try:
            for fut in pool_as_completed(futures):
                yield futures[fut], _result_row(fut, lambda exc: _why_lost_locally(exc, mark))
        finally:  # interrupted (Ctrl-C, an error writing the CSV): do not start the remaining points
            pool.shutdown(wait=True, cancel_futures=True)


def _submit(pool: ProcessPoolExecutor, args) -> Future:
    try:
        return pool.submit(run_point, *args)
    except BrokenProcessPool as exc:  # broke while the points were being submitted: this one is lost too
        fut = Future()
        fut.set_exception(exc)
        return fut


def _why_lost_locally(exc: Exception, mark: Path) -> str:
    if not isinstance(exc, BrokenProcessPool):
        return _one_line(exc)
    if mark.exists():
        script = getattr(sys.modules["__main__"], "__file__", None) or "the main script"
        return f"the workers re-ran {script}, which calls sweep() {_NO_GUARD}"
    return (f"{_one_line(exc)} (a worker process died: killed, out of memory or crashed in native code; "
            "its traceback, if any, is on stderr)")


def _result_row(fut, why_lost) -> dict[str, Any]:
    """A finished future's row; one that raised (its worker died, the cluster lost it) is a
    lost point, ``why_lost(exception)`` its error text."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - a lost worker loses its point, not the sweep
        return {"status": "lost", "error": f"worker failed: {why_lost(exc)}", "wall_s": math.nan}


def _run_dask(tasks, scheduler):
    try:
        import distributed
    except ImportError:
        raise SweepError("--scheduler needs the Dask distributed scheduler: "
                         "pip install 'dask[distributed]' (or cmsr-fmu[distributed])") from None
    own = not isinstance(scheduler, distributed.Client)
    try:
        client = distributed.Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"--scheduler {scheduler}: cannot connect ({_one_line(exc)})") from None
    try:
        futures = {}
        for i, args in tasks:
            fut = client.submit(run_point, *args, pure=False, key=f"cmsr-sweep-point-{i}-{os.urandom(4).hex()}")
            futures[fut] = i
        for fut in distributed.as_completed(list(futures)):
            yield futures[fut], _result_row(fut, _one_line)
            fut.release()
    finally:  # interrupted: withdraw the points not yet run
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        if own:
            client.close()


# ---------------------------------------------------------------------------------------------
# The sweep
# ---------------------------------------------------------------------------------------------
def _model(config: str | Path | ModelConfig | Mapping, overrides) -> ModelConfig:
    if isinstance(config, ModelConfig):
        cfg = config
    elif isinstance(config, Mapping):
        cfg = config_mod.from_dict(config)
    else:
        if config is None:
            config = config_mod.default_model()
        return config_mod.load(config, list(overrides) if isinstance(overrides, (list, tuple)) else overrides)
    if overrides:
        ov = dict(config_mod.parse_override(o) for o in overrides) if isinstance(overrides, (list, tuple)) \
            else dict(overrides)
        cfg = config_mod.with_overrides(cfg, ov)
    return cfg


def config_hash(cfg: ModelConfig) -> str:
    """Short fingerprint of the swept model (before the points' overrides)."""
    text = json.dumps(config_mod.to_dict(cfg), sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def sweep(config: str | Path | ModelConfig | Mapping | None = None, vary: Mapping[str, Sequence | str] | None = None,
          points: Sequence[Mapping[str, Any]] | str | Path | None = None, metrics: Sequence[str] | None = None,
          stop_time: float | None = None, workers: int | None = 1, scheduler: Any = None,
          out: str | Path | None = None, progress: bool | None = None, *, overrides=None,
          output_interval: float | None = None, retry_failed: bool = False,
          histories: str | Path | None = None, fmu: bool = False) -> list[dict[str, Any]]:
    """Run a parameter sweep; returns one dict per point, in point order.

    config : model file, ``ModelConfig`` or nested dict (default: the embedded paper case);
        ``overrides`` (``{key: value}`` or ``["KEY=VALUE", ...]``, the CLI's ``--set``) apply to
        every point.
    vary : ``{dotted key: values}`` (a sequence, ``"START:STOP:N"`` or ``"V1,V2"``): full grid,
        first key slowest.  points : instead of ``vary``, a list of ``{key: value}`` or a file
        (:func:`read_points`).
    metrics : names from :data:`METRICS` (default :data:`DEFAULT_METRICS`).
    stop_time, output_interval : of each simulation (default: the model's ``simulation.*``).
    workers : local process pool size (None or 0: one per core).
    scheduler : a Dask ``distributed`` scheduler address (``"tcp://host:8786"``) or ``Client``;
        then the points run on that cluster instead of the local pool.
    out : results CSV, one row appended and flushed per finished point.  Points it already
        holds are not run again (failed ones neither, unless ``retry_failed``).  It must hold
        this sweep only: rows of another model fingerprint, stop time or output interval make a
        SweepError (its API and ``fmu`` rows may share it).
    progress : progress bar on stderr (default: only when stderr is a terminal).
    histories : a folder; each simulated point also writes its time history there as
        ``point_NNNN.csv`` (NNNN = the point's index; on a cluster, on the worker's file system).
    fmu : simulate each point through CMSR.fmu (FMPy) instead of the direct API: the FMU is
        built from the swept model once per build id (user cache, see
        ``cmsr_fmu.fmu.build.cached_fmu``) and the point's values are its parameter start
        values, so every varied key must be an FMU parameter.  The linear metrics still
        come from the Python model.

    Each dict holds the point's values, ``stop_time``, ``output_interval``, ``config`` (model
    fingerprint), ``status`` ("ok"; "failed": the point failed; "lost": its worker died, re-run
    next time), ``error``, the metrics and ``wall_s``.

    Raises SweepError for a sweep that cannot start, and its subclass SweepLostError (``.rows``
    holds the rows) when no point of the run completed because every one was lost, e.g. a
    script that calls sweep() outside ``if __name__ == "__main__":``.  When only some were
    lost, a :class:`SweepWarning` names them and the rows are returned.
    """
    _stop_if_reimported()
    cfg = _model(config, overrides)
    pts, keys = _points(cfg, vary, points)
    metrics = _metrics(metrics)
    stop = float(cfg.simulation.stop_time if stop_time is None else stop_time)
    dt = float(cfg.simulation.output_interval if output_interval is None else output_interval)
    if not (stop > 0 and dt > 0 and dt <= stop):
        raise SweepError(f"stop time {stop!r} and output interval {dt!r} must be > 0 (interval <= stop time)")
    if scheduler is None:
        workers = available_cores() if not workers else int(workers)  # the cores this process may use
        if workers < 1:
            raise SweepError(f"--workers {workers}: must be >= 1")
    fmu_model = None
    if fmu:
        fmu_start_values(cfg, keys)  # every varied key must be an FMU parameter
        fmu_model = config_mod.to_toml(cfg)
    ident = {"stop_time": stop, "output_interval": dt, "config": config_hash(cfg) + ("-fmu" if fmu else "")}
    columns = ["point", *keys, *ID_COLUMNS, *STATUS_COLUMNS, *metrics, "wall_s"]
    rows = _finished_rows(_existing_rows(Path(out), columns, ident), pts, keys, ident, retry_failed) \
        if out is not None else {}
    writer = _ResultsFile(Path(out), columns) if out is not None else None
    model = config_mod.to_dict(cfg)
    hist = (lambda i: str(Path(histories) / f"point_{i:04d}.csv")) if histories is not None else (lambda i: None)
    tasks = [(i, (model, p, metrics, stop, dt, hist(i), fmu_model)) for i, p in enumerate(pts) if i not in rows]
    bar = _Progress(len(pts), len(rows), sys.stderr.isatty() if progress is None else bool(progress))
    try:
        stream = _run_dask(tasks, scheduler) if scheduler is not None else _run_local(tasks, workers)
        for i, res in stream:
            rows[i] = {"point": i, **pts[i], **ident, **dict.fromkeys(metrics, math.nan), **res}
            if writer is not None:
                writer.write(rows[i])
            bar.update(res["status"] != "ok")
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    result = [rows[i] for i in range(len(pts))]
    _report_lost(result, [i for i, _ in tasks], keys)
    return result


def _report_lost(rows: list[dict[str, Any]], ran: Sequence[int], keys: Sequence[str]) -> None:
    """SweepLostError when every point run (``ran``: their indices) was lost, a SweepWarning when some were."""
    lost = [rows[i] for i in ran if rows[i]["status"] == "lost"]
    if not lost:
        return
    by_reason: dict[str, list[str]] = {}
    for r in lost:
        by_reason.setdefault(r["error"], []).append(describe_point(r, keys))
    named = "\n".join(f"  {_first_few(points)}: {reason}" for reason, points in by_reason.items())
    fix = f"\n{_GUARD_FIX}" if any(_NO_GUARD in reason for reason in by_reason) else ""
    if len(lost) == len(ran):
        raise SweepLostError(f"no point completed: all {len(lost)} points run were lost (their worker or the "
                             f"cluster failed, not the simulation)\n{named}{fix}", rows)
    warnings.warn(f"{len(lost)} of {len(ran)} points run were lost (their worker or the cluster failed, not the "
                  f"simulation; their rows say status 'lost' and the next run runs them again)\n{named}{fix}",
                  SweepWarning, stacklevel=3)


def _first_few(names: Sequence[str], shown: int = 10) -> str:
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def describe_point(row: Mapping[str, Any], keys: Sequence[str]) -> str:
    """``point N (key=value, ...)``: a sweep point as messages name it."""
    return f"point {row['point']} ({', '.join(f'{k}={row[k]}' for k in keys)})"


def _points(cfg: ModelConfig, vary, points) -> tuple[list[dict[str, Any]], list[str]]:
    """The sweep's points (a grid of ``vary`` or the ``points`` list/file) and their keys, checked."""
    if (vary is None) == (points is None):
        raise SweepError("give either vary (a grid, --vary) or points (a list, --points), not both or neither")
    pts = grid(vary) if vary is not None else (read_points(points) if isinstance(points, (str, Path))
                                               else [{k: _plain(v) for k, v in p.items()} for p in points])
    if not pts:
        raise SweepError("the sweep has no points")
    keys = list(dict.fromkeys(k for p in pts for k in p))
    if any(set(p) != set(keys) for p in pts):
        raise SweepError("every point must set the same keys")
    _check_keys(cfg, keys)
    return pts, keys


def _metrics(metrics: Sequence[str] | None) -> list[str]:
    chosen = list(DEFAULT_METRICS if not metrics else dict.fromkeys(metrics))
    unknown = [m for m in chosen if m not in METRICS]
    if unknown:
        raise SweepError(f"unknown metric(s) {', '.join(unknown)}; known: {', '.join(METRICS)}")
    return chosen


def _finished_rows(existing, pts, keys, ident, retry_failed: bool) -> dict[int, dict[str, Any]]:
    """The points of the ``existing`` rows already done for this model, stop time and interval
    (the latest row of a point wins; failed ones count as done unless ``retry_failed``)."""
    finished = {_key(r, keys, ID_COLUMNS): r for r in existing}
    rows = {}
    for i, p in enumerate(pts):
        r = finished.get(_key({**p, **ident}, keys, ID_COLUMNS))
        if r is not None and (r["status"] == "ok" or (r["status"] == "failed" and not retry_failed)):
            rows[i] = {**r, **p, "point": i}
    return rows


def sweep_keys(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The varied keys of sweep rows (the columns between ``point`` and ``stop_time``)."""
    cols = list(rows[0]) if rows else []
    if "point" in cols and "stop_time" in cols:
        return cols[cols.index("point") + 1:cols.index("stop_time")]
    return []


def _key(row: Mapping[str, Any], keys: Sequence[str], extra: Sequence[str]) -> tuple[str, ...]:
    return tuple(_identity_value(row.get(k)) for k in keys) + tuple(
        _identity_value(row.get(k)) if k != "config" else str(row.get(k)) for k in extra)
