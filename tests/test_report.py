"""``cybercarpet report DIR``: the summary, the heat maps and the Pareto front of a study's
dataset (cybercarpet.studies.report), on a real dataset.

The dataset is made of real simulations (the benchmark's runs, analysis.bench.run_entries, on
three 3 s walks) written in the sweep's layout (one row per run, chunks of Parquet): a 2 x 2
grid of the cascaded law's K1, K2, a 1-D sweep of the smooth law's k, and the law 'none',
under which the walker walks off the platform (real left_platform runs).  The report's figures
are checked against the dataset read back independently (pyarrow, numpy), the Pareto front
against its definition, and the command line's bad input against its exit status.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cybercarpet.analysis import bench as B
from cybercarpet.analysis.metrics import FELT_METRICS
from cybercarpet.interfaces import cli
from cybercarpet.studies import report as R

DURATION_S = 3.0
GRID_K = (10.0, 40.0)  # cascaded: K1 x K2 (paper 2's default is 20)
SMOOTH_K = (0.5, 2.0)
CHUNK_RUNS = 5


def _entries() -> list[B.Entry]:
    grid = [B.Entry("cascaded", "acceleration", (("k", 1.0), ("K1", k1), ("K2", k2)))
            for k1, k2 in itertools.product(GRID_K, GRID_K)]  # fmt: skip
    smooth = [B.Entry("smooth", "velocity", (("k", k),)) for k in SMOOTH_K]
    return [*grid, *smooth, B.Entry("none", "velocity")]


def _controller(entry: B.Entry) -> str:
    return " ".join([entry.law, *(f"{n}={v:g}" for n, v in entry.gains)])


def write_study(root: Path, rows: list[dict], name: str = "report test") -> Path:
    """``rows`` in the sweep's layout: DIR/study.toml, DIR/study.json and chunks of
    :data:`CHUNK_RUNS` runs in DIR/runs/."""
    (root / "runs").mkdir(parents=True)
    (root / "study.toml").write_text(f'name = "{name}"\n', encoding="utf-8")
    chunks = max(1, -(-len(rows) // CHUNK_RUNS))
    info = {"spec_hash": "0" * 16, "runs": len(rows), "chunks": chunks, "format": 1}
    (root / "study.json").write_text(json.dumps(info), encoding="utf-8")
    for c in range(chunks):
        part = rows[c * CHUNK_RUNS : (c + 1) * CHUNK_RUNS]
        table = pa.Table.from_pylist(part, schema=_schema(rows))
        pq.write_table(table, root / "runs" / f"chunk-{c:06d}.parquet")
    return root


def _schema(rows: list[dict]) -> pa.Schema:
    ints = ("run", "chunk", "walk_seed", "rep", "sensing_seed")
    texts = ("walk", "scenario", "law", "controller", "config", "profile", "status", "error")
    fields = []
    for k in rows[0]:
        t = pa.int64() if k in ints else pa.string() if k in texts else pa.float64()
        fields.append(pa.field(k, t))
    return pa.schema(fields)


@pytest.fixture(scope="module")
def runs() -> list[dict]:
    """One row per (entry, walk), as the sweep writes it, from real simulations."""
    walks = (*B.build_suite("explore", seeds=2, duration_s=DURATION_S).walks,
             *B.build_suite("straight", duration_s=DURATION_S).walks)  # fmt: skip
    suite = B.Suite("report test", walks)
    entries = _entries()
    records = B.run_entries(entries, suite, "ideal")
    by_name = {w.name: w for w in walks}
    params = ("k", "K1", "K2")
    rows = []
    for i, rec in enumerate(records):
        entry = entries[i // len(walks)]  # run_entries: every walk of an entry in turn
        assert rec.entry == entry.label
        walk = by_name[rec.walk]
        g = dict(entry.gains)
        controller = _controller(entry)
        row = {"run": i, "chunk": i // CHUNK_RUNS, "walk": walk.name, "scenario": walk.scenario,
               "walk_seed": walk.seed, "law": entry.law, "controller": controller,
               "config": f"{controller} | ideal",
               **{f"param.{p}": g.get(p) for p in params},
               "profile": "ideal", "rep": 0, "sensing_seed": walk.sensing_seed,
               "status": rec.status, "error": None}  # fmt: skip
        row.update({k: rec.metrics[k] for k, _ in FELT_METRICS})
        row.update({k: rec.metrics[k] for k, _ in B.RUN_FIGURES})
        rows.append(row)
    return rows


@pytest.fixture(scope="module")
def study(runs, tmp_path_factory) -> Path:
    return write_study(tmp_path_factory.mktemp("study") / "s", runs)


@pytest.fixture(scope="module")
def reported(study) -> Path:
    assert cli.main(["report", str(study), "-q"]) == 0
    return study / "report"


def _csv(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text(encoding="utf-8"))))


def _by_config(study: Path) -> dict[str, dict[str, np.ndarray]]:
    """The dataset read back with pyarrow alone, grouped by config."""
    t = pq.read_table(study / "runs").to_pydict()
    out: dict[str, dict[str, np.ndarray]] = {}
    for c in dict.fromkeys(t["config"]):
        sel = [i for i, x in enumerate(t["config"]) if x == c]
        out[c] = {k: np.asarray([v[i] for i in sel]) for k, v in t.items()}
    return out


def test_the_dataset_is_real(runs):
    """What the other tests stand on: the grid's runs differ, and 'none' loses the walker."""
    costs = {r["config"]: r["cost"] for r in runs if r["walk"] == "explore#0"}
    assert len(set(costs.values())) == len(costs) == 7
    assert {r["status"] for r in runs if r["law"] == "none"} >= {"left_platform"}
    assert all(r["status"] == "ok" for r in runs if r["law"] == "cascaded")


