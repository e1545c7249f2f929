"""The top view of a run, frame by frame: the platform and the walker, and the virtual world.

One place for the drawing that ``cybercarpet animate`` writes (and that any other view of a
run can reuse): :class:`Track` holds a run's time series -- from a simulation output folder
(:func:`track_from_run_dir`, ``simulate --out DIR`` writes ``DIR/timeseries.csv`` with the
channels of :data:`cybercarpet.simulation.CHANNELS`) or from a live log
(:func:`track_from_log`, :func:`cybercarpet.live.log.read_log`) -- and :class:`TopView` draws
it at any time ``t``:

- left, the absolute frame (X0, Y0) of paper 1, Fig. 2, seen from above: the platform disc,
  the safe radius (dashed), the belt axis X_T at the turntable angle theta, the belt
  surface's velocity (-v along X_T, eq. (1)), the walker with its heading theta_w and its trail
  over the last ``trail_s`` seconds;
- right, the virtual world (the frame in which a standing walker does not move,
  :func:`cybercarpet.model.virtual_pose`): the walker's path so far and heading;
- the time stamp, the speed of the replay, v and omega.

matplotlib's object API only (no pyplot state), like :mod:`cybercarpet.plotting`.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, FancyArrow

__all__ = ["TRACK_COLUMNS", "Track", "TrackError", "TopView", "track_from_log",
           "track_from_run_dir"]

#: The time-series columns a track needs (names of :data:`cybercarpet.simulation.CHANNELS`).
TRACK_COLUMNS = ("t", "x", "y", "theta", "theta_w", "v", "omega", "virtual_x", "virtual_y",
                 "virtual_heading")
#: The simulator's default platform radius, m (``simulate --boundary``).
DEFAULT_RADIUS_M = 2.5


class TrackError(ValueError):
    """A run that cannot be drawn; the message names the input and says why."""


@dataclass(frozen=True)
class Track:
    """A run's time series (SI units; arrays of equal length, ``t_s`` increasing).

    ``safe_radius_m`` is the live loop's safe radius (a simulation: the metrics' safe radius,
    :data:`cybercarpet.analysis.metrics.DEFAULT_THRESHOLDS`; None: not known)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    theta_w_rad: np.ndarray
    v_m_s: np.ndarray
    omega_rad_s: np.ndarray
    virtual_x_m: np.ndarray
    virtual_y_m: np.ndarray
    virtual_heading_rad: np.ndarray
    platform_radius_m: float = DEFAULT_RADIUS_M
    safe_radius_m: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if n < 2:
            raise TrackError(f"{self.source}: fewer than two samples: nothing to animate")
        for name in ("x_m", "y_m", "theta_rad", "theta_w_rad", "v_m_s", "omega_rad_s",
                     "virtual_x_m", "virtual_y_m", "virtual_heading_rad"):
            if len(getattr(self, name)) != n:
                raise TrackError(f"{self.source}: {name} has {len(getattr(self, name))} "
                                 f"samples, t has {n}")
        if not (np.all(np.isfinite(self.t_s)) and np.all(np.diff(self.t_s) >= 0)):
            raise TrackError(f"{self.source}: the time column is not finite and increasing")
        if not (math.isfinite(self.platform_radius_m) and self.platform_radius_m > 0):
            raise TrackError(f"{self.source}: platform radius must be > 0, got "
                             f"{self.platform_radius_m!r}")

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def index_at(self, t_s: float) -> int:
        """The last sample at or before ``t_s`` (the first one before the start)."""
        return max(0, int(np.searchsorted(self.t_s, t_s, side="right")) - 1)


