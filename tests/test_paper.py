"""The paper reproduction (cmsr_fmu.studies.paper): the printed frequencies to the printed
digits, and the quick run of ``reproduce`` writing every figure and data file."""

import numpy as np
import pytest

from cmsr_fmu import config
from cmsr_fmu.studies import paper

from .conftest import MODELS


def printed(x: float, digits: int = 2) -> float:
    return round(x + 1e-12, digits)


@pytest.fixture(scope="module")
def cfg():
    return config.load(MODELS / "paper_case.toml")


@pytest.mark.parametrize(("E", "expected"), [(45e6, (0.10, 0.49)), (120e6, (0.17, 0.80))])
def test_arm_frequencies_zero_tension(cfg, E, expected):
    f = paper.frequencies(config.with_overrides(cfg, {"arm.backbone.E": E}))
    assert [printed(x) for x in f["arms"]] == list(expected)
    assert [printed(x) for x in f["arrays_clamped"]] == [0.49, 3.07]


def test_routing_radius_does_not_change_zero_tension_frequencies(cfg):
    ref = paper.frequencies(cfg)["arms"]
    other = paper.frequencies(config.with_overrides(cfg, {"arm.routing_radius": 0.024}))["arms"]
    assert np.allclose(ref, other, rtol=1e-9)


def test_arm_frequencies_50N(cfg):
    """The paper prints 0.11 / 0.47 Hz; we reproduce f2 = 0.47 Hz but f1 stays at 0.10 Hz (the
    tension lowers it slightly in our model; see docs/paper_reproduction.md)."""
    T = paper.tension_table(cfg)
    assert T.shape == (2, 8) and T[:, paper.TENSION_50N_CABLE].tolist() == [50.0, 50.0] and T.sum() == 100.0
    a = paper.modal(cfg, T)
    assert a.n_rigid == 6  # the base-norm multiplier fix: no spurious negative rigid modes
    f = [m.frequency for m in a.symmetric_bending("arms")[:2]]
    assert printed(f[1]) == 0.47  # the paper's f1 = 0.11 Hz is not reproduced: see the regression pins below
    # the arms bend toward +z, mirror-symmetrically
    s = a.point.system
    tips = np.array([a.point.q[s.tip_dofs(k)[:3]] for k in range(2)])
    assert tips[0, 2] > 0.5 and np.allclose(tips[0, [0, 2]], tips[1, [0, 2]]) and np.isclose(tips[0, 1], -tips[1, 1])


