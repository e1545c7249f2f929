"""The offline optimum: full-horizon optimal control of the platform with full knowledge of
the walk (issue 8, Sect. 3) -- the yardstick no causal controller can beat.

The problem as solved (docs/optimal.md has it with the figures).  On the sample grid
``t_k = k h`` (``h = 1 / rate_hz``, the platform's drive-update rate, 250 Hz by default; ``N``
intervals, ``T = N h``), with the model of :mod:`cybercarpet.optimal.model` (state ``s = (x,
y, theta, v, omega)``, input ``u = (a, eta)`` held over each interval, the walker's velocity
``W`` in virtual-world axes known at the four RK4 stages of every interval)::

    minimise    J = sum_(k<N) h L(s_k, u_k, W_k, c) / T  +  rho sum_(k<=N) h_k sigma_k / T
    over        s_0 .. s_N, u_0 .. u_(N-1), sigma_0 .. sigma_N
    subject to  s_(k+1) = F(s_k, u_k, W_k, c, h)         (one RK4 step: the simulator's)
                s_0 = the start
                |v_k| <= v_max, |omega_k| <= omega_max  (k = 1 .. N)
                |a_k| <= a_max, |eta_k| <= eta_max      (k = 0 .. N-1)
                x_k^2 + y_k^2 <= R_safe^2 + sigma_k,  sigma_k >= 0

``L`` is :func:`cybercarpet.analysis.metrics.stage_cost` (``R^2 + |a_app|^2 + 0.25
omega^2``) on the model's symbols, so ``sum h L / T`` is the benchmark's ``cost`` with the
zero-order-hold weights of :mod:`cybercarpet.analysis.metrics` (the last sample weighs 0).
``v`` is linear and ``omega`` is linear between the samples (the input is held), so the
velocity bounds at the samples hold at every instant.  The radius bound is soft: ``sigma_k``
is the excess of ``R^2`` over ``R_safe^2 = 2.2^2 m^2`` (``Thresholds.safe_radius_m``), paid
at ``rho`` = :data:`RADIUS_PENALTY` per m^2 of time-mean excess -- an exact (L1) penalty: where
a walk can be kept within the safe radius at all, a ``rho`` larger than the bound's
multiplier keeps it there exactly, and where it cannot (a walk faster than the belt), the
problem stays feasible and the walker goes out as little as the cost allows.  The bounds in
the problem are :data:`BOUND_MARGIN` (relative) inside the profile's, so the solver's own
tolerance cannot put the plan a hair beyond them.

Direct multiple shooting, vectorised: the ``N`` defects are one call of ``F.map(N)`` and the
``N`` stage costs one of ``L.map(N)`` (building the problem takes well under a second for
15,000 intervals); IPOPT with MUMPS and the exact Hessian (CasADi's ``nlpsol``).

Why it is a lower bound.  The optimum is computed for the platform's bounds without drive
lag, dead time or sensing error: a bounded drive without lag delivers any acceleration
within the bounds at once.  Every trajectory a controller can make the laggy ``prototype``
drive deliver -- whatever it measured, however it predicted -- is a trajectory of the same
kinematics whose delivered ``|v|, |omega|, |a|, |eta|`` stay within the same bounds (the drive
clips them, :mod:`cybercarpet.plant.drives`), so it is a feasible point of this problem,
and its cost is at least the problem's minimum.  Lag, dead time and noise only take
trajectories away.  (Up to the solver: IPOPT finds a local minimum; see the warm starts.)

Warm starts.  IPOPT finds local minima on this problem (issue 8: a cold start came out up to
25 % above a start from a controller's run).  :func:`solve_walk` therefore starts from the
``fine_starts`` (2) of least own objective among ``warm_starts`` -- the records of
controllers' runs on the walk (mappings with ``t, x, y, theta, v, omega, a, eta``, as
:attr:`SimulationResult.data`; :func:`warm_start_runs` simulates a few) -- and, if asked, a
cold start, and keeps the best.  A run's own
trajectory is a feasible point (its delivered accelerations within the bounds, the
kinematics exact), so the result is never worse than the best start itself: if IPOPT ends
above a start's own objective, the start's trajectory is kept.

The result is replayed through the simulator (:class:`PlanController` on the lag-free
profile), so every figure comes from the same code as every controller's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from cybercarpet.analysis.bench import DEFAULT_RATE_HZ, START
from cybercarpet.analysis.metrics import DEFAULT_THRESHOLDS, felt_metrics
from cybercarpet.control.interface import Command, Measurement
from cybercarpet.optimal.model import (
    NU,
    NX,
    Bounds,
    rk4_step,
    stage_function,
    walker_stage_velocities,
)
from cybercarpet.plant.profiles import DriveModel, PlatformProfile, SensingModel, load_platform
from cybercarpet.simulation import SimulationResult, Start, simulate
from cybercarpet.walker import Walker

__all__ = [
    "BOUND_MARGIN",
    "COLD",
    "RADIUS_PENALTY",
    "WARM_START_CHANNELS",
    "OptimumError",
    "OptimumResult",
    "PlanController",
    "lag_free",
    "solve_walk",
    "warm_start_runs",
]

#: Penalty ``rho`` per m^2 of time-mean excess of ``R^2`` over the safe radius squared (the
#: soft radius bound, module doc).  The cost of a walk is of order 1 (m^2, (m/s^2)^2); a
#: bound multiplier above 1e3 would mean that a millimetre more of radius saves more cost
#: than the whole walk has.
RADIUS_PENALTY = 1e3
#: The problem's bounds lie this much (relative) inside the profile's (module doc).
BOUND_MARGIN = 1e-6
#: The name of the cold start among the starts of :func:`solve_walk`.
COLD = "cold"
#: The channels a warm start must have (as :attr:`SimulationResult.data`).
WARM_START_CHANNELS = ("t", "x", "y", "theta", "v", "omega", "a", "eta")
#: How the intervals' functions are mapped (CasADi ``Function.map``): serially -- measured at
#: 3,000 intervals on a shared 2-core machine, two threads took 4.1 s of function evaluations
#: against 3.0 s serially (they compete with MUMPS and with the other processes).
MAP = ("serial",)
#: IPOPT's defaults here: tolerance and iteration limit of one solve.
DEFAULT_TOL = 1e-8
DEFAULT_MAX_ITER = 500
#: The coarse grid of the multigrid start [Hz] (:func:`solve_walk`'s ``coarse_hz``, off by
#: default): every start is solved on it, the best solution (primal and dual) interpolated to
#: the fine grid and solved there.
COARSE_HZ = 50.0
#: How many starts (those of least own objective) :func:`solve_walk` solves on the fine grid:
#: two, measured on three 60 s walks at 250 Hz (docs/optimal.md): the best minimum of all
#: starts on each, in 28-45 s, where the multigrid start took as long and missed it by 6 % on
#: explore#0.
FINE_STARTS = 2
#: IPOPT's options for every solve (measured on explore#0 at 250 Hz, docs/optimal.md):
#: - the adaptive barrier update (Nocedal, Waechter, Waltz 2009): 17 iterations where the
#:   monotone one took 22 (12 s of walk, from the tuned backstepping run);
#: - no bound relaxation: with IPOPT's default (1e-8) the slacks ``sigma_k`` went to -1e-8
#:   and earned the objective a negative penalty (-1e-5, 3e-5 relative);
#: - MUMPS without its weighted-matching permutation (MC64) and with the AMD ordering: its
#:   analysis of the 200,000-row KKT matrix of a 60 s walk took 4-10 s per solve with the
#:   defaults, 0.1 s so (the matrix is block-banded: there is nothing to match or reorder
#:   cleverly); the factorisations are as fast and the iterations the same.
IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.mu_strategy": "adaptive", "ipopt.bound_relax_factor": 0.0,
    "ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_pivot_order": 0,
}  # fmt: skip
#: IPOPT's options for the fine solve of the multigrid start, started from the coarse
#: solution's primal and dual values (IPOPT's warm start): a small initial barrier and
#: starting values kept (nearly) where they are, as they come from a solution.
WARM_OPTIONS: dict[str, Any] = {
    "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
    "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_bound_frac": 1e-9,
    "ipopt.warm_start_slack_bound_push": 1e-9, "ipopt.warm_start_slack_bound_frac": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
}  # fmt: skip


class OptimumError(ValueError):
    """An input :func:`solve_walk` cannot use; the message names it."""


def lag_free(platform: PlatformProfile | str) -> PlatformProfile:
    """``platform``'s bounds without drive lag, dead time or sensing error: the platform the
    optimum is computed for and replayed on (module doc: why that is a lower bound)."""
    p = load_platform(platform)
    d = p.drives
    drives = DriveModel(v_max_m_s=d.v_max_m_s, a_max_m_s2=d.a_max_m_s2,
                        omega_max_rad_s=d.omega_max_rad_s, eta_max_rad_s2=d.eta_max_rad_s2)
    name = p.name if p.ideal else f"{p.name}-lag-free"
    return PlatformProfile(name, drives, SensingModel(),
                           f"{p.name}'s bounds; no drive lag, no dead time, a perfect tracker")


# --- the plan, replayed ----------------------------------------------------------------------


@dataclass(frozen=True)
class PlanController:
    """A :class:`~cybercarpet.control.interface.StepController` at acceleration level that
    emits a plan: ``(a_k, eta_k)`` at sample ``k = round(t_s / dt_s)`` (zero past the plan's
    end).  Stateless; it reads only the measurement's time, so it is meant for the perfect
    tracker (the measurement of ``t_k`` at ``t_k``), where a lag-free bounded drive delivers
    the planned accelerations exactly."""

    a_m_s2: np.ndarray = field(repr=False)
    eta_rad_s2: np.ndarray = field(repr=False)
    rate_hz: float = DEFAULT_RATE_HZ
    name: str = "optimum"

    def __post_init__(self) -> None:
        a = np.array(self.a_m_s2, dtype=float).ravel()
        eta = np.array(self.eta_rad_s2, dtype=float).ravel()
        if a.shape != eta.shape:
            raise ValueError(f"PlanController: a has {a.size} samples, eta {eta.size}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(eta))):
            raise ValueError("PlanController: the plan must be finite")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"PlanController.rate_hz must be finite > 0, got {self.rate_hz!r}")
        a.flags.writeable = False
        eta.flags.writeable = False
        object.__setattr__(self, "a_m_s2", a)
        object.__setattr__(self, "eta_rad_s2", eta)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def level(self) -> str:
        return "acceleration"

    def describe(self) -> str:
        return f"{self.name}: a planned (a, eta) of {self.a_m_s2.size} samples at " \
               f"{self.rate_hz:g} Hz"

    def initial_state(self) -> None:
        return None

    def step(self, state: None, meas: Measurement) -> tuple[Command, None]:
        k = round(meas.t_s * self.rate_hz)
        if 0 <= k < self.a_m_s2.size:
            a, eta = float(self.a_m_s2[k]), float(self.eta_rad_s2[k])
        else:
            a = eta = 0.0
        return Command(a, eta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), None


# --- the problem -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Problem:
    """The NLP of one walk (module doc), built once, solved from every start."""

    solver: Any
    warm_solver: Any  # the same NLP, IPOPT started from given primal and dual values
    n: int
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    p: np.ndarray
    objective: Any  # z, p -> J (the start's own objective)
    model_cost: Any  # z, p -> the model's cost, J without the radius penalty
    s0: np.ndarray
    bounds: Bounds
    r2_safe: float


def _interval_functions(c: float, h: float, n: int) -> tuple[ca.Function, ...]:
    """One interval's pieces as SX functions of ``(s_k, u_k, W_k)``, each to be mapped over
    the ``n`` intervals: the RK4 step and the stage cost; with their Jacobian and gradient
    in ``(s, u)``; and the upper triangle of the Hessian in ``(s, u)`` of the interval's part
    of the Lagrangian, ``lam_f l / n + lam . F + mu (x^2 + y^2)`` (the defect's ``-s_(k+1)``
    and the slack are linear)."""
    s = ca.SX.sym("s", NX)
    u = ca.SX.sym("u", NU)
    w = ca.SX.sym("w", 2, 4)
    su = ca.vertcat(s, u)
    nxt = rk4_step()(s, u, w, c, h)
    l_k = stage_function()(s, u, w[:, 0], c)[0]
    lam_f = ca.SX.sym("lam_f")
    lam = ca.SX.sym("lam", NX)
    mu = ca.SX.sym("mu")
    lag = lam_f * l_k / n + ca.dot(lam, nxt) + mu * (s[0] * s[0] + s[1] * s[1])
    hess = ca.hessian(lag, su)[0]
    iu, ju = np.triu_indices(NX + NU)
    triu = ca.vertcat(*[hess[int(a), int(b)] for a, b in zip(iu, ju, strict=True)])
    fg = ca.Function("interval", [s, u, w], [nxt, l_k])
    grad = ca.Function("interval_grad", [s, u, w], [ca.gradient(l_k, su)])
    jac = ca.Function("interval_jac", [s, u, w], [ca.vec(ca.jacobian(nxt, su))])
    hl = ca.Function("interval_hess", [s, u, w, lam_f, lam, mu], [triu])
    return tuple(fn.map(n, *MAP) for fn in (fg, grad, jac, hl))


def _sparse(nrow: int, ncol: int, rows: np.ndarray, cols: np.ndarray, values: Any) -> Any:
    """The ``nrow x ncol`` MX matrix with ``values[m]`` at ``(rows[m], cols[m])`` (distinct
    positions), in the column-major order CasADi stores nonzeros in."""
    order = np.lexsort((rows, cols))
    sp = ca.Sparsity.triplet(nrow, ncol, rows[order].tolist(), cols[order].tolist())
    return ca.MX(sp, values[order.tolist()])


def _nlp(walker: Walker, bounds: Bounds, rate_hz: float, start: Start, n: int, tol: float,
         max_iter: int, extra: Mapping[str, Any] | None = None) -> _Problem:  # fmt: skip
    """The NLP of the module doc, with its derivatives assembled interval by interval.

    CasADi could differentiate the whole problem, but its Hessian of the mapped intervals
    through the MX graph costs ~0.1 s per 1,000 intervals and iteration, and expanding it
    into one SX graph takes minutes to build at 15,000 intervals; the derivatives of one
    interval, mapped, and placed into the (block-banded) sparsity by index are exact and
    cost a few milliseconds (the objective, constraints and derivatives are those CasADi
    would form: a test compares them)."""
    h = 1.0 / rate_hz
    c = start.theta_rad  # c = theta + phi, phi(0) = 0 (model doc)
    wst = walker_stage_velocities(walker, h, n, start.theta_w_rad)  # psi(0) = theta_w - phi
    fg, gr, jac, hl = _interval_functions(c, h, n)
    nxv, nuv, ns = NX * (n + 1), NU * n, n + 1
    nz_ = nxv + nuv + ns
    ng = NX * n + n + 1
    z = ca.MX.sym("z", nz_)
    p_sym = ca.MX.sym("p", 8 * n)
    X = ca.reshape(z[:nxv], NX, n + 1)
    U = ca.reshape(z[nxv : nxv + nuv], NU, n)
    S = z[nxv + nuv :]
    P = ca.reshape(p_sym, 2, 4 * n)  # column 4k + j: stage j of interval k
    Xk = X[:, :n]
    nxt, l_k = fg(Xk, U, P)
    f = ca.sum2(l_k) / n + RADIUS_PENALTY * ca.sum1(S) / n
    g = ca.vertcat(ca.vec(nxt - X[:, 1:]), ca.vec(X[0, :] ** 2 + X[1, :] ** 2) - S)
    # gradient of f
    gl = gr(Xk, U, P)
    jf = jac(Xk, U, P)
    grad = ca.vertcat(ca.vec(ca.horzcat(gl[:NX, :], ca.DM.zeros(NX, 1))) / n,
                      ca.vec(gl[NX:, :]) / n, ca.DM.ones(ns) * (RADIUS_PENALTY / n))  # fmt: skip
    # Jacobian of g: defect rows 5k + i, radius rows 5n + k
    k = np.arange(n)
    ii, jj = np.meshgrid(np.arange(NX), np.arange(NX + NU), indexing="ij")  # vec() order:
    loc = (jj * NX + ii).ravel()  # entry (i, j) of the 5 x 7 block is element j*5 + i
    col_of = np.concatenate([np.arange(NX), nxv + np.arange(NU)])  # (s_k, u_k) of k = 0
    step_of = np.concatenate([np.full(NX, NX), np.full(NU, NU)])
    r_def = (NX * k[:, None] + ii.ravel()[None, :]).ravel()
    c_def = (col_of[jj.ravel()][None, :] + k[:, None] * step_of[jj.ravel()][None, :]).ravel()
    v_def_idx = (35 * k[:, None] + loc[None, :]).ravel()
    rk = np.arange(n + 1)
    rows = np.concatenate([r_def, (NX * k[:, None] + np.arange(NX)).ravel(),
                           NX * n + rk, NX * n + rk, NX * n + rk])  # fmt: skip
    cols = np.concatenate([c_def, (NX * (k[:, None] + 1) + np.arange(NX)).ravel(),
                           NX * rk, NX * rk + 1, nxv + nuv + rk])  # fmt: skip
    vals = ca.vertcat(ca.vec(jf)[v_def_idx.tolist()], -ca.DM.ones(NX * n),
                      2.0 * X[0, :].T, 2.0 * X[1, :].T, -ca.DM.ones(ns))  # fmt: skip
    jac_g = _sparse(ng, nz_, rows, cols, vals)
    # upper triangle of the Lagrangian's Hessian: one 7 x 7 block per interval, 2 mu_n at
    # the last sample's (x, y)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", ng)
    lam = ca.reshape(lam_g[: NX * n], NX, n)
    mu = lam_g[NX * n :]
    tri = hl(Xk, U, P, lam_f, lam, mu[:n].T)
    iu, ju = np.triu_indices(NX + NU)
    h_rows = (col_of[iu][None, :] + k[:, None] * step_of[iu][None, :]).ravel()
    h_cols = (col_of[ju][None, :] + k[:, None] * step_of[ju][None, :]).ravel()
    rows_h = np.concatenate([h_rows, [NX * n, NX * n + 1]])
    cols_h = np.concatenate([h_cols, [NX * n, NX * n + 1]])
    vals_h = ca.vertcat(ca.vec(tri), 2.0 * mu[n], 2.0 * mu[n])
    hess = _sparse(nz_, nz_, rows_h, cols_h, vals_h)
    opts = {
        "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
        "ipopt.linear_solver": "mumps", "ipopt.hessian_approximation": "exact",
        "ipopt.tol": tol, "ipopt.max_iter": max_iter,
        "grad_f": ca.Function("nlp_grad_f", [z, p_sym], [f, grad], ["x", "p"],
                              ["f", "grad_f_x"]),
        "jac_g": ca.Function("nlp_jac_g", [z, p_sym], [g, jac_g], ["x", "p"],
                             ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [z, p_sym, lam_f, lam_g], [hess],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }  # fmt: skip
    opts.update(IPOPT_OPTIONS)
    opts.update(extra or {})
    nlp = {"x": z, "p": p_sym, "f": f, "g": g}
    solver = ca.nlpsol("optimum", "ipopt", nlp, opts)
    warm_solver = ca.nlpsol("optimum_warm", "ipopt", nlp, {**opts, **WARM_OPTIONS})
    # bounds of z = (vec X, vec U, sigma), the profile's made BOUND_MARGIN tighter
    shrink = 1.0 - BOUND_MARGIN
    xl, xu = bounds.state_bounds()
    ul, uu = bounds.input_bounds()
    s0 = start.state()
    s0 = np.array([s0[0], s0[1], start.theta_rad, start.v_m_s, start.omega_rad_s])
    lx = np.tile(np.array(xl) * shrink, (n + 1, 1))
    ux = np.tile(np.array(xu) * shrink, (n + 1, 1))
    lx[0] = ux[0] = s0
    lu = np.tile(np.array(ul) * shrink, (n, 1))
    uu_ = np.tile(np.array(uu) * shrink, (n, 1))
    lbx = np.concatenate([lx.ravel(), lu.ravel(), np.zeros(ns)])
    ubx = np.concatenate([ux.ravel(), uu_.ravel(), np.full(ns, np.inf)])
    lbg = np.concatenate([np.zeros(NX * n), np.full(ns, -np.inf)])
    ubg = np.concatenate([np.zeros(NX * n), np.full(ns, DEFAULT_THRESHOLDS.safe_radius_m**2)])
    # vec(P) is column-major: stage j of interval k, wst[k, :, j], at 8k + 2j
    p = np.transpose(wst, (0, 2, 1)).ravel()
    objective = ca.Function("J", [z, p_sym], [f])
    model_cost = ca.Function("cost", [z, p_sym], [ca.sum2(l_k) / n])
    return _Problem(solver, warm_solver, n, lbx, ubx, lbg, ubg, p, objective, model_cost, s0,
                    bounds, DEFAULT_THRESHOLDS.safe_radius_m**2)  # fmt: skip


def _pack(prob: _Problem, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The decision vector of state ``X`` (``N+1 x 5``) and input ``U`` (``N x 2``), clipped
    into the problem's bounds, with the slacks that make the radius constraints hold."""
    n = prob.n
    sigma = np.maximum(X[:, 0] ** 2 + X[:, 1] ** 2 - prob.r2_safe, 0.0)
    z = np.concatenate([X.ravel(), U.ravel(), sigma])
    return np.clip(z, prob.lbx, prob.ubx) if n else z


