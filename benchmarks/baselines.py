"""The library baselines of :mod:`benchmarks.run`: the same sampled closed loop as
:func:`cybercarpet.simulation.simulate`, solved with scipy and with python-control.

Both reuse the plain-Python controller and plant of :mod:`benchmarks.reference`, so that only
the integration machinery differs:

* :func:`solve_ivp_loop` -- at each sample the controller (Python) computes the command, then
  ``scipy.integrate.solve_ivp`` (RK45, adaptive) integrates the held-input plant over the
  sample interval ``[t_k, t_k + T]``.

Every integrator here works on the smooth pieces of the walker's intention
(:meth:`benchmarks.reference.Intention.pieces`), as cybercarpet does; in the scenarios the
segment starts fall on samples, so a piece is a whole sample interval.
* :func:`python_control_loop` -- the plant is a continuous-time ``control.nlsys`` (inputs
  ``v, omega``; the walker's intention is evaluated inside its update function from ``t``);
  the controller is a discrete-time ``control.nlsys`` with ``dt = T`` (state: observer estimate
  and previous measurement; input: the measurement; output: the command), stepped with its
  ``output`` and ``dynamics`` methods; per sample, ``control.input_output_response`` (RK45)
  integrates the plant over ``[t_k, t_k + T]`` with the held command.  python-control 0.10 cannot
  interconnect a continuous system with a discrete one ("Systems have incompatible
  timebases"), hence the per-sample loop.
* :func:`python_control_discrete` -- the whole horizon in one ``input_output_response`` call:
  the plant discretised exactly as cybercarpet does (one RK4 step per sample, the held
  ``v, omega`` as states) as a ``dt = T`` ``nlsys``, ``control.interconnect``-ed with the
  discrete controller above.
"""

from __future__ import annotations

from collections.abc import Sequence

import control
import numpy as np
from scipy.integrate import solve_ivp

from benchmarks import reference as ref

RTOL = 1e-8
ATOL = 1e-10

_STATE_NAMES = ["x", "y", "theta", "theta_w", "ox", "oy", "phi", "v", "omega"]


def solve_ivp_loop(
    table: Sequence[Sequence[float]],
    p: ref.Params,
    s0: Sequence[float],
    n_steps: int,
    trace: list[list[float]] | None = None,
) -> list[float]:
    """The sampled closed loop with ``solve_ivp`` (RK45, ``rtol = 1e-8``, ``atol = 1e-10``,
    scipy's own first-step selection) between samples; returns the state at ``t_N``
    (``trace`` as in :func:`benchmarks.reference.closed_loop`)."""

    def interval(t, h, s, a, eta, walker):
        for ta, tb, i in walker.pieces(t, t + h):
            walker.locked = i
            sol = solve_ivp(
                lambda tt, yy: ref.plant_rhs(tt, yy, a, eta, walker),
                (ta, tb),
                s,
                method="RK45",
                rtol=RTOL,
                atol=ATOL,
            )
            s = sol.y[:, -1].tolist()
        walker.locked = None
        return s

    return ref.closed_loop(table, p, s0, n_steps, interval, trace)


# --- python-control --------------------------------------------------------------------------


def _controller_sys(p: ref.Params) -> control.NonlinearIOSystem:
    """The sampled controller (velocity level) as a discrete-time ``nlsys`` with ``dt = T``.

    State: ``(initialised, prev_x, prev_y, prev_theta, prev_v, prev_omega, vw_hat_x,
    vw_hat_y)``; input: the measurement ``(x, y, theta, v, omega)``; output ``(v_c, omega_c)``.
    """

    def update(t, xc, u, params):
        return np.array(ref.controller_step(p, tuple(xc), *u)[2])

    def output(t, xc, u, params):
        u0, u1, _ = ref.controller_step(p, tuple(xc), *u)
        return np.array([u0, u1])

    return control.nlsys(
        update,
        output,
        inputs=["x", "y", "theta", "v", "omega"],
        outputs=["v_c", "omega_c"],
        states=["init", "px", "py", "pth", "pv", "pw", "vhx", "vhy"],
        dt=p.dt,
        name="controller",
    )


