"""A real ``cybercarpet run`` process with ``[controller] law = "mpc"`` on the simulated
``prototype`` platform (issue 8, Sect. 2: the MPC in the live loop, its solve beside the
cycle, solve time, status and predicted trajectory in the log).

3 s at 250 Hz (the bench's rate; the MPC updates at 50 Hz: about 150 solves).  The verdicts
come from the run's MCAP log: a /solver message per solve with its time, status and the
predicted trajectory; the delivered motion within the profile's bounds; a clean stop.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cybercarpet.live.log import read_log
from cybercarpet.plant.profiles import PROTOTYPE

from .process import run_process, write_config
from .test_config_platform import PROTOTYPE_LIMITS

pytestmark = [pytest.mark.slow]

RATE_HZ = 250.0


def test_mpc_runs_live_with_its_solves_in_the_log(tmp_path: Path) -> None:
    config = write_config(tmp_path, replace={
        **PROTOTYPE_LIMITS, 'platform = "ideal"': 'platform = "prototype"',
        'law = "smooth"': 'law = "mpc"', 'level = "velocity"': 'level = "acceleration"'})
    done = run_process(config, tmp_path, "-q", "--json", "--duration", "3",
                       "--rate", f"{RATE_HZ:g}")
    assert done.returncode == 0, (done.stdout, done.stderr)
    summary = json.loads(done.stdout)
    assert summary["faults"] == [] and summary["final_mode"] == "STOPPED", summary
    assert summary["controller"].startswith("mpc:"), summary["controller"]
    assert done.log_path is not None
    log = read_log(done.log_path)
    solver = log.channels["/solver"]
    ms = np.array([r["solve_ms"] for r in solver])
    print(f"{summary['cycles']} cycles, {summary['overruns']} overruns, "
          f"{summary['skipped_cycles']} skipped; {len(solver)} solves: median "
          f"{np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms; "
          f"misses {solver[-1]['deadline_misses']}, failures {solver[-1]['failures']}, "
          f"fallback cycles {solver[-1]['fallback_cycles']}")
    # one solve per update period while the controller ran (3 s at 50 Hz), counted in order
    assert len(solver) >= 0.8 * 3.0 * 50
    assert [r["solves"] for r in solver] == list(range(1, len(solver) + 1))
    assert all(r["status"] in ("Maximum_Iterations_Exceeded", "Solve_Succeeded")
               for r in solver)
    # the predicted trajectory: the horizon's 16 points from the plan's start, the walker
    # within the platform and the belt within its bound
    last = solver[-1]
    assert len(last["predicted_t_s"]) == len(last["predicted_x_m"]) == 16
    assert last["predicted_t_s"][0] == 0.0 and abs(last["predicted_t_s"][-1] - 1.5) < 1e-9
    assert np.max(np.abs(last["predicted_v_m_s"])) <= PROTOTYPE.drives.v_max_m_s + 1e-6
    # the plan times are the measurements' (loop clock), in order
    t0 = np.array([r["plan_t0_s"] for r in solver if r["failures"] == 0])
    assert np.all(np.diff(t0) > 0)
    # the delivered motion within the profile's bounds
    v = log.column("/platform", "v_m_s")
    w = log.column("/platform", "omega_rad_s")
    assert np.max(np.abs(v)) <= PROTOTYPE.drives.v_max_m_s + 1e-9
    assert np.max(np.abs(w)) <= PROTOTYPE.drives.omega_max_rad_s + 1e-9
    # it moved the belt: the square's walker sets off at once
    assert np.max(np.abs(v)) > 0.3
