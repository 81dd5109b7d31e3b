"""Benchmark of ``varipole sweep``: the batch loop, in-process / ``--jobs 2`` / Dask throughput side by side, bit identity.

Run from the repository root (not part of the test suite; needs pyarrow, dask[distributed]; numba for the
loop comparison)::

    python benchmarks/bench_sweep.py [--runs 100000] [--ratio-runs 10000] [--repeats 3]

(``--runs 0`` skips part 2; ``--ratio-runs 0`` part 3.)

1. The kinematic loop on a batch of 10^4 robots (2 s at 1 kHz), ``--repeats``
   times, medians: robot-steps/s of the C loop on every core and of numba's
   parallel loop (target >= 3e7 on two cores), with the load, and per
   CPU-second of the whole call (what a core does, however busy the machine).
2. A ``--runs`` sweep of ``paper-kinematic`` (20 s at 1 kHz, metrics only,
   random start offset and heading: one batch call per chunk of 1000 runs)
   in-process, in a fresh process: wall time, runs/s, robot-steps/s and the
   process's peak resident memory (targets: 1e5 runs under 150 s, under 1.5 GB).
3. A ``--ratio-runs`` sweep in-process, with ``--jobs 2`` and on a Dask
   ``LocalCluster`` of 2 single-threaded workers (127.0.0.1), ``--repeats``
   times each, interleaved, medians side by side: runs/s, each over the
   in-process one (target for the cluster >= 0.85; its figure includes
   starting it), the driving process's peak memory and the largest worker's.
4. The results of in-process, ``--jobs 2`` and ``--local-cluster 2`` and of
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
                  "children": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024,
                  "count": summary["count"], "success": summary["success_rate"]}))
"""

STEPS = 20_000  # paper-kinematic: 20 s at dt = 1 ms


def sweep_once(folder: Path, runs: int, name: str, **options) -> dict:
    path = folder / f"bench-{runs}.toml"
    path.write_text(SWEEP.format(runs=runs))
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(folder / name), json.dumps(options)],
                         check=True, capture_output=True, text=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


LOOP = """
import json, sys, time
import numpy as np
from varipole.models import KinematicPlant
from varipole.scenarios import builtin
from varipole.simulation import simulate
backend, repeats = sys.argv[1], int(sys.argv[2])
sc = builtin("paper-kinematic")
y0, c0 = sc.initial_state()
ys = y0 + np.random.default_rng(0).normal(0, 0.02, (10_000, 3))
simulate(KinematicPlant(), sc.controller(), ys, c0, duration=0.01, sample_dt=0.01, backend=backend)  # warm up
rates, per_cpu = [], []
for _ in range(repeats):
    cpu = time.process_time()
    r = simulate(KinematicPlant(), sc.controller(), ys, c0, duration=2.0, sample_dt=0.1, backend=backend)
    rates.append(10_000 * 2000 / r.wall_time)
    per_cpu.append(10_000 * 2000 / (time.process_time() - cpu))  # the whole call's CPU time, every thread
print(json.dumps([rates, per_cpu]))
"""


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def loop_rates(backend: str, repeats: int) -> list[list[float]]:
    out = subprocess.run([sys.executable, "-c", LOOP, backend, str(repeats)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=100_000)
    p.add_argument("--ratio-runs", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    print(describe())
    print(f"1. kinematic loop, 10^4 robots, 2 s at 1 kHz, median of {args.repeats} ({load()}):")
    for backend, label in (("c", "C, every core"), ("numba", "numba, parallel")):
        try:
            rates, per_cpu = loop_rates(backend, args.repeats)
        except subprocess.CalledProcessError as exc:
            print(f"   {label:<16} failed: {exc.stderr.strip().splitlines()[-1]}")
            continue
        print(f"   {label:<16} {statistics.median(rates):.3g} robot-steps/s (runs {', '.join(f'{r:.3g}' for r in rates)}; "
              f"target >= 3e7 on two cores), {statistics.median(per_cpu):.3g} per CPU-second (a busy machine "
              "lends fewer than two cores; this figure does not depend on how many)")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        folder = Path(tmp)
        sweep_once(folder, 200, "warm")  # caches filled before anything is timed

        if args.runs:
            before = load()
            r = sweep_once(folder, args.runs, "big")
            print(f"2. in-process, {r['count']} runs of paper-kinematic (metrics only, chunks of 1000; {before} before, "
                  f"{load()} after): {r['wall']:.1f} s (target < 150 s for 1e5), {r['count'] / r['wall']:.0f} runs/s, "
                  f"{r['count'] * STEPS / r['wall']:.3g} robot-steps/s, peak memory {r['peak'] / 2**30:.2f} GiB "
                  f"(target < 1.5 GiB), success {100 * r['success']:.1f} %")  # fmt: skip
        else:
            print("2. skipped (--runs 0)")

        if args.ratio_runs:
            backends = (("in-process", {}), ("--jobs 2", {"jobs": 2}), ("--local-cluster 2", {"local_cluster": 2}))
            walls: dict[str, list[float]] = {label: [] for label, _ in backends}
            peaks: dict[str, list[tuple[int, int]]] = {label: [] for label, _ in backends}
            before = load()
            for _ in range(args.repeats):  # interleaved: a change of load touches every backend alike
                for label, options in backends:
                    r = sweep_once(folder, args.ratio_runs, "ratio", **options)
                    walls[label].append(r["wall"])
                    peaks[label].append((r["peak"], r["children"]))
            print(f"3. {args.ratio_runs} runs, median of {args.repeats} ({before} before, {load()} after):")
            here = statistics.median(walls["in-process"])
            for label, _ in backends:
                w = statistics.median(walls[label])
                peak, children = max(peaks[label])
                target = " (target >= 0.85)" if "cluster" in label else ""
                print(f"   {label:<18} {w:7.1f} s  {args.ratio_runs / w:6.0f} runs/s  ratio {here / w:.2f}{target}  "
                      f"peak {peak / 2**30:.2f} GiB (children {children / 2**30:.2f} GiB)  "
                      f"walls {', '.join(f'{x:.1f}' for x in walls[label])}")  # fmt: skip
        else:
            print("3. skipped (--ratio-runs 0)")

        hashes = {}
        for label, name, options in (("in-process, chunks of 1000", "h1", {}),
                                     ("in-process, chunks of 333", "h2", {"chunk_size": 333}),
                                     ("--jobs 2, chunks of 500", "h3", {"jobs": 2, "chunk_size": 500}),
                                     ("--local-cluster 2, chunks of 250", "h4", {"local_cluster": 2, "chunk_size": 250})):  # fmt: skip
            sweep_once(folder, 2000, name, **options)
            hashes[label] = hashlib.sha256((folder / name / "results.csv").read_bytes()).hexdigest()
        same = len(set(hashes.values())) == 1
        print(f"4. 2000 runs, SHA-256 of results.csv: {'all equal' if same else 'DIFFER'}")
        for label, h in hashes.items():
            print(f"   {h[:16]}  {label}")
    os.sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()
