"""The figure style of cmsr-fmu and its figures of curves (paper style).

matplotlib is imported inside the functions (importing this module stays cheap: the command
line does, for :data:`DPI`) and used headless: figures are plain ``matplotlib.figure.Figure``
objects on the Agg canvas, never ``pyplot``, so nothing here needs a display or changes the
caller's backend.

* :func:`style`, :func:`figure`, :func:`save`, :func:`legend` - the one style of every picture
  (these curves, the 3D views of :mod:`cmsr_fmu.snapshots`, the sweep figures of
  :mod:`cmsr_fmu.studies.sweep_plots`), a headless figure, PNG or vector output; the units of
  an axis (:func:`quantity`, :func:`length_scale`, :func:`unit_text`).
* :func:`plot_panels` - the figure of curves (``cmsr plot``'s histories, the figures of
  ``cmsr paper``): stacked :class:`Panel` s of :class:`Curve` s given in SI units, each axes in
  the unit the curves' size asks for (mm below a metre), a log axis for non-negative curves
  decades apart, colours and line styles, the legend outside the axes.
* :func:`plot_history` - stacked time histories of outputs (a ``cmsr simulate`` CSV or a
  ``SimulationResult``), one panel per variable group, axes labelled with units.

Every drawn data line carries its source as ``gid`` (the output name, a CSV column) and every
axes its display scale and unit as ``ax.cmsr_scale`` and ``ax.cmsr_unit`` (plotted = scale x
SI value), so tests and scripts can check the picture's data against the numbers.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["style", "figure", "save", "legend", "plot_panels", "Panel", "Curve", "plot_history", "read_history",
           "quantity", "length_scale", "unit_text", "capital", "PlotError"]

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


def figure(figsize):
    """A headless figure (``figsize`` in inches) on the Agg canvas."""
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
    """The one figure style of cmsr-fmu (``cmsr plot``, ``snapshot``, ``paper`` and the FMU's
    icon), as a context."""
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


def length_scale(unit: str, values: np.ndarray) -> tuple[float, str]:
    """Display scale and unit of ``values`` in ``unit``: millimetres below a metre (the paper's
    habit, and the rule of the SI prefixes on the sweep axes: the numbers on the axis stay between
    1 and 1000), SI otherwise."""
    finite = np.abs(values[np.isfinite(values)]) if np.size(values) else np.zeros(0)
    peak = float(finite.max()) if finite.size else 0.0
    if unit in ("m", "m/s") and peak < 1.0:
        return 1e3, "mm" + unit[1:]
    return 1.0, unit


def unit_text(unit: str) -> str:
    """A unit as an axis label shows it ("kg.m2" -> "kg m²", "-" for none)."""
    return {"-": "-", "": "-", "kg.m2": "kg m²", "kg/m3": "kg/m³"}.get(unit, unit)


def capital(text: str) -> str:
    """``text`` with its first letter capitalized (the rest as it is)."""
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
        fig = figure((width, panel_height * rows + 0.6 + (0.3 if title else 0.0)))
        axes = fig.subplots(rows, columns, sharex=True, sharey=same_scale, squeeze=False).ravel()
        shown = axes[:len(panels)]  # a grid may have empty cells left
        everything = np.concatenate([c.values for p in panels for c in p.curves])
        for k, (ax, panel) in enumerate(zip(shown, panels, strict=True)):
            data = np.column_stack([c.values for c in panel.curves])
            ax.cmsr_scale, ax.cmsr_unit = length_scale(panel.unit, everything if same_scale else data)
            for j, c in enumerate(panel.curves):
                ax.plot(x, ax.cmsr_scale * c.values, color=COLORS[j % len(COLORS)], ls=LINESTYLES[j % len(LINESTYLES)],
                        marker=MARKERS[j % len(MARKERS)] if panel.markers else None, ms=3.5, label=c.label,
                        gid=c.gid)
            if _spans_decades(data):  # e.g. energies: the small parts stay visible next to the large
                ax.set_yscale("log")
                ax.set_ylim(bottom=0.1 * ax.cmsr_scale * data.max(axis=0).min())
            if k % columns == 0 or not same_scale:
                ax.set_ylabel(f"{capital(panel.label)}\n({unit_text(ax.cmsr_unit)})")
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
