"""Mutation testing of the physics modules with mutmut (issue 17.2).

    python tools/mutation.py run MODULE [MODULE ...] [--children 2] [--tests TEST_FILE ...] [--compiled]
    python tools/mutation.py recheck MODULE --tests TEST_FILE [...] [--unchecked | --by-source] [--compiled]
                                     [--functions FUNCTION ...]
    python tools/mutation.py report

``run`` copies the repository's tracked files to ``build/mutation/`` (git-ignored), configures
mutmut there to mutate MODULE (a path such as ``cmsr_fmu/rotations.py``), runs it and stores
every mutant's outcome, and the diff of each one that is not killed, in
``benchmarks/results/mutation.json`` (one entry per module, replacing that module's previous
entry).  ``report`` renders the score table and the surviving mutants into docs/testing.md,
with the reason each survives from ``tests/mutation_survivors.toml``.  ``recheck`` runs tests
added for survivors against them in the run's mutated copy, without a whole new run.

What counts (issue 17.2):

- The tests are the physics tests of :data:`PHYSICS_TESTS`, run on the reference numpy kernels
  (``CMSR_FMU_COMPILED=0``): the compiled-versus-reference comparisons of
  ``tests/test_compiled*.py`` would kill every changed number of a reference kernel without
  saying anything about the physics, and the FMU, CLI and documentation tests check the layers
  above.  mutmut first runs these tests unmutated and stops if one fails, so a mutant counts as
  killed only by a test that passes without it.
- ``run --compiled`` runs the same physics tests with the compiled kernels switched on, for the
  code of system.py and integrator.py that only the compiled path runs (the packed model, the
  compiled Newton iteration, the compiled branches); the compiled kernels themselves
  (cmsr_fmu/compiled/) are not mutated.  A module's entry keeps the outcomes of each path
  (``paths``), and a mutant counts as killed when a run on either path killed it, as covered
  (survived) when a test of either path ran it.
- ``run --tests`` narrows the selection to a few fast test files of the module (a lean first
  pass: fewer tests can only kill fewer mutants, so its score is a lower bound); ``recheck``
  then runs more of the physics tests against the survivors alone.
- killed: a test failed (or the run exceeded mutmut's time limit: a mutant that hangs the
  solver is caught too); survived: every test covering the function passed; no tests: no test
  of the selection calls the function.
- score = killed / (mutants - equivalent), where an equivalent mutant is one whose survivor
  entry in ``tests/mutation_survivors.toml`` starts with ``equivalent:`` and says why.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections import Counter
from pathlib import Path

from cmsr_fmu import pages

ROOT = Path(__file__).resolve().parent.parent
SCRATCH = ROOT / "build" / "mutation"
RESULTS = ROOT / "benchmarks" / "results" / "mutation.json"
SURVIVORS = ROOT / "tests" / "mutation_survivors.toml"
PAGE = ROOT / "docs" / "testing.md"
MODULES = ("cmsr_fmu/rotations.py", "cmsr_fmu/constraints.py", "cmsr_fmu/components/bodies.py",
           "cmsr_fmu/components/cables.py", "cmsr_fmu/components/base.py", "cmsr_fmu/components/backbone.py",
           "cmsr_fmu/plate.py", "cmsr_fmu/system.py", "cmsr_fmu/integrator.py")
PHYSICS_TESTS = (
    "tests/test_rotations.py", "tests/test_rigid_body.py", "tests/test_backbone.py", "tests/test_backbone_physics.py",
    "tests/test_cables.py", "tests/test_physics_checks.py", "tests/test_plate.py", "tests/test_integrator.py",
    "tests/test_solver.py", "tests/test_dynamics.py", "tests/test_simulation.py", "tests/test_linear.py",
    "tests/test_statespace.py", "tests/test_beating.py", "tests/test_layout.py", "tests/test_constraints.py",
    "tests/test_rigid_kernels.py", "tests/test_system_lagrangian.py", "tests/test_integrator_equations.py",
    "tests/test_integrator_on_system.py", "tests/test_system_state.py", "tests/test_integrator_failures.py",
)
KILLED = ("killed", "timeout", "crashed")
BEGIN, END = "<!-- mutation:begin -->", "<!-- mutation:end -->"


def source_digest(module: str) -> str:
    return hashlib.sha256((ROOT / module).read_bytes()).hexdigest()[:12]


def prepare(modules: list[str], tests: list[str], path: str) -> Path:
    """A fresh copy of the tracked files with mutmut configured for ``modules`` and ``tests`` on
    kernel ``path`` (``reference`` or ``compiled``)."""
    if SCRATCH.exists():
        shutil.rmtree(SCRATCH)
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for name in files:
        target = SCRATCH / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    config = {
        "source_paths": ["cmsr_fmu"], "only_mutate": list(modules), "also_copy": ["models/"],
        "pytest_add_cli_args": ["-n", "0", "-p", "no:cacheprovider", "-m", "not slow"],
        "pytest_add_cli_args_test_selection": list(tests),
    }
    with (SCRATCH / "pyproject.toml").open("a") as f:
        f.write("\n[tool.mutmut]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in config.items()))
    (SCRATCH / "kernel-path").write_text(path)
    return SCRATCH


def scratch_path() -> str:
    """The kernel path (``reference`` or ``compiled``) of the run in :data:`SCRATCH`."""
    marker = SCRATCH / "kernel-path"
    return marker.read_text().strip() if marker.is_file() else "reference"


def environment(path: str = "reference") -> dict[str, str]:
    """The kernels of ``path``, one thread, and a private user cache (compiled code, plate modes)."""
    cache = SCRATCH / "cache"
    env = {**os.environ, "CMSR_FMU_COMPILED": "1" if path == "compiled" else "0",
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "XDG_CACHE_HOME": str(cache), "CMSR_FMU_CACHE": str(cache / "cmsr-fmu")}
    env.pop("MUTANT_UNDER_TEST", None)
    return env


def outcomes(scratch: Path, module: str) -> dict[str, str]:
    """``{mutant: status}`` from mutmut's record of ``module``."""
    from mutmut.stats import status_by_exit_code

    meta = json.loads((scratch / "mutants" / f"{module}.meta").read_text())

    def status(code):  # a test process killed by SIGSEGV or SIGABRT (a compiled kernel's bad access): crashed
        return "crashed" if code in (-11, -6) else status_by_exit_code[code]

    return {name: status(code) for name, code in sorted(meta["exit_code_by_key"].items())}


