"""Timing benchmark of the live loop (not a test).

Usage (from the repository root)::

    python -m benchmarks.live_loop                 # 60 s at 500 Hz and 60 s at 1 kHz
    python -m benchmarks.live_loop --seconds 10    # shorter
    python -m benchmarks.live_loop --json out.json
    python -m benchmarks.live_loop --rates 250 --laws smooth mpc   # the MPC against smooth

Each rate runs the real loop against the end-to-end rig of ``tests/live/test_end_to_end.py``:
the UDP JSON tracker emulator on its own thread (walker physics driven by the drives' actual
velocities, 200 Hz samples), two ``SimulatedCia402Drive``s on a python-can virtual bus driven
through ``Cia402Platform``, the default configuration's controller and supervisor, VR output
(UDP) and the MCAP log (background thread) -- everything the cycle does in production.

Figures per rate:

* controller step: ``Controller.step`` inside the loop (p50, p99), and the same step in a
  tight loop with nothing else running (the baseline: the ratio shows what contention adds);
* supervisor step: ``SafetySupervisor.step`` in a tight loop (p50, p99), for scale;
* cycle jitter: actual cycle start minus its deadline (p50, p99, max), against an empty
  cycle scheduled the same way in the same run (the bare cost of ``time.sleep`` scheduling
  on this machine: the ratio shows what the loop's own load adds);
* cycle time (p50, p99), overruns (cycle ended after the next deadline), skipped cycles;
* latency, tracker packet -> CAN frame: from the emulator's ``time.monotonic()`` just before
  ``sendto`` of a sample to the return of ``Cia402Platform.send`` (RPDOs + SYNC handed to the
  virtual bus, which delivers them synchronously) in the first cycle whose command was
  computed from that sample.  Loopback delivery is tens of microseconds, so this is, in
  effect, from the packet's arrival; it includes the wait for the next cycle's poll and the
  one cycle during which the supervisor judges a sample before the controller uses it.

With ``--console``, each rate also runs the same rig with the operator console open: the
loop sends its frames to a real console process (``cybercarpet.console``, as ``run --console``
starts it) and a viewer reads them, in a process of its own as a browser is: a WebSocket
client reading the pushes, then a headless Chromium showing the page (when
``/usr/bin/chromium`` is there) -- so the jitter with a console open is reported against
none, in the same run, and a browser's own load on the machine apart from the console's.

With ``--laws``, each law runs the same rig in turn at each rate (the MPC with its solver in a
process beside the cycle, as ``cybercarpet run`` starts it): the jitter of the MPC's loop
against the smooth law's, in the same run, against the same empty-cycle baseline.

With ``--solver-load``, each law other than ``mpc`` also runs with an MPC's solves going on
beside it in a process of their own, scheduled as the MPC's solver process is
(:func:`cybercarpet.optimal.mpc._stay_out_of_the_way`) but feeding nothing back: a walk's
updates at the MPC's rate, solved and thrown away.  It tells what the solves' load on the
machine costs the loop apart from what the MPC's hand-over in the cycle does.

Shared machines are noisy: compare the ratios, and the load average printed with them.  On
this kind of machine (two virtual processors on a shared host) the overruns of the same law
vary several-fold from one 20 s run to the next; ``--repeats N`` runs N blocks of
``--seconds`` per law, the laws alternating block by block, and reports the sums and each
block's count, so that a difference between laws can be told from the host's noise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else math.nan


def baseline_jitter(rate_hz: float, seconds: float) -> dict[str, float]:
    """Empty cycles on the loop's scheduler: lateness of each start (s)."""
    from cybercarpet.live.timing import FixedRateScheduler, MonotonicClock

    clock = MonotonicClock()
    s = FixedRateScheduler(1.0 / rate_hz, clock)
    s.begin()
    late = []
    end = time.monotonic() + seconds
    while True:
        _k, d, start = s.wait()
        late.append(start - d)
        s.end(clock.now())
        if start >= end:
            break
    a = np.array(late)
    return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": float(a.max()),
            "overruns": s.overruns, "skipped": s.skipped, "cycles": len(a)}


