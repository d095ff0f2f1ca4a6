"""The closed-loop figures and numbers of docs/control.md (the controller-in-the-loop kit).

    python benchmarks/control_study.py [--json benchmarks/results/control.json] [--figures docs/figures]

On the model API (the FMU runs are the tests' and equal it: tests/test_control_fmu.py):

1. the paper case from its own initial state (tips at 1.89 m/s), the arm controller designed for
   tips 0.2 m off the straight pose, with the attitude controller as a slow despin loop, against
   the operating-point tensions held (same attitude loop) and against the arm loop alone;
2. the envelope: the largest swing during the catch and the time from which both tips stay
   within 1 mm, over the initial tip velocity (max tension 100 N) and over the max tension (the
   paper case's 1.89 m/s);
3. the dominant closed-loop poles predicted by the design against those identified (ERA) from
   the closed loop on the model after a 1 mm target step from rest.

Writes the JSON (rendered into docs/control.md by ``python benchmarks/report.py --skip-run``) and
the figures ``control_regulation.png`` and ``control_envelope.png``.  About 4 minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "examples"))

from cmsr_fmu import config  # noqa: E402
from cmsr_fmu.control.controller import TipController  # noqa: E402
from cmsr_fmu.control.design import DesignSettings, design_controller  # noqa: E402
from cmsr_fmu.control.loop import AttitudePD, closed_loop, identify_poles, open_loop  # noqa: E402
from cmsr_fmu.control.measurements import measurements  # noqa: E402
from cmsr_fmu.host import machine  # noqa: E402
from cmsr_fmu.system import CMSRSystem  # noqa: E402

TIPS = {0: [2.98, -0.5, 0.2], 1: [2.98, 0.5, 0.2]}
ATTITUDE = {"inertia": 1300.0, "bandwidth": 0.1, "damping": 0.9}  # examples/ssp_arm_loop.py
STOP = 40.0


def despin() -> AttitudePD:
    w, zeta, inertia = ATTITUDE["bandwidth"], ATTITUDE["damping"], ATTITUDE["inertia"]
    return AttitudePD(inertia * w**2, 2.0 * zeta * inertia * w)


def tips_of(design, result) -> np.ndarray:
    read = [result.names.index(n) for n in design.layout.outputs()]
    rows = [measurements(y[read], design.layout)[design.layout.slices()["position"]] for y in result.values]
    return np.array(rows).reshape(len(rows), -1, 3)


def summary(design, result, commands, roots) -> dict:
    tips = tips_of(design, result)
    errors = np.linalg.norm(tips - design.targets, axis=2).max(axis=1)
    t = result.time
    outside = np.flatnonzero(errors > 1e-3)
    settled = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < t.size else (0.0 if not outside.size
                                                                                         else float("inf"))
    swing = np.degrees(max(_angle(tips[k, a] - roots[a], design.targets[a] - roots[a])
                           for k in range(len(t)) for a in range(design.n_arms)))
    edge = result["array[1].edge.middle"]
    window = (t >= 10.0) & (t <= 30.0)
    return {"settled_1mm_s": settled, "max_error_after_25s_mm": 1e3 * float(errors[t >= 25.0].max()),
            "peak_swing_deg": float(swing), "edge_rms_10_30_mm": 1e3 * float(np.sqrt(np.mean(edge[window] ** 2))),
            "tension_min_n": float(commands.min()), "tension_max_n": float(commands.max())}


def _angle(a, b) -> float:
    return float(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def regulation(cfg, design, roots) -> tuple[dict, dict]:
    runs, curves = {}, {}
    for name, attitude, controlled in (("closed loop + despin", despin(), True),
                                       ("operating point held + despin", despin(), False),
                                       ("closed loop, no attitude loop", None, True)):
        if controlled:
            result, commands = closed_loop(cfg, TipController(design), STOP, attitude=attitude)
        else:
            result, commands = open_loop(cfg, design.tensions, STOP, design.step, attitude=attitude)
        runs[name] = summary(design, result, commands, roots)
        tips = tips_of(design, result)
        curves[name] = {"time": result.time, "error": np.linalg.norm(tips - design.targets, axis=2),
                        "edge": result["array[1].edge.middle"], "tensions": commands[:, :8]}
        print(f"[control] {name}: {runs[name]}", flush=True)
    return runs, curves


def envelope(cfg, roots) -> dict:
    rows = {"tip_velocity": [], "max_tension": []}
    for v0 in (0.3, 0.6, 0.9, 1.2, 1.5, 1.89):
        c = config.with_overrides(cfg, {"arm.initial_tip_velocity": [0.0, 0.0, v0]})
        design = design_controller(c, TIPS)
        result, commands = closed_loop(c, TipController(design), STOP, attitude=despin())
        rows["tip_velocity"].append({"tip_velocity_mps": v0, **summary(design, result, commands, roots)})
        print(f"[control] v0 = {v0}: {rows['tip_velocity'][-1]}", flush=True)
    for top in (60.0, 150.0):
        design = design_controller(cfg, TIPS, DesignSettings(max_tension=top))
        try:
            result, commands = closed_loop(cfg, TipController(design), STOP, attitude=despin())
            row = summary(design, result, commands, roots)
        except Exception as exc:  # noqa: BLE001 - a failed run is a result of the envelope
            row = {"failed": f"{type(exc).__name__}: {str(exc)[:200]}"}
        rows["max_tension"].append({"max_tension_n": top, **row})
        print(f"[control] max tension {top}: {rows['max_tension'][-1]}", flush=True)
    return rows


def poles(cfg, design) -> dict:
    rest = config.with_overrides(cfg, {"arm.initial_tip_velocity": [0.0, 0.0, 0.0],
                                       "simulation.initial_equilibrium": True,
                                       "inputs.tensions": design.tensions.tolist()})
    offset = np.zeros((design.n_arms, 3))
    offset[:, 2] = 1e-3
    start = 100
    result, _ = closed_loop(rest, TipController(design), 16.0,
                            targets=lambda t: design.targets + (offset if t >= start * design.step else 0.0))
    response = tips_of(design, result).reshape(len(result.time), -1)[start:] - (design.targets + offset).ravel()
    predicted = design.step_response(offset, len(response)) - offset.ravel()
    found, _ = identify_poles(response, design.step, 40)
    rows = []
    for pole in design.dominant_poles(offset, 6):
        w, zeta = 2 * np.pi * pole["frequency_hz"], pole["damping"]
        s = -zeta * w + 1j * w * np.sqrt(max(0.0, 1 - zeta**2))
        f = found[np.argmin(np.abs(found - s))]
        rows.append({"predicted_hz": pole["frequency_hz"], "predicted_damping": zeta,
                     "identified_hz": float(abs(f) / (2 * np.pi)), "identified_damping": float(-f.real / abs(f)),
                     "amplitude_mm": 1e3 * pole["amplitude_m"], "real": bool(zeta > 1 - 1e-9)})
    return {"rows": rows, "response_difference": float(np.linalg.norm(response - predicted)
                                                      / np.linalg.norm(predicted))}


def figures(curves: dict, study: dict, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cmsr_fmu.plots import style

    with style():
        fig, axes = plt.subplots(3, 1, figsize=(8.0, 9.0), sharex=True, layout="constrained")
        lines = {"closed loop + despin": "-", "operating point held + despin": ":",
                 "closed loop, no attitude loop": "--"}
        for name, c in curves.items():
            axes[0].semilogy(c["time"], 1e3 * c["error"][:, 0], lines[name], label=name)
            axes[2].plot(c["time"], 1e3 * c["edge"], lines[name], label=name)
        axes[0].axhline(1.0, color="0.5", lw=0.8)
        axes[0].set_ylabel("arm 1 tip error (mm)")
        axes[0].legend(loc="upper right", fontsize=8)
        c = curves["closed loop + despin"]
        for j in range(8):
            axes[1].plot(c["time"][:-1], c["tensions"][:, j], ["-", "--", ":", "-."][j % 4], lw=0.9,
                         label=f"cable {j + 1}")
        axes[1].set_ylabel("arm 1 tensions (N)")
        axes[1].legend(loc="upper right", ncol=4, fontsize=7)
        axes[2].set_ylabel("array[1].edge.middle (mm)")
        axes[2].set_xlabel("time (s)")
        fig.savefig(out / "control_regulation.png", dpi=110)
        plt.close(fig)

        fig, (a, b) = plt.subplots(1, 2, figsize=(9.0, 3.6), layout="constrained")
        rows = study["envelope"]["tip_velocity"]
        v = [r["tip_velocity_mps"] for r in rows]
        a.plot(v, [r["peak_swing_deg"] for r in rows], "o-", label="largest swing (deg)")
        a.set_xlabel("initial tip velocity (m/s)")
        a.set_ylabel("largest swing during the catch (deg)")
        b.plot(v, [r["settled_1mm_s"] for r in rows], "s--", label="within 1 mm from (s)")
        b.axhline(25.0, color="0.5", lw=0.8)
        b.set_xlabel("initial tip velocity (m/s)")
        b.set_ylabel("both tips within 1 mm from (s)")
        fig.savefig(out / "control_envelope.png", dpi=110)
        plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, default=HERE / "results" / "control.json")
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    cfg = config.load(ROOT / "models" / "paper_case.toml")
    system = CMSRSystem(cfg)
    roots = system.mounts  # the arms' roots in the base frame
    design = design_controller(cfg, TIPS, system=system)
    runs, curves = regulation(cfg, design, roots)
    study = {"date": time.strftime("%Y-%m-%d"), "host": machine(), "targets": {f"arm[{a + 1}]": t for a, t in
                                                                               TIPS.items()},
             "settings": design.settings, "attitude": ATTITUDE, "states": int(design.A.shape[0]),
             "modes": int(design.frequencies.size), "operating_point_n": design.tensions.tolist(),
             "runs": runs, "poles": poles(cfg, design), "envelope": envelope(cfg, roots)}
    study["seconds"] = time.perf_counter() - start
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(study, indent=1))
    figures(curves, study, args.figures)
    print(f"wrote {args.json} and {args.figures}/control_*.png ({study['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
