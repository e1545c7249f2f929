"""The ``run`` and ``replay`` subcommands: the live system of paper 1, Fig. 1.

* ``run [--config FILE] [--duration S] [--log FILE] [--rate HZ]`` -- the fixed-rate live
  loop (:mod:`cybercarpet.live.loop`).  Without ``--config`` it runs the embedded default:
  simulated platform and a simulated walker on the "square" scenario.
* ``replay LOG [--json] [--out DIR]`` -- the summary metrics (the keys of ``simulate
  --json``) and, with ``--out``, the plots of ``simulate``, rebuilt from a run's MCAP log.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`; this module imports only the
shared :mod:`cybercarpet.interfaces.common`, never ``cli`` (no import cycle).  The heavy
modules are imported inside the handlers so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from cybercarpet.interfaces import common as _cli  # shared with cli.py, which registers us
from cybercarpet.live.foxglove_stream import DEFAULT_FOXGLOVE_PORT, DEFAULT_STREAM_RATE_HZ

UsageError = _cli.UsageError
_one_line = _cli._one_line

DEFAULT_OPERATOR_PORT = 5560
#: TCP port of the console page when ``--console`` is given without one.
DEFAULT_CONSOLE_PORT = 8770  # (Foxglove's WebSocket takes 8765)

#: Keys ``run --json`` prints after those of ``simulate --json`` (which are present only when
#: the controller ran).
RUN_JSON_KEYS: tuple[tuple[str, str], ...] = (
    ("cycles", "control cycles run"),
    ("overruns", "cycles that ended after the next deadline"),
    ("skipped_cycles", "grid points skipped because a cycle ran one period or more late"),
    ("final_mode", "supervisor mode at the end: DISARMED, ARMED, RUNNING, STOPPING, STOPPED, "
                   "ESTOP"),
    ("stop_reason", "reason of the last stop the supervisor recorded ('' if none)"),
    ("faults", "faults that ended the run, each 'at T s: what' (T: time since the run "
               "started)"),
    ("log", "the MCAP log file"),
    ("log_failed", "true if the log could not be written to the end (a full disk, for "
                   "instance): control went on; exit status 1"),
    ("log_lost_cycles", "cycles that were not logged because the log failed"),
)
#: Keys ``replay --json`` prints after those of ``simulate --json`` (present only when the
#: controller ran), from the log's /safety and /events channels.
REPLAY_JSON_KEYS: tuple[tuple[str, str], ...] = (
    ("controller_ran", "false if the controller never stepped (e.g. faulted at once): then "
                       "only the keys below are printed"),
    ("cycles", "control cycles in the log"),
    ("final_mode", "supervisor mode in the last cycle"),
    ("stop_reason", "reason of the last stop the supervisor recorded ('' if none)"),
    ("faults", "the log's fault events, each 'at T s: what' (T: time since the run started)"),
    ("counters", "the supervisor's cumulative counters at the end (accepted, rejected_<reason>, "
                 "stops, ...)"),
    ("tracker_counters", "the tracker source's counters at the end (datagrams received, "
                         "accepted, dropped by reason; for the simulated tracker its samples "
                         "taken, dropped, outliers, superseded and delivered)"),
    ("events", "every /events record: {t_s (time since the run started), kind, message}"),
)


def _keys_text(*groups: tuple[tuple[str, str], ...]) -> str:
    width = max(len(k) for g in groups for k, _ in g)
    return "\n".join(f"  {k:<{width}}  {doc}" for g in groups for k, doc in g)


_RUN_DESCRIPTION = """\
Run the live control loop of paper 1, Fig. 1, at a fixed rate: every cycle the newest walker
pose from the tracker and the platform state from the drives go into the controller, its
command through the safety supervisor to the drives; the walker's virtual pose goes to the
VR output and the cycle to the MCAP log.

Without --config the embedded default runs: a simulated platform and a simulated walker on the
"square" scenario (nothing touches hardware or another machine). With a file, every key is
described in docs/live-config.md; docs/live.md explains the loop.

The loop arms and starts by itself at launch, as soon as the drives are ok and a tracker sample
is accepted. Ctrl-C (SIGINT) or SIGTERM makes a controlled stop (both axes ramped to zero
within the limits), closes the drives and the log, and exits; a second Ctrl-C is an emergency
stop. While it runs, UDP datagrams to 127.0.0.1:PORT (--operator-port) are operator
commands, each answered with one line: stop, estop and status as one word, e.g.
  echo -n estop | nc -u -w1 127.0.0.1 5560
and arm, start and quit signed with the operator key ('cybercarpet operator COMMAND'; the key
comes from $CYBERCARPET_OPERATOR_KEY or [operator] key_file, else it is generated and printed
at start).
"""

_RUN_EPILOG = """\
A status line is printed on stderr every second (unless --quiet): time, supervisor mode,
walker radius, set-points, overruns. Before the loop starts, one line per bound socket is
printed on stderr (also with --quiet): 'cybercarpet run: listening: tracker udp://HOST:PORT
(udp json|natnet)', '... listening: operator udp://HOST:PORT' (the last), and '... sending:
vr udp://HOST:PORT (json|osc)' per VR output. At the
end the run's summary is printed (--json: one object with the keys of 'simulate --json', when
the controller ran, followed by the keys below).

