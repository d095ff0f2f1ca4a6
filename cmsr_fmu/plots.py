"""Pictures: time histories, 3D snapshots of the robot and sweep plots (paper style).

matplotlib is imported lazily (inside the functions) and used headless: figures are plain
``matplotlib.figure.Figure`` objects on the Agg canvas, never ``pyplot``, so nothing here
needs a display or changes the caller's backend.

* :func:`plot_panels` - the figure of curves every other one uses (``cmsr plot``'s histories,
  the figures of ``cmsr paper``): stacked :class:`Panel` s of :class:`Curve` s given in SI
  units, each axes in the unit the curves' size asks for (mm below a metre), a log axis for
  non-negative curves decades apart, colours and line styles, the legend outside the axes.
* :func:`plot_history` - stacked time histories of outputs (a ``cmsr simulate`` CSV or a
  ``SimulationResult``), one panel per variable group, axes labelled with units.
* :func:`plot_snapshot` / :func:`animate` - 3D views of the robot at given times (the
  paper's Figs. 8 and 11): base box, arrays as deformed plates (deflection magnified by
  ``magnify``), backbones as thick lines through their Hermite centerlines, disks and
  connectors as circles in their cross-section planes.  States come from
  :func:`simulate_states` (a model simulated to the requested times) or a states file
  (:func:`save_states`, ``.npz`` carrying the model and the full state vectors).  Each panel
  fills its cell of the grid with every text inside it (:func:`_fit_3d`).
* :func:`plot_sweep` - metric versus parameter (the paper's Fig. 18) or a heat map over two
  parameters, from a ``cmsr sweep`` results CSV or the rows :func:`cmsr_fmu.studies.sweep.sweep`
  returns.

Every drawn data line carries its source as ``gid`` (the output name, ``arm1``, ``array1``...)
and every axes its display scale as ``ax.cmsr_scale`` (plotted = scale x SI value; with
:func:`plot_panels` also the unit as ``ax.cmsr_unit``), so tests and scripts can check the
picture's data against the numbers.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = ["plot_panels", "Panel", "Curve", "legend", "save", "plot_history", "plot_sweep", "plot_snapshot",
           "animate", "animation_frames", "simulate_states", "save_states", "load_states", "robot_geometry",
           "read_history", "quantity", "PlotError"]

DPI = 150  # raster figures; a .pdf or .svg file name gives vector output
STYLE = {
    "font.family": "serif",
    "font.size": 9,
    "axes.labelsize": 9,
    "axes.titlesize": 9,
    "axes.linewidth": 0.8,
    "lines.linewidth": 1.0,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "legend.frameon": False,
    "legend.fontsize": 8,
    "savefig.dpi": DPI,
    "figure.dpi": 100,
}
COLORS = ("#1f3b73", "#c0392b", "#2e7d32", "#e67e22", "#6a1b9a", "#00838f")
LINESTYLES = ("-", "--", ":", "-.")  # with the colors: lines that coincide stay distinguishable
MARKERS = ("o", "s", "^", "D")  # of sweep points, with the colors and line styles


class PlotError(ValueError):
    """Bad plot request (unknown variable, file of the wrong kind, ...)."""


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save(fig, out, dpi: float | None = None) -> None:
    """Write ``out``: PNG at ``dpi`` (default :data:`DPI`), or vector PDF / SVG by the suffix."""
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, bbox_inches="tight", dpi=dpi or DPI)


def style():
    """The one figure style of cmsr-fmu (``cmsr plot``, ``snapshot`` and ``paper``), as a context."""
    import matplotlib

    return matplotlib.rc_context(STYLE)


# ---------------------------------------------------------------------------------------------
# Names, units, scales
# ---------------------------------------------------------------------------------------------
def quantity(name: str) -> tuple[str, str]:
    """``(pretty label, SI unit)`` of an output name, e.g. ``("array 1 edge middle", "m")``."""
    pretty = re.sub(r"\[(\w+|\*)\]", lambda m: "" if m.group(1) == "*" else " " + m.group(1), name)
    pretty = pretty.replace(".", " ").replace("_", " ")
    pretty = re.sub(r"\bposition\b ", "", pretty)
    rules = [(r"angular_velocity", "rad/s"), (r"\.velocity\.", "m/s"), (r"quaternion", "-"),
             (r"\.position\.", "m"), (r"edge\.", "m"), (r"^energy", "J"), (r"momentum\.linear", "kg m/s"),
             (r"momentum\.angular", "kg m²/s"), (r"cable\[\d+\]\.length", "m"), (r"^time$", "s")]
    for pattern, unit in rules:
        if re.search(pattern, name):
            return " ".join(pretty.split()), unit
    return " ".join(pretty.split()), "-"


def _length_scale(unit: str, values: np.ndarray) -> tuple[float, str]:
    """Millimetres below a metre (the paper's habit, and the SI prefix rule of :func:`_engineering`:
    the numbers on the axis stay between 1 and 1000), SI otherwise."""
    finite = np.abs(values[np.isfinite(values)]) if np.size(values) else np.zeros(0)
    peak = float(finite.max()) if finite.size else 0.0
    if unit in ("m", "m/s") and peak < 1.0:
        return 1e3, "mm" + unit[1:]
    return 1.0, unit


_PREFIX = {"G": 1e9, "M": 1e6, "k": 1e3, "": 1.0}


def _engineering(unit: str, values: np.ndarray) -> tuple[float, str]:
    """Display scale and unit for a parameter axis: Pa/N with SI prefixes, small m in mm."""
    finite = np.abs(np.asarray(values, float))
    finite = finite[np.isfinite(finite)]
    peak = float(finite.max()) if finite.size else 0.0
    if unit in ("Pa", "N", "N.m", "kg/m3") and peak > 0:
        for p, f in _PREFIX.items():
            if peak >= f:
                return 1.0 / f, p + unit
    return _length_scale(unit, np.asarray(values, float))


def _unit_text(unit: str) -> str:
    return {"-": "-", "": "-", "kg.m2": "kg m²", "kg/m3": "kg/m³"}.get(unit, unit)


def _capital(text: str) -> str:
    return text[:1].upper() + text[1:]


# ---------------------------------------------------------------------------------------------
# Time histories
# ---------------------------------------------------------------------------------------------
def read_history(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(names, time, values)`` of a ``cmsr simulate`` CSV (header ``time,<outputs>``)."""
    path = Path(path)
    try:
        with open(path) as fh:
            header = fh.readline().strip().split(",")
    except FileNotFoundError:
        raise PlotError(f"{path}: file not found") from None
    if not header or header[0] != "time":
        raise PlotError(f"{path}: not a time-history CSV (its first column is {header[0]!r}, expected 'time')")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header[1:], data[:, 0], data[:, 1:]


