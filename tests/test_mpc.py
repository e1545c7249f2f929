"""The model-predictive controller ``mpc`` (cybercarpet.optimal.mpc): bounded by construction,
fails safe, warm-started, real-time beside the live cycle.

Runs are short (a few seconds of walk at the bench's 250 Hz, MPC at 50 Hz: about 150 solves
of 1-3 ms each) to keep the suite fast.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("casadi")

from cybercarpet.analysis.bench import START  # noqa: E402
from cybercarpet.analysis.metrics import felt_metrics  # noqa: E402
from cybercarpet.control.interface import Measurement, StepController  # noqa: E402
from cybercarpet.control.predictive import MpcLaw  # noqa: E402
from cybercarpet.optimal import mpc as M  # noqa: E402
from cybercarpet.plant.profiles import PROTOTYPE  # noqa: E402
from cybercarpet.scenarios import get_scenario  # noqa: E402
from cybercarpet.simulation import simulate  # noqa: E402

RATE_HZ = 250.0


def _walk(name: str, seconds: float):
    w = get_scenario(name, seed=0)
    return type(w)(w.name, w.table, seconds, w.description)


def test_spec_validates_and_names_the_field():
    with pytest.raises(ValueError, match="MpcLaw.horizon_s"):
        MpcLaw(horizon_s=0.0)
    with pytest.raises(ValueError, match="MpcLaw.intervals must be an integer"):
        MpcLaw(intervals=2.5)
    with pytest.raises(ValueError, match="update period"):
        MpcLaw(horizon_s=0.01, mpc_rate_hz=50.0)
    with pytest.raises(ValueError, match="MpcLaw.observer_rad_s"):
        MpcLaw(observer_rad_s=math.nan)
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    assert isinstance(ctl, StepController) and ctl.level == "acceleration"
    assert ctl.cycles_per_update == 5  # 250 Hz / 50 Hz
    # lookahead: the prototype's tracker latency + half its jitter + one control period
    s = PROTOTYPE.sensing
    assert math.isclose(ctl.lookahead_s, s.latency_s + 0.5 * s.jitter_s + 1 / RATE_HZ)


@pytest.fixture(scope="module")
def prototype_run():
    """6 s of the sudden-stop walk on the prototype (lag, dead time, tracker latency and
    noise): the stop comes after about 4 s of walking."""
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    res = simulate(_walk("sidestep", 6.0), ctl, start=START, platform="prototype")
    return ctl, res.data


def test_commands_and_delivered_motion_stay_within_the_prototypes_bounds(prototype_run):
    ctl, d = prototype_run
    b = PROTOTYPE.drives
    tol = 1e-9
    # the commands asked of the drives (set-points) and what they delivered
    assert np.abs(d["v_sp"]).max() <= b.v_max_m_s * (1 + tol)
    assert np.abs(d["omega_sp"]).max() <= b.omega_max_rad_s * (1 + tol)
    assert np.abs(d["v"]).max() <= b.v_max_m_s * (1 + tol)
    assert np.abs(d["omega"]).max() <= b.omega_max_rad_s * (1 + tol)
    assert np.abs(d["a"]).max() <= b.a_max_m_s2 * (1 + tol)
    assert np.abs(d["eta"]).max() <= b.eta_max_rad_s2 * (1 + tol)
    s = ctl.stats.summary()
    assert s["solves"] >= 6.0 * 50 - 5 and s["failures"] == 0 and s["fallback_cycles"] == 0


def test_it_keeps_the_walker_near_the_centre_and_moves_with_him(prototype_run):
    _, d = prototype_run
    f = felt_metrics(d)
    r = np.hypot(d["x"], d["y"])
    assert r.max() < 1.5 and not f["left_safe_radius"]
    # walking at about 1.3 m/s, the belt carries the walker: the platform's speed follows his
    assert np.abs(d["v"]).max() > 0.8


def _step_all(ctl, meas_list):
    st = ctl.initial_state()
    out = []
    for m in meas_list:
        cmd, st = ctl.step(st, m)
        out.append(cmd)
    return out, st


def _measurements(n, rate_hz=RATE_HZ, vw=(1.2, 0.0)):
    """A walker at constant absolute velocity vw from (0.3, 0.1), the platform still."""
    dt = 1.0 / rate_hz
    return [Measurement(k * dt, 0.3 + vw[0] * k * dt, 0.1 + vw[1] * k * dt, 0.0, 0.0, 0.0)
            for k in range(n)]


def test_a_failed_solve_keeps_the_previous_plan_then_falls_back_to_a_bounded_law():
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    meas = _measurements(40)
    cmds, st = _step_all(ctl, meas[:10])  # two good updates
    assert ctl.stats.failures == 0 and st.plan is not None

    def broken(z0, p):
        return np.full_like(z0, np.nan), "Solve_Succeeded"

    ctl.problem.solve = broken
    before = ctl.stats.fallback_cycles
    # the last plan covers 1.5 s: the failed updates leave it in force
    st2 = st
    for m in meas[10:20]:
        cmd, st2 = ctl.step(st2, m)
        assert math.isfinite(cmd.u0) and math.isfinite(cmd.u1)
    assert ctl.stats.failures == 2 and ctl.stats.fallback_cycles == before
    # once no plan covers the time, the fallback law commands, within the bounds
    st3 = M.MpcState(est=st2.est, since=st2.since, cycle=st2.cycle)  # no plan
    cmd, _ = ctl.step(st3, meas[20])
    assert ctl.stats.fallback_cycles == before + 1
    assert abs(cmd.u0) <= PROTOTYPE.drives.a_max_m_s2
    assert abs(cmd.u1) <= PROTOTYPE.drives.eta_max_rad_s2


def test_a_solver_that_raises_or_returns_wild_plans_never_gives_a_bad_command():
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    rng = np.random.default_rng(1)

    def wild(z0, p):
        return rng.normal(0.0, 1e6, z0.size), "Maximum_Iterations_Exceeded"

    ctl.problem.solve = wild
    b = PROTOTYPE.drives
    st = ctl.initial_state()
    v = w = 0.0
    for m in _measurements(30):
        m = m._replace(v_m_s=v, omega_rad_s=w)
        cmd, st = ctl.step(st, m)
        assert abs(cmd.u0) <= b.a_max_m_s2 and abs(cmd.u1) <= b.eta_max_rad_s2
        v, w = v + cmd.u0 / RATE_HZ, w + cmd.u1 / RATE_HZ
        assert abs(v) <= b.v_max_m_s + 1e-12 and abs(w) <= b.omega_max_rad_s + 1e-12
    assert ctl.stats.failures == ctl.stats.summary()["solves"] > 0  # every wild plan refused


def test_commands_keep_the_next_velocity_within_its_bound():
    """At the belt's top speed a command that would push past it is cut to what keeps
    ``|v + a T| <= v_max`` (bounded by construction, whatever the plan says)."""
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    m = Measurement(0.0, 2.0, 0.0, 0.0, 1.999, 0.0)
    a, eta = ctl._bounded(2.0, 4.0, m)
    assert a <= (2.0 - 1.999) * RATE_HZ + 1e-12 and eta == 4.0


def test_warm_start_is_the_previous_plan_moved_in_time():
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    pr = ctl.problem
    rng = np.random.default_rng(0)
    z = rng.normal(size=pr.nx_all + pr.nu_all + pr.n)
    xs = pr.states(z)
    # moved by nothing from its own start: the same plan (slacks reset)
    z0 = pr.shifted(z, 0.0, xs[0])
    np.testing.assert_allclose(pr.states(z0), xs, atol=1e-12)
    np.testing.assert_array_equal(pr.inputs(z0), pr.inputs(z))
    # moved by the first interval: interval j + 1's input becomes interval j's where the
    # grid's intervals have one length (j >= 1), the states are interpolated in time
    h0 = pr.h[0]
    z1 = pr.shifted(z, h0, xs[1])
    u, u1 = pr.inputs(z), pr.inputs(z1)
    np.testing.assert_array_equal(u1[0], u[1])
    assert np.allclose(pr.states(z1)[0], xs[1])
    # the real loop: every update after the first starts from the shifted last plan
    seen = []
    real = pr.solve

    def spy(z0, p):
        seen.append(z0.copy())
        return real(z0, p)

    pr.solve = spy
    _step_all(ctl, _measurements(11))
    assert len(seen) == 3
    assert not np.allclose(seen[1][pr.nx_all:pr.nx_all + pr.nu_all], 0.0)  # not a cold start


def test_repeated_iterations_converge_to_ipopts_optimum_of_the_same_problem():
    """The real-time iteration is a Gauss-Newton SQP step: iterated on one problem it reaches
    the NLP's optimum (a KKT point is its fixed point: the gradient and the constraints'
    linearisation are exact), which IPOPT finds independently with the exact Hessian; and
    the Gauss-Newton residuals are the objective's terms (their squares sum to it)."""
    import casadi as ca

    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    pr = ctl.problem
    meas = _measurements(1)[0]
    st = ctl._observe(ctl.initial_state(), meas)
    st = st._replace(est=st.est._replace(vwx=1.0, vwy=0.3))
    z, p = ctl._problem_data(st, meas)
    args = dict(p=p, lbx=pr.lbx, ubx=pr.ubx, lbg=pr.lbg, ubg=pr.ubg)
    objective = ca.Function("f", [pr.nlp["x"], pr.nlp["p"]], [pr.nlp["f"]])
    f = []
    for _ in range(60):
        z, status = pr.solve(z, p)
        assert status == "Solve_Succeeded"
        f.append(float(objective(z, p)))
    f_sqp = f[-1]
    # the residuals' squares are the objective, less the soft radius bound's (linear) penalty
    slack = z[pr.nx_all + pr.nu_all:]
    r = np.asarray(pr.residuals(z, p)).ravel()
    assert math.isclose(float(r @ r) + pr.radius_penalty * float(pr.h @ slack), f_sqp,
                        rel_tol=1e-12)
    ip = ca.nlpsol("ip", "ipopt", pr.nlp, {"print_time": 0, "ipopt.print_level": 0,
                                           "ipopt.sb": "yes", "ipopt.tol": 1e-10})
    f_ip = float(ip(x0=pr.initial_guess(z[:5]), **args)["f"])
    print(f"Gauss-Newton objective after 1, 10, 30, 60 iterations: {f[0]:.9g} {f[9]:.9g} "
          f"{f[29]:.9g} {f[59]:.9g}; IPOPT {f_ip:.9g}")
    assert math.isclose(f_sqp, f_ip, rel_tol=1e-6)


