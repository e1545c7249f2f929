"""The benchmark of every controller (:mod:`cybercarpet.analysis.bench`, ``cybercarpet bench``).

Fast by design (the suite's budget): the leaderboard's arithmetic is checked on metric values
given by hand; every simulation here is a tiny suite -- a scripted scenario or two cut to a
few seconds, at 50 Hz (the claims tested do not depend on the rate: known answers of a walker
standing still, a singularity at the first sample, an inequality of the tuner that holds at
any rate).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import pytest

from cybercarpet.analysis import bench as B
from cybercarpet.interfaces import bench as cli_bench
from cybercarpet.interfaces.cli import main
from cybercarpet.simulation import Start

RATE = 50.0  # Hz: tiny runs (module doc)


def _run(entry: str, walk: str, status: str = "ok", **m: float) -> B.RunRecord:
    return B.RunRecord(entry, walk, status, dict(m))


# --- the leaderboard's arithmetic ------------------------------------------------------------


def test_leaderboard_means_worsts_ranks_and_counts():
    a = B.Entry("smooth", "velocity", (("k", 1.0),))
    b = B.Entry("cascaded", "acceleration", (("k", 1.0), ("K1", 20.0), ("K2", 20.0)))
    c = B.Entry("iol", "velocity", (("k", 1.0),))
    d = B.Entry("none", "velocity")
    records = [
        _run("smooth", "w1", cost=4.0, max_radius=1.0),
        _run("smooth", "w2", "left_platform", cost=2.0, max_radius=3.0),
        _run("cascaded", "w1", cost=1.0, max_radius=0.5),
        _run("cascaded", "w2", cost=2.0, max_radius=0.7),
        # the cheapest mean, but a run cut short: ranks below every entry without one
        _run("iol", "w1", cost=0.1, max_radius=0.5),
        _run("iol", "w2", "singular", cost=math.nan, max_radius=0.5),
        _run("none", "w1", cost=10.0, max_radius=5.0),
        _run("none", "w2", cost=30.0, max_radius=9.0),
    ]
    rows = B.leaderboard(records, [a, b, c, d])
    assert [r.entry for r in rows] == ["cascaded", "smooth", "none", "iol"]
    assert [r.rank for r in rows] == [1, 2, 3, 4]
    by = {r.entry: r for r in rows}
    assert by["smooth"].mean["cost"] == 3.0 and by["smooth"].worst["cost"] == 4.0
    assert by["smooth"].mean["max_radius"] == 2.0 and by["smooth"].worst["max_radius"] == 3.0
    assert by["cascaded"].mean["cost"] == 1.5 and by["cascaded"].worst["max_radius"] == 0.7
    assert by["none"].mean["cost"] == 20.0 and by["none"].worst["cost"] == 30.0
    # a run without a finite value does not enter the mean or the worst
    assert by["iol"].mean["cost"] == 0.1 and by["iol"].worst["cost"] == 0.1
    assert by["smooth"].statuses == {"ok": 1, "left_platform": 1, "singular": 0, "diverged": 0}
    assert by["iol"].statuses["singular"] == 1 and by["iol"].cut_short == 1
    assert all(r.runs == 2 for r in rows)
    # the CSV carries every mean and worst and the counts, in rank order
    first = next(csv.DictReader(io.StringIO(B.leaderboard_csv(rows))))
    assert first["entry"] == "cascaded" and float(first["mean_cost"]) == 1.5
    assert first["n_ok"] == "2" and float(first["worst_max_radius"]) == 0.7


def test_leaderboard_tie_keeps_entry_order_and_bools_average_as_shares():
    a, b = B.Entry("sgn", "velocity", (("k", 1.0),)), B.Entry("smooth", "velocity", (("k", 1.0),))
    records = [_run("smooth", "w", cost=1.0, left_safe_radius=True),
               _run("smooth", "v", cost=1.0, left_safe_radius=False),
               _run("sgn", "w", cost=1.0, left_safe_radius=False),
               _run("sgn", "v", cost=1.0, left_safe_radius=False)]  # fmt: skip
    rows = B.leaderboard(records, [a, b])
    assert [r.entry for r in rows] == ["sgn", "smooth"]
    assert rows[1].mean["left_safe_radius"] == 0.5 and rows[1].worst["left_safe_radius"] == 1.0


def test_suites_glob_and_seeds():
    papers = B.build_suite("papers")
    assert [w.seed for w in papers.walks] == [None] * len(papers.walks)
    assert "square" in [w.name for w in papers.walks]
    sq = B.build_suite("sq*", duration_s=3.0)
    assert [w.name for w in sq.walks] == ["square"] and sq.walks[0].walker.duration_s == 3.0
    for bad in ("nonesuch", "zz*"):
        with pytest.raises(B.BenchError, match=bad.replace("*", r"\*")):
            B.build_suite(bad)
    with pytest.raises(B.BenchError, match="seeds"):
        B.build_suite("papers", seeds=0)


def test_every_registered_law_is_an_entry_at_its_level():
    from cybercarpet.control.registry import ACCELERATION_LAWS, FEEDBACK_LAWS

    entries = B.default_entries()
    assert [e.law for e in entries] == [*FEEDBACK_LAWS, *ACCELERATION_LAWS]
    levels = {e.law: e.level for e in entries}
    # a law's entry runs at the law's level: velocity for the papers' feedback laws, the
    # law's own for a standalone one (mpc, perceptual), acceleration for paper 2's
    assert all(levels[n] == FEEDBACK_LAWS[n].level for n in FEEDBACK_LAWS)
    assert {FEEDBACK_LAWS[n].level for n in ("none", "iol", "sgn", "smooth")} == {"velocity"}
    assert all(levels[n] == "acceleration" for n in ACCELERATION_LAWS)
    # the papers' defaults: k = 1, K = diag(20, 20)
    assert dict(next(e for e in entries if e.law == "cascaded").gains) == {
        "k": 1.0, "K1": 20.0, "K2": 20.0}  # fmt: skip
    assert next(e for e in entries if e.law == "none").gains == ()
    with pytest.raises(B.BenchError, match="nonesuch"):
        B.parse_laws(["smooth,nonesuch"])


def test_cli_defaults_are_the_librarys():
    assert cli_bench.DEFAULT_RATE_HZ == B.DEFAULT_RATE_HZ
    assert cli_bench.DEFAULT_SEEDS == B.DEFAULT_SEEDS
    assert cli_bench.MAX_SEEDS == B.MAX_SEEDS == B.TUNING_SEED


# --- runs with known answers -------------------------------------------------------------


def test_still_walker_without_control_has_the_closed_form_figures():
    """The walker stands at R = 0.5 m (START) and the platform does not move: R^2 = 0.25
    throughout, nothing is felt, so cost = 0.25 m^2 and rms_radius = 0.5 m exactly."""
    suite = B.build_suite("still", duration_s=2.0)
    (rec,) = B.run_entries(B.default_entries(["none"]), suite, "ideal", RATE)
    assert rec.status == "ok"
    m = rec.metrics
    assert m["cost"] == pytest.approx(0.25, abs=1e-12)
    assert m["rms_radius"] == pytest.approx(0.5, abs=1e-12)
    assert m["max_radius"] == pytest.approx(0.5, abs=1e-12)
    assert m["p95_apparent_accel"] == 0.0 and m["time_above_perception_s"] == 0.0
    assert m["peak_v"] == m["peak_omega"] == 0.0


def test_a_singular_law_is_reported_not_raised():
    """From the papers' start (0, 1), theta = 0, the walker is on the Y_T axis, where the
    decoupling law (4)-(5) is singular: the run stops at once with status 'singular', the
    entry ranks below the ones that finished."""
    suite = B.build_suite("still", duration_s=1.0)
    entries = B.default_entries(["iol", "smooth"])
    records = B.run_entries(entries, suite, "ideal", RATE, start=Start())
    status = {r.entry: r.status for r in records}
    assert status == {"iol": "singular", "smooth": "ok"}
    rows = B.leaderboard(records, entries)
    assert [r.entry for r in rows] == ["smooth", "iol"]
    assert rows[1].statuses["singular"] == 1


def test_tuner_is_never_worse_than_the_defaults_on_its_tuning_set():
    """The defaults are the first point of every coordinate sweep and a point replaces the
    current one only if strictly better: the chosen gains' objective is <= the defaults'
    (a mathematical property of the search).  Both objectives are checked against fresh
    runs of the two entries on the tuning set."""
    tuning = B.build_suite("s*", duration_s=4.0)  # square, stop-and-go, straight, still
    entry = B.default_entries(["smooth"])[0]
    res = B.tune(entry, tuning, "ideal", RATE)
    assert res.objective <= res.default_objective
    # one gain, one sweep, plus the steps beyond the grid's edge if its best was there
    assert len(B.TUNE_FACTORS) <= len(res.tried) <= len(B.TUNE_FACTORS) + B.EXTEND_STEPS
    assert res.entry.tuned and res.entry.law == "smooth"
    for e, expected in ((entry, res.default_objective), (res.entry, res.objective)):
        records = B.run_entries([e], tuning, "ideal", RATE)
        obj = B._objective([(r.status, r.metrics) for r in records])
        assert obj[0] == expected[0]
        assert obj[1] == pytest.approx(expected[1], rel=1e-12)


def test_tuner_goes_beyond_the_grid_edge_while_that_improves():
    """On a grid of two factors one of them is the best and on the edge, so the tuner steps
    beyond it while that improves: the chosen factor is the least objective of all it tried,
    and it is the smallest or largest factor tried only if every extension step was spent
    (otherwise the step beyond it was tried and found no better)."""
    tuning = B.build_suite("s*", duration_s=4.0)
    entry = B.default_entries(["smooth"])[0]
    ((name, k0),) = entry.gains
    for grid in ((1.0, 0.5), (1.0, 2.0)):
        res = B.tune(entry, tuning, "ideal", RATE, factors=grid)
        tried = {round(dict(key)[name] / k0, 9): obj for key, obj in res.tried}
        chosen = round(dict(res.entry.gains)[name] / k0, 9)
        assert len(tried) > len(grid), tried  # the best of two is always on the edge
        assert res.objective == tried[chosen] == min(tried.values())
        if chosen in (min(tried), max(tried)):
            assert len(tried) == len(grid) + B.EXTEND_STEPS, (grid, tried, chosen)


# --- the command line ------------------------------------------------------------------------


def _bench(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(["bench", "-q", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_end_to_end_writes_every_file_and_prints_json(tmp_path: Path, capsys):
    out_dir = tmp_path / "bench"
    args = ["--suite", "st*", "--laws", "smooth", "none", "cascaded", "--rate", str(RATE),
            "--duration", "2", "--no-tune", "--out", str(out_dir)]  # fmt: skip
    code, out, err = _bench([*args, "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert [r["entry"] for r in doc["leaderboard"]] and doc["platform"] == "ideal"
    assert {r["entry"] for r in doc["leaderboard"]} == {"smooth", "none", "cascaded"}
    assert sorted(doc["walks"]) == ["still", "stop-and-go", "straight"]
    assert all(r["runs"] == 3 for r in doc["leaderboard"])
    for name in B.OUTPUT_FILES:
        assert (out_dir / name).is_file(), name
    assert (out_dir / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = (out_dir / "runs.csv").read_text().splitlines()
    assert len(runs) == 1 + 3 * 3  # header + entries x walks
    assert json.loads((out_dir / "bench.json").read_text())["leaderboard"] == doc["leaderboard"]
    assert not list(out_dir.glob(".*.tmp"))  # nothing half-written left behind
    # without --json: the Markdown table
    code, out, err = _bench(args, capsys)
    assert code == 0, err
    assert "| # | controller |" in out and "wrote 5 files" in out


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--suite", "nonesuch"], "--suite"),
        (["--laws", "nonesuch"], "nonesuch"),
        (["--platform", "nonesuch"], "nonesuch"),
        (["--platform", "missing.toml"], "missing.toml"),
        (["--seeds", "0"], "--seeds"),
        (["--rate", "-5"], "--rate"),
    ],
)
def test_cli_bad_input_exits_2_naming_it(args, names, capsys):
    code, out, err = _bench(["--suite", "still", "--duration", "1", "--no-tune", *args], capsys)
    assert code == 2
    assert names in err and err.count("\n") == 1 and out == ""


def test_cli_unwritable_out_exits_2_before_running(tmp_path: Path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, out, err = _bench(["--suite", "still", "--duration", "1", "--no-tune", "--out",
                             str(blocker / "sub")], capsys)  # fmt: skip
    assert code == 2 and "--out" in err and "is a file" in err
