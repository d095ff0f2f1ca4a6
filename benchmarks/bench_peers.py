"""Peer benchmark: one shared beam, side by side with Exudyn and PyElastica in one run.

The case: a cantilever, L = 0.5 m, circular section d = 10 mm, E = 45 MPa, nu = 0.4, rho = 1200 kg/m3,
a 0.05 kg tip point mass, clamped root, no gravity, released straight with the transverse velocity
v(s) = 0.2 m/s s/L along z (cross-sections turning at dv/ds = 0.2/L rad/s about -y).  It is simulated
for 10 s (--stop-time) with

* cmsr-fmu: models/cantilever_arm.toml (16 elements), generalized-alpha, h = 5 ms, rho_inf = 1;
* Exudyn: 16 ObjectBeamGeometricallyExact elements (shear-deformable, Lie-group rigid-body nodes),
  generalized-alpha with spectral radius 1, h = 5 ms;
* PyElastica: a CosseratRod of 32 elements, PositionVerlet with the largest stable step, found by
  bisection on the number of steps per 5 ms output.

Every row gives the wall time of building the model and integrating it (median of the repeats, which
run in rounds of one run of each peer in turn, after one untimed run of each: imports, numba's
compilation and a process's one-time loading excluded), steps/s, the real-time factor and the first two bending
frequencies fitted to the tip z history, against the Euler-Bernoulli tip-mass frequency equation.
The script limits OpenMP, BLAS and numba to one thread unless these variables are set:

    pip install -e ".[bench]"
    python benchmarks/bench_peers.py [--repeats 5] [--stop-time 10] [--only cmsr,exudyn,elastica]
        [--json results.json]
"""

# the thread limits must be in place before numpy is imported, hence the imports below the loop
# ruff: noqa: E402
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import datetime
import importlib.util
import json
import math
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, least_squares

MODEL = Path(__file__).resolve().parent.parent / "models" / "cantilever_arm.toml"

# ----- the shared case ------------------------------------------------------------------------------------
LENGTH = 0.5  # m
DIAMETER = 0.010  # m
YOUNG = 45e6  # Pa
POISSON = 0.4
DENSITY = 1200.0  # kg/m3
TIP_MASS = 0.05  # kg
TIP_SPEED = 0.2  # m/s, initial transverse (z) velocity of the tip; linear in arc length
STEP = 0.005  # s: the implicit step and the output interval of every peer
ELEMENTS = 16
ELEMENTS_ELASTICA = 32

AREA = math.pi * DIAMETER**2 / 4
INERTIA = math.pi * DIAMETER**4 / 64  # second moment of area; polar moment 2 I
SHEAR = YOUNG / (2 * (1 + POISSON))
K_SHEAR = 6 * (1 + POISSON) / (7 + 6 * POISSON)  # Cowper's shear correction of a solid circle (Exudyn)
OMEGA0 = TIP_SPEED / LENGTH  # rad/s, initial angular velocity of the sections, about -y

INSTALL = {"cmsr": "pip install -e .", "exudyn": "pip install exudyn", "elastica": "pip install pyelastica"}
LABELS = {"cmsr": "cmsr-fmu", "exudyn": "Exudyn", "elastica": "PyElastica"}


# ----- reference and frequency estimation -----------------------------------------------------------------
def reference_frequencies(count: int = 2) -> list[float]:
    """Euler-Bernoulli cantilever with a tip point mass: the first ``count`` roots of
    1 + cos(bL) cosh(bL) + mu bL (cos(bL) sinh(bL) - sin(bL) cosh(bL)) = 0, mu = m_tip / (rho A L)."""
    mu = TIP_MASS / (DENSITY * AREA * LENGTH)

    def equation(x):
        return 1 + np.cos(x) * np.cosh(x) + mu * x * (np.cos(x) * np.sinh(x) - np.sin(x) * np.cosh(x))

    grid = np.linspace(0.1, 20.0, 4000)
    values = equation(grid)
    roots = [brentq(equation, a, b) for a, b, fa, fb in zip(grid, grid[1:], values, values[1:], strict=False)
             if fa * fb < 0][:count]
    return [x**2 / (2 * math.pi * LENGTH**2) * math.sqrt(YOUNG * INERTIA / (DENSITY * AREA)) for x in roots]


