"""The control laws against the papers' closed-form closed-loop behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cybercarpet.control import laws

finite = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
K = 1.3


def a_xy(x, y, theta, v, w):
    """[x', y'] of eq. (1), paper 1, for a standing walker."""
    return np.array([-v * math.cos(theta) + y * w, -v * math.sin(theta) - x * w])


def polar(x, y, theta):
    return math.hypot(x, y), math.atan2(y, x) - theta


# special points: the origin and the Y_T axis (cos(alpha) = 0), where (4)-(5) is singular
special = st.one_of(
    st.tuples(finite, finite, angle),
    st.tuples(st.just(0.0), st.just(0.0), angle),
    st.builds(lambda r, th, s: (-s * r * math.sin(th), s * r * math.cos(th), th),
              st.floats(0.0, 5.0), angle, st.sampled_from([-1.0, 1.0])),
)  # fmt: skip


@given(finite, finite, angle)
def test_decoupling_law_linearises_to_minus_k_p(x, y, theta):
    """Eqs. (4)-(5): the closed loop is x' = -k x, y' = -k y wherever defined."""
    v, w, ok = laws.decoupling_law(x, y, theta, K, 1e-6)
    r, alpha = polar(x, y, theta)
    if r == 0.0 or abs(math.cos(alpha)) <= 1e-6:
        assert not ok and v == 0.0 and w == 0.0
        return
    if r < 1e-100:
        return  # subnormal coordinates: R^2 underflows
    assert ok
    np.testing.assert_allclose(a_xy(x, y, theta, v, w), [-K * x, -K * y], atol=1e-9 * (1 + r))
    # the polar form of (4)-(5)
    assert v == pytest.approx(K * r / math.cos(alpha), rel=1e-9)
    assert w == pytest.approx(K * math.tan(alpha), rel=1e-9, abs=1e-12)


def test_decoupling_law_reports_the_papers_start_as_singular():
    """Walker at (0, 1) with theta = 0 is on the Y_T axis (paper 1, Sect. 4)."""
    assert laws.decoupling_law(0.0, 1.0, 0.0, 1.0, 1e-6)[2] is False
    assert laws.decoupling_law(0.0, 0.0, 0.3, 1.0, 1e-6)[2] is False


@given(special)
def test_sign_law_closed_loop_is_eq_8(p):
    """Eqs. (6)-(7) give x' = -k |cos alpha| x, y' = -k |cos alpha| y (eq. (8))."""
    x, y, theta = p
    v, w = laws.sign_law(x, y, theta, K)
    assert math.isfinite(v) and math.isfinite(w)
    r, alpha = polar(x, y, theta)
    if r == 0.0:
        assert (v, w) == (0.0, 0.0)
        return
    c = abs(math.cos(alpha))
    np.testing.assert_allclose(a_xy(x, y, theta, v, w), [-K * c * x, -K * c * y], atol=1e-9)
    assert abs(v) == pytest.approx(K * r)  # = (4) times |cos alpha|


@given(special)
def test_smooth_law_closed_loop_is_eq_12(p):
    """Eqs. (10)-(11) give x' = -k R |cos alpha| x (eq. (12)); finite everywhere."""
    x, y, theta = p
    v, w = laws.smooth_law(x, y, theta, K)
    assert math.isfinite(v) and math.isfinite(w)
    r, alpha = polar(x, y, theta)
    c = abs(math.cos(alpha)) if r > 0 else 0.0
    np.testing.assert_allclose(
        a_xy(x, y, theta, v, w), [-K * r * c * x, -K * r * c * y], atol=1e-9 * (1 + r * r)
    )
    s_v, s_w = laws.sign_law(x, y, theta, K)
    assert v == pytest.approx(r * s_v, abs=1e-12) and w == pytest.approx(r * s_w, abs=1e-12)


@given(finite, finite, angle)
def test_lyapunov_function_of_sect_3_1_does_not_increase(x, y, theta):
    """V = (x^2 + y^2 + sin^2 alpha) / 2 has V' = -k |cos alpha| (R^2 + sin^2 alpha) <= 0."""
    r, alpha = polar(x, y, theta)
    if r < 1e-6:
        return
    v, w = laws.sign_law(x, y, theta, K)
    xd, yd = a_xy(x, y, theta, v, w)
    alpha_d = v * math.sin(alpha) / r - 2 * w  # eq. (2)
    vdot = x * xd + y * yd + math.sin(alpha) * math.cos(alpha) * alpha_d
    expect = -K * abs(math.cos(alpha)) * (r * r + math.sin(alpha) ** 2)
    assert vdot == pytest.approx(expect, abs=1e-9)
    assert vdot <= 1e-12


@given(finite, finite, angle, finite, finite, st.floats(0.1, 5.0))
def test_feedforward_is_bounded_and_exact_on_the_belt_axis(x, y, theta, vx, vy, wmax):
    """Eq. (13): |omega_f| <= wf_max everywhere (R = 0 included); for V_hat = V_w and the
    walker on the X_T axis the feedforward cancels the walker's velocity when unsaturated."""
    vf, wf = laws.feedforward(x, y, theta, vx, vy, wmax)
    assert math.isfinite(vf) and abs(wf) <= wmax
    assert vf == pytest.approx(math.cos(theta) * vx + math.sin(theta) * vy)
    r = math.hypot(x, y)
    if r < 1e-3:
        return
    # put the walker on the X_T axis at the same distance
    xa, ya = r * math.cos(theta), r * math.sin(theta)
    vf, wf = laws.feedforward(xa, ya, theta, vx, vy, wmax)
    q = -math.sin(theta) * vx + math.cos(theta) * vy
    if abs(q / r) < wmax:
        np.testing.assert_allclose(a_xy(xa, ya, theta, vf, wf) + [vx, vy], [0, 0], atol=1e-9)


