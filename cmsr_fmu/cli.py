"""The ``cmsr`` command line: one subcommand per job, flags mapped one-to-one onto the API.

Exit codes: 0 success, 1 simulation failed (e.g. Newton divergence), 2 usage or bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from . import config as config_mod
from .equilibrium import EquilibriumError
from .simulation import InputError, NewtonDivergence, Simulation

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def default_model(name: str = "paper_case.toml") -> Path:
    """The embedded model file (installed as ``cmsr_fmu.models``; the repo's ``models/``)."""
    repo = Path(__file__).resolve().parent.parent / "models" / name
    if repo.is_file():
        return repo
    return Path(str(resources.files("cmsr_fmu.models") / name))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors exit 2 with a one-line reason
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None,
                   help="model file (TOML); default: the embedded models/paper_case.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter by its dotted key, e.g. --set arm.backbone.E=120e6 (repeatable)")


def _load(args) -> config_mod.ModelConfig:
    path = Path(args.config) if args.config else default_model()
    return config_mod.load(path, list(args.overrides))


def cmd_simulate(args) -> int:
    overrides = list(args.overrides)
    if args.step is not None:
        overrides.append(f"solver.step={args.step!r}")
    args.overrides = overrides
    cfg = _load(args)
    stop = cfg.simulation.stop_time if args.stop_time is None else args.stop_time
    dt = cfg.simulation.output_interval if args.output_interval is None else args.output_interval
    import math

    if not (math.isfinite(stop) and stop > 0):
        raise config_mod.ConfigError([f"--stop-time {stop!r}: must be a finite time > 0 s"])
    if not (math.isfinite(dt) and 0 < dt <= stop and stop / dt <= 1e7):
        raise config_mod.ConfigError([f"--output-interval {dt!r}: must be > 0, at most --stop-time, and give at most "
                                      "1e7 rows"])
    sim = Simulation(cfg)
    result = sim.run(stop, dt, progress=None if not args.quiet else False)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    result.to_csv(out)
    print(f"wrote {out} ({len(result.time)} rows x {len(result.names) + 1} columns, "
          f"{sim.steps_taken} steps to t = {result.time[-1]:g} s)")
    return EXIT_OK


def _analysis(cfg):
    from . import linear
    from .system import CMSRSystem

    system = CMSRSystem(cfg)
    return system, linear.modal_analysis(system, system.make_inputs(tensions=cfg.tension_table()))


def _emit(data, as_json: bool, text: str) -> None:
    if as_json:
        print(json.dumps(data, indent=2))
    else:
        print(text)


def cmd_modes(args) -> int:
    cfg = _load(args)
    _, ma = _analysis(cfg)
    lines = [f"{cfg.name}: {ma.n_rigid} rigid-body modes dropped; coupled elastic modes",
             f"{'#':>3} {'f [Hz]':>10} {'symmetry':>14} {'component':>10} {'tip':>4}  KE base/arrays/arms"]
    for i, m in enumerate(ma.coupled, 1):
        e = m.energy
        lines.append(f"{i:>3} {m.frequency:>10.4f} {m.symmetry:>14} {m.component:>10} {m.tip_direction:>4}  "
                     f"{e['base']:.3f}/{e['arrays']:.3f}/{e['arms']:.3f}")
    d = ma.as_dict()
    lines.append("arms, symmetric bending (free base, arrays rigid) [Hz]: "
                 + ", ".join(f"{f:.4f}" for f in d["arms_symmetric_bending_hz"][:4]))
    lines.append("arrays, symmetric bending (free base, arms rigid) [Hz]: "
                 + ", ".join(f"{f:.4f}" for f in d["arrays_symmetric_bending_hz"][:4]))
    lines.append("arrays, clamped plate [Hz]: " + ", ".join(f"{f:.4f}" for f in d["arrays_clamped_hz"][:4]))
    _emit(d, args.json, "\n".join(lines))
    return EXIT_OK


def cmd_beating(args) -> int:
    from . import beating
    from .simulation import Simulation

    cfg = _load(args)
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
    _emit({"pairs": [p.as_dict() for p in pairs]}, args.json, "\n".join(lines))
    return EXIT_OK