def _config(law: str) -> Any:
    """The default configuration with ``[controller] law`` = ``law`` (a standalone law such as
    ``mpc`` at its own level, acceleration)."""
    from importlib import resources

    from cybercarpet.control.registry import feedback_law
    from cybercarpet.live.config import load_config

    text = (resources.files("cybercarpet") / "data" / "default-live.toml").read_text("utf-8")
    text = text.replace('law = "smooth"', f'law = "{law}"', 1)
    text = text.replace('level = "velocity"', f'level = "{feedback_law(law).level}"', 1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "live.toml"
        path.write_text(text, encoding="utf-8")
        return load_config(path)


def _controller(law: str, rate_hz: float) -> Any:
    """The loop's controller for ``law``, as ``cybercarpet run`` builds it (a standalone law
    within the supervisor's limits; an MPC solving in the background, as the loop starts it)."""
    from cybercarpet.live.loop import build_controller, controller_platform

    cfg = _config(law)
    return cfg, build_controller(cfg.controller, rate_hz, controller_platform(None, cfg.limits))


def bare_step_time(rate_hz: float, law: str = "smooth", n: int = 20_000) -> dict[str, float]:
    """The controller's ``step`` in a tight loop, nothing else running (an MPC with its solver
    in the background, as in the loop)."""
    from cybercarpet.control.controllers import Measurement

    _cfg, ctl = _controller(law, rate_hz)
    start = getattr(ctl, "start_background", None)
    if callable(start):
        start()
    state = ctl.initial_state()
    times = np.empty(n)
    for i in range(n):
        m = Measurement(i / rate_hz, 0.3 + 1e-4 * i, 0.1, 0.01, 0.2, 0.05)
        t = time.perf_counter()
        _cmd, state = ctl.step(state, m)
        times[i] = time.perf_counter() - t
    close = getattr(ctl, "close", None)
    if callable(close):
        close()
    return {"p50": _pct(times, 50), "p99": _pct(times, 99)}


VIEWERS = ("websocket", "chromium")


def _view(url: str, kind: str, conn: Any) -> None:
    """A page reading the console at ``url`` until ``conn`` says stop, in a process of its
    own (as a browser is: a viewer thread in the loop's process would take its GIL); sends
    back how many frames it received."""
    import threading

    stop = threading.Event()
    threading.Thread(target=lambda: (conn.recv(), stop.set()), daemon=True).start()
    received = 0
    if kind == "websocket":
        from websockets.sync.client import connect

        with connect(url.replace("http://", "ws://") + "ws") as ws:
            conn.send("ready")
            while not stop.is_set():
                try:
                    ws.recv(timeout=0.05)
                    received += 1
                except TimeoutError:
                    pass
    else:
        from playwright.sync_api import sync_playwright

        args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync"]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=args)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(url)
            conn.send("ready")
            while not stop.is_set():
                page.wait_for_timeout(200)
            received = int(page.evaluate("window.cc.frames.length"))
            browser.close()
    conn.send(received)


class _Beside:
    """A process beside the loop that runs ``target(*args, conn)``: it says ``"ready"`` on
    ``conn`` once started, and a count when told to stop (:meth:`close` returns it)."""

    def __init__(self, target: Any, args: tuple[Any, ...], name: str, what: str) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=target, args=(*args, child), daemon=True, name=name)
        self._proc.start()
        if not self._conn.poll(60) or self._conn.recv() != "ready":
            self.close()
            raise RuntimeError(f"{what} did not start")

    def close(self) -> int:
        count = 0
        try:
            self._conn.send("stop")
            if self._conn.poll(30):
                count = int(self._conn.recv())
        except (OSError, EOFError):
            pass
        self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()
        return count


