"""Progress feedback on stderr for the command line.

Two tools, both silent when ``enabled`` is false (``--quiet``):

* :class:`Status` -- an elapsed-time status line for a call of unknown length (the first call
  of the numba kernels compiles them, which can take ~30 s on a fresh machine).  A background
  thread stays silent for the first ``delay_s`` (1 s): quick calls print nothing.  After
  that, on a terminal, it animates ``| message... 12 s`` in place; on anything else (a CI
  log, a pipe) it writes exactly one line when it starts talking and one when the call ends.
* :class:`StepProgress` -- counted progress for a sequence of named steps announced by
  callback (``reproduce``'s figures): a :mod:`tqdm` bar on a terminal, one plain line per
  step otherwise.

Nothing here writes to stdout, so ``--json`` output stays machine-readable.
"""

from __future__ import annotations

import sys
import threading
import time
from types import TracebackType
from typing import IO, Any

__all__ = ["Status", "StepProgress", "ellipsis", "is_tty"]

_FRAMES = "|/-\\"


def is_tty(stream: IO[str]) -> bool:
    """Whether ``stream`` is an interactive terminal (False if it cannot tell)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def ellipsis(stream: IO[str]) -> str:
    """``"…"`` if ``stream``'s encoding can write it, else ``"..."``."""
    enc = getattr(stream, "encoding", None) or "utf-8"
    try:
        "…".encode(enc)
    except (LookupError, UnicodeEncodeError):
        return "..."
    return "…"


def _fmt_elapsed(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, sec = divmod(int(seconds), 60)
    return f"{minutes} min {sec:02d} s"


class Status:
    """Context manager: an elapsed-time status line on ``stream`` (default ``sys.stderr``)
    while the ``with`` block runs longer than ``delay_s``.

    ``tty`` forces the terminal (animated) or log (two lines) behaviour; by default it is
    ``stream.isatty()``.  :meth:`update` changes the message while running.
    """

    def __init__(
        self,
        message: str,
        *,
        stream: IO[str] | None = None,
        enabled: bool = True,
        delay_s: float = 1.0,
        interval_s: float = 0.1,
        tty: bool | None = None,
    ) -> None:
        self.message = message
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.delay_s = delay_s
        self.interval_s = interval_s
        self.tty = is_tty(self.stream) if tty is None else tty
        self._dots = ellipsis(self.stream)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        self._shown = False
        self.elapsed_s = 0.0

    # -- public
    def update(self, message: str) -> None:
        """Replace the message (shown on the next animation frame / the final line)."""
        with self._lock:
            self.message = message

    @property
    def shown(self) -> bool:
        """Whether anything was written (the block outlasted ``delay_s``)."""
        return self._shown

    def __enter__(self) -> Status:
        self._t0 = time.monotonic()
        if self.enabled:
            self._thread = threading.Thread(
                target=self._run, name="cybercarpet-status", daemon=True
            )
            self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.elapsed_s = time.monotonic() - self._t0
        if not self._shown:
            return
        if exc_type is None:
            outcome = f"done in {self.elapsed_s:.1f} s"
        elif issubclass(exc_type, KeyboardInterrupt):
            outcome = f"interrupted after {self.elapsed_s:.1f} s"
        else:
            outcome = f"stopped after {self.elapsed_s:.1f} s"
        with self._lock:
            prefix = "\r\x1b[K" if self.tty else ""
            self._write(f"{prefix}{self.message}: {outcome}\n")

    # -- internals
    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # closed or broken stderr: progress is best effort
            pass

    def _run(self) -> None:
        if self._stop.wait(self.delay_s):
            return
        with self._lock:
            self._shown = True
            if not self.tty:
                self._write(f"{self.message}{self._dots}\n")
                return
        frame = 0
        while True:
            with self._lock:
                elapsed = time.monotonic() - self._t0
                self._write(
                    f"\r\x1b[K{_FRAMES[frame % len(_FRAMES)]} {self.message}{self._dots} "
                    f"{_fmt_elapsed(elapsed)}"
                )
            frame += 1
            if self._stop.wait(self.interval_s):
                return


class StepProgress:
    """Counted progress for named steps, as a ``progress(message)`` callback.

    Each call announces that a new step has started (and so that the previous one is done).
    On a terminal a :mod:`tqdm` bar counts the steps (``total`` if known) and shows the
    current one; otherwise each step is one line ``[3/12] message`` (``[3] message`` without a
    total).  Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        desc: str,
        *,
        total: int | None = None,
        stream: IO[str] | None = None,
        enabled: bool = True,
        tty: bool | None = None,
    ) -> None:
        self.desc = desc
        self.total = total
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = is_tty(self.stream) if tty is None else tty
        self.count = 0
        self._bar: Any = None
        if enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total, desc=desc, unit="step", file=self.stream, dynamic_ncols=True
            )

    def __call__(self, message: str) -> None:
        message = " ".join(str(message).split())  # one line, whatever the caller sends
        if self.count and self._bar is not None:
            self._bar.update(1)
        self.count += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(message, refresh=True)
        else:
            of = f"/{self.total}" if self.total else ""
            try:
                self.stream.write(f"[{self.count}{of}] {message}\n")
                self.stream.flush()
            except (OSError, ValueError):
                pass

    def close(self, completed: bool = True) -> None:
        """Close the bar, counting the last step as done if ``completed``."""
        if self._bar is not None:
            if self.count and completed:
                self._bar.update(1)
            self._bar.close()
            self._bar = None

    def __enter__(self) -> StepProgress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(completed=exc_type is None)
