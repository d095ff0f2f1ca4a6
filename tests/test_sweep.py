"""Parameter sweeps: grid, metrics, local pool vs Dask cluster, resume, failing points, CLI."""

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from cmsr_fmu.cli import main
from cmsr_fmu.rotations import rotation_matrix
from cmsr_fmu.studies import sweep as sw

from .conftest import MODELS

CANTILEVER = MODELS / "cantilever_arm.toml"
FAST = ["solver.step=0.01"]


# ----- pure logic ---------------------------------------------------------------------------
def test_grid_is_full_factorial_first_key_slowest():
    pts = sw.grid({"arm.backbone.E": "30e6:150e6:3", "arm.backbone.diameter": [0.03, 0.04]})
    assert len(pts) == 6
    assert [p["arm.backbone.E"] for p in pts] == [30e6, 30e6, 90e6, 90e6, 150e6, 150e6]
    assert [p["arm.backbone.diameter"] for p in pts] == [0.03, 0.04] * 3
    assert sw.parse_vary("arm.backbone.E=1,2.5") == ("arm.backbone.E", [1.0, 2.5])
    with pytest.raises(sw.SweepError, match="KEY=START:STOP:N"):
        sw.parse_vary("arm.backbone.E=1:2")


def test_points_files_csv_and_json(tmp_path):
    p = tmp_path / "pts.csv"
    p.write_text('arm.backbone.E,arm.initial_tip_velocity\n45e6,"[0, 0, 0.5]"\n120e6,"[0, 0, 0.1]"\n')
    assert sw.read_points(p) == [{"arm.backbone.E": 45e6, "arm.initial_tip_velocity": [0, 0, 0.5]},
                                 {"arm.backbone.E": 120e6, "arm.initial_tip_velocity": [0, 0, 0.1]}]
    j = tmp_path / "pts.json"
    j.write_text(json.dumps([{"arm.backbone.E": 45e6}, {"arm.backbone.E": 60e6}]))
    assert sw.read_points(j) == [{"arm.backbone.E": 45e6}, {"arm.backbone.E": 60e6}]


def test_a_row_cut_short_by_a_kill_is_ignored_and_the_file_stays_appendable(tmp_path):
    path = tmp_path / "r.csv"
    cols = ["point", "arm.backbone.E", *sw.ID_COLUMNS, *sw.STATUS_COLUMNS, "arm_f1", "wall_s"]
    row = {"point": 0, "arm.backbone.E": 45e6, "stop_time": 1.0, "output_interval": 0.1, "config": "c",
           "status": "ok", "error": "", "arm_f1": 0.5, "wall_s": 1.0}
    f = sw._ResultsFile(path, cols)
    f.write(row)
    f.close()
    with open(path, "a") as fh:
        fh.write("1,60000000.0,1.0,0.1,c,o")  # killed mid-row
    assert [r["point"] for r in sw.read_results(path)] == [0]
    f = sw._ResultsFile(path, cols)
    f.write({**row, "point": 1, "arm.backbone.E": 60e6})
    f.close()
    assert [(r["point"], r["arm.backbone.E"]) for r in sw.read_results(path)] == [(0, 45e6), (1, 60e6)]


def test_beat_period_of_two_close_tones():
    # x = sin(w1 t) - sin(w2 t) = 2 cos(...) sin(d t / 2): envelope |sin(pi t / T)|, minima every T
    t = np.arange(0.0, 130.0, 0.05)
    f, T = 0.5, 50.0
    x = np.sin(2 * np.pi * (f + 0.5 / T) * t) - np.sin(2 * np.pi * (f - 0.5 / T) * t)
    assert sw.beat_period(t, x) == pytest.approx(T, rel=0.02)
    # only the first rise and fall (0 -> peak -> down): twice the time to the peak
    short = t < 45
    assert sw.beat_period(t[short], x[short]) == pytest.approx(T, rel=0.05)
    # a plain sine shows no beat
    assert math.isnan(sw.beat_period(t, np.sin(2 * np.pi * f * t)))