Exit status: 0 after a normal end (duration, Ctrl-C, quit, an operator stop), 1 when a fault
ended the run (the reason is printed and in the log) or the log could not be written to the
end (control goes on; the last line says what was logged and what was lost), 2 bad input or a
failed start (config file, options, log path that exists, port in use, drives or CAN interface
that cannot be opened or do not answer), with one line naming the problem; a failed start
leaves no log."""


def add_run(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``run``."""
    p = subparsers.add_parser(
        "run", parents=[common], help="run the live control loop (default: in simulation)",
        description=_RUN_DESCRIPTION,
        epilog=_RUN_EPILOG.replace(
            "\n\nExit status:", "\n\nJSON keys (SI units): those of 'simulate --json' when "
            "the controller ran\n" + _keys_text(_live_summary_keys()) + "\nthen\n"
            + _keys_text(RUN_JSON_KEYS) + "\n\nExit status:"),
        formatter_class=_cli._Formatter,
    )
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="platform configuration (TOML, docs/live-config.md); default: the "
                        "embedded simulated platform and walker")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop (controlled) after S seconds (default: run until Ctrl-C)")
    p.add_argument("--log", default=None, metavar="FILE|DIR/",
                   help="MCAP log file, or a directory (existing, or ending in /) to write "
                        "cybercarpet-{timestamp}.mcap in (default: [log] path of the config, "
                        "cybercarpet-{timestamp}.mcap); an existing file is never overwritten")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="loop rate, 1 ... 1000 Hz (default: [loop] rate_hz of the config, "
                        "500)")
    p.add_argument("--operator-port", type=int, default=DEFAULT_OPERATOR_PORT, metavar="PORT",
                   help=f"UDP port of the operator socket on 127.0.0.1 (default: "
                        f"{DEFAULT_OPERATOR_PORT}; 0: any free port, printed at start)")
    p.add_argument("--console", type=int, nargs="?", const=DEFAULT_CONSOLE_PORT, default=None,
                   metavar="PORT",
                   help=f"serve the operator console in the browser (docs/console.md) on "
                        f"http://127.0.0.1:PORT/ (default {DEFAULT_CONSOLE_PORT}; 0: a free "
                        f"port), from a process beside the loop; its address is printed at "
                        f"start, with ?token=KEY when the key was generated")
    p.add_argument("--console-bind", default=None, metavar="ADDR",
                   help="address the console listens on (default 127.0.0.1: this machine "
                        "only); another address needs --console-allow")
    p.add_argument("--console-allow", action="append", default=None, metavar="NET",
                   help="client address or network the console serves with a non-loopback "
                        "--console-bind (repeatable, e.g. 192.168.1.0/24)")
    p.add_argument("--keyboard", action="store_true",
                   help="steer the simulated walker from the keyboard instead of the "
                        "[sim] scenario: up/down (or w/s) walk faster/slower, left/right "
                        "(or a/d) turn, space stands still, q stops (needs a terminal and the "
                        "simulated tracker)")
    p.add_argument("--json", action="store_true",
                   help="print the final summary as one JSON object")
    p.add_argument("--check", action="store_true",
                   help="validate the config and open every interface (bind the tracker and "
                        "operator sockets, open the VR output and the CAN bus, read each "
                        "drive's identity 0x1000/0x1018 over SDO) without enabling a drive or "
                        "creating the log, then exit: 0, or 2 with one line naming what failed")
    p.add_argument("--foxglove", type=int, nargs="?", const=DEFAULT_FOXGLOVE_PORT, default=None,
                   metavar="PORT",
                   help=f"also stream the log's channels (/tf, /scene and the project's own) "
                        f"live over the Foxglove SDK's WebSocket server on 127.0.0.1:PORT "
                        f"(default PORT {DEFAULT_FOXGLOVE_PORT}; 0: any free port), fed by "
                        f"the log thread, stopped when the loop ends; 'listening: foxglove "
                        f"ws://HOST:PORT' is printed at start; connect Foxglove there "
                        f"(docs/logs.md)")
    p.add_argument("--foxglove-bind", default=None, metavar="ADDR",
                   help="address of the Foxglove server (default 127.0.0.1, this machine "
                        "only); another address needs --foxglove-allow")
    p.add_argument("--foxglove-allow", action="append", default=None, metavar="NET",
                   help="IPv4 address or network allowed to connect to a non-loopback "
                        "--foxglove-bind (repeatable, e.g. 192.168.1.0/24); others are "
                        "refused")
    p.add_argument("--foxglove-rate", type=float, default=DEFAULT_STREAM_RATE_HZ, metavar="HZ",
                   help=f"stream the per-cycle channels (/platform, /safety, ...) at most at HZ "
                        f"(default {DEFAULT_STREAM_RATE_HZ:g}; 0: every cycle); /tf, /scene, "
                        f"/events and /counters are streamed in full, the log keeps every "
                        f"cycle")
    p.set_defaults(func=cmd_run)


