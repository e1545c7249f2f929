"""The one CasADi model of the platform, shared by the predictive controller and the offline
optimum: the kinematics at acceleration level, the apparent acceleration and the cost.

State ``s = (x, y, theta, v, omega)`` (walker position relative to the centre [m], turntable
angle [rad], belt speed [m/s], turntable rate [rad/s]); input ``u = (a, eta)`` [m/s^2,
rad/s^2].  Eq. (3) of paper 1 with eq. (4) of paper 2::

    x'     = -v cos(theta) + y omega + Vw_x
    y'     = -v sin(theta) - x omega + Vw_y
    theta' = omega,   v' = a,   omega' = eta

Why five states are enough.  The simulator (:mod:`cybercarpet.model`) also integrates the
walker's heading ``theta_w`` and the virtual world's orientation ``phi``, but
``phi' = -omega = -theta'`` keeps ``c = theta + phi`` constant, and ``psi = theta_w - phi``
(the walker's heading in the virtual world) obeys ``psi' = Omega_w(t)``, which no control
changes.  The walker's absolute velocity (:mod:`cybercarpet.walker`) is therefore::

    Vw = Rot(theta_w) [u_fwd, u_lat] + Rot(phi) [vx, vy] = Rot(c - theta) W(t),
    W(t) = Rot(psi(t)) [u_fwd, u_lat](t) + [vx, vy](t)

with ``W`` the walker's velocity in virtual-world axes: a function of time alone, known in
advance to the optimum (the walker table) and predicted by the MPC (from its observer).

The apparent acceleration (paper 2, Sect. V; :func:`cybercarpet.model.apparent_acceleration`)
is a rotation of a vector about the vertical axis into the walker's frame, so its magnitude is
that of the same vector in absolute axes::

    a_app = Rot(theta) [a, 0] + eta [-y, x] + omega^2 [x, y] + 2 omega [-Vw_y, Vw_x]

(inertial, centrifugal, Coriolis ``2 omega e_z x Vw``) -- no walker heading needed, which the
tracker does not give the controller.  The stage cost is
:func:`cybercarpet.analysis.metrics.stage_cost` itself, applied to CasADi symbols: the
benchmark's ``cost`` is its time mean with the zero-order-hold weights of
:mod:`cybercarpet.analysis.metrics`, so an objective ``sum_k h_k l(s_k, u_k) / T`` over the
sample grid is the benchmark's ``cost`` (tested on simulated runs).

Discretisation: one classical Runge-Kutta step per interval with the input held, the walker
velocity ``W`` given at the four stage points -- the simulator's own integrator
(:func:`cybercarpet.simulation._rk4`), so on the simulator's grid the model reproduces its
trajectory up to rounding (and up to the simulator's split of a step where a walker segment
starts inside it).  :func:`walker_stage_velocities` computes those stage values from a walker
table exactly as the simulator's RK4 meets them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from cybercarpet.analysis.metrics import OMEGA_WEIGHT, stage_cost
from cybercarpet.walker import T0, Walker, intention_of, segment_at

__all__ = [
    "INPUTS",
    "NU",
    "NX",
    "STATES",
    "Bounds",
    "apparent_acceleration",
    "rhs",
    "rk4_step",
    "stage",
    "walker_stage_velocities",
    "walker_velocity",
]

#: The model's state and input, in order (SI units).
STATES = ("x", "y", "theta", "v", "omega")
INPUTS = ("a", "eta")
NX = len(STATES)
NU = len(INPUTS)
X, Y, TH, V, W = range(NX)


@dataclass(frozen=True)
class Bounds:
    """The platform's bounds as the optimiser sees them (from
    :class:`cybercarpet.plant.profiles.DriveModel`; ``inf``: unbounded)."""

    v_max_m_s: float = math.inf
    omega_max_rad_s: float = math.inf
    a_max_m_s2: float = math.inf
    eta_max_rad_s2: float = math.inf

    @classmethod
    def of(cls, platform: Any) -> Bounds:
        """The bounds of a :class:`~cybercarpet.plant.profiles.PlatformProfile` (or of a
        profile name); None: unbounded."""
        if platform is None:
            return cls()
        from cybercarpet.plant.profiles import load_platform

        d = load_platform(platform).drives
        return cls(d.v_max_m_s, d.omega_max_rad_s, d.a_max_m_s2, d.eta_max_rad_s2)

    def state_bounds(self) -> tuple[list[float], list[float]]:
        """``(lower, upper)`` of the state ``(x, y, theta, v, omega)``."""
        up = [math.inf, math.inf, math.inf, self.v_max_m_s, self.omega_max_rad_s]
        return [-b for b in up], up

    def input_bounds(self) -> tuple[list[float], list[float]]:
        """``(lower, upper)`` of the input ``(a, eta)``."""
        up = [self.a_max_m_s2, self.eta_max_rad_s2]
        return [-b for b in up], up


def walker_velocity(s: Any, w_virtual: Any, c: Any) -> Any:
    """``Vw = Rot(c - theta) W``: the walker's absolute velocity from its velocity ``W`` in
    virtual-world axes (module doc; ``c = theta + phi``)."""
    ang = c - s[TH]
    cs, sn = ca.cos(ang), ca.sin(ang)
    return ca.vertcat(cs * w_virtual[0] - sn * w_virtual[1], sn * w_virtual[0] + cs * w_virtual[1])


def rhs(s: Any, u: Any, vw: Any) -> Any:
    """The kinematics (module doc; eq. (3) of paper 1, eq. (4) of paper 2) with the walker's
    absolute velocity ``vw``."""
    cth, sth = ca.cos(s[TH]), ca.sin(s[TH])
    return ca.vertcat(
        -s[V] * cth + s[Y] * s[W] + vw[0],
        -s[V] * sth - s[X] * s[W] + vw[1],
        s[W],
        u[0],
        u[1],
    )


def apparent_acceleration(s: Any, u: Any, vw: Any) -> Any:
    """The apparent acceleration of paper 2, Sect. V, in absolute axes (module doc): its
    magnitude is the walker's; ``(acc_x, acc_y)``."""
    cth, sth = ca.cos(s[TH]), ca.sin(s[TH])
    w2 = s[W] * s[W]
    return ca.vertcat(
        u[0] * cth - u[1] * s[Y] + w2 * s[X] - 2.0 * s[W] * vw[1],
        u[0] * sth + u[1] * s[X] + w2 * s[Y] + 2.0 * s[W] * vw[0],
    )


