"""MCAP log of every control cycle, and a reader that tolerates a truncated tail.

:class:`LogWriter` writes one JSON message per channel and cycle into an MCAP file that
Foxglove opens directly: message encoding ``json``, every channel with a registered JSON Schema
(:data:`CHANNELS`, see ``docs/logs.md``).  Log times are nanoseconds.

Crash safety: MCAP writes its summary (index) only at :meth:`LogWriter.close`.  The writer
therefore uses small zstd-compressed chunks and, every ``flush_interval_s`` of wall time,
closes the chunk in progress and flushes the file (optionally ``fsync``).  A process killed with
SIGKILL leaves a valid MCAP *data section* up to the last flush; :func:`read_log` reads it
sequentially without the summary and stops cleanly at the torn last record.  The file is
written in place (it can be read while it is being written) and an existing file is never
overwritten unless ``overwrite=True``.

Non-finite numbers: JSON has no NaN/inf, so a non-finite value of a numeric field is left out
of the message and recorded in the message's ``nonfinite`` string (``"v_cmd_m_s=nan;..."``);
:func:`read_log` puts the value back.  Nothing is lost and every message stays valid against
its schema.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any

from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from cybercarpet.live.foxglove import FOXGLOVE_CHANNELS, FoxgloveScene, foxglove_schema
from cybercarpet.live.safety import COUNTER_NAMES, SafetyEvent, SafetyOutput
from cybercarpet.live.types import PlatformState, TrackerSample

__all__ = [
    "CHANNELS",
    "SCHEMAS",
    "LogData",
    "LogWriter",
    "RunStory",
    "command_record",
    "platform_record",
    "LogOpenError",
    "open_log",
    "read_log",
    "run_story",
    "safety_record",
    "tracker_record",
]

_NUM = "number"
_INT = "integer"
_BOOL = "boolean"
_STR = "string"
_STRS = "string[]"
_NUMS = "number[]"
_COUNTERS = "counters"

#: Channel topic -> field name -> (kind, description).  Kinds: number, integer, boolean,
#: string, string[] (array of strings), counters (object of the safety counters).
CHANNELS: Mapping[str, Mapping[str, tuple[str, str]]] = MappingProxyType({
    "/tracker": MappingProxyType({
        "stamp_s": (_NUM, "sender time stamp of the sample, s (sender clock)"),
        "received_s": (_NUM, "local monotonic time of arrival, s"),
        "taken_s": (_NUM, "when the sample was taken, local monotonic clock, s (kernel receive "
                          "stamp or the sender's stamp mapped onto the local clock)"),
        "seq": (_INT, "sender sequence number"),
        "x_m": (_NUM, "walker x in the absolute frame X0 (origin: platform centre), m"),
        "y_m": (_NUM, "walker y in the absolute frame Y0, m"),
        "heading_rad": (_NUM, "walker heading theta_w, rad"),
        "accepted": (_BOOL, "accepted by the safety supervisor"),
        "reason": (_STR, "rejection reason ('' when accepted)"),
    }),
    "/platform": MappingProxyType({
        "stamp_s": (_NUM, "local monotonic time of the drive reading, s"),
        "theta_rad": (_NUM, "turntable angle theta, rad"),
        "v_m_s": (_NUM, "belt velocity v reported by the drive, m/s"),
        "omega_rad_s": (_NUM, "turntable rate omega reported by the drive, rad/s"),
        "ok": (_BOOL, "false when a drive is faulted, silent or the bus reported an error"),
        "fault": (_STR, "fault text when ok is false"),
        "warning": (_STR, "drive or bus warning while ok (EMCY, CAN error frame), else ''"),
    }),
    "/command": MappingProxyType({
        "v_cmd_m_s": (_NUM, "controller belt velocity command (before the supervisor), m/s"),
        "omega_cmd_rad_s": (_NUM, "controller turntable rate command, rad/s"),
        "v_m_s": (_NUM, "supervised belt velocity sent to the drive, m/s"),
        "omega_rad_s": (_NUM, "supervised turntable rate sent to the drive, rad/s"),
        "velocity_scale": (_NUM, "velocity scaling factor s (1: unchanged)"),
        "accel_scale": (_NUM, "acceleration scaling factor r of the change (1: unchanged)"),
        "quick_stop": (_BOOL, "drives requested to be in quick stop"),
    }),
    "/walker": MappingProxyType({
        "x_m": (_NUM, "walker x on the platform (absolute frame X0), m"),
        "y_m": (_NUM, "walker y on the platform (absolute frame Y0), m"),
        "theta_w_rad": (_NUM, "walker heading on the platform, rad"),
        "measured_s": (_NUM, "time of the measurement the controller was stepped on (the "
                       "arrival of the tracker sample of x_m, y_m), s"),
        "virtual_x_m": (_NUM, "walker x in the virtual world, m"),
        "virtual_y_m": (_NUM, "walker y in the virtual world, m"),
        "virtual_heading_rad": (_NUM, "walker heading in the virtual world, rad"),
    }),
    "/apparent_acceleration": MappingProxyType({
        "ax_m_s2": (_NUM, "apparent acceleration felt by the walker, x component (X0), m/s^2"),
        "ay_m_s2": (_NUM, "apparent acceleration felt by the walker, y component (Y0), m/s^2"),
        "norm_m_s2": (_NUM, "magnitude of the apparent acceleration, m/s^2"),
    }),
    "/safety": MappingProxyType({
        "mode": (_STR, "supervisor mode: DISARMED, ARMED, RUNNING, STOPPING, STOPPED, ESTOP"),
        "reasons": (_STRS, "what the supervisor did this cycle"),
        "stop_reason": (_STR, "reason of the last stop ('' if none since arm)"),
        "quick_stop": (_BOOL, "drives requested to be in quick stop"),
        "counters": (_COUNTERS, "cumulative counters of the supervisor"),
    }),
    "/events": MappingProxyType({
        "kind": (_STR, "operator, mode, fault, stop, info, ..."),
        "message": (_STR, "human-readable description"),
        "run_s": (_NUM, "time since the run started (the start of the loop's cycle grid), s"),
    }),
    "/solver": MappingProxyType({
        "plan_t0_s": (_NUM, "measurement time of the update the plan was computed from, s"),
        "solve_ms": (_NUM, "wall time of the solve, ms"),
        "status": (_STR, "the solver's return status"),
        "solves": (_INT, "solves so far"),
        "deadline_misses": (_INT, "solves so far that took longer than one update period"),
        "failures": (_INT, "solves so far whose plan was refused (previous plan in force)"),
        "fallback_cycles": (_INT, "cycles so far commanded by the bounded fallback law"),
        "predicted_t_s": (_NUMS, "times of the predicted trajectory from plan_t0_s, s"),
        "predicted_x_m": (_NUMS, "predicted walker x, m"),
        "predicted_y_m": (_NUMS, "predicted walker y, m"),
        "predicted_v_m_s": (_NUMS, "predicted belt velocity, m/s"),
        "predicted_omega_rad_s": (_NUMS, "predicted turntable rate, rad/s"),
    }),
    "/counters": MappingProxyType({
        "source": (_STR, "whose counters: tracker (the tracker source's own), ..."),
        "counters": (_COUNTERS, "its cumulative counters at the end of the run"),
    }),
})

#: Fields that every message of a channel must carry (the others may be omitted).
_REQUIRED: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "/solver": ("plan_t0_s", "status"),
    "/events": ("kind", "message"),
    "/safety": ("mode",),
    "/counters": ("source", "counters"),
})

_KIND_SCHEMA: dict[str, dict[str, Any]] = {
    _NUM: {"type": "number"},
    _INT: {"type": "integer"},
    _BOOL: {"type": "boolean"},
    _STR: {"type": "string"},
    _STRS: {"type": "array", "items": {"type": "string"}},
    _NUMS: {"type": "array", "items": {"type": "number"}},
    _COUNTERS: {
        "type": "object",
        "properties": {name: {"type": "integer", "minimum": 0} for name in COUNTER_NAMES},
        "additionalProperties": {"type": "integer"},
    },
}


def _schema_for(topic: str) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for name, (kind, desc) in CHANNELS[topic].items():
        props[name] = dict(_KIND_SCHEMA[kind], description=desc)
    props["nonfinite"] = {
        "type": "string",
        "description": "numeric fields whose value was NaN/inf and is therefore not in the "
                       "message, as 'name=nan;name=inf;name=-inf'",
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "cybercarpet" + topic.replace("/", "."),
        "type": "object",
        "properties": props,
        "required": list(_REQUIRED.get(topic, ())),
        "additionalProperties": False,
    }


#: Channel topic -> JSON Schema (draft 2020-12) registered for it.
SCHEMAS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {topic: _schema_for(topic) for topic in CHANNELS})

_NONFINITE_TEXT = {math.inf: "inf", -math.inf: "-inf"}
_NONFINITE_VALUE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}
_METADATA_NAME = "cybercarpet.log"
_MAGIC = b"\x89MCAP0\r\n"


class LogWriter:
    """Write the live loop's cycles and events into an MCAP file.

    Args:
        path: file to create; its parent directories are created if missing.
        overwrite: replace an existing file (otherwise :class:`FileExistsError`).
        flush_interval_s: wall-time interval between chunk flushes (bounds what a crash loses).
        t0_s: the loop time (monotonic seconds) that corresponds to the moment the file is
            opened; message log times are ``wall_time_at_open + (t_s - t0_s)`` in nanoseconds,
            so Foxglove shows real dates.  Default: ``time.monotonic()`` at open.
        fsync: also ``os.fsync`` at every flush (survives power loss, costs latency).
        run_start_s: the loop time at which the run starts, the origin of ``/events.run_s``
            (default ``t0_s``); the loop sets :attr:`run_start_s` when its cycle grid starts.
        chunk_size: MCAP chunk size in bytes (chunks are also closed at every flush).
        metadata: extra string key/values stored in the file's metadata record.
        scene: also write Foxglove's well-known ``/tf`` and ``/scene`` channels
            (:mod:`cybercarpet.live.foxglove`) with this scene; None: only :data:`CHANNELS`.
        stream: also hand every message, as written, to ``stream.publish(topic,
            log_time_ns, data)`` (:class:`cybercarpet.live.foxglove_stream.FoxgloveStream`,
            ``run --foxglove``); its channels are :attr:`channel_schemas`.  Set it before
            the first message (also as the attribute :attr:`stream`).

    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        flush_interval_s: float = 0.5,
        t0_s: float | None = None,
        fsync: bool = False,
        chunk_size: int = 64 * 1024,
        metadata: Mapping[str, str] | None = None,
        run_start_s: float | None = None,
        scene: FoxgloveScene | None = None,
        stream: Any = None,
    ) -> None:
        """Create the file, write the header, schemas, channels and metadata."""
        if not hasattr(Writer, "flush"):
            raise RuntimeError("this version of the mcap package has no Writer.flush(), which "
                               "crash-safe logging needs; install mcap >= 1.6")
        self.path = Path(path)
        if not (isinstance(flush_interval_s, int | float) and math.isfinite(flush_interval_s)
                and flush_interval_s > 0):
            raise ValueError(f"flush_interval_s must be a finite number > 0, "
                             f"got {flush_interval_s!r}")
        if not isinstance(chunk_size, int) or chunk_size < 1024:
            raise ValueError(f"chunk_size must be an integer >= 1024, got {chunk_size!r}")
        self.flush_interval_s = float(flush_interval_s)
        self._fsync = bool(fsync)
        self.t0_s = time.monotonic() if t0_s is None else float(t0_s)
        if not math.isfinite(self.t0_s):
            raise ValueError(f"t0_s must be finite, got {t0_s!r}")
        self.wall0_ns = time.time_ns()
        #: origin of ``/events.run_s`` (loop time, s); set by the loop when its grid starts
        self.run_start_s = self.t0_s if run_start_s is None else float(run_start_s)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise FileExistsError(
                f"log file {str(self.path)!r} already exists; choose another path or pass "
                f"overwrite=True") from None
        self._closed = False
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="cybercarpet")
        self._channel_ids: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        #: topic -> (schema name, JSON Schema bytes) of every channel of the file
        self.channel_schemas: dict[str, tuple[str, bytes]] = {}
        #: receives every message as written (None: nothing streamed); see ``stream``
        self.stream = stream
        for topic, schema in SCHEMAS.items():
            data = json.dumps(schema).encode("utf-8")
            self.channel_schemas[topic] = (str(schema["title"]), data)
            sid = self._writer.register_schema(
                name=str(schema["title"]), encoding="jsonschema", data=data)
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
            self._seq[topic] = 0
        #: the Foxglove scene written with the cycles (None: no Foxglove channels)
        self.scene = scene
        for topic in scene.topics if scene is not None else ():
            name = FOXGLOVE_CHANNELS[topic]
            self.channel_schemas[topic] = (name, foxglove_schema(name))
            sid = self._writer.register_schema(name=name, encoding="jsonschema",
                                               data=foxglove_schema(name))
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
            self._seq[topic] = 0
        meta = {
            "t0_s": repr(self.t0_s),
            "wall_time_at_t0_ns": str(self.wall0_ns),
            "wall_time_at_t0_utc": _dt.datetime.fromtimestamp(
                self.wall0_ns / 1e9, _dt.UTC).isoformat(),
            "format": "cybercarpet live log v1",
        }
        if metadata:
            meta.update({str(k): str(v) for k, v in metadata.items()})
        self._writer.add_metadata(_METADATA_NAME, meta)
        self._last_flush = time.monotonic()
        self._last_t_s = self.t0_s
        self._final: list[tuple[str, Callable[[], Mapping[str, int]]]] = []
        self.flush()

    # ------------------------------------------------------------------ writing
    def add_final_counters(self, source: str,
                           counters: Callable[[], Mapping[str, int]]) -> None:
        """Write ``counters()`` as one ``/counters`` message of ``source`` when the log is
        closed (at the time of its last message): the counters of a part whose counts are
        in no other channel, e.g. the tracker source's received and rejected datagrams."""
        self._final.append((str(source), counters))

    def write(self, topic: str, t_s: float, fields: Mapping[str, Any]) -> None:
        """Write one message on ``topic`` (one of :data:`CHANNELS`) at loop time ``t_s``.

        Raises:
            ValueError: unknown topic or field, or a value of the wrong type (naming it).
        """
        if self._closed:
            raise ValueError(f"log {str(self.path)!r} is closed")
        spec = CHANNELS.get(topic)
        if spec is None:
            raise ValueError(f"unknown log channel {topic!r}; valid: {sorted(CHANNELS)}")
        log_time = self._log_time(t_s)
        self._last_t_s = max(self._last_t_s, float(t_s))
        msg: dict[str, Any] = {}
        nonfinite: list[str] = []
        for name, value in fields.items():
            kind = spec.get(name)
            if kind is None:
                raise ValueError(f"{topic}: unknown field {name!r}; valid: {sorted(spec)}")
            k = kind[0]
            if k == _NUM:
                if isinstance(value, bool) or not isinstance(value, Real):
                    raise ValueError(f"{topic}.{name} must be a number, got {value!r}")
                if not math.isfinite(value):
                    nonfinite.append(f"{name}={_NONFINITE_TEXT.get(value, 'nan')}")
                    continue
                value = float(value)
            elif k == _INT:
                if isinstance(value, bool) or not isinstance(value, Integral):
                    raise ValueError(f"{topic}.{name} must be an integer, got {value!r}")
                value = int(value)
            elif k == _BOOL:
                if not isinstance(value, bool):
                    raise ValueError(f"{topic}.{name} must be a bool, got {value!r}")
            elif k == _STR:
                if not isinstance(value, str):
                    raise ValueError(f"{topic}.{name} must be a str, got {value!r}")
            elif k == _NUMS:
                if isinstance(value, str) or not all(
                        isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)
                        for v in value):
                    raise ValueError(f"{topic}.{name} must be a sequence of finite numbers, "
                                     f"got {value!r}")
                value = [float(v) for v in value]
            elif k == _STRS:
                if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                    raise ValueError(f"{topic}.{name} must be a sequence of str, got {value!r}")
                value = list(value)
            else:  # counters
                if not isinstance(value, Mapping) or not all(
                        isinstance(v, Integral) and not isinstance(v, bool)
                        for v in value.values()):
                    raise ValueError(f"{topic}.{name} must be a mapping of str to int, "
                                     f"got {value!r}")
                value = {str(kk): int(vv) for kk, vv in value.items()}
            msg[name] = value
        for name in _REQUIRED.get(topic, ()):
            if name not in msg:
                raise ValueError(f"{topic}: field {name!r} is required")
        if nonfinite:
            msg["nonfinite"] = ";".join(nonfinite)
        self._add(topic, log_time, msg)
        self._maybe_flush()

    def _add(self, topic: str, log_time: int, msg: Mapping[str, Any]) -> None:
        """Encode ``msg`` and add it on ``topic`` with the topic's next sequence number, to the
        file and to the live stream (if any): the one place a message goes out."""
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._writer.add_message(self._channel_ids[topic], log_time=log_time, data=data,
                                 publish_time=log_time, sequence=seq & 0xFFFFFFFF)
        if self.stream is not None:
            self.stream.publish(topic, log_time, data)

    def write_cycle(
        self,
        t_s: float,
        *,
        tracker: Mapping[str, Any] | None = None,
        platform: Mapping[str, Any] | None = None,
        command: Mapping[str, Any] | None = None,
        walker: Mapping[str, Any] | None = None,
        apparent_acceleration: Mapping[str, Any] | None = None,
        safety: Mapping[str, Any] | None = None,
    ) -> None:
        """Write one control cycle: a dict of fields per channel (None: nothing on it)."""
        for topic, fields in (
            ("/tracker", tracker),
            ("/platform", platform),
            ("/command", command),
            ("/walker", walker),
            ("/apparent_acceleration", apparent_acceleration),
            ("/safety", safety),
        ):
            if fields is not None:
                self.write(topic, t_s, fields)

    def write_scene(self, t_s: float, theta_rad: float, v_m_s: float, x_m: float, y_m: float,
                    theta_w_rad: float) -> None:
        """Give one cycle to the Foxglove :attr:`scene` (nothing without one) and write the
        ``/tf`` and ``/scene`` messages it makes of it (:meth:`FoxgloveScene.cycle`)."""
        if self.scene is None:
            return
        if self._closed:
            raise ValueError(f"log {str(self.path)!r} is closed")
        log_time = self._log_time(t_s)
        for topic, message in self.scene.cycle(t_s, log_time, theta_rad, v_m_s, x_m, y_m,
                                               theta_w_rad):
            self._add(topic, log_time, message)
        self._maybe_flush()

    def write_event(self, t_s: float, kind: str, message: str) -> None:
        """Write an event (operator command, fault, stop with its reason, ...) at loop time
        ``t_s``, with ``run_s``, its time since :attr:`run_start_s`."""
        self.write("/events", t_s, {"kind": kind, "message": message,
                                    "run_s": t_s - self.run_start_s})

    def write_events(self, events: Sequence[SafetyEvent]) -> None:
        """Write the events drained from the safety supervisor, each at its own time.

        The supervisor stamps an event with the time of its last step, 0.0 before its first
        one (no time known yet): such an event, from before this log was opened, is written
        at the run's start instead of ~uptime seconds in the past."""
        for ev in events:
            t_s = ev.t_s if ev.t_s >= self.t0_s else self.run_start_s
            self.write_event(t_s, ev.kind, ev.message)

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the OS (and disk if fsync)."""
        if self._closed:
            return
        self._writer.flush()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the MCAP summary and close the file (idempotent)."""
        if self._closed:
            return
        for source, counters in self._final:  # best effort: closing must not fail on them
            try:
                self.write("/counters", self._last_t_s,
                           {"source": source, "counters": dict(counters())})
            except Exception:  # noqa: BLE001
                pass
        self._final = []
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _log_time(self, t_s: float) -> int:
        if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
            raise ValueError(f"log time t_s must be a finite number of seconds, got {t_s!r}")
        ns = self.wall0_ns + round((t_s - self.t0_s) * 1e9)
        if not 0 <= ns < 2**64:
            raise ValueError(f"log time t_s={t_s!r} is out of range for this log "
                             f"(t0_s={self.t0_s!r})")
        return ns

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()


