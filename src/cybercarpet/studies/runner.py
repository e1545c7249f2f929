"""Running a study: chunks of runs on an executor, into a Parquet dataset that resumes.

The runs of a :class:`~cybercarpet.studies.spec.Study` are cut into chunks of at most
:meth:`~cybercarpet.studies.spec.Study.chunk_limit` consecutive runs that share a platform,
a sensing setting and a kind of law (compiled, or standalone: not numba's).  A chunk is the
unit of work and of resuming:

- :func:`run_chunk` runs one, wherever it is (this process, a worker process, a Dask worker):
  the compiled laws' runs in one call of the batch simulator on the worker's threads, a
  standalone law's runs one ``simulate`` each; it returns the chunk's rows as an Arrow table.
- The process that drives the study writes each chunk's table as it arrives, to
  ``DIR/runs/chunk-NNNNNN.parquet``, atomically (a temporary file renamed in one step): a
  file that exists is complete.  Running the study again skips the chunks whose file exists,
  so a study killed at any moment loses only the chunks in flight and resumes to the same
  dataset.  ``DIR/study.json`` holds the study's hash: another study in the same folder is
  refused rather than mixed in.

Executors (:class:`LocalExecutor`, :class:`DaskExecutor`) only decide where chunks run; a
run's tracker seed comes from the study (:meth:`Study.sensing_seed`), so the dataset is the
same, row for row, whatever runs it.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cybercarpet._files import atomic_open
from cybercarpet._processes import worker_pool
from cybercarpet.analysis.bench import START
from cybercarpet.studies.spec import RunSpec, Study, StudyError

__all__ = [
    "Chunk",
    "DaskExecutor",
    "LocalExecutor",
    "SweepResult",
    "chunks_of",
    "dataset_schema",
    "read_dataset",
    "run_chunk",
    "run_study",
]

#: Version of the folder layout (``study.json``'s ``format``).
FORMAT = 1
RUNS_DIR = "runs"
STATUS_ERROR = "error"


@dataclass(frozen=True)
class Chunk:
    """Consecutive runs of a study that run together: ``index`` names its file."""

    index: int
    runs: tuple[RunSpec, ...]
    rate_hz: float
    duration_s: float | None
    start: Any

    @property
    def standalone(self) -> bool:
        return self.runs[0].controller.standalone

    @property
    def file_name(self) -> str:
        return f"chunk-{self.index:06d}.parquet"


def chunks_of(study: Study) -> list[Chunk]:
    """The study's runs cut into chunks (module doc), in run order."""
    out: list[Chunk] = []
    group: list[RunSpec] = []
    limits = {k: study.chunk_limit(k) for k in (False, True)}

    def close() -> None:
        if group:
            out.append(Chunk(len(out), tuple(group), study.rate_hz, study.duration_s, START))
            group.clear()

    for r in study.runs():
        if group:
            g = group[0]
            same = (g.profile, g.sensing, g.controller.standalone) == (
                r.profile, r.sensing, r.controller.standalone)  # fmt: skip
            if not same or len(group) >= limits[g.controller.standalone]:
                close()
        group.append(r)
    close()
    return out


# --- the rows --------------------------------------------------------------------------------


def _metric_names() -> tuple[str, ...]:
    from cybercarpet.analysis.bench import RUN_FIGURES
    from cybercarpet.analysis.metrics import FELT_METRICS

    return (*(k for k, _ in FELT_METRICS), *(k for k, _ in RUN_FIGURES))


def dataset_schema(study: Study) -> Any:
    """The Arrow schema of the study's rows: the run's identity, every parameter and sensing
    field the study sets (null where a run's law has none), its status, its metrics."""
    import pyarrow as pa

    cols = [
        ("run", pa.int64()), ("chunk", pa.int64()), ("walk", pa.string()),
        ("scenario", pa.string()), ("walk_seed", pa.int64()), ("law", pa.string()),
        ("controller", pa.string()), ("config", pa.string()),
        *((f"param.{n}", pa.float64()) for n in study.param_names),
        ("profile", pa.string()),
        *((f"sensing.{n}", pa.float64()) for n in study.sensing_names),
        ("rep", pa.int64()), ("sensing_seed", pa.int64()),
        ("status", pa.string()), ("error", pa.string()),
        *((m, pa.float64()) for m in _metric_names()),
    ]  # fmt: skip
    meta = {"study": study.name, "spec_hash": study.spec_hash}
    return pa.schema(cols, metadata=meta)


