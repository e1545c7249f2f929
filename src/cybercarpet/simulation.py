"""Sampled-data simulation of the closed loop: sample, delay, compute, hold, integrate.

The loop follows the sampling rule of :mod:`cybercarpet.control.sampling`: at each sample
``t_k = k T`` (``T = 1 / controller.rate_hz``) the state is measured, the controller sees the
measurement of ``t_(k-d)`` (``d = delay_cycles``, default 0: the measurement of ``t_k``, as in
the papers) and computes a command that is held over ``[t_k, t_{k+1})``; before ``t_d`` there
is no command (zero velocity, or zero acceleration).  Between samples the plant is integrated
with fixed-step classical Runge-Kutta (``substeps`` steps per sample, default 1): the held
input is a constant of each step, the walker's intention is evaluated at the stage times,
and a step is split where the intention's segment changes, so the global error is fourth
order in the step (tested).  Everything is deterministic.

One compiled loop, :func:`_closed_loop`, serves the single run (with a record of every
sample), the batch run (many independent loops in parallel, metrics only) and, one sample
per call, a controller that is not compiled (stepped from Python, same arithmetic).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np

from cybercarpet import model as _m
from cybercarpet._files import atomic_open
from cybercarpet._jit import batch_kernel, kernel, loop_kernel
from cybercarpet.analysis.metrics import DEFAULT_THRESHOLDS, Thresholds, felt_metrics
from cybercarpet.control import step as _k
from cybercarpet.control.controllers import Controller, singular_message
from cybercarpet.control.interface import Measurement, SingularityError, StepController
from cybercarpet.control.sampling import (
    LIVE_DELAY_CYCLES,
    SIMULATION_DELAY_CYCLES,
    DelayLine,
    check_delay_cycles,
)
from cybercarpet.limits import MAX_SAMPLES, MAX_STEPS, PLAUSIBLE, PlausibleLimits
from cybercarpet.plant import drives as _pd
from cybercarpet.plant import sensing as _ps
from cybercarpet.plant.profiles import IDEAL, PlatformProfile, load_platform
from cybercarpet.walker import (
    T0,
    Walker,
    absolute_velocity_cs,
    intention_values,
    segment_at,
)

#: Names of the recorded time series, in column order (SI units; see the README).
CHANNELS = (
    "t", "x", "y", "theta", "theta_w", "v", "omega", "a", "eta",
    "v_ref", "omega_ref", "v_fb", "omega_fb", "v_ff", "omega_ff",
    "vw_hat_x", "vw_hat_y", "vw_x", "vw_y", "omega_w", "u_fwd", "u_lat",
    "virtual_x", "virtual_y", "virtual_heading", "deadzone_on",
    "acc_in_xw", "acc_in_yw", "acc_cen_xw", "acc_cen_yw", "acc_cor_xw", "acc_cor_yw",
    "acc_xw", "acc_yw", "ox", "oy", "phi",
    "v_sp", "omega_sp", "limited", "x_meas", "y_meas",
)  # fmt: skip
N_CHANNELS = len(CHANNELS)
X_MEAS = CHANNELS.index("x_meas")
Y_MEAS = CHANNELS.index("y_meas")

# metrics accumulated inside the loop
(
    MT_MAX_R, MT_PEAK_V, MT_PEAK_W, MT_PEAK_A, MT_PEAK_ETA, MT_PEAK_APP, MT_STATUS, MT_SAMPLES,
    MT_LIMITED, MT_ACCEPTED, MT_REJECTED,
) = range(11)  # fmt: skip
N_METRICS = 11
# metrics[MT_STATUS]: why a run stopped early
STATUS_RAN, STATUS_SINGULAR, STATUS_DIVERGED = 0.0, 1.0, 2.0


@kernel
def _stage(seg, i_seg, t, q, a, eta, cth, sth, cw, sw, cp, sp):
    """The plant's right-hand side at stage state ``q`` (a tuple in the layout of
    :mod:`cybercarpet.model`; time ``t``, walker segment ``i_seg``), given the cosines and
    sines of its theta, theta_w and phi."""
    intent = intention_values(seg, i_seg, t)
    vwx, vwy = absolute_velocity_cs(intent, cw, sw, cp, sp)
    return _m.derivative_values(q, cth, sth, a, eta, vwx, vwy, intent[2])


@kernel
def _rotated_stage(seg, i_seg, t, q, s, tr, a, eta):
    """:func:`_stage` at ``q``, with the cosines and sines rotated from those of the step's
    start state ``s`` (``tr``: cos/sin of its theta, theta_w, phi) by the increments."""
    cth, sth = _m.rotate_cs(tr[0], tr[1], q[_m.THETA] - s[_m.THETA])
    cw, sw = _m.rotate_cs(tr[2], tr[3], q[_m.THETA_W] - s[_m.THETA_W])
    cp, sp = _m.rotate_cs(tr[4], tr[5], q[_m.PHI] - s[_m.PHI])
    return _stage(seg, i_seg, t, q, a, eta, cth, sth, cw, sw, cp, sp)


@kernel
def _axpy(s, c, k):
    """``s + c k`` for two 9-tuples (an RK4 stage state)."""
    return (
        s[0] + c * k[0], s[1] + c * k[1], s[2] + c * k[2], s[3] + c * k[3], s[4] + c * k[4],
        s[5] + c * k[5], s[6] + c * k[6], s[7] + c * k[7], s[8] + c * k[8],
    )  # fmt: skip


@kernel
def _set_trig(s, trig):
    """cos/sin of theta, theta_w and phi of state ``s``, computed once per step."""
    trig[0] = math.cos(s[_m.THETA])
    trig[1] = math.sin(s[_m.THETA])
    trig[2] = math.cos(s[_m.THETA_W])
    trig[3] = math.sin(s[_m.THETA_W])
    trig[4] = math.cos(s[_m.PHI])
    trig[5] = math.sin(s[_m.PHI])


@kernel
def _rk4(seg, i_seg, t, h, s, trig, a, eta):
    """One classical Runge-Kutta step of the held-input plant from ``t`` to ``t + h``, within
    walker segment ``i_seg``; ``trig`` holds the cosines and sines of ``s`` on entry and is
    updated on exit.

    The stages live in tuples, i.e. in registers: written through arrays, every store of a
    stage would force the compiler to reload the others (it cannot tell the arrays apart),
    which cost a third of the batch's time."""
    s0 = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
    tr = (trig[0], trig[1], trig[2], trig[3], trig[4], trig[5])
    hh = 0.5 * h
    # stage 1 at s itself: its cosines and sines are tr (a rotation by 0 is the identity)
    k1 = _stage(seg, i_seg, t, s0, a, eta, tr[0], tr[1], tr[2], tr[3], tr[4], tr[5])
    k2 = _rotated_stage(seg, i_seg, t + hh, _axpy(s0, hh, k1), s0, tr, a, eta)
    k3 = _rotated_stage(seg, i_seg, t + hh, _axpy(s0, hh, k2), s0, tr, a, eta)
    k4 = _rotated_stage(seg, i_seg, t + h, _axpy(s0, h, k3), s0, tr, a, eta)
    d = _increment(h / 6.0, k1, k2, k3, k4)
    (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8]) = (
        s0[0] + d[0], s0[1] + d[1], s0[2] + d[2], s0[3] + d[3], s0[4] + d[4], s0[5] + d[5],
        s0[6] + d[6], s0[7] + d[7], s0[8] + d[8],
    )  # fmt: skip
    # rotate the cosines and sines by the step's increments (exact series, see rotate_cs)
    trig[0], trig[1] = _m.rotate_cs(tr[0], tr[1], d[_m.THETA])
    trig[2], trig[3] = _m.rotate_cs(tr[2], tr[3], d[_m.THETA_W])
    trig[4], trig[5] = _m.rotate_cs(tr[4], tr[5], d[_m.PHI])


@kernel
def _increment(h6, k1, k2, k3, k4):
    """The RK4 increment ``h / 6 (k1 + 2 k2 + 2 k3 + k4)`` of 9-tuples (``h6 = h / 6``)."""
    return (
        h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
        h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
        h6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
    )


@kernel
def _integrate(seg, t0, t1, s, trig, a, eta, hint):
    """Integrate from ``t0`` to ``t1`` with one RK4 step, split at any walker-segment
    boundary inside the interval (the intention is smooth within a segment, so every
    piece keeps RK4's fourth order).  Returns the segment hint for the next call."""
    eps = 1e-9 * (t1 - t0)
    n = seg.shape[0]
    t = t0
    while True:
        hint = segment_at(seg, t + eps, hint)
        t_next = seg[hint + 1, T0] if hint + 1 < n else math.inf
        if t_next < t1 - eps:
            _rk4(seg, hint, t, t_next - t, s, trig, a, eta)
            t = t_next
        else:
            _rk4(seg, hint, t, t1 - t, s, trig, a, eta)
            return hint


@kernel
def _max_hypot(m, x, y):
    """``max(m, hypot(x, y))`` for ``m >= 0`` and finite ``x, y``, exactly, calling
    ``hypot`` (a tenth of a batch's time when called every sample) only where it can exceed
    ``m``: ``x^2 + y^2`` in floating point is within a few ulp of the true square, so below
    ``m^2 (1 - 1e-12)`` the rounded ``hypot`` cannot exceed ``m``.  For ``m < 1e-150`` (where
    the squares may underflow) it is always called; where ``m^2`` overflows, ``x^2 + y^2``
    overflows first if ``hypot(x, y) > m``."""
    if m < 1e-150 or x * x + y * y >= m * m * (1.0 - 1e-12):
        return max(m, math.hypot(x, y))
    return m


