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
from dataclasses import dataclass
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
