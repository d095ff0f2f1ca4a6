"""The measured pages are renderings of stored results, not hand-typed figures (issue 13.6).

- docs/paper_reproduction.md is ``paper_report.render`` of docs/figures/summary.json
  (``cmsr paper docs/figures --cache DIR --report docs/paper_reproduction.md``);
- docs/performance.md and the generated blocks of docs/fmu.md and docs/reliability.md are
  ``benchmarks/report.py``'s renderings of benchmarks/results/*.json
  (``python benchmarks/report.py [--skip-run]``), the block of docs/solver.md is
  ``benchmarks/convergence.py``'s (the bad-input matrix of docs/reliability.md has its own test).

And the renderers' own rules: verdicts follow the numbers, the crossing modulus is exact where
frequencies scale with sqrt(E).
"""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from cmsr_fmu import pages
from cmsr_fmu.studies import paper, paper_report

ROOT = Path(__file__).resolve().parent.parent
SUMMARY = ROOT / "docs" / "figures" / "summary.json"
RESULTS = ROOT / "benchmarks" / "results"


def benchmark_module(name: str):
    spec = importlib.util.spec_from_file_location(f"cmsr_bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def report_module():
    return benchmark_module("report")


@pytest.fixture(scope="module")
def summary() -> dict:
    return json.loads(SUMMARY.read_text())


def test_paper_page_is_the_rendering_of_the_summary(summary):
    page = (ROOT / "docs" / "paper_reproduction.md").read_text()
    assert page == paper_report.render(summary), (
        "docs/paper_reproduction.md is stale: re-render it with "
        "`cmsr paper docs/figures --cache DIR --report docs/paper_reproduction.md`")


def test_every_paper_figure_is_on_the_page_and_in_the_folder(summary):
    page = paper_report.render(summary)
    for stem in paper.FIGURES:
        assert f"![{paper_report.figure_title(stem)}](figures/{stem}.png)" in page
        assert (ROOT / "docs" / "figures" / f"{stem}.png").is_file()
        assert (ROOT / "docs" / "figures" / f"{stem}.csv").is_file()


def test_summary_is_a_full_run(summary):
    assert not summary["quick"] and summary["window_s"] == paper.WINDOW
    assert [p["E_MPa"] for p in summary["sweep"]] == sorted({E / 1e6 for E in paper.SWEEP_E})
    assert [r["radius_mm"] for r in summary["routing_radius_sweep"]] == [1e3 * r for r in paper.ROUTING_RADII]


def test_performance_page_is_the_rendering_of_the_results():
    report = report_module()
    page = (ROOT / "docs" / "performance.md").read_text()
    assert page == report.render(RESULTS), "docs/performance.md is stale: `python benchmarks/report.py --skip-run`"


@pytest.mark.parametrize("page,name", [("docs/fmu.md", "fmu-overhead"), ("docs/fmu.md", "omsimulator"),
                                       ("docs/reliability.md", "soak"), ("docs/cli/sweep.md", "sweep-timings"),
                                       ("docs/control.md", "control"), ("docs/testing.md", "doc-examples")])
def test_measured_blocks_are_the_rendering_of_the_results(page, name):
    report = report_module()
    text = (ROOT / page).read_text()
    assert pages.block(text, *report.markers(name)) == report.BLOCKS[(page, name)](RESULTS), (
        f"{page} ({name}) is stale: `python benchmarks/report.py --skip-run`")


def test_solver_block_is_the_rendering_of_the_convergence_results():
    conv = benchmark_module("convergence")
    body = pages.block((ROOT / "docs" / "solver.md").read_text(), conv.BEGIN, conv.END)
    data = json.loads((RESULTS / "convergence.json").read_text())
    assert body == conv.render(data) + "\n", (
        "docs/solver.md is stale: `python benchmarks/convergence.py --skip-run`")


def test_testing_page_is_the_rendering_of_the_mutation_results():
    spec = importlib.util.spec_from_file_location("cmsr_mutation", ROOT / "tools" / "mutation.py")
    mutation = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mutation)
    body = pages.block(mutation.PAGE.read_text(), mutation.BEGIN, mutation.END)
    results = json.loads(mutation.RESULTS.read_text()) if mutation.RESULTS.is_file() else {}
    assert body == mutation.render(results, mutation.reasons()), (
        "docs/testing.md is stale: `python tools/mutation.py report`")
    assert set(mutation.reasons()) <= {m for r in results.values() for m in r["outcomes"]}, (
        "tests/mutation_survivors.toml names a mutant that no stored run has")


def test_replace_block_keeps_the_markers_and_the_rest():
    begin, end = report_module().markers("x")
    text = f"before\n{begin}\nold figures\n{end}\nafter\n"
    new = pages.replace_block(text, begin, end, "new figures\n")
    assert new == f"before\n{begin}\nnew figures\n{end}\nafter\n"
    assert pages.block(new, begin, end) == "new figures\n"


# ----- the renderer's rules --------------------------------------------------------------------------
def test_frequency_verdict_is_the_printed_rounding():
    assert paper_report._frequency_verdict([0.1030, 0.4901], (0.10, 0.49)) == "reproduced"
    assert paper_report._frequency_verdict([0.1006, 0.4705], (0.11, 0.47)) == "f1 **not**; f2 reproduced"


def test_crossing_modulus_is_exact_for_sqrt_scaling():
    E = [30.0, 45.0, 60.0]
    freqs = {f"{e:g}MPa": {"arms": [0.0, 0.5 * np.sqrt(e / 45.0)]} for e in E}
    sweep = [{"E_MPa": e} for e in E]
    target = 0.52
    assert paper_report.crossing_modulus(sweep, freqs, target) == pytest.approx(45.0 * (target / 0.5) ** 2, rel=1e-12)


def test_verdicts_follow_the_numbers(summary):
    """A changed number flips its verdict: the page cannot claim what its figures do not show."""
    s = copy.deepcopy(summary)
    s["frequencies_hz"]["45MPa"]["arms"][1] = 0.4801  # printed 0.48, the paper 0.49
    s["energy"]["45MPa"]["array_share_max_percent"] = 99.0
    s["motion"]["case a"]["tips_mirror_error_m"] = 1e-3
    page = paper_report.render(s)
    assert "| 0.1030, 0.4801 Hz | f1 reproduced; f2 **not** |" in page
    assert "| 99.0 % at 45 MPa" in page and "reproduced |\n| total energy" in page
    assert "to 1.0e-03 m | **not** |" in page


def test_dominant_frequency_of_a_sampled_sine():
    t = np.arange(0.0, 100.0 + 1e-9, paper.OUTPUT_INTERVAL)
    x = np.sin(2 * np.pi * 0.5063 * t) + 0.3 * np.sin(2 * np.pi * 0.167 * t) + 0.1
    assert paper.dominant_frequency(t, x) == pytest.approx(0.5063, abs=2e-4)  # bins of 6e-4 Hz, refined
    assert np.isnan(paper.dominant_frequency(t, np.full_like(t, 2.0)))
