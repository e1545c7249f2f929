"""What the Foxglove channels cost the live loop (not a test).

Usage (from the repository root)::

    python -m benchmarks.log_cost                    # 3 rounds of 10 s runs at 250 Hz
    python -m benchmarks.log_cost --seconds 5 --rounds 2
    python -m benchmarks.log_cost --json out.json

Each round runs the real ``cybercarpet run --rate 250 --duration 10`` (the embedded default
configuration: simulated platform and walker, the MCAP log on) four times, in turn:

* ``off``: the Foxglove channels off (``[log] foxglove_tf_rate_hz = 0``,
  ``foxglove_scene_rate_hz = 0`` in a temporary config): the project's own channels only;
* ``on``: the default, ``/tf`` at 50 Hz and ``/scene`` at 10 Hz in the log;
* ``stream``: the default and ``--foxglove 0``, with a client connected over the Foxglove
  WebSocket protocol and subscribed to every advertised channel for the whole run (on a
  thread of this process, as Foxglove would be on the same machine); the per-cycle channels
  are streamed at the default cap of 50 Hz;
* ``stream-full``: the same with ``--foxglove-rate 0``, every cycle streamed (what the cap
  saves).

Figures per variant, from the run's own log and summary:

* cycle jitter p50 / p99 / max: a cycle's start minus its deadline.  The loop logs every cycle
  at its start time ``t_k`` and its grid starts at ``t_0`` (the ``loop started`` event, whose
  ``run_s`` is 0), and its deadlines are ``t_0 + n T`` with the missed ones skipped
  (``cybercarpet.live.timing``), so the lateness is ``(t_k - t_0) mod T``;
* overruns per run (``run --json``: cycles that ended after the next deadline);
* CPU time of the whole ``run`` process per cycle (its user + system time, sampled from
  ``/proc/PID/stat`` every 20 ms, Linux), over the cycles from 0.5 s after the first to 0.5 s
  before the last (no start-up, no closing): it includes the log thread's JSON encoding and
  the stream -- the log reports no per-thread time, and this is the cost that competes with
  the cycle for the machine's cores;
* for the ``stream`` variants, the messages the client received.

Ratios are to ``off``, measured in the same run (the variants alternate, so a change in load
hits all of them alike).  Shared machines are noisy: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cybercarpet.live.log import read_log

_VARIANTS = ("off", "on", "stream", "stream-full")
#: ratio to "off" -> the figure it divides
_RATIOS = {"jitter_p50_ratio": "jitter_p50_us", "jitter_p99_ratio": "jitter_p99_us",
           "overruns_ratio": "overruns_per_run", "cpu_ratio": "cpu_us_per_cycle"}
_URL = re.compile(r"listening: foxglove (ws://\S+)")


def _config(folder: Path, foxglove: bool) -> Path:
    text = (resources.files("cybercarpet") / "data" / "default-live.toml").read_text("utf-8")
    if not foxglove:
        old = "flush_interval_s = 0.5\n"
        assert old in text, "the default config's [log] section changed"
        text = text.replace(old, old + "foxglove_tf_rate_hz = 0\nfoxglove_scene_rate_hz = 0\n")
    path = folder / ("foxglove-on.toml" if foxglove else "foxglove-off.toml")
    path.write_text(text, encoding="utf-8")
    return path


def _client(url: str, counts: dict[str, int], stop: threading.Event) -> None:
    """A Foxglove WebSocket client subscribed to every channel until the server goes."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                 open_timeout=30) as ws:
        subscribed = False
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                return
            if isinstance(msg, bytes):
                counts["messages"] += 1
                counts["bytes"] += len(msg)
            elif not subscribed:
                body = json.loads(msg)
                if body.get("op") == "advertise":
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in body["channels"]]}))
                    subscribed = True


