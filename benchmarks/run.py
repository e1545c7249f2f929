"""Speed benchmark of cybercarpet against baselines timed in the same process run.

Usage (from the repository root)::

    python -m benchmarks.run            # full run, about two to three minutes
    python -m benchmarks.run --quick    # smoke test, a few seconds
    python -m benchmarks.run --json results.json
    python -m benchmarks.run --readme   # full run, then rewrite the README's speed table

Figures (see ``benchmarks/README.md``):

1. single run -- ``simulate`` of the 16 s ``square`` scenario at 1 kHz with the default
   controller, wall time per call after warm-up, against scipy ``solve_ivp``, python-control
   and a pure-Python RK4 loop of the same closed loop (results cross-checked);
2. live-loop step -- ``Controller.step`` and ``Controller.step_into`` per call, against the
   same step in plain Python;
3. batch -- ``simulate_batch`` of many independent loops, trajectory-steps per second, at
   velocity and acceleration level, against single-run ``simulate`` and the pure-Python loop,
   and at velocity level against a plain C version of the same loops (``c/closed_loop.c``,
   built with ``gcc -O2 -fopenmp`` at run time, its results checked against the batch's);
   target: at least the C rate.

Shared machines are noisy: every figure is a median (and min) over repeats, and every
ratio compares numbers measured in this same run.

``--readme [FILE]`` (default: the repository's ``README.md``) rewrites, after a full run
whose agreement checks all pass, the speed table between the markers :data:`README_BEGIN`
and :data:`README_END` of FILE from the :class:`Report` (:func:`readme_table`), with a line
under it naming the date, the machine, its load average at start and end and the command;
nothing else in FILE changes.  It is refused with ``--quick`` (exit 2): quick sizes are not
the figures.  A FILE without the markers is an error (exit 2) found before anything is run.

The baselines need python-control, which the package's ``bench`` extra installs
(``pip install -e '.[bench]'``); without it the run stops at once with one line saying so.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import reference as ref
from cybercarpet._files import MissingMarker, marked_region, rewrite_marked

#: What the ``bench`` extra of pyproject.toml installs: (module, distribution).
BENCH_EXTRA = (("control", "python-control"),)
INSTALL_HINT = "pip install -e '.[bench]'"


def missing_bench_extra() -> list[str]:
    """The distributions of the ``bench`` extra that cannot be imported."""
    import importlib

    missing = []
    for module, dist in BENCH_EXTRA:
        try:
            importlib.import_module(module)
        except ImportError:
            missing.append(dist)
    return missing


SCENARIO = "square"
BATCH_WALKERS = ("square", "circle", "figure8", "straight")

#: Targets: (figure, comparison, value).
TARGET_SINGLE_MS = 20.0
TARGET_STEP_US = 5.0
TARGET_BATCH_STEPS_S = 3e6

#: Agreement tolerances on the final state (max abs difference over the 9 state entries).
#: Baselines that integrate with RK4 at the same step as cybercarpet agree to rounding; the
#: adaptive RK45 ones (rtol 1e-8) agree to about 1e-12 on the square (cybercarpet's RK4 at
#: 1 kHz is converged: 1, 2 and 4 substeps agree to 1e-12), and are allowed 1e-6.
TOL_SAME_SCHEME = 1e-9
TOL_ADAPTIVE = 1e-6


@dataclass
class Sizes:
    """Problem sizes and repeat counts of one benchmark run."""

    single_repeats: int
    baseline_prefix_s: float  # horizon on which solve_ivp / python-control are timed first
    baseline_budget_s: float  # run them on the full horizon if the estimate fits this
    pure_python_repeats: int
    step_calls: int
    step_block: int
    batch_loops: int
    batch_duration_s: float
    batch_repeats: int
    cold_compile: bool


FULL = Sizes(30, 2.0, 20.0, 3, 200_000, 1000, 10_000, 2.0, 3, True)
QUICK = Sizes(5, 0.2, 0.0, 1, 20_000, 1000, 1_000, 0.5, 1, False)


@dataclass
class Report:
    """Everything measured, for the printed table and the JSON file."""

    meta: dict[str, Any] = field(default_factory=dict)
    single_run: dict[str, Any] = field(default_factory=dict)
    live_step: dict[str, Any] = field(default_factory=dict)
    batch: dict[str, Any] = field(default_factory=dict)
    checks: list[dict[str, Any]] = field(default_factory=list)

    def check(self, name: str, error: float, tol: float) -> bool:
        ok = bool(error <= tol)
        self.checks.append({"name": name, "max_abs_diff": error, "tol": tol, "ok": ok})
        return ok


# --- timing helpers ------------------------------------------------------------------------------


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Wall time of one call of ``fn`` and its result."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def repeat(fn: Callable[[], Any], n: int) -> list[float]:
    """Wall times of ``n`` calls of ``fn``."""
    return [timed(fn)[0] for _ in range(n)]


def stats(times: list[float]) -> dict[str, float]:
    return {"median": statistics.median(times), "min": min(times), "n": len(times)}


def max_diff(a: Any, b: Any) -> float:
    return float(np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))))


# --- machine -------------------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    import control
    import numba
    import scipy

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "usable_cores": usable,
        "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "scipy": scipy.__version__,
        "control": control.__version__,
        "load_average_start": load_average(),
    }


def load_average() -> list[float] | None:
    """1, 5 and 15 minute load averages (None where the OS does not provide them)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