@kernel
def _peaks_of(metrics):
    """The metrics :func:`_observe` updates, as a tuple: ``metrics[MT_MAX_R:MT_PEAK_APP +
    1]`` and ``metrics[MT_LIMITED]``."""
    return (metrics[MT_MAX_R], metrics[MT_PEAK_V], metrics[MT_PEAK_W], metrics[MT_PEAK_A],
            metrics[MT_PEAK_ETA], metrics[MT_PEAK_APP], metrics[MT_LIMITED])  # fmt: skip


@kernel
def _set_peaks(metrics, peaks):
    """Write the tuple of :func:`_peaks_of` back into ``metrics``."""
    (metrics[MT_MAX_R], metrics[MT_PEAK_V], metrics[MT_PEAK_W], metrics[MT_PEAK_A],
     metrics[MT_PEAK_ETA], metrics[MT_PEAK_APP], metrics[MT_LIMITED]) = peaks  # fmt: skip


@kernel
def _observe(t, x, y, th, v, w, trig, seg, hint, a, eta, peaks, limited):
    """What sample ``t_k`` shows, state ``(x, y, theta, v, omega)`` at ``t_k`` (``trig`` the
    cosines and sines of its angles) and the acceleration ``(a, eta)`` delivered over
    ``[t_k, t_(k+1))``: the walker's intention at ``t_k``, the apparent accelerations (paper
    2, Sect. V) and the run's metrics ``peaks`` (:func:`_peaks_of`) updated.  Returns
    ``(hint, finite, peaks, felt)``: ``finite`` is False (``peaks`` as they were) when the
    state, the command or what the walker feels stopped being finite; ``felt`` is what
    :func:`_record` records of the sample.

    Scalars and tuples in, tuples out, and the recording a kernel of its own, called only
    when there is a record: numba keeps an atomic reference count in and out on every array
    a kernel takes, at every sample (its pruning of them fails on these kernels)."""
    hint = segment_at(seg, t, hint)
    intent = intention_values(seg, hint, t)
    cw = trig[2]
    sw = trig[3]
    vwx, vwy = absolute_velocity_cs(intent, cw, sw, trig[4], trig[5])
    u_fwd = cw * vwx + sw * vwy
    u_lat = -sw * vwx + cw * vwy
    app = _m.apparent_acceleration_values(
        x, y, trig[0], trig[1], cw, sw, w, a, eta, u_fwd, u_lat
    )
    acc_x = app[0] + app[2] + app[4]
    acc_y = app[1] + app[3] + app[5]
    felt = (intent[2], vwx, vwy, u_fwd, u_lat, app, acc_x, acc_y)
    # divergence: the state, the command and what the walker feels must stay finite
    if not (
        math.isfinite(x) and math.isfinite(y) and math.isfinite(th) and math.isfinite(v)
        and math.isfinite(w) and math.isfinite(a) and math.isfinite(eta)
        and math.isfinite(acc_x) and math.isfinite(acc_y)
    ):  # fmt: skip
        return hint, False, peaks, felt
    max_r, pk_v, pk_w, pk_a, pk_eta, pk_app, n_limited = peaks
    peaks = (
        _max_hypot(max_r, x, y),
        max(pk_v, abs(v)),
        max(pk_w, abs(w)),
        max(pk_a, abs(a)),
        max(pk_eta, abs(eta)),
        _max_hypot(pk_app, acc_x, acc_y),
        n_limited + limited,
    )
    return hint, True, peaks, felt


@kernel
def _record(k, t, s, out, felt, a, eta, v_sp, w_sp, limited, x_meas, y_meas, rec, sel, row):
    """Row ``k`` of ``rec``: the channels ``sel`` (indices into :data:`CHANNELS`) of sample
    ``t_k``, ``felt`` as :func:`_observe` returned it (``row`` is scratch of
    ``N_CHANNELS``)."""
    omega_w, vwx, vwy, u_fwd, u_lat, app, acc_x, acc_y = felt
    vx, vy, vh = _m.virtual_pose(s)
    row[0] = t
    row[1] = s[_m.X]
    row[2] = s[_m.Y]
    row[3] = s[_m.THETA]
    row[4] = s[_m.THETA_W]
    row[5] = s[_m.V]
    row[6] = s[_m.OMEGA]
    row[7] = a
    row[8] = eta
    row[9] = out[_k.O_VREF]
    row[10] = out[_k.O_WREF]
    row[11] = out[_k.O_VFB]
    row[12] = out[_k.O_WFB]
    row[13] = out[_k.O_VFF]
    row[14] = out[_k.O_WFF]
    row[15] = out[_k.O_VHX]
    row[16] = out[_k.O_VHY]
    row[17] = vwx
    row[18] = vwy
    row[19] = omega_w
    row[20] = u_fwd
    row[21] = u_lat
    row[22] = vx
    row[23] = vy
    row[24] = vh
    row[25] = out[_k.O_DZ]
    row[26], row[27], row[28], row[29], row[30], row[31] = app
    row[32] = acc_x
    row[33] = acc_y
    row[34] = s[_m.OX]
    row[35] = s[_m.OY]
    row[36] = s[_m.PHI]
    row[37] = v_sp
    row[38] = w_sp
    row[39] = limited
    row[40] = x_meas
    row[41] = y_meas
    dst = rec[k]
    for i in range(sel.shape[0]):
        dst[i] = row[sel[i]]


@loop_kernel
def _closed_loop(p, c, s, seg, n_steps, substeps, delay, rec, sel, metrics, trig, hint_io,
                 k_begin, k_end, given):  # fmt: skip
    """Run the samples ``k_begin .. k_end - 1`` of ``t_0 .. t_N`` (``N = n_steps``): at each,
    the command, held over ``[t_k, t_(k+1))``, then the plant integrated to ``t_(k+1)``;
    ``s``, ``c``, ``trig`` (cos/sin of ``s``) and ``hint_io[0]`` (the walker segment) are
    updated in place, so a run may be split into calls.

    The command comes from the compiled controller ``p, c`` stepped on the measurement of
    ``t_(k - delay)`` (none, i.e. zero, before ``t_delay``; a compiled run is one call from
    ``k_begin = 0``) -- or, when ``given`` has ``N_OUT`` entries, it is ``given`` (a
    controller stepped from Python computed it for the one sample ``k_begin``; then ``p``
    only supplies ``P_DT`` and ``P_LEVEL``).
    Records row ``k`` into ``rec`` when it has rows.  Returns -1, or the index of the sample
    at which the run stopped, with ``metrics[MT_STATUS]`` saying why: ``STATUS_SINGULAR``
    (the controller reported its singularity) or ``STATUS_DIVERGED`` (the state, the command
    or the apparent acceleration stopped being finite; rows before ``k`` are recorded).
    """
    dt = p[_k.P_DT]
    h = dt / substeps
    level = int(p[_k.P_LEVEL])
    nbuf = delay + 1  # ring of the last delay + 1 measurements (sampling rule, step 2)
    mbuf = np.empty((nbuf, _k.N_MEAS))
    out = np.empty(_k.N_OUT)
    row = np.empty(N_CHANNELS)
    compiled = given.shape[0] != _k.N_OUT
    if not compiled:
        out = given
    if k_begin == 0:
        _set_trig(s, trig)
        hint_io[0] = 0
    hint = hint_io[0]
    peaks = _peaks_of(metrics)  # in registers during the run, written back at its end
    jk = k_begin % nbuf  # the ring's slot of t_k, advanced without an integer division
    for k in range(k_begin, k_end):
        t = k * dt
        jd = jk + 1 if jk + 1 < nbuf else 0  # the slot of t_(k - delay): (k - delay) % nbuf
        if compiled:
            mbuf[jk, _k.M_T] = t
            mbuf[jk, _k.M_X] = s[_m.X]
            mbuf[jk, _k.M_Y] = s[_m.Y]
            mbuf[jk, _k.M_TH] = s[_m.THETA]
            mbuf[jk, _k.M_V] = s[_m.V]
            mbuf[jk, _k.M_W] = s[_m.OMEGA]
            if k >= delay:
                if _k.controller_step(p, c, mbuf[jd], out) != _k.STATUS_OK:
                    _set_peaks(metrics, peaks)
                    metrics[MT_STATUS] = STATUS_SINGULAR
                    metrics[MT_SAMPLES] = k
                    return k
            else:
                for i in range(_k.N_OUT):
                    out[i] = 0.0  # no command yet
        if level == _k.LEVEL_VELOCITY:
            # the held velocity steps to the command; the acceleration a drive would need
            # to make that step within one sample is reported as (a, eta)
            a = (out[_k.O_CMD0] - s[_m.V]) / dt
            eta = (out[_k.O_CMD1] - s[_m.OMEGA]) / dt
            s[_m.V] = out[_k.O_CMD0]
            s[_m.OMEGA] = out[_k.O_CMD1]
            a_plant = 0.0
            eta_plant = 0.0
            v_sp = s[_m.V]  # the set-point is the command
            w_sp = s[_m.OMEGA]
        else:
            a = out[_k.O_CMD0]
            eta = out[_k.O_CMD1]
            a_plant = a
            eta_plant = eta
            v_sp = s[_m.V] + a * dt  # sampling rule, step 5
            w_sp = s[_m.OMEGA] + eta * dt
        if compiled and k >= delay:
            xm = mbuf[jd, _k.M_X]
            ym = mbuf[jd, _k.M_Y]
        else:
            xm = math.nan  # none yet, or (stepped from Python) filled in by the caller
            ym = math.nan
        hint, finite, peaks, felt = _observe(t, s[_m.X], s[_m.Y], s[_m.THETA], s[_m.V],
                                             s[_m.OMEGA], trig, seg, hint, a, eta, peaks, 0.0)
        if not finite:
            _set_peaks(metrics, peaks)
            metrics[MT_STATUS] = STATUS_DIVERGED
            metrics[MT_SAMPLES] = k
            hint_io[0] = hint
            return k
        if rec.shape[0] > 0:
            _record(k, t, s, out, felt, a, eta, v_sp, w_sp, 0.0, xm, ym, rec, sel, row)
        if k < n_steps:
            for j in range(substeps):
                hint = _integrate(seg, t + j * h, t + (j + 1) * h, s, trig, a_plant, eta_plant,
                                  hint)  # fmt: skip
        jk = jd
    hint_io[0] = hint
    _set_peaks(metrics, peaks)
    metrics[MT_SAMPLES] = k_end
    return -1


