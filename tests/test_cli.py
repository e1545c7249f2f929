"""The ``cybercarpet`` command line: behaviour against the papers, outputs, bad input,
progress reporting.

Most tests run the CLI in-process through ``main(argv)``; two run it as a real subprocess
(``python -m cybercarpet``).  Expected values come from the papers, not from the code:
paper 1, Fig. 3 (straight line, sgn law with dead zone: theta = theta_w = pi/4 at the end,
v_f -> 1 m/s, omega_f -> 0) and Sect. 4 / paper 2, Sect. VI (the 3 m square: without
control the walker leaves the 2.5 m platform; with control it stays on).
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from cybercarpet.interfaces import cli
from cybercarpet.interfaces.cli import main
from cybercarpet.interfaces.progress import Status, StepProgress

PAPER_REQUIRED_KEYS = {
    "max_radius", "final_radius", "final_theta", "final_theta_w", "final_v_ff",
    "final_omega_ff", "peak_v", "peak_omega", "peak_a", "peak_eta", "peak_apparent_accel",
    "left_platform", "scenario", "controller", "level", "rate_hz", "duration_s",
}  # fmt: skip
CSV_REQUIRED_COLUMNS = [
    "t", "x", "y", "theta", "theta_w", "v", "omega", "v_ff", "omega_ff",
    "virtual_x", "virtual_y", "virtual_heading",
]  # fmt: skip


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """``main(argv)`` in-process: (exit status, stdout, stderr)."""
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    rc, out, err = run(capsys, "simulate", *argv, "--json", "--quiet")
    assert rc == 0, err
    assert err == ""  # --quiet: nothing on stderr
    return json.loads(out)


# --- behaviour against the papers -------------------------------------------------------------


def test_straight_sgn_law_matches_paper1_fig3(capsys):
    m = run_json(capsys, "straight", "--law", "sgn")
    assert PAPER_REQUIRED_KEYS <= m.keys()
    # "At the end, the platform is oriented in the same direction of the walker's motion,
    # at an angle theta = theta_w = pi/4"; "v_f = 1 m/s and omega_f = 0"
    assert m["final_theta"] == pytest.approx(math.pi / 4, abs=0.02)
    assert m["final_theta_w"] == pytest.approx(math.pi / 4, abs=0.02)
    assert m["final_v_ff"] == pytest.approx(1.0, abs=0.01)
    assert m["final_omega_ff"] == pytest.approx(0.0, abs=0.01)
    # small steady-state error of the order of the dead zone (R_off = 0.05, R_on = 0.1 m)
    assert m["final_radius"] < 0.1
    assert "dead zone 0.05/0.1" in m["controller"]  # on by default for the sgn law
    assert m["scenario"] == "straight" and m["level"] == "velocity"
    assert m["rate_hz"] == 1000.0 and m["duration_s"] == pytest.approx(10.0)
    assert m["left_platform"] is False


def test_square_without_control_leaves_platform(capsys):
    m = run_json(capsys, "square", "--law", "none")
    assert m["left_platform"] is True
    assert m["max_radius"] > 2.5
    assert m["peak_v"] == 0.0 and m["peak_omega"] == 0.0


def test_square_with_smooth_feedforward_stays_on_platform(capsys):
    m = run_json(capsys, "square")  # defaults: smooth law (10)-(11) + feedforward (13)
    assert m["left_platform"] is False
    assert m["max_radius"] < 2.5
    assert "smooth" in m["controller"] and "feedforward" in m["controller"]
    assert m["duration_s"] == pytest.approx(16.0)


@pytest.mark.parametrize("accel_law", ["cascaded", "backstepping"])
def test_acceleration_level_reports_accelerations(capsys, accel_law):
    m = run_json(
        capsys, "square", "--level", "acceleration", "--accel-law", accel_law, "--duration", "3"
    )
    assert m["level"] == "acceleration"
    assert accel_law in m["controller"]
    assert m["peak_a"] is not None and m["peak_a"] > 0
    assert m["peak_eta"] is not None and m["peak_eta"] > 0
    assert m["duration_s"] == pytest.approx(3.0)


def test_velocity_level_has_null_accelerations(capsys):
    m = run_json(capsys, "square", "--duration", "3")
    assert m["level"] == "velocity"
    assert m["peak_a"] is None and m["peak_eta"] is None


def test_decoupling_law_singular_at_default_start(capsys):
    # paper 1: (4)-(5) is singular where x cos(theta) + y sin(theta) = 0; the papers' start
    # (0, 1) with theta = 0 is on that set
    for law in ("iol", "iol-integral"):
        rc, out, err = run(capsys, "simulate", "straight", "--law", law, "--quiet")
        assert rc == 1
        assert "singular" in err and "(4)-(5)" in err
        assert err.startswith("cybercarpet simulate: error: ")
        assert len(err.strip().splitlines()) == 1
        assert "Traceback" not in err and out == ""


def test_decoupling_law_runs_off_its_singular_set(capsys):
    m = run_json(
        capsys, "still", "--law", "iol", "--start", "1", "0", "0", "1.5708", "--duration", "3"
    )
    assert m["final_radius"] < 0.1  # exponential convergence at rate k = 1


def test_deadzone_and_feedforward_options(capsys):
    def ctl(*argv: str) -> str:
        return run_json(capsys, "still", "--duration", "0.1", *argv)["controller"]

    assert "dead zone" not in ctl("--law", "smooth")
    assert "dead zone" not in ctl("--law", "sgn", "--no-deadzone")
    assert "dead zone 0.02/0.2" in ctl("--law", "smooth", "--deadzone", "0.02", "0.2")
    assert "feedforward" not in ctl("--no-feedforward")
    assert "k_w=5" in ctl("--kw", "5")
    # none: the platform stays still, dead-zone and feedforward options ignored
    c = ctl("--law", "none", "--deadzone", "0.05", "0.1", "--feedforward")
    assert c.startswith("none") and "feedforward" not in c and "dead zone" not in c


def test_no_feedforward_has_zero_feedforward_terms(capsys):
    m = run_json(capsys, "straight", "--law", "sgn", "--no-feedforward", "--duration", "2")
    assert m["final_v_ff"] == 0.0 and m["final_omega_ff"] == 0.0


def test_human_summary(capsys):
    rc, out, err = run(capsys, "simulate", "square", "--law", "none", "--quiet")
    assert rc == 0 and err == ""
    assert "LEFT the platform" in out and "square" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


# --- path files ------------------------------------------------------------------------------


def test_path_csv_replays_like_the_scripted_scenario(capsys, tmp_path):
    # the straight line of paper 1 as a recorded path: 1 m/s along x, heading 0; the path is
    # turned to start with the walker's heading theta_w = pi/2 of --start
    path = tmp_path / "walk.csv"
    rows = "\n".join(f"{t},{t:.1f},0,0" for t in range(0, 11))
    path.write_text("# straight line\nt,x,y,heading\n" + rows + "\n")
    recorded = run_json(capsys, str(path), "--law", "sgn", "--duration", "6")
    scripted = run_json(capsys, "straight", "--law", "sgn", "--duration", "6")
    assert recorded["scenario"] == "path:walk.csv"
    for key in ("max_radius", "final_theta", "final_theta_w", "final_v_ff"):
        assert recorded[key] == pytest.approx(scripted[key], abs=1e-3), key


@pytest.mark.parametrize(
    "content",
    [
        "time,x,y\n0,0,0\n1,1,0\n",  # header lacks heading
        "t,x,y,heading\n0,0,0,0\n1,abc,0,0\n",  # not a number
        "t,x,y,heading\n0,0,0,0\n1,1,0,0\n1,2,0,0\n",  # time does not increase
        "t,x,y,heading\n0,0,0,0\n",  # a single sample
        "",  # empty
    ],
    ids=["header", "number", "time", "one-sample", "empty"],
)
def test_malformed_path_file_exits_2_naming_the_file(capsys, tmp_path, content):
    path = tmp_path / "bad_path.csv"
    path.write_text(content)
    rc, out, err = run(capsys, "simulate", str(path), "--quiet")
    assert rc == 2
    assert "bad_path.csv" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


# --- bad input -----------------------------------------------------------------------------------

BAD_INPUTS = [
    (["square", "--k", "-1"], "--k must be > 0, got -1"),
    (["square", "--k", "0"], "--k"),
    (["square", "--k", "abc"], "--k"),
    (["square", "--k", "nan"], "--k"),
    (["square", "--law", "iol-integral", "--ki", "-1"], "--ki"),
    (["square", "--kw", "0"], "--kw"),
    (["square", "--wf-max", "-2"], "--wf-max"),
    (["square", "--level", "acceleration", "--K", "20", "-1"], "--K"),
    (["square", "--deadzone", "0.2", "0.1"], "--deadzone"),
    (["square", "--deadzone", "-0.1", "0.1"], "--deadzone"),
    (["square", "--rate", "0"], "--rate"),
    (["square", "--rate", "-100"], "--rate"),
    (["square", "--duration", "0"], "--duration"),
    (["square", "--duration", "-3"], "--duration"),
    (["square", "--duration", "0.0001"], "--duration"),  # shorter than one sample
    (["square", "--substeps", "0"], "--substeps"),
    (["square", "--boundary", "0"], "--boundary"),
    (["square", "--start", "0", "inf", "0", "0"], "--start"),
    (["square", "--law", "bogus"], "--law"),
    (["square", "--accel-law", "bogus"], "--accel-law"),
    (["square", "--level", "acceleration", "--law", "sgn"], "--level acceleration"),
    (["no-such-scenario"], "no-such-scenario"),
    (["missing_file.csv"], "missing_file.csv"),
    (["square", "--unknown-option"], "--unknown-option"),
]


@pytest.mark.parametrize(("argv", "named"), BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_exits_2_with_one_line(capsys, argv, named):
    rc, out, err = run(capsys, "simulate", *argv, "--quiet")
    assert rc == 2
    assert out == ""
    assert err.startswith("cybercarpet simulate: error: ")
    assert named in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_unwritable_out_exits_2(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    rc, out, err = run(capsys, "simulate", "square", "--out", str(blocker / "sub"), "--quiet")
    assert rc == 2
    assert "--out" in err and "a_file" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_unknown_command_exits_2(capsys):
    # (no command at all prints the usage: tests/test_files_and_figures.py)
    rc, _, err = run(capsys, "bogus")
    assert rc == 2 and err.startswith("cybercarpet: error:")
    assert len(err.strip().splitlines()) == 1


# --- outputs ----------------------------------------------------------------------------------


def test_out_writes_csv_metrics_and_plots(capsys, tmp_path):
    out_dir = tmp_path / "run"
    m = run_json(
        capsys, "square", "--level", "acceleration", "--duration", "2", "--out", str(out_dir)
    )
    header = (out_dir / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in CSV_REQUIRED_COLUMNS:
        assert col in header, col
    n_rows = len((out_dir / "timeseries.csv").read_text().splitlines()) - 1
    assert n_rows == 2001  # samples t_0 .. t_N at 1 kHz over 2 s
    assert json.loads((out_dir / "metrics.json").read_text()) == m
    pngs = sorted(out_dir.glob("*.png"))
    assert pngs, "plot_run wrote no PNG"
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- list, help, version -------------------------------------------------------------------


def test_list_shows_every_scenario_and_law(capsys):
    from cybercarpet.control import ACCELERATION_LAWS, FEEDBACK_LAWS
    from cybercarpet.scenarios import SCENARIOS, get_scenario

    rc, out, _ = run(capsys, "list")
    assert rc == 0
    lines = out.splitlines()
    for name in SCENARIOS:
        assert any(
            ln.split()[:1] == [name] and get_scenario(name).description in ln for ln in lines
        ), name
    refs = {
        "none": "",
        "iol": "(4)-(5)",
        "sgn": "(6)-(7)",
        "smooth": "(10)-(11)",
        "deadzone": "3.2.1",
        "feedforward": "(13)",
        "cascaded": "(20)",
        "backstepping": "(16)",
        "iol-integral": "",
        "perceptual": "docs/perceptual.md",
    }
    for name in [*FEEDBACK_LAWS, *ACCELERATION_LAWS, "deadzone", "feedforward"]:
        assert any(ln.split()[:1] == [name] and refs[name] in ln for ln in lines), name


def test_cli_choices_match_the_core():
    from cybercarpet.control import ACCELERATION_LAWS, FEEDBACK_LAWS

    assert set(cli.LAW_CHOICES) == set(FEEDBACK_LAWS)
    assert set(cli.ACCEL_LAW_CHOICES) == set(ACCELERATION_LAWS)


def test_help_documents_options_and_json_keys(capsys):
    rc, out, _ = run(capsys, "simulate", "--help")
    assert rc == 0
    for key in PAPER_REQUIRED_KEYS:
        assert key in out, key
    for opt in (
        "--law",
        "--ki",
        "--deadzone",
        "--no-deadzone",
        "--feedforward",
        "--level",
        "--accel-law",
        "--k ",
        "--kw",
        "--wf-max",
        "--K",
        "--rate",
        "--duration",
        "--substeps",
        "--start",
        "--boundary",
        "--out",
        "--json",
        "--quiet",
    ):
        assert opt in out, opt
    rc, out, _ = run(capsys, "--version")
    assert rc == 0 and "cybercarpet" in out


# --- reproduce -----------------------------------------------------------------------------------


def test_reproduce_reports_where_the_outputs_are(capsys, tmp_path, monkeypatch):
    # the CLI's plumbing, with a stand-in for the (slow) full reproduction
    calls: list[str] = []

    def fake_reproduce(out_dir: Path, progress=None, fmt="png") -> Path:
        for i in (3, 4):
            progress(f"paper 1, Fig. {i}")
            calls.append(str(i))
            (out_dir / f"p1_fig{i}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
        report = out_dir / "report.md"
        report.write_text("# report\n")
        return report

    fake = types.ModuleType("cybercarpet.analysis.reproduce")
    fake.reproduce = fake_reproduce  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cybercarpet.analysis.reproduce", fake)
    rc, out, err = run(capsys, "reproduce", "--out", str(tmp_path / "repro"))
    assert rc == 0 and calls == ["3", "4"]
    assert str(tmp_path / "repro" / "report.md") in out
    assert "p1_fig3.png" in out and "p1_fig4.png" in out
    assert "[1] paper 1, Fig. 3" in err and "[2] paper 1, Fig. 4" in err  # not a TTY
    # with the module's figure list the steps are counted: one per figure, then the claims
    fake.FIGURES = [("p1_fig3.png",), ("p1_fig4.png",)]  # type: ignore[attr-defined]
    rc, out, err = run(capsys, "reproduce", "--out", str(tmp_path / "repro"))
    assert rc == 0 and "[1/3] paper 1, Fig. 3" in err and "[2/3] paper 1, Fig. 4" in err
    rc, out, err = run(capsys, "reproduce", "--out", str(tmp_path / "r2"), "--quiet")
    assert rc == 0 and err == ""


@pytest.mark.slow
def test_reproduce_end_to_end(capsys, tmp_path):
    # the real reproduction: every figure of both papers and the report
    rc, out, err = run(capsys, "reproduce", "--out", str(tmp_path / "paper"))
    assert rc == 0, err
    report = tmp_path / "paper" / "report.md"
    assert f"report:  {report}" in out and report.is_file()
    from cybercarpet.analysis.reproduce import FIGURES

    pngs = {p.name for p in (tmp_path / "paper").glob("*.png")}
    assert len(FIGURES) >= 12  # paper 1, Figs. 3-9; paper 2, Figs. 4-8
    for stem, *_ in FIGURES:
        assert f"{stem}.png" in pngs and f"{stem}.png" in out
    assert "Traceback" not in err


def test_reproduce_needs_a_writable_out(capsys, tmp_path):
    blocker = tmp_path / "f"
    blocker.write_text("")
    rc, _, err = run(capsys, "reproduce", "--out", str(blocker / "x"))
    assert rc == 2 and "--out" in err and "Traceback" not in err
    rc, _, err = run(capsys, "reproduce")
    assert rc == 2 and "--out" in err


# --- progress ------------------------------------------------------------------------------------


class _TTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_status_is_silent_for_quick_calls():
    buf = io.StringIO()
    with Status("quick", stream=buf, delay_s=0.5):
        pass
    assert buf.getvalue() == ""


def test_status_log_mode_prints_one_line_at_start_and_end():
    buf = io.StringIO()
    with Status(
        "compiling numerical kernels (first run only)", stream=buf, delay_s=0.05, interval_s=0.01
    ):
        time.sleep(0.3)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("compiling numerical kernels (first run only)")
    assert "done in" in lines[1]
    assert "\r" not in buf.getvalue()


def test_status_tty_mode_animates_elapsed_time():
    buf = _TTY()
    with Status("working", stream=buf, delay_s=0.05, interval_s=0.01):
        time.sleep(0.3)
    text = buf.getvalue()
    assert text.count("\r") > 3 and "working" in text and " s" in text
    last = text.rsplit("\r", 1)[-1]  # the final line replaces the animation
    assert "working: done in" in last and last.endswith("\n")


def test_status_disabled_and_failure():
    buf = io.StringIO()
    with Status("quiet", stream=buf, enabled=False, delay_s=0.0):
        time.sleep(0.05)
    assert buf.getvalue() == ""
    buf = io.StringIO()
    with pytest.raises(RuntimeError), Status("failing", stream=buf, delay_s=0.01):
        time.sleep(0.1)
        raise RuntimeError
    assert "stopped after" in buf.getvalue()


def test_step_progress_plain_and_tqdm():
    buf = io.StringIO()
    with StepProgress("steps", total=2, stream=buf) as p:
        p("first")
        p("second\nstep")
    assert buf.getvalue().splitlines() == ["[1/2] first", "[2/2] second step"]
    tty = _TTY()
    with StepProgress("steps", total=2, stream=tty) as p:
        p("first")
        p("second")
    assert "2/2" in tty.getvalue() and "second" in tty.getvalue()


def test_progress_never_pollutes_json_stdout(capsys):
    rc, out, err = run(capsys, "simulate", "still", "--duration", "0.5", "--json")
    assert rc == 0
    json.loads(out)  # progress never pollutes stdout
    assert "Traceback" not in err


# --- as a real program ---------------------------------------------------------------------------


def test_subprocess_python_m_cybercarpet():
    proc = subprocess.run(
        [sys.executable, "-m", "cybercarpet", "simulate", "straight", "--law", "sgn",
         "--json", "--quiet"],
        capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    m = json.loads(proc.stdout)
    assert m["final_theta"] == pytest.approx(math.pi / 4, abs=0.02)
    assert proc.stderr == ""


def test_subprocess_bad_input_has_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "cybercarpet", "simulate", "square", "--k", "-1"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr == "cybercarpet simulate: error: --k must be > 0, got -1\n"
