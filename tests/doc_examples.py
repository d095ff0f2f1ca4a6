"""The examples of the documentation pages, collected from the pages themselves (issue 36).

Every fenced block of README.md and docs/**/*.md is one of:

- a **command** block (`console`: `$ ` prompts, each followed by its printed output; `bash`/`sh`:
  commands only, with their output in the untyped block right after, if shown): run by bash in a
  fresh folder holding copies of `models/`, `examples/`, `docs/figures/` and `build_fmu.py`;
- a **Python** block: run as a script there, its output in the untyped block right after;
- a **file** block (```` ```csv file=profile.csv ````): written into the folder for the blocks after it;
- an **output** block: an untyped block right after a command or Python block, compared with what
  that block printed (stdout and stderr as a terminal shows them); `...` on a line of its own
  stands for any lines, within a line for any text;
- a **synopsis** (an untyped block whose lines start with `cmsr `): every option it names must be
  an option of that subcommand, and on the subcommand's own page every option must be named;
- or marked on the line before it, as the page's reader sees in the source:
  `<!-- example: not run: REASON -->`, `<!-- example: slow -->` (run by the slow pass; the blocks
  of a page run in order, so a block that needs a slow one's files is slow too), or
  `<!-- example: listing -->` for a block that shows text rather than an example (a file format).

A command must exit 0 unless the next command is `echo $?`, whose output then says the code.
A block that fits none of these fails the collection: a new example is tested the day it is written.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# what an example finds in its folder: the repository's inputs, copied (examples write into them)
COPIED = ("models", "examples", "docs/figures", "build_fmu.py")
COMMAND_LANGS = {"console", "bash", "sh"}
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
MARK = re.compile(r"<!--\s*example:\s*(.*?)\s*-->\s*$")
MARKS = ("not run", "slow", "listing")


@dataclass
class Block:
    page: Path
    line: int            # 1-based line of the opening fence
    lang: str
    info: str            # the info string after the language (``file=NAME``)
    text: str
    mark: str = ""       # the example marker on the line before, "" if none
    kind: str = ""       # command, python, file, output, synopsis, not run, listing
    gap: str = ""        # the page's text between the previous block and this one
    output: Block | None = None  # the output block of a command or Python block
    slow: bool = False

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def reason(self) -> str:
        return self.mark.partition(":")[2].strip()


def blocks(page: Path) -> list[Block]:
    """The page's fenced blocks, classified; raises ValueError for one that fits no kind."""
    text = page.read_text()
    found: list[Block] = []
    end = 0
    for m in FENCE.finditer(text):
        lang, _, info = m.group(1).strip().partition(" ")
        mark = MARK.search(text[:m.start()].rstrip("\n").rpartition("\n")[2])
        found.append(Block(page, text.count("\n", 0, m.start()) + 1, lang, info.strip(), m.group(2),
                           mark.group(1) if mark else "", gap=text[end:m.start()]))
        end = m.end()
    for k, b in enumerate(found):
        prev = found[k - 1] if k else None
        if b.mark and not b.mark.startswith(MARKS):
            raise ValueError(f"{b.where}: unknown example marker {b.mark!r} (known: {', '.join(MARKS)})")
        if b.mark.startswith("not run"):
            if not b.reason:
                raise ValueError(f"{b.where}: 'not run' needs a reason: <!-- example: not run: WHY -->")
            b.kind = "not run"
        elif b.mark == "listing":
            b.kind = "listing"
        elif b.info.startswith("file="):
            b.kind = "file"
        elif b.lang in COMMAND_LANGS:
            b.kind = "command"
        elif b.lang == "python":
            b.kind = "python"
        elif not b.lang and prev is not None and prev.kind in ("command", "python") and not b.gap.strip():
            b.kind, prev.output = "output", b
        elif not b.lang and all(line.startswith(("cmsr ", " ")) for line in b.text.splitlines() if line):
            b.kind = "synopsis"
        else:
            raise ValueError(f"{b.where}: a ```{b.lang} block that is neither run nor marked: run it (a command, "
                             "Python or output block) or mark it <!-- example: not run: WHY --> or "
                             "<!-- example: listing -->")
        b.slow = b.mark == "slow"
    return found