_SHOW = """import json, sys
from mutmut.__main__ import find_mutant, get_diff_for_mutant
names = json.load(sys.stdin)
print(json.dumps({n: get_diff_for_mutant(n, path=find_mutant(n).path) for n in names}))
"""


def shown(scratch: Path, mutants: list[str]) -> dict[str, str]:
    """The function diff of each mutant as ``mutmut show`` prints it, from one process."""
    out = subprocess.run([sys.executable, "-c", _SHOW], cwd=scratch, env=environment(), check=True,
                         input=json.dumps(mutants), capture_output=True, text=True).stdout
    return json.loads(out)


def changed_lines(function_diff: str) -> str:
    """The removed and added lines of a function diff."""
    return "\n".join(ln for ln in function_diff.splitlines()
                     if ln.startswith(("+", "-")) and not ln.startswith(("+++", "---")))


def run(modules: list[str], children: int, tests: list[str], path: str = "reference") -> None:
    """One mutmut run over ``modules`` with ``tests`` on kernel ``path`` (the test statistics are
    collected once); the outcomes of each module replace that path's previous ones in :data:`RESULTS`."""
    unknown = [m for m in modules if m not in MODULES]
    if unknown:
        raise SystemExit(f"{', '.join(unknown)}: not under mutation testing (one of {', '.join(MODULES)})")
    outside = [t for t in tests if t.split("::")[0] not in PHYSICS_TESTS]  # files, or tests in them
    if outside:
        raise SystemExit(f"{', '.join(outside)}: not among the physics tests (PHYSICS_TESTS)")
    scratch = prepare(modules, tests, path)
    env = environment(path)
    start = time.time()
    print(f"[mutation] {', '.join(modules)}: mutmut run in {scratch} ({path} kernels)", flush=True)
    code = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(children)], cwd=scratch,
                          env=env).returncode
    if code != 0:
        raise SystemExit(f"mutmut run failed (exit {code}); `collect` stores what it checked")
    collect(modules, time.time() - start)


