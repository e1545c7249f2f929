"""The report of a study: summary tables, heat maps of two-parameter grids and the Pareto front
of felt acceleration against radius, over the dataset a sweep wrote (``cybercarpet report
DIR``; docs/studies.md).

The dataset (the contract with :mod:`cybercarpet.studies` ``sweep``): ``DIR/study.json``
(``spec_hash``, ``runs``, ``chunks``, ``format``), ``DIR/study.toml`` (the spec) and
``DIR/runs/chunk-*.parquet``, one row per run with its ``config`` (the unit of the summary:
controller, profile and sensing settings, without the walk and the seeds), ``law``,
``param.NAME`` and ``sensing.FIELD`` columns, ``status`` and every figure of
:data:`cybercarpet.analysis.metrics.FELT_METRICS` and
:data:`cybercarpet.analysis.bench.RUN_FIGURES`.  The report reads only the columns it needs
(:data:`REQUIRED_COLUMNS`) and uses the others where present.

What it computes, each in one function:

* **Summary** (:func:`summarize`): one :class:`ConfigRow` per ``config`` with the run count,
  the status counts and the mean and worst (largest) of every figure over its runs, ranked as
  the benchmark's leaderboard ranks (:func:`cybercarpet.analysis.bench.leaderboard`): by mean
  cost, except that a config with a run cut short (``singular``, ``diverged``) or that raised
  (``error``) ranks below every config without one -- the figures of such a run cover only
  part of the walk, or none of it, so its mean is not comparable.  Means and worsts are over
  the runs' finite values, as the leaderboard's.
* **Heat maps** (:func:`grids`): for each law (on one profile and sensing setting) whose runs
  vary exactly two ``param.*`` columns, all others constant, and cover every combination of
  their values (a full grid), the mean cost of each cell over its runs.  A law that varies one
  parameter, or three, or samples two off a grid (random or quasi-random samples) gets a note
  instead of a map.
* **Pareto front** (:func:`pareto_front`): over the configs, the mean p95 apparent
  acceleration (what the walker feels) against the *worst* max radius (how close the worst
  run came to the platform's edge: a limit, so its worst case counts), both minimised.  A
  config is on the front if no other config is at most as large in both and smaller in one.
  Candidates are the configs whose every run ended ``ok`` and whose two figures are finite:
  comfort bought by losing the walker (``left_platform``) is no candidate, as in the
  benchmark's tuner (:func:`cybercarpet.analysis.bench.tune`); the others are drawn, not on
  the front.

Everything is computed before anything is written, and every file is written atomically
(:func:`cybercarpet._files.atomic_open`): a bad dataset leaves the output folder as it was.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cybercarpet._files import atomic_open

__all__ = [
    "DATASET_FORMAT",
    "FAILED_LISTED",
    "OUTPUT_FILES",
    "REQUIRED_COLUMNS",
    "STATUSES",
    "ConfigRow",
    "Dataset",
    "Grid",
    "ReportError",
    "grids",
    "heatmap_figure",
    "load_dataset",
    "pareto_csv",
    "pareto_figure",
    "pareto_front",
    "report_markdown",
    "summarize",
    "summary_csv",
    "summary_markdown",
    "write_report",
]

#: The dataset format this report reads (``study.json``'s ``format``).
DATASET_FORMAT = 1
#: How a run can end in a study: the benchmark's statuses and ``error`` (the run raised; its
#: message is in the column ``error``, its figures are null).
STATUSES = ("ok", "left_platform", "singular", "diverged", "error")
#: The statuses of a run whose figures do not cover its whole walk.
CUT_SHORT = ("singular", "diverged", "error")
#: The columns without which there is no report.
REQUIRED_COLUMNS = ("config", "law", "status", "cost", "p95_apparent_accel", "max_radius")
#: Failed runs listed in report.md (all of them are in failures.csv).
FAILED_LISTED = 50
#: The files every report writes (besides one ``heatmap-LAW.png`` per two-parameter grid).
OUTPUT_FILES = ("report.md", "summary.md", "summary.csv", "pareto.png", "pareto.csv",
                "failures.csv")  # fmt: skip


class ReportError(ValueError):
    """A study folder or dataset the report cannot use; the message names it."""


# --- the dataset -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Dataset:
    """A study's runs, read from its folder ``root``: ``columns`` maps a column name to its
    values, one per run (float64 with NaN for null in numeric columns; str or None in text
    columns); ``info`` is ``study.json``; ``name`` the study's name (the spec's ``name``, else
    the folder's)."""

    root: Path
    name: str
    info: Mapping[str, Any]
    columns: Mapping[str, np.ndarray] = field(repr=False)
    chunks: int

    @property
    def runs(self) -> int:
        return len(self.columns["status"])

    @property
    def params(self) -> tuple[str, ...]:
        """The ``param.*`` columns, in the dataset's order."""
        return tuple(c for c in self.columns if c.startswith("param."))

    @property
    def sensing(self) -> tuple[str, ...]:
        """The ``sensing.*`` columns, in the dataset's order."""
        return tuple(c for c in self.columns if c.startswith("sensing."))

    @property
    def metrics(self) -> tuple[str, ...]:
        """The figures present: :data:`FELT_METRICS` then :data:`RUN_FIGURES` keys."""
        return tuple(k for k in _metric_keys() if k in self.columns)

    def text(self, name: str) -> np.ndarray:
        """A text column (``""`` for each run if the dataset has none)."""
        return self.columns.get(name, np.full(self.runs, "", dtype=object))


