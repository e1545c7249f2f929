"""The ``optimize`` subcommand: the offline optimum of one walk (full knowledge of the walk,
the platform's bounds, the benchmark's cost; :mod:`cybercarpet.optimal.optimum`,
docs/optimal.md), replayed through the simulator and summarised as ``simulate`` summarises a
run.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from typing import Any

from cybercarpet.interfaces.common import (
    EXIT_OK,
    JSON_KEYS,
    UI,
    UsageError,
    _check_writable_dir,
    _directory,
    _Formatter,
    _kernel_message,
    _one_line,
    _print_summary,
    _write_outputs,
    simulation_summary,
)

__all__ = ["OPTIMIZE_KEYS", "add_optimize", "cmd_optimize"]

#: The keys ``optimize --json`` prints besides those of ``simulate`` (:data:`JSON_KEYS` and
#: ``platform``).
OPTIMIZE_KEYS: tuple[tuple[str, str], ...] = (
    ("solver_status", "IPOPT's return status of the solve kept (Solve_Succeeded, ...; 'warm "
                      "start kept' when no solve beat its start)"),
    ("solve_time_s", "wall-clock time of all IPOPT solves [s]"),
    ("iterations", "IPOPT iterations of all solves"),
    ("objective", "the cost on the optimiser's model at the plan kept (IPOPT's objective "
                  "without the soft radius bound's penalty)"),
    ("penalty", "the soft radius bound's penalty in IPOPT's objective"),
    ("warm_start", "the start that won: a controller's run, or 'cold'"),
)  # fmt: skip

_DESCRIPTION = """\
The offline optimum of SCENARIO: full-horizon optimal control of the platform with the whole
walk known in advance, the platform's bounds on |v|, |omega|, |a|, |eta| (hard) and the safe
radius 2.2 m (soft), minimising the benchmark's cost (mean of R^2 + |a_app|^2 + 0.25 omega^2),
solved with IPOPT (CasADi, direct multiple shooting on the control grid). No causal
controller can reach a lower cost on the platform's bounds: docs/optimal.md says why.

IPOPT finds local minima: it is started from controllers' runs of the walk (the tuned
backstepping and cascaded laws of paper 2, and the perceptual and mpc laws where they
exist); the --fine-starts (2) of least objective are solved, the best kept (--cold adds a
start with the platform at rest). The
plan is replayed through the simulator on the platform's bounds without drive lag, dead time
or tracker error, and summarised like 'simulate'.