EXPECTED_COLUMNS = {
    "fig09_case_a_base": ["time"] + [f"base.position.{c}" for c in "xyz"]
    + [f"base.quaternion.a{k}" for k in range(4)],
    "fig10_case_a_tips": ["time"] + [f"arm[{i}].tip.position.{c}" for c in "xyz" for i in (1, 2)],
    "fig14_edge_vibration": ["time", "edge_mm@45MPa", "edge_linear_mm@45MPa", "edge_mm@120MPa",
                             "edge_linear_mm@120MPa"],
    "fig15_energy": ["time"] + [f"{p}_J@{E}" for E in ("45MPa", "120MPa") for p in "BSMC"],
    "fig16_array_energy_share": ["time", "array_share_percent@45MPa", "array_share_percent@120MPa"],
    "fig17_edge_vs_frequency": ["time"] + [f"edge_mm@{E / 1e6:g}MPa" for E in paper.QUICK_SWEEP_E],
    "fig18_amplitude_vs_frequency": ["E_MPa", "arm_f2_hz", "amplitude_mm", "amplitude_linear_mm"],
    "fig19_tension_50N": ["time", "edge_mm@0N", "edge_linear_mm@0N", "edge_mm@50N", "edge_linear_mm@50N"],
    "table4": ["E_MPa", "arm_f1_hz", "arm_f2_hz", "array_clamped_f1_hz", "array_clamped_f2_hz"],
}
EXPECTED_COLUMNS["fig12_case_b_base"] = EXPECTED_COLUMNS["fig09_case_a_base"]
EXPECTED_COLUMNS["fig13_case_b_tips"] = EXPECTED_COLUMNS["fig10_case_a_tips"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    summary = paper.reproduce(out, quick=True, progress=False)
    return out, summary


def test_reproduce_quick_writes_every_file(quick_run):
    out, summary = quick_run
    assert set(EXPECTED_COLUMNS) == set(paper.FIGURES) | set(paper.TABLES)
    for stem in paper.FIGURES:
        assert (out / f"{stem}.png").is_file(), stem
    assert (out / "table4.md").read_text().count("\n|") >= 3
    assert (out / "summary.json").is_file()
    assert summary["window_s"] == paper.QUICK_STOP


@pytest.mark.parametrize("stem", sorted(paper.FIGURES))
def test_figures_are_not_blank(quick_run, stem):
    import matplotlib.image as mpimg

    img = mpimg.imread(quick_run[0] / f"{stem}.png")[..., :3]
    ink = np.mean(np.any(img < 0.9, axis=-1))  # share of non-white pixels
    colour = np.mean(np.ptp(img, axis=-1) > 0.2)  # share of coloured (plotted curve) pixels
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert 0.02 < ink < 0.6, ink
    assert colour > 0.002, colour


@pytest.mark.parametrize("stem", sorted(EXPECTED_COLUMNS))
def test_csv_columns_are_what_the_figure_shows(quick_run, stem):
    data = paper.read_csv(quick_run[0] / f"{stem}.csv")
    assert list(data) == EXPECTED_COLUMNS[stem]
    n = {len(v) for v in data.values()}
    assert len(n) == 1
    assert all(np.all(np.isfinite(v)) for v in data.values())
    if "time" in data:
        t = data["time"]
        assert t[0] == 0.0 and np.isclose(t[-1], paper.QUICK_STOP) and len(t) > 10


def test_quick_values_are_physical(quick_run):
    out, summary = quick_run
    e = paper.read_csv(out / "fig15_energy.csv")
    # free floating, no loads: the total energy only decays (array damping), and slowly
    assert np.all(np.abs(e["C_J@45MPa"] / e["C_J@45MPa"][0] - 1.0) < 1e-2)
    parts = e["B_J@45MPa"] + e["S_J@45MPa"] + e["M_J@45MPa"]
    assert np.allclose(parts, e["C_J@45MPa"], rtol=1e-9)
    b = paper.read_csv(out / "fig09_case_a_base.csv")
    q = np.column_stack([b[f"base.quaternion.a{k}"] for k in range(4)])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8)
    assert b["base.position.z"][-1] > 0.0  # case (a): the base drifts along +z
    t4 = paper.read_csv(out / "table4.csv")
    assert np.all(np.diff(t4["arm_f2_hz"]) > 0)  # stiffer backbone, higher frequency
    # the linear and nonlinear early responses agree roughly (same initial velocity)
    f14 = paper.read_csv(out / "fig14_edge_vibration.csv")
    assert np.corrcoef(f14["edge_mm@45MPa"], f14["edge_linear_mm@45MPa"])[0, 1] > 0.8


def test_quick_summary_checks_of_the_explanation(quick_run):
    """The numbers docs/paper_reproduction.md uses to explain the differences, on the quick run:
    the linear model is linear in the excitation (exactly), and the mirror-symmetric cases stay
    mirrored (to round-off over 1 s)."""
    _, s = quick_run
    xs = s["excitation_scaling_mm"]
    for E in ("45MPa", "120MPa"):
        assert xs[E]["linear"] == pytest.approx(xs["scale"] * s["edge_amplitude_mm"][E]["linear"], rel=1e-9)
    assert s["motion"]["case a"]["tips_mirror_error_m"] < 1e-9
    assert s["motion"]["case b"]["tips_mirror_error_m"] < 1e-9
    assert s["motion"]["case b"]["base_z_max_abs_m"] < 1e-9  # case (b) moves along x only