def _cpu_sampler(pid: int, samples: list[tuple[float, float]], stop: threading.Event) -> None:
    """(monotonic time, user + system CPU seconds of ``pid``) every 20 ms, from
    ``/proc/PID/stat`` (Linux; nothing elsewhere).  The loop's log times are on the same
    monotonic clock, so the CPU of its cycles alone can be cut out (not the start-up's)."""
    tick = os.sysconf("SC_CLK_TCK")
    path = f"/proc/{pid}/stat"
    while not stop.is_set():
        try:
            with open(path) as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return
        samples.append((time.monotonic(), (int(fields[11]) + int(fields[12])) / tick))
        time.sleep(0.02)


def _from_log(log_path: Path, rate_hz: float) -> tuple[np.ndarray, float, float]:
    """The lateness of every cycle, and the times of the first and last cycle."""
    log = read_log(log_path)
    (t0,) = [e["t_s"] - e["run_s"] for e in log.channels["/events"]
             if e["message"].startswith("loop started")]
    t = np.array([m["t_s"] for m in log.channels["/safety"]])
    period = 1.0 / rate_hz
    return np.mod(t - t0 + 1e-9, period) - 1e-9, float(t[0]), float(t[-1])


def run_once(variant: str, folder: Path, rate_hz: float, seconds: float,
             n: int) -> dict[str, Any]:
    """One ``cybercarpet run`` of ``variant``; its figures."""
    log_path = folder / f"{variant}-{n}.mcap"
    cmd = [sys.executable, "-m", "cybercarpet", "run", "--config",
           str(_config(folder, variant != "off")), "--rate", f"{rate_hz:g}",
           "--duration", f"{seconds:g}", "--operator-port", "0", "--log", str(log_path),
           "--json", "--quiet"]
    if variant.startswith("stream"):
        cmd += ["--foxglove", "0"]
    if variant == "stream-full":
        cmd += ["--foxglove-rate", "0"]
    env = dict(os.environ, CYBERCARPET_OPERATOR_KEY="log-cost-benchmark-key-0123")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, stdin=subprocess.DEVNULL)
    counts = {"messages": 0, "bytes": 0}
    stop = threading.Event()
    cpu: list[tuple[float, float]] = []
    sampler = threading.Thread(target=_cpu_sampler, args=(proc.pid, cpu, stop), daemon=True)
    sampler.start()
    client = None
    err_lines: list[str] = []
    assert proc.stderr is not None
    if variant.startswith("stream"):
        for line in proc.stderr:
            err_lines.append(line)
            m = _URL.search(line)
            if m:
                client = threading.Thread(target=_client, args=(m[1], counts, stop),
                                          daemon=True)
                client.start()
                break
    out, err = proc.communicate(timeout=seconds + 120)
    stop.set()
    sampler.join(5)
    if client is not None:
        client.join(10)
    if proc.returncode != 0:
        raise SystemExit(f"{variant}: cybercarpet run exited {proc.returncode}:\n"
                         + "".join(err_lines) + err)
    summary = json.loads(out.strip().splitlines()[-1])
    late, first, last = _from_log(log_path, rate_hz)
    log_path.unlink()
    # CPU of the cycles between 0.5 s after the first and 0.5 s before the last (no start-up,
    # no closing of the log), per cycle run in that window
    a, b = first + 0.5, last - 0.5
    if len(cpu) >= 2 and b > a:
        ts, cs = np.array(cpu).T
        cpu_s = float(np.interp(b, ts, cs) - np.interp(a, ts, cs))
        window_cycles = (b - a) * rate_hz
    else:
        cpu_s, window_cycles = math.nan, math.nan
    return {"variant": variant, "cycles": summary["cycles"], "overruns": summary["overruns"],
            "skipped": summary["skipped_cycles"], "cpu_s": cpu_s,
            "cpu_cycles": window_cycles, "lateness_s": late,
            "stream_messages": counts["messages"], "stream_bytes": counts["bytes"]}


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else math.nan


