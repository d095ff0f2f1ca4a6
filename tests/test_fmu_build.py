"""Building CMSR.fmu: builds that cannot be poisoned by what the process loaded before, and the
user-cache of built FMUs (keyed by build id, verified before use, private to the user)."""

from __future__ import annotations

import importlib.util
import io
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cmsr_fmu import cache, config, snapshots
from cmsr_fmu.fmu import build

from .test_fmu_support import CANTILEVER, built_fmu

REPO = Path(__file__).resolve().parent.parent

# A fresh process that first loads an FMU (which puts the FMU's resources/, with its bundled
# pythonfmu copy, on sys.path), checks that `import pythonfmu` is then that copy, builds, and runs
# the new FMU.  Before the fix the second FMU had no binaries/ ("cannot be simulated on the
# current platform").
_LOAD_THEN_BUILD = """
import sys
from pathlib import Path
import fmpy
from cmsr_fmu.fmu.build import build_fmu, check_fmu, build_id

model, first, second = map(Path, sys.argv[1:4])
fmpy.simulate_fmu(str(first), stop_time=0.01, step_size=0.005)
import pythonfmu
assert "resources" in pythonfmu.__file__, "the poisoning condition was not reproduced: " + pythonfmu.__file__
out = build_fmu(model, second)
assert check_fmu(out, build_id(model)) is None, check_fmu(out, build_id(model))
res = fmpy.simulate_fmu(str(out), stop_time=0.01, step_size=0.005)
print("ok", res["time"][-1])
"""


def test_build_after_loading_an_fmu_in_the_same_process(tmp_path):
    first = built_fmu(CANTILEVER)
    proc = subprocess.run([sys.executable, "-c", _LOAD_THEN_BUILD, str(CANTILEVER), str(first),
                           str(tmp_path / "second" / "CMSR.fmu")], capture_output=True, text=True, cwd=REPO,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[:2] == ["ok", "0.01"]


def _copy_without(src: Path, dest: Path, prefix: str) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith(prefix):
                zout.writestr(item, zin.read(item.filename))


def test_check_fmu_names_what_is_wrong(tmp_path):
    good = built_fmu(CANTILEVER)
    ident = build.build_id(CANTILEVER)
    assert build.check_fmu(good, ident, CANTILEVER.read_bytes()) is None
    no_binaries = tmp_path / "nobin.fmu"
    _copy_without(good, no_binaries, "binaries/")
    assert "binaries/linux64/CMSR.so is missing" in build.check_fmu(no_binaries, ident)
    assert "it is not build 0123456789" in build.check_fmu(good, "0123456789")
    assert "another model file" in build.check_fmu(good, ident, b"name = 'other'\n")
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(good.read_bytes()[:5000])
    assert "not a readable FMU" in build.check_fmu(truncated, ident)


def test_build_id_follows_code_model_and_pythonfmu(monkeypatch):
    text = CANTILEVER.read_bytes()
    ident = build.build_id_of(text)
    assert build.build_id_of(text + b"\n# changed\n") != ident
    monkeypatch.setattr(build, "_pythonfmu_version", lambda: "0.0.0")
    assert build.build_id_of(text) != ident


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV_VAR, str(root))
    return root


def test_cached_fmu_is_built_once_and_verified_before_use(private_cache, monkeypatch):
    text = CANTILEVER.read_text()
    first = build.cached_fmu(text)
    assert first.parent == private_cache / "fmu"
    assert first.name == f"CMSR-{build.build_id_of(text.encode())}-{cache.file_digest(first)}.fmu"
    assert os.stat(private_cache).st_mode & 0o777 == 0o700
    assert os.stat(first.parent).st_mode & 0o777 == 0o700
    assert not list(first.parent.glob(".incoming-*"))  # the private build folder is gone

    calls = []
    real_build = build.build_fmu
    monkeypatch.setattr(build, "build_fmu", lambda *a: calls.append(a) or real_build(*a))
    assert build.cached_fmu(text) == first and calls == []  # a good entry is used as it is

    # a damaged entry (same name, other bytes: its digest no longer matches) is rebuilt
    _copy_without(first, first.with_suffix(".tmp"), "binaries/")
    os.replace(first.with_suffix(".tmp"), first)
    again = build.cached_fmu(text)
    assert len(calls) == 1 and build.check_fmu(again, build.build_id_of(text.encode())) is None
    assert [p.name for p in again.parent.glob("*.fmu")] == [again.name]


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_cache_refuses_a_folder_others_can_write(private_cache):
    private_cache.mkdir(mode=0o700)
    private_cache.chmod(0o777)
    with pytest.raises(cache.CacheError, match="writable by other users"):
        cache.cache_dir("fmu")