def timoshenko_shift(f: float) -> float:
    """Estimated relative frequency shift of a mode of frequency ``f`` from shear and rotary inertia,
    -(beta r)^2 (1 + E / (k G)) / 2 with the Euler-Bernoulli wavenumber beta, r = d/4, Cowper's k."""
    beta_sq = 2 * math.pi * f / math.sqrt(YOUNG * INERTIA / (DENSITY * AREA))
    return -0.5 * beta_sq * (DIAMETER / 4) ** 2 * (1 + YOUNG / (K_SHEAR * SHEAR))


def _spectrum_peak(t: np.ndarray, z: np.ndarray, f_min: float, f_max: float, padding: int = 16) -> float:
    """Peak of the Hann-windowed, zero-padded spectrum in (f_min, f_max), refined by a parabola through
    the log magnitudes of the three bins around it."""
    n = len(z)
    spectrum = np.abs(np.fft.rfft((z - z.mean()) * np.hanning(n), padding * n))
    freqs = np.fft.rfftfreq(padding * n, t[1] - t[0])
    window = np.flatnonzero((freqs > f_min) & (freqs < f_max))
    i = int(np.clip(window[np.argmax(spectrum[window])], 1, len(freqs) - 2))
    a, b, c = np.log(spectrum[i - 1:i + 2] + 1e-300)
    return float(freqs[i] + 0.5 * (a - c) / (a - 2 * b + c) * (freqs[1] - freqs[0]))


def _harmonic_residual(freqs, t: np.ndarray, z: np.ndarray, amplitudes: list | None = None) -> np.ndarray:
    """Residual of the least-squares fit of z by a constant plus a sine and a cosine at each frequency
    (the amplitudes enter linearly and are eliminated)."""
    columns = [np.ones_like(t)]
    for f in freqs:
        columns += [np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)]
    basis = np.column_stack(columns)
    coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
    if amplitudes is not None:
        amplitudes.extend(np.hypot(coef[1::2], coef[2::2]))
    return basis @ coef - z


def bending_frequencies(t: np.ndarray, z: np.ndarray) -> dict:
    """First two bending frequencies of the tip z history: spectral peaks as starting values, then a
    two-mode harmonic least-squares fit (the second mode is weakly excited, so the fit, not the
    0.1 Hz bin of a 10 s record, sets its resolution).  Returns the frequencies, their standard errors
    from the fit covariance and the amplitude of mode 2 relative to mode 1."""
    f1 = least_squares(_harmonic_residual, [_spectrum_peak(t, z, 0.0, 0.5 / (t[1] - t[0]))], args=(t, z)).x[0]
    f2 = _spectrum_peak(t, _harmonic_residual([f1], t, z), 5 * f1, 20 * f1)
    fit = least_squares(_harmonic_residual, [f1, f2], args=(t, z))
    dof = max(1, len(t) - 5 - len(fit.x))
    cov = np.linalg.pinv(fit.jac.T @ fit.jac) * (2 * fit.cost / dof)
    amplitudes: list = []
    _harmonic_residual(fit.x, t, z, amplitudes)
    return {"f1": float(fit.x[0]), "f2": float(fit.x[1]), "f1_sd": float(math.sqrt(cov[0, 0])),
            "f2_sd": float(math.sqrt(cov[1, 1])), "mode2_ratio": float(amplitudes[1] / amplitudes[0])}


# ----- one run of each peer: build the model, integrate, return the tip z history --------------------------
@dataclass
class Run:
    time: np.ndarray
    tip_z: np.ndarray
    steps: int
    newton_per_step: float | None = None


def run_cmsr(stop_time: float) -> Run:
    from cmsr_fmu import config
    from cmsr_fmu.simulation import Simulation

    sim = Simulation(config.load(MODEL, {"solver.rho_inf": 1.0}))
    result = sim.run(stop_time, STEP, progress=False)
    return Run(result.time, result["arm[1].tip.position.z"], sim.steps_taken,
               float(np.mean(result["solver.iterations"][1:])))


