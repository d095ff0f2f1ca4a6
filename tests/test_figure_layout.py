"""Every kind of figure cmsr-fmu draws is laid out cleanly: no visible text (tick labels, axis
labels, titles, legend texts, 3D axis labels) reaches outside the canvas or overlaps another
one, the texts of a 3D panel stay inside its own cell of the grid, and no legend covers a curve.

The figures are drawn from tiny simulations (the paper case over 15 s, the cantilever over 1 s,
both with solver.step = 0.01) or synthetic results, through the same functions as the commands.
"""

from unittest import mock

import numpy as np
import pytest
from matplotlib.text import Text

from cmsr_fmu import config, plots, snapshots
from cmsr_fmu.simulation import SimulationResult
from cmsr_fmu.studies import paper, sweep_plots

from .conftest import MODELS

# px at the 100 dpi the canvas draws at.  Text extents come from font metrics rounded to whole
# pixels, so texts that merely touch may share a pixel row; a real clash is several pixels.
TOLERANCE = 1.5


def drawn_texts(fig) -> list[tuple[Text, object]]:
    """``(text, window extent)`` of every text the canvas draws: matplotlib keeps Text objects that
    it does not draw (3D ticks outside the limits, hidden axes), so the texts are taken from a
    draw of the figure rather than from ``fig.findobj``; empty strings are left out."""
    drawn = {}
    draw = Text.draw

    def recording(text, renderer):
        draw(text, renderer)
        if text.get_visible() and text.get_text().strip():
            drawn[id(text)] = text

    with mock.patch.object(Text, "draw", recording):
        fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    return [(t, t.get_window_extent(renderer)) for t in drawn.values()]


def _inside(box, x0, y0, x1, y1) -> bool:
    return box.x0 >= x0 - TOLERANCE and box.y0 >= y0 - TOLERANCE and box.x1 <= x1 + TOLERANCE \
        and box.y1 <= y1 + TOLERANCE


def _overlap(a, b) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > TOLERANCE and min(a.y1, b.y1) - max(a.y0, b.y0) > TOLERANCE


def layout_problems(fig) -> list[str]:
    texts = drawn_texts(fig)
    width, height = fig.canvas.get_width_height()
    problems = [f"{t.get_text()!r} is outside the {width} x {height} px canvas "
                f"(x {box.x0:.0f}..{box.x1:.0f}, y {box.y0:.0f}..{box.y1:.0f})"
                for t, box in texts if not _inside(box, 0, 0, width, height)]
    problems += [f"{a.get_text()!r} overlaps {b.get_text()!r}"
                 for i, (a, box_a) in enumerate(texts) for b, box_b in texts[i + 1:] if _overlap(box_a, box_b)]
    for ax in fig.axes:
        if ax.name == "3d" and ax.get_subplotspec() is not None:  # the snapshots' grid of panels
            cell = ax.get_subplotspec().get_position(fig)
            problems += [f"{t.get_text()!r} of a 3D panel is outside its cell" for t, box in texts
                         if t.axes is ax and not _inside(box, cell.x0 * width, cell.y0 * height,
                                                         cell.x1 * width, cell.y1 * height)]
        legend = ax.get_legend()
        if legend is not None:
            box = legend.get_window_extent(fig.canvas.get_renderer())
            covered = [line.get_label() for line in ax.lines
                       if box.count_contains(line.get_transform().transform(line.get_xydata()))]
            problems += [f"the legend covers the curve {name!r}" for name in covered]
    return problems


def assert_clean(fig, kind: str) -> None:
    problems = layout_problems(fig)
    assert not problems, f"{kind}: " + "; ".join(problems)


def test_the_check_sees_clipped_and_overlapping_texts():
    fig = plots.figure((3.0, 2.0))
    ax = fig.add_subplot(xticks=[], yticks=[])
    ax.set_title("a title")
    ax.text(0.5, 0.5, "here", transform=ax.transAxes)
    ax.text(0.5, 0.5, "there", transform=ax.transAxes)
    ax.text(1.2, 0.5, "beyond the edge", transform=ax.transAxes)
    ax.text(0.1, 0.1, "", transform=ax.transAxes)  # empty: not a text to check
    problems = layout_problems(fig)
    assert len(problems) == 2, problems
    assert problems[0].startswith("'beyond the edge' is outside the 300 x 200 px canvas")
    assert problems[1] == "'here' overlaps 'there'"


