"""BLAS/OpenMP threads inside cmsr-fmu's own numerics.

The model's matrices are small and sparse, so threaded BLAS only adds synchronization: with
the default threads `cmsr simulate` ran 1.4-2.6x slower than with one, and on a busy 2-core
machine the plate eigensolver took 7.8 s instead of 0.03 s.  The library therefore runs its
numerics with one BLAS thread, scoped to its own calls (:func:`one_thread`, via threadpoolctl),
so a program around it keeps its own setting.  A user's explicit choice wins: with
``CMSR_FMU_THREADS``, ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` or ``MKL_NUM_THREADS`` set in
the environment nothing is changed (``CMSR_FMU_THREADS=n`` asks for ``n`` threads); the variables
are read once per process, at the first use.
Without threadpoolctl (a minimal FMU host) the numerics run with whatever the host has.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Callable
from typing import Any

USER_SETTINGS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
LOGGER = logging.getLogger("cmsr_fmu")
_controller: Any = None


@functools.cache
def _limits() -> int | None:
    """The thread count to impose, or None to leave the user's setting alone; read once per process,
    at the first use (the BLAS libraries read their variables once too, when they load; the four
    lookups took 10 µs, paid at every ``advance``)."""
    own = os.environ.get("CMSR_FMU_THREADS")
    if own:
        return max(1, int(own))
    return None if any(os.environ.get(v) for v in USER_SETTINGS) else 1


def _get_controller():
    global _controller
    if _controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            LOGGER.info("threadpoolctl is not installed: BLAS runs with the host's thread settings")
            _controller = False
        else:
            _controller = ThreadpoolController()  # sees the BLAS libraries numpy and scipy loaded
    return _controller


class _Limited:
    """Context of :func:`one_thread`: sets each BLAS/OpenMP library that runs another thread
    count to ``limit`` and gives it back its count on exit.  The libraries are asked directly
    (threadpoolctl's library controllers): a few µs, where ``ThreadpoolController.limit``, which
    re-reads every library's full description, took 20-40 µs, paid at every ``advance``."""

    __slots__ = ("_libraries", "_limit", "_restore")

    def __init__(self, libraries, limit: int):
        self._libraries, self._limit = libraries, limit

    def __enter__(self):
        changed = []
        for library in self._libraries:
            threads = library.num_threads
            if threads != self._limit:
                library.set_num_threads(self._limit)
                changed.append((library, threads))
        self._restore = changed  # nested (re-entrant) contexts find the limit set: nothing to restore

    def __exit__(self, *exc_info):
        for library, threads in self._restore:
            library.set_num_threads(threads)


def one_thread():
    """A context in which BLAS/OpenMP use one thread (or ``CMSR_FMU_THREADS``), unless the user
    set the threads explicitly; re-entrant."""
    limit = _limits()
    controller = _get_controller() if limit is not None else False
    return _Limited(controller.lib_controllers, limit) if controller else contextlib.nullcontext()


def single_threaded(func: Callable) -> Callable:
    """Decorator: run ``func`` inside :func:`one_thread`."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with one_thread():
            return func(*args, **kwargs)
    return wrapper
