"""Start and stop the console process beside a live loop (``cybercarpet run --console``).

The console runs as ``python -m cybercarpet.console`` (:func:`cybercarpet.console.server.main`)
in its own session, so a Ctrl-C at the terminal reaches the loop alone (which makes its
controlled stop and then ends the console).  The operator key goes to it in the environment,
never on its command line (which other users can read).  It reports its ports on its first
stdout line; it ends when its stdin closes (the loop's end, or the loop's process killed) or
on SIGTERM, which :meth:`ConsoleProcess.stop` sends if closing stdin was not enough.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["ConsoleProcess", "ConsoleStartError", "start_console"]

_READY = re.compile(r"^console ready state_port=(\d+) port=(\d+)$")


class ConsoleStartError(RuntimeError):
    """The console process did not start (the message says why)."""


@dataclass
class ConsoleProcess:
    """A running console process: its page's port and the state port the loop sends to."""

    popen: subprocess.Popen[bytes]
    host: str
    port: int
    state_port: int

    def url(self, token: str | None = None) -> str:
        """The page's address (with ``?token=`` when given)."""
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        if ":" in shown:
            shown = f"[{shown}]"
        return f"http://{shown}:{self.port}/" + (f"?token={token}" if token else "")

    def stop(self, timeout_s: float = 3.0) -> int | None:
        """End the process: close its stdin, then SIGTERM, then SIGKILL; its exit code."""
        p = self.popen
        if p.stdin is not None and not p.stdin.closed:
            try:
                p.stdin.close()
            except OSError:
                pass
        for step in (None, p.terminate, p.kill):
            if step is not None:
                try:
                    step()
                except OSError:
                    pass
            try:
                return p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                continue
        return p.poll()


def start_console(operator_port: int, key_text: str, *, port: int = 0,
                  host: str = "127.0.0.1", allowed: Sequence[str] | None = None,
                  timeout_s: float = 30.0) -> ConsoleProcess:
    """Start the console process and wait for its ports.

    Raises:
        ConsoleStartError: it failed to bind (port in use, an address not allowed) or did
            not report within ``timeout_s``.
    """
    from cybercarpet.live.operator import KEY_ENV

    cmd = [sys.executable, "-m", "cybercarpet.console", "--operator-port", str(operator_port),
           "--port", str(port), "--bind", host]
    for net in allowed or ():
        cmd += ["--allow", net]
    env = dict(os.environ)
    env[KEY_ENV] = key_text
    popen = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=None, start_new_session=True)
    assert popen.stdout is not None
    first: list[bytes] = []
    reader = threading.Thread(target=lambda: first.append(popen.stdout.readline()),  # type: ignore[union-attr]
                              daemon=True, name="console-start")
    reader.start()
    reader.join(timeout_s)
    line = first[0].decode("utf-8", "replace").strip() if first else ""
    m = _READY.match(line)
    if m is None:
        proc = ConsoleProcess(popen, host, 0, 0)
        proc.stop(1.0)
        why = line.removeprefix("console error: ") if line else (
            f"no answer within {timeout_s:g} s" if reader.is_alive() else "it exited")
        raise ConsoleStartError(why)
    # the rest of its stdout is drained so that a full pipe never blocks it
    threading.Thread(target=_drain, args=(popen.stdout,), daemon=True,
                     name="console-stdout").start()
    return ConsoleProcess(popen, host, int(m[2]), int(m[1]))


def _drain(stream: object) -> None:
    try:
        for _ in stream:  # type: ignore[attr-defined]
            pass
    except (OSError, ValueError):
        pass
