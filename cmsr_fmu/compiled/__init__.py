"""The compiled hot path (numba) and how it is found, cached and switched off.

:func:`load` returns the module of compiled kernels (:mod:`cmsr_fmu.compiled.kernels`), or
None when the reference numpy kernels must run: numba not installed (logged once), or
``CMSR_FMU_COMPILED=0`` in the environment (tests and debugging).  Both paths give the same
results to round-off (tests/test_compiled.py).

Compiled code is kept in the user cache (:func:`cmsr_fmu.cache.cache_dir`), in a folder named
by the package's import name (an FMU's copy is renamed after its code id) and the digest of the
compiled sources (this folder's files and the reference modules whose
constants they read): an FMU is extracted to a new folder at every start, and numba's own cache
is keyed by the source file's folder, so it would compile again each time.  The digest also
invalidates the whole cache when any compiled source changes (numba does not track the
functions a cached function calls).  Only the *drivers* (the functions Python calls) are cached;
the kernels under them are compiled into each driver.  The first compilation on a machine is
logged with its duration.  It runs in two processes when the machine has two cores or more: a
helper process compiles its share into the cache (:func:`compile_helper_share`: the force items'
complex-step tangents, the complex twins of every force kernel, and the momentum drivers, about
half of the work together) while this one compiles the rest; then this one loads the helper's
share and compiles the outputs' driver, which calls the momentum's.  The two never compile the
same cached function, so they never write the same cache index.  Without a helper (one core, no
Python executable found, the helper failed) this process compiles everything itself.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

from .codes import (  # noqa: F401  (the codes, as compiled.BASE ... for the Python around the kernels)
    BACKBONE_ELASTIC,
    BACKBONE_INERTIA,
    BASE,
    CABLES,
    CONVERGED,
    EXHAUSTED,
    FIXED_POSE,
    GROWING,
    NODE_BODIES,
    NON_FINITE,
    REFACTOR,
    ROOT_CLAMP,
    UNIT_NORM,
)

LOGGER = logging.getLogger("cmsr_fmu")
ENV_VAR = "CMSR_FMU_COMPILED"
_HERE = Path(__file__).resolve().parent
_state: dict = {}


def _sources() -> list[Path]:
    """Every file whose content the compiled code depends on."""
    package = _HERE.parent
    return sorted(_HERE.glob("*.py")) + [package / "components" / "backbone.py", package / "derivatives.py"]


def source_digest() -> str:
    digest = hashlib.sha256()
    for path in _sources():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:20]


def _install_locator(folder: Path | None = None) -> None:
    """Put the cache of this folder's numba functions in the user cache, under the source digest
    (or in ``folder``, the one a parent process chose)."""
    from numba.core import caching

    from .. import cache

    digest = source_digest()
    # cached code refers to its modules by name: the package's import name is part of the key (an FMU
    # bundles this package renamed after its code id, and must not import an installed cmsr_fmu)
    if folder is None:
        folder = cache.cache_dir("numba") / f"{__name__.split('.')[0]}-{digest}"

    class Locator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return str(folder)

        def get_source_stamp(self):  # the content, not the file's time (new at every FMU extraction)
            return digest

        @classmethod
        def from_function(cls, py_func, py_file):
            if Path(py_file).resolve().parent != _HERE:
                return None
            return super().from_function(py_func, py_file)

    caching.CacheImpl._locator_classes.insert(0, Locator)
    _state["cache_folder"] = folder


def load() -> ModuleType | None:
    """The compiled kernels, loaded (and compiled on first use on this machine) once per
    process; None selects the reference path."""
    if _switched_off():
        return None
    if "module" in _state:
        return _state["module"]
    try:
        import numba  # noqa: F401
    except ImportError:
        _state["module"] = None
        _state["status"] = "numba is not installed: cmsr-fmu runs its reference numpy kernels (slower, same results)"
        LOGGER.info(_state["status"])
        return None
    try:
        _install_locator()
    except OSError as exc:  # no private cache folder: compile in memory for this process
        LOGGER.info("compiled kernels not cached (%s)", exc)
    _announce_first_compilation()
    start = time.perf_counter()
    from . import iteration
    from . import kernels as module

    helper = _start_helper()
    compiled = _warm_up(module, iteration)
    helped = helper is not None and _helper_finished(helper)
    compiled = _warm_up_helper_share(module, iteration) or compiled or helped
    compiled = _warm_up_outputs(module, iteration) or compiled
    where = _state.get("cache_folder", "memory only")
    if compiled:
        processes = "in two processes; " if helped else ""
        _state["status"] = (f"compiled the cmsr-fmu kernels in {time.perf_counter() - start:.1f} s (first run on "
                            f"this machine; {processes}cached in {where})")
        LOGGER.info(_state["status"])
    else:
        _state["status"] = f"compiled kernels loaded from {where} in {time.perf_counter() - start:.2f} s"
    _state["module"] = module
    return module


FIRST_COMPILATION = "about a minute on an idle 2-core machine"  # docs/performance.md: the first FMU start


def _announce_first_compilation() -> None:
    """Say before a first compilation that it is coming and how long it takes, as a warning (a
    program without a logging set-up, e.g. ``fmpy simulate``, prints it on stderr): a silent
    minute at the first step looks like a hang."""
    folder = _state.get("cache_folder")
    if folder is not None and any(folder.glob("*.nbi")):
        return  # compiled before: loaded from the cache (or the rest compiled, a matter of seconds)
    LOGGER.warning("cmsr-fmu: compiling its kernels, the first run of this code on this machine (%s); "
                   "later runs load them from %s", FIRST_COMPILATION, folder or "memory (no cache folder)")


def iteration_kernels() -> ModuleType | None:
    """The compiled Newton iteration (compiled/iteration.py), or None on the reference path."""
    if load() is None:
        return None
    from . import iteration

    return iteration


def status() -> str:
    """What :func:`load` did in this process, for logs: compiled (with the duration), loaded from
    the cache, reference path (numba missing or switched off)."""
    if _switched_off():
        return f"{ENV_VAR}=0: cmsr-fmu runs its reference numpy kernels"
    load()
    return _state["status"]


def _switched_off() -> bool:
    return os.environ.get(ENV_VAR, "1").strip().lower() in ("0", "false", "no", "off")


# ----- the first compilation, in two processes ---------------------------------------------
_HELPER_DONE = "helper-share-compiled"  # marker in the cache folder: the helper's share is cached
HELPER_TIMEOUT = 300.0  # s; then this process compiles the helper's share itself


def compile_helper_share(folder: str) -> None:
    """The helper process's work: compile the force tangent and momentum drivers into the cache ``folder``."""
    _install_locator(Path(folder))
    from . import iteration, kernels

    _warm_up_helper_share(kernels, iteration)