SCENARIO is as for 'simulate' (a scenario name or a path CSV file; --seed for the human-gait
scenarios). Defaults follow the benchmark: platform prototype, 250 Hz, start (x, y, theta,
theta_w) = (0.5, 0, 0, 0)."""


def _epilog() -> str:
    keys = (*JSON_KEYS, ("platform", "the --platform profile's name"), *OPTIMIZE_KEYS)
    width = max(len(k) for k, _ in keys)
    lines = "\n".join(f"  {k:<{width}}  {doc}" for k, doc in keys)
    return (
        "JSON keys (--json on stdout, and DIR/metrics.json with --out; SI units):\n"
        f"{lines}\n\n"
        "--out DIR writes what 'simulate --out' writes: DIR/timeseries.csv, DIR/metrics.json "
        "and\nthe plots of the replay.\n\n"
        "Exit status: 0 ok (also when IPOPT did not converge: see solver_status); 2 bad input."
    )


def add_optimize(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``optimize``."""
    from cybercarpet.interfaces.common import FIGURE_FORMATS, PATH_INTERPOLATIONS

    p = subparsers.add_parser(
        "optimize",
        parents=[common],
        help="the offline optimum of one walk: the lowest cost any controller can reach",
        description=_DESCRIPTION,
        epilog=_epilog(),
        formatter_class=_Formatter,
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario name or path CSV file")
    sim = p.add_argument_group("walk and platform")
    sim.add_argument("--platform", default="prototype", metavar="NAME|FILE.toml",
                     help="the platform whose bounds hold (default: prototype)")  # fmt: skip
    sim.add_argument("--rate", type=float, default=250.0, metavar="HZ",
                     help="control rate = the optimum's sample grid [Hz] (default: 250)")
    sim.add_argument("--duration", type=float, default=None, metavar="S",
                     help="optimised time [s] (default: the scenario's own duration)")
    sim.add_argument("--start", type=float, nargs=4, default=(0.5, 0.0, 0.0, 0.0),
                     metavar=("X", "Y", "THETA", "THETA_W"),
                     help="initial walker position [m], theta [rad], theta_w [rad]; the "
                     "platform at rest (default: 0.5 0 0 0, the benchmark's)")  # fmt: skip
    sim.add_argument("--seed", type=int, default=0, metavar="N",
                     help="instance of a seeded human-gait scenario (default: 0)")
    sim.add_argument("--path-interp", choices=PATH_INTERPOLATIONS, default="spline",
                     help="between the samples of a path file (default: spline)")
    sim.add_argument("--boundary", type=float, default=2.5, metavar="M",
                     help="platform radius [m], for left_platform (default: 2.5)")
    sol = p.add_argument_group("solver")
    sol.add_argument("--cold", action="store_true",
                     help="also start IPOPT from the platform at rest")
    sol.add_argument("--no-warm-start", dest="warm", action="store_false",
                     help="start only from the platform at rest (no controller runs)")
    sol.add_argument("--tol", type=float, default=None, metavar="TOL",
                     help="IPOPT's tolerance (default: the library's)")
    sol.add_argument("--max-iter", type=int, default=None, metavar="N",
                     help="IPOPT's iteration limit per start (default: the library's)")
    sol.add_argument("--fine-starts", type=int, default=2, metavar="N",
                     help="solve the N starts of least objective (their own, on the --rate "
                     "grid), keep the best (default: 2)")
    sol.add_argument("--coarse-rate", type=float, default=0.0, metavar="HZ",
                     help="multigrid start: solve every start on this coarser grid first (e.g. "
                     "50), then the best solution on the --rate grid, besides the "
                     "--fine-starts; 0: off (default)")  # fmt: skip
    out = p.add_argument_group("output")
    out.add_argument("--out", type=_directory, default=None, metavar="DIR",
                     help="write DIR/timeseries.csv, DIR/metrics.json and the plots")
    out.add_argument("--json", action="store_true",
                     help="print one JSON object (keys below) instead of the summary")
    out.add_argument("--format", choices=FIGURE_FORMATS, default="png",
                     help="file format of the plots written with --out (default: png)")
    p.set_defaults(func=cmd_optimize)


def _positive(option: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise UsageError(f"{option} must be a finite number > 0, got {value:g}")


def cmd_optimize(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``optimize``."""
    from cybercarpet.interfaces.common import _check_size, _with_platform, load_scenario
    from cybercarpet.plant.profiles import PlatformError, load_platform

    _positive("--rate", args.rate)
    _positive("--duration", args.duration)
    _positive("--tol", args.tol)
    _positive("--boundary", args.boundary)
    if not (math.isfinite(args.coarse_rate) and args.coarse_rate >= 0.0):
        raise UsageError(f"--coarse-rate must be a finite number >= 0, got {args.coarse_rate:g}")
    if args.fine_starts < 0:
        raise UsageError(f"--fine-starts must be >= 0, got {args.fine_starts}")
    if args.max_iter is not None and args.max_iter < 1:
        raise UsageError(f"--max-iter must be >= 1, got {args.max_iter}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    for v in args.start:
        if not math.isfinite(v):
            raise UsageError(f"--start values must be finite numbers, got {v:g}")
    x, y, theta, theta_w = args.start
    if math.hypot(x, y) > args.boundary:
        raise UsageError(f"--start: the walker at R = {math.hypot(x, y):g} m is outside the "
                         f"platform (--boundary {args.boundary:g} m)")  # fmt: skip
    try:
        platform = load_platform(args.platform)
    except PlatformError as e:
        raise UsageError(f"--platform: {_one_line(e)}") from None
    walker = load_scenario(args.scenario, theta_w, args.seed, args.path_interp)
    duration = walker.duration_s if args.duration is None else args.duration
    _check_size("the optimised walk lasts", duration, args.rate, 1)
    if args.out is not None:
        _check_writable_dir("--out", args.out)

    from cybercarpet.optimal import optimum as O
    from cybercarpet.simulation import Start

    start = Start(x_m=x, y_m=y, theta_rad=theta, theta_w_rad=theta_w)
    kw: dict[str, Any] = {}
    if args.tol is not None:
        kw["tol"] = args.tol
    if args.max_iter is not None:
        kw["max_iter"] = args.max_iter
    runs: list[tuple[str, Any]] = []
    if args.warm:
        with ui.status(_kernel_message() + ", then the controllers' runs to start from"):
            runs = O.warm_start_runs(walker, platform, rate_hz=args.rate, start=start,
                                     duration_s=duration)  # fmt: skip
    with ui.steps(f"optimum of {walker.name}") as steps:
        try:
            res = O.solve_walk(walker, platform, rate_hz=args.rate, start=start,
                               duration_s=duration, warm_starts=runs,
                               cold=args.cold or not runs, progress=steps,
                               coarse_hz=args.coarse_rate or None,
                               fine_starts=args.fine_starts, **kw)  # fmt: skip
        except ValueError as e:
            raise UsageError(_one_line(e)) from None
    result = res.result
    result = dataclasses.replace(result, boundary_m=float(args.boundary))
    summary = _with_platform(simulation_summary(result, walker.name, "optimum"), platform.name)
    summary.update({"solver_status": res.solver_status, "solve_time_s": res.solve_time_s,
                    "iterations": res.iterations, "objective": res.objective,
                    "penalty": res.penalty,
                    "warm_start": res.warm_start})  # fmt: skip
    written = _write_outputs(result, summary, args.out, ui, args.format) if args.out else []
    if args.json:
        ui.print(json.dumps(summary))
    else:
        _print_summary(ui, summary, walker.description, args.boundary)
        ui.print(f"solver     {res.solver_status}, {res.iterations} iterations in "
                 f"{res.solve_time_s:.1f} s, objective {res.objective:.6g}, from "
                 f"{res.warm_start}")  # fmt: skip
        if written:
            ui.print(f"wrote      {len(written)} files to {args.out}/: "
                     + ", ".join(p.name for p in written))
    return EXIT_OK
