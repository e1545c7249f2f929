"""The offline optimum (:mod:`cybercarpet.optimal.optimum`, ``cybercarpet optimize``).

Every walk here is a few seconds long at 50 Hz (150-200 intervals): each claim (a lower
bound, the bounds, the objective equal to the replayed cost, the warm start never worse) is
one of the problem's structure and holds on any grid; the issue's 250 Hz x 60 s sizes are
measured in docs/optimal.md, not here, to keep the suite fast.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

from cybercarpet.analysis.bench import START, default_entries
from cybercarpet.analysis.metrics import felt_metrics
from cybercarpet.control.controllers import Controller
from cybercarpet.control.interface import Measurement
from cybercarpet.interfaces.cli import main
from cybercarpet.interfaces.common import JSON_KEYS
from cybercarpet.interfaces.optimize import OPTIMIZE_KEYS
from cybercarpet.optimal import optimum as O
from cybercarpet.optimal.model import Bounds
from cybercarpet.plant.profiles import PROTOTYPE, DriveModel, PlatformProfile
from cybercarpet.scenarios import get_scenario
from cybercarpet.simulation import simulate, simulate_batch

RATE_HZ = 50.0
DURATION_S = 4.0


@pytest.fixture(scope="module")
def walk():
    return get_scenario("jog", seed=0)


@pytest.fixture(scope="module")
def warm(walk):
    return O.warm_start_runs(walk, "prototype", rate_hz=RATE_HZ, duration_s=DURATION_S,
                             python_laws=())  # fmt: skip


@pytest.fixture(scope="module")
def solved(walk, warm):
    return O.solve_walk(walk, "prototype", rate_hz=RATE_HZ, duration_s=DURATION_S,
                        warm_starts=warm)  # fmt: skip


def test_interval_derivatives_are_those_of_the_problem(walk):
    """The hand-placed gradient, constraint Jacobian and Hessian of the Lagrangian equal
    CasADi's automatic derivatives of the same f and g, at a random point."""
    n = 6
    prob = O._nlp(walk, Bounds.of("prototype"), RATE_HZ, START, n, 1e-8, 10)
    s = prob.solver
    f_fn = s.get_function("nlp_f")
    g_fn = s.get_function("nlp_g")
    z = ca.MX.sym("z", prob.lbx.size)
    p = ca.MX.sym("p", prob.p.size)
    lf = ca.MX.sym("lf")
    lg = ca.MX.sym("lg", prob.lbg.size)
    f = f_fn(z, p)
    g = g_fn(z, p)
    ref = ca.Function("ref", [z, p, lf, lg],
                      [ca.gradient(f, z), ca.jacobian(g, z),
                       ca.triu(ca.hessian(lf * f + ca.dot(lg, g), z)[0])])  # fmt: skip
    rng = np.random.default_rng(1)
    zv = rng.normal(size=prob.lbx.size)
    lfv, lgv = 0.7, rng.normal(size=prob.lbg.size)
    grad, jac, hess = (np.asarray(ca.densify(m)) for m in ref(zv, prob.p, lfv, lgv))
    my_grad = np.asarray(s.get_function("nlp_grad_f")(zv, prob.p)[1]).ravel()
    my_jac = np.asarray(ca.densify(s.get_function("nlp_jac_g")(zv, prob.p)[1]))
    my_hess = np.asarray(ca.densify(s.get_function("nlp_hess_l")(zv, prob.p, lfv, lgv)))
    np.testing.assert_allclose(my_grad, grad.ravel(), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(my_jac, jac, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(my_hess, hess, rtol=1e-9, atol=1e-10)


def test_objective_equals_the_replayed_cost(solved):
    """IPOPT's objective (the model's sum h L / T) is the benchmark's cost of the replay."""
    assert solved.success, solved.solver_status
    assert not felt_metrics(solved.data)["left_safe_radius"]  # no penalty in the objective
    assert solved.cost == pytest.approx(solved.objective, rel=1e-3)
    assert solved.cost == pytest.approx(felt_metrics(solved.data)["cost"], rel=1e-12)


def test_bounds_hold_in_the_replay_and_are_reached(walk):
    """Every delivered |v|, |omega|, |a|, |eta| of the replay within the bounds, without the
    drives' scaling ever acting (the plan itself respects them), on a platform whose belt
    is weak enough (0.5 m/s^2, 1 m/s) that the jog reaches its bounds: they constrain the
    plan."""
    tight = PlatformProfile("tight", DriveModel(v_max_m_s=1.0, a_max_m_s2=0.5,
                                                omega_max_rad_s=1.0, eta_max_rad_s2=1.0))
    runs = O.warm_start_runs(walk, tight, rate_hz=RATE_HZ, duration_s=DURATION_S,
                             python_laws=())  # fmt: skip
    res = O.solve_walk(walk, tight, rate_hz=RATE_HZ, duration_s=DURATION_S, warm_starts=runs)
    d, b = res.data, tight.drives
    for ch, bound in (("v", b.v_max_m_s), ("omega", b.omega_max_rad_s), ("a", b.a_max_m_s2),
                      ("eta", b.eta_max_rad_s2)):  # fmt: skip
        assert np.max(np.abs(d[ch])) <= bound * (1 + 1e-12), ch
    assert felt_metrics(d)["limit_active_fraction"] == 0.0
    assert np.max(np.abs(d["a"])) > 0.999 * b.a_max_m_s2


def test_warm_start_is_never_worse_than_its_run(walk, warm, solved):
    """The optimum is below each run it started from; and when IPOPT is stopped after one
    iteration, the best run's own trajectory is kept, so the result is still no worse."""
    costs = {name: felt_metrics(data)["cost"] for name, data in warm}
    assert len(costs) == 2
    for name, c in costs.items():
        assert solved.cost < c, name
    stopped = O.solve_walk(walk, "prototype", rate_hz=RATE_HZ, duration_s=DURATION_S,
                           warm_starts=warm, max_iter=1)  # fmt: skip
    assert stopped.cost <= min(costs.values()) * (1 + 1e-5)


def test_optimum_is_below_every_controller(walk, solved):
    """No controller beats the optimum: every registered law (defaults) on the same walk and
    grid -- the compiled paper laws in one batch, the standalone laws (mpc, perceptual) one by
    one -- on the lag-free bounded profile (the optimum's own) and on the prototype (lag, dead
    time, tracker noise): both are feasible points of the same problem."""
    entries = default_entries()
    for platform in (O.lag_free("prototype"), PROTOTYPE):
        ctls = [e.controller(RATE_HZ, platform) for e in entries]
        compiled = [c for c in ctls if isinstance(c, Controller)]
        res = simulate_batch(walk, compiled, START, DURATION_S, platform=platform, record=True)
        assert res.records is not None
        costs = {c.describe(): felt_metrics(r)["cost"] for i, (c, r) in
                 enumerate(zip(compiled, res.records, strict=True))
                 if not (res.singular[i] or res.diverged[i])}  # fmt: skip
        for c in ctls:
            if not isinstance(c, Controller):
                run = simulate(walk, c, DURATION_S, START, platform=platform)
                costs[c.describe()] = felt_metrics(run.data)["cost"]
        assert len(costs) >= len(ctls) - 2  # the decoupling laws may meet their singularity
        for name, c in costs.items():
            assert solved.cost < c, (platform.name, name, c)


def test_cold_start_solves():
    """A cold start (platform at rest) alone is a valid start; the walker standing still
    at the centre costs nothing, so the optimum is the platform at rest there."""
    walker = get_scenario("still")
    res = O.solve_walk(walker, "prototype", rate_hz=RATE_HZ, duration_s=1.0,
                       start=type(START)(x_m=0.0, y_m=0.0, theta_rad=0.0, theta_w_rad=0.0))
    assert res.warm_start == O.COLD and res.success
    assert res.cost == pytest.approx(0.0, abs=1e-9)


def test_plan_controller_emits_sample_k():
    plan = O.PlanController(np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0]), 10.0)
    cmd, _ = plan.step(None, Measurement(0.2 + 1e-9, 0.0, 0.0, 0.0))
    assert (cmd.u0, cmd.u1) == (3.0, -3.0)
    cmd, _ = plan.step(None, Measurement(0.3, 0.0, 0.0, 0.0))
    assert (cmd.u0, cmd.u1) == (0.0, 0.0)  # past the plan: no acceleration
    with pytest.raises(ValueError, match="finite"):
        O.PlanController(np.array([math.nan]), np.array([0.0]))


