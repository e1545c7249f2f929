"""The control laws of both papers as compiled scalar kernels: one function per law.

Each function here is the single implementation of its equation; the simulator, the batch
simulator and the live loop all reach it through :func:`controller_step`.  Inputs are the
walker's absolute position ``(x, y)`` [m], the turntable angle ``theta`` [rad] and, where
needed, the platform velocities ``v`` [m/s], ``omega`` [rad/s] and the walker-velocity
estimate ``(vhx, vhy)`` [m/s].

Conventions (paper 1, eq. (6)): ``sgn(z) = 1`` for ``z >= 0`` and ``-1`` otherwise; at the
acceleration level ``d sgn(z) / dz := 0`` (paper 2, Sect. IV-B).

Each law of ``theta`` has a twin ``*_cs`` that takes ``cos theta, sin theta`` instead (the
law itself is written there, once): one controller step evaluates several laws at the same
``theta``, and :func:`~cybercarpet.control.step.controller_step` computes the pair once for
all of them (the trigonometric functions are the largest cost of a batch's sample).
"""

from __future__ import annotations

import math

from cybercarpet._jit import kernel

R_MIN_M = 1e-9  # below this radius the rate of the saturated omega_f is taken as zero


@kernel
def sgn(z):
    """``sgn z = 1`` for ``z >= 0``, ``-1`` otherwise (paper 1, after eq. (7))."""
    return 1.0 if z >= 0.0 else -1.0


@kernel
def decoupling_inverse(x, y, theta, u1, u2, tol):
    """Input-output decoupling of paper 1, Sect. 3: solve ``[x', y'] = A_xy [v, omega] = u``.

    With ``A_xy = [[-cos theta, y], [-sin theta, -x]]``, whose determinant is
    ``x cos theta + y sin theta = R cos alpha``::

        v     = -(x u1 + y u2) / (x cos theta + y sin theta)
        omega = (sin theta u1 - cos theta u2) / (x cos theta + y sin theta)

    Returns ``(v, omega, ok)``; ``ok`` is False (and the velocities 0) where the decoupling
    matrix is singular: at the origin, or where ``|cos alpha| <= tol`` (walker on the Y_T
    axis).  The caller turns that into :class:`~cybercarpet.control.SingularityError`.
    """
    return decoupling_inverse_cs(x, y, math.cos(theta), math.sin(theta), u1, u2, tol)


@kernel
def decoupling_inverse_cs(x, y, c, s, u1, u2, tol):
    """:func:`decoupling_inverse` given ``c = cos theta``, ``s = sin theta``."""
    d = x * c + y * s
    r = math.hypot(x, y)
    if r == 0.0 or abs(d) <= tol * r:
        return 0.0, 0.0, False
    return -(x * u1 + y * u2) / d, (s * u1 - c * u2) / d, True


@kernel
def decoupling_law(x, y, theta, k, tol):
    """Eqs. (4)-(5), paper 1: ``v = k R / cos(alpha)``, ``omega = k tan(alpha)``.

    The decoupling inverse with ``u = -k [x, y]``; closed loop ``x' = -k x``, ``y' = -k y``.
    """
    return decoupling_law_cs(x, y, math.cos(theta), math.sin(theta), k, tol)


@kernel
def decoupling_law_cs(x, y, c, s, k, tol):
    """:func:`decoupling_law` given ``c = cos theta``, ``s = sin theta``."""
    return decoupling_inverse_cs(x, y, c, s, -k * x, -k * y, tol)


@kernel
def decoupling_pi_law(x, y, theta, k, ki, ix, iy, tol):
    """The decoupling law with integral action recalled in paper 1, Sect. 3.3.

    A PI on the decoupled integrators, ``u = -k p - k_i integral(p dt)``; closed loop
    ``p'' + k p' + k_i p = V_w'``, which removes the steady-state error ``V / k`` of a walker
    at constant velocity.
    """
    return decoupling_pi_law_cs(x, y, math.cos(theta), math.sin(theta), k, ki, ix, iy, tol)