def _metric_keys() -> tuple[str, ...]:
    from cybercarpet.analysis.bench import RUN_FIGURES
    from cybercarpet.analysis.metrics import FELT_METRICS

    return (*(k for k, _ in FELT_METRICS), *(k for k, _ in RUN_FIGURES))


def _study_info(root: Path) -> dict[str, Any]:
    path = root / "study.json"
    if not path.exists():
        return {}
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReportError(f"'{path}': not readable as JSON: {e}") from None
    if not isinstance(info, dict):
        raise ReportError(f"'{path}': expected a JSON object, got {type(info).__name__}")
    fmt = info.get("format", DATASET_FORMAT)
    if fmt != DATASET_FORMAT:
        raise ReportError(f"'{path}': dataset format {fmt!r}; this version reads format "
                          f"{DATASET_FORMAT}")  # fmt: skip
    return info


def _study_name(root: Path, info: Mapping[str, Any]) -> str:
    """The spec's ``name`` (top level or ``[study]``), else ``study.json``'s, else the
    folder's name."""
    spec: dict[str, Any] = {}
    try:
        spec = tomllib.loads((root / "study.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        pass  # the name is a nicety: the sweep checked the spec
    study = spec.get("study")
    for name in (spec.get("name"), study.get("name") if isinstance(study, dict) else None,
                 info.get("name")):  # fmt: skip
        if isinstance(name, str) and name.strip():
            return name.strip()
    return root.resolve().name


def load_dataset(root: Path | str) -> Dataset:
    """The dataset in the study folder ``root``; :class:`ReportError` if the folder is
    missing, holds no ``runs/chunk-*.parquet``, a chunk cannot be read, a column of
    :data:`REQUIRED_COLUMNS` is missing or of the wrong type, a status is unknown, or there
    are no runs."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    root = Path(root)
    if not root.exists():
        raise ReportError(f"no study folder '{root}'")
    if not root.is_dir():
        raise ReportError(f"'{root}' is not a folder (give the folder of a study, as "
                          "'cybercarpet sweep SPEC --out DIR' writes it)")  # fmt: skip
    runs = root / "runs"
    files = sorted(runs.glob("chunk-*.parquet")) if runs.is_dir() else []
    if not files:
        raise ReportError(f"'{root}' holds no dataset: no {runs / 'chunk-*.parquet'} (the "
                          "folder of a study, as 'cybercarpet sweep SPEC --out DIR' writes "
                          "it)")  # fmt: skip
    info = _study_info(root)
    tables = []
    for f in files:
        try:
            tables.append(pq.read_table(f))
        except (OSError, pa.ArrowException) as e:
            raise ReportError(f"'{f}': not readable as Parquet: {e}") from None
    try:
        table = pa.concat_tables(tables, promote_options="default")
    except pa.ArrowException as e:
        raise ReportError(f"'{runs}': the chunks' columns do not agree: {e}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise ReportError(f"'{runs}': the dataset lacks the column(s) {', '.join(missing)} "
                          f"(it has: {', '.join(table.column_names) or 'none'})")  # fmt: skip
    if table.num_rows == 0:
        raise ReportError(f"'{runs}': the dataset is empty (0 runs)")
    metric_keys = set(_metric_keys())
    columns: dict[str, np.ndarray] = {}
    for name in table.column_names:
        col = table.column(name)
        numeric = name in metric_keys or name.startswith(("param.", "sensing."))
        if numeric:
            t = col.type
            if not (pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_boolean(t)
                    or pa.types.is_null(t)):  # fmt: skip
                raise ReportError(f"'{runs}': column {name!r} holds {t}, not numbers")
            columns[name] = np.asarray(pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False),
                                       dtype=float)  # fmt: skip
        else:  # text (and the integer columns run, chunk, ...: as Python values)
            columns[name] = np.asarray(col.to_pylist(), dtype=object)
    for name in ("config", "law", "status"):
        values = columns[name]
        bad = [i for i, v in enumerate(values) if not isinstance(v, str) or not v]
        if bad:
            raise ReportError(f"'{runs}': column {name!r} is empty or not text in {len(bad)} "
                              f"run(s), the first at row {bad[0]}")  # fmt: skip
    unknown = sorted(set(columns["status"]) - set(STATUSES))
    if unknown:
        raise ReportError(f"'{runs}': unknown status {unknown[0]!r} (a run's status is one of "
                          f"{', '.join(STATUSES)})")  # fmt: skip
    return Dataset(root, _study_name(root, info), info, columns, len(files))


# --- the summary -----------------------------------------------------------------------------


@dataclass(frozen=True)
class ConfigRow:
    """One row of the summary: a ``config``'s runs, status counts (every key of
    :data:`STATUSES`), ``mean`` and ``worst`` (largest) of every figure over its runs' finite
    values, its parameters and sensing settings, and its rank (1: best)."""

    rank: int
    config: str
    law: str
    controller: str
    profile: str
    runs: int
    statuses: Mapping[str, int]
    mean: Mapping[str, float]
    worst: Mapping[str, float]
    params: Mapping[str, float]
    sensing: Mapping[str, float]

    @property
    def cut_short(self) -> int:
        """Runs whose figures do not cover their walk (:data:`CUT_SHORT`)."""
        return sum(self.statuses[s] for s in CUT_SHORT)


def _groups(keys: Sequence[Any]) -> dict[Any, list[int]]:
    out: dict[Any, list[int]] = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return out


def _first(values: np.ndarray, idx: Sequence[int]) -> Any:
    v = values[idx[0]]
    return "" if v is None else v


def summarize(ds: Dataset) -> tuple[ConfigRow, ...]:
    """One :class:`ConfigRow` per ``config``, ranked (module doc): configs without a run cut
    short first, then by mean cost; a tie keeps the study's order (of the configs' first
    runs)."""
    from cybercarpet.analysis.bench import _stat

    status = ds.columns["status"]
    rows = []
    for config, idx in _groups(list(ds.columns["config"])).items():
        sel = np.asarray(idx)
        counts = {s: int(np.sum(status[sel] == s)) for s in STATUSES}
        mean = {k: _stat(ds.columns[k][sel].tolist(), np.mean) for k in ds.metrics}
        worst = {k: _stat(ds.columns[k][sel].tolist(), np.max) for k in ds.metrics}
        rows.append(ConfigRow(
            0, config, str(ds.columns["law"][idx[0]]), str(_first(ds.text("controller"), idx)),
            str(_first(ds.text("profile"), idx)), len(idx), counts, mean, worst,
            {p: float(ds.columns[p][idx[0]]) for p in ds.params},
            {s: float(ds.columns[s][idx[0]]) for s in ds.sensing},
        ))  # fmt: skip

    def key(i: int) -> tuple[bool, float, int]:
        cost = rows[i].mean["cost"]
        return rows[i].cut_short > 0, cost if math.isfinite(cost) else math.inf, i

    order = sorted(range(len(rows)), key=key)
    return tuple(ConfigRow(rank + 1, *(getattr(rows[i], f) for f in (
        "config", "law", "controller", "profile", "runs", "statuses", "mean", "worst", "params",
        "sensing"))) for rank, i in enumerate(order))  # fmt: skip


def _statuses_text(row: ConfigRow) -> str:
    return " / ".join(str(row.statuses[s]) for s in STATUSES)


def summary_markdown(rows: Sequence[ConfigRow]) -> str:
    """The summary as a Markdown table (the benchmark leaderboard's columns and formatting,
    :func:`cybercarpet.analysis.bench.leaderboard_markdown`, for the figures a study has)."""
    from cybercarpet.analysis.bench import _fmt

    cols = (
        ("#", lambda r: str(r.rank)),
        ("config", lambda r: r.config),
        ("runs", lambda r: str(r.runs)),
        ("ok / left / singular / diverged / error", _statuses_text),
        ("cost mean / worst", lambda r: f"{_fmt(r.mean['cost'])} / {_fmt(r.worst['cost'])}"),
        ("p95 a_app mean [m/s²]", lambda r: _fmt(r.mean["p95_apparent_accel"])),
        ("max R worst [m]", lambda r: _fmt(r.worst["max_radius"])),
    )
    lines = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f(r).replace("|", "\\|") for _, f in cols) + " |" for r in rows]
    return "\n".join(lines)


def summary_csv(rows: Sequence[ConfigRow]) -> str:
    """The summary as CSV: one row per config with its rank, labels, parameters, sensing
    settings, run and status counts (``n_STATUS``) and the mean and worst of every figure
    (``mean_KEY``, ``worst_KEY``), as the benchmark's ``leaderboard.csv``."""
    from cybercarpet.analysis.bench import _csv_text

    dicts = []
    for r in rows:
        d: dict[str, Any] = {"rank": r.rank, "config": r.config, "law": r.law,
                             "controller": r.controller, "profile": r.profile}  # fmt: skip
        d.update(r.params)
        d.update(r.sensing)
        d["runs"] = r.runs
        d.update({f"n_{s}": r.statuses[s] for s in STATUSES})
        for k in r.mean:
            d[f"mean_{k}"] = r.mean[k]
            d[f"worst_{k}"] = r.worst[k]
        dicts.append(d)
    header = list(dict.fromkeys(k for d in dicts for k in d))
    return _csv_text(header, [[d.get(k, "") for k in header] for d in dicts])


