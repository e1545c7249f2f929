"""The one CasADi model of the platform (cybercarpet.optimal.model) against the simulator:
the same trajectory from the same inputs, the same apparent acceleration and the same cost
(metrics.stage_cost is the formula of both; ARCHITECTURE: "a test holds them equal")."""

from __future__ import annotations

import math

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from cybercarpet.analysis.bench import START  # noqa: E402
from cybercarpet.analysis.metrics import felt_metrics, stage_cost  # noqa: E402
from cybercarpet.control import controller_from_names  # noqa: E402
from cybercarpet.optimal import model as M  # noqa: E402
from cybercarpet.scenarios import get_scenario  # noqa: E402
from cybercarpet.simulation import Start, simulate  # noqa: E402

RATE_HZ = 250.0


@pytest.fixture(scope="module")
def run():
    """A realistic walk (gait oscillations, turns: quadratic segments) under a bounded paper
    law at acceleration level, 8 s at 250 Hz: 2000 steps."""
    w = get_scenario("explore", seed=0)
    ctl = controller_from_names("smooth", rate_hz=RATE_HZ, level="acceleration",
                                accel_law="backstepping")
    return w, simulate(w, ctl, duration_s=8.0, start=START).data


def _arrays(d):
    s = np.vstack([d["x"], d["y"], d["theta"], d["v"], d["omega"]])
    u = np.vstack([d["a"], d["eta"]])
    return s, u


def test_rk4_step_reproduces_the_simulators_trajectory(run):
    w, d = run
    dt = 1.0 / RATE_HZ
    s, u = _arrays(d)
    n = s.shape[1] - 1
    wst = M.walker_stage_velocities(w, dt, n, START.theta_w_rad)
    F = M.rk4_step().map(n)
    nxt = np.array(F(s[:, :-1], u[:, :-1], wst.transpose(1, 2, 0).reshape(2, 4 * n, order="F"),
                     START.theta_rad, dt))
    err = np.abs(nxt - s[:, 1:])
    # where no walker segment starts inside the step, the model is the simulator's own RK4
    starts = w.table[:, 0]
    k = np.arange(n)
    inside = np.array([np.any((starts > t + 1e-12) & (starts < t + dt - 1e-12))
                       for t in k * dt])
    assert inside.any() and (~inside).any()
    assert err[:, ~inside].max() < 1e-12
    # a step split by the simulator at a segment start differs by that piece's jump: small
    assert err.max() < 1e-4


def test_stage_cost_is_the_metrics_formula_and_its_mean_is_the_cost(run):
    w, d = run
    dt = 1.0 / RATE_HZ
    s, u = _arrays(d)
    n = s.shape[1] - 1
    wst = M.walker_stage_velocities(w, dt, n, START.theta_w_rad)
    wk = np.hstack([wst[:, :, 0].T, wst[-1:, :, 3].T])  # W at every sample t_0 .. t_N
    L = M.stage_function().map(n + 1)
    ell, acc = (np.array(v) for v in L(s, u, wk, START.theta_rad))
    ell = ell.ravel()
    # the magnitude of the apparent acceleration is the simulator's (paper 2, Sect. V) to the
    # rounding, up to the samples whose walker segment starts just there
    mag = np.hypot(acc[0], acc[1])
    ref = np.hypot(d["acc_xw"], d["acc_yw"])
    assert np.median(np.abs(mag - ref)) < 1e-12
    # stage_cost applied to numbers equals the CasADi stage on the same inputs
    direct = stage_cost(d["x"], d["y"], acc[0], acc[1], d["omega"])
    np.testing.assert_allclose(ell, direct, rtol=1e-12, atol=1e-12)
    # the zero-order-hold mean over t_0 .. t_(N-1) is felt_metrics' cost
    assert math.isclose(ell[:-1].mean(), felt_metrics(d)["cost"], rel_tol=1e-4)


def test_five_states_suffice_theta_plus_phi_is_constant():
    """The reason for the 5-state model (module doc): phi + theta stays at its start value
    and the walker's absolute velocity is Rot(c - theta) W; checked on a simulated run."""
    w = get_scenario("zigzag", seed=0)
    ctl = controller_from_names("smooth", rate_hz=RATE_HZ)
    start = Start(x_m=0.3, y_m=-0.2, theta_rad=0.7, theta_w_rad=-0.4)
    d = simulate(w, ctl, duration_s=4.0, start=start).data
    np.testing.assert_allclose(d["theta"] + d["phi"], 0.7, atol=1e-9)
    n = d["t"].size - 1
    wst = M.walker_stage_velocities(w, 1.0 / RATE_HZ, n, start.theta_w_rad)
    ang = 0.7 - d["theta"][:-1]
    vx = np.cos(ang) * wst[:, 0, 0] - np.sin(ang) * wst[:, 1, 0]
    vy = np.sin(ang) * wst[:, 0, 0] + np.cos(ang) * wst[:, 1, 0]
    assert np.median(np.abs(vx - d["vw_x"][:-1])) < 1e-9
    assert np.median(np.abs(vy - d["vw_y"][:-1])) < 1e-9


def test_bounds_of_a_profile():
    b = M.Bounds.of("prototype")
    assert (b.v_max_m_s, b.omega_max_rad_s, b.a_max_m_s2, b.eta_max_rad_s2) == (2.0, 2.0, 2.0, 4.0)
    lo, up = b.state_bounds()
    assert up[3:] == [2.0, 2.0] and lo[3:] == [-2.0, -2.0]
    assert M.Bounds.of(None).v_max_m_s == math.inf