# --- the closed loop on a platform profile (plant/: drives and tracker as they are) ----------

# the scalars a run on a platform keeps from one cycle to the next (``ws``)
(
    W_JNEXT, W_JHAND, W_HAS_LAST, W_LAST_X, W_LAST_Y, W_LAST_REC, W_V_SENT, W_W_SENT,
) = range(8)  # fmt: skip
W_MEAS = 8  # the measurement paired last: N_MEAS slots, then its valid flag
N_WORK = W_MEAS + _k.N_MEAS + 1
# the sensing parameters (``sp``)
SP_TS, SP_OFF_FWD, SP_OFF_LAT, SP_MAX_AGE, SP_RADIUS, SP_MAX_SPEED, SP_TOL = range(7)
N_SENSE = 7
# one captured sample (rows of the ring ``cap``)
CP_X, CP_Y, CP_TAKEN, CP_RECEIVED = range(4)
# the phases of _plant_loop
PH_ALL, PH_SENSE, PH_ACT = 0, 1, 2


@kernel
def _capture(j, tau, s, trig, sp, draws, cap):
    """Sample ``j`` of the tracker, taken at ``tau`` from state ``s`` (``trig`` its cosines
    and sines): the tracked point plus its drawn error, and when it can be used
    (:mod:`cybercarpet.plant.sensing`)."""
    cw = trig[2]
    sw = trig[3]
    fwd = sp[SP_OFF_FWD]
    lat = sp[SP_OFF_LAT]
    r = j % cap.shape[0]
    cap[r, CP_X] = s[_m.X] + cw * fwd - sw * lat + draws[j, _ps.D_DX]
    cap[r, CP_Y] = s[_m.Y] + sw * fwd + cw * lat + draws[j, _ps.D_DY]
    cap[r, CP_TAKEN] = tau
    cap[r, CP_RECEIVED] = tau + draws[j, _ps.D_DELAY]  # NaN: dropped, never arrives


@kernel
def _capture_at(t, eps, s, trig, sp, draws, cap, ws):
    """Take every sample due at ``t`` (``tau_j <= t + eps``) from the state at ``t``."""
    j = int(ws[W_JNEXT])
    while j < draws.shape[0] and j * sp[SP_TS] <= t + eps:
        _capture(j, j * sp[SP_TS], s, trig, sp, draws, cap)
        j += 1
    ws[W_JNEXT] = j


@kernel
def _integrate_sensed(seg, t0, t1, s, trig, a, eta, hint, sp, draws, cap, ws):
    """:func:`_integrate` from ``t0`` to ``t1``, split at every tracker instant ``tau_j`` in
    between, where the sample is taken (the pieces keep RK4's order, as the walker-segment
    splits do).  Instants within ``1e-9`` of the step of ``t1`` are left to the next cycle's
    :func:`_capture_at` (at ``t1`` itself)."""
    eps = 1e-9 * (t1 - t0)
    ts = sp[SP_TS]
    j = int(ws[W_JNEXT])
    t = t0
    while True:
        tau = j * ts if j < draws.shape[0] else math.inf
        if tau <= t + eps:  # due now (only at the interval's start)
            _capture(j, tau, s, trig, sp, draws, cap)
            j += 1
            continue
        # one call site of _integrate: each inlined copy costs compile time
        t_end = tau if tau < t1 - eps else t1
        hint = _integrate(seg, t, t_end, s, trig, a, eta, hint)
        t = t_end
        if t_end == t1:
            ws[W_JNEXT] = j
            return hint


@kernel
def _pair(t, eps, s, sp, cap, ws, metrics):
    """The live loop's pairing at ``t_k`` (:mod:`cybercarpet.live.cycle`): the newest sample
    arrived by ``t`` and not yet judged is checked (:func:`~cybercarpet.plant.sensing.
    check_sample`); if accepted it and this cycle's platform state become the measurement
    (time: when the sample was taken).  Otherwise the measurement stays as it was."""
    jn = int(ws[W_JNEXT])
    lo = max(int(ws[W_JHAND]) + 1, jn - cap.shape[0])
    for j in range(jn - 1, lo - 1, -1):
        r = j % cap.shape[0]
        received = cap[r, CP_RECEIVED]
        if received <= t + eps:  # arrived (NaN: dropped)
            ws[W_JHAND] = j
            received = min(received, t)
            x = cap[r, CP_X]
            y = cap[r, CP_Y]
            code = _ps.check_sample(
                x, y, 0.0, received, received, cap[r, CP_TAKEN], t, ws[W_HAS_LAST] != 0.0,
                ws[W_LAST_X], ws[W_LAST_Y], ws[W_LAST_REC], sp[SP_MAX_AGE], sp[SP_RADIUS],
                sp[SP_MAX_SPEED], sp[SP_TOL],
            )  # fmt: skip
            if code != _ps.CHECK_OK:
                metrics[MT_REJECTED] += 1.0
                return
            metrics[MT_ACCEPTED] += 1.0
            ws[W_HAS_LAST] = 1.0
            ws[W_LAST_X] = x
            ws[W_LAST_Y] = y
            ws[W_LAST_REC] = received
            ws[W_MEAS + _k.M_T] = cap[r, CP_TAKEN]
            ws[W_MEAS + _k.M_X] = x
            ws[W_MEAS + _k.M_Y] = y
            ws[W_MEAS + _k.M_TH] = s[_m.THETA]
            ws[W_MEAS + _k.M_V] = s[_m.V]
            ws[W_MEAS + _k.M_W] = s[_m.OMEGA]
            ws[W_MEAS + _k.N_MEAS] = 1.0
            return


@kernel
def _plant_init(s, ws, spring):
    """The work arrays of a run on a platform at its start: nothing sampled or judged yet,
    the drives holding the velocities they start with."""
    ws[:] = 0.0
    ws[W_JHAND] = -1.0
    ws[W_V_SENT] = s[_m.V]
    ws[W_W_SENT] = s[_m.OMEGA]
    for i in range(spring.shape[0]):
        spring[i, 0] = s[_m.V]
        spring[i, 1] = s[_m.OMEGA]