def run_tests() -> list[str]:
    """The test files of the run in :data:`SCRATCH` (as its configuration names them)."""
    config = tomllib.loads((SCRATCH / "pyproject.toml").read_text())
    return list(config["tool"]["mutmut"]["pytest_add_cli_args_test_selection"])


# the merged status of a mutant over the kernel paths: the first of these that a path reports
_PRECEDENCE = (*KILLED, "suspicious", "survived", "no tests", "not checked")


def _paths(entry: dict) -> dict:
    """The per-path runs of a module's entry (an entry from before ``paths`` was one reference run,
    whose run fields move into it)."""
    if "paths" not in entry:
        entry["paths"] = {"reference": {k: entry[k] for k in ("date", "commit", "run_wall_s", "tests", "outcomes")}}
    for k in ("run_wall_s", "tests"):  # per run only
        entry.pop(k, None)
    return entry["paths"]


def _merge(entry: dict) -> None:
    """The entry's ``outcomes`` over its kernel paths."""
    paths = _paths(entry)
    names = sorted({m for run in paths.values() for m in run["outcomes"]})
    entry["outcomes"] = {m: min((run["outcomes"].get(m, "not checked") for run in paths.values()),
                                key=_PRECEDENCE.index) for m in names}


def collect(modules: list[str], wall: float | None = None) -> None:
    """Store the outcomes of ``modules`` from the mutated copy of the last run (also of a run
    stopped early: its unchecked mutants are stored as "not checked"), as its kernel path's
    outcomes; those of the other path are kept while the module's source is unchanged."""
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout.strip()
    path = scratch_path()
    for module in modules:
        status = outcomes(SCRATCH, module)
        entry = results.get(module)
        if entry is None or entry["source_sha256"] != source_digest(module):
            entry = {"source_sha256": source_digest(module), "paths": {}}
        else:
            _paths(entry)
        entry["paths"][path] = {"date": time.strftime("%Y-%m-%d"), "commit": commit, "run_wall_s": wall,
                                "tests": run_tests(), "outcomes": status}
        entry.update(date=time.strftime("%Y-%m-%d"), commit=commit)  # of the latest run
        _merge(entry)
        entry["rechecked"] = {m: t for m, t in entry.get("rechecked", {}).items()  # kills a new run keeps
                              if entry["outcomes"][m] in KILLED}
        listed = shown(SCRATCH, [m for m, s in entry["outcomes"].items()
                                 if s not in KILLED + ("not checked", "no tests")])
        entry["diffs"] = {m: changed_lines(d) for m, d in listed.items()}  # "no tests": listed by function
        results[module] = entry
        print(f"[mutation] {module} ({path} kernels): {dict(Counter(status.values()))}; over both paths: "
              f"{dict(Counter(entry['outcomes'].values()))}", flush=True)
    RESULTS.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")


def _record_kill(results: dict, entry: dict, name: str, outcome: str, tests: list[str], path: str) -> None:
    """A recheck on kernel ``path`` killed mutant ``name``: stored under that path, merged, saved."""
    new_path = {"date": time.strftime("%Y-%m-%d"), "commit": "", "run_wall_s": None, "tests": [], "outcomes": {}}
    _paths(entry).setdefault(path, new_path)["outcomes"][name] = outcome
    _merge(entry)
    entry["diffs"].pop(name, None)
    entry.setdefault("rechecked", {})[name] = list(tests)
    RESULTS.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")  # a stopped recheck keeps it
    print(f"[mutation] {outcome} {name}", flush=True)


def _fresh_entry(module: str) -> tuple[dict, dict]:
    """The stored results and ``module``'s entry, which must be of the module's current source."""
    results = json.loads(RESULTS.read_text())
    entry = results[module]
    if entry["source_sha256"] != source_digest(module):
        raise SystemExit(f"{module} changed since its run: run it again")
    return results, entry


