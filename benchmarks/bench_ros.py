"""Benchmark of the ROS 2 nodes over DDS on the loopback interface, in one run.

Run from the repository root (not part of the test suite; needs the ``ros`` extra)::

    python benchmarks/bench_ros.py [--seconds 60] [--scenarios paper-kinematic,paper-dynamic]

1. Lockstep: ``varipole ros control`` as its own process, the simulated robot
   (:class:`varipole.ros.sim.SimNode`, lockstep) in this one, each scenario at
   50 Hz; the largest difference of the tracking error from the in-process
   sampled run (``simulate`` at 50 Hz, no delay), and the cycles per second.
   Target: 1e-9 m.
2. Real time: ``varipole ros control`` and ``varipole ros sim`` as two
   processes at 100 Hz for ``--seconds``; from their summaries, the missed
   and late cycles, the odometry -> command latency (the odometry's source
   timestamp to the command written, in the controller) median and p99, and
   the sim's round trip. Targets: no missed cycle, median under 0.5 ms, p99
   under 2 ms.

3. The wire's floor: the same round trip (Odometry out, Twist back, 100 Hz)
   against a bare echo process that computes nothing, so the figures of 2.
   can be read against what DDS and the scheduler cost on this machine.

Everything runs on a random DDS domain with Cyclone DDS restricted to ``lo``.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _machine import describe

from varipole.ros.wire import LOOPBACK_CONFIG

os.environ["CYCLONEDDS_URI"] = LOOPBACK_CONFIG  # before any participant of this process
SRC = str(Path(__file__).resolve().parents[1] / "src")
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))


def node(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "varipole", "ros", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)  # fmt: skip


def finish(proc: subprocess.Popen, timeout: float) -> str:
    """The node's output once it ended; after ``timeout`` it gets SIGTERM (it still prints its summary)."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"a node failed ({proc.returncode}): {err.strip()}")
    return out


def lockstep(name: str) -> tuple[float, float, int]:
    """``(max |Δe| m, cycles per second, missed)`` of one scenario at 50 Hz."""
    from varipole import scenarios
    from varipole.ros._node import NodeOptions
    from varipole.ros.sim import SimNode

    sc = scenarios.builtin(name)
    domain = random.SystemRandom().randrange(1, 233)
    ctrl = node("control", name, "--domain", str(domain), "--rate", "50")
    try:
        sim = SimNode(sc, NodeOptions(domain=domain, rate=50.0, timeout=10.0), lockstep=True)
        start = time.perf_counter()
        result = sim.run()
        wall = time.perf_counter() - start
    finally:
        finish(ctrl, 30)
    ref = replace(sc, control=replace(sc.control, rate=50.0)).simulate()
    idx = np.searchsorted(ref.t, result.t - 1e-9)
    return float(np.abs(ref.position_error[idx] - result.error).max()), len(result.u) / wall, result.missed


def real_time(name: str, seconds: float) -> dict[str, float]:
    domain = str(random.SystemRandom().randrange(1, 233))
    common = ["--domain", domain, "--rate", "100", "--duration", str(seconds)]
    ctrl = node("control", name, *common)
    sim = node("sim", name, *common)
    sim_out = finish(sim, seconds + 60)
    ctrl_out = finish(ctrl, 30)
    number = r"([-+0-9.e]+|nan)"
    c = re.search(rf"(\d+) cycles, (\d+) dropped.*latency median {number} ms p99 {number} ms", ctrl_out)
    s = re.search(rf"(\d+) cycles, (\d+) missed, (\d+) late.*round trip median {number} ms p99 {number} ms", sim_out)
    if not (c and s):
        raise SystemExit(f"unexpected summaries:\n{ctrl_out}{sim_out}")
    return {"cycles": int(s[1]), "missed": int(s[2]), "late": int(s[3]), "dropped": int(c[2]),
            "median": float(c[3]), "p99": float(c[4]), "rt_median": float(s[4]), "rt_p99": float(s[5])}  # fmt: skip


def echo(domain: int, seconds: float) -> None:
    """The bare echo process: each Odometry taken is answered by a zero Twist."""
    from varipole.ros import messages as m
    from varipole.ros.wire import Participant

    p = Participant(domain)
    reader, writer = p.reader("/odom", m.Odometry, "odometry"), p.writer("/cmd_vel", m.Twist)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        p.wait(0.1)
        for _ in reader.take(8):
            writer.write(m.Twist())


def floor(seconds: float) -> tuple[float, float]:
    """Round trip median and p99 (ms) against the bare echo process, at 100 Hz."""
    from varipole.ros import messages as m
    from varipole.ros.wire import Participant, matched

    domain = random.SystemRandom().randrange(1, 233)
    proc = subprocess.Popen([sys.executable, __file__, "--echo", str(domain), "--seconds", str(seconds + 30)],
                            env=ENV)  # fmt: skip
    try:
        p = Participant(domain)
        writer, reader = p.writer("/odom", m.Odometry), p.reader("/cmd_vel", m.Twist)
        end = time.monotonic() + 30
        while not (matched(writer) and matched(reader)) and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.2)
        trips, start = [], time.monotonic()
        for k in range(int(seconds * 100)):
            time.sleep(max(0.0, start + 0.01 * k - time.monotonic()))
            sent = time.perf_counter_ns()
            writer.write(m.Odometry())
            while not reader.take(8):
                p.wait(1.0)
            trips.append(time.perf_counter_ns() - sent)
    finally:
        proc.kill()
        proc.wait()
    arr = np.array(trips) * 1e-6
    return float(np.median(arr)), float(np.percentile(arr, 99))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=60.0, help="length of each real-time run (default 60)")
    p.add_argument("--scenarios", default="paper-kinematic,paper-dynamic")
    p.add_argument("--echo", type=int, metavar="DOMAIN", help=argparse.SUPPRESS)  # the bare echo process of 3.
    args = p.parse_args()
    if args.echo is not None:
        return echo(args.echo, args.seconds)
    names = args.scenarios.split(",")
    print(describe())
    print("1. lockstep at 50 Hz, control and sim as two processes (target max |de| <= 1e-9 m)")
    for name in names:
        diff, rate, missed = lockstep(name)
        print(f"   {name:<16} max |de| {diff:.2e} m ({'holds' if diff <= 1e-9 else 'MISSED'}), "
              f"{rate:.0f} cycles/s, missed {missed}")  # fmt: skip
    print(f"2. real time at 100 Hz for {args.seconds:g} s (targets: no missed cycle, median < 0.5 ms, p99 < 2 ms)")
    for name in names:
        r = real_time(name, args.seconds)
        ok = r["missed"] == 0 and r["median"] < 0.5 and r["p99"] < 2.0
        print(f"   {name:<16} {r['cycles']} cycles, missed {r['missed']}, late {r['late']}, dropped {r['dropped']}; "
              f"odometry -> command median {r['median']:.3f} ms, p99 {r['p99']:.3f} ms; "
              f"round trip median {r['rt_median']:.3f} ms, p99 {r['rt_p99']:.3f} ms ({'holds' if ok else 'MISSED'})")
        rt_median = r["rt_median"]
    median, p99 = floor(min(args.seconds, 20.0))
    print(f"3. the wire's floor, a bare echo at 100 Hz: round trip median {median:.3f} ms, p99 {p99:.3f} ms; "
          f"the nodes' round trip is {rt_median / median:.2f} x the floor (median, last scenario)")


if __name__ == "__main__":
    main()