def _unpack(prob: _Problem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = prob.n
    X = z[: NX * (n + 1)].reshape(n + 1, NX)
    U = z[NX * (n + 1) : NX * (n + 1) + NU * n].reshape(n, NU)
    return X, U


def _start_of(prob: _Problem, data: Mapping[str, Any], rate_hz: float) -> np.ndarray:
    """The decision vector of a controller's run ``data`` (channels
    :data:`WARM_START_CHANNELS` on the sample grid): its states at the samples and its
    delivered accelerations.  A run shorter than the problem is extended at rest."""
    missing = [c for c in WARM_START_CHANNELS if c not in data]
    if missing:
        raise OptimumError(f"warm start: the run lacks channel(s) {', '.join(missing)} "
                           f"(needs {', '.join(WARM_START_CHANNELS)})")  # fmt: skip
    t = np.asarray(data["t"], dtype=float)
    if t.size < 2 or not math.isclose(float(t[1] - t[0]), 1.0 / rate_hz, rel_tol=1e-6):
        raise OptimumError(f"warm start: the run's samples must be {1.0 / rate_hz:g} s apart "
                           f"(rate_hz {rate_hz:g}), got {t.size} samples")  # fmt: skip
    n = prob.n
    cols = [np.asarray(data[c], dtype=float) for c in ("x", "y", "theta", "v", "omega")]
    X = np.empty((n + 1, NX))
    m = min(n + 1, t.size)
    for i, col in enumerate(cols):
        X[:m, i] = col[:m]
        X[m:, i] = col[m - 1] if i < 3 else 0.0
    U = np.zeros((n, NU))
    k = min(n, t.size)
    U[:k, 0] = np.asarray(data["a"], dtype=float)[:k]
    U[:k, 1] = np.asarray(data["eta"], dtype=float)[:k]
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise OptimumError("warm start: the run has non-finite samples")
    return _pack(prob, X, U)


def _cold_start(prob: _Problem) -> np.ndarray:
    """The platform at rest at its start, the walker where it starts, no input."""
    X = np.tile(prob.s0, (prob.n + 1, 1))
    return _pack(prob, X, np.zeros((prob.n, NU)))


@dataclass(frozen=True)
class _Solve:
    name: str
    z: np.ndarray
    objective: float
    status: str
    iterations: int
    time_s: float
    start_objective: float
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)


