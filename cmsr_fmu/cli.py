"""The ``cmsr`` command line: one subcommand per job, flags mapped one-to-one onto the API.

Exit codes: 0 success, 1 simulation failed (e.g. Newton divergence), 2 usage or bad input.
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

from . import config as config_mod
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
    if not (stop > 0 and dt > 0):
        raise config_mod.ConfigError([f"--stop-time {stop!r} and --output-interval {dt!r} must be > 0"])
    sim = Simulation(cfg)
    result = sim.run(stop, dt, progress=None if not args.quiet else False)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    result.to_csv(out)
    print(f"wrote {out} ({len(result.time)} rows x {len(result.names) + 1} columns, "
          f"{sim.steps_taken} steps to t = {result.time[-1]:g} s)")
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.execute(args)
    except config_mod.ConfigError as exc:
        sys.stderr.write(f"cmsr {args.command}: {exc}\n")
        return EXIT_USAGE
    except InputError as exc:
        sys.stderr.write(f"cmsr {args.command}: bad input: {exc}\n")
        return EXIT_USAGE
    except NewtonDivergence as exc:
        sys.stderr.write(f"cmsr {args.command}: simulation failed: {exc}\n")
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
