"""The compiled kernels (cmsr_fmu/compiled) against the reference numpy kernels.

Every force and constraint group of three systems (the paper case, the fixed-base cantilever,
a free base with cables and one array) is evaluated both ways on random states near the
initial configuration: residual contributions, their exact tangents (complex step inside the
compiled loops vs complex step of the numpy kernels), constraint values and Jacobians, the
multiplier-weighted constraint Hessian and the velocity Jacobian ``Z``.  Tolerance 1e-12 of
each array's largest entry: the same formulas in another order of operations differ by round-off
(~1e-15 relative per operation, a few hundred operations), while any error in a formula shows
at O(1).  The backbone's element kernels are checked one by one in test_compiled_backbone.py.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

pytest.importorskip("numba")

from cmsr_fmu import compiled, config  # noqa: E402
from cmsr_fmu.host import available_cores  # noqa: E402
from cmsr_fmu.integrator import (  # noqa: E402
    GAState,
    GeneralizedAlpha,
    SparseLU,
    StepInfo,
    _CompiledIteration,
    _NumpyIteration,
)
from cmsr_fmu.outputs import OutputPlan, output_groups  # noqa: E402
from cmsr_fmu.simulation import Simulation  # noqa: E402
from cmsr_fmu.system import CMSRSystem, _kernel_jacobians, _spread  # noqa: E402

from .conftest import MODELS, model_start, predictor  # noqa: E402

TOL = 1e-12
CASES = {
    "paper": ("paper_case.toml", {}),
    "cantilever": ("cantilever_arm.toml", {}),
    "free base, one array, cables": ("paper_case.toml", {"array.count": 1, "arm.count": 1, "arm.modules": 2,
                                                         "arm.cables_per_module": 3}),
}


@pytest.fixture(scope="module", params=list(CASES))
def system(request):
    model, overrides = CASES[request.param]
    s = CMSRSystem(config.load(MODELS / model, overrides))
    assert s.kernels is not None
    return s


def random_state(s: CMSRSystem, seed: int, slack: bool = False):
    """A random state, rates and inputs; with ``slack`` every other cable has no tension at all (the
    compiled cable kernel skips those segments)."""
    rng = np.random.default_rng(seed)
    q = s.initial_positions() + 0.02 * rng.standard_normal(s.n_q)
    v, dv = rng.standard_normal(s.n_q), rng.standard_normal(s.n_q)
    lam = rng.standard_normal(s.n_c)
    tensions = rng.uniform(0.0, 5.0, (s.n_arms, s.cfg.cables_per_arm))
    if slack:
        tensions[:, ::2] = 0.0
    u = s.make_inputs(tensions=tensions,
                      base_force=rng.standard_normal(3), base_torque=rng.standard_normal(3))
    return q, v, dv, lam, u


def assert_close(compiled_value, reference, what, floor=0.0):
    scale = max(np.max(np.abs(reference)), floor, 1e-300)
    err = np.max(np.abs(compiled_value - reference))
    assert err <= TOL * scale, f"{what}: compiled differs from the reference by {err:.3e} (scale {scale:.3e})"


@pytest.mark.parametrize(("seed", "slack"), [(0, False), (1, False), (2, True)])
def test_force_groups_match_reference(system, seed, slack):
    s = system
    q, v, dv, lam, u = random_state(s, seed, slack)
    for g in s.groups:
        if g.compiled_kind is None:
            continue
        local = [q[g.dofs], v[g.dofs], dv[g.dofs]]
        reference = np.bincount(g.dofs.ravel(), weights=g.kernel(*local, *g.params(u)).ravel(), minlength=s.n_q)
        value = np.zeros(s.n_q)
        s.kernels.add_group_residual(g.compiled_kind, q, v, dv, g.dofs, g.packed(u), value)
        assert_close(value, reference, f"{g.name} residual")
        which = [0] + [1] * g.uses_v + [2] * g.uses_dv
        ref_jac = _kernel_jacobians(g.kernel, local, _spread(g.params(u)), which)
        jac = np.empty((len(which),) + g.dofs.shape + g.dofs.shape[1:])
        s.kernels.group_jacobians(g.compiled_kind, q, v, dv, g.dofs, g.packed(u), np.array(which), jac)
        for k, j, r in zip(which, jac, ref_jac, strict=True):
            assert_close(j, r, f"{g.name} d/d{['q', 'v', 'dv'][k]}")


def test_newton_matrix_blocks_match_reference_with_slack_cables(system):
    """The blocks a new Newton matrix is assembled from (system._force_blocks): with every other
    cable slack the compiled path evaluates only the taut segments' tangents and gives the slack
    ones zero blocks (every item keeps its block), which must equal the reference's complex-step
    blocks of all of them."""
    s = system
    q, v, dv, lam, u = random_state(s, 2, slack=True)
    cables = next(g for g in s.groups if g.active is not None)
    assert 0 < cables.active(u).sum() < cables.active(u).size  # taut and slack segments both
    compiled_blocks = s._force_blocks(q, v, dv, lam, u)
    kernels = s.kernels
    try:
        s.kernels = None  # the reference path of the same system
        reference = s._force_blocks(q, v, dv, lam, u)
    finally:
        s.kernels = kernels
    for (dofs, *blocks), (ref_dofs, *ref_blocks) in zip(compiled_blocks, reference, strict=True):
        assert dofs is ref_dofs
        for block, ref in zip(blocks, ref_blocks, strict=True):
            assert (block is None) == (ref is None)
            if block is not None:
                assert block.shape == ref.shape
                assert_close(block, ref, "Newton matrix block")
    slack = np.flatnonzero(~cables.active(u))
    block = compiled_blocks[s.groups.index(cables)][1]
    assert not block[slack].any() and block[cables.active(u)].any()


@pytest.mark.parametrize("seed", [0, 1])
def test_constraint_groups_match_reference(system, seed):
    s = system
    q, v, _, lam, _ = random_state(s, seed)
    reference_system = s.kernels
    try:
        s.kernels = None  # the reference path of the same system
        ref = [(s._constraint_values(c, q), s._constraint_derivative(c, q, lam[c.rows], True),
                s._constraint_derivative(c, q, v[c.dofs], False)) for c in s.constraint_groups]
    finally:
        s.kernels = reference_system
    for c, ((phi_r, jac_r), hess_r, z_r) in zip(s.constraint_groups, ref, strict=True):
        phi, jac = s._constraint_values(c, q)
        assert_close(phi, phi_r, f"{c.name} value")
        assert_close(jac, jac_r, f"{c.name} Jacobian")
        assert_close(s._constraint_derivative(c, q, lam[c.rows], True), hess_r, f"{c.name} weighted Hessian")
        assert_close(s._constraint_derivative(c, q, v[c.dofs], False), z_r, f"{c.name} velocity Jacobian")


def test_system_matrices_match_reference(system):
    """The assembled residual, iteration matrices and constraint terms of both paths."""
    s = system
    q, v, dv, lam, u = random_state(s, 3)
    compiled_values = (s.residual(q, v, dv, u), *(m.toarray() for m in s.iteration_matrices(q, v, dv, lam, u)),
                       s.constraint(q), s.constraint_jacobian(q).toarray(),
                       s.constraint_velocity_jacobian(q, v).toarray())
    kern, s.kernels = s.kernels, None
    try:
        reference = (s.residual(q, v, dv, u), *(m.toarray() for m in s.iteration_matrices(q, v, dv, lam, u)),
                     s.constraint(q), s.constraint_jacobian(q).toarray(),
                     s.constraint_velocity_jacobian(q, v).toarray())
    finally:
        s.kernels = kern
    names = ("residual", "M", "C_t", "K_t", "constraint", "constraint Jacobian", "Z")
    for name, c, r in zip(names, compiled_values, reference, strict=True):
        assert_close(c, r, name)


def test_momentum_and_constraint_products_match_reference(system):
    """The momentum of several velocity fields at once (the projection's locked inertia) and the
    products with ``Φ_q`` and ``Φ_qᵀ`` that the Newton iteration forms."""
    s = system
    q, v, _, lam, _ = random_state(s, 4)
    fields = np.random.default_rng(5).standard_normal((7, s.n_q))
    _, Pq = s.constraint_terms(q)
    def basis():  # None for a fixed base
        b = s.rigid_velocity_basis(q)
        return np.zeros(1) if b is None else b

    compiled_values = (s.momentum_vector(q, fields), s.momentum_vector(q, v), Pq @ v,
                       Pq.T @ np.column_stack([lam, 2.0 * lam]), basis())
    kern, s.kernels = s.kernels, None
    try:
        _, Pq = s.constraint_terms(q)
        reference = (s.momentum_vector(q, fields), s.momentum_vector(q, v), Pq @ v,
                     Pq.T @ np.column_stack([lam, 2.0 * lam]), basis())
    finally:
        s.kernels = kern
    assert compiled_values[1].shape == (6,)
    for name, c, r in zip(("momentum of 7 fields", "momentum", "Φ_q v", "Φ_qᵀ Λ", "rigid-motion basis"),
                          compiled_values, reference, strict=True):
        assert c.shape == r.shape
        assert_close(c, r, name)


def test_momentum_projection_matches_reference(system):
    """The compiled momentum step (system.momentum_step: the target's generalized-α recurrences and
    the projection ``v + R Λ⁻¹ (p+ - Rᵀ M v)``) against the integrator's reference path, at
    ``rho_inf = 0.8`` (``α_m != α_f``) under a base force and torque; the result has the target."""
    s = system
    q, v, dv, *_ = random_state(s, 12)
    rng = np.random.default_rng(13)
    coefficients = (0.4, 0.5, 0.6, 0.005)
    if s.cfg.base.fixed:  # no projection for a fixed base
        assert s.momentum_step(q, v, np.zeros((3, 6)), np.zeros(6), coefficients) is None
        return
    integrator = GeneralizedAlpha(s, rho_inf=0.8, tolerance=1e-13, max_iterations=25)
    state = GAState(t=0.0, q=q, v=v, dv=dv, a=dv, lam=np.zeros(s.n_c),
                    momentum=np.vstack([s.momentum_vector(q, v), rng.standard_normal((2, 6))]))
    pushed = s.make_inputs(base_force=rng.standard_normal(3), base_torque=rng.standard_normal(3))
    fast_v, fast_momentum = integrator._project_momentum(state, q, v, pushed, 0.005)
    kern, s.kernels = s.kernels, None
    try:
        assert s.momentum_step(q, v, state.momentum, np.zeros(6), coefficients) is None
        reference_v, reference_momentum = integrator._project_momentum(state, q, v, pushed, 0.005)
        reached = s.momentum_vector(q, fast_v)
    finally:
        s.kernels = kern
    assert_close(fast_momentum, reference_momentum, "momentum record [p+, p_a+, F+]")
    assert_close(fast_v, reference_v, "projected velocity")
    assert_close(reached, fast_momentum[0], "momentum of the projected velocity")


def test_simulation_same_both_ways(monkeypatch):
    """0.1 s of the paper case with a cable pull: the two paths follow the same trajectory (the
    Newton iterations see round-off-level differences, far below the stop rule's 1e-13)."""
    cfg = config.load(MODELS / "paper_case.toml")
    runs = {}
    for flag in ("1", "0"):
        monkeypatch.setenv(compiled.ENV_VAR, flag)
        sim = Simulation(cfg)
        assert (sim.system.kernels is None) == (flag == "0")
        sim.set_inputs(tensions=np.full((sim.system.n_arms, cfg.cables_per_arm), 2.0))
        sim.advance(0.1)
        runs[flag] = sim.state.q
    scale = np.max(np.abs(runs["0"]))
    assert np.max(np.abs(runs["1"] - runs["0"])) <= 1e-10 * scale


def test_without_numba_the_reference_path_runs_and_says_so(monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ImportError
    monkeypatch.setattr(compiled, "_state", {})
    with caplog.at_level(logging.INFO, logger="cmsr_fmu"):
        assert compiled.load() is None
    assert "numba is not installed" in caplog.text and "reference" in caplog.text
    s = CMSRSystem(config.load(MODELS / "cantilever_arm.toml"))
    assert s.kernels is None
    q = s.initial_positions()
    assert np.all(np.isfinite(s.residual(q, q * 0, q * 0, s.make_inputs())))


PROBE = """
import logging, sys
logging.basicConfig(level=logging.INFO, format="%(message)s")
from cmsr_fmu import compiled
kern = compiled.load()
print("HITS", sum(kern.group_jacobians.stats.cache_hits.values()), compiled.__file__)
"""


def test_compiled_code_cached_across_processes_and_package_folders(tmp_path):
    """A second process loads the compiled code from the user cache, also when the package sits in
    another folder (an FMU is extracted to a new folder at every start); the first logs the
    compilation with its duration."""
    env = {**os.environ, "CMSR_FMU_CACHE": str(tmp_path / "cache")}
    env.pop(compiled.ENV_VAR, None)
    package = Path(compiled.__file__).resolve().parent.parent
    copies = []
    for k in range(2):
        root = tmp_path / f"extract{k}"
        shutil.copytree(package, root / "cmsr_fmu", ignore=shutil.ignore_patterns("__pycache__"))
        copies.append(root)
    outputs = [subprocess.run([sys.executable, "-c", PROBE], cwd=root, env={**env, "PYTHONPATH": str(root)},
                              capture_output=True, text=True, timeout=600) for root in copies]
    for out, root in zip(outputs, copies, strict=True):
        assert out.returncode == 0, out.stderr
        assert str(root) in out.stdout  # the copy was the one imported
    assert "compiled the cmsr-fmu kernels in" in outputs[0].stderr
    assert outputs[0].stderr.count("cmsr-fmu: compiling its kernels, the first run") == 1  # said before, once
    assert "compiling its kernels" not in outputs[1].stderr
    # the tangent drivers came from the helper process, through the cache (two cores or more)
    if available_cores() >= 2:
        assert "in two processes" in outputs[0].stderr
        assert "HITS 0" not in outputs[0].stdout
    else:
        assert "HITS 0" in outputs[0].stdout
    assert "compiled the cmsr-fmu kernels" not in outputs[1].stderr
    assert "HITS 0" not in outputs[1].stdout


def test_a_failed_compile_helper_is_logged_and_leaves_the_work_here(caplog):
    """A helper process that fails (or is not needed) does not stop the first compilation: its
    exit status and last line are logged, and this process compiles the tangents itself."""
    helper = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit('no numba here')"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    with caplog.at_level(logging.INFO, logger="cmsr_fmu"):
        assert not compiled._helper_finished(helper)
    assert "the compile helper failed (exit 1: no numba here)" in caplog.text
    ok = subprocess.Popen([sys.executable, "-c", "pass"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert compiled._helper_finished(ok)


def test_the_compile_helper_runs_python_never_the_host_program(monkeypatch):
    """In an FMU host the interpreter's ``sys.executable`` can be the host itself: the helper then
    runs a Python of the same version from the PATH (or none), never the host."""
    monkeypatch.setattr(sys, "executable", "/opt/venv/bin/python3")
    assert compiled._python_executable() == "/opt/venv/bin/python3"
    monkeypatch.setattr(sys, "executable", "/opt/host/bin/OMSimulator")
    monkeypatch.setattr(sys, "_base_executable", "/opt/host/bin/OMSimulator", raising=False)
    found = compiled._python_executable()
    assert found is None or Path(found).name == f"python{sys.version_info.major}.{sys.version_info.minor}"


def test_no_compile_helper_once_its_share_is_cached(tmp_path, monkeypatch):
    monkeypatch.setitem(compiled._state, "cache_folder", tmp_path)
    (tmp_path / compiled._HELPER_DONE).touch()
    assert compiled._start_helper() is None
    monkeypatch.setitem(compiled._state, "cache_folder", None)
    assert compiled._start_helper() is None


@pytest.mark.parametrize("degenerate", ["two disks at one point", "a node's strain at -1"])
def test_degenerate_state_gives_non_finite_tangents_and_leaks_nothing(degenerate):
    """At a diverging iterate two disks can meet (a cable segment of zero length) or a node's
    strain reach -1 (a zero tangent): both paths return non-finite matrices, which the integrator
    reports as a Newton failure and retries with a smaller step.  The compiled path must get there
    without an exception: numba's complex division raises ZeroDivisionError at a zero divisor, and
    an exception out of compiled code leaks the arrays its functions allocated (numba issue 1549;
    it showed as 0.65 MB of memory per failed step in the 500 s soak).  Counted by numba's own
    allocation statistics: every allocation of the compiled calls is freed."""
    from numba.core.runtime import _nrt_python, rtsys

    model, overrides = CASES["free base, one array, cables"]
    s = CMSRSystem(config.load(MODELS / model, overrides))
    q, v, dv, lam, u = random_state(s, 6)
    if degenerate == "two disks at one point":
        i, j = s.cable_segment_nodes[0]
        q[s.node_dofs[j, :7]] = q[s.node_dofs[i, :7]]
    else:
        q[s.node_dofs[1, 7]] = -1.0
    _nrt_python.memsys_enable_stats()
    before = rtsys.get_allocation_stats()
    for kernels in (s.kernels, None):
        s.kernels = kernels
        with np.errstate(all="ignore"):
            _, _, K = s.iteration_matrices(q, v, dv, lam, u)
        assert not np.all(np.isfinite(K.data))
    after = rtsys.get_allocation_stats()
    assert after.alloc - before.alloc > 0  # the compiled tangents ran (and were counted)
    assert after.alloc - before.alloc == after.free - before.free
    assert after.mi_alloc - before.mi_alloc == after.mi_free - before.mi_free


def test_newton_iteration_matches_reference(system):
    """The compiled Newton iteration (cmsr_fmu/compiled/iteration.py ``newton_iteration``) against
    the integrator's numpy algebra on the reference kernels, over the iterations of a step from
    its predictor (a step of 5 ms from the model's initial state with random cable tensions up to
    0.5 N, every other cable slack, and base loads; the packed model holds only the taut cables'
    segments).  Each iteration starts both ways from the reference's iterate: the
    updated ``q, v, λ, μ``, the accelerations, the correction norm, the constraints at the new
    iterate and the stop rule's verdict (not converged at first, converged at the same iteration
    both ways).  Velocities and accelerations follow the positions through ``γ/(β h)`` and
    ``1/(β h²)``, so their round-off is that of the positions amplified: they are compared to 1e-12
    of those amplified position scales.  The multipliers come from the dynamic rows, sums of
    inertia and elastic forces much larger than the constraint forces, through the conditioning of
    the Newton matrix: the two orders of summation leave 1-2e-12 of their size, and they are
    compared to 1e-11 of it.  A formula error shows at O(1) in every one.  A non-finite correction
    changes nothing."""
    s = system
    rng = np.random.default_rng(6)
    tensions = rng.uniform(0.0, 0.5, (s.n_arms, s.cfg.cables_per_arm))
    tensions[:, ::2] = 0.0
    u = s.make_inputs(tensions=tensions, base_force=rng.standard_normal(3), base_torque=rng.standard_normal(3))
    integrator = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-10, max_iterations=20)
    state = model_start(integrator, u)
    h = 0.005
    p = integrator.par
    _, _, iterate, dv = predictor(integrator, state, h)
    model = s.packed_model(u)
    assert model is not None
    kinds, counts = model.force[0], model.force[3]
    taut = np.count_nonzero(tensions.reshape(-1)[s.cable_of_segment])
    assert counts[kinds == compiled.CABLES].tolist() == [taut] and 0 < taut < len(s.cable_of_segment)

    def one_iteration(it, start):
        q, v, lam, mu = (x.copy() for x in start)
        it.start(q, v)
        norm, residual, converged = it.iterate(q, v, lam, mu)
        return [q, v, lam, mu, it.a1, it.dv], np.array([norm, residual]), converged

    verdicts = []
    for k in range(20):
        integrator._factorize(iterate[0], iterate[1], dv, iterate[2], h, u)  # full Newton
        fast = one_iteration(_CompiledIteration(integrator, state, model, h), iterate)
        kern, s.kernels = s.kernels, None
        try:
            slow = one_iteration(_NumpyIteration(integrator, state, u, h), iterate)
        finally:
            s.kernels = kern
        q_scale = np.max(np.abs(slow[0][0]))
        amplified = (0.0, p.gamma / (p.beta * h) * q_scale, 10.0 * np.max(np.abs(slow[0][2])),
                     10.0 * np.max(np.abs(slow[0][3])), q_scale / (p.beta * h * h), q_scale / (p.beta * h * h))
        for what, c, ref, floor in zip(("q", "v", "λ", "μ", "a1", "dv"), fast[0], slow[0], amplified, strict=True):
            assert_close(c, ref, f"iteration {k + 1}: {what}", floor)
        assert_close(fast[1], slow[1], f"iteration {k + 1}: correction and constraint norms", q_scale)
        assert fast[2] == slow[2], k
        verdicts.append(slow[2])
        iterate, dv = slow[0][:4], slow[0][5]
        if slow[2] and slow[1][1] <= integrator.constraint_tolerance:
            break
    assert not verdicts[0] and verdicts[-1], verdicts
    bad = [x.copy() for x in iterate]
    bad[1][0] = np.nan
    it = _CompiledIteration(integrator, state, model, h)
    it.start(bad[0], bad[1])
    q1 = bad[0].copy()
    assert np.isnan(it.iterate(q1, *bad[1:])[0])
    assert np.array_equal(q1, bad[0])


def test_step_predictor_matches_algorithm(system):
    """The step's first iterate, compiled (``iteration.predictor``) and reference
    (``_NumpyIteration``), against Arnold & Brüls' Algorithm 1 as written in the tests
    (conftest.predictor): ``q̂``, ``v̂``, ``q``, ``v`` equal to the last bit (the same floating-point
    operations in the same order), from a state with nonzero ``a`` and ``dv`` (after a step); the
    accelerations there (the compiled and the reference alike to the bit) and ``Φ``."""
    s = system
    u = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), 0.3))
    integrator = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-10, max_iterations=20)
    h = 0.005
    state = integrator.step(model_start(integrator, u), h, u)
    assert np.any(state.a != state.dv)
    q_hat, v_hat, (q, v, _, _), dv = predictor(integrator, state, h)
    fast = _CompiledIteration(integrator, state, s.packed_model(u), h)
    kern, s.kernels = s.kernels, None
    try:
        slow = _NumpyIteration(integrator, state, u, h)
    finally:
        s.kernels = kern
    for it in (fast, slow):
        for what, x, ref in (("q̂", it.q_hat, q_hat), ("v̂", it.v_hat, v_hat), ("q", it.first_iterate[0], q),
                             ("v", it.first_iterate[1], v)):
            assert np.array_equal(x, ref), what
        # dv = 0 at the predictor but for round-off (of the accelerations' size)
        assert np.max(np.abs(it.dv - dv)) <= 1e-12 * np.max(np.abs(state.a)), "dv"
    assert np.array_equal(fast.dv, slow.dv) and np.array_equal(fast.a1, slow.a1)
    assert np.max(np.abs(fast.phi - s.constraint(q))) <= 1e-15


