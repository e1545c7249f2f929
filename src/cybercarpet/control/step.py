"""The one controller step that the simulator, the batch simulator and the live loop call.

Sample instants: the rule is stated once in :mod:`cybercarpet.control.sampling` (the command
computed at ``t_k`` from the measurement of ``t_(k-d)``, held over ``[t_k, t_(k+1))``).  At
velocity level the command is ``(v, omega)``; at acceleration level it is ``(a, eta)``.

The controller's discrete-time parts, the observer (14)-(15) and the integral action, advance
by the interval between measurement times, ``h_k = t_k - t_{k-1}``: the period ``T`` in the
simulator; in the live loop, where ``t_k`` is the time the tracker sample arrived, whatever
really passed.  A measurement whose time does not advance (the same tracker sample used again
by a loop that runs faster than the tracker, or a time that is not finite) leaves them as they
are; a longer interval (a loop that skipped cycles) is one interval of that length.  Without
this, a reused sample would read as a walker standing still while the platform moves, and a
stall of ``n`` periods as a walker ``n`` times faster than she is.

The kernel works on flat float arrays whose layouts are fixed in
:mod:`cybercarpet.control.layout` (re-exported here): parameters ``P_*`` (each law reads its
own block, packed by its specification), controller state ``C_*``, measurement ``M_*``,
outputs ``O_*``.
"""

from __future__ import annotations

import math

import numpy as np

from cybercarpet._jit import kernel, loop_kernel
from cybercarpet.control.laws import (
    backstepping_law_cs,
    cascaded_law,
    decoupling_law_cs,
    decoupling_pi_law_cs,
    feedforward_cs,
    feedforward_rate_cs,
    sign_law_cs,
    smooth_law_cs,
    smooth_law_rate_cs,
)

# the layouts and codes, defined once (numba-free) in cybercarpet.control.layout
from cybercarpet.control.layout import (
    ACC_BACKSTEPPING,
    ACC_CASCADED,
    C_DZON,
    C_INIT,
    C_IX,
    C_IY,
    C_PT,
    C_PTH,
    C_PV,
    C_PW,
    C_PX,
    C_PY,
    C_VHX,
    C_VHY,
    LAW_IOL,
    LAW_IOL_PI,
    LAW_NONE,
    LAW_SGN,
    LAW_SMOOTH,
    LEVEL_ACCELERATION,
    LEVEL_VELOCITY,
    M_T,
    M_TH,
    M_V,
    M_W,
    M_X,
    M_Y,
    N_CSTATE,
    N_MEAS,
    N_OUT,
    N_PARAMS,
    O_CMD0,
    O_CMD1,
    O_DZ,
    O_VFB,
    O_VFF,
    O_VHX,
    O_VHY,
    O_VREF,
    O_WFB,
    O_WFF,
    O_WREF,
    OUT_NAMES,
    P_AC,
    P_ACC,
    P_BETA,
    P_DT,
    P_DZ,
    P_FB,
    P_FF,
    P_KW,
    P_LAW,
    P_LEVEL,
    P_ROFF,
    P_RON,
    P_WFMAX,
    STATUS_OK,
    STATUS_SINGULAR,
)
from cybercarpet.estimation import observer_update

__all__ = [
    "ACC_BACKSTEPPING", "ACC_CASCADED", "LAW_IOL", "LAW_IOL_PI", "LAW_NONE", "LAW_SGN",
    "LAW_SMOOTH", "LEVEL_ACCELERATION", "LEVEL_VELOCITY", "N_CSTATE", "N_MEAS", "N_OUT",
    "N_PARAMS", "OUT_NAMES", "STATUS_OK", "STATUS_SINGULAR", "controller_step", "step_tuples",
]  # fmt: skip


