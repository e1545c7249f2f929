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

    Every ``1 / mpc_rate_hz`` seconds one sequential-quadratic-programming iteration (the
    real-time iteration: CasADi's ``sqpmethod`` with its bundled active-set QP solver
    ``qrqp``), warm-started from the previous plan, minimises the benchmark's ``cost`` over
    ``horizon_s`` on :mod:`cybercarpet.optimal.model`, with the platform's bounds as hard
    bounds and the safe radius as a soft one; between updates the plan is applied at the
    control rate.

    Fields (SI units): ``horizon_s`` (prediction horizon), ``mpc_rate_hz`` (updates per
    second), ``intervals`` (shooting intervals over the horizon: the first lasts one update
    period, the others share the rest equally), ``k_w`` (gain of the walker-velocity
    observer (14)-(15) of paper 1 [1/s]), ``turn_tau_s`` (time constant of the filter that
    estimates the walker's turn rate; 0: the walker is predicted to walk straight),
    ``terminal_radius_weight`` [s] and ``terminal_speed_weight`` [s^3] (the terminal term
    ``w_R R^2 + w_V |p'|^2`` at the horizon's end, ``p'`` the walker's velocity relative to
    the centre), ``radius_penalty`` (weight of the soft safe-radius bound, per m^2 s of
    excess), ``iterations`` (SQP iterations per update), ``lookahead_s`` (how far ahead of the
    tracker sample the plan starts; None: the profile's tracker latency plus one control
    period).
    """

    horizon_s: float = 1.5
    mpc_rate_hz: float = 50.0
    intervals: int = 15
    k_w: float = 10.0
    turn_tau_s: float = 0.5
    terminal_radius_weight: float = 1.0
    terminal_speed_weight: float = 1.0
    radius_penalty: float = 100.0
    iterations: int = 1
    lookahead_s: float | None = None

    name = "mpc"
    help = ("model-predictive control at acceleration level: the cost over a horizon, hard "
            "bounds from --platform (CasADi SQP)")  # fmt: skip
    equation = "docs/mpc.md; cost of docs/metrics.md"
    kernel_id = None
    composable = False
    level: ClassVar[str] = "acceleration"
    tunable: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "lookahead_s" and value is None:
                continue
            integral = f.name in ("intervals", "iterations")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{owner}.{f.name} must be a number, got {value!r}")
            if integral and value != int(value):
                raise ValueError(f"{owner}.{f.name} must be an integer, got {value!r}")
            strict = f.name in ("horizon_s", "mpc_rate_hz", "intervals", "iterations", "k_w")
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