def add_replay(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``replay``."""
    summary_keys = _live_summary_keys()
    p = subparsers.add_parser(
        "replay", parents=[common], help="summary metrics and plots of a live run's log",
        description="Read the MCAP log of a 'cybercarpet run' and print the summary metrics "
                    "of 'simulate'\n(--json: its keys) and the run's safety story: how it "
                    "ended, its faults, the supervisor's\ncounters and its events, in time "
                    "since the run started. The controller, its law and\nthe platform radius "
                    "are those recorded in the log: the controller is rebuilt from the\nlog "
                    "and re-run on the logged measurements, which reproduces the live run's "
                    "channels\nexactly. A "
                    "truncated log (killed run) replays\nup to its end, with a warning. A log "
                    "whose controller never stepped (it faulted at once, or\nnever armed) "
                    "has no metrics: replay says so and prints the story.",
        epilog=("JSON keys (SI units): those of 'simulate --json' when the controller ran\n"
                + _keys_text(summary_keys) + "\nthen\n" + _keys_text(REPLAY_JSON_KEYS)
                + "\n\nExit status: 0 ok, 2 missing, unreadable or not a live-loop log."),
        formatter_class=_cli._Formatter,
    )
    p.add_argument("log", type=Path, metavar="LOG", help="MCAP log written by 'cybercarpet run'")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="also write DIR/timeseries.csv, DIR/metrics.json and the plots")
    p.set_defaults(func=cmd_replay)


def add_config(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``config``."""
    p = subparsers.add_parser(
        "config", parents=[common], help="print the embedded default live configuration",
        description="Print the embedded default configuration of 'cybercarpet run' (TOML: a "
                    "simulated\nplatform and walker; every key is described in "
                    "docs/live-config.md), to copy and edit:\n  cybercarpet config --default "
                    "> rig.toml",
        epilog="Exit status: 0 ok, 2 bad options.", formatter_class=_cli._Formatter,
    )
    p.add_argument("--default", action="store_true", required=True,
                   help="print the embedded default configuration on stdout")
    p.set_defaults(func=cmd_config)


def cmd_config(args: argparse.Namespace, ui: _cli.UI) -> int:
    """Handler of ``config``: the embedded default file, byte for byte."""
    from importlib import resources

    from cybercarpet.live.config import DEFAULT_CONFIG_RESOURCE

    text = (resources.files("cybercarpet") / "data" / DEFAULT_CONFIG_RESOURCE).read_text(
        encoding="utf-8")
    ui.out.write(text)
    return _cli.EXIT_OK


#: How the ``simulate --json`` keys that name its options read for a live run or a replay
#: (which have no --law or --boundary: the law and the platform radius come from the config,
#: and in a replay from the log).
_LIVE_KEY_DOCS: dict[str, str] = {
    "scenario": "the walk: the [sim] scenario, path:FILE for a [sim] path, or the tracker "
                "source (udp, natnet)",
    "law": "the [controller] law of the config (recorded in the log)",
    "left_platform": "true if max_radius > platform.radius_m of the config (recorded in the "
                     "log)",
    "status": "how the walk ended: ok | left_platform (max_radius > platform.radius_m); the "
              "supervisor's verdicts are in the keys below",
}


def _live_summary_keys() -> tuple[tuple[str, str], ...]:
    return tuple((k, _LIVE_KEY_DOCS.get(k, doc)) for k, doc in _cli.JSON_KEYS)


# ---------------------------------------------------------------------------- run
def build_adapters(cfg: Any, rate_hz: float | None = None) -> tuple[Any, Any, str]:
    """``(tracker, platform, walker name)`` for a validated :class:`LiveConfig` and the loop
    rate (default ``[loop] rate_hz``; ``run --rate`` overrides it).

    The simulated drives and the simulated tracker follow the ``[sim] platform`` profile
    (``cfg.sim.profile``): its :class:`~cybercarpet.plant.profiles.DriveModel` (bus cycle:
    the loop period) and its :class:`~cybercarpet.plant.profiles.SensingModel`, seeded by
    ``[sim] seed``.

    Raises :class:`UsageError` for a combination that cannot work.
    """
    from cybercarpet.live.sim import (
        DEFAULT_SIM_START,
        SimulatedPlatform,
        SimulatedTracker,
        SimWorld,
    )
    from cybercarpet.scenarios import ScenarioError, get_scenario, load_path_csv

    src = cfg.tracker.source
    backend = cfg.drives.backend
    if src == "sim" and backend != "sim":
        raise UsageError(f"{cfg.source}: tracker.source = \"sim\" (the simulated walker) needs "
                         f"drives.backend = \"sim\", got {backend!r}")
    world = None
    start = cfg.sim.start if cfg.sim.start is not None else DEFAULT_SIM_START
    path = cfg.sim.path_file(cfg.source) if src == "sim" else None
    walker_name = (f"path:{path}" if path is not None else cfg.sim.scenario) if src == "sim" \
        else src
    if backend == "sim":
        try:
            if path is not None:
                walker = load_path_csv(path, start_heading_rad=start.theta_w_rad,
                                       interp=cfg.sim.path_interp)
            else:
                walker = get_scenario(cfg.sim.scenario if src == "sim" else "still",
                                      cfg.sim.seed)
        except ScenarioError as e:
            key = "sim.path" if path is not None else "sim.scenario"
            raise UsageError(f"{cfg.source}: {key}: {_one_line(e)}") from None
        world = SimWorld(walker, start)
        lim = cfg.limits
        # the plant follows set-points as simulate()'s does at the law's level (sampling rule)
        hold = "ramp" if cfg.controller.level == "acceleration" else "step"
        rate = cfg.loop.rate_hz if rate_hz is None else float(rate_hz)
        platform: Any = SimulatedPlatform(world, quick_stop_decel_m_s2=lim.a_max_m_s2,
                                          quick_stop_decel_rad_s2=lim.eta_max_rad_s2,
                                          hold=hold, drives=cfg.sim.profile.drives,
                                          cycle_s=1.0 / rate)
    else:
        from cybercarpet.live.drives.cia402 import Cia402Platform

        try:
            platform = Cia402Platform(cfg.drives.canopen.config)
        except ValueError as e:
            raise UsageError(f"{cfg.source}: drives.canopen: {_one_line(e)}") from None
    try:
        if src == "sim":
            assert world is not None
            tracker: Any = SimulatedTracker(world, cfg.sim.profile.sensing, seed=cfg.sim.seed)
        elif src == "udp":
            from cybercarpet.live.tracker.udp_json import UdpJsonTracker

            tracker = UdpJsonTracker(cfg.tracker.udp.config)
        else:
            from cybercarpet.live.tracker.natnet import NatNetTracker

            tracker = NatNetTracker(cfg.tracker.natnet.config)
    except ValueError as e:
        raise UsageError(f"{cfg.source}: tracker.{src}: {_one_line(e)}") from None
    except OSError as e:
        raise UsageError(f"{cfg.source}: tracker.{src}: cannot open the socket: "
                         f"{e.strerror or e}") from None
    return tracker, platform, walker_name


def cmd_run(args: argparse.Namespace, ui: _cli.UI) -> int:
    """Handler of ``run``."""
    with _library_logging(ui):
        return _run(args, ui)


def _run(args: argparse.Namespace, ui: _cli.UI) -> int:
    from cybercarpet.live.config import ConfigError, LoopConfig, load_config
    from cybercarpet.live.foxglove import FoxgloveScene
    from cybercarpet.live.log import LogWriter
    from cybercarpet.live.loop import (
        LiveLoop,
        OperatorSocket,
        build_controller,
        controller_platform,
        log_metadata,
    )
    from cybercarpet.live.operator import KEY_ENV, load_key
    from cybercarpet.live.safety import SafetySupervisor
    from cybercarpet.live.vr_out import VrPublisher

    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        raise UsageError(_one_line(e)) from None
    rate = cfg.loop.rate_hz if args.rate is None else float(args.rate)
    try:  # the same check as [loop] rate_hz
        LoopConfig(rate)
    except ValueError as e:
        raise UsageError(f"--rate: {_one_line(e)}") from None
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0, got {args.duration:g}")
    try:
        # a standalone law is built for the bounds it must respect: the simulated platform's
        # profile within the supervisor's limits, or those limits for real drives
        profile = cfg.sim.profile if cfg.drives.backend == "sim" else None
        law_platform = controller_platform(profile, cfg.limits)
        controller = build_controller(cfg.controller, rate, law_platform)
    except ValueError as e:
        raise UsageError(f"{cfg.source}: {_one_line(e)}") from None
    try:
        safety = dataclasses.replace(cfg.safety_config(), dt_s=1.0 / rate)
    except ValueError as e:
        raise UsageError(f"--rate {rate:g}: {_one_line(e)}") from None
    if args.keyboard:  # checked before anything is opened or created
        if cfg.tracker.source != "sim":
            raise UsageError(f"--keyboard steers the simulated walker: {cfg.source} has "
                             f"tracker.source = {cfg.tracker.source!r}, not \"sim\"")
        if not sys.stdin.isatty():
            raise UsageError("--keyboard needs a terminal on standard input")
    from cybercarpet.live.tracker import validate_port

    try:  # the one port check of the live system (an out-of-range port is not an OSError)
        validate_port("--operator-port", args.operator_port, allow_zero=True)
    except ValueError as e:
        raise UsageError(_one_line(e)) from None
    foxglove_host = "127.0.0.1" if args.foxglove_bind is None else args.foxglove_bind
    if args.foxglove is None and (args.foxglove_bind is not None or args.foxglove_allow):
        raise UsageError("--foxglove-bind and --foxglove-allow need --foxglove")
    if not (math.isfinite(args.foxglove_rate) and args.foxglove_rate >= 0):
        raise UsageError(f"--foxglove-rate must be >= 0 (0: every cycle), got "
                         f"{args.foxglove_rate:g}")
    if args.foxglove is not None:
        from cybercarpet.live.tracker.base import check_allowed_clients

        try:
            validate_port("--foxglove", args.foxglove, allow_zero=True)
            check_allowed_clients(foxglove_host, args.foxglove_allow,
                                  option="--foxglove-allow", bind_option="--foxglove-bind")
        except ValueError as e:
            raise UsageError(_one_line(e)) from None
    console_host = "127.0.0.1" if args.console_bind is None else args.console_bind
    if args.console is None and (args.console_bind is not None or args.console_allow):
        raise UsageError("--console-bind and --console-allow need --console")
    if args.console is not None:
        _check_console_options(args.console, console_host, args.console_allow)
    from cybercarpet.live.config import resolve_log_path

    option = "--log" if args.log is not None else f"{cfg.source}: log.path"
    if args.log is not None and not args.log.strip():
        raise UsageError("--log: empty path; give a file or a directory ending in /")
    log_path = resolve_log_path(args.log) if args.log is not None else cfg.log.resolve_path()
    if log_path.is_file():
        raise UsageError(f"{option}: file '{log_path}' already exists (a log is never "
                         f"overwritten)")
    if log_path.exists() or log_path.is_symlink():
        raise UsageError(f"{option}: '{log_path}' exists and is not a regular file")
    for parent in log_path.parents:  # the folders are created; none may be a file
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{option}: cannot create '{log_path}': '{parent}' is a "
                                 f"file, not a directory")
            break

    if args.check:
        return _check(cfg, args, ui, log_path, rate)

    opened: list[Any] = []
    try:
        tracker, platform, walker_name = build_adapters(cfg, rate)
        opened.append(tracker)
        try:
            key = load_key(cfg.operator.key_file)
            operator = OperatorSocket(args.operator_port, key=key, budget_s=0.2 / rate,
                                      max_budget_s=0.5 / rate)
        except ValueError as e:
            raise UsageError(f"{cfg.source}: operator: {_one_line(e)}") from None
        except OSError as e:
            raise UsageError(f"--operator-port {args.operator_port}: cannot bind 127.0.0.1:"
                             f"{args.operator_port}: {e.strerror or e}") from None
        opened.append(operator)
        vr = None
        if cfg.vr.udp.enabled or cfg.vr.osc.enabled:
            try:
                vr = VrPublisher(cfg.vr.config)
            except (ValueError, OSError) as e:
                raise UsageError(f"{cfg.source}: vr: {_one_line(e)}") from None
            opened.append(vr)
        from cybercarpet.control.registry import feedback_law

        standalone = feedback_law(cfg.controller.law).standalone()
        meta = log_metadata(cfg.controller, controller, cfg.platform.radius_m, walker_name,
                            cfg.source, law_platform if standalone else None,
                            cfg.platform.safe_radius_m)
        try:
            scene = (FoxgloveScene(cfg.platform.radius_m, cfg.platform.safe_radius_m,
                                   tf_rate_hz=min(cfg.log.foxglove_tf_rate_hz, rate),
                                   scene_rate_hz=cfg.log.foxglove_scene_rate_hz)
                     if cfg.log.foxglove_tf_rate_hz or cfg.log.foxglove_scene_rate_hz else None)
            log = LogWriter(log_path, flush_interval_s=cfg.log.flush_interval_s,
                            fsync=cfg.log.fsync, metadata=meta, scene=scene)
        except (OSError, ValueError) as e:
            reason = getattr(e, "strerror", None) or e
            raise UsageError(f"{option}: cannot create '{log_path}': {reason}") from None
        opened.append(log)
        stream = None
        if args.foxglove is not None:  # fed by the log thread (LogWriter.stream)
            from cybercarpet.live.foxglove_stream import FoxgloveStream

            try:
                stream = FoxgloveStream(log.channel_schemas, port=args.foxglove,
                                        host=foxglove_host, allowed=args.foxglove_allow,
                                        rate_hz=args.foxglove_rate)
            except (OSError, ValueError) as e:
                raise UsageError(f"--foxglove {args.foxglove}: cannot serve on "
                                 f"{foxglove_host}:{args.foxglove}: {_one_line(e)}") from None
            opened.append(stream)
            log.stream = stream
        stats = getattr(tracker, "stats", None)
        if stats is not None:  # the tracker source's counts (rejections by reason) at the end
            log.add_final_counters("tracker", lambda: tracker.stats)
    except BaseException:
        for thing in reversed(opened):
            thing.close()
        raise

    if key.origin == "generated":  # before the listening lines: ready means the key is known
        ui.err.write(f"{_cli.PROG} run: operator key (for arm/start/quit; set {KEY_ENV} or "
                     f"[operator] key_file to choose one): {key.text}\n")
    console = publisher = None
    if args.console is not None:
        from cybercarpet.console.launcher import ConsoleStartError, start_console
        from cybercarpet.console.state import ConsolePublisher

        try:
            console = start_console(operator.address[1], key.secret.decode("utf-8"),
                                    port=args.console, host=console_host,
                                    allowed=args.console_allow)
            publisher = ConsolePublisher(console.state_port)
        except (ConsoleStartError, OSError, ValueError) as e:
            if console is not None:
                console.stop()
            for thing in reversed(opened):
                thing.close()
            _discard_log(log_path)
            raise UsageError(f"--console {args.console}: cannot start the console on "
                             f"{console_host}:{args.console}: {_one_line(e)}") from None
        link = console.url(key.text if key.origin == "generated" else None)
        extra = "" if key.origin == "generated" else (
            " (add ?token=<the operator key> to arm and start from the page)")
        print(f"{_cli.PROG} run: console {link}{extra}", file=ui.err, flush=True)
    _print_listening(ui, tracker, operator, vr)
    if stream is not None:
        print(f"{_cli.PROG} run: listening: foxglove {stream.url}", file=ui.err, flush=True)
    if args.keyboard:
        walker_name = "keyboard"
    status = None if ui.quiet else ui.warn
    loop = LiveLoop(controller, SafetySupervisor(safety), tracker, platform, vr=vr, log=log,
                    operator=operator, status=status, walker=walker_name,
                    boundary_m=cfg.platform.radius_m, console=publisher)
    keyboard = None
    if args.keyboard:
        from cybercarpet.live.keyboard import KeyboardWalker

        keyboard = KeyboardWalker(platform.world, on_quit=lambda: loop.request_stop("key q"))
        keyboard.start(sys.stdin)
        ui.warn("keyboard: up/down walk faster/slower, left/right turn, space stand, q stop")
    if not ui.quiet:
        ui.warn(f"cybercarpet run: {cfg.source}, {controller.describe()}; log {log_path}; "
                f"operator socket udp://{operator.address[0]}:{operator.address[1]}")
        if cfg.drives.backend == "sim":
            ui.warn(f"cybercarpet run: platform {describe_platform(cfg)}")
    signals_seen: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        signals_seen.append(signum)
        if len(signals_seen) == 1:
            loop.request_stop(f"signal {signal.Signals(signum).name}")
        else:
            loop.supervisor.emergency_stop()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with ui.status(_cli._kernel_message()):
            loop.warm_up()
        result = loop.run(args.duration)
    except Exception as e:  # noqa: BLE001 - one line, never a traceback
        if loop.t0_s == loop.t0_s:  # cycles ran: the log tells the story; keep it
            raise _cli.RunError(f"the loop failed: {_one_line(e)} (log {log_path})") from None
        # a start-up failure (drives that cannot be opened, connected or enabled): no cycle
        # ran, so the log holds nothing to replay -- leave none behind
        _discard_log(log_path)
        raise UsageError(f"cannot start: {_startup_problem(cfg, e)}") from None
    finally:
        if stream is not None:  # the loop has ended (its log thread too): stop the server
            stream.close()
        if keyboard is not None:
            keyboard.close()
        if console is not None:  # the console ends with the loop
            console.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    return _report_run(result, log_path, cfg.controller.law, args, ui)