# --- 1. single run -----------------------------------------------------------------------------

_COLD_SNIPPET = """
import json, time
t0 = time.perf_counter()
from cybercarpet.control.controllers import Controller
from cybercarpet.scenarios import get_scenario
from cybercarpet.simulation import simulate
t1 = time.perf_counter()
simulate(get_scenario("square"), Controller())
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_call_s": t2 - t1}))
"""


def cold_compile_time() -> dict[str, float] | None:
    """Import and first ``simulate`` call in a fresh interpreter with an empty numba cache
    (``NUMBA_CACHE_DIR`` pointed at a temporary directory): the full JIT compile."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        proc = subprocess.run(
            [sys.executable, "-c", _COLD_SNIPPET], env=env, capture_output=True, text=True
        )
    if proc.returncode != 0:
        print(f"  (cold compile measurement failed: {proc.stderr.strip()[-300:]})")
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


TRAJ_CHANNELS = ("x", "y", "theta", "theta_w", "ox", "oy", "phi")


def bench_single(sz: Sizes, rep: Report) -> None:
    """Figure 1.  cybercarpet is timed in short bursts before and after every baseline, and
    each ratio uses the bursts adjacent to its baseline, so that a change of machine load
    during the run affects both sides of the ratio alike."""
    from cybercarpet.control.controllers import Controller
    from cybercarpet.scenarios import get_scenario
    from cybercarpet.simulation import Start, simulate

    walker = get_scenario(SCENARIO)
    ctl = Controller()
    n_full = round(walker.duration_s * ctl.rate_hz)
    first, res = timed(lambda: simulate(walker, ctl))
    cc_all: list[float] = []

    def burst(n: int = 5) -> list[float]:
        ts = repeat(lambda: simulate(walker, ctl), n)
        cc_all.extend(ts)
        return ts

    burst(sz.single_repeats)
    out: dict[str, Any] = {
        "scenario": SCENARIO,
        "duration_s": walker.duration_s,
        "n_steps": n_full,
        "controller": ctl.describe(),
        "first_call_s": first,
    }
    if sz.cold_compile:
        out["cold_compile"] = cold_compile_time()
    table = walker.table.tolist()
    s0 = Start().state().tolist()
    params = ref.Params()
    base: dict[str, Any] = {}

    # c. pure-Python RK4 loop: cheap enough for the full horizon, repeated
    py_times, near = [], burst()
    for _ in range(sz.pure_python_repeats):
        t, s_py = timed(lambda: ref.closed_loop(table, params, s0, n_full))
        py_times.append(t)
        near += burst()
    err = max_diff(s_py, res.final_state)
    rep.check("single run: pure-Python RK4 vs simulate (16 s)", err, TOL_SAME_SCHEME)
    base["pure_python_rk4"] = {
        "horizon_s": walker.duration_s,
        "scaled": False,
        "time_s": statistics.median(py_times),
        "time_min_s": min(py_times),
        "cc_adjacent_s": statistics.median(near),
        "max_abs_diff": err,
        "tol": TOL_SAME_SCHEME,
    }

    # a./b. library baselines: time a prefix, run the full horizon if it fits the budget
    from benchmarks import baselines  # needs the `bench` extra (checked in main)

    n_pre = round(sz.baseline_prefix_s * ctl.rate_hz)
    res_pre = simulate(walker, ctl, duration_s=sz.baseline_prefix_s)
    libs = {
        "scipy_solve_ivp": (baselines.solve_ivp_loop, TOL_ADAPTIVE),
        "python_control_per_sample": (baselines.python_control_loop, TOL_ADAPTIVE),
        "python_control_discrete": (baselines.python_control_discrete, TOL_SAME_SCHEME),
    }
    for name, (fn, tol) in libs.items():
        near = burst()
        t_pre, s_pre = timed(lambda fn=fn: fn(table, params, s0, n_pre))
        near += burst()
        err_pre = max_diff(s_pre, res_pre.final_state)
        rep.check(f"single run: {name} vs simulate ({sz.baseline_prefix_s:g} s)", err_pre, tol)
        estimate = t_pre * n_full / n_pre
        entry: dict[str, Any] = {
            "prefix_s": sz.baseline_prefix_s,
            "prefix_time_s": t_pre,
            "prefix_max_abs_diff": err_pre,
            "tol": tol,
        }
        if estimate <= sz.baseline_budget_s:
            trace: list[list[float]] = []
            kwargs = {"trace": trace} if fn is baselines.solve_ivp_loop else {}
            t_full, s_full = timed(lambda fn=fn, kw=kwargs: fn(table, params, s0, n_full, **kw))
            near += burst()
            err = max_diff(s_full, res.final_state)
            rep.check(f"single run: {name} vs simulate ({walker.duration_s:g} s)", err, tol)
            entry.update(horizon_s=walker.duration_s, scaled=False, time_s=t_full, max_abs_diff=err)
            if trace:
                entry["trajectory_max_abs_diff"] = trajectory_diff(trace, res)
        else:
            entry.update(horizon_s=sz.baseline_prefix_s, scaled=True, time_s=estimate)
            entry["max_abs_diff"] = err_pre
        entry["cc_adjacent_s"] = statistics.median(near)
        base[name] = entry
    for entry in base.values():
        entry["ratio"] = entry["time_s"] / entry["cc_adjacent_s"]
    out["per_call_s"] = stats(cc_all)
    out["target_s"] = TARGET_SINGLE_MS / 1e3
    out["steps_per_s"] = n_full / out["per_call_s"]["median"]
    out["baselines"] = base
    rep.single_run = out


def trajectory_diff(trace: list[list[float]], res: Any) -> dict[str, float]:
    """Max abs difference over all samples, per state channel, between a baseline's trace
    and a :class:`~cybercarpet.simulation.SimulationResult`."""
    a = np.asarray(trace)[:, : len(TRAJ_CHANNELS)]
    b = np.column_stack([res[c] for c in TRAJ_CHANNELS])
    worst = np.max(np.abs(a - b), axis=0)
    return {c: float(v) for c, v in zip(TRAJ_CHANNELS, worst, strict=True)}


# --- 2. live-loop step -------------------------------------------------------------------------


def per_call(
    loops: dict[str, Callable[[int, int], None]], n_calls: int, block: int
) -> dict[str, dict[str, float]]:
    """Per-call time of each ``loop(i0, i1)`` (which makes calls ``i0 .. i1 - 1``), timed in
    blocks of ``block`` calls, the loops taking turns block by block (so that load changes hit
    all of them alike); median and min over the blocks."""
    times: dict[str, list[float]] = {name: [] for name in loops}
    for loop in loops.values():
        loop(0, block)  # warm-up
    for i0 in range(0, n_calls, block):
        for name, loop in loops.items():
            t0 = time.perf_counter()
            loop(i0, i0 + block)
            times[name].append((time.perf_counter() - t0) / block)
    return {name: stats(ts) for name, ts in times.items()}


def bench_step(sz: Sizes, rep: Report) -> None:
    from cybercarpet.control import step as k
    from cybercarpet.control.controllers import Controller, Measurement
    from cybercarpet.scenarios import get_scenario
    from cybercarpet.simulation import simulate

    ctl = Controller()
    res = simulate(get_scenario(SCENARIO), ctl)
    cols = np.column_stack([res["t"], res["x"], res["y"], res["theta"], res["v"], res["omega"]])
    # the command held from t_k is the velocity measured at t_{k+1}
    cols[1:, 4:] = cols[:-1, 4:]
    cols[0, 4:] = 0.0
    n_meas = cols.shape[0]
    idx = [i % n_meas for i in range(sz.step_calls + sz.step_block)]
    meas = [Measurement(*row) for row in cols.tolist()]
    meas_arr = list(np.ascontiguousarray(cols))
    params = ref.Params()
    box: dict[str, Any] = {}

    def run_step(i0: int, i1: int) -> None:
        st = box.get("st") or ctl.initial_state()
        step = ctl.step
        for i in idx[i0:i1]:
            _cmd, st = step(st, meas[i])
        box["st"] = st

    c_arr = ctl.initial_state().array.copy()
    out_arr = np.empty(k.N_OUT)

    def run_into(i0: int, i1: int) -> None:
        step_into = ctl.step_into
        for i in idx[i0:i1]:
            step_into(c_arr, meas_arr[i], out_arr)

    def run_python(i0: int, i1: int) -> None:
        c = box.get("pc") or ref.INITIAL_STATE
        step = ref.controller_step
        for i in idx[i0:i1]:
            m = meas[i]
            _u0, _u1, c = step(params, c, m[1], m[2], m[3], m[4], m[5])
        box["pc"] = c

    # the three implementations agree along the recorded trajectory
    st = ctl.initial_state()
    pc = ref.INITIAL_STATE
    err = 0.0
    for m in meas:
        cmd, st = ctl.step(st, m)
        u0, u1, pc = ref.controller_step(params, pc, m[1], m[2], m[3], m[4], m[5])
        err = max(err, abs(cmd.u0 - u0), abs(cmd.u1 - u1))
    rep.check("live step: plain-Python step vs Controller.step (commands)", err, TOL_SAME_SCHEME)

    loops = {"step": run_step, "step_into": run_into, "plain_python": run_python}
    t = per_call(loops, sz.step_calls, sz.step_block)
    step_t, into_t, py_t = t["step"], t["step_into"], t["plain_python"]
    rep.live_step = {
        "calls": sz.step_calls,
        "block": sz.step_block,
        "target_s": TARGET_STEP_US / 1e6,
        "step": step_t,
        "step_into": into_t,
        "plain_python": py_t,
        "ratio_python_over_step": py_t["median"] / step_t["median"],
        "ratio_python_over_step_into": py_t["median"] / into_t["median"],
        "max_abs_diff_commands": err,
    }


# --- 3. batch ------------------------------------------------------------------------------------


def batch_inputs(n: int, acceleration: bool, seed: int = 2006) -> tuple[list, list, list]:
    """``n`` random closed loops: smooth-law gain ``k`` in [0.5, 2], observer gain ``k_w`` in
    [5, 20], walker among :data:`BATCH_WALKERS`, start within 1.5 m of the centre (uniform over
    the disc) with random turntable angle and walker heading."""
    from cybercarpet.control.controllers import CascadedLaw, Controller, Feedforward, SmoothLaw
    from cybercarpet.scenarios import get_scenario
    from cybercarpet.simulation import Start

    rng = np.random.default_rng(seed)
    walkers = [get_scenario(name) for name in BATCH_WALKERS]
    ks = rng.uniform(0.5, 2.0, n)
    kws = rng.uniform(5.0, 20.0, n)
    which = rng.integers(0, len(walkers), n)
    r = 1.5 * np.sqrt(rng.uniform(0.0, 1.0, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    th = rng.uniform(-math.pi, math.pi, n)
    thw = rng.uniform(-math.pi, math.pi, n)
    acc = CascadedLaw() if acceleration else None
    ctls = [
        Controller(feedback=SmoothLaw(k=float(k)), feedforward=Feedforward(k_w=float(kw)),
                   acceleration=acc)
        for k, kw in zip(ks, kws, strict=True)
    ]  # fmt: skip
    starts = [
        Start(x_m=float(ri * math.cos(p)), y_m=float(ri * math.sin(p)), theta_rad=float(t),
              theta_w_rad=float(tw))
        for ri, p, t, tw in zip(r, phi, th, thw, strict=True)
    ]  # fmt: skip
    return [walkers[i] for i in which], ctls, starts


def bench_batch(sz: Sizes, rep: Report, level: str) -> None:
    """Figure 3 at one level.  Each batch call is followed by its baselines (a burst of
    single-run ``simulate`` calls and one pure-Python run), and the ratios are medians of the
    per-repeat ratios, so that load changes during the run affect both sides alike."""
    from cybercarpet.control.controllers import CascadedLaw, Controller
    from cybercarpet.scenarios import get_scenario
    from cybercarpet.simulation import simulate, simulate_batch

    accel = level == "acceleration"
    ws, cs, ss = batch_inputs(sz.batch_loops, accel)
    n_steps = round(sz.batch_duration_s * cs[0].rate_hz)
    total = sz.batch_loops * n_steps
    first, _ = timed(lambda: simulate_batch(ws[:8], cs[:8], ss[:8], duration_s=0.01))

    walker = get_scenario(SCENARIO)
    ctl = Controller(acceleration=CascadedLaw()) if accel else Controller()
    n_single = round(walker.duration_s * ctl.rate_hz)
    simulate(walker, ctl)
    p = ref.Params(acceleration=accel)
    table = walker.table.tolist()
    s0 = ref_start()

    import numba

    c_t: list[float] = []
    r_c: list[float] = []
    c_out = None
    c_threads = 0
    batch_t, single_t, py_t, r_single, r_py = [], [], [], [], []
    res = None
    with tempfile.TemporaryDirectory(prefix="cybercarpet-bench-") as tmp:
        folder = Path(tmp)
        # the plain C baseline (velocity level: the default controller), built for this run
        exe = build_c_baseline(folder) if not accel else "velocity level only"
        if isinstance(exe, Path):
            c_batch_input(ws, cs, ss, n_steps).tofile(folder / "in.bin")

        for _ in range(sz.batch_repeats):
            t, res = timed(lambda: simulate_batch(ws, cs, ss, duration_s=sz.batch_duration_s))
            if isinstance(exe, Path):
                tc, c_threads, c_out = run_c_batch(exe, folder / "in.bin", folder / "out.bin",
                                                   len(ws), numba.get_num_threads())  # fmt: skip
                c_t.append(tc)
                r_c.append(tc / t)  # batch rate / C rate
            ts = statistics.median(repeat(lambda: simulate(walker, ctl), 5))
            tp, _ = timed(lambda: ref.closed_loop(table, p, s0, n_single))
            batch_t.append(t)
            single_t.append(ts)
            py_t.append(tp)
            rate = total / t
            r_single.append(rate / (n_single / ts))
            r_py.append(rate / (n_single / tp))
    # one loop of the batch, simulated alone, ends in the same state
    one = simulate(ws[0], cs[0], duration_s=sz.batch_duration_s, start=ss[0])
    err = max_diff(res.final_state[0], one.final_state)
    rep.check(f"batch ({level}): loop 0 vs simulate alone", err, TOL_SAME_SCHEME)
    bt = stats(batch_t)
    rep.batch[level] = {
        "loops": sz.batch_loops,
        "duration_s": sz.batch_duration_s,
        "n_steps": n_steps,
        "trajectory_steps": total,
        "first_call_s": first,
        "wall_s": bt,
        "steps_per_s": total / bt["median"],
        "steps_per_s_best": total / bt["min"],
        "singular": int(res.singular.sum()),
        "left_2p5m": int((res.max_radius > 2.5).sum()),
        "target_steps_per_s": TARGET_BATCH_STEPS_S,
        "single_simulate_steps_per_s": n_single / statistics.median(single_t),
        "pure_python_steps_per_s": n_single / statistics.median(py_t),
        "ratio_over_single": statistics.median(r_single),
        "ratio_over_pure_python": statistics.median(r_py),
    }
    if c_out is not None:
        err = c_agreement(c_out, res)
        rep.check(f"batch ({level}): plain C vs simulate_batch (final states and metrics, "
                  f"{len(ws)} loops)", err, TOL_SAME_SCHEME)  # fmt: skip
        ct = stats(c_t)
        rep.batch[level]["c_baseline"] = {
            "build": " ".join(C_BUILD),
            "threads": c_threads,
            "wall_s": ct,
            "steps_per_s": total / ct["median"],
            "steps_per_s_best": total / ct["min"],
            "ratio_batch_over_c": statistics.median(r_c),
            "max_abs_diff": err,
            "tol": TOL_SAME_SCHEME,
        }
    elif not accel:
        rep.batch[level]["c_baseline"] = {"missing": exe}


# --- 3'. the plain C baseline of the batch ----------------------------------------------------

#: The C source of the batch's baseline (velocity level, default controller).
C_SOURCE = Path(__file__).resolve().parent / "c" / "closed_loop.c"
#: How it is built (into a temporary folder, at every run).
C_BUILD = ("gcc", "-O2", "-fopenmp")
#: Columns of the C program's output per loop: the final state, then these metrics of
#: :class:`~cybercarpet.simulation.BatchResult`, then the samples it ran.
C_METRICS = ("max_radius", "peak_v", "peak_omega", "peak_a", "peak_eta", "peak_apparent_accel")


def build_c_baseline(folder: Path) -> Path | str:
    """Compile :data:`C_SOURCE` with :data:`C_BUILD` into ``folder``; the executable, or why
    not (no gcc, or what the compiler said)."""
    import shutil

    if shutil.which(C_BUILD[0]) is None:
        return f"{C_BUILD[0]} not found"
    exe = folder / "closed_loop"
    proc = subprocess.run([*C_BUILD, str(C_SOURCE), "-o", str(exe), "-lm"],
                          capture_output=True, text=True)  # fmt: skip
    if proc.returncode != 0:
        return f"{' '.join(C_BUILD)} failed: {proc.stderr.strip()[-300:]}"
    return exe


def c_batch_input(ws: list, cs: list, ss: list, n_steps: int) -> np.ndarray:
    """The C program's input (``closed_loop.c``, "Use") for the loops ``ws, cs, ss`` of
    :func:`batch_inputs` at velocity level: each controller's gains are read from its packed
    parameters (smooth law ``k``, observer ``k_w``, ``wf_max``), each walker's table is
    written once."""
    from cybercarpet.control import layout as L

    for i, c in enumerate(cs):
        q = c.params
        if (q[L.P_LAW], q[L.P_FF], q[L.P_DZ], q[L.P_LEVEL]) != (L.LAW_SMOOTH, 1.0, 0.0,
                                                                L.LEVEL_VELOCITY):  # fmt: skip
            raise ValueError(f"the C baseline runs the smooth law with feedforward at velocity "
                             f"level, without dead zone; loop {i} has {c.describe()}")  # fmt: skip
    tables: dict[int, int] = {}
    rows: list[np.ndarray] = []
    for w in ws:
        if id(w) not in tables:
            tables[id(w)] = len(rows)
            rows.append(np.asarray(w.table, dtype=float))
    dt = 1.0 / cs[0].rate_hz
    head = [len(ws), n_steps, dt, len(rows), *(r.shape[0] for r in rows)]
    per = np.array([[tables[id(w)], c.params[L.P_FB], c.params[L.P_KW], c.params[L.P_WFMAX],
                     *s.state()] for w, c, s in zip(ws, cs, ss, strict=True)])  # fmt: skip
    return np.concatenate([np.array(head, dtype=float), *(r.ravel() for r in rows),
                           per.ravel()])  # fmt: skip


def run_c_batch(exe: Path, data_in: Path, data_out: Path, n_loops: int,
                threads: int) -> tuple[float, int, np.ndarray]:
    """One run of the C program on ``threads`` OpenMP threads: the wall time of its parallel
    loop (it times itself, so process start and file input/output are not counted), its
    thread count, and its ``(n_loops, 16)`` results."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    proc = subprocess.run([str(exe), str(data_in), str(data_out)], capture_output=True,
                          text=True, env=env, check=True)  # fmt: skip
    wall, used = proc.stdout.split()
    return float(wall), int(used), np.fromfile(data_out).reshape(n_loops, 9 + len(C_METRICS) + 1)