@loop_kernel
def _plant_loop(p, c, s, seg, n_steps, substeps, delay, rec, sel, metrics, trig, hint_io,
                k_begin, k_end, given, phase, dp, ideal_drive, sp, draws, ws, cap, mring,
                spring, mout):  # fmt: skip
    """:func:`_closed_loop` on a platform profile: the tracker and the drives of
    :mod:`cybercarpet.plant` between the controller and the plant.  Every cycle ``k``:

    1. tracker: the samples due at ``t_k`` are taken, the newest arrived one is judged and
       paired (:func:`_pair`); the measurement paired in cycle ``k - delay`` goes to the
       controller (into ``mout``: ``N_MEAS`` values and a valid flag);
    2. command: the compiled controller stepped on it (no measurement yet: no command) --
       or ``given`` (``phase = PH_ACT``; ``phase = PH_SENSE`` stops after step 1, so a
       controller written in Python can be stepped on ``mout`` in between);
    3. drives (:mod:`cybercarpet.plant.drives`): the set-point asked for, scaled, delayed by
       ``spring.shape[0] - 1`` cycles, followed through the lag within the acceleration
       bound -- or, with ``ideal_drive``, the ideal drive of :func:`_closed_loop`;
    4. observe and record (:func:`_observe`), then integrate to ``t_(k+1)``, taking the
       tracker samples in between (:func:`_integrate_sensed`).

    ``ws``, ``cap`` (the ring of samples in flight), ``mring`` (the last ``delay + 1``
    pairings) and ``spring`` (the last set-points) carry the run from call to call; set them
    up with :func:`_plant_init` before the first.  Returns as :func:`_closed_loop`.
    """
    dt = p[_k.P_DT]
    h = dt / substeps
    eps = 1e-9 * dt
    level = int(p[_k.P_LEVEL])
    nbuf = delay + 1
    nd = spring.shape[0]
    dead = nd - 1
    out = np.empty(_k.N_OUT)
    row = np.empty(N_CHANNELS)
    if phase == PH_ACT:
        out = given
    if k_begin == 0 and phase != PH_ACT:
        _set_trig(s, trig)
        hint_io[0] = 0
    hint = hint_io[0]
    for k in range(k_begin, k_end):
        t = k * dt
        if phase != PH_ACT:
            # 1. tracker and pairing (sampling rule, steps 1-2, as the live loop does them)
            _capture_at(t, eps, s, trig, sp, draws, cap, ws)
            _pair(t, eps, s, sp, cap, ws, metrics)
            jm = k % nbuf
            for i in range(_k.N_MEAS + 1):
                mring[jm, i] = ws[W_MEAS + i]
            if k >= delay:
                src = (k - delay) % nbuf
                for i in range(_k.N_MEAS + 1):
                    mout[i] = mring[src, i]
            else:
                mout[_k.N_MEAS] = 0.0
            if phase == PH_SENSE:
                hint_io[0] = hint
                return -1
            # 2. the compiled controller's command
            if mout[_k.N_MEAS] != 0.0:
                if _k.controller_step(p, c, mout, out) != _k.STATUS_OK:
                    metrics[MT_STATUS] = STATUS_SINGULAR
                    metrics[MT_SAMPLES] = k
                    hint_io[0] = hint
                    return k
            else:
                for i in range(_k.N_OUT):
                    out[i] = 0.0  # no command yet
        have = mout[_k.N_MEAS] != 0.0
        xm = mout[_k.M_X] if have else math.nan
        ym = mout[_k.M_Y] if have else math.nan
        # 3. drives: the set-point asked for (sampling rule, step 5)
        if level == _k.LEVEL_VELOCITY:
            v_ask = out[_k.O_CMD0]
            w_ask = out[_k.O_CMD1]
        else:
            v_ask = ws[W_V_SENT] + out[_k.O_CMD0] * dt
            w_ask = ws[W_W_SENT] + out[_k.O_CMD1] * dt
        limited = 0.0
        if ideal_drive:  # _closed_loop's arithmetic
            if level == _k.LEVEL_VELOCITY:
                a = (out[_k.O_CMD0] - s[_m.V]) / dt
                eta = (out[_k.O_CMD1] - s[_m.OMEGA]) / dt
                s[_m.V] = out[_k.O_CMD0]
                s[_m.OMEGA] = out[_k.O_CMD1]
                a_plant = 0.0
                eta_plant = 0.0
                v_sent = s[_m.V]
                w_sent = s[_m.OMEGA]
            else:
                a = out[_k.O_CMD0]
                eta = out[_k.O_CMD1]
                a_plant = a
                eta_plant = eta
                v_sent = s[_m.V] + a * dt
                w_sent = s[_m.OMEGA] + eta * dt
        else:
            v_sent, w_sent, scaled = _pd.scale_setpoint(dp, v_ask, w_ask, ws[W_V_SENT],
                                                        ws[W_W_SENT])  # fmt: skip
            spring[k % nd, 0] = v_sent
            spring[k % nd, 1] = w_sent
            jt = (k - dead) % nd  # the set-point of k - dead (the start's before t_dead)
            a, clip_a = _pd.drive_acceleration(s[_m.V], spring[jt, 0], dp[_pd.DP_GAIN],
                                               dp[_pd.DP_A_MAX])  # fmt: skip
            eta, clip_e = _pd.drive_acceleration(s[_m.OMEGA], spring[jt, 1], dp[_pd.DP_GAIN],
                                                 dp[_pd.DP_ETA_MAX])  # fmt: skip
            a_plant = a
            eta_plant = eta
            if scaled or clip_a or clip_e:
                limited = 1.0
        ws[W_V_SENT] = v_sent
        ws[W_W_SENT] = w_sent
        # 4. what the walker feels and the record, then the plant to t_(k+1)
        hint, finite, peaks, felt = _observe(t, s[_m.X], s[_m.Y], s[_m.THETA], s[_m.V],
                                             s[_m.OMEGA], trig, seg, hint, a, eta,
                                             _peaks_of(metrics), limited)  # fmt: skip
        _set_peaks(metrics, peaks)
        if not finite:
            metrics[MT_STATUS] = STATUS_DIVERGED
            metrics[MT_SAMPLES] = k
            hint_io[0] = hint
            return k
        if rec.shape[0] > 0:
            _record(k, t, s, out, felt, a, eta, v_sent, w_sent, limited, xm, ym, rec, sel, row)
        if k < n_steps:
            for j in range(substeps):
                hint = _integrate_sensed(seg, t + j * h, t + (j + 1) * h, s, trig, a_plant,
                                         eta_plant, hint, sp, draws, cap, ws)  # fmt: skip
            if not ideal_drive:
                s[_m.V] = _pd.clamp_velocity(s[_m.V], dp[_pd.DP_V_MAX])
                s[_m.OMEGA] = _pd.clamp_velocity(s[_m.OMEGA], dp[_pd.DP_W_MAX])
    hint_io[0] = hint
    metrics[MT_SAMPLES] = k_end
    return -1


ALL_CHANNELS = np.arange(N_CHANNELS, dtype=np.int64)


@dataclass(frozen=True)
class _Rig:
    """The arrays of one run on a platform profile that is not the ideal one (the inputs
    of :func:`_plant_loop`): drive parameters, sensing parameters and the run's draws."""

    dp: np.ndarray
    ideal_drive: bool
    sp: np.ndarray
    draws: np.ndarray
    n_ring: int
    dead: int

    @staticmethod
    def build(platform: PlatformProfile, dt_s: float, n_steps: int, seed: int) -> _Rig:
        sensing = platform.sensing
        ts = _ps.sample_period(sensing, dt_s)
        sp = np.empty(N_SENSE)
        sp[SP_TS] = ts
        sp[SP_OFF_FWD] = sensing.offset_fwd_m
        sp[SP_OFF_LAT] = sensing.offset_lat_m
        sp[SP_MAX_AGE] = _ps.SIM_CHECKS.max_age_s
        sp[SP_RADIUS] = math.inf  # leaving the platform is the run's status (sensing doc)
        sp[SP_MAX_SPEED] = _ps.SIM_CHECKS.walker_max_speed_m_s
        sp[SP_TOL] = _ps.SIM_CHECKS.jump_tolerance_m
        n_s = _ps.n_samples(sensing, dt_s, n_steps)
        draws = _ps.draw_samples(sensing, n_s, seed)
        # samples in flight at once: those of the longest latency, and a margin for the
        # dropped ones a pairing looks past
        n_ring = math.ceil((sensing.latency_s + sensing.jitter_s) / ts) + 16
        return _Rig(
            _pd.drive_params(platform.drives, dt_s), platform.drives.ideal, sp, draws, n_ring,
            platform.drives.dead_time_cycles,
        )  # fmt: skip

    def work(self, s: np.ndarray, delay: int) -> tuple[np.ndarray, ...]:
        """Fresh ``ws, cap, mring, spring, mout`` for a run from state ``s``."""
        ws = np.zeros(N_WORK)
        spring = np.empty((self.dead + 1, 2))
        _plant_init(s, ws, spring)
        return (ws, np.full((self.n_ring, 4), np.nan), np.zeros((delay + 1, _k.N_MEAS + 1)),
                spring, np.zeros(_k.N_MEAS + 1))  # fmt: skip


def _python_loop(
    controller: StepController,
    s: np.ndarray,
    seg: np.ndarray,
    n_steps: int,
    substeps: int,
    delay: int,
    rec: np.ndarray,
    metrics: np.ndarray,
    rig: _Rig | None = None,
) -> None:
    """The closed loop of :func:`_closed_loop` (``rig`` None: the ideal platform) or of
    :func:`_plant_loop` (on ``rig``'s platform) for a controller that is not compiled: the
    same sampling rule, platform and plant, the controller stepped through its ``step``
    interface.  Raises what the controller's step raises (e.g. SingularityError)."""
    level = _k.LEVEL_ACCELERATION if controller.level == "acceleration" else _k.LEVEL_VELOCITY
    dt = float(controller.dt_s)
    p = np.zeros(_k.N_PARAMS)  # the plant's part of the parameters: period and level
    p[_k.P_DT] = dt
    p[_k.P_LEVEL] = level
    p.flags.writeable = False  # as Controller.params: the compiled run's signature, no new one
    c = np.zeros(_k.N_CSTATE)
    out = np.zeros(_k.N_OUT)
    trig = np.empty(6)
    hint = np.zeros(1, dtype=np.int64)
    state = controller.initial_state()
    if rig is not None:
        ws, cap, mring, spring, mout = rig.work(s, delay)
    line: DelayLine[Measurement] = DelayLine(delay)
    for k in range(n_steps + 1):
        t = k * dt
        if rig is None:
            meas = line.push(Measurement(t, float(s[_m.X]), float(s[_m.Y]),
                                         float(s[_m.THETA]), float(s[_m.V]),
                                         float(s[_m.OMEGA])))  # fmt: skip
        else:
            _plant_loop(p, c, s, seg, n_steps, substeps, delay, rec, ALL_CHANNELS, metrics, trig,
                        hint, k, k + 1, out, PH_SENSE, rig.dp, rig.ideal_drive, rig.sp,
                        rig.draws, ws, cap, mring, spring, mout)  # fmt: skip
            meas = Measurement(*(float(x) for x in mout[: _k.N_MEAS])) if mout[
                _k.N_MEAS] else None  # fmt: skip
        if meas is None:
            out[:] = 0.0  # no command yet
        else:
            try:
                cmd, state = controller.step(state, meas)
            except SingularityError:
                metrics[MT_STATUS] = STATUS_SINGULAR
                metrics[MT_SAMPLES] = k
                raise
            out[:] = cmd
        if rig is None:
            stop = _closed_loop(p, c, s, seg, n_steps, substeps, 0, rec, ALL_CHANNELS, metrics,
                                trig, hint, k, k + 1, out)  # fmt: skip
            if rec.shape[0] and meas is not None and stop < 0:
                rec[k, X_MEAS] = meas.x_m
                rec[k, Y_MEAS] = meas.y_m
        else:
            stop = _plant_loop(p, c, s, seg, n_steps, substeps, delay, rec, ALL_CHANNELS,
                               metrics, trig, hint, k, k + 1, out, PH_ACT, rig.dp,
                               rig.ideal_drive, rig.sp, rig.draws, ws, cap, mring, spring,
                               mout)  # fmt: skip
        if stop >= 0:
            return  # diverged: metrics say where


