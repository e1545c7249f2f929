"""What every tracker source shares: the interface, the sequence gate, the sender rules, the
time stamps and the time-budgeted drain of a UDP socket.

The tracker sources (:mod:`~cybercarpet.live.tracker.udp_json`,
:mod:`~cybercarpet.live.tracker.natnet`) import this module; nothing here imports them, so the
package has no import cycle (``cybercarpet.live.tracker`` re-exports both).

One poll of a :class:`UdpTrackerSource` (``poll(now_s)``), in order:

1. **Read** (cheap, no parsing): datagrams are received into reusable buffers until the socket
   is empty, ``max_datagrams_per_poll`` were read, or the poll's time budget
   (``poll_budget_s``) is spent. Each datagram is checked against the *allowed senders*
   (``rejected_address``) and against the *trusted sender* (``rejected_sender`` and one
   ``"sender_changed"`` event per new offender); the newest few candidates are kept
   (``_KEEP_NEWEST``), older ones are counted ``superseded``.
2. **Parse**, newest candidate first, while the budget lasts -- but always at least one, so a
   poll takes at most the budget plus one datagram's processing. Candidates not parsed are
   counted ``dropped_budget``. A parsed sample must be *plausible* (finite, sane magnitudes,
   ``implausible`` otherwise) before the sequence gate sees it, so a NaN pose with a huge
   sequence number cannot lock the genuine stream out.
3. **Select**: among the plausible candidates, the one a sequential gate would end on in
   arrival order (the newest in sequence; older ones ``stale_seq``, overtaken ones
   ``superseded``) is returned. The gate is *not* advanced: :meth:`UdpTrackerSource.accept`
   does that, when the loop's supervisor accepted the sample.

Time of a sample (``TrackerSample.taken_s``, on the clock of ``now_s``): the kernel's receive
time stamp (``SO_TIMESTAMPNS``, Linux) mapped onto the loop clock, or the drain time ``now_s``
where the platform gives none (counted ``no_rx_timestamp``); then the source's own time stamp,
mapped with :class:`StampOffsetEstimator`, whichever is earlier.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import math
import socket
import struct
import sys
import time
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Protocol, runtime_checkable

from cybercarpet.live.types import TrackerSample
from cybercarpet.live.udp import UdpReceiver

__all__ = [
    "STAMP_WINDOW_NONE",
    "LOOPBACK_NETWORK",
    "PLAUSIBLE_ABS_HEADING_RAD",
    "PLAUSIBLE_ABS_POSITION_M",
    "PLAUSIBLE_ABS_STAMP_S",
    "SequenceGate",
    "SenderFilter",
    "StampOffsetEstimator",
    "TrackerSource",
    "UdpTrackerSource",
    "check_allowed_senders",
    "check_int",
    "check_seconds",
    "drain_udp",
    "is_oversize",
    "open_udp_receiver",
    "validate_host",
    "validate_multicast_group",
    "validate_port",
]

logger = logging.getLogger(__name__)

LOOPBACK_NETWORK = "127.0.0.0/8"
"""The default allowed senders: this machine only."""

PLAUSIBLE_ABS_POSITION_M = 1000.0
"""A walker position further than this from the origin (either coordinate) is implausible:
no platform is a kilometre wide, and such values are a wrong unit or a corrupt datagram."""
PLAUSIBLE_ABS_HEADING_RAD = 1000.0
"""A heading of larger magnitude is implausible (about 160 turns; a sender that unwraps the
heading will not get there in a session, a corrupt value will)."""
PLAUSIBLE_ABS_STAMP_S = 1e12
"""A source time stamp of larger magnitude (30,000 years) is implausible."""

_KEEP_NEWEST = 4
"""Candidate datagrams kept per poll (the newest ones); older ones are ``superseded``."""

_MAX_REPORTED_SENDERS = 16
"""Distinct offending senders reported as events per trust epoch (all are counted)."""

_MAX_EVENTS = 64
"""Events kept between two :meth:`UdpTrackerSource.drain_events` calls (the newest)."""


# ---------------------------------------------------------------------------- interface


@runtime_checkable
class TrackerSource(Protocol):
    """What the live loop needs from a tracker input (see the module docstring)."""

    def poll(self, now_s: float) -> TrackerSample | None:
        """Drain pending input within the poll's time budget; return the newest plausible
        sample from the trusted sender that passes the sequence gate, or None. Does not
        advance the gate."""
        ...

    def accept(self, sample: TrackerSample) -> None:
        """Advance the sequence gate to ``sample`` (the supervisor accepted it)."""
        ...

    def drain_events(self) -> list[tuple[str, str]]:
        """``(kind, message)`` events since the last call; kind ``"sender_changed"``."""
        ...

    def release_sender(self) -> None:
        """Forget the trusted sender: the next plausible sender becomes the trusted one."""
        ...

    @property
    def stats(self) -> dict[str, int]:
        """Counters by outcome (a snapshot copy)."""
        ...

    def close(self) -> None:
        """Release the socket. Idempotent."""
        ...


# ---------------------------------------------------------------------------- sequence gate


class SequenceGate:
    """Accepts sequence numbers newer than the last accepted one; drops the others.

    With ``modulus=None`` "newer" is plain integer order. With ``modulus=M`` (NatNet frame
    numbers, ``M = 2**32``) sequence numbers are compared in serial-number arithmetic (RFC
    1982): ``a`` is newer than ``b`` if ``0 < (a - b) mod M < M / 2``, so the counter may wrap
    around (int32 ``2**31 - 1`` is followed by ``-2**31``).

    A sender that restarts begins again at a low sequence number, which a plain "newer" rule
    would drop forever. So, if ``resync_after_s`` is not None and no sequence number has been
    accepted for at least that long, the next one is accepted whatever its value (a
    *resync*). ``resync_after_s=None`` disables this.

    :meth:`check` judges without changing the gate; :meth:`advance` moves it. :meth:`offer`
    does both (the gate of a source whose every sample is taken).
    """

    def __init__(self, resync_after_s: float | None, *, modulus: int | None = None) -> None:
        self._resync_after_s = resync_after_s
        self._modulus = modulus
        self._last_seq: int | None = None
        self._last_accept_s: float = float("-inf")

    @property
    def last_seq(self) -> int | None:
        """The last accepted sequence number, or None before the first."""
        return self._last_seq

    def newer(self, a: int, b: int) -> bool:
        """True if sequence number ``a`` is newer than ``b`` (see the class docstring)."""
        if self._modulus is None:
            return a > b
        d = (a - b) % self._modulus
        return 0 < d < self._modulus // 2

    def resync_due(self, now_s: float) -> bool:
        """True if no sequence number was accepted for ``resync_after_s`` up to ``now_s``."""
        return (
            self._resync_after_s is not None and now_s - self._last_accept_s >= self._resync_after_s
        )

    def check(self, seq: int, now_s: float) -> str:
        """``"accept"``, ``"resync"`` (acceptable although not newer) or ``"stale"``."""
        if self._last_seq is None or self.newer(seq, self._last_seq):
            return "accept"
        if self.resync_due(now_s):
            return "resync"
        return "stale"

    def advance(self, seq: int, now_s: float) -> None:
        """Make ``seq`` (accepted at ``now_s``) the last accepted sequence number."""
        self._last_seq = seq
        self._last_accept_s = now_s

    def reset(self) -> None:
        """Forget the last accepted sequence number (a new sender)."""
        self._last_seq = None
        self._last_accept_s = float("-inf")

    def offer(self, seq: int, now_s: float) -> str:
        """:meth:`check`, then :meth:`advance` unless ``"stale"``."""
        verdict = self.check(seq, now_s)
        if verdict != "stale":
            self.advance(seq, now_s)
        return verdict

    def admit(self, seq: int, now_s: float, stats: dict[str, int]) -> bool:
        """:meth:`offer` that counts the verdict in ``stats`` (``stale_seq``, ``resync``,
        ``accepted``); True when the sample is accepted."""
        verdict = self.offer(seq, now_s)
        if verdict == "stale":
            stats["stale_seq"] = stats.get("stale_seq", 0) + 1
            return False
        if verdict == "resync":
            stats["resync"] = stats.get("resync", 0) + 1
        stats["accepted"] = stats.get("accepted", 0) + 1
        return True


# ---------------------------------------------------------------------------- time stamps


class StampOffsetEstimator:
    """Maps a source's time stamps onto the loop clock: ``stamp + offset``.

    ``offset`` is the minimum of ``arrival - stamp`` over the samples of the last
    ``window_s`` seconds (arrival on the loop clock, from the kernel's receive time stamp).
    Network and queueing delays only ever add to ``arrival - stamp``, so the minimum is the
    least-delayed sample's offset and delays do not bias it upward; a sample whose stamp is
    older than its arrival suggests (a sender that stalled between taking and sending it, a
    frozen bridge) is mapped that much earlier. A constant delay is indistinguishable from a
    clock offset and is not seen. Clock drift between sender and loop is bounded by
    ``window_s`` times the drift rate (50 ppm: 0.25 ms over 5 s).

    A stamp that does not advance (equal to or before the previous one: the sender restarted
    or stepped its clock, or does not fill the field) starts a new window, so the mapped time
    then equals the arrival. Non-finite stamps map to the arrival.
    """

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._mins: deque[tuple[float, float]] = deque()  # (arrival, offset), offsets rising
        self._last_stamp = math.nan

    def reset(self) -> None:
        """Forget the window (a new sender, or a resynchronised sequence)."""
        self._mins.clear()
        self._last_stamp = math.nan

    def map(self, stamp_s: float, arrival_s: float) -> float:
        """Add the sample; return ``stamp_s`` on the loop clock (<= ``arrival_s``)."""
        if not math.isfinite(stamp_s):
            return arrival_s
        if not stamp_s > self._last_stamp and self._last_stamp == self._last_stamp:
            self._mins.clear()  # the stamp went backwards or stood still: new time base
        self._last_stamp = stamp_s
        offset = arrival_s - stamp_s
        mins = self._mins
        while mins and mins[-1][1] >= offset:
            mins.pop()
        mins.append((arrival_s, offset))
        horizon = arrival_s - self.window_s
        while mins[0][0] < horizon:
            mins.popleft()
        return min(stamp_s + mins[0][1], arrival_s)


# Linux: SO_TIMESTAMPNS delivers a struct timespec (CLOCK_REALTIME) with each datagram.
_SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _kernel_stamp(ancdata: list[tuple[int, int, bytes]]) -> float:
    """The receive time (CLOCK_REALTIME, seconds) in ``ancdata``, or NaN."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return math.nan


# ---------------------------------------------------------------------------- validation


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


def _is_loopback_host(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


def check_allowed_senders(
    field: str, allowed: object, host: str, *, peer: str | None = None
) -> tuple[str, ...] | None:
    """Validate an ``allowed_senders`` setting; return it as a tuple (or None).

    Entries are IPv4 addresses or networks (``"192.168.1.20"``, ``"10.0.0.0/24"``). None
    means the default: loopback, or ``peer`` (the configured server) when there is one. That
    default only makes sense for a socket bound to loopback, or with a peer: a ``host`` of
    ``"0.0.0.0"`` or a network card's address needs an explicit list (ValueError otherwise).
    """
    if allowed is None:
        if peer is None and not _is_loopback_host(host):
            raise ValueError(
                f"{field} must list the tracker's address(es) (e.g. ['192.168.1.20']) when "
                f"host is {host!r} (not loopback): the default accepts this machine only"
            )
        return None
    if isinstance(allowed, str) or not isinstance(allowed, Sequence) or not allowed:
        raise ValueError(
            f"{field} must be None or a non-empty list of IPv4 addresses or networks, "
            f"got {allowed!r}"
        )
    for entry in allowed:
        try:
            if not isinstance(entry, str):
                raise ValueError
            ipaddress.IPv4Network(entry, strict=False)
        except ValueError:
            raise ValueError(
                f"{field} entries must be IPv4 addresses or networks such as '192.168.1.20' "
                f"or '10.0.0.0/24', got {entry!r}"
            ) from None
    return tuple(allowed)


#: What None means for a ``stamp_window_s`` (in its error message).
STAMP_WINDOW_NONE = " (do not use the source's time stamps)"


def check_allowed_clients(host: str, allowed: Sequence[str] | None, *,
                          option: str = "allowed", bind_option: str = "host"
                          ) -> tuple[str, ...] | None:
    """The tracker's rule (:func:`check_allowed_senders`) for the clients of a server this
    process offers on ``host`` (the console, the Foxglove stream): None (loopback only) needs a
    loopback ``host``; otherwise a non-empty list of IPv4 addresses or networks.
    ``option``/``bind_option`` name the inputs in the error (ValueError)."""
    validate_host(bind_option, host)
    if allowed is None:
        try:
            return check_allowed_senders(option, None, host)
        except ValueError:
            raise ValueError(
                f"{bind_option} {host!r} is not loopback: give the addresses allowed to "
                f"connect with {option} (e.g. 192.168.1.20 or 192.168.1.0/24)") from None
    return check_allowed_senders(option, tuple(allowed), host)


def check_seconds(field: str, value: object, hi: float | None = None, *,
                  none: str | None = None) -> None:
    """Raise ValueError unless ``value`` is a number of seconds in ``(0, hi]`` (``hi`` None:
    finite and > 0); ``none`` not None: None is allowed too, ``none`` saying what it means
    (``" (off)"``, or ``""`` for nothing to say)."""
    if value is None and none is not None:
        return
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or not 0 < value <= (math.inf if hi is None else hi)
    ):
        what = "a finite number of seconds > 0" if hi is None else (
            f"a number of seconds in (0, {hi:g}]")
        also = "" if none is None else f"None{none} or "
        raise ValueError(f"{field} must be {also}{what}, got {value!r}")


def check_int(field: str, value: object, low: int, high: int, *, high_text: str = "",
              optional: bool = False) -> None:
    """Raise ValueError unless ``value`` is an int in ``low..high`` (or None if
    ``optional``); ``high_text`` writes ``high`` in the message (``"2**31-1"``)."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        also = "None or " if optional else ""
        raise ValueError(f"{field} must be {also}an int in {low}..{high_text or high}, "
                         f"got {value!r}")


class SenderFilter:
    """Allowed sender addresses (IPv4 networks), with a bounded cache of verdicts."""

    def __init__(self, entries: Sequence[str]) -> None:
        self.networks = tuple(ipaddress.IPv4Network(e, strict=False) for e in entries)
        self._cache: dict[str, bool] = {}

    def allows(self, ip: str) -> bool:
        """True if the sender address ``ip`` is in one of the networks."""
        verdict = self._cache.get(ip)
        if verdict is None:
            try:
                addr = ipaddress.IPv4Address(ip)
            except ValueError:
                verdict = False
            else:
                verdict = any(addr in net for net in self.networks)
            if len(self._cache) < 1024:
                self._cache[ip] = verdict
        return verdict

    def __str__(self) -> str:
        return ", ".join(str(n) for n in self.networks)


# ---------------------------------------------------------------------------- sockets


def open_udp_receiver(
    host: str,
    port: int,
    *,
    multicast_group: str | None = None,
    multicast_interface: str = "0.0.0.0",
    recv_buffer_bytes: int | None = None,
    timestamps: bool = False,
) -> socket.socket:
    """Open a non-blocking IPv4 UDP socket bound to ``(host, port)``.

    With ``multicast_group`` the socket sets SO_REUSEADDR (several clients on one machine) and
    joins the group on the interface whose IPv4 address is ``multicast_interface``. With
    ``timestamps`` it asks the kernel for receive time stamps (SO_TIMESTAMPNS, Linux; where
    that is unavailable the request is silently skipped: see :func:`has_rx_timestamps`).
    Raises OSError if the address cannot be bound (that is a configuration error, at start-up).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        if multicast_group is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if recv_buffer_bytes is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        if timestamps and _SO_TIMESTAMPNS is not None and hasattr(sock, "recvmsg_into"):
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            except OSError:
                pass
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


def has_rx_timestamps(sock: socket.socket) -> bool:
    """True if ``sock`` delivers kernel receive time stamps (see :func:`open_udp_receiver`)."""
    if _SO_TIMESTAMPNS is None or not hasattr(sock, "recvmsg_into"):
        return False
    try:
        return bool(sock.getsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS))
    except OSError:
        return False