def test_in_the_background_a_slow_solve_never_delays_the_cycle_and_is_counted():
    """The live loop's way: the update is built and solved in a process of its own; the
    step only hands it over.  A problem made slow on purpose (100 intervals, 20 iterations:
    about 120 ms here, far more than one 20 ms update period on any machine; the structured
    QP solver's work grows only linearly with the horizon) shows the misses counted, the
    fallback law commanding until the first plan arrives, and steps that stay short."""
    import multiprocessing

    law = MpcLaw(intervals=100, iterations=20)
    ctl = M.MpcController(law, rate_hz=RATE_HZ, platform="prototype", background=True)
    try:
        st = ctl.initial_state()
        steps = []
        # until two solves have ended: the solver runs only on a processor nothing else
        # wants (SCHED_IDLE), so on a busy machine it may take much longer than two solves
        t_end = time.perf_counter() + 60.0
        k = 0
        while len(ctl.stats.solve_times_s) < 2 and time.perf_counter() < t_end:
            m = _measurements(1)[0]._replace(t_s=k / RATE_HZ)
            t0 = time.perf_counter()
            cmd, st = ctl.step(st, m)
            steps.append(time.perf_counter() - t0)
            assert math.isfinite(cmd.u0) and math.isfinite(cmd.u1)
            k += 1
            time.sleep(1.0 / RATE_HZ)
        s = ctl.stats.summary()
        print(f"{k} steps, p99 {1e3 * np.percentile(steps, 99):.2f} ms; {s['solves']} solves, "
              f"median {s['solve_ms_median']:.0f} ms, {s['deadline_misses']} misses")
        assert s["solves"] >= 2 and s["deadline_misses"] == s["solves"]
        assert ctl.stats.fallback_cycles >= 1 and st.plan is not None
        # the step hands the update over and returns: well below one solve
        assert np.percentile(steps, 99) < 0.25 * s["solve_ms_median"] / 1e3
    finally:
        ctl.close()
    assert not [p for p in multiprocessing.active_children() if p.name == "mpc-solver"]