@batch_kernel
def _batch(P, C, S, seg_all, seg_start, seg_len, n_steps, substeps, delay, metrics, rec_all,
           rec_start, sel, runs):  # fmt: skip
    """The loops ``i`` in ``runs`` of an ideal-platform batch (one thread's share,
    :func:`_in_threads`); records into ``rec_all[rec_start[i]:]`` when it has rows.

    A run works on copies of its rows of ``C``, ``S`` and ``metrics``, written back at its
    end: the rows of neighbouring runs share cache lines, and where two threads run
    neighbours, writing the rows in place every sample makes the cores fight over them."""
    empty = np.empty((0, sel.shape[0]))
    for j in range(runs.shape[0]):
        i = runs[j]
        seg = seg_all[seg_start[i] : seg_start[i] + seg_len[i]]
        n = n_steps[i]
        rec = rec_all[rec_start[i] : rec_start[i] + n + 1] if rec_all.shape[0] > 0 else empty
        c = C[i].copy()
        s = S[i].copy()
        mt = metrics[i].copy()
        # the argument types of a single run's call from Python (read-only parameters and
        # walker table, see simulate_batch; ints that are no literals): the loop compiled
        # for single runs serves the batch too, one compile instead of two
        k0 = n - n
        _closed_loop(P[i], c, s, seg, n, substeps, delay, rec, sel, mt, np.empty(6),
                     np.zeros(1, dtype=np.int64), k0, n + 1, np.empty(0))  # fmt: skip
        C[i] = c
        S[i] = s
        metrics[i] = mt


@batch_kernel
def _plant_batch(P, C, S, seg_all, seg_start, seg_len, n_steps, substeps, delay, metrics,
                 rec_all, rec_start, sel, dp, ideal_drive, sp, draws_all, draws_start,
                 draws_len, n_ring, dead, runs):  # fmt: skip
    """:func:`_batch` on a platform profile (:func:`_plant_loop`); run ``i``'s draws are
    ``draws_all[draws_start[i]:][:draws_len[i]]``."""
    empty = np.empty((0, sel.shape[0]))
    for j in range(runs.shape[0]):
        i = runs[j]
        seg = seg_all[seg_start[i] : seg_start[i] + seg_len[i]]
        n = n_steps[i]
        rec = rec_all[rec_start[i] : rec_start[i] + n + 1] if rec_all.shape[0] > 0 else empty
        draws = draws_all[draws_start[i] : draws_start[i] + draws_len[i]]
        ws = np.zeros(N_WORK)
        cap = np.full((n_ring, 4), np.nan)
        mring = np.zeros((delay + 1, _k.N_MEAS + 1))
        spring = np.empty((dead + 1, 2))
        mout = np.zeros(_k.N_MEAS + 1)
        _plant_init(S[i], ws, spring)
        k0 = n - n  # as in _batch: a single run's argument types, no literal ints
        _plant_loop(P[i], C[i], S[i], seg, n, substeps, delay, rec, sel, metrics[i],
                    np.empty(6), np.zeros(1, dtype=np.int64), k0, n + 1, np.empty(0),
                    k0 + PH_ALL, dp, ideal_drive, sp, draws, ws, cap, mring, spring,
                    mout)  # fmt: skip


def _in_threads(kernel_fn: Any, n: int, *args: Any, private: tuple[int, ...] = ()) -> None:
    """Run ``kernel_fn(*args, runs)`` over the runs ``0 .. n-1`` on ``numba.get_num_threads()``
    threads (``NUMBA_NUM_THREADS`` sets it).  The runs are cut into chunks of consecutive
    runs that the threads take one after the other as they become free (dynamic scheduling:
    on a shared machine a core that other work slows down takes fewer chunks, instead of
    holding back the end of the call).  The kernel releases the GIL; the runs are
    independent, so the result does not depend on the thread count or the schedule.

    The arrays at the positions ``private`` of ``args`` (inputs the kernel only reads) are
    copied once for each thread, with their flags: numba counts the references to an array
    (an atomic add on its header) at every call of a kernel that takes it, several times
    per sample, and threads sharing one header fight over its cache line."""
    threads = max(1, min(int(numba.get_num_threads()), n))
    if threads == 1:
        kernel_fn(*args, np.arange(n, dtype=np.int64))
        return
    import threading
    from concurrent.futures import ThreadPoolExecutor

    def own(a: np.ndarray) -> np.ndarray:
        c = a.copy()
        c.flags.writeable = a.flags.writeable
        return c

    chunk = max(1, min(64, n // (8 * threads)))  # >= 8 chunks per thread, <= 64 runs each
    mine = threading.local()

    def part(lo: int) -> None:
        if not hasattr(mine, "args"):
            mine.args = [own(a) if i in private and isinstance(a, np.ndarray) else a
                         for i, a in enumerate(args)]  # fmt: skip
        kernel_fn(*mine.args, np.arange(lo, min(n, lo + chunk), dtype=np.int64))

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(part, range(0, n, chunk)))  # re-raises what a thread raised


# --- public API ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Start:
    """Initial state; the papers' defaults: walker at (0, 1) m, ``theta = 0``,
    ``theta_w = pi/2``, platform at rest."""

    x_m: float = 0.0
    y_m: float = 1.0
    theta_rad: float = 0.0
    theta_w_rad: float = math.pi / 2
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "theta_rad", "theta_w_rad", "v_m_s", "omega_rad_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Start.{name} must be finite, got {getattr(self, name)!r}")

    def state(self) -> np.ndarray:
        s = np.zeros(_m.N_STATE)
        s[_m.X], s[_m.Y] = self.x_m, self.y_m
        s[_m.THETA], s[_m.THETA_W] = self.theta_rad, self.theta_w_rad
        s[_m.V], s[_m.OMEGA] = self.v_m_s, self.omega_rad_s
        return s


def _n_steps(duration_s: float, rate_hz: float, max_samples: int = MAX_SAMPLES) -> int:
    """The number of sample periods of a run; ValueError naming the argument and the limit
    (:data:`~cybercarpet.limits.MAX_SAMPLES` for a recorded run) otherwise."""
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be a finite number of seconds > 0, got {duration_s!r}")
    samples = duration_s * rate_hz  # a float: may be huge, never overflows an int here
    if not samples < max_samples:
        name = "MAX_SAMPLES" if max_samples == MAX_SAMPLES else "MAX_STEPS"
        raise ValueError(
            f"duration {duration_s:g} s at rate_hz {rate_hz:g} Hz is {samples:.3g} samples; "
            f"a run has at most {max_samples:,} (cybercarpet.limits.{name}): "
            "shorten the duration or lower the rate"
        )
    n = round(samples)
    if n < 1:
        raise ValueError(f"duration {duration_s} s is shorter than one sample at {rate_hz} Hz")
    return n


def _check_substeps(substeps: int, n_steps: int = 1) -> int:
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    if substeps * n_steps > MAX_STEPS:
        raise ValueError(
            f"substeps {substeps} x {n_steps} samples is more than {MAX_STEPS:,} integration "
            "steps (cybercarpet.limits.MAX_STEPS): use fewer substeps"
        )
    return int(substeps)


#: The values of :attr:`SimulationResult.status`.
STATUSES: tuple[str, ...] = ("ok", "left_platform", "diverged", "singular")


class DivergenceError(ArithmeticError):
    """The closed loop stopped being finite: at ``t_s`` the state or the command was not a
    finite number.  ``result`` holds the samples before (status ``"diverged"``)."""

    def __init__(self, message: str, t_s: float, result: SimulationResult) -> None:
        super().__init__(message)
        self.t_s = t_s
        self.result = result


