"""``cybercarpet run --foxglove``: the log's channels live over the Foxglove WebSocket protocol.

A real ``cybercarpet run --foxglove 0`` on loopback; a WebSocket client speaking the Foxglove
WebSocket protocol (https://github.com/foxglove/ws-protocol: ``serverInfo`` and
``advertise`` as JSON text, ``subscribe`` from the client, message data as binary frames of
opcode 0x01, u32 subscription id, u64 log time, payload) connects, finds ``/tf`` and
``/scene`` advertised with Foxglove's JSON Schemas, subscribes, and checks what it receives:
valid ``foxglove.FrameTransforms`` (the shipped JSON Schema), rotations that are unit
quaternions about z, and the very messages the MCAP log holds at the same log times (the
stream is the log, live), a per-cycle channel (``/platform``) at most at the default 50 Hz
cap.  When the loop ends the server is gone.

The relay of a non-loopback bind is tested in-process: it refuses a peer outside the allowed
networks before any byte reaches the server, and passes an allowed one through.
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import time
from typing import Any

import jsonschema
import pytest

from cybercarpet.live.foxglove import foxglove_schema
from cybercarpet.live.log import read_log

from .process import live_process, run_process

pytest.importorskip("foxglove")
sync_client = pytest.importorskip("websockets.sync.client")

_SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_MESSAGE_DATA = 0x01  # binary opcode of a message (ws-protocol spec)


def _handshake(ws: Any) -> dict[str, dict[str, Any]]:
    """serverInfo, then the advertised channels: topic -> channel."""
    first = json.loads(ws.recv(timeout=10))
    assert first["op"] == "serverInfo"
    assert first["capabilities"] == []  # read-only: no client publishing, services, params
    channels: dict[str, dict[str, Any]] = {}
    while "/tf" not in channels or "/scene" not in channels:
        msg = ws.recv(timeout=10)
        if isinstance(msg, str):
            body = json.loads(msg)
            if body["op"] == "advertise":
                channels.update({c["topic"]: c for c in body["channels"]})
    return channels


def _receive(ws: Any, subs: dict[int, str], want: dict[str, int],
             timeout_s: float) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Message data frames until ``want[topic]`` messages of each topic arrived."""
    got: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in want}
    deadline = time.monotonic() + timeout_s
    while any(len(got[t]) < n for t, n in want.items()):
        assert time.monotonic() < deadline, f"received only {({t: len(v) for t, v in got.items()})}"
        msg = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(msg, bytes):
            assert msg[0] == _MESSAGE_DATA
            sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
            got[subs[sub_id]].append((log_time, json.loads(msg[13:])))
    return got


