"""The benchmark of every controller: every registered law, at its defaults and with its
gains tuned for a platform profile, on every walk of a suite, ranked by what the walker
feels (``cybercarpet bench``; docs/bench.md).

The pieces, each usable from Python:

* **Suites** (:func:`build_suite`): ``papers`` -- the papers' scripted scenarios (one walk
  each; they have no seed); ``realistic`` -- every scenario of
  :data:`cybercarpet.scenarios.REALISTIC_SCENARIOS` with seeds ``0 .. N-1`` (default
  ``N = 5``: 7 x 5 = 35 walks of 60-120 s); or a GLOB (:mod:`fnmatch`) over the names of
  both, e.g. ``"sq*"`` (a realistic scenario it matches comes with its ``N`` seeds).
* **Entries** (:func:`default_entries`, :class:`Entry`): every velocity-level law of the
  registry with its paper defaults (``k = 1``, the feedforward (13) with the observer
  (14)-(15), ``k_w = 10``, ``|omega_f| <= 2 rad/s``; the sgn law with its dead zone
  0.05/0.1 m of paper 1, Fig. 3) and every acceleration law of paper 2 on the smooth law
  (``K = diag(20, 20)``), each at its defaults and -- if it has gains -- tuned
  (:func:`tune`).
* **Runs** (:func:`run_entries`): all walks of an entry in one call of the batch
  simulator (:func:`cybercarpet.simulation.simulate_batch`, parallel over all cores), on the
  platform profile (:mod:`cybercarpet.plant.profiles`), with one sensing seed per walk that
  every entry shares (common random numbers: the controllers meet the same tracker noise);
  per run the felt-motion metrics of :func:`cybercarpet.analysis.metrics.felt_metrics`, the
  largest radius and the peaks of the delivered ``|v|, |omega|, |a|, |eta|``.
* **Leaderboard** (:func:`leaderboard`): one row per entry with the mean and the worst of
  every metric over its runs and the run status counts, ranked by mean cost; as Markdown,
  CSV and JSON, with the per-walk detail and a Pareto plot (:func:`write_outputs`).

Start: every run of every controller starts from :data:`START`, the walker 0.5 m from the
centre on the turntable's ``X_T`` axis, facing along it (``theta = theta_w = 0``), the
platform at rest.  The papers' start ``(0, 1)`` with ``theta = 0`` lies on the ``Y_T`` axis,
where the decoupling law (4)-(5) of paper 1 is singular (``R cos(alpha) = 0``); on the
``X_T`` axis ``cos(alpha) = 1`` and every law can start.  A decoupling-law run that meets the
singularity later is reported with status ``singular``, not raised.

Control rate: :data:`DEFAULT_RATE_HZ` = 250 Hz, a CANopen bus cycle of 4 ms (a common SYNC
period of multi-axis servo drives), twice the prototype's 120 Hz tracker (so every tracker
sample is used within one period) and 12.5 periods per drive time constant (0.05 s).  The
live loop's default, 500 Hz, doubles the work: on the prototype platform the realistic suite
with tuning took 88 s on two cores, at 250 Hz 26 s (69 s while OpenBLAS's threads, started by
the felt metrics' dot products, fight numba's workers; benchmarks/leaderboard.py measures
it).

Ranking: by mean cost (the issue's ``cost``, one number per run) -- except that an entry with
any run cut short (``singular`` or ``diverged``) ranks below every entry without one: the
metrics of a run cut short cover only the samples before it stopped, so its mean cost is not
comparable (and a law that stops the platform is not a candidate).  A run cut short
contributes the metrics of those samples, its status says so.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import json
import math
import os
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cybercarpet._files import atomic_open
from cybercarpet._processes import worker_pool
from cybercarpet.control import registry as _registry
from cybercarpet.simulation import Start

__all__ = [
    "DEFAULT_RATE_HZ",
    "DEFAULT_SEEDS",
    "START",
    "STATUSES",
    "SUITES",
    "TUNE_FACTORS",
    "TUNING_SEED",
    "OPTIMUM",
    "OPTIMUM_WARM_STARTS",
    "BenchError",
    "BenchResult",
    "BenchRunError",
    "OptimumRun",
    "Entry",
    "Row",
    "RunRecord",
    "Suite",
    "TuneResult",
    "Walk",
    "build_suite",
    "default_entries",
    "leaderboard",
    "leaderboard_csv",
    "leaderboard_markdown",
    "parse_laws",
    "planned_steps",
    "pareto_figure",
    "run_bench",
    "run_entries",
    "run_optimum",
    "tune",
    "tuning_suite",
    "with_cost_ratio",
    "write_outputs",
]

#: The named suites (besides a GLOB over scenario names).
SUITES = ("papers", "realistic")
#: Seeds per realistic scenario of the ``realistic`` suite: 7 scenarios x 5 = 35 walks.
DEFAULT_SEEDS = 5
#: The control rate [Hz] of every run (module doc: why 250 Hz).
DEFAULT_RATE_HZ = 250.0
#: The one start of every run (module doc: why not the papers' start).
START = Start(x_m=0.5, y_m=0.0, theta_rad=0.0, theta_w_rad=0.0)
#: Platform radius [m] for the status ``left_platform`` (as ``simulate --boundary``).
BOUNDARY_M = 2.5
#: The walks the tuner minimises on: every realistic scenario at seed ``TUNING_SEED``
#: (disjoint from the benchmark's seeds ``0 .. N-1``, ``N <= MAX_SEEDS``).
TUNING_SEED = 1000
MAX_SEEDS = TUNING_SEED
#: The tuner's grid: each gain is multiplied by ``2^(j/2)``, ``j = -6 .. 4`` (0.125 .. 4, log
#: spaced, factor 1 -- the current value -- first, so that a tie keeps it).
TUNE_FACTORS: tuple[float, ...] = (1.0, *(2.0 ** (j / 2) for j in range(-6, 5) if j != 0))
#: Steps of 2^(1/2) the tuner may go beyond the grid's edge while that improves the objective.
EXTEND_STEPS = 8
#: How a run can end (the leaderboard counts each).
STATUSES = ("ok", "left_platform", "singular", "diverged")
#: At most this many samples per batch call (the channels the felt metrics read, recorded
#: for every run of a call, are held at once: 8 channels x 8 bytes a sample, 128 MB).
MAX_BATCH_SAMPLES = 2_000_000
#: Peaks of the delivered platform motion, per run and per entry: (key, description).
PEAKS: tuple[tuple[str, str], ...] = (
    ("peak_v", "largest delivered belt speed |v| [m/s]"),
    ("peak_omega", "largest delivered turntable rate |omega| [rad/s]"),
    ("peak_a", "largest delivered belt acceleration |a| [m/s^2] (at velocity level on an "
               "ideal platform: the command step over one period)"),
    ("peak_eta", "largest delivered turntable acceleration |eta| [rad/s^2] (idem)"),
)  # fmt: skip
#: Per-run figures besides the felt metrics: (key, description).
RUN_FIGURES: tuple[tuple[str, str], ...] = (
    ("max_radius", "largest walker distance from the platform centre [m]"),
    ("duration_s", "simulated time of the run [s] (shorter if it was cut short)"),
    *PEAKS,
)


class BenchError(ValueError):
    """A suite, law, platform or option the benchmark cannot use; the message names it."""


# --- suites ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Walk:
    """One walk of a suite: scenario ``scenario`` at ``seed`` (None for a scripted scenario
    of the papers, which has none), named ``scenario#seed`` (or ``scenario``)."""

    scenario: str
    seed: int | None
    walker: Any = field(repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.scenario if self.seed is None else f"{self.scenario}#{self.seed}"

    @property
    def sensing_seed(self) -> int:
        """The seed of the tracker's random numbers on this walk: a hash of its name, so the
        same for every controller (common random numbers) and for every suite."""
        return zlib.crc32(self.name.encode())


@dataclass(frozen=True)
class Suite:
    """A named, ordered set of walks."""

    name: str
    walks: tuple[Walk, ...]

    def __post_init__(self) -> None:
        if not self.walks:
            raise BenchError(f"suite {self.name!r} has no walks")

    @property
    def duration_s(self) -> float:
        """Total simulated time of one controller on the suite [s]."""
        return float(sum(w.walker.duration_s for w in self.walks))


def realistic_scenarios() -> tuple[str, ...]:
    """:data:`cybercarpet.scenarios.REALISTIC_SCENARIOS` (the human-gait walks)."""
    from cybercarpet import scenarios

    names = getattr(scenarios, "REALISTIC_SCENARIOS", None)
    if names is None:
        raise BenchError("this build has no realistic scenarios "
                         "(cybercarpet.scenarios.REALISTIC_SCENARIOS)")  # fmt: skip
    return tuple(names)


def paper_scenarios() -> tuple[str, ...]:
    """The papers' scripted scenarios: every scenario that is not a realistic one."""
    from cybercarpet.scenarios import SCENARIOS

    try:
        realistic = set(realistic_scenarios())
    except BenchError:
        realistic = set()
    return tuple(n for n in SCENARIOS if n not in realistic)


def _walk(scenario: str, seed: int | None, duration_s: float | None) -> Walk:
    from cybercarpet.scenarios import get_scenario

    walker = get_scenario(scenario) if seed is None else get_scenario(scenario, seed=seed)
    if duration_s is not None and duration_s < walker.duration_s:
        walker = type(walker)(walker.name, walker.table, float(duration_s), walker.description)
    return Walk(scenario, seed, walker)


def _check_seeds(seeds: int) -> int:
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= MAX_SEEDS:
        raise BenchError(f"seeds must be an integer in 1 .. {MAX_SEEDS} (the tuning walks use "
                         f"seed {TUNING_SEED}), got {seeds!r}")  # fmt: skip
    return seeds


def _check_duration(duration_s: float | None) -> float | None:
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise BenchError(f"duration must be a finite number of seconds > 0, got {duration_s!r}")
    return duration_s


def build_suite(spec: str, seeds: int = DEFAULT_SEEDS, duration_s: float | None = None) -> Suite:
    """The suite ``spec`` names: ``papers``, ``realistic`` or a GLOB over the scenario names
    (module doc).  ``seeds``: walks per realistic scenario (seeds ``0 .. seeds-1``);
    ``duration_s`` cuts every walk to at most that long (for quick looks and tests: the
    realistic suite's walks last 60-120 s).  Raises :class:`BenchError` naming the spec."""
    _check_seeds(seeds)
    _check_duration(duration_s)
    papers = paper_scenarios()
    realistic: tuple[str, ...] = ()
    if spec != "papers":
        try:
            realistic = realistic_scenarios()
        except BenchError:
            if spec == "realistic":
                raise
    chosen: list[tuple[str, int | None]]
    if spec == "papers":
        chosen = [(n, None) for n in papers]
    elif spec == "realistic":
        chosen = [(n, s) for n in realistic for s in range(seeds)]
    else:
        names = [n for n in (*papers, *realistic) if fnmatch.fnmatchcase(n, spec)]
        if not names:
            raise BenchError(
                f"unknown suite {spec!r}: neither {' nor '.join(SUITES)} nor a pattern that "
                f"matches a scenario (scenarios: {', '.join((*papers, *realistic))})"
            )
        chosen = [(n, None) if n in papers else (n, s) for n in names
                  for s in ((None,) if n in papers else range(seeds))]  # fmt: skip
    return Suite(spec, tuple(_walk(n, s, duration_s) for n, s in chosen))


def tuning_suite(duration_s: float | None = None) -> Suite:
    """The walks the tuner minimises on: every realistic scenario once, at seed
    :data:`TUNING_SEED` (disjoint from any benchmark suite's seeds)."""
    _check_duration(duration_s)
    return Suite(f"tuning (realistic, seed {TUNING_SEED})",
                 tuple(_walk(n, TUNING_SEED, duration_s) for n in realistic_scenarios()))


# --- controller entries ----------------------------------------------------------------------


def _fields(cls: type) -> dict[str, Any]:
    return dict(getattr(cls, "__dataclass_fields__", {}))


@dataclass(frozen=True)
class Entry:
    """One controller of the leaderboard: ``law`` (a feedback law at velocity level, an
    acceleration law of paper 2 on the smooth law, or a standalone law at its own level) with
    ``gains`` (name, value), at its defaults or ``tuned``.  ``gains`` holds what the tuner may
    change: ``k`` of a velocity law that has one (``iol-integral``: ``k_i = k^2/4`` follows
    it), ``k`` of the smooth law with ``K1, K2`` for an acceleration law, and the ``tunable``
    fields of a standalone law.

    An entry is plain picklable data (names and numbers): a controller that is not compiled
    (a standalone law) is built from it inside the worker process that runs it."""

    law: str
    level: str
    gains: tuple[tuple[str, float], ...] = ()
    tuned: bool = False

    @property
    def label(self) -> str:
        return f"{self.law} (tuned)" if self.tuned else self.law

    @property
    def feedback_law(self) -> str:
        if self.law in _registry.FEEDBACK_LAWS:
            return self.law
        return _registry.acceleration_bases()[0]

    @property
    def standalone(self) -> bool:
        """True for a standalone law (its controller is not compiled: it runs in a worker
        process, not in the batch simulator)."""
        cls = _registry.FEEDBACK_LAWS.get(self.law)
        return cls is not None and bool(cls.standalone())

    @property
    def gains_text(self) -> str:
        return ", ".join(f"{n}={v:.4g}" for n, v in self.gains) or "-"

    def with_gains(self, gains: Mapping[str, float], tuned: bool = True) -> Entry:
        return Entry(self.law, self.level, tuple((n, float(gains[n])) for n, _ in self.gains),
                     tuned)  # fmt: skip

    def controller(self, rate_hz: float = DEFAULT_RATE_HZ, platform: Any = None) -> Any:
        """The entry's controller (:func:`cybercarpet.control.controller_from_names`): the
        compiled :class:`~cybercarpet.control.Controller` of a paper law, or the controller a
        standalone law's ``build()`` returns for ``platform`` (its bounds by design)."""
        from cybercarpet.control.controllers import controller_from_names

        g = dict(self.gains)
        if self.standalone:
            return controller_from_names(self.law, rate_hz=rate_hz, platform=platform,
                                         params=g)  # fmt: skip
        spec = _registry.feedback_law(self.feedback_law)
        dz = spec.default_deadzone_m if self.level == "velocity" else None
        if self.level == "acceleration":
            return controller_from_names(
                self.feedback_law, rate_hz=rate_hz, k=g.get("k"), level="acceleration",
                accel_law=self.law, K=(g.get("K1"), g.get("K2")),
            )  # fmt: skip
        return controller_from_names(self.law, rate_hz=rate_hz, k=g.get("k"), deadzone=dz)


#: The label of the offline optimum's row (:func:`run_bench` with ``optimum=True``).
OPTIMUM = "optimum"


def _default_entry(law: str) -> Entry:
    """The entry of ``law`` (a feedback or an acceleration law name) at its defaults."""
    if law in _registry.FEEDBACK_LAWS:
        cls = _registry.feedback_law(law)
        if cls.standalone():
            spec = cls()
            return Entry(law, cls.level, tuple((n, float(getattr(spec, n)))
                                               for n in cls.tunable))  # fmt: skip
        gains = (("k", float(cls().k)),) if "k" in _fields(cls) else ()
        return Entry(law, "velocity", gains)
    acc = _registry.acceleration_law(law)
    base = _registry.feedback_law(_registry.acceleration_bases()[0])
    k1, k2 = acc().K
    return Entry(law, "acceleration", (("k", float(base().k)), ("K1", k1), ("K2", k2)))


def all_laws() -> tuple[str, ...]:
    """Every law the benchmark knows: the feedback laws, then the acceleration laws."""
    return (*_registry.FEEDBACK_LAWS, *_registry.ACCELERATION_LAWS)


def parse_laws(names: Sequence[str] | None, exclude: Sequence[str] | None = None
               ) -> tuple[str, ...]:
    """The laws ``names`` gives (each a name, or several separated by commas; None: all),
    without those of ``exclude`` (e.g. the slow ``mpc``), in registry order;
    :class:`BenchError` names an unknown one."""
    def split(items: Sequence[str]) -> list[str]:
        return [n.strip() for item in items for n in item.split(",") if n.strip()]

    given = all_laws() if names is None else tuple(split(names))
    if not given:
        raise BenchError(f"no law given; choose from {', '.join(all_laws())}")
    left_out = split(exclude or ())
    for n in (*given, *left_out):
        if n not in all_laws():
            raise BenchError(f"unknown law {n!r}; choose from {', '.join(all_laws())}")
    chosen = tuple(n for n in all_laws() if n in given and n not in left_out)
    if not chosen:
        raise BenchError("every law given is excluded: nothing to run")
    return chosen


def default_entries(laws: Sequence[str] | None = None) -> list[Entry]:
    """The entries of ``laws`` (default: every registered law) at their defaults."""
    return [_default_entry(n) for n in parse_laws(laws)]


# --- runs ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunRecord:
    """One controller entry on one walk: its status and figures (felt metrics,
    :data:`RUN_FIGURES`)."""

    entry: str
    walk: str
    status: str
    metrics: dict[str, float]


def _felt_keys() -> tuple[str, ...]:
    from cybercarpet.analysis.metrics import FELT_METRICS

    return tuple(k for k, _ in FELT_METRICS)


def _figures(
    data: Mapping[str, np.ndarray],
    singular: bool,
    diverged: bool,
    max_radius: float,
    peaks: Mapping[str, float],
) -> tuple[str, dict[str, float]]:
    """One run's status and figures (:data:`RUN_FIGURES` and the felt metrics of its record
    ``data``): the one place for a run of the batch, of a standalone law in a worker and of
    the offline optimum."""
    from cybercarpet.analysis.metrics import Thresholds, felt_metrics

    if singular:
        status = "singular"
    elif diverged:
        status = "diverged"
    elif max_radius > BOUNDARY_M:
        status = "left_platform"
    else:
        status = "ok"
    figures: dict[str, float] = {}
    n = len(data["t"])
    if n:
        figures.update({k: float(v) for k, v in felt_metrics(data, Thresholds()).items()})
    else:  # stopped at its first sample: nothing to measure
        figures.update({k: math.nan for k in _felt_keys()})
    figures["max_radius"] = float(max_radius)
    figures["duration_s"] = float(data["t"][-1]) if n else 0.0
    for key, _ in PEAKS:
        figures[key] = float(peaks[key])
    return status, figures


def batch_figures(
    walkers: Sequence[Any],
    controllers: Sequence[Any],
    platform: Any,
    start: Start,
    seeds: Sequence[int],
) -> list[tuple[str, dict[str, float]]]:
    """Run ``controllers[i]`` (compiled) on ``walkers[i]`` with the tracker seed ``seeds[i]``
    in one batch call; per run its status and figures (:func:`_figures`).  The one place a
    batch run becomes figures: the benchmark's and a study's (:mod:`cybercarpet.studies`)."""
    from cybercarpet.simulation import simulate_batch

    res = simulate_batch(list(walkers), list(controllers), start, platform=platform,
                         seeds=list(seeds), record=True)  # fmt: skip
    assert res.records is not None  # record=True
    return [_figures(res.records[i], bool(res.singular[i]), bool(res.diverged[i]),
                     float(res.max_radius[i]), {k: float(getattr(res, k)[i]) for k, _ in PEAKS})
            for i in range(len(walkers))]  # fmt: skip


def _batch(
    walks: Sequence[Walk],
    controllers: Sequence[Any],
    platform: Any,
    start: Start,
) -> list[tuple[str, dict[str, float]]]:
    """Run ``controllers[i]`` on ``walks[i]`` (its sensing seed) in one batch call; per run
    its status and figures."""
    return batch_figures([w.walker for w in walks], controllers, platform, start,
                         [w.sensing_seed for w in walks])  # fmt: skip


def simulate_run(walker: Any, controller: Any, platform: Any, start: Start, seed: int) -> Any:
    """:func:`~cybercarpet.simulation.simulate` of ``controller`` on ``walker`` as the batch
    runs it (tracker seed ``seed``, the bench's boundary); a run cut short (singular,
    diverged) returns its partial result instead of raising."""
    from cybercarpet.control.interface import SingularityError
    from cybercarpet.simulation import DivergenceError, simulate

    try:
        return simulate(walker, controller, platform=platform, seed=seed, start=start,
                        boundary_m=BOUNDARY_M)  # fmt: skip
    except (SingularityError, DivergenceError) as e:
        result = getattr(e, "result", None)
        if result is None:
            raise
        return result


def _simulate_one(walk: Walk, controller: Any, platform: Any, start: Start) -> Any:
    """:func:`simulate_run` on ``walk`` with its sensing seed."""
    return simulate_run(walk.walker, controller, platform, start, walk.sensing_seed)


def result_figures(result: Any) -> tuple[str, dict[str, float]]:
    """:func:`_figures` of one :class:`~cybercarpet.simulation.SimulationResult` (its raw
    metrics are the batch's, in the same layout)."""
    from cybercarpet import simulation as S

    m = result.metrics_raw
    peaks = {"peak_v": m[S.MT_PEAK_V], "peak_omega": m[S.MT_PEAK_W], "peak_a": m[S.MT_PEAK_A],
             "peak_eta": m[S.MT_PEAK_ETA]}  # fmt: skip
    return _figures(result.data, bool(m[S.MT_STATUS] == S.STATUS_SINGULAR),
                    bool(m[S.MT_STATUS] == S.STATUS_DIVERGED), float(m[S.MT_MAX_R]),
                    {k: float(v) for k, v in peaks.items()})  # fmt: skip


def _spec_class(entry: Entry) -> Any:
    """The class of ``entry``'s standalone law, shipped to the workers with the entry: a
    class pickles by reference, so a worker that does not share the parent's registry (a
    spawned process) imports the law's module, which registers it."""
    return _registry.FEEDBACK_LAWS[entry.law]


def _warm_python_job(job: tuple[Walk, Entry, Any, float, Any, Start]) -> None:
    """:func:`_python_job` for two control periods of its walk (loads the kernels)."""
    walk, entry, cls, rate_hz, platform, start = job
    short = type(walk.walker)(walk.walker.name, walk.walker.table, 2.0 / rate_hz)
    _python_job((Walk(walk.scenario, walk.seed, short), entry, cls, rate_hz, platform, start))


def _python_job(job: tuple[Walk, Entry, Any, float, Any, Start]) -> tuple[str, dict[str, float]]:
    """One run of a standalone law, in a worker process: the controller is built here from
    the picklable entry (a solver's objects, e.g. CasADi's, do not pickle)."""
    walk, entry, cls, rate_hz, platform, start = job
    if _registry.FEEDBACK_LAWS.get(entry.law) is not cls:  # a spawned worker: register it
        _registry.FEEDBACK_LAWS.setdefault(entry.law, cls)
    return result_figures(_simulate_one(walk, entry.controller(rate_hz, platform), platform,
                                         start))  # fmt: skip


class BenchRunError(RuntimeError):
    """A run raised inside a worker process; the message names the entry and the walk."""


def _workers(workers: int | None, n_jobs: int) -> int:
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise BenchError(f"workers must be an integer >= 1 (or None: every core), "
                         f"got {workers!r}")  # fmt: skip
    return max(1, min(workers, n_jobs))


def _in_processes(fn: Callable[[Any], Any], jobs: Sequence[Any], names: Sequence[str],
                  workers: int | None, warm: Callable[[Any], Any] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]``, across ``workers`` processes
    (:func:`cybercarpet._processes.worker_pool`; 1: in this process, in order).  What a
    job raises is raised again as :class:`BenchRunError` naming ``names[i]``.  ``warm(job)``,
    if given, runs once here before the workers start, so that they inherit what it compiled
    (numba's kernels, compiled in each worker otherwise: 40 s each from an empty cache)."""
    n = _workers(workers, len(jobs))
    if n > 1 and warm is not None and jobs:
        try:  # a job that fails fails here already, named as in a worker
            warm(jobs[0])
        except Exception as e:
            raise BenchRunError(f"{names[0]}: {type(e).__name__}: {e}") from e
    if n == 1:
        out = []
        for job, name in zip(jobs, names, strict=True):
            try:
                out.append(fn(job))
            except Exception as e:
                raise BenchRunError(f"{name}: {type(e).__name__}: {e}") from e
        return out
    with worker_pool(n) as pool:
        futures = [pool.submit(fn, job) for job in jobs]
        results = []
        for fut, name in zip(futures, names, strict=True):
            try:
                results.append(fut.result())
            except Exception as e:
                for f in futures:
                    f.cancel()
                raise BenchRunError(f"{name}: {type(e).__name__}: {e}") from e
        return results


def _chunks(jobs: list[tuple[Walk, Any]], rate_hz: float) -> list[list[tuple[Walk, Any]]]:
    """``jobs`` split into consecutive calls of at most :data:`MAX_BATCH_SAMPLES` samples."""
    chunks: list[list[tuple[Walk, Any]]] = [[]]
    size = 0
    for job in jobs:
        n = job[0].walker.duration_s * rate_hz
        if chunks[-1] and size + n > MAX_BATCH_SAMPLES:
            chunks.append([])
            size = 0
        chunks[-1].append(job)
        size += n
    return chunks


def _run_jobs(
    jobs: list[tuple[Walk, Entry]],
    platform: Any,
    rate_hz: float,
    start: Start,
    workers: int | None = None,
) -> list[tuple[str, dict[str, float]]]:
    """Every ``(walk, entry)`` run, in order: the compiled entries' runs in batch calls
    (threads), the standalone laws' runs across ``workers`` processes (default: one per
    core), each building its controller from the entry."""
    out: list[tuple[str, dict[str, float]] | None] = [None] * len(jobs)
    compiled = [i for i, (_, e) in enumerate(jobs) if not e.standalone]
    python = [i for i, (_, e) in enumerate(jobs) if e.standalone]
    built: dict[Entry, Any] = {}
    for i in compiled:
        if jobs[i][1] not in built:
            built[jobs[i][1]] = jobs[i][1].controller(rate_hz)
    pairs = [(jobs[i][0], built[jobs[i][1]]) for i in compiled]
    done: list[tuple[str, dict[str, float]]] = []
    for chunk in _chunks(pairs, rate_hz) if pairs else []:
        done += _batch([w for w, _ in chunk], [c for _, c in chunk], platform, start)
    for i, r in zip(compiled, done, strict=True):
        out[i] = r
    if python:
        py_jobs = [(jobs[i][0], jobs[i][1], _spec_class(jobs[i][1]), rate_hz, platform, start)
                   for i in python]  # fmt: skip
        names = [f"{jobs[i][1].label} on walk {jobs[i][0].name}" for i in python]
        for i, r in zip(python, _in_processes(_python_job, py_jobs, names, workers,
                                              _warm_python_job), strict=True):  # fmt: skip
            out[i] = r
    assert all(r is not None for r in out)
    return out  # type: ignore[return-value]


def run_entries(
    entries: Sequence[Entry],
    suite: Suite,
    platform: Any = "ideal",
    rate_hz: float = DEFAULT_RATE_HZ,
    start: Start = START,
    progress: Callable[[str], None] | None = None,
    *,
    workers: int | None = None,
) -> list[RunRecord]:
    """Every entry on every walk of ``suite`` (a compiled entry: one batch call, or more for a
    long suite; a standalone law: one run per walk across ``workers`` processes, default one
    per core, 1 in this process); ``progress`` is called with a short message before each
    entry."""
    from cybercarpet.plant.profiles import load_platform

    profile = load_platform(platform)
    records: list[RunRecord] = []
    for entry in entries:
        if progress:
            progress(f"{entry.label} on {len(suite.walks)} walks")
        results = _run_jobs([(w, entry) for w in suite.walks], profile, rate_hz, start, workers)
        records += [RunRecord(entry.label, w.name, st, m)
                    for w, (st, m) in zip(suite.walks, results, strict=True)]  # fmt: skip
    return records


# --- tuning ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` did: the entry with the chosen gains, the objective of the defaults
    and of the choice (``(runs failed, mean cost)``) and every point it tried."""

    entry: Entry
    default_objective: tuple[int, float]
    objective: tuple[int, float]
    tried: tuple[tuple[tuple[tuple[str, float], ...], tuple[int, float]], ...]


def _objective(results: Sequence[tuple[str, dict[str, float]]]) -> tuple[int, float]:
    """The tuner's objective on a set of runs, compared lexicographically: first the number
    of runs that failed -- cut short (singular, diverged) or with the walker off the
    platform (``left_platform``): gains that buy comfort by losing the walker are no
    candidates --, then the mean cost."""
    failed = sum(st != "ok" for st, _ in results)
    costs = [m["cost"] for _, m in results]
    mean = float(np.mean(costs)) if costs and all(math.isfinite(c) for c in costs) else math.inf
    return failed, mean


def tune(
    entry: Entry,
    walks: Suite,
    platform: Any = "ideal",
    rate_hz: float = DEFAULT_RATE_HZ,
    start: Start = START,
    factors: Sequence[float] = TUNE_FACTORS,
    progress: Callable[[str], None] | None = None,
    *,
    workers: int | None = None,
) -> TuneResult:
    """Tune ``entry``'s gains for ``platform`` on ``walks`` (the tuning set,
    :func:`tuning_suite`): a deterministic coordinate search on a log-spaced grid.

    For each gain in turn (``k``, then ``K1``, ``K2``), the current gains with that gain
    multiplied by each of ``factors`` (:data:`TUNE_FACTORS`: ``2^(j/2)``, ``j = -6 .. 4``)
    run on every tuning walk, all in one batch; the point with the least objective
    (:func:`_objective`: runs failed, then mean cost) becomes the current one, the
    earlier one on a tie; if that is the grid's smallest or largest factor, the search goes
    on beyond it a factor ``2^(1/2)`` at a time while the objective improves (at most
    :data:`EXTEND_STEPS` steps).  One sweep over the gains.  The first factor is 1 (the
    current point), so the chosen objective is never worse than the defaults' on the tuning
    set.  A standalone law's runs go across ``workers`` processes (:func:`run_entries`).
    """
    from cybercarpet.plant.profiles import load_platform

    if not factors or float(factors[0]) != 1.0:
        raise BenchError("tune: the first factor must be 1.0 (the current point)")
    profile = load_platform(platform)
    current = dict(entry.gains)
    tried: list[tuple[tuple[tuple[str, float], ...], tuple[int, float]]] = []
    seen: dict[tuple[tuple[str, float], ...], tuple[int, float]] = {}
    best_obj: tuple[int, float] | None = None
    default_obj: tuple[int, float] | None = None
    for name, _ in entry.gains:
        if progress:
            progress(f"tuning {entry.law}: {name} on {len(walks.walks)} walks")
        points = [dict(current, **{name: current[name] * float(f)}) for f in factors]
        keys = [tuple((n, p[n]) for n, _ in entry.gains) for p in points]
        todo = [(p, key) for p, key in zip(points, keys, strict=True) if key not in seen]
        jobs = [(w, entry.with_gains(p)) for p, _ in todo for w in walks.walks]
        results = _run_jobs(jobs, profile, rate_hz, start, workers)
        n = len(walks.walks)
        for j, (_, key) in enumerate(todo):
            seen[key] = _objective(results[j * n : (j + 1) * n])
            tried.append((key, seen[key]))
        objs = [seen[k] for k in keys]
        if default_obj is None:
            default_obj = objs[0]
        fs = [float(f) for f in factors]
        base = current[name]
        # the best on the grid's edge: go on beyond it, a factor 2^(1/2) at a time, while
        # that improves (at most EXTEND_STEPS), so a tuned gain is not just the grid's end
        for _ in range(EXTEND_STEPS):
            i_best = min(range(len(objs)), key=lambda i: (objs[i], i))
            if fs[i_best] == min(fs):
                f_new = fs[i_best] / math.sqrt(2.0)
            elif fs[i_best] == max(fs):
                f_new = fs[i_best] * math.sqrt(2.0)
            else:
                break
            p_new = dict(current, **{name: base * f_new})
            key = tuple((n, p_new[n]) for n, _ in entry.gains)
            if key not in seen:
                jobs = [(w, entry.with_gains(p_new)) for w in walks.walks]
                seen[key] = _objective(_run_jobs(jobs, profile, rate_hz, start, workers))
                tried.append((key, seen[key]))
            points.append(p_new)
            objs.append(seen[key])
            fs.append(f_new)
            if seen[key] >= objs[i_best]:
                break
        i_best = min(range(len(objs)), key=lambda i: (objs[i], i))
        current = points[i_best]
        best_obj = objs[i_best]
    if best_obj is None or default_obj is None:  # a law without gains: nothing to tune
        raise BenchError(f"tune: the law {entry.law!r} has no gains to tune")
    return TuneResult(entry.with_gains(current), default_obj, best_obj, tuple(tried))


# --- the leaderboard -------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One leaderboard row: an entry's ``mean`` and ``worst`` (largest) of every figure
    over its runs, the status counts, its rank (1: best)."""

    rank: int
    entry: str
    level: str
    gains: str
    tuned: bool
    runs: int
    statuses: dict[str, int]
    mean: dict[str, float]
    worst: dict[str, float]

    @property
    def cut_short(self) -> int:
        return self.statuses.get("singular", 0) + self.statuses.get("diverged", 0)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"rank": self.rank, "entry": self.entry, "level": self.level,
                             "gains": self.gains, "tuned": self.tuned,
                             "runs": self.runs}  # fmt: skip
        d.update({f"n_{s}": self.statuses.get(s, 0) for s in STATUSES})
        for k in self.mean:
            d[f"mean_{k}"] = self.mean[k]
            d[f"worst_{k}"] = self.worst[k]
        return d