def _path_derivative(f, state, rates, h=1e-6):
    """d/dt f(state(t)) by central differences along state' = rates."""
    s = np.asarray(state)
    d = np.asarray(rates)
    return (np.array(f(*(s + h * d))) - np.array(f(*(s - h * d)))) / (2 * h)


@given(st.floats(-3, 3), st.floats(-3, 3), angle, finite, finite, finite, finite)
def test_reference_rates_are_the_time_derivatives(x, y, theta, v, w, vx, vy):
    """The analytic xi1_d' of paper 2 (smooth law + feedforward, V_w locally constant) equals
    the numerical derivative along eq. (3), away from the switching line and saturation."""
    r, alpha = polar(x, y, theta)
    if r < 0.05 or abs(math.cos(alpha)) < 0.05:
        return
    xd = -v * math.cos(theta) + y * w + vx
    yd = -v * math.sin(theta) - x * w + vy
    num = _path_derivative(lambda a, b, c: laws.smooth_law(a, b, c, K), (x, y, theta), (xd, yd, w))
    ana = laws.smooth_law_rate(x, y, theta, xd, yd, w, K)
    np.testing.assert_allclose(ana, num, rtol=1e-5, atol=1e-5)
    q = -math.sin(theta) * vx + math.cos(theta) * vy
    wmax = 50.0
    if abs(q / r) > 0.95 * wmax:
        return
    num = _path_derivative(
        lambda a, b, c: laws.feedforward(a, b, c, vx, vy, wmax), (x, y, theta), (xd, yd, w)
    )
    ana = laws.feedforward_rate(x, y, theta, xd, yd, w, vx, vy, wmax)
    np.testing.assert_allclose(ana, num, rtol=1e-5, atol=1e-5)


def test_feedforward_rate_is_zero_when_saturated():
    # lateral estimate 1 m/s at R = 0.1 m: q / R = 10 > wf_max = 2
    assert laws.feedforward_rate(0.1, 0.0, 0.0, 0.0, 0.0, 0.7, 0.0, 1.0, 2.0)[1] == 0.0


@given(special, finite, finite, finite, finite)
def test_cascaded_and_backstepping_laws_are_finite_everywhere(p, v, w, vx, vy):
    """Law (20) (and (16)) with the smooth reference: finite at the origin and on Y_T."""
    x, y, theta = p
    xd = -v * math.cos(theta) + y * w + vx
    yd = -v * math.sin(theta) - x * w + vy
    vfb, wfb = laws.smooth_law(x, y, theta, K)
    vff, wff = laws.feedforward(x, y, theta, vx, vy, 2.0)
    dv, dw = laws.smooth_law_rate(x, y, theta, xd, yd, w, K)
    dvf, dwf = laws.feedforward_rate(x, y, theta, xd, yd, w, vx, vy, 2.0)
    a, eta = laws.cascaded_law(v, w, vfb + vff, wfb + wff, dv + dvf, dw + dwf, 20.0, 20.0)
    b = laws.backstepping_law(x, y, theta, v, w, vfb + vff, wfb + wff, dv + dvf, dw + dwf,
                              20.0, 20.0)  # fmt: skip
    assert all(math.isfinite(z) for z in (a, eta, *b))


@given(st.floats(-3, 3), st.floats(-3, 3), angle, finite, finite, st.floats(0.5, 50),
       st.floats(0.5, 50))  # fmt: skip
def test_backstepping_makes_v2_decrease(x, y, theta, v, w, k1, k2):
    """Eq. (15)-(16) with V1 = R^2 / 2 and a standing walker:
    V2' = V1_d' - z^T K z = -k R^3 |cos alpha| - z^T K z <= 0."""
    r, alpha = polar(x, y, theta)
    if r > 0 and abs(math.cos(alpha)) < 1e-3:
        return  # the switching line of sgn, where xi1_d jumps
    xd = -v * math.cos(theta) + y * w
    yd = -v * math.sin(theta) - x * w
    vd, wd = laws.smooth_law(x, y, theta, K)
    dvd, dwd = laws.smooth_law_rate(x, y, theta, xd, yd, w, K)
    a, eta = laws.backstepping_law(x, y, theta, v, w, vd, wd, dvd, dwd, k1, k2)
    z = np.array([v - vd, w - wd])
    v2dot = x * xd + y * yd + z @ (np.array([a, eta]) - [dvd, dwd])
    c = abs(math.cos(alpha)) if r > 0 else 0.0
    expect = -K * r**3 * c - (k1 * z[0] ** 2 + k2 * z[1] ** 2)
    assert v2dot == pytest.approx(expect, rel=1e-9, abs=1e-9)
    assert v2dot <= 1e-9