def _config_label(r: RunSpec) -> str:
    sensing = "".join(f" {n}={v:g}" for n, v in r.sensing)
    return f"{r.controller.label} | {Path(r.profile).stem}{sensing}"


def _row(chunk: Chunk, r: RunSpec, status: str, error: str | None,
         figures: dict[str, float]) -> dict[str, Any]:  # fmt: skip
    row: dict[str, Any] = {
        "run": r.run, "chunk": chunk.index, "walk": r.walk.name, "scenario": r.walk.scenario,
        "walk_seed": r.walk.seed, "law": r.controller.law, "controller": r.controller.label,
        "config": _config_label(r), "profile": Path(r.profile).stem, "rep": r.rep,
        "sensing_seed": r.sensing_seed, "status": status, "error": error,
    }  # fmt: skip
    row.update({f"param.{n}": v for n, v in r.controller.params})
    row.update({f"sensing.{n}": v for n, v in r.sensing})
    row.update({m: figures.get(m, math.nan) for m in _metric_names()})
    return row


def run_chunk(study: Study, chunk: Chunk, threads: int | None = None) -> Any:
    """Run every run of ``chunk`` here; its rows as an Arrow table (:func:`dataset_schema`).

    ``threads``: the batch simulator's threads (None: numba's setting; a Dask worker passes
    its own thread count, so that its processes do not oversubscribe the cores).  A
    standalone law's run that raises becomes a row with status ``error`` and the message; a
    compiled batch that raises fails the chunk (its arguments were checked when the study was
    read, so that is a bug worth seeing)."""
    import numba
    import pyarrow as pa

    from cybercarpet.analysis.bench import batch_figures, result_figures, simulate_run

    first = chunk.runs[0]
    platform = study.platform(first.profile, first.sensing)
    walkers = {r.walk.name: r.walk.walker(chunk.duration_s) for r in chunk.runs}
    rows: list[dict[str, Any]] = []
    if chunk.standalone:
        for r in chunk.runs:
            ctl: Any = None
            try:
                ctl = r.controller.build(chunk.rate_hz, platform)
                res = simulate_run(walkers[r.walk.name], ctl, platform, chunk.start,
                                   r.sensing_seed)  # fmt: skip
                status, figs = result_figures(res)
                rows.append(_row(chunk, r, status, None, figs))
            except Exception as e:  # the run is recorded as failed; the study goes on
                rows.append(_row(chunk, r, STATUS_ERROR, f"{type(e).__name__}: {e}", {}))
            finally:
                if callable(getattr(ctl, "close", None)):
                    ctl.close()  # e.g. the MPC's solver process
    else:
        built: dict[Any, Any] = {}
        for r in chunk.runs:
            if r.controller not in built:
                built[r.controller] = r.controller.build(chunk.rate_hz, platform)
        before = numba.get_num_threads()
        if threads is not None:
            numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
        try:
            results = batch_figures([walkers[r.walk.name] for r in chunk.runs],
                                    [built[r.controller] for r in chunk.runs], platform,
                                    chunk.start, [r.sensing_seed for r in chunk.runs])  # fmt: skip
        finally:
            numba.set_num_threads(before)
        rows = [_row(chunk, r, st, None, figs)
                for r, (st, figs) in zip(chunk.runs, results, strict=True)]  # fmt: skip
    return pa.Table.from_pylist(rows, schema=dataset_schema(study))


# --- the folder ------------------------------------------------------------------------------


def _study_json(study: Study, n_chunks: int) -> dict[str, Any]:
    return {"format": FORMAT, "name": study.name, "spec_hash": study.spec_hash,
            "runs": study.n_runs, "chunks": n_chunks, "study": study.canonical()}  # fmt: skip