def _pytest(tests: list[str]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-n", "0", "-p", "no:cacheprovider", "-m", "not slow", *tests]


def _time_limit(command: list[str], cwd: Path, env: dict, tests: list[str]) -> float:
    """As mutmut: 10x the unmutated tests' duration, at least 60 s (a mutant that hangs the tests
    is caught); the tests run once before, to compile (or load) the kernels, and must pass."""
    subprocess.run(command, cwd=cwd, env=env, capture_output=True)
    start = time.perf_counter()
    if subprocess.run(command, cwd=cwd, env=env, capture_output=True).returncode != 0:
        raise SystemExit(f"{', '.join(tests)} fail without a mutant: fix them first")
    return max(60.0, 10.0 * (time.perf_counter() - start))


def _outcome(command: list[str], cwd: Path, env: dict, limit: float) -> str | None:
    """``killed`` or ``timeout`` if the tests fail on the mutant ``env`` selects, else None."""
    try:
        code = subprocess.run(command, cwd=cwd, env=env, capture_output=True, timeout=limit).returncode
    except subprocess.TimeoutExpired:
        return "timeout"
    return "killed" if code not in (0, 5) else None


def _selected(name: str, functions: list[str] | None) -> bool:
    """Mutant ``name`` is of one of ``functions`` (names as :func:`_function` gives them without the
    module, e.g. ``CMSRSystem._build_arrays``), or no selection is given."""
    return functions is None or _function(name)[len(name.rpartition(".x")[0]) + 1:] in functions


def recheck(module: str, tests: list[str], unchecked: bool = False, functions: list[str] | None = None,
            path: str | None = None) -> None:
    """Run ``tests`` (test files added or changed since the run) against every mutant of
    ``module`` the run did not kill (with ``unchecked`` also those it did not reach), in the run's
    own mutated copy (``build/mutation``: the copy of that run, with the module's source unchanged
    since).  The tests must pass unmutated; a mutant they fail on, or run past the time limit
    with, is recorded as killed, with the tests that killed it.  ``path``: the kernel path to
    run them on (default: the run's)."""
    results, entry = _fresh_entry(module)
    mutants_dir = SCRATCH / "mutants"
    if not (mutants_dir / f"{module}.meta").is_file():
        raise SystemExit(f"{mutants_dir} does not hold the run of {module}: run it again")
    shutil.copytree(ROOT / "tests", mutants_dir / "tests", dirs_exist_ok=True)
    path = path or scratch_path()
    env, command = environment(path), _pytest(tests)
    limit = _time_limit(command, mutants_dir, env, tests)
    for name, status in list(entry["outcomes"].items()):
        if status in KILLED or (status == "not checked" and not unchecked) or not _selected(name, functions):
            continue
        if (outcome := _outcome(command, mutants_dir, {**env, "MUTANT_UNDER_TEST": name}, limit)) is not None:
            _record_kill(results, entry, name, outcome, tests, path)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _mutated_source(source: str, shown: str) -> str:
    """``source`` with a mutant applied, from the function diff ``mutmut show`` prints.  Its hunk
    line numbers count from the function's first line, so each hunk is placed by its text, compared
    line by line without leading whitespace: a method is shown dedented, except the continuation
    lines of its docstring.  Context lines are kept as in the source; an added line is shifted
    as the removed line before it is (mutmut's hunks remove before they add)."""
    lines = source.splitlines(keepends=True)
    for hunk in shown.split("\n@@")[1:]:
        body = [(line[:1], line[1:]) for line in hunk.split("\n", 1)[1].splitlines()]
        old = [text for tag, text in body if tag in (" ", "-")]
        starts = [i for i in range(len(lines) - len(old) + 1)
                  if all(lines[i + k].strip() == text.strip() for k, text in enumerate(old))]
        if len(starts) != 1:
            raise ValueError("a hunk of the mutant does not match the source exactly once")
        start = starts[0]
        new, k, shift = [], start, ""
        for tag, text in body:
            if tag == " ":
                new.append(lines[k])
            if tag == "-":  # the shift from the diff's indentation to the source's, at the replaced line
                shift = " " * (_indent(lines[k]) - _indent(text))
            if tag == "+":
                new.append(f"{shift}{text}\n" if text else "\n")
            k += tag in (" ", "-")
        lines[start:start + len(old)] = new
    return "".join(lines)


def recheck_by_source(module: str, tests: list[str], functions: list[str] | None = None) -> None:
    """Apply every mutant of ``module`` that the stored run did not kill to a plain copy of the
    source (``build/mutation-source``) and run ``tests`` on it in a fresh process.  This reaches
    what mutmut's trampolines cannot: code that runs at import (module constants built by a
    function), whose value mutmut's parent process computed once, before any mutant was chosen."""
    results, entry = _fresh_entry(module)
    copy = ROOT / "build" / "mutation-source"
    if copy.exists():
        shutil.rmtree(copy)
    for name in subprocess.run(["git", "ls-files"], cwd=ROOT, check=True, capture_output=True,
                               text=True).stdout.split():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, copy / name)
    env = {**environment(scratch_path()), "PYTHONPATH": str(copy), "PYTHONDONTWRITEBYTECODE": "1"}
    where = subprocess.run([sys.executable, "-c", "import cmsr_fmu; print(cmsr_fmu.__file__)"], cwd=copy, env=env,
                           check=True, capture_output=True, text=True).stdout.strip()
    if not Path(where).is_relative_to(copy):
        raise SystemExit(f"the copy's tests would import {where}, not the mutated copy")
    command = _pytest(tests)
    limit = _time_limit(command, copy, env, tests)
    target, original = copy / module, (copy / module).read_text()
    survivors = shown(SCRATCH, [m for m, s in entry["outcomes"].items()
                                if s not in KILLED + ("not checked",) and _selected(m, functions)])
    for name, function_diff in survivors.items():
        target.write_text(_mutated_source(original, function_diff))
        try:
            outcome = _outcome(command, copy, env, limit)
        finally:
            target.write_text(original)
        if outcome is not None:
            _record_kill(results, entry, name, outcome, [*tests, "(applied to the source)"], scratch_path())