# --- the Pareto front ------------------------------------------------------------------------


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Which points ``(x[i], y[i])`` are non-dominated, both figures minimised: no point
    ``j`` has ``x[j] <= x[i]`` and ``y[j] <= y[i]`` with one of them strict.  Equal points
    are both on the front.  A point with a non-finite coordinate is neither on the front nor
    dominates.  Sorted by ``x`` then ``y``, every earlier point has ``x[j] <= x[i]``: point
    ``i`` is dominated iff its ``y`` is above the least earlier ``y``, or equals it where that
    was first reached at a smaller ``x`` (O(n log n))."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    on = np.zeros(x.shape, dtype=bool)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    best_y, best_x = math.inf, math.inf  # least y so far, and the x where it was first reached
    for i in ok[np.lexsort((y[ok], x[ok]))]:
        if y[i] < best_y:
            best_y, best_x = y[i], x[i]
            on[i] = True
        else:
            on[i] = y[i] == best_y and x[i] == best_x  # a copy of a point on the front
    return on


@dataclass(frozen=True)
class _Pareto:
    rows: tuple[ConfigRow, ...]
    x: np.ndarray  # worst max radius [m]
    y: np.ndarray  # mean p95 apparent acceleration [m/s^2]
    candidate: np.ndarray
    front: np.ndarray