def test_summary_means_equal_the_datasets(study, reported):
    data = _by_config(study)
    rows = _csv(reported / "summary.csv")
    assert [r["config"] for r in rows] != [] and {r["config"] for r in rows} == set(data)
    for r in rows:
        d = data[r["config"]]
        assert int(r["runs"]) == len(d["run"]) == 3
        for s in R.STATUSES:
            assert int(r[f"n_{s}"]) == int(np.sum(d["status"] == s))
        assert float(r["mean_cost"]) == pytest.approx(np.mean(d["cost"]), rel=1e-9)
        assert float(r["worst_cost"]) == pytest.approx(np.max(d["cost"]), rel=1e-9)
        assert float(r["mean_p95_apparent_accel"]) == pytest.approx(
            np.mean(d["p95_apparent_accel"]), rel=1e-9)
        assert float(r["worst_max_radius"]) == pytest.approx(np.max(d["max_radius"]), rel=1e-9)
        k1 = d["param.K1"][0]  # None where the law has no K1: an empty cell
        assert r["param.K1"] == "" if k1 is None else float(r["param.K1"]) == k1
    # ranked by mean cost (no run here is cut short: left_platform is not)
    means = [float(r["mean_cost"]) for r in rows]
    assert means == sorted(means)
    assert [int(r["rank"]) for r in rows] == list(range(1, len(rows) + 1))
    md = (reported / "summary.md").read_text(encoding="utf-8")
    assert all(f"| {r['rank']} | {r['config'].replace('|', chr(92) + '|')} | 3 |" in md
               for r in rows)  # a '|' in a label is escaped in the table


def test_pareto_front_is_the_non_dominated_set(study, reported):
    data = _by_config(study)
    rows = _csv(reported / "pareto.csv")
    pts = {c: (np.max(d["max_radius"]), np.mean(d["p95_apparent_accel"])) for c, d in data.items()}
    for r in rows:
        x, y = pts[r["config"]]
        assert float(r["worst_max_radius"]) == pytest.approx(x, rel=1e-9)
        assert float(r["mean_p95_apparent_accel"]) == pytest.approx(y, rel=1e-9)
        dominated = any(xo <= x and yo <= y and (xo < x or yo < y)
                        for c, (xo, yo) in pts.items()
                        if np.all(data[c]["status"] == "ok"))  # fmt: skip
        candidate = bool(np.all(data[r["config"]]["status"] == "ok"))
        assert (r["candidate"] == "True") == candidate
        assert (r["on_front"] == "True") == (candidate and not dominated), r["config"]
    # 'none' feels nothing (p95 0) and so dominates on that axis, but loses the walker
    assert [r["candidate"] for r in rows if r["config"] == "none | ideal"] == ["False"]
    assert 1 <= sum(r["on_front"] == "True" for r in rows) < len(rows)
    assert (reported / "pareto.png").stat().st_size > 10_000


def test_pareto_front_with_ties_follows_the_definition():
    """On integer points (many ties, repeated points) the front is exactly the points no
    other point dominates; a NaN is neither on the front nor dominates."""
    rng = np.random.default_rng(9)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        x = rng.integers(0, 4, n).astype(float)
        y = rng.integers(0, 4, n).astype(float)
        if n > 2:
            x[0] = np.nan
        on = R.pareto_front(x, y)
        ok = np.isfinite(x) & np.isfinite(y)
        want = [bool(ok[i]) and not any(ok[j] and x[j] <= x[i] and y[j] <= y[i]
                                        and (x[j] < x[i] or y[j] < y[i]) for j in range(n))
                for i in range(n)]  # fmt: skip
        assert on.tolist() == want, (x, y)


