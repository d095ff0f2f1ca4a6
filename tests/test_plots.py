"""Pictures: the data behind the lines, pixel statistics of the snapshots, the CLI commands."""

import numpy as np
import pytest

from cmsr_fmu import config, plots, snapshots
from cmsr_fmu.cli import main
from cmsr_fmu.cli.studies import parse_times
from cmsr_fmu.studies import sweep as sw
from cmsr_fmu.studies import sweep_plots

from .conftest import MODELS

CANTILEVER = MODELS / "cantilever_arm.toml"


def _image(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"), dtype=float) / 255.0


def _ink(img, background=1.0):
    """Fraction of pixels that differ from the white background."""
    return float(np.mean(np.any(np.abs(img - background) > 0.02, axis=-1)))


@pytest.fixture
def history_csv(tmp_path):
    t = np.linspace(0.0, 4.0, 81)
    names = ["arm[1].tip.position.z", "arm[2].tip.position.z", "array[1].edge.middle", "energy.total"]
    values = np.column_stack([1.3 * np.sin(t), 1.2 * np.cos(t), 0.004 * np.sin(3 * t), np.full_like(t, 12.5)])
    path = tmp_path / "run.csv"
    np.savetxt(path, np.column_stack([t, values]), delimiter=",", header=",".join(["time"] + names),
               comments="", fmt="%.17g")
    return path, t, names, values


# ----- time histories ------------------------------------------------------------------------
def test_history_panels_hold_the_csv_data(history_csv, tmp_path):
    path, t, names, values = history_csv
    out = tmp_path / "h.png"
    fig = plots.plot_history(path, vars=["arm[*].tip.position.z", "array[1].edge.middle", "energy.total"], out=out)
    axes = fig.axes
    assert len(axes) == 3
    lines = {ln.get_gid(): (ax, ln) for ax in axes for ln in ax.get_lines()}
    assert set(lines) == set(names)
    for j, n in enumerate(names):
        ax, ln = lines[n]
        assert np.allclose(ln.get_xdata(), t)
        assert np.allclose(np.asarray(ln.get_ydata()) / ax.cmsr_scale, values[:, j])
    assert axes[0].get_ylabel().endswith("(m)") and len(axes[0].get_legend().get_texts()) == 2
    assert axes[1].get_ylabel().endswith("(mm)") and axes[1].cmsr_scale == 1e3  # lengths below a metre in mm
    assert axes[2].get_ylabel().endswith("(J)") and axes[-1].get_xlabel() == "Time (s)"
    img = _image(out)
    assert 0.02 < _ink(img) < 0.5


def test_history_unknown_variable_is_a_plot_error(history_csv):
    with pytest.raises(plots.PlotError, match="no such output"):
        plots.plot_history(history_csv[0], vars=["arm[3].tip.position.z"])


# ----- sweep plots ----------------------------------------------------------------------------
def _write_sweep(path, rows, keys, metrics):
    f = sw._ResultsFile(path, ["point", *keys, *sw.ID_COLUMNS, *sw.STATUS_COLUMNS, *metrics, "wall_s"])
    for r in rows:
        f.write(r)
    f.close()


def test_sweep_plot_metric_versus_parameter(tmp_path):
    E = np.linspace(30e6, 150e6, 7)
    amp = 0.01 * np.exp(-(((E - 50e6) / 20e6) ** 2))
    rows = [{"point": i, "arm.backbone.E": float(e), "stop_time": 1.0, "output_interval": 0.05, "config": "c",
             "status": "ok" if i != 3 else "failed", "error": "" if i != 3 else "NewtonDivergence: x",
             "edge_amplitude": float(a) if i != 3 else float("nan"), "arm_f2": 0.49 * np.sqrt(e / 45e6),
             "array_f1": 0.5056, "wall_s": 1.0} for i, (e, a) in enumerate(zip(E, amp, strict=True))]
    path = tmp_path / "sweep.csv"
    _write_sweep(path, rows, ["arm.backbone.E"], ["edge_amplitude", "arm_f2", "array_f1"])
    out = tmp_path / "fig18.png"
    fig = sweep_plots.plot_sweep(path, out=out)
    ax_amp, ax_f = fig.axes
    line = next(ln for ln in ax_amp.get_lines() if ln.get_gid() == "edge_amplitude")
    ok = np.arange(7) != 3
    assert np.allclose(np.asarray(line.get_xdata()) / ax_amp.cmsr_xscale, E[ok])
    assert np.allclose(np.asarray(line.get_ydata()) / ax_amp.cmsr_scale, amp[ok])
    assert ax_amp.cmsr_xscale == 1e-6 and "(MPa)" in ax_f.get_xlabel() and "(mm)" in ax_amp.get_ylabel()
    failed = next(ln for ln in ax_amp.get_lines() if ln.get_gid() == "edge_amplitude|failed")
    assert np.allclose(failed.get_xdata(), [E[3] * 1e-6])
    ref = next(ln for ln in ax_f.get_lines() if ln.get_gid() == "array_f1")
    assert np.allclose(ref.get_ydata(), 0.5056)
    assert out.stat().st_size > 5000 and 0.02 < _ink(_image(out)) < 0.5


def test_sweep_heat_map_over_two_parameters(tmp_path):
    E, d = [30e6, 60e6, 90e6], [0.03, 0.04]
    rows, i = [], 0
    for e in E:
        for dd in d:
            rows.append({"point": i, "arm.backbone.E": e, "arm.backbone.diameter": dd, "stop_time": 1.0,
                         "output_interval": 0.05, "config": "c", "status": "ok", "error": "",
                         "arm_f1": e * 1e-8 + dd, "wall_s": 1.0})
            i += 1
    path = tmp_path / "s2.csv"
    _write_sweep(path, rows, ["arm.backbone.E", "arm.backbone.diameter"], ["arm_f1"])
    fig = sweep_plots.plot_sweep(path, metrics=["arm_f1"], out=tmp_path / "map.png")
    mesh = next(c for c in fig.axes[0].collections if c.get_gid() == "arm_f1")
    Z = np.asarray(mesh.get_array()).reshape(len(d), len(E))
    assert np.allclose(Z, [[e * 1e-8 + dd for e in E] for dd in d])
    assert (tmp_path / "map.png").is_file()


# ----- snapshots ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cantilever_states():
    cfg = config.load(CANTILEVER, ["solver.step=0.01"])
    return cfg, snapshots.simulate_states(cfg, [0.0, 0.3, 0.6])


def test_snapshot_draws_the_simulated_backbone(cantilever_states, tmp_path):
    from cmsr_fmu.simulation import Simulation

    cfg, states = cantilever_states
    sim = Simulation(cfg)
    sim.advance(0.6)
    tip = [sim.outputs()[f"arm[1].tip.position.{c}"] for c in "xyz"]
    out = tmp_path / "snap.png"
    fig = snapshots.plot_snapshot(cfg, states, out=out)
    assert len(fig.axes) == 3
    line = next(ln for ln in fig.axes[2].get_lines() if ln.get_gid() == "arm1")
    xs, ys, zs = line.get_data_3d()
    assert np.allclose([xs[-1], ys[-1], zs[-1]], tip, atol=1e-12)  # the drawn centerline ends at the tip
    assert np.allclose([xs[0], ys[0], zs[0]], [0.0, 0.0, 0.0], atol=1e-12)  # and starts at the clamp
    assert abs(zs[-1]) > 1e-3  # the t = 0.6 s panel shows a bent arm
    ink = _ink(_image(out))
    assert 0.03 < ink < 0.6


def test_array_plates_magnify_the_deflection_and_show_in_the_pixels(tmp_path):
    from cmsr_fmu.system import CMSRSystem

    cfg = config.load(MODELS / "paper_case.toml")
    system = CMSRSystem(cfg)
    q = system.initial_positions()
    q[system.eta_offset] = 0.05  # first mode of array 1 (sqrt(kg) m)
    edge = system.edge_deflections(q)[0, 0]
    flat = snapshots.robot_geometry(system, q, magnify=0.0)
    g1 = snapshots.robot_geometry(system, q, magnify=1.0)
    g40 = snapshots.robot_geometry(system, q, magnify=40.0)
    a0, a1, a40 = flat["arrays"][0], g1["arrays"][0], g40["arrays"][0]
    assert np.allclose(a40 - a0, 40 * (a1 - a0))
    mid = a1.shape[1] // 2  # free edge (last span row), middle of the chord
    assert a1[-1, mid, 2] == pytest.approx(edge, rel=1e-9)
    assert np.allclose(a1[-1, mid, :2], [0.0, cfg.array.root_offset + cfg.array.length])
    assert np.allclose(g1["arrays"][1], flat["arrays"][1])  # array 2 is undeformed
    p0, p40 = tmp_path / "k0.png", tmp_path / "k40.png"
    snapshots.plot_snapshot(cfg, [(0.0, q)], magnify=0.0, out=p0)
    snapshots.plot_snapshot(cfg, [(0.0, q)], magnify=40.0, out=p40)
    i0, i40 = _image(p0), _image(p40)
    assert 0.05 < _ink(i0) < 0.6 and 0.05 < _ink(i40) < 0.6
    blue = lambda img: np.mean((img[..., 2] > img[..., 0] + 0.15) & (img[..., 2] > 0.3))  # noqa: E731
    assert blue(i0) > 0.01 and blue(i40) > 0.01  # the plates are drawn
    assert np.mean(np.any(np.abs(i0 - i40) > 0.1, axis=-1)) > 0.005  # and the magnified one moved


def test_animation_has_one_frame_per_time(cantilever_states, tmp_path):
    from PIL import Image

    cfg, states = cantilever_states
    out = tmp_path / "a.gif"
    assert snapshots.animate(cfg, states, out, fps=5) == 3
    with Image.open(out) as im:
        assert im.n_frames == 3


def test_states_file_round_trip(cantilever_states, tmp_path):
    cfg, states = cantilever_states
    path = tmp_path / "st.npz"
    snapshots.save_states(path, cfg, states)
    cfg2, states2 = snapshots.load_states(path)
    assert config.to_dict(cfg2) == config.to_dict(cfg)
    assert [t for t, _ in states2] == [t for t, _ in states]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(states, states2, strict=True))