def test_the_package_is_complete_and_carries_only_what_it_runs():
    fmu = built_fmu(CANTILEVER)
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        bundled = {n.split("/", 2)[2] for n in names if n.startswith("resources/cmsr_fmu_") and "__pycache__/" not in n}
        sources = {n: z.read(n) for n in names if n.startswith("resources/") and n.endswith(".py")}
        pycs = {n: z.read(n) for n in names if "/__pycache__/" in n}
        page = z.read("documentation/index.html").decode()
        licences = {n: z.read(n).decode() for n in names if n.startswith("documentation/licenses/")}
    # the slave's import closure, nothing of the command line, pictures, studies or the build
    assert {"fmu/slave.py", "simulation.py", "system.py", "integrator.py", "plate.py"} <= bundled
    assert not {n for n in bundled if n.startswith(("cli/", "studies/")) or n in (
        "plots.py", "snapshots.py", "fmu/build.py", "fmu/documentation.py", "__main__.py")}
    assert bundled == {str(p.relative_to(build.PACKAGE_DIR)) for p in build.runtime_sources()}
    # every Python file (ours and pythonfmu's) with its bytecode for this Python: a checked-hash pyc
    # (PEP 552: flags 0b11, then the source's hash) that stays valid after any extraction
    tag = sys.implementation.cache_tag
    for name, source in sources.items():
        folder, _, file = name.rpartition("/")
        pyc = pycs.pop(f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc")
        assert pyc[:4] == importlib.util.MAGIC_NUMBER and int.from_bytes(pyc[4:8], "little") == 0b11
        assert pyc[8:16] == importlib.util.source_hash(source), name
    assert not pycs  # no bytecode without its source
    # documentation: every variable of this model, and the licences
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    assert page.startswith("<!DOCTYPE html>") and page.count("<tr>") == len(md.modelVariables) + 3
    assert all(f"<code>{v.name}</code>" in page for v in md.modelVariables)
    assert set(licences) == {"documentation/licenses/cmsr-fmu.txt", "documentation/licenses/pythonfmu.txt"}
    assert all(text.startswith("MIT License") or "MIT" in text[:200] for text in licences.values())
    assert (REPO / "LICENSE").read_text() == licences["documentation/licenses/cmsr-fmu.txt"]


def test_the_icon_is_a_png_of_the_model(tmp_path):
    """``model.png`` is a valid PNG of the bundled model: pixel for pixel the robot that
    :func:`snapshots.plot_model_icon` draws of that model file, on a transparent background."""
    with zipfile.ZipFile(built_fmu(CANTILEVER)) as z:
        icon = z.read("model.png")
    assert icon[:8] == b"\x89PNG\r\n\x1a\n"
    Image.open(io.BytesIO(icon)).verify()  # chunks and checksums
    with Image.open(io.BytesIO(icon)) as image:
        assert (image.format, image.size, image.mode) == ("PNG", (256, 256), "RGBA")
        pixels = np.asarray(image)
    snapshots.plot_model_icon(config.load(CANTILEVER), tmp_path / "drawn.png")
    with Image.open(tmp_path / "drawn.png") as drawn:
        assert np.array_equal(pixels, np.asarray(drawn))
    opaque = pixels[..., 3] > 0
    assert opaque[0, 0] == 0 and 0.01 < opaque.mean() < 0.9  # a drawing, not an empty or a filled canvas


def test_no_build_goes_without_the_icon(tmp_path, monkeypatch):
    """A build that cannot draw the icon fails, naming why (no FMU is written); an FMU without
    it fails :func:`build.check_fmu`, which every build and every cache entry passes."""
    no_icon = tmp_path / "noicon.fmu"
    _copy_without(built_fmu(CANTILEVER), no_icon, "model.png")
    assert "model.png is missing" in build.check_fmu(no_icon, build.build_id(CANTILEVER))
    fake = tmp_path / "site" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("no matplotlib in this test")\n')
    monkeypatch.setenv("PYTHONPATH", str(fake.parent))  # the build's fresh process imports this one
    with pytest.raises(build.FmuBuildError, match="no matplotlib in this test"):
        build.build_fmu(CANTILEVER, tmp_path / "CMSR.fmu")
    assert not (tmp_path / "CMSR.fmu").exists()


def test_runtime_sources_follow_the_imports(tmp_path, monkeypatch):
    """The closure is read from import statements: relative, absolute, inside functions."""
    pkg = tmp_path / "cmsr_fmu"
    for rel, text in {"__init__.py": "", "fmu/__init__.py": "", "fmu/slave.py": "from .. import a\n",
                      "a.py": "def f():\n    from cmsr_fmu.sub import b\n", "sub/__init__.py": "",
                      "sub/b.py": "import cmsr_fmu.c\n", "c.py": "", "unused.py": "import cmsr_fmu.a\n"}.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    monkeypatch.setattr(build, "PACKAGE_DIR", pkg)
    found = {str(p.relative_to(pkg)) for p in build.runtime_sources()}
    assert found == {"__init__.py", "fmu/__init__.py", "fmu/slave.py", "a.py", "sub/__init__.py", "sub/b.py", "c.py"}


@pytest.mark.slow
def test_build_fmu_leaves_the_kernels_compiled_for_the_first_run(tmp_path):
    """`python build_fmu.py` compiles the FMU's kernels into the user cache, saying so before it
    starts; the FMU's first `fmpy simulate` then compiles nothing and says nothing (issue 37.6)."""
    env = {**os.environ, "CMSR_FMU_CACHE": str(tmp_path / "cache")}  # a machine that never ran cmsr-fmu
    env.pop("CMSR_FMU_COMPILED", None)
    root = Path(build.__file__).resolve().parents[2]
    fmu = tmp_path / "CMSR.fmu"
    made = subprocess.run([sys.executable, str(root / "build_fmu.py"), "--config", str(CANTILEVER), "--output",
                           str(fmu)], env=env, capture_output=True, text=True, timeout=900)
    assert made.returncode == 0, made.stderr
    assert made.stderr.count("cmsr-fmu: compiling its kernels, the first run") == 1
    assert "compiled the cmsr-fmu kernels in" in made.stderr
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    run = subprocess.run([str(fmpy_cli), "simulate", str(fmu), "--stop-time", "0.2", "--output-file",
                          str(tmp_path / "out.csv")], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "compiling" not in run.stderr + run.stdout