def _pareto(rows: Sequence[ConfigRow]) -> _Pareto:
    x = np.array([r.worst["max_radius"] for r in rows], dtype=float)
    y = np.array([r.mean["p95_apparent_accel"] for r in rows], dtype=float)
    candidate = np.array([r.statuses["ok"] == r.runs for r in rows], dtype=bool)
    candidate &= np.isfinite(x) & np.isfinite(y)
    front = np.zeros(len(rows), dtype=bool)
    front[candidate] = pareto_front(x[candidate], y[candidate])
    return _Pareto(tuple(rows), x, y, candidate, front)


def pareto_csv(rows: Sequence[ConfigRow]) -> str:
    """Every config's two Pareto figures, whether it is a candidate (every run ok, both
    figures finite) and whether it is on the front."""
    from cybercarpet.analysis.bench import _csv_text

    p = _pareto(rows)
    return _csv_text(
        ["rank", "config", "worst_max_radius", "mean_p95_apparent_accel", "candidate",
         "on_front"],
        [[r.rank, r.config, float(p.x[i]), float(p.y[i]), bool(p.candidate[i]),
          bool(p.front[i])] for i, r in enumerate(rows)],
    )  # fmt: skip


def _point_labels(rows: Sequence[ConfigRow], p: _Pareto) -> list[tuple[int, str, str]]:
    """One label per cluster of points that would overlap (within 3 % of the axes' spans):
    the ``#rank`` of each; (index, text, colour: red if one is on the front)."""
    ok = [i for i in range(len(rows)) if math.isfinite(p.x[i]) and math.isfinite(p.y[i])]
    if not ok:
        return []
    span_x, span_y = float(np.ptp(p.x[ok])) or 1.0, float(np.ptp(p.y[ok])) or 1.0
    clusters: list[list[int]] = []  # greedy, in rank order: near a cluster's first point
    for i in sorted(ok, key=lambda i: rows[i].rank):
        for c in clusters:
            if (abs(p.x[i] - p.x[c[0]]) < 0.03 * span_x
                    and abs(p.y[i] - p.y[c[0]]) < 0.03 * span_y):  # fmt: skip
                c.append(i)
                break
        else:
            clusters.append([i])
    out = []
    for idx in clusters:
        on = any(p.front[i] for i in idx)
        out.append((idx[0], ", ".join(f"#{rows[i].rank}" for i in idx), "C3" if on else "0.3"))
    return out