@kernel
def decoupling_pi_law_cs(x, y, c, s, k, ki, ix, iy, tol):
    """:func:`decoupling_pi_law` given ``c = cos theta``, ``s = sin theta``."""
    return decoupling_inverse_cs(x, y, c, s, -k * x - ki * ix, -k * y - ki * iy, tol)


@kernel
def sign_law(x, y, theta, k):
    """Eqs. (6)-(7), paper 1: ``v = k R sgn(cos alpha)``, ``omega = k sin(alpha) sgn(cos alpha)``.

    Eqs. (4)-(5) multiplied by ``|cos alpha|``; closed loop eq. (8),
    ``x' = -k |cos alpha| x``.  At ``R = 0`` the angle alpha is undefined: the law returns
    ``(0, 0)`` there (the discontinuity that the dead zone of Sect. 3.2.1 hides).
    """
    return sign_law_cs(x, y, math.cos(theta), math.sin(theta), k)


@kernel
def sign_law_cs(x, y, c, s, k):
    """:func:`sign_law` given ``c = cos theta``, ``s = sin theta``."""
    r = math.hypot(x, y)
    if r == 0.0:
        return 0.0, 0.0
    sg = sgn(x * c + y * s)
    return k * r * sg, k * (y * c - x * s) / r * sg


@kernel
def smooth_law(x, y, theta, k):
    """Eqs. (10)-(11), paper 1 (eqs. (7)-(8), paper 2)::

        v     = k (x^2 + y^2) sgn(x cos theta + y sin theta)
        omega = k (y cos theta - x sin theta) sgn(x cos theta + y sin theta)

    Eqs. (6)-(7) multiplied by ``R``; closed loop eq. (12), ``x' = -k R |cos alpha| x``.
    """
    return smooth_law_cs(x, y, math.cos(theta), math.sin(theta), k)


@kernel
def smooth_law_cs(x, y, c, s, k):
    """:func:`smooth_law` given ``c = cos theta``, ``s = sin theta``."""
    sg = sgn(x * c + y * s)
    return k * (x * x + y * y) * sg, k * (y * c - x * s) * sg


@kernel
def saturate(z, limit):
    """The standard saturation ``sat(z)`` to ``[-limit, limit]``."""
    if z > limit:
        return limit
    if z < -limit:
        return -limit
    return z


@kernel
def feedforward(x, y, theta, vhx, vhy, wf_max):
    """Eq. (13), paper 1 (eq. (11), paper 2)::

        v_f     = [cos theta, sin theta] V_w_hat
        omega_f = sat( [-sin theta, cos theta] V_w_hat / R )

    At ``R = 0`` the argument of ``sat`` is taken as its limit, ``+-wf_max`` (0 when the
    lateral component is 0 too), as footnote 3 of paper 1 intends.
    """
    return feedforward_cs(x, y, math.cos(theta), math.sin(theta), vhx, vhy, wf_max)


@kernel
def feedforward_cs(x, y, c, s, vhx, vhy, wf_max):
    """:func:`feedforward` given ``c = cos theta``, ``s = sin theta``."""
    vf = c * vhx + s * vhy
    q = -s * vhx + c * vhy
    r = math.hypot(x, y)
    if r > 0.0:
        return vf, saturate(q / r, wf_max)
    if q > 0.0:
        return vf, wf_max
    if q < 0.0:
        return vf, -wf_max
    return vf, 0.0


@kernel
def smooth_law_rate(x, y, theta, xd, yd, omega, k):
    """Time derivative of eqs. (10)-(11) along the motion, with ``d sgn / dz := 0``::

        v'     = 2 k (x x' + y y') sgn(.)
        omega' = k (y' cos theta - x' sin theta - omega (x cos theta + y sin theta)) sgn(.)

    ``(xd, yd)`` is the walker's velocity from eq. (3) (paper 2, Sect. IV-B).
    """
    return smooth_law_rate_cs(x, y, math.cos(theta), math.sin(theta), xd, yd, omega, k)