def check_folder(study: Study, out_dir: Path) -> None:
    """Raise :class:`StudyError` if ``out_dir`` holds another study or something else (it
    may be missing, empty, or hold ``study`` already); writes nothing."""
    meta = out_dir / "study.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise StudyError(f"{out_dir}: cannot read study.json: {e}") from None
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            raise StudyError(f"{out_dir}/study.json is not a study folder of this version "
                             f"(format {FORMAT})")  # fmt: skip
        if old.get("spec_hash") != study.spec_hash:
            changed = sorted(k for k, v in study.canonical().items()
                             if old.get("study", {}).get(k) != json.loads(json.dumps(v)))
            raise StudyError(
                f"{out_dir} holds the results of another study (spec hash "
                f"{old.get('spec_hash')}, this one {study.spec_hash}; changed: "
                f"{', '.join(changed) or 'unknown'}): results are never mixed; give a new "
                f"--out folder, or delete this one to start again"
            )
    elif out_dir.exists() and any(out_dir.iterdir()):
        raise StudyError(f"{out_dir} is not empty and holds no study (no study.json): give an "
                         f"empty or new folder")  # fmt: skip


def prepare_folder(study: Study, out_dir: Path, n_chunks: int) -> set[int]:
    """Make ``out_dir`` hold ``study`` (or check that it does: :func:`check_folder`) and
    return the indices of the chunks already written; leftovers of an interrupted write
    (temporary files) go."""
    check_folder(study, out_dir)
    meta = out_dir / "study.json"
    runs = out_dir / RUNS_DIR
    runs.mkdir(parents=True, exist_ok=True)
    if not meta.exists():
        with atomic_open(out_dir / "study.toml") as fh:
            fh.write(study.source)
        with atomic_open(meta) as fh:
            json.dump(_study_json(study, n_chunks), fh, indent=2)
            fh.write("\n")
    for tmp in runs.glob(".chunk-*.tmp"):  # a write the process did not finish
        tmp.unlink(missing_ok=True)
    done = set()
    for f in runs.glob("chunk-*.parquet"):
        try:
            done.add(int(f.stem.split("-", 1)[1]))
        except ValueError:
            continue
    return done


def write_chunk(out_dir: Path, chunk: Chunk, table: Any) -> Path:
    """Write ``table`` as ``chunk``'s file, atomically."""
    import pyarrow.parquet as pq

    path = out_dir / RUNS_DIR / chunk.file_name
    with atomic_open(path, binary=True) as fh:
        pq.write_table(table, fh)
    return path