def test_time_metrics_of_a_synthetic_history():
    t = np.linspace(0.0, 10.0, 201)
    names = ([f"base.position.{c}" for c in "xyz"] + [f"base.quaternion.a{i}" for i in range(4)]
             + [f"arm[1].tip.position.{c}" for c in "xyz"]
             + ["array[1].edge.middle", "energy.total", "energy.arrays.kinetic", "energy.arrays.elastic"])
    n = t.size
    ang = 0.3 * t / 10  # base rotates about z and drifts along x; the tip rides along plus a z wiggle
    quat = np.column_stack([np.cos(ang / 2), 0 * t, 0 * t, np.sin(ang / 2)])
    rb = np.column_stack([0.1 * t, 0 * t, 0 * t])
    rel = np.column_stack([np.full(n, 2.0), 0 * t, 0.25 * np.sin(t)])  # base frame
    tip = rb + np.einsum("nij,nj->ni", rotation_matrix(quat), rel)
    edge = 0.01 * np.sin(3 * t) * np.exp(-0.1 * t)
    total = np.full(n, 2.0)
    arrays_k, arrays_e = 0.2 * np.sin(t) ** 2, 0.1 * np.cos(t) ** 2
    values = np.column_stack([rb, quat, tip, edge, total, arrays_k, arrays_e])
    m = sw.time_metrics(names, t, values, ["edge_amplitude", "tip_displacement", "array_energy_share"])
    assert m["edge_amplitude"] == pytest.approx(np.abs(edge).max())
    assert m["tip_displacement"] == pytest.approx(0.25 * np.abs(np.sin(t)).max(), rel=1e-9)
    assert m["array_energy_share"] == pytest.approx(((arrays_k + arrays_e) / total).max())


# ----- sweeps that simulate (cantilever, 1 s at 10 ms steps) ----------------------------------
POINTS = [{"arm.backbone.E": 30e6}, {"arm.backbone.E": 60e6}, {"arm.backbone.E": -1.0}]
METRICS = ["tip_displacement", "edge_amplitude", "arm_f1"]


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "pool.csv"
    rows = sw.sweep(CANTILEVER, points=POINTS, metrics=METRICS, stop_time=1.0, workers=2, out=out,
                    overrides=FAST, progress=False)
    return out, rows


def test_pool_sweep_rows_metrics_and_failed_point(pool_sweep):
    out, rows = pool_sweep
    assert [r["arm.backbone.E"] for r in rows] == [30e6, 60e6, -1.0]
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert "arm.backbone.E = -1.0: must be > 0" in rows[2]["error"]
    ok = rows[:2]
    # a stiffer arm: higher frequency (f ~ sqrt(E) for the tip-mass cantilever), smaller tip motion
    assert ok[1]["arm_f1"] / ok[0]["arm_f1"] == pytest.approx(math.sqrt(2), rel=0.02)
    assert 0 < ok[1]["tip_displacement"] < ok[0]["tip_displacement"] < 0.5
    assert all(math.isnan(r["edge_amplitude"]) for r in rows)  # the cantilever has no arrays
    with open(out, newline="") as fh:
        written = list(csv.DictReader(fh))
    by_point = {w["point"]: w for w in written}  # rows are written in the order the points finish
    assert len(written) == 3 and set(by_point) == {"0", "1", "2"}
    assert float(by_point["1"]["tip_displacement"]) == ok[1]["tip_displacement"]  # repr round trip


def test_rerun_skips_finished_points_and_retries_failed_ones(pool_sweep, capsys):
    out, rows = pool_sweep
    again = sw.sweep(CANTILEVER, points=POINTS, metrics=METRICS, stop_time=1.0, workers=2, out=out,
                     overrides=FAST, progress=True)
    assert "3/3 points" in capsys.readouterr().err
    assert [r["wall_s"] for r in again] == [r["wall_s"] for r in rows]  # read back, not re-run
    assert len(out.read_text().splitlines()) == 1 + 3
    sw.sweep(CANTILEVER, points=POINTS, metrics=METRICS, stop_time=1.0, workers=1, out=out, overrides=FAST,
             retry_failed=True, progress=False)
    lines = out.read_text().splitlines()
    assert len(lines) == 1 + 4 and lines[-1].startswith("2,-1.0,")  # only the failed point ran again
    with pytest.raises(sw.SweepError, match="other columns"):
        sw.sweep(CANTILEVER, points=POINTS, metrics=["tip_displacement"], stop_time=1.0, out=out, overrides=FAST)


def test_a_lost_point_is_run_again(tmp_path):
    out = tmp_path / "lost.csv"
    kw = dict(vary={"arm.backbone.E": [60e6]}, metrics=["tip_displacement"], stop_time=0.2, out=out, overrides=FAST,
              progress=False)
    first = sw.sweep(CANTILEVER, **kw)[0]
    text = out.read_text().replace(",ok,,", ",lost,worker failed: KilledWorker,", 1)  # as if its worker had died
    out.write_text(text)
    again = sw.sweep(CANTILEVER, **kw)[0]
    assert again["status"] == "ok" and again["tip_displacement"] == first["tip_displacement"]
    assert [r["status"] for r in sw.read_results(out)] == ["lost", "ok"]


