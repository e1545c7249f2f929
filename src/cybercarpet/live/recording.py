"""Recording of the live loop: its log records, written on a thread of their own.

The loop only enqueues immutable records (:meth:`LogThread.put`); JSON encoding, MCAP chunking
and flushing happen on the ``live-log`` thread, out of the control cycle.
"""

from __future__ import annotations

import math
import queue
import threading
from typing import Any

from cybercarpet.live.log import (
    LogWriter,
    command_record,
    platform_record,
    safety_record,
    tracker_record,
)
from cybercarpet.live.safety import SafetyOutput
from cybercarpet.live.types import PlatformState, TrackerSample
from cybercarpet.live.world import WorldOutput

__all__ = ["LogThread", "write_cycle"]


class LogThread:
    """Writes the loop's log records on its own thread, so that JSON encoding, MCAP chunking
    and flushing stay out of the control cycle; the loop only enqueues immutable records.
    Every record is written, in order (the replay needs every cycle).

    A failing log (full disk, file-size limit, I/O error) is not a safety fault: the first
    error is kept (:attr:`error`, with the loop time of the record that failed), nothing is
    written after it, and :meth:`put` and :meth:`close` never raise -- the loop goes on.
    :meth:`summary` says in one line what was logged and what was lost.
    """

    def __init__(self, log: LogWriter) -> None:
        self.log = log
        self.error: BaseException | None = None
        self.error_at_s = math.nan  # loop time of the record whose writing failed
        self.close_error: BaseException | None = None
        self.max_backlog = 0
        self.cycles_written = 0
        self.cycles_lost = 0  # cycle records not written because the log had failed
        self._q: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="live-log", daemon=True)
        self._thread.start()

    @property
    def failed(self) -> bool:
        """Whether writing (or closing) the log failed."""
        return self.error is not None or self.close_error is not None

    def put(self, item: tuple[Any, ...]) -> None:
        """Enqueue a record (never raises, never blocks)."""
        if self.error is not None:
            if item[0] == "cycle":
                self.cycles_lost += 1
            return
        self._q.put(item)
        n = self._q.qsize()
        if n > self.max_backlog:
            self.max_backlog = n

    def close(self) -> None:
        """Write what is queued, stop the thread, close the log (never raises)."""
        self._q.put(None)
        self._thread.join(30.0)
        try:
            self.log.close()
        except Exception as exc:  # noqa: BLE001 - e.g. no room for the summary: reported
            self.close_error = exc

    def summary(self, t0_s: float = 0.0) -> str:
        """One line: what was logged and what was lost (times from ``t0_s``)."""
        path = str(self.log.path)
        if self.error is None:
            text = f"{self.cycles_written} cycles written to {path}"
            if self.close_error is not None:
                text += (f"; closing it failed ({_describe(self.close_error)}): it reads as "
                         f"a truncated log, up to its last flushed chunk")
            return text
        return (f"{self.cycles_written} cycles written to {path} before writing failed at "
                f"t = {self.error_at_s - t0_s:.3f} s ({_describe(self.error)}); the "
                f"{self.cycles_lost} cycles after that were not logged (the file replays up "
                f"to its last flushed chunk)")

    def _run(self) -> None:
        log = self.log
        while True:
            item = self._q.get()
            if item is None:
                return
            if self.error is not None:
                if item[0] == "cycle":
                    self.cycles_lost += 1
                continue
            try:
                kind = item[0]
                if kind == "cycle":
                    write_cycle(log, *item[1:])
                    self.cycles_written += 1
                elif kind == "events":
                    log.write_events(item[1])
                elif kind == "solver":
                    log.write("/solver", item[1], item[2])
                else:
                    log.write_event(item[1], item[2], item[3])
            except BaseException as exc:  # noqa: BLE001 - reported by summary(), not raised
                self.error_at_s = item[1] if kind in ("cycle", "event", "solver") else math.nan
                if kind == "cycle":
                    self.cycles_lost += 1
                self.error = exc


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def write_cycle(log: LogWriter, now: float, sample: TrackerSample | None, out: SafetyOutput,
                 state: PlatformState, v_cmd: float, w_cmd: float, measured_s: float,
                 x: float, y: float, tw: float, derived: WorldOutput) -> None:
    """One cycle on the log channels (docs/logs.md); ``measured_s`` is the time of the
    measurement the controller was stepped on, NaN if it was not stepped."""
    walker: dict[str, float] = {"theta_w_rad": tw, "virtual_x_m": derived.virtual_x_m,
                                "virtual_y_m": derived.virtual_y_m,
                                "virtual_heading_rad": derived.virtual_heading_rad}
    if measured_s == measured_s:  # x_m/y_m present <=> the controller was stepped on them
        walker["x_m"] = x  # (the replay rule)
        walker["y_m"] = y
        walker["measured_s"] = measured_s
    cw = math.cos(tw)
    sw = math.sin(tw)
    ax_w, ay_w = derived.acc_xw, derived.acc_yw
    ax = cw * ax_w - sw * ay_w  # walker frame -> absolute X0/Y0 components
    ay = sw * ax_w + cw * ay_w
    log.write_cycle(
        now,
        tracker=(tracker_record(sample, bool(out.tracker_accepted), out.tracker_reason)
                 if sample is not None else None),
        platform=platform_record(state),
        command=command_record(v_cmd, w_cmd, out),
        walker=walker,
        apparent_acceleration={"ax_m_s2": ax, "ay_m_s2": ay,
                               "norm_m_s2": math.hypot(ax_w, ay_w)},
        safety=safety_record(out),
    )
    log.write_scene(now, state.theta_rad, state.v_m_s, x, y, tw)  # Foxglove's /tf, /scene