def _stat(values: list[float], fn: Callable[[np.ndarray], float]) -> float:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    return float(fn(a)) if a.size else math.nan


def leaderboard(records: Sequence[RunRecord], entries: Sequence[Entry]) -> list[Row]:
    """One :class:`Row` per entry (of ``entries``, matched to ``records`` by label), ranked:
    entries without a run cut short first, then by mean cost (module doc); a tie keeps the
    order of ``entries``.  Means and worsts are over the runs' finite values (booleans
    count as 0/1: the mean of ``left_safe_radius`` is the share of runs that left)."""
    by_label: dict[str, list[RunRecord]] = {e.label: [] for e in entries}
    for r in records:
        if r.entry not in by_label:
            raise BenchError(f"leaderboard: run of unknown entry {r.entry!r}")
        by_label[r.entry].append(r)
    rows = []
    for e in entries:
        runs = by_label[e.label]
        keys = list(dict.fromkeys(k for r in runs for k in r.metrics))
        statuses = {s: sum(r.status == s for r in runs) for s in STATUSES}
        mean = {k: _stat([float(r.metrics.get(k, math.nan)) for r in runs], np.mean)
                for k in keys}  # fmt: skip
        worst = {k: _stat([float(r.metrics.get(k, math.nan)) for r in runs], np.max)
                 for k in keys}  # fmt: skip
        rows.append(Row(0, e.label, e.level, e.gains_text, e.tuned, len(runs), statuses, mean,
                        worst))  # fmt: skip

    def key(i: int) -> tuple[bool, float, int]:
        cost = rows[i].mean.get("cost", math.nan)
        return rows[i].cut_short > 0, cost if math.isfinite(cost) else math.inf, i

    order = sorted(range(len(rows)), key=key)
    return [Row(rank + 1, *(getattr(rows[i], f) for f in (
        "entry", "level", "gains", "tuned", "runs", "statuses", "mean", "worst")))
        for rank, i in enumerate(order)]  # fmt: skip