# ----- lost points: said loudly ----------------------------------------------------------------
E2 = {"arm.backbone.E": [30e6, 60e6]}
LOST = "worker failed: KilledWorker: its worker died"


@pytest.fixture
def fake_pool(monkeypatch):
    """Stands in for the local pool: ``fake_pool(statuses)`` makes point i end with statuses[i]
    ("ok", "failed" or "lost"); returns the indices of the points run, call by call."""
    ran = []

    def install(statuses):
        def run_local(tasks, workers):
            ran.append([i for i, _ in tasks])
            for i, _ in tasks:
                if statuses[i] == "lost":
                    yield i, {"status": "lost", "error": LOST, "wall_s": math.nan}
                else:
                    yield i, {"arm_f1": 0.5, "status": statuses[i], "wall_s": 0.1,
                              "error": "" if statuses[i] == "ok" else "ValueError: bad point"}

        monkeypatch.setattr(sw, "_run_local", run_local)
        return ran

    return install


def test_lost_points_warn_when_some_completed_and_raise_when_none_did(tmp_path, fake_pool):
    out = tmp_path / "lost.csv"
    kw = dict(vary=E2, metrics=["arm_f1"], stop_time=1.0, out=out, progress=False)
    ran = fake_pool(["ok", "lost"])
    with pytest.warns(sw.SweepWarning, match=r"1 of 2 points run were lost[^\n]*\n"
                                             r"  point 1 \(arm.backbone.E=60000000.0\): " + LOST):
        rows = sw.sweep(CANTILEVER, **kw)
    assert [r["status"] for r in rows] == ["ok", "lost"] and math.isnan(rows[1]["arm_f1"])
    # the next run runs only the lost point; lost again, nothing of this run completed: an error
    with pytest.raises(sw.SweepLostError, match=r"no point completed: all 1 points run were lost") as exc:
        sw.sweep(CANTILEVER, **kw)
    assert ran == [[0, 1], [1]]
    assert [r["status"] for r in exc.value.rows] == ["ok", "lost"]
    fake_pool(["lost", "lost"])
    with pytest.raises(sw.SweepLostError, match=r"point 0 \(arm.backbone.E=30000000.0\), "
                                                r"point 1 \(arm.backbone.E=60000000.0\): " + LOST):
        sw.sweep(CANTILEVER, vary=E2, metrics=["arm_f1"], stop_time=1.0, progress=False)


UNGUARDED = """from cmsr_fmu.studies.sweep import sweep

rows = sweep({model!r}, vary={{"arm.backbone.E": [30e6, 60e6]}}, metrics=["arm_f1"], workers=2, progress=False)
print([r["status"] for r in rows])
"""
GUARDED = """from cmsr_fmu.studies.sweep import sweep

if __name__ == "__main__":
    rows = sweep({model!r}, vary={{"arm.backbone.E": [30e6, 60e6]}}, metrics=["arm_f1"], workers=2, progress=False)
    print([r["status"] for r in rows])
"""


@pytest.mark.parametrize("guarded", [False, True], ids=["unguarded", "guarded"])
def test_a_script_without_the_main_guard_fails_naming_the_guard(guarded, tmp_path):
    """The workers are spawned interpreters that import the main script: without the guard they
    run its sweep() again.  That is an error naming the guard (not two tracebacks of Python's
    bootstrapping RuntimeError and exit 0); with the guard the same script runs."""
    script = tmp_path / "study.py"
    script.write_text((GUARDED if guarded else UNGUARDED).format(model=str(CANTILEVER)))
    env = {**os.environ, "CMSR_FMU_COMPILED": "0"}  # the reference kernels: nothing to compile
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    if guarded:
        assert run.returncode == 0, run.stderr
        assert run.stdout.strip() == "['ok', 'ok']"
        return
    assert run.returncode != 0
    assert "SweepLostError: no point completed: all 2 points run were lost" in run.stderr
    assert f"the workers re-ran {script}, which calls sweep() outside 'if __name__ == \"__main__\":'" in run.stderr
    assert '    if __name__ == "__main__":\n        rows = sweep(...)' in run.stderr
    assert "bootstrapping" not in run.stderr  # the workers end quietly


