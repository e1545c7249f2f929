"""``cybercarpet view``: the console page replaying a simulation's output, in a real headless
Chromium (tests/live/browser.py) against the real ``view`` process on a kernel-chosen port."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
import threading
from pathlib import Path

from live.browser import FIGURES, chromium, open_page, skip_without_browser
from live.process import environment

from cybercarpet.interfaces.cli import main


def _csv_row_at(path: Path, t_s: float) -> dict[str, float]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return min(rows, key=lambda r: abs(r["t"] - t_s))


def test_the_replay_scrubber_moves_the_view_to_the_chosen_time(tmp_path: Path) -> None:
    skip_without_browser()
    out = tmp_path / "run"
    assert main(["simulate", "square", "--duration", "6", "--out", str(out), "-q"]) == 0
    proc = subprocess.Popen([sys.executable, "-m", "cybercarpet", "view", str(out), "--port", "0"],
                            env=environment(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reader = threading.Thread()
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # the first line: the address
        m = re.search(r"console (http://127\.0\.0\.1:\d+/) \((\d+) frames", line)
        assert m, line
        reader = threading.Thread(target=proc.stderr.read, daemon=True)
        reader.start()
        with chromium() as browser:
            page = open_page(browser, m[1])
            page.wait_for_function("window.cc && window.cc.frames.length > 0", timeout=10_000)
            assert page.text_content("#duration") == "6.00"
            for t in (4.0, 1.5):  # forwards, then back: the view follows the scrubber
                page.eval_on_selector(
                    "#scrub", f"e => {{ e.value = {t}; e.dispatchEvent(new Event('input')); }}")
                assert page.text_content("#scrubtime") == f"{t:.2f}"
                # the view shows the last frame at or before the chosen time (frames every
                # 20 ms of the run: console/replay.py)
                shown = float(page.get_attribute("#top", "data-t"))
                assert t - 0.02 < shown <= t + 1e-9, (t, shown)
                row = _csv_row_at(out / "timeseries.csv", shown)
                x = float(page.get_attribute("#top", "data-walker-x"))
                y = float(page.get_attribute("#top", "data-walker-y"))
                assert math.isclose(x, row["x"], abs_tol=1e-4)
                assert math.isclose(y, row["y"], abs_tol=1e-4)
                vx = float(page.get_attribute("#world", "data-walker-x"))
                assert math.isclose(vx, row["virtual_x"], abs_tol=1e-4)
                if t == 4.0:
                    FIGURES.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(FIGURES / "console-replay.png"), full_page=True)
            # play at 4x: the time advances by itself
            page.select_option("#speed", "4")
            page.click("#play")
            page.wait_for_function("window.cc.t > 2.5", timeout=5_000)
            assert page.errors == []
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        if reader.ident is not None:
            reader.join(10)
        if proc.stderr is not None:
            proc.stderr.close()
