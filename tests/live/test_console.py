"""The operator console against a real ``cybercarpet run --console 0`` on the simulated
platform, driven by a real headless Chromium (tests/browser.py).

One process serves the whole module (the tests run in file order: page, motion, refusal,
e-stop); it runs at 250 Hz on loopback ports the kernel chooses, and is stopped at the end.
"""

from __future__ import annotations

import math
import re
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from cybercarpet.console.state import ConsolePublisher
from cybercarpet.live.log import read_log

from .browser import FIGURES, chromium, open_page
from .process import TEST_KEY, LiveProcess, live_process, run_process, write_config


def test_the_publisher_never_blocks_or_raises_when_no_console_listens() -> None:
    # a port nobody holds: sends are refused (ICMP) or dropped, never raised into the cycle
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    pub = ConsolePublisher(port, interval_s=0.04)
    t0 = time.perf_counter()
    due = 0
    for k in range(2000):  # 8 s of cycles at 250 Hz
        now = k * 0.004
        if pub.due(now):
            due += 1
            pub.send({"t": now, "x": float("nan"), "limits": {"radius": 2.5}})
    took = time.perf_counter() - t0
    pub.close()
    assert due == 200  # one frame per 40 ms of loop time: 25 Hz
    assert pub.stats["sent"] + pub.stats["dropped"] == 200 and pub.stats["encode_error"] == 0
    assert took < 1.0  # 2000 cycles' worth, non-blocking


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One Chromium for the module, started before the loop: its start-up (a second of both
    cores) then never competes with the loop's cycles."""
    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def console_run(browser: Any, tmp_path_factory: pytest.TempPathFactory
                ) -> Iterator[tuple[LiveProcess, str]]:
    tmp = tmp_path_factory.mktemp("console")
    # a stall of the shared test machine longer than tracker_stale_s holds the platform
    # stopped until the operator re-arms (live/loop.py, _check_gap): what these tests check
    # does not depend on that bound, so it is wider here than the default 0.1 s
    cfg = write_config(tmp, replace={"tracker_stale_s = 0.1": "tracker_stale_s = 0.4"})
    with live_process(cfg, tmp, "--console", "0", "--rate", "250") as proc:
        line = proc.wait_for_line(r"cybercarpet run: console http://")
        url = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        assert url is not None, line
        # the harness gives the key in the environment: the link tells to add it
        assert "/?token=" not in line and "add ?token=" in line
        proc.wait_mode("RUNNING")
        yield proc, url[1]


_REFUSED_UNTIL_NS: list[int] = []


def _wait_mode(page: Any, mode: str) -> None:
    page.wait_for_function(f"window.cc.frame && window.cc.frame.mode === '{mode}'",
                           timeout=10_000)


def _click(page: Any, word: str) -> str:
    """Click a control and return the reply the page shows."""
    page.evaluate("window.cc.lastReply = null")
    page.click(f"#{word}")
    page.wait_for_function(f"window.cc.lastReply && window.cc.lastReply.cmd === '{word}'",
                           timeout=5_000)
    return page.text_content("#message")


@contextmanager
def _page(browser: Any, url: str) -> Iterator[Any]:
    page = open_page(browser, url)
    try:
        yield page
    finally:
        page.close()


def _signed_ok(reply: str, word: str) -> bool:
    """True if the loop accepted the signed command; False if the loop refused it because a
    drive is faulted (so it did authenticate it: a bad code is refused as such)."""
    if reply == f"ok {word}":
        return True
    assert reply.startswith(f"refused {word}: drive not ok"), reply
    return False


def _marker(page: Any) -> tuple[float, float, float, float]:
    """The walker marker as the top view drew it: x, y (m), heading (rad), scale (px/m)."""
    d = page.eval_on_selector("#top", "e => [e.dataset.walkerX, e.dataset.walkerY, "
                                      "e.dataset.walkerHeading, e.dataset.scalePxM]")
    x, y, h, scale = (float(v) for v in d)
    return x, y, h, scale


def test_the_page_loads_and_shows_the_running_loop(console_run: tuple[LiveProcess, str],
                                                   browser: Any) -> None:
    proc, url = console_run
    with _page(browser, url) as page:
        page.wait_for_function("window.cc && window.cc.frame", timeout=10_000)
        # RUNNING, unless a stall of the shared machine stopped it (see console_run)
        mode = page.evaluate("window.cc.frame.mode")
        assert mode in ("RUNNING", "STOPPING", "STOPPED")
        assert page.text_content("#mode") == mode
        assert "limits: belt |v|" in page.text_content("#limits")
        assert "no operator key" in page.text_content("#keystate")
        # frames come at >= 20 Hz: count what the page received over one second
        n0 = page.evaluate("window.cc.frames.length")
        time.sleep(1.0)
        n1 = page.evaluate("window.cc.frames.length")
        assert n1 - n0 >= 20, (n0, n1)
        assert page.errors == []