def c_agreement(out: np.ndarray, res: Any) -> float:
    """Max abs difference between the C program's final states and metrics and those of
    ``simulate_batch`` (``res``), over all loops; infinite if a loop ran a different number
    of samples."""
    if not np.array_equal(out[:, -1], res.steps + 1):
        return math.inf
    worst = max_diff(out[:, :9], res.final_state)
    for j, name in enumerate(C_METRICS):
        worst = max(worst, max_diff(out[:, 9 + j], getattr(res, name)))
    return worst


def ref_start() -> list[float]:
    from cybercarpet.simulation import Start

    return Start().state().tolist()


# --- printing ------------------------------------------------------------------------------------


def fmt_time(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:.2f} us"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def fmt_rate(r: float) -> str:
    return f"{r / 1e6:.2f} M/s" if r >= 1e5 else f"{r / 1e3:.1f} k/s"


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def print_table(rows: list[tuple[str, ...]], header: tuple[str, ...]) -> None:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join("-" * w for w in widths)
    print("  " + "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)))
    print("  " + line)
    for r in rows:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


def print_report(rep: Report) -> None:
    m = rep.meta
    print(
        f"cybercarpet benchmark  {m['date']}  ({'quick' if m['quick'] else 'full'} run)\n"
        f"  {m['platform']}; cores: {m['cpu_count']} ({m['usable_cores']} usable), numba "
        f"threads: {m['numba_threads']} ({m['numba_threading_layer']} layer)\n"
        f"  load average (1/5/15 min) at start {m['load_average_start']}, at end "
        f"{m['load_average_end']}\n  python {m['python']}, numpy {m['numpy']}, numba "
        f"{m['numba']}, scipy {m['scipy']}, control {m['control']}\n"
    )
    sr = rep.single_run
    cc = sr["per_call_s"]
    print(
        f"1. Single run: '{sr['scenario']}', {sr['duration_s']:g} s at 1 kHz "
        f"({sr['n_steps']} samples), {sr['controller']}"
    )
    rows = [
        (
            "cybercarpet simulate",
            f"{fmt_time(cc['median'])} (min {fmt_time(cc['min'])}, n={cc['n']})",
            f"<= {TARGET_SINGLE_MS:g} ms {verdict(cc['median'] <= TARGET_SINGLE_MS / 1e3)}",
            "1",
            "",
        ),
        ("  first call in this process (cache load)", fmt_time(sr["first_call_s"]), "", "", ""),
    ]
    if sr.get("cold_compile"):
        rows.append(
            ("  first call, fresh process, empty cache",
             fmt_time(sr["cold_compile"]["first_call_s"]), "", "", "")
        )  # fmt: skip
    labels = {
        "scipy_solve_ivp": "a. scipy solve_ivp RK45 per sample",
        "python_control_per_sample": "b. python-control, i/o response per sample",
        "python_control_discrete": "b'. python-control, discrete interconnect",
        "pure_python_rk4": "c. pure-Python RK4 loop",
    }
    for key in ("scipy_solve_ivp", "python_control_per_sample", "python_control_discrete",
                "pure_python_rk4"):  # fmt: skip
        b = sr["baselines"][key]
        how = f"scaled from {b['horizon_s']:g} s" if b["scaled"] else "full horizon"
        rows.append(
            (labels[key], f"{fmt_time(b['time_s'])} ({how})", "", f"{b['ratio']:.0f}x",
             f"{b['max_abs_diff']:.1e} (tol {b['tol']:.0e}, {b['horizon_s']:g} s)")
        )  # fmt: skip
    print_table(rows, ("", "time per 16 s run", "target", "ratio", "max |final state diff|"))
    print("  ratio = baseline time / cybercarpet's median in the bursts timed next to it")
    traj = sr["baselines"]["scipy_solve_ivp"].get("trajectory_max_abs_diff")
    if traj:
        worst = max(traj, key=traj.get)
        print(
            f"  solve_ivp vs simulate over all {sr['n_steps'] + 1} samples: max |diff| "
            f"{traj[worst]:.1e} ({worst}); x, y within "
            f"{max(traj['x'], traj['y']):.1e} m"
        )

    ls = rep.live_step
    print("\n2. Live-loop step (smooth law + feedforward + observer), per call")
    rows = [
        ("Controller.step (functional)", fmt_time(ls["step"]["median"]),
         fmt_time(ls["step"]["min"]),
         f"<= {TARGET_STEP_US:g} us {verdict(ls['step']['median'] <= TARGET_STEP_US / 1e6)}", "1"),
        ("Controller.step_into (in place)", fmt_time(ls["step_into"]["median"]),
         fmt_time(ls["step_into"]["min"]),
         f"<= {TARGET_STEP_US:g} us {verdict(ls['step_into']['median'] <= TARGET_STEP_US / 1e6)}",
         f"{ls['step_into']['median'] / ls['step']['median']:.2f}"),
        ("plain Python step (scalar math)", fmt_time(ls["plain_python"]["median"]),
         fmt_time(ls["plain_python"]["min"]), "",
         f"{ls['ratio_python_over_step']:.2f}"),
    ]  # fmt: skip
    print_table(rows, ("", "median", "min", "target", "ratio to step"))

    print("\n3. Batch: simulate_batch, independent closed loops, trajectory-steps per second")
    rows = []
    for level, b in rep.batch.items():
        w = b["wall_s"]
        rows.append(
            (f"{level}: {b['loops']} loops x {b['n_steps']} steps",
             f"{fmt_rate(b['steps_per_s'])} (best {fmt_rate(b['steps_per_s_best'])})",
             f"{fmt_time(w['median'])}",
             f">= {TARGET_BATCH_STEPS_S / 1e6:g} M/s "
             f"{verdict(b['steps_per_s'] >= TARGET_BATCH_STEPS_S)}", "1")
        )  # fmt: skip
        rows.append(
            ("  single simulate (16 s square)", fmt_rate(b["single_simulate_steps_per_s"]), "", "",
             f"{b['ratio_over_single']:.1f}x")
        )  # fmt: skip
        rows.append(
            ("  pure-Python RK4 loop", fmt_rate(b["pure_python_steps_per_s"]), "", "",
             f"{b['ratio_over_pure_python']:.0f}x")
        )  # fmt: skip
        cb = b.get("c_baseline")
        if cb is not None and "missing" in cb:
            rows.append(("  plain C baseline", f"not run: {cb['missing']}", "", "", ""))
        elif cb is not None:
            rows.append(
                (f"  plain C, {cb['build']} ({cb['threads']} threads)",
                 f"{fmt_rate(cb['steps_per_s'])} (best {fmt_rate(cb['steps_per_s_best'])})",
                 fmt_time(cb["wall_s"]["median"]),
                 f">= C rate {verdict(cb['ratio_batch_over_c'] >= 1.0)}",
                 f"{cb['ratio_batch_over_c']:.2f}")
            )  # fmt: skip
    print_table(rows, ("", "steps/s", "wall", "target", "batch / this"))

    print("\nAgreement checks (max abs difference, tolerance):")
    for c in rep.checks:
        print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['name']}: {c['max_abs_diff']:.2e} "
              f"(tol {c['tol']:.0e})")  # fmt: skip


