"""Runs per second of a parameter study: this machine's executor against a Dask LocalCluster,
in the same run (issue 9: the cluster path's overhead at least 100,000 short runs).

Usage (from the repository root)::

    python -m benchmarks.study_scale                 # 100,800 runs of 1 s, about 4 minutes
    python -m benchmarks.study_scale --quick         # 11,200 runs, a smoke test
    python -m benchmarks.study_scale --json out.json

The study: the smooth law with feedforward and observer on a 6 x 6 grid of ``k`` and ``k_w``,
on every human-gait scenario at 4 walk seeds, on the prototype platform, each run 1 s at
250 Hz, in chunks of 1000 runs; four blocks of 25 tracker seeds each (four study seeds), so
100,800 runs in all (``--quick``: 5 x 5 and 4 seeds per block).  Each block runs with the
local executor and on a LocalCluster of one single-threaded worker process per core
(``--dask local``), in alternating order, so that a change in the machine's load during the
run hits both sides of the ratio.  Both datasets of every block are compared row for row
(they must be equal).  The cluster's start-up (its
processes, the kernels loaded in each) is timed apart; the overhead is the cluster's wall time
over the local one, minus one.  The extrapolation to N machines is printed with its
assumptions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

SPEC = """\
[study]
name = "scale"
seed = 11
duration_s = 1
chunk_runs = 1000

[walks]
suites = ["realistic"]
seeds = 4

[[controllers]]
law = "smooth"
k = {{ grid = [0.3, 3], num = {n}, scale = "log" }}
k_w = {{ grid = [3, 30], num = {n}, scale = "log" }}

[sensing]
seeds = {seeds}
"""

#: The issue's bound on the cluster path's overhead at this size.
TARGET_OVERHEAD = 0.15
#: The region of docs/studies.md that ``--docs`` rewrites.
DOCS_BEGIN = "<!-- made by benchmarks.study_scale --docs: do not edit -->"
DOCS_END = "<!-- end of benchmarks.study_scale --docs -->"
DOCS = Path(__file__).resolve().parents[1] / "docs" / "studies.md"


def _timed(study: Any, executor: Any) -> tuple[float, Any]:
    from cybercarpet.studies import runner as R

    d = Path(tempfile.mkdtemp(prefix="cc-study-"))
    try:
        t = time.perf_counter()
        R.run_study(study, d, executor)
        wall = time.perf_counter() - t
        return wall, R.read_dataset(d)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def measure(quick: bool, blocks: int = 4) -> dict[str, Any]:
    """The study run in ``blocks`` parts (the same grid at different study seeds, so different
    tracker errors), each part with both executors, in alternating order (L D, D L, ...): a
    change of the machine's load during the run hits both sides of the ratio alike."""
    from cybercarpet.studies import runner as R
    from cybercarpet.studies.spec import parse_study

    n, seeds = (5, 4) if quick else (6, 25)
    parts = [parse_study(SPEC.format(n=n, seeds=seeds).replace("seed = 11", f"seed = {11 + i}"),
                         f"scale-{i}.toml") for i in range(blocks)]  # fmt: skip
    # the kernels compiled and loaded here before anything is timed
    R.run_study(parse_study(SPEC.format(n=2, seeds=1).replace("seeds = 4", "seeds = 1"),
                            "warm.toml"), Path(tempfile.mkdtemp(prefix="cc-warm-")))  # fmt: skip
    local = R.LocalExecutor()
    t = time.perf_counter()
    cluster = R.DaskExecutor("local")
    first = parts[0].runs()[0]
    # each worker loads the kernels once, as it would for a long study
    cluster.client.run(R.run_chunk, parts[0],
                       R.Chunk(0, (first,), parts[0].rate_hz, 0.01, R.START))  # fmt: skip
    startup = time.perf_counter() - t
    walls: dict[str, list[float]] = {"local": [], "dask": []}
    same = True
    try:
        workers = len(cluster.client.scheduler_info()["workers"])
        for i, study in enumerate(parts):
            order = [("local", local), ("dask", cluster)]
            data = {}
            for name, ex in order if i % 2 == 0 else order[::-1]:
                wall, data[name] = _timed(study, ex)
                walls[name].append(wall)
            same = same and data["local"].equals(data["dask"])
    finally:
        cluster.close()
    runs = sum(p.n_runs for p in parts)
    wall_l, wall_d = sum(walls["local"]), sum(walls["dask"])
    client_s, result_bytes, chunk_rows = _client_cost(parts[0])
    steps = runs * round(parts[0].duration_s * parts[0].rate_hz)
    return {
        "runs": runs, "blocks": blocks, "chunks": sum(len(R.chunks_of(p)) for p in parts),
        "run_s": parts[0].duration_s, "rate_hz": parts[0].rate_hz, "cores": os.cpu_count(),
        "dask_workers": workers, "local_wall_s": walls["local"], "dask_wall_s": walls["dask"],
        "dask_startup_s": startup, "local_runs_per_s": runs / wall_l,
        "dask_runs_per_s": runs / wall_d, "local_steps_per_s": steps / wall_l,
        "overhead": wall_d / wall_l - 1.0, "datasets_equal": same,
        "client_s_per_chunk": client_s, "result_bytes_per_chunk": result_bytes,
        "runs_per_chunk": chunk_rows,
        "machine": platform.platform(), "load_avg": os.getloadavg(),
    }  # fmt: skip