def stage(s: Any, u: Any, vw: Any, omega_weight: float = OMEGA_WEIGHT) -> Any:
    """The cost's integrand, :func:`cybercarpet.analysis.metrics.stage_cost` of the model's
    position, apparent acceleration and turntable rate."""
    acc = apparent_acceleration(s, u, vw)
    return stage_cost(s[X], s[Y], acc[0], acc[1], s[W], omega_weight)


def rk4_step(name: str = "rk4") -> ca.Function:
    """One classical Runge-Kutta step with the input held, as a CasADi function
    ``F(s, u, w_stages, c, h) -> s_next``: ``w_stages`` is ``2 x 4``, the walker's velocity in
    virtual-world axes at the four stages (start, middle, middle, end; see
    :func:`walker_stage_velocities`), ``c = theta + phi``, ``h`` the step [s]."""
    s = ca.SX.sym("s", NX)
    u = ca.SX.sym("u", NU)
    wst = ca.SX.sym("w", 2, 4)
    c = ca.SX.sym("c")
    h = ca.SX.sym("h")

    def f(z: Any, j: int) -> Any:
        return rhs(z, u, walker_velocity(z, wst[:, j], c))

    k1 = f(s, 0)
    k2 = f(s + 0.5 * h * k1, 1)
    k3 = f(s + 0.5 * h * k2, 2)
    k4 = f(s + h * k3, 3)
    nxt = s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function(name, [s, u, wst, c, h], [nxt], ["s", "u", "w", "c", "h"], ["s_next"])


