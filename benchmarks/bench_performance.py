"""Performance benchmark: one table, every figure measured in this run (medians over repeats).

Run from the repository root (not part of the test suite)::

    pip install control          # python-control, the peer of section 1
    python benchmarks/bench_performance.py [--repeats 5] [--quick]

1. ``paper-kinematic`` and ``paper-dynamic`` (20 s, 1 kHz): varipole's RK4
   (the default backend, which a fresh process picks: the C extension; numba
   beside it) against scipy ``solve_ivp`` (DOP853, rtol 1e-9) and
   python-control ``input_output_response`` (plant and controller as
   interconnected nonlinear I/O systems, same solver settings) on the same
   closed loop, each with its error against the analytic solution of the
   designed error equation, and the time ratios: of the medians, and paired
   (each peer run timed between two of varipole's, median of the ratios: a
   shared machine's speed drifts between one median and the next). A target
   counts as met when both are. Beside them, varipole's run each time after
   50 ms asleep (a single call in an interactive session: on a shared virtual
   machine idle cores come back slowly, and a run of a few milliseconds
   feels that where the peers' long runs do not).
   The peers' right-hand sides are written for them in plain Python with the
   paper's gains (closed form for order 2, a 3 x 3 Cramer solve for order 3),
   as a user of those tools would.
2. Batch throughput: robot-steps per second for 1, 100, 10^4 and 10^5
   robots simulated together (kinematic loop, compiled, both cores).
3. The cost of one control-law call from Python, per controller: the numpy
   law on one robot, and the compiled law (``Controller.compiled_law``): the
   default (the C extension), and numba's, checked and unchecked; the mean
   over 10^4 calls, median of repeats.
4. Whole-process times and peak memory of ``varipole run paper-kinematic``
   and ``paper-dynamic``, without and with figures, with the default backend
   (``auto``), as the first run of a fresh clone (a copy of the package
   without its bytecode cache, and an empty ``NUMBA_CACHE_DIR``) and as a
   later one, beside ``--backend numba`` and ``--backend numpy``; and
   ``python -c "import varipole"``. ``PYTHONDONTWRITEBYTECODE`` is removed
   from the children's environment (a user's shell does not set it).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import describe, median_time  # noqa: E402
from bench_paper import analytic_error  # noqa: E402

from varipole.scenarios import builtin  # noqa: E402


# --- the paper's closed loops written plainly, for the peers ------------------------


def _reference(t: float):
    xd = np.array([3.75e-4 * t**3 - 1.125e-2 * t**2 + 0.15 * t, -3e-4 * t**3 + 9e-3 * t**2])
    d1 = np.array([1.125e-3 * t**2 - 2.25e-2 * t + 0.15, -9e-4 * t**2 + 1.8e-2 * t])
    d2 = np.array([2.25e-3 * t - 2.25e-2, -1.8e-3 * t + 1.8e-2])
    d3 = np.array([2.25e-3, -1.8e-3])
    return xd, d1, d2, d3


def _gains2(t: float):
    a = 1 + t / 4
    return 2 * a * a, 2 * a - 0.25 / a


def _gains3(t: float):
    """The order-3 gains of the paper's poles, solved in plain Python as a peer's user would (METHOD §3).

    Rows ``α1 + α2 ρk + α3 (ρk² + ρk') = -(ρk³ + 3 ρk ρk' + ρk'')`` for
    ``ρ1,2 = (1 + t/4)(-1 ± i)`` and ``ρ3 = -2 - t/4``, by Cramer's rule.
    """
    a = 1 + t / 4
    rows = []
    for rho, d1 in ((a * (-1 + 1j), 0.25 * (-1 + 1j)), (a * (-1 - 1j), 0.25 * (-1 - 1j)), (-2 - t / 4 + 0j, -0.25)):
        rows.append((1.0, rho, rho * rho + d1, -(rho**3 + 3 * rho * d1)))  # ρ'' = 0

    def det(m):
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))  # fmt: skip

    M = [r[:3] for r in rows]
    d = det(M)
    return tuple((det([[r[3] if j == col else r[j] for j in range(3)] for r in rows]) / d).real for col in range(3))


def kinematic_law(t, x, y, th, v):
    xd, d1, d2, _ = _reference(t)
    a1, a2 = _gains2(t)
    c, s = math.cos(th), math.sin(th)
    ux = d2[0] - a1 * (x - xd[0]) - a2 * (v * c - d1[0])
    uy = d2[1] - a1 * (y - xd[1]) - a2 * (v * s - d1[1])
    return ux * c + uy * s, (uy * c - ux * s) / v if v else 0.0  # u1 = v', omega


def kinematic_rhs(t, s):
    x, y, th, v = s
    u1, w = kinematic_law(t, x, y, th, v)
    return [v * math.cos(th), v * math.sin(th), w, u1]


_P = None


def dynamic_parts(t, s):
    global _P
    if _P is None:
        from varipole.models import RobotParams

        _P = RobotParams()
    p = _P
    x, y, th, v, w, a = s
    xd, d1, d2, d3 = _reference(t)
    al = _gains3(t)
    c, sn = math.cos(th), math.sin(th)
    z1 = (v * c, v * sn)
    z2 = (a * c - v * w * sn, a * sn + v * w * c)
    ux = d3[0] - al[0] * (x - xd[0]) - al[1] * (z1[0] - d1[0]) - al[2] * (z2[0] - d2[0])
    uy = d3[1] - al[0] * (y - xd[1]) - al[1] * (z1[1] - d1[1]) - al[2] * (z2[1] - d2[1])
    r1 = ux + 2 * a * w * sn + v * w * w * c
    r2 = uy - 2 * a * w * c + v * w * w * sn
    # (python-control evaluates the loop once with zero outputs before the first step: avoid 0/0 there)
    w1, u2 = c * r1 + sn * r2, (c * r2 - sn * r1) / v if v else 0.0
    j = p.mass * p.com_offset**2 + p.inertia
    A1, A2 = p.com_offset * w * w, -p.com_offset * p.mass * w * v / j
    tot = 0.5 * p.mass * p.wheel_radius * (a - A1)
    dif = 0.5 * p.wheel_radius * j / p.half_track * (u2 - A2)
    return (tot + dif, tot - dif), w1, p


def dynamic_plant(s, tau, p):
    x, y, th, v, w = s[:5]
    j = p.mass * p.com_offset**2 + p.inertia
    dv = p.com_offset * w * w + (tau[0] + tau[1]) / (p.mass * p.wheel_radius)
    dw = -p.com_offset * p.mass * w * v / j + p.half_track * (tau[0] - tau[1]) / (p.wheel_radius * j)
    return [v * math.cos(th), v * math.sin(th), w, dv, dw]


def dynamic_rhs(t, s):
    tau, w1, p = dynamic_parts(t, s)
    return dynamic_plant(s, tau, p) + [w1]


def initial(sc) -> list[float]:
    i = sc.initial
    if sc.model == "kinematic":
        return [i["x"], i["y"], i["theta"], i["v"]]
    return [i["x"], i["y"], i["theta"], i["v"], i["omega"], i["a"]]


def scipy_run(sc, rtol=1e-9):
    from scipy.integrate import solve_ivp

    t_eval = np.linspace(0, sc.duration, round(sc.duration / sc.sample_dt) + 1)
    rhs = kinematic_rhs if sc.model == "kinematic" else dynamic_rhs
    sol = solve_ivp(rhs, (0, sc.duration), initial(sc), method="DOP853", t_eval=t_eval, rtol=rtol, atol=1e-12)
    return t_eval, sol.y[:2].T


def control_run(sc, rtol=1e-9):
    import control as ct

    t_eval = np.linspace(0, sc.duration, round(sc.duration / sc.sample_dt) + 1)
    if sc.model == "kinematic":
        plant = ct.nlsys(lambda t, x, u, params: [u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[1]],
                         lambda t, x, u, params: x, inputs=["v", "w"], outputs=["x", "y", "th"],
                         states=3, name="plant")  # fmt: skip

        def cupd(t, c, u, params):
            return [kinematic_law(t, u[0], u[1], u[2], c[0])[0]]

        def cout(t, c, u, params):
            return [c[0], kinematic_law(t, u[0], u[1], u[2], c[0])[1]]

        ctrl = ct.nlsys(cupd, cout, inputs=["x", "y", "th"], outputs=["v", "w"], states=1, name="ctrl")
        x0 = initial(sc)
    else:
        def pupd(t, x, u, params):
            return dynamic_plant(x, u, _P_or_default())

        plant = ct.nlsys(pupd, lambda t, x, u, params: x, inputs=["tr", "tl"],
                         outputs=["x", "y", "th", "v", "w"], states=5, name="plant")  # fmt: skip

        def cupd(t, c, u, params):
            return [dynamic_parts(t, list(u) + [c[0]])[1]]

        def cout(t, c, u, params):
            return list(dynamic_parts(t, list(u) + [c[0]])[0])

        ctrl = ct.nlsys(cupd, cout, inputs=["x", "y", "th", "v", "w"], outputs=["tr", "tl"], states=1, name="ctrl")
        x0 = initial(sc)
    sys_cl = ct.interconnect([plant, ctrl], inplist=[], outlist=["plant.x", "plant.y"], outputs=["x", "y"])
    resp = ct.input_output_response(sys_cl, t_eval, 0, x0, solve_ivp_method="DOP853",
                                    solve_ivp_kwargs={"rtol": rtol, "atol": 1e-12})  # fmt: skip
    return t_eval, resp.outputs.T


def _P_or_default():
    from varipole.models import RobotParams

    return RobotParams()


def _after_rest(fn, rest: float = 0.05) -> float:
    """Wall time of ``fn()`` in s after ``rest`` s asleep (the cores idle before it, as between a user's calls)."""
    time.sleep(rest)
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _busy(fn, seconds: float = 0.2) -> None:
    """Call ``fn()`` back to back for ``seconds`` (idle cores take a while to come back to speed)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        fn()


def section1(repeats: int) -> dict[str, dict[str, tuple[float, float]]]:
    print("\n1. Paper scenarios, 20 s (median wall time; error = max |e - e_ode| in m; ratio = time / varipole;\n"
          "   paired = the median over the peer's runs of its time / varipole's just before and after it, median of 3 each)")
    print(f"{'scenario':<16} {'engine':<38} {'time s':>9} {'ratio':>8} {'paired':>8} {'error m':>10}")
    ratios: dict[str, dict[str, float]] = {}
    default, rested = {}, {}
    for name in ("paper-kinematic", "paper-dynamic"):  # the default first: in a process that has not loaded numba
        sc = builtin(name)
        sc.simulate()
        default[name] = median_time(sc.simulate, repeats)
    for name in ("paper-kinematic", "paper-dynamic"):  # after the medians: the rests leave the cores cold
        sc = builtin(name)
        rested[name] = statistics.median(_after_rest(sc.simulate) for _ in range(max(repeats, 9)))
        _busy(sc.simulate)  # warm again for what is timed next
    for name in ("paper-kinematic", "paper-dynamic"):
        ratios[name] = {}
        sc = builtin(name)
        med, res = default[name]
        sc.simulate(backend="numba")  # compile or load from cache, outside the timing
        numba_time, _ = median_time(lambda: sc.simulate(backend="numba"), repeats)
        err = np.abs(res.position_error - analytic_error(sc, res.t)).max()
        print(f"{name:<16} {'varipole rk4 1 kHz (' + res.info['backend'] + ', the default)':<38} {med:>9.4f} {1.0:>8.1f}"
              f" {'':>8} {err:>10.1e}")
        print(f"{name:<16} {'  the same, each after 50 ms asleep':<38} {rested[name]:>9.4f} {rested[name] / med:>8.1f}")
        print(f"{name:<16} {'varipole rk4 1 kHz (numba)':<38} {numba_time:>9.4f} {numba_time / med:>8.1f}")
        for label, fn in (("scipy solve_ivp DOP853 rtol 1e-9", scipy_run), ("python-control i/o DOP853 rtol 1e-9", control_run)):
            try:
                reps = max(1, repeats // 2) if "control" in label else repeats
                times, pairs = [], []
                for _ in range(reps):  # a shared machine's speed drifts: each peer run between two of varipole's
                    before, _ = median_time(sc.simulate, 3)
                    peer, (t, xy) = median_time(lambda fn=fn: fn(sc), 1)
                    after, _ = median_time(sc.simulate, 3)
                    times.append(peer)
                    pairs.append(peer / (0.5 * (before + after)))
            except ImportError:
                print(f"{name:<16} {label:<38} {'(not installed)':>9}")
                continue
            m2, paired = statistics.median(times), statistics.median(pairs)
            e = np.abs(xy - np.stack([sc.trajectory(t)[:, 0], sc.trajectory(t)[:, 1]], -1) - analytic_error(sc, t)).max()
            print(f"{name:<16} {label:<38} {m2:>9.4f} {m2 / med:>8.1f} {paired:>8.1f} {e:>10.1e}")
            ok = e >= err  # equal or better accuracy
            ratios[name][label.split()[0]] = (m2 / med, paired) if ok else (float("nan"), float("nan"))
    return ratios


def section2(repeats: int, quick: bool) -> dict[int, float]:
    from varipole.models import KinematicPlant

    print("\n2. Batch throughput, kinematic loop, compiled, 2 s at 1 kHz (robot-steps per second)")
    sc = builtin("paper-kinematic")
    ctrl = sc.controller()
    y0, c0 = sc.initial_state()
    rng = np.random.default_rng(0)
    sizes = (1, 100, 10_000) if quick else (1, 100, 10_000, 100_000)
    from varipole.simulation import simulate

    rates = {}
    for n in sizes:
        ys = y0 + rng.normal(0, 0.02, (n, 3)) if n > 1 else y0
        duration = 2.0
        simulate(KinematicPlant(), ctrl, ys, c0, duration=0.01, sample_dt=0.01, backend="numba")  # warm up
        med, res = median_time(
            lambda: simulate(KinematicPlant(), ctrl, ys, c0, duration=duration, sample_dt=0.1, backend="numba"),
            repeats if n <= 10_000 else 1,
        )
        rates[n] = n * duration / 1e-3 / med
        print(f"{n:>8} robots  {rates[n]:>14.3e} robot-steps/s   ({med:.3f} s)")
    return rates


def _controllers():
    from varipole.baselines import baseline_suite

    for name, ny in (("paper-kinematic", 3), ("paper-dynamic", 5)):
        sc = builtin(name)
        y0, _ = sc.initial_state()
        for label, ctrl in baseline_suite(sc).items():
            yield f"{sc.model} {label}", ctrl, y0, ctrl.initial_state(y0), ny


def per_call(fn, calls: int = 10_000, repeats: int = 7) -> float:
    """Median over repeats of the mean wall time of ``calls`` calls, µs (the timer read once per batch)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls)
    return statistics.median(times) * 1e6