#: The columns of the Markdown leaderboard: (header, row -> text).  The CSV has every figure.
def _fmt(v: float, digits: int = 3) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}"


def _statuses_text(row: Row) -> str:
    return " / ".join(str(row.statuses.get(s, 0)) for s in STATUSES)


MARKDOWN_COLUMNS: tuple[tuple[str, Callable[[Row], str]], ...] = (
    ("#", lambda r: str(r.rank)),
    ("controller", lambda r: r.entry),
    ("level", lambda r: r.level[:3] + "."),
    ("gains", lambda r: r.gains),
    ("cost mean / worst", lambda r: f"{_fmt(r.mean['cost'])} / {_fmt(r.worst['cost'])}"),
    ("cost / optimum mean / worst", lambda r: f"{_fmt(r.mean.get('cost_ratio', math.nan))} / "
                                              f"{_fmt(r.worst.get('cost_ratio', math.nan))}"),
    ("max R worst [m]", lambda r: _fmt(r.worst["max_radius"])),
    ("rms R [m]", lambda r: _fmt(r.mean["rms_radius"])),
    ("p95 a_app mean / worst [m/s²]",
     lambda r: f"{_fmt(r.mean['p95_apparent_accel'])} / {_fmt(r.worst['p95_apparent_accel'])}"),
    ("above perception [s]", lambda r: _fmt(r.mean["time_above_perception_s"])),
    ("limit active", lambda r: f"{100 * r.mean['limit_active_fraction']:.0f} %"
     if math.isfinite(r.mean["limit_active_fraction"]) else "-"),
    ("peak v, ω, a, η", lambda r: ", ".join(_fmt(r.worst[k], 2) for k, _ in PEAKS)),
    ("ok / left / singular / diverged", _statuses_text),
)  # fmt: skip


