"""Figures of parameter sweeps: a metric versus a swept parameter, one stacked panel per metric
(the paper's Fig. 18), or a heat map per metric over two parameters; from a ``cmsr sweep``
results CSV or the rows :func:`cmsr_fmu.studies.sweep.sweep` returns, in the style of
:mod:`cmsr_fmu.plots`.

Parameter axes show Pa and N with SI prefixes (MPa) and lengths below a metre in mm; the metrics'
labels and units are those of :data:`cmsr_fmu.studies.sweep.METRICS`.  Every drawn line carries
its metric as ``gid`` (``metric|group`` with several groups, ``metric|failed`` for the failed
points) and every axes its scales as ``ax.cmsr_scale`` and ``ax.cmsr_xscale`` (a heat map also
``ax.cmsr_yscale``): plotted = scale x SI value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import config as config_mod
from ..plots import (
    COLORS,
    LINESTYLES,
    MARKERS,
    PlotError,
    capital,
    figure,
    legend,
    length_scale,
    save,
    style,
    unit_text,
)
from .sweep import METRICS, read_results, sweep_keys

__all__ = ["plot_sweep", "sweep_parameters"]


def _sweep_rows(source) -> list[dict[str, Any]]:
    if isinstance(source, (str, Path)):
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
    return sweep_keys(rows) or [c for c in rows[0] if "." in c]


def _metric_info(name: str) -> tuple[str, str]:
    m = METRICS.get(name)
    return (m.label, m.unit) if m else (name.replace("_", " "), "-")


def _param_info(key: str) -> tuple[str, str]:
    try:
        unit, doc = config_mod.describe(key)
    except KeyError:
        return key, "-"
    return (capital(doc) if len(doc) <= 40 else key), unit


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
    return length_scale(unit, np.asarray(values, float))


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
    fig = figure((width, 1.9 * len(metrics) + 0.6))
    axes = fig.subplots(len(metrics), 1, sharex=True, squeeze=False)[:, 0]
    for ax, m in zip(axes, metrics, strict=True):
        label, unit = _metric_info(m)
        ys_all = np.array([num(r, m) for r in rows])
        scale, unit = length_scale(unit, ys_all)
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
        ax.set_ylabel(f"{label}\n({unit_text(unit)})")
        if len(groups) > 1 or ax.get_legend_handles_labels()[1]:
            legend(ax)
    axes[-1].set_xlabel(f"{xlabel} ({unit_text(xunit)})")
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
    fig = figure((0.65 * width * len(metrics), 0.55 * width))
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, m in zip(axes, metrics, strict=True):
        label, unit = _metric_info(m)
        Z = np.full((yv.size, xv.size), np.nan)
        for r in rows:
            if r.get("status") == "ok":
                Z[np.searchsorted(yv, num(r, y)), np.searchsorted(xv, num(r, x))] = num(r, m)
        scale, unit = length_scale(unit, Z)
        ax.cmsr_scale, ax.cmsr_xscale, ax.cmsr_yscale = scale, xscale, yscale
        mesh = ax.pcolormesh(_edges(xscale * xv), _edges(yscale * yv), scale * Z, cmap="viridis", shading="flat")
        mesh.set_gid(m)
        fig.colorbar(mesh, ax=ax, label=f"{label} ({unit_text(unit)})")
        ax.set_xlabel(f"{xlabel} ({unit_text(xunit)})")
        ax.set_ylabel(f"{ylabel} ({unit_text(yunit)})")
    return fig


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres (uniform half spacing at the ends)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else np.array([0.95 * v[0], 1.05 * v[0]])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