# ----- cmsr plot ------------------------------------------------------------------------------
def test_history_layout():
    t = np.linspace(0.0, 4.0, 201)
    names = ["arm[1].tip.position.z", "arm[2].tip.position.z", "array[1].edge.middle", "array[2].edge.middle",
             "base.angular_velocity.y", "energy.arms.kinetic", "energy.arms.strain", "energy.arrays.kinetic",
             "energy.arrays.elastic"]
    values = np.column_stack([1.3 * np.sin(t), 1.3 * np.sin(t), 0.004 * np.sin(3 * t), -0.004 * np.sin(3 * t),
                              0.01 * np.cos(t), 10 + np.sin(t) ** 2, 10 + np.cos(t) ** 2, 1e-3 * (1 + np.sin(t) ** 2),
                              1e-3 * (1 + np.cos(t) ** 2)])
    assert_clean(plots.plot_history((names, t, values), title="Paper case, E = 45 MPa"), "history")


def _sweep_row(i, **values):
    return {"point": i, "stop_time": 1.0, "output_interval": 0.05, "config": "c", "status": "ok", "error": "",
            "wall_s": 1.0, **values}


def test_sweep_line_plot_layout():
    E = np.linspace(30e6, 150e6, 9)
    rows = [_sweep_row(i, **{"arm.backbone.E": float(e), "edge_amplitude": 0.02 * np.exp(-((e - 50e6) / 20e6) ** 2),
                             "arm_f2": 0.49 * np.sqrt(e / 45e6), "array_f1": 0.5056, "beat_period": 30.0 + i})
            for i, e in enumerate(E)]
    rows[3].update(status="failed", error="NewtonDivergence", edge_amplitude=float("nan"))
    fig = sweep_plots.plot_sweep(rows, metrics=["edge_amplitude", "arm_f2", "beat_period"], title="E sweep")
    assert_clean(fig, "sweep line plot")


def test_sweep_heat_map_layout():
    grid = [(e, d) for e in np.linspace(30e6, 150e6, 7) for d in (0.03, 0.035, 0.04)]
    rows = [_sweep_row(i, **{"arm.backbone.E": e, "arm.backbone.diameter": d, "edge_amplitude": 0.01 * d / 0.035,
                             "arm_f2": 0.49 * np.sqrt(e / 45e6) * d / 0.035}) for i, (e, d) in enumerate(grid)]
    assert_clean(sweep_plots.plot_sweep(rows, metrics=["arm_f2", "edge_amplitude"]), "sweep heat map")


# ----- cmsr snapshot --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def states():
    """Simulated states of the two models at four times each."""
    runs = {}
    for model, times in (("paper_case", [0.0, 5.0, 10.0, 15.0]), ("cantilever_arm", [0.0, 0.3, 0.6, 1.0])):
        cfg = config.load(MODELS / f"{model}.toml", ["solver.step=0.01"])
        runs[model] = cfg, snapshots.simulate_states(cfg, times)
    return runs


@pytest.mark.parametrize("model", ["paper_case", "cantilever_arm"])
@pytest.mark.parametrize("panels", [1, 2, 3, 4])
def test_snapshot_layout(states, model, panels):
    cfg, run = states[model]
    assert_clean(snapshots.plot_snapshot(cfg, run[:panels]), f"snapshot of {model}, {panels} panel(s)")


@pytest.mark.parametrize("model", ["paper_case", "cantilever_arm"])
def test_animation_layout(states, model):
    cfg, run = states[model]
    for k, fig in enumerate(snapshots.animation_frames(cfg, run)):  # the frames animate() writes to the GIF
        assert_clean(fig, f"animation of {model}, frame {k}")


def test_model_icon_layout(tmp_path):
    fig = snapshots.plot_model_icon(config.load(MODELS / "paper_case.toml"), tmp_path / "model.png")
    assert_clean(fig, "model icon")