def _solve(prob: _Problem, name: str, z0: np.ndarray,
           duals: tuple[np.ndarray, np.ndarray] | None = None) -> _Solve:
    """IPOPT from ``z0``; with ``duals`` (``lam_x``, ``lam_g``), IPOPT's warm start from
    them (:data:`WARM_OPTIONS`)."""
    j0 = float(prob.objective(z0, prob.p))
    solver = prob.solver if duals is None else prob.warm_solver
    kw = {} if duals is None else {"lam_x0": duals[0], "lam_g0": duals[1]}
    t0 = time.perf_counter()
    sol = solver(x0=z0, p=prob.p, lbx=prob.lbx, ubx=prob.ubx, lbg=prob.lbg, ubg=prob.ubg, **kw)
    elapsed = time.perf_counter() - t0
    st = solver.stats()
    z = np.asarray(sol["x"]).ravel()
    return _Solve(name, z, float(sol["f"]), str(st.get("return_status", "unknown")),
                  int(st.get("iter_count", -1)), elapsed, j0,
                  np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())


def _lift(coarse: _Problem, fine: _Problem, s: _Solve) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:  # fmt: skip
    """The coarse solution ``s`` on the fine grid (``fine.n = r coarse.n``): the states and
    the costates (the defects' multipliers, ``dJ/ds``, independent of the grid) linear in
    time between the coarse samples, the inputs held over each coarse interval; the
    multipliers of the per-sample constraints (bounds, radius), whose share of the objective
    is ``h / T``, divided by ``r``.  Returns ``(z, lam_x, lam_g)``."""
    m, n = coarse.n, fine.n
    r = n // m
    tc, tf = np.arange(m + 1) * r, np.arange(n + 1)

    def states(a: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(tf, tc, a[:, i]) for i in range(a.shape[1])])

    X, U = _unpack(coarse, s.z)
    z = _pack(fine, states(X), np.repeat(U, r, axis=0))
    assert s.lam_x is not None and s.lam_g is not None
    lx, lg = s.lam_x, s.lam_g
    nxc, nuc = NX * (m + 1), NU * m
    lxs = states(lx[:nxc].reshape(m + 1, NX)) / r
    lxs[0] = lx[:NX]  # s_0 is fixed: its multiplier is dJ/ds_0
    lxu = np.repeat(lx[nxc : nxc + nuc].reshape(m, NU), r, axis=0) / r
    lxsig = np.interp(tf, tc, lx[nxc + nuc :]) / r
    costate = lg[: NX * m].reshape(m, NX)  # defect k: s_(k+1)
    lgd = np.column_stack([np.interp(tf[1:], tc[1:], costate[:, i]) for i in range(NX)])
    lgr = np.interp(tf, tc, lg[NX * m :]) / r
    return (z, np.concatenate([lxs.ravel(), lxu.ravel(), lxsig]),
            np.concatenate([lgd.ravel(), lgr]))


