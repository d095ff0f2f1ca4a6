"""Sparse LU factorization with a kept pivot order, in compiled code (issue 12).

SuperLU (scipy's ``splu``) chooses a column order (COLAMD) and row pivots (partial pivoting) and
factorizes ``Pr A Pc = L U``; on the 350-500 unknowns of our Newton matrices most of its time is
the ordering and the symbolic analysis, not the arithmetic.  The Newton matrix keeps its sparsity
pattern for the whole run and its values change slowly, so, as KLU's refactorization does, the
pivot order of one SuperLU factorization is kept and later matrices are factorized with it:

- :func:`symbolic`: the patterns of ``L`` and ``U`` of ``B = Pr A Pc`` for that order, without
  pivoting (column ``j`` of ``L + U`` is the set reachable from the pattern of ``B(:, j)`` in the
  graph of the columns of ``L`` before it: Gilbert & Peierls, SIAM J. Sci. Stat. Comput. 9, 1988);
- :func:`numeric`: the left-looking factorization of ``B`` over those patterns.  It accepts a pivot
  only under the threshold test of threshold partial pivoting, ``|u_jj| >= τ max_i |l_ij u_jj|``
  (Duff, Erisman & Reid, *Direct Methods for Sparse Matrices*, §5.4; SuperLU's own
  ``diag_pivot_thresh``), so every multiplier is at most ``1/τ``; otherwise it reports the column
  and the caller asks SuperLU for a new order.

The factors are stored as scipy's ``splu`` gives them (CSC, sorted rows; the unit diagonal first in
each ``L`` column, the pivot last in each ``U`` column), so ``iteration.lu_solve`` solves with both.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit
def _grown(values, size):
    """``values`` in an array of at least ``size`` entries (doubling)."""
    if size <= values.size:
        return values
    out = np.empty(max(size, 2 * values.size), dtype=values.dtype)
    for i in range(values.size):  # a loop: a slice assignment takes seconds to compile
        out[i] = values[i]
    return out


@njit(cache=True)
def symbolic(b_indptr, b_indices, n):
    """Patterns of the factors of the ``n x n`` CSC pattern ``(b_indptr, b_indices)`` with the
    pivots on the diagonal: ``(l_indptr, l_indices, u_indptr, u_indices)`` (int32, sorted; the
    diagonal first in ``L``, last in ``U``, always present)."""
    l_indptr = np.zeros(n + 1, dtype=np.int32)
    u_indptr = np.zeros(n + 1, dtype=np.int32)
    l_indices = np.empty(4 * b_indices.size + n, dtype=np.int32)
    u_indices = np.empty(4 * b_indices.size + n, dtype=np.int32)
    mark = np.full(n, -1, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    for j in range(n):
        top = 0
        mark[j] = j  # the pivot: always in the pattern
        for p in range(b_indptr[j], b_indptr[j + 1]):
            i = b_indices[p]
            if mark[i] != j:
                mark[i] = j
                stack[top] = i
                top += 1
        while top > 0:  # depth-first over the columns of L before j: every reached row is marked j
            top -= 1
            k = stack[top]
            if k < j:
                for p in range(l_indptr[k] + 1, l_indptr[k + 1]):
                    i = l_indices[p]
                    if mark[i] != j:
                        mark[i] = j
                        stack[top] = i
                        top += 1
        u_indices = _grown(u_indices, u_indptr[j] + j + 1)
        l_indices = _grown(l_indices, l_indptr[j] + n - j)
        n_u = n_l = 0
        for i in range(n):  # the marked rows in order (O(n) per column, once per pivot order)
            if mark[i] == j:
                if i <= j:  # U's rows, the pivot last
                    u_indices[u_indptr[j] + n_u] = i
                    n_u += 1
                if i >= j:  # L's rows, the pivot first
                    l_indices[l_indptr[j] + n_l] = i
                    n_l += 1
        u_indptr[j + 1] = u_indptr[j] + n_u
        l_indptr[j + 1] = l_indptr[j] + n_l
    return l_indptr, l_indices[: l_indptr[n]].copy(), u_indptr, u_indices[: u_indptr[n]].copy()


@njit(cache=True, error_model="numpy")
def numeric(b_indptr, b_rows, b_source, a_data, l_indptr, l_indices, u_indptr, u_indices, threshold,
            l_data, u_data, work):
    """Left-looking LU of ``B`` (column ``j``: rows ``b_rows``, values ``a_data[b_source]``) over the
    patterns of :func:`symbolic`, into ``l_data``, ``u_data``; ``work`` (n,) zeros, left zero.
    Returns -1, or the first column whose pivot fails the threshold test (or is zero or not finite)."""
    n = b_indptr.size - 1
    for j in range(n):
        for p in range(b_indptr[j], b_indptr[j + 1]):
            work[b_rows[p]] += a_data[b_source[p]]
        last = u_indptr[j + 1] - 1
        for p in range(u_indptr[j], last):  # rows of U in increasing order: a topological order of L
            k = u_indices[p]
            x_k = work[k]
            u_data[p] = x_k
            for r in range(l_indptr[k] + 1, l_indptr[k + 1]):
                work[l_indices[r]] -= l_data[r] * x_k
        pivot = work[j]
        u_data[last] = pivot
        largest = 0.0
        for r in range(l_indptr[j] + 1, l_indptr[j + 1]):
            largest = max(largest, abs(work[l_indices[r]]))
        failed = not (abs(pivot) > 0.0 and abs(pivot) >= threshold * largest and np.isfinite(pivot))
        l_data[l_indptr[j]] = 1.0
        for r in range(l_indptr[j] + 1, l_indptr[j + 1]):
            i = l_indices[r]
            l_data[r] = work[i] / pivot
            work[i] = 0.0
        for p in range(u_indptr[j], last + 1):
            work[u_indices[p]] = 0.0
        if failed:
            work[:] = 0.0
            return j
    return -1