@dataclass(frozen=True)
class SimulationResult:
    """One simulation: named time series (``result["x"]`` or ``result.x``) and metadata.

    ``data`` maps every name of :data:`CHANNELS` to a 1-D array over the samples
    ``t_0 .. t_N``; at velocity level ``v, omega`` are the commands held from each sample on,
    at acceleration level the platform velocities at the sample.
    """

    data: dict[str, np.ndarray]
    walker: str
    controller: str
    level: str
    rate_hz: float
    boundary_m: float
    final_state: np.ndarray = field(repr=False)
    metrics_raw: np.ndarray = field(repr=False)
    delay_cycles: int = 0
    platform: str = "ideal"
    seed: int = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def __getattr__(self, name: str) -> np.ndarray:
        data = object.__getattribute__(self, "data")
        if name in data:
            return data[name]
        raise AttributeError(name)

    @property
    def radius(self) -> np.ndarray:
        return np.hypot(self.data["x"], self.data["y"])

    @property
    def status(self) -> str:
        """How the run ended, one of :data:`STATUSES`: ``"singular"`` (the decoupling law
        met its singularity) or ``"diverged"`` (the state or the command stopped being
        finite) for a run cut short -- the result of the exception's ``result`` --, else
        ``"left_platform"`` if the walker went beyond ``boundary_m``, else ``"ok"``."""
        code = self.metrics_raw[MT_STATUS] if self.metrics_raw.shape[0] > MT_STATUS else 0.0
        if code == STATUS_SINGULAR:
            return "singular"
        if code == STATUS_DIVERGED:
            return "diverged"
        r = self.radius
        if r.size and float(r.max()) > self.boundary_m:
            return "left_platform"
        return "ok"

    def warnings(self, limits: PlausibleLimits = PLAUSIBLE) -> list[str]:
        """One line for each peak beyond physical sense (:class:`PlausibleLimits`)."""
        out = []
        checks = [
            ("v", "peak belt speed |v|", limits.v_m_s, "m/s"),
            ("omega", "peak turntable rate |omega|", limits.omega_rad_s, "rad/s"),
        ]
        if self.level == "acceleration":
            checks += [("a", "peak acceleration |a|", limits.a_m_s2, "m/s^2"),
                       ("eta", "peak angular acceleration |eta|", limits.eta_rad_s2,
                        "rad/s^2")]  # fmt: skip
        for channel, what, limit, unit in checks:
            values = self.data[channel]
            peak = float(np.abs(values).max()) if values.size else 0.0
            if peak > limit:
                out.append(f"{what} {peak:.4g} {unit} is beyond physical sense for a "
                           f"walking platform (> {limit:g} {unit})")  # fmt: skip
        return out

    def metrics(self) -> dict[str, float | bool | None]:
        """Summary metrics in SI units (the keys of ``cybercarpet simulate --json``)."""
        return summary_metrics(self.data, self.level, self.boundary_m)

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write every channel to ``path`` (one header row of names, one row per sample),
        atomically: a failure leaves no half-written file."""
        return write_csv(Path(path), self.data)


def summary_metrics(
    data: dict[str, np.ndarray],
    level: str,
    boundary_m: float,
    thresholds: Thresholds = DEFAULT_THRESHOLDS,
) -> dict[str, float | bool | None]:
    """The run's summary (shared by ``simulate``, ``replay`` and ``run``): its peaks and final
    values, followed by what the walker felt and the cost,
    :func:`cybercarpet.analysis.metrics.felt_metrics` with ``thresholds``."""
    r = np.hypot(data["x"], data["y"])
    accel = level == "acceleration"
    summary: dict[str, float | bool | None] = {
        "max_radius": float(r.max()),
        "final_radius": float(r[-1]),
        "final_theta": float(data["theta"][-1]),
        "final_theta_w": float(data["theta_w"][-1]),
        "final_v_ff": float(data["v_ff"][-1]),
        "final_omega_ff": float(data["omega_ff"][-1]),
        "peak_v": float(np.abs(data["v"]).max()),
        "peak_omega": float(np.abs(data["omega"]).max()),
        "peak_a": float(np.abs(data["a"]).max()) if accel else None,
        "peak_eta": float(np.abs(data["eta"]).max()) if accel else None,
        "peak_apparent_accel": float(np.hypot(data["acc_xw"], data["acc_yw"]).max()),
        "left_platform": bool(r.max() > boundary_m),
    }
    summary.update(felt_metrics(data, thresholds))
    return summary


def write_csv(path: Path, data: dict[str, np.ndarray]) -> Path:
    names = list(data)
    cols = np.column_stack([np.asarray(data[n], dtype=float) for n in names])
    with atomic_open(path, newline="") as fh:
        csv.writer(fh).writerow(names)
        np.savetxt(fh, cols, delimiter=",", fmt="%.10g")
    return path


def simulate(
    walker: Walker,
    controller: StepController,
    duration_s: float | None = None,
    start: Start | None = None,
    substeps: int = 1,
    boundary_m: float = 2.5,
    *,
    delay_cycles: int | None = None,
    platform: PlatformProfile | str = IDEAL,
    seed: int = 0,
) -> SimulationResult:
    """Simulate ``controller`` against ``walker`` for ``duration_s`` (default: the walker's).

    ``controller`` is any :class:`~cybercarpet.control.StepController`: the compiled
    :class:`~cybercarpet.control.Controller` runs in the compiled loop; any other controller
    (written in Python) is stepped through its ``step`` from a Python loop that follows the
    same sampling rule on the same plant (slower, same arithmetic).

    ``delay_cycles`` is the measurement delay ``d`` of the sampling rule
    (:mod:`cybercarpet.control.sampling`): the command at ``t_k`` is computed from the
    measurement of ``t_(k-d)``; before ``t_d`` there is none (zero velocity at velocity
    level, zero acceleration at acceleration level).  The default (None) is the papers' 0
    with a perfect tracker and the live loop's 1 with any other
    (:mod:`cybercarpet.plant.sensing` says why).

    ``platform`` is a :class:`~cybercarpet.plant.profiles.PlatformProfile`, a built-in
    profile's name or a profile file (:func:`~cybercarpet.plant.profiles.load_platform`).
    The default ``ideal`` runs the papers' platform with the arithmetic it always had.  Any
    other puts its tracker (:mod:`cybercarpet.plant.sensing`) and its drives
    (:mod:`cybercarpet.plant.drives`) between the controller and the plant: the controller
    sees what the tracker delivers, and ``v, omega, a, eta`` are what the drives delivered
    (velocities at the samples, accelerations held over each period).  ``seed`` chooses the
    tracker's random numbers (noise, jitter, dropouts, outliers).

    Raises :class:`~cybercarpet.control.SingularityError` when the decoupling law meets its
    singularity (the message gives the time and pose).
    """
    start = start or Start()
    if not isinstance(controller, Controller):
        _check_step_controller(controller)
    profile = load_platform(platform)
    duration = walker.duration_s if duration_s is None else float(duration_s)
    n = _n_steps(duration, controller.rate_hz)
    sub = _check_substeps(substeps, n)
    delay = _delay_for(delay_cycles, profile)
    seed = _check_seed(seed)
    if not (math.isfinite(boundary_m) and boundary_m > 0):
        raise ValueError(f"boundary must be a finite radius > 0 m, got {boundary_m!r}")
    r0 = math.hypot(start.x_m, start.y_m)
    if r0 > boundary_m:
        raise ValueError(
            f"start: the walker at R = {r0:g} m is outside the platform (radius boundary_m = "
            f"{boundary_m:g} m)"
        )
    s = start.state()
    rec = np.zeros((n + 1, N_CHANNELS))
    metrics = np.zeros(N_METRICS)
    singular: SingularityError | None = None
    rig = None if profile.ideal else _Rig.build(profile, float(controller.dt_s), n, seed)
    if isinstance(controller, Controller) and rig is None:
        c = controller.initial_state().array
        _closed_loop(
            controller.params, c, s, walker.table, n, sub, delay, rec, ALL_CHANNELS, metrics,
            np.empty(6), np.zeros(1, dtype=np.int64), 0, n + 1, np.empty(0),
        )  # fmt: skip
    elif isinstance(controller, Controller) and rig is not None:
        c = controller.initial_state().array
        ws, cap, mring, spring, mout = rig.work(s, delay)
        _plant_loop(
            controller.params, c, s, walker.table, n, sub, delay, rec, ALL_CHANNELS, metrics,
            np.empty(6), np.zeros(1, dtype=np.int64), 0, n + 1, np.empty(0), PH_ALL, rig.dp,
            rig.ideal_drive, rig.sp, rig.draws, ws, cap, mring, spring, mout,
        )  # fmt: skip
    else:
        try:
            _python_loop(controller, s, walker.table, n, sub, delay, rec, metrics, rig)
        except SingularityError as e:
            singular = e
    k_end = int(metrics[MT_SAMPLES])
    data = {name: rec[:k_end, i] for i, name in enumerate(CHANNELS)}
    result = SimulationResult(
        data=data,
        walker=walker.name,
        controller=controller.describe(),
        level=controller.level,
        rate_hz=controller.rate_hz,
        boundary_m=boundary_m,
        final_state=s,
        metrics_raw=metrics,
        delay_cycles=delay,
        platform=profile.name,
        seed=seed,
    )
    if metrics[MT_STATUS] == STATUS_SINGULAR:
        t = k_end * controller.dt_s
        err = singular or SingularityError(singular_message(t, s[_m.X], s[_m.Y], s[_m.THETA]))
        err.result = result  # type: ignore[attr-defined]
        raise err
    if metrics[MT_STATUS] == STATUS_DIVERGED:
        t = k_end * controller.dt_s
        last = f"; the last finite sample, t = {(k_end - 1) * controller.dt_s:.6g} s, " if (
            k_end > 0) else "; "  # fmt: skip
        if k_end > 0:
            last += (f"had |v| = {abs(float(data['v'][-1])):.3g} m/s, R = "
                     f"{float(np.hypot(data['x'][-1], data['y'][-1])):.3g} m; ")  # fmt: skip
        raise DivergenceError(
            f"the closed loop diverged at t = {t:.6g} s: the state or the command stopped "
            f"being finite numbers{last}the loop is unstable at these gains, rate and delay "
            f"({controller.describe()})",
            t,
            result,
        )
    return result


def _delay_for(delay_cycles: int | None, profile: PlatformProfile) -> int:
    """The sampling rule's ``d``: as given, else 0 for a perfect tracker (the papers) and
    :data:`~cybercarpet.control.sampling.LIVE_DELAY_CYCLES` for any other (the live loop's
    pairing, :mod:`cybercarpet.plant.sensing`)."""
    if delay_cycles is None:
        return SIMULATION_DELAY_CYCLES if profile.sensing.perfect else LIVE_DELAY_CYCLES
    return check_delay_cycles(delay_cycles)


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def _check_step_controller(controller: object) -> None:
    # a Controller is a StepController; the protocol check (70 us: typing walks the
    # protocol's members) is for the others -- on a batch of 10 000 Controllers it took
    # a tenth of the call
    if not isinstance(controller, Controller) and not isinstance(controller, StepController):
        raise TypeError(
            f"controller must be a Controller or a StepController (initial_state, step, "
            f"rate_hz, dt_s, level, describe), got {type(controller).__name__}"
        )
    if controller.level not in ("velocity", "acceleration"):
        raise ValueError(f"controller.level must be 'velocity' or 'acceleration', "
                         f"got {controller.level!r}")  # fmt: skip
    rate = controller.rate_hz
    if not (math.isfinite(rate) and rate > 0 and math.isclose(controller.dt_s, 1.0 / rate)):
        raise ValueError(f"controller.rate_hz must be finite > 0 with dt_s = 1/rate_hz, got "
                         f"rate_hz={rate!r}, dt_s={controller.dt_s!r}")  # fmt: skip


#: What ``simulate_batch(record=True)`` records: the channels the felt-motion metrics read
#: (``cybercarpet.analysis.metrics``: time, position, turntable rate, belt acceleration,
#: apparent acceleration, the limit flag), a few of the 42 to keep a large batch's memory
#: small (8 floats a sample: 64 kB for 1000 samples).
BATCH_CHANNELS: tuple[str, ...] = ("t", "x", "y", "omega", "a", "acc_xw", "acc_yw", "limited")
#: Runs of a batch on a platform simulated in one parallel call: their tracker draws are in
#: memory together (3 floats per tracker sample per run).
BATCH_CHUNK = 256


@dataclass(frozen=True)
class BatchResult:
    """Metrics and final states of ``n`` independent closed loops.

    Arrays of length ``n``: ``max_radius``, ``peak_v``, ``peak_omega``, ``peak_a``,
    ``peak_eta``, ``peak_apparent_accel``, ``singular`` and ``diverged`` (bool: the loop
    stopped early, see :func:`simulate`), ``limited_fraction`` (share of a run's samples
    in which the scaling or a drive bound was active), ``tracker_accepted`` and
    ``tracker_rejected`` (samples, 0 on the ideal platform), ``steps`` (each run's sample
    periods; ``n_steps`` is the largest); ``final_state`` is ``(n, 9)`` with the layout of
    :mod:`cybercarpet.model`.  ``records``: one mapping of channel name to samples per
    run (the run's samples until it stopped), or None if nothing was recorded.
    """

    max_radius: np.ndarray
    peak_v: np.ndarray
    peak_omega: np.ndarray
    peak_a: np.ndarray
    peak_eta: np.ndarray
    peak_apparent_accel: np.ndarray
    singular: np.ndarray
    final_state: np.ndarray
    n_steps: int
    diverged: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    limited_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tracker_accepted: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tracker_rejected: np.ndarray = field(default_factory=lambda: np.zeros(0))
    records: tuple[dict[str, np.ndarray], ...] | None = field(default=None, repr=False)
    platform: str = "ideal"

    @property
    def final_radius(self) -> np.ndarray:
        return np.hypot(self.final_state[:, _m.X], self.final_state[:, _m.Y])

    def felt_metrics(
        self, thresholds: Thresholds = DEFAULT_THRESHOLDS
    ) -> list[dict[str, float | bool]]:
        """The felt-motion figures of every run
        (:func:`cybercarpet.analysis.metrics.felt_metrics` on its record; needs a batch run
        with ``record=True`` or the channels that function reads)."""
        if self.records is None:
            raise ValueError("felt_metrics needs the runs' records: simulate_batch(record=True)")
        return [felt_metrics(rec, thresholds) for rec in self.records]


def _per_run(x: object, n: int, what: str) -> list[object]:
    if isinstance(x, Sequence) and not isinstance(x, str):
        if len(x) != n:
            raise ValueError(f"{what} has {len(x)} entries for {n} runs")
        return list(x)
    return [x] * n


def _record_selection(record: bool | Sequence[str]) -> np.ndarray | None:
    """The channel indices ``record`` asks for (None: nothing recorded)."""
    if record is False:
        return None
    names = BATCH_CHANNELS if record is True else tuple(record)
    unknown = [nm for nm in names if nm not in CHANNELS]
    if unknown or not names or isinstance(record, str):
        raise ValueError(
            f"record must be True, False or channel names of CHANNELS, got {record!r}"
        )
    return np.array([CHANNELS.index(nm) for nm in names], dtype=np.int64)


def simulate_batch(
    walkers: Sequence[Walker] | Walker,
    controllers: Sequence[StepController] | StepController,
    starts: Sequence[Start] | Start | None = None,
    duration_s: float | None = None,
    substeps: int = 1,
    *,
    delay_cycles: int | None = None,
    platform: PlatformProfile | str = IDEAL,
    seeds: Sequence[int] | int | None = None,
    record: bool | Sequence[str] = False,
    workers: int | None = None,
) -> BatchResult:
    """Simulate many independent closed loops in one parallel call.

    Each argument is one item (shared by all loops) or a sequence of ``n`` items; every
    controller must have the same ``rate_hz``.  ``duration_s`` defaults, as in
    :func:`simulate`, to each walker's own duration (walkers of different durations each run
    their own).  ``platform`` and ``delay_cycles`` are those of :func:`simulate`, one for the
    whole batch; ``seeds`` the tracker's seed of each run (one int for all; None: 0, the
    default of :func:`simulate`, so that every controller meets the same tracker errors on
    the same walk).  Run ``i`` gives what ``simulate`` gives with the same arguments.

    ``record``: False records nothing (a loop may then have up to
    :data:`~cybercarpet.limits.MAX_STEPS` integration steps); True records
    :data:`BATCH_CHANNELS`; a sequence of names of :data:`CHANNELS` records those (8 bytes
    per channel per sample per run are held at once).  A loop whose decoupling law meets its
    singularity stops there and is flagged in ``singular``; one whose state or command stops
    being finite stops there and is flagged in ``diverged``.

    Compiled controllers (:class:`~cybercarpet.control.Controller`) run in the compiled
    loops on threads over all cores.  Any other
    :class:`~cybercarpet.control.interface.StepController` (a law written in Python, the
    MPC) cannot run inside numba: if any controller of the batch is one, every run is a
    :func:`simulate` call, spread over ``workers`` processes (None: one per core; 1: in this
    process) -- the controllers must pickle (the MPC rebuilds its solver in the worker).
    The result is the same either way.
    """
    sizes = {len(x) for x in (walkers, controllers, starts) if isinstance(x, Sequence)}
    if isinstance(seeds, Sequence):
        sizes.add(len(seeds))
    if len(sizes) > 1:
        raise ValueError(
            f"walkers, controllers, starts and seeds have different lengths: {sizes}"
        )
    n = sizes.pop() if sizes else 1
    ws: list[Walker] = list(walkers) if isinstance(walkers, Sequence) else [walkers] * n
    cs: list[Any] = (
        list(controllers) if isinstance(controllers, Sequence) else [controllers] * n
    )
    ss: list[Start] = list(starts) if isinstance(starts, Sequence) else [starts or Start()] * n
    for c in cs:
        _check_step_controller(c)
    rates = {c.rate_hz for c in cs}
    if len(rates) != 1:
        raise ValueError(f"all controllers of a batch must share one rate_hz, got {sorted(rates)}")
    rate = rates.pop()
    profile = load_platform(platform)
    sel = _record_selection(record)
    limit = MAX_SAMPLES if sel is not None else MAX_STEPS
    if duration_s is None:
        steps = np.array([_n_steps(float(w.duration_s), rate, limit) for w in ws], dtype=np.int64)
    else:
        steps = np.full(n, _n_steps(float(duration_s), rate, limit), dtype=np.int64)
    sub = _check_substeps(substeps, int(steps.max()))
    seed_list = [_check_seed(x) for x in _per_run(0 if seeds is None else seeds, n, "seeds")]
    if not all(isinstance(c, Controller) for c in cs):
        return _process_batch(ws, cs, ss, steps, rate, sub, delay_cycles, profile, seed_list,
                              sel, workers)  # fmt: skip
    P = np.ascontiguousarray(np.stack([c.params for c in cs]))
    P.flags.writeable = False  # read-only, as Controller.params: the single runs' signature
    C = np.zeros((n, _k.N_CSTATE))
    S = np.ascontiguousarray(np.stack([s.state() for s in ss]))
    # one table per distinct walker object
    uniq: dict[int, tuple[int, int]] = {}
    tables = []
    offset = 0
    for w in ws:
        if id(w) not in uniq:
            uniq[id(w)] = (offset, w.table.shape[0])
            tables.append(w.table)
            offset += w.table.shape[0]
    seg_all = np.ascontiguousarray(np.concatenate(tables))
    seg_all.flags.writeable = False  # read-only, as Walker.table (the same reason)
    seg_start = np.array([uniq[id(w)][0] for w in ws], dtype=np.int64)
    seg_len = np.array([uniq[id(w)][1] for w in ws], dtype=np.int64)
    metrics = np.zeros((n, N_METRICS))
    delay = _delay_for(delay_cycles, profile)
    sel_arr = sel if sel is not None else np.zeros(0, dtype=np.int64)
    rec_start = np.zeros(n, dtype=np.int64)
    rec_start[1:] = np.cumsum(steps + 1)[:-1]
    rec_all = np.zeros((int((steps + 1).sum()) if sel is not None else 0, sel_arr.shape[0]))
    dt = 1.0 / rate
    if profile.ideal:
        _in_threads(_batch, n, P, C, S, seg_all, seg_start, seg_len, steps, sub, delay,
                    metrics, rec_all, rec_start, sel_arr, private=(0, 3, 12))  # fmt: skip
    else:
        for lo in range(0, n, BATCH_CHUNK):  # the draws of one chunk in memory at a time
            hi = min(n, lo + BATCH_CHUNK)
            rigs = [_Rig.build(profile, dt, int(steps[i]), seed_list[i]) for i in range(lo, hi)]
            draws_len = np.array([r.draws.shape[0] for r in rigs], dtype=np.int64)
            draws_start = np.zeros(hi - lo, dtype=np.int64)
            draws_start[1:] = np.cumsum(draws_len)[:-1]
            r0 = rigs[0]
            sub_rec = rec_all
            _in_threads(
                _plant_batch, hi - lo,
                P[lo:hi], C[lo:hi], S[lo:hi], seg_all, seg_start[lo:hi], seg_len[lo:hi],
                steps[lo:hi], sub, delay, metrics[lo:hi], sub_rec, rec_start[lo:hi], sel_arr,
                r0.dp, r0.ideal_drive, r0.sp, np.concatenate([r.draws for r in rigs]),
                draws_start, draws_len, r0.n_ring, r0.dead, private=(0, 3, 12, 13, 15, 16),
            )  # fmt: skip
    records = None
    if sel is not None:
        names = [CHANNELS[i] for i in sel]
        records = tuple(
            {nm: rec_all[rec_start[i] : rec_start[i] + int(metrics[i, MT_SAMPLES]), j]
             for j, nm in enumerate(names)}
            for i in range(n)
        )  # fmt: skip
    return _batch_result(metrics, S, steps, records, profile)


def _batch_result(metrics: np.ndarray, final_state: np.ndarray, steps: np.ndarray,
                  records: tuple[dict[str, np.ndarray], ...] | None,
                  profile: PlatformProfile) -> BatchResult:
    """The :class:`BatchResult` of runs whose raw metrics (layout ``MT_*``, one row per run)
    and final states are ``metrics`` and ``final_state``: the compiled batch's and the
    process batch's alike."""
    samples = np.maximum(metrics[:, MT_SAMPLES], 1.0)
    return BatchResult(
        max_radius=metrics[:, MT_MAX_R],
        peak_v=metrics[:, MT_PEAK_V],
        peak_omega=metrics[:, MT_PEAK_W],
        peak_a=metrics[:, MT_PEAK_A],
        peak_eta=metrics[:, MT_PEAK_ETA],
        peak_apparent_accel=metrics[:, MT_PEAK_APP],
        singular=metrics[:, MT_STATUS] == STATUS_SINGULAR,
        diverged=metrics[:, MT_STATUS] == STATUS_DIVERGED,
        final_state=final_state,
        n_steps=int(steps.max()),
        steps=steps,
        limited_fraction=metrics[:, MT_LIMITED] / samples,
        tracker_accepted=metrics[:, MT_ACCEPTED],
        tracker_rejected=metrics[:, MT_REJECTED],
        records=records,
        platform=profile.name,
    )