# --- the result ------------------------------------------------------------------------------


@dataclass(frozen=True)
class OptimumResult:
    """The optimum of one walk.

    - ``cost``: the benchmark's ``cost`` of the replay (:func:`felt_metrics` of ``data``);
    - ``objective``: the model's cost ``sum h L / T`` at the plan kept, IPOPT's objective
      without the radius penalty; ``penalty``: that penalty (``rho`` times the time-mean
      slack: of the order of IPOPT's tolerance times ``rho`` while the walker stays within
      the safe radius, since an interior-point method keeps the slacks a hair above 0);
    - ``solver_status``: IPOPT's return status of the solve kept (``"warm start kept"`` when
      IPOPT ended above the start's own objective and the start's trajectory was kept);
    - ``solve_time_s``, ``iterations``: of all the solves together (coarse ones included);
    - ``warm_start``: the start that won (a run's name, or :data:`COLD`);
    - ``starts``: per solve ``(name, start objective, final objective, status, iterations,
      seconds)``;
    - ``result``, ``data``: the replay (:class:`~cybercarpet.simulation.SimulationResult`) and
      its channels; ``a``, ``eta``: the plan.
    """

    cost: float
    objective: float
    solver_status: str
    solve_time_s: float
    iterations: int
    warm_start: str
    starts: tuple[tuple[str, float, float, str, int, float], ...]
    result: SimulationResult = field(repr=False)
    a: np.ndarray = field(repr=False)
    eta: np.ndarray = field(repr=False)
    build_time_s: float = 0.0
    penalty: float = 0.0

    @property
    def data(self) -> dict[str, np.ndarray]:
        return self.result.data

    @property
    def success(self) -> bool:
        return self.solver_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level",
                                      "warm start kept")  # fmt: skip


