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
    # the paper: obvious beating at 45 MPa, none at 120 MPa (50.0 vs 8.8 mm)
    assert d["rows"][0]["verdict"] == "beating" and d["rows"][1]["verdict"] != "beating"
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
    # the results page renders only a full reproduction, and its path is checked before any run
    assert main(["paper", str(tmp_path), "--quick", "--report", str(tmp_path / "page.md")]) == 2
    assert "--report renders the full reproduction" in capsys.readouterr().err
    assert main(["paper", str(tmp_path), "--report", str(tmp_path / "page.txt")]) == 2
    assert "--report" in capsys.readouterr().err and not (tmp_path / "page.txt").exists()


# ----- paths checked before any work, real output formats, time-varying inputs ------------------------
CANT = str(MODELS / "cantilever_arm.toml")
SHORT = ["--stop-time", "0.05", "--output-interval", "0.01", "--quiet"]


def cli_error(capsys, *argv) -> str:
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_bad_paths_exit_2_naming_the_option_and_the_path(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)))
    assert f"{tmp_path}: a directory, not a model file" in cli_error(capsys, "simulate", str(tmp_path), *SHORT)
    assert "binary.toml: not a text file" in cli_error(capsys, "simulate", str(tmp_path / "binary.toml"), *SHORT)
    err = cli_error(capsys, "simulate", CANT, *SHORT, "--output", str(tmp_path / "afile" / "x.csv"))
    assert f"--output {tmp_path / 'afile' / 'x.csv'}: {tmp_path / 'afile'} is a file, not a folder" in err
    assert f"--output {tmp_path}: is a folder" in cli_error(capsys, "simulate", CANT, *SHORT, "--output", str(tmp_path))
    for suffix in (".json", ".h5", ""):
        err = cli_error(capsys, "simulate", CANT, *SHORT, "--output", str(tmp_path / f"t{suffix}"))
        assert "unknown file type" in err and ".csv, .mat, .npz" in err
    assert "--tension 'abc'" in cli_error(capsys, "linearize", CANT, "--tension", "abc")
    assert "--output" in cli_error(capsys, "linearize", CANT, "--output", str(tmp_path / "ss.txt"))
    assert "--output" in cli_error(capsys, "build-fmu", "--config", CANT, "--output", str(tmp_path / "x.zip"))
    assert not list(tmp_path.glob("t*"))  # nothing written


def test_results_are_written_in_the_format_their_suffix_names(tmp_path):
    import scipy.io

    for suffix in (".csv", ".mat", ".npz"):
        assert main(["simulate", CANT, *SHORT, "--output", str(tmp_path / f"r{suffix}")]) == 0
    csv = np.loadtxt(tmp_path / "r.csv", delimiter=",", skiprows=1)
    names = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")[1:]
    mat = scipy.io.loadmat(tmp_path / "r.mat")
    with np.load(tmp_path / "r.npz", allow_pickle=False) as npz:
        assert list(npz["names"]) == names
        np.testing.assert_array_equal(npz["values"], csv[:, 1:])
        np.testing.assert_array_equal(npz["time"], csv[:, 0])
    assert [str(n[0][0]) for n in mat["names"]] == names
    np.testing.assert_array_equal(mat["values"], csv[:, 1:])
    np.testing.assert_array_equal(mat["time"].ravel(), csv[:, 0])


def test_version(capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("cmsr-fmu ")


def test_an_input_profile_drives_the_simulation_as_held_steps(tmp_path):
    # a tension step at t = 0.02 s (a repeated time) and a ramp of the base torque; the CLI run
    # equals the API fed the same values at the start of each output interval, held over it
    from cmsr_fmu import config
    from cmsr_fmu.input_profile import InputProfile
    from cmsr_fmu.simulation import Simulation

    profile = tmp_path / "p.csv"
    profile.write_text("time,arm[1].cable[1].tension,base.torque.z\n0,0,0\n0.02,0,0.01\n0.02,2.0,0.01\n0.05,2.0,0.04\n")
    out = tmp_path / "r.csv"
    assert main(["simulate", CANT, *SHORT, "--inputs", str(profile), "--output", str(out)]) == 0
    cli = np.loadtxt(out, delimiter=",", skiprows=1)
    cfg = config.load(CANT)
    p = InputProfile.read(profile, cfg)
    assert p(0.0)["tensions"][0, 0] == 0.0 and p(0.02)["tensions"][0, 0] == 2.0 and p(0.035)["base_torque"][2] == 0.025
    api = Simulation(cfg).run(0.05, 0.01, inputs=p, progress=False)
    np.testing.assert_array_equal(cli[:, 1:], api.values)
    z = api["arm[1].tip.position.z"] - Simulation(cfg).run(0.05, 0.01, progress=False)["arm[1].tip.position.z"]
    assert np.all(z[:3] == 0.0) and z[-1] > 0  # nothing before the step reaches the tip, the pull lifts it after


def test_bad_input_profiles_exit_2_naming_the_problem(tmp_path, capsys):
    cases = {"time,arm[1].cable[9].tension\n0,1\n": "'arm[1].cable[9].tension' is not an input",
             "t,arm[1].cable[1].tension\n0,1\n": "the first column must be 'time'",
             "time,arm[1].cable[1].tension\n0,1\n0.5,1\n0.2,1\n": "row 4: time 0.2 comes after 0.5",
             "time,arm[1].cable[1].tension\n0,nan\n": "row 2, column 'arm[1].cable[1].tension': 'nan' is not finite",
             "time,arm[1].cable[1].tension\n0,-1\n": "-1.0 N < 0 (a cable cannot push)",
             "time,base.force.x\n0,abc\n": "'abc' is not a number",
             "time,base.force.x\n": "needs a header row and at least one row"}
    for k, (text, words) in enumerate(cases.items()):
        path = tmp_path / f"p{k}.csv"
        path.write_text(text)
        err = cli_error(capsys, "simulate", CANT, *SHORT, "--inputs", str(path), "--output", str(tmp_path / "r.csv"))
        assert f"--inputs {path}" in err and words in err, (text, err)
    assert "file not found" in cli_error(capsys, "simulate", CANT, *SHORT, "--inputs", str(tmp_path / "none.csv"))


def test_build_fmu_builds_either_fmi_version(tmp_path, capsys):
    import zipfile

    out = tmp_path / "fmi3" / "CMSR.fmu"
    assert main(["build-fmu", "--config", CANT, "--output", str(out), "--fmi-version", "3"]) == 0
    with zipfile.ZipFile(out) as z:
        assert 'fmiVersion="3.0"' in z.read("modelDescription.xml").decode()
    import pytest

    with pytest.raises(SystemExit) as exc:  # a usage error: argparse exits 2 naming the option
        main(["build-fmu", "--config", CANT, "--output", str(out), "--fmi-version", "1"])
    assert exc.value.code == 2 and "--fmi-version" in capsys.readouterr().err