def run_exudyn(stop_time: float) -> Run:
    import exudyn as exu
    from exudyn.itemInterface import (
        GenericJoint,
        MarkerBodyRigid,
        MarkerNodeRigid,
        NodeRigidBodyRotVecLG,
        ObjectBeamGeometricallyExact,
        ObjectGround,
        ObjectMassPoint,
        SensorNode,
        VBeam3D,
        VGenericJoint,
        VMassPoint,
        VSensorNode,
    )

    system = exu.SystemContainer()
    mbs = system.AddSystem()
    section = exu.BeamSection()
    section.stiffnessMatrix = np.diag([YOUNG * AREA, K_SHEAR * SHEAR * AREA, K_SHEAR * SHEAR * AREA,
                                       SHEAR * 2 * INERTIA, YOUNG * INERTIA, YOUNG * INERTIA])
    section.inertia = DENSITY * np.diag([2 * INERTIA, INERTIA, INERTIA])
    section.massPerLength = DENSITY * AREA

    # beam along x; node velocities [v, omega] (omega in the node frame, which starts as the global one)
    le = LENGTH / ELEMENTS
    nodes = []
    for k in range(ELEMENTS + 1):
        velocity = [0.0, 0.0, TIP_SPEED * k / ELEMENTS, 0.0, -OMEGA0, 0.0] if k else [0.0] * 6
        nodes.append(mbs.AddNode(NodeRigidBodyRotVecLG(referenceCoordinates=[k * le, 0, 0, 0, 0, 0],
                                                       initialVelocities=velocity)))
    for n0, n1 in zip(nodes, nodes[1:], strict=False):
        mbs.AddObject(ObjectBeamGeometricallyExact(nodeNumbers=[n0, n1], length=le, sectionData=section,
                                                   visualization=VBeam3D(show=False)))
    mbs.AddObject(ObjectMassPoint(mass=TIP_MASS, nodeNumber=nodes[-1], visualization=VMassPoint(show=False)))
    ground = mbs.AddMarker(MarkerBodyRigid(bodyNumber=mbs.AddObject(ObjectGround()), localPosition=[0, 0, 0]))
    root = mbs.AddMarker(MarkerNodeRigid(nodeNumber=nodes[0]))
    mbs.AddObject(GenericJoint(markerNumbers=[ground, root], visualization=VGenericJoint(show=False)))
    sensor = mbs.AddSensor(SensorNode(nodeNumber=nodes[-1], outputVariableType=exu.OutputVariableType.Position,
                                      storeInternal=True, writeToFile=False, visualization=VSensorNode(show=False)))
    mbs.Assemble()

    settings = exu.SimulationSettings()
    ti = settings.timeIntegration
    ti.endTime = stop_time
    ti.numberOfSteps = round(stop_time / STEP)
    ti.adaptiveStep = False  # a fixed 5 ms step, as the other implicit peer
    ti.generalizedAlpha.spectralRadius = 1.0
    ti.newton.relativeTolerance = 1e-8  # modified Newton (the default) on the residual
    ti.verboseMode = 0
    settings.linearSolver.solverType = exu.LinearSolverType.EigenSparse
    settings.solution.file.write = False
    settings.solution.sensors.writePeriod = STEP
    mbs.SolveDynamic(settings)

    data = mbs.GetSensorStoredData(sensor)
    it = mbs.sys["dynamicSolver"].it
    return Run(data[:, 0], data[:, 3], int(it.numberOfSteps), it.newtonStepsCount / it.numberOfSteps)


