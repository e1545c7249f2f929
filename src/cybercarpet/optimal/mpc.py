"""The model-predictive controller ``mpc`` (issue 8, Sect. 2; specification
:class:`cybercarpet.control.predictive.MpcLaw`; docs/mpc.md).

Every update (``mpc_rate_hz``) it solves, approximately, on the model of
:mod:`cybercarpet.optimal.model`::

    min   sum_j h_j l(s_j, u_j) + w_R R_N^2 + w_V |p'_N|^2 + rho sum_j h_j sigma_j
    s.t.  s_0 = the measured state (the walker's position carried ``lookahead_s`` ahead)
          s_(j+1) = RK4(s_j, u_j, W, h_j)                       (model.rk4_step)
          |v_j| <= v_max, |omega_j| <= omega_max                 (hard: the profile)
          |a_j| <= a_max, |eta_j| <= eta_max                     (hard: the profile)
          R_(j+1)^2 <= R_safe^2 + sigma_j,  sigma_j >= 0         (soft: the safe radius)

with ``l`` the benchmark's stage cost (:func:`cybercarpet.analysis.metrics.stage_cost`), the
terminal term the cost-to-go of the walker's relative motion as a double integrator (the
Riccati solution with the cost's weights) and the walker predicted from the velocity and
acceleration observer shared with the perceptual law
(:func:`cybercarpet.motion_observer.motion_observer_update`): its velocity in virtual-world axes
``W(tau) = W_hat + tau_a (1 - exp(-tau / tau_a)) A_hat`` (``W = Rot(theta) V`` in the
controller's virtual frame ``phi = -theta``; the estimated acceleration goes on, decaying
with ``tau_a = accel_tau_s``), starting from the estimate carried over the tracker's latency.

The solve is one real-time iteration (Diehl et al.'s RTI, as acados runs it): one
Gauss-Newton SQP step -- the cost is a sum of squares, so ``H = 2 J_r' J_r`` is positive
semi-definite, the constraints' curvature is left out -- solved by CasADi's bundled
HPIPM (``casadi.conic``; an interior-point method on the stages' Riccati recursion) on the
QP CasADi's derivatives build, in HPIPM's stage order, from the previous plan moved to the
new start time.  The command at every control cycle is the plan's input of the interval
it falls in, then limited so that neither the input nor the next velocity can leave its
bound (bounded by construction, whatever the solver returned).  A solve that fails or
returns an implausible plan leaves the previous plan in force while it covers the time, and
the bounded fallback law (:func:`fallback_command`) otherwise; both are counted in
:attr:`MpcController.stats`.  A solve longer than
``1 / mpc_rate_hz`` is counted as a deadline miss; in the simulator its plan is used all the
same (a simulation is deterministic and does not depend on the machine's speed), in the live
loop -- where the solve runs in a process beside the cycle (:meth:`MpcController.start_background`)
-- the running plan stays in force until the late one arrives.
"""

from __future__ import annotations

import math
import time
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from cybercarpet.analysis.metrics import DEFAULT_THRESHOLDS, OMEGA_WEIGHT
from cybercarpet.control.interface import Command, Measurement
from cybercarpet.control.predictive import MpcLaw
from cybercarpet.limits import PLAUSIBLE
from cybercarpet.motion_observer import MotionEstimate, motion_observer_update
from cybercarpet.optimal import model as _m

__all__ = ["MpcController", "MpcState", "SolveStats", "fallback_command"]

#: HPIPM's options (casadi.conic's "hpipm"; "speed": its fastest mode): residuals to 1e-10,
#: complementarity to 1e-11, so that the step is the QP's solution to 1e-6 -- what the
#: active-set qrqp returned (measured on the QPs of closed-loop runs: 1e-7 at most; with
#: complementarity to 1e-10, 3e-5 on the last turntable input, which hardly moves the cost
#: when the walker is near the centre) -- not merely an interior point near it.  The
#: barrier starts at 0.1 (HPIPM's default 10 left about one QP in 100 stalled at the
#: tolerances' floating-point floor; 5-7 iterations at the median, 13 at most).  Infinite
#: bounds of the step become +-1e4 (HPIPM has no infinite ones; at the interface's default
#: 1e8 the complementarity stalls above 1e-10); a step that large is never plausible.
_HPIPM_OPTIONS = {"mode": "speed", "mu0": 0.1, "res_g_max": 1e-10, "res_b_max": 1e-10,
                  "res_d_max": 1e-10, "res_m_max": 1e-11, "iter_max": 15}
_HPIPM_INF = 1e4
#: HPIPM's return codes (hpipm_common.h)
_HPIPM_STATUS = {1: "maximum number of iterations", 2: "minimum step length", 3: "NaN"}
#: The largest violation of the QP's constraints by a step that used all its iterations.
_QP_FEAS_TOL = 1e-8

#: The status of a usable solve (every QP of its iterations succeeded).
_USABLE = ("Solve_Succeeded",)


@dataclass
class SolveStats:
    """What the solver did, cumulated over a run: solve times [s], counts of the solves that
    missed their deadline, failed (the previous plan stayed in force) or left the fallback
    law in charge, and the last solve's status and predicted trajectory."""

    solve_times_s: list[float] = field(default_factory=list)
    deadline_misses: int = 0
    failures: int = 0
    fallback_cycles: int = 0
    last_status: str = ""
    last_plan_t0_s: float = math.nan
    last_prediction: np.ndarray | None = None

    def summary(self) -> dict[str, float | int]:
        t = np.asarray(self.solve_times_s) * 1e3
        pct = (lambda q: float(np.percentile(t, q))) if t.size else (lambda q: math.nan)
        return {"solves": int(t.size), "solve_ms_median": pct(50), "solve_ms_p99": pct(99),
                "solve_ms_max": float(t.max()) if t.size else math.nan,
                "deadline_misses": self.deadline_misses, "failures": self.failures,
                "fallback_cycles": self.fallback_cycles}  # fmt: skip