def _match(spec: str, names: Sequence[str]) -> list[str]:
    """Names matching one comma-separated spec; ``*`` is the only wildcard (brackets are literal)."""
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        rx = re.compile("^" + ".*".join(re.escape(s) for s in part.split("*")) + "$")
        hits = [n for n in names if rx.match(n)]
        if not hits:
            raise PlotError(f"--vars {part!r}: no such output (outputs are named like arm[1].tip.position.z, "
                            "array[1].edge.middle, energy.total; '*' matches anything)")
        out += [h for h in hits if h not in out]
    return out


def _common_label(group: Sequence[str]) -> str:
    """Words shared by all the pretty names of a panel, in order ("arm 1 tip z", "arm 2 tip z" ->
    "arm tip z"); a single name is its own label."""
    words = [quantity(n)[0].split() for n in group]
    if len(words) == 1:
        return " ".join(words[0])
    common = [w for w in words[0] if not w.isdigit() and all(w in other for other in words[1:])]
    return " ".join(common) or quantity(group[0])[0]


def _legend_label(name: str, group: Sequence[str]) -> str:
    """A name without the words its panel label already says ("arm 1 tip z" -> "arm 1")."""
    words = quantity(name)[0].split()
    common = set(_common_label(group).split())
    rest = [w for w in words if w not in common]
    if rest and all(w.isdigit() for w in rest):
        rest = [words[0], *rest]
    return " ".join(rest) or " ".join(words)


class Curve(NamedTuple):
    """One drawn line: its source (the line's ``gid``: an output name, a CSV column), its legend
    text and its values in SI units."""

    gid: str
    label: str
    values: np.ndarray


@dataclass
class Panel:
    """One axes of :func:`plot_panels`: curves of one quantity, drawn in the unit their size asks
    for (mm below a metre) and on a logarithmic axis when they are non-negative and differ by more
    than two decades."""

    label: str  # the quantity, e.g. "Base centroid"; the axis label adds the unit
    unit: str  # SI unit of the values
    curves: Sequence[Curve]
    title: str = ""
    markers: bool = False  # points of a sweep rather than samples of a time history


def plot_panels(x: np.ndarray, panels: Sequence[Panel], out: str | Path | None = None, *,
                xlabel: str = "Time (s)", title: str | None = None, columns: int = 1, width: float = 6.0,
                panel_height: float = 1.6, same_scale: bool = False, dpi: float | None = None):
    """Curves against a common abscissa ``x`` (time, by default), one axes per panel, stacked
    (``columns`` wide), sharing the x axis; with ``same_scale`` also the y axis and its unit.
    Curves in one axes differ in colour and line style; their legend sits outside, at the right.
    Every axes carries ``cmsr_scale`` and ``cmsr_unit`` (plotted = scale x SI value, in unit)."""
    rows = math.ceil(len(panels) / columns)
    with style():
        fig = _figure((width, panel_height * rows + 0.6 + (0.3 if title else 0.0)))
        axes = fig.subplots(rows, columns, sharex=True, sharey=same_scale, squeeze=False).ravel()
        shown = axes[:len(panels)]  # a grid may have empty cells left
        everything = np.concatenate([c.values for p in panels for c in p.curves])
        for k, (ax, panel) in enumerate(zip(shown, panels, strict=True)):
            data = np.column_stack([c.values for c in panel.curves])
            ax.cmsr_scale, ax.cmsr_unit = _length_scale(panel.unit, everything if same_scale else data)
            for j, c in enumerate(panel.curves):
                ax.plot(x, ax.cmsr_scale * c.values, color=COLORS[j % len(COLORS)], ls=LINESTYLES[j % len(LINESTYLES)],
                        marker=MARKERS[j % len(MARKERS)] if panel.markers else None, ms=3.5, label=c.label,
                        gid=c.gid)
            if _spans_decades(data):  # e.g. energies: the small parts stay visible next to the large
                ax.set_yscale("log")
                ax.set_ylim(bottom=0.1 * ax.cmsr_scale * data.max(axis=0).min())
            if k % columns == 0 or not same_scale:
                ax.set_ylabel(f"{_capital(panel.label)}\n({_unit_text(ax.cmsr_unit)})")
            if panel.title:
                ax.set_title(panel.title)
            if len(panel.curves) > 1:
                legend(ax)
            if not panel.markers:  # a sweep keeps margins around its end points
                ax.set_xlim(x[0], x[-1])
        for ax in axes[len(panels):]:
            ax.set_visible(False)
        for ax in shown[-columns:]:  # the lowest panel of each column
            ax.set_xlabel(xlabel)
            ax.xaxis.set_tick_params(labelbottom=True)
        if title:
            fig.suptitle(title)
        fig.align_ylabels(shown)
        fig.tight_layout()
        save(fig, out, dpi)
    return fig


