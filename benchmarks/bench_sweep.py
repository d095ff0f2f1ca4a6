"""`cmsr sweep` with one and with two local workers: wall time, and the same bits either way.

    python benchmarks/bench_sweep.py [--points 20] [--stop-time 5] [--json sweep_workers.json]

The sweep of docs/cli/sweep.md, shortened: the paper case over ``--points`` backbone moduli from
30 to 150 MPa, ``--stop-time`` s each (a modal analysis and the steps per point), once with
``--workers 1`` and once with ``--workers 2``, each a fresh ``cmsr`` process.  Records the wall
times, the sum of the per-point times, the load average before each run (the figure is only
meaningful on an otherwise idle machine) and whether the two result files agree bit for bit.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_case.toml"


def sweep(workers: int, points: int, stop_time: float, out: Path) -> dict:
    cmd = [sys.executable, "-m", "cmsr_fmu", "sweep", str(MODEL), "--vary", f"arm.backbone.E=30e6:150e6:{points}",
           "--set", "solver.step=0.01", "--stop-time", str(stop_time), "--workers", str(workers),
           "--output", str(out), "--quiet"]
    load = os.getloadavg()[0]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    wall = time.perf_counter() - start
    with out.open() as f:
        rows = list(csv.DictReader(f))
    return {"workers": workers, "wall_s": wall, "load_average_before": load,
            "point_wall_sum_s": sum(float(r["wall_s"]) for r in rows), "points": len(rows),
            "failed": sum(r["status"] != "ok" for r in rows)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--stop-time", type=float, default=5.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        runs = [sweep(w, args.points, args.stop_time, Path(tmp) / f"w{w}.csv") for w in (1, 2)]
        metrics = []
        for w in (1, 2):  # rows in point order (workers finish in any order), every column but the timing
            with (Path(tmp) / f"w{w}.csv").open() as f:
                rows = sorted(csv.DictReader(f), key=lambda r: int(r["point"]))
            metrics.append([{k: v for k, v in r.items() if k != "wall_s"} for r in rows])
    differ = sorted({k for a, b in zip(*metrics, strict=True) for k in a if a[k] != b[k]})
    data = {"date": time.strftime("%Y-%m-%d"), "cores": os.cpu_count(), "stop_time_s": args.stop_time,
            "runs": runs, "same_results": not differ, "columns_that_differ": differ}
    for r in runs:
        print(f"--workers {r['workers']}: {r['wall_s']:.1f} s wall ({r['points']} points, per-point sum "
              f"{r['point_wall_sum_s']:.1f} s, load average before {r['load_average_before']:.2f})")
    print(f"same results with 1 and 2 workers: {data['same_results']} (differing columns: {differ or 'none'})")
    if args.json is not None:
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
