"""Solve-time benchmark of the ``mpc`` law (not a test; issue 8: "p99 at most 5 ms at the
default horizon").

Usage (from the repository root)::

    python -m benchmarks.mpc_solve                       # explore#0 and jog#0, 30 s each
    python -m benchmarks.mpc_solve --seconds 60 --walks sudden-stop#0
    python -m benchmarks.mpc_solve --horizons 1.0 1.5 2.0 --json out.json

Each walk runs ``simulate`` with the MPC on the ``prototype`` profile at the bench's 250 Hz,
the solver updating at 50 Hz; every solve's wall time is recorded (``MpcController.stats``).
The baseline, measured in the same run on the same problems (after the simulation, so that
IPOPT's allocations put no garbage-collector pause into the real-time iteration's timing):
every tenth update's NLP, from the same start and parameters, solved to convergence by IPOPT
(the "plain MPC" the issue measured at 18-34 ms median): the ratio of the two medians and
p99s is what the real-time iteration buys, whatever the machine's speed.  Also printed: each
run's cost (the benchmark's), deadline misses (a solve longer than 20 ms), failures and
fallback cycles.

Shared machines are noisy: compare the ratios, and the load average printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np


def _walk(spec: str, seconds: float) -> Any:
    from cybercarpet.scenarios import get_scenario

    name, _, seed = spec.partition("#")
    w = get_scenario(name, seed=int(seed or 0))
    return type(w)(w.name, w.table, min(seconds, w.duration_s), w.description)


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x) * 1e3, q)) if x else float("nan")


def run_one(walk_spec: str, seconds: float, horizon_s: float, intervals: int) -> dict[str, Any]:
    import casadi as ca

    from cybercarpet.analysis.bench import START
    from cybercarpet.analysis.metrics import felt_metrics
    from cybercarpet.control.predictive import MpcLaw
    from cybercarpet.simulation import simulate

    law = MpcLaw(horizon_s=horizon_s, intervals=intervals)
    ctl = law.build(rate_hz=250.0, platform="prototype")
    pr = ctl.problem
    ipopt = ca.nlpsol("plain", "ipopt", pr.nlp, {"print_time": 0, "ipopt.print_level": 0,
                                                  "ipopt.sb": "yes"})  # fmt: skip
    problems: list[tuple[np.ndarray, np.ndarray]] = []
    real_solve = pr.solve

    def solve(z0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, str]:
        problems.append((z0.copy(), p.copy()))  # every update's problem, for the baseline
        return real_solve(z0, p)

    pr.solve = solve  # type: ignore[method-assign]
    t0 = time.perf_counter()
    res = simulate(_walk(walk_spec, seconds), ctl, start=START, platform="prototype")
    wall = time.perf_counter() - t0
    # the baseline after the run (IPOPT's allocations during it would put garbage-collector
    # pauses into the real-time iteration's timing): every tenth update's problem
    baseline: list[float] = []
    for z0, p in problems[9::10]:
        t1 = time.perf_counter()
        ipopt(x0=z0, p=p, lbx=pr.lbx, ubx=pr.ubx, lbg=pr.lbg, ubg=pr.ubg)
        baseline.append(time.perf_counter() - t1)
    times = ctl.stats.solve_times_s
    s = ctl.stats.summary()
    return {
        "walk": walk_spec, "seconds": seconds, "horizon_s": horizon_s, "intervals": intervals,
        "solves": s["solves"], "rti_ms": {q: _pct(times, q) for q in (50, 90, 99, 100)},
        "ipopt_ms": {q: _pct(baseline, q) for q in (50, 90, 99, 100)},
        "ratio_median": _pct(baseline, 50) / _pct(times, 50),
        "ratio_p99": _pct(baseline, 99) / _pct(times, 99),
        "deadline_misses": s["deadline_misses"], "failures": s["failures"],
        "fallback_cycles": s["fallback_cycles"], "cost": felt_metrics(res.data)["cost"],
        "wall_s": wall,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--walks", nargs="+", default=["explore#0", "jog#0"])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--horizons", type=float, nargs="+", default=[1.5])
    ap.add_argument("--intervals", type=int, default=15)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for h in args.horizons:
        for w in args.walks:
            r = run_one(w, args.seconds, h, args.intervals)
            rows.append(r)
            q, b = r["rti_ms"], r["ipopt_ms"]
            print(f"{w:14s} horizon {h:g} s / {r['intervals']} intervals: {r['solves']} solves, "
                  f"RTI median {q[50]:.2f} p90 {q[90]:.2f} p99 {q[99]:.2f} max {q[100]:.2f} ms; "
                  f"IPOPT (baseline) median {b[50]:.1f} p99 {b[99]:.1f} ms; ratio median "
                  f"x{r['ratio_median']:.1f}, p99 x{r['ratio_p99']:.1f}; misses "
                  f"{r['deadline_misses']}, failures {r['failures']}, fallback cycles "
                  f"{r['fallback_cycles']}; cost {r['cost']:.3f}", flush=True)  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