def test_the_walker_marker_moves_between_two_screenshots(
        console_run: tuple[LiveProcess, str], browser: Any) -> None:
    proc, url = console_run
    with _page(browser, f"{url}?token={TEST_KEY}") as page:
        page.wait_for_function("window.cc && window.cc.frame && window.cc.frame.x !== null",
                               timeout=10_000)
        assert "token" not in page.url  # taken out of the address bar at once
        page.wait_for_function("window.cc.frames.length > 60", timeout=10_000)
        first = page.locator("#top").screenshot()
        x1, y1, h1, scale = _marker(page)
        time.sleep(1.0)
        second = page.locator("#top").screenshot()
        x2, y2, h2, _ = _marker(page)
        assert first != second
        # the marker moved by at least 2 px, or its heading arrow turned by at least 3 deg
        # (the square walk turns on the spot at its corners; the controller keeps the walker
        # near the centre, so on the platform it moves slower than it walks)
        moved_px = math.hypot(x2 - x1, y2 - y1) * scale
        turned = abs(math.remainder(h2 - h1, math.tau))
        assert moved_px >= 2.0 or turned >= math.radians(3), (moved_px, turned)
        assert "operator key given" in page.text_content("#keystate")
        FIGURES.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(FIGURES / "console.png"), full_page=True)
        assert page.errors == []


def test_arm_without_the_key_is_refused_with_a_visible_message(
        console_run: tuple[LiveProcess, str], browser: Any) -> None:
    proc, url = console_run
    with _page(browser, url) as page:  # no token
        page.wait_for_function("window.cc && window.cc.frame", timeout=10_000)
        for word in ("arm", "start"):
            page.click(f"#{word}")
            page.wait_for_function(f"window.cc.lastReply && window.cc.lastReply.cmd === "
                                   f"'{word}'", timeout=5_000)
            text = page.text_content("#message")
            assert text.startswith(f"refused {word}: the console needs the operator key"), text
            assert "refused" in page.get_attribute("#message", "class")
            page.evaluate("window.cc.lastReply = null")
    # nothing reached the loop: the e-stop test checks its log for operator arm/start events
    # before this instant (wall clock, as the log's times)
    _REFUSED_UNTIL_NS.append(time.time_ns())


def test_estop_click_stops_the_loop_within_100_ms_as_its_log_shows(
        console_run: tuple[LiveProcess, str], browser: Any) -> None:
    proc, url = console_run
    with _page(browser, f"{url}?token={TEST_KEY}") as page:
        page.wait_for_function("window.cc && window.cc.frame", timeout=10_000)
        if page.evaluate("window.cc.frame.mode") != "RUNNING":
            # a stall of the shared machine (> tracker_stale_s without a cycle) stops the
            # loop until the operator re-arms: do so from the page, with the key (a longer
            # stall faults the simulated drives' set-point watchdog, and then no arm helps:
            # the e-stop is measured from STOPPED then)
            if _signed_ok(_click(page, "arm"), "arm"):
                assert _click(page, "start") == "ok start"
                _wait_mode(page, "RUNNING")
        assert _click(page, "estop") == "ok estop"
        # the page stamps the click with Date.now() in its click handler: the wall clock of
        # this machine, the clock the log's times are on too (LogWriter: log_time = the wall
        # time at open + the loop's monotonic time since then, ns)
        click_ms = page.evaluate("window.cc.estopClickMs")
        _wait_mode(page, "ESTOP")
        # with the key, the loop accepts the signed arm after the e-stop (the signed path,
        # end to end)
        _signed_ok(_click(page, "arm"), "arm")
        assert page.errors == []
    done = proc.stop()
    assert done.returncode == 0, done.stderr
    log = read_log(proc.log_path)
    click_ns = click_ms * 1_000_000
    first = next(m for m in log.channels["/safety"]
                 if m["mode"] == "ESTOP" and m["log_time_ns"] > click_ns - 10_000_000)
    assert first["quick_stop"] is True
    delay_ms = (first["log_time_ns"] - click_ns) / 1e6
    # the cycle that put the drives in quick stop started at most 100 ms after the click; it
    # may start up to one period (4 ms) before the datagram arrived, hence the low bound
    assert -5.0 < delay_ms < 100.0, delay_ms
    print(f"e-stop: click -> first ESTOP cycle in the log {delay_ms:.1f} ms")
    ops = [(m["log_time_ns"], m["message"]) for m in log.channels["/events"]
           if m["kind"] == "operator" and m["message"].startswith("operator socket:")]
    assert any(text == "operator socket: estop" for _, text in ops)
    # the refused arm and start of the test before never reached the loop
    assert _REFUSED_UNTIL_NS, "run the module in order"
    assert [text for ns, text in ops if ns < _REFUSED_UNTIL_NS[0]] == [], ops


def test_the_console_process_ends_with_the_loop(console_run: tuple[LiveProcess, str]) -> None:
    proc, url = console_run
    proc.stop()  # (already stopped by the e-stop test when run in order)
    host, port = re.match(r"http://([\d.]+):(\d+)/", url).groups()  # type: ignore[union-attr]
    deadline = time.monotonic() + 5.0
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=0.5).close()
        except OSError:
            break  # nobody listens any more
        assert time.monotonic() < deadline, "the console still serves after the loop ended"
        time.sleep(0.1)
    assert Path(proc.log_path).is_file()


def test_a_wider_console_bind_needs_the_allowed_clients(tmp_path: Path) -> None:
    # the tracker's rule: a non-loopback address without a list of clients is refused at
    # start, before anything opens (exit status 2, one line naming the options)
    done = run_process(None, tmp_path, "--console", "0", "--console-bind", "0.0.0.0",
                       "--duration", "0.1")
    assert done.returncode == 2
    assert ("--console-bind '0.0.0.0' is not loopback: give the addresses allowed to connect "
            "with --console-allow") in done.stderr, done.stderr
    assert done.log_path is not None and not done.log_path.exists()
