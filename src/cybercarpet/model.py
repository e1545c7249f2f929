"""Kinematic models of the CyberCarpet (paper 1, eqs. (1)-(3); paper 2, eqs. (1), (3), (4)).

Frames (paper 1, Fig. 2): the absolute frame (X0, Y0) of the overlooking camera; the turntable
frame (X_T, Y_T) at angle ``theta``, X_T along the belt; the walker at absolute position
(x, y) with absolute heading ``theta_w``. The platform inputs are the belt velocity ``v`` and
turntable rate ``omega`` (velocity level), or their rates ``a`` and ``eta`` (acceleration
level, paper 2, eq. (4)).

The simulator integrates one state vector whose layout is fixed here, in one place::

    index  name      meaning                                              unit
    0      x, y      walker absolute position                             m
    2      theta     turntable angle                                      rad
    3      theta_w   walker absolute heading                              rad
    4      ox, oy    origin of the virtual-world frame, absolute coords   m
    6      phi       orientation of the virtual-world frame               rad
    7      v         belt velocity                                        m/s
    8      omega     turntable rate                                       rad/s

The *virtual world* is the frame in which a walker standing on the balls does not move
(see ``../shared/papers/README.md``): it turns at ``-omega`` and its origin moves as a point
of the carpet does, so ``(ox, oy)`` obeys eq. (1) exactly like a standing walker.  The
walker's pose in that frame, :func:`virtual_pose`, is what a VR scene renders; it equals the
walker's intended path whatever the controller does.
"""

from __future__ import annotations

import math

import numpy as np

from cybercarpet._jit import kernel

# --- state layout ------------------------------------------------------------------------
X, Y, THETA, THETA_W, OX, OY, PHI, V, OMEGA = range(9)
N_STATE = 9
STATE_NAMES = ("x", "y", "theta", "theta_w", "ox", "oy", "phi", "v", "omega")


@kernel
def derivative(s, a, eta, vwx, vwy, omega_w, ds):
    """Right-hand side of the walker/platform kinematics, written into ``ds``.

    Eq. (3) of paper 1 (walker in motion; eq. (1) when ``V_w = 0`` and ``Omega_w = 0``)::

        x'       = -v cos(theta) + y omega + V_w,x
        y'       = -v sin(theta) - x omega + V_w,y
        theta'   =  omega
        theta_w' = -omega + Omega_w

    extended by eq. (4) of paper 2, ``v' = a``, ``omega' = eta``, and by the virtual-world
    frame: its origin moves as a carpet point (eq. (1) with no walker motion) and it turns
    at ``phi' = -omega``.  At velocity level the simulator holds ``v, omega`` and passes
    ``a = eta = 0``.
    """
    derivative_cs(s, math.cos(s[THETA]), math.sin(s[THETA]), a, eta, vwx, vwy, omega_w, ds)


@kernel
def derivative_cs(s, cth, sth, a, eta, vwx, vwy, omega_w, ds):
    """:func:`derivative` given ``cos(theta)`` and ``sin(theta)`` (the simulator computes
    them once per step, see :func:`rotate_cs`)."""
    (ds[X], ds[Y], ds[THETA], ds[THETA_W], ds[OX], ds[OY], ds[PHI], ds[V],
     ds[OMEGA]) = derivative_values(s, cth, sth, a, eta, vwx, vwy, omega_w)  # fmt: skip


@kernel
def derivative_values(s, cth, sth, a, eta, vwx, vwy, omega_w):
    """:func:`derivative_cs` as a tuple in the state's layout; ``s`` is an array or a tuple
    (the simulator's integrator keeps its stages in registers)."""
    v = s[V]
    w = s[OMEGA]
    return (
        -v * cth + s[Y] * w + vwx,
        -v * sth - s[X] * w + vwy,
        w,
        -w + omega_w,
        -v * cth + s[OY] * w,
        -v * sth - s[OX] * w,
        -w,
        a,
        eta,
    )


@kernel
def rotate_cs(c0, s0, d):
    """``(cos(b + d), sin(b + d))`` from ``c0 = cos b``, ``s0 = sin b``.

    For the small increments of one integration step (``|d| < 0.05``) ``cos d`` and ``sin d``
    come from their Taylor series to the 8th order (error below 1e-17), which is exact in
    double precision and much cheaper than two more calls to the trigonometric functions.
    """
    if abs(d) < 0.05:
        d2 = d * d
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 / 40320.0)))
        sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 / 5040.0)))
    else:
        cd = math.cos(d)
        sd = math.sin(d)
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@kernel
def polar_derivative(radius, alpha, v, omega):
    """Eq. (2) of paper 1 for a standing walker: ``R' = -v cos(alpha)``,
    ``alpha' = v sin(alpha) / R - 2 omega``; returns ``(R', alpha')``."""
    return -v * math.cos(alpha), v * math.sin(alpha) / radius - 2.0 * omega