def legend(ax) -> None:
    """The legend of ``ax`` outside the axes, at the top right: it never hides a curve."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, handlelength=2.2)


DEFAULT_PANELS = ("arm[*].tip.position.z", "array[*].edge.middle", "base.angular_velocity.y",
                  "energy.arms.*,energy.arrays.*")


def plot_history(source, vars: Sequence[str] | None = None, out: str | Path | None = None, *,
                 title: str | None = None, width: float = 6.0, panel_height: float = 1.6, dpi: float | None = None):
    """Stacked time histories: one panel per entry of ``vars`` (each a comma-separated list of
    output names, ``*`` as wildcard, e.g. ``"arm[*].tip.position.z"``), sharing the time axis.
    ``source`` is a CSV path, a ``SimulationResult`` or ``(names, time, values)``.  Default
    panels: tip z, array edge middle, base pitch rate, energies (those that exist).
    Returns the figure (and writes ``out`` when given)."""
    if isinstance(source, (str, Path)):
        names, t, values = read_history(source)
    elif hasattr(source, "names"):
        names, t, values = list(source.names), np.asarray(source.time), np.asarray(source.values)
    else:
        names, t, values = source
        names = list(names)
    if vars:
        groups = [_match(v, names) for v in vars]
    else:
        groups = []
        for spec in DEFAULT_PANELS:
            try:
                groups.append(_match(spec, names))
            except PlotError:
                continue
    if not groups:
        raise PlotError("nothing to plot: give --vars")
    col = {n: i for i, n in enumerate(names)}
    panels = [Panel(_common_label(group), ", ".join(dict.fromkeys(quantity(n)[1] for n in group)),
                    [Curve(n, _legend_label(n, group), values[:, col[n]]) for n in group]) for group in groups]
    return plot_panels(t, panels, out, title=title, width=width, panel_height=panel_height, dpi=dpi)


def _spans_decades(data: np.ndarray, decades: float = 2.0) -> bool:
    """Several non-negative curves whose typical sizes differ by more than ``decades``."""
    if data.shape[1] < 2 or np.any(data < 0) or not np.all(np.isfinite(data)):
        return False
    typical = np.max(data, axis=0)
    return bool(typical.min() > 0 and typical.max() / typical.min() > 10.0**decades)


# ---------------------------------------------------------------------------------------------
# Sweep plots
# ---------------------------------------------------------------------------------------------
def _sweep_rows(source) -> list[dict[str, Any]]:
    if isinstance(source, (str, Path)):
        from cmsr_fmu.studies.sweep import read_results

        path = Path(source)
        if not path.is_file():
            raise PlotError(f"{path}: file not found")
        rows = read_results(path)
        if not rows or "status" not in rows[0]:
            raise PlotError(f"{path}: not a sweep results CSV (no status column)")
        return rows
    return [dict(r) for r in source]


def sweep_parameters(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The varied keys of a sweep: the columns between ``point`` and ``stop_time``."""
    from cmsr_fmu.studies.sweep import sweep_keys

    return sweep_keys(rows) or [c for c in rows[0] if "." in c]


def _metric_info(name: str) -> tuple[str, str]:
    from cmsr_fmu.studies.sweep import METRICS

    m = METRICS.get(name)
    return (m.label, m.unit) if m else (name.replace("_", " "), "-")


def _param_info(key: str) -> tuple[str, str]:
    from cmsr_fmu import config as config_mod

    try:
        unit, doc = config_mod.describe(key)
    except KeyError:
        return key, "-"
    return (_capital(doc) if len(doc) <= 40 else key), unit


def _latest(rows):
    """One row per point (the last one written wins, as on resuming)."""
    by_point: dict[Any, dict] = {}
    for r in rows:
        by_point[r.get("point", len(by_point))] = r
    return [by_point[k] for k in sorted(by_point, key=lambda k: (isinstance(k, str), k))]