def test_a_results_file_of_another_sweep_is_refused(tmp_path, fake_pool, capsys):
    """Another model fingerprint, stop time or output interval in --output: refused (exit 2),
    not appended next to the old rows; the --fmu rows of the same sweep share the file."""
    out = tmp_path / "r.csv"
    ran = fake_pool(["ok", "ok"])
    kw = dict(vary=E2, metrics=["arm_f1"], out=out, progress=False)
    first = sw.sweep(CANTILEVER, stop_time=1.0, **kw)
    written = out.read_text()
    fingerprint = first[0]["config"]
    with pytest.raises(sw.SweepError, match=rf"--output {out}: it holds rows of another sweep \(model fingerprint "
                                            rf"{fingerprint}, stop time 1 s, output interval 0.01 s \(2 rows\)\); "
                                            rf"this run is model fingerprint {fingerprint}, stop time 2 s"):
        sw.sweep(CANTILEVER, stop_time=2.0, **kw)
    with pytest.raises(sw.SweepError, match=rf"another sweep \(model fingerprint {fingerprint}, .*\); this run is "
                                            r"model fingerprint (?!" + fingerprint + ")"):
        sw.sweep(CANTILEVER, stop_time=1.0, overrides={"solver.step": 0.01}, **kw)
    assert _exit_code(["sweep", str(CANTILEVER), "--vary", "arm.backbone.E=30e6,60e6", "--metric", "arm_f1",
                       "--stop-time", "2", "--out", str(out), "--quiet"]) == 2
    assert "holds rows of another sweep" in capsys.readouterr().err
    assert out.read_text() == written and ran == [[0, 1]]
    fmu = sw.sweep(CANTILEVER, stop_time=1.0, fmu=True, **kw)  # the same sweep through the FMU: same file
    assert [r["config"] for r in fmu] == [fingerprint + "-fmu"] * 2 and len(sw.read_results(out)) == 4
    sw.sweep(CANTILEVER, stop_time=1.0, **kw)
    assert ran == [[0, 1], [0, 1], []]  # the API rows are still found: nothing re-run