# ----- cmsr paper -----------------------------------------------------------------------------
def synthetic_run(stop: float, n: int = 801) -> SimulationResult:
    """Outputs shaped like the paper case's over ``stop`` s: 100 s as in the reproduction (base
    drift of metres, energies exchanged between base and arms), 1 s as in ``--quick`` (mm, and
    the arrays' energy three decades below the arms')."""
    t = np.linspace(0.0, stop, n)
    w = 2 * np.pi * 0.1
    grow = t / stop
    tip = {"x": 3.0 * np.cos(w * t), "y": np.full_like(t, 0.5), "z": 1.4 * np.sin(w * t) + 4.2 * grow}
    out = {"base.position.x": 0.016 * grow**2 * (1 + np.sin(w * t)), "base.position.y": 1e-12 * np.sin(t),
           "base.position.z": (4.2 if stop > 10 else 0.012) * grow**2,
           "base.quaternion.a0": np.cos(0.5 * w * t), "base.quaternion.a1": 1e-13 * t,
           "base.quaternion.a2": -np.sin(0.5 * w * t), "base.quaternion.a3": -1e-13 * t,
           "energy.base": 13.0 * np.sin(w * t) ** 2, "energy.arrays.kinetic": 2e-4 * (1 + np.sin(5 * t)),
           "energy.arrays.elastic": (0.8 if stop > 10 else 0.05) * np.sin(3 * t) ** 2,
           "energy.arms.kinetic": 18.0 * np.cos(w * t) ** 2, "energy.arms.strain": 0.7 * np.ones_like(t)}
    out["energy.total"] = sum(v for k, v in out.items() if k.startswith("energy."))
    for i, mirror in ((1, 1.0), (2, -1.0)):
        out |= {f"arm[{i}].tip.position.{c}": (mirror if c == "y" else 1.0) * v for c, v in tip.items()}
    return SimulationResult(list(out), t, np.column_stack(list(out.values())))


def paper_figures(stop: float, sweep_E) -> dict:
    """Every figure of :data:`paper.FIGURES`, drawn by the study's own functions."""
    res = synthetic_run(stop)
    t, edge = res.time, 0.05 * np.sin(2 * np.pi * 0.5 * res.time) * np.sin(0.05 * res.time + 0.1)
    f2 = 0.49 * np.sqrt(np.asarray(sweep_E) / 45e6)
    amplitude = 0.02 + 0.12 * np.exp(-((f2 - 0.5) / 0.03) ** 2)
    parts = paper.energy_parts(res)
    return {
        "fig09_case_a_base": paper.base_figure(res, "Fig. 9  Case (a), arms alike, E = 45 MPa: the base"),
        "fig10_case_a_tips": paper.tips_figure(res, "Fig. 10  Case (a), E = 45 MPa: the arm tips", 2),
        "fig12_case_b_base": paper.base_figure(res, "Fig. 12  Case (b), arms opposite, E = 45 MPa: the base"),
        "fig13_case_b_tips": paper.tips_figure(res, "Fig. 13  Case (b), E = 45 MPa: the arm tips", 2),
        "fig14_edge_vibration": paper.edge_figure(t, [
            ("45MPa", edge, 0.9 * edge, "(a) E = 45 MPa: amplitude 50.0 mm (the paper prints 50.0 mm)"),
            ("120MPa", 2.9 * edge, 0.15 * edge, "(b) E = 120 MPa: amplitude 143.5 mm (the paper prints 8.8 mm)")],
            "Fig. 14  Array edge vibration (array 1, edge middle)"),
        "fig15_energy": paper.energy_figure(t, {"45MPa": parts, "120MPa": parts},
                                            "Fig. 15  Energy of base, arrays, arms and total"),
        "fig16_array_energy_share": paper.share_figure(t, {"45MPa": 4.5 * np.sin(t) ** 2,
                                                           "120MPa": 14.7 * np.sin(t) ** 2},
                                                       "Fig. 16  Share of the arrays in the total energy"),
        "fig17_edge_vs_frequency": paper.sweep_edges_figure(
            t, {f"{E / 1e6:g}MPa": ((1 + k % 3) * edge, f"E = {E / 1e6:g} MPa, f2 = {f:.3f} Hz")
                for k, (E, f) in enumerate(zip(sweep_E, f2, strict=True))},
            "Fig. 17  Array edge vibration versus the arms' second symmetric frequency f2"),
        "fig18_amplitude_vs_frequency": paper.amplitude_figure(f2, amplitude, 0.3 * amplitude, 0.4899,
                                                               "Fig. 18  Amplitude of the arrays' edge"),
        "fig19_tension_50N": paper.edge_figure(t, [
            ("0N", edge, 0.9 * edge, "(a) cable tension 0 N: amplitude 50.0 mm"),
            ("50N", 1.4 * edge, 0.9 * edge, "(b) cable tension 50 N: amplitude 70.5 mm")],
            "Fig. 19  Array edge vibration with constant cable tension, E = 45 MPa"),
    }


@pytest.mark.parametrize(("stop", "sweep_E"), [(100.0, paper.SWEEP_E), (1.0, paper.QUICK_SWEEP_E)],
                         ids=["full", "quick"])
def test_paper_figures_layout(stop, sweep_E):
    figures = paper_figures(stop, sweep_E)
    assert set(figures) == set(paper.FIGURES)
    for stem, fig in figures.items():
        assert_clean(fig, f"paper {stem} ({'full' if stop > 10 else 'quick'})")