def tracker_record(sample: TrackerSample, accepted: bool, reason: str) -> dict[str, Any]:
    """``/tracker`` fields for a sample and the supervisor's verdict on it."""
    return {"stamp_s": sample.stamp_s, "received_s": sample.received_s,
            "taken_s": sample.taken_s, "seq": sample.seq,
            "x_m": sample.x_m, "y_m": sample.y_m, "heading_rad": sample.heading_rad,
            "accepted": accepted, "reason": reason}


def platform_record(state: PlatformState) -> dict[str, Any]:
    """``/platform`` fields for a drive reading."""
    return {"stamp_s": state.stamp_s, "theta_rad": state.theta_rad, "v_m_s": state.v_m_s,
            "omega_rad_s": state.omega_rad_s, "ok": state.ok, "fault": state.fault,
            "warning": state.warning}


def command_record(v_cmd: float, omega_cmd: float, out: SafetyOutput) -> dict[str, Any]:
    """``/command`` fields: the controller command and what the supervisor made of it."""
    return {"v_cmd_m_s": v_cmd, "omega_cmd_rad_s": omega_cmd, "v_m_s": out.command.v_m_s,
            "omega_rad_s": out.command.omega_rad_s, "velocity_scale": out.velocity_scale,
            "accel_scale": out.accel_scale, "quick_stop": out.quick_stop}


