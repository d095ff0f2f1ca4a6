import os

# One BLAS thread: the test matrices are small, and threaded OpenBLAS on a loaded 2-core machine
# makes dense eigensolvers up to 50x slower.  Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

MODELS = Path(__file__).resolve().parent.parent / "models"
