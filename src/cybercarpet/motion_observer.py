"""The walker's intended velocity *and* acceleration from the tracked position: the observer
shared by the ``perceptual`` and ``mpc`` laws (after the CyberWalk controller's observers, De
Luca, Mattone, Robuffo Giordano, Buelthoff, IROS 2009; docs/perceptual.md, (P1)).

Plain Python and numba-free (the law registry imports the laws that use it, and ``--help``
must stay quick).  The papers' own walker-velocity observer (14)-(15) is
:mod:`cybercarpet.estimation`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["AW_CLAMP_M_S2", "MAX_REJECTED", "VW_CLAMP_M_S", "MotionEstimate", "clamp2",
           "motion_observer_update"]


class MotionEstimate(NamedTuple):
    """The state of :func:`motion_observer_update` (SI units, absolute frame): the walker's
    estimated position ``(px, py)`` at the last tracker sample time ``t_s``, its intended
    velocity ``(vwx, vwy)`` and acceleration ``(awx, awy)``, the rejected samples in a row,
    and whether the observer has started (0/1)."""

    t_s: float = -math.inf
    px: float = 0.0
    py: float = 0.0
    vwx: float = 0.0
    vwy: float = 0.0
    awx: float = 0.0
    awy: float = 0.0
    rejected: int = 0
    started: int = 0


#: The observer's estimates are held within these (a walker is neither 10 m/s fast nor
#: accelerates at 20 m/s^2): keeps the state finite under any finite input.
VW_CLAMP_M_S = 10.0
AW_CLAMP_M_S2 = 20.0
#: Consecutive rejected tracker samples after which the observer restarts on the measurement.
MAX_REJECTED = 12


def clamp2(x: float, y: float, r: float) -> tuple[float, float]:
    """``(x, y)`` scaled onto the disc of radius ``r`` if outside it (direction kept)."""
    n = math.hypot(x, y)
    if not math.isfinite(n):
        return 0.0, 0.0
    if n > r:
        return x * r / n, y * r / n
    return x, y


def motion_observer_update(e: MotionEstimate, t_s: float, x_m: float, y_m: float,
                           cos_theta: float, sin_theta: float, v_m_s: float, omega_rad_s: float,
                           bandwidth_rad_s: float, gate_m: float) -> MotionEstimate:
    """The walker's intended velocity *and* acceleration from the tracked position (after
    the CyberWalk controller's observers, De Luca et al., IROS 2009; docs/perceptual.md, (P1)).

    Run on a new tracker sample (``t_s`` grows; otherwise ``e`` is returned unchanged).  The
    walker moves as ``p' = c(p) + V_w``, ``V_w' = A_w``, ``A_w' = 0`` with ``c = [-v cos theta +
    omega y, -v sin theta - omega x]`` the carpet's velocity under it (eq. (3) of paper 1): the
    estimate is predicted over ``h = t_s - t_prev`` along that model, then corrected by the
    innovation ``e = p_meas - p_pred`` with the gains ``(3 lam h, 3 lam^2 h, lam^3 h)`` -- a
    triple pole at ``-lam``, ``lam = bandwidth_rad_s``.  An innovation beyond ``gate_m`` (plus
    three times the distance the walker could cover in ``h``) is an outlier: prediction only;
    after :data:`MAX_REJECTED` in a row it restarts on the measurement."""
    started = e.started
    if not (math.isfinite(t_s) and (not started or t_s > e.t_s)):
        return e
    if not started:
        return MotionEstimate(t_s, x_m, y_m, 0.0, 0.0, 0.0, 0.0, 0, 1)
    px, py, vwx, vwy, awx, awy, rejected = e.px, e.py, e.vwx, e.vwy, e.awx, e.awy, e.rejected
    h = min(t_s - e.t_s, 1.0)
    cx = -v_m_s * cos_theta + omega_rad_s * py
    cy = -v_m_s * sin_theta - omega_rad_s * px
    qx = px + h * (cx + vwx) + 0.5 * h * h * awx
    qy = py + h * (cy + vwy) + 0.5 * h * h * awy
    vwx += h * awx
    vwy += h * awy
    ex, ey = x_m - qx, y_m - qy
    lam = bandwidth_rad_s
    if math.hypot(ex, ey) <= gate_m + 3.0 * h * (math.hypot(vwx, vwy) + 1.0) or (
            rejected >= MAX_REJECTED):
        if rejected >= MAX_REJECTED:  # lost: restart on the measurement
            qx, qy, ex, ey = x_m, y_m, 0.0, 0.0
        b1 = min(3.0 * lam * h, 1.0)
        qx += b1 * ex
        qy += b1 * ey
        vwx += 3.0 * lam * lam * h * ex
        vwy += 3.0 * lam * lam * h * ey
        awx += lam**3 * h * ex
        awy += lam**3 * h * ey
        rejected = 0
    else:  # an outlier: predict only
        rejected += 1
    vwx, vwy = clamp2(vwx, vwy, VW_CLAMP_M_S)
    awx, awy = clamp2(awx, awy, AW_CLAMP_M_S2)
    return MotionEstimate(t_s, qx, qy, vwx, vwy, awx, awy, rejected, 1)