def safety_record(out: SafetyOutput) -> dict[str, Any]:
    """``/safety`` fields of a supervisor output."""
    return {"mode": out.mode.value, "reasons": list(out.reasons),
            "stop_reason": out.stop_reason, "quick_stop": out.quick_stop,
            "counters": out.counters}


@dataclass
class LogData:
    """What :func:`read_log` returns.

    Attributes:
        channels: topic -> list of messages (dicts of the logged fields, with non-finite
            values restored, plus ``log_time_ns`` and ``t_s``, the loop time in seconds).
        schemas: topic -> JSON Schema (parsed) registered for it.
        metadata: the file's metadata (``t0_s``, ``wall_time_at_t0_ns``, ...).
        complete: True if the file was closed properly (footer read).
        truncated: True if reading stopped at a torn or corrupt record (killed writer).
        error: what stopped the reading when truncated.
    """

    channels: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    truncated: bool = False
    error: str = ""

    def column(self, topic: str, name: str) -> Any:
        """One field of a channel as a numpy array (float, NaN where absent, for numbers)."""
        import numpy as np

        rows = self.channels.get(topic, [])
        values = [row.get(name) for row in rows]
        if all(isinstance(v, int | float) and not isinstance(v, bool) or v is None
               for v in values):
            return np.array([np.nan if v is None else v for v in values], dtype=float)
        return np.array(values, dtype=object)


