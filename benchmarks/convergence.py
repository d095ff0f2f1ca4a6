"""Convergence and conservation of the solver at the shipped settings (docs/solver.md).

    python benchmarks/convergence.py [--json benchmarks/results/convergence.json] [--skip-run] [--quick]

Measures, and stores as JSON:

- a torque-free rigid body tumbling near its intermediate axis (J = 1, 2, 3 kg m², 20 s) against
  Euler's equations (DOP853, rtol 1e-12): attitude error vs h at the default Newton tolerance,
  at the former default (1e-8) and converged to round-off (1e-15);
- the cantilever's tip (1 s from a smooth initial state, its first two bending modes; and from
  the model file's own, kinked, initial velocity) and the paper case's base attitude and
  position (0.2 s) against the same model at h = 0.156 ms;
- the momentum of a free base with one arm after cable-tension steps, with and without the
  momentum projection, and what the projection costs (time per step, energy error);
- Newton iterations, re-formed matrices and time per step at the defaults (paper case,
  cantilever, tumbling body).

Then draws docs/figures/solver_convergence.png (error vs h, log-log, slope 2 drawn) and
rewrites the block between ``<!-- convergence:begin -->`` and ``<!-- convergence:end -->`` of
docs/solver.md from the JSON.  ``--skip-run`` only re-renders.  One BLAS thread; about 15 minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from cmsr_fmu import config, pages  # noqa: E402
from cmsr_fmu.simulation import Simulation  # noqa: E402
from cmsr_fmu.system import CMSRSystem  # noqa: E402
from tests.test_solver import (  # noqa: E402
    attitude_error,
    base_history,
    euler_reference,
    free_arm,
    momentum,
    tip_history,
    tumbling,
)

MODELS = ROOT / "models"
DOC = ROOT / "docs" / "solver.md"
FIGURE = ROOT / "docs" / "figures" / "solver_convergence.png"
BEGIN, END = "<!-- convergence:begin -->", "<!-- convergence:end -->"
STEPS = [0.01, 0.005, 0.0025, 0.00125]
FINE = 0.00015625


def tumbling_errors(steps, stop):
    out = {}
    for label, solver in (("default", {}), ("1e-8", {"tolerance": 1e-8}), ("1e-15", {"tolerance": 1e-15})):
        rows = []
        for h in steps:
            t0 = time.perf_counter()
            t, q = tumbling(h, stop, **solver)
            rows.append({"h": h, "error": attitude_error(q, euler_reference(t)), "wall_s": time.perf_counter() - t0})
            print(f"[tumbling {label}] h = {h:g}: {rows[-1]['error']:.3e} rad", flush=True)
        out[label] = rows
    return out


def model_file_tip_history(h):
    r = Simulation(config.load(MODELS / "cantilever_arm.toml", {"solver.step": h})).run(1.0, 0.01, progress=False)
    return np.column_stack([r[f"arm[1].tip.position.{c}"] for c in "xyz"])


def model_errors(steps):
    """Max error of each history against the same model at h = FINE."""
    cases = {"cantilever": tip_history, "paper_case": base_history, "cantilever_model_file": model_file_tip_history}
    out = {}
    for key, history in cases.items():
        ref = history(FINE)
        out[key] = [{"h": h, "error": float(np.abs(history(h) - ref).max())} for h in steps]
        print(f"[{key}] " + ", ".join(f"{r['h']:g}: {r['error']:.3e}" for r in out[key]), flush=True)
    return out


def cable_step_momentum(projection: bool, h: float) -> dict:
    saved = CMSRSystem.rigid_velocity_basis
    if not projection:
        CMSRSystem.rigid_velocity_basis = lambda self, q: None
    try:
        sim = free_arm(**{"solver.step": h, "solver.rho_inf": 1.0, "array.damping_ratio": 0.0})
        tensions = np.zeros((1, sim.cfg.cables_per_arm))
        tensions[0, 0] = 4.0
        sim.set_inputs(tensions=tensions)
        e0 = sim.outputs()["energy.total"]
        worst, exchanged, energy = 0.0, 0.0, []
        t0 = time.perf_counter()
        for k in range(1, 201):
            sim.advance(k * 0.005)
            worst = max(worst, float(np.abs(momentum(sim)).max()))
            exchanged = max(exchanged, float(np.linalg.norm(5.0 * sim.state.v[:3])))
            energy.append(sim.outputs()["energy.total"])
        wall = time.perf_counter() - t0
    finally:
        CMSRSystem.rigid_velocity_basis = saved
    # the cable does work: the energy check is its oscillation about the mean after the step
    energy = np.array(energy)
    return {"projection": projection, "h": h, "momentum_error": worst, "momentum_exchanged": exchanged,
            "energy_spread": float((energy.max() - energy.min()) / max(abs(energy.mean() - e0), 1e-300)),
            "ms_per_step": 1e3 * wall / sim.steps_taken}


def iteration_counts(stop):
    out = {}
    runs = {"paper_case": lambda: Simulation(config.load(MODELS / "paper_case.toml")),
            "cantilever": lambda: Simulation(config.load(MODELS / "cantilever_arm.toml")),
            "tumbling": lambda: Simulation(config.from_dict({
                "arm": {"count": 0}, "array": {"count": 0},
                "base": {"inertia": [1.0, 2.0, 3.0], "initial_angular_velocity": [0.01, 1.0, 0.01]}}))}
    for key, make in runs.items():
        sim = make()
        h = sim.cfg.solver.step
        its = refs = 0
        t0 = time.perf_counter()
        n = round(stop / h)
        for k in range(1, n + 1):
            sim.advance(k * h)
            its += sim.last_step.iterations
            refs += sim.last_step.refactorizations
        out[key] = {"iterations_per_step": its / n, "refactorizations_per_step": refs / n,
                    "ms_per_step": 1e3 * (time.perf_counter() - t0) / n, "substeps": sim.substeps}
        print(f"[iterations {key}] {out[key]}", flush=True)
    return out


def measure(quick: bool) -> dict:
    stop = 5.0 if quick else 20.0
    return {"date": time.strftime("%Y-%m-%d"), "tumbling_stop_s": stop,
            "tumbling": tumbling_errors(STEPS, stop),
            "models": model_errors(STEPS),
            "momentum": [cable_step_momentum(p, h) for p in (False, True) for h in (0.005, 0.0025)],
            "iterations": iteration_counts(1.0 if quick else 4.0)}


def slope(rows) -> float:
    h = np.array([r["h"] for r in rows])
    e = np.array([r["error"] for r in rows])
    return float(np.polyfit(np.log(h), np.log(e), 1)[0])


def figure(data: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    ax = axes[0]
    for label, style in (("default", "o-"), ("1e-8", "s--"), ("1e-15", "^:")):
        rows = data["tumbling"][label]
        name = "default tolerance (1e-13)" if label == "default" else f"tolerance {label}"
        ax.loglog([r["h"] * 1e3 for r in rows], [r["error"] for r in rows], style, label=name)
    ref = data["tumbling"]["1e-15"]
    h = np.array([r["h"] * 1e3 for r in ref])
    ax.loglog(h, ref[0]["error"] * (h / h[0]) ** 2, "k-", lw=0.8, label="slope 2")
    ax.set(xlabel="step h [ms]", ylabel="max attitude error [rad]",
           title=f"tumbling rigid body, {data['tumbling_stop_s']:g} s")
    ax.legend(fontsize=8)
    ax = axes[1]
    labels = {"cantilever": "cantilever tip (smooth start), 1 s", "paper_case": "paper-case base, 0.2 s",
              "cantilever_model_file": "cantilever tip (model file's start), 1 s"}
    for key, style in (("cantilever", "o-"), ("paper_case", "s-"), ("cantilever_model_file", "^--")):
        rows = data["models"][key]
        ax.loglog([r["h"] * 1e3 for r in rows], [r["error"] for r in rows], style, label=labels[key])
    rows = data["models"]["cantilever"]
    h = np.array([r["h"] * 1e3 for r in rows])
    ax.loglog(h, rows[-1]["error"] * (h / h[-1]) ** 2, "k-", lw=0.8, label="slope 2")
    ax.set(xlabel="step h [ms]", ylabel=f"max error vs h = {FINE * 1e3:g} ms", title="histories at the model settings")
    ax.legend(fontsize=8)
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=120)


def render(data: dict) -> str:
    lines = [f"Measured {data['date']} by `python benchmarks/convergence.py` (results: "
             "`benchmarks/results/convergence.json`).", "",
             f"Tumbling rigid body, {data['tumbling_stop_s']:g} s, max attitude error [rad]:", "",
             "| h [ms] | default (1e-13) | 1e-8 | 1e-15 |", "|---|---|---|---|"]
    for k, h in enumerate(r["h"] for r in data["tumbling"]["default"]):
        cells = [f"{data['tumbling'][lab][k]['error']:.3e}" for lab in ("default", "1e-8", "1e-15")]
        lines.append(f"| {h * 1e3:g} | " + " | ".join(cells) + " |")
    lines.append("| fitted slope | " + " | ".join(f"{slope(data['tumbling'][lab]):.2f}"
                                                 for lab in ("default", "1e-8", "1e-15")) + " |")
    lines += ["", f"Histories at the model files' settings against h = {FINE * 1e3:g} ms (max abs. error; "
              "cantilever tip position [m] over 1 s from a smooth start and from the model file's; "
              "paper-case base quaternion and position over 0.2 s):", "",
              "| h [ms] | cantilever, smooth start | paper case | cantilever, model file's start |",
              "|---|---|---|---|"]
    keys = ("cantilever", "paper_case", "cantilever_model_file")
    for k, h in enumerate(r["h"] for r in data["models"]["cantilever"]):
        lines.append(f"| {h * 1e3:g} | " + " | ".join(f"{data['models'][key][k]['error']:.3e}" for key in keys) + " |")
    lines.append("| fitted slope | " + " | ".join(f"{slope(data['models'][key]):.2f}" for key in keys) + " |")
    lines += ["", "A 4 N cable step on a free 5 kg base with one arm, 1 s, rho_inf = 1:", "",
              "| projection | h [ms] | max total momentum [N s] | momentum exchanged [N s] | ms per step |",
              "|---|---|---|---|---|"]
    for m in data["momentum"]:
        lines.append(f"| {'on' if m['projection'] else 'off'} | {m['h'] * 1e3:g} | {m['momentum_error']:.2e} | "
                     f"{m['momentum_exchanged']:.3e} | {m['ms_per_step']:.2f} |")
    lines += ["", "Newton at the defaults (first seconds of each model):", "",
              "| model | iterations per step | re-formed matrices per step | ms per step | split steps |",
              "|---|---|---|---|---|"]
    for key, r in data["iterations"].items():
        lines.append(f"| {key.replace('_', ' ')} | {r['iterations_per_step']:.2f} | "
                     f"{r['refactorizations_per_step']:.3f} | {r['ms_per_step']:.2f} | {r['substeps']} |")
    lines += ["", "![error vs step size](figures/solver_convergence.png)"]
    return "\n".join(lines)


def write_doc(data: dict) -> None:
    DOC.write_text(pages.replace_block(DOC.read_text(), BEGIN, END, render(data) + "\n"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", default=str(HERE / "results" / "convergence.json"))
    parser.add_argument("--skip-run", action="store_true", help="only re-render the figure and docs/solver.md")
    parser.add_argument("--quick", action="store_true", help="5 s tumbling, 1 s iteration counts (a smoke run)")
    args = parser.parse_args(argv)
    path = Path(args.json)
    if args.skip_run:
        data = json.loads(path.read_text())
    else:
        data = measure(args.quick)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1))
    figure(data)
    write_doc(data)
    print(render(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
