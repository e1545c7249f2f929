"""The ``cybercarpet`` command line.

Subcommands (one registration function each, collected in :data:`SUBCOMMANDS`; a new
subcommand is a function ``add_NAME(subparsers, common)`` that creates its parser and sets
``func`` to a handler ``(args, ui) -> int``):

* ``simulate SCENARIO`` -- one closed-loop simulation, printed as a summary or ``--json``,
  optionally written to ``--out DIR`` (time series CSV, metrics JSON, plots);
* ``reproduce --out DIR [--format png|pdf|svg]`` -- regenerate every figure of both papers
  and a report;
* ``optimize SCENARIO`` -- the offline optimum of one walk (:mod:`.optimize`), summarised
  and written as ``simulate`` does;
* ``sweep SPEC.toml`` -- a parameter study into a resumable Parquet dataset (:mod:`.sweep`);
* ``tune SPEC.toml`` -- one controller's gains tuned with Optuna over a study's runs
  (:mod:`.tune`);
* ``report DIR`` -- the summary, heat maps and Pareto front of a study's dataset
  (:mod:`.report`);
* ``animate RUN_DIR|LOG.mcap --out FILE.gif|.mp4`` -- a run's top view and virtual world
  as an animation (:mod:`.animate`);
* ``list`` -- the scenarios and the control laws with their equation numbers;
* ``run`` and ``replay LOG`` -- the live loop and its log (:mod:`.live_cli`);
* ``view RUN`` -- the operator console's page replaying a run (:mod:`.view`).

Exit status: 0 on success; 2 for bad input (bad option values, unknown or ambiguous
scenario, malformed path file, unwritable output directory), with one line
``cybercarpet CMD: error: ...`` on stderr, and 2 with the usage and the list of commands when
no command is given; 1 when the run itself fails in a documented way (the decoupling law's
singularity) or an output cannot be written after the run; 130 on Ctrl-C.

The numerical core is imported inside the handlers, so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cybercarpet import __version__
from cybercarpet import limits as _limits  # numba-free: the bounds of a run
from cybercarpet.control import registry as _laws  # numba-free: the law names and docs
from cybercarpet.interfaces.animate import add_animate
from cybercarpet.interfaces.bench import add_bench

# The shared parts of every subcommand live in .common (so that live_cli need not import this
# module); their names stay importable from here.
from cybercarpet.interfaces.common import (  # noqa: F401 - re-exported (optimize, tests)
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,  # noqa: F401 - re-exported
    FIGURE_FORMATS,
    JSON_ERROR_KEYS,
    JSON_KEYS,
    JSON_SOLVER_KEYS,
    PATH_INTERPOLATIONS,
    PROG,
    UI,
    CLIError,
    Handler,
    RunError,
    UsageError,
    _check_size,
    _check_writable_dir,
    _directory,
    _Formatter,
    _json_safe,  # noqa: F401 - re-exported
    _kernel_message,
    _not_a_directory,  # noqa: F401 - re-exported
    _one_line,
    _Parser,
    _print_summary,
    _with_platform,
    _write_outputs,
    load_scenario,
    simulation_summary,
)
from cybercarpet.interfaces.live_cli import add_config, add_replay, add_run
from cybercarpet.interfaces.operator_cli import add_operator
from cybercarpet.interfaces.optimize import add_optimize
from cybercarpet.interfaces.report import add_report
from cybercarpet.interfaces.sweep import add_sweep
from cybercarpet.interfaces.tune import add_tune
from cybercarpet.interfaces.view import add_view
from cybercarpet.plant.profiles import (  # numba-free: the platform profiles
    IDEAL,
    PROFILES,
    PlatformError,
    PlatformProfile,
    load_platform,
)

if TYPE_CHECKING:
    from cybercarpet.control.interface import StepController
    from cybercarpet.simulation import SimulationResult, Start
    from cybercarpet.walker import Walker



def __getattr__(name: str) -> tuple[str, ...]:
    """``LAW_CHOICES`` and ``ACCEL_LAW_CHOICES``: the ``--law`` and ``--accel-law`` choices,
    read from the registry (:mod:`cybercarpet.control.registry`) when asked for."""
    if name == "LAW_CHOICES":
        return tuple(_laws.FEEDBACK_LAWS)
    if name == "ACCEL_LAW_CHOICES":
        return tuple(_laws.ACCELERATION_LAWS)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --- option types and checks ----------------------------------------------------------------


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise UsageError(f"{name} must be > 0, got {value:g}")


def _check_finite(name: str, values: Sequence[float]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise UsageError(f"{name} values must be finite numbers, got {v:g}")


# --- simulate --------------------------------------------------------------------------------

_SIMULATE_DESCRIPTION = """\
Simulate the CyberCarpet closed loop: the walker follows SCENARIO in the virtual world while
the platform (belt velocity v on a turntable with rate omega) runs the chosen control law,
sampled at --rate and held between samples (RK4 integration in between).