# --- the README's speed table ----------------------------------------------------------------

#: The repository's README, the default FILE of ``--readme``.
README = Path(__file__).resolve().parents[1] / "README.md"
#: The markers around the README's speed table made by :func:`readme_table`.
README_BEGIN = "<!-- made by benchmarks.run --readme (readme_table): do not edit -->"
README_END = "<!-- end of benchmarks.run --readme -->"
#: The header of the README's speed table.
README_HEADER = ("figure", "target", "measured", "baselines in the same run")


def two_figures(v: float) -> str:
    """``v`` to two significant figures, whole numbers from 10 on (8.2, 0.29, 4.0, 453)."""
    return f"{v:.0f}" if v >= 9.95 else f"{v:#.2g}".rstrip(".")


def _split_unit(s: float) -> tuple[float, str]:
    if s < 1e-3:
        return s * 1e6, "us"
    if s < 0.1:
        return s * 1e3, "ms"
    return s, "s"


def short_time(s: float) -> str:
    """A time to two significant figures in us, ms or s (3.5 us, 8.2 ms, 0.29 s)."""
    v, unit = _split_unit(s)
    return f"{two_figures(v)} {unit}"


def time_range(times: list[float]) -> str:
    """Times from least to greatest as a range in one unit where they share it (3.8-11 s)."""
    ts = sorted(times)
    parts = [_split_unit(t) for t in ts]
    if len({u for _, u in parts}) == 1:
        return "-".join(two_figures(v) for v, _ in parts) + " " + parts[0][1]
    return "-".join(short_time(t) for t in ts)


