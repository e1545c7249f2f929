"""What the console shows, one *frame* at a time, and how the loop sends it.

A frame is one JSON object with the keys of :data:`FRAME_FIELDS` (SI units; angles in rad,
counter-clockwise positive; positions in the absolute frame X0, Y0 of paper 1, origin the
platform centre).  The live loop sends one frame per :attr:`ConsolePublisher.interval_s`
(default 40 ms: 25 Hz, above the 20 Hz the page must show) as one UDP datagram to the console
process on loopback -- the same one-way, best-effort path as the VR output
(:mod:`cybercarpet.live.vr_out`): the socket never blocks, a full buffer or a console that is
gone drops the frame and is counted, nothing raises into the cycle.  A replay
(:mod:`cybercarpet.console.replay`) builds the same frames from a simulation's
``timeseries.csv`` or a live log, so the page draws both with one code path.
"""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

__all__ = [
    "FRAME_FIELDS",
    "FRAME_TYPE",
    "LIMIT_FIELDS",
    "ConsolePublisher",
    "encode_frame",
    "limits_record",
]

FRAME_TYPE = "cybercarpet.console"

#: Key -> meaning of a console frame (one place for the format; docs/console.md shows it).
FRAME_FIELDS: Mapping[str, str] = MappingProxyType({
    "type": f"always {FRAME_TYPE!r}",
    "t": "time since the run started, s",
    "mode": "supervisor mode: DISARMED, ARMED, RUNNING, STOPPING, STOPPED, ESTOP",
    "stop_reason": "reason of the last stop ('' if none)",
    "fault": "the last fault that ended the run ('' if none)",
    "x": "walker x on the platform (X0), m",
    "y": "walker y on the platform (Y0), m",
    "heading": "walker heading theta_w on the platform, rad",
    "theta": "turntable angle theta (belt direction), rad",
    "v_cmd": "belt speed set-point sent to the drive (after the supervisor), m/s",
    "omega_cmd": "turntable rate set-point sent, rad/s",
    "v": "belt speed the drive reports (delivered), m/s",
    "omega": "turntable rate the drive reports, rad/s",
    "vx": "walker x in the virtual world, m",
    "vy": "walker y in the virtual world, m",
    "vheading": "walker heading in the virtual world, rad",
    "R": "walker distance from the platform centre, m",
    "acc": "magnitude of the apparent acceleration |a_app| (paper 2, Sect. V), m/s^2",
    "age": "age of the newest accepted tracker sample at the cycle, s",
    "rejected": "tracker samples the supervisor rejected so far (all reasons)",
    "overruns": "cycles that ended after the next deadline so far",
    "limits": "the active limits, object with the keys of LIMIT_FIELDS",
})

#: Keys of ``frame["limits"]``.
LIMIT_FIELDS: Mapping[str, str] = MappingProxyType({
    "v_max": "belt speed bound, m/s",
    "a_max": "belt acceleration bound, m/s^2",
    "omega_max": "turntable rate bound, rad/s",
    "eta_max": "turntable acceleration bound, rad/s^2",
    "radius": "platform radius, m",
    "safe_radius": "beyond it the supervisor stops the platform, m",
})


def limits_record(limits: Any, radius_m: float, safe_radius_m: float) -> dict[str, float]:
    """``frame["limits"]`` from a :class:`~cybercarpet.live.types.Limits` and the radii."""
    return {"v_max": float(limits.v_max_m_s), "a_max": float(limits.a_max_m_s2),
            "omega_max": float(limits.omega_max_rad_s),
            "eta_max": float(limits.eta_max_rad_s2), "radius": float(radius_m),
            "safe_radius": float(safe_radius_m)}


def _clean(value: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null (the page draws a gap)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def encode_frame(frame: Mapping[str, Any]) -> bytes:
    """One frame as compact UTF-8 JSON, non-finite numbers as ``null``."""
    obj = {"type": FRAME_TYPE, **{k: _clean(v) for k, v in frame.items()}}
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")


class ConsolePublisher:
    """Sends console frames from the loop to the console process (module doc).

    :meth:`due` is the cheap test the cycle makes every time (one comparison); only when it
    is True does the loop build a frame and :meth:`send` it.  ``stats``: ``sent``,
    ``dropped`` (buffer full or no receiver), ``encode_error``.

    Args:
        port: the console process's state port on 127.0.0.1.
        interval_s: time between frames, in (0, 1] s (default 0.04: 25 Hz).
    """

    HOST = "127.0.0.1"

    def __init__(self, port: int, interval_s: float = 0.04) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"console state port must be an int in 1..65535, got {port!r}")
        if not (isinstance(interval_s, int | float) and 0 < interval_s <= 1):
            raise ValueError(f"console interval_s must be in (0, 1] s, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self.destination = (self.HOST, port)
        self.stats = {"sent": 0, "dropped": 0, "encode_error": 0}
        self._next_s = -math.inf
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        self._sock: socket.socket | None = sock

    def due(self, now_s: float) -> bool:
        """True if a frame should go out at ``now_s`` (monotonic s); then the next is due
        ``interval_s`` later (from the schedule, so the rate does not drift)."""
        if now_s < self._next_s:
            return False
        nxt = self._next_s + self.interval_s
        self._next_s = nxt if nxt > now_s else now_s + self.interval_s
        return True

    def send(self, frame: Mapping[str, Any]) -> None:
        """Send one frame (never blocks, never raises: see ``stats``)."""
        if self._sock is None:
            return
        try:
            data = encode_frame(frame)
        except Exception:  # noqa: BLE001 - a bad value must not stop the control loop
            self.stats["encode_error"] += 1
            return
        try:
            self._sock.sendto(data, self.destination)
        except OSError:  # full buffer, nobody listening (ICMP refused): drop it
            self.stats["dropped"] += 1
        else:
            self.stats["sent"] += 1

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
