"""What every ``cmsr`` subcommand shares: exit codes, the parser class, the model-file options
and their loading, JSON-or-text output."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable
from pathlib import Path

from .. import config as config_mod

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_LOST = 3  # cmsr sweep: a point was lost (its worker or the cluster failed, not the simulation)
RAW = argparse.RawDescriptionHelpFormatter


class UsageError(ValueError):
    """A command-line option that cannot be used (names the option and why); exit 2."""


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


def check_output(option: str, path: str | Path, suffixes: Iterable[str] = ()) -> Path:
    """The file ``option`` will write, checked before any work is done: a known suffix (if
    ``suffixes``), not a directory, and a folder that exists or can be made and is writable."""
    path = Path(path)
    suffixes = tuple(suffixes)
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name"
                                      + (f" ({', '.join(suffixes)})" if suffixes else ""))
    if suffixes and path.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {path}: unknown file type {path.suffix or '(no suffix)'}; "
                                      f"use {', '.join(suffixes)}")
    for folder in path.parents:
        if folder.exists():
            if not folder.is_dir():
                raise UsageError(f"{option} {path}: {folder} is a file, not a folder")
            if not os.access(folder, os.W_OK | os.X_OK):
                raise UsageError(f"{option} {path}: cannot write in {folder} (permission denied)")
            break
    return path


def add_output_arg(p: argparse.ArgumentParser, default: str | None, what: str) -> None:
    """``--output FILE`` (also spelled ``--out``), the one name every subcommand uses; missing
    folders on its path are made."""
    p.add_argument("--output", "--out", dest="output", default=default, metavar="FILE",
                   help=what + (" (default: %(default)s)" if default else "") + "; missing folders are made")
