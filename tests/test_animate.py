"""``cybercarpet animate``: files that play, with as many frames as their duration says.

The frames are counted by decoding the written file (Pillow for GIF, the ffmpeg binary of
imageio-ffmpeg for MP4), not by asking the writer.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import imageio_ffmpeg
import pytest
from PIL import Image

from cybercarpet.interfaces.cli import main

RUN_S = 2.0  # the simulated run's duration


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 'simulate --out' folder of a 2 s walk (at 100 Hz: short and quick)."""
    out = tmp_path_factory.mktemp("sim") / "run"
    subprocess.run([sys.executable, "-m", "cybercarpet", "simulate", "square", "--duration",
                    str(RUN_S), "--rate", "100", "--out", str(out), "-q"], check=True,
                   capture_output=True)
    return out


def gif_frames(path: Path) -> tuple[int, float]:
    """(frames, playing time in s) of a GIF, decoded."""
    with Image.open(path) as im:
        total_ms = 0
        for k in range(im.n_frames):
            im.seek(k)
            total_ms += im.info["duration"]
        return im.n_frames, total_ms / 1000


def test_gif_at_real_time_has_one_frame_per_period(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.gif"
    assert main(["animate", str(run_dir), "--out", str(out), "--fps", "5", "-q"]) == 0
    frames, secs = gif_frames(out)
    # t = k / 5 s for k = 0 .. 10: the run's 2 s at 5 frames per second, both ends drawn
    assert frames == int(RUN_S * 5) + 1
    assert secs == pytest.approx(frames / 5)


def test_mp4_at_another_speed_plays_in_duration_over_speed(run_dir: Path,
                                                           tmp_path: Path) -> None:
    out = tmp_path / "run.mp4"
    assert main(["animate", str(run_dir), "--out", str(out), "--fps", "8", "--speed", "2",
                 "-q"]) == 0
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    # frame k at t = 2 k / 8 s: floor(2 s * 8 / 2) + 1 frames, playing ~1 s
    assert frames == int(RUN_S * 8 / 2) + 1
    assert secs == pytest.approx(frames / 8, abs=0.13)
    assert [p.name for p in tmp_path.iterdir()] == ["run.mp4"]  # no temporary left


@pytest.mark.parametrize(("case", "named"), [
    ("missing", "nowhere.mcap"),
    ("garbage", "garbage.mcap"),
    ("suffix", "run.avi"),
    ("speed", "--speed"),
    ("fps", "--fps"),
    ("empty_dir", "timeseries.csv"),
])
def test_bad_input_exits_2_naming_it_and_writes_nothing(
        case: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        run_dir: Path) -> None:
    (tmp_path / "garbage.mcap").write_bytes(b"this is not an MCAP file at all\n" * 10)
    (tmp_path / "empty").mkdir()
    src, out, extra = str(run_dir), tmp_path / "out.gif", []
    if case == "missing":
        src = str(tmp_path / "nowhere.mcap")
    elif case == "garbage":
        src = str(tmp_path / "garbage.mcap")
    elif case == "suffix":
        out = tmp_path / "run.avi"
    elif case == "speed":
        extra = ["--speed", "0"]
    elif case == "fps":
        extra = ["--fps", "-3"]
    else:
        src = str(tmp_path / "empty")
    before = set(tmp_path.iterdir())
    assert main(["animate", src, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert named in err and "animate" in err
    assert set(tmp_path.iterdir()) == before  # no output, no temporary file