class ConsoleViewer:
    """A console process and a viewer reading it (``kind``: a WebSocket client reading the
    pushes, or a headless Chromium showing the page), each in a process of its own, for the
    run with a console open."""

    def __init__(self, kind: str) -> None:
        from cybercarpet.console.launcher import start_console

        # no operator socket in the rig: the discard port (no command is sent)
        self.console = start_console(9, "benchmark-key-0123456789")
        self.kind = {"websocket": "websocket client", "chromium": "headless chromium"}[kind]
        self.received = 0
        try:
            self._viewer = _Beside(_view, (self.console.url(), kind), "bench-viewer",
                                   f"the {self.kind} on the console")
        except BaseException:
            self.console.stop()
            raise

    def close(self) -> None:
        self.received = self._viewer.close()
        self.console.stop()


def _solver_load(rate_hz: float, conn: Any) -> None:
    """:class:`SolverLoad`'s process: the default MPC on the prototype stepped through a
    turning walk at ``rate_hz`` (solving in the step, at its update rate), in real time,
    scheduled as the MPC's solver process is, until ``conn`` says stop."""
    from cybercarpet.control.interface import Measurement
    from cybercarpet.control.predictive import MpcLaw
    from cybercarpet.optimal import mpc

    mpc._stay_out_of_the_way()
    ctl = mpc.MpcController(MpcLaw(), rate_hz=rate_hz, platform="prototype")
    st = ctl.initial_state()
    k = 0
    per_update = ctl.cycles_per_update
    conn.send("ready")
    next_t = time.monotonic()
    while not conn.poll():
        for _ in range(per_update):  # one update's cycles: one solve
            t = k / rate_hz
            m = Measurement(t, 0.4 * math.sin(0.5 * t), 0.3 * math.cos(0.3 * t), 0.05 * t,
                            0.3 * math.sin(0.7 * t), 0.1 * math.cos(0.4 * t))
            _cmd, st = ctl.step(st, m)
            k += 1
        next_t += per_update / rate_hz
        time.sleep(max(0.0, next_t - time.monotonic()))
    conn.send(len(ctl.stats.solve_times_s))


class SolverLoad:
    """An MPC's solves beside the loop, results unused (``--solver-load``)."""

    def __init__(self, rate_hz: float) -> None:
        self._load = _Beside(_solver_load, (rate_hz,), "bench-solver-load", "the solver load")
        self.solves = 0

    def close(self) -> None:
        self.solves = self._load.close()