# ----- commands ----------------------------------------------------------------------------------------
@dataclass
class Command:
    text: str                                  # one command, continuation lines joined
    expected: list[str] | None = None          # console: its printed lines (None: not shown)


def commands(block: Block) -> list[Command]:
    """The block's commands; a console block's prompts carry their outputs."""
    lines = block.text.splitlines()
    console = block.lang == "console"
    cmds: list[Command] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if console and not line.startswith("$ "):
            if not cmds:
                raise ValueError(f"{block.where}: console output before the first `$ ` prompt")
            cmds[-1].expected = (cmds[-1].expected or []) + [line]
            i += 1
            continue
        text = line[2:] if console else line
        while text.endswith("\\") and i + 1 < len(lines):
            i += 1
            text = text[:-1] + " " + lines[i].strip()
        i += 1
        if text.strip() and not text.lstrip().startswith("#"):
            cmds.append(Command(text))
    return cmds


def matches(expected: str, actual: str) -> bool:
    """``expected`` with ``...`` for any lines (alone on a line) or any text (within one)."""
    parts = []
    for line in expected.rstrip("\n").splitlines():
        if line.strip() == "...":
            parts.append(r"(?:.*\n)*?")
        else:
            parts.append(".*?".join(re.escape(p) for p in line.rstrip().split("...")) + r"[ \t]*\n")
    return re.fullmatch("".join(parts), _normal(actual), re.S) is not None


def _normal(text: str) -> str:
    return "".join(line.rstrip() + "\n" for line in text.rstrip("\n").splitlines())