SCENARIO is a scenario name (see 'cybercarpet list') or a recorded path CSV file (columns
t, x, y and optionally heading; an argument that ends in .csv, contains a '/' or names an
existing file is read as one). The path is placed so that it starts at the --start pose with
heading THETA_W; see docs/walks.md for the format, --path-interp and the human-gait scenarios
(explore, jog, ...: --seed chooses the instance; the papers' scenarios ignore it).
A name that is both a scenario and a file in the current folder is an error: write
'scenario:NAME' for the scenario, './NAME' for the file.

Defaults follow the papers' simulations: k = 1, k_w = 10, |omega_f| <= 2 rad/s,
K = diag(20, 20), start (x, y, theta, theta_w) = (0, 1, 0, pi/2), platform radius 2.5 m;
control rate 1 kHz. The decoupling law (--law iol / iol-integral) is singular at that
start (theta = 0 puts the walker on the Y_T axis): it then fails with exit status 1.
"""


def _simulate_epilog() -> str:
    lim = _limits.PLAUSIBLE
    width = max(len(k) for k, _ in JSON_KEYS)
    keys = "\n".join(f"  {k:<{width}}  {doc}" for k, doc in JSON_KEYS)
    return (
        "JSON keys (--json on stdout, and DIR/metrics.json with --out; SI units):\n"
        f"{keys}\n  {'platform':<{width}}  the --platform profile's name\n"
        + "".join(f"  {k:<{width}}  {doc}\n" for k, doc in JSON_SOLVER_KEYS) + "\n"
        "A failed run (status diverged or singular) prints, with --json, an object with the\n"
        "keys scenario, law, controller, level, rate_hz, platform, status, "
        + ", ".join(k for k, _ in JSON_ERROR_KEYS)
        + ".\n\n"
        "Physical sense: a run is flagged (warnings, and a 'warning' line in the summary) when\n"
        f"its peak |v| exceeds {lim.v_m_s:g} m/s or its peak |omega| {lim.omega_rad_s:.3g} "
        "rad/s, and at\n"
        f"acceleration level its peak |a| {lim.a_m_s2:g} m/s^2 or |eta| {lim.eta_rad_s2:g} "
        "rad/s^2 (cybercarpet.limits).\n"
        f"Size: a run has at most {_limits.MAX_SAMPLES:,} samples (duration x rate) and "
        f"{_limits.MAX_STEPS:,}\nintegration steps (samples x substeps); larger runs are "
        "refused (exit 2).\n\n"
        "--out DIR writes DIR/timeseries.csv (one column per recorded channel, one row per\n"
        "sample), DIR/metrics.json and the run's plots (PNG, or --format pdf / svg).\n\n"
        "Exit status: 0 ok (also when the walker leaves the platform: see left_platform),\n"
        "1 the run diverged, decoupling-law singularity, or output failure; 2 bad input\n"
        "(also a --start outside the platform radius --boundary)."
    )


def add_simulate(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``simulate``."""
    p = subparsers.add_parser(
        "simulate",
        parents=[common],
        help="simulate one scenario under one controller",
        description=_SIMULATE_DESCRIPTION,
        epilog=_simulate_epilog(),
        formatter_class=_Formatter,
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario name or path CSV file")

    law = p.add_argument_group("control law")
    law.add_argument(
        "--law",
        choices=tuple(_laws.FEEDBACK_LAWS),
        default="smooth",
        help=f"feedback law: {_laws.choices_help('feedback')} (default: smooth; see "
        "'cybercarpet list'). A law that keeps the platform still (none) takes no dead "
        "zone and no feedforward: their options are ignored. A law written in Python that "
        "builds its own controller (standalone: it respects the --platform bounds by "
        "design) runs at its own level and takes its parameters from --param; the options "
        "of the papers' laws (--k, --level, --accel-law, --K, --deadzone, --feedforward, "
        "--kw, --wf-max) are refused with it",
    )
    law.add_argument(
        "--param",
        action="append",
        default=None,
        type=_param,
        metavar="NAME=VALUE",
        help="set the field NAME of the law's specification (repeatable; VALUE is a TOML "
        "value: a number, true/false, [a, b]; a bare word is a string), e.g. --param kd=4 "
        "for a standalone law; 'cybercarpet list' names the laws",
    )
    law.add_argument(
        "--horizon",
        type=float,
        default=None,
        metavar="S",
        help="--law mpc: prediction horizon [s] (default 1.5; the same as --param "
        "horizon_s=S)",
    )
    law.add_argument(
        "--mpc-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="--law mpc: solver updates per second (default 50; the plan is applied at the "
        "control rate in between; the same as --param mpc_rate_hz=HZ)",
    )
    law.add_argument(
        "--k",
        type=float,
        default=None,
        metavar="K",
        help="feedback gain k [1/s; 1/(m s) for smooth] (default: 1)",
    )
    law.add_argument(
        "--ki",
        type=float,
        default=None,
        metavar="KI",
        help="integral gain of iol-integral [1/s^2] (default: k^2/4; ignored by the other laws)",
    )
    dz = law.add_mutually_exclusive_group()
    dz.add_argument(
        "--deadzone",
        nargs=2,
        type=float,
        metavar=("R_OFF", "R_ON"),
        default=None,
        help="dead zone with hysteresis on the feedback terms [m]: feedback off below "
        "R_OFF, back on above R_ON (default: 0.05 0.1 for the sgn law, as in paper 1 "
        "Fig. 3; off for the other laws)",
    )
    dz.add_argument(
        "--no-deadzone",
        dest="deadzone",
        action="store_const",
        const=False,
        help="no dead zone, whatever the law",
    )
    law.add_argument(
        "--feedforward",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add the feedforward (13) fed by the velocity observer (14)-(15) (default: on)",
    )
    law.add_argument(
        "--kw", type=float, default=None, metavar="KW", help="observer gain k_w [1/s] (default: 10)"
    )
    law.add_argument(
        "--wf-max",
        type=float,
        default=None,
        metavar="W",
        help="saturation |omega_f| <= W of the feedforward [rad/s] (default: 2)",
    )
    law.add_argument(
        "--level",
        choices=("velocity", "acceleration"),
        default=None,
        help="command level: velocity (paper 1) or acceleration (paper 2; needs --law "
        f"{' or '.join(_laws.acceleration_bases())}) (default: velocity; a standalone law "
        "runs at its own level)",
    )
    law.add_argument(
        "--accel-law",
        choices=tuple(_laws.ACCELERATION_LAWS),
        default=None,
        help=f"acceleration law at --level acceleration: {_laws.choices_help('acceleration')} "
        "(default: cascaded; only with --level acceleration)",
    )
    law.add_argument(
        "--K",
        type=float,
        nargs=2,
        default=None,
        metavar=("K1", "K2"),
        help="gains K = diag(K1, K2) of the acceleration law [1/s] (default: 20 20; only with "
        "--level acceleration)",
    )

    sim = p.add_argument_group("simulation")
    sim.add_argument(
        "--rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="control (sampling) rate [Hz] (default: 1000)",
    )
    sim.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated time [s] (default: the scenario's own duration)",
    )
    sim.add_argument(
        "--substeps",
        type=int,
        default=1,
        metavar="N",
        help="RK4 integration steps per sample (default: 1)",
    )
    sim.add_argument(
        "--start",
        type=float,
        nargs=4,
        default=(0.0, 1.0, 0.0, math.pi / 2),
        metavar=("X", "Y", "THETA", "THETA_W"),
        help="initial walker position on the platform [m], angle theta [rad] and absolute "
        "heading theta_w [rad]; the platform starts at rest (default: 0 1 0 pi/2)",
    )
    sim.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="instance of a seeded human-gait scenario (explore, jog, ...; see docs/walks.md); "
        "the papers' scenarios and path files ignore it (default: 0)",
    )
    sim.add_argument(
        "--path-interp",
        choices=PATH_INTERPOLATIONS,
        default="spline",
        help="between the samples of a path file: a C2 cubic spline, or straight lines at "
        "constant velocity (before this option existed, the only way) (default: spline)",
    )
    sim.add_argument(
        "--boundary",
        type=float,
        default=2.5,
        metavar="M",
        help="platform radius [m], for left_platform (default: 2.5)",
    )
    sim.add_argument(
        "--platform",
        default="ideal",
        metavar="NAME|FILE.toml",
        help="the platform's drives and tracker: a profile name (see 'cybercarpet list') or a "
        "profile file (docs/platforms.md); default: ideal, the papers' assumptions",
    )

    out = p.add_argument_group("output")
    out.add_argument(
        "--out",
        type=_directory,
        default=None,
        metavar="DIR",
        help="write DIR/timeseries.csv, DIR/metrics.json and the plots (DIR is created if needed)",
    )
    out.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (keys below) instead of the summary",
    )
    out.add_argument(
        "--format",
        choices=FIGURE_FORMATS,
        default="png",
        help="file format of the plots written with --out (default: png)",
    )
    p.set_defaults(func=cmd_simulate)


def _param(text: str) -> tuple[str, Any]:
    """The type of ``--param NAME=VALUE``: ``(NAME, VALUE)``, VALUE read as a TOML value (a
    number, a boolean, an array), else kept as the string given."""
    import tomllib

    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name, tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return name, value.strip()


def _validate_law(args: argparse.Namespace) -> None:
    """The law's options: a standalone law (its own controller, level and parameters) refuses
    the papers' options, each by name; ``--param`` names must be fields of the law."""
    spec = _laws.feedback_law(args.law)
    params = dict(args.param or ())
    if params:
        fields = _laws.law_fields(args.law)
        for name in params:
            if name not in fields:
                raise UsageError(
                    f"--param {name}: the law {args.law} has no parameter {name!r}; its "
                    f"parameters are {', '.join(fields) or 'none'}"
                )
    for option, value, name in (("--horizon", getattr(args, "horizon", None), "horizon_s"),
                                ("--mpc-rate", getattr(args, "mpc_rate", None), "mpc_rate_hz")):
        if value is None:
            continue
        if name not in _laws.law_fields(args.law):
            raise UsageError(f"{option} is an option of --law mpc; the law {args.law} has no "
                             f"{name}: leave it out")  # fmt: skip
        if name in params:
            raise UsageError(f"{option} and --param {name} say the same thing: give one")
        params[name] = value
    args.params = params
    if spec.standalone():
        given = [o for o, v in (("--k", args.k), ("--ki", args.ki), ("--kw", args.kw),
                                ("--wf-max", args.wf_max), ("--accel-law", args.accel_law),
                                ("--K", args.K)) if v is not None]  # fmt: skip
        if args.deadzone:
            given.append("--deadzone")
        if args.feedforward:
            given.append("--feedforward")
        if args.level is not None and args.level != spec.level:
            given.append(f"--level {args.level}")
        if given:
            raise UsageError(
                f"--law {args.law} builds its own controller at {spec.level} level, with its "
                f"parameters given by --param ({', '.join(_laws.law_fields(args.law))}); it "
                f"takes no {', '.join(given)}: leave {'them' if len(given) > 1 else 'it'} out"
            )
        args.level = spec.level
    elif args.level is None:
        args.level = "velocity"


def _validate_simulate(args: argparse.Namespace) -> None:
    """Edge checks of every ``simulate`` option; raises :class:`UsageError`."""
    _validate_law(args)
    for option, value in (("--k", args.k), ("--ki", args.ki), ("--kw", args.kw),
                          ("--wf-max", args.wf_max)):  # fmt: skip
        if value is not None:
            _check_positive(option, value)
    if args.level != "acceleration":  # no option silently ignored
        given = [o for o, v in (("--accel-law", args.accel_law), ("--K", args.K)) if v is not None]
        if given:
            raise UsageError(
                f"{' and '.join(given)} only {'act' if len(given) > 1 else 'acts'} at --level "
                "acceleration (paper 2); add "
                f"--level acceleration or leave {'them' if len(given) > 1 else 'it'} out"
            )
    if args.K is not None:
        k1, k2 = args.K
        _check_positive("--K K1", k1)
        _check_positive("--K K2", k2)
    if args.deadzone:
        r_off, r_on = args.deadzone
        _check_positive("--deadzone R_OFF", r_off)
        _check_positive("--deadzone R_ON", r_on)
        if r_on < r_off:
            raise UsageError(f"--deadzone R_ON must be >= R_OFF, got R_OFF={r_off:g} R_ON={r_on:g}")
    _check_positive("--rate", args.rate)
    if args.duration is not None:
        _check_positive("--duration", args.duration)
        _check_size("--duration", args.duration, args.rate, args.substeps)
        if round(args.duration * args.rate) < 1:
            raise UsageError(
                f"--duration {args.duration:g} s is shorter than one sample at "
                f"--rate {args.rate:g} Hz"
            )
    if args.substeps < 1:
        raise UsageError(f"--substeps must be >= 1, got {args.substeps}")
    _check_finite("--start", args.start)
    _check_positive("--boundary", args.boundary)
    try:
        args.platform = load_platform(args.platform)
    except PlatformError as e:
        raise UsageError(f"--platform: {_one_line(e)}") from None
    r0 = math.hypot(args.start[0], args.start[1])
    if r0 > args.boundary:
        raise UsageError(
            f"--start: the walker at R = {r0:g} m is outside the platform (radius --boundary "
            f"{args.boundary:g} m)"
        )
    bases = _laws.acceleration_bases()
    standalone = _laws.feedback_law(args.law).standalone()
    if args.level == "acceleration" and args.law not in bases and not standalone:
        raise UsageError(
            f"--level acceleration needs --law {' or '.join(bases)} (paper 2 builds its "
            f"acceleration laws on the smooth law (10)-(11)), got --law {args.law}"
        )


def build_controller(args: argparse.Namespace) -> StepController:
    """The controller that the ``simulate`` options describe (the compiled
    :class:`~cybercarpet.control.Controller` of a paper law, or a standalone law's own).

    Raises :class:`UsageError` for a combination the core rejects.
    """
    from cybercarpet.control.controllers import controller_from_names

    dz = args.deadzone
    spec = _laws.feedback_law(args.law)
    if dz is None:  # the law's default: on for the sgn law, as in paper 1, Fig. 3
        dz = spec.default_deadzone_m or False
    # the platform profile goes to a standalone law's build() (its bounds by design); the
    # compiled laws do not use it (the simulated drives bound what they command)
    platform = args.platform if spec.standalone() else None
    try:
        return controller_from_names(
            args.law, rate_hz=args.rate, k=args.k, k_i=args.ki,
            deadzone=tuple(dz) if dz else None, feedforward=args.feedforward is not False,
            k_w=args.kw, wf_max_rad_s=args.wf_max, level=args.level or "velocity",
            accel_law=args.accel_law or "cascaded",
            K=tuple(args.K) if args.K is not None else None, platform=platform,
            params=getattr(args, "params", None) or dict(args.param or ()),
        )  # fmt: skip
    except ValueError as e:
        raise UsageError(_one_line(e)) from None


class SimulationFailed(RunError):
    """The run stopped early (``status`` diverged or singular): exit status 1."""

    def __init__(self, message: str, status: str, failed_at_s: float) -> None:
        super().__init__(message)
        self.status = status
        self.failed_at_s = failed_at_s


def run_simulation(
    walker: Walker,
    controller: StepController,
    duration_s: float | None,
    start: Start,
    substeps: int,
    boundary_m: float,
    ui: UI,
    *,
    platform: PlatformProfile = IDEAL,
) -> SimulationResult:
    """:func:`cybercarpet.simulation.simulate` with progress on stderr.

    A one-sample run first compiles (or loads from the on-disk cache) the numerical
    kernels, under its own status line, so the user knows why the first run is slow.
    Raises :class:`SimulationFailed` (a :class:`RunError`) when the run diverges or meets
    the decoupling law's singularity, :class:`UsageError` for a ValueError of the core.
    """
    from cybercarpet.control import SingularityError
    from cybercarpet.simulation import DivergenceError, simulate

    try:
        try:
            with ui.status(_kernel_message()):
                simulate(walker, controller, controller.dt_s, start, substeps, boundary_m,
                         platform=platform)  # fmt: skip
            with ui.status(f"simulating {walker.name}"):
                return simulate(walker, controller, duration_s, start, substeps, boundary_m,
                                platform=platform)  # fmt: skip
        except (SingularityError, DivergenceError) as e:
            part = getattr(e, "result", None)
            status = part.status if part is not None else "singular"
            at = len(part["t"]) * controller.dt_s if part is not None else math.nan
            raise SimulationFailed(_one_line(e), status, at) from None
    except ValueError as e:
        raise UsageError(_one_line(e)) from None





def cmd_simulate(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``simulate``."""
    from cybercarpet.simulation import Start

    _validate_simulate(args)
    x, y, theta, theta_w = args.start
    start = Start(x_m=x, y_m=y, theta_rad=theta, theta_w_rad=theta_w)
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    walker = load_scenario(args.scenario, theta_w, args.seed, args.path_interp)
    if args.duration is None:
        _check_size(f"SCENARIO '{args.scenario}' lasts", walker.duration_s, args.rate,
                    args.substeps)  # fmt: skip
    controller = build_controller(args)
    if args.out is not None:  # before the run: fail fast on an unwritable directory
        _check_writable_dir("--out", args.out)
    try:
        result = run_simulation(
            walker, controller, args.duration, start, args.substeps, args.boundary, ui,
            platform=args.platform,
        )
    except SimulationFailed as e:
        if args.json:
            failed = {"scenario": walker.name, "law": args.law,
                      "controller": controller.describe(), "level": controller.level,
                      "rate_hz": float(controller.rate_hz), "platform": args.platform.name,
                      "status": e.status,
                      "error": e.args[0], "failed_at_s": e.failed_at_s}  # fmt: skip
            ui.print(json.dumps({k: _json_safe(v) for k, v in failed.items()}))
        raise
    summary = _with_platform(simulation_summary(result, walker.name, args.law), result.platform)
    solver = getattr(controller, "stats", None)
    if solver is not None and callable(getattr(solver, "summary", None)):
        summary["solver"] = {k: _json_safe(v) for k, v in solver.summary().items()}
    written = (
        _write_outputs(result, summary, args.out, ui, args.format) if args.out is not None else []
    )
    if args.json:
        ui.print(json.dumps(summary))
    else:
        _print_summary(ui, summary, walker.description, args.boundary)
        if written:
            ui.print(
                f"wrote      {len(written)} files to {args.out}/: "
                + ", ".join(p.name for p in written)
            )
    return EXIT_OK


# --- reproduce -------------------------------------------------------------------------------


def add_reproduce(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``reproduce``."""
    p = subparsers.add_parser(
        "reproduce",
        parents=[common],
        help="regenerate every figure of both papers and a report",
        description="Re-run the simulations of both papers (paper 1, Figs. 3-9; paper 2, "
        "Figs. 4-8), write every\nfigure and a report (report.md: how it was made, each "
        "claim of the papers, the value\nmeasured here and whether it holds) into DIR, and "
        "print where they are. Progress (the\nkernels' compilation on a first run, then one "
        "step per figure) goes to stderr.",
        formatter_class=_Formatter,
    )
    p.add_argument(
        "--out",
        type=_directory,
        required=True,
        metavar="DIR",
        help="output directory (created if needed)",
    )
    p.add_argument(
        "--format",
        choices=FIGURE_FORMATS,
        default="png",
        help="file format of the figures (default: png)",
    )
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``reproduce``."""
    out_dir = _check_writable_dir("--out", args.out)
    try:
        module = importlib.import_module("cybercarpet.analysis.reproduce")
    except ImportError as e:
        raise RunError(f"reproduce is not available: {e}") from None
    reproduce = module.reproduce
    # one progress step per figure, then one for the claims of the report
    figures_list = getattr(module, "FIGURES", None)
    total = len(figures_list) + 1 if isinstance(figures_list, list | tuple) else None
    warm_up = getattr(module, "warm_up", None)
    try:
        if warm_up is not None:  # a first run compiles the kernels: say so, as simulate does
            with ui.status(_kernel_message()):
                warm_up()
        with ui.steps("reproducing the papers", total=total) as steps:
            report = Path(reproduce(out_dir, progress=steps, fmt=args.format))
    except OSError as e:
        raise RunError(f"cannot write to '{out_dir}': {e.strerror or e}") from None
    figures = sorted(p for p in out_dir.rglob(f"*.{args.format}") if p.is_file())
    ui.print(f"report:  {report}")
    ui.print(f"figures: {len(figures)} in {out_dir}")
    for f in figures:
        ui.print(f"  {f}")
    return EXIT_OK


# --- list ------------------------------------------------------------------------------------


def add_list(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``list``."""
    p = subparsers.add_parser(
        "list",
        parents=[common],
        help="list the scenarios, the control laws and the platform profiles",
        description="List the scenarios (name, description, duration), the control "
        "laws (the name used\nby --law / --accel-law / --deadzone / --feedforward, with "
        "its equation numbers in the papers)\nand the platform profiles (--platform).",
        formatter_class=_Formatter,
    )
    p.set_defaults(func=cmd_list)


def cmd_list(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``list``."""
    from cybercarpet.scenarios import ALL_SCENARIOS, REALISTIC, get_scenario

    docs = _laws.catalogue()
    width = max(len(n) for n in [*ALL_SCENARIOS, *(n for n, _ in docs)])
    ui.print("scenarios (cybercarpet simulate NAME; or a path CSV file; the human-gait ones "
             "take --seed N, see docs/walks.md):")  # fmt: skip
    for name in ALL_SCENARIOS:
        w = get_scenario(name)
        seeded = " [--seed]" if name in REALISTIC else ""
        ui.print(f"  {name:<{width}}  {w.description} [{w.duration_s:g} s]{seeded}")
    ui.print("controllers (--law, --deadzone, --feedforward, --accel-law):")
    for name, doc in docs:
        ui.print(f"  {name:<{width}}  {doc}")
    ui.print("platforms (--platform NAME, or a profile FILE.toml):")
    for name, profile in PROFILES.items():
        ui.print(f"  {name:<{width}}  {profile.description}")
    return EXIT_OK


def add_convert_path(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``convert-path``."""
    p = subparsers.add_parser(
        "convert-path",
        parents=[common],
        help="convert a frame, id, x, y trajectory table into a path CSV for simulate",
        description="Write one track of a trajectory table (columns frame, id, x, y [m]: "
        "named in a header\nrow, or the first four columns in that order, as in the ETH/UCY "
        "and TrajNet sets;\nseparated by commas, tabs or spaces) as a path CSV with columns "
        "t, x, y, t = frame / FPS\n(heading from the direction of travel: see "
        "docs/walks.md).",
        formatter_class=_Formatter,
    )
    p.add_argument("input", metavar="IN", help="trajectory table")
    p.add_argument("--fps", type=float, required=True, help="frame rate of IN [Hz]")
    p.add_argument("--id", type=int, default=None, dest="track_id",
                   help="track to take (default: the only one in IN)")  # fmt: skip
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="path CSV to write")
    p.set_defaults(func=cmd_convert_path)


def cmd_convert_path(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``convert-path``."""
    from cybercarpet.scenarios import ScenarioError, convert_trajectory

    try:
        n = convert_trajectory(args.input, args.out, args.fps, args.track_id)
    except ScenarioError as e:
        raise UsageError(_one_line(e)) from None
    ui.print(f"wrote {n} samples to {args.out}")
    return EXIT_OK


# --- the parser and main ---------------------------------------------------------------------

#: Subcommand registration functions, in ``--help`` order, each one ``add_NAME(subparsers,
#: common)`` function (``run``, ``replay``, ``config``: :mod:`.live_cli`).
SUBCOMMANDS: list[Callable[[Any, argparse.ArgumentParser], None]] = [
    add_simulate,
    add_reproduce,
    add_list,
    add_convert_path,
    add_bench,
    add_optimize,
    add_sweep,
    add_tune,
    add_report,
    add_animate,
    add_run,
    add_replay,
    add_view,
    add_config,
    add_operator,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``cybercarpet`` parser with every registered subcommand."""
    common = _Parser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress output on stderr")
    parser = _Parser(
        prog=PROG,
        description="Simulate, reproduce and run the motion control of the CyberCarpet "
        "omnidirectional platform\n(De Luca, Mattone, Robuffo Giordano: paper 1, velocity "
        "control; paper 2, acceleration\nlevel): simulations, the papers' figures, parameter "
        "studies, and the live loop of\ntheir Fig. 1 with its operator console.",
        epilog="Run 'cybercarpet COMMAND --help' for the options of each command.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(
        title="commands", dest="command", metavar="COMMAND", parser_class=_Parser
    )
    sub.required = True
    for register in SUBCOMMANDS:
        register(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    prog = PROG
    if not (sys.argv[1:] if argv is None else list(argv)):
        # no command: the usage and the list of commands, on stderr, exit 2 (a usage error)
        print(f"{PROG}: error: no command given\n", file=sys.stderr)
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        try:
            args, extra = parser.parse_known_args(argv)
        except SystemExit as e:  # --help, --version
            return e.code if isinstance(e.code, int) else EXIT_OK
        prog = f"{PROG} {args.command}"
        if extra:  # reported by the subcommand, not by the top-level parser
            raise UsageError(f"unrecognized arguments: {' '.join(extra)}")
        ui = UI(quiet=args.quiet)
        handler: Handler = args.func
        return handler(args, ui)
    except CLIError as e:
        where = e.args[1] if len(e.args) > 1 else prog
        print(f"{where}: error: {e.args[0]}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `cybercarpet list | head -1`: the reader left
        try:
            sys.stdout = open(os.devnull, "w")  # silence the flush at exit
        except OSError:
            pass
        return EXIT_FAILURE