class LogOpenError(ValueError):
    """A log that cannot be read (:func:`open_log`); the message names the file and why."""


def open_log(path: str | os.PathLike[str]) -> LogData:
    """:func:`read_log`, with every way it can fail (missing, a directory, unreadable, not a
    log) as one :class:`LogOpenError` naming the file: the one place the commands that read
    a log (``replay``, ``view``, ``animate``) word these errors."""
    name = os.fspath(path)
    try:
        return read_log(path)
    except FileNotFoundError:
        raise LogOpenError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise LogOpenError(f"{name}: is a directory, not a log file") from None
    except OSError as exc:
        raise LogOpenError(f"{name}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise LogOpenError(f"{name}: {' '.join(str(exc).split())}") from None


def read_log(path: str | os.PathLike[str]) -> LogData:
    """Read a log written by :class:`LogWriter`, complete or truncated (killed writer).

    Reads the data section sequentially (the summary is not needed) and stops quietly at the
    first torn or corrupt record, setting ``truncated``.  Messages of every chunk before it are
    returned, chunk CRCs are checked.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not an MCAP file (names the path).
    """
    p = Path(path)
    out = LogData()
    schemas_by_id: dict[int, dict[str, Any]] = {}
    topics: dict[int, str] = {}
    t0_s = 0.0
    wall0 = 0
    with open(p, "rb") as f:
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            if _MAGIC.startswith(head):  # killed before the magic was complete
                out.truncated = True
                out.error = f"file ends after {len(head)} bytes, inside the MCAP magic"
                return out
            raise ValueError(f"{str(p)!r} is not an MCAP file (bad magic {head!r})")
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30)
        records = reader.records
        while True:
            try:
                rec = next(records)
                inner: Sequence[Any] = (
                    breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]
                )
            except StopIteration:
                out.complete = True
                break
            except Exception as exc:  # torn tail: EndOfFile, struct/zstd/CRC errors
                out.truncated = True
                out.error = f"{type(exc).__name__}: {exc}"
                break
            for r in inner:
                if isinstance(r, Schema):
                    try:
                        schemas_by_id[r.id] = json.loads(r.data)
                    except ValueError:
                        schemas_by_id[r.id] = {}
                elif isinstance(r, Channel):
                    topics[r.id] = r.topic
                    out.schemas[r.topic] = schemas_by_id.get(r.schema_id, {})
                    out.channels.setdefault(r.topic, [])
                elif isinstance(r, Metadata) and r.name == _METADATA_NAME:
                    out.metadata = dict(r.metadata)
                    t0_s = float(out.metadata.get("t0_s", "0"))
                    wall0 = int(out.metadata.get("wall_time_at_t0_ns", "0"))
                elif isinstance(r, Message):
                    topic = topics.get(r.channel_id)
                    if topic is None:
                        continue
                    msg = json.loads(r.data)
                    nf = msg.pop("nonfinite", "")
                    if nf:
                        for item in nf.split(";"):
                            name, _, text = item.partition("=")
                            msg[name] = _NONFINITE_VALUE.get(text, math.nan)
                    msg["log_time_ns"] = r.log_time
                    msg["t_s"] = t0_s + (r.log_time - wall0) / 1e9
                    out.channels[topic].append(msg)
    return out


