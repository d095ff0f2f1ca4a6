"""3D pictures of the robot: snapshots at given times, animations and the FMU's icon (the
paper's Figs. 8 and 11), in the style of :mod:`cmsr_fmu.plots`.

* :func:`robot_geometry` - the drawn geometry at a state ``q``, in metres: the base box
  (:func:`base_box`), the arrays as deformed plates (deflection multiplied by ``magnify``), the
  backbones through their Hermite centerlines, disks and connectors as circles in their
  cross-section planes, the tips.
* :func:`simulate_states` - a model simulated to the requested times, ``[(t, q)]``;
  :func:`save_states` / :func:`load_states` - a states file (``.npz``, the model and the full
  state vectors), to redraw without simulating.
* :func:`plot_snapshot` - one 3D panel per state, common axes, each panel fitted into its cell of
  the grid with every text inside it (:func:`_fit_3d`); :func:`animation_frames` /
  :func:`animate` - the same view as the frames of a GIF; :func:`auto_magnification` - the
  default ``magnify``.
* :func:`plot_model_icon` - the FMU's ``model.png``: the robot in its initial configuration.

matplotlib (and Pillow, for the GIF) is imported inside the functions, as in :mod:`cmsr_fmu.plots`.
Every artist carries a ``gid`` (``base``, ``array1``, ``arm1``, ``rings``, ``tips``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import config as config_mod
from .components import backbone as bb
from .plots import PlotError, figure, save, style
from .rotations import rotation_matrix
from .simulation import Simulation
from .system import CMSRSystem

__all__ = ["robot_geometry", "base_box", "simulate_states", "save_states", "load_states", "plot_snapshot",
           "animation_frames", "animate", "auto_magnification", "plot_model_icon"]


def simulate_states(cfg, times: Sequence[float], *, progress: bool = False) -> list[tuple[float, np.ndarray]]:
    """Simulate ``cfg`` from its initial state and return ``[(t, q)]`` at the (sorted) ``times``."""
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, model=np.array(json.dumps(config_mod.to_dict(cfg))),
                        times=np.array([t for t, _ in states]), q=np.array([q for _, q in states]))


def load_states(path: str | Path):
    """``(cfg, [(t, q)])`` of a states file written by :func:`save_states`."""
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


def _scene(cfg, states: Sequence[tuple[float, np.ndarray]], magnify: float | None):
    """What every panel of ``states`` shares: the drawn geometry of each state, the common axes'
    bounds and the titles' note of the arrays' magnification (default :func:`auto_magnification`)."""
    system = CMSRSystem(cfg)
    magnify = auto_magnification(system, states) if magnify is None else magnify
    geos = [robot_geometry(system, q, magnify) for _, q in states]
    note = f" (arrays x{magnify:g})" if system.n_arrays and magnify != 1 else ""
    return (geos, *_bounds(geos), note)


def plot_snapshot(cfg, states: Sequence[tuple[float, np.ndarray]], magnify: float | None = None,
                  out: str | Path | None = None, *, view: tuple[float, float] = (24.0, -28.0),
                  columns: int | None = None, panel_size: float = 4.2, dpi: float | None = None):
    """3D views of the robot at each ``(t, q)`` of ``states``, one panel per time, common axes.
    The arrays' deflection is multiplied by ``magnify`` (default: :func:`auto_magnification`;
    noted in the panel titles)."""
    if not states:
        raise PlotError("no states to draw")
    geos, lo, hi, note = _scene(cfg, states, magnify)
    n = len(states)
    cols = columns or _grid(n)
    rows = math.ceil(n / cols)
    with style():
        fig = figure((panel_size * cols, panel_size * rows * 0.75))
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
    sim = Simulation(cfg)
    geo = robot_geometry(sim.system, sim.state.q)
    lo, hi = _bounds([geo])
    with style():
        fig = figure((size_px / 100.0, size_px / 100.0))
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
    if not states:
        raise PlotError("no states to animate")
    geos, lo, hi, note = _scene(cfg, states, magnify)
    titles = [f"t = {t:.2f} s{note}" for t, _ in states]
    with style():
        fig = figure((size, size * 0.85))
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
