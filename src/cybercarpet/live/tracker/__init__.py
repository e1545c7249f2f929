"""Tracker inputs of the live loop: sources that turn network datagrams into ``TrackerSample``s.

Two sources are provided:

* :class:`~cybercarpet.live.tracker.udp_json.UdpJsonTracker` -- one small JSON object per UDP
  datagram; the simplest thing a lab can write a bridge for (see ``docs/wire-formats.md``).
* :class:`~cybercarpet.live.tracker.natnet.NatNetTracker` -- OptiTrack Motive's NatNet
  frame-of-data stream (NatNet 3.0 to 4.1+ bit-stream layout).

Both satisfy the :class:`TrackerSource` protocol: ``poll(now_s)`` drains everything queued on the
socket without blocking and returns the newest *new* valid sample (or ``None``), and ``stats``
counts every datagram by outcome. Neither ever raises out of ``poll`` because of what arrives on
the wire; neither judges plausibility (NaN, jumps, staleness): that is the safety supervisor's job.

This module also holds the small pieces the two sources share (:class:`SequenceGate`,
:func:`open_udp_receiver`, :func:`drain_udp`). The source classes are re-exported lazily, so
``from cybercarpet.live.tracker import UdpJsonTracker`` works.
"""

from __future__ import annotations

import errno
import importlib
import ipaddress
import socket
import struct
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from cybercarpet.live.types import TrackerSample

if TYPE_CHECKING:  # pragma: no cover - for type checkers only
    from cybercarpet.live.tracker.natnet import (
        NatNetConfig,
        NatNetFrame,
        NatNetParseError,
        NatNetRigidBody,
        NatNetSender,
        NatNetTracker,
        build_natnet_frame,
        parse_natnet_frame,
    )
    from cybercarpet.live.tracker.udp_json import (
        TrackerDatagramError,
        UdpJsonTracker,
        UdpJsonTrackerConfig,
        UdpJsonTrackerSender,
        encode_tracker_datagram,
        parse_tracker_datagram,
    )

__all__ = [
    "NatNetConfig",
    "NatNetFrame",
    "NatNetParseError",
    "NatNetRigidBody",
    "NatNetSender",
    "NatNetTracker",
    "SequenceGate",
    "TrackerDatagramError",
    "TrackerSource",
    "UdpJsonTracker",
    "UdpJsonTrackerConfig",
    "UdpJsonTrackerSender",
    "build_natnet_frame",
    "drain_udp",
    "is_oversize",
    "encode_tracker_datagram",
    "open_udp_receiver",
    "parse_natnet_frame",
    "parse_tracker_datagram",
    "validate_host",
    "validate_multicast_group",
    "validate_port",
]

_LAZY = {
    "NatNetConfig": "natnet",
    "NatNetFrame": "natnet",
    "NatNetParseError": "natnet",
    "NatNetRigidBody": "natnet",
    "NatNetSender": "natnet",
    "NatNetTracker": "natnet",
    "build_natnet_frame": "natnet",
    "parse_natnet_frame": "natnet",
    "TrackerDatagramError": "udp_json",
    "UdpJsonTracker": "udp_json",
    "UdpJsonTrackerConfig": "udp_json",
    "UdpJsonTrackerSender": "udp_json",
    "encode_tracker_datagram": "udp_json",
    "parse_tracker_datagram": "udp_json",
}


