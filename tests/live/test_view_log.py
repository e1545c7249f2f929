"""``cybercarpet view LOG.mcap``: the frames the console replays from a live run's log are
that log's cycles (the browser side is tests/test_view.py, on a simulation's output)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cybercarpet.console.replay import FRAME_INTERVAL_S, ReplaySourceError, load_frames
from cybercarpet.interfaces.cli import main
from cybercarpet.live.log import read_log

from .test_replay import live_run


def test_frames_of_a_live_log_are_its_cycles_every_frame_interval(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    live_run(path, seconds=3.0)
    frames, title = load_frames(path)
    assert title == "log run.mcap"
    log = read_log(path)
    safety = log.channels["/safety"]
    walker = {m["log_time_ns"]: m for m in log.channels["/walker"]}
    t0 = safety[0]["t_s"]
    cycles = {round(m["t_s"] - t0, 9): m for m in safety}
    # one frame per FRAME_INTERVAL_S of the loop's time, over the whole run
    ts = [f["t"] for f in frames]
    assert ts[0] == 0.0 and all(b - a >= FRAME_INTERVAL_S - 1e-9
                                for a, b in zip(ts, ts[1:], strict=False))
    assert ts[-1] > 3.0 - 2 * FRAME_INTERVAL_S
    moved = 0
    for f in frames:
        s = cycles[round(f["t"], 9)]
        assert f["mode"] == s["mode"]
        w = walker.get(s["log_time_ns"])
        if w is None or w.get("x_m") is None:
            continue
        assert (f["x"], f["y"]) == (w["x_m"], w["y_m"])
        assert f["R"] == pytest.approx(math.hypot(w["x_m"], w["y_m"]), rel=1e-12)
        assert (f["vx"], f["vy"]) == (w["virtual_x_m"], w["virtual_y_m"])
        moved += f is not frames[0] and (f["vx"], f["vy"]) != (frames[0]["vx"], frames[0]["vy"])
    assert moved > 10  # the square's walker walks: the frames follow it


def test_view_of_a_bad_path_exits_2_naming_it(tmp_path: Path, capsys) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all")
    for arg, needle in ((tmp_path / "none", "no such file or folder"),
                        (junk, "neither a run folder"), (tmp_path, "no timeseries.csv")):
        assert main(["view", str(arg), "--port", "0"]) == 2
        err = capsys.readouterr().err
        assert needle in err and str(arg) in err, err
    with pytest.raises(ReplaySourceError):
        load_frames(junk)