def pareto_figure(rows: Sequence[ConfigRow], title: str) -> Any:
    """Mean p95 apparent acceleration against worst max radius, one point per config
    labelled with its rank; the front joined by a staircase, its configs named in the legend;
    configs with a run not ok crossed in grey (no candidates)."""
    from matplotlib.figure import Figure

    from cybercarpet.analysis.bench import BOUNDARY_M

    p = _pareto(rows)
    fig = Figure(figsize=(8.0, 5.2))
    ax = fig.add_subplot()
    rest = p.candidate & ~p.front
    ax.scatter(p.x[rest], p.y[rest], s=26, facecolors="none", edgecolors="C0", linewidths=1.0,
               label=f"config ({int(rest.sum())})")  # fmt: skip
    if np.any(~p.candidate):
        bad = ~p.candidate & np.isfinite(p.x) & np.isfinite(p.y)
        ax.scatter(p.x[bad], p.y[bad], s=30, marker="x", color="0.55",
                   label=f"config with a run not ok ({int(bad.sum())}): no candidate")
    f = np.flatnonzero(p.front)
    f = f[np.lexsort((p.y[f], p.x[f]))]
    ax.step(p.x[f], p.y[f], where="post", color="C3", lw=1.2, alpha=0.7)
    ax.scatter(p.x[f], p.y[f], s=36, color="C3", zorder=3,
               label=f"Pareto front ({len(f)}): no config better in both")  # fmt: skip
    for i in map(int, f):  # the front by name in the legend: on the axes it would cross them
        ax.plot([], [], " ", label=f"#{rows[i].rank} {rows[i].config}")
    for i, text, colour in _point_labels(rows, p):
        ax.annotate(text, (p.x[i], p.y[i]), xytext=(4, 3), textcoords="offset points",
                    fontsize=7, color=colour)  # fmt: skip
    radii = p.x[np.isfinite(p.x)]
    if radii.size and radii.max() > 0.8 * BOUNDARY_M:
        ax.axvline(BOUNDARY_M, ls=":", color="0.4", lw=1.0,
                   label=f"platform edge {BOUNDARY_M:g} m")  # fmt: skip
    ax.set_xlabel("worst max radius R over the config's runs [m]")
    ax.set_ylabel("mean p95 apparent acceleration [m/s²]")
    ax.set_title(f"{title}: felt acceleration against radius, one point per config "
                 "(#: rank in the summary)", fontsize=9)  # fmt: skip
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)
    return fig