def _check_console_options(port: int, host: str, allowed: list[str] | None) -> None:
    """``--console PORT``, ``--console-bind``, ``--console-allow``: the port is a TCP port (0:
    a free one); a non-loopback address needs the allowed clients, the rule of the tracker's
    sockets (:func:`cybercarpet.live.tracker.base.check_allowed_senders`)."""
    from cybercarpet.live.tracker.base import check_allowed_clients, validate_port

    try:
        validate_port("--console", port, allow_zero=True)
        check_allowed_clients(host, allowed, option="--console-allow",
                              bind_option="--console-bind")
    except ValueError as e:
        raise UsageError(_one_line(e)) from None


def describe_platform(cfg: Any) -> str:
    """One line on the ``[sim] platform`` in use: its name, where it comes from and its
    figures (what ``run --check`` and the start of ``run`` print); "real drives" for a
    CANopen rig."""
    if cfg.drives.backend != "sim":
        return "real drives (drives.backend = \"canopen\"; sim.platform unused)"
    prof = cfg.sim.profile
    head = prof.name if cfg.sim.platform == prof.name else f"{prof.name} ({cfg.sim.platform})"
    d, sm = prof.drives, prof.sensing
    if d.ideal:
        drives = "ideal drives (any velocity at once)"
    else:
        def bound(x: float, unit: str) -> str:
            return f"{x:g} {unit}" if math.isfinite(x) else "unbounded"

        drives = (f"belt |v| <= {bound(d.v_max_m_s, 'm/s')}, |a| <= "
                  f"{bound(d.a_max_m_s2, 'm/s^2')}; turntable |omega| <= "
                  f"{bound(d.omega_max_rad_s, 'rad/s')}, |eta| <= "
                  f"{bound(d.eta_max_rad_s2, 'rad/s^2')}; lag {d.lag_s:g} s, dead time "
                  f"{d.dead_time_cycles} cycle{'s' if d.dead_time_cycles != 1 else ''}")
    if cfg.tracker.source != "sim":
        tracker = f"tracker {cfg.tracker.source} (sim.platform's sensing unused)"
    elif sm.perfect:
        tracker = "perfect tracker (the true pose at every cycle)"
    else:
        rate = "at every cycle" if sm.rate_hz is None else f"{sm.rate_hz:g} Hz"
        tracker = (f"tracker {rate}, latency {sm.latency_s:g} s + up to {sm.jitter_s:g} s, "
                   f"noise {sm.position_noise_m * 1e3:g} mm / "
                   f"{math.degrees(sm.heading_noise_rad):g} deg, dropout {sm.dropout:.3g}, "
                   f"outliers {sm.outlier:.3g} of {sm.outlier_m:g} m, offset "
                   f"{sm.offset_fwd_m:g} m forward {sm.offset_lat_m:g} m left; seed "
                   f"{cfg.sim.seed}")
    return f"{head}: {drives}; {tracker}"


