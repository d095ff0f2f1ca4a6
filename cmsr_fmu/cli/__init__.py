"""The ``cmsr`` command line: one subcommand per job, flags mapped one-to-one onto the API.

Subcommands by group: ``run`` (simulate, build-fmu), ``analysis`` (modes, beating, design,
linearize), ``studies`` (sweep, plot, snapshot, paper); shared options in ``options``.
Exit codes: 0 success, 1 simulation failed (e.g. Newton divergence), 2 usage or bad input,
3 a sweep point lost (its worker failed).
"""

from __future__ import annotations

import sys

from .. import config as config_mod
from ..analysis.equilibrium import EquilibriumError
from ..simulation import InputError, NewtonDivergence
from . import analysis, control, run, studies
from .options import EXIT_FAILED, EXIT_USAGE, Parser, UsageError

__all__ = ["build_parser", "main"]


def build_parser() -> Parser:
    parser = Parser(prog="cmsr", description="Continuum-manipulator space robot dynamics (cmsr-fmu).")
    parser.add_argument("--version", action="version", version=f"cmsr-fmu {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for group in (run, analysis, control, studies):
        group.register(sub)
    return parser


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("cmsr-fmu")
    except metadata.PackageNotFoundError:
        return "(not installed)"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.execute(args)
    except config_mod.ConfigError as exc:
        sys.stderr.write(f"cmsr {args.command}: {exc}\n")
        return EXIT_USAGE
    except UsageError as exc:
        sys.stderr.write(f"cmsr {args.command}: {exc}\n")
        return EXIT_USAGE
    except InputError as exc:
        sys.stderr.write(f"cmsr {args.command}: bad input: {exc}\n")
        return EXIT_USAGE
    except (NewtonDivergence, EquilibriumError) as exc:
        sys.stderr.write(f"cmsr {args.command}: simulation failed: {exc}\n")
        return EXIT_FAILED