def _python_executable() -> str | None:
    """A Python interpreter for the helper process: this process's own (an FMU runs inside a host
    program, whose executable may be the host itself), else one of the same version on the PATH."""
    for candidate in (sys.executable, getattr(sys, "_base_executable", None)):
        if candidate and re.fullmatch(r"python[0-9.]*(\.exe)?", Path(candidate).name, re.IGNORECASE):
            return candidate
    return shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}")


def _start_helper() -> subprocess.Popen | None:
    """Start the helper process of a first compilation (module docstring), or None: its share is
    cached already, there is no cache folder, one core only, or no Python executable."""
    folder = _state.get("cache_folder")
    from ..host import available_cores

    python = _python_executable()
    if folder is None or (folder / _HELPER_DONE).exists() or available_cores() < 2 or python is None:
        return None
    package = __name__.split(".")[0]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}  # finds this very package
    code = f"import {package}.compiled as c; c.compile_helper_share({str(folder)!r})"
    try:
        return subprocess.Popen([python, "-c", code], env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
    except OSError as exc:
        LOGGER.info("compiling in one process: the helper did not start (%s)", exc)
        return None


def _helper_finished(helper: subprocess.Popen) -> bool:
    """Wait for the helper; True if it compiled its share, else logged (and this process compiles it)."""
    try:
        _, err = helper.communicate(timeout=HELPER_TIMEOUT)
    except subprocess.TimeoutExpired:
        helper.kill()
        helper.communicate()
        LOGGER.info("the compile helper took more than %.0f s: compiling its share here", HELPER_TIMEOUT)
        return False
    if helper.returncode != 0:
        last = err.decode(errors="replace").strip().splitlines()[-1:] or [""]
        LOGGER.info("the compile helper failed (exit %s: %s): compiling its share here", helper.returncode, last[0])
        return False
    return True


def _probe():
    """Arguments of the warm-up calls: a generic state ``q`` (16,) (no zero length or norm), one
    item's local coordinates ``dofs`` (1, 16) and parameters (1, 4)."""
    import numpy as np

    return np.linspace(0.1, 1.6, 16), np.arange(16, dtype=np.int64)[None, :], np.ones((1, 4))


def _any_compiled(drivers) -> bool:
    return any(sum(d.stats.cache_misses.values()) for d in drivers)


def _warm_up_helper_share(module: ModuleType, iteration: ModuleType) -> bool:
    """Call the helper's drivers once (compiled, or loaded from the cache): the force items'
    complex-step tangents and the momentum projection's; True if anything compiled.  Marks the cache folder
    when they are cached."""
    import numpy as np

    q, dofs, params = _probe()
    which = np.zeros(1, dtype=np.int64)
    module.group_jacobians(module.CABLES, q, q, q, dofs[:, :14], params, which, np.zeros((1, 1, 14, 14)))
    module.add_group_momentum(module.NODE_BODIES, q, np.ones((2, 16)), dofs[:, :7], params, np.zeros((2, 6)))
    force = _probe_force(module, dofs)
    iteration.momentum(force, q, np.ones((2, 16)), np.zeros((2, 6)))
    iteration.rigid_velocity_basis(dofs[:, :3], dofs[:, 3:7], q, np.zeros((16, 6)))
    iteration.momentum_step(force, dofs[:, :3], dofs[:, 3:7], q, q, np.ones((3, 6)), np.ones(6), 0.4, 0.5, 0.6, 0.005,
                            np.empty((3, 6)))  # (no momentum: NaN)
    folder = _state.get("cache_folder")
    if folder is not None and folder.is_dir():
        (folder / _HELPER_DONE).touch()
    return _any_compiled((module.group_jacobians, module.add_group_momentum,
                          iteration.momentum, iteration.rigid_velocity_basis, iteration.momentum_step))


def _warm_up_outputs(module: ModuleType, iteration: ModuleType) -> bool:
    """The outputs' driver, after the helper's share (it calls the momentum's driver); True if it compiled."""
    import numpy as np

    q, dofs, params = _probe()
    base = (8, np.eye(7), 1.0, np.ones(3), np.ones(1))  # base + one mode, as system._diagnostic_arguments
    cable = (dofs[:, :14].copy(), params[:, :3].copy(), np.zeros(1, dtype=np.int64))
    iteration.diagnostics(_probe_force(module, dofs), q, q, base, (7, 0, np.zeros((3, 0))), cable, np.zeros(16))
    return _any_compiled((iteration.diagnostics,))


def _probe_force(module: ModuleType, dofs) -> tuple:
    """A packed force model of one cable item (system.PackedModel) over the probe's ``dofs``, for
    the warm-up calls."""
    import numpy as np

    index = np.ones(1, dtype=np.int64)
    return index * module.CABLES, index * 14, index * 4, index, dofs[0, :14].copy(), np.ones(4)


def _warm_up(module: ModuleType, iteration: ModuleType) -> bool:
    """Call every driver but the helper's (:func:`_warm_up_helper_share`) and the outputs'
    (:func:`_warm_up_outputs`) once with the argument types the system uses, so that compilation
    (or loading from the cache) happens here and not in the first step; True if anything compiled."""
    import numpy as np

    q, dofs, params = _probe()
    module.add_group_residual(module.CABLES, q, q, q, dofs[:, :14], params, np.zeros(16))
    phi, jac = np.zeros((1, 1)), np.zeros((1, 1, 4))
    module.group_constraints(module.UNIT_NORM, q, dofs[:, :4], params, phi, jac)
    module.group_constraint_derivatives(module.UNIT_NORM, q, dofs[:, :4], params, phi, True, np.zeros((1, 4, 4)))
    module.group_constraint_derivatives(module.UNIT_NORM, q, dofs[:, :4], params, np.zeros((1, 4)), False,
                                        np.zeros((1, 1, 4)))
    module.add_block_product(dofs[:, :1], dofs[:, :4], jac, np.zeros((16, 2)), True, np.zeros((16, 2)))
    module.add_cable_lengths(q, dofs[:, :14], params[:, :3], np.zeros(1, dtype=np.int64), np.zeros(1))
    module.floating_body_energies(q, q, np.eye(15), 1.0, np.ones(3), np.ones(9))  # base + 9 modes
    index = np.ones(1, dtype=np.int64)  # one group of each, as system.PackedModel packs them
    force = _probe_force(module, dofs)
    cons = (index * module.UNIT_NORM, index * 4, index, index * 0, index, dofs[0, :4].copy(), np.zeros(0))
    phi, jac, r1, rhs = np.zeros(1), np.zeros(4), np.zeros(16), np.zeros(34)  # n_q 16, n_c 1
    csr = (np.zeros(0), np.zeros(0, dtype=np.int32), np.zeros(q.size + 1, dtype=np.int32))
    iteration.constraint_terms(cons, q, phi, jac)
    eye = (np.ones(34), np.arange(34, dtype=np.int32), np.arange(35, dtype=np.int32))  # L = U = I (34 x 34)
    body = np.zeros(1, dtype=np.int64)  # one body, its point and quaternion (integrator._frames), the matrix's point
    turning = ((dofs[:, 3:7], dofs[:, :3], body, dofs[:, 3:7], body), q)
    iteration.newton_iterations(force, cons, jac, phi, (*eye, *eye, eye[1], eye[1]), csr, turning, q.copy(), q.copy(),
                                q.copy(), q.copy(), phi.copy(), phi.copy(), q, q, q, q, (0.5, 0.5, 0.5, 1.0, 1.0, 1.0),
                                np.zeros(q.size, dtype=np.int64), 1, 1e-10, r1, rhs, 1, 2, np.inf, (1e-10, 0.5, False))
    iteration.predictor(q, q, q, q, 0.4, 0.5, 0.6, 0.3, 0.005, *np.empty((6, 16)), cons, phi, jac)
    iteration.accelerations(0.4, 0.5, 0.6, 0.005, q, q, q, q, np.empty(16), np.empty(16))
    iteration.arm_energies(force, q, q)
    one, first, column = np.ones(1), np.zeros(1, dtype=np.int32), np.array([0, 1], dtype=np.int32)  # 1x1 L, U
    iteration.lu_solve(one, first, column, one, first, column, first, first, one, np.zeros(1))
    patterns = iteration.lu_symbolic(column, first, 1)
    iteration.lu_numeric(column, first, np.zeros(1, dtype=np.int64), one, *patterns, 0.1, np.zeros(1), np.zeros(1),
                         np.zeros(1))
    return _any_compiled((module.add_cable_lengths, module.floating_body_energies, module.add_block_product,
                          module.add_group_residual, module.group_constraints, module.group_constraint_derivatives,
                          iteration.constraint_terms,
                          iteration.newton_iterations, iteration.predictor, iteration.accelerations,
                          iteration.lu_solve, iteration.lu_symbolic, iteration.lu_numeric, iteration.arm_energies))