def _check(cfg: Any, args: argparse.Namespace, ui: _cli.UI, log_path: Path,
           rate_hz: float) -> int:
    """``run --check``: the configuration is valid (loaded above); open every interface --
    bind the tracker and operator sockets, open the VR output and the CAN bus, read each
    drive's identity over SDO -- without enabling a drive or creating the log; close all."""
    from cybercarpet.live.operator import OperatorSocket, load_key
    from cybercarpet.live.vr_out import VrPublisher

    lines = [f"ok  config     {cfg.source}"]
    opened: list[Any] = []
    try:
        tracker, platform, _walker = build_adapters(cfg, rate_hz)
        opened.append(tracker)
        address = getattr(tracker, "address", None)
        lines.append(f"ok  tracker    {cfg.tracker.source}"
                     + (f", bound to {address[0]}:{address[1]}" if address else ""))
        try:
            operator = OperatorSocket(args.operator_port, key=load_key(cfg.operator.key_file))
        except ValueError as e:
            raise UsageError(f"{cfg.source}: operator: {_one_line(e)}") from None
        except OSError as e:
            raise UsageError(f"--operator-port {args.operator_port}: cannot bind 127.0.0.1:"
                             f"{args.operator_port}: {e.strerror or e}") from None
        opened.append(operator)
        lines.append(f"ok  operator   bound to {operator.address[0]}:{operator.address[1]}")
        if cfg.vr.udp.enabled or cfg.vr.osc.enabled:
            try:
                opened.append(VrPublisher(cfg.vr.config))
            except (ValueError, OSError) as e:
                raise UsageError(f"{cfg.source}: vr: {_one_line(e)}") from None
            lines.append("ok  vr         " + ", ".join(
                f"{name} to {ep.host}:{ep.port}" for name, ep in
                (("udp", cfg.vr.udp), ("osc", cfg.vr.osc)) if ep.enabled))
        else:
            lines.append("ok  vr         off")
        if cfg.drives.backend == "canopen":
            try:
                platform.connect()  # opens the bus, checks both nodes answer as CiA 402
                opened.append(platform)
                for d in platform.read_identity():
                    opt = ", ".join(f"{k} 0x{d[k]:08X}" for k in
                                    ("product_code", "revision", "serial") if d[k] is not None)
                    lines.append(
                        f"ok  drive      {d['drive']} (node {d['node_id']}): device type "
                        f"0x{d['device_type']:08X}, vendor 0x{d['vendor_id']:08X}"
                        + (f", {opt}" if opt else "") + f"; {d['state']} (not enabled)")
            except Exception as e:  # noqa: BLE001 - DriveError, CAN errors: one line
                raise UsageError(f"--check: {_startup_problem(cfg, e)}") from None
        else:
            lines.append("ok  drives     simulated")
        lines.append(f"ok  platform   {describe_platform(cfg)}")
        folder = next((p for p in log_path.parents if p.exists()), Path("."))
        if not os.access(folder, os.W_OK | os.X_OK):
            raise UsageError(f"--check: log: cannot create '{log_path}': '{folder}' is not "
                             f"writable")
        lines.append(f"ok  log        {log_path} (not created by --check)")
    finally:
        for thing in reversed(opened):
            thing.close()
    for line in lines:
        ui.print(line)
    ui.print("check passed: every interface opens; no drive was enabled")
    return _cli.EXIT_OK