@dataclass
class RunStory:
    """What a live log says about its run's safety: :func:`run_story`.

    Attributes:
        cycles: control cycles in the log (``/safety`` messages).
        final_mode: the supervisor's mode in the last cycle ("" if none).
        stop_reason: the reason of the last stop, as the supervisor recorded it ("" if none).
        events: ``(run_s, kind, message)`` in the order they happened (run time, s).
        faults: ``(run_s, message)`` of the ``fault`` events.
        counters: the supervisor's cumulative counters at the last cycle (rejections by
            reason, stops, scalings, ...).
        final_counters: source -> counters of the ``/counters`` channel, written when the log
            was closed (``tracker``: the tracker source's datagrams received and rejected).
        controller_ran: True if the controller was stepped in at least one cycle.
    """

    cycles: int = 0
    final_mode: str = ""
    stop_reason: str = ""
    events: list[tuple[float, str, str]] = field(default_factory=list)
    faults: list[tuple[float, str]] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    final_counters: dict[str, dict[str, int]] = field(default_factory=dict)
    controller_ran: bool = False

    def fault_texts(self) -> list[str]:
        """The faults as ``run`` prints them: ``at 0.123 s: message``."""
        return [f"at {t:.3f} s: {m}" for t, m in self.faults]

    def as_json(self) -> dict[str, Any]:
        """The keys ``replay --json`` adds to the summary (see its --help)."""
        return {"cycles": self.cycles, "final_mode": self.final_mode,
                "stop_reason": self.stop_reason, "faults": self.fault_texts(),
                "counters": dict(self.counters),
                "tracker_counters": dict(self.final_counters.get("tracker", {})),
                "events": [{"t_s": t, "kind": k, "message": m} for t, k, m in self.events]}