def test_run_foxglove_streams_the_log_channels(tmp_path: Any) -> None:
    with live_process(None, tmp_path, "--foxglove", "0", "--rate", "100") as proc:
        line = proc.wait_for_line(r"listening: foxglove ws://")
        m = re.search(r"listening: foxglove ws://127\.0\.0\.1:(\d+)$", line)
        assert m, line
        port = int(m[1])
        assert port > 0
        with sync_client.connect(f"ws://127.0.0.1:{port}", subprotocols=_SUBPROTOCOLS,
                                 open_timeout=10) as ws:
            channels = _handshake(ws)
            for topic, name in (("/tf", "foxglove.FrameTransforms"),
                                ("/scene", "foxglove.SceneUpdate")):
                ch = channels[topic]
                assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
                    "json", name, "jsonschema")
                assert json.loads(ch["schema"]) == json.loads(foxglove_schema(name))
            assert {"/platform", "/walker", "/safety"} <= set(channels)  # the project's own
            subs = {1: "/tf", 2: "/scene", 3: "/platform"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
            got = _receive(ws, subs, {"/tf": 5, "/scene": 1, "/platform": 10}, timeout_s=60.0)
        proc.command("quit", signed=True)  # the loop ends: the server must stop with it
        done = proc.wait(60.0)
    assert done.returncode == 0, done.stderr
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=2):
        pass

    tf_schema = json.loads(foxglove_schema("foxglove.FrameTransforms"))
    validator = jsonschema.Draft202012Validator(tf_schema)
    for _, body in got["/tf"]:
        validator.validate(body)
        for tf in body["transforms"]:
            q = tf["rotation"]
            assert q["x"] == 0.0 and q["y"] == 0.0  # a rotation about z (the floor's normal)
            assert math.isclose(math.hypot(q["z"], q["w"]), 1.0, rel_tol=1e-12)
    jsonschema.Draft202012Validator(
        json.loads(foxglove_schema("foxglove.SceneUpdate"))).validate(got["/scene"][0][1])
    # /platform, a per-cycle channel (100 Hz here), streamed at the default cap of 50 Hz
    # on a 20 ms grid: message i at or after grid point i, before point i + 1 (the next
    # 100 Hz cycle), so n messages span more than n - 2 steps
    times = [t for t, _ in got["/platform"]]
    assert times[-1] - times[0] > (len(times) - 2) * 20_000_000
    # the stream carries the log's messages: same log time, same payload
    assert done.log_path is not None
    log = read_log(done.log_path)
    for topic, items in got.items():
        logged = {msg["log_time_ns"]: msg for msg in log.channels[topic]}
        for log_time, body in items:
            row = dict(logged[log_time])
            del row["log_time_ns"], row["t_s"]
            assert row == body


def test_foxglove_bind_rules_exit_2(tmp_path: Any) -> None:
    done = run_process(None, tmp_path, "--foxglove", "0", "--foxglove-bind", "0.0.0.0")
    assert done.returncode == 2
    assert "--foxglove-bind '0.0.0.0' is not loopback" in done.stderr
    assert "--foxglove-allow" in done.stderr
    done = run_process(None, tmp_path, "--foxglove-bind", "127.0.0.1")
    assert done.returncode == 2
    assert "need --foxglove" in done.stderr
    done = run_process(None, tmp_path, "--foxglove", "70000")
    assert done.returncode == 2 and "--foxglove must be an int in 0 (any free port)" in done.stderr
    assert not list(tmp_path.glob("*.mcap"))  # a refused start leaves no log


def _stream(allowed: list[str]) -> Any:
    from cybercarpet.live.foxglove_stream import FoxgloveStream

    name = "foxglove.FrameTransforms"
    return FoxgloveStream({"/tf": (name, foxglove_schema(name))}, port=0, host="0.0.0.0",
                          allowed=allowed)


def test_relay_refuses_a_peer_outside_the_allowed_networks() -> None:
    stream = _stream(["192.0.2.0/24"])  # TEST-NET-1: never this machine's loopback
    try:
        port = stream.address[1]
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            s.settimeout(5)
            try:  # closed without an answer: end of stream, or a reset if our bytes were
                s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # still unread
                answer = s.recv(1024)
            except (ConnectionResetError, BrokenPipeError):
                answer = b""
            assert answer == b""
        assert stream._relay is not None and stream._relay.refused == 1
    finally:
        stream.close()


def test_relay_passes_an_allowed_peer_to_the_server() -> None:
    stream = _stream(["127.0.0.0/8"])
    try:
        with sync_client.connect(stream.url.replace("0.0.0.0", "127.0.0.1"),
                                 subprotocols=_SUBPROTOCOLS, open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
            advertised = json.loads(ws.recv(timeout=10))
            (channel,) = advertised["channels"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 3, "channelId": channel["id"]}]}))
            payload = b'{"transforms":[]}'
            deadline = time.monotonic() + 10
            while True:  # publish until the subscription is in place
                stream.publish("/tf", 123, payload)
                try:
                    msg = ws.recv(timeout=0.1)
                except TimeoutError:
                    assert time.monotonic() < deadline
                    continue
                break
            assert isinstance(msg, bytes)
            assert struct.unpack_from("<BIQ", msg) == (_MESSAGE_DATA, 3, 123)
            assert msg[13:] == payload
    finally:
        stream.close()
