"""The study file: what a parameter study runs, read from TOML and expanded into runs.

A study is the cartesian product of its walks, its controller configurations, its platform
profiles, its sensing settings and its tracker seeds; docs/studies.md gives the format with
an example (``examples/study.toml``)::

    [study]
    name = "smooth gains"      # a label (default: the file's stem)
    seed = 1                   # the study's seed: every run's tracker seed derives from it
    rate_hz = 250              # control rate of every run [Hz] (default 250, the benchmark's)
    duration_s = 20            # cut every walk to at most this long (default: whole walks)
    chunk_runs = 64            # runs per chunk, the unit of work and of resuming (default:
                               # about 2000 simulated seconds, 60 for a standalone law)

    [walks]
    scenarios = ["explore", "sudden_*"]   # scenario names or glob patterns over them
    suites = ["papers"]                   # "papers" and/or "realistic" (the benchmark's)
    files = ["walks/*.csv"]               # recorded paths: files or globs, relative to this file
    seeds = 2                             # instances of each human-gait scenario: 0 .. n-1,
                                          # or a list of seeds

    [[controllers]]            # one table per law; a parameter is
    law = "smooth"
    k = [0.5, 1, 2]                                   # a list of values (a grid axis)
    k_w = { grid = [2, 20], num = 3, scale = "log" }  # a range on a grid (num points)

    [[controllers]]
    law = "backstepping"                              # an acceleration law: k, K1, K2
    sample = { method = "sobol", n = 8, seed = 3 }    # "sobol", "lhs" or "random"
    K1 = { range = [1, 20], scale = "log" }           # sampled in the range
    K2 = 4.0                                          # a single value

    [platforms]
    profiles = ["prototype"]   # names or .toml profile files (default: ["prototype"])

    [sensing]
    seeds = 3                  # tracker seeds per walk (default 1)
    latency_s = [0.01, 0.03]   # any tracker field of a profile: a value or a list (grid)

Grid axes of one controller table combine as a cartesian product; sampled parameters give
``sample.n`` points (``scipy.stats.qmc``: scrambled Sobol, Latin hypercube, or uniform random,
seeded); a table with both gives every grid point with every sample.

Every error is a :class:`StudyError` naming the file, the line and the key.
"""

from __future__ import annotations

import fnmatch
import functools
import glob
import hashlib
import itertools
import json
import math
import re
import tomllib
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ControllerConfig",
    "RunSpec",
    "Study",
    "StudyError",
    "WalkSpec",
    "load_study",
    "parse_study",
]

#: Defaults of the ``[study]`` table.
DEFAULT_RATE_HZ = 250.0
#: Simulated seconds per chunk when the file does not say (``chunk_runs``): about a second
#: of work for a compiled law on one core, a minute for a standalone one (the MPC runs
#: near real time), so that a chunk in flight is little to lose and chunks spread well.
CHUNK_SIMULATED_S = 2000.0
CHUNK_SIMULATED_S_STANDALONE = 60.0
#: At most this many runs per chunk by default.
MAX_CHUNK_RUNS = 1000
DEFAULT_PROFILES = ("prototype",)
#: Largest number of runs a study may expand to (a guard against a typo in a grid).
MAX_RUNS = 10_000_000
SAMPLE_METHODS = ("sobol", "lhs", "random")
SCALES = ("linear", "log")

_TABLES = {
    "study": {"name", "seed", "rate_hz", "duration_s", "chunk_runs"},
    "walks": {"scenarios", "suites", "files", "seeds"},
    "platforms": {"profiles"},
}
#: Controller-table keys that are not parameters.
_CONTROLLER_KEYS = {"law", "sample"}
#: Parameters every composable (paper) law takes besides its own fields: the observer (14)-(15)
#: gain and the feedforward (13) bound of paper 1.
_COMPOSABLE_EXTRA = ("k_w", "wf_max_rad_s")
#: The parameters of an acceleration law of paper 2 (on the smooth law): its base gain and
#: the gains K1, K2 of (25)/(31).
_ACCELERATION_PARAMS = ("k", "K1", "K2")


