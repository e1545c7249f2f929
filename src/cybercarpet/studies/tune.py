"""Tuning one controller's gains over a study's walks with Optuna (TPE), resumable.

The study file says what to tune: its ``[[controllers]]`` table of the law chosen (the only
one, or ``law=`` when there are several) gives the search space -- a ``range = [lo, hi]``
(``scale = "log"``: searched on a log scale) is searched, a list is a choice among its
values, a single value is held -- and its walks, profiles, sensing settings and tracker seeds
are the runs every trial makes.  A trial's objective is the mean of a metric (default
``cost``) over its runs, minimised; a trial in which a run fails (cut short, off the
platform, an error) is a failed trial, never a candidate, as in the benchmark's tuner
(:func:`cybercarpet.analysis.bench._objective`).  The law's defaults are the first trial
where they lie in the space, so the result is never worse than the defaults on these runs.

Everything is kept in the output folder: Optuna's journal (``optuna.log``: the trials, so that
running the same command again resumes and adds trials up to ``--trials``), each trial's runs
(``trials/trial-NNNNNN.parquet``, the dataset's rows), ``tune.json``, ``leaderboard.md``
(the best gains' row against the defaults'), ``convergence.png``.  TPE is seeded with the
study's seed: an uninterrupted tuning is the same trial for trial on any executor.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cybercarpet._files import atomic_open
from cybercarpet.studies import runner as R
from cybercarpet.studies.spec import ControllerConfig, Study, StudyError

__all__ = ["SearchSpace", "TuneOutcome", "search_space", "tune_study"]

STUDY_NAME = "tune"


@dataclass(frozen=True)
class SearchSpace:
    """What a trial may choose: ``floats`` name -> (lo, hi, log), ``choices`` name -> values,
    ``fixed`` name -> value."""

    law: str
    floats: tuple[tuple[str, float, float, bool], ...]
    choices: tuple[tuple[str, tuple[float, ...]], ...]
    fixed: tuple[tuple[str, float], ...]

    @property
    def names(self) -> tuple[str, ...]:
        return (*(n for n, *_ in self.floats), *(n for n, _ in self.choices),
                *(n for n, _ in self.fixed))  # fmt: skip

    def suggest(self, trial: Any) -> ControllerConfig:
        p: dict[str, float] = dict(self.fixed)
        for n, lo, hi, log in self.floats:
            p[n] = float(trial.suggest_float(n, lo, hi, log=log))
        for n, values in self.choices:
            p[n] = float(trial.suggest_categorical(n, list(values)))
        return ControllerConfig(self.law, tuple((n, p[n]) for n in self.names))

    def defaults(self) -> dict[str, float] | None:
        """The law's default values of the searched parameters, if every one lies in the
        space (None otherwise)."""
        from cybercarpet.studies.spec import default_params

        d = default_params(self.law)
        out: dict[str, float] = {}
        for n, lo, hi, _ in self.floats:
            if n not in d or not lo <= d[n] <= hi:
                return None
            out[n] = d[n]
        for n, values in self.choices:
            if n not in d or d[n] not in values:
                return None
            out[n] = d[n]
        return out


def search_space(study: Study, law: str | None = None) -> SearchSpace:
    """The search space of ``law``'s table in ``study`` (module doc); :class:`StudyError`
    if the study has none, or several tables and no ``law``."""
    tables = study.tables
    laws = [t["law"] for t in tables]
    if law is None:
        if len(set(laws)) != 1:
            raise StudyError(f"the study has controllers of {', '.join(dict.fromkeys(laws))}: "
                             "choose the one to tune with --law")  # fmt: skip
        law = laws[0]
    chosen = [t for t in tables if t["law"] == law]
    if not chosen:
        raise StudyError(f"the study has no [[controllers]] table of law {law!r} (it has "
                         f"{', '.join(dict.fromkeys(laws))})")  # fmt: skip
    if len(chosen) > 1:
        raise StudyError(f"the study has {len(chosen)} tables of law {law!r}: keep one to tune")
    t = chosen[0]
    floats, choices, fixed = [], [], []
    for n, v in t.items():
        if n in ("law", "sample"):
            continue
        if isinstance(v, dict) and "range" in v:
            lo, hi = v["range"]
            floats.append((n, float(lo), float(hi), v.get("scale", "linear") == "log"))
        elif isinstance(v, dict) and "grid" in v:
            cfg_values = sorted({dict(c.params)[n] for c in study.controllers if c.law == law})
            choices.append((n, tuple(cfg_values)))
        elif isinstance(v, list):
            choices.append((n, tuple(float(x) for x in v)))
        else:
            fixed.append((n, float(v)))
    if not floats and not choices:
        raise StudyError(f"the [[controllers]] table of {law} has nothing to search: give a "
                         "parameter a range = [lo, hi] or a list of values")  # fmt: skip
    return SearchSpace(law, tuple(floats), tuple(choices), tuple(fixed))


@dataclass(frozen=True)
class TuneOutcome:
    """What :func:`tune_study` found: the best configuration and its objective, the
    defaults' (if they were a trial), the trials run now and in all, the files written."""

    best: ControllerConfig
    best_value: float
    default_value: float | None
    trials_run: int
    trials_total: int
    failed_trials: int
    objective: str
    files: tuple[Path, ...]

    def as_json(self) -> dict[str, Any]:
        return {"law": self.best.law, "best_params": dict(self.best.params),
                "best_value": self.best_value, "default_value": self.default_value,
                "objective": self.objective, "trials_run": self.trials_run,
                "trials_total": self.trials_total, "failed_trials": self.failed_trials,
                "files": [p.name for p in self.files]}  # fmt: skip