def reasons() -> dict[str, str]:
    return tomllib.loads(SURVIVORS.read_text()) if SURVIVORS.is_file() else {}


def render(results: dict, why: dict[str, str]) -> str:
    rows, details = [], []
    total = Counter()
    for module in MODULES:
        if module not in results:
            rows.append(f"| `{module}` | not run yet | | | | | | |")
            continue
        r = results[module]
        status = r["outcomes"]
        counts = Counter(status.values())
        killed = sum(counts[s] for s in KILLED)
        equivalent = sum(1 for m, s in status.items()  # among the checked mutants that were not killed
                         if s not in KILLED + ("not checked",) and why.get(m, "").startswith("equivalent:"))
        checked = len(status) - counts["not checked"]
        scored = checked - equivalent
        score = f"{100.0 * killed / scored:.1f} %" if scored else "n/a"
        fresh = "yes" if r["source_sha256"] == source_digest(module) else "**no: re-run**"
        done = f"{checked}" if checked == len(status) else f"{checked} of {len(status)} (run stopped early)"
        how = [f"{counts[k]} {what}" for k, what in (("timeout", "by the time limit"), ("crashed", "crashed the tests"))
               if counts[k]]
        killed_text = f"{killed} ({', '.join(how)})" if how else f"{killed}"
        rows.append(f"| `{module}` | {done} | {killed_text} | {counts['survived']} | {counts['no tests']} "
                    f"| {equivalent} | {score} | {r['date']}, {r['commit']}; current source: {fresh} "
                    f"| {_test_files(r)} |")
        total.update(mutants=checked, killed=killed, equivalent=equivalent)
        untested = Counter(_function(m) for m, s in status.items() if s == "no tests")
        details += [f"- `{f}` ({n} mutants, no tests): no test of the run's selection calls it\n"
                    for f, n in sorted(untested.items())]
        unexplained = Counter(_function(m) for m, s in status.items() if s == "survived" and m not in why)
        details += [f"- `{f}` ({n} surviving mutants): **no reason recorded yet** (their diffs are in "
                    "benchmarks/results/mutation.json)\n" for f, n in sorted(unexplained.items())]
        for m, s in status.items():
            if s in KILLED or s in ("not checked", "no tests") or (s == "survived" and m not in why):
                continue
            reason = why[m] if m in why else "**no reason recorded yet**"
            details.append(f"- `{m}` ({s}): {reason}\n\n  ```diff\n" + "\n".join(
                f"  {ln}" for ln in r["diffs"].get(m, "").splitlines()) + "\n  ```\n")
    scored = total["mutants"] - total["equivalent"]
    overall = f"{100.0 * total['killed'] / scored:.1f} %" if scored else "n/a"
    lines = ["| module | mutants checked | killed | survived | no tests | equivalent | score | measured | tests |",
             "|---|---|---|---|---|---|---|---|---|", *rows,
             f"| all measured | {total['mutants']} | {total['killed']} | | | {total['equivalent']} | {overall} | | |",
             "", "Mutants not killed, with the reason each survives:", "", *(details or ["- none"])]
    return "\n".join(lines) + "\n"


