"""The ``view`` subcommand: the operator console's page in replay mode.

``cybercarpet view RUN_DIR|TIMESERIES.csv|LOG.mcap [--port N] [--bind ADDR] [--allow NET]``
serves the page of ``run --console`` (:mod:`cybercarpet.console`) for a finished run -- a
simulation's output folder (``simulate --out DIR``) or a live run's log -- with a time
scrubber and play/pause at any speed; it prints the page's address and serves until Ctrl-C.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_view", "cmd_view"]

_DESCRIPTION = """\
Serve the operator console's page (docs/console.md) in replay mode for a finished run: the
top view of the platform, the virtual world, the strip charts and the supervisor's state, with
a time scrubber and play/pause at any speed. RUN is a folder written by 'simulate --out DIR'
(its timeseries.csv), a timeseries.csv, or the MCAP log of 'cybercarpet run'.

The page is served on 127.0.0.1 (a wider --bind needs --allow, as the tracker's sockets do);
the address is printed on stderr: 'cybercarpet view: console http://127.0.0.1:PORT/'. Ctrl-C
ends it."""


def add_view(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``view``."""
    p = subparsers.add_parser(
        "view", parents=[common], help="watch a finished run in the console page (replay)",
        description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Exit status: 0 after Ctrl-C, 2 a path that is no run, or a port in use.")
    p.add_argument("run", type=Path, metavar="RUN_DIR|LOG.mcap",
                   help="simulate --out folder, timeseries.csv or live log")
    p.add_argument("--port", type=int, default=0, metavar="N",
                   help="TCP port of the page (default 0: a free one, printed)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--allow", action="append", default=None, metavar="NET",
                   help="client address or network allowed with a non-loopback --bind "
                        "(repeatable, e.g. 192.168.1.0/24)")
    p.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace, ui: Any) -> int:
    """Handler of ``view``."""
    from cybercarpet.console.replay import ReplaySourceError, load_frames
    from cybercarpet.console.server import ConsoleServer, ConsoleSettings
    from cybercarpet.interfaces.common import EXIT_OK, PROG, UsageError, _one_line

    try:
        with ui.status(f"reading {args.run}"):
            frames, title = load_frames(args.run)
    except ReplaySourceError as e:
        raise UsageError(f"RUN: {_one_line(e)}") from None
    if not frames:
        raise UsageError(f"RUN: '{args.run}' holds no time step")
    try:
        settings = ConsoleSettings(host=args.bind, port=args.port,
                                   allowed=tuple(args.allow) if args.allow else None,
                                   replay=frames, title=title)
        server = ConsoleServer(settings)
        server.bind()
    except ValueError as e:
        raise UsageError(f"--bind/--allow/--port: {_one_line(e)}") from None
    except OSError as e:
        raise UsageError(f"--bind {args.bind} --port {args.port}: cannot listen: "
                         f"{e.strerror or e}") from None
    print(f"{PROG} view: console {server.url()} ({len(frames)} frames, "
          f"{frames[-1]['t'] - frames[0]['t']:.1f} s; Ctrl-C ends)", file=ui.err, flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    return EXIT_OK