def test_a_heat_map_for_the_two_parameter_grid_and_none_for_one(study, reported):
    maps = sorted(p.name for p in reported.glob("heatmap-*.png"))
    assert maps == ["heatmap-cascaded.png"]
    assert (reported / "heatmap-cascaded.png").stat().st_size > 10_000
    found, notes = R.grids(R.load_dataset(study))
    (g,) = found
    assert (g.law, g.x_param, g.y_param) == ("cascaded", "K1", "K2")
    assert g.x_values == g.y_values == GRID_K
    assert g.fixed == (("k", 1.0),)
    data = _by_config(study)
    for (ix, k1), (iy, k2) in itertools.product(enumerate(GRID_K), enumerate(GRID_K)):
        d = data[f"cascaded k=1 K1={k1:g} K2={k2:g} | ideal"]
        assert g.mean_cost[iy, ix] == pytest.approx(np.mean(d["cost"]), rel=1e-12)
        assert g.runs[iy, ix] == 3
    assert any(n.startswith("smooth (ideal): one parameter varied (k)") for n in notes)
    assert any(n.startswith("none (ideal): no parameter varied") for n in notes)
    page = (reported / "report.md").read_text(encoding="utf-8")
    assert "](heatmap-cascaded.png)" in page and "](pareto.png)" in page
    assert "# Study report: report test" in page and "21 runs in 5 chunks" in page


def test_failed_runs_are_listed_with_their_errors(runs, tmp_path):
    """The real left_platform runs, and a run that raised as the sweep records it (status
    error, its message, null figures): listed on the page and in failures.csv, and the
    config with the error ranked last although its finite runs cost little."""
    first = runs[0]
    raised = {**first, "run": len(runs), "status": "error", "error": "ValueError: boom",
              **{k: None for k, _ in FELT_METRICS}, **{k: None for k, _ in B.RUN_FIGURES}}
    root = write_study(tmp_path / "s", [*runs, raised])
    out = tmp_path / "out"
    assert cli.main(["report", str(root), "--out", str(out), "-q"]) == 0
    failed = _csv(out / "failures.csv")
    left = [r for r in runs if r["status"] != "ok"]
    assert len(failed) == len(left) + 1 >= 3
    assert {(f["walk"], f["status"]) for f in failed} == {
        *((r["walk"], r["status"]) for r in left), (first["walk"], "error")}
    assert failed[-1]["error"] == "ValueError: boom"
    page = (out / "report.md").read_text(encoding="utf-8")
    assert "ValueError: boom" in page and f"{len(failed)} of {len(runs) + 1} runs" in page
    summary = _csv(out / "summary.csv")
    assert summary[-1]["config"] == first["config"] and summary[-1]["n_error"] == "1"
    assert int(summary[-1]["runs"]) == 4


def _columns_dropped(runs: list[dict], drop: str) -> list[dict]:
    return [{k: v for k, v in r.items() if k != drop} for r in runs]


@pytest.mark.parametrize("case", ["missing", "a file", "no dataset", "no cost column", "empty",
                                  "not parquet"])
def test_bad_input_exits_2_and_writes_nothing(case, runs, tmp_path, capsys):
    root = tmp_path / "s"
    if case == "a file":
        root.write_text("x", encoding="utf-8")
    elif case == "no dataset":
        root.mkdir()
        (root / "study.json").write_text("{}", encoding="utf-8")
    elif case == "no cost column":
        write_study(root, _columns_dropped(runs, "cost"))
    elif case == "empty":
        write_study(root, runs[:1])
        pq.write_table(pa.Table.from_pylist([], schema=_schema(runs)),
                       root / "runs" / "chunk-000000.parquet")  # fmt: skip
    elif case == "not parquet":
        write_study(root, runs)
        (root / "runs" / "chunk-000001.parquet").write_text("half a chunk", encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["report", str(root), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cybercarpet report: error:") and err.count("\n") == 1
    expected = {"missing": "no study folder", "a file": "is not a folder",
                "no dataset": "holds no dataset", "no cost column": "lacks the column(s) cost",
                "empty": "is empty (0 runs)", "not parquet": "chunk-000001.parquet"}[case]
    assert expected in err
    assert not out.exists()


def test_help_names_every_output_file(capsys):
    assert cli.main(["report", "--help"]) == 0
    text = capsys.readouterr().out
    for name in (*R.OUTPUT_FILES, "heatmap-LAW.png", "DIR/report"):
        assert name in text
