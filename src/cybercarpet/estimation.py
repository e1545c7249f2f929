"""The walker-velocity observer of paper 1, eqs. (14)-(15), in sampled-data form.

Eqs. (14)-(15) are ``xi' = b(p, theta, v, omega) + k_w (p - xi)`` and
``V_w_hat = k_w (p - xi)``, with ``b = [-v cos theta + y omega, -v sin theta - x omega]`` the
platform-induced walker velocity of eq. (3).  Along eq. (3) they give the first-order filter
``V_w_hat' = k_w (V_w - V_w_hat)``, which is what the controller implements exactly over the
interval ``h = t_k - t_{k-1}`` between two measurements (zero-order hold of ``V_w`` over it;
``h`` is the sampling period ``T`` in the simulator, see :mod:`cybercarpet.control.step`)::

    d_k      = (p_k - p_{k-1}) - integral_{t_{k-1}}^{t_k} b dt       walker's own displacement
    V_hat_k  = beta V_hat_{k-1} + (1 - beta) d_k / h,   beta = exp(-k_w h)

The platform integral uses the trapezoid/midpoint rule (third-order local error), with the
velocities that acted over the last sample: at velocity level the held command, which is
the velocity measured at ``t_k``; at acceleration level the mean of the velocities measured
at ``t_{k-1}`` and ``t_k`` (exact for a held acceleration).  The estimate at ``t_k`` uses
the measurement of ``t_k``.  The equivalent observer state of eqs. (14)-(15) is
``xi = p - V_w_hat / k_w``.

A second observer, of the walker's velocity *and* acceleration, shared by the ``perceptual``
and ``mpc`` laws, is :mod:`cybercarpet.motion_observer` (plain Python, numba-free).
"""

from __future__ import annotations

import math

from cybercarpet._jit import kernel


@kernel
def observer_update(px, py, pth, x, y, theta, v_bar, omega_bar, h, beta, vhx, vhy):
    """One sample of the observer; returns the new estimate ``(V_hat_x, V_hat_y)``.

    ``(px, py, pth)`` is the measurement of the previous sample, ``(x, y, theta)`` the
    current one, ``v_bar, omega_bar`` the platform velocities over the interval ``h > 0``
    between them, ``beta = exp(-k_w h)``.
    """
    thm = 0.5 * (pth + theta)
    xm = 0.5 * (px + x)
    ym = 0.5 * (py + y)
    bx = -v_bar * math.cos(thm) + omega_bar * ym
    by = -v_bar * math.sin(thm) - omega_bar * xm
    dwx = (x - px) / h - bx
    dwy = (y - py) / h - by
    return beta * vhx + (1.0 - beta) * dwx, beta * vhy + (1.0 - beta) * dwy

