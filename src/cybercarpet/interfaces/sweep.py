"""The ``sweep`` subcommand: a parameter study from a study file (:mod:`cybercarpet.studies`,
docs/studies.md), on this machine or on a Dask cluster, into a resumable Parquet dataset.

Registered in :data:`cybercarpet.interfaces.cli.SUBCOMMANDS`.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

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

__all__ = ["add_sweep", "cmd_sweep"]

_DESCRIPTION = """\
Run the parameter study of SPEC.toml (docs/studies.md; an example: examples/study.toml):
every walk x controller configuration x platform profile x sensing setting x tracker seed,
in chunks of runs, into DIR/runs/chunk-*.parquet, one row per run with every parameter,
every metric and the run's status.

Running the same command again resumes: the chunks already written are skipped (each is
written in one step, so a killed sweep loses only the chunks in flight). A folder that holds
another study is refused. The rows are the same whatever runs them: each run's tracker seed
derives from the study's seed, the walk and the repetition."""

_EPILOG = """\
Executors:
  (default)         this machine: a process per core (--workers), each running whole
                    chunks on one thread; one chunk runs in this process
  --dask local      a Dask LocalCluster of --workers processes on the loopback address
  --dask ADDRESS    a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (docs/studies.md:
                    starting a scheduler and workers on several machines)

Exit status: 0 done; 1 some runs failed (status 'error' in the dataset) or the cluster
failed; 2 bad input (the message names the file, line and key); 130 interrupted (resume by
running the same command again)."""