# ----- running a page ----------------------------------------------------------------------------------
@dataclass
class Workspace:
    """A fresh folder with the repository's inputs, in which one page's examples run in order."""
    folder: Path
    env: dict = field(default_factory=dict)

    @classmethod
    def make(cls, folder: Path) -> Workspace:
        for name in COPIED:
            src, dst = ROOT / name, folder / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            (shutil.copytree if src.is_dir() else shutil.copy2)(src, dst)
        env = dict(os.environ)
        env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # cmsr, fmpy
        env["MPLBACKEND"] = "Agg"
        env.pop("COLUMNS", None)
        return cls(folder, env)

    def run(self, argv: list[str], timeout: float) -> tuple[int, str]:
        """Exit code and output (stdout and stderr merged); whatever the example started in the
        background is stopped with it (its own process group)."""
        p = subprocess.Popen(argv, cwd=self.folder, env=self.env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            out, _ = p.communicate(timeout=timeout)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        return p.returncode, out

    def run_commands(self, block: Block, timeout: float) -> None:
        """Each command in one bash session; a nonzero exit fails unless `echo $?` follows."""
        cmds = commands(block)
        sep = "@@cmsr-doc-example@@"
        script = "__rc=0\n" + "".join(
            f"( exit $__rc ); {c.text}\n__rc=$?; printf '\\n{sep} %d\\n' $__rc\n" for c in cmds)
        out = self.run(["bash", "-c", script], timeout)[1]
        pieces = re.split(rf"\n?{sep} (\d+)\n", out)
        if len(pieces) != 2 * len(cmds) + 1:
            raise AssertionError(f"{block.where}: the commands did not all run:\n{out[-3000:]}")
        printed = pieces[0:-1:2]
        codes = [int(c) for c in pieces[1::2]]
        for k, (c, text, code) in enumerate(zip(cmds, printed, codes, strict=True)):
            checked = k + 1 < len(cmds) and cmds[k + 1].text.strip() == "echo $?"
            if code and not checked:
                raise AssertionError(f"{block.where}: `{c.text}` exited {code}:\n{text[-3000:]}")
            if c.expected is not None and not matches("\n".join(c.expected), text):
                raise AssertionError(f"{block.where}: `{c.text}` printed\n{text}\nwhere the page shows\n"
                                     + "\n".join(c.expected))
        if block.output is not None and not matches(block.output.text, "".join(printed)):
            raise AssertionError(f"{block.where}: the commands printed\n{''.join(printed)}\nwhere the page "
                                 f"({block.output.where}) shows\n{block.output.text}")

    def run_python(self, block: Block, timeout: float) -> None:
        script = self.folder / f"example_{block.line}.py"
        script.write_text(block.text)
        code, out = self.run([sys.executable, script.name], timeout)
        if code:
            raise AssertionError(f"{block.where}: the Python example exited {code}:\n{out[-3000:]}")
        if block.output is not None and not matches(block.output.text, out):
            raise AssertionError(f"{block.where}: the Python example printed\n{out}\nwhere the page "
                                 f"({block.output.where}) shows\n{block.output.text}")

    def write_file(self, block: Block) -> None:
        path = self.folder / block.info.removeprefix("file=")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(block.text)


def run_page(page: Path, folder: Path, *, slow: bool, timeout: float = 300.0) -> list[tuple[Block, float]]:
    """Run the page's examples in order (the slow ones too if ``slow``); each block run with its
    wall time in s."""
    ws = Workspace.make(folder)
    ran = []
    for b in blocks(page):
        if b.slow and not slow or b.kind not in ("file", "command", "python"):
            continue
        start = time.perf_counter()
        if b.kind == "file":
            ws.write_file(b)
        elif b.kind == "command":
            ws.run_commands(b, timeout)
        else:
            ws.run_python(b, timeout)
        ran.append((b, time.perf_counter() - start))
    return ran


def inventory() -> dict[str, list[Block]]:
    """Every block of every page by kind (the counts the issue note quotes)."""
    kinds: dict[str, list[Block]] = {}
    for page in PAGES:
        for b in blocks(page):
            kinds.setdefault(("slow " if b.slow else "") + b.kind, []).append(b)
    return kinds


def measure(out: Path) -> dict:
    """Run every page's examples, slow ones included, each page in a fresh folder; the counts, the
    reasons of the blocks not run and each block's wall time, written to ``out`` (JSON) for
    docs/testing.md (``python benchmarks/report.py --skip-run`` renders it)."""
    import json
    import tempfile

    from cmsr_fmu import compiled, config
    from cmsr_fmu.fmu import build
    from cmsr_fmu.host import machine

    compiled.load()  # warm: the package's kernels and the FMUs' (FMI 2.0, 3.0), as on a machine that ran them
    for fmi_version in build.FMI_VERSIONS:
        build.precompile(build.cached_fmu(config.default_model().read_text(), fmi_version), fmi_version)
    runs = []
    for page in PAGES:
        with tempfile.TemporaryDirectory(prefix="cmsr-doc-examples-") as tmp:
            runs += [{"where": b.where, "kind": b.kind, "slow": b.slow, "first_line": b.text.splitlines()[0],
                      "wall_s": s} for b, s in run_page(page, Path(tmp), slow=True) if b.kind != "file"]
    kinds = inventory()
    data = {"date": time.strftime("%Y-%m-%d"), "host": machine(), "runs": runs,
            "counts": {k: len(v) for k, v in sorted(kinds.items())},
            "printed_outputs": len(kinds.get("output", [])) + sum(  # output blocks and console outputs
                c.expected is not None for k in ("command", "slow command") for b in kinds.get(k, [])
                for c in commands(b)),
            "not_run": [{"where": b.where, "reason": b.reason} for b in kinds.get("not run", [])]}
    out.write_text(json.dumps(data, indent=1) + "\n")
    return data


if __name__ == "__main__":  # python -m tests.doc_examples [--measure]: the counts (and the wall times)
    if "--measure" in sys.argv:
        data = measure(ROOT / "benchmarks" / "results" / "doc_examples.json")
        for r in data["runs"]:
            print(f"{r['wall_s']:7.1f} s  {r['where']}  {r['first_line'][:70]}")
    for kind, bs in sorted(inventory().items()):
        print(f"{kind}: {len(bs)}")
        if kind == "not run":
            for b in bs:
                print(f"  {b.where}: {b.reason}")