class StudyError(ValueError):
    """A study file that cannot be run; the message names the file, the line and the key."""


# --- locating a key in the file, for messages -----------------------------------------------

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")


def _line_of(text: str, table: str, index: int | None, key: str | None) -> int | None:
    """The line number (1-based) of ``key`` in table ``table`` (the ``index``-th of an array
    of tables), or of the table's header when ``key`` is None or not found; None if the
    table is not in the file (a default)."""
    current: tuple[str, int] | None = None
    counts: dict[str, int] = {}
    header_line = None
    for n, line in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(line)
        if m:
            name = m.group(2).strip().strip("\"'")
            i = counts.get(name, -1) + 1 if m.group(1) == "[[" else 0
            counts[name] = i
            current = (name, i)
            if current == (table, index or 0):
                header_line = n
            continue
        if current == (table, index or 0) and key is not None:
            k = _KEY.match(line)
            if k and k.group(1).strip('"') == key:
                return n
    return header_line


def _top_level_line(text: str, key: str) -> int | None:
    """The line of ``key = ...`` before the file's first table header."""
    for n, line in enumerate(text.splitlines(), start=1):
        if _HEADER.match(line):
            return None
        k = _KEY.match(line)
        if k and k.group(1).strip('"') == key:
            return n
    return None


@dataclass(frozen=True)
class _Where:
    """Where in the study file a value sits, for :meth:`error`."""

    path: str
    text: str
    table: str
    index: int | None = None

    def name(self, key: str | None) -> str:
        t = self.table if self.index is None else f"{self.table}[{self.index}]"
        return t if key is None else f"{t}.{key}"

    def error(self, key: str | None, message: str) -> StudyError:
        line = _line_of(self.text, self.table, self.index, key)
        at = f", line {line}" if line is not None else ""
        return StudyError(f"{self.path}{at}: {self.name(key)}: {message}")