def test_dask_local_cluster_gives_the_pool_results(pool_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, pool_rows = pool_sweep
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as cluster:
        rows = sw.sweep(CANTILEVER, points=POINTS, metrics=METRICS, stop_time=1.0, scheduler=cluster.scheduler_address,
                        out=tmp_path / "dask.csv", overrides=FAST, progress=False)
        assert len(cluster.scheduler.workers) == 2
    for a, b in zip(rows, pool_rows, strict=True):
        assert a["status"] == b["status"] and a["config"] == b["config"]
        for m in METRICS:
            assert (math.isnan(a[m]) and math.isnan(b[m])) or a[m] == pytest.approx(b[m], rel=1e-12, abs=0)
    assert len((tmp_path / "dask.csv").read_text().splitlines()) == 4


# ----- CLI ----------------------------------------------------------------------------------
def test_cli_sweep_writes_csv_and_exits_1_on_a_failed_point(tmp_path, capsys):
    out = tmp_path / "s.csv"
    code = main(["sweep", str(CANTILEVER), "--vary", "arm.backbone.E=60e6,-2", "--set", "solver.step=0.01",
                 "--metric", "tip_displacement", "--stop-time", "0.2", "--out", str(out), "--quiet"])
    cap = capsys.readouterr()
    assert code == 1
    assert "2 points, 1 failed" in cap.out and "must be > 0" in cap.err
    rows = sw.read_results(out)
    assert [r["status"] for r in rows] == ["ok", "failed"] and rows[0]["tip_displacement"] > 0


@pytest.mark.parametrize("argv, message", [
    (["--vary", "arm.backbone.E=1:2:3", "--points", "p.csv"], "not both"),
    ([], "nothing to sweep"),
    (["--vary", "arm.backbone.EE=1:2:3"], "unknown parameter key"),
    (["--vary", "arm.backbone.E=1:2:3", "--metric", "nope"], "unknown metric"),
    (["--vary", "arm.backbone.E=1:2"], "KEY=START:STOP:N"),
    (["--vary", "arm.backbone.E=1:2:3", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed"),
])
def test_cli_sweep_usage_errors_exit_2(argv, message, tmp_path, capsys):
    assert _exit_code(["sweep", str(CANTILEVER), "--out", str(tmp_path / "x.csv"), *argv]) == 2
    assert message in capsys.readouterr().err


def _exit_code(argv):
    try:
        return main(argv)
    except SystemExit as exc:  # argparse usage errors
        return exc.code


@pytest.mark.parametrize("statuses, code", [
    (["ok", "ok"], 0), (["ok", "failed"], 1), (["failed", "lost"], 3), (["lost", "lost"], 3),
])
def test_cli_sweep_exit_codes_tell_lost_points_from_failed_ones(statuses, code, tmp_path, fake_pool, capsys):
    fake_pool(statuses)
    assert main(["sweep", str(CANTILEVER), "--vary", "arm.backbone.E=30e6,60e6", "--metric", "arm_f1",
                 "--stop-time", "1", "--out", str(tmp_path / "s.csv"), "--quiet"]) == code
    cap = capsys.readouterr()
    lost = statuses.count("lost")
    assert f"2 points, {statuses.count('failed')} failed{f', {lost} lost' if lost else ''}; results in" in cap.out
    for i, (status, E) in enumerate(zip(statuses, ["30000000.0", "60000000.0"], strict=True)):
        error = {"ok": None, "failed": "ValueError: bad point", "lost": LOST}[status]
        assert (f"point {i} (arm.backbone.E={E}) {status}: {error}" in cap.err) == (error is not None)
    assert ("cmsr sweep: " in cap.err and "the same command runs them again" in cap.err) == (lost > 0)
    assert "SweepWarning" not in cap.err  # the CLI's own summary, not the API's warning


def test_cli_sweep_help_has_examples_and_exit_codes(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text
    assert "1  a point failed" in text and "3  a point was lost" in text and "2  bad usage" in text


def test_workers_zero_means_one_per_available_core(monkeypatch):
    """``--workers 0``: one worker per core this process may run on (its CPU affinity, as in a
    container or under taskset), not per core of the machine."""
    asked = []

    def run_local(tasks, workers):  # stands in for the pool: records its size, runs nothing
        asked.append(workers)
        raise KeyboardInterrupt

    monkeypatch.setattr(sw, "available_cores", lambda: 3)
    monkeypatch.setattr(sw, "_run_local", run_local)
    for workers in (0, 2):
        with pytest.raises(KeyboardInterrupt):
            sw.sweep(CANTILEVER, points=POINTS, metrics=METRICS, stop_time=1.0, workers=workers, progress=False,
                     overrides=FAST)
    assert asked == [3, 2]


# ----- the FMU backend ------------------------------------------------------------------------
def test_fmu_backend_gives_the_api_results(tmp_path):
    """``--fmu``: each point through CMSR.fmu (FMPy, the varied values as parameter start
    values) gives the direct API's metrics to 1e-12 relative, as docs/cli/sweep.md states
    (measured 3e-15 here).  Not bitwise: FMPy asks for doStep(t_n, t_{n+1} - t_n), whose end
    point can differ from the API's t_{n+1} by an ulp.  The linear metrics are the same code:
    equal.  The two kinds of rows share one results file."""
    metrics = ["tip_displacement", "arm_f1"]
    kw = dict(vary={"arm.backbone.E": [45e6, 90e6]}, metrics=metrics, stop_time=0.2, output_interval=0.02,
              workers=1, progress=False, overrides=FAST, out=tmp_path / "both.csv")
    api = sw.sweep(CANTILEVER, **kw)
    fmu = sw.sweep(CANTILEVER, fmu=True, **kw)
    assert [r["status"] for r in fmu] == ["ok", "ok"], [r["error"] for r in fmu]
    for a, b in zip(api, fmu, strict=True):
        assert b["tip_displacement"] == pytest.approx(a["tip_displacement"], rel=1e-12, abs=0)
        assert b["arm_f1"] == a["arm_f1"]
    assert api[0]["tip_displacement"] != api[1]["tip_displacement"]  # the parameter reached the FMU
    assert fmu[0]["config"].endswith("-fmu") and not api[0]["config"].endswith("-fmu")
    assert len(sw.read_results(tmp_path / "both.csv")) == 4


def test_fmu_backend_refuses_structural_keys():
    with pytest.raises(sw.SweepError, match="arm.elements_per_interval is not an FMU parameter"):
        sw.sweep(CANTILEVER, vary={"arm.elements_per_interval": [2, 4]}, metrics=["tip_displacement"],
                 stop_time=0.1, fmu=True, progress=False)
    assert main(["sweep", str(CANTILEVER), "--vary", "arm.elements_per_interval=2,4", "--fmu", "--stop-time",
                 "0.1", "--quiet", "--out", "/dev/null"]) == 2


def test_fmu_backend_records_a_discarded_step_as_a_failed_point():
    # FMPy ends a co-simulation quietly when doStep returns fmi2Discard; the sweep must not take
    # the truncated record for a result
    rows = sw.sweep(CANTILEVER, vary={"solver.tolerance": [1e-30]}, metrics=["tip_displacement"], stop_time=0.1,
                    output_interval=0.02, fmu=True, progress=False, overrides=["solver.max_iterations=2"])
    assert rows[0]["status"] == "failed"
    assert "stopped at t = 0.0 s" in rows[0]["error"] and "Newton failed" in rows[0]["error"]
    assert math.isnan(rows[0]["tip_displacement"])