def read_dataset(out_dir: Path | str) -> Any:
    """Every row written so far in the study folder ``out_dir``, ordered by run (an Arrow
    table).  Raises :class:`StudyError` if there is no dataset."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs = Path(out_dir) / RUNS_DIR
    files = sorted(runs.glob("chunk-*.parquet")) if runs.is_dir() else []
    if not files:
        raise StudyError(f"{out_dir}: no results (no {RUNS_DIR}/chunk-*.parquet)")
    table = pa.concat_tables([pq.read_table(f) for f in files])
    return table.sort_by("run")


# --- executors -------------------------------------------------------------------------------


def _run_chunk_job(job: tuple[Study, Chunk, int | None]) -> Any:
    study, chunk, threads = job
    return run_chunk(study, chunk, threads)


def _warm(study: Study, chunk: Chunk) -> None:
    """One run of ``chunk`` for two control periods here (numba's kernels load before
    worker processes fork and inherit them)."""
    from dataclasses import replace

    r = chunk.runs[0]
    short = Chunk(chunk.index, (replace(r),), chunk.rate_hz, 2.0 / chunk.rate_hz, chunk.start)
    run_chunk(study, short)


class LocalExecutor:
    """This machine: with several chunks to run and ``workers`` > 1 (default: one per core),
    every chunk runs in one of ``workers`` processes, each on one thread -- what a chunk
    spends in Python (building its walkers and tracker draws, the metrics of every run) then
    runs on every core too, not only the batch simulator's kernel (measured with
    ``benchmarks/study_scale.py``: 1.7x the runs per second of chunks run here one after
    another on the simulator's threads, for runs of 1 s).  A single chunk, or ``workers`` = 1,
    runs here, on the batch simulator's threads over every core."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and (isinstance(workers, bool) or workers < 1):
            raise StudyError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers or os.cpu_count() or 1

    def map(self, study: Study, chunks: Sequence[Chunk]) -> Iterator[tuple[Chunk, Any]]:
        if self.workers == 1 or len(chunks) <= 1:
            for c in chunks:
                yield c, run_chunk(study, c)
            return
        # the kernels compiled and loaded here once, before the workers fork and inherit them
        for kind in {c.standalone: c for c in chunks}.values():
            _warm(study, kind)
        pool = worker_pool(min(self.workers, len(chunks)))
        try:
            pending = {pool.submit(_run_chunk_job, (study, c, 1)): c for c in chunks}
            while pending:
                yield from self._ready(pending, block=True)
        finally:
            pool.shutdown(wait=False, cancel_futures=True)

    @staticmethod
    def _ready(pending: dict[Future[Any], Chunk], block: bool) -> Iterator[tuple[Chunk, Any]]:
        if not pending:
            return
        done, _ = wait(list(pending), timeout=None if block else 0, return_when=FIRST_COMPLETED)
        for f in done:
            c = pending.pop(f)
            yield c, f.result()

    def close(self) -> None:
        pass


def _dask_chunk(study: Study, chunk: Chunk) -> Any:
    """:func:`run_chunk` in a Dask worker, on the worker's own thread count."""
    from distributed import get_worker

    try:
        nthreads = int(get_worker().state.nthreads)
    except (AttributeError, ValueError):
        nthreads = 1
    return run_chunk(study, chunk, nthreads)


class DaskExecutor:
    """A Dask distributed cluster: ``address`` of a running scheduler (``tcp://host:8786``),
    or ``"local"`` for a :class:`distributed.LocalCluster` of ``workers`` processes (default:
    one per core) with one thread each, on the loopback address only.  Every chunk is a task;
    a worker that dies takes only its chunks in flight, which the scheduler gives to another
    worker."""

    name = "dask"

    def __init__(self, address: str, workers: int | None = None) -> None:
        from distributed import Client, LocalCluster

        self.cluster = None
        if address == "local":
            n = workers or os.cpu_count() or 1
            self.cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, scheduler_port=0,
            )  # fmt: skip
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=10)
            except (OSError, TimeoutError, ValueError) as e:
                raise StudyError(f"--dask {address}: cannot reach the scheduler: {e}") from None
        self.address = self.client.scheduler.address

    def map(self, study: Study, chunks: Sequence[Chunk]) -> Iterator[tuple[Chunk, Any]]:
        from distributed import as_completed

        if not chunks:
            return
        [study_f] = self.client.scatter([study], broadcast=True)
        futures = {self.client.submit(_dask_chunk, study_f, c, pure=False,
                                      key=f"chunk-{study.spec_hash}-{c.index}"): c
                   for c in chunks}  # fmt: skip
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