def short_rate(r: float) -> str:
    """A rate of steps per second to two significant figures (4.0 M/s, 51 k/s)."""
    return f"{two_figures(r / 1e6)} M/s" if r >= 1e5 else f"{two_figures(r / 1e3)} k/s"


def readme_rows(rep: Report) -> list[tuple[str, str, str, str]]:
    """The rows of the README's speed table (cells as :data:`README_HEADER`), one per figure
    of the module docstring: the target, the median measured, and the baselines timed in
    the same run with their ratios (a baseline time estimated from a prefix of the horizon
    is marked ``~``)."""
    sr, ls = rep.single_run, rep.live_step
    base = sr["baselines"]

    def versus(*keys: str) -> str:
        ts = [base[k]["time_s"] for k in keys]
        rs = sorted(base[k]["ratio"] for k in keys)
        mark = "~" if any(base[k]["scaled"] for k in keys) else ""
        return f"{mark}{time_range(ts)} ({'-'.join(f'{r:.0f}' for r in rs)}×)"

    rate_khz = sr["n_steps"] / sr["duration_s"] / 1e3
    single = (
        f"{sr['duration_s']:g} s {sr['scenario']} at {rate_khz:g} kHz, one run",
        f"<= {TARGET_SINGLE_MS:g} ms",
        short_time(sr["per_call_s"]["median"]),
        f"solve_ivp {versus('scipy_solve_ivp')}, python-control "
        f"{versus('python_control_per_sample', 'python_control_discrete')}, pure Python "
        f"{versus('pure_python_rk4')}",
    )
    step = (
        "one controller step as the live loop calls it",
        f"<= {TARGET_STEP_US:g} us",
        short_time(ls["step"]["median"]),
        f"the same step in plain Python {short_time(ls['plain_python']['median'])}",
    )
    levels = [lv for lv in ("velocity", "acceleration") if lv in rep.batch]
    batch = (
        f"{rep.batch[levels[0]]['loops']:,} independent loops in one call",
        f">= {TARGET_BATCH_STEPS_S / 1e6:g} M steps/s",
        ", ".join(f"{short_rate(rep.batch[lv]['steps_per_s'])} ({lv})" for lv in levels),
        "pure Python " + ", ".join(
            f"{short_rate(rep.batch[lv]['pure_python_steps_per_s'])} "
            f"({rep.batch[lv]['ratio_over_pure_python']:.0f}×, {lv})" for lv in levels
        ) + c_cell(rep.batch[levels[0]].get("c_baseline")),
    )  # fmt: skip
    return [single, step, batch]