def test_bad_input_is_named(walk):
    with pytest.raises(O.OptimumError, match="rate_hz"):
        O.solve_walk(walk, rate_hz=0.0)
    with pytest.raises(O.OptimumError, match="duration_s"):
        O.solve_walk(walk, duration_s=-1.0)
    with pytest.raises(O.OptimumError, match="platform"):
        O.solve_walk(walk, "no-such-platform", duration_s=1.0)
    with pytest.raises(O.OptimumError, match="lacks channel"):
        O.solve_walk(walk, rate_hz=RATE_HZ, duration_s=1.0, warm_starts=[("x", {"t": [0.0]})])


def test_cli_json_keys(capsys):
    rc = main(["optimize", "sudden-stop", "--duration", "2", "--rate", "25", "--json",
               "--quiet"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    want = [k for k, _ in JSON_KEYS]
    want.insert(want.index("rate_hz") + 1, "platform")
    assert list(out) == want + [k for k, _ in OPTIMIZE_KEYS]
    assert out["platform"] == "prototype" and out["law"] == "optimum"
    assert out["solver_status"] == "Solve_Succeeded" and out["solve_time_s"] > 0


@pytest.mark.parametrize("argv, names", [
    (["explore", "--rate", "0"], "--rate"),
    (["explore", "--tol", "-1"], "--tol"),
    (["explore", "--platform", "nowhere"], "--platform"),
    (["no-such-walk"], "SCENARIO"),
    (["explore", "--start", "3", "0", "0", "0"], "--start"),
    (["explore", "--coarse-rate", "-1"], "--coarse-rate"),
    (["explore", "--fine-starts", "-1"], "--fine-starts"),
])  # fmt: skip
def test_cli_bad_input_exits_2(capsys, argv, names):
    assert main(["optimize", *argv, "--quiet"]) == 2
    assert names in capsys.readouterr().err


def test_bench_optimum_row_is_first_and_below_every_run():
    """``run_bench(optimum=True)`` with the real ``solve_walk``: on two 4 s walks at 50 Hz
    (short and coarse to stay fast; the lower-bound claim holds on any grid) with two cheap
    compiled laws on the prototype (lag, dead time, tracker noise), the optimum -- warm-started
    from the walk's best runs -- ranks first and every run's cost over it is >= 1 (up to the
    solver's tolerance)."""
    from cybercarpet.analysis import bench as B

    suite = B.build_suite("sudden-stop", seeds=2, duration_s=DURATION_S)
    res = B.run_bench(suite, ["smooth", "cascaded"], PROTOTYPE, RATE_HZ, tune_gains=False,
                      optimum=True, warm_starts=2, workers=1)  # fmt: skip
    assert res.rows[0].entry == B.OPTIMUM
    assert [o.walk for o in res.optimum] == [w.name for w in suite.walks]
    assert all(o.solver_status == "Solve_Succeeded" for o in res.optimum)
    runs = [r for r in res.records if r.entry != B.OPTIMUM]
    assert len(runs) == 2 * len(suite.walks)
    for r in runs:
        assert r.metrics["cost_ratio"] >= 1 - 1e-3, (r.entry, r.walk, r.metrics["cost_ratio"])


def test_multigrid_start_reaches_the_fine_optimum(walk, warm, solved):
    """Solving every start on a 5x coarser grid (10 Hz) and only the best one, lifted with
    its multipliers, on the fine grid (50 Hz) reaches the optimum that solving every start
    on the fine grid reaches (the same local minimum here: cost to 1e-4 relative, the
    tolerance docs/optimal.md promises), in fewer fine iterations than any start from a
    run."""
    mg = O.solve_walk(walk, "prototype", rate_hz=RATE_HZ, duration_s=DURATION_S,
                      warm_starts=warm, coarse_hz=10.0, fine_starts=0)  # fmt: skip
    assert mg.success, mg.solver_status
    fine = [s for s in mg.starts if s[0].endswith("via 10 Hz")]
    assert len(fine) == 1 and len(mg.starts) == len(warm) + 1  # coarse ones, the lifted one
    assert mg.cost == pytest.approx(solved.cost, rel=1e-4)
    assert fine[0][4] < min(s[4] for s in solved.starts)


def test_fine_starts_must_be_a_count(walk):
    with pytest.raises(O.OptimumError, match="fine_starts"):
        O.solve_walk(walk, rate_hz=RATE_HZ, duration_s=1.0, fine_starts=-1)
    with pytest.raises(O.OptimumError, match="coarse_hz"):
        O.solve_walk(walk, rate_hz=RATE_HZ, duration_s=1.0, coarse_hz=0.0)