# --- the study -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_study` did: chunks and runs run now, skipped (done before), the wall
    time, the folder."""

    out_dir: Path
    chunks_run: int
    chunks_skipped: int
    runs_run: int
    runs_total: int
    wall_s: float
    failed_runs: int

    def as_json(self) -> dict[str, Any]:
        return {"out": str(self.out_dir), "chunks_run": self.chunks_run,
                "chunks_skipped": self.chunks_skipped, "runs_run": self.runs_run,
                "runs_total": self.runs_total, "wall_s": self.wall_s,
                "failed_runs": self.failed_runs}  # fmt: skip


def run_study(
    study: Study,
    out_dir: Path | str,
    executor: LocalExecutor | DaskExecutor | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run every chunk of ``study`` not yet in ``out_dir`` on ``executor`` (default
    :class:`LocalExecutor`), writing each as it finishes (module doc).  ``progress(runs
    done, runs total)`` is called after each chunk (and once at the start)."""
    out = Path(out_dir)
    chunks = chunks_of(study)
    done = prepare_folder(study, out, len(chunks))
    todo = [c for c in chunks if c.index not in done]
    total = study.n_runs
    finished = total - sum(len(c.runs) for c in todo)
    if progress:
        progress(finished, total)
    ex = executor or LocalExecutor()
    t0 = time.perf_counter()
    runs_run = failed = 0
    for chunk, table in ex.map(study, todo):
        write_chunk(out, chunk, table)
        runs_run += len(chunk.runs)
        failed += sum(s == STATUS_ERROR for s in table.column("status").to_pylist())
        if progress:
            progress(finished + runs_run, total)
    return SweepResult(out, len(todo), len(chunks) - len(todo), runs_run, total,
                       time.perf_counter() - t0, failed)  # fmt: skip


@dataclass(frozen=True)
class Rate:
    """A law's measured cost here: ``chunk_s`` per chunk (building its walkers, platform and
    controllers) plus ``per_sim_s`` wall seconds per simulated second."""

    chunk_s: float
    per_sim_s: float


def calibrate(study: Study, seconds: tuple[float, float] = (1.0, 4.0)) -> dict[str, Rate]:
    """Each law's :class:`Rate`, measured here on a chunk of its first runs (16 for a
    compiled law, 2 for a standalone one) cut to each of ``seconds`` (after one run that
    loads the kernels): the straight line through the two wall times, on one thread, as
    the local executor's and a Dask cluster's workers run a chunk.  The basis of
    :func:`estimate_s`."""
    out: dict[str, Rate] = {}
    all_runs = study.runs()
    for law in dict.fromkeys(c.law for c in study.controllers):
        standalone = next(c for c in study.controllers if c.law == law).standalone
        rs = tuple(r for r in all_runs if r.controller.law == law)[: 2 if standalone else 16]
        walls, sims = [], []
        for d in seconds:  # the walkers built before the clock runs (cached per process)
            for r in rs:
                r.walk.walker(min(d, study.duration_s or d))
        for i, d in enumerate((seconds[0], *seconds)):
            d = min(d, study.duration_s or d)
            chunk = Chunk(0, rs, study.rate_hz, d, START)
            t = time.perf_counter()
            run_chunk(study, chunk, threads=1)
            if i:  # the first loads the kernels
                walls.append(time.perf_counter() - t)
                sims.append(sum(min(d, r.walk.walker(d).duration_s) for r in rs))
        slope = (walls[1] - walls[0]) / (sims[1] - sims[0]) if sims[1] > sims[0] else 0.0
        slope = max(slope, walls[1] / sims[1] / 10)  # noise cannot make it free
        out[law] = Rate(max(0.0, walls[1] - slope * sims[1]), slope)
    return out


def simulated_seconds(study: Study) -> dict[str, float]:
    """Simulated seconds of each law over the whole study."""
    durations = {w.name: w.walker(study.duration_s).duration_s for w in study.walks}
    per_config = sum(durations.values()) * study.seeds * len(study.profiles) * len(study.sensing)
    out: dict[str, float] = {}
    for c in study.controllers:
        out[c.law] = out.get(c.law, 0.0) + per_config
    return out


def estimate_s(study: Study, rates: dict[str, Rate], cores: int) -> float:
    """Estimated wall time of ``study`` on ``cores`` single-threaded workers from
    :func:`calibrate`'s rates: each chunk's cost plus its simulated time at the law's rate,
    the chunks spread evenly over the workers (at most one worker per chunk)."""
    sim = simulated_seconds(study)
    all_chunks = chunks_of(study)
    chunks: dict[str, int] = {}
    for ch in all_chunks:
        for law in {r.controller.law for r in ch.runs}:
            chunks[law] = chunks.get(law, 0) + 1
    work = sum(chunks[law] * rates[law].chunk_s + sim[law] * rates[law].per_sim_s for law in sim)
    return work / max(1, min(cores, len(all_chunks)))
