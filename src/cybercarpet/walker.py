"""The walker's intention, and how it becomes the absolute ``V_w`` and ``Omega_w`` of eq. (3).

The intention lives in the virtual world (``../shared/papers/README.md``).  It is a table of
time segments; on segment ``i``, starting at ``t_i``, with ``tau = t - t_i``, each quantity is
a quadratic in ``tau``::

    u_fwd(t)  = uf0 + uf1 tau + uf2 tau^2     forward speed in the walker's frame    m/s
    u_lat(t)  = ul0 + ul1 tau + ul2 tau^2     lateral speed, walker's frame, left +  m/s
    Omega_w(t) = om0 + om1 tau + om2 tau^2    turn rate                              rad/s
    vx(t)     = vx0 + vx1 tau + vx2 tau^2     velocity given in virtual-world axes   m/s
    vy(t)     = vy0 + vy1 tau + vy2 tau^2

The quadratic terms serve the gait model (:mod:`cybercarpet.gait`: oscillations as dense
quadratic pieces) and spline-interpolated recorded paths (a cubic position has a quadratic
velocity, so the table holds it exactly); the papers' scenarios leave them 0.  Inside a
segment the intention is smooth, so the simulator's RK4 keeps its fourth order.

The absolute walker velocity is (README of the papers)::

    V_w = Rot(theta_w) [u_fwd, u_lat] + Rot(phi) [vx, vy]

with ``phi`` the orientation of the virtual-world frame (``model.PHI``).  The body-frame part
serves scripted walks (the square, circles), the virtual-axes part serves recorded paths.
The last segment lasts forever.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cybercarpet._jit import kernel

# segment table columns: the linear ones first (the layout of the papers' scenarios), then
# the quadratic coefficients
T0, UF0, UF1, UL0, UL1, OM0, OM1, VX0, VX1, VY0, VY1 = range(11)
UF2, UL2, OM2, VX2, VY2 = range(11, 16)
N_SEG_COLS = 16


@kernel
def segment_at(seg, t, hint=0):
    """Index of the segment that holds time ``t`` (segments are right-continuous), searched
    from ``hint`` (the previous index: in a simulation time only moves forward)."""
    n = seg.shape[0]
    i = min(max(hint, 0), n - 1)
    while i + 1 < n and seg[i + 1, T0] <= t:
        i += 1
    while i > 0 and seg[i, T0] > t:
        i -= 1
    return i


@kernel
def intention_values(seg, i, t):
    """Segment ``i`` at time ``t`` as the tuple ``(u_fwd, u_lat, Omega_w, vx, vy)`` (the
    simulator's integrator keeps it in registers)."""
    tau = t - seg[i, T0]
    # Horner form c0 + tau (c1 + tau c2): with c2 = 0 exactly the linear c0 + c1 tau
    return (
        seg[i, UF0] + tau * (seg[i, UF1] + tau * seg[i, UF2]),
        seg[i, UL0] + tau * (seg[i, UL1] + tau * seg[i, UL2]),
        seg[i, OM0] + tau * (seg[i, OM1] + tau * seg[i, OM2]),
        seg[i, VX0] + tau * (seg[i, VX1] + tau * seg[i, VX2]),
        seg[i, VY0] + tau * (seg[i, VY1] + tau * seg[i, VY2]),
    )


@kernel
def intention_of(seg, i, t, out):
    """Evaluate segment ``i`` at time ``t``; ``out = [u_fwd, u_lat, Omega_w, vx, vy]``."""
    out[0], out[1], out[2], out[3], out[4] = intention_values(seg, i, t)


@kernel
def intention_at(seg, t, out, hint=0):
    """Evaluate the segment table at time ``t`` into ``out``; returns the segment index."""
    i = segment_at(seg, t, hint)
    intention_of(seg, i, t, out)
    return i


@kernel
def absolute_velocity(intent, theta_w, phi):
    """``V_w = Rot(theta_w) [u_fwd, u_lat] + Rot(phi) [vx, vy]``; returns ``(V_w,x, V_w,y)``."""
    return absolute_velocity_cs(
        intent, math.cos(theta_w), math.sin(theta_w), math.cos(phi), math.sin(phi)
    )


@kernel
def absolute_velocity_cs(intent, cw, sw, cp, sp):
    """:func:`absolute_velocity` given the cosines and sines of ``theta_w`` and ``phi``."""
    vwx = cw * intent[0] - sw * intent[1] + cp * intent[3] - sp * intent[4]
    vwy = sw * intent[0] + cw * intent[1] + sp * intent[3] + cp * intent[4]
    return vwx, vwy


@dataclass(frozen=True)
class Segment:
    """One segment of intention (see the module docstring); SI units.  ``*_rate_*`` are the
    linear coefficients (``c1``), ``*_quad_*`` the quadratic ones (``c2``), all 0 by default."""

    t0_s: float
    u_fwd_m_s: float = 0.0
    u_fwd_rate_m_s2: float = 0.0
    u_lat_m_s: float = 0.0
    u_lat_rate_m_s2: float = 0.0
    turn_rad_s: float = 0.0
    turn_rate_rad_s2: float = 0.0
    vx_m_s: float = 0.0
    vx_rate_m_s2: float = 0.0
    vy_m_s: float = 0.0
    vy_rate_m_s2: float = 0.0
    u_fwd_quad_m_s3: float = 0.0
    u_lat_quad_m_s3: float = 0.0
    turn_quad_rad_s3: float = 0.0
    vx_quad_m_s3: float = 0.0
    vy_quad_m_s3: float = 0.0


@dataclass(frozen=True)
class Walker:
    """A walker's intention over time: a validated, immutable segment table.

    ``table`` is an ``(n, 16)`` float array (columns as in the module docstring), with
    strictly increasing start times, the first at 0 s.
    """

    name: str
    table: np.ndarray = field(repr=False)
    duration_s: float = 10.0
    description: str = ""

    def __post_init__(self) -> None:
        tab = np.ascontiguousarray(np.asarray(self.table, dtype=np.float64))
        if tab.ndim != 2 or tab.shape[1] != N_SEG_COLS or tab.shape[0] < 1:
            raise ValueError(f"walker {self.name!r}: table must have shape (n >= 1, {N_SEG_COLS})")
        if not np.all(np.isfinite(tab)):
            raise ValueError(f"walker {self.name!r}: table holds non-finite values")
        if tab[0, T0] != 0.0 or np.any(np.diff(tab[:, T0]) <= 0.0):
            raise ValueError(
                f"walker {self.name!r}: segment start times must start at 0 and increase"
            )
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"walker {self.name!r}: duration_s must be > 0, got {self.duration_s}")
        tab.setflags(write=False)
        object.__setattr__(self, "table", tab)

    @classmethod
    def from_segments(
        cls, name: str, segments: list[Segment], duration_s: float, description: str = ""
    ) -> Walker:
        rows = [
            [
                s.t0_s,
                s.u_fwd_m_s,
                s.u_fwd_rate_m_s2,
                s.u_lat_m_s,
                s.u_lat_rate_m_s2,
                s.turn_rad_s,
                s.turn_rate_rad_s2,
                s.vx_m_s,
                s.vx_rate_m_s2,
                s.vy_m_s,
                s.vy_rate_m_s2,
                s.u_fwd_quad_m_s3,
                s.u_lat_quad_m_s3,
                s.turn_quad_rad_s3,
                s.vx_quad_m_s3,
                s.vy_quad_m_s3,
            ]
            for s in segments
        ]
        return cls(name, np.array(rows, dtype=np.float64), duration_s, description)

    def at(self, t_s: float) -> dict[str, float]:
        """The intention at ``t_s``: forward, lateral and turn rates, virtual-axes velocity."""
        out = np.empty(5)
        intention_at(self.table, float(t_s), out)
        return dict(zip(("u_fwd", "u_lat", "omega_w", "vx", "vy"), out.tolist(), strict=True))