def _client_cost(study: Any, repeats: int = 20) -> tuple[float, int, int]:
    """What the process that drives a study spends per chunk that arrives (unpickling its
    rows, writing its Parquet file atomically), the rows' pickled size and the chunk's
    runs: the bound on how many machines one client can keep up with."""
    import pickle

    from cybercarpet.studies import runner as R

    chunk = R.chunks_of(study)[0]
    blob = pickle.dumps(R.run_chunk(study, chunk))
    d = Path(tempfile.mkdtemp(prefix="cc-client-"))
    try:
        (d / R.RUNS_DIR).mkdir()
        t = time.perf_counter()
        for _ in range(repeats):
            R.write_chunk(d, chunk, pickle.loads(blob))
        return (time.perf_counter() - t) / repeats, len(blob), len(chunk.runs)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def report(r: dict[str, Any]) -> str:
    ok = "met" if r["overhead"] <= TARGET_OVERHEAD else "MISSED"
    per_machine = r["dask_runs_per_s"]
    ceiling = r["runs_per_chunk"] / r["client_s_per_chunk"]
    mb_s = r["result_bytes_per_chunk"] / r["runs_per_chunk"] / 1e6

    def at(n: int) -> str:
        rate = min(n * per_machine, ceiling)
        bound = "the client's bound" if n * per_machine > ceiling else "machines x rate"
        return f"~{rate:,.0f} runs/s ({bound}; {rate * mb_s:.0f} MB/s of results to the client)"

    lines = [
        f"study: {r['runs']:,} runs of {r['run_s']:g} s at {r['rate_hz']:g} Hz "
        f"({r['chunks']} chunks), {r['cores']} cores",
        f"  local executor    {r['local_runs_per_s']:7.0f} runs/s  (blocks "
        + ", ".join(f"{w:.1f}" for w in r["local_wall_s"])
        + f" s; {r['local_steps_per_s'] / 1e6:.2f} M steps/s)",
        f"  Dask LocalCluster {r['dask_runs_per_s']:7.0f} runs/s  (blocks "
        + ", ".join(f"{w:.1f}" for w in r["dask_wall_s"])
        + f" s; {r['dask_workers']} workers; start-up {r['dask_startup_s']:.1f} s apart)",
        f"  cluster overhead {100 * r['overhead']:+.1f} %  (target <= "
        f"{100 * TARGET_OVERHEAD:.0f} %: {ok}); datasets equal: {r['datasets_equal']}",
        f"  the client, per chunk of {r['runs_per_chunk']} runs that arrives: "
        f"{1e3 * r['client_s_per_chunk']:.1f} ms (unpickle + atomic Parquet write), "
        f"{r['result_bytes_per_chunk'] / 1e3:.0f} kB of results: at most ~{ceiling:,.0f} "
        "runs/s on one client core",
        "extrapolation (assumes: every machine like this one, each worker as fast as here, "
        "the scheduler's ~1 ms per task and the network never the bound, runs of 1 s; longer "
        "runs lift the client's bound in proportion):",
        f"  10 machines   {at(10)}",
        f"  100 machines  {at(100)}",
    ]
    return "\n".join(lines)


def docs_text(r: dict[str, Any]) -> str:
    """The measured section of docs/studies.md."""
    import datetime

    day = datetime.date.today().isoformat()
    load = ", ".join(f"{x:.1f}" for x in r["load_avg"])
    return (f"Measured on {day} ({r['cores']} cores, load average at the end {load}) by "
            f"`python -m benchmarks.study_scale --docs`, which rewrites this paragraph:\n\n"
            f"```\n{report(r)}\n```")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="11,200 runs: a smoke test")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    ap.add_argument("--docs", action="store_true",
                    help="rewrite the measured section of docs/studies.md (refused with --quick)")
    args = ap.parse_args(argv)
    if args.docs and args.quick:
        ap.error("--docs is refused with --quick: quick sizes are not the figures")
    r = measure(args.quick)
    print(report(r))
    if args.json:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    if not r["datasets_equal"]:
        return 2
    if args.docs:
        from cybercarpet._files import rewrite_marked

        rewrite_marked(DOCS, DOCS_BEGIN, DOCS_END, docs_text(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
