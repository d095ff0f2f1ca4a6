"""What every ``cmsr`` subcommand shares: exit codes, the parser class, the model-file options
and their loading, JSON-or-text output."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import config as config_mod

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
RAW = argparse.RawDescriptionHelpFormatter


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors exit 2 with a one-line reason
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None,
                   help="model file (TOML); default: the embedded models/paper_case.toml")
    add_set_arg(p)


def add_set_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter by its dotted key, e.g. --set arm.backbone.E=120e6 (repeatable)")


def load_config(args) -> config_mod.ModelConfig:
    path = Path(args.config) if args.config else config_mod.default_model()
    return config_mod.load(path, list(args.overrides))


def emit(data, as_json: bool, text: str) -> None:
    if as_json:
        print(json.dumps(data, indent=2))
    else:
        print(text)
