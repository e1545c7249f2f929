"""Parameter studies (issue 9): the study file's expansion, its errors (key and line), the
Parquet dataset, and resuming: a study run here, on a two-worker Dask LocalCluster, killed
mid-way as a process or with a worker killed, always ends as the same dataset.

The runs are short (2-3 s walks at 100 Hz) so that the whole file takes about half a minute:
what is checked is where runs go and what is kept, not the controllers."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cybercarpet.interfaces.cli import main
from cybercarpet.studies import runner as R
from cybercarpet.studies.spec import StudyError, parse_study

SMALL = """\
[study]
name = "small"
seed = 4
rate_hz = 100
duration_s = 2
chunk_runs = 3

[walks]
scenarios = ["explore", "square"]

[[controllers]]
law = "smooth"
k = [0.5, 2.0]

[[controllers]]
law = "cascaded"
K1 = 3.0

[sensing]
seeds = 2
"""


def _study(text: str = SMALL, tmp_path: Path | None = None):
    return parse_study(text, "study.toml", tmp_path or Path("."))


def _line(text: str, fragment: str) -> int:
    """The line number of the first line of ``text`` containing ``fragment``."""
    return next(n for n, ln in enumerate(text.splitlines(), 1) if fragment in ln)


# --- the study file --------------------------------------------------------------------------


def test_expansion_is_the_product_of_its_axes():
    s = _study()
    assert s.n_runs == 2 * 3 * 2 == len(s.runs())  # walks x (2 + 1) configs x seeds
    assert [r.run for r in s.runs()] == list(range(s.n_runs))
    labels = [c.label for c in s.controllers]
    assert labels == ["smooth k=0.5", "smooth k=2", "cascaded K1=3"]
    # common random numbers: the seed depends on the walk and the repetition only
    seeds = {(r.walk.name, r.rep): r.sensing_seed for r in s.runs()}
    assert all(r.sensing_seed == seeds[(r.walk.name, r.rep)] for r in s.runs())
    assert len(set(seeds.values())) == len(seeds)


def test_grids_and_samples():
    text = textwrap.dedent("""\
        [walks]
        scenarios = ["square"]
        [[controllers]]
        law = "backstepping"
        K1 = { grid = [1, 100], num = 3, scale = "log" }
        sample = { method = "lhs", n = 8, seed = 2 }
        K2 = { range = [2, 6] }
        [sensing]
        latency_s = [0.0, 0.02]
    """)
    s = _study(text)
    k1 = sorted({dict(c.params)["K1"] for c in s.controllers})
    assert k1 == pytest.approx([1.0, 10.0, 100.0])  # a log grid: geometric
    assert s.n_runs == 3 * 8 * 2
    k2 = np.array([dict(c.params)["K2"] for c in s.controllers[:8]])
    # a Latin hypercube: exactly one of the 8 points in each eighth of the range
    assert sorted(np.floor((k2 - 2.0) / 4.0 * 8).astype(int)) == list(range(8))
    for c in s.controllers[8:16]:  # the same samples at every grid point
        assert dict(c.params)["K2"] in k2


def test_sobol_sample_is_seeded_and_in_range():
    text = SMALL.replace('k = [0.5, 2.0]', 'sample = { method = "sobol", n = 4, seed = 9 }\n'
                         'k = { range = [0.1, 10], scale = "log" }')  # fmt: skip
    a, b = _study(text), _study(text)
    ks = [dict(c.params)["k"] for c in a.controllers if c.law == "smooth"]
    assert len(ks) == 4 and all(0.1 <= k <= 10 for k in ks) and len(set(ks)) == 4
    assert [c.params for c in a.controllers] == [c.params for c in b.controllers]
    assert a.spec_hash == b.spec_hash
    c = _study(text.replace("seed = 9", "seed = 10"))
    assert c.spec_hash != a.spec_hash


@pytest.mark.parametrize(
    ("edit", "key", "fragment"),
    [
        (("K1 = 3.0", "K9 = 3.0"), "controllers[1].K9", "K9 = 3.0"),
        (("law = \"cascaded\"", "law = \"nope\""), "controllers[1].law", 'law = "nope"'),
        (("k = [0.5, 2.0]", "k = { grid = [1, 2], num = 1 }"), "controllers[0].k", "k = {"),
        (("k = [0.5, 2.0]", "k = { range = [1, 2] }"), "controllers[0].k", "k = {"),
        (("k = [0.5, 2.0]", "k = [-1.0]"), "controllers[0]", "[[controllers]]"),
        (("seeds = 2", "seeds = 0"), "sensing.seeds", "seeds = 0"),
        (("seeds = 2", "latency_s = -1"), "sensing", "[sensing]"),
        (("seeds = 2", "nois = 1"), "sensing.nois", "nois = 1"),
        (("chunk_runs = 3", "chunk_runs = 0"), "study.chunk_runs", "chunk_runs = 0"),
        (("rate_hz = 100", "rate = 100"), "study.rate", "rate = 100"),
        (('scenarios = ["explore", "square"]', 'scenarios = ["nowhere*"]'), "walks.scenarios",
         "nowhere"),
    ],
)
def test_a_malformed_spec_names_its_key_and_line(edit, key, fragment):
    text = SMALL.replace(*edit)
    assert text != SMALL
    with pytest.raises(StudyError) as e:
        _study(text)
    msg = str(e.value)
    assert f"study.toml, line {_line(text, fragment)}: {key}" in msg, msg


def test_invalid_toml_names_the_line():
    text = SMALL.replace("K1 = 3.0", "K1 = = 3.0")
    line = _line(text, "= =")
    with pytest.raises(StudyError, match=rf"study.toml: not valid TOML: .*line {line}"):
        _study(text)


def test_recorded_walk_files(tmp_path):
    t = np.linspace(0.0, 4.0, 41)
    rows = "\n".join(f"{ti:.3f},{0.8 * ti:.4f},{0.1 * np.sin(ti):.4f}" for ti in t)
    (tmp_path / "walks").mkdir()
    (tmp_path / "walks" / "a.csv").write_text("t,x,y\n" + rows + "\n")
    text = SMALL.replace('scenarios = ["explore", "square"]', 'files = ["walks/*.csv"]')
    s = parse_study(text, str(tmp_path / "s.toml"), tmp_path)
    assert [w.name for w in s.walks] == ["a"]
    assert s.walks[0].walker(None).duration_s == pytest.approx(4.0)
    before = s.spec_hash
    (tmp_path / "walks" / "a.csv").write_text("t,x,y\n" + rows.replace("0.8", "0.9") + "\n0\n")
    with pytest.raises(StudyError, match=r"walks.files: a.csv"):
        parse_study(text, str(tmp_path / "s.toml"), tmp_path)
    (tmp_path / "walks" / "a.csv").write_text("t,x,y\n" + "\n".join(
        f"{ti:.3f},{0.9 * ti:.4f},0" for ti in t) + "\n")  # fmt: skip
    s = parse_study(text, str(tmp_path / "s.toml"), tmp_path)
    assert s.spec_hash != before
    # the walk travels with the study: a worker elsewhere needs no copy of the file
    (tmp_path / "walks" / "a.csv").unlink()
    table = R.run_chunk(s, R.chunks_of(s)[0])
    assert set(table.column("status").to_pylist()) == {"ok"}
    assert table.column("walk").to_pylist()[0] == "a"


# --- running it ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small study run uninterrupted on this machine: the dataset every other way of
    running it must reproduce."""
    out = tmp_path_factory.mktemp("reference")
    res = R.run_study(_study(), out)
    assert res.runs_run == res.runs_total == 12 and res.failed_runs == 0
    return out, R.read_dataset(out)


