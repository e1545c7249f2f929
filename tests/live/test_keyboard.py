"""The keyboard-steered walker of ``cybercarpet run --keyboard``."""

from __future__ import annotations

import math
import os
import time

import pytest

from cybercarpet.interfaces.cli import main
from cybercarpet.live.keyboard import KeyboardWalker
from cybercarpet.live.sim import DEFAULT_SIM_START, SimWorld
from cybercarpet.scenarios import get_scenario


def make() -> tuple[KeyboardWalker, SimWorld, list[str]]:
    world = SimWorld(get_scenario("still"), DEFAULT_SIM_START)
    quits: list[str] = []
    return KeyboardWalker(world, on_quit=lambda: quits.append("q")), world, quits


def test_keys_set_speed_and_turn_within_bounds():
    kb, _world, quits = make()
    for _ in range(3):
        kb.press("\x1b[A")  # up
    kb.press("w")
    assert kb.speed_m_s == pytest.approx(0.8)
    for _ in range(20):
        kb.press("s")
    assert kb.speed_m_s == 0.0  # never backwards
    for _ in range(20):
        kb.press("\x1b[D")  # left
    assert kb.turn_rad_s == pytest.approx(1.5)  # bounded
    kb.press("d")
    assert kb.turn_rad_s == pytest.approx(1.25)
    kb.press(" ")
    assert (kb.speed_m_s, kb.turn_rad_s) == (0.0, 0.0)
    assert kb.press("x") is None and kb.press("q") == "quit" and quits == ["q"]


def test_the_walker_walks_where_the_keys_say():
    """Platform still: after five 'faster' presses the walker walks 1 m/s straight ahead
    (theta_w = pi/2, i.e. +y) and, turning, its heading changes at the chosen rate."""
    kb, world, _ = make()
    for _ in range(5):
        kb.press("w")
    world.advance(0.0, 0.0, 0.0, 0.0, 0.0)  # time origin
    world.advance(2.0, 0.0, 0.0, 0.0, 0.0)
    x, y, h = world.plant.walker_pose()
    assert (x, y - DEFAULT_SIM_START.y_m, h) == pytest.approx((0.0, 2.0, math.pi / 2), abs=1e-9)
    kb.press(" ")
    kb.press("a")
    world.advance(3.0, 0.0, 0.0, 0.0, 0.0)
    assert world.plant.walker_pose()[2] == pytest.approx(math.pi / 2 + 0.25, abs=1e-9)


def test_keys_are_read_from_a_stream():
    kb, _world, _ = make()
    r, w = os.pipe()
    with os.fdopen(r) as stream:
        kb.start(stream)
        os.write(w, b"ww\x1b[A\x1b[D")
        deadline = time.monotonic() + 5.0
        while (kb.speed_m_s, kb.turn_rad_s) != (pytest.approx(0.6), 0.25) \
                and time.monotonic() < deadline:  # fmt: skip
            time.sleep(0.01)
        kb.close()
    os.close(w)
    assert kb.speed_m_s == pytest.approx(0.6) and kb.turn_rad_s == pytest.approx(0.25)


def test_run_keyboard_needs_a_terminal(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr("sys.stdin", open(os.devnull))  # noqa: SIM115
    try:
        code = main(["run", "--keyboard", "--duration", "1", "--log", str(tmp_path / "k.mcap"),
                     "--operator-port", "0", "-q"])  # fmt: skip
    finally:
        import sys

        sys.stdin.close()
    assert code == 2
    assert "--keyboard needs a terminal" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing created
