"""Replay of a live-loop MCAP log: the same channels and summary metrics as the live run.

The log records, every cycle, what the loop's cycle took in -- the tracker sample and the
supervisor's verdict on it (``/tracker``, in the cycles that had one), the platform state
(``/platform``) -- and what it produced: the set-point asked of the supervisor and the one sent
(``/command``), and ``/walker.x_m, y_m, measured_s`` in the cycles in which the controller was
stepped.  The replay rebuilds the controller from the log's metadata (``controller_config``,
``rate_hz``) and runs those inputs through the live loop's own
:class:`cybercarpet.live.cycle.ControlCycle` -- the same pairing of a sample with the platform
state of its cycle, the same :meth:`Controller.step`, the same set-point integration and
virtual-world estimate -- which reproduces every cycle's set-point bit for bit (the JSON numbers
of the log are exact ``repr`` of the doubles; ``ReplayResult.command_mismatches`` counts the
cycles that differ, with a warning), so a complete log replays to exactly the metrics computed
live.

A truncated log (killed writer) replays up to its last complete cycle, with a warning.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

from cybercarpet.live.cycle import ControlCycle
from cybercarpet.live.log import LogOpenError, open_log
from cybercarpet.live.loop import (
    as_simulation_result,
    build_controller,
    controller_config_from_json,
)
from cybercarpet.live.types import DriveCommand, PlatformState, TrackerSample
from cybercarpet.plant.profiles import profile_from_json
from cybercarpet.simulation import SimulationResult, summary_metrics

__all__ = ["ReplayError", "ReplayResult", "replay_log"]

_REQUIRED_METADATA = ("controller_config", "rate_hz", "boundary_m")
_CYCLE_TOPICS = ("/platform", "/command", "/walker")


class ReplayError(ValueError):
    """A log that cannot be replayed; the message names the file and says why."""


@dataclass
class ReplayResult:
    """The channels rebuilt from a log (layout of ``cybercarpet.simulation.CHANNELS``)."""

    path: str
    data: dict[str, Any]
    level: str
    rate_hz: float
    boundary_m: float
    controller: str
    law: str
    walker: str
    cycles: int
    complete: bool
    truncated: bool
    warnings: list[str] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    commands_checked: int = 0  #: cycles whose set-point the replay recomputed and compared
    command_mismatches: int = 0  #: ... of which differ from the logged one (0: exact replay)

    def metrics(self) -> dict[str, float | bool | None]:
        """:func:`cybercarpet.simulation.summary_metrics` of the rebuilt channels."""
        return summary_metrics(self.data, self.level, self.boundary_m)

    def to_simulation_result(self) -> SimulationResult:
        return as_simulation_result(self.data, self.walker, self.controller, self.level,
                                    self.rate_hz, self.boundary_m)


def replay_log(path: str | os.PathLike[str]) -> ReplayResult:
    """Rebuild the live run's channels from its log.

    Raises:
        ReplayError: missing, unreadable, not MCAP, not a live-loop log, or no cycle in it.
    """
    name = os.fspath(path)
    try:
        log = open_log(path)
    except LogOpenError as exc:
        raise ReplayError(str(exc)) from None
    warnings: list[str] = []
    if log.truncated:
        warnings.append(f"{name}: the log is truncated ({log.error}); replaying up to its "
                        f"last complete cycle")
    meta = log.metadata
    missing = [k for k in _REQUIRED_METADATA if k not in meta]
    if missing:
        what = ("it ends before its metadata" if log.truncated and not meta
                else f"its metadata lacks {', '.join(missing)}")
        raise ReplayError(f"{name}: not a log of the cybercarpet live loop ({what})")
    try:
        cc = controller_config_from_json(meta["controller_config"])
        rate_hz = float(meta["rate_hz"])
        boundary_m = float(meta["boundary_m"])
        platform = (profile_from_json(meta["controller_platform"])
                    if "controller_platform" in meta else None)  # fmt: skip
        controller = build_controller(cc, rate_hz, platform)
    except (ValueError, KeyError, TypeError) as exc:
        raise ReplayError(f"{name}: bad controller metadata: {exc}") from None
    lists = [log.channels.get(t, []) for t in _CYCLE_TOPICS]
    n = min(len(x) for x in lists)
    if n == 0:
        raise ReplayError(f"{name}: the log holds no control cycle")
    if max(len(x) for x in lists) != n and not log.truncated:
        counts = ", ".join(f"{t} {len(x)}" for t, x in zip(_CYCLE_TOPICS, lists, strict=True))
        warnings.append(f"{name}: channels hold different numbers of cycles ({counts}); "
                        f"replaying {n}")
    plat, cmds, walk = lists
    cycle = ControlCycle(controller)
    steps = _replay_cycles(cycle, plat[:n], cmds[:n], walk[:n],
                           log.channels.get("/tracker", []), name, warnings)
    rec = cycle.recorder
    data = rec.data()
    if len(data["t"]) == 0:
        raise ReplayError(f"{name}: the controller never ran in this log (no cycle with a "
                          f"valid measurement)")
    return ReplayResult(
        path=name, data=data, level=controller.level, rate_hz=rate_hz, boundary_m=boundary_m,
        controller=controller.describe(), law=cc.law, walker=meta.get("walker", "live"),
        cycles=n, complete=log.complete, truncated=log.truncated, warnings=warnings,
        events=list(log.channels.get("/events", [])), commands_checked=steps[0],
        command_mismatches=steps[1],
    )


def _replay_cycles(cycle: ControlCycle, plat: list[dict[str, Any]], cmds: list[dict[str, Any]],
                   walk: list[dict[str, Any]], tracker: list[dict[str, Any]], name: str,
                   warnings: list[str]) -> tuple[int, int]:
    """Run the logged cycles through the live loop's :class:`ControlCycle`: the logged
    tracker sample, supervisor verdict, platform state and set-points sent go in; the
    controller is stepped in the cycles in which the log says it was (``/walker.measured_s``
    present).  Returns ``(cycles whose set-point was compared, mismatches)``: each cycle's
    recomputed set-point is compared with the logged ``/command.v_cmd_m_s, omega_cmd_rad_s``."""
    nan = math.nan
    by_time = {r["log_time_ns"]: r for r in tracker if "log_time_ns" in r}
    t0 = plat[0].get("stamp_s", nan)
    checked = mismatched = 0
    for i, (p, c, w) in enumerate(zip(plat, cmds, walk, strict=True)):
        t = p.get("stamp_s", nan)
        state = PlatformState(t, p.get("theta_rad", nan), p.get("v_m_s", nan),
                              p.get("omega_rad_s", nan), bool(p.get("ok", True)),
                              str(p.get("fault", "")))
        stepped = "measured_s" in w and "x_m" in w and "y_m" in w
        ctl = cycle.control(step=stepped)
        if ctl.fault:
            warnings.append(f"{name}: cycle {i}: the controller is singular on the logged "
                            f"measurement (it was not when logged): log and code differ")
        elif stepped and (ctl.measurement is None or ctl.measurement.x_m != w["x_m"]
                          or ctl.measurement.y_m != w["y_m"]):
            warnings.append(f"{name}: cycle {i}: the logged measurement is not the one the "
                            f"cycle pairs: log and code differ")
        if "v_cmd_m_s" in c or "omega_cmd_rad_s" in c:
            checked += 1
            if not (_same(ctl.v_cmd_m_s, c.get("v_cmd_m_s", nan))
                    and _same(ctl.omega_cmd_rad_s, c.get("omega_cmd_rad_s", nan))):
                mismatched += 1
        r = by_time.get(p.get("log_time_ns"))
        sample = None
        if r is not None:
            received = r.get("received_s", nan)
            sample = TrackerSample(r.get("stamp_s", nan), received,
                                   int(r.get("seq", 0)), r.get("x_m", nan), r.get("y_m", nan),
                                   r.get("heading_rad", nan),
                                   r.get("taken_s", received))  # older logs: no taken_s
        sent = DriveCommand(c.get("v_m_s", nan), c.get("omega_rad_s", nan))
        accepted = r is not None and bool(r.get("accepted", False))
        scale_v, scale_a = c.get("velocity_scale", nan), c.get("accel_scale", nan)
        limited = (float(scale_v < 1.0 or scale_a < 1.0) if scale_v == scale_v
                   and scale_a == scale_a else nan)  # older logs: unknown
        cycle.advance(t, t - t0, sample, state, accepted, sent, ctl, limited)
    if mismatched:
        warnings.append(f"{name}: {mismatched} of {checked} cycles' set-points differ from the "
                        f"replayed controller's: log and code differ")
    return checked, mismatched


def _same(a: float, b: float) -> bool:
    """Equal, bit for bit as the log's JSON numbers are exact, or both NaN."""
    return a == b or (a != a and b != b)