def test_the_hand_over_to_the_solver_process_carries_the_update_exactly():
    """What the cycle writes to the shared buffer is what the solver process reads back:
    every field of the state and the measurement, bit for bit (an infinite time, no
    set-point, no plan included)."""
    pr = M.MpcController(MpcLaw(), rate_hz=RATE_HZ, platform="prototype").problem
    size = pr.nx_all + pr.nu_all + pr.n
    buf = np.zeros(M._REQ_PLAN + size)
    rng = np.random.default_rng(3)
    est = M.MotionEstimate(0.1, -0.2, 0.3, 1.25, -0.5, 0.75, -1.5, 2, 1)
    meas = Measurement(12.5, 0.31, -0.42, 3.0, 0.9, -0.2)
    for st in (M.MpcState(est=est, since=3, setpoint=(0.5, -0.25), cycle=1234, plan_cycle=1230,
                          submit_cycle=1229, plan=rng.normal(size=size)),
               M.MpcState(est=M.MotionEstimate(), cycle=7)):
        M._pack_request(buf, st, meas, 1234)
        got, got_meas, cycle = M._unpack_request(buf)
        assert cycle == 1234 and got_meas == meas
        assert got.est == st.est and type(got.est.rejected) is int
        assert (got.since, got.setpoint, got.cycle, got.plan_cycle) == \
            (st.since, st.setpoint, st.cycle, st.plan_cycle)
        if st.plan is None:
            assert got.plan is None
        else:
            assert np.array_equal(got.plan, st.plan)