class MpcState(NamedTuple):
    """The controller's state between cycles (immutable: :meth:`MpcController.step` returns a
    new one).  ``est``: the walker's position, velocity and acceleration estimate at the
    last tracker sample (:class:`cybercarpet.motion_observer.MotionEstimate`); ``since``: control
    cycles since that sample; ``setpoint``: the drives' velocity set-points the commands
    so far add up to (sampling rule, step 5; None before the first); ``cycle``: control cycles
    stepped; ``plan_cycle``:
    the cycle the plan starts at (-1: none); ``submit_cycle``: the cycle of the last update
    (solved or handed to the background solver; -1: none); ``plan``: the solver's last
    decision vector.  A named tuple: its ``_replace`` is cheap enough for every cycle (a
    dataclass's ``replace`` took 10 us of a 50 us step)."""

    est: MotionEstimate = MotionEstimate()
    since: int = 0
    setpoint: tuple[float, float] | None = None
    cycle: int = 0
    plan_cycle: int = -1
    submit_cycle: int = -1
    plan: np.ndarray | None = None


def _clip(x: float, lim: float) -> float:
    return min(max(x, -lim), lim)


def fallback_command(meas: Measurement, vhat: tuple[float, float], bounds: _m.Bounds,
                     dt_s: float) -> tuple[float, float]:
    """The bounded law in charge when no plan is: the belt follows the walker's estimated
    velocity along it plus a pull ``0.5 (x cos theta + y sin theta)`` towards the centre
    (time constant 0.5 s), the turntable is braked (time constant 0.5 s); both accelerations
    within their bounds."""
    c, s = math.cos(meas.theta_rad), math.sin(meas.theta_rad)
    v_ref = _clip(c * vhat[0] + s * vhat[1] + 0.5 * (meas.x_m * c + meas.y_m * s),
                  bounds.v_max_m_s)  # fmt: skip
    a = _clip((v_ref - meas.v_m_s) / 0.5, bounds.a_max_m_s2)
    eta = _clip(-meas.omega_rad_s / 0.5, bounds.eta_max_rad_s2)
    return a, eta


def _finite_bounds(b: _m.Bounds) -> _m.Bounds:
    """``b`` with each infinite bound replaced by the plausible limit of
    :data:`cybercarpet.limits.PLAUSIBLE` (5 m/s, 2 pi rad/s, 50 m/s^2, 100 rad/s^2): on an
    unbounded platform the optimiser still has a bounded problem, and the controller never
    asks for more than a platform carrying a walker could do."""

    def fin(x: float, lim: float) -> float:
        return x if math.isfinite(x) else lim

    return _m.Bounds(fin(b.v_max_m_s, PLAUSIBLE.v_m_s),
                     fin(b.omega_max_rad_s, PLAUSIBLE.omega_rad_s),
                     fin(b.a_max_m_s2, PLAUSIBLE.a_m_s2),
                     fin(b.eta_max_rad_s2, PLAUSIBLE.eta_rad_s2))


