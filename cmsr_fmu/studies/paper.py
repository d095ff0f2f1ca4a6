"""Reproduction of the paper's Sec. 5 (Yang, Peng, Zhang, Wu, Chin. J. Aeronaut. 35(9), 2022):
Figs. 9-10 and 12-19 and Table 4, from ``models/paper_case.toml``.

``reproduce(out_dir)`` writes one PNG and one CSV per figure (the CSV holds exactly the curves
the figure shows, in the figure's units, which its second line, a comment, names column by
column: output names keep their name when drawn in mm) plus ``table4.csv``/``table4.md`` and
``summary.json`` (the numbers quoted in docs/paper_reproduction.md).  ``quick=True`` runs
short simulations and a three-point sweep (a smoke test, not a reproduction).

What is chosen here, not printed in the paper (see docs/paper_reproduction.md):

* the 50 N case (Fig. 19): the +z cable of module 1 of each arm carries 50 N
  (:data:`TENSION_50N_CABLE`, mirror-symmetric; both arms bend toward +z), with the routing
  radius of the model file (45 mm);
* the amplitude window: max |array[1].edge.middle| over 0-100 s (:data:`WINDOW`);
* the case (a)/(b) initial velocity: ``arm.initial_tip_velocity`` of the model file.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import multiprocessing
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from .. import compiled
from .. import config as config_mod
from ..analysis import beating, linear
from ..config import ModelConfig
from ..host import available_cores, machine
from ..plots import DPI, Curve, Panel, legend, plot_panels, save, style
from ..rotations import axis_e1
from ..simulation import Simulation, SimulationResult
from ..system import CMSRSystem

# ----- what the paper prints (Sec. 5) ----------------------------------------------------------
PAPER = {
    "arrays_clamped_hz": (0.49, 3.07),
    "arms_hz_45MPa": (0.10, 0.49),
    "arms_hz_120MPa": (0.17, 0.80),
    "arms_hz_45MPa_50N": (0.11, 0.47),
    "edge_amplitude_mm_45MPa": 50.0,
    "edge_amplitude_mm_120MPa": 8.8,
}

# ----- our choices ---------------------------------------------------------------------------
TENSION_50N = 50.0  # N, the paper's constant cable tension (Fig. 19)
TENSION_50N_CABLE = 0  # cable index within an arm: module 1 (j // 4 = 0), hole c = 0 at +z
WINDOW = 100.0  # s, time span of Figs. 14-17 and 19 over which the amplitude is taken
OUTPUT_INTERVAL = 0.025  # s (80 samples per array period: the sampled peak is within 0.1 %)
# Pa, Figs. 17-18: dense where the arms' f2 meets the arrays' f1 (45-50 MPa), to resolve the peak
SWEEP_E = (30e6, 36e6, 40e6, 42e6, 45e6, 46.5e6, 47e6, 48e6, 50e6, 52e6, 56e6, 65e6, 80e6, 100e6, 120e6, 150e6)
QUICK_STOP = 1.0  # s, simulated time per run with quick=True
QUICK_SWEEP_E = (45e6, 60e6, 120e6)
E_MAIN, E_STIFF = 45e6, 120e6
# checks of the explanation in docs/paper_reproduction.md (not figures of the paper):
EXCITATION_SCALE = 0.25  # case (a) at a quarter of the initial tip velocity: linear and cubic scaling
ROUTING_RADII = (0.030, 0.0375, 0.045, 0.0525, 0.060)  # m, the 50 N frequencies versus the routing radius
TOLERANCES_50N = (1e-9, 1e-11)  # Newton tolerances of two more 50 N runs: the beating run's sensitivity

#: every file ``reproduce`` writes (stem -> what it shows); each figure has ``stem.png`` and ``stem.csv``
FIGURES = {
    "fig09_case_a_base": "case (a): base centroid displacement and base quaternion",
    "fig10_case_a_tips": "case (a): coordinates of the two arm tips",
    "fig12_case_b_base": "case (b): base centroid displacement and base quaternion",
    "fig13_case_b_tips": "case (b): coordinates of the two arm tips",
    "fig14_edge_vibration": "array edge vibration at 45 and 120 MPa (nonlinear, with the linear prediction)",
    "fig15_energy": "energy of base, arrays, arms and total at 45 and 120 MPa",
    "fig16_array_energy_share": "share of the arrays in the total energy at 45 and 120 MPa",
    "fig17_edge_vs_frequency": "array edge vibration for the E sweep (arm second symmetric frequency)",
    "fig18_amplitude_vs_frequency": "array edge amplitude versus the arms' second symmetric frequency",
    "fig19_tension_50N": "array edge vibration with 0 N and 50 N constant cable tension",
}
TABLES = ("table4",)


def model_path() -> Path:
    return config_mod.default_model("paper_case.toml")


def load(overrides: Mapping | None = None) -> ModelConfig:
    return config_mod.load(model_path(), dict(overrides or {}))


def tension_table(cfg: ModelConfig, tension: float = TENSION_50N) -> np.ndarray:
    """The 50 N case: cable :data:`TENSION_50N_CABLE` of every arm at ``tension``, others slack."""
    T = np.zeros((cfg.arm.count, cfg.cables_per_arm))
    T[:, TENSION_50N_CABLE] = tension
    return T


# ----- linear analysis -------------------------------------------------------------------------
def modal(cfg: ModelConfig, tensions=None) -> linear.ModalAnalysis:
    system = CMSRSystem(cfg)
    u = system.make_inputs(tensions=tensions)
    return linear.modal_analysis(system, u, point=linear.operating_point(system, u))


def array_bending_clamped(analysis: linear.ModalAnalysis) -> np.ndarray:
    """The arrays' symmetric (chordwise) bending frequencies as clamped plates (torsion dropped)."""
    s = analysis.point.system
    return analysis.arrays_clamped_hz[linear.chord_symmetry(s) > 0]


