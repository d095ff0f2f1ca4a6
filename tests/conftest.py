import os

# One BLAS thread: the test matrices are small, and threaded OpenBLAS on a loaded 2-core machine
# makes dense eigensolvers up to 50x slower.  Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

# The project's user cache (built FMUs) in a folder of this test session, unless the caller chose one
if "CMSR_FMU_CACHE" not in os.environ:
    os.environ["CMSR_FMU_CACHE"] = tempfile.mkdtemp(prefix="cmsr_test_cache_")
    atexit.register(shutil.rmtree, os.environ["CMSR_FMU_CACHE"], ignore_errors=True)

MODELS = Path(__file__).resolve().parent.parent / "models"


def model_start(integrator, u):
    """The integrator's initial state at its system's own initial positions and velocities."""
    q0 = integrator.system.initial_positions()
    return integrator.initial_state(0.0, q0, integrator.system.initial_velocities(q0), u)


def predictor(integrator, state, h: float):
    """A step's predictor (Arnold & Brüls, Algorithm 1, as ``GeneralizedAlpha._step`` forms it):
    ``q̂``, ``v̂``, the first iterate ``[q, v, λ, μ = 0]`` (fresh arrays) and its ``dv``."""
    import numpy as np

    p = integrator.par
    q_hat = state.q + h * state.v + h * h * (0.5 - p.beta) * state.a
    v_hat = state.v + h * (1.0 - p.gamma) * state.a
    a1 = (p.alpha_f * state.dv - p.alpha_m * state.a) / (1.0 - p.alpha_m)
    iterate = [q_hat + p.beta * h * h * a1, v_hat + h * p.gamma * a1, state.lam.copy(), np.zeros(state.lam.size)]
    dv = (1.0 - p.alpha_m) / (1.0 - p.alpha_f) * a1 + (p.alpha_m * state.a - p.alpha_f * state.dv) / (1.0 - p.alpha_f)
    return q_hat, v_hat, iterate, dv
