"""The one controller step that the simulator, the batch simulator and the live loop call.

Sample instants (one place for this rule): the command computed at ``t_k`` uses the
measurement taken at ``t_k`` and is held (zero-order hold) over ``[t_k, t_{k+1})``.  At
velocity level the command is ``(v, omega)``; at acceleration level it is ``(a, eta)``.

The controller's discrete-time parts, the observer (14)-(15) and the integral action, advance
by the interval between measurement times, ``h_k = t_k - t_{k-1}``: the period ``T`` in the
simulator; in the live loop, where ``t_k`` is the time the tracker sample arrived, whatever
really passed.  A measurement whose time does not advance (the same tracker sample used again
by a loop that runs faster than the tracker, or a time that is not finite) leaves them as they
are; a longer interval (a loop that skipped cycles) is one interval of that length.  Without
this, a reused sample would read as a walker standing still while the platform moves, and a
stall of ``n`` periods as a walker ``n`` times faster than she is.

The kernel works on flat float arrays whose layouts are fixed here:

* ``p`` parameters (``P_*``), packed once by :class:`cybercarpet.control.Controller`;
* ``c`` controller state (``C_*``), updated in place;
* ``m`` measurement (``M_*``): time, walker position, turntable angle, platform velocities;
* ``out`` outputs (``O_*``): command and its parts.
"""

from __future__ import annotations

import math

import numpy as np

from cybercarpet._jit import kernel, loop_kernel
from cybercarpet.control.laws import (
    backstepping_law,
    cascaded_law,
    decoupling_law,
    decoupling_pi_law,
    feedforward,
    feedforward_rate,
    sign_law,
    smooth_law,
    smooth_law_rate,
)
from cybercarpet.estimation import observer_update

# law identifiers
LAW_NONE, LAW_IOL, LAW_IOL_PI, LAW_SGN, LAW_SMOOTH = range(5)
LEVEL_VELOCITY, LEVEL_ACCELERATION = 0, 1
ACC_CASCADED, ACC_BACKSTEPPING = 0, 1

# parameter layout
(
    P_LAW, P_K, P_KI, P_DZ, P_ROFF, P_RON, P_FF, P_KW, P_WFMAX,
    P_LEVEL, P_ACC, P_K1, P_K2, P_DT, P_BETA, P_TOL,
) = range(16)  # fmt: skip
N_PARAMS = 16

# controller state layout (the fields of controllers.ControllerState, in this order)
C_INIT, C_PX, C_PY, C_PTH, C_PV, C_PW, C_VHX, C_VHY, C_DZON, C_IX, C_IY, C_PT = range(12)
N_CSTATE = 12

# measurement layout
M_T, M_X, M_Y, M_TH, M_V, M_W = range(6)
N_MEAS = 6

# output layout
O_CMD0, O_CMD1, O_VFB, O_WFB, O_VFF, O_WFF, O_VREF, O_WREF, O_VHX, O_VHY, O_DZ = range(11)
N_OUT = 11
OUT_NAMES = (
    "cmd0", "cmd1", "v_fb", "omega_fb", "v_ff", "omega_ff", "v_ref", "omega_ref",
    "vw_hat_x", "vw_hat_y", "deadzone_on",
)  # fmt: skip

STATUS_OK = 0
STATUS_SINGULAR = 1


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

    # --- dead zone with hysteresis, Sect. 3.2.1 (feedback terms only) -----------------
    r = math.hypot(x, y)
    on = True
    if p[P_DZ] != 0.0:
        on = c[C_DZON] != 0.0
        if on and r < p[P_ROFF]:
            on = False
        elif (not on) and r > p[P_RON]:
            on = True
        c[C_DZON] = 1.0 if on else 0.0
    out[O_DZ] = 1.0 if on else 0.0

    # --- feedback ---------------------------------------------------------------------
    k = p[P_K]
    vfb = 0.0
    wfb = 0.0
    if on:
        if law == LAW_IOL:
            vfb, wfb, ok = decoupling_law(x, y, th, k, p[P_TOL])
            if not ok:
                return STATUS_SINGULAR
        elif law == LAW_IOL_PI:
            vfb, wfb, ok = decoupling_pi_law(x, y, th, k, p[P_KI], c[C_IX], c[C_IY], p[P_TOL])
            if not ok:
                return STATUS_SINGULAR
            c[C_IX] += h * x
            c[C_IY] += h * y
        elif law == LAW_SGN:
            vfb, wfb = sign_law(x, y, th, k)
        else:
            vfb, wfb = smooth_law(x, y, th, k)

    # --- feedforward, eq. (13) --------------------------------------------------------
    ff = p[P_FF] != 0.0
    vff = 0.0
    wff = 0.0
    if ff:
        vff, wff = feedforward(x, y, th, vhx, vhy, p[P_WFMAX])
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
    cth = math.cos(th)
    sth = math.sin(th)
    xd = -vm * cth + y * wm + wx  # eq. (3), with the estimate for V_w
    yd = -vm * sth - x * wm + wy
    vfb_d = 0.0
    wfb_d = 0.0
    if on:
        vfb_d, wfb_d = smooth_law_rate(x, y, th, xd, yd, wm, k)
    vff_d = 0.0
    wff_d = 0.0
    if ff:
        vff_d, wff_d = feedforward_rate(x, y, th, xd, yd, wm, vhx, vhy, p[P_WFMAX])
    if int(p[P_ACC]) == ACC_BACKSTEPPING:
        a, eta = backstepping_law(
            x, y, th, vm, wm, v_ref, w_ref, vfb_d + vff_d, wfb_d + wff_d, p[P_K1], p[P_K2]
        )
    else:
        a, eta = cascaded_law(vm, wm, v_ref, w_ref, vfb_d + vff_d, wfb_d + wff_d, p[P_K1], p[P_K2])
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