# --- heat maps -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """A two-parameter grid of one law on one profile and sensing setting: the values of
    ``x_param`` and ``y_param`` (sorted), ``mean_cost[iy, ix]`` over the runs of each cell
    (NaN if none finite), ``runs`` and ``cut_short`` per cell, and the parameters held
    constant (``fixed``)."""

    law: str
    setting: str
    x_param: str
    y_param: str
    x_values: tuple[float, ...]
    y_values: tuple[float, ...]
    mean_cost: np.ndarray
    runs: np.ndarray
    cut_short: np.ndarray
    fixed: tuple[tuple[str, float], ...]


def _value_text(v: float, digits: int = 4) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}g}"


def _log_spaced(values: Sequence[float]) -> bool:
    """Whether three or more positive values are evenly spaced on a log axis and not on a
    linear one (how the axis label names a log grid)."""
    v = np.asarray(values, dtype=float)
    if v.size < 3 or not np.all(np.isfinite(v)) or np.any(v <= 0):
        return False
    lin, log = np.diff(v), np.diff(np.log(v))
    return bool(np.allclose(log, log[0], rtol=1e-6) and not np.allclose(lin, lin[0], rtol=1e-6))


def _key(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _sort_key(v: float | None) -> tuple[bool, float]:
    return v is None, 0.0 if v is None else v


def grids(ds: Dataset) -> tuple[tuple[Grid, ...], tuple[str, ...]]:
    """The two-parameter grids of the study (module doc) and a note for each law and setting
    that has none, saying why."""
    from cybercarpet.analysis.bench import _stat

    settings = [" ".join([str(p or "")] + [f"{s[len('sensing.'):]}={_value_text(v)}"
                                            for s in ds.sensing
                                            if math.isfinite(v := ds.columns[s][i])])
                for i, p in enumerate(ds.text("profile"))]  # fmt: skip
    keys = list(zip(ds.columns["law"], settings, strict=True))
    cost = ds.columns["cost"]
    status = ds.columns["status"]
    out: list[Grid] = []
    notes: list[str] = []
    for (law, setting), idx in _groups(keys).items():
        where = f"{law}" + (f" ({setting.strip()})" if setting.strip() else "")
        values = {p: [_key(ds.columns[p][i]) for i in idx] for p in ds.params}
        own = {p: v for p, v in values.items() if any(x is not None for x in v)}
        varied = [p for p, v in own.items() if len(set(v)) > 1]
        names = ", ".join(p[len("param."):] for p in varied)
        if len(varied) != 2:
            what = ("no parameter varied" if not varied else
                    f"one parameter varied ({names})" if len(varied) == 1 else
                    f"{len(varied)} parameters varied ({names})")  # fmt: skip
            notes.append(f"{where}: {what}; heat maps are drawn for exactly two")
            continue
        px, py = varied
        xs = sorted(set(values[px]), key=_sort_key)
        ys = sorted(set(values[py]), key=_sort_key)
        pairs = list(zip(values[px], values[py], strict=True))
        if len(set(pairs)) != len(xs) * len(ys):
            notes.append(f"{where}: {names} sampled off a grid ({len(set(pairs))} points, not "
                         f"{len(xs)} x {len(ys)}): no heat map")  # fmt: skip
            continue
        mean = np.full((len(ys), len(xs)), math.nan)
        runs = np.zeros((len(ys), len(xs)), dtype=int)
        short = np.zeros((len(ys), len(xs)), dtype=int)
        for (vx, vy), cell in _groups(pairs).items():
            sel = np.asarray([idx[j] for j in cell])
            ix, iy = xs.index(vx), ys.index(vy)
            mean[iy, ix] = _stat(cost[sel].tolist(), np.mean)
            runs[iy, ix] = sel.size
            short[iy, ix] = int(np.isin(status[sel], CUT_SHORT).sum())
        fixed = tuple((p[len("param."):], v[0] if v[0] is not None else math.nan)
                      for p, v in own.items() if p not in varied)  # fmt: skip

        def num(v: float | None) -> float:
            return math.nan if v is None else v

        out.append(Grid(law, setting.strip(), px[len("param."):], py[len("param."):],
                        tuple(num(v) for v in xs), tuple(num(v) for v in ys), mean, runs,
                        short, fixed))  # fmt: skip
    return tuple(out), tuple(notes)


def heatmap_figure(grid: Grid, title: str) -> Any:
    """The mean cost of each cell of ``grid``, annotated, as categorical cells whose tick
    labels are the parameter values (a log-spaced grid is then drawn evenly, as it was
    chosen); the cell of least mean cost outlined."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    ny, nx = grid.mean_cost.shape
    fig = Figure(figsize=(max(4.8, 1.0 * nx + 3.0), max(3.6, 0.7 * ny + 2.4)))
    ax = fig.add_subplot()
    m = np.ma.masked_invalid(grid.mean_cost)
    im = ax.imshow(m, origin="lower", cmap="viridis", aspect="auto")
    fig.colorbar(im, ax=ax, label="mean cost over the cell's runs")
    lo, hi = (float(m.min()), float(m.max())) if m.count() else (0.0, 1.0)
    for iy in range(ny):
        for ix in range(nx):
            c = grid.mean_cost[iy, ix]
            text = _value_text(c, 3)
            if grid.cut_short[iy, ix]:
                text += f"\n{grid.cut_short[iy, ix]} cut short"
            dark = math.isfinite(c) and (hi == lo or (c - lo) / (hi - lo) < 0.5)
            ax.text(ix, iy, text, ha="center", va="center", fontsize=8,
                    color="white" if dark else "black")  # fmt: skip
    if m.count():
        by, bx = (int(v) for v in np.unravel_index(int(np.argmin(m.filled(np.inf))), m.shape))
        ax.add_patch(Rectangle((bx - 0.5, by - 0.5), 1, 1, fill=False, ec="red", lw=2.0))
    ax.set_xticks(range(nx), [_value_text(v) for v in grid.x_values])
    ax.set_yticks(range(ny), [_value_text(v) for v in grid.y_values])
    log = " (log-spaced values)"
    ax.set_xlabel(grid.x_param + (log if _log_spaced(grid.x_values) else ""))
    ax.set_ylabel(grid.y_param + (log if _log_spaced(grid.y_values) else ""))
    runs = sorted({int(n) for n in grid.runs.ravel()})
    fixed = ", ".join(f"{n}={_value_text(v)}" for n, v in grid.fixed)
    ax.set_title(f"{title}\n{grid.law}" + (f" on {grid.setting}" if grid.setting else "")
                 + (f", {fixed}" if fixed else "") + ": mean cost, "
                 + "/".join(map(str, runs)) + " runs per cell (red: least)", fontsize=9)
    return fig


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "law"


