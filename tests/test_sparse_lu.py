"""The compiled sparse LU with a kept pivot order (cmsr_fmu/compiled/sparse_lu.py, used by
integrator.SparseLU) against SuperLU and against the definition ``Pr A Pc = L U``.

Reference: SuperLU's factorization and solve (scipy), and the residual ``|A x - b|`` of the solve.
Tolerance: 1e-12 of the largest entry, the round-off of a few hundred operations in another
order (an error in a formula or a pattern shows at O(1)).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

pytest.importorskip("numba")

from cmsr_fmu import compiled, config  # noqa: E402
from cmsr_fmu.integrator import PivotOrder, SparseLU  # noqa: E402
from cmsr_fmu.simulation import Simulation  # noqa: E402

from .conftest import MODELS  # noqa: E402

TOL = 1e-12


@pytest.fixture(scope="module")
def kernels():
    k = compiled.iteration_kernels()
    if k is None:
        pytest.skip("compiled kernels switched off")
    return k


def pivoting_matrix(seed: int, n: int = 60) -> sp.csc_matrix:
    """A random sparse matrix whose LU needs row pivoting (a weak diagonal)."""
    a = sp.random(n, n, density=0.1, random_state=seed, format="csc") + 1e-3 * sp.identity(n, format="csc")
    return sp.csc_matrix(a)


def assert_solves(lu: SparseLU, matrix: sp.csc_matrix, seed: int):
    b = np.random.default_rng(seed).standard_normal(matrix.shape[0])
    x = lu.solve(b)
    reference = spla.splu(matrix).solve(b)
    assert np.max(np.abs(x - reference)) <= TOL * np.max(np.abs(reference))
    assert np.max(np.abs(matrix @ x - b)) <= TOL * np.max(np.abs(matrix) @ np.abs(x))


def factors(lu: SparseLU) -> tuple[np.ndarray, np.ndarray]:
    l_data, l_indices, l_indptr, u_data, u_indices, u_indptr, *_ = lu._factors
    n = l_indptr.size - 1
    return (sp.csc_matrix((l_data, l_indices, l_indptr), shape=(n, n)).toarray(),
            sp.csc_matrix((u_data, u_indices, u_indptr), shape=(n, n)).toarray())


def test_factors_are_the_lu_of_the_permuted_matrix(kernels):
    """``Pr A Pc = L U`` with ``L`` unit lower and ``U`` upper triangular, in SuperLU's order."""
    a = pivoting_matrix(1)
    lu = SparseLU(a, kernels)
    superlu = spla.splu(a)
    assert np.sum(superlu.perm_r != np.arange(a.shape[0])) > 30  # rows pivoted
    n = a.shape[0]
    pr = sp.csc_matrix((np.ones(n), (lu.order.perm_r, np.arange(n))))
    pc = sp.csc_matrix((np.ones(n), (np.arange(n), lu.order.perm_c)))
    lower, upper = factors(lu)
    assert np.array_equal(np.diag(lower), np.ones(n))
    assert not np.any(np.triu(lower, 1)) and not np.any(np.tril(upper, -1))
    product = (pr @ a @ pc).toarray()
    assert np.max(np.abs(lower @ upper - product)) <= TOL * np.max(np.abs(product))
    assert np.max(np.abs(lower)) <= 1.0 / SparseLU.pivot_threshold  # the threshold test's bound
    assert_solves(lu, a, 2)


def test_a_kept_order_factorizes_new_values_of_the_pattern(kernels):
    a = pivoting_matrix(3)
    first = SparseLU(a, kernels)
    b = a.copy()
    b.data *= 1.0 + 0.1 * np.random.default_rng(4).standard_normal(b.nnz)  # the Newton matrix of a later step
    again = SparseLU(b, kernels, first.order)
    assert again.order is first.order  # no new ordering
    assert_solves(again, b, 5)


def test_a_failing_pivot_asks_superlu_for_a_new_order(kernels):
    """A kept order whose pivot has become small against its column is refused (threshold
    partial pivoting), and SuperLU orders the matrix anew."""
    a = pivoting_matrix(6)
    order = SparseLU(a, kernels).order
    lower, _ = factors(SparseLU(a, kernels, order))
    j = int(np.argmax(np.sum(lower != 0, axis=0) > 2))  # a pivot column with entries below it
    row, col = int(np.flatnonzero(order.perm_r == j)[0]), int(np.flatnonzero(order.perm_c == j)[0])
    b = a.tolil()
    b[row, col] *= 1e-6  # that pivot, small
    b = sp.csc_matrix(b)
    assert order.factorize(b, np.ones(b.nnz, dtype=bool), kernels, SparseLU.pivot_threshold) is None
    fresh = SparseLU(b, kernels, order)
    assert fresh.order is not order
    assert_solves(fresh, b, 7)