#: The column that only a benchmark with the optimum has.
RATIO_COLUMN = "cost / optimum mean / worst"


def leaderboard_markdown(rows: Sequence[Row]) -> str:
    """The leaderboard as a Markdown table (:data:`MARKDOWN_COLUMNS`; the
    :data:`RATIO_COLUMN` only if a run has a ``cost_ratio``, i.e. the optimum was run)."""
    ratio = any("cost_ratio" in r.mean for r in rows)
    cols = [(h, f) for h, f in MARKDOWN_COLUMNS if ratio or h != RATIO_COLUMN]
    lines = ["| " + " | ".join(h for h, _ in cols) + " |",
             "|" + "---|" * len(cols)]  # fmt: skip
    lines += ["| " + " | ".join(f(r) for _, f in cols) + " |" for r in rows]
    return "\n".join(lines)


def _csv_text(header: list[str], rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([_csv_cell(v) for v in row])
    return buf.getvalue()


def _csv_cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.10g}"
    return v


def leaderboard_csv(rows: Sequence[Row]) -> str:
    """The leaderboard as CSV: one row per entry, every mean and worst (``mean_KEY``,
    ``worst_KEY``) and the status counts (``n_STATUS``)."""
    dicts = [r.as_dict() for r in rows]
    header = list(dict.fromkeys(k for d in dicts for k in d))
    return _csv_text(header, [[d.get(k, "") for k in header] for d in dicts])


