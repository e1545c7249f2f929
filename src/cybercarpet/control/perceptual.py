"""``--law perceptual``: an acceleration-level law shaped for what the walker feels.

After the ideas of the CyberWalk project's acceleration-level controller (De Luca, Mattone,
Robuffo Giordano, Buelthoff, "Control design and experimental evaluation of the 2D CyberWalk
platform", IROS 2009): observers of the walker's intentional velocity *and* acceleration,
separate gains along the walker's sagittal and lateral directions, and a moving reference
position that lets the walker drift away from the centre during a critical transient (a sudden
stop) instead of pulling them back hard.  Designed here for the CyberCarpet's belt on a
turntable, whose belt can compensate only along its own axis ``e(theta)``: the law keeps the
turntable slow (its Coriolis term ``2 omega |V_w|`` dominates what a walking person feels) and
lets the belt follow the walker's speed.  The equations, their numbers (P1)-(P9), the Lyapunov
function and where the bounds act are in docs/perceptual.md; this module cites them.

Plain Python (a few tens of microseconds a step): the simulator steps it through the
:class:`~cybercarpet.control.interface.StepController` interface.  Numba-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from cybercarpet.control.interface import Command, Measurement
from cybercarpet.control.registry import register
from cybercarpet.control.specs import FeedbackSpec
from cybercarpet.motion_observer import MotionEstimate, motion_observer_update
from cybercarpet.motion_observer import clamp2 as _clamp2

if TYPE_CHECKING:
    from cybercarpet.plant.profiles import PlatformProfile

__all__ = ["PerceptualController", "PerceptualLaw", "PerceptualState"]

#: Inputs are clamped to this magnitude before any arithmetic (no platform is a kilometre
#: wide or turns at 1000 rad/s): products of two inputs then stay finite (docs, Sect. 5).
INPUT_CLAMP = 1.0e3
#: The speed [m/s] of the belt's reference b below which the turntable stops aligning (P7).
RHO_M_S = 0.02
#: The walker's speed [m/s] from which the lateral gain is fully ``k_lateral`` (P4).
WALKING_M_S = 0.5


def _check(owner: str, name: str, value: object, *, zero_ok: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    x = float(value)
    if not (math.isfinite(x) and (x >= 0.0 if zero_ok else x > 0.0)):
        need = ">= 0" if zero_ok else "> 0"
        raise ValueError(f"{owner}.{name} must be a finite number {need}, got {value!r}")
    return x


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _soft(x: float, cap: float) -> float:
    """``cap tanh(x / cap)``: the identity near 0 (slope 1), never beyond ``+-cap``."""
    return cap * math.tanh(x / cap) if math.isfinite(cap) else x


@register
@dataclass(frozen=True)
class PerceptualLaw(FeedbackSpec):
    """The perceptual law (module doc; docs/perceptual.md, eqs. (P1)-(P9)).

    Gains (``tunable``): ``k_sagittal`` and ``k_lateral`` [1/s], the position gains along and
    across the walker's direction of motion (P4); ``k_belt`` [1/s], the belt's velocity
    tracking rate (P6); ``k_turn`` [1/s], the turntable's alignment rate (P7).
    Shaping: ``a_comfort_m_s2``, the belt acceleration the law asks for at most (a smooth
    saturation, P6); ``omega_comfort_rad_s``, the turntable rate it asks for at most (P7);
    ``k_eta`` [1/s], the turntable's rate-tracking gain (P8); ``observer_rad_s``, the
    bandwidth (triple pole) of the velocity/acceleration observer (P1); ``gate_m``, the
    innovation beyond which a tracker sample is an outlier; the moving reference (P5):
    ``brake_on_m_s2`` / ``brake_full_m_s2`` (sagittal deceleration where it starts / fully
    follows the walker), ``brake_hold_s`` (how long the gate stays open after the walker
    stopped braking), ``k_follow`` [1/s] (how fast it follows), ``k_return`` [1/s] (how
    gently it returns to the centre), ``ref_max_m`` (how far it may go).
    """

    # defaults measured (coordinate descent on cost ratios to the best paper law, realistic
    # suite seed 0, prototype profile, 250 Hz; docs/perceptual.md, Sect. 6)
    k_sagittal: float = 0.5
    k_lateral: float = 0.12
    k_belt: float = 2.1
    k_turn: float = 0.7
    a_comfort_m_s2: float = 2.0
    omega_comfort_rad_s: float = 2.0
    k_eta: float = 4.0
    observer_rad_s: float = 24.0
    gate_m: float = 0.15
    brake_on_m_s2: float = 0.85
    brake_full_m_s2: float = 2.3
    brake_hold_s: float = 0.4
    k_follow: float = 0.75
    k_return: float = 0.8
    ref_max_m: float = 1.2

    name: ClassVar[str] = "perceptual"
    help: ClassVar[str] = ("acceleration-level law shaped for the walker: velocity and "
                           "acceleration observers, sagittal/lateral gains, moving reference, "
                           "bounded by construction")  # fmt: skip
    equation: ClassVar[str] = "docs/perceptual.md (after De Luca et al. 2009)"
    kernel_id: ClassVar[int | None] = None
    composable: ClassVar[bool] = False
    level: ClassVar[str] = "acceleration"
    tunable: ClassVar[tuple[str, ...]] = ("k_sagittal", "k_lateral", "k_belt", "k_turn")

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in fields(self):
            object.__setattr__(self, f.name, _check(owner, f.name, getattr(self, f.name)))
        if self.brake_full_m_s2 <= self.brake_on_m_s2:
            raise ValueError(f"{owner}.brake_full_m_s2 ({self.brake_full_m_s2:g}) must exceed "
                             f"brake_on_m_s2 ({self.brake_on_m_s2:g})")  # fmt: skip

    def alignment_radius_m(self) -> float:
        """``R*`` of docs/perceptual.md, Sect. 4 (L2): for a standing walker further out, a
        small misalignment of the belt's axis decays (``2 k_turn rho(R) > k_sagittal``);
        inf if ``k_turn`` is too small for that anywhere."""
        rho = self.k_sagittal / (2.0 * self.k_turn)
        if rho >= 1.0:
            return math.inf
        return RHO_M_S * rho / (self.k_sagittal * (1.0 - rho))

    def build(  # type: ignore[override]
        self,
        *,
        rate_hz: float = 1000.0,
        platform: PlatformProfile | str | None = None,
        **_ignored: Any,
    ) -> PerceptualController:
        """The controller running this law at ``rate_hz`` within ``platform``'s drive bounds
        (a profile, a profile's name, or None: unbounded, no latency to compensate)."""
        return PerceptualController(self, _check("PerceptualLaw.build", "rate_hz", rate_hz),
                                    platform)  # fmt: skip


class PerceptualState(NamedTuple):
    """The law's state (all SI, absolute frame): the observer's position ``p_hat`` at the
    last tracker sample ``t_s``, walker velocity ``vw`` and acceleration ``aw`` estimates
    (P1); the sagittal direction ``u`` (P3); the moving reference ``r`` (P5); control steps
    since the last tracker sample; rejected samples in a row; started (0/1); the moving
    reference's gate (P5, 0..1)."""

    t_s: float = -math.inf
    px: float = 0.0
    py: float = 0.0
    vwx: float = 0.0
    vwy: float = 0.0
    awx: float = 0.0
    awy: float = 0.0
    ux: float = 1.0
    uy: float = 0.0
    rx: float = 0.0
    ry: float = 0.0
    since: int = 0
    rejected: int = 0
    started: int = 0
    gate: float = 0.0


class PerceptualController:
    """The :class:`~cybercarpet.control.interface.StepController` of :class:`PerceptualLaw`
    (acceleration level: ``Command.u0 = a`` [m/s^2], ``u1 = eta`` [rad/s^2])."""

    level = "acceleration"

    def __init__(self, law: PerceptualLaw, rate_hz: float,
                 platform: PlatformProfile | str | None) -> None:  # fmt: skip
        from cybercarpet.plant.profiles import load_platform

        self.law = law
        self._rate_hz = float(rate_hz)
        profile = None if platform is None else load_platform(platform)
        inf = math.inf
        d = profile.drives if profile is not None else None
        self.v_max = d.v_max_m_s if d else inf
        self.a_max = d.a_max_m_s2 if d else inf
        self.w_max = d.omega_max_rad_s if d else inf
        self.eta_max = d.eta_max_rad_s2 if d else inf
        # the prediction horizon of (P2): the tracker's latency (+ half its jitter) and the
        # drives' lag, which the belt's velocity reaches its set-point after
        s = profile.sensing if profile is not None else None
        self.latency_s = (s.latency_s + 0.5 * s.jitter_s) if s else 0.0
        self.lag_s = (d.lag_s + d.dead_time_cycles / self._rate_hz) if d else 0.0
        self.omega_cap = min(law.omega_comfort_rad_s, self.w_max)

    # -- the StepController interface
    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    @property
    def dt_s(self) -> float:
        return 1.0 / self._rate_hz

    def describe(self) -> str:
        g = self.law
        return (f"perceptual law k_sag={g.k_sagittal:g}, k_lat={g.k_lateral:g}, "
                f"k_belt={g.k_belt:g}, k_turn={g.k_turn:g}, {self._rate_hz:g} Hz")  # fmt: skip

    def initial_state(self) -> PerceptualState:
        return PerceptualState()

    def step(self, state: PerceptualState, meas: Measurement) -> tuple[Command, PerceptualState]:
        """One sample (docs/perceptual.md, Sect. 2): observer on a new tracker sample,
        prediction to now, moving reference, velocity reference, bounded accelerations.
        ``state`` is not modified."""
        g = self.law
        dt = 1.0 / self._rate_hz
        c = INPUT_CLAMP
        t = meas.t_s
        xm = _clip(meas.x_m, -c, c)
        ym = _clip(meas.y_m, -c, c)
        th = meas.theta_rad
        th = math.remainder(th, math.tau) if math.isfinite(th) else 0.0
        v = _clip(meas.v_m_s, -c, c)
        w = _clip(meas.omega_rad_s, -c, c)
        cth, sth = math.cos(th), math.sin(th)

        (t_s, px, py, vwx, vwy, awx, awy, ux, uy, rx, ry, since, rejected, started,
         gate) = state  # fmt: skip
        # --- (P1) observer of the walker's intended velocity and acceleration -------------
        prev = MotionEstimate(t_s, px, py, vwx, vwy, awx, awy, rejected, started)
        est = motion_observer_update(prev, t, xm, ym, cth, sth, v, w, g.observer_rad_s,
                                     g.gate_m)  # fmt: skip
        if est is not prev:
            since = 0  # a new tracker sample: the walker's estimate is of its time
        t_s, px, py, vwx, vwy, awx, awy, rejected, started = est
        # --- (P2) the walker now: the sample is latency + `since` control steps old --------
        age = self.latency_s + since * dt
        cx = -v * cth + w * py
        cy = -v * sth - w * px
        x = _clip(px + age * (cx + vwx), -c, c)
        y = _clip(py + age * (cy + vwy), -c, c)
        # the intended velocity a drive lag ahead (the belt reaches its set-point that late)
        fx = vwx + self.lag_s * awx
        fy = vwy + self.lag_s * awy
        # --- (P3) the sagittal direction: the walker's direction of motion -----------------
        speed = math.hypot(vwx, vwy)
        if speed > 0.2:
            ux, uy = vwx / speed, vwy / speed
        nx, ny = -uy, ux
        # --- (P5) the moving reference: follows the walker while it brakes ----------------
        brake = -(awx * ux + awy * uy)
        raw = _clip((brake - g.brake_on_m_s2) / (g.brake_full_m_s2 - g.brake_on_m_s2), 0.0, 1.0)
        # held for about brake_hold_s: the belt is still slowing down after the walker stood
        gate = max(raw, gate * (1.0 - min(dt / g.brake_hold_s, 1.0)))
        kf = min(dt * gate * g.k_follow, 1.0)
        kb = min(dt * (1.0 - gate) * g.k_return, 1.0)
        rx += kf * (x - rx) - kb * rx
        ry += kf * (y - ry) - kb * ry
        rx, ry = _clamp2(rx, ry, g.ref_max_m)
        # --- (P4) desired walker velocity: sagittal and lateral gains on p - r -----------
        ex, ey = x - rx, y - ry
        es = ex * ux + ey * uy
        el = ex * nx + ey * ny
        # (a standing walker has no sagittal direction: the lateral gain fades in with speed,
        # so that K = k_sagittal I at rest and the alignment (P7) has a fixed target)
        k_lat = g.k_sagittal + min(speed / WALKING_M_S, 1.0) * (g.k_lateral - g.k_sagittal)
        pdx = -(g.k_sagittal * es * ux + k_lat * el * nx)
        pdy = -(g.k_sagittal * es * uy + k_lat * el * ny)
        # the carpet must move at p'_des - V_w under the walker; the belt moves it at
        # -v e(theta) (eq. (3); the turntable's own omega [y, -x] is left out: it is small
        # where omega is kept small, and leaving it out keeps the alignment (P7) stable)
        bx = fx - pdx
        by = fy - pdy
        # --- (P6) belt: velocity reference along its axis, smooth comfort saturation ------
        v_ref = _clip(bx * cth + by * sth, -self.v_max, self.v_max)
        a = _soft(g.k_belt * (v_ref - v), g.a_comfort_m_s2)
        # --- (P7) turntable: align the belt's axis (either way) with b, slowly -------------
        bn = math.hypot(bx, by)
        delta = 0.0
        if bn > 0.0:
            delta = math.remainder(math.atan2(by, bx) - th, math.pi)  # belt runs both ways
        rho = bn / (bn + RHO_M_S)  # no turning for a walker standing at the centre
        w_ref = _soft(g.k_turn * rho * delta, self.omega_cap)
        eta = g.k_eta * (w_ref - w)
        # --- (P9) the bounds, by construction -------------------------------------------
        a = _bounded_rate(a, v, self.a_max, self.v_max, dt)
        eta = _bounded_rate(eta, w, self.eta_max, self.w_max, dt)
        new_state = PerceptualState(t_s, px, py, vwx, vwy, awx, awy, ux, uy, rx, ry,
                                    since + 1, rejected, started, gate)  # fmt: skip
        cmd = Command(a, eta, 0.0, 0.0, 0.0, 0.0, _finite(v_ref), _finite(w_ref),
                      _finite(vwx), _finite(vwy), 0.0)  # fmt: skip
        return cmd, new_state


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def _bounded_rate(rate: float, vel: float, rate_max: float, vel_max: float, dt: float) -> float:
    """(P9): the acceleration ``rate`` within ``+-rate_max`` and such that the set-point
    ``vel + rate dt`` stays within ``+-vel_max`` (``vel`` is the delivered velocity, within
    its bound, so the interval holds 0 and is never empty).  A non-finite rate is 0."""
    if not math.isfinite(rate):
        return 0.0
    hi = min(rate_max, (vel_max - vel) / dt)
    lo = max(-rate_max, (-vel_max - vel) / dt)
    if hi < lo:  # |vel| beyond its bound (not from the drives): steer back towards it
        return _clip(-vel / dt, -rate_max, rate_max)
    return _clip(rate, lo, hi)
