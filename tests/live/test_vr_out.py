"""Tests of the VR output (JSON and OSC over UDP, loopback only)."""

from __future__ import annotations

import errno
import json
import math
import socket
import struct
import time
from collections.abc import Iterator

import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import BlockingOSCUDPServer

from cybercarpet.live.vr_out import (
    JSON_FIELDS,
    OSC_ADDRESSES,
    VrFrame,
    VrOutConfig,
    VrPublisher,
    encode_osc_bundle,
    encode_osc_messages,
)

LOOPBACK = "127.0.0.1"

# float32-exact values, so OSC floats compare exactly
VALUES = {
    "stamp_s": 12345.678901234,  # sent as double / JSON number: exact
    "virtual_x_m": 101.5,
    "virtual_y_m": -42.25,
    "virtual_heading_rad": 1.375,
    "walker_x_m": 0.125,
    "walker_y_m": -0.0625,
    "walker_heading_rad": -2.5,
    "theta_rad": 3.0,
    "v_m_s": 0.75,
    "omega_rad_s": -0.3125,
    "acc_xw_m_s2": 0.5,
    "acc_yw_m_s2": -1.25,
}
JSON_KEY_OF = {
    "stamp_s": "t",
    "virtual_x_m": "virtual_x",
    "virtual_y_m": "virtual_y",
    "virtual_heading_rad": "virtual_heading",
    "walker_x_m": "walker_x",
    "walker_y_m": "walker_y",
    "walker_heading_rad": "walker_heading",
    "theta_rad": "theta",
    "v_m_s": "v",
    "omega_rad_s": "omega",
    "acc_xw_m_s2": "acc_x_w",
    "acc_yw_m_s2": "acc_y_w",
}
EXPECTED_OSC = {
    "/cybercarpet/frame": None,  # checked separately (seq, stamp)
    "/cybercarpet/virtual_pose": [101.5, -42.25, 1.375],
    "/cybercarpet/walker_pose": [0.125, -0.0625, -2.5],
    "/cybercarpet/platform": [3.0, 0.75, -0.3125],
    "/cybercarpet/accel": [0.5, -1.25],
}


@pytest.fixture
def udp_receiver() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


