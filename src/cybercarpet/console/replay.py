"""Console frames (:data:`cybercarpet.console.state.FRAME_FIELDS`) of a finished run, for
``cybercarpet view``: from a simulation's output folder (``simulate --out DIR`` writes
``DIR/timeseries.csv``) or from a live run's MCAP log (:func:`cybercarpet.live.log.read_log`).

Frames are taken every :data:`FRAME_INTERVAL_S` of run time (the live console's rate is 25 Hz;
a replay at 50 Hz is smooth at any speed and a 10-minute run stays a few MB).  What a source
does not record is ``null`` and the page leaves a gap: a simulation has no tracker sample age,
no supervisor and no drive reports (its plant follows the set-points: ``v``, ``omega`` are
the plant's, ``v_cmd``, ``omega_cmd`` the set-points ``v_sp``, ``omega_sp``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from cybercarpet.console.state import limits_record

__all__ = ["FRAME_INTERVAL_S", "ReplaySourceError", "frames_from_csv", "frames_from_log",
           "load_frames"]

FRAME_INTERVAL_S = 0.02


class ReplaySourceError(ValueError):
    """A path that is not a run folder nor a log (the message names it)."""


def _default_limits() -> dict[str, float]:
    from cybercarpet.live.config import load_config

    cfg = load_config(None)
    return limits_record(cfg.limits, cfg.platform.radius_m, cfg.platform.safe_radius_m)


def _limits_of_log(metadata: dict[str, str]) -> dict[str, float]:
    """The limits of the run's configuration (the file named in the log's metadata if it is
    still there, else the embedded default), with the radius the log recorded."""
    from cybercarpet.live.config import ConfigError, load_config

    source = metadata.get("config", "")
    cfg = None
    if source and Path(source).is_file():
        try:
            cfg = load_config(Path(source))
        except (ConfigError, OSError):
            cfg = None
    if cfg is None:
        cfg = load_config(None)
    radius = _float(metadata.get("boundary_m"), cfg.platform.radius_m)
    return limits_record(cfg.limits, radius, min(cfg.platform.safe_radius_m, radius))


def _float(text: Any, default: float) -> float:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x) if math.isfinite(x) else None


def frames_from_csv(path: str | Path) -> list[dict[str, Any]]:
    """Frames of a ``timeseries.csv`` written by ``simulate --out`` (or ``replay --out``)."""
    p = Path(path)
    limits = _default_limits()
    frames: list[dict[str, Any]] = []
    next_t = -math.inf
    try:
        with open(p, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            need = {"t", "x", "y", "theta", "theta_w", "v", "omega", "virtual_x", "virtual_y",
                    "virtual_heading", "acc_xw", "acc_yw"}
            missing = need - set(reader.fieldnames or ())
            if missing:
                raise ReplaySourceError(f"'{p}': not a timeseries.csv of 'simulate --out' "
                                        f"(no column {', '.join(sorted(missing))})")
            for row in reader:
                try:
                    t = float(row["t"])
                except ValueError:
                    continue
                if t < next_t:
                    continue
                next_t = t + FRAME_INTERVAL_S - 1e-9
                g = {k: _float(v, math.nan) for k, v in row.items() if k is not None}
                x, y = g["x"], g["y"]
                frames.append({
                    "t": t, "mode": "RUNNING", "stop_reason": "", "fault": "",
                    "x": x, "y": y, "heading": g["theta_w"], "theta": g["theta"],
                    "v_cmd": g.get("v_sp", g["v"]), "omega_cmd": g.get("omega_sp", g["omega"]),
                    "v": g["v"], "omega": g["omega"],
                    "vx": g["virtual_x"], "vy": g["virtual_y"],
                    "vheading": g["virtual_heading"], "R": math.hypot(x, y),
                    "acc": math.hypot(g["acc_xw"], g["acc_yw"]), "age": None,
                    "rejected": None, "overruns": None, "limits": limits,
                })
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ReplaySourceError(f"'{p}': cannot read it: "
                                f"{getattr(e, 'strerror', None) or e}") from None
    return [_clean(fr) for fr in frames]


def frames_from_log(path: str | Path) -> list[dict[str, Any]]:
    """Frames of a live run's MCAP log: per cycle (the ``/safety`` messages) the walker, the
    platform, the command, the felt acceleration and the supervisor's state of that cycle."""
    from cybercarpet.live.log import LogOpenError, open_log

    p = Path(path)
    try:
        log = open_log(p)
    except LogOpenError as e:
        raise ReplaySourceError(str(e)) from None
    safety = log.channels.get("/safety", [])
    if not safety:
        raise ReplaySourceError(f"'{p}': no control cycle in this log (not a log of "
                                f"'cybercarpet run'?)")
    by_time: dict[str, dict[int, dict[str, Any]]] = {
        topic: {m["log_time_ns"]: m for m in log.channels.get(topic, [])}
        for topic in ("/walker", "/platform", "/command", "/apparent_acceleration", "/tracker")}
    limits = _limits_of_log(log.metadata)
    t0 = safety[0]["t_s"]
    faults = [m for m in log.channels.get("/events", []) if m.get("kind") == "fault"]
    frames: list[dict[str, Any]] = []
    next_t = -math.inf
    taken = math.nan  # the newest accepted sample's time of taking (loop clock)
    fault = ""
    fi = 0
    for s in safety:
        ns = s["log_time_ns"]
        tr = by_time["/tracker"].get(ns)
        if tr is not None and tr.get("accepted"):
            taken = _float(tr.get("taken_s"), _float(tr.get("received_s"), math.nan))
        while fi < len(faults) and faults[fi]["log_time_ns"] <= ns:
            fault = str(faults[fi].get("message", ""))
            fi += 1
        t = s["t_s"] - t0
        if t < next_t:
            continue
        next_t = t + FRAME_INTERVAL_S - 1e-9
        w = by_time["/walker"].get(ns, {})
        pf = by_time["/platform"].get(ns, {})
        c = by_time["/command"].get(ns, {})
        a = by_time["/apparent_acceleration"].get(ns, {})
        x, y = _num(w.get("x_m")), _num(w.get("y_m"))
        counters = s.get("counters") or {}
        frames.append(_clean({
            "t": t, "mode": s.get("mode", ""), "stop_reason": s.get("stop_reason", ""),
            "fault": fault, "x": x, "y": y, "heading": _num(w.get("theta_w_rad")),
            "theta": _num(pf.get("theta_rad")), "v_cmd": _num(c.get("v_m_s")),
            "omega_cmd": _num(c.get("omega_rad_s")), "v": _num(pf.get("v_m_s")),
            "omega": _num(pf.get("omega_rad_s")), "vx": _num(w.get("virtual_x_m")),
            "vy": _num(w.get("virtual_y_m")), "vheading": _num(w.get("virtual_heading_rad")),
            "R": math.hypot(x, y) if x is not None and y is not None else None,
            "acc": _num(a.get("norm_m_s2")),
            "age": s["t_s"] - taken if taken == taken else None,
            "rejected": sum(int(v) for k, v in counters.items() if k.startswith("rejected")),
            "overruns": None, "limits": limits,
        }))
    return frames


def _clean(frame: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in frame.items()}


def load_frames(path: str | Path) -> tuple[list[dict[str, Any]], str]:
    """``(frames, title)`` of ``RUN_DIR`` (its ``timeseries.csv``), a ``.csv`` or a log.

    Raises:
        ReplaySourceError: the path does not exist or is neither (the message names it).
    """
    p = Path(path)
    if p.is_dir():
        csv_path = p / "timeseries.csv"
        if not csv_path.is_file():
            raise ReplaySourceError(f"'{p}': no timeseries.csv in this folder (write one with "
                                    f"'cybercarpet simulate SCENARIO --out {p}')")
        return frames_from_csv(csv_path), f"simulation {p.name}"
    if not p.is_file():
        raise ReplaySourceError(f"'{p}': no such file or folder")
    if p.suffix.lower() == ".csv":
        return frames_from_csv(p), f"simulation {p.name}"
    with open(p, "rb") as f:
        magic = f.read(8)
    if not magic.startswith(b"\x89MCAP"):
        raise ReplaySourceError(f"'{p}': neither a run folder, a timeseries.csv nor an MCAP "
                                f"log of 'cybercarpet run'")
    return frames_from_log(p), f"log {p.name}"