def stage_function(omega_weight: float = OMEGA_WEIGHT, name: str = "stage") -> ca.Function:
    """``L(s, u, w, c) -> l``: :func:`stage` with the walker given by its velocity ``w`` in
    virtual-world axes at the stage's instant; and ``A(s, u, w, c) -> acc`` is
    :func:`apparent_acceleration` alike (the second output)."""
    s = ca.SX.sym("s", NX)
    u = ca.SX.sym("u", NU)
    w = ca.SX.sym("w", 2)
    c = ca.SX.sym("c")
    vw = walker_velocity(s, w, c)
    return ca.Function(name, [s, u, w, c], [stage(s, u, vw, omega_weight),
                                            apparent_acceleration(s, u, vw)],
                       ["s", "u", "w", "c"], ["l", "acc"])  # fmt: skip


def walker_stage_velocities(walker: Walker, dt_s: float, n: int, psi0_rad: float) -> np.ndarray:
    """The walker's velocity ``W`` in virtual-world axes at the four RK4 stages of each of the
    ``n`` steps ``[k dt, (k + 1) dt)``, as the simulator's RK4 meets them: shape ``(n, 2, 4)``.

    The virtual heading ``psi`` (``psi' = Omega_w``, from ``psi0_rad = theta_w - phi`` at
    ``t = 0``) is integrated as the simulator integrates ``theta_w - phi``: by RK4 (Simpson's
    rule, ``Omega_w`` depending on time alone), on the pieces into which a walker segment's
    start splits a step -- so ``psi_k`` at every sample is the simulator's.  Within a step the
    stage values are RK4's -- ``psi_k``, ``psi_k + h/2 Omega(t_k)``, ``psi_k + h/2 Omega(t_k +
    h/2)``, ``psi_k + h Omega(t_k + h/2)`` with the intention of the segment holding ``t_k``:
    exactly the simulator's where no segment starts inside the step; where one does, the
    simulator splits the step and the model's single step differs by that piece's change.
    """
    table = walker.table
    starts = table[:, T0]
    out = np.empty((n, 2, 4))
    intent = np.empty(5)
    psi = float(psi0_rad)
    hint = 0
    h = float(dt_s)
    eps = 1e-9 * h

    def omega_at(i: int, t: float) -> float:
        intention_of(table, i, t, intent)
        return float(intent[2])

    for k in range(n):
        t = k * h
        hint = segment_at(table, t + eps, hint)
        times = (t, t + 0.5 * h, t + 0.5 * h, t + h)
        omegas = []
        for j, tj in enumerate(times):
            intention_of(table, hint, tj, intent)
            omegas.append(float(intent[2]))
            # RK4's stage j of psi' = Omega: psi_k + c_j h Omega(stage j - 1)
            psi_j = psi + (0.0, 0.5 * h, 0.5 * h, h)[j] * (omegas[j - 1] if j else 0.0)
            cp, sp = math.cos(psi_j), math.sin(psi_j)
            out[k, 0, j] = cp * intent[0] - sp * intent[1] + intent[3]
            out[k, 1, j] = sp * intent[0] + cp * intent[1] + intent[4]
        # psi to t_(k+1), piece by piece as the simulator splits the step (Simpson per piece)
        a, i = t, hint
        while True:
            b = float(starts[i + 1]) if i + 1 < starts.size else math.inf
            end = b if b < t + h - eps else t + h
            m = 0.5 * (a + end)
            psi += (end - a) / 6.0 * (omega_at(i, a) + 4.0 * omega_at(i, m) + omega_at(i, end))
            if end == t + h:
                break
            a, i = end, i + 1
    return out