@contextlib.contextmanager
def _library_logging(ui: _cli.UI) -> Iterator[None]:
    """While ``run`` runs: library log records as one line each on stderr (``cybercarpet
    run: WARNING: ...``), never Python's bare last-resort output; undone at the end.  The
    CANopen library's own records are not shown: it logs every aborted SDO transfer, which the
    drive adapter reports itself, as one line naming the drive and the object."""
    import logging

    root = logging.getLogger()
    handler = logging.StreamHandler(ui.err)
    handler.setFormatter(logging.Formatter(
        f"{_cli.PROG} run: %(levelname)s: %(name)s: %(message)s"))
    handler.setLevel(logging.WARNING)
    canopen = logging.getLogger("canopen")
    level = canopen.level
    root.addHandler(handler)
    canopen.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        canopen.setLevel(level)
        root.removeHandler(handler)


def _startup_problem(cfg: Any, exc: BaseException) -> str:
    """One line naming what failed at start-up (the drives, for a CANopen rig)."""
    where = "drives.canopen" if cfg.drives.backend == "canopen" else "drives"
    return f"{cfg.source}: {where}: {_one_line(exc)}"


def _discard_log(path: Path) -> None:
    """Remove a log this run created and that holds no cycle (best effort)."""
    try:
        path.unlink()
    except OSError:
        pass