@kernel
def smooth_law_rate_cs(x, y, c, s, xd, yd, omega, k):
    """:func:`smooth_law_rate` given ``c = cos theta``, ``s = sin theta``."""
    d = x * c + y * s
    sg = sgn(d)
    return 2.0 * k * (x * xd + y * yd) * sg, k * (yd * c - xd * s - omega * d) * sg


@kernel
def feedforward_rate(x, y, theta, xd, yd, omega, vhx, vhy, wf_max):
    """Time derivative of eq. (13) with the walker velocity locally constant (paper 2).

    ``v_f' = omega [-sin theta, cos theta] V_w_hat``; for ``omega_f = sat(q / R)`` with
    ``q = [-sin theta, cos theta] V_w_hat``, ``q' = -omega v_f`` and
    ``(q / R)' = (q' - (q / R) R') / R`` with ``R' = (x x' + y y') / R`` where the saturation
    is inactive, and 0 where it is active (the derivative of ``sat``).  Within ``R_MIN_M`` of
    the centre (1 nm, where any lateral estimate above 2 nm/s saturates) it is taken as 0,
    so the result is finite for every finite input.
    """
    return feedforward_rate_cs(x, y, math.cos(theta), math.sin(theta), xd, yd, omega, vhx, vhy,
                               wf_max)  # fmt: skip


@kernel
def feedforward_rate_cs(x, y, c, s, xd, yd, omega, vhx, vhy, wf_max):
    """:func:`feedforward_rate` given ``c = cos theta``, ``s = sin theta``."""
    vf = c * vhx + s * vhy
    q = -s * vhx + c * vhy
    r = math.hypot(x, y)
    wfd = 0.0
    if r > R_MIN_M and abs(q) < wf_max * r:
        r_dot = (x / r) * xd + (y / r) * yd
        wfd = (-omega * vf - (q / r) * r_dot) / r
    return omega * q, wfd


@kernel
def cascaded_law(v, omega, v_ref, omega_ref, v_ref_rate, omega_ref_rate, k1, k2):
    """Eq. (20), paper 2: ``u = xi1_d' - K (xi1 - xi1_d)``, ``K = diag(k1, k2)``."""
    return v_ref_rate - k1 * (v - v_ref), omega_ref_rate - k2 * (omega - omega_ref)


@kernel
def backstepping_law(x, y, theta, v, omega, v_ref, omega_ref, v_ref_rate, omega_ref_rate, k1, k2):
    """Eq. (16), paper 2: ``u = xi1_d' - K (xi1 - xi1_d) - A^T (dV1/dxi)^T``.

    With the Lyapunov function ``V1 = (x^2 + y^2) / 2`` of the first-order loop (whose
    derivative along the smooth law (10)-(11) is ``-k R^3 |cos alpha| <= 0``), and ``A`` of
    eq. (1), paper 2: ``A^T [x, y, 0]^T = [-(x cos theta + y sin theta), 0]``.  Then eq. (13)'s
    ``V2 = V1 + |xi1 - xi1_d|^2 / 2`` has ``V2' = V1_d' - z^T K z <= 0`` (eq. (15)).
    """
    return backstepping_law_cs(x, y, math.cos(theta), math.sin(theta), v, omega, v_ref,
                               omega_ref, v_ref_rate, omega_ref_rate, k1, k2)  # fmt: skip


@kernel
def backstepping_law_cs(x, y, c, s, v, omega, v_ref, omega_ref, v_ref_rate, omega_ref_rate, k1,
                        k2):  # fmt: skip
    """:func:`backstepping_law` given ``c = cos theta``, ``s = sin theta``."""
    a, eta = cascaded_law(v, omega, v_ref, omega_ref, v_ref_rate, omega_ref_rate, k1, k2)
    return a + (x * c + y * s), eta
