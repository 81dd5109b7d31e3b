"""Benchmark of ``varipole sweep``: in-process throughput and peak memory, Dask LocalCluster ratio, bit identity.

Run from the repository root (not part of the test suite; needs numba, pyarrow, dask[distributed])::

    python benchmarks/bench_sweep.py [--runs 100000] [--ratio-runs 10000] [--repeats 3]

(``--runs 0`` skips the first part.)

1. A ``--runs`` sweep of ``paper-kinematic`` (20 s at 1 kHz, metrics only,
   random start offset and heading: one batch call per chunk of 1000 runs)
   in-process, in a fresh process: wall time, runs/s, robot-steps/s and the
   process's peak resident memory (targets: 1e5 runs under 150 s, under 1.5 GB).
2. A ``--ratio-runs`` sweep in-process and on a Dask ``LocalCluster`` of 2
   single-threaded workers (127.0.0.1), ``--repeats`` times each, medians:
   the cluster's throughput over the in-process one (target >= 0.85; the
   cluster's figure includes starting it).
3. The results of in-process, ``--jobs 2`` and ``--local-cluster 2`` and of
   two chunk sizes: SHA-256 of ``results.csv``, all equal.

Every sweep runs in its own child process (``python -c``), so each peak
memory is that sweep's own.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _machine import describe

SWEEP = """base = "paper-kinematic"
runs = {runs}
seed = 1
[axes."initial.across"]
uniform = [-0.5, 0.5]
[axes."initial.heading"]
uniform = [-1.0, 1.0]
[success]
tolerance = 0.01
"""

CHILD = """
import json, resource, sys, time
from varipole._outdir import OutputFolder
from varipole.sweep import load_sweep, run_sweep
options = json.loads(sys.argv[3])
sweep = load_sweep(sys.argv[1])
start = time.perf_counter()
with OutputFolder(sys.argv[2], overwrite=True) as out:
    summary = run_sweep(sweep, out, figures=False, progress=False, say=lambda _: None, **options)
wall = time.perf_counter() - start
print(json.dumps({"wall": wall, "peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "count": summary["count"], "success": summary["success_rate"]}))
"""

STEPS = 20_000  # paper-kinematic: 20 s at dt = 1 ms


def sweep_once(folder: Path, runs: int, name: str, **options) -> dict:
    path = folder / f"bench-{runs}.toml"
    path.write_text(SWEEP.format(runs=runs))
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(folder / name), json.dumps(options)],
                         check=True, capture_output=True, text=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=100_000)
    p.add_argument("--ratio-runs", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    print(describe())
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        folder = Path(tmp)
        sweep_once(folder, 200, "warm")  # numba's cache filled before anything is timed

        r = sweep_once(folder, args.runs, "big") if args.runs else None
        print("1. skipped (--runs 0)") if r is None else print(f"1. in-process, {r['count']} runs of paper-kinematic (metrics only, chunks of 1000): "
              f"{r['wall']:.1f} s (target < 150 s for 1e5), {r['count'] / r['wall']:.0f} runs/s, "
              f"{r['count'] * STEPS / r['wall']:.3g} robot-steps/s, peak memory {r['peak'] / 2**30:.2f} GiB "
              f"(target < 1.5 GiB), success {100 * r['success']:.1f} %")  # fmt: skip

        here = [sweep_once(folder, args.ratio_runs, "here")["wall"] for _ in range(args.repeats)]
        dask = [sweep_once(folder, args.ratio_runs, "dask", local_cluster=2)["wall"] for _ in range(args.repeats)]
        h, d = statistics.median(here), statistics.median(dask)
        print(f"2. {args.ratio_runs} runs, median of {args.repeats}: in-process {h:.1f} s "
              f"({args.ratio_runs / h:.0f} runs/s), LocalCluster(2 x 1 thread) {d:.1f} s "
              f"({args.ratio_runs / d:.0f} runs/s): ratio {h / d:.2f} (target >= 0.85)")  # fmt: skip

        hashes = {}
        for label, name, options in (("in-process, chunks of 1000", "h1", {}),
                                     ("in-process, chunks of 333", "h2", {"chunk_size": 333}),
                                     ("--jobs 2, chunks of 500", "h3", {"jobs": 2, "chunk_size": 500}),
                                     ("--local-cluster 2, chunks of 250", "h4", {"local_cluster": 2, "chunk_size": 250})):  # fmt: skip
            sweep_once(folder, 2000, name, **options)
            hashes[label] = hashlib.sha256((folder / name / "results.csv").read_bytes()).hexdigest()
        same = len(set(hashes.values())) == 1
        print(f"3. 2000 runs, SHA-256 of results.csv: {'all equal' if same else 'DIFFER'}")
        for label, h in hashes.items():
            print(f"   {h[:16]}  {label}")
    os.sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()