def frequencies(cfg: ModelConfig, tensions=None, *, analysis: linear.ModalAnalysis | None = None) -> dict:
    """The frequencies the paper quotes (Hz), first two of each."""
    a = modal(cfg, tensions) if analysis is None else analysis
    return {
        "arms": [m.frequency for m in a.symmetric_bending("arms")[:2]],
        "arrays_clamped": array_bending_clamped(a)[:2].tolist(),
        "arrays_free_base": [m.frequency for m in a.symmetric_bending("arrays")[:2]],
        "coupled_symmetric": [m.frequency for m in a.coupled if m.symmetry == "symmetric"
                              and m.tip_direction != "y" and m.deformation != "torsion"][:4],
    }


def linear_edge_response(cfg: ModelConfig, times: np.ndarray, tensions=None) -> np.ndarray:
    """Array 1 edge-middle deflection (m) of the full linear model (all modes of the free-floating
    system at the equilibrium, modal damping of the arrays) started from the same consistent
    initial velocity as the nonlinear simulation."""
    sim = prepared_simulation(cfg, tensions)
    s, u, point = sim.system, sim.inputs, sim.operating_point
    zero = np.zeros(s.n_q)
    M, C, _ = (x.toarray() for x in s.iteration_matrices(point.q, zero, zero, np.zeros(s.n_c), u))
    red = linear.reduce(s, point.q, point.lam, u)
    N = red.N
    Kr, Mr = red.K, red.M
    if np.abs(Kr - Kr.T).max() <= 1e-9 * np.abs(Kr).max():
        w2, R = sla.eigh(0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T))
        L = R
    else:  # follower cable loads: non-symmetric K*, use left and right eigenvectors
        w2, L, R = sla.eig(Kr, Mr, left=True, right=True)
        w2, L, R = np.real(w2), np.real(L), np.real(R)
    z0 = N.T @ sim.state.v
    Cr = N.T @ C @ N
    out = np.zeros_like(np.asarray(times, float))
    for i in range(len(w2)):
        if w2[i] <= (2 * np.pi * linear.RIGID_TOL_HZ) ** 2:
            continue
        li, ri = L[:, i], R[:, i]
        m_i = li @ Mr @ ri
        w = np.sqrt(w2[i])
        zeta = (li @ Cr @ ri) / m_i / (2 * w)
        wd = w * np.sqrt(max(1.0 - zeta**2, 0.0))
        amp = (li @ Mr @ z0) / m_i / wd
        out += s.edge_deflections(N @ ri)[0, 0] * amp * np.exp(-zeta * w * times) * np.sin(wd * times)
    return out


# ----- nonlinear simulation ----------------------------------------------------------------------
def prepared_simulation(cfg: ModelConfig, tensions=None) -> Simulation:
    """A simulation at t = 0 with the case's initial velocity; with ``tensions`` it starts from
    the equilibrium configuration under them (the paper's Fig. 19 set-up)."""
    sim = Simulation(cfg)
    if tensions is not None and np.any(tensions):
        sim.set_inputs(tensions=tensions)
        point = linear.operating_point(sim.system, sim.inputs)
        sim.start_from(point.q, sim.system.initial_velocities(point.q))
    else:
        point = linear.OperatingPoint(sim.system, sim.inputs, sim.state.q.copy(), np.zeros(sim.system.n_c))
    sim.operating_point = point  # the equilibrium the run starts from
    return sim


def simulate(cfg: ModelConfig, stop_time: float, *, tensions=None, output_interval: float = OUTPUT_INTERVAL,
             progress: bool = False) -> SimulationResult:
    return prepared_simulation(cfg, tensions).run(stop_time, output_interval, progress=progress)


def edge_amplitude(result: SimulationResult, window: float = WINDOW) -> float:
    """max |array[1].edge.middle| (m) over ``0 <= t <= window``."""
    e = result["array[1].edge.middle"]
    return float(np.abs(e[result.time <= window + 1e-9]).max())


def dominant_frequency(time: np.ndarray, signal: np.ndarray, f_max: float = 2.0) -> float:
    """Frequency (Hz) of the largest peak of the Hann-windowed, mean-removed spectrum below
    ``f_max``, zero-padded 16x and refined by a parabola through the peak's three bins."""
    x = (signal - signal.mean()) * np.hanning(signal.size)
    n = 16 * signal.size
    spec = np.abs(np.fft.rfft(x, n))
    f = np.fft.rfftfreq(n, time[1] - time[0])
    spec[(f <= 0.0) | (f > f_max)] = 0.0
    if not spec.any():  # a constant signal has no oscillation frequency
        return float("nan")
    k = int(np.argmax(spec))
    a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
    return float(f[k] + 0.5 * (a - c) / (a - 2 * b + c) * (f[1] - f[0]))


def rotation_angle_about(res: SimulationResult, axis: str) -> np.ndarray:
    """Continuous (unwrapped) base rotation angle (rad) about the inertial ``axis`` (x/y/z), for a
    rotation mostly about that axis: ``2 atan2(a_axis, a0)``."""
    a0 = res["base.quaternion.a0"]
    ak = res[f"base.quaternion.a{'xyz'.index(axis) + 1}"]
    return 2.0 * np.unwrap(np.arctan2(ak, a0))