def add_sweep(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Register ``sweep``."""
    p = subparsers.add_parser(
        "sweep",
        parents=[common],
        help="a parameter study from a study file, resumable, locally or on a Dask cluster",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=_Formatter,
    )
    p.add_argument("spec", metavar="SPEC.toml", help="the study file")
    p.add_argument("--out", type=_directory, default=None, metavar="DIR",
                   help="the study's folder (required unless --dry-run)")
    p.add_argument("--dry-run", action="store_true",
                   help="print how many runs the study expands to and an estimate of the "
                   "time (from a short calibration run of each law here), run nothing")
    p.add_argument("--dask", default=None, metavar="ADDRESS|local",
                   help="run on a Dask distributed cluster: 'local' starts a LocalCluster "
                   "on this machine, an address connects to a running scheduler")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes here, or --dask local's workers (default: one per core)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with what was done instead of the summary")
    p.set_defaults(func=cmd_sweep)


def _fmt_s(seconds: float) -> str:
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _load(spec: str) -> Any:
    from cybercarpet.studies.spec import StudyError, load_study

    try:
        return load_study(spec)
    except StudyError as e:
        raise UsageError(_one_line(e)) from None


def _dry_run(study: Any, args: argparse.Namespace, ui: UI) -> int:
    from cybercarpet.studies import runner as R

    chunks = R.chunks_of(study)
    n_cfg = len(study.controllers)
    sim = R.simulated_seconds(study)
    with ui.status(_kernel_message() + ", then a calibration run of each law"):
        rates = R.calibrate(study)
    cores = os.cpu_count() or 1
    est = R.estimate_s(study, rates, cores)
    info = {
        "study": study.name, "spec_hash": study.spec_hash, "runs": study.n_runs,
        "chunks": len(chunks), "walks": len(study.walks), "controllers": n_cfg,
        "profiles": len(study.profiles), "sensing_settings": len(study.sensing),
        "seeds": study.seeds, "simulated_s": sum(sim.values()),
        "rates": {law: {"chunk_s": r.chunk_s, "wall_s_per_simulated_s": r.per_sim_s}
                  for law, r in rates.items()}, "cores": cores, "estimate_s": est,
    }  # fmt: skip
    if args.json:
        ui.print(json.dumps(info))
        return EXIT_OK
    ui.print(f"study      {study.name} ({study.spec_hash})")
    ui.print(f"runs       {study.n_runs:,} = {len(study.walks)} walks x {n_cfg} controller "
             f"configurations x {len(study.profiles)} profiles x {len(study.sensing)} sensing "
             f"settings x {study.seeds} seeds, in {len(chunks):,} chunks")  # fmt: skip
    ui.print(f"simulated  {_fmt_s(sum(sim.values()))} at {study.rate_hz:g} Hz")
    for law, r in rates.items():
        ui.print(f"  {law:<14} {_fmt_s(sim[law]):>9} simulated; measured now: "
                 f"{r.per_sim_s * 1e3:.3g} ms per simulated second + {r.chunk_s:.2g} s per "
                 f"chunk")  # fmt: skip
    ui.print(f"estimate   {_fmt_s(est)} on this machine's {cores} cores, from those rates; a "
             f"cluster of N such machines: about 1/N of it, plus start-up")
    return EXIT_OK


class _Progress:
    """Runs done of the total, with the rate and the time left: a tqdm bar on a terminal,
    else a line at most every 10 s."""

    def __init__(self, ui: UI, desc: str) -> None:
        self.ui = ui
        self.desc = desc
        self.bar: Any = None
        self.t0 = time.perf_counter()
        self.first: int | None = None
        self.last_line = 0.0

    def __call__(self, done: int, total: int) -> None:
        if self.ui.quiet:
            return
        if self.first is None:
            self.first = done
            tty = getattr(self.ui.err, "isatty", lambda: False)()
            if tty:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=done, desc=self.desc, unit="run",
                                file=self.ui.err, dynamic_ncols=True)  # fmt: skip
            elif done:
                self.ui.warn(f"{self.desc}: resuming, {done:,} of {total:,} runs done before")
            return
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
            return
        now = time.perf_counter()
        if now - self.last_line >= 10.0 or done == total:
            self.last_line = now
            rate = (done - self.first) / max(now - self.t0, 1e-9)
            left = (total - done) / rate if rate > 0 else float("inf")
            self.ui.warn(f"{self.desc}: {done:,}/{total:,} runs, {rate:.3g} runs/s, about "
                         f"{_fmt_s(left)} left")  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def cmd_sweep(args: argparse.Namespace, ui: UI) -> int:
    """Handler of ``sweep``."""
    from cybercarpet.studies import runner as R
    from cybercarpet.studies.spec import StudyError

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    study = _load(args.spec)
    if args.dry_run:
        return _dry_run(study, args, ui)
    if args.out is None:
        raise UsageError("--out DIR is required (or --dry-run)")
    try:  # before anything is created or connected
        R.check_folder(study, args.out)
    except StudyError as e:
        raise UsageError(_one_line(e)) from None
    executor: Any
    if args.dask is None:
        executor = R.LocalExecutor(args.workers)
    else:
        with ui.status(f"connecting to Dask ({args.dask})"):
            try:
                executor = R.DaskExecutor(args.dask, args.workers)
            except StudyError as e:
                raise UsageError(_one_line(e)) from None
        if not ui.quiet:
            ui.warn(f"dask: scheduler at {executor.address}")
    try:
        _check_writable_dir("--out", args.out)
    except UsageError:
        executor.close()
        raise
    progress = _Progress(ui, study.name)
    try:
        res = R.run_study(study, args.out, executor, progress)
    except StudyError as e:
        raise UsageError(_one_line(e)) from None
    except Exception as e:
        if args.dask is None:
            raise
        raise RunError(f"the cluster failed: {type(e).__name__}: {_one_line(e)}; what is "
                       f"written is kept: run the same command again to resume") from None
    finally:
        progress.close()
        executor.close()
    if args.json:
        ui.print(json.dumps(res.as_json()))
    else:
        ui.print(f"study      {study.name}: {res.runs_total:,} runs in {args.out}/runs/")
        ui.print(f"this run   {res.runs_run:,} runs in {res.chunks_run} chunks, "
                 f"{_fmt_s(res.wall_s)}"
                 + (f" ({res.runs_run / res.wall_s:.3g} runs/s)" if res.wall_s > 0 else "")
                 + (f"; {res.chunks_skipped} chunks were done before" if res.chunks_skipped
                    else ""))  # fmt: skip
        if res.failed_runs:
            ui.print(f"failed     {res.failed_runs} runs (status 'error'; the message is in "
                     f"the dataset's error column)")  # fmt: skip
        ui.print(f"next       cybercarpet report {args.out}")
    return 1 if res.failed_runs else EXIT_OK