def __getattr__(name: str) -> Any:
    """Lazily re-export the source classes (avoids an import cycle with the submodules)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


@runtime_checkable
class TrackerSource(Protocol):
    """What the live loop needs from a tracker input."""

    def poll(self, now_s: float) -> TrackerSample | None:
        """Drain pending input without blocking; return the newest new valid sample or None."""
        ...

    @property
    def stats(self) -> dict[str, int]:
        """Counters by outcome (a snapshot copy)."""
        ...

    def close(self) -> None:
        """Release the socket. Idempotent."""
        ...


class SequenceGate:
    """Accepts strictly increasing sequence numbers; drops duplicates and out-of-order ones.

    A sender that restarts begins again at a low sequence number, which a plain
    "strictly increasing" rule would drop forever. So, if ``resync_after_s`` is not None and no
    sequence number has been accepted for at least that long, the next one is accepted whatever
    its value (a *resync*). ``resync_after_s=None`` disables this.
    """

    def __init__(self, resync_after_s: float | None) -> None:
        self._resync_after_s = resync_after_s
        self._last_seq: int | None = None
        self._last_accept_s: float = float("-inf")

    @property
    def last_seq(self) -> int | None:
        """The last accepted sequence number, or None before the first."""
        return self._last_seq

    def offer(self, seq: int, now_s: float) -> str:
        """Offer ``seq`` seen at local time ``now_s``.

        Returns ``"accept"``, ``"resync"`` (accepted although not newer) or ``"stale"`` (drop).
        """
        if self._last_seq is None or seq > self._last_seq:
            verdict = "accept"
        elif (
            self._resync_after_s is not None
            and now_s - self._last_accept_s >= self._resync_after_s
        ):
            verdict = "resync"
        else:
            return "stale"
        self._last_seq = seq
        self._last_accept_s = now_s
        return verdict

    def admit(self, seq: int, now_s: float, stats: dict[str, int]) -> bool:
        """:meth:`offer` that counts the verdict in ``stats`` (``stale_seq``, ``resync``,
        ``accepted``); True when the sample is accepted."""
        verdict = self.offer(seq, now_s)
        if verdict == "stale":
            stats["stale_seq"] += 1
            return False
        if verdict == "resync":
            stats["resync"] += 1
        stats["accepted"] += 1
        return True


def validate_host(field: str, host: object) -> None:
    """Raise ValueError unless ``host`` is a non-empty str without whitespace (IPv4 or a name)."""
    if not isinstance(host, str) or not host or any(c.isspace() for c in host):
        raise ValueError(
            f"{field} must be a non-empty host name or IPv4 address string, got {host!r}"
        )


def validate_port(field: str, port: object, *, allow_zero: bool) -> None:
    """Raise ValueError unless ``port`` is an int in 1..65535 (0..65535 if ``allow_zero``)."""
    low = 0 if allow_zero else 1
    if isinstance(port, bool) or not isinstance(port, int) or not low <= port <= 65535:
        what = "0 (any free port) or 1..65535" if allow_zero else "1..65535"
        raise ValueError(f"{field} must be an int in {what}, got {port!r}")


def validate_multicast_group(field: str, group: object) -> None:
    """Raise ValueError unless ``group`` is None or an IPv4 multicast address (224.0.0.0/4)."""
    if group is None:
        return
    try:
        ok = isinstance(group, str) and ipaddress.IPv4Address(group).is_multicast
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"{field} must be None or an IPv4 multicast address such as '239.255.42.99', "
            f"got {group!r}"
        )


def open_udp_receiver(
    host: str,
    port: int,
    *,
    multicast_group: str | None = None,
    multicast_interface: str = "0.0.0.0",
    recv_buffer_bytes: int | None = None,
) -> socket.socket:
    """Open a non-blocking IPv4 UDP socket bound to ``(host, port)``.

    With ``multicast_group`` the socket sets SO_REUSEADDR (several clients on one machine) and
    joins the group on the interface whose IPv4 address is ``multicast_interface``.
    Raises OSError if the address cannot be bound (that is a configuration error, at start-up).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        if multicast_group is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if recv_buffer_bytes is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        sock.bind((host, port))
        if multicast_group is not None:
            mreq = struct.pack(
                "=4s4s", socket.inet_aton(multicast_group), socket.inet_aton(multicast_interface)
            )
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


_OVERSIZE_ERRNOS = {getattr(errno, "EMSGSIZE", -1), 10040}  # 10040 = WSAEMSGSIZE (Windows)


class _Oversize(bytes):
    """Private type of the oversize marker, so that an empty datagram is not mistaken for it."""


_OVERSIZE_MARKER = _Oversize()


def drain_udp(
    sock: socket.socket, max_bytes: int, max_datagrams: int, stats: dict[str, int]
) -> Iterator[bytes]:
    """Yield the datagrams queued on the non-blocking ``sock``, at most ``max_datagrams``.

    A datagram longer than ``max_bytes`` is not returned whole: the marker object
    :func:`is_oversize` recognises is yielded instead. Socket errors other than "nothing more to
    read" are counted in ``stats["socket_error"]`` and end the drain; they never raise.
    """
    for _ in range(max_datagrams):
        try:
            data = sock.recv(max_bytes + 1)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            code = getattr(exc, "winerror", None) or exc.errno
            if code in _OVERSIZE_ERRNOS:  # Windows reports a too-long datagram as an error
                yield _OVERSIZE_MARKER
                continue
            stats["socket_error"] = stats.get("socket_error", 0) + 1
            return
        if len(data) > max_bytes:
            yield _OVERSIZE_MARKER
        else:
            yield data


def is_oversize(data: bytes) -> bool:
    """True if ``data`` is the marker :func:`drain_udp` yields for an oversize datagram."""
    return data is _OVERSIZE_MARKER