def _plant_sys(walker: ref.Intention) -> control.NonlinearIOSystem:
    """The continuous plant (7 states, inputs ``v, omega``, output = state)."""

    def update(t, x, u, params):
        s = list(x) + [u[0], u[1]]
        return np.array(ref.plant_rhs(t, s, 0.0, 0.0, walker)[:7])

    return control.nlsys(
        update,
        None,
        inputs=["v", "omega"],
        states=_STATE_NAMES[:7],
        outputs=_STATE_NAMES[:7],
        name="plant",
    )


def python_control_loop(
    table: Sequence[Sequence[float]], p: ref.Params, s0: Sequence[float], n_steps: int
) -> list[float]:
    """Continuous plant ``nlsys`` + discrete controller ``nlsys``, one
    ``input_output_response`` (RK45, ``rtol = 1e-8``, ``atol = 1e-10``) per sample interval;
    returns the state at ``t_N``."""
    if p.acceleration:
        raise ValueError("the python-control baseline is written for the velocity level")
    walker = ref.Intention(table)
    plant = _plant_sys(walker)
    ctrl = _controller_sys(p)
    xp = np.asarray(s0[:7], dtype=float)
    xc = np.array(ref.INITIAL_STATE)
    v, w = float(s0[ref.V]), float(s0[ref.OMEGA])
    kw = {"rtol": RTOL, "atol": ATOL}
    for k in range(n_steps + 1):
        t = k * p.dt
        meas = np.array([xp[0], xp[1], xp[2], v, w])
        v, w = ctrl.output(t, xc, meas)
        xc = ctrl.dynamics(t, xc, meas)
        if k == n_steps:
            break
        for ta, tb, i in walker.pieces(t, t + p.dt):
            walker.locked = i
            resp = control.input_output_response(
                plant, [ta, tb], [[v, v], [w, w]], xp, solve_ivp_kwargs=kw
            )
            xp = resp.states[:, -1]
        walker.locked = None
    return list(xp) + [float(v), float(w)]


def _discrete_plant_sys(walker: ref.Intention, dt: float) -> control.NonlinearIOSystem:
    """The plant sampled as cybercarpet integrates it: one RK4 step per sample with the held
    command, which becomes the ``v, omega`` states (the velocities measured at the next
    sample)."""

    def update(t, x, u, params):
        s = list(x[:7]) + [u[0], u[1]]
        return np.array(ref.rk4_interval(t, dt, s, 0.0, 0.0, walker))

    return control.nlsys(
        update,
        None,
        inputs=["v_c", "omega_c"],
        states=_STATE_NAMES,
        outputs=_STATE_NAMES,
        dt=dt,
        name="plant",
    )


def python_control_discrete(
    table: Sequence[Sequence[float]], p: ref.Params, s0: Sequence[float], n_steps: int
) -> list[float]:
    """Discrete plant and controller interconnected (``control.interconnect``), simulated over
    the whole horizon by one ``input_output_response``; returns the state at ``t_N`` (with the
    command of ``t_N`` as ``v, omega``, as cybercarpet reports it)."""
    if p.acceleration:
        raise ValueError("the python-control baseline is written for the velocity level")
    walker = ref.Intention(table)
    plant = _discrete_plant_sys(walker, p.dt)
    ctrl = _controller_sys(p)
    loop = control.interconnect(
        [plant, ctrl],
        connections=[
            ["plant.v_c", "controller.v_c"],
            ["plant.omega_c", "controller.omega_c"],
            ["controller.x", "plant.x"],
            ["controller.y", "plant.y"],
            ["controller.theta", "plant.theta"],
            ["controller.v", "plant.v"],
            ["controller.omega", "plant.omega"],
        ],
        inplist=[],
        outlist=["plant." + n for n in _STATE_NAMES] + ["controller.v_c", "controller.omega_c"],
        dt=p.dt,
    )
    T = np.arange(n_steps + 1) * p.dt
    x0 = list(s0) + list(ref.INITIAL_STATE)
    resp = control.input_output_response(loop, T, 0.0, x0)
    y_end = resp.outputs[:, -1]
    return list(y_end[:7]) + [float(y_end[9]), float(y_end[10])]