def detail_csv(records: Sequence[RunRecord], entries: Sequence[Entry]) -> str:
    """One row per run: entry, level, gains, walk, status and every figure."""
    by_label = {e.label: e for e in entries}
    keys = list(dict.fromkeys(k for r in records for k in r.metrics))
    header = ["entry", "level", "gains", "walk", "status", *keys]
    rows = [[r.entry, by_label[r.entry].level, by_label[r.entry].gains_text, r.walk, r.status,
             *(float(r.metrics.get(k, math.nan)) for k in keys)] for r in records]  # fmt: skip
    return _csv_text(header, rows)


# --- the offline optimum ----------------------------------------------------------------------

#: How many of the best controllers' runs on a walk warm-start the optimum there (IPOPT finds
#: local minima: issue 8 saw a cold start up to 25 % above a start from an MPC run).
OPTIMUM_WARM_STARTS = 3


@dataclass(frozen=True)
class OptimumRun:
    """The offline optimum on one walk: the solver's status, its time [s], its objective
    (``objective``, the solver's own value of the cost) and the entries whose runs
    warm-started it."""

    walk: str
    solver_status: str
    solve_time_s: float
    objective: float
    warm_starts: tuple[str, ...]


def _optimum_job(job: tuple[Walk, tuple[tuple[Entry, Any], ...], float, Any, Start, Any]
                 ) -> tuple[tuple[str, dict[str, float]], OptimumRun]:
    """The optimum on one walk, in a worker process: the warm-start entries are run again
    here with :func:`~cybercarpet.simulation.simulate` (deterministic: the record the bench
    measured, with every channel) and their ``data`` handed to ``solve``
    (:func:`cybercarpet.optimal.optimum.solve_walk` unless a test gives another)."""
    walk, warm, rate_hz, platform, start, solve = job
    kw: dict[str, Any] = {}
    if solve is None:  # written by another part of issue 8: looked up when first needed
        import importlib

        solve = importlib.import_module("cybercarpet.optimal.optimum").solve_walk
        # the yardstick: every start also solved on the fine grid (solve_walk's default
        # solves one, to stay within a minute; its local minima differ, docs/optimal.md)
        kw["fine_starts"] = None
    datas = []
    for entry, cls in warm:
        if cls is not None:
            _registry.FEEDBACK_LAWS.setdefault(entry.law, cls)
        datas.append(_simulate_one(walk, entry.controller(rate_hz, platform), platform,
                                   start).data)  # fmt: skip
    named = tuple((e.label, d) for (e, _), d in zip(warm, datas, strict=True))
    res = solve(walk.walker, platform, rate_hz=rate_hz, start=start, warm_starts=named, **kw)
    data = res.data
    x, y = np.asarray(data["x"], dtype=float), np.asarray(data["y"], dtype=float)
    max_radius = float(np.max(np.hypot(x, y))) if x.size else math.nan

    def peak(name: str) -> float:
        a = np.asarray(data[name], dtype=float) if name in data else np.zeros(0)
        return float(np.max(np.abs(a))) if a.size else math.nan

    peaks = {"peak_v": peak("v"), "peak_omega": peak("omega"), "peak_a": peak("a"),
             "peak_eta": peak("eta")}  # fmt: skip
    figures = _figures(data, False, False, max_radius, peaks)
    objective = float(getattr(res, "objective", res.cost))  # the solver's own value
    run = OptimumRun(walk.name, str(res.solver_status), float(res.solve_time_s), objective,
                     tuple(e.label for e, _ in warm))  # fmt: skip
    return figures, run