def c_cell(cb: dict[str, Any] | None) -> str:
    """The plain C baseline's part of the batch row's baselines (nothing if it was not
    part of the run): its rate and the batch's rate over it, or why it did not run."""
    if cb is None:
        return ""
    if "missing" in cb:
        return f"; plain C not run ({cb['missing']})"
    return (f"; plain C ({cb['build']}) {short_rate(cb['steps_per_s'])} "
            f"(batch / C {cb['ratio_batch_over_c']:.2f}, velocity)")  # fmt: skip


def readme_table(rep: Report) -> str:
    """The README's speed table (Markdown) made from a full run's :class:`Report`
    (:func:`readme_rows`), and a line under it saying when, on what machine, under what
    load and by which command it was measured: no number in it is typed."""
    m = rep.meta
    lines = ["| " + " | ".join(README_HEADER) + " |", "|" + "---|" * len(README_HEADER)]
    lines += ["| " + " | ".join(row) + " |" for row in readme_rows(rep)]
    scaled = [b for b in rep.single_run["baselines"].values() if b["scaled"]]
    note = f" ~: estimated from the first {scaled[0]['horizon_s']:g} s." if scaled else ""

    def load(v: list[float] | None) -> str:
        return "not available" if v is None else " ".join(f"{x:.2f}" for x in v)

    system = m["platform"].split("-", 1)[0]
    under = (
        f"Measured on {m['date'][:10]}, {system} {m['processor']}, {m['usable_cores']} usable "
        f"cores of {m['cpu_count']}, {m['numba_threads']} numba threads; load average "
        f"(1/5/15 min) {load(m['load_average_start'])} at the start, "
        f"{load(m['load_average_end'])} at the end; by `{m['command'].replace(' ', NBSP)}`."
        f"{note}"
    )
    wrapped = textwrap.fill(under, width=92, break_on_hyphens=False, break_long_words=False)
    return "\n".join([*lines, "", wrapped.replace(NBSP, " ")])


