"""``cmsr statics`` and ``cmsr build-controller``: the arms commanded by pose (inverse statics) and
the reference controller designed from the plant, as a controller FMU."""

from __future__ import annotations

import re
import sys

import numpy as np

from .options import (
    EXIT_FAILED,
    EXIT_OK,
    RAW,
    UsageError,
    add_config_args,
    add_output_arg,
    check_output,
    emit,
    load_config,
)

TIP = re.compile(r"^\s*(\d+)\s*=\s*([^,]+),([^,]+),([^,]+)\s*$")


def parse_tips(items: list[str], n_arms: int) -> dict[int, np.ndarray]:
    """``--tip I=X,Y,Z`` items (1-based arm index, base frame, m) -> ``{arm index (0-based): (3,)}``."""
    targets = {}
    for item in items:
        m = TIP.match(item)
        if not m:
            raise UsageError(f"--tip {item!r}: expected I=X,Y,Z (arm number, tip position in the base frame in m), "
                             "e.g. --tip 1=2.98,-0.5,0.2")
        arm = int(m[1])
        if not 1 <= arm <= n_arms:
            raise UsageError(f"--tip {item!r}: arm {arm} does not exist (the model has {n_arms} arm(s))")
        try:
            position = np.array([float(m[k]) for k in (2, 3, 4)])
        except ValueError:
            raise UsageError(f"--tip {item!r}: the coordinates must be numbers") from None
        if not np.all(np.isfinite(position)):
            raise UsageError(f"--tip {item!r}: the coordinates must be finite")
        if arm - 1 in targets:
            raise UsageError(f"--tip: arm {arm} is given twice")
        targets[arm - 1] = position
    return targets


def _bounds(args) -> dict:
    if not (np.isfinite(args.min_tension) and np.isfinite(args.max_tension)
            and 0 <= args.min_tension < args.max_tension):
        raise UsageError(f"--min-tension {args.min_tension:g} / --max-tension {args.max_tension:g}: need "
                         "0 <= min < max (N; a cable cannot push)")
    return {"min_tension": args.min_tension, "max_tension": args.max_tension}


def cmd_statics(args) -> int:
    from ..analysis.statics import UnreachableTarget, inverse_statics
    from ..system import CMSRSystem

    cfg = load_config(args)
    targets = parse_tips(args.tip, cfg.arm.count)
    bounds = _bounds(args)
    if cfg.cables_per_arm == 0:
        raise UsageError("the model has no cables: its tips cannot be commanded by tension")
    try:
        result = inverse_statics(CMSRSystem(cfg), targets, **bounds)
    except UnreachableTarget as exc:
        sys.stderr.write(f"cmsr statics: {exc}\n")
        if args.json:
            print(json_unreachable(exc))
        return EXIT_FAILED
    lines = [f"{cfg.name}: tensions [N] holding the tips (base held, base frame), least squares above "
             f"{bounds['min_tension']:g} N, at most {bounds['max_tension']:g} N"]
    for a in range(cfg.arm.count):
        lines.append(f"  arm[{a + 1}]: " + "  ".join(f"{t:8.3f}" for t in result.tensions[a]))
    for a, target in sorted(targets.items()):
        lines.append(f"  arm[{a + 1}] tip {_xyz(result.tips[a])} m, target {_xyz(target)} m, "
                     f"error {result.error(a):.2e} m")
    lines.append(f"{result.iterations} iterations")
    emit(result.as_dict(), args.json, "\n".join(lines))
    return EXIT_OK


def cmd_build_controller(args) -> int:
    from ..analysis.statics import UnreachableTarget
    from ..control.design import DesignSettings, design_controller
    from ..control.law import DesignError
    from ..fmu.controller_build import build_controller_fmu

    out = check_output("--output", args.output, (".fmu",))
    design_out = check_output("--design", args.design, (".json",)) if args.design else None
    cfg = load_config(args)
    targets = parse_tips(args.tip, cfg.arm.count)
    bounds = _bounds(args)
    try:
        settings = DesignSettings(step=args.step, **bounds)
        design = design_controller(cfg, targets, settings)
    except UnreachableTarget as exc:
        sys.stderr.write(f"cmsr build-controller: {exc}\n")
        return EXIT_FAILED
    except DesignError as exc:
        raise UsageError(str(exc)) from None
    if design_out is not None:
        design.save(design_out)
    build_controller_fmu(design, out)
    poles = design.dominant_poles(np.full((design.n_arms, 3), 1e-3), 4)
    print(f"wrote {out}: controller of {cfg.name} for tips "
          + ", ".join(f"arm[{a + 1}] {_xyz(design.targets[a])}" for a in range(design.n_arms))
          + f" m; sample time {design.step:g} s; tensions in [0, {design.max_tension:g}] N; {design.A.shape[0]} states "
          f"({design.frequencies.size} modes below {settings.max_frequency:g} Hz); dominant closed-loop poles "
          + ", ".join(_pole_text(p) for p in poles))
    return EXIT_OK