def test_newton_iteration_runs_match_reference(system):
    """A run of iterations in one compiled call (``newton_iterations``) against the reference loop
    (``_NumpyIteration.run``) from a step's predictor with a matrix formed there: the same ending
    (converged; re-form after the first iteration in full Newton; out of iterations with one
    allowed; a non-finite correction), at the same iteration, with the same iterate to 1e-12 of the
    positions' size (the rounding of the two paths, as in the single-iteration test above)."""
    s = system
    u = s.make_inputs(tensions=np.full((s.n_arms, s.cfg.cables_per_arm), 0.3))
    integrator = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-10, max_iterations=20)
    state = model_start(integrator, u)
    h = 0.005
    _, _, start, dv = predictor(integrator, state, h)
    integrator._factorize(start[0], start[1], dv, start[2], h, u)
    model = s.packed_model(u)

    def run(iteration, last, full_newton, iterate):
        q, v, lam, mu = (x.copy() for x in iterate)
        iteration.start(q, v)
        result = iteration.run(q, v, lam, mu, 1, last, np.inf, (integrator.constraint_tolerance, 0.5, full_newton))
        return result, q

    bad = [x.copy() for x in start]
    bad[1][0] = np.nan
    cases = (((20, False, start), compiled.CONVERGED), ((20, True, start), compiled.REFACTOR),
             ((1, False, start), compiled.EXHAUSTED), ((20, False, bad), compiled.NON_FINITE))
    for args, expected in cases:
        (status, it, norm, residual, previous), q = run(_CompiledIteration(integrator, state, model, h),
                                                        *args)
        kern, s.kernels = s.kernels, None
        try:
            reference, q_ref = run(_NumpyIteration(integrator, state, u, h), *args)
        finally:
            s.kernels = kern
        assert status == expected == reference[0] and it == reference[1], (expected, status, it, reference)
        assert status == compiled.NON_FINITE or abs(norm - reference[2]) <= TOL * np.max(np.abs(q_ref))
        assert status == compiled.NON_FINITE or np.max(np.abs(q - q_ref)) <= TOL * np.max(np.abs(q_ref))