def _one_run(job: tuple[Any, ...]) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """One run of :func:`_process_batch` (in a worker process): ``(metrics, final state,
    record)``, the run cut short where it was (singular, diverged) as in the compiled batch."""
    walker, controller, start, duration_s, substeps, delay, profile, seed, names = job
    try:
        res = simulate(walker, controller, duration_s, start, substeps, delay_cycles=delay,
                       platform=profile, seed=seed)  # fmt: skip
    except (SingularityError, DivergenceError) as e:
        res = e.result  # type: ignore[union-attr]  # both carry the run so far
    close = getattr(controller, "close", None)
    if callable(close):
        close()
    rec = {nm: np.asarray(res[nm]) for nm in names} if names else {}
    return np.asarray(res.metrics_raw), np.asarray(res.final_state), rec


def _process_batch(ws: list[Walker], cs: list[Any], ss: list[Start], steps: np.ndarray,
                   rate: float, substeps: int, delay_cycles: int | None,
                   profile: PlatformProfile, seeds: list[int], sel: np.ndarray | None,
                   workers: int | None) -> BatchResult:
    """:func:`simulate_batch` of controllers that are not all compiled: one :func:`simulate`
    per run, across ``workers`` processes (:class:`~concurrent.futures.ProcessPoolExecutor`;
    1: in this process)."""
    from cybercarpet._processes import worker_pool

    n = len(ws)
    names = [CHANNELS[i] for i in sel] if sel is not None else []
    jobs = [(ws[i], cs[i], ss[i], int(steps[i]) / rate, substeps, delay_cycles, profile,
             seeds[i], names) for i in range(n)]  # fmt: skip
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (or None: every core), got "
                         f"{workers!r}")  # fmt: skip
    if workers == 1 or n == 1:
        out = [_one_run(j) for j in jobs]
    else:
        # two periods here first: the workers inherit the kernels that loads (or compiles:
        # 40 s each from an empty cache otherwise)
        _one_run((ws[0], cs[0], ss[0], 2.0 / rate, substeps, delay_cycles, profile, seeds[0], []))
        with worker_pool(min(workers, n)) as pool:
            out = list(pool.map(_one_run, jobs))
    metrics = np.stack([m for m, _, _ in out])
    final = np.stack([f for _, f, _ in out])
    records = tuple(r for _, _, r in out) if sel is not None else None
    return _batch_result(metrics, final, steps, records, profile)


