"""The specification of the model-predictive controller ``mpc`` (issue 8): validated,
immutable, numba- and CasADi-free (the registry, ``--help`` and the live config read it
without importing a solver).  The controller itself is :mod:`cybercarpet.optimal.mpc`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

from cybercarpet.control.registry import register
from cybercarpet.control.specs import FeedbackSpec

if TYPE_CHECKING:
    from cybercarpet.control.interface import StepController


@register
@dataclass(frozen=True)
class MpcLaw(FeedbackSpec):
    """Nonlinear model-predictive control at acceleration level (docs/mpc.md).

    Every ``1 / mpc_rate_hz`` seconds one Gauss-Newton SQP iteration (the real-time
    iteration, on CasADi's derivatives and its bundled structured QP solver HPIPM),
    warm-started from the previous plan, minimises the benchmark's ``cost`` over
    ``horizon_s`` on :mod:`cybercarpet.optimal.model`, with the platform's bounds as hard
    bounds and the safe radius as a soft one; between updates the plan is applied at the
    control rate.

    Fields (SI units): ``horizon_s`` (prediction horizon), ``mpc_rate_hz`` (updates per
    second), ``intervals`` (shooting intervals over the horizon: the first lasts one update
    period, the others share the rest equally), ``observer_rad_s`` and ``gate_m`` (bandwidth
    and outlier gate of the walker's velocity-and-acceleration observer,
    :func:`cybercarpet.motion_observer.motion_observer_update`, shared with the perceptual law),
    ``accel_tau_s`` (the walker is predicted to go on accelerating as estimated, decaying
    with this time constant: ``W(tau) = W + accel_tau_s (1 - exp(-tau / accel_tau_s)) A``; 0:
    constant velocity),
    ``terminal_weight`` (scale of the terminal term, the cost-to-go ``sqrt(2) |p|^2 + 2 p.p' +
    sqrt(2) |p'|^2`` of the walker's position ``p`` and velocity ``p'`` relative to the centre
    at the horizon's end: the Riccati solution of the double integrator with the cost's
    weights; 1: that value), ``radius_penalty`` (weight of the soft safe-radius bound, per
    m^2 s of excess), ``iterations`` (Gauss-Newton iterations per update), ``lookahead_s``
    (how far ahead of the tracker sample the plan starts; None: the profile's tracker
    latency plus half its jitter plus one control period), ``drive_lag_s`` (the drives' lag
    taken as a dead time: the plan starts that much later, from the velocities set now; None:
    the profile's lag plus its dead time).
    """

    horizon_s: float = 1.5
    mpc_rate_hz: float = 50.0
    intervals: int = 15
    observer_rad_s: float = 24.0
    gate_m: float = 0.15
    accel_tau_s: float = 0.15
    terminal_weight: float = 1.0
    radius_penalty: float = 100.0
    iterations: int = 1
    lookahead_s: float | None = None
    drive_lag_s: float | None = None

    name = "mpc"
    help = ("model-predictive control at acceleration level: the cost over a horizon, hard "
            "bounds from --platform (CasADi, real-time iteration)")  # fmt: skip
    equation = "docs/mpc.md; cost of docs/metrics.md"
    kernel_id = None
    composable = False
    level: ClassVar[str] = "acceleration"
    tunable: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("lookahead_s", "drive_lag_s") and value is None:
                continue
            integral = f.name in ("intervals", "iterations")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{owner}.{f.name} must be a number, got {value!r}")
            if integral and value != int(value):
                raise ValueError(f"{owner}.{f.name} must be an integer, got {value!r}")
            strict = f.name in ("horizon_s", "mpc_rate_hz", "intervals", "iterations",
                                "observer_rad_s", "gate_m")
            if not (math.isfinite(value) and (value > 0 if strict else value >= 0)):
                need = "> 0" if strict else ">= 0"
                raise ValueError(f"{owner}.{f.name} must be a finite number {need}, got {value!r}")
            object.__setattr__(self, f.name, int(value) if integral else float(value))
        if self.intervals < 2:
            raise ValueError(f"{owner}.intervals must be >= 2, got {self.intervals}")
        if 1.0 / self.mpc_rate_hz >= self.horizon_s:
            raise ValueError(f"{owner}: one update period (1/mpc_rate_hz = "
                             f"{1 / self.mpc_rate_hz:g} s) must be shorter than horizon_s "
                             f"({self.horizon_s:g} s)")  # fmt: skip

    def build(self, *, rate_hz: float = 1000.0, platform: Any = None,
              **_ignored: Any) -> StepController:
        """The controller (:class:`cybercarpet.optimal.mpc.MpcController`; imports CasADi),
        bounded by ``platform`` (a profile or its name; None: unbounded)."""
        from cybercarpet.optimal.mpc import MpcController

        return MpcController(self, rate_hz=rate_hz, platform=platform)