class _Problem:
    """The NLP of one update, built once (module doc), and its solver."""

    def __init__(self, law: MpcLaw, bounds: _m.Bounds, safe_radius_m: float) -> None:
        n = law.intervals
        h0 = 1.0 / law.mpc_rate_hz
        self.h = np.array([h0] + [(law.horizon_s - h0) / (n - 1)] * (n - 1))
        self.tau = np.concatenate([[0.0], np.cumsum(self.h)])  # interval starts and the end
        self.tau_list = self.tau.tolist()  # (the same, for the cycle's bisect)
        #: the times of the RK4 stages of every interval, (n, 4), from the plan's start
        self.stage_times = self.tau[:-1, None] + self.h[:, None] * np.array([0.0, 0.5, 0.5, 1.0])
        self.n = n
        F = _m.rk4_step()
        L = _m.stage_function()
        X = ca.SX.sym("X", _m.NX, n + 1)
        U = ca.SX.sym("U", _m.NU, n)
        S = ca.SX.sym("sigma", n)
        # parameters: s0, c = theta + phi of the walker's frame, W at the 4 stages of every
        # interval (2 x 4n), W at the horizon's end
        self.n_p = _m.NX + 1 + 8 * n + 2
        P = ca.SX.sym("p", self.n_p)
        cw = P[_m.NX]
        wall = ca.reshape(P[_m.NX + 1 : _m.NX + 1 + 8 * n], 2, 4 * n)
        w_end = P[_m.NX + 1 + 8 * n :]
        g = [X[:, 0] - P[: _m.NX]]
        lbg: list[float] = [0.0] * _m.NX
        ubg: list[float] = [0.0] * _m.NX
        J: Any = 0.0
        res: list[Any] = []  # the cost as a sum of squares: the Gauss-Newton residuals
        rw = math.sqrt(OMEGA_WEIGHT)
        r_safe2 = safe_radius_m**2
        for j in range(n):
            hj = float(self.h[j])
            wst = wall[:, 4 * j : 4 * j + 4]
            g.append(F(X[:, j], U[:, j], wst, cw, hj) - X[:, j + 1])
            lbg += [0.0] * _m.NX
            ubg += [0.0] * _m.NX
            g.append(X[0, j + 1] ** 2 + X[1, j + 1] ** 2 - S[j])
            lbg.append(-math.inf)
            ubg.append(r_safe2)
            lj, acc = L(X[:, j], U[:, j], wst[:, 0], cw)
            J += hj * lj + law.radius_penalty * hj * S[j]
            # l = x^2 + y^2 + acc_x^2 + acc_y^2 + w omega^2 (metrics.stage_cost), term by term
            res.append(math.sqrt(hj) * ca.vertcat(X[0, j], X[1, j], acc[0], acc[1],
                                                  rw * X[_m.W, j]))  # fmt: skip
        xn = X[:, n]
        pdot = _m.rhs(xn, ca.DM.zeros(_m.NU), _m.walker_velocity(xn, w_end, cw))
        # the terminal term: the infinite-horizon cost-to-go of the walker's motion relative to
        # the centre as a double integrator p'' = u (the platform's acceleration at the walker,
        # the inertial part of a_app) with the cost's unit weights, |p|^2 + |u|^2 per axis:
        # the Riccati solution P = [[sqrt 2, 1], [1, sqrt 2]] (docs/mpc.md), as squares
        # through its Cholesky factor [[c1, c2], [0, c3]]
        a, b = math.sqrt(2.0), 1.0
        c1, c2, c3 = math.sqrt(a), b / math.sqrt(a), math.sqrt(a - b * b / a)
        wt = law.terminal_weight
        J += wt * (a * (xn[0] ** 2 + xn[1] ** 2) + 2.0 * b * (xn[0] * pdot[0] + xn[1] * pdot[1])
                   + a * (pdot[0] ** 2 + pdot[1] ** 2))  # fmt: skip
        res.append(math.sqrt(wt) * ca.vertcat(c1 * xn[0] + c2 * pdot[0], c3 * pdot[0],
                                              c1 * xn[1] + c2 * pdot[1], c3 * pdot[1]))
        z = ca.vertcat(ca.vec(X), ca.vec(U), S)
        self.nx_all = _m.NX * (n + 1)
        self.nu_all = _m.NU * n
        lo_s, up_s = bounds.state_bounds()
        lo_u, up_u = bounds.input_bounds()
        self.lbx = np.concatenate([np.tile(lo_s, n + 1), np.tile(lo_u, n), np.zeros(n)])
        self.ubx = np.concatenate([np.tile(up_s, n + 1), np.tile(up_u, n), np.full(n, math.inf)])
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        G = ca.vertcat(*g)
        #: the NLP (x: plan, p: parameters, f: objective, g: constraints), for IPOPT (tests)
        self.nlp = {"x": z, "p": P, "f": J, "g": G}
        R = ca.vertcat(*res)
        self.residuals = ca.Function("residuals", [z, P], [R])
        # HPIPM's stage order (casadi.conic's "hpipm": variables [x_0 u_0 x_1 u_1 ...],
        # constraints [gap_0 con_0 gap_1 con_1 ...]; a stage's constraints C x_k + D u_k may
        # hold only its own state and input): the slack sigma_j of R_(j+1) is an input of
        # stage j + 1 beside a_(j+1), eta_(j+1) (the last slack the only input of stage N,
        # followed by a stage N + 1 without state or input: the interface takes no input at
        # its last stage): a permutation of z and g, nothing added
        nx, nu = self.nx_all, self.nu_all
        col: list[int] = []
        for k in range(n + 1):
            col += range(_m.NX * k, _m.NX * (k + 1))  # s_k
            col += range(nx + _m.NU * k, nx + _m.NU * (k + 1)) if k < n else []  # u_k
            col += [nx + nu + k - 1] if k > 0 else []  # sigma_(k-1)
        row = list(range(_m.NX, _m.NX + _m.NX)) + list(range(_m.NX))  # gap_0, s_0 = p
        for k in range(1, n):
            r0 = _m.NX + (_m.NX + 1) * k  # g's rows of interval k: the gap, then R_k^2
            row += list(range(r0, r0 + _m.NX)) + [r0 - 1]
        row.append(_m.NX + (_m.NX + 1) * n - 1)  # R_N^2
        self._col = np.array(col)
        y = z[col]
        Gs = G[row]
        # the Gauss-Newton QP of one real-time iteration at z, in the stage order: min
        # 1/2 d'Hd + q'd subject to the constraints and bounds linearised at z; H = 2 Jr'Jr
        # (positive semi-definite: the cost is a sum of squares; the constraints' curvature
        # is left out, as in acados' Gauss-Newton RTI), q = the objective's exact gradient
        Jr = ca.jacobian(R, y)
        pen = ca.vertcat(ca.DM.zeros(nx + nu, 1), law.radius_penalty * ca.DM(self.h))[col]
        H = 2.0 * ca.mtimes(Jr.T, Jr) + 1e-9 * ca.DM.eye(z.shape[0])
        q = 2.0 * ca.mtimes(Jr.T, R) + pen
        A = ca.jacobian(Gs, y)
        self._qp_data = ca.Function("gn_qp", [z, P], [H, q, A, Gs])
        # HPIPM (Frison and Diehl 2020): an interior-point method on the stages' Riccati
        # recursion, its work linear in the horizon (docs/mpc.md: 2.3 times faster than qrqp)
        self._qp = ca.conic("gn", "hpipm", {"h": H.sparsity(), "a": A.sparsity()},
                            {"N": n + 1, "nx": [_m.NX] * (n + 1) + [0],
                             "nu": [_m.NU] + [_m.NU + 1] * (n - 1) + [1, 0],
                             "ng": [_m.NX] + [1] * n + [0], "error_on_fail": False,
                             "inf": _HPIPM_INF, "hpipm": _HPIPM_OPTIONS})  # fmt: skip
        self._lbx_s, self._ubx_s = self.lbx[col], self.ubx[col]
        self._lbg_s, self._ubg_s = self.lbg[row], self.ubg[row]
        self.iterations = law.iterations
        self.radius_penalty = law.radius_penalty

    def initial_guess(self, s0: np.ndarray, u0: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """A plan that holds ``s0`` (the walker not moving): the cold start."""
        z = np.zeros(self.nx_all + self.nu_all + self.n)
        z[: self.nx_all] = np.tile(s0, self.n + 1)
        z[self.nx_all : self.nx_all + self.nu_all] = np.tile(u0, self.n)
        return z

    def shifted(self, z: np.ndarray, dt_s: float, s0: np.ndarray) -> np.ndarray:
        """The plan ``z`` moved ``dt_s`` later (states interpolated, inputs held, the last
        interval repeated), starting from ``s0``: the warm start of the next update."""
        n = self.n
        xs = z[: self.nx_all].reshape(n + 1, _m.NX)
        us = z[self.nx_all : self.nx_all + self.nu_all].reshape(n, _m.NU)
        t_new = np.minimum(self.tau + dt_s, self.tau[-1])
        out = np.empty_like(z)
        xn = np.column_stack([np.interp(t_new, self.tau, xs[:, i]) for i in range(_m.NX)])
        xn += (s0 - xn[0])[None, :] * np.linspace(1.0, 0.0, n + 1)[:, None]
        out[: self.nx_all] = xn.ravel()
        idx = np.minimum(np.searchsorted(self.tau, t_new[:-1], side="right") - 1, n - 1)
        out[self.nx_all : self.nx_all + self.nu_all] = us[idx].ravel()
        out[self.nx_all + self.nu_all :] = 0.0
        return out

    def solve(self, z0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, str]:
        """``iterations`` Gauss-Newton steps from ``z0`` (full steps: the real-time
        iteration); returns the plan and the QP solver's status of the last step."""
        z = np.asarray(z0, dtype=float).copy()
        for _ in range(self.iterations):
            H, q, A, g = self._qp_data(z, p)
            g = np.asarray(g).ravel()
            zs = z[self._col]
            lba, uba = self._lbg_s - g, self._ubg_s - g
            lbx, ubx = self._lbx_s - zs, self._ubx_s - zs
            sol = self._qp(h=H, g=q, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
            d = np.asarray(sol["x"]).ravel()
            code = int(self._qp.stats()["return_status"])
            # iterations exhausted at the floating-point floor of the tolerances (rare; the
            # step as accurate as a converged one where measured): usable if the step
            # satisfies the QP's constraints (checked only then: 40 us)
            if code == 1:
                ad = np.asarray(A @ d).ravel()
                viol = max(np.max(lba - ad), np.max(ad - uba), np.max(lbx - d), np.max(d - ubx))
                code = 0 if viol <= _QP_FEAS_TOL else code
            if code != 0:
                return z, f"QP failed: HPIPM {_HPIPM_STATUS.get(code, f'status {code}')}"
            z[self._col] = zs + d
        return z, "Solve_Succeeded"

    def plausible(self, z: np.ndarray) -> bool:
        """Whether ``z`` is a usable plan: finite, within the bounds (up to the solver's
        tolerance) and with the walker within 10 m (a diverged iterate is not)."""
        if not np.all(np.isfinite(z)):
            return False
        tol = 1e-6
        lo, up = self.lbx[: self.nx_all + self.nu_all], self.ubx[: self.nx_all + self.nu_all]
        zz = z[: self.nx_all + self.nu_all]
        if np.any(zz < lo - tol * (1 + np.abs(lo))) or np.any(zz > up + tol * (1 + np.abs(up))):
            return False
        xs = self.states(z)
        return bool(np.all(xs[:, 0] ** 2 + xs[:, 1] ** 2 < 100.0))

    def inputs(self, z: np.ndarray) -> np.ndarray:
        return z[self.nx_all : self.nx_all + self.nu_all].reshape(self.n, _m.NU)

    def states(self, z: np.ndarray) -> np.ndarray:
        return z[: self.nx_all].reshape(self.n + 1, _m.NX)


def _rotated(w: tuple[float, float], angles: np.ndarray) -> np.ndarray:
    """``Rot(angle) w`` for every angle: shape ``angles.shape + (2,)``."""
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([c * w[0] - s * w[1], s * w[0] + c * w[1]], axis=-1)


class Preview:
    """Perfect prediction, for studies and tests only (a controller cannot know the walker's
    future): the walker's true velocity ``W`` in virtual-world axes from its table, at any
    time, with the true ``c = theta_0 + phi_0`` (``phi_0 = 0``: the simulator's start).
    ``W`` is tabulated every ``step_s`` with the simulator's RK4 heading and interpolated."""

    def __init__(self, walker: Any, theta0_rad: float, theta_w0_rad: float,
                 step_s: float = 1e-3) -> None:
        n = int(math.ceil(walker.duration_s / step_s)) + 2
        self.c = float(theta0_rad)
        self.t = np.arange(n + 1) * step_s
        tab = _m.walker_stage_velocities(walker, step_s, n, theta_w0_rad)
        self.w = np.vstack([tab[:, :, 0], tab[-1:, :, 3]])

    def velocities(self, stage_times: np.ndarray,
                   t_end: float) -> tuple[float, np.ndarray, np.ndarray]:
        """``(c, W at stage_times (shape + (2,)), W at t_end)``."""
        ws = np.stack([np.interp(stage_times, self.t, self.w[:, i]) for i in (0, 1)], axis=-1)
        we = np.array([np.interp(t_end, self.t, self.w[:, i]) for i in (0, 1)])
        return self.c, ws, we


#: The request's layout in :class:`_Background`'s shared buffer (floats): the observer's
#: estimate (:class:`MotionEstimate`, 9), then these 8, the measurement (6), the plan.
_REQ_EST, _REQ_MISC, _REQ_MEAS, _REQ_PLAN = 0, 9, 17, 23
#: The result's layout: solves written, solve seconds, cycle submitted, status length, plan.
_RES_SEQ, _RES_SECONDS, _RES_CYCLE, _RES_STATUS, _RES_PLAN = 0, 1, 2, 3, 4
_STATUS_BYTES = 200
#: A solver process that has answered nothing for this long is checked for life.
_ALIVE_CHECK_S = 1.0


def _pack_request(buf: np.ndarray, st: MpcState, meas: Measurement, cycle: int) -> None:
    """What the solver process needs of an update, into the shared buffer (no allocation of
    Python objects beyond a few floats: the cycle's side of the hand-over)."""
    sp = st.setpoint
    buf[_REQ_EST:_REQ_MISC] = st.est
    buf[_REQ_MISC:_REQ_MEAS] = (st.since, sp is not None, sp[0] if sp else 0.0,
                                sp[1] if sp else 0.0, st.cycle, st.plan_cycle,
                                st.plan is not None, cycle)  # fmt: skip
    buf[_REQ_MEAS:_REQ_PLAN] = meas
    if st.plan is not None:
        buf[_REQ_PLAN:] = st.plan


def _unpack_request(buf: np.ndarray) -> tuple[MpcState, Measurement, int]:
    """:func:`_pack_request`'s inverse (in the solver process)."""
    e = buf[_REQ_EST:_REQ_MISC].tolist()
    since, has_sp, sp0, sp1, cycle, plan_cycle, has_plan, submitted = \
        buf[_REQ_MISC:_REQ_MEAS].tolist()
    est = MotionEstimate(*e[:7], int(e[7]), int(e[8]))
    st = MpcState(est=est, since=int(since), setpoint=(sp0, sp1) if has_sp else None,
                  cycle=int(cycle), plan_cycle=int(plan_cycle),
                  plan=buf[_REQ_PLAN:].copy() if has_plan else None)  # fmt: skip
    return st, Measurement(*buf[_REQ_MEAS:_REQ_PLAN].tolist()), int(submitted)


class _Background:
    """The update beside the live cycle, in a process of its own: it builds the same
    controller (law, rate, platform) and, for each state and measurement :meth:`submit`
    hands it, builds the update's problem and solves it, while the cycle goes on.  A process
    and not a thread: the problem's preparation is Python and numpy, which hold the
    interpreter lock -- on a thread beside the cycle it delayed cycles by up to the
    interpreter's switch interval (5 ms; measured: 190 overruns in 5000 cycles at 250 Hz).

    The hand-over is shared memory under a lock that the cycle only ever tries (a lock the
    solver holds makes the cycle try again next time), and a semaphore that wakes the
    solver: neither pickles anything nor makes a call that lets go of the interpreter lock,
    so no other thread of the loop's process can take the processor from the cycle there (a
    pipe did both: ``submit`` and ``poll`` took 0.2 ms at the median in the loop, 0.9 ms at
    p99).  :meth:`poll` returns a finished solve once; nothing here ever blocks the cycle.
    A solver process that died is an error of :meth:`poll` (the loop's fault: a safe stop);
    if the loop's process is killed, its solver process ends by itself within half a second."""

    def __init__(self, law: MpcLaw, rate_hz: float, platform: Any, preview: Any,
                 plan_size: int, ready_timeout_s: float = 60.0) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # the loop has threads: no fork
        self._req_raw = ctx.RawArray("d", _REQ_PLAN + plan_size)
        self._res_raw = ctx.RawArray("d", _RES_PLAN + plan_size)
        self._status_raw = ctx.RawArray("c", _STATUS_BYTES)
        self._req = np.frombuffer(self._req_raw, dtype=np.float64)
        self._res = np.frombuffer(self._res_raw, dtype=np.float64)
        self._lock = ctx.Lock()
        self._wake = ctx.Semaphore(0)
        self._stop = ctx.RawValue("b", 0)
        ready = ctx.Event()
        self._proc = ctx.Process(
            target=_serve, name="mpc-solver", daemon=True,
            args=(law, rate_hz, platform, preview, self._req_raw, self._res_raw,
                  self._status_raw, self._lock, self._wake, self._stop, ready))  # fmt: skip
        self._proc.start()
        if not ready.wait(ready_timeout_s):
            self.close()
            raise RuntimeError(f"the MPC's solver process did not start within "
                               f"{ready_timeout_s:g} s")  # fmt: skip
        self._submitted = 0  # updates handed over (the solver answers each, in order)
        self._busy = False
        self._submitted_t_s = math.nan
        self._checked_at = 0.0

    def submit(self, st: Any, meas: Any, cycle: int) -> bool:
        """Hand an update (the controller's state, the measurement) to the solver process;
        False (nothing done) while it is still busy with the last one."""
        if self._busy or not self._lock.acquire(False):
            return False
        try:
            _pack_request(self._req, st, meas, cycle)
        finally:
            self._lock.release()
        self._wake.release()
        self._submitted += 1
        self._busy = True
        self._submitted_t_s = float(meas.t_s)
        self._checked_at = time.monotonic()
        return True

    def poll(self) -> tuple[np.ndarray, str, float, int, float] | None:
        """``(z, status, seconds, cycle submitted, its measurement's time)`` of a finished
        solve, once; else None.

        Raises:
            RuntimeError: the solver process is no longer running.
        """
        if not self._busy:
            return None
        if not self._lock.acquire(False):
            return None  # the solver is writing its answer: next cycle
        try:
            res = self._res
            if res[_RES_SEQ] < self._submitted:
                done = None
            else:
                n = int(res[_RES_STATUS])
                status = bytes(self._status_raw[:n]).decode("utf-8", "replace")
                done = (res[_RES_PLAN:].copy(), status, float(res[_RES_SECONDS]),
                        int(res[_RES_CYCLE]), self._submitted_t_s)
        finally:
            self._lock.release()
        if done is not None:
            self._busy = False
            return done
        now = time.monotonic()
        if now - self._checked_at > _ALIVE_CHECK_S:  # long without an answer: alive?
            self._checked_at = now
            if not self._proc.is_alive():
                raise RuntimeError(f"the MPC's solver process ended (exit code "
                                   f"{self._proc.exitcode})")
        return None

    def close(self) -> None:
        self._stop.value = 1
        self._wake.release()
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)


def _stay_out_of_the_way() -> None:
    """The solver process's scheduling (:func:`_serve`): Linux's ``SCHED_IDLE`` policy, so
    that it runs only on a processor nothing else wants and never preempts the loop's
    threads (at nice +10, its wake-up on each update preempted the loop's thread, whose
    hand-over then took 0.5 ms at the median and 4 ms at p99).  Not pinned to a processor:
    pinned, it would wait for that one while another is idle (docs/mpc.md: the same
    overruns pinned and not).  Elsewhere than Linux: nice +10."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # type: ignore[attr-defined]
    except (AttributeError, OSError):  # not Linux: a lower priority only
        try:
            os.nice(10)
        except (AttributeError, OSError):
            pass


def _serve(law: MpcLaw, rate_hz: float, platform: Any, preview: Any, req_raw: Any,
           res_raw: Any, status_raw: Any, lock: Any, wake: Any, stop: Any, ready: Any) -> None:
    """The solver process of :class:`_Background`: updates in, plans out, until ``stop``.
    On a machine with few cores the loop's cycle, not the solve, must win the processor
    (:func:`_stay_out_of_the_way`)."""
    import os

    _stay_out_of_the_way()
    req = np.frombuffer(req_raw, dtype=np.float64)
    res = np.frombuffer(res_raw, dtype=np.float64)
    ctl = MpcController(law, rate_hz=rate_hz, platform=platform, preview=preview)
    parent = os.getppid()
    ready.set()
    solves = 0
    while True:
        if not wake.acquire(timeout=0.5):
            if os.getppid() != parent:  # the loop's process is gone (killed): so is this one
                return
            continue
        if stop.value:
            return
        with lock:
            st, meas, cycle = _unpack_request(req)
        t0 = time.perf_counter()
        try:
            z0, p = ctl._problem_data(st, meas)
            z, status = ctl.problem.solve(z0, p)
        except Exception as e:  # a solver error is a failed solve, never a dead worker
            pr = ctl.problem
            z, status = np.full(pr.nx_all + pr.nu_all + pr.n, math.nan), f"error: {e}"
        seconds = time.perf_counter() - t0
        text = status.encode("utf-8", "replace")[:_STATUS_BYTES]
        solves += 1
        with lock:
            res[_RES_PLAN:] = z
            res[_RES_SECONDS] = seconds
            res[_RES_CYCLE] = cycle
            res[_RES_STATUS] = len(text)
            status_raw[: len(text)] = text
            res[_RES_SEQ] = solves


class MpcController:
    """The ``mpc`` law as a :class:`~cybercarpet.control.interface.StepController` at
    acceleration level (module doc).  ``stats`` gathers what the solver did over a run."""

    def __init__(self, law: MpcLaw, *, rate_hz: float, platform: Any = None,
                 background: bool = False, preview: Preview | None = None) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        self.law = law
        self._rate = float(rate_hz)
        self._platform = platform
        self.bounds = _finite_bounds(_m.Bounds.of(platform))
        self.cycles_per_update = max(1, round(self._rate / law.mpc_rate_hz))
        from cybercarpet.plant.profiles import load_platform

        profile = None if platform is None else load_platform(platform)
        if law.lookahead_s is not None:
            self.lookahead_s = law.lookahead_s
        elif profile is None or profile.sensing.perfect:
            self.lookahead_s = 0.0
        else:
            sensing = profile.sensing
            self.lookahead_s = sensing.latency_s + 0.5 * sensing.jitter_s + 1.0 / self._rate
        if law.drive_lag_s is not None:
            self.drive_lag_s = law.drive_lag_s
        elif profile is None:
            self.drive_lag_s = 0.0
        else:  # the drives' lag and dead time, as a dead time (module doc)
            d = profile.drives
            self.drive_lag_s = d.lag_s + d.dead_time_cycles / self._rate
        self.problem = _Problem(law, self.bounds, DEFAULT_THRESHOLDS.safe_radius_m)
        self.stats = SolveStats()
        #: perfect prediction instead of the observer's (studies and tests only)
        self.preview = preview
        #: the live loop's solver beside the cycle (None: solved within the step)
        self.background = self._background() if background else None
        self._reported = 0  # solves reported by solver_record

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as what builds it (law, rate, platform, preview): the solver is rebuilt
        where it is unpickled (a worker process of the batch), the figures start afresh."""
        return (_rebuild, (self.law, self._rate, self._platform, self.preview))

    def start_background(self) -> None:
        """Solve beside the cycle from now on (the live loop calls this before its first
        cycle): ``step`` hands each update to a solver process and returns at once, the plan
        in force goes on until the new one arrives.  The figures gathered so far (the loop's
        warm-up step) are reset."""
        if self.background is None:
            self.background = self._background()
        self.stats = SolveStats()
        self._reported = 0

    def _background(self) -> _Background:
        pr = self.problem
        return _Background(self.law, self._rate, self._platform, self.preview,
                           pr.nx_all + pr.nu_all + pr.n)

    def close(self) -> None:
        """Stop the background solver (a no-op without one)."""
        if self.background is not None:
            self.background.close()

    def solver_record(self) -> dict[str, Any] | None:
        """The last plan adopted, once, for the live log's ``/solver`` channel (None when no
        solve has ended since the last call): its time, solve time, status, the running
        counts and the predicted trajectory."""
        s = self.stats
        n = len(s.solve_times_s)
        if n == self._reported:
            return None
        self._reported = n
        rec: dict[str, Any] = {"plan_t0_s": s.last_plan_t0_s, "solve_ms": 1e3 * s.solve_times_s[-1],
                               "status": s.last_status, "solves": n,
                               "deadline_misses": s.deadline_misses, "failures": s.failures,
                               "fallback_cycles": s.fallback_cycles}  # fmt: skip
        x = s.last_prediction
        if x is not None:
            rec.update(predicted_t_s=self.problem.tau.tolist(), predicted_x_m=x[:, _m.X].tolist(),
                       predicted_y_m=x[:, _m.Y].tolist(), predicted_v_m_s=x[:, _m.V].tolist(),
                       predicted_omega_rad_s=x[:, _m.W].tolist())  # fmt: skip
        return rec

    @property
    def rate_hz(self) -> float:
        return self._rate

    @property
    def dt_s(self) -> float:
        return 1.0 / self._rate

    @property
    def level(self) -> str:
        return "acceleration"

    def describe(self) -> str:
        law = self.law
        return (f"mpc: horizon {law.horizon_s:g} s in {law.intervals} intervals, updated at "
                f"{law.mpc_rate_hz:g} Hz, {law.iterations} SQP iteration(s) per update, "
                f"lookahead {self.lookahead_s:.3g} s, rate {self._rate:g} Hz")  # fmt: skip

    def initial_state(self) -> MpcState:
        return MpcState()

    # --- one cycle -------------------------------------------------------------------------

    def _observe(self, st: MpcState, m: Measurement) -> MpcState:
        """The walker's velocity and acceleration observer shared with the perceptual law
        (:func:`cybercarpet.motion_observer.motion_observer_update`), on a new tracker sample;
        ``since`` counts the control cycles since that sample."""
        law = self.law
        est = motion_observer_update(st.est, m.t_s, m.x_m, m.y_m, math.cos(m.theta_rad),
                                     math.sin(m.theta_rad), m.v_m_s, m.omega_rad_s,
                                     law.observer_rad_s, law.gate_m)  # fmt: skip
        return st._replace(est=est, since=0) if est is not st.est else st

    def _start_state(self, st: MpcState, m: Measurement) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
        """The plan's initial state and the walker's velocity and acceleration at its start.

        The plan starts ``drive_lag_s`` from now, with the platform at the velocities set now
        (the drives' lag taken as a dead time: what is set now is delivered that much later),
        and the walker where the estimate of the tracker sample's time, carried over the
        sample's age (``lookahead_s`` plus the cycles since the sample) and the lag along
        eq. (3), puts it -- the platform moving meanwhile at the mean of the delivered and
        the set velocities.  Velocities within their bounds (so the problem is feasible)."""
        e = st.est
        b = self.bounds
        th = m.theta_rad
        v = _clip(m.v_m_s, b.v_max_m_s)
        w = _clip(m.omega_rad_s, b.omega_max_rad_s)
        v_sp, w_sp = st.setpoint if st.setpoint is not None else (v, w)
        lag = self.drive_lag_s
        age = self.lookahead_s + st.since * self.dt_s
        c, s = math.cos(th), math.sin(th)
        # the sample's age with the delivered velocities, then the lag with their mean
        x = e.px + age * (-v * c + w * e.py + e.vwx + 0.5 * age * e.awx)
        y = e.py + age * (-v * s - w * e.px + e.vwy + 0.5 * age * e.awy)
        vw = np.array([e.vwx + age * e.awx, e.vwy + age * e.awy])
        if lag > 0.0:
            vm, wm = 0.5 * (v + v_sp), 0.5 * (w + w_sp)
            thm = th + 0.5 * lag * wm
            cm, sm = math.cos(thm), math.sin(thm)
            x, y = (x + lag * (-vm * cm + wm * y + vw[0] + 0.5 * lag * e.awx),
                    y + lag * (-vm * sm - wm * x + vw[1] + 0.5 * lag * e.awy))
            vw = vw + lag * np.array([e.awx, e.awy])
            th = th + lag * wm
            v, w = _clip(v_sp, b.v_max_m_s), _clip(w_sp, b.omega_max_rad_s)
        return np.array([x, y, th, v, w]), vw, np.array([e.awx, e.awy])

    def _problem_data(self, st: MpcState, m: Measurement) -> tuple[np.ndarray, np.ndarray]:
        """The warm start and the parameters of an update at this cycle."""
        s0, vw, aw = self._start_state(st, m)
        th = m.theta_rad
        pr = self.problem
        if self.preview is not None:
            t_abs = st.cycle * self.dt_s + self.lookahead_s + self.drive_lag_s
            c_frame, w_st, w_end = self.preview.velocities(t_abs + pr.stage_times,
                                                           t_abs + pr.tau[-1])  # fmt: skip
        else:
            # the prediction (module doc): W(tau) = W_hat + tau_a (1 - exp(-tau / tau_a)) A_hat
            # in the controller's virtual frame phi = -theta (W = Rot(theta) V), the speed
            # held within the plausible top speed
            c, s = math.cos(th), math.sin(th)
            rot = np.array([[c, -s], [s, c]])
            w0, a0 = rot @ vw, rot @ aw
            ta = self.law.accel_tau_s
            times = np.append(pr.stage_times.ravel(), pr.tau[-1])
            gain = ta * -np.expm1(-times / ta) if ta > 0.0 else np.zeros_like(times)
            ws = w0[None, :] + gain[:, None] * a0[None, :]
            speed = np.hypot(ws[:, 0], ws[:, 1])
            cap = PLAUSIBLE.v_m_s
            ws *= np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
            c_frame = 0.0
            w_st, w_end = ws[:-1].reshape(pr.n, 4, 2), ws[-1]
        # the parameter layout of _Problem: s0, c, W at the stages (column-major 2 x 4n), W end
        p = np.concatenate([s0, [c_frame], w_st.reshape(-1, 2).ravel(), w_end])
        if st.plan is None:
            z0 = pr.initial_guess(s0)
        else:
            z0 = pr.shifted(st.plan, (st.cycle - st.plan_cycle) * self.dt_s, s0)
        return z0, p

    def _update(self, st: MpcState, m: Measurement) -> MpcState:
        """Solve now (the simulator's way) and adopt the plan."""
        z0, p = self._problem_data(st, m)
        t0 = time.perf_counter()
        z, status = self.problem.solve(z0, p)
        return self._adopt(st, z, status, time.perf_counter() - t0, st.cycle, m.t_s)

    def _adopt(self, st: MpcState, z: np.ndarray, status: str, elapsed: float, cycle: int,
               t_s: float) -> MpcState:
        """Take a finished solve (submitted at ``cycle``) as the plan, if usable."""
        pr = self.problem
        stats = self.stats
        stats.solve_times_s.append(elapsed)
        stats.last_status = status
        if elapsed > 1.0 / self.law.mpc_rate_hz:
            stats.deadline_misses += 1
        if status not in _USABLE or not pr.plausible(z):
            stats.failures += 1
            return st
        stats.last_plan_t0_s = t_s
        stats.last_prediction = pr.states(z)
        return st._replace(plan=z, plan_cycle=cycle)

    def _plan_input(self, st: MpcState) -> tuple[float, float] | None:
        """The plan's input for this cycle, or None if no plan covers it."""
        if st.plan is None:
            return None
        pr = self.problem
        t = (st.cycle - st.plan_cycle) * self.dt_s
        if t >= pr.tau[-1]:
            return None
        j = min(bisect_right(pr.tau_list, t) - 1, pr.n - 1)  # the interval t falls in
        k = pr.nx_all + _m.NU * j  # its input in the decision vector (``inputs``' layout)
        return float(st.plan[k]), float(st.plan[k + 1])

    def _bounded(self, a: float, eta: float, m: Measurement,
                 setpoint: tuple[float, float] | None = None) -> tuple[float, float]:
        """``(a, eta)`` within their bounds and such that the next set-points stay within
        theirs (``|v_sp + a T| <= v_max``; ``setpoint`` the drives' set-points so far, None:
        the measured velocities)."""
        b, dt = self.bounds, self.dt_s
        v, w = setpoint if setpoint is not None else (m.v_m_s, m.omega_rad_s)
        a = _clip(a, b.a_max_m_s2)
        eta = _clip(eta, b.eta_max_rad_s2)
        if math.isfinite(b.v_max_m_s):
            a = min(max(a, (-b.v_max_m_s - v) / dt), (b.v_max_m_s - v) / dt)
        if math.isfinite(b.omega_max_rad_s):
            eta = min(max(eta, (-b.omega_max_rad_s - w) / dt), (b.omega_max_rad_s - w) / dt)
        return a, eta

    def step(self, state: MpcState, meas: Measurement) -> tuple[Command, MpcState]:
        st = self._observe(state, meas)
        bg = self.background
        due = st.submit_cycle < 0 or st.cycle - st.submit_cycle >= self.cycles_per_update
        if bg is None:
            if due:  # every update period, whether the last one succeeded or not
                st = self._update(st._replace(submit_cycle=st.cycle), meas)
        else:
            done = bg.poll()
            if done is not None:  # the plan starts where it was asked for: its measurement
                st = self._adopt(st, *done)
            if due:  # the problem is built and solved in the worker: the cycle only hands over
                if bg.submit(st, meas, st.cycle):  # busy: the solve in flight is late
                    st = st._replace(submit_cycle=st.cycle)  # (counted when it ends)
        u = self._plan_input(st)
        if u is None or not (math.isfinite(u[0]) and math.isfinite(u[1])):
            self.stats.fallback_cycles += 1
            u = fallback_command(meas, (st.est.vwx, st.est.vwy), self.bounds, self.dt_s)
        a, eta = self._bounded(u[0], u[1], meas, st.setpoint)
        if not (math.isfinite(a) and math.isfinite(eta)):  # a non-finite measurement
            self.stats.fallback_cycles += 1
            a, eta = 0.0, 0.0
        v_sp, w_sp = st.setpoint if st.setpoint is not None else (meas.v_m_s, meas.omega_rad_s)
        b = self.bounds
        v_sp = _clip(v_sp + a * self.dt_s, b.v_max_m_s) if math.isfinite(v_sp) else 0.0
        w_sp = _clip(w_sp + eta * self.dt_s, b.omega_max_rad_s) if math.isfinite(w_sp) else 0.0
        cmd = Command(a, eta, 0.0, 0.0, 0.0, 0.0, v_sp, w_sp, st.est.vwx, st.est.vwy, 1.0)
        return cmd, st._replace(cycle=st.cycle + 1, since=st.since + 1, setpoint=(v_sp, w_sp))


def _rebuild(law: MpcLaw, rate_hz: float, platform: Any, preview: Preview | None) -> MpcController:
    """:meth:`MpcController.__reduce__`'s constructor."""
    return MpcController(law, rate_hz=rate_hz, platform=platform, preview=preview)