def section3() -> dict[str, float]:
    print("\n3. One control-law call from Python, one robot, reference row precomputed (µs per call)")
    print(f"{'controller':<34} {'numpy law':>10} {'default':>10} {'numba':>10} {'unchecked':>10}")
    best: dict[str, float] = {}
    for label, ctrl, y0, c0, ny in _controllers():
        ref = ctrl.reference(1.0)
        c0 = np.ascontiguousarray(c0, dtype=float)
        default = ctrl.compiled_law(ny)  # the C extension's where built
        checked, unchecked = ctrl.compiled_law(ny, backend="numba"), ctrl.compiled_law(ny, checked=False, backend="numba")
        row = [per_call(lambda: ctrl.law(ref, y0, c0), calls=1000), per_call(lambda: default(ref, y0, c0)),
               per_call(lambda: checked(ref, y0, c0)), per_call(lambda: unchecked(ref, y0, c0))]  # fmt: skip
        best[label] = row[1]
        print(f"{label:<34} {row[0]:>10.2f} {row[1]:>10.3f} {row[2]:>10.3f} {row[3]:>10.3f}")
    return best


def _whole_process(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall time (s) and peak resident memory (MiB, by GNU time: a forked child's own figure counts its parent's)."""
    timer = ["/usr/bin/time", "-f", "%M"] if os.path.exists("/usr/bin/time") else []
    start = time.perf_counter()
    proc = subprocess.run(timer + cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr}")
    return wall, (int(proc.stderr.split()[-1]) / 1024 if timer else math.nan)


def _fresh_copy(tmp: str, k: int) -> str:
    """A copy of the installed package with no bytecode cache: what a fresh clone imports the first time."""
    import shutil

    import varipole

    target = os.path.join(tmp, f"fresh{k}")
    shutil.copytree(Path(varipole.__file__).parent, os.path.join(target, "varipole"),
                    ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
    return target


def section4(repeats: int) -> dict[str, float]:
    print("\n4. Whole-process times (median of repeats) and peak memory; 'first' = the first run of a fresh clone "
          "(no bytecode cache of varipole, an empty numba cache), 'warm' = a later run")
    exe = [sys.executable]
    base = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = ["--overwrite", "--out", os.path.join(tmp, "o")]
        cases = [("python -c 'import varipole'", ["-c", "import varipole"], repeats)]
        for name in ("paper-kinematic", "paper-dynamic"):
            run = ["-m", "varipole", "run", name]
            cases += [(f"run {name} --no-plots", run + ["--no-plots"] + out, repeats),
                      (f"run {name} figures", run + out, repeats),
                      (f"run {name} --no-plots --backend numba", run + ["--no-plots", "--backend", "numba"] + out, repeats),
                      (f"run {name} --no-plots --backend numpy", run + ["--no-plots", "--backend", "numpy"] + out, 1)]  # fmt: skip
        warm = {**base, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba")}
        count = 0
        for label, args, reps in cases:
            for cache in ("first", "warm"):
                if cache == "first" and "numpy" in label:
                    continue
                results = []
                for k in range(reps if cache == "warm" or "numba" not in label else 1):  # a numba compile: once
                    if cache == "warm":
                        env = warm
                        if k == 0:
                            _whole_process(exe + args, env)  # fill the caches
                    else:
                        count += 1
                        env = {**base, "NUMBA_CACHE_DIR": os.path.join(tmp, f"numba{count}"),
                               "PYTHONPATH": _fresh_copy(tmp, count)}  # fmt: skip
                    results.append(_whole_process(exe + args, env))
                wall = statistics.median(r[0] for r in results)
                mem = max(r[1] for r in results)
                times[f"{label} ({cache})"] = wall
                print(f"{label + ' (' + cache + ')':<56} {wall:>8.3f} s {mem:>8.0f} MiB   (n={len(results)})")
    return times


def targets(one, batch, call, process) -> None:
    """The issues' targets beside this run's figures (issue 12's where it raised them)."""
    print("\nTargets (this run)")
    goals = {"paper-kinematic": {"scipy": 20.0, "python-control": 300.0},
             "paper-dynamic": {"scipy": 40.0, "python-control": 300.0}}  # fmt: skip
    for n, r in one.items():
        for peer, bound in goals[n].items():
            value, paired = r.get(peer, (math.nan, math.nan))
            label = f"vs {peer}, {n} (medians; paired)"
            met = "met" if min(value, paired) >= bound else "NOT met"  # both, to count as met
            print(f"{label:<52} {'>= ' + format(bound, 'g') + 'x':>9} {value:>10.1f}x {paired:>6.1f}x  {met}")
    if 10_000 in batch:
        r = batch[10_000]
        print(f"{'batch 10^4 robots, robot-steps/s':<52} {'>= 3e7':>9} {r:>11.3e}  {'met' if r >= 3e7 else 'NOT met'}")
    worst = max(call.values())
    print(f"{'slowest compiled law call (default), µs':<52} {'< 0.5':>9} {worst:>11.3f}  {'met' if worst < 0.5 else 'NOT met'}")
    for key, bound in process.items():
        if key.startswith("run") and "--backend" not in key:
            goal = 1.5 if "figures" in key else 0.5
            print(f"{key + ', s':<52} {'<= ' + format(goal, 'g'):>9} {bound:>11.3f}  {'met' if bound <= goal else 'NOT met'}")
    imp = process["python -c 'import varipole' (warm)"]
    print(f"{'import varipole, s':<52} {'< 0.25':>9} {imp:>11.3f}  {'met' if imp < 0.25 else 'NOT met'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip the 10^5-robot batch")
    args = ap.parse_args()
    print(describe())
    one = section1(args.repeats)
    batch = section2(args.repeats, args.quick)
    call = section3()
    process = section4(args.repeats)
    targets(one, batch, call, process)


if __name__ == "__main__":
    main()
