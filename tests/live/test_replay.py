"""Replay of live-loop logs, and the ``run`` / ``replay`` command lines."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from cybercarpet.interfaces.cli import JSON_KEYS, main
from cybercarpet.live.config import load_config
from cybercarpet.live.log import LogWriter
from cybercarpet.live.loop import LiveLoop, build_controller, log_metadata
from cybercarpet.live.replay import ReplayError, replay_log
from cybercarpet.live.safety import SafetySupervisor
from cybercarpet.live.sim import (
    DEFAULT_SIM_START,
    SimulatedPlatform,
    SimulatedTracker,
    SimWorld,
)
from cybercarpet.scenarios import get_scenario

from .test_loop import FakeClock


def live_run(path: Path, seconds: float = 6.0, law: str | None = None, level: str = "velocity",
             platform=None, log_platform: bool = True):
    """A fake-clock run of the default configuration, logged to ``path``; ``platform``: the
    profile a standalone law is built for (and logged with)."""
    import dataclasses

    cfg = load_config(None)
    cc = cfg.controller
    if law is not None:
        cc = dataclasses.replace(cc, law=law, level=level)
    controller = build_controller(cc, cfg.loop.rate_hz, platform)
    clock = FakeClock()
    world = SimWorld(get_scenario("square"), DEFAULT_SIM_START)
    log = LogWriter(path, t0_s=clock.now(), metadata=log_metadata(
        cc, controller, cfg.platform.radius_m, "square", "<test>",
        platform if log_platform else None))
    loop = LiveLoop(controller, SafetySupervisor(cfg.safety_config()), SimulatedTracker(world),
                    SimulatedPlatform(world), log=log, clock=clock, walker="square")
    return loop.run(seconds)


@pytest.mark.parametrize(("law", "level"), [(None, "velocity"), ("smooth", "acceleration")])
def test_replay_reproduces_the_live_channels_exactly(tmp_path: Path, law, level) -> None:
    path = tmp_path / "run.mcap"
    live = live_run(path, law=law, level=level)
    rep = replay_log(path)
    assert rep.complete and not rep.truncated and rep.warnings == []
    assert rep.level == level
    assert rep.metrics() == live.metrics()
    for name, values in live.data.items():
        np.testing.assert_array_equal(rep.data[name], values, err_msg=name)


def test_a_standalone_law_replays_for_the_bounds_it_ran_with(tmp_path: Path) -> None:
    """The perceptual law designs its commands for the platform's bounds: its replay must
    rebuild it for the same bounds (logged), or its set-points differ from the logged ones."""
    from cybercarpet.live.loop import controller_platform

    cfg = load_config(None)
    tight = dataclasses.replace(cfg.limits, a_max_m_s2=0.5, eta_max_rad_s2=0.8)
    platform = controller_platform(None, tight)
    path = tmp_path / "run.mcap"
    live = live_run(path, seconds=3.0, law="perceptual", level="acceleration",
                    platform=platform)  # fmt: skip
    rep = replay_log(path)
    assert rep.commands_checked > 100 and rep.command_mismatches == 0, rep.warnings
    for name, values in live.data.items():
        np.testing.assert_array_equal(rep.data[name], values, err_msg=name)
    # a log without the bounds (as before they were logged) does not replay: they shape the
    # commands
    other = tmp_path / "unlogged.mcap"
    live_run(other, seconds=3.0, law="perceptual", level="acceleration", platform=platform,
             log_platform=False)  # fmt: skip
    assert replay_log(other).command_mismatches > 0


def test_truncated_log_replays_up_to_its_end(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    live = live_run(path, seconds=4.0)
    raw = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    rep = replay_log(cut)
    assert rep.truncated and not rep.complete
    assert any("truncated" in w for w in rep.warnings)
    n = len(rep.data["t"])
    assert 0 < n < len(live.data["t"])
    np.testing.assert_array_equal(rep.data["v_ff"], live.data["v_ff"][:n])  # a prefix


def test_unusable_logs_raise_replay_errors(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match="no such file"):
        replay_log(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplayError, match="not an MCAP file"):
        replay_log(junk)
    with pytest.raises(ReplayError, match="directory"):
        replay_log(tmp_path)
    foreign = tmp_path / "foreign.mcap"
    LogWriter(foreign).close()  # a valid log without the loop's metadata
    with pytest.raises(ReplayError, match="not a log of the cybercarpet live loop"):
        replay_log(foreign)
    path = tmp_path / "run.mcap"
    live_run(path, seconds=1.0)
    head = tmp_path / "head.mcap"
    head.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ReplayError):
        replay_log(head)


# ---------------------------------------------------------------------------- command line
def test_replay_cli_prints_the_keys_of_simulate(tmp_path: Path, capsys) -> None:
    path = tmp_path / "run.mcap"
    live = live_run(path, seconds=3.0)
    assert main(["replay", str(path), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    from cybercarpet.interfaces.live_cli import REPLAY_JSON_KEYS

    assert list(out) == [k for k, _ in JSON_KEYS] + [k for k, _ in REPLAY_JSON_KEYS]
    assert out["controller_ran"] is True and out["final_mode"] == "STOPPED"
    for key, value in live.metrics().items():
        assert out[key] == value
    default = load_config(None)
    assert out["law"] == default.controller.law and out["scenario"] == default.sim.scenario


def test_replay_cli_writes_the_plots_of_simulate(tmp_path: Path, capsys) -> None:
    path = tmp_path / "run.mcap"
    live_run(path, seconds=2.0)
    out_dir = tmp_path / "replay"
    sim_dir = tmp_path / "sim"
    assert main(["replay", str(path), "--out", str(out_dir), "-q"]) == 0
    assert main(["simulate", "square", "--duration", "0.5", "--out", str(sim_dir), "-q"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(p.name for p in
                                                                sim_dir.iterdir())
    assert (out_dir / "virtual_path.png").stat().st_size > 1000


@pytest.mark.parametrize("content", [None, b"garbage", b"\x89MCAP0\r\n"])
def test_replay_cli_bad_log_exits_2_with_one_line(tmp_path: Path, capsys, content) -> None:
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cybercarpet replay: error: LOG:")
    assert str(path) in err[0]


def test_replay_cli_truncated_log_warns_and_succeeds(tmp_path: Path, capsys) -> None:
    path = tmp_path / "run.mcap"
    live_run(path, seconds=3.0)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    assert main(["replay", str(path), "--json"]) == 0
    captured = capsys.readouterr()
    assert "warning" in captured.err and "truncated" in captured.err
    assert json.loads(captured.out)["max_radius"] > 0


def test_run_cli_default_simulation_then_replay(tmp_path: Path, capsys) -> None:
    """``cybercarpet run`` with the embedded default, in real time for 1 s, then ``replay``
    of its log gives the metrics ``run`` printed."""
    log = tmp_path / "live.mcap"
    code = main(["run", "--duration", "1", "--log", str(log), "--operator-port", "0",
                 "--json", "-q"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["final_mode"] == "STOPPED" and summary["faults"] == []
    assert summary["log"] == str(log)
    assert main(["replay", str(log), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    common = [k for k in replayed if k in summary]
    assert len(common) > 20 and "cycles" in common and "stop_reason" in common
    assert {k: summary[k] for k in common} == {k: replayed[k] for k in common}


def test_help_documents_every_json_key_and_no_missing_option(tmp_path: Path, capsys) -> None:
    """``run --help`` and ``replay --help`` list every key their --json prints; replay's
    help names no option it does not have (issue 6, item 17)."""
    import contextlib
    import io

    def help_text(cmd: str) -> str:
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main([cmd, "--help"]) == 0
        return buf.getvalue()

    log = tmp_path / "live.mcap"
    assert main(["run", "--duration", "0.3", "--log", str(log), "--operator-port", "0",
                 "--json", "-q"]) == 0
    run_keys = json.loads(capsys.readouterr().out)
    assert main(["replay", str(log), "--json", "-q"]) == 0
    replay_keys = json.loads(capsys.readouterr().out)
    for cmd, keys in (("run", run_keys), ("replay", replay_keys)):
        text = help_text(cmd)
        documented = text[text.index("JSON keys"):]
        for key in keys:
            assert f"\n  {key} " in documented, (cmd, key)
    replay_help = help_text("replay")
    options = {w.strip(",'") for w in replay_help.split() if w.startswith("--")}
    assert options == {"--help", "--quiet", "--json", "--out"}, options


def test_run_cli_bad_input_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "rig.toml"
    bad.write_text("[platform]\nradius_m = 2\n")
    assert main(["run", "--config", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rig.toml" in err[0]
    assert main(["run", "--rate", "5000", "--duration", "1"]) == 2
    assert "--rate" in capsys.readouterr().err
    existing = tmp_path / "exists.mcap"
    existing.write_bytes(b"")
    assert main(["run", "--log", str(existing), "--duration", "1"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["run", "--duration", "-1"]) == 2
    capsys.readouterr()


def test_the_command_line_modules_import_no_cycle() -> None:
    """``interfaces/cli.py`` and ``live_cli.py`` imported each other (issue 6, item 22): every
    import in the ``cybercarpet.interfaces`` package, at module level or inside a function,
    must form a graph without cycles."""
    import ast
    import importlib.util

    import cybercarpet.interfaces as pkg

    root = Path(pkg.__file__).parent
    names = {p.stem for p in root.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, set[str]] = {}
    for name in names:
        deps = set()
        for node in ast.walk(ast.parse((root / f"{name}.py").read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module == "cybercarpet.interfaces":  # from ... import common
                    deps |= {a.name for a in node.names if a.name in names}
                elif node.module.startswith("cybercarpet.interfaces."):
                    deps.add(node.module.rsplit(".", 1)[1])
            elif isinstance(node, ast.Import):
                deps |= {a.name.rsplit(".", 1)[1] for a in node.names
                         if a.name.startswith("cybercarpet.interfaces.")}
        graph[name] = deps & names
    assert "live_cli" in graph["cli"]  # cli registers the live commands...
    assert importlib.util.find_spec("cybercarpet.interfaces.common") is not None

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        return any(d == goal or (d not in seen and reaches(d, goal, seen | {d}))
                   for d in graph[start])

    cycles = sorted(n for n in graph if reaches(n, n, set()))
    assert cycles == [], graph  # ...and nothing leads back