def _elastica_model():
    import elastica as ea

    class Simulator(ea.BaseSystemCollection, ea.Constraints):
        pass

    simulator = Simulator()
    # directors: d1 = normal (z), d2 = d3 x d1 (-y), d3 = tangent (x)
    rod = ea.CosseratRod.straight_rod(ELEMENTS_ELASTICA, np.zeros(3), np.array([1.0, 0.0, 0.0]),
                                      np.array([0.0, 0.0, 1.0]), LENGTH, DIAMETER / 2, DENSITY,
                                      youngs_modulus=YOUNG, shear_modulus=SHEAR)
    rod.mass[-1] += TIP_MASS  # the tip point mass lumped on the last node (the rod's masses are nodal)
    rod.velocity_collection[2, :] = TIP_SPEED * np.linspace(0.0, 1.0, ELEMENTS_ELASTICA + 1)
    # element angular velocities are stored in the material frame: omega_local = Q omega
    rod.omega_collection[:] = np.einsum("ijk,j->ik", rod.director_collection, np.array([0.0, -OMEGA0, 0.0]))
    simulator.append(rod)
    simulator.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    simulator.finalize()
    return simulator, rod, ea.PositionVerlet()


def run_elastica(stop_time: float, substeps: int, bound: float = math.inf) -> Run | None:
    """``substeps`` PositionVerlet steps per output interval; None as soon as |tip z| exceeds ``bound``
    or is not finite (unstable)."""
    simulator, rod, stepper = _elastica_model()
    outputs = round(stop_time / STEP)
    dt = STEP / substeps
    tip_z = np.empty(outputs + 1)
    tip_z[0] = rod.position_collection[2, -1]
    t = 0.0
    for i in range(1, outputs + 1):
        for _ in range(substeps):
            t = stepper.step(simulator, t, dt)
        tip_z[i] = rod.position_collection[2, -1]
        if not abs(tip_z[i]) < bound:
            return None
    return Run(STEP * np.arange(outputs + 1), tip_z, outputs * substeps)


def elastica_stable_substeps(stop_time: float) -> dict:
    """Bisection for the fewest PositionVerlet steps per 5 ms output (the largest step) for which the
    rod stays bounded (|tip z| < L/2, no NaN) over the whole ``stop_time``.  Starts from the axial
    wave-speed (CFL) estimate of the step and doubles until stable."""
    def stable(k: int) -> bool:
        return run_elastica(stop_time, k, bound=LENGTH / 2) is not None

    start = time.perf_counter()
    cfl = (LENGTH / ELEMENTS_ELASTICA) / math.sqrt(YOUNG / DENSITY)
    k = max(1, math.ceil(STEP / cfl))
    lo, hi = 0, None  # lo: largest known unstable count (0: none known), hi: smallest known stable one
    while hi is None:
        if stable(k):
            hi = k
        else:
            lo, k = k, 2 * k
    while lo == 0 and hi > 1:
        k = hi // 2
        if stable(k):
            hi = k
        else:
            lo = k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if stable(mid):
            hi = mid
        else:
            lo = mid
    return {"substeps": hi, "step": STEP / hi, "unstable_step": STEP / lo if lo else None,
            "search_s": time.perf_counter() - start}


# ----- measurement and report ------------------------------------------------------------------------------
def summary(name: str, walls: list[float], result: Run, elements: int, reference: list[float]) -> dict:
    """A peer's row from its timed runs' wall times and the last run's result."""
    wall = statistics.median(walls)
    freqs = bending_frequencies(result.time, result.tip_z)
    stop_time = float(result.time[-1] - result.time[0])
    return {"name": name, "status": "ok", "elements": elements, "step": stop_time / result.steps,
            "steps": result.steps, "wall_median": wall, "wall_all": walls, "steps_per_s": result.steps / wall,
            "real_time_factor": stop_time / wall, "newton_iterations_per_step": result.newton_per_step,
            "tip_z_amplitude": float(np.max(np.abs(result.tip_z))), **freqs,
            "f1_error_pct": 100 * (freqs["f1"] / reference[0] - 1),
            "f2_error_pct": 100 * (freqs["f2"] / reference[1] - 1)}


def prepare_cmsr(args) -> tuple[str, Callable[[], Run], int, dict]:
    return "cmsr-fmu", lambda: run_cmsr(args.stop_time), ELEMENTS, {}