def tips_mirror_error(res: SimulationResult, *, opposite: bool) -> float:
    """max over time of |tip 2 - mirror(tip 1)| (m): arms at +-y move alike (case a: tip 2 is tip 1
    mirrored in y) or oppositely (case b: mirrored in y and z, about the x axis)."""
    t1 = np.column_stack([res[f"arm[1].tip.position.{c}"] for c in "xyz"])
    t2 = np.column_stack([res[f"arm[2].tip.position.{c}"] for c in "xyz"])
    mirror = np.array([1.0, -1.0, -1.0 if opposite else 1.0])
    return float(np.linalg.norm(t2 - t1 * mirror, axis=1).max())


def module_bend_deg(point: linear.OperatingPoint, arm: int = 0, module: int = 0) -> float:
    """Angle (degrees) between the backbone tangent at the start and at the end of ``module``."""
    s = point.system
    ends = (0, *s.layout.module_end_nodes)
    a = [point.q[s.node_dofs[s.node(arm, ends[m])][3:7]] for m in (module, module + 1)]
    t0, t1 = (axis_e1(x) / np.linalg.norm(axis_e1(x)) for x in a)
    return float(np.degrees(np.arccos(np.clip(t0 @ t1, -1.0, 1.0))))


# ----- output helpers ----------------------------------------------------------------------------
def _write_csv(path: Path, columns: Mapping[str, tuple[np.ndarray, str]]) -> None:
    """``columns`` (name: (values, unit)) as a CSV: the names, a comment line with the units, the rows."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n][0], float) for n in names])
    header = ",".join(names) + "\n# " + ",".join(columns[n][1] for n in names)
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.10g")


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A CSV written by :func:`reproduce` (or a run of the cache) as ``{column: values}``."""
    path = Path(path)
    names = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {n: data[:, k] for k, n in enumerate(names)}


def _mpa(E: float) -> str:
    return f"{E / 1e6:g}MPa"


@dataclass
class _Run:
    label: str
    result: SimulationResult
    wall: float


def _simulate_job(cfg: ModelConfig, stop: float, tensions) -> tuple[SimulationResult, float]:
    """One simulation of the study and its wall time, in a worker process (:meth:`_Runner.prefetching`)."""
    t0 = time.perf_counter()
    result = simulate(cfg, stop, tensions=tensions)
    return result, time.perf_counter() - t0


