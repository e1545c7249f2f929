"""Time the benchmark of every controller and write the README's leaderboard.

Usage (from the repository root)::

    python -m benchmarks.leaderboard             # realistic suite, prototype platform: time it
    python -m benchmarks.leaderboard --readme    # ... and rewrite the README's leaderboard
    python -m benchmarks.leaderboard --json out.json

What it measures, in one process run:

1. **the bench** -- :func:`cybercarpet.analysis.bench.run_bench` of the ``realistic`` suite
   (35 walks of 60-90 s) for every registered law (the papers' at both levels, ``perceptual``
   and ``mpc``), at its defaults and tuned, with the offline optimum of every walk (the
   ``optimum`` row and the "cost / optimum" column; ``--no-optimum`` leaves it out), on the
   ``prototype`` platform at the bench's default rate, after one warm-up call that loads the
   compiled kernels: its wall time and the samples simulated per second (tuning included).
   The target, under a minute on a 2-core machine, is that of the papers' laws alone
   (``--laws papers``: the compiled laws, in the batch simulator);
2. **the baseline** -- the same suite for one entry (the smooth law at its defaults) run one
   walk at a time through the single-run :func:`cybercarpet.simulation.simulate` (recorded,
   one core), against the same entry in the bench's batch: the ratio of the two rates says
   what the batch on all cores buys; both timed next to each other in this run, so that the
   machine's load affects both alike.

``--readme [FILE]`` (default: the repository's ``README.md``) then replaces what lies between
:data:`README_BEGIN` and :data:`README_END` with the leaderboard and a line saying how it was
made; the rest of FILE is kept byte for byte (:func:`cybercarpet._files.rewrite_marked`).  A
FILE without both markers is an error (exit 2) found before anything is run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

from cybercarpet._files import MissingMarker, marked_region, rewrite_marked

#: The repository's README, the default FILE of ``--readme``.
README = Path(__file__).resolve().parents[1] / "README.md"
#: The markers around the README's leaderboard.
README_BEGIN = "<!-- made by benchmarks.leaderboard --readme: do not edit -->"
README_END = "<!-- end of benchmarks.leaderboard --readme -->"
#: Target wall time of the realistic suite for the paper laws [s].
TARGET_S = 60.0
SUITE, PLATFORM = "realistic", "prototype"


def load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def measure(suite_name: str = SUITE, platform: str = PLATFORM, laws: list[str] | None = None,
            optimum: bool = True) -> tuple[Any, dict[str, Any]]:
    """Run the bench (figure 1) and the baseline (figure 2); the bench's result and the
    figures.  ``laws``: None for every registered law."""
    import numba

    from cybercarpet.analysis import bench as B
    from cybercarpet.plant.profiles import load_platform
    from cybercarpet.simulation import simulate

    profile = load_platform(platform)
    suite = B.build_suite(suite_name)
    rate = B.DEFAULT_RATE_HZ
    load0 = load_average()
    # warm-up: the kernels load from numba's cache (or compile) outside the timing
    warm = B.build_suite("still", duration_s=0.1)
    B.run_entries(B.default_entries(["smooth", "cascaded"]), warm, profile, rate)
    t0 = time.perf_counter()
    result = B.run_bench(suite, laws, profile, rate, optimum=optimum,
                         progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    bench_s = time.perf_counter() - t0

    entry = B.default_entries(["smooth"])[0]
    ctl = entry.controller(rate)
    samples = sum(round(w.walker.duration_s * rate) + 1 for w in suite.walks)
    t0 = time.perf_counter()
    B.run_entries([entry], suite, profile, rate)
    batch_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for w in suite.walks:
        kw = {"platform": profile, "seed": w.sensing_seed} if not profile.ideal else {}
        simulate(w.walker, ctl, start=B.START, **kw)
    single_s = time.perf_counter() - t0
    tuned_points = sum(len(t.tried) for t in result.tuning)
    tuning_samples = tuned_points * sum(round(w.walker.duration_s * rate) + 1
                                        for w in B.tuning_suite().walks)  # fmt: skip
    total_samples = samples * len(result.entries) + tuning_samples
    figures = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "load_average_start": load0,
        "load_average_end": load_average(),
        "suite": suite_name,
        "walks": len(suite.walks),
        "walk_s": suite.duration_s,
        "platform": profile.name,
        "rate_hz": rate,
        "entries": len(result.entries),
        "tuning_points": tuned_points,
        "optimum": optimum,
        "laws": "all" if laws is None else ",".join(laws),
        "bench_wall_s": bench_s,
        "target_s": TARGET_S if laws is not None and set(laws) <= set(paper_laws()) else None,
        "samples": total_samples,
        "samples_per_s": total_samples / bench_s,
        "one_entry_batch_s": batch_s,
        "one_entry_single_runs_s": single_s,
        "ratio_single_over_batch": single_s / batch_s,
    }
    return result, figures


def paper_laws() -> list[str]:
    """The papers' laws: the compiled ones of the registry (not the standalone ones)."""
    from cybercarpet.control import registry as R

    return [n for n, spec in R.FEEDBACK_LAWS.items() if not spec.standalone()] + list(
        R.ACCELERATION_LAWS)


