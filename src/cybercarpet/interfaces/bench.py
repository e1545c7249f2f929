"""The ``bench`` subcommand: every controller on every walk of a suite, ranked by what the
walker feels (:mod:`cybercarpet.analysis.bench`; docs/bench.md).

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from cybercarpet.control import registry as _laws  # numba-free: the law names
from cybercarpet.interfaces.common import (
    EXIT_OK,
    UI,
    RunError,
    UsageError,
    _check_writable_dir,
    _directory,
    _Formatter,
    _kernel_message,
    _one_line,
)

__all__ = ["add_bench", "cmd_bench"]

# written out here so that --help imports no kernel; a test holds them equal to the library's
DEFAULT_RATE_HZ = 250.0
DEFAULT_SEEDS = 5
MAX_SEEDS = 1000

_DESCRIPTION = """\
Run every controller on every walk of a suite and rank them by what the walker feels.

Entries: every feedback law at velocity level with its paper defaults (k = 1, feedforward
(13) with the observer (14)-(15), k_w = 10, |omega_f| <= 2 rad/s; sgn with its dead zone
0.05/0.1 m) and the acceleration laws of paper 2 on the smooth law (K = diag(20, 20)); each
law with gains also tuned for the platform: a coordinate search over the factors 2^(j/2),
j = -6..4, of each gain (k; k, K1, K2 at acceleration level), minimising first the runs cut
short, then the mean cost, on the tuning walks (every realistic scenario at seed 1000,
disjoint from the suite's seeds); the defaults are in the search, so tuning never does worse
on them.

Every run starts the walker at (x, y) = (0.5, 0) m on the turntable's X_T axis, facing along
it (theta = theta_w = 0), the platform at rest: the papers' start (0, 1) with theta = 0 is on
the Y_T axis, where the decoupling law (iol) is singular. A run that meets that singularity
later is counted as 'singular', not an error.

The control rate defaults to 250 Hz: a 4 ms CANopen bus cycle (a common SYNC period of
servo drives), twice the prototype's 120 Hz tracker; it halves the work of the live loop's
500 Hz (88 s for the realistic suite with tuning on the prototype on two cores).
The compiled laws' runs go through the batch simulator, in parallel on all cores; a law
written in Python (a standalone law: perceptual, mpc) runs one walk per worker process,
one process per core (mpc is slow: --exclude mpc leaves it out).

Ranking: by mean cost over the suite's walks; an entry with a run cut short (singular or
diverged) ranks below all entries without one."""


def _epilog() -> str:
    return (
        "Output (--out DIR, every file written atomically):\n"
        "  leaderboard.md   the ranked table, the bounds check and the tuned gains\n"
        "  leaderboard.csv  one row per controller entry: mean_KEY and worst_KEY of every\n"
        "                   figure over the runs, n_ok, n_left_platform, n_singular, n_diverged\n"
        "  runs.csv         one row per controller entry and walk: status and every figure\n"
        "  bench.json       the leaderboard as --json prints it\n"
        "  pareto.png       p95 apparent acceleration against max radius, a point per run\n\n"
        "Figures per run: the felt-motion metrics (docs/metrics.md: rms_radius, ...,\n"
        "limit_active_fraction, cost), max_radius, duration_s and the delivered peaks peak_v,\n"
        "peak_omega, peak_a, peak_eta; docs/bench.md lists every column.\n\n"
        "Exit status: 0 done; 2 bad input (unknown suite, law or platform, --seeds out of\n"
        "range, an --out that cannot be written); 1 a run raised in a worker process (the\n"
        "message names the walk) or an output could not be written after the run."
    )


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _seeds(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= value <= MAX_SEEDS:
        raise argparse.ArgumentTypeError(
            f"must be in 1 .. {MAX_SEEDS} (the tuning walks use seed {MAX_SEEDS}), got {value}"
        )
    return value


def add_bench(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``bench``."""
    laws = (*_laws.FEEDBACK_LAWS, *_laws.ACCELERATION_LAWS)
    p = subparsers.add_parser(
        "bench",
        parents=[common],
        help="benchmark every controller on a suite of walks: the leaderboard",
        description=_DESCRIPTION,
        epilog=_epilog(),
        formatter_class=_Formatter,
    )
    p.add_argument(
        "--suite", default="realistic", metavar="SUITE",
        help="papers (the papers' scripted scenarios, one walk each), realistic (every "
        "realistic scenario x --seeds seeds: 35 walks of 60-120 s by default) or a GLOB over "
        "scenario names, e.g. 'sq*' or 'explore' (default: realistic)",
    )  # fmt: skip
    p.add_argument(
        "--laws", nargs="+", default=None, metavar="LAW",
        help=f"the laws to run, by name (space or comma separated): {', '.join(laws)} "
        "(default: all)",
    )  # fmt: skip
    p.add_argument(
        "--exclude", nargs="+", default=None, metavar="LAW",
        help="laws to leave out of --laws, e.g. the slow mpc (space or comma separated)",
    )  # fmt: skip
    p.add_argument(
        "--optimum", action="store_true",
        help="add the offline optimum of every walk (cybercarpet.optimal.optimum, one walk "
        "per worker process, warm-started from the best controllers' runs on it) as the row "
        "'optimum', and the column 'cost / optimum' (each run's cost over the optimum's on "
        "the same walk: mean and worst over the walks)",
    )  # fmt: skip
    p.add_argument(
        "--platform", default="ideal", metavar="NAME|FILE",
        help="platform profile: ideal, prototype or a .toml profile file (default: ideal)",
    )  # fmt: skip
    p.add_argument(
        "--seeds", type=_seeds, default=DEFAULT_SEEDS, metavar="N",
        help=f"seeds 0 .. N-1 of each realistic scenario (default: {DEFAULT_SEEDS})",
    )  # fmt: skip
    p.add_argument(
        "--rate", type=_positive_float, default=DEFAULT_RATE_HZ, metavar="HZ",
        help=f"control rate [Hz] (default: {DEFAULT_RATE_HZ:g}; see above)",
    )  # fmt: skip
    p.add_argument(
        "--duration", type=_positive_float, default=None, metavar="S",
        help="cut every walk (and tuning walk) to at most S seconds, for a quick look "
        "(default: the walks' own 60-120 s)",
    )  # fmt: skip
    p.add_argument(
        "--no-tune", dest="tune", action="store_false",
        help="run the defaults only (no tuned entries)",
    )  # fmt: skip
    p.add_argument(
        "--out", type=_directory, default=None, metavar="DIR",
        help="write the leaderboard (Markdown, CSV), the per-walk detail, bench.json and the "
        "Pareto plot into DIR (created if needed)",
    )  # fmt: skip
    p.add_argument(
        "--json", action="store_true",
        help="print the leaderboard as one JSON object instead of the Markdown table",
    )  # fmt: skip
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``bench``."""
    from cybercarpet.analysis import bench as B
    from cybercarpet.plant.profiles import PlatformError, load_platform

    try:
        laws = B.parse_laws(args.laws, args.exclude)
    except B.BenchError as e:
        raise UsageError(f"--laws: {_one_line(e)}") from None
    try:
        platform = load_platform(args.platform)
    except PlatformError as e:
        raise UsageError(f"--platform: {_one_line(e)}") from None
    try:
        suite = B.build_suite(args.suite, seeds=args.seeds, duration_s=args.duration)
    except ValueError as e:  # BenchError, or a scenario that cannot be built
        raise UsageError(f"--suite: {_one_line(e)}") from None
    tuning = None
    if args.tune:
        try:
            tuning = B.tuning_suite(args.duration)
        except ValueError as e:
            raise UsageError(f"tuning walks: {_one_line(e)}") from None
    if args.out is not None:  # before the run: fail fast on an unwritable directory
        _check_writable_dir("--out", args.out)
    total = B.planned_steps(laws, args.tune, args.optimum)
    with ui.status(_kernel_message()):
        _warm_up(B, platform, args.rate)
    try:
        with ui.steps(f"bench {args.suite} on {platform.name}", total=total) as steps:
            result = B.run_bench(suite, laws, platform, args.rate, tune_gains=args.tune,
                                 tuning=tuning, progress=steps,
                                 optimum=args.optimum)  # fmt: skip
    except B.BenchRunError as e:  # a run raised in a worker: not the user's input
        raise RunError(_one_line(e)) from None
    except ValueError as e:
        raise UsageError(_one_line(e)) from None
    written = []
    if args.out is not None:
        try:
            with ui.status(f"writing {args.out}"):
                written = B.write_outputs(result, args.out)
        except OSError as e:
            raise RunError(f"--out: cannot write to '{args.out}': {e.strerror or e}") from None
    if args.json:
        ui.print(json.dumps(result.as_json()))
    else:
        ui.print(B.markdown_report(result).rstrip("\n"))
        if written:
            ui.print(f"\nwrote {len(written)} files to {args.out}/: "
                     + ", ".join(p.name for p in written))  # fmt: skip
    return EXIT_OK


def _warm_up(B: Any, platform: Any, rate_hz: float) -> None:
    """One short batch, so that the kernels' compilation (or cache load) shows under its own
    status line, as ``simulate`` does."""
    from cybercarpet.scenarios import get_scenario

    walk = B.Walk("still", None, get_scenario("still"))
    short = type(walk.walker)("still", walk.walker.table, 2.0 / rate_hz)
    ctl = B.default_entries(["smooth"])[0].controller(rate_hz)
    B._batch([B.Walk("still", None, short)], [ctl], platform, B.START)
