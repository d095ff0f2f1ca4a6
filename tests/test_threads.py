"""One BLAS thread inside the library's numerics, scoped to its calls; a user's explicit
setting wins (cmsr_fmu/threads.py).  Run in fresh processes: the test session itself pins
OPENBLAS_NUM_THREADS=1 (tests/conftest.py) before numpy loads."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from .conftest import MODELS

PROBE = """
import json
from threadpoolctl import threadpool_info
from cmsr_fmu import config
from cmsr_fmu.simulation import Simulation

seen = []
sim = Simulation(config.load(%r))
step = sim.integrator.step
def spy(*args, **kwargs):
    seen.append(max(i["num_threads"] for i in threadpool_info()))
    return step(*args, **kwargs)
sim.integrator.step = spy
sim.advance(0.01)
print(json.dumps({"inside": max(seen), "outside": max(i["num_threads"] for i in threadpool_info())}))
"""


def probe(**env) -> dict:
    clean = {k: v for k, v in os.environ.items()
             if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "CMSR_FMU_THREADS")}
    proc = subprocess.run([sys.executable, "-c", PROBE % str(MODELS / "cantilever_arm.toml")], capture_output=True,
                          text=True, env={**clean, **env}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs a machine with more than one core")
def test_one_thread_inside_the_library_and_the_users_setting_outside_and_when_explicit():
    default = probe()
    assert default["inside"] == 1 and default["outside"] > 1
    assert probe(CMSR_FMU_THREADS="2")["inside"] == 2
    assert probe(OMP_NUM_THREADS="2")["inside"] == 2  # the user's explicit setting wins