def test_dead_loads_run_the_numpy_iteration(monkeypatch):
    """A system with a group that has no compiled twin (a dead load) is not packed: its steps take
    the numpy iteration, with the compiled group kernels, and give the same motion as the
    reference kernels."""
    cfg = config.load(MODELS / "cantilever_arm.toml")
    ends = {}
    for flag in ("1", "0"):
        monkeypatch.setenv(compiled.ENV_VAR, flag)
        sim = Simulation(cfg)
        sim.system.add_dead_load(0, sim.system.layout.tip_node, force=(0.0, 0.0, -0.05))
        assert sim.system.packed_model(sim.system.make_inputs()) is None
        sim.advance(0.05)
        ends[flag] = sim.state.q
    assert np.max(np.abs(ends["1"] - ends["0"])) <= 1e-10 * np.max(np.abs(ends["0"]))


def test_compiled_triangular_solves_match_superlu(system):
    """The compiled solves over SuperLU's factors (integrator.SparseLU) against SuperLU's own, on
    the system's Newton matrix and on a random sparse matrix whose factorization pivots rows."""
    s = system
    q, v, dv, lam, u = random_state(s, 8)
    integrator = GeneralizedAlpha(s, rho_inf=0.6, tolerance=1e-8, max_iterations=20)
    h = 0.005
    p = integrator.par
    coefficients = ((1.0 - p.alpha_m) / (1.0 - p.alpha_f), p.gamma * h, p.beta * h * h, p.gamma / (p.beta * h))
    newton, _ = integrator._newton_matrix_from_blocks(s.iteration_blocks(q, v, dv, lam, u), *coefficients)
    rng = np.random.default_rng(9)
    random = sp.random(60, 60, density=0.1, random_state=10, format="csc") + sp.identity(60, format="csc") * 1e-3
    lu = spla.splu(random.tocsc())
    assert np.sum(lu.perm_r != lu.perm_c) > 30  # rows pivoted off the diagonal
    for name, matrix in (("Newton matrix", newton), ("random", random.tocsc())):
        b = rng.standard_normal(matrix.shape[0])
        x = SparseLU(matrix, compiled.iteration_kernels()).solve(b)
        assert_close(x, spla.splu(matrix).solve(b), name)
        assert np.max(np.abs(matrix @ x - b)) <= 1e-10 * np.max(np.abs(b)), name