def _number(where: _Where, key: str, v: object, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise where.error(key, f"must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise where.error(key, f"must be > 0, got {v!r}")
    return float(v)


def _strings(where: _Where, key: str, v: object) -> list[str]:
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not all(isinstance(s, str) and s for s in items):
        raise where.error(key, f"must be a string or a list of strings, got {v!r}")
    return list(items)


# --- the parts of a study --------------------------------------------------------------------


@dataclass(frozen=True)
class WalkSpec:
    """One walk of the study: a scenario (``scenario``, its instance ``seed`` for a human-gait
    one, None for a scripted one) or a recorded path ``file`` (resolved path), cut to
    ``duration_s`` if given.  ``name`` labels it in the dataset.  A recorded walk carries its
    walker, read where the study file was read (``recorded``), so that a worker on another
    machine needs no copy of the file."""

    name: str
    scenario: str
    seed: int | None = None
    file: str | None = None
    #: a recorded file's content hash (so that a changed file is another walk)
    digest: str | None = None
    recorded: Any = field(default=None, compare=False, repr=False, hash=False)

    def walker(self, duration_s: float | None) -> Any:
        """The :class:`~cybercarpet.walker.Walker` of this walk, kept for the process's later
        calls (a human-gait walk takes tens of milliseconds to build, as long as hundreds of
        short runs)."""
        return _walker(self, duration_s)

    def _build(self, duration_s: float | None) -> Any:
        from cybercarpet.scenarios import get_scenario, load_path_csv

        if self.file is not None:
            w = self.recorded if self.recorded is not None else load_path_csv(self.file)
        else:
            w = get_scenario(self.scenario, seed=self.seed or 0)
        if duration_s is not None and duration_s < w.duration_s:
            w = type(w)(w.name, w.table, float(duration_s), w.description)
        return w


@functools.lru_cache(maxsize=512)
def _walker(walk: WalkSpec, duration_s: float | None) -> Any:
    return walk._build(duration_s)


@dataclass(frozen=True)
class ControllerConfig:
    """One controller configuration: ``law`` with the parameters ``params`` (name, value),
    the rest at the law's defaults."""

    law: str
    params: tuple[tuple[str, float], ...] = ()

    @property
    def label(self) -> str:
        given = " ".join(f"{n}={v:.4g}" for n, v in self.params)
        return f"{self.law} {given}" if given else self.law

    @property
    def standalone(self) -> bool:
        """True for a law numba cannot host (it runs as one ``simulate`` per run)."""
        from cybercarpet.control import registry

        cls = registry.FEEDBACK_LAWS.get(self.law)
        return cls is not None and bool(cls.standalone())

    def build(self, rate_hz: float, platform: Any = None) -> Any:
        """The controller (:func:`cybercarpet.control.controller_from_names`): an acceleration
        law of paper 2 on the smooth law with ``k``, ``K1``, ``K2``; a paper law at velocity
        level with its fields, ``k_w`` and ``wf_max_rad_s``, and its default dead zone; a
        standalone law with its fields, respecting ``platform``'s bounds by design."""
        from cybercarpet.control import registry
        from cybercarpet.control.controllers import controller_from_names

        p = dict(self.params)
        if self.law in registry.ACCELERATION_LAWS:
            base = registry.acceleration_bases()[0]
            return controller_from_names(
                base, rate_hz=rate_hz, k=p.get("k"), level="acceleration", accel_law=self.law,
                K=(p.get("K1"), p.get("K2")), k_w=p.get("k_w"),
                wf_max_rad_s=p.get("wf_max_rad_s"),
            )  # fmt: skip
        cls = registry.feedback_law(self.law)
        if not cls.composable:
            return controller_from_names(self.law, rate_hz=rate_hz, platform=platform,
                                         params=p)  # fmt: skip
        k_w, wf_max = p.pop("k_w", None), p.pop("wf_max_rad_s", None)
        return controller_from_names(self.law, rate_hz=rate_hz, deadzone=cls.default_deadzone_m,
                                     params=p, k_w=k_w, wf_max_rad_s=wf_max)  # fmt: skip


def _parameters_of(law: str) -> tuple[str, ...]:
    """The parameter names a controller table of ``law`` may set."""
    from cybercarpet.control import registry

    if law in registry.ACCELERATION_LAWS:
        return (*_ACCELERATION_PARAMS, *_COMPOSABLE_EXTRA)
    cls = registry.feedback_law(law)
    own = tuple(n for n in registry.law_fields(law)
                if n not in ("name", "help", "equation", "kernel_id", "composable", "level",
                             "tunable"))  # fmt: skip
    return (*own, *_COMPOSABLE_EXTRA) if cls.composable else own


def default_params(law: str) -> dict[str, float]:
    """The default value of every numeric parameter a controller table of ``law`` may set
    (:func:`_parameters_of`): the law's own, and the feedforward (13) and observer (14)-(15)
    defaults for a paper law."""
    from cybercarpet.control import registry
    from cybercarpet.control.specs import Feedforward

    out: dict[str, float] = {}
    extra = {"k_w": Feedforward().k_w, "wf_max_rad_s": Feedforward().wf_max_rad_s}
    if law in registry.ACCELERATION_LAWS:
        base = registry.feedback_law(registry.acceleration_bases()[0])()
        k1, k2 = registry.acceleration_law(law)().K
        out.update({"k": float(base.k), "K1": float(k1), "K2": float(k2)})
        out.update(extra)
        return out
    spec = registry.feedback_law(law)()
    for n in _parameters_of(law):
        v = extra[n] if n in extra else getattr(spec, n, None)
        if isinstance(v, int | float) and not isinstance(v, bool):
            out[n] = float(v)
    return out


@dataclass(frozen=True)
class RunSpec:
    """One run of a study, in its expansion order ``run``: everything that makes it, as plain
    picklable data (the walk is rebuilt where the run runs)."""

    run: int
    walk: WalkSpec
    controller: ControllerConfig
    profile: str
    sensing: tuple[tuple[str, float], ...]
    rep: int
    sensing_seed: int


@dataclass(frozen=True)
class Study:
    """A parsed, validated study (:func:`load_study`).  ``runs()`` expands it, in a fixed
    order; ``spec_hash`` identifies what it computes (not how the file is written), so that
    a folder of results is never mixed with another study's."""

    name: str
    seed: int
    rate_hz: float
    duration_s: float | None
    chunk_runs: int | None
    walks: tuple[WalkSpec, ...]
    controllers: tuple[ControllerConfig, ...]
    profiles: tuple[str, ...]
    sensing: tuple[tuple[tuple[str, float], ...], ...]
    seeds: int
    source: str = field(default="", compare=False, repr=False)
    file_digests: tuple[tuple[str, str], ...] = field(default=(), repr=False)
    #: the ``[[controllers]]`` tables as read (the tuner's search spaces)
    tables: tuple[dict[str, Any], ...] = field(default=(), compare=False, repr=False,
                                               hash=False)

    @property
    def n_runs(self) -> int:
        return (len(self.walks) * len(self.controllers) * len(self.profiles)
                * len(self.sensing) * self.seeds)  # fmt: skip

    @property
    def param_names(self) -> tuple[str, ...]:
        """Every parameter set anywhere in the study, in order of first appearance."""
        seen: dict[str, None] = {}
        for c in self.controllers:
            for n, _ in c.params:
                seen.setdefault(n, None)
        return tuple(seen)

    @property
    def sensing_names(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for s in self.sensing:
            for n, _ in s:
                seen.setdefault(n, None)
        return tuple(seen)

    def canonical(self) -> dict[str, Any]:
        """What the study computes, as plain data (the basis of :attr:`spec_hash`)."""
        return {
            "seed": self.seed, "rate_hz": self.rate_hz, "duration_s": self.duration_s,
            "chunk_runs": self.chunk_runs,
            "walks": [[w.name, w.scenario, w.seed] for w in self.walks],
            "files": [list(d) for d in self.file_digests],
            "controllers": [[c.law, [list(p) for p in c.params]] for c in self.controllers],
            "profiles": list(self.profiles),
            "sensing": [[list(p) for p in s] for s in self.sensing], "seeds": self.seeds,
        }  # fmt: skip

    @property
    def spec_hash(self) -> str:
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def chunk_limit(self, standalone: bool) -> int:
        """Runs per chunk: ``chunk_runs`` if the file gives it, else about
        :data:`CHUNK_SIMULATED_S` (:data:`CHUNK_SIMULATED_S_STANDALONE` for a standalone law)
        of simulated time, at most :data:`MAX_CHUNK_RUNS` runs."""
        if self.chunk_runs is not None:
            return self.chunk_runs
        longest = max(w.walker(self.duration_s).duration_s for w in self.walks)
        target = CHUNK_SIMULATED_S_STANDALONE if standalone else CHUNK_SIMULATED_S
        return max(1, min(MAX_CHUNK_RUNS, int(target // longest)))

    def sensing_seed(self, walk: WalkSpec, rep: int) -> int:
        """The tracker's seed of repetition ``rep`` on ``walk``: derived from the study's seed,
        the walk's name and ``rep`` only (numpy's SeedSequence), so every controller, profile
        and sensing setting meets the same tracker errors on the same walk (common random
        numbers), and a run's seed does not depend on where or in which order it runs."""
        ss = np.random.SeedSequence([self.seed, zlib.crc32(walk.name.encode()), rep])
        return int(ss.generate_state(1, dtype=np.uint32)[0])

    def runs(self) -> list[RunSpec]:
        """Every run, in order: profile, sensing setting, controller, walk, repetition (the
        innermost varies fastest), so that consecutive runs share a platform and a law and
        chunk well."""
        out: list[RunSpec] = []
        seeds = {(w.name, r): self.sensing_seed(w, r) for w in self.walks
                 for r in range(self.seeds)}  # fmt: skip
        for profile, sensing, ctrl, walk, rep in itertools.product(
            self.profiles, self.sensing, self.controllers, self.walks, range(self.seeds)
        ):
            out.append(RunSpec(len(out), walk, ctrl, profile, sensing, rep,
                               seeds[(walk.name, rep)]))  # fmt: skip
        return out

    def platform(self, profile: str, sensing: Sequence[tuple[str, float]]) -> Any:
        """The :class:`~cybercarpet.plant.profiles.PlatformProfile` ``profile`` with the
        tracker fields ``sensing`` set."""
        from cybercarpet.plant.profiles import load_platform

        base = load_platform(profile)
        if not sensing:
            return base
        s = replace(base.sensing, **{n: _field_value(base.sensing, n, v) for n, v in sensing})
        label = ",".join(f"{n}={v:g}" for n, v in sensing)
        return replace(base, name=f"{base.name}[{label}]", sensing=s)


def _field_value(obj: Any, name: str, v: float) -> Any:
    """``v`` in the type of ``obj``'s field ``name`` (an int field stays an int)."""
    current = getattr(obj, name)
    if isinstance(current, int) and not isinstance(current, bool) and float(v).is_integer():
        return int(v)
    return v


# --- parsing ---------------------------------------------------------------------------------


def _values(where: _Where, key: str, v: object) -> tuple[list[float] | None, Any]:
    """A parameter's value: ``(grid values, None)`` for a number, a list or a grid range;
    ``(None, (lo, hi, scale))`` for a sampled range."""
    if isinstance(v, list):
        if not v:
            raise where.error(key, "an empty list gives no runs")
        return [_number(where, key, x) for x in v], None
    if isinstance(v, dict):
        allowed = {"grid", "num", "range", "scale"}
        unknown = sorted(set(v) - allowed)
        if unknown:
            raise where.error(key, f"unknown key {unknown[0]!r} in a range; valid keys: "
                                   f"{', '.join(sorted(allowed))}")  # fmt: skip
        scale = v.get("scale", "linear")
        if scale not in SCALES:
            raise where.error(key, f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
        if ("grid" in v) == ("range" in v):
            raise where.error(key, "give either grid = [lo, hi] with num, or range = [lo, hi] "
                                   "(sampled; needs the table's sample)")  # fmt: skip
        bounds = v.get("grid", v.get("range"))
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise where.error(key, f"the range must be [lo, hi], got {bounds!r}")
        lo, hi = (_number(where, key, b) for b in bounds)
        if not lo < hi:
            raise where.error(key, f"the range needs lo < hi, got [{lo:g}, {hi:g}]")
        if scale == "log" and lo <= 0:
            raise where.error(key, f"a log scale needs lo > 0, got {lo:g}")
        if "range" in v:
            if "num" in v:
                raise where.error(key, "num belongs to a grid; a sampled range takes its "
                                       "count from the table's sample.n")  # fmt: skip
            return None, (lo, hi, scale)
        num = v.get("num")
        if isinstance(num, bool) or not isinstance(num, int) or num < 2:
            raise where.error(key, f"a grid needs num, an integer >= 2, got {num!r}")
        pts = np.geomspace(lo, hi, num) if scale == "log" else np.linspace(lo, hi, num)
        return [float(x) for x in pts], None
    return [_number(where, key, v)], None


def _sample(where: _Where, spec: object, ranges: Mapping[str, tuple[float, float, str]]
            ) -> list[dict[str, float]]:  # fmt: skip
    """The sampled points of a controller table (``sample = {method, n, seed}``)."""
    from scipy.stats import qmc

    if not isinstance(spec, dict):
        raise where.error("sample", f"must be a table {{method, n, seed}}, got {spec!r}")
    unknown = sorted(set(spec) - {"method", "n", "seed"})
    if unknown:
        raise where.error("sample", f"unknown key {unknown[0]!r}; valid keys: method, n, seed")
    method = spec.get("method", "sobol")
    if method not in SAMPLE_METHODS:
        raise where.error("sample", f"method must be one of {', '.join(SAMPLE_METHODS)}, "
                                    f"got {method!r}")  # fmt: skip
    n = spec.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise where.error("sample", f"n must be an integer >= 1, got {n!r}")
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise where.error("sample", f"seed must be an integer >= 0, got {seed!r}")
    if not ranges:
        raise where.error("sample", "no parameter of this table is a range = [lo, hi] to "
                                    "sample")  # fmt: skip
    names = list(ranges)
    d = len(names)
    if method == "sobol":  # scrambled Sobol' (Owen): any n, balance is best at powers of 2
        u = qmc.Sobol(d, scramble=True, seed=seed).random(n)
    elif method == "lhs":
        u = qmc.LatinHypercube(d, seed=seed).random(n)
    else:
        u = np.random.default_rng(seed).random((n, d))
    points = []
    for row in u:
        p = {}
        for name, x in zip(names, row, strict=True):
            lo, hi, scale = ranges[name]
            p[name] = (float(math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))))
                       if scale == "log" else float(lo + x * (hi - lo)))  # fmt: skip
        points.append(p)
    return points


def _controllers(path: str, text: str, tables: object, tuning: bool = False
                 ) -> list[ControllerConfig]:  # fmt: skip
    from cybercarpet.control import registry

    if tables is None:
        raise StudyError(f"{path}: no [[controllers]] table: a study needs at least one law")
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise StudyError(f"{path}: controllers must be an array of tables [[controllers]]")
    out: list[ControllerConfig] = []
    laws = (*registry.FEEDBACK_LAWS, *registry.ACCELERATION_LAWS)
    for i, t in enumerate(tables):
        where = _Where(path, text, "controllers", i)
        law = t.get("law")
        if law not in laws:
            raise where.error("law", f"unknown law {law!r}; choose one of {', '.join(laws)}")
        allowed = _parameters_of(law)
        grid: dict[str, list[float]] = {}
        ranges: dict[str, tuple[float, float, str]] = {}
        for key, v in t.items():
            if key in _CONTROLLER_KEYS:
                continue
            if key not in allowed:
                raise where.error(key, f"the law {law} has no parameter {key!r}; its "
                                       f"parameters are {', '.join(allowed) or 'none'}")
            values, rng = _values(where, key, v)
            if values is not None:
                grid[key] = values
            else:
                ranges[key] = rng
        if ranges and "sample" not in t and not tuning:
            raise where.error(next(iter(ranges)), "a range = [lo, hi] is sampled: add "
                                                  "sample = {method, n, seed} to the table")
        if "sample" in t:
            samples = _sample(where, t["sample"], ranges)
        elif ranges:  # tuning searches the range: both ends must make a controller
            samples = [{n: r[0] for n, r in ranges.items()}, {n: r[1] for n, r in ranges.items()}]
        else:
            samples = [{}]
        names = list(grid)
        for combo in itertools.product(*(grid[n] for n in names)):
            for s in samples:
                p = dict(zip(names, combo, strict=True)) | s
                cfg = ControllerConfig(law, tuple((n, float(p[n])) for n in t
                                                  if n in p))  # fmt: skip
                try:  # a bad value fails here, named, not in a worker an hour later
                    cfg.build(DEFAULT_RATE_HZ)
                except (TypeError, ValueError) as e:
                    raise where.error(None, f"{cfg.label}: {e}") from None
                out.append(cfg)
    return out


def _walks(path: str, text: str, table: dict[str, Any], base_dir: Path
           ) -> tuple[list[WalkSpec], list[tuple[str, str]]]:  # fmt: skip
    from cybercarpet.analysis.bench import SUITES, paper_scenarios, realistic_scenarios
    from cybercarpet.scenarios import ALL_SCENARIOS

    where = _Where(path, text, "walks")
    realistic = set(realistic_scenarios())
    seeds_v = table.get("seeds", 1)
    if isinstance(seeds_v, list):
        if not seeds_v or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                  for s in seeds_v):  # fmt: skip
            raise where.error("seeds", f"must be a list of integers >= 0, got {seeds_v!r}")
        walk_seeds = list(dict.fromkeys(seeds_v))
    elif isinstance(seeds_v, int) and not isinstance(seeds_v, bool) and seeds_v >= 1:
        walk_seeds = list(range(seeds_v))
    else:
        raise where.error("seeds", f"must be an integer >= 1 or a list of seeds, got {seeds_v!r}")
    names: dict[str, None] = {}
    for pattern in _strings(where, "scenarios", table.get("scenarios", [])):
        hits = [n for n in ALL_SCENARIOS if fnmatch.fnmatchcase(n, pattern)]
        if not hits:
            raise where.error("scenarios", f"{pattern!r} matches no scenario; scenarios: "
                                           f"{', '.join(ALL_SCENARIOS)}")  # fmt: skip
        names.update(dict.fromkeys(hits))
    for suite in _strings(where, "suites", table.get("suites", [])):
        if suite not in SUITES:
            raise where.error("suites", f"unknown suite {suite!r}; choose from "
                                        f"{', '.join(SUITES)}")  # fmt: skip
        names.update(dict.fromkeys(paper_scenarios() if suite == "papers"
                                   else realistic_scenarios()))  # fmt: skip
    walks = [WalkSpec(f"{n}#{s}", n, s) for n in names if n in realistic for s in walk_seeds]
    walks = [WalkSpec(n, n) for n in names if n not in realistic] + walks
    walks.sort(key=lambda w: list(names).index(w.scenario))  # the order the file gives
    digests: list[tuple[str, str]] = []
    for pattern in _strings(where, "files", table.get("files", [])):
        full = pattern if Path(pattern).is_absolute() else str(base_dir / pattern)
        hits = sorted(glob.glob(full)) if glob.has_magic(full) else [full]
        hits = [h for h in hits if Path(h).is_file()]
        if not hits:
            raise where.error("files", f"{pattern!r} matches no file (relative to "
                                       f"{base_dir.name or '.'}/)")  # fmt: skip
        for h in hits:
            p = Path(h)
            try:
                digest = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
                walker = WalkSpec(p.stem, "file", None, str(p.resolve()))._build(None)
            except (OSError, ValueError) as e:
                raise where.error("files", f"{p.name}: {e}") from None
            ws = WalkSpec(p.stem, "file", None, str(p.resolve()), digest, walker)
            digests.append((p.stem, digest))
            walks.append(ws)
    if not walks:
        raise where.error(None, "no walks: give scenarios, suites or files")
    dup = [w.name for w in walks if [x.name for x in walks].count(w.name) > 1]
    if dup:
        raise where.error("files", f"two walks are named {dup[0]!r}: give the files "
                                   f"different names")  # fmt: skip
    return walks, digests


def _sensing(path: str, text: str, table: dict[str, Any]
             ) -> tuple[list[tuple[tuple[str, float], ...]], int]:  # fmt: skip
    from cybercarpet.plant.profiles import SensingModel

    where = _Where(path, text, "sensing")
    seeds = table.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise where.error("seeds", f"must be an integer >= 1, got {seeds!r}")
    allowed = [f.name for f in fields(SensingModel)]
    axes: dict[str, list[float]] = {}
    for key, v in table.items():
        if key == "seeds":
            continue
        if key not in allowed:
            raise where.error(key, f"unknown tracker field {key!r}; valid keys: seeds, "
                                   f"{', '.join(allowed)}")  # fmt: skip
        values, rng = _values(where, key, v)
        if values is None:
            raise where.error(key, "a sensing field takes a value, a list or a grid, "
                                   "not a sampled range")  # fmt: skip
        axes[key] = values
    settings = [tuple(zip(axes, combo, strict=True))
                for combo in itertools.product(*axes.values())]  # fmt: skip
    for s in settings:
        try:
            SensingModel(**{n: _field_value(SensingModel(), n, v) for n, v in s})
        except (TypeError, ValueError) as e:
            raise where.error(None, f"{', '.join(f'{n}={v:g}' for n, v in s)}: {e}") from None
    return settings, seeds


def parse_study(text: str, path: str = "<study>", base_dir: Path | None = None,
                tuning: bool = False) -> Study:  # fmt: skip
    """The :class:`Study` of TOML ``text`` (read from ``path``; recorded-path globs are
    relative to ``base_dir``, default the file's folder).  ``tuning``: a ``range`` without a
    ``sample`` is allowed (the tuner searches it; :mod:`cybercarpet.studies.tune`).  Raises
    :class:`StudyError` naming the file, the line and the key of what is wrong."""
    from cybercarpet.plant.profiles import PlatformError, load_platform

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"{path}: not valid TOML: {e}") from None
    known = {*_TABLES, "controllers", "sensing"}
    for key in data:
        if key not in known:
            line = _line_of(text, key, None, None) or _top_level_line(text, key)
            at = f", line {line}" if line else ""
            raise StudyError(f"{path}{at}: unknown table {key!r}; valid tables: "
                             f"{', '.join(sorted(known))}")  # fmt: skip
    for name in (*_TABLES, "sensing"):
        if name in data and not isinstance(data[name], dict):
            raise StudyError(f"{path}: {name} must be a table [{name}]")
        unknown = sorted(set(data.get(name, {})) - _TABLES.get(name, set())) if name in _TABLES \
            else []
        if unknown:
            raise _Where(path, text, name).error(
                unknown[0], f"unknown key; valid keys: {', '.join(sorted(_TABLES[name]))}")
    st = data.get("study", {})
    where = _Where(path, text, "study")
    seed = st.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise where.error("seed", f"must be an integer >= 0, got {seed!r}")
    rate = _number(where, "rate_hz", st.get("rate_hz", DEFAULT_RATE_HZ), positive=True)
    duration = st.get("duration_s")
    if duration is not None:
        duration = _number(where, "duration_s", duration, positive=True)
    chunk = st.get("chunk_runs")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise where.error("chunk_runs", f"must be an integer >= 1, got {chunk!r}")
    name = st.get("name", Path(path).stem)
    if not isinstance(name, str) or not name.strip():
        raise where.error("name", f"must be a non-empty string, got {name!r}")
    base = base_dir if base_dir is not None else Path(path).parent
    walks, digests = _walks(path, text, data.get("walks", {}), base)
    controllers = _controllers(path, text, data.get("controllers"), tuning)
    pw = _Where(path, text, "platforms")
    profiles = _strings(pw, "profiles",
                        data.get("platforms", {}).get("profiles", list(DEFAULT_PROFILES)))
    resolved = []
    for p in profiles:
        spec = str(base / p) if p.endswith(".toml") and not Path(p).is_absolute() else p
        try:
            load_platform(spec)
        except PlatformError as e:
            raise pw.error("profiles", str(e)) from None
        resolved.append(spec)
    sensing, seeds = _sensing(path, text, data.get("sensing", {}))
    study = Study(name, seed, rate, duration, chunk, tuple(walks), tuple(controllers),
                  tuple(resolved), tuple(sensing), seeds, text, tuple(digests),
                  tuple(data.get("controllers", ())))  # fmt: skip
    if study.n_runs > MAX_RUNS:
        raise StudyError(f"{path}: the study expands to {study.n_runs:,} runs, more than "
                         f"{MAX_RUNS:,}: check the grids")  # fmt: skip
    return study


def load_study(path: str | Path, tuning: bool = False) -> Study:
    """:func:`parse_study` of the file ``path``; :class:`StudyError` names an unreadable one."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise StudyError(f"cannot read study file {str(path)!r}: {e}") from None
    return parse_study(text, str(path), p.parent, tuning)