def _parse_range(text: str) -> tuple[str, list[float]]:
    try:
        key, spec = text.split("=", 1)
        start, stop, n = spec.split(":")
        values = list(np.linspace(float(start), float(stop), int(n)))
    except ValueError:
        raise config_mod.ConfigError([f"--vary {text!r}: expected KEY=START:STOP:N, e.g. arm.backbone.E=30e6:150e6:9"]
                                     ) from None
    return key.strip(), values


def cmd_design(args) -> int:
    from . import beating

    cfg = _load(args)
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
    _emit({"key": key, "rows": rows, "avoided": avoided}, args.json, "\n".join(lines))
    return EXIT_OK


def cmd_build_fmu(args) -> int:
    from .fmu.build import build_fmu

    path = build_fmu(Path(args.config) if args.config else default_model(), Path(args.output))
    print(f"wrote {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cmsr", description="Continuum-manipulator space robot dynamics (cmsr-fmu).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("simulate", help="simulate a model and write a CSV of every output",
                       description="Simulate a model file and write the time history of every output "
                                   "(named as the FMU names them) to CSV.",
                       epilog="examples:\n  cmsr simulate\n  cmsr simulate models/paper_case.toml --set "
                              "arm.backbone.E=120e6 --stop-time 5 --output out/e120.csv",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_config_args(p)
    p.add_argument("--stop-time", type=float, default=None, help="end time in s (default: simulation.stop_time)")
    p.add_argument("--step", type=float, default=None, help="solver step in s (default: solver.step)")
    p.add_argument("--output-interval", type=float, default=None,
                   help="time between CSV rows in s (default: simulation.output_interval)")
    p.add_argument("--output", default="results/simulate.csv", help="CSV file to write (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(execute=cmd_simulate)

    for name, func, helptext, example in (
        ("modes", cmd_modes, "natural frequencies and classified modes at the equilibrium",
         "cmsr modes models/paper_case.toml --set arm.backbone.E=120e6 --json"),
        ("beating", cmd_beating, "beating predictor for close arm/array mode pairs",
         "cmsr beating models/paper_case.toml"),
    ):
        p = sub.add_parser(name, help=helptext, description=helptext + ".", epilog="example:\n  " + example,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        _add_config_args(p)
        p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
        p.set_defaults(execute=func)
    p = sub.add_parser("design", help="vary a design parameter and report where beating is avoided (paper Fig. 20)",
                       description="The paper's design rule (Fig. 20) over one parameter.",
                       epilog="example:\n  cmsr design models/paper_case.toml --vary arm.backbone.E=30e6:150e6:9",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_config_args(p)
    p.add_argument("--vary", required=True, metavar="KEY=START:STOP:N", help="parameter range (linear grid)")
    p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    p.set_defaults(execute=cmd_design)

    from . import cli_studies, statespace
    from .studies import paper

    statespace.register_cli(sub)
    cli_studies.register(sub)
    paper.register_cli(sub)
    p = sub.add_parser("build-fmu", help="build CMSR.fmu (FMI 2.0 co-simulation) from a model file",
                       description="Build the FMU with pythonfmu; the model file fixes the structure.",
                       epilog="example:\n  cmsr build-fmu --config models/cantilever_arm.toml --output out/CMSR.fmu",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=None, help="model file (default: the embedded paper case)")
    p.add_argument("--output", default="models/CMSR.fmu", help="FMU to write (default: %(default)s)")
    p.set_defaults(execute=cmd_build_fmu)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.execute(args)
    except config_mod.ConfigError as exc:
        sys.stderr.write(f"cmsr {args.command}: {exc}\n")
        return EXIT_USAGE
    except (InputError, ValueError) as exc:
        sys.stderr.write(f"cmsr {args.command}: bad input: {exc}\n")
        return EXIT_USAGE
    except (NewtonDivergence, EquilibriumError) as exc:
        sys.stderr.write(f"cmsr {args.command}: simulation failed: {exc}\n")
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