def _best_entries(records: Sequence[RunRecord], entries: Sequence[Entry], walk: str,
                  n: int) -> list[Entry]:
    """The ``n`` entries with the least cost on ``walk`` among the runs that ended ``ok``."""
    by_label = {e.label: e for e in entries}
    runs = [r for r in records if r.walk == walk and r.status == "ok"
            and math.isfinite(r.metrics.get("cost", math.nan))]  # fmt: skip
    runs.sort(key=lambda r: r.metrics["cost"])
    return [by_label[r.entry] for r in runs[:n]]


def run_optimum(
    suite: Suite,
    records: Sequence[RunRecord],
    entries: Sequence[Entry],
    platform: Any = "ideal",
    rate_hz: float = DEFAULT_RATE_HZ,
    start: Start = START,
    *,
    solve: Callable[..., Any] | None = None,
    warm_starts: int = OPTIMUM_WARM_STARTS,
    workers: int | None = None,
) -> tuple[list[RunRecord], list[OptimumRun]]:
    """The offline optimum on every walk of ``suite``, one walk per worker process, each
    warm-started from the runs of the ``warm_starts`` entries with the least cost on that
    walk (of ``records``).  ``solve(walker, platform, *, rate_hz, start, warm_starts)`` returns
    an object with ``cost``, ``solver_status``, ``solve_time_s`` and ``data`` (the simulator's
    channels); default :func:`cybercarpet.optimal.optimum.solve_walk`.  Its record's figures
    are measured from ``data`` as every controller's are (:func:`_figures`), so its ``cost``
    is the same formula on the same walk."""
    from cybercarpet.plant.profiles import load_platform

    profile = load_platform(platform)
    jobs = []
    for w in suite.walks:
        best = _best_entries(records, entries, w.name, warm_starts)
        warm = tuple((e, _spec_class(e) if e.standalone else None) for e in best)
        jobs.append((w, warm, float(rate_hz), profile, start, solve))
    names = [f"{OPTIMUM} on walk {w.name}" for w in suite.walks]
    out = _in_processes(_optimum_job, jobs, names, workers)
    recs = [RunRecord(OPTIMUM, w.name, st, m)
            for w, ((st, m), _) in zip(suite.walks, out, strict=True)]  # fmt: skip
    return recs, [run for _, run in out]


