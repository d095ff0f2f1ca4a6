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