def plot_sweep(source, x: str | None = None, y: str | None = None, metrics: Sequence[str] | None = None,
               out: str | Path | None = None, *, title: str | None = None, width: float = 7.0,
               dpi: float | None = None):
    """Metric(s) versus a swept parameter (stacked panels, the paper's Fig. 18), or with ``y``
    a heat map per metric over two parameters.

    ``x``, ``y``: varied keys (default: the first one or two).  ``metrics``: default
    ``edge_amplitude`` (and ``arm_f2`` with the arrays' frequency when they are in the file).
    Failed points are marked with a red x on the parameter axis; other varied keys give one
    line each.  Frequency panels show ``array_f1`` as a dashed reference when it was computed.
    ``width`` (in) is that of the figure of lines, their legend at the right included; a heat map
    is 0.65 x ``width`` wide.
    """
    rows = _latest(_sweep_rows(source))
    if not rows:
        raise PlotError("the sweep has no rows")
    params = sweep_parameters(rows)
    x = x or (params[0] if params else None)
    if x not in rows[0]:
        raise PlotError(f"--sweep x={x}: not a column of the sweep (varied keys: {', '.join(params)})")
    if y is None and len(params) >= 2 and params[1] != x:
        y = params[1] if len(params) == 2 else None
    if y is not None and y not in rows[0]:
        raise PlotError(f"--sweep y={y}: not a column of the sweep (varied keys: {', '.join(params)})")
    if not metrics:
        metrics = [m for m in ("edge_amplitude", "arm_f2") if m in rows[0]] or \
            [c for c in rows[0] if c not in (*params, "point", "stop_time", "output_interval", "config", "status",
                                              "error", "wall_s")][:1]
    missing = [m for m in metrics if m not in rows[0]]
    if missing:
        raise PlotError(f"--metric {', '.join(missing)}: not in the sweep file")
    num = lambda r, k: float(r[k]) if isinstance(r.get(k), (int, float)) else math.nan  # noqa: E731
    with style():
        if y is None:
            fig = _sweep_lines(rows, params, x, metrics, num, width)
        else:
            fig = _sweep_maps(rows, params, x, y, metrics, num, width)
        if title:
            fig.axes[0].set_title(title)
        fig.tight_layout()
        save(fig, out, dpi)
    return fig


def _sweep_lines(rows, params, x, metrics, num, width):
    others = [p for p in params if p != x]
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault(tuple(json.dumps(r[k]) for k in others), []).append(r)
    xs_all = np.array([num(r, x) for r in rows])
    xlabel, xunit = _param_info(x)
    xscale, xunit = _engineering(xunit, xs_all)
    fig = _figure((width, 1.9 * len(metrics) + 0.6))
    axes = fig.subplots(len(metrics), 1, sharex=True, squeeze=False)[:, 0]
    for ax, m in zip(axes, metrics, strict=True):
        label, unit = _metric_info(m)
        ys_all = np.array([num(r, m) for r in rows])
        scale, unit = _length_scale(unit, ys_all)
        ax.cmsr_scale, ax.cmsr_xscale = scale, xscale
        for j, (gkey, grp) in enumerate(groups.items()):
            grp = sorted(grp, key=lambda r: num(r, x))
            xs = np.array([num(r, x) for r in grp])
            ys = np.array([num(r, m) for r in grp])
            ok = np.array([r.get("status") == "ok" for r in grp]) & np.isfinite(ys)
            glabel = ", ".join(f"{k} = {v}" for k, v in zip(others, gkey, strict=True)) or None
            ax.plot(xscale * xs[ok], scale * ys[ok], color=COLORS[j % len(COLORS)],
                    ls=LINESTYLES[j % len(LINESTYLES)], marker=MARKERS[j % len(MARKERS)], ms=3.5, label=glabel,
                    gid=m if len(groups) == 1 else f"{m}|{glabel}")
            bad = np.array([r.get("status") != "ok" for r in grp])
            if bad.any():
                ax.plot(xscale * xs[bad], np.zeros(bad.sum()), "x", color="red", ms=6, clip_on=False,
                        transform=ax.get_xaxis_transform(), gid=f"{m}|failed",
                        label="failed" if j == 0 else None)
        if unit == "Hz" and "array_f1" in rows[0] and m != "array_f1":
            fa = np.array([num(r, "array_f1") for r in rows])
            fa = fa[np.isfinite(fa)]
            if fa.size:
                ax.axhspan(fa.min(), fa.max(), color="0.85", zorder=0, lw=0)
                ax.axhline(float(np.median(fa)), color="0.4", ls="--", lw=0.8, gid="array_f1",
                           label=f"arrays' 1st sym. bending ({np.median(fa):.3f} Hz)")
        ax.set_ylabel(f"{label}\n({_unit_text(unit)})")
        if len(groups) > 1 or ax.get_legend_handles_labels()[1]:
            legend(ax)
    axes[-1].set_xlabel(f"{xlabel} ({_unit_text(xunit)})")
    fig.align_ylabels(axes)
    return fig


def _sweep_maps(rows, params, x, y, metrics, num, width):
    others = [p for p in params if p not in (x, y)]
    if others and len({tuple(json.dumps(r[k]) for k in others) for r in rows}) > 1:
        raise PlotError(f"a heat map over {x} and {y} needs the other varied keys ({', '.join(others)}) constant")
    xv = np.array(sorted({num(r, x) for r in rows}))
    yv = np.array(sorted({num(r, y) for r in rows}))
    xlabel, xunit = _param_info(x)
    ylabel, yunit = _param_info(y)
    xscale, xunit = _engineering(xunit, xv)
    yscale, yunit = _engineering(yunit, yv)
    fig = _figure((0.65 * width * len(metrics), 0.55 * width))
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, m in zip(axes, metrics, strict=True):
        label, unit = _metric_info(m)
        Z = np.full((yv.size, xv.size), np.nan)
        for r in rows:
            if r.get("status") == "ok":
                Z[np.searchsorted(yv, num(r, y)), np.searchsorted(xv, num(r, x))] = num(r, m)
        scale, unit = _length_scale(unit, Z)
        ax.cmsr_scale, ax.cmsr_xscale, ax.cmsr_yscale = scale, xscale, yscale
        mesh = ax.pcolormesh(_edges(xscale * xv), _edges(yscale * yv), scale * Z, cmap="viridis", shading="flat")
        mesh.set_gid(m)
        fig.colorbar(mesh, ax=ax, label=f"{label} ({_unit_text(unit)})")
        ax.set_xlabel(f"{xlabel} ({_unit_text(xunit)})")
        ax.set_ylabel(f"{ylabel} ({_unit_text(yunit)})")
    return fig


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres (uniform half spacing at the ends)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else np.array([0.95 * v[0], 1.05 * v[0]])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