def with_cost_ratio(records: Sequence[RunRecord]) -> list[RunRecord]:
    """``records`` with the figure ``cost_ratio`` added to every run: its cost divided by the
    optimum's on the same walk (NaN where the walk has no optimum, or it is not > 0)."""
    best = {r.walk: r.metrics.get("cost", math.nan) for r in records if r.entry == OPTIMUM}
    out = []
    for r in records:
        ref = best.get(r.walk, math.nan)
        cost = r.metrics.get("cost", math.nan)
        ratio = cost / ref if math.isfinite(ref) and ref > 0 else math.nan
        out.append(RunRecord(r.entry, r.walk, r.status, {**r.metrics, "cost_ratio": ratio}))
    return out


# --- the whole benchmark ---------------------------------------------------------------------


@dataclass(frozen=True)
class BenchResult:
    """One benchmark: the suite, the platform, the entries (defaults and tuned), the runs,
    the ranked leaderboard, the tuning and the wall time."""

    suite: Suite
    platform: Any
    rate_hz: float
    start: Start
    entries: tuple[Entry, ...]
    records: tuple[RunRecord, ...]
    rows: tuple[Row, ...]
    tuning: tuple[TuneResult, ...]
    tuning_walks: tuple[str, ...]
    wall_s: float
    optimum: tuple[OptimumRun, ...] = ()

    def bounds_held(self) -> dict[str, bool]:
        """Per entry: whether no delivered ``|v|, |omega|, |a|, |eta|`` of any run exceeded
        the platform's bound (a relative 1e-9 for rounding)."""
        d = self.platform.drives
        bounds = {"peak_v": d.v_max_m_s, "peak_omega": d.omega_max_rad_s,
                  "peak_a": d.a_max_m_s2, "peak_eta": d.eta_max_rad_s2}  # fmt: skip
        return {r.entry: all(not (r.worst.get(k, 0.0) > b * (1 + 1e-9)) for k, b in
                             bounds.items()) for r in self.rows}  # fmt: skip

    def as_json(self) -> dict[str, Any]:
        """The leaderboard and how it was made, JSON-serialisable (``bench --json``)."""
        held = self.bounds_held()
        return _json_safe({
            "suite": self.suite.name,
            "walks": [w.name for w in self.suite.walks],
            "platform": self.platform.name,
            "rate_hz": self.rate_hz,
            "start": {"x_m": self.start.x_m, "y_m": self.start.y_m,
                      "theta_rad": self.start.theta_rad, "theta_w_rad": self.start.theta_w_rad},
            "ranking": "entries without a run cut short (singular, diverged) first, then by "
                       "mean cost",
            "leaderboard": [r.as_dict() | {"bounds_held": held[r.entry]} for r in self.rows],
            "tuning": {
                "walks": list(self.tuning_walks),
                "factors": list(TUNE_FACTORS),
                "entries": [{"entry": t.entry.label, "gains": dict(t.entry.gains),
                             "default_runs_failed": t.default_objective[0],
                             "default_mean_cost": t.default_objective[1],
                             "runs_failed": t.objective[0], "mean_cost": t.objective[1],
                             "points_tried": len(t.tried)} for t in self.tuning],
            },
            "optimum": [{"walk": o.walk, "solver_status": o.solver_status,
                         "solve_time_s": o.solve_time_s, "objective": o.objective,
                         "warm_starts": list(o.warm_starts)} for o in self.optimum],
            "wall_s": self.wall_s,
        })  # fmt: skip


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return _json_safe(v.item())
    return v


def planned_steps(laws: Sequence[str] | None = None, tune_gains: bool = True,
                  optimum: bool = False) -> int:
    """How many times :func:`run_bench` calls ``progress``: one per gain of each tuned law
    (a tuning sweep), one per entry run on the suite, one for the optimum."""
    defaults = default_entries(laws)
    tuned = [e for e in defaults if e.gains] if tune_gains else []
    return sum(len(e.gains) for e in tuned) + len(defaults) + len(tuned) + int(optimum)


def run_bench(
    suite: Suite,
    laws: Sequence[str] | None = None,
    platform: Any = "ideal",
    rate_hz: float = DEFAULT_RATE_HZ,
    *,
    tune_gains: bool = True,
    tuning: Suite | None = None,
    start: Start = START,
    progress: Callable[[str], None] | None = None,
    optimum: bool = False,
    solve_optimum: Callable[..., Any] | None = None,
    warm_starts: int = OPTIMUM_WARM_STARTS,
    workers: int | None = None,
) -> BenchResult:
    """The benchmark: every law of ``laws`` (default all) at its defaults and, with
    ``tune_gains``, tuned on ``tuning`` (default :func:`tuning_suite`) for ``platform``;
    every entry on every walk of ``suite``; the leaderboard.  ``progress`` is called before
    each batch of work.  Standalone laws run across ``workers`` processes (default: one per
    core).

    With ``optimum``, the offline optimum on every walk (:func:`run_optimum`, solved by
    ``solve_optimum``, default :func:`cybercarpet.optimal.optimum.solve_walk`, warm-started
    from the ``warm_starts`` best runs on the walk) joins the leaderboard as the row
    :data:`OPTIMUM`, and every run gains the figure ``cost_ratio``, its cost over the
    optimum's on the same walk (:func:`with_cost_ratio`): the leaderboard's "cost / optimum"
    column gives its mean and worst over the walks."""
    from cybercarpet.plant.profiles import load_platform

    t0 = time.perf_counter()
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise BenchError(f"rate must be a finite number of Hz > 0, got {rate_hz!r}")
    profile = load_platform(platform)
    defaults = default_entries(laws)
    tuned: list[TuneResult] = []
    tuning_walks: tuple[str, ...] = ()
    if tune_gains and any(e.gains for e in defaults):
        tuning = tuning if tuning is not None else tuning_suite()
        tuning_walks = tuple(w.name for w in tuning.walks)
        tuned = [tune(e, tuning, profile, rate_hz, start, progress=progress, workers=workers)
                 for e in defaults if e.gains]  # fmt: skip
    entries: list[Entry] = []
    for e in defaults:
        entries.append(e)
        entries += [t.entry for t in tuned if t.entry.law == e.law]
    records = run_entries(entries, suite, profile, rate_hz, start, progress, workers=workers)
    optimum_runs: list[OptimumRun] = []
    if optimum:
        if progress:
            progress(f"{OPTIMUM} on {len(suite.walks)} walks")
        opt_records, optimum_runs = run_optimum(
            suite, records, entries, profile, rate_hz, start, solve=solve_optimum,
            warm_starts=warm_starts, workers=workers,
        )  # fmt: skip
        records = with_cost_ratio([*records, *opt_records])
        entries.append(Entry(OPTIMUM, "offline"))
    rows = leaderboard(records, entries)
    return BenchResult(suite, profile, float(rate_hz), start, tuple(entries), tuple(records),
                       tuple(rows), tuple(tuned), tuning_walks,
                       time.perf_counter() - t0, tuple(optimum_runs))  # fmt: skip


