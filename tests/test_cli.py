"""The ``cmsr`` command line: outputs, exit codes, clear errors (no tracebacks for user error)."""

import subprocess
import sys

import numpy as np

from cmsr_fmu.cli import main

from .conftest import MODELS


def test_simulate_writes_every_output(tmp_path):
    out = tmp_path / "r.csv"
    code = main(["simulate", str(MODELS / "cantilever_arm.toml"), "--stop-time", "0.1", "--output-interval", "0.05",
                 "--set", "arm.backbone.E=60e6", "--output", str(out), "--quiet"])
    assert code == 0
    header = out.read_text().splitlines()[0].split(",")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert header[0] == "time" and "arm[1].tip.position.z" in header and "energy.total" in header
    assert "arm[1].cable[4].length" in header and "solver.iterations" in header
    assert data.shape == (3, len(header))
    assert np.allclose(data[:, 0], [0.0, 0.05, 0.1])
    assert np.all(np.isfinite(data))


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "cmsr_fmu", *args], capture_output=True, text=True, timeout=120)


def test_bad_parameter_exits_2_naming_the_key():
    p = run_cli("simulate", str(MODELS / "cantilever_arm.toml"), "--set", "arm.backbone.nu=0.7")
    assert p.returncode == 2
    assert "arm.backbone.nu = 0.7" in p.stderr and "(-1, 0.5)" in p.stderr
    assert "Traceback" not in p.stderr


def test_unknown_option_and_missing_file_exit_2():
    p = run_cli("simulate", "--no-such-flag")
    assert p.returncode == 2 and "unrecognized arguments" in p.stderr
    p = run_cli("simulate", "nowhere.toml")
    assert p.returncode == 2 and "not found" in p.stderr and "Traceback" not in p.stderr


def test_divergence_exits_1():
    # an absurd tension the arm cannot follow within the Newton cap: a clear failure, exit code 1
    row = "[" + ",".join(["1e7"] + ["0"] * 3) + "]"
    p = run_cli("simulate", str(MODELS / "cantilever_arm.toml"), "--stop-time", "0.05", "--quiet",
                "--set", f"inputs.tensions=[{row}]", "--set", "solver.max_iterations=4")
    assert p.returncode == 1, p.stderr
    assert "simulation failed" in p.stderr and "Newton" in p.stderr and "Traceback" not in p.stderr


def test_modes_beating_design_json():
    import json
    p = run_cli("modes", str(MODELS / "paper_case.toml"), "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["rigid_body_modes"] == 6
    assert round(d["arms_symmetric_bending_hz"][0], 2) == 0.10 and round(d["arms_symmetric_bending_hz"][1], 2) == 0.49
    assert {"frequency_hz", "energy_fractions", "symmetry", "component"} <= set(d["coupled"][0])
    p = run_cli("beating", str(MODELS / "paper_case.toml"), "--json")
    pair = json.loads(p.stdout)["pairs"][0]
    assert {"epsilon", "gamma", "period_s", "energy_fraction", "verdict", "edge_amplitude_m"} <= set(pair)
    p = run_cli("design", str(MODELS / "paper_case.toml"), "--vary", "arm.backbone.E=45e6:120e6:2", "--json")
    d = json.loads(p.stdout)
    # the paper's 45 vs 120 MPa (at 120 MPa a higher arm mode near the arrays' 3.1 Hz gives a weak exchange)
    assert [r["verdict"] for r in d["rows"]] == ["beating", "weak exchange"]
    assert d["avoided"] == [120e6]


def test_design_rejects_bad_range():
    p = run_cli("design", str(MODELS / "paper_case.toml"), "--vary", "arm.backbone.E=1:2")
    assert p.returncode == 2 and "START:STOP:N" in p.stderr


def test_modes_and_beating_without_arrays():
    # the cantilever has no arrays: modes are listed, no beating pairs, no crash
    import json
    p = run_cli("modes", str(MODELS / "cantilever_arm.toml"), "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["arrays_symmetric_bending_hz"] == [] and round(d["coupled"][0]["frequency_hz"], 3) == 0.469
    p = run_cli("beating", str(MODELS / "cantilever_arm.toml"), "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["pairs"] == []


SUBCOMMANDS = ("simulate", "modes", "beating", "design", "linearize", "sweep", "plot", "snapshot", "paper",
               "build-fmu")


def test_every_subcommand_has_help_with_examples_and_a_docs_page(capsys):
    import pytest

    docs = MODELS.parent / "docs" / "cli"
    index = (docs / "README.md").read_text()
    for name in SUBCOMMANDS:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert f"usage: cmsr {name}" in out and "example" in out, name
        page = docs / f"{name}.md"
        assert page.is_file() and f"cmsr {name}" in page.read_text(), name
        assert f"({name}.md)" in index, name


def test_paper_rejects_a_bad_sweep_and_writes_the_figures(tmp_path, capsys):
    assert main(["paper", str(tmp_path), "--sweep", "45e6,abc", "--quick"]) == 2
    assert "--sweep" in capsys.readouterr().err
    assert main(["paper", "--out", str(tmp_path), "--quick", "--quiet", "--sweep", "45e6,120e6"]) == 0
    written = {p.name for p in tmp_path.iterdir()}
    assert {"fig14_edge_vibration.png", "fig19_tension_50N.csv", "table4.md", "summary.json"} <= written