_OVERSIZE_ERRNOS = {getattr(errno, "EMSGSIZE", -1), 10040}  # 10040 = WSAEMSGSIZE (Windows)
_MSG_TRUNC = getattr(socket, "MSG_TRUNC", 0)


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
    (A plain helper for simple receivers; the tracker sources use :class:`UdpTrackerSource`.)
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


# ---------------------------------------------------------------------------- the source

_BASE_STATS = (
    "received",  # datagrams read from the socket
    "returned",  # samples poll returned
    "accepted",  # samples the gate was advanced to (accept())
    "resync",  # of the returned samples, those admitted by a resync
    "stale_seq",  # plausible, but not newer than the gate (duplicate, out of order)
    "superseded",  # plausible (or not parsed), but a newer one of the same poll was chosen
    "dropped_budget",  # read but not parsed: the poll's time budget was spent
    "budget_exhausted",  # polls that ended because the budget was spent, input still queued
    "rejected_address",  # from an address not in the allowed senders
    "rejected_sender",  # from an allowed address, but not the trusted sender
    "implausible",  # parsed, but non-finite or insane magnitudes (before the gate)
    "oversize",  # longer than the source accepts
    "socket_error",  # receive errors other than "nothing queued"
    "internal_error",  # a parser bug guard; stays 0
    "no_rx_timestamp",  # returned samples without a kernel receive time (drain time used)
)