def run_story(log: LogData) -> RunStory:
    """The events (in run time), stop reason, faults and counters of a live log.

    Run time is ``/events.run_s``; a log written before that field existed gets the time
    since its first cycle.  Events are sorted by time (stable: equal times keep their order).
    """
    safety = log.channels.get("/safety", [])
    platform = log.channels.get("/platform", [])
    story = RunStory(cycles=len(safety))
    if safety:
        last = safety[-1]
        story.final_mode = str(last.get("mode", ""))
        story.stop_reason = str(last.get("stop_reason", ""))
        story.counters = {str(k): int(v) for k, v in dict(last.get("counters", {})).items()}
    origin = (platform[0].get("t_s", 0.0) if platform
              else float(log.metadata.get("t0_s", "0") or 0.0))
    events = []
    for msg in log.channels.get("/events", []):
        run_s = msg.get("run_s")
        if not isinstance(run_s, int | float) or isinstance(run_s, bool):
            run_s = msg.get("t_s", origin) - origin
        events.append((float(run_s), str(msg.get("kind", "")), str(msg.get("message", ""))))
    story.events = sorted(events, key=lambda e: e[0])
    story.faults = [(t, m) for t, k, m in story.events if k == "fault"]
    story.controller_ran = any("x_m" in w for w in log.channels.get("/walker", []))
    for msg in log.channels.get("/counters", []):
        story.final_counters[str(msg.get("source", ""))] = {
            str(k): int(v) for k, v in dict(msg.get("counters", {})).items()}
    return story
