"""The ``animate`` subcommand: a run's top view and virtual world, as a GIF or MP4 file.

The drawing is :class:`cybercarpet.topview.TopView`; the frames are written with matplotlib's
animation writers: GIF with Pillow, MP4 (H.264) with the ffmpeg binary that the
``imageio-ffmpeg`` wheel bundles (no system ffmpeg needed).  Frame ``k`` shows the run at
``t = k * speed / fps``: a run of ``D`` seconds gives ``floor(D * fps / speed) + 1`` frames,
played at ``fps`` frames per second, so it lasts ``D / speed`` seconds.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from cybercarpet.interfaces.common import (
    EXIT_OK,
    UI,
    RunError,
    UsageError,
    _Formatter,
    _one_line,
)

__all__ = ["ANIMATION_FORMATS", "add_animate", "cmd_animate", "frame_count", "write_animation"]

#: Output suffix -> what writes it.
ANIMATION_FORMATS = {".gif": "Pillow", ".mp4": "ffmpeg (H.264)"}

_DESCRIPTION = """\
Animate a run: the top view of the platform (the disc; the safe radius, a live run's or, for
a simulation, the metrics'; the belt axis X_T at the turntable angle theta with the belt
surface's velocity; the walker with its heading and a trail of the last seconds) beside the
virtual world (the walker's path so far and heading), with a time stamp and v, omega.

SOURCE is a simulation output folder ('cybercarpet simulate ... --out DIR' writes
DIR/timeseries.csv) or a live log ('cybercarpet run' writes an MCAP file; a truncated one is
drawn up to its last complete chunk).

Frame k shows the run at t = k * SPEED / FPS, so a run of D seconds gives
floor(D * FPS / SPEED) + 1 frames and plays in D / SPEED seconds (SPEED 1: real time)."""

_EPILOG = """\
Exit status: 0 written; 2 bad input (SOURCE missing, not a run folder nor a live log, no
samples in it; an --out suffix other than .gif or .mp4; --speed or --fps not > 0; an --out
folder that does not exist), with nothing written; 1 the file could not be written (then no
half-written file is left)."""


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def add_animate(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``animate``."""
    p = subparsers.add_parser(
        "animate", parents=[common],
        help="an animation (GIF or MP4) of a run's top view and virtual world",
        description=_DESCRIPTION, epilog=_EPILOG, formatter_class=_Formatter)
    p.add_argument("source", type=Path, metavar="RUN_DIR|LOG.mcap",
                   help="a 'simulate --out' folder or a live log")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.mp4|FILE.gif",
                   help="the animation to write (its suffix chooses the format)")
    p.add_argument("--speed", type=_positive, default=1.0, metavar="X",
                   help="run seconds per second of animation (default 1: real time)")
    p.add_argument("--fps", type=_positive, default=10.0, metavar="N",
                   help="frames per second of the animation (default 10)")
    p.add_argument("--trail", type=_positive, default=5.0, metavar="S",
                   help="length of the walker's trail on the platform, s (default 5)")
    p.add_argument("--radius", type=_positive, default=None, metavar="M",
                   help="platform radius of a simulation folder, m (default 2.5, the "
                        "simulator's; a live log has its own)")
    p.set_defaults(func=cmd_animate)


def frame_count(duration_s: float, speed: float, fps: float) -> int:
    """Frames of an animation of a ``duration_s`` run (module docstring)."""
    return math.floor(duration_s * fps / speed + 1e-9) + 1


def write_animation(track: Any, out: Path, *, speed: float = 1.0, fps: float = 10.0,
                    trail_s: float = 5.0) -> int:
    """Write the animation of ``track`` (:class:`cybercarpet.topview.Track`) to ``out``
    atomically (a temporary file beside it, renamed when complete); the frames written."""
    import matplotlib
    from matplotlib.animation import FFMpegWriter, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from cybercarpet.topview import TopView

    suffix = out.suffix.lower()
    if suffix == ".mp4":
        import imageio_ffmpeg

        matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer: Any = FFMpegWriter(fps=fps, codec="libx264",
                                   extra_args=["-pix_fmt", "yuv420p"])
    else:
        writer = PillowWriter(fps=fps)
    fig = Figure(figsize=(10, 5), dpi=80)
    FigureCanvasAgg(fig)
    view = TopView(fig, track, trail_s=trail_s, speed=speed)
    n = frame_count(track.duration_s, speed, fps)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with writer.saving(fig, str(tmp), dpi=80):
            for k in range(n):
                view.draw(k * speed / fps)
                writer.grab_frame()
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return n


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def cmd_animate(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``animate``."""
    from cybercarpet.topview import (
        DEFAULT_RADIUS_M,
        TrackError,
        track_from_log,
        track_from_run_dir,
    )

    out: Path = args.out
    if out.suffix.lower() not in ANIMATION_FORMATS:
        raise UsageError(f"--out: '{out}': unknown format {out.suffix or '(no suffix)'!r}; "
                         f"give a file ending in {' or '.join(ANIMATION_FORMATS)}")
    if not out.parent.is_dir():
        raise UsageError(f"--out: '{out}': the folder '{out.parent}' does not exist")
    if out.is_dir():
        raise UsageError(f"--out: '{out}' is a folder")
    src: Path = args.source
    try:
        if src.is_dir():
            track = track_from_run_dir(src, args.radius or DEFAULT_RADIUS_M)
        elif src.exists():
            track = track_from_log(src)
        else:
            raise TrackError(f"{src}: no such file or folder")
    except TrackError as e:
        raise UsageError(f"{_one_line(e)}") from None
    try:
        with ui.status(f"writing {out}"):
            n = write_animation(track, out, speed=args.speed, fps=args.fps,
                                trail_s=args.trail)
    except (OSError, RuntimeError) as e:
        raise RunError(f"--out: cannot write '{out}': {_one_line(e)}") from None
    ui.print(f"wrote {out}: {n} frames at {args.fps:g} fps ({track.duration_s:.2f} s of run "
             f"at x{args.speed:g}, {ANIMATION_FORMATS[out.suffix.lower()]})")
    return EXIT_OK