def run_rig(rate_hz: float, seconds: float, channel: str, law: str = "smooth",
            console: str | None = None, solver_load: bool = False) -> dict[str, Any]:
    """The loop on the end-to-end rig for ``seconds`` at ``rate_hz`` (``console``: with the
    operator console open and that viewer reading it, :class:`ConsoleViewer`;
    ``solver_load``: with :class:`SolverLoad` beside it)."""
    from cybercarpet.live.drives.cia402 import Cia402Config, Cia402Platform
    from cybercarpet.live.drives.sim402 import SimulatedCia402Drive
    from cybercarpet.live.log import LogWriter
    from cybercarpet.live.loop import LiveLoop, log_metadata
    from cybercarpet.live.safety import SafetySupervisor
    from cybercarpet.live.sim import DEFAULT_SIM_START, TrackerEmulator, drive_source
    from cybercarpet.live.tracker.udp_json import UdpJsonTracker, UdpJsonTrackerConfig
    from cybercarpet.live.vr_out import VrOutConfig, VrPublisher
    from cybercarpet.scenarios import get_scenario

    cfg, controller = _controller(law, rate_hz)  # the default limits, as the e2e rig
    lim = cfg.limits
    can_cfg = Cia402Config(
        interface="virtual", channel=channel, belt_node_id=1, turntable_node_id=2,
        belt_counts_per_rev=4096, belt_gear_ratio=8.0, belt_metres_per_rev=0.5,
        turntable_counts_per_rev=10000, turntable_gear_ratio=50.0, sdo_timeout_s=0.2,
        response_timeout_s=0.05, state_timeout_s=0.5, drive_watchdog_s=0.1,
        belt_quick_stop_decel_m_s2=lim.a_max_m_s2,
        turntable_quick_stop_decel_rad_s2=lim.eta_max_rad_s2)
    safety = dataclasses.replace(cfg.safety_config(), dt_s=1.0 / rate_hz)
    walker = get_scenario("square")
    with tempfile.TemporaryDirectory() as tmp, \
            SimulatedCia402Drive(channel, 1, time_constant_s=0.01) as belt, \
            SimulatedCia402Drive(channel, 2, time_constant_s=0.01) as turntable:
        tracker = UdpJsonTracker(UdpJsonTrackerConfig(host="127.0.0.1", port=0))
        emulator = TrackerEmulator(walker, drive_source(belt, turntable, can_cfg),
                                   tracker.address[1], start=DEFAULT_SIM_START, rate_hz=200.0,
                                   walk_on_start=False)
        log = LogWriter(Path(tmp) / "bench.mcap", metadata=log_metadata(
            cfg.controller, controller, cfg.platform.radius_m, walker.name, "benchmark"))
        vr = VrPublisher(VrOutConfig(json_port=9))  # discard port: nothing listens
        viewer = publisher = None
        if console:
            from cybercarpet.console.state import ConsolePublisher

            viewer = ConsoleViewer(console)
            publisher = ConsolePublisher(viewer.console.state_port)
        loop = LiveLoop(controller, SafetySupervisor(safety), tracker,
                        Cia402Platform(can_cfg), vr=vr, log=log, walker=walker.name,
                        on_cycle=emulator.begin_walk_when_running, console=publisher)
        loop.warm_up()
        load = SolverLoad(rate_hz) if solver_load else None
        emulator.start()
        try:
            result = loop.run(seconds)
        finally:
            emulator.stop()
            if viewer is not None:
                viewer.close()
            if load is not None:
                load.close()
        log_size = (Path(tmp) / "bench.mcap").stat().st_size
    if emulator.error is not None:
        raise RuntimeError(f"tracker emulator failed: {emulator.error!r}")
    late = result.lateness_s
    return {
        "law": law + (f" + console ({viewer.kind})" if viewer is not None else "")
        + (" + an MPC's solves beside it (results unused)" if load is not None else ""),
        "solver_load_solves": None if load is None else load.solves,
        "console": None if viewer is None else {
            "viewer": viewer.kind, "frames_sent": publisher.stats["sent"],  # type: ignore[union-attr]
            "frames_received": viewer.received},
        "rate_hz": rate_hz,
        "seconds": seconds,
        "cycles": result.cycles,
        "overruns": result.overruns,
        "skipped": result.skipped,
        "final_mode": result.final_mode,
        "faults": result.faults,
        "step_s": {"p50": _pct(result.step_s, 50), "p99": _pct(result.step_s, 99)},
        "jitter_s": {"p50": _pct(late, 50), "p99": _pct(late, 99), "max": float(late.max())},
        "cycle_s": {"p50": _pct(result.cycle_s, 50), "p99": _pct(result.cycle_s, 99)},
        "latency_s": {"p50": _pct(result.latency_s, 50), "p99": _pct(result.latency_s, 99),
                      "n": len(result.latency_s)},
        "log_bytes": log_size,
        "log_backlog_max": loop.log_backlog_max,
        "_raw": {"step": np.asarray(result.step_s), "late": np.asarray(late),
                 "cycle": np.asarray(result.cycle_s), "latency": np.asarray(result.latency_s)},
    }