def test_entries_zero_by_structure_stay_out_of_the_factors(kernels):
    """Stored zeros marked as such (the dense local blocks' structural zeros) do not fill the
    factors and do not change their values; entries outside the structure are taken as zero."""
    a = pivoting_matrix(8)
    padded = sp.csc_matrix(abs(a) + sp.csc_matrix(np.kron(np.eye(6), np.ones((10, 10)))))  # 10x10 blocks stored
    columns = np.repeat(np.arange(a.shape[1]), np.diff(padded.indptr))
    padded.data = a.toarray()[padded.indices, columns]  # a's values, with many stored zeros
    assert padded.nnz > a.nnz + 300 and np.array_equal(padded.toarray(), a.toarray())
    structure = padded.data != 0.0
    lean, marked = SparseLU(a, kernels), SparseLU(padded, kernels, structure=structure)
    assert marked._factors[0].size == lean._factors[0].size and marked._factors[3].size == lean._factors[3].size
    unmarked = SparseLU(padded, kernels, PivotOrder(lean.order.perm_r, lean.order.perm_c))  # every stored entry
    assert unmarked._factors[0].size > lean._factors[0].size
    x_lean, x_padded = (lu.solve(np.arange(a.shape[0], dtype=float)) for lu in (lean, unmarked))
    assert np.array_equal(x_lean, x_padded)  # bitwise: the stored zeros only add exact zeros
    later = padded.copy()
    later.data[np.flatnonzero(~structure)[0]] = 1e-40  # round-off where the structure says zero: left out
    x_marked, x_later = (lu.solve(np.ones(a.shape[0])) for lu in (marked, SparseLU(later, kernels, marked.order,
                                                                                    structure)))
    assert np.array_equal(x_marked, x_later)


def test_the_integrator_factorizes_over_the_structure_of_its_system():
    """The Newton matrix's structure is what is nonzero at the system's generic point; on the
    clamped cantilever that leaves out the clamped base's entries, and no matrix of a run has a
    nonzero above round-off outside it (the structure was not extended)."""
    cfg = config.load(MODELS / "cantilever_arm.toml")
    sim = Simulation(cfg)
    sim.set_inputs(tensions=np.full((1, cfg.cables_per_arm), 0.5))
    sim.advance(0.2)
    ga = sim.integrator
    matrix, structure = ga._structure
    p, h = ga.par, cfg.solver.step
    coefficients = ((1.0 - p.alpha_m) / (1.0 - p.alpha_f), p.gamma * h, p.beta * h * h, p.gamma / (p.beta * h))
    probe, _ = ga._newton_matrix(*sim.system.generic_point(), coefficients)
    assert np.array_equal(structure, probe.data != 0.0)
    assert structure.sum() < 0.9 * structure.size
    assert ga._lu._factors[0].size + ga._lu._factors[3].size < 2.0 * structure.sum()
    # an entry outside the structure: round-off (1e-12 of its column's largest) is left out, a real
    # value joins the structure, and the pivot order is asked for again
    outside = np.flatnonzero(~structure)[:2]
    for value, joins in ((1e-13, False), (1e-11, True)):
        later = matrix.copy()
        column = np.searchsorted(later.indptr, outside, side="right") - 1
        later.data[outside] = value * np.array([np.abs(later[:, c].data).max() for c in column])
        ga._structure, ga._order = (matrix, structure), ga._lu.order
        marked = ga._structure_of(later, coefficients)
        expected = structure.copy()
        expected[outside] = joins
        assert np.array_equal(marked, expected)
        assert (marked is structure) == (not joins) and (ga._order is None) == joins


def test_singular_and_non_finite_matrices_are_refused(kernels):
    a = pivoting_matrix(10).tolil()
    a[:, 3] = 0.0
    a[3, 3] = 0.0
    with pytest.raises(RuntimeError, match="singular"):
        SparseLU(sp.csc_matrix(a), kernels)
    b = pivoting_matrix(11)
    order = SparseLU(b, kernels).order
    b.data[0] = np.nan
    assert order.factorize(b, np.ones(b.nnz, dtype=bool), kernels, SparseLU.pivot_threshold) is None