# ---------------------------------------------------------------------------------------------
# Snapshots
# ---------------------------------------------------------------------------------------------
def simulate_states(cfg, times: Sequence[float], *, progress: bool = False) -> list[tuple[float, np.ndarray]]:
    """Simulate ``cfg`` from its initial state and return ``[(t, q)]`` at the (sorted) ``times``."""
    from cmsr_fmu.simulation import Simulation

    sim = Simulation(cfg)
    out = []
    ts = sorted(float(t) for t in times)
    if ts and ts[0] < sim.time - 1e-12:
        raise PlotError(f"--times {ts[0]:g}: before the start time {sim.time:g} s")
    for k, t in enumerate(ts):
        sim.advance(t)
        out.append((t, sim.state.q.copy()))
        if progress:
            sys.stderr.write(f"\rsnapshot: simulated to t = {t:g} s ({k + 1}/{len(ts)})")
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    return out


def save_states(path: str | Path, cfg, states: Sequence[tuple[float, np.ndarray]]) -> None:
    """A states file (``.npz``): the model (JSON of :func:`cmsr_fmu.config.to_dict`), the times
    and the full position vectors ``q`` - everything a snapshot needs, no simulation."""
    from cmsr_fmu import config as config_mod

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, model=np.array(json.dumps(config_mod.to_dict(cfg))),
                        times=np.array([t for t, _ in states]), q=np.array([q for _, q in states]))


def load_states(path: str | Path):
    """``(cfg, [(t, q)])`` of a states file written by :func:`save_states`."""
    from cmsr_fmu import config as config_mod

    try:
        with np.load(path, allow_pickle=False) as data:
            cfg = config_mod.from_dict(json.loads(str(data["model"])))
            return cfg, list(zip(data["times"].tolist(), np.asarray(data["q"]), strict=True))
    except (KeyError, ValueError, OSError) as exc:
        raise PlotError(f"{path}: not a snapshot states file ({exc})") from None