def _print_listening(ui: _cli.UI, tracker: Any, operator: Any, vr: Any) -> None:
    """One ``cybercarpet run: listening: NAME udp://HOST:PORT`` line on stderr per bound
    socket (even with --quiet), the operator's last, and ``cybercarpet run: sending: vr
    udp://HOST:PORT (json|osc)`` per VR output, before the loop starts: with port 0 in the
    config or ``--operator-port 0`` this is where the ports the kernel chose are read
    (tests/live/process.py does)."""
    prefix = f"{_cli.PROG} run"
    address = getattr(tracker, "address", None)
    if address is not None:
        kind = {"UdpJsonTracker": "udp json", "NatNetTracker": "natnet"}.get(
            type(tracker).__name__, type(tracker).__name__)
        print(f"{prefix}: listening: tracker udp://{address[0]}:{address[1]} ({kind})",
              file=ui.err)
    print(f"{prefix}: listening: operator udp://{operator.address[0]}:{operator.address[1]}",
          file=ui.err)
    if vr is not None:
        cfg = vr.config
        if cfg.json_enabled:
            print(f"{prefix}: sending: vr udp://{cfg.json_host}:{cfg.json_port} (json)",
                  file=ui.err)
        if cfg.osc_enabled:
            print(f"{prefix}: sending: vr udp://{cfg.osc_host}:{cfg.osc_port} (osc)",
                  file=ui.err)
    ui.err.flush()