def _trial_study(study: Study, cfg: ControllerConfig) -> Study:
    return replace(study, controllers=(cfg,))


def _evaluate(study: Study, cfg: ControllerConfig, executor: Any, objective: str
              ) -> tuple[Any, float | None]:  # fmt: skip
    """The rows of ``cfg`` on every run of ``study`` and the trial's objective (None: a run
    failed)."""
    import pyarrow as pa

    sub = _trial_study(study, cfg)
    tables = [t for _, t in sorted(executor.map(sub, R.chunks_of(sub)),
                                   key=lambda ct: ct[0].index)]  # fmt: skip
    table = pa.concat_tables(tables).sort_by("run")
    if objective not in table.column_names:
        raise StudyError(f"--objective {objective!r} is not a metric of the runs; choose one "
                         f"of {', '.join(R._metric_names())}")  # fmt: skip
    if any(s != "ok" for s in table.column("status").to_pylist()):
        return table, None
    values = [float(v) for v in table.column(objective).to_pylist()]
    if not values or not all(math.isfinite(v) for v in values):
        return table, None
    return table, sum(values) / len(values)


def _storage(out_dir: Path) -> Any:
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    return JournalStorage(JournalFileBackend(str(out_dir / "optuna.log")))


def tune_study(
    study: Study,
    out_dir: Path | str,
    trials: int,
    *,
    law: str | None = None,
    objective: str = "cost",
    executor: Any = None,
    progress: Callable[[int, int, float | None], None] | None = None,
) -> TuneOutcome:
    """Tune (module doc) until ``out_dir`` holds ``trials`` finished trials; returns the best.
    ``progress(trials finished, trials, best so far)`` after each trial."""
    import optuna

    out = Path(out_dir)
    space = search_space(study, law)
    if objective not in R._metric_names():
        raise StudyError(f"--objective {objective!r} is not a metric of the runs; choose one "
                         f"of {', '.join(R._metric_names())}")  # fmt: skip
    meta = {"format": R.FORMAT, "kind": "tune", "spec_hash": study.spec_hash,
            "law": space.law, "objective": objective}  # fmt: skip
    meta_path = out / "tune-study.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text(encoding="utf-8"))
        if {k: old.get(k) for k in meta} != meta:
            raise StudyError(f"{out} holds another tuning ({old.get('law')}, objective "
                             f"{old.get('objective')}, spec hash {old.get('spec_hash')}): "
                             f"give a new --out folder")  # fmt: skip
    elif out.exists() and any(out.iterdir()):
        raise StudyError(f"{out} is not empty and holds no tuning: give an empty or new folder")
    (out / "trials").mkdir(parents=True, exist_ok=True)
    if not meta_path.exists():
        with atomic_open(out / "study.toml") as fh:
            fh.write(study.source)
        with atomic_open(meta_path) as fh:
            json.dump(meta, fh, indent=2)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=study.seed)
    ostudy = optuna.create_study(study_name=STUDY_NAME, storage=_storage(out), sampler=sampler,
                                 direction="minimize", load_if_exists=True)  # fmt: skip
    from optuna.trial import TrialState

    stale = [t for t in ostudy.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]
    for t in stale:  # a trial the previous process did not finish: fail it, ask it again
        ostudy._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
        ostudy.enqueue_trial(dict(t.params), skip_if_exists=False)
    finished = [t for t in ostudy.get_trials(deepcopy=False) if t.state.is_finished()]
    if not finished:
        d = space.defaults()
        if d is not None:
            ostudy.enqueue_trial(d, user_attrs={"defaults": True})
    ex = executor or R.LocalExecutor()
    run_now = 0
    while True:
        done = [t for t in ostudy.get_trials(deepcopy=False)
                if t.state in (TrialState.COMPLETE, TrialState.FAIL)]  # fmt: skip
        n_done = len(done) - len(stale)
        if n_done >= trials:
            break
        trial = ostudy.ask()
        cfg = space.suggest(trial)
        table, value = _evaluate(study, cfg, ex, objective)
        with atomic_open(out / "trials" / f"trial-{trial.number:06d}.parquet", binary=True) as fh:
            import pyarrow.parquet as pq

            pq.write_table(table, fh)
        if value is None:
            ostudy.tell(trial, state=TrialState.FAIL)
        else:
            ostudy.tell(trial, value)
        run_now += 1
        if progress:
            best = _best_value(ostudy)
            progress(n_done + 1, trials, best)
    return _finish(study, space, ostudy, out, objective, run_now)