def _heatmap_names(found: Sequence[Grid]) -> list[str]:
    """``heatmap-LAW.png``, or ``heatmap-LAW-N.png`` for a law with a grid on several
    settings."""
    per_law = _groups([g.law for g in found])
    names = [""] * len(found)
    for law, idx in per_law.items():
        for n, i in enumerate(idx, start=1):
            names[i] = f"heatmap-{_slug(law)}" + (f"-{n}" if len(idx) > 1 else "") + ".png"
    return names


# --- failures and the page -------------------------------------------------------------------


def _failed(ds: Dataset) -> list[int]:
    return [i for i, s in enumerate(ds.columns["status"]) if s != "ok"]


def _run_number(run: np.ndarray | None, i: int) -> int:
    """Run ``i``'s number in the study (its ``run`` column; its row if there is none)."""
    return i if run is None or run[i] is None else int(run[i])


def failures_csv(ds: Dataset) -> str:
    """Every run whose status is not ``ok``: run, walk, config, status, error."""
    from cybercarpet.analysis.bench import _csv_text

    run = ds.columns.get("run")
    rows = [[_run_number(run, i), _first(ds.text("walk"), [i]),
             ds.columns["config"][i], ds.columns["status"][i], _first(ds.text("error"), [i])]
            for i in _failed(ds)]  # fmt: skip
    return _csv_text(["run", "walk", "config", "status", "error"], rows)