def prepare_exudyn(args) -> tuple[str, Callable[[], Run], int, dict]:
    settings = ("ObjectBeamGeometricallyExact + NodeRigidBodyRotVecLG, GenericJoint clamp (index 3), "
                "MassPoint on the tip node, generalized-alpha spectralRadius 1, modified Newton "
                "relativeTolerance 1e-8, EigenSparse, adaptiveStep off")
    return "Exudyn", lambda: run_exudyn(args.stop_time), ELEMENTS, {"settings": settings}


def prepare_elastica(args) -> tuple[str, Callable[[], Run], int, dict]:
    start = time.perf_counter()
    simulator, _, stepper = _elastica_model()
    stepper.step(simulator, 0.0, 1e-6)  # numba compiles (or loads from its cache) on the first step
    compile_s = time.perf_counter() - start
    search = elastica_stable_substeps(args.stop_time)
    return "PyElastica", lambda: run_elastica(args.stop_time, search["substeps"]), ELEMENTS_ELASTICA, {
        "compile_s": compile_s, "stable_step_search": search,
        "settings": "CosseratRod, OneEndFixedBC, tip mass added to the last node mass, no damping, PositionVerlet"}


def measure_interleaved(prepared: list[tuple], repeats: int, reference: list[float]) -> list[dict]:
    """Each peer's run once untimed (a process's one-time costs: loading compiled code, first
    allocations), then ``repeats`` rounds of one timed run of each peer in turn, so that a change of
    the machine's speed during the benchmark hits every peer alike."""
    results = {name: run() for name, run, _, _ in prepared}
    walls: dict[str, list[float]] = {name: [] for name, *_ in prepared}
    for _ in range(repeats):
        for name, run, _, _ in prepared:
            start = time.perf_counter()
            results[name] = run()
            walls[name].append(time.perf_counter() - start)
    return [{**summary(name, walls[name], results[name], elements, reference), **extra}
            for name, _, elements, extra in prepared]


# name: (preparation, the modules its runs import: imported, and timed, before the timed runs)
BENCHES = {"cmsr": (prepare_cmsr, "cmsr_fmu.simulation"), "exudyn": (prepare_exudyn, "exudyn.itemInterface"),
           "elastica": (prepare_elastica, "elastica")}


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions = {}
    for dist in ("cmsr-fmu", "numpy", "scipy", "exudyn", "pyelastica", "numba"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "threads": os.environ["OMP_NUM_THREADS"],
            "python": platform.python_version(), "system": platform.platform(), "versions": versions}


def print_table(rows: list[dict], reference: list[float]) -> None:
    header = (f"{'':<12}{'elements':>9}{'step [s]':>11}{'steps':>9}{'wall median [s]':>17}{'steps/s':>10}"
              f"{'real-time x':>13}{'f1 [Hz]':>10}{'f1 err [%]':>12}{'f2 [Hz]':>9}{'f2 err [%]':>12}")
    print(header)
    print("-" * len(header))
    for r in rows:
        if r["status"] != "ok":
            print(f"{r['name']:<12}  {r['status']}")
            continue
        print(f"{r['name']:<12}{r['elements']:>9}{r['step']:>11.4g}{r['steps']:>9}{r['wall_median']:>17.3f}"
              f"{r['steps_per_s']:>10.0f}{r['real_time_factor']:>13.2f}{r['f1']:>10.5f}{r['f1_error_pct']:>+12.3f}"
              f"{r['f2']:>9.4f}{r['f2_error_pct']:>+12.3f}")
    print(f"{'reference':<12}{'':>69}{reference[0]:>10.5f}{'':>12}{reference[1]:>9.4f}")


