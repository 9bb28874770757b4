"""The issue-12 ratios in one process, each case alternated with the hand-written loop it is divided by.

``python benchmarks/ratios.py [--rounds 3] [--reps 9]``. ``make bench`` measures every key once,
one after another, so on a shared machine a burst of load lands on some keys and not on others;
here every round measures the hand-written loop and all cases back to back and prints the ratios
of that round (best of ``--reps``), so the ratios of a quiet round can be read off. The cases are
those of ``bench.py``: the paper's RR case, 23 time units, RK4 at most 1e-3 per step.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def best(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=9)
    args = ap.parse_args(argv)

    import nqcs
    from benchmarks import baselines as bl
    from benchmarks import user_arms as ua
    from nqcs.examples import robot_arms as ra

    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015, w_reading="eq-33")
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, max_step=1e-3)
    rk = dict(xp0=ra.XP0, xr0=ra.XR0, method="rk45", rtol=1e-6, atol=1e-9)
    cases = {"fast_s": (sysm, kw), "user_w_s": (ua.with_user_w(sysm), kw),
             "user_w_loops_s": (ua.with_user_w(sysm, ua.norm_w_loops), kw), "generic_user_s": (ua.all_user(sysm), kw),
             "rk45_s": (sysm, rk)}
    expected = bl.numba_loop(23.0)
    for name, (m, o) in cases.items():           # compile (or load) every kernel, check the decisions
        got = nqcs.simulate(m, 23.0, engine="fast", store="events", **o).transmissions.tolist()
        if name != "rk45_s" and got != list(expected):
            raise SystemExit(f"{name}: transmissions {got}, the hand-written loop {list(expected)}")
    from nqcs.kernels import driver

    call_kernel, kernel_s = driver._call_kernel, []

    def timed_kernel(*a):                        # the kernel alone, as simulate calls it
        t0 = time.perf_counter()
        out = call_kernel(*a)
        kernel_s.append(time.perf_counter() - t0)
        return out

    for r in range(args.rounds):
        hand = best(lambda: bl.numba_loop(23.0), args.reps)
        t = {}
        for k, (m, o) in cases.items():
            kernel_s.clear()
            driver._call_kernel = timed_kernel
            try:
                t[k] = best(lambda m=m, o=o: nqcs.simulate(m, 23.0, engine="fast", store="events", **o), args.reps)
            finally:
                driver._call_kernel = call_kernel
            if k == "fast_s":
                fast_kernel = min(kernel_s)
        print(f"round {r + 1}: handwritten_numba_s {hand * 1e3:.2f} ms; "
              f"fast/hand {t['fast_s'] / hand:.3f} (goal <= 1.3; the kernel alone {fast_kernel / hand:.3f}); "
              f"user_w/fast {t['user_w_s'] / t['fast_s']:.3f} (goal <= 1.2), loops {t['user_w_loops_s'] / t['fast_s']:.2f}; "
              f"generic/hand {t['generic_user_s'] / hand:.2f} (goal <= 2); "
              f"rk45 {t['rk45_s'] * 1e3:.2f} ms vs fast {t['fast_s'] * 1e3:.2f} ms", flush=True)


if __name__ == "__main__":
    main()
