"""``cmsr modes``, ``beating``, ``design`` and ``linearize``: the linear analysis of a model."""

from __future__ import annotations

import numpy as np

from .. import config as config_mod
from .options import (
    EXIT_OK,
    RAW,
    UsageError,
    add_config_args,
    add_output_arg,
    check_output,
    emit,
    load_config,
)


def _analysis(cfg):
    from ..analysis import linear
    from ..system import CMSRSystem

    system = CMSRSystem(cfg)
    return system, linear.modal_analysis(system, system.make_inputs(tensions=cfg.tension_table()))


def cmd_modes(args) -> int:
    cfg = load_config(args)
    _, ma = _analysis(cfg)
    lines = [f"{cfg.name}: {ma.n_rigid} rigid-body modes dropped; coupled elastic modes",
             f"{'#':>3} {'f [Hz]':>10} {'symmetry':>14} {'component':>10} {'tip':>4} {'strain':>8}  "
             "KE base/arrays/arms"]
    for i, m in enumerate(ma.coupled, 1):
        e = m.energy
        lines.append(f"{i:>3} {m.frequency:>10.4f} {m.symmetry:>14} {m.component:>10} {m.tip_direction:>4} "
                     f"{m.deformation:>8}  {e['base']:.3f}/{e['arrays']:.3f}/{e['arms']:.3f}")
    d = ma.as_dict()
    lines.append("arms, symmetric bending (free base, arrays rigid) [Hz]: "
                 + ", ".join(f"{f:.4f}" for f in d["arms_symmetric_bending_hz"][:4]))
    lines.append("arrays, symmetric bending (free base, arms rigid) [Hz]: "
                 + ", ".join(f"{f:.4f}" for f in d["arrays_symmetric_bending_hz"][:4]))
    lines.append("arrays, clamped plate [Hz]: " + ", ".join(f"{f:.4f}" for f in d["arrays_clamped_hz"][:4]))
    emit(d, args.json, "\n".join(lines))
    return EXIT_OK


def cmd_beating(args) -> int:
    from ..analysis import beating
    from ..simulation import Simulation

    cfg = load_config(args)
    _, ma = _analysis(cfg)
    v0 = Simulation(cfg).state.v
    pairs = beating.predict(ma, v0)
    lines = [f"{'arm [Hz]':>9} {'array [Hz]':>10} {'eps [rad/s]':>12} {'Gamma':>8} {'period [s]':>11} "
             f"{'fraction':>9} {'edge [mm]':>10}  verdict"]
    for p in pairs:
        lines.append(f"{p.arm_hz:>9.4f} {p.array_hz:>10.4f} {p.epsilon:>12.4f} {p.gamma:>8.4f} {p.period:>11.2f} "
                     f"{p.energy_fraction:>9.3f} {1e3 * p.edge_amplitude:>10.2f}  {p.verdict}")
    lines.append(f"verdict threshold: energy fraction >= {beating.BEATING_FRACTION} -> beating, "
                 f">= {beating.WEAK_FRACTION} -> weak exchange")
    emit({"pairs": [p.as_dict() for p in pairs]}, args.json, "\n".join(lines))
    return EXIT_OK


def _parse_range(text: str) -> tuple[str, list[float]]:
    try:
        key, spec = text.split("=", 1)
        start, stop, n = spec.split(":")
        values = list(np.linspace(float(start), float(stop), int(n)))
    except ValueError:
        raise UsageError(f"--vary {text!r}: expected KEY=START:STOP:N, e.g. arm.backbone.E=30e6:150e6:9") from None
    return key.strip(), values


def cmd_design(args) -> int:
    from ..analysis import beating

    cfg = load_config(args)
    key, values = _parse_range(args.vary)
    rows = beating.design_sweep(cfg, key, values)
    lines = [f"{key:>22} {'arm f1, f2 [Hz]':>16} {'worst pair arm/array [Hz]':>26} {'fraction':>9}  verdict"]
    for r in rows:
        arm = r["arms_symmetric_bending_hz"]
        pair = r["closest_pair"] or {"arm_hz": float("nan"), "array_hz": float("nan"), "energy_fraction": 0.0}
        lines.append(f"{r[key]:>22.6g} {', '.join(f'{f:.4f}' for f in arm):>16} "
                     f"{pair['arm_hz']:>12.4f} / {pair['array_hz']:<11.4f} {pair['energy_fraction']:>9.3f}  "
                     f"{r['verdict']}")
    avoided = [r[key] for r in rows if r["verdict"] != "beating"]
    lines.append(f"beating avoided for {key} in: " + (", ".join(f"{v:.4g}" for v in avoided) or "none of the values"))
    emit({"key": key, "rows": rows, "avoided": avoided}, args.json, "\n".join(lines))
    return EXIT_OK