@loop_kernel
def _plant_advance(s, seg, t0, t1, a, eta, substeps, hint):
    trig = np.empty(6)
    _set_trig(s, trig)
    h = (t1 - t0) / substeps
    for j in range(substeps):
        hint = _integrate(seg, t0 + j * h, t0 + (j + 1) * h, s, trig, a, eta, hint)
    return hint


class Plant:
    """The walker/platform physics on its own, for a live loop against a simulated platform:
    the same integrator as :func:`simulate`, advanced one interval at a time.

    ``advance(t0, t1, a, eta)`` integrates with the accelerations held (use
    ``set_velocity`` first for an ideal velocity servo).  ``state`` is the 9-vector of
    :mod:`cybercarpet.model`; ``walker_pose()`` is what a tracker would see.
    """

    def __init__(self, walker: Walker, start: Start | None = None, substeps: int = 1) -> None:
        self.walker = walker
        self.state = (start or Start()).state()
        self.substeps = _check_substeps(substeps)
        self._hint = 0

    def set_velocity(self, v_m_s: float, omega_rad_s: float) -> None:
        self.state[_m.V] = v_m_s
        self.state[_m.OMEGA] = omega_rad_s

    def advance(self, t0_s: float, t1_s: float, a: float = 0.0, eta: float = 0.0) -> None:
        if not t1_s > t0_s:
            raise ValueError(f"Plant.advance needs t1 > t0, got {t0_s} .. {t1_s}")
        self._hint = _plant_advance(
            self.state, self.walker.table, float(t0_s), float(t1_s), float(a), float(eta),
            self.substeps, self._hint,
        )  # fmt: skip

    def walker_pose(self) -> tuple[float, float, float]:
        """Absolute walker position and heading ``(x, y, theta_w)``."""
        s = self.state
        return float(s[_m.X]), float(s[_m.Y]), float(s[_m.THETA_W])

    def virtual_pose(self) -> tuple[float, float, float]:
        return _m.virtual_pose(self.state)