def test_a_solver_process_that_died_stops_the_cycle_with_an_error_naming_it():
    """A plan that never comes must not pass for a slow solve: once the solver process is
    gone, the step raises (the live loop's fault: a safe stop), within about a second."""
    import os
    import signal

    ctl = M.MpcController(MpcLaw(), rate_hz=RATE_HZ, platform="prototype", background=True)
    try:
        st = ctl.initial_state()
        os.kill(ctl.background._proc.pid, signal.SIGKILL)
        ctl.background._proc.join(5.0)
        t_end = time.monotonic() + 5.0
        with pytest.raises(RuntimeError, match="solver process ended"):
            k = 0
            while time.monotonic() < t_end:
                m = _measurements(1)[0]._replace(t_s=k / RATE_HZ)
                t0 = time.perf_counter()
                _cmd, st = ctl.step(st, m)
                assert time.perf_counter() - t0 < 0.05  # never waits for the dead process
                k += 1
                time.sleep(1.0 / RATE_HZ)
        assert time.monotonic() < t_end - 3.0  # found within about a second
    finally:
        ctl.close()


def test_the_solver_process_ends_when_the_loops_process_is_killed():
    """SIGKILL to the process that runs the cycle (no clean-up runs there): its solver
    process notices within about half a second and ends, it is not left waiting for work."""
    import os
    import signal
    import subprocess
    import sys

    code = ("import sys, time\n"
            "from cybercarpet.control.predictive import MpcLaw\n"
            "from cybercarpet.optimal.mpc import MpcController\n"
            "c = MpcController(MpcLaw(), rate_hz=250.0, platform='prototype', background=True)\n"
            "print(c.background._proc.pid, flush=True)\n"
            "time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        solver = int(proc.stdout.readline())
        os.kill(solver, 0)  # running
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(solver, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    os.kill(solver, signal.SIGKILL)
    pytest.fail("the solver process outlived the loop's process by 5 s")


def test_with_a_perfect_prediction_and_a_long_horizon_it_approaches_the_optimum():
    """The MPC's distance to the offline optimum is what it does not know: with the walker's
    future given exactly (Preview, a yardstick only) its cost approaches the optimum's as the
    horizon grows (measured here: 1.08 at 1 s, 1.03 at 3 s; with its own prediction 1.9).

    8 s of the sudden-stop walk at 50 Hz (control and MPC; 400 samples, the optimum in about
    a second) on the lag-free prototype (the optimum's own platform: the same bounds, no
    drive lag, a perfect tracker); the optimum warm-started from the MPC runs themselves, as
    the bench does, so that it is below each (IPOPT's local minima otherwise)."""
    from cybercarpet.optimal import optimum as O

    walk = _walk("sudden-stop", 8.0)
    lf = O.lag_free("prototype")
    runs = {}
    for name, law, preview in (
        ("own prediction", MpcLaw(horizon_s=1.5, intervals=15), None),
        ("perfect, 1 s", MpcLaw(horizon_s=1.0, intervals=10), True),
        ("perfect, 3 s", MpcLaw(horizon_s=3.0, intervals=30), True),
    ):
        prev = M.Preview(walk, START.theta_rad, START.theta_w_rad) if preview else None
        ctl = M.MpcController(law, rate_hz=50.0, platform=lf, preview=prev)
        runs[name] = simulate(walk, ctl, start=START, platform=lf).data
    opt = O.solve_walk(walk, "prototype", rate_hz=50.0, start=START,
                       warm_starts=list(runs.items()))
    ratio = {k: felt_metrics(d)["cost"] / opt.cost for k, d in runs.items()}
    print("cost / optimum:", {k: round(v, 4) for k, v in ratio.items()})
    assert all(r >= 1.0 - 1e-3 for r in ratio.values())  # the optimum is a lower bound
    assert ratio["perfect, 3 s"] < ratio["perfect, 1 s"]
    assert ratio["perfect, 3 s"] < 1.05


def test_the_batch_runs_it_across_processes_as_simulate_does():
    """simulate_batch with a controller numba cannot host: every run a simulate() call in a
    worker process (the MPC pickles as what builds it), the same figures as one by one."""
    import pickle

    from cybercarpet.simulation import simulate_batch

    walks = [_walk("sidestep", 2.0), _walk("jog", 2.0)]
    ctl = MpcLaw().build(rate_hz=RATE_HZ, platform="prototype")
    assert isinstance(pickle.loads(pickle.dumps(ctl)), M.MpcController)
    res = simulate_batch(walks, ctl, START, platform="prototype", seeds=[3, 4], record=True,
                         workers=2)
    assert res.records is not None
    for i, w in enumerate(walks):
        one = simulate(w, MpcLaw().build(rate_hz=RATE_HZ, platform="prototype"), start=START,
                       platform="prototype", seed=3 + i)
        np.testing.assert_array_equal(res.records[i]["x"], one["x"])
        assert res.max_radius[i] == float(np.hypot(one["x"], one["y"]).max())
        assert res.peak_a[i] == one.metrics()["peak_a"]
    assert not res.singular.any() and not res.diverged.any()
