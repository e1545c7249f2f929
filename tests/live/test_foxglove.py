"""Foxglove's well-known channels in the log of a real ``cybercarpet run`` (docs/logs.md).

Every ``/tf`` and ``/scene`` message is checked three ways: against the JSON Schema the log
registers for it (with ``jsonschema``), by building the Foxglove SDK's own message object of
that type from it (the SDK refuses unknown fields and wrong types) and encoding it, and
against the kinematics: the platform frame is the turntable angle of the same cycle, the
walker frame the walker's pose, the belt frame moves by the belt travel integral of v dt.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from cybercarpet.live.foxglove import BELT_PITCH_M, FOXGLOVE_CHANNELS
from cybercarpet.live.log import LogData, read_log

from .process import run_process

messages = pytest.importorskip("foxglove.messages")

_ENUMS = {"foxglove.LineType": "LinePrimitiveLineType",
          "foxglove.SceneEntityDeletionType": "SceneEntityDeletionType"}


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, LogData]:
    """The log of a 1.5 s run on the default simulated rig (the walker walks, the platform
    turns)."""
    tmp = tmp_path_factory.mktemp("foxglove-run")
    done = run_process(None, tmp, "--duration", "1.5", "--json")
    assert done.returncode == 0, done.stderr
    assert done.log_path is not None
    return done.log_path, read_log(done.log_path)


def _sdk(value: Any, schema: dict[str, Any]) -> Any:
    """The foxglove-sdk object of the JSON value ``value`` of ``schema`` (by its titles)."""
    title = schema.get("title", "")
    if title in ("time", "duration"):
        cls = messages.Timestamp if title == "time" else messages.Duration
        return cls(value["sec"], value["nsec"])
    if title in _ENUMS:
        enum = getattr(messages, _ENUMS[title])
        (member,) = [getattr(enum, n) for n in dir(enum)
                     if isinstance(getattr(enum, n), enum) and int(getattr(enum, n)) == value]
        return member
    if schema.get("type") == "array":
        return [_sdk(v, schema["items"]) for v in value]
    if schema.get("type") == "object" and title.startswith("foxglove."):
        props = schema["properties"]
        unknown = set(value) - set(props)
        assert not unknown, f"{title}: fields not in the schema: {unknown}"
        kwargs = {k: _sdk(v, props[k]) for k, v in value.items()}
        return getattr(messages, title.removeprefix("foxglove."))(**kwargs)
    return value


def _payload(msg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in msg.items() if k not in ("t_s", "log_time_ns")}


def test_foxglove_channels_are_valid_well_known_messages(run_log: tuple[Path, LogData]) -> None:
    path, log = run_log
    assert log.complete
    for topic, name in FOXGLOVE_CHANNELS.items():
        schema = log.schemas[topic]
        assert schema["title"] == name
        validator_cls = jsonschema.validators.validator_for(schema)
        validator_cls.check_schema(schema)
        validator = validator_cls(schema)
        msgs = log.channels[topic]
        assert msgs, f"no {topic} message"
        for msg in msgs:
            body = _payload(msg)
            validator.validate(body)
            obj = _sdk(body, schema)
            assert type(obj).__name__ == name.removeprefix("foxglove.")
            assert obj.encode()  # the SDK serialises it (protobuf)
    # the project's own channels still read, and at the cycle rate
    cycles = len(log.channels["/platform"])
    assert cycles > 100 and len(log.channels["/safety"]) == cycles
    # rates: /tf at 50 Hz, /scene at 10 Hz of the run's time
    span_s = log.channels["/platform"][-1]["t_s"] - log.channels["/platform"][0]["t_s"]
    assert len(log.channels["/tf"]) == pytest.approx(50 * span_s, abs=3)
    assert len(log.channels["/scene"]) == pytest.approx(10 * span_s, abs=2)


def test_frames_follow_the_turntable_the_belt_and_the_walker(
        run_log: tuple[Path, LogData]) -> None:
    _, log = run_log
    platform = {m["log_time_ns"]: m for m in log.channels["/platform"]}
    walker = {m["log_time_ns"]: m for m in log.channels["/walker"]}
    belt_prev: tuple[int, float] | None = None
    turned = 0.0
    for msg in log.channels["/tf"]:
        tfs = {(t["parent_frame_id"], t["child_frame_id"]): t for t in msg["transforms"]}
        p, w = platform[msg["log_time_ns"]], walker[msg["log_time_ns"]]
        rot = tfs["world", "platform"]["rotation"]
        # a rotation about z by theta maps X_T = (1, 0, 0) to (cos theta, sin theta, 0)
        qz, qw = rot["z"], rot["w"]
        assert rot["x"] == rot["y"] == 0.0
        assert (qw * qw - qz * qz, 2 * qw * qz) == pytest.approx(
            (math.cos(p["theta_rad"]), math.sin(p["theta_rad"])), abs=1e-12)
        turned = max(turned, abs(p["theta_rad"]))
        wt = tfs["world", "walker"]
        x = w.get("x_m")
        if x is not None:
            assert (wt["translation"]["x"], wt["translation"]["y"]) == (x, w["y_m"])
        wq = wt["rotation"]
        assert math.atan2(2 * wq["w"] * wq["z"], wq["w"] ** 2 - wq["z"] ** 2) == pytest.approx(
            math.remainder(w["theta_w_rad"], 2 * math.pi), abs=1e-12)
        # the belt frame: minus the belt travel, modulo the stripe pitch
        off = tfs["platform", "belt"]["translation"]["x"]
        assert -BELT_PITCH_M < off <= BELT_PITCH_M
        ns = msg["log_time_ns"]
        if belt_prev is not None:
            ns0, off0 = belt_prev
            travel = sum(m["v_m_s"] * (m["t_s"] - prev["t_s"]) for prev, m in zip(
                log.channels["/platform"], log.channels["/platform"][1:], strict=False)
                if ns0 < m["log_time_ns"] <= ns)
            assert math.remainder(off - off0 + travel, BELT_PITCH_M) == pytest.approx(
                0.0, abs=1e-9)
        belt_prev = (ns, off)
    assert turned > 0.05  # the run did turn the platform: the check above was not vacuous


def test_scene_draws_disc_safe_ring_walker_and_trail(run_log: tuple[Path, LogData]) -> None:
    _, log = run_log
    radius = float(log.metadata["boundary_m"])
    last = log.channels["/scene"][-1]
    ents = {e["id"]: e for e in last["entities"]}
    assert set(ents) == {"platform", "belt", "safe_radius", "walker", "trail"}
    disc = ents["platform"]["cylinders"][0]["size"]
    assert (disc["x"], disc["y"]) == (2 * radius, 2 * radius)
    assert ents["platform"]["frame_id"] == "platform" and ents["walker"]["frame_id"] == "walker"
    ring = ents["safe_radius"]["lines"][0]
    assert ring["type"] == 1  # LINE_LOOP
    radii = {round(math.hypot(p["x"], p["y"]), 3) for p in ring["points"]}  # drawn to 0.1 mm
    (safe,) = radii
    assert 0 < safe <= radius
    trail = ents["trail"]["lines"][0]["points"]
    t_end = last["t_s"]
    recent = [(round(m["x_m"], 4), round(m["y_m"], 4)) for m in log.channels["/walker"]
              if "x_m" in m and t_end - 5.0 <= m["t_s"] <= t_end]
    assert len(trail) >= 10
    # the trail's points are walker positions of the last 5 s (drawn to 0.1 mm)
    assert (trail[-1]["x"], trail[-1]["y"]) in recent
    assert all((p["x"], p["y"]) in recent for p in trail)


def test_animate_draws_the_live_log_at_half_speed(run_log: tuple[Path, LogData],
                                                   tmp_path: Path) -> None:
    from PIL import Image

    from cybercarpet.interfaces.animate import frame_count
    from cybercarpet.interfaces.cli import main

    path, log = run_log
    out = tmp_path / "live.gif"
    assert main(["animate", str(path), "--out", str(out), "--fps", "4", "--speed", "0.5",
                 "-q"]) == 0
    span_s = log.channels["/platform"][-1]["t_s"] - log.channels["/platform"][0]["t_s"]
    with Image.open(out) as im:
        # frame k at t = 0.5 k / 4 s: floor(span * 4 / 0.5) + 1 frames
        assert im.n_frames == math.floor(span_s * 4 / 0.5 + 1e-9) + 1
        assert im.n_frames == frame_count(span_s, 0.5, 4)


def test_shipped_layout_names_only_what_the_log_has(run_log: tuple[Path, LogData]) -> None:
    import json
    from importlib import resources

    _, log = run_log
    layout = json.loads((resources.files("cybercarpet") / "data" / "foxglove"
                         / "layout.json").read_text("utf-8"))
    panels: list[dict[str, Any]] = []

    def walk(node: dict[str, Any]) -> None:
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(layout["content"])
    frames = {t["child_frame_id"] for m in log.channels["/tf"] for t in m["transforms"]}
    kinds = {p["panelType"] for p in panels}
    assert {"ThreeDee", "Plot", "StateTransitions"} <= kinds
    for p in panels:
        cfg = p["config"]
        if p["panelType"] == "ThreeDee":
            assert cfg["fixedFrame"] in frames | {"world"}
        for series in cfg.get("paths", []):
            topic, _, fld = series["value"].partition(".")
            assert topic in log.channels and log.channels[topic], series
            assert fld.split(".")[0] in log.channels[topic][0], series
        if "topicPath" in cfg:
            assert cfg["topicPath"] in log.channels
