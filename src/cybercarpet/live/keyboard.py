"""A simulated walker steered from the keyboard, for ``cybercarpet run --keyboard``.

Keys (arrow keys or WASD), read from the terminal without waiting for Enter:

* up / ``w``: walk faster (+0.2 m/s, at most 2 m/s); down / ``s``: slower (not backwards);
* left / ``a``: turn left (+0.25 rad/s, at most 1.5 rad/s); right / ``d``: turn right;
* space: stand still; ``q``: stop the run (a controlled stop, as Ctrl-C).

The intention is the walker's own-frame forward speed and turn rate, as in every scripted
scenario: the walker turns and walks in the virtual world, and the platform pulls them back.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import IO

from cybercarpet.live.sim import SimWorld
from cybercarpet.walker import Segment, Walker

SPEED_STEP_M_S = 0.2
SPEED_MAX_M_S = 2.0
TURN_STEP_RAD_S = 0.25
TURN_MAX_RAD_S = 1.5

# escape sequences of the arrow keys, and the letters that do the same
KEYS = {
    "\x1b[A": "faster", "w": "faster",
    "\x1b[B": "slower", "s": "slower",
    "\x1b[D": "left", "a": "left",
    "\x1b[C": "right", "d": "right",
    " ": "halt",
    "q": "quit",
}  # fmt: skip


class KeyboardWalker:
    """Steers the walker of ``world`` from key presses (see the module docstring).

    :meth:`press` applies one key; :meth:`start` reads keys from ``stream`` on a background
    thread (in cbreak mode when it is a terminal) until :meth:`close`.  ``on_quit`` is called
    for ``q``.
    """

    def __init__(self, world: SimWorld, on_quit: Callable[[], None] | None = None) -> None:
        self.world = world
        self.on_quit = on_quit
        self.speed_m_s = 0.0
        self.turn_rad_s = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._restore: Callable[[], None] | None = None
        self._apply()

    def _apply(self) -> None:
        # a one-segment walker: constant intention from now on (the plant reads the table
        # once per interval, so the swap is atomic for it)
        self.world.plant.walker = Walker.from_segments(
            "keyboard",
            [Segment(0.0, u_fwd_m_s=self.speed_m_s, turn_rad_s=self.turn_rad_s)],
            1e9,
            "steered from the keyboard",
        )

    def press(self, key: str) -> str | None:
        """Apply one key (a character or an arrow's escape sequence); returns the action."""
        action = KEYS.get(key.lower() if len(key) == 1 else key)
        if action == "faster":
            self.speed_m_s = min(SPEED_MAX_M_S, round(self.speed_m_s + SPEED_STEP_M_S, 6))
        elif action == "slower":
            self.speed_m_s = max(0.0, round(self.speed_m_s - SPEED_STEP_M_S, 6))
        elif action == "left":
            self.turn_rad_s = min(TURN_MAX_RAD_S, round(self.turn_rad_s + TURN_STEP_RAD_S, 6))
        elif action == "right":
            self.turn_rad_s = max(-TURN_MAX_RAD_S, round(self.turn_rad_s - TURN_STEP_RAD_S, 6))
        elif action == "halt":
            self.speed_m_s = self.turn_rad_s = 0.0
        elif action == "quit":
            if self.on_quit is not None:
                self.on_quit()
            return action
        else:
            return None
        self._apply()
        return action

    def describe(self) -> str:
        return f"walking {self.speed_m_s:.1f} m/s, turning {self.turn_rad_s:+.2f} rad/s"

    # -- reading the terminal
    def start(self, stream: IO[str]) -> None:
        """Read keys from ``stream`` on a daemon thread (cbreak mode on a terminal)."""
        fd = stream.fileno()
        if os.isatty(fd):
            import termios
            import tty

            saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            self._restore = lambda: termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        self._thread = threading.Thread(target=self._read, args=(fd,), daemon=True,
                                        name="cybercarpet-keyboard")  # fmt: skip
        self._thread.start()

    def _read(self, fd: int) -> None:
        import select

        pending = ""
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            data = os.read(fd, 16).decode("utf-8", "replace")
            if not data:
                return  # end of input
            pending += data
            while pending:
                if pending.startswith("\x1b"):
                    if len(pending) < 3:
                        break  # the rest of the escape sequence is still coming
                    key, pending = pending[:3], pending[3:]
                else:
                    key, pending = pending[0], pending[1:]
                self.press(key)

    def close(self) -> None:
        """Stop reading and restore the terminal (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._restore is not None:
            self._restore()
            self._restore = None
