"""The kinematic models, the virtual world and the apparent accelerations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cybercarpet import model as m
from cybercarpet.control import CascadedLaw, Controller, DeadZone, NoControl, SignLaw
from cybercarpet.scenarios import SCENARIOS, get_scenario
from cybercarpet.simulation import Start, simulate
from cybercarpet.walker import N_SEG_COLS

num = st.floats(-3.0, 3.0, allow_nan=False)


@given(num, num, num, num, num, num, num, num)
def test_derivative_is_eq_3(x, y, th, thw, v, w, vwx, vwy):
    s = np.zeros(m.N_STATE)
    s[[m.X, m.Y, m.THETA, m.THETA_W, m.V, m.OMEGA]] = x, y, th, thw, v, w
    ds = np.empty(m.N_STATE)
    m.derivative(s, 0.3, -0.2, vwx, vwy, 0.7, ds)
    assert ds[m.X] == pytest.approx(-v * math.cos(th) + y * w + vwx, abs=1e-12)
    assert ds[m.Y] == pytest.approx(-v * math.sin(th) - x * w + vwy, abs=1e-12)
    assert ds[m.THETA] == w and ds[m.THETA_W] == -w + 0.7
    assert (ds[m.V], ds[m.OMEGA]) == (0.3, -0.2)  # eq. (4) of paper 2
    assert ds[m.PHI] == -w


@given(st.floats(0.1, 3), st.floats(-3, 3), num, num)
def test_polar_form_eq_2(r, alpha, v, w):
    """Eq. (2) is eq. (1) in the coordinates R, alpha (chain rule, standing walker)."""
    th = 0.4
    x, y = r * math.cos(alpha + th), r * math.sin(alpha + th)
    xd = -v * math.cos(th) + y * w
    yd = -v * math.sin(th) - x * w
    r_dot = (x * xd + y * yd) / r
    alpha_dot = (x * yd - y * xd) / r**2 - w
    assert m.polar_derivative(r, alpha, v, w) == pytest.approx((r_dot, alpha_dot), abs=1e-9)


@given(st.floats(-1, 1), st.floats(-1, 1), num, num)
def test_rotate_cs_is_exact(c_angle, d, small, _):
    b = c_angle * 3
    for dd in (d * 0.049, d * 2.0, small * 1e-3):  # Taylor branch, trig branch, tiny
        c, s = m.rotate_cs(math.cos(b), math.sin(b), dd)
        assert c == pytest.approx(math.cos(b + dd), abs=1e-15)
        assert s == pytest.approx(math.sin(b + dd), abs=1e-15)


@pytest.mark.parametrize(
    "controller",
    [
        Controller(feedback=SignLaw(), deadzone=DeadZone(), feedforward=None),
        Controller(),
        Controller(acceleration=CascadedLaw()),
    ],
    ids=["sgn", "smooth+ff", "cascaded"],
)
def test_theta_plus_theta_w_constant_without_turning(controller):
    """The holonomic constraint of eq. (1): theta + theta_w = const when Omega_w = 0."""
    res = simulate(get_scenario("straight"), controller, 5.0)
    np.testing.assert_allclose(res["theta"] + res["theta_w"], math.pi / 2, atol=1e-12)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_virtual_path_is_the_intended_path(name, level):
    """Whatever the controller does, the pose in the virtual world is the walk intended,
    i.e. the absolute path with the platform still."""
    w = get_scenario(name)
    ctl = Controller(acceleration=CascadedLaw() if level == "acceleration" else None)
    still = simulate(w, Controller(feedback=NoControl(), feedforward=None))
    moved = simulate(w, ctl)
    assert moved.radius.max() < 2.5  # and it does move the walker a lot
    np.testing.assert_allclose(moved["virtual_x"], still["x"], atol=1e-9)
    np.testing.assert_allclose(moved["virtual_y"], still["y"], atol=1e-9)
    np.testing.assert_allclose(moved["virtual_heading"], still["theta_w"], atol=1e-9)


def test_square_is_the_3m_square_of_fig_7():
    res = simulate(get_scenario("square"), Controller())
    corners = [(0.0, 1.0), (0.0, 4.0), (-3.0, 4.0), (-3.0, 1.0), (0.0, 1.0)]
    for i, (cx, cy) in enumerate(corners):
        k = round(4.0 * i * res.rate_hz) - (1 if i == 4 else 0)
        assert (res["virtual_x"][k], res["virtual_y"][k]) == pytest.approx((cx, cy), abs=1e-9)
    assert res["virtual_heading"][-1] == pytest.approx(math.pi / 2 + 2 * math.pi, abs=1e-9)
    assert res["t"][-1] == pytest.approx(16.0)


def _walk(state, a, eta, u, omega_w, h, n):
    """Integrate the plant with a walker at constant body speed u turning at omega_w."""
    from cybercarpet.simulation import _rk4, _set_trig

    seg = np.zeros((1, N_SEG_COLS))
    seg[0, 1] = u
    seg[0, 5] = omega_w
    s = state.copy()
    trig = np.empty(6)
    _set_trig(s, trig)
    out = [s.copy()]
    for k in range(n):
        _rk4(seg, 0, k * h, h, s, trig, a, eta)
        out.append(s.copy())
    return np.array(out)


@given(st.floats(-2, 2), st.floats(-2, 2), num, num, st.floats(-1.5, 1.5), st.floats(-1.5, 1.5),
       st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 1.5), st.floats(-1.5, 1.5))  # fmt: skip
def test_apparent_acceleration_is_intended_minus_absolute(x, y, th, thw, v, w, a, eta, u, ow):
    """Sect. V of paper 2: inertial + centrifugal + Coriolis equals the intended acceleration
    in the virtual world minus the absolute acceleration (here by finite differences)."""
    s = np.zeros(m.N_STATE)
    s[[m.X, m.Y, m.THETA, m.THETA_W, m.V, m.OMEGA]] = x, y, th, thw, v, w
    h = 1e-4
    back = s.copy()
    traj_f = _walk(s, a, eta, u, ow, h, 1)
    # step backwards in time: integrate with negated rates from the same state
    traj_b = _walk(back, a, eta, u, ow, -h, 1)
    acc_abs = (traj_f[1, :2] - 2 * s[:2] + traj_b[1, :2]) / h**2
    intended = ow * np.array([-math.sin(thw), math.cos(thw)]) * u  # Omega_w J V_w
    c, sn = math.cos(thw), math.sin(thw)
    diff = intended - acc_abs
    expect = np.array([c * diff[0] + sn * diff[1], -sn * diff[0] + c * diff[1]])
    out = np.empty(6)
    m.apparent_acceleration(x, y, th, thw, w, a, eta, u, 0.0, out)
    total = out[0::2].sum(), out[1::2].sum()
    np.testing.assert_allclose(total, expect, atol=2e-4 * (1 + abs(expect).max()))


def test_apparent_components_follow_sect_v():
    """Each component separately: pure belt acceleration, pure spin, Coriolis."""
    out = np.empty(6)
    # walker facing +x at (1, 0), belt accelerating along X_T = X_0: inertial = (a, 0)
    m.apparent_acceleration(1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, out)
    np.testing.assert_allclose(out, [2, 0, 0, 0, 0, 0], atol=1e-15)
    # spinning at omega = 2 with the walker at radius 0.5 facing outwards: centrifugal 2 m/s^2
    m.apparent_acceleration(0.5, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, out)
    np.testing.assert_allclose(out, [0, 0, 2, 0, 0, 0], atol=1e-15)
    # walking forward at 1 m/s on a platform spinning at 0.5 rad/s: Coriolis 2 w x V = (0, 1)
    m.apparent_acceleration(0.0, 0.0, 0.0, 0.3, 0.5, 0.0, 0.0, 1.0, 0.0, out)
    np.testing.assert_allclose(out, [0, 0, 0, 0, 0, 1], atol=1e-15)
    _ = Start()