def combine_blocks(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One law's blocks as one result: counts summed (and each block's overruns kept), the
    percentiles over all cycles (each block keeps its raw times under ``_raw``)."""
    if len(runs) == 1:
        r = dict(runs[0])
    else:
        r = dict(runs[-1])
        for key in ("seconds", "cycles", "overruns", "skipped"):
            r[key] = sum(b[key] for b in runs)
        r["faults"] = [f for b in runs for f in b["faults"]]
        raw = {k: np.concatenate([b["_raw"][k] for b in runs]) for k in runs[0]["_raw"]}
        r["step_s"] = {"p50": _pct(raw["step"], 50), "p99": _pct(raw["step"], 99)}
        r["jitter_s"] = {"p50": _pct(raw["late"], 50), "p99": _pct(raw["late"], 99),
                         "max": float(raw["late"].max())}
        r["cycle_s"] = {"p50": _pct(raw["cycle"], 50), "p99": _pct(raw["cycle"], 99)}
        r["latency_s"] = {"p50": _pct(raw["latency"], 50), "p99": _pct(raw["latency"], 99),
                          "n": len(raw["latency"])}
        r["log_backlog_max"] = max(b["log_backlog_max"] for b in runs)
    r["block_overruns"] = [b["overruns"] for b in runs]
    r.pop("_raw", None)
    return r


def bare_supervisor_time(rate_hz: float, n: int = 20_000) -> dict[str, float]:
    """``SafetySupervisor.step`` in a tight loop (running, a fresh sample every cycle)."""
    from cybercarpet.live.config import load_config
    from cybercarpet.live.safety import Mode, SafetySupervisor
    from cybercarpet.live.types import PlatformState, TrackerSample

    cfg = dataclasses.replace(load_config(None).safety_config(), dt_s=1.0 / rate_hz)
    sup = SafetySupervisor(cfg)
    ok = PlatformState(stamp_s=0.0, theta_rad=0.0, v_m_s=0.0, omega_rad_s=0.0)
    now = 1.0

    def sample(k: int) -> TrackerSample:
        return TrackerSample(now, now, k, 0.1, 0.0, 0.0)

    sup.step(0.0, 0.0, sample(0), ok, now)
    if not (sup.arm() and sup.start()):
        raise RuntimeError("the supervisor did not arm")
    times = np.empty(n)
    for i in range(n):
        now += cfg.dt_s
        smp = sample(i + 1)
        t = time.perf_counter()
        out = sup.step(0.3, 0.1, smp, ok, now)
        times[i] = time.perf_counter() - t
    if out.mode is not Mode.RUNNING:
        raise RuntimeError(f"the supervisor left RUNNING: {out.mode}")
    return {"p50": _pct(times, 50), "p99": _pct(times, 99)}


def _us(x: float) -> str:
    return f"{x * 1e6:8.0f}"


def report(results: list[dict[str, Any]]) -> str:
    lines = [f"live loop benchmark, {platform.node()}, python {platform.python_version()}, "
             f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end", ""]
    for r in results:
        b = r["baseline_jitter_s"]
        s = r["bare_step_s"]
        j = r["jitter_s"]
        lines += [
            f"{r['law']}, {r['rate_hz']:g} Hz, {r['seconds']:g} s: {r['cycles']} cycles, "
            f"{r['overruns']} overruns ({100 * r['overruns'] / max(1, r['cycles']):.1f} %), "
            f"{r['skipped']} skipped; ended {r['final_mode']}"
            + (f"; faults: {r['faults']}" if r["faults"] else "")
            + (f"; overruns per block {r['block_overruns']}"
               if len(r["block_overruns"]) > 1 else ""),
            "                               p50 [us]  p99 [us]  max [us]",
            f"  controller step in loop     {_us(r['step_s']['p50'])}  {_us(r['step_s']['p99'])}",
            f"  controller step, bare       {_us(s['p50'])}  {_us(s['p99'])}"
            f"      ratio p50 {r['step_s']['p50'] / s['p50']:.2f}",
            f"  supervisor step, bare       {_us(r['bare_supervisor_s']['p50'])}  "
            f"{_us(r['bare_supervisor_s']['p99'])}",
            f"  cycle jitter (start-dline)  {_us(j['p50'])}  {_us(j['p99'])}  {_us(j['max'])}",
            f"  empty-cycle jitter baseline {_us(b['p50'])}  {_us(b['p99'])}  {_us(b['max'])}"
            f"      ratio p50 {j['p50'] / b['p50']:.2f}, p99 {j['p99'] / b['p99']:.2f}"
            f"  (baseline: {b['overruns']} overruns in {b['cycles']} empty cycles)",
            f"  cycle time                  {_us(r['cycle_s']['p50'])}  {_us(r['cycle_s']['p99'])}"
            f"      period {1e6 / r['rate_hz']:.0f} us",
            f"  latency packet -> CAN frame {_us(r['latency_s']['p50'])}  "
            f"{_us(r['latency_s']['p99'])}            ({r['latency_s']['n']} samples; "
            f"period {1e6 / r['rate_hz']:.0f} us)",
            f"  log: {r['log_bytes'] / 1e6:.1f} MB, writer backlog max {r['log_backlog_max']} "
            f"records",
        ]
        if r.get("console"):
            c = r["console"]
            lines.append(f"  console open ({c['viewer']}): {c['frames_sent']} frames sent, "
                         f"{c['frames_received']} read by the page")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.live_loop", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="run time per rate (60)")
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    p.add_argument("--baseline-seconds", type=float, default=None,
                   help="empty-cycle baseline per rate (default: a quarter of --seconds, at "
                        "least 5 s)")
    p.add_argument("--laws", nargs="+", default=["smooth"],
                   help="[controller] laws to run, one after the other at each rate, e.g. "
                        "'smooth mpc' for the MPC's jitter against the smooth law's (smooth)")
    p.add_argument("--console", action="store_true",
                   help="also run each law with the operator console open (a page reading it)"
                        ": the jitter against the run without, in the same run")
    p.add_argument("--solver-load", action="store_true",
                   help="also run each law but mpc with an MPC's solves beside it, results "
                        "unused: what their load on the machine costs the loop")
    p.add_argument("--repeats", type=int, default=1,
                   help="blocks of --seconds per law and rate, the laws alternating block by "
                        "block; the figures are over all blocks (1)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args(argv)
    if not (args.seconds > 0):
        p.error("--seconds must be > 0")
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    base_s = args.baseline_seconds or max(5.0, args.seconds / 4)
    results = []
    for i, rate in enumerate(args.rates):
        print(f"{rate:g} Hz: empty-cycle baseline {base_s:g} s ...", file=sys.stderr)
        baseline = baseline_jitter(rate, base_s)
        bare_sup = bare_supervisor_time(rate)
        bare = {law: bare_step_time(rate, law) for law in args.laws}
        viewers: list[str | None] = [None]
        if args.console:
            viewers += [v for v in VIEWERS
                        if v != "chromium" or os.path.exists("/usr/bin/chromium")]
        variants = [(law, console, False) for law in args.laws for console in viewers]
        if args.solver_load:
            variants += [(law, None, True) for law in args.laws if law != "mpc"]
        blocks: dict[tuple[str, str | None, bool], list[dict[str, Any]]] = {}
        for rep in range(args.repeats):
            for j, (law, console, load) in enumerate(variants):
                what = f" with the console open ({console})" if console else ""
                what += " with an MPC's solves beside it" if load else ""
                block = f" (block {rep + 1} of {args.repeats})" if args.repeats > 1 else ""
                print(f"{rate:g} Hz: {law} loop on the rig{what} {args.seconds:g} s"
                      f"{block} ...", file=sys.stderr)
                blocks.setdefault((law, console, load), []).append(run_rig(
                    rate, args.seconds, f"bench-{os.getpid()}-{i}-{j}-{rep}", law, console,
                    load))
        for (law, _console, _load), runs in blocks.items():
            r = combine_blocks(runs)
            r["baseline_jitter_s"] = baseline
            r["bare_step_s"] = bare[law]
            r["bare_supervisor_s"] = bare_sup
            results.append(r)
    text = report(results)
    print(text)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