def test_cable_bend_matches_the_chord_moment_arm(quick_run):
    """Module 1 under 50 N on one cable bends as an arc of curvature T a / (E I), with the moment
    arm a the routing radius r plus the mean sag of the straight cable chord between holes:
    a = r + (2/3)(R - r)(1 - cos(phi/2)), R = L/theta, phi = theta / (disk intervals) (parabolic
    sag; axial shortening T/EA ~ 1e-3 and the non-uniform curvature within an interval are left
    out, together about 0.2 %: the tolerance is 0.5 %)."""
    _, s = quick_run
    cfg = paper.load({"arm.backbone.E": paper.E_MAIN})
    d, L, E = cfg.arm.backbone.diameter, cfg.arm.module_length, cfg.arm.backbone.E
    EI = E * np.pi * d**4 / 64
    n = cfg.arm.disks_per_module + 1
    rows = s["routing_radius_sweep"]
    assert len(rows) >= 3
    for row in rows:
        r = 1e-3 * row["radius_mm"]
        theta = paper.TENSION_50N * r * L / EI
        for _ in range(100):  # fixed point of theta = T a(theta) L / EI
            R = L / theta
            theta = paper.TENSION_50N * (r + 2 / 3 * (R - r) * (1 - np.cos(theta / (2 * n)))) * L / EI
        assert row["module1_bend_deg"] == pytest.approx(np.degrees(theta), rel=5e-3), row


# ----- regression pins of our model (not references) -------------------------------------------------
# Values of this code's own output that no independent source gives; they only flag a change of the
# model to be explained in docs/paper_reproduction.md, and are kept apart from the tests above.
def test_regression_pin_first_arm_frequency_under_50N(cfg):
    a = paper.modal(cfg, paper.tension_table(cfg))
    f1 = a.symmetric_bending("arms")[0].frequency
    assert f1 == pytest.approx(0.1006, abs=5e-4)  # our model: 0.1006 Hz; the paper prints 0.11


def test_runs_in_worker_processes_equal_runs_in_this_process(tmp_path, capsys):
    """``reproduce`` runs its simulations in parallel processes while the ``with`` body works on
    them as they come (a run asked for is waited for, the rest are stored when the body ends): the
    same results bit for bit as in this process, kept in and read back from the cache folder; a
    label asked for with another configuration than it ran with is an error, not that run's
    result; an error in the body is raised, with no run left pending."""
    cfg = paper.load()
    planned = {"case a": (cfg, None),
               "case b": (config.with_overrides(cfg, {"arm.initial_velocity_pattern": "opposite"}), None)}
    parallel = paper._Runner(0.05, progress=False, cache_dir=tmp_path)
    with parallel.prefetching(planned, workers=2):
        assert not parallel.runs
        parallel("case b", *planned["case b"])  # waits for that run only
        assert set(parallel.runs) == {"case b"}
        with pytest.raises(RuntimeError, match="two configurations"):
            parallel("case a", planned["case b"][0])  # still running in its worker
    assert set(parallel.runs) == set(planned)
    failing = paper._Runner(0.05, progress=False)
    with pytest.raises(KeyError, match="no such run"), failing.prefetching(planned, workers=2):
        raise KeyError("no such run")
    assert not failing._pending and not failing.runs
    serial, cached = paper._Runner(0.05, progress=False), paper._Runner(0.05, progress=False, cache_dir=tmp_path)
    with cached.prefetching(planned, workers=2):  # all in the cache folder: nothing to run
        pass
    for label, (c, tensions) in planned.items():
        reference = serial(label, c, tensions)
        for runner in (parallel, cached):
            np.testing.assert_array_equal(runner(label, c, tensions).values, reference.values)
    with pytest.raises(RuntimeError, match="two configurations"):
        parallel("case a", planned["case b"][0])
    # the progress count includes the runs taken from the cache folder
    resumed = paper._Runner(0.05, progress=True, cache_dir=tmp_path, total=2)
    resumed._cache_file(resumed._key(*planned["case b"])).unlink()
    resumed("case a", *planned["case a"])
    capsys.readouterr()
    resumed("case b", *planned["case b"])
    assert "[paper 2/2] case b: simulating" in capsys.readouterr().err