def test_the_dataset_has_one_row_per_run_with_its_parameters_and_metrics(reference):
    out, table = reference
    s = _study()
    rows = table.to_pylist()
    assert [r["run"] for r in rows] == list(range(s.n_runs))
    assert len(list((out / "runs").glob("chunk-*.parquet"))) == len(R.chunks_of(s)) == 4
    for spec, row in zip(s.runs(), rows, strict=True):
        assert row["walk"] == spec.walk.name and row["law"] == spec.controller.law
        assert row["sensing_seed"] == spec.sensing_seed and row["status"] == "ok"
        params = dict(spec.controller.params)
        for name in s.param_names:
            v = row[f"param.{name}"]
            assert (v is None) if name not in params else (v == params[name])
        assert math.isfinite(row["cost"]) and row["duration_s"] == pytest.approx(2.0)
    # a row is what simulate gives for that run (the batch equals single runs)
    from cybercarpet.analysis.bench import START, result_figures, simulate_run

    spec = s.runs()[7]
    res = simulate_run(spec.walk.walker(2.0), spec.controller.build(100.0), "prototype", START,
                       spec.sensing_seed)  # fmt: skip
    _, figs = result_figures(res)
    assert rows[7]["cost"] == pytest.approx(figs["cost"], rel=1e-12)


