"""The ``tune`` subcommand: one controller's gains tuned over a study's walks with Optuna
(:mod:`cybercarpet.studies.tune`, docs/studies.md), resumable, on this machine or a Dask
cluster.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from cybercarpet.interfaces.common import (
    EXIT_OK,
    UI,
    UsageError,
    _check_writable_dir,
    _directory,
    _Formatter,
    _one_line,
)

__all__ = ["add_tune", "cmd_tune"]

_DESCRIPTION = """\
Tune the gains of one controller of SPEC.toml for the lowest mean --objective over the
study's runs (its walks x profiles x sensing settings x tracker seeds), with Optuna's TPE
sampler seeded with the study's seed. The search space is the controller's table: a
'range = [lo, hi]' is searched (scale = "log": on a log scale), a list is a choice among its
values, a single value is held. A trial with a failed run (cut short, off the platform) is
no candidate. The law's defaults are the first trial when they lie in the space.

Everything is kept in DIR: Optuna's journal (running the same command again resumes and adds
trials up to --trials), every trial's runs (DIR/trials/*.parquet), tune.json, leaderboard.md
(the best gains against the defaults) and convergence.png."""


def add_tune(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``tune``."""
    p = subparsers.add_parser(
        "tune",
        parents=[common],
        help="tune one controller's gains over a study's walks (Optuna TPE), resumable",
        description=_DESCRIPTION,
        epilog="Exit status: 0 done; 1 no trial finished without a failed run; 2 bad input.",
        formatter_class=_Formatter,
    )
    p.add_argument("spec", metavar="SPEC.toml", help="the study file")
    p.add_argument("--out", type=_directory, required=True, metavar="DIR",
                   help="the tuning's folder")
    p.add_argument("--trials", type=int, required=True, metavar="N",
                   help="trials in all (a resumed tuning adds the missing ones)")
    p.add_argument("--objective", default="cost", metavar="METRIC",
                   help="the metric whose mean over the runs is minimised (default: cost)")
    p.add_argument("--law", default=None, metavar="NAME",
                   help="the controller table to tune when the study has several")
    p.add_argument("--dask", default=None, metavar="ADDRESS|local",
                   help="run each trial's runs on a Dask cluster (as 'sweep --dask')")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes (as for 'sweep')")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``tune``."""
    from cybercarpet.studies import runner as R
    from cybercarpet.studies.spec import StudyError, load_study
    from cybercarpet.studies.tune import tune_study

    if args.trials < 1:
        raise UsageError(f"--trials must be >= 1, got {args.trials}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    try:
        study = load_study(args.spec, tuning=True)
    except StudyError as e:
        raise UsageError(_one_line(e)) from None
    _check_writable_dir("--out", args.out)
    try:
        executor: Any = (R.LocalExecutor(args.workers) if args.dask is None
                         else R.DaskExecutor(args.dask, args.workers))  # fmt: skip
    except StudyError as e:
        raise UsageError(_one_line(e)) from None

    def progress(done: int, total: int, best: float | None) -> None:
        if not ui.quiet:
            b = f", best mean {args.objective} {best:.4g}" if best is not None else ""
            ui.warn(f"trial {done}/{total}{b}")

    try:
        res = tune_study(study, args.out, args.trials, law=args.law, objective=args.objective,
                         executor=executor, progress=progress)  # fmt: skip
    except StudyError as e:
        message = _one_line(e)
        if message.startswith("no trial"):
            ui.warn(f"cybercarpet tune: {message}")
            return 1
        raise UsageError(message) from None
    finally:
        executor.close()
    if args.json:
        ui.print(json.dumps(res.as_json()))
        return EXIT_OK
    gains = ", ".join(f"{n}={v:.4g}" for n, v in res.best.params)
    ui.print(f"best       {res.best.law}: {gains}")
    ui.print(f"objective  mean {res.objective} {res.best_value:.4g}"
             + (f" (defaults: {res.default_value:.4g})" if res.default_value is not None
                else ""))  # fmt: skip
    ui.print(f"trials     {res.trials_total} in all ({res.trials_run} now, "
             f"{res.failed_trials} failed)")  # fmt: skip
    ui.print(f"wrote      {', '.join(p.name for p in res.files)} in {args.out}/")
    ui.print((args.out / "leaderboard.md").read_text(encoding="utf-8").split("\n\n", 1)[1])
    return EXIT_OK