# --- outputs ---------------------------------------------------------------------------------


def pareto_figure(result: BenchResult) -> Any:
    """p95 apparent acceleration against max radius, one point per entry and walk, a colour
    per law (filled: tuned; open: defaults), circles at velocity level and triangles at
    acceleration level; runs cut short are crossed; runs beyond twice the platform's radius
    are drawn at the axis' end as ``>``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 5.2))
    ax = fig.add_subplot()
    laws = list(dict.fromkeys(e.law for e in result.entries))
    palette = [f"C{i}" for i in range(10)] + ["black", "olive", "navy", "teal"]
    colour = {law: palette[i % len(palette)] for i, law in enumerate(laws)}
    by_label: dict[str, list[RunRecord]] = {}
    for r in result.records:
        by_label.setdefault(r.entry, []).append(r)
    points = []
    for e in result.entries:
        runs = by_label.get(e.label, [])
        xs = np.array([r.metrics["max_radius"] for r in runs], dtype=float)
        ys = np.array([r.metrics.get("p95_apparent_accel", math.nan) for r in runs], dtype=float)
        short = np.array([r.status in ("singular", "diverged") for r in runs], dtype=bool)
        points.append((e, xs, ys, short))
    finite = np.concatenate([ys[np.isfinite(ys)] for _, _, ys, _ in points] or [np.zeros(0)])
    positive = finite[finite > 0]
    log = positive.size > 0 and positive.max() / positive.min() > 30
    floor = max(float(positive.min()) if positive.size else 1.0, 1e-3) / 2 if log else 0.0
    # the radius axis ends at twice the platform's edge: a walker far beyond it (no control)
    # would squash every controller that keeps him on; such runs sit at the axis' end as ">"
    x_end = 2.0 * BOUNDARY_M
    beyond = 0
    for e, xs, ys, short in points:
        ok = np.isfinite(xs) & np.isfinite(ys)
        ys = np.maximum(ys, floor)  # on a log axis a run that felt nothing sits at the floor
        far = ok & (xs > x_end)
        beyond += int(far.sum())
        if np.any(far):
            ax.scatter(np.full(int(far.sum()), x_end), ys[far], s=26, marker=">",
                       color=colour[e.law], clip_on=False)  # fmt: skip
        ok &= ~far
        marker = "o" if e.level == "velocity" else "^"
        c = colour[e.law]
        face = c if e.tuned else "none"
        ax.scatter(xs[ok & ~short], ys[ok & ~short], s=22, marker=marker, facecolors=face,
                   edgecolors=c, linewidths=1.0, label=f"{e.label}: {e.gains_text}")  # fmt: skip
        if np.any(ok & short):
            ax.scatter(xs[ok & short], ys[ok & short], s=28, marker="x", color=c,
                       label=f"{e.label}: run cut short")  # fmt: skip
    ax.axvline(BOUNDARY_M, ls=":", color="0.4", lw=1.0, label=f"platform edge {BOUNDARY_M:g} m")
    if log:
        ax.set_yscale("log")
        ax.axhline(floor, ls="--", color="0.7", lw=0.8,
                   label=f"floor {floor:.2g} m/s² (runs that felt less)")  # fmt: skip
    ax.set_xlim(0.0, x_end)
    ax.set_xlabel("max radius R [m]" + (f" ({beyond} runs beyond {x_end:g} m drawn at the end "
                                        "as >)" if beyond else ""))
    ax.set_ylabel("p95 apparent acceleration [m/s²]")
    ax.set_title(f"{result.suite.name} suite, {result.platform.name} platform, "
                 f"{result.rate_hz:g} Hz: one point per controller and walk", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)
    return fig


def markdown_report(result: BenchResult) -> str:
    """``leaderboard.md``: what was run, the table and the tuning."""
    held = result.bounds_held()
    bounded = result.platform.drives.bounded
    lines = [
        f"# Leaderboard: {result.suite.name} suite, {result.platform.name} platform",
        "",
        f"{len(result.suite.walks)} walks ({result.suite.duration_s:.0f} s of walking per "
        f"controller), {len(result.entries)} controller entries, {result.rate_hz:g} Hz, start "
        f"(x, y, theta, theta_w) = ({result.start.x_m:g}, {result.start.y_m:g}, "
        f"{result.start.theta_rad:g}, {result.start.theta_w_rad:g}); ranked by mean cost (an "
        f"entry with a run cut short ranks last); {result.wall_s:.1f} s wall time.",
        "",
        leaderboard_markdown(result.rows),
        "",
    ]
    if bounded:
        bad = [e for e, ok in held.items() if not ok]
        lines += ["Delivered |v|, |ω|, |a|, |η| within the platform's bounds in every run: "
                  + ("yes, for every entry." if not bad else f"NO for {', '.join(bad)}."), ""]
    if result.optimum:
        times = [o.solve_time_s for o in result.optimum]
        statuses = sorted({o.solver_status for o in result.optimum})
        lines += [f"Row {OPTIMUM}: the offline optimum (full knowledge of each walk, the "
                  f"platform's bounds, the same cost), warm-started on each walk from the "
                  f"{OPTIMUM_WARM_STARTS} runs of least cost; solver status "
                  f"{', '.join(statuses)}; solve time {min(times):.3g}-{max(times):.3g} s. "
                  "\"cost / optimum\": each run's cost over the optimum's on the same walk, "
                  "mean and worst over the walks.", ""]
    if result.tuning:
        lines += [f"Tuned on {', '.join(result.tuning_walks)}: coordinate search over "
                  f"factors {', '.join(f'{f:.3g}' for f in TUNE_FACTORS)} of each gain (beyond "
                  f"the edge in steps of 2^(1/2) while that improves).", ""]
        lines += [f"- {t.entry.label}: {t.entry.gains_text}; tuning-set mean cost "
                  f"{_fmt(t.default_objective[1], 4)} -> {_fmt(t.objective[1], 4)}, runs failed "
                  f"{t.default_objective[0]} -> {t.objective[0]}" for t in result.tuning]
    return "\n".join(lines) + "\n"


#: The files :func:`write_outputs` writes.
OUTPUT_FILES = ("leaderboard.md", "leaderboard.csv", "runs.csv", "bench.json", "pareto.png")


def write_outputs(result: BenchResult, out_dir: Path | str) -> list[Path]:
    """Write :data:`OUTPUT_FILES` into ``out_dir``, each atomically (a failure leaves no
    half-written file); returns their paths."""
    from cybercarpet.plotting import save

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    texts = {
        "leaderboard.md": markdown_report(result),
        "leaderboard.csv": leaderboard_csv(result.rows),
        "runs.csv": detail_csv(result.records, result.entries),
        "bench.json": json.dumps(result.as_json(), indent=2) + "\n",
    }
    written = []
    for name, text in texts.items():
        with atomic_open(out / name, newline="") as fh:
            fh.write(text)
        written.append(out / name)
    written.append(save(pareto_figure(result), out / "pareto.png"))
    return written