@kernel
def controller_step(p, c, m, out):
    """Compute the command for one sample; update ``c`` in place; return a status code.

    Order: observer (eqs. (14)-(15)), dead zone with hysteresis on the feedback terms
    (Sect. 3.2.1), feedback law, feedforward (13); at acceleration level the cascaded (20)
    or backstepping (16) law on top of the velocity reference ``xi1_d = (v_c, omega_c)``.
    Returns ``STATUS_SINGULAR`` (outputs zeroed) when the decoupling law (4)-(5) meets its
    singularity; never writes a non-finite number for finite inputs.
    """
    x = m[M_X]
    y = m[M_Y]
    th = m[M_TH]
    vm = m[M_V]
    wm = m[M_W]
    t = m[M_T]
    level = int(p[P_LEVEL])
    law = int(p[P_LAW])
    for i in range(N_OUT):
        out[i] = 0.0

    # --- the interval h since the last measurement (module doc) -------------------------
    first = c[C_INIT] == 0.0
    if first:
        c[C_INIT] = 1.0
        c[C_VHX] = 0.0
        c[C_VHY] = 0.0
        c[C_DZON] = 0.0
        c[C_IX] = 0.0
        c[C_IY] = 0.0
        h = p[P_DT]  # the first sample counts for one period in the integral action
        advance = True
    else:
        h = t - c[C_PT]
        advance = h > 0.0 and h < math.inf
        if not advance:
            h = 0.0  # nothing advances: same (or earlier, or non-finite) time
        elif abs(h - p[P_DT]) <= 1e-9 * p[P_DT]:
            h = p[P_DT]  # the nominal period, up to the rounding of t = k T
    # --- observer, eqs. (14)-(15) ------------------------------------------------------
    if advance and not first:
        beta = p[P_BETA] if h == p[P_DT] else math.exp(-p[P_KW] * h)
        if level == LEVEL_ACCELERATION:
            v_bar = 0.5 * (c[C_PV] + vm)
            w_bar = 0.5 * (c[C_PW] + wm)
        else:
            v_bar = vm
            w_bar = wm
        c[C_VHX], c[C_VHY] = observer_update(
            c[C_PX], c[C_PY], c[C_PTH], x, y, th, v_bar, w_bar, h, beta, c[C_VHX], c[C_VHY],
        )  # fmt: skip
    if advance:
        c[C_PX] = x
        c[C_PY] = y
        c[C_PTH] = th
        c[C_PV] = vm
        c[C_PW] = wm
        if math.isfinite(t):
            c[C_PT] = t
    vhx = c[C_VHX]
    vhy = c[C_VHY]
    out[O_VHX] = vhx
    out[O_VHY] = vhy
    if law == LAW_NONE:
        return STATUS_OK
    # cos and sin of the measured theta, once for every law below (laws.py, module doc)
    cth = math.cos(th)
    sth = math.sin(th)

    # --- dead zone with hysteresis, Sect. 3.2.1 (feedback terms only) -----------------
    on = True
    if p[P_DZ] != 0.0:
        r = math.hypot(x, y)  # only here: hypot is a tenth of a batch's time
        on = c[C_DZON] != 0.0
        if on and r < p[P_ROFF]:
            on = False
        elif (not on) and r > p[P_RON]:
            on = True
        c[C_DZON] = 1.0 if on else 0.0
    out[O_DZ] = 1.0 if on else 0.0

    # --- feedback: each law reads its own block p[P_FB:] (its spec's pack()) ----------
    k = p[P_FB]
    vfb = 0.0
    wfb = 0.0
    if on:
        if law == LAW_IOL:
            vfb, wfb, ok = decoupling_law_cs(x, y, cth, sth, k, p[P_FB + 1])
            if not ok:
                return STATUS_SINGULAR
        elif law == LAW_IOL_PI:
            vfb, wfb, ok = decoupling_pi_law_cs(x, y, cth, sth, k, p[P_FB + 1], c[C_IX],
                                                c[C_IY], p[P_FB + 2])  # fmt: skip
            if not ok:
                return STATUS_SINGULAR
            c[C_IX] += h * x
            c[C_IY] += h * y
        elif law == LAW_SGN:
            vfb, wfb = sign_law_cs(x, y, cth, sth, k)
        elif law == LAW_SMOOTH:
            vfb, wfb = smooth_law_cs(x, y, cth, sth, k)

    # --- feedforward, eq. (13) --------------------------------------------------------
    ff = p[P_FF] != 0.0
    vff = 0.0
    wff = 0.0
    if ff:
        vff, wff = feedforward_cs(x, y, cth, sth, vhx, vhy, p[P_WFMAX])
    v_ref = vfb + vff
    w_ref = wfb + wff
    out[O_VFB] = vfb
    out[O_WFB] = wfb
    out[O_VFF] = vff
    out[O_WFF] = wff
    out[O_VREF] = v_ref
    out[O_WREF] = w_ref
    if level == LEVEL_VELOCITY:
        out[O_CMD0] = v_ref
        out[O_CMD1] = w_ref
        return STATUS_OK

    # --- acceleration level, paper 2: analytic xi1_d' with V_w locally constant -------
    wx = vhx if ff else 0.0
    wy = vhy if ff else 0.0
    xd = -vm * cth + y * wm + wx  # eq. (3), with the estimate for V_w
    yd = -vm * sth - x * wm + wy
    vfb_d = 0.0
    wfb_d = 0.0
    if on:
        vfb_d, wfb_d = smooth_law_rate_cs(x, y, cth, sth, xd, yd, wm, k)
    vff_d = 0.0
    wff_d = 0.0
    if ff:
        vff_d, wff_d = feedforward_rate_cs(x, y, cth, sth, xd, yd, wm, vhx, vhy,
                                           p[P_WFMAX])  # fmt: skip
    if int(p[P_ACC]) == ACC_BACKSTEPPING:
        a, eta = backstepping_law_cs(x, y, cth, sth, vm, wm, v_ref, w_ref, vfb_d + vff_d,
                                     wfb_d + wff_d, p[P_AC], p[P_AC + 1])  # fmt: skip
    else:
        a, eta = cascaded_law(vm, wm, v_ref, w_ref, vfb_d + vff_d, wfb_d + wff_d, p[P_AC],
                              p[P_AC + 1])  # fmt: skip
    out[O_CMD0] = a
    out[O_CMD1] = eta
    return STATUS_OK


@kernel
def _as_tuple11(a):
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10])


@kernel
def _as_tuple12(a):
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11])


@loop_kernel
def step_tuples(p, c, m):
    """:func:`controller_step` on plain tuples: state ``c`` (12 floats) and measurement
    ``m`` (6 floats) in, ``(status, new_state, outputs)`` out as tuples of floats.  This is
    the live loop's call: one dispatch and no array crosses the Python boundary."""
    cc = np.empty(N_CSTATE)
    for i in range(N_CSTATE):
        cc[i] = c[i]
    mm = np.empty(N_MEAS)
    for i in range(N_MEAS):
        mm[i] = m[i]
    out = np.empty(N_OUT)
    status = controller_step(p, cc, mm, out)
    return status, _as_tuple12(cc), _as_tuple11(out)
