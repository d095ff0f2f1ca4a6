"""``cmsr simulate`` and ``cmsr build-fmu``: run a model, build its FMU."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from .. import config as config_mod
from ..fmu.build import FMI_VERSIONS
from ..input_profile import InputProfile, InputProfileError
from ..simulation import RESULT_FORMATS, Simulation
from .options import (
    EXIT_FAILED,
    EXIT_OK,
    RAW,
    UsageError,
    add_config_args,
    add_output_arg,
    check_output,
    load_config,
)


def cmd_simulate(args) -> int:
    out = check_output("--output", args.output, RESULT_FORMATS)
    overrides = list(args.overrides)
    if args.step is not None:
        overrides.append(f"solver.step={args.step!r}")
    args.overrides = overrides
    cfg = load_config(args)
    profile = None
    if args.inputs is not None:
        try:
            profile = InputProfile.read(args.inputs, cfg)
        except InputProfileError as exc:
            raise UsageError(f"--inputs {exc}") from None
    stop = cfg.simulation.stop_time if args.stop_time is None else args.stop_time
    dt = cfg.simulation.output_interval if args.output_interval is None else args.output_interval
    if not (math.isfinite(stop) and stop > 0):
        raise UsageError(f"--stop-time {stop!r}: must be a finite time > 0 s")
    if not (math.isfinite(dt) and 0 < dt <= stop and stop / dt <= 1e7):
        raise UsageError(f"--output-interval {dt!r}: must be > 0, at most --stop-time, and give at most "
                                      "1e7 rows")
    sim = Simulation(cfg)
    result = sim.run(stop, dt, inputs=profile, progress=None if not args.quiet else False)
    out.parent.mkdir(parents=True, exist_ok=True)
    result.save(out)
    print(f"wrote {out} ({len(result.time)} rows x {len(result.names) + 1} columns, "
          f"{sim.steps_taken} steps to t = {result.time[-1]:g} s)")
    return EXIT_OK


def cmd_build_fmu(args) -> int:
    from ..fmu.build import FmuBuildError, build_fmu, precompile

    out = check_output("--output", args.output, (".fmu",))
    model = Path(args.config) if args.config else config_mod.default_model()
    config_mod.load(model)  # the model file's errors before the build
    try:
        precompile(build_fmu(model, out, args.fmi_version), args.fmi_version)  # its first run compiles nothing
    except FmuBuildError as exc:
        sys.stderr.write(f"cmsr build-fmu: {exc}\n")
        return EXIT_FAILED
    print(f"wrote {out}")  # as the user named it, like every other subcommand
    return EXIT_OK


def register(sub) -> None:
    """Add ``simulate`` and ``build-fmu`` to the ``cmsr`` subparsers ``sub``."""
    p = sub.add_parser("simulate", help="simulate a model and write a CSV of every output",
                       description="Simulate a model file and write the time history of every output "
                                   "(named as the FMU names them) to CSV.",
                       epilog="examples:\n  cmsr simulate\n  cmsr simulate models/paper_case.toml --set "
                              "arm.backbone.E=120e6 --stop-time 5 --output results/e120.mat\n"
                              "  cmsr simulate models/paper_case.toml --set 'arm.initial_tip_velocity=[0,0,0]' \\\n"
                              "      --inputs profile.csv --stop-time 3 --output results/open_loop.csv\n\n"
                              "profile.csv (a 20 N step on arm 1's +z cable at t = 1 s):\n"
                              "  time,arm[1].cable[1].tension\n  0,0\n  1,0\n  1,20\n  3,20",
                       formatter_class=RAW)
    add_config_args(p)
    p.add_argument("--stop-time", type=float, default=None, help="end time in s (default: simulation.stop_time)")
    p.add_argument("--step", type=float, default=None, help="solver step in s (default: solver.step)")
    p.add_argument("--output-interval", type=float, default=None,
                   help="time between CSV rows in s (default: simulation.output_interval)")
    p.add_argument("--inputs", default=None, metavar="PROFILE.csv",
                   help="time-varying inputs: a CSV with a time column and columns named as the FMU inputs, "
                        "interpolated linearly (a repeated time makes a step) and held over each output interval")
    add_output_arg(p, "results/simulate.csv", "results file: .csv, .mat (MATLAB) or .npz (NumPy), by its suffix")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(execute=cmd_simulate)

    p = sub.add_parser("build-fmu", help="build CMSR.fmu (FMI 2.0 or 3.0 co-simulation) from a model file",
                       description="Build the FMU with pythonfmu (FMI 2.0) or pythonfmu3 (FMI 3.0); the model "
                                   "file fixes the structure.",
                       epilog="example:\n  cmsr build-fmu --config models/cantilever_arm.toml --output out/CMSR.fmu",
                       formatter_class=RAW)
    p.add_argument("--config", default=None, help="model file (default: the embedded paper case)")
    add_output_arg(p, "models/CMSR.fmu", "FMU to write")
    p.add_argument("--fmi-version", type=int, choices=FMI_VERSIONS, default=2,
                   help="2: FMI 2.0 (pythonfmu), 3: FMI 3.0 (pythonfmu3); default: %(default)s")
    p.set_defaults(execute=cmd_build_fmu)
