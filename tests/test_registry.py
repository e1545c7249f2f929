"""Adding a control law touches one place: the registry (item 23 of issue 6).

Every law is one numba-free specification registered once; the command line's choices and
help, ``cybercarpet list``, ``controller_from_names`` and the live config read the registry;
a controller written in Python runs through the same step interface in the simulator as the
compiled kernel, with the same trajectory.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from cybercarpet.control import (
    Command,
    Controller,
    FeedbackSpec,
    Feedforward,
    Measurement,
    SmoothLaw,
    StepController,
    controller_from_names,
    registry,
)
from cybercarpet.control.layout import N_FB_PARAMS, P_FB
from cybercarpet.interfaces import cli
from cybercarpet.live import config  # imported before any test registers a law of its own
from cybercarpet.scenarios import get_scenario
from cybercarpet.simulation import CHANNELS, Start, simulate

# --- a test-only controller: the smooth law (10)-(11) + feedforward (13) with the observer
# (14)-(15) of paper 1, written in plain Python from the equations (no kernel) -------------


@dataclass(frozen=True)
class PySmoothController:
    k: float
    k_w: float
    wf_max: float
    rate_hz: float
    level = "velocity"

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def describe(self) -> str:
        return f"python smooth law + feedforward, {self.rate_hz:g} Hz"

    def initial_state(self) -> Any:
        return None  # no measurement yet: V_hat starts at 0 on the first one

    def step(self, state: Any, m: Measurement) -> tuple[Command, Any]:
        x, y, th = m.x_m, m.y_m, m.theta_rad
        if state is None:
            vhx = vhy = 0.0
        else:
            pt, px, py, pth, vhx, vhy = state
            h = m.t_s - pt
            if abs(h - self.dt_s) <= 1e-9 * self.dt_s:
                h = self.dt_s
            # eqs. (14)-(15): V_hat' = k_w (V_w - V_hat), exact over h, platform part of
            # eq. (3) by the midpoint rule
            beta = math.exp(-self.k_w * h)
            thm, xm, ym = 0.5 * (pth + th), 0.5 * (px + x), 0.5 * (py + y)
            bx = -m.v_m_s * math.cos(thm) + m.omega_rad_s * ym
            by = -m.v_m_s * math.sin(thm) - m.omega_rad_s * xm
            vhx = beta * vhx + (1.0 - beta) * ((x - px) / h - bx)
            vhy = beta * vhy + (1.0 - beta) * ((y - py) / h - by)
        c, s = math.cos(th), math.sin(th)
        sg = 1.0 if x * c + y * s >= 0.0 else -1.0
        v_fb = self.k * (x * x + y * y) * sg  # eq. (10)
        w_fb = self.k * (y * c - x * s) * sg  # eq. (11)
        v_ff = c * vhx + s * vhy  # eq. (13)
        q = -s * vhx + c * vhy
        r = math.hypot(x, y)
        w_ff = max(-self.wf_max, min(self.wf_max, q / r)) if r > 0 else 0.0
        cmd = Command(v_fb + v_ff, w_fb + w_ff, v_fb, w_fb, v_ff, w_ff, v_fb + v_ff,
                      w_fb + w_ff, vhx, vhy, 1.0)  # fmt: skip
        return cmd, (m.t_s, x, y, th, vhx, vhy)


@dataclass(frozen=True)
class PySmoothLaw(FeedbackSpec):
    """The registry entry of the Python controller: a spec without a kernel_id."""

    k: float = 1.0
    name = "py-smooth"
    help = "smooth law + feedforward written in Python (test only)"
    equation = "(10)-(11), (13)-(15) of paper 1"

    def build(self, *, rate_hz=1000.0, deadzone=None, feedforward=None, acceleration=None):
        if deadzone is not None or acceleration is not None or feedforward is None:
            raise ValueError("py-smooth: feedforward only, no dead zone or acceleration law")
        return PySmoothController(self.k, feedforward.k_w, feedforward.wf_max_rad_s, rate_hz)


@pytest.fixture
def py_law():
    registry.register(PySmoothLaw)
    yield PySmoothLaw
    registry.unregister(PySmoothLaw.name)
    assert PySmoothLaw.name not in registry.FEEDBACK_LAWS


def test_python_controller_gives_the_kernels_trajectory(py_law, monkeypatch):
    """Same law, same sampling rule, same plant: the Python-loop path of simulate() and the
    compiled loop agree to rounding over the whole square walk of paper 1, Fig. 7."""
    py = controller_from_names("py-smooth", k=1.5)
    calls = []
    step = type(py).step
    monkeypatch.setattr(type(py), "step", lambda self, *a: calls.append(1) or step(self, *a))
    assert isinstance(py, StepController) and not isinstance(py, Controller)
    walker = get_scenario("square")
    start = Start(x_m=0.4, y_m=0.9, theta_rad=0.3)
    a = simulate(walker, py, None, start)
    b = simulate(walker, Controller(feedback=SmoothLaw(k=1.5)), None, start)
    assert a.controller.startswith("python smooth law")
    assert len(a["t"]) == len(b["t"]) == 16001
    for name in CHANNELS:
        scale = max(1.0, float(np.abs(b[name]).max()))
        assert np.max(np.abs(a[name] - b[name])) <= 1e-12 * scale, name
    np.testing.assert_allclose(a.final_state, b.final_state, rtol=0, atol=1e-12)
    # and the Python controller really computed every command (bit-identical results, which
    # this machine's numba build gives, would be no sign of the contrary)
    assert len(calls) >= 16000


def test_a_registered_law_reaches_the_command_line(py_law, capsys):
    assert cli.main(["list"]) == 0
    assert "py-smooth" in capsys.readouterr().out
    assert cli.main(["simulate", "--help"]) == 0
    assert "py-smooth: (10)-(11), (13)-(15) of paper 1" in " ".join(capsys.readouterr().out.split())
    out = {}
    for law in ("py-smooth", "smooth"):
        assert cli.main(["simulate", "circle", "--law", law, "--duration", "3", "--json",
                         "-q"]) == 0  # fmt: skip
        out[law] = json.loads(capsys.readouterr().out)
    for key in ("max_radius", "final_radius", "final_theta", "peak_v", "peak_omega"):
        assert out["py-smooth"][key] == pytest.approx(out["smooth"][key], rel=1e-12, abs=1e-12)


def test_the_registry_is_the_one_list_of_laws():
    assert tuple(registry.FEEDBACK_LAWS) == ("none", "iol", "iol-integral", "sgn", "smooth",
                                             "perceptual", "mpc")  # fmt: skip
    assert tuple(registry.ACCELERATION_LAWS) == ("cascaded", "backstepping")
    assert config.CONTROL_LAWS == tuple(registry.FEEDBACK_LAWS) == cli.LAW_CHOICES
    assert config.ACCEL_LAWS == tuple(registry.ACCELERATION_LAWS) == cli.ACCEL_LAW_CHOICES
    parser = cli.build_parser()
    sim = parser._subparsers._group_actions[0].choices["simulate"]  # noqa: SLF001
    opts = {a.dest: a for a in sim._actions}  # noqa: SLF001
    assert tuple(opts["law"].choices) == tuple(registry.FEEDBACK_LAWS)
    assert tuple(opts["accel_law"].choices) == tuple(registry.ACCELERATION_LAWS)
    for name, spec in registry.FEEDBACK_LAWS.items():
        assert spec.equation in opts["law"].help, name


def test_each_spec_packs_its_own_block():
    for spec in registry.FEEDBACK_LAWS.values():
        law = spec()
        assert isinstance(law.pack(), tuple) and len(law.pack()) <= N_FB_PARAMS
    ctl = Controller(feedback=registry.FEEDBACK_LAWS["iol-integral"](k=2.0, k_i=0.5))
    assert tuple(ctl.params[P_FB : P_FB + 3]) == (2.0, 0.5, 1e-6)


def test_registering_checks_the_entry():
    with pytest.raises(ValueError, match="already registered"):
        registry.register(SmoothLaw)

    class Nameless(FeedbackSpec):
        help = "x"
        equation = "y"

    with pytest.raises(ValueError, match="name"):
        registry.register(Nameless)
    with pytest.raises(ValueError, match="compiled feedback law"):
        Controller(feedback=PySmoothLaw())  # a Python law builds its own controller
    with pytest.raises(ValueError, match="unknown law 'nope'; choose one of none, iol"):
        controller_from_names("nope")


def test_importing_the_registry_compiles_nothing():
    """The registry is numba- and CasADi-free: the CLI's --help and the live config read it
    cheaply (the MPC imports its solver only when it is built)."""
    code = ("import sys, cybercarpet.control.registry as r, cybercarpet.interfaces.cli; "
            "print(len(r.FEEDBACK_LAWS), 'numba' in sys.modules, 'casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()  # fmt: skip
    assert out == ["7", "False", "False"]


def test_feedforward_block_is_a_registered_building_block():
    assert registry.BLOCKS["feedforward"] is Feedforward
    assert [n for n, _ in registry.catalogue()][-4:] == [
        "deadzone", "feedforward", "cascaded", "backstepping"]  # fmt: skip


def test_the_live_loop_runs_a_python_controller_through_the_same_step():
    """The live loop on the simulated rig and a deterministic clock: the Python controller
    sends the compiled controller's commands (to rounding) through the same Controller.step
    interface.  (The live loop's own timing rule is tested in tests/live.)"""
    from cybercarpet.live.loop import LiveLoop, build_controller
    from cybercarpet.live.safety import SafetySupervisor
    from cybercarpet.live.sim import (
        DEFAULT_SIM_START,
        SimulatedPlatform,
        SimulatedTracker,
        SimWorld,
    )

    class Clock:
        t = 1000.0

        def now(self):
            return self.t

        def sleep_until(self, t_s):
            self.t = max(self.t, t_s)

    cfg = config.load_config(None)
    compiled = build_controller(cfg.controller, cfg.loop.rate_hz)
    python = PySmoothController(1.0, 10.0, 2.0, cfg.loop.rate_hz)
    assert compiled.describe().startswith("smooth law, feedforward (k_w=10, |omega_f|<=2)")
    sent = []
    for ctl in (compiled, python):
        world = SimWorld(get_scenario("square"), DEFAULT_SIM_START)
        platform = SimulatedPlatform(world)
        platform.record_sent = True
        loop = LiveLoop(ctl, SafetySupervisor(cfg.safety_config()), SimulatedTracker(world),
                        platform, clock=Clock())  # fmt: skip
        result = loop.run(3.0)
        assert result.cycles > 1000 and not result.faults
        sent.append(np.array([(c.v_m_s, c.omega_rad_s) for c in platform.sent]))
    assert sent[0].shape == sent[1].shape and np.abs(sent[0]).max() > 0.1
    np.testing.assert_allclose(sent[1], sent[0], rtol=0, atol=1e-12)