def print_notes(rows: list[dict], reference: list[float]) -> None:
    by_name = {r["name"]: r for r in rows if r["status"] == "ok"}
    cmsr = by_name.get("cmsr-fmu")
    for peer in ("Exudyn", "PyElastica"):
        if cmsr and peer in by_name:
            print(f"{peer} wall / cmsr-fmu wall = {by_name[peer]['wall_median'] / cmsr['wall_median']:.3g}")
    for r in by_name.values():
        newton = r["newton_iterations_per_step"]
        print(f"{r['name']}: f1 +- {r['f1_sd']:.1e} Hz, f2 +- {r['f2_sd']:.1e} Hz (fit standard errors; FFT bin "
              f"{1 / (r['steps'] * r['step']):.2g} Hz), mode-2 amplitude {100 * r['mode2_ratio']:.2f} % of mode 1"
              + (f", {newton:.2f} Newton iterations/step" if newton else ""))
    if "Exudyn" in by_name:
        print(f"Exudyn: {by_name['Exudyn']['settings']}")
    if "PyElastica" in by_name:
        r = by_name["PyElastica"]
        s = r["stable_step_search"]
        unstable = f"{s['unstable_step']:.4g} s unstable" if s["unstable_step"] else "no unstable step found"
        print(f"PyElastica: stable step {s['step']:.4g} s (5 ms / {s['substeps']}; {unstable}), bisection "
              f"{s['search_s']:.1f} s; import {r['import_s']:.1f} s + numba compilation (first step) "
              f"{r['compile_s']:.1f} s, not in the wall times (numba caches on disk: large only on the first run)")
    shifts = ", ".join(f"f{i} {100 * timoshenko_shift(f):+.3f} %" for i, f in enumerate(reference, 1))
    print(f"Reference: the Euler-Bernoulli tip-mass frequency equation, linear, without shear and rotary inertia. "
          f"Exudyn's beam and PyElastica's rod are shear-deformable; at L/d = {LENGTH / DIAMETER:.0f} shear and "
          f"rotary inertia shift the frequencies by about {shifts}.")
    if by_name:
        amplitude = max(r["tip_z_amplitude"] for r in by_name.values())
        print(f"All peers are geometrically exact and the tip swings to {100 * amplitude / LENGTH:.0f} % of L: "
              "the fitted frequencies include that amplitude's (nonlinear) effect, which the linear reference "
              "does not.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per peer (median reported)")
    ap.add_argument("--stop-time", type=float, default=10.0, help="simulated time per run [s]")
    ap.add_argument("--only", default="cmsr,exudyn,elastica", help="comma-separated subset of cmsr,exudyn,elastica")
    ap.add_argument("--json", type=Path, help="write the results to this file")
    args = ap.parse_args()
    wanted = {name.strip() for name in args.only.split(",") if name.strip()}
    if wanted - set(BENCHES):
        ap.error(f"--only: unknown {', '.join(sorted(wanted - set(BENCHES)))} (choose from {', '.join(BENCHES)})")
    chosen = [name for name in BENCHES if name in wanted]

    start = time.perf_counter()
    reference = reference_frequencies()
    info = machine()
    print(f"# shared beam: {info['cpu']}, {info['cores']} cores ({info['threads']} thread), Python {info['python']}")
    print(f"# {args.stop_time:g} s simulated, median of {args.repeats} runs\n")
    missing, prepared, import_s = [], [], {}
    for name in chosen:
        prepare, module = BENCHES[name]
        if importlib.util.find_spec(module.split(".")[0]) is None:
            missing.append({"name": LABELS[name], "status": f"not installed ({INSTALL[name]})"})
            continue
        t = time.perf_counter()
        importlib.import_module(module)
        import_s[LABELS[name]] = time.perf_counter() - t
        prepared.append(prepare(args))
    rows = [{**row, "import_s": import_s[row["name"]]} for row in measure_interleaved(prepared, args.repeats,
                                                                                     reference)] + missing
    print_table(rows, reference)
    print()
    print_notes(rows, reference)
    print(f"\n# total {time.perf_counter() - start:.0f} s")
    if args.json:
        payload = {"machine": info, "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                   "stop_time": args.stop_time, "repeats": args.repeats, "rows": rows,
                   "reference": {"f1": reference[0], "f2": reference[1],
                                 "timoshenko_shift": [timoshenko_shift(f) for f in reference]}}
        args.json.write_text(json.dumps(payload, indent=2) + "\n")


if __name__ == "__main__":
    main()