def summarise(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per variant: jitter p50/p99/max (pooled cycles), overruns per run, CPU per cycle."""
    out: dict[str, dict[str, float]] = {}
    for v in _VARIANTS:
        rs = [r for r in runs if r["variant"] == v]
        if not rs:
            continue
        late = np.concatenate([r["lateness_s"] for r in rs])
        cycles = sum(r["cycles"] for r in rs)
        out[v] = {"runs": len(rs), "cycles": cycles,
                  "jitter_p50_us": _pct(late, 50) * 1e6, "jitter_p99_us": _pct(late, 99) * 1e6,
                  "jitter_max_us": float(late.max()) * 1e6,
                  "overruns_per_run": sum(r["overruns"] for r in rs) / len(rs),
                  "skipped_per_run": sum(r["skipped"] for r in rs) / len(rs),
                  "cpu_us_per_cycle": (sum(r["cpu_s"] for r in rs)
                                       / sum(r["cpu_cycles"] for r in rs) * 1e6),
                  "stream_messages_per_run": sum(r["stream_messages"] for r in rs) / len(rs),
                  "stream_kB_per_run": sum(r["stream_bytes"] for r in rs) / len(rs) / 1e3}
    base = out.get("off")
    if base:
        for fig in out.values():
            for ratio, key in _RATIOS.items():
                fig[ratio] = fig[key] / base[key] if base[key] else math.nan
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.log_cost",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=250.0, metavar="HZ")
    ap.add_argument("--seconds", type=float, default=10.0, metavar="S")
    ap.add_argument("--rounds", type=int, default=3, metavar="N")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    print(f"{os.cpu_count()} cores, load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; "
          f"{args.rounds} rounds of {', '.join(_VARIANTS)} at {args.rate:g} Hz, "
          f"{args.seconds:g} s each", flush=True)
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="log-cost-") as tmp:
        folder = Path(tmp)
        # one run first, not counted: numba's cache is loaded (or compiled) once
        run_once("off", folder, args.rate, 1.0, -1)
        for n in range(args.rounds):
            for v in _VARIANTS:
                t = time.monotonic()
                r = run_once(v, folder, args.rate, args.seconds, n)
                runs.append(r)
                print(f"  round {n + 1} {v:6s}: {r['cycles']} cycles, {r['overruns']} overruns, "
                      f"jitter p99 {_pct(r['lateness_s'], 99) * 1e6:.0f} us, CPU "
                      f"{r['cpu_s'] / r['cpu_cycles'] * 1e6:.0f} us/cycle"
                      + (f", {r['stream_messages']} messages streamed"
                         if v.startswith("stream") else "")
                      + f" ({time.monotonic() - t:.0f} s)", flush=True)
    figures = summarise(runs)
    load1 = os.getloadavg()
    print(f"\n{'variant':11s} {'jitter p50':>11s} {'p99':>9s} {'max':>9s} {'overruns':>9s} "
          f"{'CPU/cycle':>10s}   ratios to off (p50, p99, overruns, CPU)")
    for v, f in figures.items():
        print(f"{v:11s} {f['jitter_p50_us']:8.0f} us {f['jitter_p99_us']:6.0f} us "
              f"{f['jitter_max_us']:6.0f} us {f['overruns_per_run']:9.1f} "
              f"{f['cpu_us_per_cycle']:7.0f} us   "
              + ", ".join(f"{f.get(r, math.nan):.2f}" for r in _RATIOS))
    for v in ("stream", "stream-full"):
        if v in figures:
            s = figures[v]
            print(f"{v}: {s['stream_messages_per_run']:.0f} messages "
                  f"({s['stream_kB_per_run']:.0f} kB) received per run")
    print(f"load average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps({"rate_hz": args.rate, "seconds": args.seconds,
                                         "rounds": args.rounds, "load_start": load0,
                                         "load_end": load1, "figures": figures}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
