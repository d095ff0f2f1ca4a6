"""Soak test: a long conservative run of the paper case (issue 6, section 2).

    OPENBLAS_NUM_THREADS=1 python benchmarks/soak.py [--steps 100000] [--json soak.json]

10⁵ internal steps of 5 ms (500 s) of ``models/paper_case.toml`` with ``solver.rho_inf = 1``,
``array.damping_ratio = 0`` and no input (the motion is the paper's case (a) initial tip
velocity of the model file, or a quarter of it with ``--moderate``).  Prints, and optionally
writes as JSON:

- the relative energy error ``|E - E0| / E0`` (max) and its trend: the slope of a straight line
  fitted to the signed error, extrapolated over the run, and the max error of each half;
- the linear and angular momentum drift ``max |P - P0| / |P0|`` (same for ``H``);
- the quaternion norms (max ``| |a| - 1 |``) of the outputs (base, arm tips) and of every
  backbone node, and the smallest dot product of consecutive quaternion output samples;
- the resident set size after the first 1000 steps and at the end (growth in %);
- wall time per step and Newton iterations per step.

Limits the issue asks for: energy error < 1e-4 without trend, momentum drift < 1e-6,
quaternion norms 1 ± 1e-10, RSS growth < 5 %; ``--check`` exits 1 when one is violated.
The figures of the last runs are in docs/reliability.md (rendered by ``benchmarks/report.py``).
``tests/test_reliability_long.py`` runs :func:`soak` for 10⁴ steps at the moderate excitation
(marked slow).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from cmsr_fmu import config  # noqa: E402
from cmsr_fmu.integrator import NewtonDivergence  # noqa: E402
from cmsr_fmu.simulation import Simulation  # noqa: E402

MODEL = Path(__file__).resolve().parent.parent / "models" / "paper_case.toml"
CONSERVATIVE = {"solver.rho_inf": 1.0, "array.damping_ratio": 0.0}
# a quarter of the model file's calibrated case (a) tip velocity (1.89 m/s): at the calibrated value
# energy reaches the unresolved axial modes within 500 s and the energy limit is missed (docs/reliability.md)
MODERATE = {"arm.initial_tip_velocity": [0.0, 0.0, 0.4725]}
LIMITS = {"energy_error": 1e-4, "energy_trend": 1e-4, "linear_momentum_drift": 1e-6, "angular_momentum_drift": 1e-6,
          "quaternion_norm_error": 1e-10, "rss_growth": 0.05}


def rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc; psutil elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import psutil

    return psutil.Process().memory_info().rss


def soak(steps: int = 100_000, *, model: Path = MODEL, sample_every: int = 10, rss_after: int = 1000,
         overrides: dict | None = None, progress: bool = False, series: Path | None = None) -> dict:
    """Run ``steps`` internal steps without input; returns the figures (see the module docstring)."""
    cfg = config.load(model, {**CONSERVATIVE, **(overrides or {})})
    sim = Simulation(cfg)
    h = cfg.solver.step
    nodes = sim.system.node_dofs[:, 3:7]
    names = sim.output_names
    col = {n: i for i, n in enumerate(names)}
    e_col = col["energy.total"]
    p_cols = [col[f"momentum.linear.{c}"] for c in "xyz"]
    h_cols = [col[f"momentum.angular.{c}"] for c in "xyz"]
    qb_cols = [col[f"base.quaternion.a{k}"] for k in range(4)]
    tip_cols = [[col[f"arm[{i}].tip.quaternion.a{k}"] for k in range(4)] for i in range(1, cfg.arm.count + 1)]

    n_samples = steps // sample_every + 2
    # preallocated: the run's own bookkeeping must not show up as memory growth
    times, energy = np.full(n_samples, np.nan), np.full(n_samples, np.nan)
    lin, ang = np.full((n_samples, 3), np.nan), np.full((n_samples, 3), np.nan)
    quat_err = 0.0  # quaternion outputs: base and arm tips
    node_err = 0.0  # every backbone node (the tips are nodes too)
    continuity = 1.0  # min dot product of consecutive base / tip quaternion samples
    iterations = 0
    rss_first = None
    previous = None
    count = 0

    def sample():
        nonlocal quat_err, node_err, continuity, previous, count
        out = sim.output_vector()
        times[count], energy[count] = sim.time, out[e_col]
        lin[count], ang[count] = out[p_cols], out[h_cols]
        count += 1
        quats = [out[qb_cols]] + [out[c] for c in tip_cols]
        if previous is not None:
            continuity = min(continuity, min(float(a @ b) for a, b in zip(quats, previous, strict=True)))
        previous = quats
        quat_err = max(quat_err, max(abs(float(np.linalg.norm(q)) - 1.0) for q in quats))
        node_err = max(node_err, float(np.max(np.abs(np.linalg.norm(sim.state.q[nodes], axis=1) - 1.0))))
        if not np.all(np.isfinite(out)):
            raise FloatingPointError(f"non-finite output at t = {sim.time!r}")

    sample()
    gc.collect()
    start = time.perf_counter()
    wall_first = None
    k = 0
    failure = None
    while k < steps:
        k += 1
        try:
            sim.advance(k * h)  # one internal step; time kept as k h, never accumulated
        except NewtonDivergence as exc:  # a result of the run: figures up to the last good step
            failure = str(exc)
            sample()  # the state kept: the last good step
            break
        iterations += sim.last_step.iterations
        if k % sample_every and k < steps:
            continue
        sample()
        if rss_first is None and k >= rss_after:
            gc.collect()
            rss_first = rss_bytes()
            wall_first = time.perf_counter() - start
        if progress and k % max(1, steps // 200) < sample_every:
            el = time.perf_counter() - start
            sys.stderr.write(f"\r{100 * k / steps:5.1f} %  t = {sim.time:8.2f} s  wall {el:7.1f} s  "
                             f"E err {abs(energy[count - 1] - energy[0]) / energy[0]:.2e}")
            sys.stderr.flush()
    wall = time.perf_counter() - start
    if progress:
        sys.stderr.write("\n")
    gc.collect()
    rss_end = rss_bytes()
    if rss_first is None:
        rss_first = rss_end

    t, e = times[:count], energy[:count]
    if series is not None:  # the sampled histories, for a closer look at a trend
        np.savez_compressed(series, time=t, energy=e, linear_momentum=lin[:count], angular_momentum=ang[:count])
    signed = (e - e[0]) / e[0]
    slope = float(np.polyfit(t, signed, 1)[0]) if len(t) > 1 else 0.0
    half = len(t) // 2
    P, H = lin[:count], ang[:count]
    p_drift = float(np.abs(P - P[0]).max() / np.linalg.norm(P[0]))
    h_drift = float(np.abs(H - H[0]).max() / (np.linalg.norm(H[0]) or 1.0))
    import hashlib

    return {
        "model": str(model.name), "model_sha256": hashlib.sha256(Path(model).read_bytes()).hexdigest()[:12],
        "initial_tip_velocity": list(cfg.arm.initial_tip_velocity), "routing_radius": cfg.arm.routing_radius,
        "steps": int(sim.steps_taken), "simulated_time_s": float(sim.time), "step_s": h,
        "rho_inf": cfg.solver.rho_inf, "array_damping_ratio": cfg.array.damping_ratio,
        "elements_per_interval": cfg.arm.elements_per_interval,
        "energy_initial_J": float(e[0]),
        "energy_error": float(np.abs(signed).max()),
        "energy_error_first_half": float(np.abs(signed[:half]).max()),
        "energy_error_second_half": float(np.abs(signed[half:]).max()),
        "energy_trend_slope_per_s": slope,
        "energy_trend": abs(slope) * float(t[-1]),  # trend extrapolated over the whole run
        "linear_momentum_drift": p_drift,
        "angular_momentum_drift": h_drift,
        "linear_momentum_initial": float(np.linalg.norm(P[0])),
        "angular_momentum_initial": float(np.linalg.norm(H[0])),
        "quaternion_norm_error": quat_err,
        "node_quaternion_norm_error": node_err,
        "quaternion_min_consecutive_dot": continuity,
        "rss_after_first_steps_MB": rss_first / 2**20, "rss_after_first_steps_at": rss_after,
        "rss_end_MB": rss_end / 2**20,
        "rss_growth": (rss_end - rss_first) / rss_first,
        "wall_s": wall, "wall_per_step_ms": 1e3 * wall / max(1, sim.steps_taken),
        "newton_iterations_per_step": iterations / max(1, sim.steps_taken),
        "wall_first_steps_s": wall_first,
        "newton_divergence": failure,
        "sample_every_steps": sample_every,
        "host": f"{platform.node()} {platform.processor() or platform.machine()} python {platform.python_version()}",
    }


def violations(figures: dict) -> list[str]:
    out = []
    for key, limit in LIMITS.items():
        value = figures[key]
        if not abs(value) < limit:
            out.append(f"{key} = {value:.3g} (limit {limit:g})")
    if figures.get("newton_divergence"):
        out.append(f"the run stopped at t = {figures['simulated_time_s']:g} s: {figures['newton_divergence']}")
    if figures["quaternion_min_consecutive_dot"] <= 0:
        out.append("a quaternion output flipped sign between consecutive samples")
    return out


def report(f: dict) -> str:
    mb = f["rss_after_first_steps_MB"]
    lines = [
        f"soak: {f['model']} (sha256 {f['model_sha256']}, initial tip velocity {f['initial_tip_velocity']} m/s), "
        f"{f['steps']} steps of {f['step_s']} s = {f['simulated_time_s']:g} s, rho_inf = {f['rho_inf']:g}, "
        f"array damping ratio {f['array_damping_ratio']:g}, {f['elements_per_interval']} element(s) per disk "
        "interval, no input",
        f"  energy E0 = {f['energy_initial_J']:.6g} J; relative error max {f['energy_error']:.3e} "
        f"(first half {f['energy_error_first_half']:.3e}, second half {f['energy_error_second_half']:.3e})",
        f"  energy trend: slope {f['energy_trend_slope_per_s']:.3e} /s -> {f['energy_trend']:.3e} over the run",
        f"  momentum drift: linear {f['linear_momentum_drift']:.3e} (|P0| = {f['linear_momentum_initial']:.4g} N s), "
        f"angular {f['angular_momentum_drift']:.3e} (|H0| = {f['angular_momentum_initial']:.4g} N m s)",
        f"  quaternion norms: max | |a| - 1 | = {f['quaternion_norm_error']:.3e} (outputs: base and tips), "
        f"{f['node_quaternion_norm_error']:.3e} (every backbone node); min dot of consecutive output samples "
        f"{f['quaternion_min_consecutive_dot']:.6f}",
        f"  RSS after {f['rss_after_first_steps_at']} steps {mb:.1f} MB, at the end {f['rss_end_MB']:.1f} MB "
        f"({100 * f['rss_growth']:+.2f} %)",
        f"  wall {f['wall_s']:.1f} s ({f['wall_per_step_ms']:.2f} ms per step, "
        f"{f['newton_iterations_per_step']:.2f} Newton iterations per step) on {f['host']}",
    ]
    bad = violations(f)
    lines.append("  limits: " + ("all met" if not bad else "VIOLATED: " + "; ".join(bad)))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100_000, help="internal steps (default: %(default)s = 500 s)")
    ap.add_argument("--sample-every", type=int, default=10, help="steps between samples (default: %(default)s)")
    ap.add_argument("--model", type=Path, default=MODEL, help="model file (default: the paper case)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a model parameter, e.g. --set arm.initial_tip_velocity=[0,0,0.1] (repeatable)")
    ap.add_argument("--moderate", action="store_true",
                    help="a quarter of the calibrated excitation (tip velocity 0.4725 m/s), see MODERATE")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    ap.add_argument("--series", type=Path, default=None, help="save the sampled time histories (.npz)")
    ap.add_argument("--check", action="store_true", help="exit 1 when a limit of the issue is violated")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    args = ap.parse_args(argv)
    overrides = {**(MODERATE if args.moderate else {}), **dict(config.parse_override(o) for o in args.overrides)}
    figures = soak(args.steps, model=args.model, sample_every=args.sample_every, progress=not args.quiet,
                   series=args.series, overrides=overrides)
    print(report(figures))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 1 if args.check and violations(figures) else 0


if __name__ == "__main__":
    raise SystemExit(main())