def _cli_tensions(cfg: config_mod.ModelConfig, items: list[str]):
    """The operating-point tension table of ``--tension`` items (ConfigError naming a bad one)."""
    from ..analysis.statespace import parse_tensions

    if not items:
        return None
    table = parse_tensions(cfg, None)
    for item in items:
        name, _, value = item.rpartition("=")
        try:
            tension = float(value)
            table = np.where(parse_tensions(cfg, {name: 1.0}) > 0, tension, table) if name else \
                np.full_like(table, tension)
        except ValueError as exc:
            raise UsageError(f"--tension {item!r}: {exc}") from None
    return table


def cmd_linearize(args) -> int:
    from ..analysis.statespace import linearize

    out = check_output("--output", args.output, (".npz", ".mat"))
    cfg = load_config(args)
    tensions = _cli_tensions(cfg, args.tension)
    try:
        ss = linearize(cfg, tensions=tensions, n_modes=args.modes)
    except ValueError as exc:  # linearize validates its arguments (tensions, --modes, base loads)
        raise UsageError(str(exc)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    ss.save(out)
    elastic = ss.frequencies[ss.n_rigid:ss.n_rigid + 6]
    print(f"wrote {out}: {ss.n_states} states, {ss.n_inputs} inputs, {ss.n_outputs} outputs; "
          f"{ss.n_rigid} rigid-body modes; lowest elastic modes "
          + ", ".join(f"{f:.4g}" for f in elastic) + " Hz")
    return EXIT_OK


def register(sub) -> None:
    """Add ``modes``, ``beating``, ``design`` and ``linearize`` to the ``cmsr`` subparsers ``sub``."""
    for name, func, helptext, example in (
        ("modes", cmd_modes, "natural frequencies and classified modes at the equilibrium",
         "cmsr modes models/paper_case.toml --set arm.backbone.E=120e6 --json"),
        ("beating", cmd_beating, "beating predictor for close arm/array mode pairs",
         "cmsr beating models/paper_case.toml"),
    ):
        p = sub.add_parser(name, help=helptext, description=helptext + ".", epilog="example:\n  " + example,
                           formatter_class=RAW)
        add_config_args(p)
        p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
        p.set_defaults(execute=func)
    p = sub.add_parser("design", help="vary a design parameter and report where beating is avoided (paper Fig. 20)",
                       description="The paper's design rule (Fig. 20) over one parameter.",
                       epilog="example:\n  cmsr design models/paper_case.toml --vary arm.backbone.E=30e6:150e6:9",
                       formatter_class=RAW)
    add_config_args(p)
    p.add_argument("--vary", required=True, metavar="KEY=START:STOP:N", help="parameter range (linear grid)")
    p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    p.set_defaults(execute=cmd_design)

    p = sub.add_parser(
        "linearize", help="linear state-space model about the equilibrium (for controller design)",
        description="Linearize the plant about its static equilibrium under constant cable tensions (base at "
                    "rest) in minimal coordinates: dx/dt = A x + B u, y = C x + D u, with the FMU's inputs and "
                    "outputs (deviations from the operating point), names and units attached, rigid-body "
                    "modes kept.",
        epilog="examples:\n  cmsr linearize --output ss.mat\n  cmsr linearize models/paper_case.toml --tension 50 "
               "--modes 20 --output ss50.npz\n  cmsr linearize --tension 'arm[1].cable[1]=10' --output ss.npz",
        formatter_class=RAW)
    add_config_args(p)
    p.add_argument("--tension", action="append", default=[], metavar="T | arm[i].cable[j]=T",
                   help="operating-point cable tension in N: a number sets every cable, arm[i].cable[j]=T one "
                        "cable (repeatable; default: the model file's [inputs] tensions)")
    p.add_argument("--modes", type=int, default=None, metavar="N",
                   help="modal truncation: keep the rigid-body modes and the lowest N elastic modes")
    add_output_arg(p, "results/statespace.npz", ".npz or .mat file to write")
    p.set_defaults(execute=cmd_linearize)