def test_rerunning_skips_what_is_done_and_a_changed_spec_is_refused(reference, tmp_path):
    out, table = reference
    again = R.run_study(_study(), out)
    assert again.runs_run == 0 and again.chunks_skipped == 4
    assert R.read_dataset(out).equals(table)
    with pytest.raises(StudyError, match=r"holds the results of another study.*changed: seeds"):
        R.run_study(_study(SMALL.replace("seeds = 2", "seeds = 3")), out)


def test_resume_after_a_lost_chunk_and_a_half_written_file(reference, tmp_path):
    _, table = reference
    out = tmp_path / "s"
    R.run_study(_study(), out)
    (out / "runs" / "chunk-000002.parquet").unlink()  # lost in flight
    (out / "runs" / ".chunk-000003.parquet.1234abcd.tmp").write_bytes(b"PAR1 half")
    res = R.run_study(_study(), out)
    assert (res.chunks_run, res.chunks_skipped) == (1, 3)
    assert not list((out / "runs").glob(".*.tmp"))
    assert R.read_dataset(out).equals(table)


def test_a_two_worker_local_cluster_gives_the_same_dataset_and_survives_a_killed_worker(
    reference, tmp_path
):
    _, table = reference
    ex = R.DaskExecutor("local", workers=2)
    try:
        assert ex.address.startswith("tcp://127.0.0.1:")
        pids = list(ex.client.run(os.getpid).values())
        assert len(pids) == 2
        killed: list[int] = []

        def progress(done: int, total: int) -> None:
            if done and not killed:  # the first chunk is in: kill a worker mid-study
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        study = _study(SMALL.replace("chunk_runs = 3", "chunk_runs = 1"))
        res = R.run_study(study, tmp_path / "dask", ex, progress)
        assert killed and res.runs_run == 12
        got = R.read_dataset(tmp_path / "dask")
    finally:
        ex.close()
    # chunking differs (1 run per chunk), the rows do not
    assert got.drop(["chunk"]).equals(table.drop(["chunk"]))


def test_a_killed_sweep_process_resumes_to_the_same_dataset(reference, tmp_path):
    _, table = reference
    spec = tmp_path / "study.toml"
    spec.write_text(SMALL.replace("chunk_runs = 3", "chunk_runs = 1"))  # 12 chunks
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cybercarpet", "sweep", str(spec), "--out", str(out), "-q"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "runs").glob("chunk-*.parquet")):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        if proc.stderr:
            proc.stderr.close()
    partial = len(list((out / "runs").glob("chunk-*.parquet")))
    assert 1 <= partial < 12  # killed mid-study
    _assert_no_process_left(str(spec))
    done = subprocess.run(cmd[:-1] + ["--json"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    import json

    assert json.loads(done.stdout)["chunks_skipped"] == partial
    assert R.read_dataset(out).drop(["chunk"]).equals(table.drop(["chunk"]))


def _assert_no_process_left(marker: str, timeout_s: float = 5.0) -> None:
    """No process whose command line names ``marker`` is left (the killed sweep's workers end
    with it)."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit() and d.name != str(os.getpid()):
                try:
                    if marker.encode() in (d / "cmdline").read_bytes():
                        left.append(d.name)
                except OSError:
                    continue
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert not left, f"processes left behind: {left}"


# --- the command line ------------------------------------------------------------------------


def test_dry_run_counts_and_estimates(capsys, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL)
    assert main(["sweep", str(spec), "--dry-run", "--json", "-q"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["runs"] == 12 and info["chunks"] == 4
    assert info["simulated_s"] == pytest.approx(12 * 2.0)
    assert info["estimate_s"] > 0 and set(info["rates"]) == {"smooth", "cascaded"}
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("setup", "needle"),
    [
        ("bad_key", "line 13: controllers[0].kk"),
        ("missing", "cannot read study file"),
        ("no_out", "--out DIR is required"),
        ("not_a_study", "is not empty and holds no study"),
    ],
)
def test_bad_input_exits_2(capsys, tmp_path, setup, needle):
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL.replace("k = [0.5", "kk = [0.5") if setup == "bad_key" else SMALL)
    argv = ["sweep", str(spec if setup != "missing" else tmp_path / "none.toml")]
    if setup != "no_out":
        argv += ["--out", str(tmp_path / "out")]
    if setup == "not_a_study":
        (tmp_path / "out").mkdir()
        (tmp_path / "out" / "notes.txt").write_text("mine")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    if setup == "not_a_study":
        assert (tmp_path / "out" / "notes.txt").read_text() == "mine"