def base_box(cfg) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents of the drawn base box, base frame: its +x face carries the arm
    roots (x = arm.root_x), its +-y faces the array roots (y = +-array.root_offset)."""
    arm, arr = cfg.arm, cfg.array
    length = arm.modules * arm.module_length
    hx = arm.root_x if arm.count and arm.root_x > 0 else (0.1 * length if arm.count else 1.0)
    spread = 0.5 * (arm.count - 1) * arm.root_spacing + 2 * arm.disk.radius if arm.count else 0.0
    hy = arr.root_offset if arr.count and arr.root_offset > 0 else max(hx, spread)
    hz = min(hx, hy)
    cx = arm.root_x - hx if arm.count else 0.0
    return np.array([cx, 0.0, 0.0]), np.array([hx, hy, hz])


def robot_geometry(system, q: np.ndarray, magnify: float = 1.0, *, n_span: int = 13, n_chord: int = 5,
                   n_xi: int = 6) -> dict[str, Any]:
    """Inertial geometry of the robot at state ``q`` (m):

    ``base``: (8, 3) box corners; ``arrays``: per array an (n_span, n_chord, 3) grid of the plate
    mid-surface with the deflection multiplied by ``magnify``; ``backbones``: per arm the
    (n_points, 3) centerline; ``rings``: ``(centre, axis, e2, e3, radius, kind)`` per disk,
    connector and tip; ``tips``: (n_arms, 3).
    """
    from cmsr_fmu.components import backbone as bb
    from cmsr_fmu.rotations import rotation_matrix

    cfg = system.cfg
    rb, A = q[:3], rotation_matrix(q[3:7])
    to_inertial = lambda p: rb + p @ A.T  # noqa: E731  base frame -> inertial
    c, h = base_box(cfg)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    geo: dict[str, Any] = {"base": to_inertial(c + corners * h), "arrays": [], "backbones": [], "rings": [],
                           "tips": np.zeros((system.n_arms, 3))}
    if system.n_arrays:
        pm = system.plate_modes
        xs = np.linspace(0.0, pm.length, n_span)
        ys = np.linspace(-0.5 * pm.width, 0.5 * pm.width, n_chord)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        phi = pm.deflection(np.column_stack([X.ravel(), Y.ravel()]))  # (n_pts, n_modes)
        eta = q[system.eta_offset:system.node_offset].reshape(system.n_arrays, system.n_modes)
        normal = np.array([0.0, 0.0, 1.0])
        for k in range(system.n_arrays):
            side = 1.0 if k == 0 else -1.0  # array 0 spans +y, array 1 spans -y (system.py)
            span = np.array([0.0, side, 0.0])
            chord = np.cross(normal, span)
            w = (phi @ eta[k]).reshape(X.shape)
            pts = (np.array([0.0, side * cfg.array.root_offset, 0.0]) + X[..., None] * span + Y[..., None] * chord
                   + magnify * w[..., None] * normal)
            geo["arrays"].append(to_inertial(pts))
    if system.n_arms:
        lay = system.layout
        xi = np.linspace(0.0, 1.0, n_xi)
        pts = bb.centerline(q[system.backbone.dofs], system.element_lengths, xi)  # (n_el, n_xi, 3)
        per_arm = lay.n_nodes - 1
        for a in range(system.n_arms):
            seg = pts[a * per_arm:(a + 1) * per_arm]
            line = np.concatenate([seg[0, :1], seg[:, 1:].reshape(-1, 3)])
            geo["backbones"].append(line)
            rings = [(n, "disk", cfg.arm.disk.radius) for n in lay.disk_nodes]
            rings += [(n, "connector", 1.25 * cfg.arm.disk.radius) for n in lay.connector_nodes]
            rings += [(lay.tip_node, "tip", 1.25 * cfg.arm.disk.radius)]
            for node, kind, radius in rings:
                d = system.node_dofs[system.node(a, node)]
                R = rotation_matrix(q[d[3:7]])
                geo["rings"].append((q[d[:3]].copy(), R[:, 0], R[:, 1], R[:, 2], radius, kind))
            geo["tips"][a] = q[system.tip_dofs(a)[:3]]
    return geo


def _bounds(geos: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    pts = []
    for g in geos:
        pts.append(g["base"])
        pts += [a.reshape(-1, 3) for a in g["arrays"]] + list(g["backbones"])
        pts += [r[0][None] for r in g["rings"]]
    allp = np.concatenate(pts)
    lo, hi = allp.min(0), allp.max(0)
    centre, span = 0.5 * (lo + hi), hi - lo
    span = np.maximum(span, 0.25 * span.max())  # flat scenes keep some depth
    return centre - 0.55 * span, centre + 0.55 * span


def _draw_robot(ax, geo: dict, cfg) -> list:
    """Base, arrays, backbones, rings and tips of ``geo`` in ``ax``; returns the artists (an
    animation removes them before drawing the next frame)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    b = geo["base"]
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    box = Poly3DCollection([b[f] for f in faces], facecolor="#c8c8c8", edgecolor="#404040", linewidth=0.6,
                           alpha=0.9, zorder=2)
    box.set_gid("base")
    ax.add_collection3d(box)
    drawn = [box]
    for k, grid in enumerate(geo["arrays"], 1):
        surf = ax.plot_surface(grid[..., 0], grid[..., 1], grid[..., 2], color="#2f5da8", edgecolor="#173060",
                               linewidth=0.3, alpha=0.85, shade=True, rstride=1, cstride=1, zorder=1)
        surf.set_gid(f"array{k}")
        drawn.append(surf)
    lw = 3.0 if cfg.array.count else 4.0
    for a, line in enumerate(geo["backbones"], 1):
        drawn += ax.plot(line[:, 0], line[:, 1], line[:, 2], color="#d35400", lw=lw, solid_capstyle="round",
                         gid=f"arm{a}", zorder=4)
    theta = np.linspace(0.0, 2 * np.pi, 25)
    polys, kinds = [], []
    for centre, _axis, e2, e3, radius, kind in geo["rings"]:
        polys.append(centre + radius * (np.cos(theta)[:, None] * e2 + np.sin(theta)[:, None] * e3))
        kinds.append(kind)
    if polys:
        colors = {"disk": "#aeb6bf", "connector": "#34495e", "tip": "#7b241c"}
        rings = Poly3DCollection(polys, facecolor=[colors[k] for k in kinds], edgecolor="#1b2631", linewidth=0.4,
                                 alpha=0.8, zorder=3)
        rings.set_gid("rings")
        ax.add_collection3d(rings)
        drawn += [rings, ax.scatter(*geo["tips"].T, color="#7b241c", s=10, depthshade=False, gid="tips", zorder=5)]
    for artist in drawn:  # the box may be zoomed past the (square) axes: the robot stays inside the box
        artist.set_clip_on(False)
    return drawn


TICKS_3D = 4  # tick intervals per 3D axis at most; fewer where the tick labels would touch
CELL_MARGIN = 4.0  # px (at the figure's dpi) kept free between a 3D panel's texts and its cell's edge


def _setup_axes(ax, lo, hi, view, zoom: float = 1.0) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.cmsr_aspect, ax.cmsr_zoom = hi - lo, zoom
    ax.set_box_aspect(ax.cmsr_aspect, zoom=ax.cmsr_zoom)
    ax.view_init(elev=view[0], azim=view[1])
    for axis, name in zip((ax.xaxis, ax.yaxis, ax.zaxis), "xyz", strict=True):
        axis.cmsr_ticks = TICKS_3D
        axis.set_major_locator(MaxNLocator(TICKS_3D, min_n_ticks=2))
        axis.set_label_text(f"{name} (m)")
        axis.set_rotate_label(False)  # level labels: their boxes hug the text, so the fit below is tight
        axis.labelpad = 0.0
        axis.pane.set_facecolor((0.97, 0.97, 0.97, 1.0))
    ax.tick_params(labelsize=6, pad=0)
    ax.set_facecolor("none")  # the axes may reach into the neighbouring cell (its texts do not)