def _best_value(ostudy: Any) -> float | None:
    from optuna.trial import TrialState

    vals = [t.value for t in ostudy.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    return min(vals) if vals else None


def _finish(study: Study, space: SearchSpace, ostudy: Any, out: Path, objective: str,
            run_now: int) -> TuneOutcome:  # fmt: skip
    import pyarrow.parquet as pq
    from optuna.trial import TrialState

    from cybercarpet.analysis import bench as B

    trials = ostudy.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    failed = sum(t.state == TrialState.FAIL for t in trials)
    if not complete:
        raise StudyError(f"no trial of {space.law} finished without a failed run ({failed} "
                         f"failed): widen or move the search space")  # fmt: skip
    best = min(complete, key=lambda t: (t.value, t.number))
    default = next((t for t in complete if t.user_attrs.get("defaults")), None)
    best_cfg = ControllerConfig(space.law, tuple(
        (n, float(best.params.get(n, dict(space.fixed).get(n, math.nan)))) for n in space.names))

    def records(trial: Any, entry: Any) -> list[Any]:
        table = pq.read_table(out / "trials" / f"trial-{trial.number:06d}.parquet")
        metric_cols = R._metric_names()
        return [B.RunRecord(entry.label, row["walk"] + (f" rep {row['rep']}" if row["rep"] else "")
                            + f" {row['profile']}", row["status"],
                            {k: float(row[k]) if row[k] is not None else math.nan
                             for k in metric_cols})
                for row in table.to_pylist()]  # fmt: skip

    level = _level(space.law)
    tuned = B.Entry(space.law, level, best_cfg.params, tuned=True)
    entries, recs = [tuned], records(best, tuned)
    if default is not None and default.number != best.number:
        dentry = B.Entry(space.law, level, tuple((n, float(v)) for n, v in default.params.items()))
        entries.append(dentry)
        recs += records(default, dentry)
    rows = B.leaderboard(recs, entries)
    files = [out / "leaderboard.md", out / "tune.json", out / "convergence.png"]
    with atomic_open(files[0]) as fh:
        fh.write(f"# Tuning {space.law} on {study.name}: objective mean {objective}\n\n")
        fh.write(B.leaderboard_markdown(rows) + "\n")
    outcome = TuneOutcome(best_cfg, float(best.value),
                          float(default.value) if default is not None else None, run_now,
                          len(trials), failed, objective, tuple(files))  # fmt: skip
    with atomic_open(files[1]) as fh:
        json.dump(outcome.as_json() | {"leaderboard": [r.as_dict() for r in rows]}, fh,
                  indent=2, default=float)  # fmt: skip
    _convergence_plot(trials, objective, space.law, files[2])
    return outcome


def _level(law: str) -> str:
    from cybercarpet.control import registry

    if law in registry.ACCELERATION_LAWS:
        return "acceleration"
    return str(getattr(registry.feedback_law(law), "level", "velocity"))


def _convergence_plot(trials: list[Any], objective: str, law: str, path: Path) -> None:
    """Each trial's objective and the best so far, against the trial number."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.trial import TrialState

    done = [t for t in trials if t.state == TrialState.COMPLETE]
    fails = [t.number for t in trials if t.state == TrialState.FAIL]
    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    xs = [t.number for t in done]
    ys = [t.value for t in done]
    ax.plot(xs, ys, "o", ms=4, color="0.55", label="trial")
    best, bx, by = math.inf, [], []
    for x, y in zip(xs, ys, strict=True):
        best = min(best, y)
        bx.append(x)
        by.append(best)
    ax.step(bx, by, where="post", color="C0", lw=2, label="best so far")
    if fails:
        ax.plot(fails, [max(ys) if ys else 0] * len(fails), "x", color="C3",
                label="failed (a run cut short or off the platform)")  # fmt: skip
    ax.set_xlabel("trial")
    ax.set_ylabel(f"mean {objective}")
    ax.set_title(f"Tuning {law} (Optuna TPE)")
    ax.legend()
    ax.grid(alpha=0.3)
    with atomic_open(path, binary=True) as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
