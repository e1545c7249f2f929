"""The plain C baseline of the batch benchmark (``benchmarks/c/closed_loop.c``) solves the
same closed loops as ``simulate_batch``: same final states and metrics to rounding, whatever
its thread count.  Skipped where gcc is missing (the benchmark then says so in its row)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from benchmarks import run as B
from cybercarpet.simulation import simulate_batch
from cybercarpet.walker import Segment, Walker

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found")


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    built = B.build_c_baseline(tmp_path_factory.mktemp("c"))
    assert not isinstance(built, str), built
    return built


def _loops(n: int):
    """``n`` loops of the benchmark's draw, and a walk whose segment starts fall strictly
    inside sample intervals (the integrator must cut its step there) and which has
    quadratic and virtual-axes terms."""
    ws, cs, ss = B.batch_inputs(n, acceleration=False, seed=7)
    odd = Walker.from_segments(
        "odd",
        [
            Segment(0.0, u_fwd_m_s=0.4, turn_rad_s=0.3, u_lat_quad_m_s3=0.5),
            Segment(0.1234567, u_fwd_m_s=1.1, turn_rate_rad_s2=-2.0, vx_m_s=0.2),
            Segment(0.2718281, vy_m_s=-0.6, vy_rate_m_s2=1.5, turn_quad_rad_s3=3.0),
        ],
        1.0,
    )
    for i in range(0, n, 3):
        ws[i] = odd
    return ws, cs, ss


@pytest.mark.parametrize("threads", [1, 2])
def test_c_baseline_agrees_with_simulate_batch(exe, tmp_path, threads):
    n, n_steps = 24, 400
    ws, cs, ss = _loops(n)
    B.c_batch_input(ws, cs, ss, n_steps).tofile(tmp_path / "in.bin")
    wall, used, out = B.run_c_batch(exe, tmp_path / "in.bin", tmp_path / "out.bin", n, threads)
    assert used == threads and wall > 0.0
    res = simulate_batch(ws, cs, ss, duration_s=n_steps / cs[0].rate_hz)
    assert np.array_equal(out[:, -1], res.steps + 1)  # every sample t_0 .. t_N ran
    # RK4 at the same step from the same equations: rounding only (the benchmark's tolerance)
    assert B.c_agreement(out, res) <= B.TOL_SAME_SCHEME
    assert np.abs(out[:, :9] - res.final_state).max() < 1e-12
    # the walks really move: the comparison is not of states that stay put
    assert np.ptp(res.final_state[:, 0]) > 0.1 and res.peak_apparent_accel.min() > 0.0


def test_c_baseline_input_refuses_a_controller_it_does_not_implement():
    from cybercarpet.control.controllers import Controller, SignLaw

    ws, cs, ss = _loops(3)
    cs[1] = Controller(feedback=SignLaw())
    with pytest.raises(ValueError, match="loop 1"):
        B.c_batch_input(ws, cs, ss, 10)