def test_energies_match_reference(system):
    """The energies (FMU outputs) with the compiled arm energies (the kinetic energy from the
    inertia residuals at zero velocity, the compiled strain energy) against the reference."""
    s = system
    q, v, *_ = random_state(s, 11)
    fast = s.energies(q, v)
    kern, s.kernels = s.kernels, None
    try:
        slow = s.energies(q, v)
    finally:
        s.kernels = kern
    assert fast.keys() == slow.keys()
    for key in slow:
        assert_close(np.array(fast[key]), np.array(slow[key]), key)


def test_diagnostic_outputs_match_reference(system):
    """The outputs that one compiled call gives (system.diagnostics: the base's angular velocity,
    the edge deflections, the energies, the momentum, the cable lengths) against each output group
    on the reference path, and the simulation's output plan built from them."""
    s = system
    q, v, *_ = random_state(s, 13)
    groups = [g for g in output_groups(s.cfg) if g.diagnostic]
    assert len(groups) == 3 + (s.n_arrays > 0) + (s.cables is not None)
    fast = s.diagnostics(q, v)
    kern, s.kernels = s.kernels, None
    try:
        assert s.diagnostics(q, v) is None  # the reference path: the plan asks the groups
        slow = [np.asarray(g.value(s, q, v, StepInfo()), dtype=float).ravel() for g in groups]
        plain = OutputPlan(output_groups(s.cfg), s).values(q, v, StepInfo())
    finally:
        s.kernels = kern
    assert fast.size == sum(x.size for x in slow)
    at = 0
    for g, ref in zip(groups, slow, strict=True):
        assert_close(fast[at:at + ref.size], ref, g.outputs[0].name.rsplit(".", 1)[0])
        at += ref.size
    plan = OutputPlan(output_groups(s.cfg), s)
    assert_close(plan.values(q, v, StepInfo()), plain, "output plan")
    assert np.array_equal(plan.values(q, v, StepInfo())[plan.diagnostic_slots], fast)


def test_cable_lengths_match_reference(system):
    """The cable lengths (the controller's sensor outputs), compiled against the reference."""
    s = system
    q, *_ = random_state(s, 12)
    fast = s.cable_lengths(q)
    kern, s.kernels = s.kernels, None
    try:
        slow = s.cable_lengths(q)
    finally:
        s.kernels = kern
    assert fast.shape == slow.shape == (s.n_arms, s.cfg.cables_per_arm)
    assert_close(fast, slow, "cable lengths")