def _report_run(result: Any, log_path: Path, law: str, args: argparse.Namespace,
                ui: _cli.UI) -> int:
    summary: dict[str, Any] = {}
    if len(result.data["t"]):
        summary = _cli.simulation_summary(result.to_simulation_result(), result.walker, law)
    summary.update(cycles=result.cycles, overruns=result.overruns,
                   skipped_cycles=result.skipped, final_mode=result.final_mode,
                   stop_reason=result.stop_reason, faults=result.faults, log=str(log_path),
                   log_failed=result.log_failed, log_lost_cycles=result.log_cycles_lost)
    if args.json:
        ui.print(json.dumps(summary))
    else:
        if "max_radius" in summary:
            _cli._print_summary(ui, summary, "live run", result.boundary_m)
        elif result.faults:
            ui.print(f"the controller faulted at once: {result.faults[0]}")
        else:
            ui.print("the controller never ran (no tracker sample or drive state accepted)")
        ui.print(f"loop       {result.cycles} cycles at {result.rate_hz:g} Hz, "
                 f"{result.overruns} overruns, {result.skipped} skipped; "
                 f"ended {result.final_mode}"
                 + (f" ({result.stop_reason})" if result.stop_reason else ""))
        for f in result.faults:
            ui.print(f"fault      {f}")
        ui.print(f"log        {result.log or log_path}")
    if args.json and result.log_failed:
        ui.warn(f"cybercarpet run: log: {result.log}")
    if result.faults or result.log_failed:
        return _cli.EXIT_FAILURE
    return _cli.EXIT_OK


# ---------------------------------------------------------------------------- replay
def cmd_replay(args: argparse.Namespace, ui: _cli.UI) -> int:
    """Handler of ``replay``."""
    from cybercarpet.live.log import read_log, run_story
    from cybercarpet.live.replay import ReplayError, replay_log

    if args.out is not None:
        _cli._check_writable_dir("--out", args.out)
    try:
        with ui.status(f"replaying {args.log}"):
            rep = replay_log(args.log)
    except ReplayError as e:
        story = _story_or_none(args.log, read_log, run_story)
        if story is None or story.cycles == 0 or story.controller_ran:
            raise UsageError(f"LOG: {_one_line(e)}") from None
        # a log of a run whose controller never stepped (faulted at once, or never armed):
        # no metrics to rebuild, but the log still says what happened
        head = (f"the controller faulted at once: {story.fault_texts()[0]}" if story.faults
                else "the controller never ran (no tracker sample or drive state accepted)")
        if args.json:
            ui.print(json.dumps({"controller_ran": False, **story.as_json()}))
        else:
            ui.print(f"replay of {args.log}: {head}")
            _print_story(ui, story)
        return _cli.EXIT_OK
    for w in rep.warnings:
        ui.warn(f"cybercarpet replay: warning: {w}")
    story = _story_or_none(args.log, read_log, run_story)
    result = rep.to_simulation_result()
    summary = _cli.simulation_summary(result, rep.walker, rep.law)
    written = _cli._write_outputs(result, summary, args.out, ui) if args.out is not None else []
    if args.json:
        ui.print(json.dumps({**summary, "controller_ran": True,
                             **(story.as_json() if story is not None else {})}))
    else:
        _cli._print_summary(ui, summary, f"replay of {args.log}", rep.boundary_m)
        if story is not None:
            _print_story(ui, story)
        if written:
            ui.print(f"wrote      {len(written)} files to {args.out}/: "
                     + ", ".join(p.name for p in written))
    return _cli.EXIT_OK


#: Events printed by ``replay`` (text); --json has them all.
MAX_PRINTED_EVENTS = 40


def _story_or_none(path: Path, read_log: Any, run_story: Any) -> Any:
    try:
        return run_story(read_log(path))
    except (OSError, ValueError):
        return None


def _print_story(ui: _cli.UI, story: Any) -> None:
    """The safety story of a log: how it ended, faults, counters, events in run time."""
    ended = f"ended {story.final_mode or 'before its first cycle'}"
    if story.stop_reason:
        ended += f" ({story.stop_reason})"
    ui.print(f"loop       {story.cycles} cycles; {ended}")
    for text in story.fault_texts():
        ui.print(f"fault      {text}")
    counts = {k: v for k, v in story.counters.items() if v and k != "cycles"}
    ui.print("counters   " + (", ".join(f"{k} {v}" for k, v in counts.items()) or "all zero"))
    tracker = {k: v for k, v in story.final_counters.get("tracker", {}).items() if v}
    if tracker:
        ui.print("tracker    " + ", ".join(f"{k} {v}" for k, v in tracker.items()))
    ui.print(f"events     {len(story.events)} (time since the run started):")
    for t, kind, message in story.events[:MAX_PRINTED_EVENTS]:
        ui.print(f"  {t:9.3f} s  {kind:<8}  {message}")
    if len(story.events) > MAX_PRINTED_EVENTS:
        ui.print(f"  ... {len(story.events) - MAX_PRINTED_EVENTS} more (replay --json lists all)")


__all__ = ["add_config", "add_replay", "add_run", "build_adapters", "cmd_config", "cmd_replay",
           "cmd_run"]