def _function(mutant: str) -> str:
    """The mutated function of a mutant's name (``module.x_name__mutmut_N`` -> ``module.name``)."""
    head, _, tail = mutant.rpartition(".x")
    name = tail.rsplit("__mutmut_", 1)[0]
    name = name[1:] if name.startswith("_") else name  # "x_" + function; "xǁClassǁ" + method
    return f"{head}.{name.replace('ǁ', '.').strip('.')}"


def _test_files(entry: dict) -> str:
    """The runs' test files per kernel path, and those a recheck added."""
    def listed(names):
        return "all physics tests" if set(names) >= set(PHYSICS_TESTS) else ", ".join(
            f"`{t.rsplit('/', 1)[-1].replace('.py', '')}`" for t in names)  # a file, or file::test

    runs = _paths(entry)
    text = "; ".join(f"{path}: {listed(run['tests'])}" for path, run in sorted(runs.items()))
    added = sorted({t for tests in entry.get("rechecked", {}).values() for t in tests if t.endswith(".py")}
                   - {t for run in runs.values() for t in run["tests"]})
    return text + (f"; rechecked with {listed(added)}" if added else "")


def report() -> None:
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    PAGE.write_text(pages.replace_block(PAGE.read_text(), BEGIN, END, render(results, reasons())))
    print(f"wrote {PAGE.relative_to(ROOT)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="mutate MODULE(s) and store the outcomes")
    p.add_argument("modules", nargs="+", metavar="MODULE")
    p.add_argument("--children", type=int, default=os.cpu_count() or 2, help="parallel mutants (default: cores)")
    p.add_argument("--tests", nargs="+", default=list(PHYSICS_TESTS), metavar="TEST_FILE",
                   help="a subset of the physics tests (default: all of them)")
    p.add_argument("--compiled", action="store_true",
                   help="run the tests with the compiled kernels on (for the compiled path's code)")
    p = sub.add_parser("collect", help="store the outcomes of the last (or a stopped) run")
    p.add_argument("modules", nargs="+", metavar="MODULE")
    p = sub.add_parser("recheck", help="run new tests against the mutants a stored run did not kill")
    p.add_argument("module", metavar="MODULE")
    p.add_argument("--tests", nargs="+", required=True, metavar="TEST_FILE")
    p.add_argument("--unchecked", action="store_true",
                   help="also run them against the mutants a stopped run did not reach")
    p.add_argument("--compiled", action="store_true", help="run them with the compiled kernels on")
    p.add_argument("--functions", nargs="+", metavar="FUNCTION",
                   help="only the mutants of these functions (e.g. CMSRSystem._build_arrays)")
    p.add_argument("--by-source", action="store_true",
                   help="apply each mutant to a plain copy of the source and test it in a fresh process "
                        "(reaches code that runs at import)")
    sub.add_parser("report", help="render docs/testing.md from the stored outcomes")
    args = ap.parse_args(argv)
    if args.command == "run":
        run(args.modules, args.children, args.tests, "compiled" if args.compiled else "reference")
    elif args.command == "collect":
        collect(args.modules)
    elif args.command == "recheck":
        if args.by_source:
            recheck_by_source(args.module, args.tests, args.functions)
        else:
            recheck(args.module, args.tests, args.unchecked, args.functions, "compiled" if args.compiled else None)
    report()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