def _ok(s: _Solve) -> bool:
    return math.isfinite(s.objective) and s.status in ("Solve_Succeeded",
                                                       "Solved_To_Acceptable_Level")


def _best(solves: Sequence[_Solve]) -> _Solve:
    """The solve with the least objective among those that succeeded (else among the
    finite ones, else the first)."""
    pool = [s for s in solves if _ok(s)] or [s for s in solves if math.isfinite(s.objective)]
    return min(pool, key=lambda s: s.objective) if pool else solves[0]


def _check(walker: Walker, rate_hz: float, duration_s: float | None, tol: float,
           max_iter: int) -> int:  # fmt: skip
    if not isinstance(walker, Walker):
        raise OptimumError(f"walker must be a Walker, got {type(walker).__name__}")
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise OptimumError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    duration = walker.duration_s if duration_s is None else duration_s
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise OptimumError(f"duration_s must be a finite number of seconds > 0, got "
                           f"{duration_s!r}")  # fmt: skip
    n = round(duration * rate_hz)
    if n < 1:
        raise OptimumError(f"duration_s {duration:g} s is shorter than one sample at "
                           f"{rate_hz:g} Hz")  # fmt: skip
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise OptimumError(f"tol must be a finite number > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise OptimumError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    return n


def solve_walk(
    walker: Walker,
    platform: PlatformProfile | str = "prototype",
    *,
    rate_hz: float = DEFAULT_RATE_HZ,
    start: Start = START,
    duration_s: float | None = None,
    warm_starts: Sequence[tuple[str, Mapping[str, Any]]] | Mapping[str, Mapping[str, Any]] = (),
    cold: bool | None = None,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
    coarse_hz: float | None = None,
    fine_starts: int | None = FINE_STARTS,
    progress: Callable[[str], None] | None = None,
) -> OptimumResult:
    """The offline optimum of ``walker`` on ``platform``'s bounds (module doc), replayed.

    ``warm_starts``: named records of controllers' runs on this walk at ``rate_hz`` from
    ``start`` (``(name, data)`` pairs or a mapping; ``data`` as
    :attr:`SimulationResult.data`, e.g. from :func:`warm_start_runs`); each is solved from
    and the best kept.  ``cold``: also solve from a cold start (the platform at rest); the
    default (None) does so only when no warm start is given.  ``tol``, ``max_iter``: IPOPT's.

    ``fine_starts``: how many starts are solved on the fine grid (at least one), those of
    least own objective first (None: every start); the best fine solution is kept.

    ``coarse_hz`` (e.g. :data:`COARSE_HZ`; default None, off): the multigrid start.  Where
    ``rate_hz`` is ``r >= 2`` times ``coarse_hz`` (rounded) and ``r`` divides the number of
    intervals, every start is first solved on the grid of ``rate_hz / r`` (``r`` times fewer
    intervals), and the best coarse solution is solved on the fine grid, started from its
    states, inputs and multipliers interpolated (:func:`_lift`, IPOPT's warm start): 3-10
    fine iterations where a start from a run took 15-31 (docs/optimal.md).  The coarse grid's
    local minima are not always the fine grid's (explore#0: 6 % above), so the
    ``fine_starts`` are solved on the fine grid besides (none needed if ``fine_starts`` is 0
    and the lifted solve succeeded).
    ``progress`` is called with a short message before each solve.  Raises
    :class:`OptimumError` naming a bad input.
    """
    n = _check(walker, rate_hz, duration_s, tol, max_iter)
    try:
        profile = load_platform(platform)
    except ValueError as e:
        raise OptimumError(str(e)) from None
    starts = list(warm_starts.items()) if isinstance(warm_starts, Mapping) else list(warm_starts)
    if cold is None:
        cold = not starts
    if not starts and not cold:
        raise OptimumError("no start: give warm_starts or cold=True")
    if coarse_hz is not None and not (isinstance(coarse_hz, int | float)
                                      and math.isfinite(coarse_hz) and coarse_hz > 0):
        raise OptimumError(f"coarse_hz must be a finite number > 0 or None, got {coarse_hz!r}")
    if fine_starts is not None and (isinstance(fine_starts, bool)
                                    or not isinstance(fine_starts, int) or fine_starts < 0):
        raise OptimumError(f"fine_starts must be an integer >= 0 or None, got {fine_starts!r}")
    bounds = Bounds.of(profile)
    t_build = time.perf_counter()
    prob = _nlp(walker, bounds, float(rate_hz), start, n, float(tol), max_iter)
    build_s = time.perf_counter() - t_build
    guesses = [(name, _start_of(prob, data, float(rate_hz))) for name, data in starts]
    if cold:
        guesses.append((COLD, _cold_start(prob)))
    r = round(rate_hz / coarse_hz) if coarse_hz is not None else 1
    multigrid = r >= 2 and n % r == 0
    # the starts solved directly on the fine grid: the fine_starts of least own objective
    ranked = sorted(guesses, key=lambda g: float(prob.objective(g[1], prob.p)))
    n_fine = len(ranked) if fine_starts is None else fine_starts
    solves: list[_Solve] = []  # every solve, coarse ones included (the figures)
    fine: list[tuple[str, _Solve]] = []  # the fine grid's: (start's name, solve)
    if multigrid:
        rate_c = float(rate_hz) / r
        t_build = time.perf_counter()
        coarse = _nlp(walker, bounds, rate_c, start, n // r, float(tol), max_iter)
        build_s += time.perf_counter() - t_build
        c_guesses = [(name, _start_of(coarse, {c: np.asarray(d[c])[::r] for c in
                                               WARM_START_CHANNELS}, rate_c))
                     for name, d in starts]  # fmt: skip
        if cold:
            c_guesses.append((COLD, _cold_start(coarse)))
        c_solves = []
        for name, z0 in c_guesses:
            if progress:
                progress(f"solving from {name} at {rate_c:g} Hz")
            c_solves.append(_solve(coarse, name, z0))
        solves += c_solves
        c_best = _best(c_solves)
        if progress:
            progress(f"solving from {c_best.name} via {rate_c:g} Hz at {rate_hz:g} Hz")
        z0, lam_x, lam_g = _lift(coarse, prob, c_best)
        s_f = _solve(prob, f"{c_best.name} via {rate_c:g} Hz", z0, (lam_x, lam_g))
        solves.append(s_f)
        fine.append((c_best.name, s_f))
        # the coarse grid's local minima are not the fine grid's (docs/optimal.md): also
        # solve on the fine grid from the fine_starts starts of least own objective (at
        # least one if the lifted solve failed)
        for name, z0 in ranked[: max(n_fine, 0 if _ok(s_f) else 1)]:
            if progress:
                progress(f"solving from {name}")
            s_d = _solve(prob, name, z0)
            solves.append(s_d)
            fine.append((name, s_d))
    else:
        for name, z0 in ranked[: max(n_fine, 1)]:
            if progress:
                progress(f"solving from {name}")
            s_f = _solve(prob, name, z0)
            solves.append(s_f)
            fine.append((name, s_f))
    best = _best([s for _, s in fine])
    best_name = next(name for name, s in fine if s is best)
    z, objective, status = best.z, best.objective, best.status
    # never worse than the best start itself: a run's trajectory is feasible (module doc)
    warm = [(float(prob.objective(z0, prob.p)), name, z0) for name, z0 in guesses
            if name != COLD]  # fmt: skip
    if warm:
        j_w, name_w, z_w = min(warm, key=lambda w: w[0])
        if j_w < objective:
            z, objective, status, best_name = z_w, j_w, "warm start kept", name_w
    model_cost = float(prob.model_cost(z, prob.p))
    penalty = objective - model_cost
    _, U = _unpack(prob, z)
    lo, hi = prob.lbx[NX * (n + 1):NX * (n + 1) + NU * n], prob.ubx[NX * (n + 1):NX * (n + 1)
                                                                   + NU * n]  # fmt: skip
    U = np.clip(U.ravel(), lo, hi).reshape(n, NU)
    if progress:
        progress("replaying the plan")
    plan = PlanController(U[:, 0], U[:, 1], float(rate_hz))
    replay = simulate(walker, plan, n / float(rate_hz), start, platform=lag_free(profile))
    cost = float(felt_metrics(replay.data)["cost"])
    return OptimumResult(
        cost=cost, objective=model_cost, penalty=penalty, solver_status=status,
        solve_time_s=float(sum(s.time_s for s in solves)),
        iterations=int(sum(max(s.iterations, 0) for s in solves)), warm_start=best_name,
        starts=tuple((s.name, s.start_objective, s.objective, s.status, s.iterations, s.time_s)
                     for s in solves),
        result=replay, a=U[:, 0].copy(), eta=U[:, 1].copy(), build_time_s=build_s,
    )  # fmt: skip


# --- warm starts -----------------------------------------------------------------------------

#: The compiled laws :func:`warm_start_runs` runs by default: the best two paper laws of the
#: benchmark's leaderboard on the ``prototype`` platform at their tuned gains (README,
#: ``cybercarpet bench --suite realistic --platform prototype``): name, accel law, gains.
WARM_START_LAWS: tuple[tuple[str, str, tuple[tuple[str, float], ...]], ...] = (
    ("backstepping (tuned)", "backstepping", (("k", 2.0**-2.5), ("K1", 10.0), ("K2", 2.5))),
    ("cascaded (tuned)", "cascaded", (("k", 2.0**-3.5), ("K1", 5.0), ("K2", 2.5))),
)
#: Laws written in Python that :func:`warm_start_runs` adds when they are registered.
PYTHON_WARM_START_LAWS = ("perceptual", "mpc")


def warm_start_runs(
    walker: Walker,
    platform: PlatformProfile | str = "prototype",
    *,
    rate_hz: float = DEFAULT_RATE_HZ,
    start: Start = START,
    duration_s: float | None = None,
    python_laws: Sequence[str] | None = None,
) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Controllers' runs of ``walker`` to start the optimum from: the laws of
    :data:`WARM_START_LAWS` (one batch call) and those of ``python_laws`` (default: the
    ones of :data:`PYTHON_WARM_START_LAWS` that are registered, at their defaults), each on
    :func:`lag_free` ``(platform)``, the platform the optimum is computed for (their
    trajectories are feasible points of its problem).  Runs that failed are left out."""
    from cybercarpet.control import registry
    from cybercarpet.control.controllers import controller_from_names
    from cybercarpet.simulation import CHANNELS, simulate_batch

    profile = lag_free(platform)
    duration = walker.duration_s if duration_s is None else float(duration_s)
    ctls = [controller_from_names(registry.acceleration_bases()[0], rate_hz=rate_hz,
                                  k=dict(g)["k"], level="acceleration", accel_law=law,
                                  K=(dict(g)["K1"], dict(g)["K2"]))
            for _, law, g in WARM_START_LAWS]  # fmt: skip
    res = simulate_batch(walker, ctls, start, duration, platform=profile, record=CHANNELS)
    assert res.records is not None
    runs = [(name, dict(res.records[i])) for i, (name, _, _) in enumerate(WARM_START_LAWS)
            if not (res.singular[i] or res.diverged[i])]  # fmt: skip
    names = ([n for n in PYTHON_WARM_START_LAWS if n in registry.FEEDBACK_LAWS]
             if python_laws is None else list(python_laws))  # fmt: skip
    for law in names:  # built for the profile's bounds, as the bench builds them
        ctl = controller_from_names(law, rate_hz=rate_hz, platform=profile)
        try:
            r = simulate(walker, ctl, duration, start, platform=profile)
        except ArithmeticError:  # a run cut short is no start
            continue
        runs.append((law, dict(r.data)))
    return runs