def polar(x, y, theta):
    """Polar coordinates of paper 1, Sect. 2: ``R = sqrt(x^2 + y^2)``,
    ``alpha = atan2(y, x) - theta`` (wrapped to (-pi, pi]).  Works on arrays."""
    radius = np.hypot(x, y)
    alpha = np.angle(np.exp(1j * (np.arctan2(y, x) - theta)))
    return radius, alpha


@kernel
def virtual_pose(s):
    """The walker's pose in the virtual world: ``Rot(-phi) (p - o)`` and ``theta_w - phi``."""
    c = math.cos(s[PHI])
    sn = math.sin(s[PHI])
    dx = s[X] - s[OX]
    dy = s[Y] - s[OY]
    return c * dx + sn * dy, -sn * dx + c * dy, s[THETA_W] - s[PHI]


@kernel
def apparent_acceleration(x, y, theta, theta_w, omega, a, eta, u_fwd, u_lat, out):
    """Apparent accelerations felt by the walker, in the walker frame (X_w, Y_w).

    Paper 2, Sect. V, with ``Rot(b)`` the rotation by ``b`` about Z = Z_w::

        inertial     w_a_in  = Rot(-theta_w) (Rot(theta) [a, 0] + eta [-y, x])
        centrifugal  w_a_cen = omega^2 Rot(-theta_w) [x, y]
        Coriolis     w_a_Cor = 2 [0, 0, omega] x  w_V_w

    ``(u_fwd, u_lat)`` is the walker's intended velocity ``w_V_w`` in its own frame.  Their
    sum equals the walker's intended acceleration in the virtual world minus its absolute
    acceleration (tested).  ``out`` receives ``[in_x, in_y, cen_x, cen_y, cor_x, cor_y]``.
    """
    apparent_acceleration_cs(
        x, y, math.cos(theta), math.sin(theta), math.cos(theta_w), math.sin(theta_w),
        omega, a, eta, u_fwd, u_lat, out,
    )  # fmt: skip


@kernel
def apparent_acceleration_cs(x, y, cth, sth, cw, sw, omega, a, eta, u_fwd, u_lat, out):
    """:func:`apparent_acceleration` given the cosines and sines of theta and theta_w."""
    out[0], out[1], out[2], out[3], out[4], out[5] = apparent_acceleration_values(
        x, y, cth, sth, cw, sw, omega, a, eta, u_fwd, u_lat
    )


@kernel
def apparent_acceleration_values(x, y, cth, sth, cw, sw, omega, a, eta, u_fwd, u_lat):
    """:func:`apparent_acceleration_cs` as the tuple ``(in_x, in_y, cen_x, cen_y, cor_x,
    cor_y)``."""
    ix = a * cth - eta * y
    iy = a * sth + eta * x
    w2 = omega * omega
    return (
        cw * ix + sw * iy,
        -sw * ix + cw * iy,
        w2 * (cw * x + sw * y),
        w2 * (-sw * x + cw * y),
        -2.0 * omega * u_lat,
        2.0 * omega * u_fwd,
    )


@kernel
def advance_virtual_frame(ox, oy, phi, theta, v, omega, dt):
    """Advance the virtual-world frame over ``dt`` with the platform velocities held.

    Its origin moves as a carpet point (eq. (1) with no walker motion) and it turns at
    ``phi' = -omega``; one RK4 step of that linear system (with ``theta`` advancing at
    ``omega``).  Returns ``(ox, oy, phi)``.  The live loop uses this with the drives'
    velocities; the walker's virtual pose is then :func:`virtual_pose`'s
    ``Rot(-phi) (p - o)`` and ``theta_w - phi``.
    """

    def f(px, py, th):
        return -v * math.cos(th) + py * omega, -v * math.sin(th) - px * omega

    h = dt
    k1x, k1y = f(ox, oy, theta)
    k2x, k2y = f(ox + 0.5 * h * k1x, oy + 0.5 * h * k1y, theta + 0.5 * h * omega)
    k3x, k3y = f(ox + 0.5 * h * k2x, oy + 0.5 * h * k2y, theta + 0.5 * h * omega)
    k4x, k4y = f(ox + h * k3x, oy + h * k3y, theta + h * omega)
    return (
        ox + h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x),
        oy + h / 6.0 * (k1y + 2 * k2y + 2 * k3y + k4y),
        phi - omega * dt,
    )
