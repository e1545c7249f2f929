"""Tuning with Optuna (issue 9): the best trial is the least mean objective of the trials'
own runs, the defaults are the first trial, a tuning resumes where it stopped, and the trials
are the same on a Dask LocalCluster as here.  Short walks at 100 Hz: what is checked is the
search's bookkeeping, not the gains."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cybercarpet.interfaces.cli import main
from cybercarpet.studies import runner as R
from cybercarpet.studies.spec import StudyError, default_params, parse_study
from cybercarpet.studies.tune import search_space, tune_study

SPEC = """\
[study]
seed = 5
rate_hz = 100
duration_s = 3

[walks]
scenarios = ["explore", "square"]

[[controllers]]
law = "smooth"
k = { range = [0.2, 5], scale = "log" }
k_w = [5, 10, 20]
"""


def _study(text: str = SPEC):
    return parse_study(text, "tune.toml", Path("."), tuning=True)


def _trial_means(out: Path) -> dict[int, float]:
    """Each trial's mean cost, computed from its runs as written."""
    means = {}
    for f in sorted((out / "trials").glob("trial-*.parquet")):
        t = pq.read_table(f)
        assert set(t.column("status").to_pylist()) == {"ok"}
        means[int(f.stem.split("-")[1])] = float(np.mean(t.column("cost").to_numpy()))
    return means


def test_search_space_of_the_table():
    space = search_space(_study())
    assert space.floats == (("k", 0.2, 5.0, True),)
    assert space.choices == (("k_w", (5.0, 10.0, 20.0)),)
    assert space.defaults() == {"k": 1.0, "k_w": 10.0} == {
        n: default_params("smooth")[n] for n in ("k", "k_w")}  # fmt: skip


def test_best_is_the_least_mean_of_the_trials_runs_and_resumes(tmp_path):
    out = tmp_path / "t"
    first = tune_study(_study(), out, 4)
    assert first.trials_run == first.trials_total == 4
    means = _trial_means(out)
    assert sorted(means) == [0, 1, 2, 3]
    assert first.default_value == pytest.approx(means[0], rel=1e-12)  # trial 0: the defaults
    t0 = pq.read_table(out / "trials" / "trial-000000.parquet").to_pylist()[0]
    assert (t0["param.k"], t0["param.k_w"]) == (1.0, 10.0)
    assert first.best_value == pytest.approx(min(means.values()), rel=1e-12)
    assert first.best_value <= first.default_value
    again = tune_study(_study(), out, 6)  # resumes: two more trials, the first four kept
    assert (again.trials_run, again.trials_total) == (2, 6)
    means6 = _trial_means(out)
    assert {i: means6[i] for i in range(4)} == means
    assert again.best_value == pytest.approx(min(means6.values()), rel=1e-12)
    saved = json.loads((out / "tune.json").read_text())
    assert saved["best_value"] == again.best_value
    assert saved["best_params"] == dict(again.best.params)
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    board = (out / "leaderboard.md").read_text()
    assert "smooth (tuned)" in board and "k=1, k_w=10" in board
    with pytest.raises(StudyError, match="holds another tuning"):
        tune_study(_study(SPEC.replace("seed = 5", "seed = 6")), out, 6)


def test_the_trials_are_the_same_on_a_local_cluster(tmp_path):
    here = tune_study(_study(), tmp_path / "here", 3)
    ex = R.DaskExecutor("local", workers=2)
    try:
        there = tune_study(_study(), tmp_path / "there", 3, executor=ex)
    finally:
        ex.close()
    assert _trial_means(tmp_path / "here") == _trial_means(tmp_path / "there")
    assert here.best == there.best and math.isfinite(here.best_value)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (SPEC + '\n[[controllers]]\nlaw = "cascaded"\n', "choose the one to tune with --law"),
        (SPEC.replace('k = { range = [0.2, 5], scale = "log" }\nk_w = [5, 10, 20]', "k = 2"),
         "nothing to search"),
        (SPEC.replace("scale = \"log\" }", "scale = \"log\", num = 3 }"), "line 11: "
         "controllers[0].k: num belongs to a grid"),
    ],
)
def test_bad_tuning_input_exits_2(capsys, tmp_path, text, needle):
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    assert main(["tune", str(spec), "--trials", "2", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err, err