def track_from_run_dir(path: str | os.PathLike[str],
                       radius_m: float = DEFAULT_RADIUS_M) -> Track:
    """The track of a simulation output folder (its ``timeseries.csv``)."""
    folder = Path(path)
    csv_path = folder / "timeseries.csv"
    if not csv_path.is_file():
        raise TrackError(f"{folder}: no timeseries.csv in this folder (not a 'simulate --out' "
                         f"folder)")
    try:
        with open(csv_path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), [])
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise TrackError(f"{csv_path}: not a time series CSV: {' '.join(str(exc).split())}"
                         ) from None
    missing = [c for c in TRACK_COLUMNS if c not in header]
    if missing:
        raise TrackError(f"{csv_path}: missing columns {', '.join(missing)}")
    if data.shape[1] != len(header):
        raise TrackError(f"{csv_path}: {data.shape[1]} values per row, {len(header)} names")
    col = {name: data[:, header.index(name)] for name in TRACK_COLUMNS}
    from cybercarpet.analysis.metrics import DEFAULT_THRESHOLDS

    # a simulation has no live safety radius; the metrics' safe radius is the one its
    # left_safe_radius figure uses (docs/metrics.md)
    return Track(col["t"], col["x"], col["y"], col["theta"], col["theta_w"], col["v"],
                 col["omega"], col["virtual_x"], col["virtual_y"], col["virtual_heading"],
                 platform_radius_m=radius_m, safe_radius_m=DEFAULT_THRESHOLDS.safe_radius_m,
                 source=str(folder))


def _ffill(a: np.ndarray) -> np.ndarray:
    """NaN replaced by the last finite value before it (leading NaNs by the first one)."""
    ok = np.isfinite(a)
    if not ok.any():
        return a
    idx = np.where(ok, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[: int(np.argmax(ok))] = a[int(np.argmax(ok))]
    return out


def track_from_log(path: str | os.PathLike[str]) -> Track:
    """The track of a live log: the cycles' ``/platform`` (theta, v, omega, time) and
    ``/walker`` (pose on the platform where the controller was stepped, held in between;
    heading; virtual pose)."""
    from cybercarpet.live.log import LogOpenError, open_log

    name = os.fspath(path)
    try:
        log = open_log(path)
    except LogOpenError as exc:
        raise TrackError(str(exc)) from None
    n = min(len(log.channels.get("/platform", [])), len(log.channels.get("/walker", [])))
    if n < 2:
        raise TrackError(f"{name}: fewer than two control cycles in this log")

    def col(topic: str, field: str) -> np.ndarray:
        return np.asarray(log.column(topic, field)[:n], dtype=float)

    t = col("/platform", "t_s")
    t = t - t[0]
    safe = log.metadata.get("safe_radius_m")
    return Track(t, _ffill(col("/walker", "x_m")), _ffill(col("/walker", "y_m")),
                 col("/platform", "theta_rad"), col("/walker", "theta_w_rad"),
                 col("/platform", "v_m_s"), col("/platform", "omega_rad_s"),
                 col("/walker", "virtual_x_m"), col("/walker", "virtual_y_m"),
                 col("/walker", "virtual_heading_rad"),
                 platform_radius_m=float(log.metadata.get("boundary_m", DEFAULT_RADIUS_M)),
                 safe_radius_m=float(safe) if safe is not None else None, source=name)


def _finite(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a)]