def _panel_3d(fig, spec, lo, hi, view, title: str):
    """A 3D axes in the cell ``spec`` of a gridspec that tiles the figure without gaps, titled at
    the cell's top; :func:`_fit_3d` then fits its texts into the cell."""
    ax = fig.add_subplot(spec, projection="3d", computed_zorder=False)
    _setup_axes(ax, lo, hi, view)
    cell = spec.get_position(fig)
    ax.cmsr_title = fig.text(0.5 * (cell.x0 + cell.x1), cell.y1 - CELL_MARGIN / fig.bbox.height, title,
                             ha="center", va="top")
    return ax


def _cells(fig, rows: int, cols: int):
    """The cells of a ``rows`` x ``cols`` grid over the whole figure, row by row."""
    grid = fig.add_gridspec(rows, cols, left=0.0, right=1.0, bottom=0.0, top=1.0, wspace=0.0, hspace=0.0)
    return [grid[i // cols, i % cols] for i in range(rows * cols)]


def _fit_3d(fig, axes, passes: int = 10) -> None:
    """Lay out 3D panels, each inside its cell: fewer ticks on an axis whose tick labels touch,
    more padding for an axis label that touches tick labels, and the box zoomed and moved until
    all texts of the panel lie in its cell, below its title.  mplot3d places its texts only when
    it draws, so each pass is one draw (of the axes alone: call this before drawing the robot)."""
    for _ in range(passes):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        # a panel whose ticks changed is zoomed in the next pass, when its texts are in place
        changed = [_declutter(ax, renderer) or _zoom_into_cell(ax, renderer) for ax in axes]
        if not any(changed):
            return


def _touch(a, b, gap: float = 1.0) -> bool:
    """Two window extents closer than ``gap`` px in both directions."""
    return min(a.x1, b.x1) - max(a.x0, b.x0) > -gap and min(a.y1, b.y1) - max(a.y0, b.y0) > -gap


def _declutter(ax, renderer) -> bool:
    """One step against touching texts of a 3D axes (see :func:`_fit_3d`); True if it changed something."""
    from matplotlib.ticker import MaxNLocator

    texts = []  # (axis, True for its label / False for a tick label, window extent)
    shown = {}  # axis -> its number of drawn ticks
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        lo, hi = sorted(axis.get_view_interval())
        ticks = [t for t in axis.get_major_ticks()[:len(axis.get_majorticklocs())]
                 if lo - 1e-9 * (hi - lo) <= t.get_loc() <= hi + 1e-9 * (hi - lo)]
        texts += [(axis, False, t.label1.get_window_extent(renderer)) for t in ticks]
        texts.append((axis, True, axis.label.get_window_extent(renderer)))
        shown[axis] = len(ticks)
    fewer, padded = set(), set()
    for i, (a, a_label, box_a) in enumerate(texts):
        for b, b_label, box_b in texts[i + 1:]:
            if not _touch(box_a, box_b):
                continue
            if a_label and b_label:
                padded |= {a, b}
            elif a_label or b_label:  # an axis label against a tick label
                label_axis, tick_axis = (a, b) if a_label else (b, a)
                if tick_axis is label_axis or tick_axis.cmsr_ticks == 1:
                    padded.add(label_axis)
                else:
                    fewer.add(tick_axis)
            else:
                fewer.add(a if shown[a] >= shown[b] else b)
    for axis in fewer:
        if axis.cmsr_ticks > 1:
            axis.cmsr_ticks -= 1
            axis.set_major_locator(MaxNLocator(axis.cmsr_ticks, min_n_ticks=2))
    for axis in padded:
        axis.labelpad += 2.0
    return bool(fewer or padded)


def _zoom_into_cell(ax, renderer) -> bool:
    """Zoom and move the 3D box so that the panel's texts fill its cell below the title; True
    while that is not reached (a pass moves the texts less than the box, so it takes a few)."""
    from matplotlib.transforms import Bbox

    fig = ax.figure
    width, height = fig.bbox.width, fig.bbox.height
    full = ax.get_subplotspec().get_position(fig)
    top = ax.cmsr_title.get_window_extent(renderer).y0 if ax.cmsr_title.get_text() else full.y1 * height
    cell = Bbox.from_extents(full.x0 * width + CELL_MARGIN, full.y0 * height + CELL_MARGIN,
                             full.x1 * width - CELL_MARGIN, top - CELL_MARGIN)
    content = Bbox.union([axis.get_tightbbox(renderer) for axis in (ax.xaxis, ax.yaxis, ax.zaxis)]
                         + [axis.pane.get_window_extent(renderer) for axis in (ax.xaxis, ax.yaxis, ax.zaxis)])
    s = min(cell.width / content.width, cell.height / content.height)
    box = ax.get_window_extent(renderer)
    centre = np.array([box.x0 + box.x1, box.y0 + box.y1]) / 2
    offset = np.array([content.x0 + content.x1, content.y0 + content.y1]) / 2 - centre
    moved = np.array([cell.x0 + cell.x1, cell.y0 + cell.y1]) / 2 - s * offset - centre
    inside = (content.x0 >= cell.x0 - 0.5 and content.x1 <= cell.x1 + 0.5 and content.y0 >= cell.y0 - 0.5
              and content.y1 <= cell.y1 + 0.5)
    if inside and s < 1.02 and np.abs(moved).max() < 1.0:
        return False
    ax.cmsr_zoom *= s
    ax.set_box_aspect(ax.cmsr_aspect, zoom=ax.cmsr_zoom)
    pos = ax.get_position()
    ax.set_position([pos.x0 + moved[0] / width, pos.y0 + moved[1] / height, pos.width, pos.height])
    return True


def auto_magnification(system, states: Sequence[tuple[float, np.ndarray]], visible: float = 0.1) -> float:
    """The factor that draws the largest array deflection of ``states`` as ``visible`` times the
    array span (1 if it is that large already, or there are no arrays), rounded to 1, 2 or 5 x 10^k."""
    if not system.n_arrays:
        return 1.0
    largest = max(float(np.abs(system.edge_deflections(q)).max()) for _, q in states)
    wanted = visible * system.cfg.array.length / largest if largest > 0 else 1.0
    if wanted <= 1.0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(wanted))
    return max(m * power for m in (1.0, 2.0, 5.0) if m * power <= wanted)


def _grid(n: int) -> int:
    """Columns for ``n`` panels, leaving no empty cell where that is possible (up to 3 a row)."""
    return n if n <= 3 else (3 if n % 3 == 0 else 2 if n % 2 == 0 else 3)


def plot_snapshot(cfg, states: Sequence[tuple[float, np.ndarray]], magnify: float | None = None,
                  out: str | Path | None = None, *, view: tuple[float, float] = (24.0, -28.0),
                  columns: int | None = None, panel_size: float = 4.2, dpi: float | None = None):
    """3D views of the robot at each ``(t, q)`` of ``states``, one panel per time, common axes.
    The arrays' deflection is multiplied by ``magnify`` (default: :func:`auto_magnification`;
    noted in the panel titles)."""
    from cmsr_fmu.system import CMSRSystem

    if not states:
        raise PlotError("no states to draw")
    system = CMSRSystem(cfg)
    magnify = auto_magnification(system, states) if magnify is None else magnify
    geos = [robot_geometry(system, q, magnify) for _, q in states]
    lo, hi = _bounds(geos)
    n = len(states)
    cols = columns or _grid(n)
    rows = math.ceil(n / cols)
    note = f" (arrays x{magnify:g})" if system.n_arrays and magnify != 1 else ""
    with style():
        fig = _figure((panel_size * cols, panel_size * rows * 0.75))
        axes = [_panel_3d(fig, cell, lo, hi, view, f"t = {t:g} s{note}")
                for cell, (t, _) in zip(_cells(fig, rows, cols)[:n], states, strict=True)]
        _fit_3d(fig, axes)
        for ax, geo in zip(axes, geos, strict=True):
            _draw_robot(ax, geo, cfg)
        save(fig, out, dpi)
    return fig


def plot_model_icon(cfg, out: str | Path, size_px: int = 256):
    """The FMU's ``model.png``: the robot in its initial configuration, square, no axes.
    Returns the figure."""
    from cmsr_fmu.simulation import Simulation

    sim = Simulation(cfg)
    geo = robot_geometry(sim.system, sim.state.q)
    lo, hi = _bounds([geo])
    with style():
        fig = _figure((size_px / 100.0, size_px / 100.0))
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d", computed_zorder=False)
        _draw_robot(ax, geo, cfg)
        _setup_axes(ax, lo, hi, (24.0, -28.0), zoom=1.1)
        ax.set_axis_off()
        fig.savefig(out, dpi=100, transparent=True)
    return fig


def animation_frames(cfg, states: Sequence[tuple[float, np.ndarray]], magnify: float | None = None, *,
                     view: tuple[float, float] = (24.0, -28.0), size: float = 4.5) -> Iterator:
    """The frames of :func:`animate`: one figure (common axes, laid out once), the robot drawn
    at each state in turn; yields the figure after each draw (its canvas holds the frame)."""
    from cmsr_fmu.system import CMSRSystem

    if not states:
        raise PlotError("no states to animate")
    system = CMSRSystem(cfg)
    magnify = auto_magnification(system, states) if magnify is None else magnify
    geos = [robot_geometry(system, q, magnify) for _, q in states]
    lo, hi = _bounds(geos)
    note = f" (arrays x{magnify:g})" if system.n_arrays and magnify != 1 else ""
    titles = [f"t = {t:.2f} s{note}" for t, _ in states]
    with style():
        fig = _figure((size, size * 0.85))
        ax = _panel_3d(fig, _cells(fig, 1, 1)[0], lo, hi, view, max(titles, key=len))
        _fit_3d(fig, [ax])
    drawn: list = []
    for title, geo in zip(titles, geos, strict=True):
        with style():  # the style only while drawing: a generator must not hold it between frames
            for artist in drawn:
                artist.remove()
            ax.cmsr_title.set_text(title)
            drawn = _draw_robot(ax, geo, cfg)
            fig.canvas.draw()
        yield fig


def animate(cfg, states: Sequence[tuple[float, np.ndarray]], out: str | Path, magnify: float | None = None, *,
            fps: float = 10.0, view: tuple[float, float] = (24.0, -28.0), size: float = 4.5) -> int:
    """An animated GIF of :func:`animation_frames`, one frame per state; returns the number of frames."""
    from PIL import Image

    frames = [Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()).convert(
        "P", palette=Image.Palette.ADAPTIVE) for fig in animation_frames(cfg, states, magnify, view=view, size=size)]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)), loop=0)
    return len(frames)