#: Stands for a space that :func:`readme_table` must not break the line at (the command).
NBSP = "\x00"


def readme_path(arg: str | None) -> Path | None:
    """The FILE of ``--readme`` (None: not asked for)."""
    return None if arg is None else (README if arg == "" else Path(arg))


def shown_command(argv: list[str], readme: Path | None) -> str:
    """The command line as the README shows it, with the FILE of ``--readme`` relative to
    the repository when it lies inside it (so that no path of this machine is written)."""

    def shown(a: str) -> str:
        if readme is None or not a or a.lstrip("-") != a:
            return a
        p = Path(a).resolve()
        hit = p == readme.resolve() and p.is_relative_to(README.parent)
        return str(p.relative_to(README.parent)) if hit else a

    args = [("--readme=" + shown(a[9:])) if a.startswith("--readme=") else shown(a) for a in argv]
    return " ".join(["python -m benchmarks.run", *map(shlex.quote, args)])


# --- main ----------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.run", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke test of seconds")
    ap.add_argument("--json", metavar="FILE", help="also write every number as JSON to FILE")
    ap.add_argument("--no-cold-compile", action="store_true",
                    help="skip the fresh-process, empty-cache JIT timing (~25 s)")  # fmt: skip
    ap.add_argument("--readme", nargs="?", const="", metavar="FILE",
                    help="after a full run, rewrite the speed table between the markers of "
                         "FILE (default: the repository's README.md)")  # fmt: skip
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    readme = readme_path(args.readme)
    if readme is not None:
        if args.quick:
            print(f"{ap.prog}: error: --readme needs the full run's figures; --quick sizes "
                  "are not them", file=sys.stderr)  # fmt: skip
            return 2
        try:  # before minutes of measuring, not after
            marked_region(readme.read_text(encoding="utf-8"), README_BEGIN, README_END,
                          str(readme))  # fmt: skip
        except (OSError, UnicodeDecodeError, MissingMarker) as e:
            print(f"{ap.prog}: error: --readme: {e}", file=sys.stderr)
            return 2
    missing = missing_bench_extra()
    if missing:
        print(f"{ap.prog}: error: the baselines need {', '.join(missing)} (the 'bench' extra); "
              f"install it with: {INSTALL_HINT}", file=sys.stderr)  # fmt: skip
        return 1
    sz = QUICK if args.quick else FULL
    if args.no_cold_compile:
        sz = dataclasses.replace(sz, cold_compile=False)
    rep = Report()
    rep.meta = machine_info() | {"quick": args.quick, "command": shown_command(argv, readme)}
    steps: list[tuple[str, Callable[[], None]]] = [
        ("single run and its baselines", lambda: bench_single(sz, rep)),
        ("live-loop step", lambda: bench_step(sz, rep)),
        ("batch, velocity level", lambda: bench_batch(sz, rep, "velocity")),
        ("batch, acceleration level", lambda: bench_batch(sz, rep, "acceleration")),
    ]
    t_all = time.perf_counter()
    for name, fn in steps:
        t, _ = timed(fn)
        print(f"[{name}: {t:.1f} s]", file=sys.stderr, flush=True)
    rep.meta["numba_threading_layer"] = _threading_layer()
    rep.meta["benchmark_wall_s"] = time.perf_counter() - t_all
    rep.meta["load_average_end"] = load_average()
    print_report(rep)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rep.__dict__, fh, indent=2)
        print(f"\nwrote {args.json}")
    failed = [c for c in rep.checks if not c["ok"]]
    if failed:
        print(f"\n{len(failed)} agreement check(s) failed"
              + (f"; {readme} not updated" if readme else ""), file=sys.stderr)  # fmt: skip
        return 2
    if readme is not None:
        try:
            changed = rewrite_marked(readme, README_BEGIN, README_END, readme_table(rep))
        except (OSError, MissingMarker) as e:  # changed during the run
            print(f"{ap.prog}: error: --readme: {e}", file=sys.stderr)
            return 2
        print(f"\n{'rewrote' if changed else 'unchanged:'} the speed table of {readme}")
    return 0


def _threading_layer() -> str | None:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region has run
        return None


if __name__ == "__main__":
    sys.exit(main())
