"""``cmsr sweep``, ``plot``, ``snapshot`` and ``paper``: parameter studies, pictures and the
paper's figures.  Exit codes as ``cmsr``: for ``sweep`` 1 means at least one point failed,
3 (``EXIT_LOST``) that at least one was lost."""

from __future__ import annotations

import functools
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from ..plots import DPI
from .options import (
    EXIT_FAILED,
    EXIT_LOST,
    EXIT_OK,
    EXIT_USAGE,
    RAW,
    UsageError,
    add_config_args,
    add_output_arg,
    add_set_arg,
    check_output,
    load_config,
)

PICTURES = (".png", ".pdf", ".svg")



def _sweep_mod():
    from cmsr_fmu.studies import sweep as sweep_mod  # cmsr_fmu/studies/sweep.py

    return sweep_mod


def _usage_errors(func):
    """Sweep/plot request errors exit 2 with a one-line reason, like ConfigError in ``cmsr``."""

    @functools.wraps(func)
    def wrapper(args):
        from ..plots import PlotError

        try:
            return func(args)
        except (_sweep_mod().SweepError, PlotError) as exc:
            sys.stderr.write(f"cmsr {args.command}: {exc}\n")
            return EXIT_USAGE

    return wrapper


# ---------------------------------------------------------------------------------------------
# cmsr sweep
# ---------------------------------------------------------------------------------------------
@_usage_errors
def cmd_sweep(args) -> int:
    sw = _sweep_mod()
    if args.list_metrics:
        for name, m in sw.METRICS.items():
            default = " (default)" if name in sw.DEFAULT_METRICS else ""
            print(f"{name:22} [{m.unit or '-'}] {m.doc}{default}")
        return EXIT_OK
    if args.output:
        check_output("--output", args.output, (".csv",))
    if args.vary and args.points:
        raise sw.SweepError("give --vary or --points, not both")
    if not args.vary and not args.points:
        raise sw.SweepError("nothing to sweep: give --vary KEY=START:STOP:N (repeatable) or --points FILE")
    vary = None
    if args.vary:
        vary = {}
        for text in args.vary:
            key, values = sw.parse_vary(text)
            if key in vary:
                raise sw.SweepError(f"--vary {key} given twice")
            vary[key] = values
    cfg = load_config(args)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sw.SweepWarning)  # lost points are reported below
            rows = sw.sweep(cfg, vary=vary, points=args.points, metrics=args.metric or None,
                            stop_time=args.stop_time, workers=args.workers, scheduler=args.scheduler,
                            out=args.output, progress=False if args.quiet else None,
                            output_interval=args.output_interval, retry_failed=args.retry_failed,
                            histories=args.save_histories, fmu=args.fmu)
    except sw.SweepLostError as exc:
        rows = exc.rows
    keys = sw.sweep_keys(rows)
    metrics = [m for m in (args.metric or sw.DEFAULT_METRICS)]
    print(_table(rows, keys, metrics))
    failed = [r for r in rows if r["status"] == "failed"]
    lost = [r for r in rows if r["status"] == "lost"]
    where = f"{args.output}" if args.output else "(no --output file)"
    print(f"{len(rows)} points, {len(failed)} failed{f', {len(lost)} lost' if lost else ''}; results in {where}")
    for r in failed + lost:
        print(f"  {sw.describe_point(r, keys)} {r['status']}: {r['error']}", file=sys.stderr)
    if lost:
        print(f"cmsr sweep: {len(lost)} point(s) lost: their worker or the cluster failed, not the simulation; "
              "the same command runs them again", file=sys.stderr)
        return EXIT_LOST
    return EXIT_FAILED if failed else EXIT_OK


