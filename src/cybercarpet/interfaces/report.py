"""The ``report`` subcommand: summary tables, heat maps and the Pareto front of a study's
dataset (:mod:`cybercarpet.studies.report`; docs/studies.md).

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cybercarpet.interfaces.common import (
    EXIT_OK,
    UI,
    RunError,
    UsageError,
    _check_writable_dir,
    _directory,
    _Formatter,
    _one_line,
)

__all__ = ["PRINTED_ROWS", "add_report", "cmd_report"]

#: The summary's rows printed on stdout (all of them are in summary.md).
PRINTED_ROWS = 20

_DESCRIPTION = """\
Write the report of a study: DIR is the folder 'cybercarpet sweep SPEC --out DIR' wrote
(DIR/study.json, DIR/study.toml, DIR/runs/chunk-*.parquet, one row per run).

Summary: one row per config (the controller with its parameters, the platform profile and
the sensing settings; walks, seeds and repetitions are its runs) with the run count, the
status counts and the mean and worst (largest) of every figure over the runs' finite values,
ranked by mean cost; a config with a run cut short (singular, diverged) or that raised
(error) ranks below every config without one, as in 'cybercarpet bench'.

Heat maps: for each law (on one profile and sensing setting) whose runs vary exactly two
parameters, all others constant, on a full grid: the mean cost of each cell over its runs,
one categorical cell per pair of values (a log-spaced grid is drawn evenly, its values as
the tick labels). A law varying one or three parameters, or sampling two off a grid, gets a
note in report.md instead.

Pareto front: mean p95 apparent acceleration against the worst max radius of each config,
both minimised; a config is on the front if no other is at most as large in both and
smaller in one. Candidates are the configs whose every run ended ok (comfort bought by
losing the walker is none); the others are drawn, not on the front."""


def _epilog() -> str:
    return (
        "Output (--out OUTDIR, default DIR/report; every file written atomically, after the\n"
        "whole report was computed: a bad dataset writes nothing):\n"
        "  report.md        the page: the study's name and run counts, the summary, the heat\n"
        "                   maps, the Pareto front and the runs that did not end ok\n"
        "  summary.md       the summary table\n"
        "  summary.csv      one row per config: rank, config, law, controller, profile, its\n"
        "                   param.* and sensing.* values, runs, n_STATUS, mean_KEY, worst_KEY\n"
        "  pareto.png       the Pareto plot, configs labelled with their rank\n"
        "  pareto.csv       per config: worst_max_radius, mean_p95_apparent_accel, candidate,\n"
        "                   on_front\n"
        "  failures.csv     every run not ok: run, walk, config, status, error\n"
        "  heatmap-LAW.png  one per two-parameter grid (heatmap-LAW-N.png if a law has\n"
        "                   grids on several profiles or sensing settings)\n\n"
        f"Prints the summary's first {PRINTED_ROWS} rows and the files written.\n\n"
        "Exit status: 0 done; 2 bad input (DIR missing or not a study folder, no dataset in\n"
        "it, a chunk that is not Parquet, a needed column missing, an empty dataset, an\n"
        "OUTDIR that cannot be written); 1 an output could not be written."
    )


def add_report(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``report``."""
    p = subparsers.add_parser(
        "report",
        parents=[common],
        help="summary tables, heat maps and the Pareto front of a study's dataset",
        description=_DESCRIPTION,
        epilog=_epilog(),
        formatter_class=_Formatter,
    )
    p.add_argument("dir", type=Path, metavar="DIR",
                   help="the study's folder (the --out DIR of 'cybercarpet sweep')")
    p.add_argument(
        "--out", type=_directory, default=None, metavar="OUTDIR",
        help="write the report into OUTDIR (created if needed; default: DIR/report)",
    )  # fmt: skip
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``report``."""
    from cybercarpet.studies import report as R

    try:
        with ui.status(f"reading {args.dir}"):
            ds = R.load_dataset(args.dir)
    except R.ReportError as e:
        raise UsageError(_one_line(e)) from None
    out = args.out if args.out is not None else ds.root / "report"
    _check_writable_dir("--out", out)
    try:
        with ui.status(f"writing {out}"):
            written = R.write_report(ds, out)
    except OSError as e:
        raise RunError(f"--out: cannot write to '{out}': {e.strerror or e}") from None
    rows = R.summarize(ds)
    ui.print(R.summary_markdown(rows[:PRINTED_ROWS]))
    if len(rows) > PRINTED_ROWS:
        ui.print(f"({len(rows) - PRINTED_ROWS} more configs in summary.md)")
    ui.print(f"\nwrote {len(written)} files to {out}/: " + ", ".join(p.name for p in written))
    return EXIT_OK