class TopView:
    """The two panels of :class:`Track` ``track`` on ``fig``; :meth:`draw` shows time ``t``.

    Args:
        fig: the figure (two axes are added to it).
        track: the run.
        trail_s: length of the walker's trail on the platform, s.
        speed: the replay speed shown in the time stamp (1: real time).
    """

    def __init__(self, fig: Figure, track: Track, trail_s: float = 5.0,
                 speed: float = 1.0) -> None:
        self.fig, self.track, self.trail_s, self.speed = fig, track, trail_s, speed
        self.ax_top: Axes = fig.add_subplot(1, 2, 1)
        self.ax_world: Axes = fig.add_subplot(1, 2, 2)
        r = track.platform_radius_m
        ax = self.ax_top
        ax.set_aspect("equal")
        lim = 1.1 * r
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("X0 [m]")
        ax.set_ylabel("Y0 [m]")
        ax.set_title("platform (top view)", fontsize=9)
        ax.add_patch(Circle((0, 0), r, facecolor="0.88", edgecolor="0.4", lw=1.0))
        if track.safe_radius_m is not None:
            ax.add_patch(Circle((0, 0), track.safe_radius_m, fill=False, edgecolor="tab:red",
                                ls="--", lw=1.0, label="safe radius"))
        (self._belt,) = ax.plot([], [], color="tab:blue", lw=1.5, label="belt axis X_T")
        self._belt_arrow: FancyArrow | None = None
        self._walker_arrow: FancyArrow | None = None
        (self._trail,) = ax.plot([], [], color="tab:green", lw=1.2, alpha=0.7,
                                 label=f"trail ({trail_s:g} s)")
        (self._walker,) = ax.plot([], [], "o", color="tab:green", ms=8, label="walker")
        self._text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8,
                             family="monospace")
        ax.legend(loc="lower left", fontsize=6, framealpha=0.7)
        wx, wy = _finite(track.virtual_x_m), _finite(track.virtual_y_m)
        aw = self.ax_world
        aw.set_aspect("equal")
        if wx.size and wy.size:  # a square around the whole path: the view does not jump
            cx, cy = 0.5 * (wx.min() + wx.max()), 0.5 * (wy.min() + wy.max())
            half = 0.5 * max(wx.max() - wx.min(), wy.max() - wy.min()) + 0.5
            aw.set_xlim(float(cx - half), float(cx + half))
            aw.set_ylim(float(cy - half), float(cy + half))
        aw.set_xlabel("x [m]")
        aw.set_ylabel("y [m]")
        aw.set_title("virtual world", fontsize=9)
        (self._path,) = aw.plot([], [], color="tab:purple", lw=1.2)
        (self._virtual,) = aw.plot([], [], "o", color="tab:purple", ms=7)
        self._heading_arrow: FancyArrow | None = None
        self._stamp = fig.suptitle("", fontsize=10, family="monospace")

    @staticmethod
    def _arrow(ax: Axes, old: FancyArrow | None, x: float, y: float, dx: float, dy: float,
               color: str, width: float) -> FancyArrow | None:
        if old is not None:
            old.remove()
        if not all(math.isfinite(v) for v in (x, y, dx, dy)) or math.hypot(dx, dy) < 1e-9:
            return None
        return ax.add_patch(FancyArrow(x, y, dx, dy, width=width, head_width=3 * width,
                                       length_includes_head=True, color=color))

    def draw(self, t_s: float) -> None:
        """Show the run at time ``t_s`` (from the track's first sample)."""
        tr = self.track
        t_abs = tr.t_s[0] + t_s
        i = tr.index_at(t_abs)
        r = tr.platform_radius_m
        th, v = tr.theta_rad[i], tr.v_m_s[i]
        c, s = math.cos(th), math.sin(th)
        self._belt.set_data([-r * c, r * c], [-r * s, r * s])
        # the belt surface moves along -X_T at v (eq. (1)): drawn 1 m per m/s from the centre
        self._belt_arrow = self._arrow(self.ax_top, self._belt_arrow, 0.0, 0.0, -v * c, -v * s,
                                       "tab:orange", 0.04 * r / 2.5)
        j0 = tr.index_at(t_abs - self.trail_s)
        self._trail.set_data(tr.x_m[j0:i + 1], tr.y_m[j0:i + 1])
        x, y, tw = tr.x_m[i], tr.y_m[i], tr.theta_w_rad[i]
        self._walker.set_data([x], [y])
        self._walker_arrow = self._arrow(self.ax_top, self._walker_arrow, x, y,
                                         0.4 * math.cos(tw), 0.4 * math.sin(tw), "darkgreen",
                                         0.03 * r / 2.5)
        self._text.set_text(f"v     = {v:+6.3f} m/s\nomega = {tr.omega_rad_s[i]:+6.3f} rad/s")
        self._path.set_data(tr.virtual_x_m[:i + 1], tr.virtual_y_m[:i + 1])
        vx, vy, vh = tr.virtual_x_m[i], tr.virtual_y_m[i], tr.virtual_heading_rad[i]
        self._virtual.set_data([vx], [vy])
        self._heading_arrow = self._arrow(self.ax_world, self._heading_arrow, vx, vy,
                                          0.5 * math.cos(vh), 0.5 * math.sin(vh), "indigo",
                                          0.04)
        speed = "real time" if self.speed == 1 else f"x{self.speed:g}"
        self._stamp.set_text(f"t = {t_s:7.2f} s   ({speed})")