def _table(rows, keys, metrics) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.5g}"
        return str(v)

    head = [*keys, *metrics, "status"]
    body = [[fmt(r.get(c, "")) for c in head] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# cmsr plot
# ---------------------------------------------------------------------------------------------
def _is_sweep_csv(path: Path) -> bool:
    try:
        with open(path) as fh:
            header = fh.readline().strip().split(",")
    except OSError:
        return False
    return "status" in header and "point" in header


@_usage_errors
def cmd_plot(args) -> int:
    from .. import plots
    from ..studies.sweep_plots import plot_sweep

    path = Path(args.result)
    if not path.is_file():
        raise plots.PlotError(f"{path}: file not found")
    out = check_output("--output", args.output or path.with_suffix(".png"), PICTURES)
    if args.sweep or args.metric or _is_sweep_csv(path):
        if not _is_sweep_csv(path):
            raise plots.PlotError(f"{path}: --sweep/--metric need a `cmsr sweep` results CSV")
        if args.vars:
            raise plots.PlotError("--vars is for time histories; a sweep plot takes --sweep and --metric")
        axes = {}
        for text in args.sweep or []:
            axis, _, key = text.rpartition("=")
            axis = axis or "x"
            if axis not in ("x", "y") or not key:
                raise plots.PlotError(f"--sweep {text!r}: expected x=KEY or y=KEY")
            axes[axis] = key
        plot_sweep(path, x=axes.get("x"), y=axes.get("y"), metrics=args.metric or None, out=out, title=args.title,
                   dpi=args.dpi)
    else:
        plots.plot_history(path, vars=args.vars or None, out=out, title=args.title, dpi=args.dpi)
    print(f"wrote {out}")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# cmsr snapshot
# ---------------------------------------------------------------------------------------------
def parse_times(tokens) -> list[float]:
    """``["0", "5", "10"]``, ``["0,5,10"]`` or ``["0:20:5"]`` (START:STOP:N) -> sorted times."""
    from ..plots import PlotError

    out: list[float] = []
    try:
        for tok in tokens:
            for part in (p for p in tok.split(",") if p.strip()):
                if ":" in part:
                    a, b, n = part.split(":")
                    out += list(np.linspace(float(a), float(b), int(n)))
                else:
                    out.append(float(part))
    except ValueError:
        raise PlotError(f"--times {' '.join(tokens)}: expected numbers (s) or START:STOP:N") from None
    if any(t < 0 for t in out):
        raise PlotError("--times: times must be >= 0")
    return sorted(dict.fromkeys(float(t) for t in out))


def _check_against_csv(cfg, states, csv_path: Path) -> list[str]:
    """Compare the re-simulated tips with the CSV's rows at the same times (warnings)."""
    from ..plots import read_history
    from ..system import CMSRSystem

    names, t, values = read_history(csv_path)
    col = {n: i for i, n in enumerate(names)}
    system = CMSRSystem(cfg)
    warnings = []
    for time_, q in states:
        k = int(np.argmin(np.abs(t - time_)))
        if abs(t[k] - time_) > 1e-9 * max(1.0, time_):
            continue
        for a in range(system.n_arms):
            cols = [f"arm[{a + 1}].tip.position.{c}" for c in "xyz"]
            if not all(c in col for c in cols):
                continue
            csv_tip = values[k, [col[c] for c in cols]]
            sim_tip = q[system.tip_dofs(a)[:3]]
            err = float(np.max(np.abs(csv_tip - sim_tip)))
            if err > 1e-6 + 1e-4 * float(np.max(np.abs(csv_tip))):
                warnings.append(f"at t = {time_:g} s arm {a + 1}'s tip is {sim_tip.round(6).tolist()} m here but "
                                f"{csv_tip.round(6).tolist()} m in {csv_path} (off by {err:.3g} m): "
                                "is this the model (and --set) that produced the CSV?")
    return warnings


@_usage_errors
def cmd_snapshot(args) -> int:
    from .. import snapshots
    from ..plots import PlotError, read_history

    src = Path(args.source) if args.source else None
    times = parse_times(args.times) if args.times else None
    magnify = None if args.magnify == "auto" else _magnification(args.magnify)
    view = _view(args.view)
    if args.output:
        check_output("--output", args.output, PICTURES)
    if args.animate:
        check_output("--animate", args.animate, (".gif",))
    if args.save_states:
        check_output("--save-states", args.save_states, (".npz",))
    csv_source = None
    if src is not None and src.suffix.lower() == ".npz":  # a states file: draw, no simulation
        if args.overrides or args.model:
            raise PlotError("a states file carries its model: --model and --set do not apply")
        cfg, states = snapshots.load_states(src)
        if times is not None:
            have = np.array([t for t, _ in states])
            pick = []
            for t in times:
                k = int(np.argmin(np.abs(have - t)))
                if abs(have[k] - t) > 1e-9 * max(1.0, t):
                    raise PlotError(f"--times {t:g}: not in {src} (it holds t = "
                                    f"{', '.join(f'{x:g}' for x in have)} s)")
                pick.append(states[k])
            states = pick
    else:
        if src is not None and src.suffix.lower() == ".csv":  # a results CSV: re-simulate its model
            if not args.model:
                raise PlotError(f"{src} is a results CSV: it holds outputs, not the full state; give the model "
                                "that produced it with --model FILE (and the same --set) to re-simulate")
            csv_source = src
            _, t_csv, _ = read_history(src)
            if times is None:
                times = parse_times([f"{t_csv[0]}:{t_csv[-1]}:4"])
            late = [t for t in times if t > t_csv[-1] + 1e-9]
            if late:
                raise PlotError(f"--times {late[0]:g}: after the end of {src} (t = {t_csv[-1]:g} s)")
            args.config = args.model
        else:
            if args.model:
                raise PlotError("--model is for a results CSV; give the model file as the first argument")
            args.config = args.source
        cfg = load_config(args)
        if times is None:
            times = parse_times([f"0:{cfg.simulation.stop_time}:4"])
        states = snapshots.simulate_states(cfg, times, progress=not args.quiet and sys.stderr.isatty())
        if csv_source is not None:
            for w in _check_against_csv(cfg, states, csv_source):
                sys.stderr.write(f"cmsr snapshot: warning: {w}\n")
    if args.save_states:
        snapshots.save_states(args.save_states, cfg, states)
        print(f"wrote {args.save_states} ({len(states)} states)")
    if args.output or not args.animate:
        out = args.output or "results/snapshot.png"
        snapshots.plot_snapshot(cfg, states, magnify=magnify, out=out, view=view, columns=args.columns, dpi=args.dpi)
        print(f"wrote {out} ({len(states)} views)")
    if args.animate:
        n = snapshots.animate(cfg, states, args.animate, magnify=magnify, fps=args.fps, view=view)
        print(f"wrote {args.animate} ({n} frames)")
    return EXIT_OK


def _magnification(text: str) -> float:
    from ..plots import PlotError

    try:
        k = float(text)
    except ValueError:
        raise PlotError(f"--magnify {text!r}: expected a number >= 0 or 'auto'") from None
    if not (k >= 0 and np.isfinite(k)):
        raise PlotError(f"--magnify {text}: must be a finite number >= 0 (or 'auto')")
    return k


def _view(text: str) -> tuple[float, float]:
    from ..plots import PlotError

    try:
        elev, azim = (float(v) for v in text.split(","))
    except ValueError:
        raise PlotError(f"--view {text!r}: expected ELEV,AZIM in degrees, e.g. 24,-28") from None
    return elev, azim


# ---------------------------------------------------------------------------------------------
# Registration
# ---------------------------------------------------------------------------------------------
SWEEP_EPILOG = """examples:
  cmsr sweep models/paper_case.toml --vary arm.backbone.E=30e6:150e6:20 \\
      --set solver.step=0.01 --set "arm.initial_tip_velocity=[0,0,0.5]" \\
      --stop-time 80 --workers 2 --output results/sweep_E.csv
  cmsr sweep models/paper_case.toml --vary arm.backbone.E=30e6:150e6:5 \\
      --vary arm.backbone.diameter=0.03,0.04 --metric edge_amplitude --metric arm_f2 --stop-time 20
  cmsr sweep models/paper_case.toml --points points.csv --scheduler tcp://10.0.0.5:8786
  cmsr sweep --list-metrics

Re-running the same command skips the points already in --output (resumable); an --output
file holding another sweep (model fingerprint, stop time or output interval) is refused.
Metrics: edge_amplitude, beat_period, tip_displacement, array_energy_share, arm_f1, arm_f2
(default), array_f1, beat_period_linear, beat_fraction_linear (see --list-metrics).

exit codes:
  0  every point ok
  1  a point failed (the simulation or the point's values; its row holds the error)
  2  bad usage (an unknown key or metric, an --output file of another sweep, ...)
  3  a point was lost (its worker or the cluster failed; the same command runs it again)"""

PLOT_EPILOG = """examples:
  cmsr plot results/simulate.csv --output results/history.png
  cmsr plot results/simulate.csv --vars "arm[*].tip.position.z" "array[*].edge.middle" energy.total
  cmsr plot results/sweep_E.csv --sweep x=arm.backbone.E --metric edge_amplitude --metric arm_f2
  cmsr plot results/sweep_2d.csv --sweep x=arm.backbone.E --sweep y=arm.backbone.diameter \\
      --metric edge_amplitude

A `cmsr simulate` CSV gives stacked time histories (one panel per --vars entry: names
separated by commas, '*' matches anything); a `cmsr sweep` CSV gives metric versus parameter
(one panel per --metric) or, with --sweep y=KEY, heat maps."""

SNAPSHOT_EPILOG = """examples:
  cmsr snapshot models/paper_case.toml --set "arm.initial_tip_velocity=[0,0,0.5]" \\
      --times 0 5 10 15 --magnify 50 --output results/snapshot.png
  cmsr snapshot models/paper_case.toml --times 0:20:81 --magnify 50 --animate results/robot.gif \\
      --save-states results/states.npz
  cmsr snapshot results/states.npz --times 5 10 --magnify 100 --output results/two.png
  cmsr snapshot results/simulate.csv --model models/paper_case.toml --times 10 20

SOURCE is a model file (simulated to the requested times), a states file written by
--save-states (drawn as it is; it carries the model), or a `cmsr simulate` CSV, which holds
outputs only: then --model (and the same --set) gives its model, the model is re-simulated
and checked against the CSV's tip positions."""


# ---------------------------------------------------------------------------------------------
# cmsr paper
# ---------------------------------------------------------------------------------------------
def cmd_paper(args) -> int:
    from ..studies import paper

    sweep = None
    if args.sweep is not None:
        try:
            sweep = [float(x) for x in args.sweep.split(",")]
        except ValueError:
            sweep = []
        if not sweep or any(not (np.isfinite(x) and x > 0) for x in sweep):
            raise UsageError(f"--sweep {args.sweep!r}: give positive finite moduli in Pa, "
                                          "comma-separated")
    if args.out_flag is not None:
        args.out_dir = args.out_flag
    if args.report is not None:
        if args.quick or sweep is not None:
            raise UsageError("--report renders the full reproduction: not with --quick or --sweep")
        check_output("--report", args.report, (".md",))
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: give at least 1 (simulations at once)")
    summary = paper.reproduce(args.out_dir, quick=args.quick, progress=not args.quiet, sweep_E=sweep,
                              cache_dir=args.cache, workers=args.workers)
    if args.report is not None:
        from ..studies import paper_report

        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(paper_report.render(summary))
    print(json.dumps({"edge_amplitude_mm": summary["edge_amplitude_mm"], "total_wall_s": summary["total_wall_s"],
                      "out_dir": str(args.out_dir)}, indent=2, default=float))
    return EXIT_OK


def register(sub) -> None:
    """Add ``sweep``, ``plot``, ``snapshot`` and ``paper`` to the ``cmsr`` subparsers ``sub``."""
    p = sub.add_parser("sweep", help="parameter sweep: one simulation per point, metrics per point (CSV)",
                       description="Run a model over a grid of parameter values (or a list of points), one "
                                   "simulation and linear analysis per point, in a local process pool or on a "
                                   "Dask cluster; one CSV row per finished point.",
                       epilog=SWEEP_EPILOG, formatter_class=RAW)
    add_config_args(p)
    p.add_argument("--vary", action="append", default=[], metavar="KEY=START:STOP:N",
                   help="varied parameter: N values from START to STOP, or KEY=V1,V2,... (repeatable: full grid)")
    p.add_argument("--points", default=None, metavar="FILE",
                   help="instead of --vary: a CSV (header of keys, one point per row) or JSON list of points")
    p.add_argument("--metric", action="append", default=[], metavar="NAME",
                   help="metric to compute (repeatable; default: edge_amplitude, beat_period, tip_displacement, "
                        "array_energy_share, arm_f1, arm_f2)")
    p.add_argument("--list-metrics", action="store_true", help="list the metrics and exit")
    p.add_argument("--stop-time", type=float, default=None, help="simulated time per point in s "
                                                                 "(default: simulation.stop_time)")
    p.add_argument("--output-interval", type=float, default=None,
                   help="sampling of the time histories in s (default: simulation.output_interval)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, metavar="N",
                       help="local worker processes (default: %(default)s; 0: one per core)")
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="run on this Dask distributed scheduler instead (needs dask[distributed]; the "
                            "workers need cmsr-fmu installed)")
    add_output_arg(p, "results/sweep.csv", "results CSV; finished points in it are skipped")
    p.add_argument("--retry-failed", action="store_true", help="run the points that failed before again")
    p.add_argument("--fmu", action="store_true",
                   help="simulate each point through CMSR.fmu (FMPy) built from the model; the varied keys must be "
                        "FMU parameters")
    p.add_argument("--save-histories", default=None, metavar="DIR",
                   help="also write each point's time history to DIR/point_NNNN.csv")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(execute=cmd_sweep)

    p = sub.add_parser("plot", help="plot time histories or sweep results (PNG, paper style)",
                       description="Plot a `cmsr simulate` CSV as stacked time histories, or a `cmsr sweep` "
                                   "CSV as metric versus parameter / heat map.",
                       epilog=PLOT_EPILOG, formatter_class=RAW)
    p.add_argument("result", help="results CSV (from cmsr simulate or cmsr sweep)")
    p.add_argument("--vars", nargs="+", default=None, metavar="NAMES",
                   help="one panel per entry: output names, comma-separated, '*' as wildcard")
    p.add_argument("--sweep", action="append", default=[], metavar="x=KEY",
                   help="parameter on the x axis (x=KEY) or, for a heat map, also the y axis (y=KEY)")
    p.add_argument("--metric", action="append", default=[], metavar="NAME",
                   help="sweep metric to plot (repeatable: one panel each)")
    p.add_argument("--title", default=None, help="figure title")
    p.add_argument("--dpi", type=float, default=None,
                   help=f"resolution of a PNG (default: {DPI:g}); .pdf and .svg are vector")
    add_output_arg(p, None, "picture file, .png, .pdf or .svg (default: RESULT with .png)")
    p.set_defaults(execute=cmd_plot)

    p = sub.add_parser("snapshot", help="3D views of the robot at given times (PNG) or an animation (GIF)",
                       description="Draw the robot (base, deformed arrays, backbones with disks) at the "
                                   "requested times, the arrays' deflection magnified by K.",
                       epilog=SNAPSHOT_EPILOG, formatter_class=RAW)
    p.add_argument("source", nargs="?", default=None, metavar="CONFIG|RESULT",
                   help="model file (default: the embedded paper case), states file (.npz) or results CSV")
    add_set_arg(p)
    p.add_argument("--model", default=None, help="model file of a results CSV")
    p.add_argument("--times", nargs="+", default=None, metavar="T",
                   help="times in s (numbers or START:STOP:N; default: 4 over the run)")
    p.add_argument("--magnify", default="auto", metavar="K",
                   help="multiply the arrays' deflection by K; 'auto' (default) draws the largest deflection as "
                        "a tenth of the span, rounded to 1, 2 or 5 x 10^k")
    p.add_argument("--dpi", type=float, default=None,
                   help=f"resolution of a PNG (default: {DPI:g}); .pdf and .svg are vector")
    add_output_arg(p, None, "picture file, .png, .pdf or .svg (default: results/snapshot.png unless --animate)")
    p.add_argument("--animate", default=None, metavar="OUT.gif", help="write an animated GIF, one frame per time")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of --animate (default: %(default)s)")
    p.add_argument("--save-states", default=None, metavar="FILE.npz",
                   help="write the model and states to a states file (redraw later without simulating)")
    p.add_argument("--view", default="24,-28", metavar="ELEV,AZIM", help="view angles in degrees "
                                                                         "(default: %(default)s)")
    p.add_argument("--columns", type=int, default=None,
                   help="panels per row (default: up to 3, no empty cells where the count allows: 2 for 4 panels)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(execute=cmd_snapshot, config=None)

    from ..studies import paper

    p = sub.add_parser(
        "paper", help="reproduce the paper's Figs. 9-19 and Table 4 (PNG + CSV per figure, summary.json)",
        description="Re-run the paper's Sec. 5 studies on the embedded models/paper_case.toml: cases (a) and "
                    "(b), the array edge vibration and energies at 45 and 120 MPa, the backbone-modulus sweep "
                    "(Figs. 17-18) and the 50 N cable-tension case (Fig. 19). About 20 simulations of 100 s.",
        epilog="examples:\n  cmsr paper docs/figures --cache results/paper_cache\n"
               "  cmsr paper results/paper --quick\n  cmsr paper results/paper --sweep 40e6,50e6,60e6",
        formatter_class=RAW)
    p.add_argument("out_dir", nargs="?", default="results/paper", help="folder to write (default: %(default)s)")
    p.add_argument("--output", "--out", dest="out_flag", default=None, metavar="DIR", help="the same as OUT_DIR")
    p.add_argument("--quick", action="store_true", help=f"{paper.QUICK_STOP:g} s runs and three sweep points "
                                                        "(a smoke test, not a reproduction)")
    p.add_argument("--sweep", default=None, metavar="E1,E2,...",
                   help=f"backbone moduli of the Fig. 17/18 sweep in Pa (default: {len(paper.SWEEP_E)} values from "
                        f"{min(paper.SWEEP_E) / 1e6:g} to {max(paper.SWEEP_E) / 1e6:g} MPa)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="keep each simulation's result in DIR and reuse it (an interrupted run resumes)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="simulations at once, each in its own process (default: one per available core; 1: one "
                        "after the other in this process); the results do not depend on it")
    p.add_argument("--report", default=None, metavar="PAGE.md",
                   help="also render the results page (docs/paper_reproduction.md) from the summary")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(execute=cmd_paper)
