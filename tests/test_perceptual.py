"""The perceptual law (``--law perceptual``, docs/perceptual.md).

What is checked, and against what:

* the registry contract and the validated fields;
* bounds by construction (P9): commanded ``a, eta`` and the references ``v_ref, omega_ref``
  within the profile's bounds on runs that drive the belt into its speed bound, and the
  delivered velocities and accelerations too; a finite command and a finite state for
  extreme (but finite) measurements;
* the stability argument of docs/perceptual.md, Sect. 4: the quadratic Lyapunov function
  (L1) of the belt channel strictly decreases along the sampled closed loop where no bound
  is active; the alignment function (L2) decreases for a walker off the belt's axis; the
  closed loop stays bounded (and recovers) where the bounds are active;
* the moving reference (P5): in a sudden stop the walker drifts further out than without it,
  with a gentler belt, and comes back gently;
* the objective: a lower cost than the best paper law (tuned) on two realistic walks on the
  ``prototype`` profile.

Fast by design: the closed loops are short (10-25 s) or at low rates where the claim does not
depend on the rate; the realistic walks run at the benchmark's 250 Hz (the law is plain
Python, about 30 us a step with the simulator: a 60 s walk takes about 0.5 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cybercarpet.analysis.bench import START
from cybercarpet.analysis.metrics import felt_metrics
from cybercarpet.control import registry
from cybercarpet.control.interface import Command, Measurement, StepController
from cybercarpet.control.perceptual import PerceptualLaw, PerceptualState
from cybercarpet.plant.profiles import PROTOTYPE, DriveModel, PlatformProfile
from cybercarpet.scenarios import get_scenario
from cybercarpet.simulation import Start, simulate
from cybercarpet.walker import Segment, Walker

D = PROTOTYPE.drives
#: the prototype's drives without lag or dead time and a perfect tracker: the model of the
#: stability argument, with its bounds (inactive on the small motions checked there)
EXACT = PlatformProfile("exact", DriveModel(v_max_m_s=D.v_max_m_s, a_max_m_s2=D.a_max_m_s2,
                                            omega_max_rad_s=D.omega_max_rad_s,
                                            eta_max_rad_s2=D.eta_max_rad_s2))  # fmt: skip


class Recorder:
    """A StepController that records every command of the one it wraps."""

    def __init__(self, inner: StepController) -> None:
        self.inner = inner
        self.commands: list[Command] = []
        self.rate_hz = inner.rate_hz
        self.dt_s = inner.dt_s
        self.level = inner.level

    def describe(self) -> str:
        return self.inner.describe()

    def initial_state(self):
        return self.inner.initial_state()

    def step(self, state, meas):
        cmd, new = self.inner.step(state, meas)
        self.commands.append(cmd)
        return cmd, new


def _standing(duration_s: float) -> Walker:
    return Walker.from_segments("standing", [Segment(0.0)], duration_s)


def _walk_then_stop(
    speed_m_s: float, walk_s: float, duration_s: float, decel_m_s2: float = 2.5
) -> Walker:
    """Speeds up to ``speed_m_s`` in 1.5 s, walks straight on, and from ``walk_s`` stops at
    ``decel_m_s2`` (2.5 m/s^2: the realistic suite's sudden stop, within about a step)."""
    t_stop = speed_m_s / decel_m_s2
    return Walker.from_segments("walk-stop", [
        Segment(0.0, u_fwd_rate_m_s2=speed_m_s / 1.5),
        Segment(1.5, u_fwd_m_s=speed_m_s),
        Segment(walk_s, u_fwd_m_s=speed_m_s, u_fwd_rate_m_s2=-decel_m_s2),
        Segment(walk_s + t_stop),
    ], duration_s)  # fmt: skip


# --- registry and validation -----------------------------------------------------------------


def test_registered_with_the_contract_of_a_python_law():
    spec = registry.feedback_law("perceptual")
    assert spec is PerceptualLaw
    assert spec.kernel_id is None and spec.composable is False
    assert spec.level == "acceleration"
    assert 2 <= len(spec.tunable) <= 5
    law = PerceptualLaw()
    assert all(getattr(law, k) > 0 for k in spec.tunable)
    ctl = law.build(rate_hz=250.0, platform=PROTOTYPE)
    assert isinstance(ctl, StepController)
    assert ctl.level == "acceleration" and ctl.dt_s == pytest.approx(1 / 250)
    assert isinstance(ctl.initial_state(), PerceptualState)


@pytest.mark.parametrize("field,value", [("k_belt", 0.0), ("k_turn", -1.0),
                                         ("observer_rad_s", math.nan), ("gate_m", "x"),
                                         ("brake_full_m_s2", 0.1)])  # fmt: skip
def test_bad_fields_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        PerceptualLaw(**{field: value})


# --- bounds by construction (P9) -------------------------------------------------------------


def _check_bounds(rec: Recorder, data, drives: DriveModel) -> None:
    cmd = np.array([(c.u0, c.u1, c.v_ref, c.omega_ref) for c in rec.commands])
    assert np.all(np.isfinite(cmd))
    tol = 1.0 + 1e-12
    assert np.max(np.abs(cmd[:, 0])) <= drives.a_max_m_s2 * tol
    assert np.max(np.abs(cmd[:, 1])) <= drives.eta_max_rad_s2 * tol
    assert np.max(np.abs(cmd[:, 2])) <= drives.v_max_m_s * tol
    assert np.max(np.abs(cmd[:, 3])) <= drives.omega_max_rad_s * tol
    for ch, bound in (("v", drives.v_max_m_s), ("omega", drives.omega_max_rad_s),
                      ("a", drives.a_max_m_s2), ("eta", drives.eta_max_rad_s2)):  # fmt: skip
        assert np.max(np.abs(data[ch])) <= bound * (1.0 + 1e-9), ch


def test_bounds_hold_when_the_walker_outruns_the_belt():
    # 2.4 m/s for 6 s: beyond the belt's 2 m/s, so the velocity bound is active; then a stop.
    # 100 Hz, 20 s: the claim is about the bounds, which hold at any rate.
    rec = Recorder(PerceptualLaw(a_comfort_m_s2=5.0).build(rate_hz=100.0, platform=PROTOTYPE))
    res = simulate(_walk_then_stop(2.4, 6.0, 20.0), rec, platform=PROTOTYPE, start=START)
    _check_bounds(rec, res.data, D)
    v_ref = np.array([c.v_ref for c in rec.commands])
    assert np.max(np.abs(v_ref)) == pytest.approx(D.v_max_m_s)  # the bound was reached


def test_bounds_hold_on_a_realistic_walk():
    # the jog walk (bursts at 2.1-2.3 m/s, beyond the belt's bound), its first 25 s
    w = get_scenario("jog", 0)
    rec = Recorder(PerceptualLaw().build(rate_hz=250.0, platform=PROTOTYPE))
    res = simulate(w, rec, duration_s=25.0, platform=PROTOTYPE, start=START, seed=3)
    _check_bounds(rec, res.data, D)


def test_finite_and_bounded_for_extreme_measurements():
    rng = np.random.default_rng(8)
    ctl = PerceptualLaw().build(rate_hz=500.0, platform=PROTOTYPE)
    state = ctl.initial_state()
    t = 0.0
    for i in range(3000):
        scale = 10.0 ** rng.uniform(-3, 300)
        t += rng.choice([0.0, 1e-9, 0.002, 5.0, 1e6])
        m = Measurement(t, *(rng.uniform(-1, 1, 5) * scale))
        if i % 7 == 0:
            m = m._replace(v_m_s=rng.uniform(-2, 2), omega_rad_s=rng.uniform(-2, 2))
        cmd, state = ctl.step(state, m)
        assert all(math.isfinite(x) for x in cmd), (i, m, cmd)
        assert abs(cmd.u0) <= D.a_max_m_s2 and abs(cmd.u1) <= D.eta_max_rad_s2
        assert abs(cmd.v_ref) <= D.v_max_m_s and abs(cmd.omega_ref) <= D.omega_max_rad_s
        assert all(math.isfinite(float(x)) for x in state), (i, m, state)


# --- the stability argument (docs/perceptual.md, Sect. 4) ------------------------------------


def _lyapunov_matrix(k_b: float, k_s: float) -> np.ndarray:
    """P of (L1): A^T P + P A = -I for z = (x, x'), x'' = -k_b k_s x - k_b x' (closed form)."""
    a0, a1 = k_b * k_s, k_b  # x'' = -a0 x - a1 x'
    p12 = 1.0 / (2.0 * a0)
    p22 = (1.0 + 2.0 * p12) / (2.0 * a1)
    p11 = a1 * p12 + a0 * p22
    return np.array([[p11, p12], [p12, p22]])


def test_lyapunov_decreases_on_the_belt_axis_where_no_bound_is_active():
    # a standing walker 0.3 m out on the belt's axis (theta = 0): the turntable never turns
    # (delta = 0) and the belt channel is x'' = -k_b k_s x - k_b x' (P10); its (L1) must
    # decrease at every sample.  The exact drives (no lag) and a perfect tracker: the model
    # the argument is about; 1 kHz, 12 s (V falls by > 10^4).
    law = PerceptualLaw()
    ctl = law.build(rate_hz=1000.0, platform=None)
    res = simulate(_standing(12.0), ctl, platform=EXACT,
                   start=Start(x_m=0.3, y_m=0.0, theta_rad=0.0, theta_w_rad=0.0))  # fmt: skip
    d = res.data
    assert np.max(np.abs(d["y"])) < 1e-9 and np.max(np.abs(d["omega"])) < 1e-9
    assert np.max(np.abs(d["a"])) < 0.5 * law.a_comfort_m_s2  # the soft saturation ~ linear
    z = np.stack([d["x"], -d["v"]])  # x' = -v on the axis
    P = _lyapunov_matrix(law.k_belt, law.k_sagittal)
    V = np.einsum("in,ij,jn->n", z, P, z)
    live = V > 1e-6 * V[0]
    assert live.sum() > 1000
    assert np.all(np.diff(V)[live[:-1]] < 0.0)
    assert V[-1] < 1e-4 * V[0]


def test_alignment_and_position_converge_off_the_axis():
    # a standing walker off the belt's axis (delta = 0.9 rad): while the walker is further
    # out than the radius R* below which (L2) need not fall (docs, Sect. 4), (L2) = 1 -
    # cos(2 delta) falls at every sample as the turntable turns the belt's axis towards the
    # walker; R never exceeds its start and ends at the centre.  Exact drives, perfect
    # tracker, 200 Hz, 15 s.
    law = PerceptualLaw()
    ctl = law.build(rate_hz=200.0, platform=None)
    start = Start(x_m=0.4 * math.cos(0.9), y_m=0.4 * math.sin(0.9), theta_rad=0.0,
                  theta_w_rad=0.0)  # fmt: skip
    res = simulate(_standing(15.0), ctl, platform=EXACT, start=start)
    d = res.data
    delta = np.arctan2(d["y"], d["x"]) - d["theta"]
    L2 = 1.0 - np.cos(2.0 * delta)
    r = np.hypot(d["x"], d["y"])
    out = (r > 2.0 * law.alignment_radius_m()) & (L2 > 1e-2 * L2[0])
    assert out[:200].all()  # the first second at least
    falls = np.diff(L2)[out[:-1] & out[1:]]
    assert np.all(falls < 0.0)
    assert np.min(L2[r > 2.0 * law.alignment_radius_m()]) < 1e-2 * L2[0]
    assert np.max(r) <= r[0] + 1e-9
    assert r[-1] < 0.01


def test_bounded_and_recovering_when_the_bounds_are_active():
    # the walker outruns the belt (2.2 m/s > 2 m/s) for 4 s: the velocity bound is active,
    # the walker drifts (by at most the excess speed times that time, beyond what the law
    # lets them drift anyway), stays on the platform and the closed loop recovers after the
    # stop (the prototype's drives and tracker, 100 Hz: the claim does not depend on the rate)
    rec = Recorder(PerceptualLaw().build(rate_hz=100.0, platform=PROTOTYPE))
    res = simulate(_walk_then_stop(2.2, 5.5, 25.0), rec, platform=PROTOTYPE, start=START)
    d = res.data
    r = np.hypot(d["x"], d["y"])
    assert max(abs(c.v_ref) for c in rec.commands) == D.v_max_m_s  # (P6) saturated
    _check_bounds(rec, d, D)
    assert np.max(r) < 2.5  # the platform's edge
    assert np.all(r[d["t"] > 20.0] < 0.2)


# --- the moving reference (P5) ---------------------------------------------------------------


def test_sudden_stop_lets_the_walker_drift_and_return_gently():
    # 1.4 m/s, then a stop at 2.5 m/s^2 from t = 8 s (as the realistic suite's sudden stops):
    # with the moving reference (P5) the walker is carried out at least as far as without it,
    # and is brought back more gently (a slower return), yet back near the centre in the end.
    # Prototype, 100 Hz, 24 s.
    walker = _walk_then_stop(1.4, 8.0, 24.0)

    def run(law: PerceptualLaw):
        res = simulate(walker, law.build(rate_hz=100.0, platform=PROTOTYPE),
                       platform=PROTOTYPE, start=START)  # fmt: skip
        d = res.data
        r = np.hypot(d["x"], d["y"])
        after = d["t"] > 8.0
        peak = int(np.argmax(np.where(after, r, 0.0)))
        back = slice(peak, None)
        inward = -np.min(np.diff(r[back]) / np.diff(d["t"][back]))
        return r, peak, inward

    r_m, peak_m, in_m = run(PerceptualLaw())
    r_f, peak_f, in_f = run(PerceptualLaw(brake_on_m_s2=50.0, brake_full_m_s2=60.0))
    assert r_m[peak_m] > 0.4  # it drifts (the belt does not stop dead)...
    assert r_m[peak_m] >= r_f[peak_f] - 1e-3  # ...at least as far as without the reference
    assert in_m < in_f  # and comes back more slowly
    assert in_m < 0.5  # m/s
    assert r_m[-1] < 0.2  # back near the centre (the tracked point is 0.08 m off the body)


# --- the objective -----------------------------------------------------------------------------


def _tuned_paper_laws():
    """The best paper laws on the prototype, with the gains the benchmark's tuner found for
    it (README leaderboard: backstepping k=0.1768, K=(10, 2.5); cascaded k=0.08839,
    K=(5, 2.5))."""
    from cybercarpet.control import Controller
    from cybercarpet.control.specs import BacksteppingLaw, CascadedLaw, Feedforward, SmoothLaw

    return [
        Controller(feedback=SmoothLaw(k=0.1768), feedforward=Feedforward(),
                   acceleration=BacksteppingLaw(K=(10.0, 2.5)), rate_hz=250.0),
        Controller(feedback=SmoothLaw(k=0.08839), feedforward=Feedforward(),
                   acceleration=CascadedLaw(K=(5.0, 2.5)), rate_hz=250.0),
    ]  # fmt: skip


@pytest.mark.parametrize("scenario", ["sudden-stop", "zigzag"])
def test_lower_cost_than_the_best_paper_law_on_realistic_walks(scenario):
    # whole walks (60 s) at the benchmark's 250 Hz on the prototype, the same tracker seed for
    # every controller (as the benchmark's common random numbers)
    walker = get_scenario(scenario, 0)
    ours = simulate(walker, PerceptualLaw().build(rate_hz=250.0, platform=PROTOTYPE),
                    platform=PROTOTYPE, start=START, seed=11)  # fmt: skip
    mine = felt_metrics(ours.data)
    papers = [felt_metrics(simulate(walker, c, platform=PROTOTYPE, start=START, seed=11).data)
              for c in _tuned_paper_laws()]  # fmt: skip
    best = min(p["cost"] for p in papers)
    assert mine["cost"] < best
    assert not mine["left_safe_radius"]