class OscCollector:
    """A python-osc BlockingOSCUDPServer on a free loopback port that records every message."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, list]] = []
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(lambda address, *args: self.messages.append(
            (address, list(args))))
        self.server = BlockingOSCUDPServer((LOOPBACK, 0), dispatcher)
        self.server.timeout = 0.05
        self.port = self.server.server_address[1]

    def collect(self, n: int, timeout_s: float = 2.0) -> list[tuple[str, list]]:
        deadline = time.monotonic() + timeout_s
        while len(self.messages) < n and time.monotonic() < deadline:
            self.server.handle_request()
        assert len(self.messages) >= n, f"got {len(self.messages)} of {n} OSC messages"
        return self.messages


@pytest.fixture
def osc_collector() -> Iterator[OscCollector]:
    collector = OscCollector()
    yield collector
    collector.server.server_close()


@pytest.fixture
def json_publisher(udp_receiver: socket.socket) -> Iterator[VrPublisher]:
    port = udp_receiver.getsockname()[1]
    with VrPublisher(VrOutConfig(json_host=LOOPBACK, json_port=port)) as pub:
        yield pub


def test_json_datagram_carries_every_field(
    json_publisher: VrPublisher, udp_receiver: socket.socket
) -> None:
    frame = json_publisher.publish(**VALUES, seq=77)
    assert isinstance(frame, VrFrame) and frame.seq == 77
    obj = json.loads(udp_receiver.recv(65536).decode("utf-8"))
    assert obj["type"] == "cybercarpet.vr" and obj["version"] == 1
    assert obj["seq"] == 77
    for name, value in VALUES.items():
        assert obj[JSON_KEY_OF[name]] == value, name
    assert set(obj) == {"type", "version", *JSON_FIELDS}
    assert json_publisher.stats["json_sent"] == 1


def test_json_seq_counts_up_by_default(
    json_publisher: VrPublisher, udp_receiver: socket.socket
) -> None:
    for _ in range(3):
        json_publisher.publish(**VALUES)
    seqs = [json.loads(udp_receiver.recv(65536))["seq"] for _ in range(3)]
    assert seqs == [0, 1, 2]
    json_publisher.publish(**VALUES, seq=100)
    json_publisher.publish(**VALUES)  # continues after an explicit seq
    seqs = [json.loads(udp_receiver.recv(65536))["seq"] for _ in range(2)]
    assert seqs == [100, 101]


def test_json_non_finite_values_become_null(
    json_publisher: VrPublisher, udp_receiver: socket.socket
) -> None:
    json_publisher.publish(**{**VALUES, "v_m_s": math.nan, "walker_x_m": math.inf})
    text = udp_receiver.recv(65536).decode("utf-8")
    assert "NaN" not in text and "Infinity" not in text
    obj = json.loads(text)
    assert obj["v"] is None and obj["walker_x"] is None and obj["omega"] == -0.3125


def test_osc_messages_carry_every_field(osc_collector: OscCollector) -> None:
    config = VrOutConfig(osc_host=LOOPBACK, json_enabled=False, osc_enabled=True,
                         osc_port=osc_collector.port)
    with VrPublisher(config) as pub:
        pub.publish(**VALUES, seq=5)
        messages = osc_collector.collect(len(OSC_ADDRESSES))
        assert pub.stats["osc_sent"] == len(OSC_ADDRESSES) and pub.stats["json_sent"] == 0
    assert [address for address, _ in messages] == list(EXPECTED_OSC)  # order as documented
    by_address = dict(messages)
    assert by_address["/cybercarpet/frame"] == [5, VALUES["stamp_s"]]  # int32, float64
    for address, expected in EXPECTED_OSC.items():
        if expected is not None:
            assert by_address[address] == expected, address


def test_osc_bundle_and_custom_prefix(osc_collector: OscCollector) -> None:
    config = VrOutConfig(osc_host=LOOPBACK, json_enabled=False, osc_enabled=True,
                         osc_port=osc_collector.port, osc_bundle=True, osc_prefix="/cc/a")
    with VrPublisher(config) as pub:
        pub.publish(**VALUES, seq=2**31 + 3)  # OSC int32 carries seq modulo 2**31
        messages = osc_collector.collect(len(OSC_ADDRESSES))
        assert pub.stats["osc_sent"] == 1  # one datagram
    assert [a for a, _ in messages] == [f"/cc/a/{name}" for name in OSC_ADDRESSES]
    assert dict(messages)["/cc/a/frame"] == [3, VALUES["stamp_s"]]
    assert dict(messages)["/cc/a/accel"] == [0.5, -1.25]


def test_osc_type_tags_on_the_wire() -> None:
    frame = VrFrame(seq=1, **VALUES)
    dgrams = encode_osc_messages(frame)
    assert dgrams[0].startswith(b"/cybercarpet/frame\0\0,id\0")
    assert dgrams[1].startswith(b"/cybercarpet/virtual_pose\0\0\0,fff\0\0\0\0")
    assert struct.unpack(">fff", dgrams[1][-12:]) == (101.5, -42.25, 1.375)  # big-endian
    assert dgrams[4].startswith(b"/cybercarpet/accel\0\0,ff\0")
    assert encode_osc_bundle(frame).startswith(b"#bundle\0" + b"\0" * 7 + b"\x01")


@pytest.mark.parametrize("prefix", ["/cybercarpet", "/a", "/lab/vr1"])
def test_osc_encoding_is_byte_identical_to_python_osc(prefix: str) -> None:
    frame = VrFrame(seq=2**31 + 9, **{**VALUES, "omega_rad_s": math.nan, "v_m_s": -math.inf})
    expected = []
    for name, args in [
        ("frame", [(9, "i"), (frame.stamp_s, "d")]),
        ("virtual_pose", [(101.5, "f"), (-42.25, "f"), (1.375, "f")]),
        ("walker_pose", [(0.125, "f"), (-0.0625, "f"), (-2.5, "f")]),
        ("platform", [(3.0, "f"), (-math.inf, "f"), (math.nan, "f")]),
        ("accel", [(0.5, "f"), (-1.25, "f")]),
    ]:
        builder = OscMessageBuilder(address=f"{prefix}/{name}")
        for value, tag in args:
            builder.add_arg(value, tag)
        expected.append(builder.build())
    assert encode_osc_messages(frame, prefix) == [m.dgram for m in expected]
    bundle = OscBundleBuilder(IMMEDIATELY)
    for message in expected:
        bundle.add_content(message)
    assert encode_osc_bundle(frame, prefix) == bundle.build().dgram


def test_osc_float32_overflow_becomes_infinity() -> None:
    frame = VrFrame(seq=0, **{**VALUES, "virtual_x_m": 1e39, "virtual_y_m": -1e300})
    args = struct.unpack(">fff", encode_osc_messages(frame)[1][-12:])
    assert args[0] == math.inf and args[1] == -math.inf


def test_both_transports_at_once(udp_receiver: socket.socket, osc_collector: OscCollector) -> None:
    config = VrOutConfig(json_host=LOOPBACK, json_port=udp_receiver.getsockname()[1],
                         osc_enabled=True, osc_host="localhost", osc_port=osc_collector.port)
    with VrPublisher(config) as pub:
        assert pub.json_destination == (LOOPBACK, config.json_port)
        assert pub.osc_destination == (LOOPBACK, osc_collector.port)
        pub.publish(**VALUES)
        assert json.loads(udp_receiver.recv(65536))["virtual_x"] == 101.5
        assert dict(osc_collector.collect(5))["/cybercarpet/virtual_pose"][0] == 101.5


class _FailingSocket:
    """Stands in for the publisher's socket; ``sendto`` raises the given error."""

    def __init__(self, error: OSError) -> None:
        self.error = error
        self.calls = 0

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:
        self.calls += 1
        raise self.error

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    ("error", "key"),
    [
        (BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable"), "would_block"),
        (OSError(errno.ENOBUFS, "No buffer space available"), "would_block"),
        (ConnectionRefusedError(errno.ECONNREFUSED, "Connection refused"), "send_error"),
        (OSError(errno.ENETUNREACH, "Network is unreachable"), "send_error"),
    ],
)
def test_send_errors_are_counted_not_raised(error: OSError, key: str) -> None:
    config = VrOutConfig(json_port=9, osc_enabled=True, osc_port=9)
    with VrPublisher(config) as pub:
        real, pub._sock = pub._sock, _FailingSocket(error)  # type: ignore[assignment]
        assert real is not None
        real.close()
        for _ in range(3):
            pub.publish(**VALUES)
        stats = pub.stats
    assert stats["published"] == 3
    assert stats[f"json_{key}"] == 3 and stats[f"osc_{key}"] == 15
    assert stats["json_sent"] == stats["osc_sent"] == 0