def _pole_text(pole: dict) -> str:
    if pole["damping"] > 1.0 - 1e-9:  # a real pole: its time constant
        return f"real, {1.0 / (2 * np.pi * pole['frequency_hz']):.3g} s"
    return f"{pole['frequency_hz']:.3g} Hz, damping {pole['damping']:.2f}"


def json_unreachable(exc) -> str:
    import json

    return json.dumps({"error": str(exc), "arm": exc.arm, "distance_m": exc.distance,
                       "nearest_tip": exc.nearest.tolist(), "reason": exc.reason}, indent=2)


def _xyz(v) -> str:
    return "(" + ", ".join(f"{c:.4f}" for c in v) + ")"


def register(sub) -> None:
    """Add ``statics`` and ``build-controller`` to the ``cmsr`` subparsers ``sub``."""
    p = sub.add_parser(
        "statics", help="inverse statics: the cable tensions that put arm tips at target positions",
        description="The nonnegative cable tensions whose static equilibrium (base held, as cmsr linearize holds "
                    "it) puts each given arm tip at its target position in the base frame.  With more cables than "
                    "target coordinates the tensions are chosen by least squares above --min-tension; every "
                    "tension stays within [--min-tension, --max-tension].  A target out of reach exits with code 1 "
                    "and names the arm, the distance left and the nearest tip position reached.",
        epilog="examples:\n  cmsr statics --tip 1=2.98,-0.5,0.2 --tip 2=2.98,0.5,0.2\n"
               "  cmsr statics models/paper_case.toml --tip 1=2.9,-0.4,0.3 --min-tension 5 --json",
        formatter_class=RAW)
    add_config_args(p)
    _add_target_args(p)
    p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout: tensions under the FMU input "
                   "names, reached tips, errors")
    p.set_defaults(execute=cmd_statics)


    p = sub.add_parser(
        "build-controller", help="design the reference arm controller from the plant and build it as an FMU",
        description="Design the reference arm controller (LQG with integral action about the inverse-statics "
                    "operating point of the given tips, discrete at --step; docs/control.md) and build it as an FMI "
                    "2.0 co-simulation FMU whose inputs carry the names of the CMSR.fmu outputs it reads and whose "
                    "outputs carry the names of the CMSR.fmu inputs it drives, so that any master connects them by "
                    "name.  The target tips are inputs too (arm[i].tip.target.x|y|z, default the design's).",
        epilog="examples:\n  cmsr build-controller --tip 1=2.98,-0.5,0.2 --tip 2=2.98,0.5,0.2 "
               "--output ArmController.fmu\n"
               "  cmsr build-controller models/paper_case.toml --set arm.backbone.E=120e6 --tip 1=2.95,-0.5,0.3 "
               "--design design.json",
        formatter_class=RAW)
    add_config_args(p)
    _add_target_args(p, min_tension=5.0)
    p.add_argument("--step", type=float, default=0.01, metavar="H",
                   help="sample time = the master's communication step, s (default: %(default)s)")
    p.add_argument("--design", default=None, metavar="FILE.json", help="also write the design (gains, observer, "
                   "operating point) as JSON")
    add_output_arg(p, "ArmController.fmu", "controller FMU to write")
    p.set_defaults(execute=cmd_build_controller)


def _add_target_args(p, min_tension: float = 0.0) -> None:
    p.add_argument("--tip", action="append", default=[], required=True, metavar="I=X,Y,Z",
                   help="target tip position of arm I (1-based) in the base frame, m (repeatable)")
    p.add_argument("--min-tension", type=float, default=min_tension, metavar="N",
                   help="pretension floor: every tension at least this (default: %(default)s N)")
    p.add_argument("--max-tension", type=float, default=100.0, metavar="N",
                   help="the largest tension a cable takes (default: %(default)s N)")


__all__ = ["register", "parse_tips"]
