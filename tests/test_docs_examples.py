"""Every example of README.md and docs/ runs as written, and prints what the page shows (issue 36).

The pages' blocks are collected and classified by ``tests/doc_examples.py`` (its docstring says how
a page marks a block); each page's examples run in order in a fresh folder.  Pages with slow
examples run again, in full, in the slow pass (``python -m pytest -m slow``).
``python -m tests.doc_examples`` prints the counts and the reasons of the blocks not run.
"""

from __future__ import annotations

import shlex

import pytest

from cmsr_fmu.cli import build_parser

from . import doc_examples as dx

PAGES = {str(p.relative_to(dx.ROOT)): p for p in dx.PAGES}
RUNNABLE = ("command", "python", "file")


def _runs(page, slow: bool) -> bool:
    return any(b.kind in RUNNABLE and b.slow == slow for b in dx.blocks(page))


@pytest.fixture(scope="module")
def kernels():
    """The kernels compiled into the user cache before any example runs: a page shows what a
    command prints on a machine that ran cmsr-fmu before, not the first run's compile notice."""
    from cmsr_fmu import compiled

    compiled.load()


@pytest.mark.parametrize("name", [n for n, p in PAGES.items() if _runs(p, False)])
def test_examples_of_the_page_run_as_written(name, tmp_path, kernels):
    assert dx.run_page(PAGES[name], tmp_path, slow=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, p in PAGES.items() if _runs(p, True)])
def test_slow_examples_of_the_page_run_as_written(name, tmp_path, kernels):
    assert dx.run_page(PAGES[name], tmp_path, slow=True)


def test_every_block_of_every_page_is_run_or_marked_with_a_reason():
    kinds = dx.inventory()  # raises, naming the page and line, for a block that is neither
    assert kinds.get("command") and kinds.get("python") and kinds.get("output")
    for b in kinds.get("not run", []):
        assert len(b.reason) > 10, f"{b.where}: say why the example is not run"


def _options(parser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings if o.startswith("--")} - {"--help"}


def _subparsers() -> dict:
    parser = build_parser()
    return next(a for a in parser._actions if a.choices and "simulate" in a.choices).choices


@pytest.mark.parametrize("name", [n for n, p in PAGES.items() if any(b.kind == "synopsis" for b in dx.blocks(p))])
def test_synopses_name_the_options_the_command_has(name):
    sub = _subparsers()
    for b in (b for b in dx.blocks(PAGES[name]) if b.kind == "synopsis"):
        named: dict[str, set[str]] = {}  # per command: a page may give several usage lines
        for line in (line for line in b.text.replace("\n ", " ").splitlines() if line.startswith("cmsr ")):
            command = line.split()[1]
            assert command in sub, f"{b.where}: no subcommand {command!r}"
            words = (w.strip("[(") for w in shlex.split(line.partition("#")[0], posix=False))
            named.setdefault(command, set()).update(w.strip("[]|().,").partition("=")[0] for w in words
                                                    if w.startswith("--"))
        for command, options in named.items():
            unknown = options - _options(sub[command])
            assert not unknown, f"{b.where}: `cmsr {command}` has no option {', '.join(sorted(unknown))}"
            if name == f"docs/cli/{command}.md":  # the command's own page names every option
                missing = _options(sub[command]) - options - {"--out"}
                assert not missing, f"{b.where}: the synopsis lacks {', '.join(sorted(missing))}"


def test_output_matching_takes_ellipses_for_lines_and_text():
    assert dx.matches("a\n...\nd 1.0 s\n", "a\nb\nc\nd 1.0 s\n")
    assert dx.matches("wrote ... (11 rows)", "wrote c.csv (11 rows)\n")
    assert not dx.matches("wrote c.csv", "wrote d.csv\n")
    assert not dx.matches("a\nb", "a\nb\nc\n")  # a line the page does not show


def _help_examples(parser) -> list[str]:
    """The `cmsr ...` lines of a subcommand's epilog, continuation lines joined."""
    lines, out = (parser.epilog or "").splitlines(), []
    for i, line in enumerate(lines):
        if line.strip().startswith("cmsr ") and not (i and lines[i - 1].rstrip().endswith("\\")):
            text, k = line.strip(), i
            while text.endswith("\\"):
                k += 1
                text = text[:-1] + " " + lines[k].strip()
            out.append(text)
    return out


def test_the_examples_of_every_help_parse():
    """`cmsr X --help`'s examples name options that exist, with values the parser takes."""
    parser = build_parser()
    seen = 0
    for name, sub in _subparsers().items():
        for example in _help_examples(sub):
            argv = shlex.split(example.partition(" #")[0])[1:]
            assert argv[0] == name, f"cmsr {name} --help shows an example of another command: {example}"
            try:
                parser.parse_args(argv)
            except SystemExit:
                pytest.fail(f"cmsr {name} --help: the example does not parse: {example}")
            seen += 1
    assert seen >= len(_subparsers())