def test_real_send_error_is_counted() -> None:
    # broadcast without SO_BROADCAST: sendto fails with EACCES on Linux (and errors elsewhere)
    with VrPublisher(VrOutConfig(json_host="255.255.255.255", json_port=9)) as pub:
        pub.publish(**VALUES)
        stats = pub.stats
    assert stats["published"] == 1
    assert stats["json_sent"] + stats["json_send_error"] == 1


def test_publish_never_blocks_without_a_listener() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOOPBACK, 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens on this port any more
    config = VrOutConfig(json_port=port, osc_enabled=True, osc_port=port,
                         send_buffer_bytes=4096)
    with VrPublisher(config) as pub:
        start = time.perf_counter()
        for k in range(2000):
            pub.publish(**{**VALUES, "stamp_s": float(k)})
        elapsed = time.perf_counter() - start
        stats = pub.stats
    assert stats["published"] == 2000
    sent_or_dropped = sum(v for k, v in stats.items() if k.startswith(("json_", "osc_")))
    assert sent_or_dropped == 2000 * 6
    assert elapsed < 5.0


def test_bad_field_values_are_counted_not_raised(
    json_publisher: VrPublisher, udp_receiver: socket.socket
) -> None:
    json_publisher.publish(**{**VALUES, "theta_rad": "north"})  # type: ignore[arg-type]
    json_publisher.publish(**VALUES, seq="x")  # type: ignore[arg-type]
    assert json_publisher.stats["encode_error"] == 2
    json_publisher.publish(**VALUES)
    assert json.loads(udp_receiver.recv(65536))["theta"] == 3.0


def test_disabled_transports_and_close() -> None:
    pub = VrPublisher(VrOutConfig(json_enabled=False, osc_enabled=False))
    assert pub.closed and pub.json_destination is None and pub.osc_destination is None
    pub.publish(**VALUES)
    assert pub.stats["published"] == 1
    pub2 = VrPublisher(VrOutConfig(json_port=9))
    pub2.close()
    pub2.close()
    pub2.publish(**VALUES)  # after close: counted, nothing sent, no error
    assert pub2.stats["published"] == 1 and pub2.stats["json_sent"] == 0


def test_unresolvable_host_raises_value_error_at_construction(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def fail(*args: object, **kwargs: object) -> None:
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", fail)
    with pytest.raises(ValueError, match="does not resolve"):
        VrPublisher(VrOutConfig(osc_enabled=True, osc_host="vr-pc.example"))


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"json_host": ""}, "json_host"),
        ({"osc_host": "a b"}, "osc_host"),
        ({"json_port": 0}, "json_port"),
        ({"osc_port": 65536}, "osc_port"),
        ({"osc_port": "9000"}, "osc_port"),
        ({"json_enabled": 1}, "json_enabled"),
        ({"osc_bundle": None}, "osc_bundle"),
        ({"osc_prefix": "cybercarpet"}, "osc_prefix"),
        ({"osc_prefix": "/cybercarpet/"}, "osc_prefix"),
        ({"osc_prefix": "/cyber carpet"}, "osc_prefix"),
        ({"osc_prefix": "/cc/*"}, "osc_prefix"),
        ({"send_buffer_bytes": 5}, "send_buffer_bytes"),
    ],
)
def test_config_rejects_invalid_values(changes: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"VrOutConfig.{field}"):
        VrOutConfig(**changes)