# ----- CLI ------------------------------------------------------------------------------------
def test_parse_times():
    assert parse_times(["0", "5,10"]) == [0.0, 5.0, 10.0]
    assert parse_times(["0:1:3", "0.5"]) == [0.0, 0.5, 1.0]


def test_cli_plot_and_snapshot(history_csv, cantilever_states, tmp_path, capsys):
    path = history_csv[0]
    assert main(["plot", str(path), "--vars", "energy.total", "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").is_file()
    cfg, states = cantilever_states
    npz = tmp_path / "st.npz"
    snapshots.save_states(npz, cfg, states)
    assert main(["snapshot", str(npz), "--times", "0.3", "--out", str(tmp_path / "s.png")]) == 0
    assert 0.02 < _ink(_image(tmp_path / "s.png")) < 0.6
    assert main(["snapshot", str(npz), "--times", "0.4"]) == 2
    assert "not in" in capsys.readouterr().err
    assert main(["snapshot", str(path), "--times", "1"]) == 2  # a results CSV needs --model
    assert "--model" in capsys.readouterr().err
    assert main(["plot", str(path), "--metric", "edge_amplitude"]) == 2


def test_cli_snapshot_of_a_model_and_of_its_csv(tmp_path, capsys):
    from cmsr_fmu.cli import main as cmsr_main

    csv_path = tmp_path / "r.csv"
    assert cmsr_main(["simulate", str(CANTILEVER), "--stop-time", "0.2", "--output-interval", "0.1", "--step", "0.01",
                      "--output", str(csv_path), "--quiet"]) == 0
    out = tmp_path / "m.png"
    assert main(["snapshot", str(CANTILEVER), "--set", "solver.step=0.01", "--times", "0", "0.2", "--out", str(out),
                 "--quiet"]) == 0
    assert out.is_file()
    capsys.readouterr()
    assert main(["snapshot", str(csv_path), "--model", str(CANTILEVER), "--set", "solver.step=0.01", "--times", "0.2",
                 "--out", str(tmp_path / "c.png"), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err  # same model: re-simulation matches the CSV
    assert main(["snapshot", str(csv_path), "--model", str(CANTILEVER), "--set", "solver.step=0.01", "--set",
                 "arm.backbone.E=90e6", "--times", "0.2", "--out", str(tmp_path / "d.png"), "--quiet"]) == 0
    assert "is this the model" in capsys.readouterr().err


def test_coinciding_lines_stay_distinguishable_and_small_energies_visible(tmp_path):
    # case (a): the two arms move identically, so their tip curves coincide; each must have its
    # own line style.  Energies spanning decades get a log axis (the small shares stay visible).
    t = np.linspace(0.0, 1.0, 11)
    names = ["arm[1].tip.position.z", "arm[2].tip.position.z", "energy.arms.kinetic", "energy.arrays.kinetic"]
    values = np.column_stack([np.sin(t), np.sin(t), 10.0 + t, 1e-4 * (1.0 + t)])
    fig = plots.plot_history((names, t, values), vars=["arm[*].tip.position.z", "energy.arms.*,energy.arrays.*"],
                             out=tmp_path / "h.svg")
    tips, energy = fig.axes
    assert len({line.get_linestyle() for line in tips.lines}) == 2
    assert energy.get_yscale() == "log" and tips.get_yscale() == "linear"
    assert (tmp_path / "h.svg").read_text().lstrip().startswith("<?xml")  # vector output by the suffix


def test_snapshot_magnifies_the_arrays_automatically():
    from cmsr_fmu.system import CMSRSystem

    cfg = config.load(MODELS / "paper_case.toml")
    system = CMSRSystem(cfg)
    q = system.initial_positions()
    q[system.eta_offset] = 0.01  # a small first-mode deflection of array 1
    k = snapshots.auto_magnification(system, [(0.0, q)])
    largest = np.abs(system.edge_deflections(q)).max()
    assert k * largest <= 0.1 * cfg.array.length < 2.5 * k * largest  # 1-2-5 rounding below a tenth of the span
    assert snapshots.auto_magnification(system, [(0.0, system.initial_positions())]) == 1.0
    assert snapshots._grid(3) == 3 and snapshots._grid(4) == 2 and snapshots._grid(6) == 3


def test_paper_figure_csv_is_the_drawn_curves_in_the_drawn_units(tmp_path):
    # cmsr paper draws with plot_panels and reads each figure's CSV back from its lines: a base
    # drift of millimetres is drawn (and written) in mm, and the units line says so
    from cmsr_fmu.simulation import SimulationResult
    from cmsr_fmu.studies import paper

    t = np.linspace(0.0, 1.0, 21)
    names = [f"base.position.{c}" for c in "xyz"] + [f"base.quaternion.a{k}" for k in range(4)]
    values = np.column_stack([0.016 * t**2, 0 * t, 0.012 * t**2, np.ones_like(t), 0 * t, -0.01 * t, 0 * t])
    fig = paper.base_figure(SimulationResult(names, t, values), "Fig. 9")
    assert fig.axes[0].get_ylabel() == "Base centroid\n(mm)" and fig.axes[1].cmsr_unit == "-"
    paper._save(fig, tmp_path, "fig09", paper.columns(fig))
    lines = (tmp_path / "fig09.csv").read_text().splitlines()
    assert lines[0] == "time," + ",".join(names) and lines[1] == "# s,mm,mm,mm,-,-,-,-"
    data = paper.read_csv(tmp_path / "fig09.csv")
    assert np.allclose(data["base.position.x"], 1e3 * values[:, 0]) and np.allclose(data["time"], t)
    edge = paper.edge_figure(t, [("45MPa", 0.05 * np.sin(t), 0.04 * np.sin(t), "(a)")], "Fig. 14")
    assert list(paper.columns(edge)) == ["time", "edge_mm@45MPa", "edge_linear_mm@45MPa"]