def _md(text: Any) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def report_markdown(ds: Dataset, rows: Sequence[ConfigRow], found: Sequence[Grid],
                    notes: Sequence[str], heatmaps: Sequence[str]) -> str:
    """``report.md``: the study, its run counts, the summary, the heat maps, the Pareto front
    and what failed."""
    from cybercarpet.analysis.bench import _fmt

    status = ds.columns["status"]
    total = ds.info.get("runs")
    done = f"{ds.runs} runs"
    if isinstance(total, int) and total != ds.runs:
        done = (f"{ds.runs} of the study's {total} runs (incomplete: run the sweep again to "
                "resume it)" if ds.runs < total else f"{ds.runs} runs (study.json says "
                f"{total})")  # fmt: skip
    walks = len(set(ds.text("walk"))) if "walk" in ds.columns else None
    counts = ", ".join(f"{s} {int(np.sum(status == s))}" for s in STATUSES)
    spec_hash = ds.info.get("spec_hash")
    lines = [
        f"# Study report: {_md(ds.name)}",
        "",
        f"{done} in {ds.chunks} chunks, {len(rows)} configs"
        + (f", {walks} walk{'s' * (walks != 1)}" if walks is not None else "")
        + (f"; spec hash `{spec_hash}`" if spec_hash else "") + ".",
        "",
        f"Statuses: {counts}.",
        "",
        "## Summary",
        "",
        "One row per config (controller, profile, sensing settings), ranked by mean cost; a "
        "config with a run cut short (singular, diverged) or that raised (error) ranks below "
        "every config without one. Means and worsts are over the runs' finite values. Every "
        "figure's mean and worst: [summary.csv](summary.csv).",
        "",
        summary_markdown(rows),
        "",
        "## Heat maps",
        "",
    ]
    if found:
        lines += ["Mean cost over each two-parameter grid, one cell per pair of values (its "
                  "runs: every walk, seed and repetition of the study), the least outlined.", ""]
        for g, name in zip(found, heatmaps, strict=True):
            lines += [f"![{_md(g.law)}: mean cost over {g.x_param} x {g.y_param}]({name})", ""]
    else:
        lines += ["No law of the study varies two parameters on a full grid.", ""]
    lines += [f"- {_md(n)}" for n in notes]
    if notes:
        lines.append("")
    p = _pareto(rows)
    front = [int(i) for i in np.flatnonzero(p.front)]
    front.sort(key=lambda i: (p.x[i], p.y[i]))
    lines += [
        "## Pareto front",
        "",
        "Mean p95 apparent acceleration (what the walker feels) against the worst max radius "
        "over a config's runs (how near its worst run came to the edge), both minimised: a "
        "config is on the front if no other is at most as large in both and smaller in one. "
        f"Candidates: the {int(p.candidate.sum())} configs whose every run ended ok (comfort "
        "bought by losing the walker is none). "
        "Every config's figures: [pareto.csv](pareto.csv).",
        "",
        "![Pareto front](pareto.png)",
        "",
        "| # | config | max R worst [m] | p95 a_app mean [m/s²] | cost mean |",
        "|---|---|---|---|---|",
        *(f"| {rows[i].rank} | {_md(rows[i].config)} | {_fmt(p.x[i])} | {_fmt(p.y[i])} | "
          f"{_fmt(rows[i].mean['cost'])} |" for i in front),
        "",
        "## Failed runs",
        "",
    ]  # fmt: skip
    failed = _failed(ds)
    if not failed:
        lines += ["None: every run ended ok.", ""]
    else:
        by = ", ".join(f"{s} {int(np.sum(status == s))}" for s in STATUSES[1:]
                       if np.any(status == s))  # fmt: skip
        lines += [f"{len(failed)} of {ds.runs} runs did not end ok ({by}); status "
                  "left_platform: the walker went beyond the platform's edge; singular, "
                  "diverged: the run stopped there; error: the run raised. All of them: "
                  "[failures.csv](failures.csv)"
                  + (f"; the first {FAILED_LISTED} here." if len(failed) > FAILED_LISTED
                     else "."), "",
                  "| run | walk | config | status | error |", "|---|---|---|---|---|"]  # fmt: skip
        run = ds.columns.get("run")
        for i in failed[:FAILED_LISTED]:
            lines.append(f"| {_run_number(run, i)} | "
                         f"{_md(_first(ds.text('walk'), [i]))} | {_md(ds.columns['config'][i])}"
                         f" | {status[i]} | {_md(_first(ds.text('error'), [i])) or '-'} |")
        lines.append("")
    return "\n".join(lines)


def write_report(study: Dataset | Path | str, out: Path | str | None = None) -> list[Path]:
    """The report of ``study`` (a :class:`Dataset`, or the folder to
    :func:`load_dataset`) written into ``out`` (default ``FOLDER/report``):
    :data:`OUTPUT_FILES` and one ``heatmap-LAW.png`` per grid; everything is computed first,
    then each file is written atomically.  Returns the paths written.  :class:`ReportError`
    (from :func:`load_dataset`) before anything is written."""
    from cybercarpet.plotting import save

    ds = study if isinstance(study, Dataset) else load_dataset(study)
    out_dir = Path(out) if out is not None else ds.root / "report"
    rows = summarize(ds)
    found, notes = grids(ds)
    names = _heatmap_names(found)
    texts = {
        "report.md": report_markdown(ds, rows, found, notes, names),
        "summary.md": f"# Summary: {_md(ds.name)}\n\n{summary_markdown(rows)}\n",
        "summary.csv": summary_csv(rows),
        "pareto.csv": pareto_csv(rows),
        "failures.csv": failures_csv(ds),
    }
    figures = {"pareto.png": pareto_figure(rows, ds.name)}
    figures.update({n: heatmap_figure(g, ds.name) for g, n in zip(found, names, strict=True)})
    written = []
    for name in OUTPUT_FILES:
        if name in texts:
            with atomic_open(out_dir / name, newline="") as fh:
                fh.write(texts[name])
            written.append(out_dir / name)
        else:
            written.append(save(figures.pop(name), out_dir / name))
    written += [save(fig, out_dir / name) for name, fig in figures.items()]
    return written
