"""``cmsr simulate`` and ``cmsr build-fmu``: run a model, build its FMU."""

from __future__ import annotations

import math
from pathlib import Path

from .. import config as config_mod
from ..simulation import Simulation
from .options import EXIT_OK, RAW, add_config_args, load_config


def cmd_simulate(args) -> int:
    overrides = list(args.overrides)
    if args.step is not None:
        overrides.append(f"solver.step={args.step!r}")
    args.overrides = overrides
    cfg = load_config(args)
    stop = cfg.simulation.stop_time if args.stop_time is None else args.stop_time
    dt = cfg.simulation.output_interval if args.output_interval is None else args.output_interval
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


def cmd_build_fmu(args) -> int:
    from ..fmu.build import build_fmu

    path = build_fmu(Path(args.config) if args.config else config_mod.default_model(), Path(args.output))
    print(f"wrote {path}")
    return EXIT_OK


def register(sub) -> None:
    """Add ``simulate`` and ``build-fmu`` to the ``cmsr`` subparsers ``sub``."""
    p = sub.add_parser("simulate", help="simulate a model and write a CSV of every output",
                       description="Simulate a model file and write the time history of every output "
                                   "(named as the FMU names them) to CSV.",
                       epilog="examples:\n  cmsr simulate\n  cmsr simulate models/paper_case.toml --set "
                              "arm.backbone.E=120e6 --stop-time 5 --output out/e120.csv",
                       formatter_class=RAW)
    add_config_args(p)
    p.add_argument("--stop-time", type=float, default=None, help="end time in s (default: simulation.stop_time)")
    p.add_argument("--step", type=float, default=None, help="solver step in s (default: solver.step)")
    p.add_argument("--output-interval", type=float, default=None,
                   help="time between CSV rows in s (default: simulation.output_interval)")
    p.add_argument("--output", default="results/simulate.csv", help="CSV file to write (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(execute=cmd_simulate)

    p = sub.add_parser("build-fmu", help="build CMSR.fmu (FMI 2.0 co-simulation) from a model file",
                       description="Build the FMU with pythonfmu; the model file fixes the structure.",
                       epilog="example:\n  cmsr build-fmu --config models/cantilever_arm.toml --output out/CMSR.fmu",
                       formatter_class=RAW)
    p.add_argument("--config", default=None, help="model file (default: the embedded paper case)")
    p.add_argument("--output", default="models/CMSR.fmu", help="FMU to write (default: %(default)s)")
    p.set_defaults(execute=cmd_build_fmu)