def readme_text(result: Any, fig: dict[str, Any]) -> str:
    """The README's leaderboard: the table and how it was made (no number typed)."""
    from cybercarpet.analysis import bench as B

    held = result.bounds_held()
    bad = [e for e, ok in held.items() if not ok]
    bounds = ("every delivered |v|, |ω|, |a|, |η| of every run within the profile's bounds"
              if not bad else f"bounds EXCEEDED by {', '.join(bad)}")  # fmt: skip
    tuned = "; ".join(f"{t.entry.law} {t.entry.gains_text}" for t in result.tuning)
    note = (
        f"{fig['walks']} walks of the `{fig['suite']}` suite ({fig['walk_s']:.0f} s of walking "
        f"per controller) on the `{fig['platform']}` platform at {fig['rate_hz']:g} Hz, "
        f"start (x, y) = ({B.START.x_m:g}, {B.START.y_m:g}) m; {bounds}. Tuned gains: {tuned}. "
        f"Made on {fig['date'][:10]} in {fig['bench_wall_s']:.0f} s ({fig['cpu_count']} cores, "
        "tuning included) by `python -m benchmarks.leaderboard --readme`, which regenerates it."
    )
    wrapped = textwrap.fill(note, width=92, break_on_hyphens=False, break_long_words=False)
    return B.leaderboard_markdown(result.rows) + "\n\n" + wrapped


def print_figures(fig: dict[str, Any]) -> None:
    target = fig["target_s"]
    ok = ("no target: not the papers' laws alone" if target is None else
          f"target <= {target:g} s: {'PASS' if fig['bench_wall_s'] <= target else 'MISS'}")
    print(
        f"cybercarpet bench timing  {fig['date']}\n"
        f"  cores {fig['cpu_count']}, numba threads {fig['numba_threads']}; load average "
        f"{fig['load_average_start']} at start, {fig['load_average_end']} at end\n"
        f"1. bench: {fig['suite']} suite ({fig['walks']} walks, {fig['walk_s']:.0f} s each "
        f"controller), {fig['entries']} entries + {fig['tuning_points']} tuning points, "
        f"{fig['platform']} platform, {fig['rate_hz']:g} Hz\n"
        f"   laws {fig['laws']}{', with the optimum' if fig['optimum'] else ''}: wall "
        f"{fig['bench_wall_s']:.1f} s ({ok}), "
        f"{fig['samples_per_s'] / 1e6:.2f} M samples/s\n"
        f"2. one entry (smooth, defaults) on the suite: batch {fig['one_entry_batch_s']:.2f} s, "
        f"single runs one by one {fig['one_entry_single_runs_s']:.2f} s: ratio "
        f"{fig['ratio_single_over_batch']:.1f}x"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.leaderboard",
                                 description=__doc__.split("\n")[0])  # fmt: skip
    ap.add_argument("--readme", nargs="?", const="", metavar="FILE",
                    help="rewrite the leaderboard between the markers of FILE (default: the "
                         "repository's README.md)")  # fmt: skip
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    ap.add_argument("--laws", default=None, metavar="LIST",
                    help="comma-separated laws, or 'papers' for the papers' laws only (default: "
                         "every registered law)")  # fmt: skip
    ap.add_argument("--out", metavar="DIR", default=None,
                    help="also write the bench's outputs (leaderboard, runs.csv for "
                         "benchmarks.targets, pareto.png) into DIR")  # fmt: skip
    ap.add_argument("--no-optimum", action="store_true",
                    help="leave out the offline optimum (its row and the cost / optimum column)")
    args = ap.parse_args(argv)
    laws = None if args.laws is None else (
        paper_laws() if args.laws == "papers" else [n for n in args.laws.split(",") if n])
    readme = None if args.readme is None else (README if args.readme == "" else Path(args.readme))
    if readme is not None:
        try:  # before a minute of measuring, not after
            marked_region(readme.read_text(encoding="utf-8"), README_BEGIN, README_END,
                          str(readme))  # fmt: skip
        except (OSError, UnicodeDecodeError, MissingMarker) as e:
            print(f"{ap.prog}: error: --readme: {e}", file=sys.stderr)
            return 2
    result, fig = measure(laws=laws, optimum=not args.no_optimum)
    print_figures(fig)
    if args.out:
        from cybercarpet.analysis.bench import write_outputs

        write_outputs(result, Path(args.out))
    if args.json:
        from cybercarpet._files import atomic_open

        with atomic_open(Path(args.json)) as fh:
            json.dump({"figures": fig, "bench": result.as_json()}, fh, indent=2)
    if readme is not None:
        try:
            changed = rewrite_marked(readme, README_BEGIN, README_END, readme_text(result, fig))
        except (OSError, MissingMarker) as e:
            print(f"{ap.prog}: error: --readme: {e}", file=sys.stderr)
            return 2
        print(f"{'rewrote' if changed else 'unchanged:'} the leaderboard of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
