"""Laws written in Python (standalone laws: no kernel, their own controller) run everywhere a
compiled law runs: ``simulate``, the benchmark across worker processes, the tuner, the command
line; and the leaderboard's ``optimum`` row with its cost ratio (issue 8).

The law here is a test-only bounded PD on the walker's position at acceleration level,
registered for the tests' duration (it is not shipped).  Walks are cut to a few seconds at
50 Hz: the claims are about plumbing (the same numbers whichever process computes them, the
errors, the ratio arithmetic), which short runs check as well as long ones, and a Python loop
at 250 Hz over a minute-long walk would cost seconds per run.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pytest

from cybercarpet.analysis import bench as B
from cybercarpet.control import registry
from cybercarpet.control.interface import Command, Measurement
from cybercarpet.control.specs import FeedbackSpec
from cybercarpet.interfaces import cli
from cybercarpet.plant.profiles import PROTOTYPE

RATE_HZ = 50.0  # a Python loop: few samples (module doc)


class _PDState(NamedTuple):
    pass


@dataclass(frozen=True)
class BoundedPDController:
    """Acceleration-level PD: belt speed toward ``kp R cos(alpha)``, turntable rate toward
    ``kp R sin(alpha) sgn(cos(alpha))`` (the smooth law's direction), each reached with gain
    ``kd`` and clipped to the platform's ``|a|, |eta|`` bounds (2 m/s^2, 4 rad/s^2 when the
    platform has none)."""

    kp: float
    kd: float
    rate_hz: float
    a_max: float
    eta_max: float
    level: ClassVar[str] = "acceleration"

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def describe(self) -> str:
        return f"test bounded PD kp={self.kp:g} kd={self.kd:g}, {self.rate_hz:g} Hz"

    def initial_state(self) -> _PDState:
        return _PDState()

    def step(self, state: _PDState, m: Measurement) -> tuple[Command, _PDState]:
        c, s = math.cos(m.theta_rad), math.sin(m.theta_rad)
        along = m.x_m * c + m.y_m * s
        across = -m.x_m * s + m.y_m * c
        v_d = self.kp * along
        w_d = self.kp * across * (1.0 if along >= 0 else -1.0)
        a = min(self.a_max, max(-self.a_max, self.kd * (v_d - m.v_m_s)))
        eta = min(self.eta_max, max(-self.eta_max, self.kd * (w_d - m.omega_rad_s)))
        return Command(a, eta, 0.0, 0.0, 0.0, 0.0, v_d, w_d, 0.0, 0.0, 1.0), state


@dataclass(frozen=True)
class BoundedPDLaw(FeedbackSpec):
    """The registry entry of the test law (a standalone law: no kernel_id, not composable)."""

    kp: float = 1.0
    kd: float = 5.0
    name = "test-pd"
    help = "bounded PD on the walker position (test only)"
    equation = "test only"
    composable = False
    level = "acceleration"
    tunable = ("kp",)

    def __post_init__(self) -> None:
        for n in ("kp", "kd"):
            v = getattr(self, n)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"BoundedPDLaw.{n} must be a finite number > 0, got {v!r}")

    def build(self, *, rate_hz=1000.0, platform=None, deadzone=None, feedforward=None,
              acceleration=None):  # fmt: skip
        d = platform.drives if platform is not None else None
        a_max = d.a_max_m_s2 if d is not None and math.isfinite(d.a_max_m_s2) else 2.0
        eta_max = d.eta_max_rad_s2 if d is not None and math.isfinite(d.eta_max_rad_s2) else 4.0
        return BoundedPDController(self.kp, self.kd, rate_hz, a_max, eta_max)


@pytest.fixture
def pd_law():
    registry.register(BoundedPDLaw)
    yield BoundedPDLaw
    registry.unregister(BoundedPDLaw.name)


@pytest.fixture(scope="module")
def suite():
    """Two short walks: 4 s of a human-gait scenario at two seeds."""
    return B.build_suite("explore", seeds=2, duration_s=4.0)


def test_a_python_law_runs_in_simulate_within_its_bounds(pd_law):
    """simulate() steps the Python controller from its loop: acceleration level, every
    commanded |a| <= 2 m/s^2 and |eta| <= 4 rad/s^2 (the prototype's bounds, which build()
    was given), so the delivered ones too."""
    from cybercarpet.control.controllers import controller_from_names
    from cybercarpet.simulation import simulate

    ctl = controller_from_names("test-pd", rate_hz=RATE_HZ, platform=PROTOTYPE,
                                params={"kp": 2.0})  # fmt: skip
    assert (ctl.kp, ctl.a_max, ctl.eta_max) == (2.0, 2.0, 4.0)
    walker = B.build_suite("explore", seeds=1, duration_s=3.0).walks[0].walker
    res = simulate(walker, ctl, platform=PROTOTYPE, start=B.START)
    assert res.level == "acceleration" and res.controller.startswith("test bounded PD kp=2")
    assert len(res["t"]) == 151  # 3 s at 50 Hz, and the sample at 0
    assert np.max(np.abs(res["a"])) <= 2.0 * (1 + 1e-9)
    assert np.max(np.abs(res["eta"])) <= 4.0 * (1 + 1e-9)


def test_the_bench_runs_a_python_law_across_processes_as_in_one(pd_law, suite):
    """Two worker processes give the serial run's figures exactly (each worker builds the
    controller from the entry and runs simulate() with the walk's sensing seed), and a
    compiled entry beside it is untouched (its runs are the batch's)."""
    entries = B.default_entries(["smooth", "test-pd"])
    assert [(e.law, e.level, e.gains) for e in entries] == [
        ("smooth", "velocity", (("k", 1.0),)), ("test-pd", "acceleration", (("kp", 1.0),))]
    serial = B.run_entries(entries, suite, PROTOTYPE, RATE_HZ, workers=1)
    parallel = B.run_entries(entries, suite, PROTOTYPE, RATE_HZ, workers=2)
    assert serial == parallel
    assert [(r.entry, r.walk) for r in serial] == [
        (e, w.name) for e in ("smooth", "test-pd") for w in suite.walks]
    pd = [r for r in serial if r.entry == "test-pd"]
    assert all(r.metrics["duration_s"] == pytest.approx(4.0) for r in pd)
    assert all(r.metrics["peak_a"] <= 2.0 * (1 + 1e-9) for r in pd)
    # and the serial run is simulate() itself, measured by the batch's figures function
    from cybercarpet.simulation import simulate

    w = suite.walks[1]
    res = simulate(w.walker, entries[1].controller(RATE_HZ, PROTOTYPE), platform=PROTOTYPE,
                   seed=w.sensing_seed, start=B.START, boundary_m=B.BOUNDARY_M)  # fmt: skip
    assert pd[1].metrics["max_radius"] == float(np.max(np.hypot(res["x"], res["y"])))


def test_an_error_in_a_worker_names_the_walk(pd_law, suite):
    bad = B.Entry("test-pd", "acceleration", (("kp", -1.0),))
    with pytest.raises(B.BenchRunError, match=r"test-pd on walk explore#0: ValueError: .*kp"):
        B.run_entries([bad], suite, PROTOTYPE, RATE_HZ, workers=2)


def test_tune_scales_a_python_law_gain(pd_law, suite):
    """The tuner's chosen objective is what the bench measures for the tuned entry, and never
    worse than the defaults' (the first factor is the current point)."""
    entry = B.default_entries(["test-pd"])[0]
    res = B.tune(entry, suite, PROTOTYPE, RATE_HZ, factors=(1.0, 0.5, 2.0), workers=2)
    assert res.entry.tuned and dict(res.entry.gains)["kp"] in (0.5, 1.0, 2.0) or \
        len(res.tried) > 3  # the grid's edge may extend by 2^(1/2) steps
    assert res.objective <= res.default_objective
    runs = B.run_entries([res.entry], suite, PROTOTYPE, RATE_HZ, workers=1)
    assert B._objective([(r.status, r.metrics) for r in runs]) == res.objective


@dataclass(frozen=True)
class FakeOptimum:
    cost: float
    solver_status: str
    solve_time_s: float
    data: Any


def fake_solve_walk(walker, platform, *, rate_hz, start, warm_starts=()):
    """A stand-in for the optimum: it returns its best warm start (the best controller's run
    on the walk) unchanged, so its cost on each walk is the least controller cost there."""
    assert platform is PROTOTYPE or platform.name == "prototype"
    assert rate_hz == RATE_HZ and len(warm_starts) == 2
    return FakeOptimum(-1.0, "fake", 0.0, warm_starts[0][1])  # (name, data) pairs


def test_the_optimum_row_and_the_cost_ratio_column(pd_law, suite):
    """With the fake optimum (the best run on each walk), every run's ``cost_ratio`` is its
    cost over the least cost on its walk: 1 for the best, and the leaderboard's mean and
    worst are those of these quotients."""
    res = B.run_bench(suite, ["smooth", "test-pd", "cascaded"], PROTOTYPE, RATE_HZ,
                      tune_gains=False, optimum=True, solve_optimum=fake_solve_walk,
                      warm_starts=2, workers=2)  # fmt: skip
    runs = [r for r in res.records if r.entry != B.OPTIMUM]
    for w in suite.walks:
        mine = {r.entry: r.metrics["cost"] for r in runs if r.walk == w.name}
        best = min(mine.values())
        opt = next(r for r in res.records if r.entry == B.OPTIMUM and r.walk == w.name)
        assert opt.metrics["cost"] == best and opt.metrics["cost_ratio"] == 1.0
        for r in runs:
            if r.walk == w.name:
                assert r.metrics["cost_ratio"] == mine[r.entry] / best
        o = next(o for o in res.optimum if o.walk == w.name)
        assert o.solver_status == "fake" and o.objective == -1.0
        assert list(o.warm_starts) == sorted(mine, key=mine.get)[:2]
    rows = {r.entry: r for r in res.rows}
    assert rows[B.OPTIMUM].level == "offline"  # the least cost per walk: the least mean
    assert all(rows[B.OPTIMUM].mean["cost"] <= r.mean["cost"] for r in rows.values())
    for label, row in rows.items():
        ratios = [r.metrics["cost_ratio"] for r in res.records if r.entry == label]
        assert row.mean["cost_ratio"] == pytest.approx(np.mean(ratios), rel=1e-12)
        assert row.worst["cost_ratio"] == max(ratios)
    md = B.leaderboard_markdown(res.rows)
    assert B.RATIO_COLUMN in md.splitlines()[0] and "| optimum |" in md
    plain = [B.RunRecord(r.entry, r.walk, r.status,
                         {k: v for k, v in r.metrics.items() if k != "cost_ratio"}) for r in runs]
    assert B.RATIO_COLUMN not in B.leaderboard_markdown(  # no optimum: no such column
        B.leaderboard(plain, [e for e in res.entries if e.law != B.OPTIMUM]))
    js = res.as_json()
    assert [o["walk"] for o in js["optimum"]] == [w.name for w in suite.walks]
    json.dumps(js)


def _run_cli(capsys, *argv):
    code = cli.main(["simulate", "explore", "--duration", "1", "--rate", "50", "-q", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_simulate_takes_a_python_law_and_its_params(pd_law, capsys):
    code, out, err = _run_cli(capsys, "--law", "test-pd", "--param", "kp=2", "--param",
                              "kd=3.5", "--platform", "prototype", "--json")  # fmt: skip
    assert code == 0, err
    s = json.loads(out)
    assert s["law"] == "test-pd" and s["level"] == "acceleration"
    assert s["controller"].startswith("test bounded PD kp=2 kd=3.5")
    assert s["platform"] == "prototype" and s["peak_a"] <= 2.0 * (1 + 1e-9)
    assert cli.main(["list"]) == 0
    assert "test-pd" in capsys.readouterr().out


@pytest.mark.parametrize("argv, names", [
    (("--param", "kq=1"), ("--param kq", "'kq'", "kp, kd")),
    (("--param", "kp=-1"), ("kp",)),
    (("--param", "kp=fast"), ("kp", "'fast'")),
    (("--param", "kp"), ("--param", "NAME=VALUE")),
    (("--k", "2"), ("--k", "--param")),
    (("--level", "velocity"), ("--level velocity", "acceleration level")),
    (("--accel-law", "cascaded", "--level", "acceleration"), ("--accel-law",)),
    (("--K", "1", "2"), ("--K",)),
    (("--deadzone", "0.1", "0.2"), ("--deadzone",)),
    (("--feedforward",), ("--feedforward",)),
])  # fmt: skip
def test_simulate_refuses_what_a_python_law_does_not_take(pd_law, capsys, argv, names):
    code, _, err = _run_cli(capsys, "--law", "test-pd", *argv)
    assert code == 2
    assert err.count("\n") == 1 and "error:" in err
    for n in names:
        assert n in err, (n, err)


def test_simulate_param_names_the_fields_of_a_compiled_law(capsys):
    code, _, err = _run_cli(capsys, "--law", "smooth", "--param", "kk=1")
    assert code == 2 and "'kk'" in err and "its parameters are k" in err


def _config(controller: str) -> str:
    text = resources.files("cybercarpet.data").joinpath("default-live.toml").read_text()
    return re.sub(r"\[controller\][^\[]*", f"[controller]\n{controller}\n\n", text, count=1)


def test_live_config_takes_a_python_law_and_names_a_bad_key(pd_law):
    from cybercarpet.live.config import ConfigError, parse_config
    from cybercarpet.live.loop import build_controller, controller_platform

    cfg = parse_config(_config('law = "test-pd"\nkp = 2.5'))
    cc = cfg.controller
    assert (cc.law, cc.level, dict(cc.params)) == ("test-pd", "acceleration", {"kp": 2.5})
    platform = controller_platform(cfg.sim.profile, cfg.limits)
    ctl = build_controller(cc, cfg.loop.rate_hz, platform)
    lim = cfg.limits
    assert (ctl.kp, ctl.a_max, ctl.eta_max) == (2.5, lim.a_max_m_s2, lim.eta_max_rad_s2)
    tight = controller_platform(PROTOTYPE, lim)  # each bound the tighter one
    assert tight.drives.a_max_m_s2 == min(2.0, lim.a_max_m_s2)
    assert tight.drives.lag_s == PROTOTYPE.drives.lag_s
    for text, key, words in [('law = "test-pd"\nk = 1', "controller.k", "kp, kd"),
                             ('law = "test-pd"\nkd = -1', "controller.kd", "kd"),
                             ('law = "test-pd"\nlevel = "velocity"', "controller.level",
                              "acceleration")]:  # fmt: skip
        with pytest.raises(ConfigError, match=re.escape(key)) as e:
            parse_config(_config(text))
        assert words in str(e.value)


def test_a_killed_bench_leaves_no_worker_behind(tmp_path):
    """``cybercarpet bench`` killed with SIGKILL while its worker processes run the Python
    law's walks: the workers end with it (they used to wait for work forever, holding their
    task pipe open themselves)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    marker = str(tmp_path / "killed-bench")
    cmd = [sys.executable, "-m", "cybercarpet", "bench", "--suite", "explore", "--seeds", "4",
           "--laws", "perceptual", "--no-tune", "--duration", "30", "--rate", "100", "-q",
           "--out", marker]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def ours() -> list[int]:
        found = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit() and int(d.name) not in (os.getpid(), proc.pid):
                try:
                    if marker.encode() in (d / "cmdline").read_bytes():
                        found.append(int(d.name))
                except OSError:
                    continue
        return found

    try:
        deadline = time.monotonic() + 120
        while not ours():  # the pool's workers (forked: the parent's command line)
            assert proc.poll() is None, "the bench ended before its workers started"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        workers = ours()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 5.0
    while ours() and time.monotonic() < deadline:
        time.sleep(0.1)
    left = ours()
    for pid in left:  # do not leave them to the next test either way
        os.kill(pid, signal.SIGKILL)
    assert workers and not left, f"workers left behind: {left}"
