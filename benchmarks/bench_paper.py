"""Wall time of a full paper reproduction, ``cmsr paper`` (issue 12: <= 2 minutes).

    python benchmarks/bench_paper.py [--repeats 3] [--workers N] [--json paper_run.json]

Each repeat runs ``cmsr paper OUT --cache CACHE --quiet`` in a fresh process with an empty result
cache (so every simulation, equilibrium and modal analysis runs), one BLAS thread per process, the
simulations in ``--workers`` processes at once (default: the command's own, one per available
core), and the compiled kernels taken from the user cache (a warm-up process fills it first; the first
compilation on a new machine is measured by ``bench_fmu.py``).  Prints the median, the spread and
the Fig. 14 edge amplitude of each run (the check that the runs did the real work).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cmsr_fmu.host import available_cores

ONE_THREAD = {v: "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}


def run_once(folder: Path, workers: int) -> dict:
    """One ``cmsr paper`` run into ``folder`` with an empty result cache: wall time and summary."""
    cmd = [sys.executable, "-m", "cmsr_fmu", "paper", str(folder / "out"), "--cache", str(folder / "cache"), "--quiet",
           "--workers", str(workers)]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env={**os.environ, **ONE_THREAD}, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = json.loads((folder / "out" / "summary.json").read_text())
    return {"wall_s": wall, "study_wall_s": summary["total_wall_s"],
            "edge_amplitude_mm_45MPa": summary["edge_amplitude_mm"]["45MPa"]["nonlinear"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3, help="full runs, the median is reported (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=available_cores(),
                    help="simulations at once (default: one per available core, %(default)s here)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    subprocess.run([sys.executable, "-c", "from cmsr_fmu import compiled; compiled.load()"], check=True,
                   env={**os.environ, **ONE_THREAD})  # the compiled kernels in the user cache
    runs = []
    for k in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(run_once(Path(tmp), args.workers))
        print(f"run {k + 1}: {runs[-1]['wall_s']:.1f} s wall, Fig. 14 edge amplitude at 45 MPa "
              f"{runs[-1]['edge_amplitude_mm_45MPa']:.2f} mm", flush=True)
    walls = [r["wall_s"] for r in runs]
    result = {"date": time.strftime("%Y-%m-%d"), "repeats": args.repeats, "workers": args.workers, "runs": runs,
              "wall_median_s": statistics.median(walls), "wall_range_s": [min(walls), max(walls)]}
    print(f"cmsr paper: median {result['wall_median_s']:.1f} s ({min(walls):.1f}-{max(walls):.1f} s, "
          f"{args.repeats} runs)")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