class Candidate:
    """One received datagram kept for parsing: a reusable buffer, its length, sender, kernel
    receive time (CLOCK_REALTIME seconds, NaN if none)."""

    __slots__ = ("buf", "nbytes", "addr", "kernel_s")

    def __init__(self, size: int) -> None:
        self.buf = bytearray(size)
        self.nbytes = 0
        self.addr: tuple[str, int] = ("", 0)
        self.kernel_s = math.nan


class UdpTrackerSource(UdpReceiver):
    """The time-budgeted, sender-checked drain shared by the UDP tracker sources (the module
    docstring describes one poll).

    A subclass calls ``_setup(...)`` and implements :meth:`_classify` (cheap look at a
    datagram before it is kept: return False to drop it, counting why) and :meth:`_parse`
    (datagram -> ``(seq, stamp_s, x_m, y_m, heading_rad)`` or None, counting why not).

    ``stats`` keys shared by the sources (each datagram read gets one outcome): ``received``
    (read), ``rejected_address``, ``rejected_sender``, ``oversize``, the source's parse
    reasons, ``implausible``, ``stale_seq``, ``superseded`` (a newer one of the same poll was
    chosen), ``dropped_budget`` (not parsed: the budget was spent), ``returned`` (the sample
    ``poll`` returned). Besides: ``accepted`` (the gate was advanced to a sample), ``resync``
    (returned samples admitted by a resync), ``budget_exhausted`` (polls that stopped with
    input queued), ``no_rx_timestamp`` (returned samples without a kernel receive time),
    ``socket_error``, ``internal_error`` (a parser bug guard; stays 0).
    """

    _gate: SequenceGate
    _max_bytes: int
    _max_datagrams: int
    _budget_s: float
    _senders: SenderFilter
    _estimator: StampOffsetEstimator | None
    _max_abs_seq: int | None

    def _setup(
        self,
        sock: socket.socket,
        *,
        gate: SequenceGate,
        max_bytes: int,
        max_datagrams: int,
        poll_budget_s: float,
        allowed_senders: Sequence[str],
        stamp_window_s: float | None,
        extra_stats: Sequence[str],
        max_abs_seq: int | None = None,
    ) -> None:
        self._sock = sock
        self._address = sock.getsockname()[:2]
        self._stats = dict.fromkeys((*_BASE_STATS, *extra_stats), 0)
        self._gate = gate
        self._max_bytes = max_bytes
        self._max_datagrams = max_datagrams
        self._budget_s = float(poll_budget_s)
        self._senders = SenderFilter(allowed_senders)
        self._estimator = (
            StampOffsetEstimator(stamp_window_s) if stamp_window_s is not None else None
        )
        self._max_abs_seq = max_abs_seq
        self._rx_timestamps = has_rx_timestamps(sock)
        self._recvmsg = hasattr(sock, "recvmsg_into")
        self._spare = Candidate(max_bytes + 1)
        self._ring: deque[Candidate] = deque()
        self._pool: list[Candidate] = []
        self._trusted: tuple[str, int] | None = None
        self._reported: set[tuple[str, int]] = set()
        self._events: deque[tuple[str, str]] = deque(maxlen=_MAX_EVENTS)
        if self._address[0] == "0.0.0.0":
            logger.warning(
                "tracker listens on all interfaces (%s:%d); datagrams are accepted only from %s",
                self._address[0],
                self._address[1],
                self._senders,
            )

    # ------------------------------------------------------------------ interface
    @property
    def trusted_sender(self) -> tuple[str, int] | None:
        """The ``(address, port)`` samples are accepted from, or None before the first."""
        return self._trusted

    @property
    def allowed_senders(self) -> tuple[str, ...]:
        """The allowed sender networks, as strings."""
        return tuple(str(n) for n in self._senders.networks)

    @property
    def rx_timestamps(self) -> bool:
        """True if the socket delivers kernel receive time stamps."""
        return self._rx_timestamps

    def accept(self, sample: TrackerSample) -> None:
        """Advance the sequence gate to ``sample.seq`` (the supervisor accepted it): the only
        thing that advances it, so a rejected sample never moves it."""
        self._gate.advance(sample.seq, sample.received_s)
        self._stats["accepted"] += 1

    def drain_events(self) -> list[tuple[str, str]]:
        """The ``(kind, message)`` events since the last call (at most the newest 64)."""
        events = list(self._events)
        self._events.clear()
        return events

    def release_sender(self) -> None:
        """Forget the trusted sender (and its sequence and clock): the next sender whose
        datagram yields a plausible sample becomes the trusted one."""
        self._trusted = None
        self._reported.clear()
        self._gate.reset()
        if self._estimator is not None:
            self._estimator.reset()

    # ------------------------------------------------------------------ subclass hooks
    def _classify(self, cand: Candidate, now_s: float) -> bool:
        """Cheap look before parsing; True keeps the datagram as a candidate."""
        return True

    def _parse(self, data: memoryview) -> tuple[int, float, float, float, float] | None:
        raise NotImplementedError

    def _chosen(self, data: memoryview) -> None:
        """Called with the datagram of the sample poll returns."""

    # ------------------------------------------------------------------ poll
    def poll(self, now_s: float) -> TrackerSample | None:
        """Drain the socket within ``poll_budget_s``; return the newest plausible sample from
        the trusted sender that passes the sequence gate, or None.

        ``received_s`` is ``now_s`` (the drain time); ``taken_s`` is when the sample was taken,
        on the clock of ``now_s`` (module docstring). Never raises because of input. The gate
        is advanced only by :meth:`accept` (a reader of this source that accepts every sample
        calls it after each poll).
        """
        sock = self._sock
        if sock is None:
            return None
        t0 = time.perf_counter()
        deadline = t0 + self._budget_s
        wall0 = time.time()
        stats = self._stats
        ring = self._ring
        self._read(sock, deadline, now_s, stats, ring)
        # parse, newest first, while the budget lasts (at least one)
        parsed: list[tuple[Candidate, tuple[int, float, float, float, float]]] = []
        n = len(ring)
        for i in range(n - 1, -1, -1):
            cand = ring[i]
            if i < n - 1 and time.perf_counter() >= deadline:
                stats["dropped_budget"] += i + 1
                break
            if self._trusted is not None and cand.addr != self._trusted:
                self._reject_sender(cand.addr)
                continue
            try:
                values = self._parse(memoryview(cand.buf)[: cand.nbytes])
            except Exception:  # noqa: BLE001 - a parser bug must not stop the control loop
                stats["internal_error"] += 1
                continue
            if values is None:
                continue
            if not self._plausible(values):
                stats["implausible"] += 1
                continue
            if self._trusted is None:
                self._trusted = cand.addr
            parsed.append((cand, values))
        best = self._select(parsed, now_s, stats)
        sample = None
        if best is not None:
            cand, (seq, stamp, x, y, heading), resync = best
            sample = self._make_sample(cand, seq, stamp, x, y, heading, now_s, wall0, resync)
            try:
                self._chosen(memoryview(cand.buf)[: cand.nbytes])
            except Exception:  # noqa: BLE001 - diagnostics must not stop the control loop
                stats["internal_error"] += 1
            stats["returned"] += 1
            if resync:
                stats["resync"] += 1
        self._pool.extend(ring)
        ring.clear()
        return sample

    def _read(
        self,
        sock: socket.socket,
        deadline: float,
        now_s: float,
        stats: dict[str, int],
        ring: deque[Candidate],
    ) -> None:
        max_bytes = self._max_bytes
        trusted = self._trusted
        allows = self._senders.allows
        recvmsg = self._recvmsg
        anc_size = _ANC_SIZE if self._rx_timestamps else 0
        perf = time.perf_counter
        for k in range(self._max_datagrams):
            if k and perf() >= deadline:
                stats["budget_exhausted"] += 1
                return
            cand = self._spare
            try:
                if recvmsg:
                    nbytes, anc, flags, addr = sock.recvmsg_into([cand.buf], anc_size)
                    truncated = bool(flags & _MSG_TRUNC) or nbytes > max_bytes
                else:
                    nbytes, addr = sock.recvfrom_into(cand.buf)
                    anc, truncated = (), nbytes > max_bytes
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                code = getattr(exc, "winerror", None) or exc.errno
                if code in _OVERSIZE_ERRNOS:  # Windows: a too-long datagram is an error
                    stats["received"] += 1
                    stats["oversize"] += 1
                    continue
                stats["socket_error"] += 1
                return
            stats["received"] += 1
            if not allows(addr[0]):
                stats["rejected_address"] += 1
                continue
            if truncated:
                stats["oversize"] += 1
                continue
            cand.nbytes = nbytes
            cand.addr = addr[:2]
            if not self._classify(cand, now_s):
                continue
            if trusted is not None and cand.addr != trusted:
                self._reject_sender(cand.addr)
                continue
            cand.kernel_s = _kernel_stamp(anc) if anc else math.nan
            ring.append(cand)
            if len(ring) > _KEEP_NEWEST:
                self._spare = ring.popleft()
                stats["superseded"] += 1
            else:
                self._spare = self._pool.pop() if self._pool else Candidate(max_bytes + 1)

    def _reject_sender(self, addr: tuple[str, int]) -> None:
        self._stats["rejected_sender"] += 1
        trusted = self._trusted
        if trusted is None or addr in self._reported:
            return
        if len(self._reported) < _MAX_REPORTED_SENDERS:
            self._reported.add(addr)
            self._events.append(
                (
                    "sender_changed",
                    f"tracker datagram from {addr[0]}:{addr[1]}, but the trusted sender is "
                    f"{trusted[0]}:{trusted[1]}: ignored until the operator re-arms",
                )
            )

    def _plausible(self, values: tuple[int, float, float, float, float]) -> bool:
        seq, stamp, x, y, heading = values
        if self._max_abs_seq is not None and not -self._max_abs_seq <= seq < self._max_abs_seq:
            return False
        return (
            abs(x) <= PLAUSIBLE_ABS_POSITION_M  # False for NaN
            and abs(y) <= PLAUSIBLE_ABS_POSITION_M
            and abs(heading) <= PLAUSIBLE_ABS_HEADING_RAD
            and abs(stamp) <= PLAUSIBLE_ABS_STAMP_S
        )

    def _select(
        self,
        parsed: list[tuple[Candidate, tuple[int, float, float, float, float]]],
        now_s: float,
        stats: dict[str, int],
    ) -> tuple[Candidate, tuple[int, float, float, float, float], bool] | None:
        """The candidate a sequential gate would end on, in arrival order."""
        gate = self._gate
        last = gate.last_seq
        can_resync = gate.resync_due(now_s)
        best = None
        for cand, values in reversed(parsed):  # parsed is newest first
            seq = values[0]
            if not (last is None or gate.newer(seq, last) or can_resync):
                stats["stale_seq"] += 1
                continue
            if best is not None:
                stats["superseded"] += 1
            best = (cand, values)
            last = seq
            can_resync = False
        if best is None:
            return None
        resync = gate.last_seq is not None and not gate.newer(best[1][0], gate.last_seq)
        return best[0], best[1], resync

    def _make_sample(
        self,
        cand: Candidate,
        seq: int,
        stamp: float,
        x: float,
        y: float,
        heading: float,
        now_s: float,
        wall0: float,
        resync: bool,
    ) -> TrackerSample:
        if cand.kernel_s == cand.kernel_s:
            # kernel receive time (CLOCK_REALTIME) -> the clock of now_s; a wall-clock step
            # that would put it after the drain falls back to the drain time
            arrival = now_s - max(0.0, wall0 - cand.kernel_s)
        else:
            arrival = float(now_s)
            self._stats["no_rx_timestamp"] += 1
        taken = arrival
        est = self._estimator
        if est is not None:
            if resync:
                est.reset()
            taken = est.map(stamp, arrival)
        return TrackerSample(
            stamp_s=stamp,
            received_s=float(now_s),
            seq=seq,
            x_m=x,
            y_m=y,
            heading_rad=heading,
            taken_s=taken,
        )
