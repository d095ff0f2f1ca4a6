"""Generated blocks of the documentation pages.

A block is the text between a begin and an end marker line, rendered from stored results by
``benchmarks/report.py``, ``benchmarks/convergence.py``, ``tools/mutation.py`` and the bad-input
matrix (``tests/test_reliability_matrix.py``); ``tests/test_docs_generated.py`` checks that each
block is the rendering of its results.
"""

from __future__ import annotations


def block(text: str, begin: str, end: str) -> str:
    """The body of the block between the ``begin`` and ``end`` markers in ``text``."""
    return text[text.index(begin) + len(begin) + 1:text.index(end)]


def replace_block(text: str, begin: str, end: str, body: str) -> str:
    """``text`` with the block between ``begin`` and ``end`` replaced by ``body`` (markers kept;
    ``body`` ends with its own newline)."""
    i, j = text.index(begin) + len(begin), text.index(end)
    return text[:i] + "\n" + body + text[j:]
