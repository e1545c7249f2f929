"""Controller objects: validation, dead zone with hysteresis, finite outputs everywhere."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cybercarpet.control import (
    BacksteppingLaw,
    CascadedLaw,
    Controller,
    DeadZone,
    DecouplingLaw,
    DecouplingPILaw,
    Feedforward,
    Measurement,
    NoControl,
    SignLaw,
    SingularityError,
    SmoothLaw,
)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SmoothLaw(k=-1.0), "SmoothLaw.k"),
        (lambda: SignLaw(k=float("nan")), "SignLaw.k"),
        (lambda: DeadZone(0.1, 0.05), "r_on_m"),
        (lambda: Feedforward(k_w=0.0), "Feedforward.k_w"),
        (lambda: Feedforward(wf_max_rad_s=-2.0), "wf_max_rad_s"),
        (lambda: CascadedLaw(K=(20.0, -1.0)), r"K\[1\]"),
        (lambda: BacksteppingLaw(K=(1.0,)), "two numbers"),
        (lambda: Controller(rate_hz=0.0), "rate_hz"),
        (lambda: Controller(feedback=SignLaw(), acceleration=CascadedLaw()), "smooth law"),
        (lambda: Controller(feedback=NoControl()), "NoControl"),
        (lambda: DecouplingPILaw(k_i=-1.0), "k_i"),
    ],
)
def test_invalid_parameters_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_paper_defaults():
    ctl = Controller()
    assert isinstance(ctl.feedback, SmoothLaw) and ctl.feedback.k == 1.0
    assert ctl.feedforward == Feedforward(k_w=10.0, wf_max_rad_s=2.0)
    assert CascadedLaw().K == (20.0, 20.0) and DeadZone() == DeadZone(0.05, 0.1)
    assert DecouplingPILaw(k=2.0).k_i == pytest.approx(1.0)  # critically damped: k^2 / 4


def test_dead_zone_hysteresis_switches_at_r_off_and_r_on():
    """Sect. 3.2.1: off below R_off, back on only above R_on; feedforward unaffected."""
    ctl = Controller(feedback=SignLaw(), deadzone=DeadZone(0.05, 0.1))
    state = ctl.initial_state()
    radii = [0.2, 0.08, 0.049, 0.07, 0.099, 0.101, 0.06, 0.04]
    expect = [1, 1, 0, 0, 0, 1, 1, 0]
    for k, (r, on) in enumerate(zip(radii, expect, strict=True)):
        cmd, state = ctl.step(state, Measurement(k * 1e-3, r, 0.0, 0.0))
        assert cmd.deadzone_on == on, (r, on)
        if not on:
            assert (cmd.v_fb, cmd.omega_fb) == (0.0, 0.0)
            assert (cmd.u0, cmd.u1) == (cmd.v_ff, cmd.omega_ff)


def test_step_is_functional_and_state_is_named():
    from cybercarpet.control import step as k

    ctl = Controller()
    s0 = ctl.initial_state()
    assert len(s0) == k.N_CSTATE and s0._fields[k.C_VHX] == "vw_hat_x_m_s"
    assert s0._fields[k.C_DZON] == "deadzone_on" and s0._fields[k.C_IY] == "int_y_m_s"
    _, s1 = ctl.step(s0, Measurement(0.0, 0.3, 0.4, 0.1))
    _, s2 = ctl.step(s1, Measurement(1e-3, 0.31, 0.4, 0.1))
    assert s0 == ctl.initial_state() and s1.prev_x_m == 0.3 and s2.prev_x_m == 0.31
    # platform still, walker moved 1 cm in 1 ms: V_hat = (1 - exp(-k_w T)) * 10 m/s
    assert s2.vw_hat_x_m_s == pytest.approx((1 - math.exp(-10 * 1e-3)) * 0.01 / 1e-3, rel=1e-12)


def test_decoupling_step_raises_on_the_singular_set():
    ctl = Controller(feedback=DecouplingLaw(), feedforward=None)
    with pytest.raises(SingularityError, match="Y_T axis"):
        ctl.step(ctl.initial_state(), Measurement(0.0, 0.0, 1.0, 0.0))


finite = st.floats(-1e3, 1e3, allow_nan=False)
controllers = st.sampled_from(
    [
        Controller(feedback=SignLaw(), deadzone=DeadZone()),
        Controller(feedback=SmoothLaw()),
        Controller(feedback=DecouplingPILaw(), feedforward=None),
        Controller(acceleration=CascadedLaw()),
        Controller(acceleration=BacksteppingLaw()),
    ]
)


@given(controllers, st.lists(st.tuples(finite, finite, finite, finite, finite), min_size=1,
                             max_size=6),
       st.sampled_from([0.0, 1.0, -1.0]))  # fmt: skip
def test_outputs_are_finite_for_any_finite_measurement(ctl, meas, axis):
    """The sgn, smooth, cascaded and backstepping controllers (feedforward and observer
    included) never produce a non-finite number, at the origin and on the Y_T axis too."""
    state = ctl.initial_state()
    for k, (x, y, th, v, w) in enumerate(meas):
        if axis:  # put the walker exactly on the Y_T axis (or the origin when y = 0)
            x, y = -axis * y * math.sin(th), axis * y * math.cos(th)
        try:
            cmd, state = ctl.step(state, Measurement(k * 1e-3, x, y, th, v, w))
        except SingularityError:
            assert isinstance(ctl.feedback, DecouplingPILaw)
            continue
        assert all(math.isfinite(z) for z in cmd)
        assert np.all(np.isfinite(state.array))


def test_backstepping_v2_decreases_along_the_sampled_closed_loop():
    """V2 = (x^2 + y^2)/2 + |xi1 - xi1_d|^2 / 2 (eq. (13)) along a standing walker's
    simulated closed loop from several starts (10 kHz; sampling adds O(T^2) per step)."""
    from cybercarpet.scenarios import get_scenario
    from cybercarpet.simulation import Start, simulate

    ctl = Controller(feedforward=None, acceleration=BacksteppingLaw(), rate_hz=10_000.0)
    for start in (Start(), Start(x_m=1.5, y_m=-0.4, theta_rad=2.0), Start(x_m=-0.3, y_m=0.2,
                  v_m_s=0.5, omega_rad_s=-1.0)):  # fmt: skip
        res = simulate(get_scenario("still"), ctl, 3.0, start)
        z2 = (res["v"] - res["v_ref"]) ** 2 + (res["omega"] - res["omega_ref"]) ** 2
        v2 = 0.5 * (res["x"] ** 2 + res["y"] ** 2) + 0.5 * z2
        assert np.max(np.diff(v2)) <= 1e-9 * v2[0]
        assert v2[-1] < 0.05 * v2[0]


def test_controller_from_names_matches_the_objects():
    from cybercarpet.control.controllers import controller_from_names

    assert controller_from_names("smooth") == Controller()
    assert controller_from_names("sgn", k=2.0, deadzone=(0.05, 0.1), feedforward=False) == (
        Controller(feedback=SignLaw(k=2.0), deadzone=DeadZone(0.05, 0.1), feedforward=None)
    )
    acc = controller_from_names("smooth", level="acceleration", accel_law="backstepping",
                                K=(None, 30.0), k_w=5.0)  # fmt: skip
    assert acc.acceleration == BacksteppingLaw(K=(20.0, 30.0))
    assert acc.feedforward == Feedforward(k_w=5.0)
    assert controller_from_names("none").feedback == NoControl()
    np.testing.assert_array_equal(controller_from_names("iol-integral", k=2.0).params,
                                  Controller(feedback=DecouplingPILaw(k=2.0)).params)  # fmt: skip
    for bad, match in ((dict(law="pid"), "unknown law"), (dict(level="jerk"), "level"),
                       (dict(level="acceleration", accel_law="mpc"), "acceleration law"),
                       (dict(k=-1.0), "SmoothLaw.k")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            controller_from_names(**bad)


# ---------------------------------------------------------------- irregular sampling
# The live loop steps the controller on the arrival time of each tracker sample: a sample may
# be used in several cycles (same time) and a stalled loop sees a long interval.  The
# observer's estimate obeys V_hat' = k_w (V_w - V_hat) (paper 1, after eq. (15)), so for a
# walker at constant velocity V_w on a translating belt (omega = 0: the observer's platform
# term is then exact) it must be V_w (1 - exp(-k_w (t_n - t_1))) whatever the intervals.
gaps = st.lists(
    st.one_of(st.just(0.0), st.floats(1e-4, 0.2, allow_nan=False)), min_size=2, max_size=60
)


@given(gaps=gaps, vw=st.tuples(st.floats(-2, 2), st.floats(-2, 2)), v=st.floats(-2, 2),
       theta=st.floats(-math.pi, math.pi))
def test_observer_is_exact_for_any_sampling_intervals(gaps, vw, v, theta):
    k_w = 10.0
    ctl = Controller(feedback=SmoothLaw(), feedforward=Feedforward(k_w=k_w), rate_hz=500.0)
    state = ctl.initial_state()
    t = 1.0 + np.concatenate([[0.0], np.cumsum(gaps)])
    # walker position on the platform: own velocity minus the belt's, eq. (3) with omega = 0
    ux, uy = vw[0] - v * math.cos(theta), vw[1] - v * math.sin(theta)
    for tk in t:
        meas = Measurement(float(tk), 0.3 + ux * (tk - 1.0), -0.2 + uy * (tk - 1.0), theta, v, 0.0)
        cmd, state = ctl.step(state, meas)
    gain = 1.0 - math.exp(-k_w * (t[-1] - t[0]))
    assert cmd.vw_hat_x == pytest.approx(vw[0] * gain, abs=1e-9)
    assert cmd.vw_hat_y == pytest.approx(vw[1] * gain, abs=1e-9)
    assert state.prev_t_s == t[-1]


def test_a_measurement_whose_time_does_not_advance_changes_no_state():
    ctl = Controller(feedback=DecouplingPILaw(), feedforward=Feedforward(), rate_hz=500.0)
    state = ctl.initial_state()
    _, state = ctl.step(state, Measurement(0.0, 1.0, 0.5, 0.0))
    _, state = ctl.step(state, Measurement(0.002, 1.01, 0.5, 0.0))
    for t in (0.002, 0.001, math.nan, math.inf):  # the same sample again, earlier, broken
        _, again = ctl.step(state, Measurement(t, 1.01, 0.5, 0.0))
        assert again == state


def test_integral_action_integrates_over_the_measurement_intervals():
    """The first sample counts for one period, each later one for the interval since the
    previous measurement (rectangle rule)."""
    ctl = Controller(feedback=DecouplingPILaw(), feedforward=None, rate_hz=100.0)
    state = ctl.initial_state()
    samples = [(0.0, 1.0), (0.01, 1.1), (0.01, 1.1), (0.05, 1.2), (0.06, 1.3)]
    for t, x in samples:
        _, state = ctl.step(state, Measurement(t, x, 0.5, 0.0))
    expected = 0.01 * 1.0 + 0.01 * 1.1 + 0.04 * 1.2 + 0.01 * 1.3
    assert state.int_x_m_s == pytest.approx(expected, rel=1e-12)
    assert state.int_y_m_s == pytest.approx(0.5 * 0.07, rel=1e-12)
