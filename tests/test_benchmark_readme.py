"""The README's speed table is made by ``python -m benchmarks.run --readme`` from the
benchmark's :class:`~benchmarks.run.Report`, not typed (project rule: tables and figures in
the README come from the code).

No benchmark is run here: the renderer is fed a Report built by hand from the figures of
the run of 2026-12-14 that the README's table was once typed from, so the rows it makes
must be that typed table's rows; the rewrite must touch only the marked region, and every
refusal (``--quick``, a missing marker) must come before anything is measured and leave the
file as it was.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from benchmarks import run as B
from cybercarpet._files import MissingMarker, rewrite_marked

ROOT = Path(__file__).resolve().parents[1]


def _baseline(time_s: float, ratio: float, scaled: bool = False) -> dict:
    return {
        "time_s": time_s,
        "ratio": ratio,
        "scaled": scaled,
        "horizon_s": 2.0 if scaled else 16.0,
    }


def _report(scaled: bool = False) -> B.Report:
    """The figures of the full run of 2026-12-14 (benchmarks/README.md), as its Report."""
    rep = B.Report()
    rep.meta = {
        "date": "2026-12-14T10:00:00+00:00",
        "platform": "Linux-6.1-x86_64-with-glibc2.36",
        "processor": "x86_64",
        "cpu_count": 2,
        "usable_cores": 2,
        "numba_threads": 2,
        "load_average_start": [0.8, 1.0, 1.1],
        "load_average_end": [1.5, 1.2, 1.1],
        "command": "python -m benchmarks.run --readme",
        "quick": False,
    }
    rep.single_run = {
        "scenario": "square",
        "duration_s": 16.0,
        "n_steps": 16000,
        "per_call_s": {"median": 8.2e-3, "min": 6.7e-3, "n": 30},
        "baselines": {
            "pure_python_rk4": _baseline(0.29, 36.0),
            "scipy_solve_ivp": _baseline(3.70, 453.0),
            "python_control_per_sample": _baseline(11.1, 1458.0, scaled),
            "python_control_discrete": _baseline(3.79, 480.0),
        },
    }
    rep.live_step = {
        "step": {"median": 3.5e-6, "min": 2.7e-6, "n": 200},
        "step_into": {"median": 1.1e-6, "min": 0.8e-6, "n": 200},
        "plain_python": {"median": 2.1e-6, "min": 1.9e-6, "n": 200},
    }
    rep.batch = {
        "velocity": {"loops": 10_000, "steps_per_s": 3.96e6, "pure_python_steps_per_s": 51e3,
                     "ratio_over_pure_python": 78.0},
        "acceleration": {"loops": 10_000, "steps_per_s": 3.40e6,
                         "pure_python_steps_per_s": 46e3, "ratio_over_pure_python": 73.0},
    }  # fmt: skip
    return rep


def test_rows_are_the_figures_of_the_report():
    rows = B.readme_rows(_report())
    assert rows == [
        ("16 s square at 1 kHz, one run", "<= 20 ms", "8.2 ms",
         "solve_ivp 3.7 s (453×), python-control 3.8-11 s (480-1458×), "
         "pure Python 0.29 s (36×)"),
        ("one controller step as the live loop calls it", "<= 5 us", "3.5 us",
         "the same step in plain Python 2.1 us"),
        ("10,000 independent loops in one call", ">= 3 M steps/s",
         "4.0 M/s (velocity), 3.4 M/s (acceleration)",
         "pure Python 51 k/s (78×, velocity), 46 k/s (73×, acceleration)"),
    ]  # fmt: skip


def test_table_is_markdown_with_the_run_named_under_it():
    text = B.readme_table(_report())
    lines = text.split("\n")
    assert lines[0] == "| figure | target | measured | baselines in the same run |"
    assert lines[1] == "|---|---|---|---|"
    for line, row in zip(lines[2:5], B.readme_rows(_report()), strict=True):
        assert line == "| " + " | ".join(row) + " |"
    assert lines[5] == ""
    under = " ".join(lines[6:])
    assert under.startswith("Measured on 2026-12-14, Linux x86_64, 2 usable cores of 2")
    assert "0.80 1.00 1.10 at the start, 1.50 1.20 1.10 at the end" in under
    assert "by `python -m benchmarks.run --readme`." in under
    # the command is never broken across lines (it is copied from there)
    assert any("`python -m benchmarks.run --readme`" in line for line in lines[6:])
    assert "~" not in text  # nothing estimated in this run


def test_a_baseline_estimated_from_a_prefix_is_marked():
    rep = _report(scaled=True)
    assert "python-control ~3.8-11 s (480-1458×)" in B.readme_rows(rep)[0][3]
    assert B.readme_table(rep).endswith("~: estimated from the first 2 s.")


@pytest.mark.parametrize(
    ("value", "shown"),
    [(8.2, "8.2"), (0.29, "0.29"), (4.0, "4.0"), (3.96, "4.0"), (9.96, "10"), (453.4, "453"),
     (1458.0, "1458")],
)  # fmt: skip
def test_two_significant_figures(value, shown):
    assert B.two_figures(value) == shown


def test_rewrite_replaces_only_the_marked_region(tmp_path):
    head = "# Title\n\nprose 8.2 ms typed\n\n"
    tail = "\n\nNumbers vary with the load.\n<!-- end of readme_findings -->\n"
    readme = tmp_path / "README.md"
    readme.write_text(f"{head}{B.README_BEGIN}\nold | table\n{B.README_END}{tail}", "utf-8")
    table = B.readme_table(_report())
    assert rewrite_marked(readme, B.README_BEGIN, B.README_END, table)
    assert readme.read_text("utf-8") == f"{head}{B.README_BEGIN}\n{table}\n{B.README_END}{tail}"
    # the same table again: nothing to write
    assert not rewrite_marked(readme, B.README_BEGIN, B.README_END, table)
    assert os.listdir(tmp_path) == ["README.md"]  # no temporary file left beside it


@pytest.mark.parametrize("drop", ["begin", "end"])
def test_a_missing_marker_is_refused_before_any_run(tmp_path, capsys, drop):
    readme = tmp_path / "README.md"
    markers = {"begin": B.README_BEGIN, "end": B.README_END}
    text = "x\n" + "\n".join(v for k, v in markers.items() if k != drop) + "\ny\n"
    readme.write_text(text, "utf-8")
    with pytest.raises(MissingMarker, match=re.escape(markers[drop])):
        rewrite_marked(readme, B.README_BEGIN, B.README_END, "new")
    # main stops before measuring (machine_info would fill meta and take the baselines'
    # import time; the check is the first thing after the arguments)
    assert B.main(["--readme", str(readme)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1
    assert str(readme) in err and markers[drop] in err
    assert readme.read_text("utf-8") == text and os.listdir(tmp_path) == ["README.md"]


def test_readme_with_quick_is_refused_in_one_line(capsys):
    before = (ROOT / "README.md").read_bytes()
    assert B.main(["--quick", "--readme"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "--quick" in err
    assert (ROOT / "README.md").read_bytes() == before


def test_the_command_shown_names_no_path_of_this_machine():
    inside = str(ROOT / "README.md")
    assert B.shown_command(["--readme", inside], ROOT / "README.md") == (
        "python -m benchmarks.run --readme README.md"
    )
    assert B.shown_command([f"--readme={inside}"], ROOT / "README.md") == (
        "python -m benchmarks.run --readme=README.md"
    )
    assert B.shown_command(["--readme"], B.README) == "python -m benchmarks.run --readme"


def test_the_readme_has_the_markers_around_a_table_of_these_rows():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert text.count(B.README_BEGIN) == 1 and text.count(B.README_END) == 1
    block = text.split(B.README_BEGIN, 1)[1].split(B.README_END, 1)[0].strip("\n")
    lines = block.split("\n")
    assert lines[:2] == ["| " + " | ".join(B.README_HEADER) + " |", "|---|---|---|---|"]
    # the full run's rows in their order, each with the four cells of the header
    labels = [row[0] for row in B.readme_rows(_report())]
    cells = [line.strip("|").split(" | ") for line in lines[2:5]]
    assert [c[0].strip() for c in cells] == labels and all(len(c) == 4 for c in cells)
    assert lines[5] == "" and lines[6].startswith("Measured on "), (
        "README.md's speed table is not the one made by the benchmark: "
        "run python -m benchmarks.run --readme"
    )
    assert "`python -m benchmarks.run" in block and "--quick" not in block


def test_the_batch_row_names_the_plain_c_baseline_when_it_ran():
    rep = _report()
    rep.batch["velocity"]["c_baseline"] = {"build": "gcc -O2 -fopenmp", "steps_per_s": 5.18e6,
                                           "ratio_batch_over_c": 1.07}  # fmt: skip
    assert B.readme_rows(rep)[2][3] == (
        "pure Python 51 k/s (78×, velocity), 46 k/s (73×, acceleration); plain C "
        "(gcc -O2 -fopenmp) 5.2 M/s (batch / C 1.07, velocity)"
    )
    rep.batch["velocity"]["c_baseline"] = {"missing": "gcc not found"}
    assert B.readme_rows(rep)[2][3].endswith("; plain C not run (gcc not found)")