class _Runner:
    """Runs each labelled simulation once; with ``cache_dir`` the results are also kept as CSV
    files named by a hash of (configuration, tensions, stop time), so an interrupted
    ``reproduce`` resumes without re-running finished simulations.  :meth:`prefetching` runs a
    study's simulations in parallel processes; a label asked for later with another
    configuration than it ran with is an error, never a stale result."""

    def __init__(self, stop: float, progress: bool, cache_dir: str | Path | None = None, total: int = 0):
        self.stop, self.progress, self.runs, self.total = stop, progress, {}, total
        self.cache = Path(cache_dir) if cache_dir is not None else None
        self._keys: dict[str, str] = {}  # label -> the key of the configuration it ran with
        self._pending: dict[str, tuple[Future, str]] = {}  # label -> (its run in a worker, its key)
        self._finished = 0  # runs done, cached ones included (progress messages)
        self._lock = threading.Lock()

    def _key(self, cfg: ModelConfig, tensions) -> str:
        return json.dumps([config_mod.to_dict(cfg), None if tensions is None else np.asarray(tensions).tolist(),
                           self.stop, OUTPUT_INTERVAL], sort_keys=True, default=str)

    def _cache_file(self, key: str) -> Path | None:
        if self.cache is None:
            return None
        return self.cache / f"run_{hashlib.sha1(key.encode()).hexdigest()[:16]}.csv"

    def __call__(self, label: str, cfg: ModelConfig, tensions=None) -> SimulationResult:
        key = self._key(cfg, tensions)
        if label in self._pending:  # running in a worker (:meth:`prefetching`): wait for it, only
            self._collect(label)
        if label in self.runs:
            if self._keys[label] != key:
                raise RuntimeError(f"paper study: the run {label!r} was asked for with two configurations")
            return self.runs[label].result
        if not self._load(label, key):
            if self.progress:
                self._say(f"[paper {self._finished + 1}/{self.total}] {label}: simulating 0-{self.stop:g} s ...")
            t0 = time.perf_counter()
            res = simulate(cfg, self.stop, tensions=tensions)
            self._store(label, key, res, time.perf_counter() - t0)
            self._announce(label, res, self.runs[label].wall)
        return self.runs[label].result

    @contextlib.contextmanager
    def prefetching(self, planned: Mapping[str, tuple[ModelConfig, object]], workers: int):
        """Run the ``planned`` simulations (label -> (configuration, tensions)) that are not done or
        cached yet in ``workers`` processes at once, in ``planned``'s order, while the body of the
        ``with`` runs in this process.  A run the body asks for waits for that run only (the body
        works on the results as they come); all are stored when the body ends; if it raises, the
        runs not started are cancelled.  ``workers <= 1``: nothing here, each runs when it is asked
        for.  The results are the same as in this process, bit for bit."""
        pending = {label: (cfg, tensions, self._key(cfg, tensions)) for label, (cfg, tensions) in planned.items()}
        pending = {label: job for label, job in pending.items()
                   if label not in self.runs and not self._load(label, job[2])}
        workers = min(workers, len(pending))
        if workers <= 1:
            yield
            return
        compiled.load()  # compiled (the first time) here, once: the workers load it from the cache
        if self.progress:
            self._say(f"[paper] {len(pending)} simulations of 0-{self.stop:g} s in {workers} processes ...")
        # spawn: a fresh interpreter per worker (no forked threads or locks of this process)
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for label, (cfg, tensions, key) in pending.items():
                future = pool.submit(_simulate_job, cfg, self.stop, tensions)
                future.add_done_callback(functools.partial(self._on_done, label))
                self._pending[label] = (future, key)
            try:
                yield
                for label in list(self._pending):
                    self._collect(label)
            finally:
                for future, _ in self._pending.values():
                    future.cancel()
                self._pending.clear()

    def _collect(self, label: str) -> None:
        """Store the run of ``label`` from its worker, once it has finished."""
        future, key = self._pending.pop(label)
        self._store(label, key, *future.result())

    def _on_done(self, label: str, future: Future) -> None:
        """Progress message of a worker's run when it finishes (called in the pool's thread)."""
        if future.cancelled() or future.exception() is not None:
            return
        self._announce(label, *future.result())

    def _announce(self, label: str, res: SimulationResult, wall: float) -> None:
        with self._lock:
            self._finished += 1
            if self.progress:
                self._say(f"[paper {self._finished}/{self.total}] {label}: done in {wall:.0f} s wall, "
                          f"edge amplitude {1e3 * edge_amplitude(res, self.stop):.2f} mm")

    def _load(self, label: str, key: str) -> bool:
        """Take the run from the cache folder, if it holds it."""
        cached = self._cache_file(key)
        if cached is None or not cached.is_file():
            return False
        data = read_csv(cached)
        names = [n for n in data if n != "time"]
        res = SimulationResult(names, data["time"], np.column_stack([data[n] for n in names]))
        wall = float(json.loads(cached.with_suffix(".json").read_text())["wall_s"])
        self.runs[label], self._keys[label] = _Run(label, res, wall), key
        with self._lock:
            self._finished += 1  # a run done before: the progress count includes it
        return True

    def _store(self, label: str, key: str, res: SimulationResult, wall: float) -> None:
        self.runs[label], self._keys[label] = _Run(label, res, wall), key
        cached = self._cache_file(key)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            res.to_csv(cached)
            cached.with_suffix(".json").write_text(json.dumps({"label": label, "wall_s": wall}))

    @staticmethod
    def _say(text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def linear(self, label: str, cfg: ModelConfig, times: np.ndarray, tensions=None) -> np.ndarray:
        """:func:`linear_edge_response` (m), cached by label."""
        key = ("linear", label)
        if key not in self.runs:
            self.runs[key] = linear_edge_response(cfg, times, tensions)
        return self.runs[key]


# ----- figures -------------------------------------------------------------------------------------
# Drawn by cmsr plot's machinery (plots.plot_panels): every value in SI units, shown in the unit
# its size asks for; the CSV of a figure is read back from its lines (:func:`columns`).
WIDTH = 7.0  # in
PANEL_HEIGHT = 1.9  # in


def base_figure(res: SimulationResult, title: str):
    """Figs. 9 and 12: displacement of the base centroid and the base quaternion."""
    return plot_panels(res.time, [
        Panel("Base centroid", "m", [Curve(f"base.position.{c}", c, res[f"base.position.{c}"]) for c in "xyz"],
              title="(a) displacement"),
        Panel("Base quaternion", "-", [Curve(f"base.quaternion.a{k}", f"a{k}", res[f"base.quaternion.a{k}"])
                                       for k in range(4)], title="(b) attitude")],
        title=title, width=WIDTH, panel_height=PANEL_HEIGHT)


def tips_figure(res: SimulationResult, title: str, n_arms: int):
    """Figs. 10 and 13: the coordinates of the arm tips, one panel per coordinate."""
    return plot_panels(res.time, [
        Panel(f"Tip {c}", "m", [Curve(f"arm[{i}].tip.position.{c}", f"arm {i}", res[f"arm[{i}].tip.position.{c}"])
                                for i in range(1, n_arms + 1)], title=f"({'abc'[k]}) {c}")
        for k, c in enumerate("xyz")], title=title, width=WIDTH, panel_height=PANEL_HEIGHT)


def edge_figure(time: np.ndarray, cases: Sequence[tuple[str, np.ndarray, np.ndarray, str]], title: str):
    """Figs. 14 and 19: array 1's edge deflection (m), nonlinear and linear (all modes), one panel
    per ``(case, nonlinear, linear, panel title)``."""
    return plot_panels(time, [
        Panel("Edge deflection", "m", [Curve(f"edge@{case}", "nonlinear", edge),
                                       Curve(f"edge_linear@{case}", "linear (all modes)", lin)], title=panel_title)
        for case, edge, lin, panel_title in cases], title=title, width=WIDTH, panel_height=PANEL_HEIGHT)


ENERGY_PARTS = {"B": "B (base)", "S": "S (arrays)", "M": "M (arms)", "C": "C (total)"}


def energy_parts(res: SimulationResult) -> dict[str, np.ndarray]:
    """The energies of Fig. 15 (J) by :data:`ENERGY_PARTS` letter."""
    return {"B": res["energy.base"], "S": res["energy.arrays.kinetic"] + res["energy.arrays.elastic"],
            "M": res["energy.arms.kinetic"] + res["energy.arms.strain"], "C": res["energy.total"]}


def energy_figure(time: np.ndarray, parts: Mapping[str, Mapping[str, np.ndarray]], title: str):
    """Fig. 15: :func:`energy_parts` per case (``"45MPa"``: parts), one panel per case."""
    return plot_panels(time, [
        Panel("Energy", "J", [Curve(f"{p}@{case}", ENERGY_PARTS[p], v) for p, v in by_part.items()],
              title=f"({'ab'[k]}) E = {case.removesuffix('MPa')} MPa")
        for k, (case, by_part) in enumerate(parts.items())], title=title, width=WIDTH, panel_height=PANEL_HEIGHT)


def share_figure(time: np.ndarray, shares: Mapping[str, np.ndarray], title: str):
    """Fig. 16: the arrays' share of the total energy (%) per case."""
    return plot_panels(time, [Panel("Arrays / total energy", "%", [
        Curve(f"array_share@{case}", f"E = {case.removesuffix('MPa')} MPa", v) for case, v in shares.items()])],
        title=title, width=WIDTH, panel_height=PANEL_HEIGHT + 0.4)


def sweep_edges_figure(time: np.ndarray, edges: Mapping[str, tuple[np.ndarray, str]], title: str):
    """Fig. 17: array 1's edge deflection (m) per modulus (``case: (edge, panel title)``), three
    panels a row, one scale."""
    return plot_panels(time, [Panel("Edge deflection", "m", [Curve(f"edge@{case}", case, edge)], title=panel_title)
                              for case, (edge, panel_title) in edges.items()],
                       title=title, columns=3, width=1.35 * WIDTH, panel_height=1.35, same_scale=True)


def amplitude_figure(f2: np.ndarray, amplitude: np.ndarray, amplitude_linear: np.ndarray, f_array: float,
                     title: str):
    """Fig. 18: the edge amplitude (m) of the nonlinear and the linear model versus the arms'
    second symmetric frequency (Hz), with the arrays' clamped first frequency."""
    fig = plot_panels(f2, [Panel("Edge amplitude", "m", [Curve("amplitude", "nonlinear simulation", amplitude),
                                                         Curve("amplitude_linear", "linear model (all modes)",
                                                               amplitude_linear)], markers=True)],
                      xlabel="Arms' second symmetric bending frequency (Hz)", title=title, width=WIDTH,
                      panel_height=PANEL_HEIGHT + 1.0)
    ax = fig.axes[0]
    with style():
        ax.axvline(f_array, color="0.4", ls=":", label=f"arrays' clamped f1 = {f_array:.3f} Hz")
        legend(ax)
        fig.tight_layout()
    return fig


def _column_name(gid: str, unit: str) -> str:
    """A drawn curve's CSV column: an output name as it is (its unit is in the units row), a
    derived curve with its unit in the name (``edge@45MPa`` in mm -> ``edge_mm@45MPa``)."""
    quantity, at, case = gid.partition("@")
    if "." in quantity:
        return gid
    return f"{quantity}_{'percent' if unit == '%' else unit}{at}{case}"


def columns(fig, x_name: str = "time", x_unit: str = "s") -> dict[str, tuple[np.ndarray, str]]:
    """The curves ``fig`` shows, as CSV columns ``{name: (values, unit)}`` in the figure's units:
    the abscissa first, then every line with a ``gid`` (reference lines have none)."""
    lines = [(ax, line) for ax in fig.axes for line in ax.lines if line.get_gid()]
    cols = {x_name: (np.asarray(lines[0][1].get_xdata()), x_unit)}
    for ax, line in lines:
        cols[_column_name(line.get_gid(), ax.cmsr_unit)] = (np.asarray(line.get_ydata()), ax.cmsr_unit)
    return cols


def _save(fig, out: Path, stem: str, cols: Mapping[str, tuple[np.ndarray, str]]) -> None:
    save(fig, out / f"{stem}.png", DPI)
    _write_csv(out / f"{stem}.csv", cols)


class _Study:
    """The paper's Sec. 5 studies, one method per figure group, sharing the runs, the
    configurations per modulus and the summary."""

    def __init__(self, out_dir, quick: bool, progress: bool, sweep_E, cache_dir):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.t_start = time.perf_counter()
        stop = QUICK_STOP if quick else WINDOW
        sweep = tuple(sweep_E) if sweep_E is not None else (QUICK_SWEEP_E if quick else SWEEP_E)
        self.sweep = tuple(sorted(set(sweep) | {E_MAIN, E_STIFF}))
        self.base_cfg = load()
        self.cfg = {E: config_mod.with_overrides(self.base_cfg, {"arm.backbone.E": float(E)}) for E in self.sweep}
        self.T50 = tension_table(self.cfg[E_MAIN])
        # the sweep (with 45/120 MPa), case b, 50 N at three tolerances, the two reduced excitations
        self.planned = self._simulations()
        self.run = _Runner(stop, progress, cache_dir, total=len(self.planned))
        self.summary: dict = {"quick": quick, "window_s": stop, "model": str(model_path()),
                              "initial_tip_velocity": list(self.base_cfg.arm.initial_tip_velocity),
                              "routing_radius_m": self.base_cfg.arm.routing_radius,
                              "array_mesh": [self.base_cfg.array.elements_span, self.base_cfg.array.elements_chord],
                              "array_modes": self.base_cfg.array.n_modes,
                              "tension_50N": {"cable_index": TENSION_50N_CABLE, "tension_N": TENSION_50N}}

    def _simulations(self) -> dict[str, tuple[ModelConfig, np.ndarray | None]]:
        """Every nonlinear simulation of the study: label -> (configuration, cable tensions), the
        longest first (the parallel workers take them in this order, so that none is left with a
        long run at the end): the 50 N runs (taut cables, 1.2-2x the others' wall time), case (b),
        then the rest."""
        main = self.cfg[E_MAIN]
        runs = {f"case a, {_mpa(E_MAIN)}, 50 N": (main, self.T50)}
        for tol in TOLERANCES_50N:
            runs[f"case a, {_mpa(E_MAIN)}, 50 N, tolerance {tol:g}"] = (
                config_mod.with_overrides(main, {"solver.tolerance": tol}), self.T50)
        opposite = config_mod.with_overrides(main, {"arm.initial_velocity_pattern": "opposite"})
        runs[f"case b, {_mpa(E_MAIN)}"] = (opposite, None)
        runs.update({f"case a, {_mpa(E)}": (self.cfg[E], None) for E in self.sweep})
        v = (np.asarray(self.base_cfg.arm.initial_tip_velocity) * EXCITATION_SCALE).tolist()
        for E in (E_MAIN, E_STIFF):
            runs[f"case a, {_mpa(E)}, excitation x{EXCITATION_SCALE:g}"] = (
                config_mod.with_overrides(self.cfg[E], {"arm.initial_tip_velocity": v}), None)
        return runs

    def simulation(self, label: str) -> SimulationResult:
        """The result of one of :meth:`_simulations`."""
        return self.run(label, *self.planned[label])

    def prefetching(self, workers: int):
        """Run every simulation of the study in ``workers`` processes at once while the ``with``
        body runs here (:meth:`_Runner.prefetching`)."""
        return self.run.prefetching(self.planned, workers)

    def save(self, fig, stem: str, cols: Mapping[str, tuple[np.ndarray, str]] | None = None) -> None:
        """``stem.png`` and ``stem.csv``: the figure and its curves (default: :func:`columns`)."""
        _save(fig, self.out, stem, columns(fig) if cols is None else cols)

    def table4(self) -> None:
        """The frequencies (Table 4 and the printed ones), also at the 50 N equilibrium."""
        self.analyses = {E: modal(self.cfg[E]) for E in self.sweep}  # also the beating predictor's at 45 MPa
        self.freqs = {E: frequencies(self.cfg[E], analysis=a) for E, a in self.analyses.items()}
        self.a50 = modal(self.cfg[E_MAIN], self.T50)
        self.summary["frequencies_hz"] = {_mpa(E): self.freqs[E] for E in self.sweep}
        self.summary["frequencies_hz_45MPa_50N"] = frequencies(self.cfg[E_MAIN], analysis=self.a50)
        rows = [(E / 1e6, *self.freqs[E]["arms"][:2], *self.freqs[E]["arrays_clamped"][:2]) for E in self.sweep]
        _write_csv(self.out / "table4.csv", {
            "E_MPa": ([r[0] for r in rows], "MPa"), "arm_f1_hz": ([r[1] for r in rows], "Hz"),
            "arm_f2_hz": ([r[2] for r in rows], "Hz"), "array_clamped_f1_hz": ([r[3] for r in rows], "Hz"),
            "array_clamped_f2_hz": ([r[4] for r in rows], "Hz")})
        md = ["| E (MPa) | arm f1 (Hz) | arm f2 (Hz) | array f1 (Hz) | array f2 (Hz) |", "|---|---|---|---|---|"]
        md += [f"| {r[0]:g} | {r[1]:.4f} | {r[2]:.4f} | {r[3]:.4f} | {r[4]:.4f} |" for r in rows]
        (self.out / "table4.md").write_text(
            "Natural frequencies of the first two symmetric bending modes of the arms (free-floating base, "
            "arrays held rigid) and of the arrays (clamped plates) versus the backbone modulus E.\n\n"
            + "\n".join(md) + "\n")

    def cases_a_and_b(self) -> SimulationResult:
        """Figs. 9, 10, 12, 13: base and tips in case (a) (arms alike) and (b) (opposite), 45 MPa."""
        n_arms, E = self.base_cfg.arm.count, f"E = {E_MAIN / 1e6:g} MPa"
        ra = self.simulation(f"case a, {_mpa(E_MAIN)}")
        self.save(base_figure(ra, f"Fig. 9  Case (a), arms alike, {E}: the base"), "fig09_case_a_base")
        self.save(tips_figure(ra, f"Fig. 10  Case (a), {E}: the arm tips", n_arms), "fig10_case_a_tips")
        rb = self.simulation(f"case b, {_mpa(E_MAIN)}")
        self.save(base_figure(rb, f"Fig. 12  Case (b), arms opposite, {E}: the base"), "fig12_case_b_base")
        self.save(tips_figure(rb, f"Fig. 13  Case (b), {E}: the arm tips", n_arms), "fig13_case_b_tips")
        pitch, roll = rotation_angle_about(ra, "y"), rotation_angle_about(rb, "x")
        self.summary["motion"] = {
            "case a": {"base_z_final_m": float(ra["base.position.z"][-1]),
                       "base_x_range_m": [float(ra["base.position.x"].min()), float(ra["base.position.x"].max())],
                       "base_pitch_max_deg": float(np.degrees(np.abs(pitch).max())),
                       "base_pitch_final_deg": float(np.degrees(pitch[-1])),
                       "tip_x_range_m": [float(ra["arm[1].tip.position.x"].min()),
                                         float(ra["arm[1].tip.position.x"].max())],
                       "tips_mirror_error_m": tips_mirror_error(ra, opposite=False)},
            "case b": {"base_x_final_m": float(rb["base.position.x"][-1]),
                       "base_z_max_abs_m": float(np.abs(rb["base.position.z"]).max()),
                       "base_roll_max_deg": float(np.degrees(np.abs(roll).max())),
                       "tips_mirror_error_m": tips_mirror_error(rb, opposite=True)}}
        return ra

    def edge_vibration(self, ra: SimulationResult) -> SimulationResult:
        """Fig. 14: the arrays' edge vibration at 45 and 120 MPa, nonlinear and linear."""
        rs = self.simulation(f"case a, {_mpa(E_STIFF)}")
        amps, cases = {}, []
        for k, (E, res) in enumerate(((E_MAIN, ra), (E_STIFF, rs))):
            e = res["array[1].edge.middle"]
            lin = self.run.linear(_mpa(E), self.cfg[E], res.time)
            amps[E] = (float(np.abs(1e3 * e).max()), float(np.abs(1e3 * lin).max()))
            paper = PAPER["edge_amplitude_mm_45MPa" if E == E_MAIN else "edge_amplitude_mm_120MPa"]
            cases.append((_mpa(E), e, lin, f"({'ab'[k]}) E = {E / 1e6:g} MPa: amplitude {amps[E][0]:.1f} mm "
                                           f"(the paper prints {paper} mm)"))
        self.save(edge_figure(ra.time, cases, "Fig. 14  Array edge vibration (array 1, edge middle)"),
                  "fig14_edge_vibration")
        self.summary["edge_amplitude_mm"] = {_mpa(E): {"nonlinear": a[0], "linear": a[1]} for E, a in amps.items()}
        self.summary["dominant_frequency_hz"] = {_mpa(E): {
            "edge": dominant_frequency(res.time, res["array[1].edge.middle"]),
            "base_pitch_rate": dominant_frequency(res.time, res["base.angular_velocity.y"])}
            for E, res in ((E_MAIN, ra), (E_STIFF, rs))}
        v0 = prepared_simulation(self.cfg[E_MAIN]).state.v
        pairs = [p for p in beating.predict(self.analyses[E_MAIN], v0) if p.edge_amplitude is not None]
        self.summary["beating_predictor_mm_45MPa"] = 1e3 * max((abs(p.edge_amplitude) for p in pairs), default=0.0)
        return rs

    def excitation_scaling(self) -> None:
        """Case (a) at 45 and 120 MPa with the initial tip velocity scaled by :data:`EXCITATION_SCALE`:
        a linear response scales with it, a cubic (superharmonic) one with its cube."""
        v = np.asarray(self.base_cfg.arm.initial_tip_velocity) * EXCITATION_SCALE
        out = {"scale": EXCITATION_SCALE, "initial_tip_velocity": v.tolist()}
        for E in (E_MAIN, E_STIFF):
            label = f"case a, {_mpa(E)}, excitation x{EXCITATION_SCALE:g}"
            res, cfg = self.simulation(label), self.planned[label][0]
            lin = self.run.linear(f"{_mpa(E)}, excitation x{EXCITATION_SCALE:g}", cfg, res.time)
            out[_mpa(E)] = {"nonlinear": 1e3 * edge_amplitude(res, self.run.stop),
                            "linear": float(1e3 * np.abs(lin).max())}
        self.summary["excitation_scaling_mm"] = out

    def energies(self, ra: SimulationResult, rs: SimulationResult) -> None:
        """Figs. 15 and 16: energies of base, arrays, arms and total, and the arrays' share."""
        parts, shares = {}, {}
        for E, res in ((E_MAIN, ra), (E_STIFF, rs)):
            parts[_mpa(E)] = energy_parts(res)
            shares[_mpa(E)] = 100.0 * parts[_mpa(E)]["S"] / res["energy.total"]
            e_tot = res["energy.total"]
            self.summary.setdefault("energy", {})[_mpa(E)] = {
                "total_initial_J": float(e_tot[0]), "total_final_J": float(e_tot[-1]),
                "array_share_max_percent": float(shares[_mpa(E)].max()),
                "base_max_J": float(parts[_mpa(E)]["B"].max()), "arms_max_J": float(parts[_mpa(E)]["M"].max())}
        self.save(energy_figure(ra.time, parts, "Fig. 15  Energy of base, arrays, arms and total"), "fig15_energy")
        self.save(share_figure(ra.time, shares, "Fig. 16  Share of the arrays in the total energy"),
                  "fig16_array_energy_share")

    def modulus_sweep(self) -> None:
        """Figs. 17 and 18: edge vibration and amplitude versus the arms' second frequency (E sweep)."""
        sweep, run = self.sweep, self.run
        results = {E: self.simulation(f"case a, {_mpa(E)}") for E in sweep}
        edges, amp_nl, amp_lin = {}, [], []
        for E, res in results.items():
            e = res["array[1].edge.middle"]
            edges[_mpa(E)] = (e, f"E = {E / 1e6:g} MPa, f2 = {self.freqs[E]['arms'][1]:.3f} Hz")
            amp_nl.append(float(np.abs(1e3 * e).max()))
            amp_lin.append(float(np.abs(1e3 * run.linear(_mpa(E), self.cfg[E], res.time)).max()))
        self.save(sweep_edges_figure(results[sweep[0]].time, edges, "Fig. 17  Array edge vibration versus the "
                                     "arms' second symmetric frequency f2"), "fig17_edge_vs_frequency")
        f2s = [self.freqs[E]["arms"][1] for E in sweep]
        fig = amplitude_figure(np.array(f2s), 1e-3 * np.array(amp_nl), 1e-3 * np.array(amp_lin),
                               self.freqs[E_MAIN]["arrays_clamped"][0], "Fig. 18  Amplitude of the arrays' edge")
        self.save(fig, "fig18_amplitude_vs_frequency",
                  {"E_MPa": ([E / 1e6 for E in sweep], "MPa"), **columns(fig, "arm_f2_hz", "Hz")})
        self.summary["sweep"] = [{"E_MPa": E / 1e6, "arm_f2_hz": f, "amplitude_mm": a, "amplitude_linear_mm": b}
                                 for E, f, a, b in zip(sweep, f2s, amp_nl, amp_lin, strict=True)]

    def tension_case(self, ra: SimulationResult) -> None:
        """Fig. 19: 50 N constant cable tension (from its equilibrium) against 0 N."""
        r50 = self.simulation(f"case a, {_mpa(E_MAIN)}, 50 N")
        cases = self.summary.setdefault("tension_case", {})
        panels = []
        for k, (lab, res, T) in enumerate((("0 N", ra, None), ("50 N", r50, self.T50))):
            e = res["array[1].edge.middle"]
            label = _mpa(E_MAIN) if T is None else f"{_mpa(E_MAIN)}, {lab}"
            lin = self.run.linear(label, self.cfg[E_MAIN], res.time, T)
            cases[lab] = {"amplitude_mm": float(np.abs(1e3 * e).max()),
                          "amplitude_linear_mm": float(np.abs(1e3 * lin).max())}
            panels.append((lab.replace(" ", ""), e, lin,
                           f"({'ab'[k]}) cable tension {lab}: amplitude {cases[lab]['amplitude_mm']:.1f} mm"))
        self.save(edge_figure(ra.time, panels, f"Fig. 19  Array edge vibration with constant cable tension, "
                                               f"E = {E_MAIN / 1e6:g} MPa"), "fig19_tension_50N")
        cases["equilibrium_tip_position_m"] = self.a50.point.q[self.a50.point.system.tip_dofs(0)[:3]].tolist()
        cases["module1_bend_deg"] = module_bend_deg(self.a50.point)
        by_tol = {f"{self.base_cfg.solver.tolerance:g}": cases["50 N"]["amplitude_mm"]}
        for tol in TOLERANCES_50N:
            res = self.simulation(f"case a, {_mpa(E_MAIN)}, 50 N, tolerance {tol:g}")
            by_tol[f"{tol:g}"] = 1e3 * edge_amplitude(res, self.run.stop)
        cases["amplitude_mm_by_newton_tolerance"] = by_tol

    def routing_radius_sweep(self, quick: bool) -> None:
        """The 50 N equilibrium's first two arm frequencies and module 1 bend versus the cable
        routing radius (the paper does not print the radius)."""
        rows = []
        for radius in (ROUTING_RADII[::2] if quick else ROUTING_RADII):
            cfg = config_mod.with_overrides(self.cfg[E_MAIN], {"arm.routing_radius": radius})
            a = modal(cfg, tension_table(cfg))
            rows.append({"radius_mm": 1e3 * radius, "arm_hz": frequencies(cfg, analysis=a)["arms"],
                         "module1_bend_deg": module_bend_deg(a.point)})
        self.summary["routing_radius_sweep"] = rows

    def finish(self) -> dict:
        self.summary["timings_s"] = {r.label: r.wall for r in self.run.runs.values() if isinstance(r, _Run)}
        self.summary["total_wall_s"] = time.perf_counter() - self.t_start
        self.summary["date"] = time.strftime("%Y-%m-%d", time.gmtime())
        self.summary["host"] = machine()
        (self.out / "summary.json").write_text(json.dumps(self.summary, indent=2, default=float) + "\n")
        return self.summary


def reproduce(out_dir: str | Path, *, quick: bool = False, progress: bool = True,
              sweep_E: Sequence[float] | None = None, cache_dir: str | Path | None = None,
              workers: int | None = None) -> dict:
    """Regenerate every figure/table file (see :data:`FIGURES`, :data:`TABLES`) in ``out_dir``;
    returns (and writes as ``summary.json``) the numbers quoted in docs/paper_reproduction.md.
    ``workers``: simulations run at once, each in a worker process (default: one per available core;
    1: one after the other in this process); the results do not depend on it."""
    with style():  # the figures' style is that of cmsr plot / snapshot
        study = _Study(out_dir, quick, progress, sweep_E, cache_dir)
        # the linear analyses first, then each figure as soon as its runs are done (roughly in the
        # order in which they finish), here while the workers simulate the rest
        with study.prefetching(available_cores() if workers is None else workers):
            study.table4()
            study.routing_radius_sweep(quick)
            case_a = study.cases_a_and_b()
            study.tension_case(case_a)
            stiff = study.edge_vibration(case_a)
            study.energies(case_a, stiff)
            study.modulus_sweep()
            study.excitation_scaling()
        return study.finish()
