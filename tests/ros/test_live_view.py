"""The live view: a Foxglove WebSocket client sees the channels the layout plots, and the run's messages.

The client here is the `websockets` library speaking the Foxglove WebSocket
protocol as the Foxglove app does: serverInfo and advertise (JSON), then
subscribe, then binary message data (opcode 1, subscription id, log time, CDR).
"""

from __future__ import annotations

import itertools
import json
import math
import re
import socket
import struct
import time
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")
ws_client = pytest.importorskip("websockets.sync.client", reason="websockets is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

from cvt_sim.nodes.topics import get_message  # noqa: E402
from cvt_sim.viewing.layout import LAYOUT_FILE  # noqa: E402
from cvt_sim.wire.msgdefs import full_definition  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1  # the server's binary opcode for a message


def layout_topics() -> set[str]:
    text = LAYOUT_FILE.read_text()
    plotted = {m.split(".")[0] for m in re.findall(r'"value": "(/[^"]+)"', text)}
    return plotted | set(re.findall(r'"topicToRender": "(/[^"]+)"', text))


def wait_for_port(nodes: Nodes, name: str, timeout: float = 30.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", nodes.log(name))
        if m:
            return int(m.group(1))
        assert nodes.procs[name].poll() is None, nodes.log(name)
        time.sleep(0.1)
    raise AssertionError(f"no server address logged: {nodes.log(name)}")


def channels_until(ws: Any, topics: set[str], timeout: float) -> dict[str, dict[str, Any]]:
    """The advertised channels by topic, once ``topics`` are all among them."""
    seen: dict[str, dict[str, Any]] = {}
    end = time.monotonic() + timeout
    while not topics <= set(seen) and time.monotonic() < end:
        msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
        if isinstance(msg, str):
            doc = json.loads(msg)
            if doc["op"] == "advertise":
                seen.update({c["topic"]: c for c in doc["channels"]})
    return seen


def test_a_foxglove_client_gets_every_topic_the_layout_plots_as_the_run_publishes_it(
        nodes: Nodes, probe: Probe) -> None:
    wanted = layout_topics()
    assert {"/cvt/state", "/cvt/cycle", "/cvt/torque_setpoint", "/diagnostics"} <= wanted
    nodes.start("live_view", "-p", "port:=0")
    port = wait_for_port(nodes, "live_view")
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels = channels_until(ws, wanted, 20.0)
        assert wanted <= set(channels), sorted(channels)
        for topic in wanted:
            c = channels[topic]
            assert (c["encoding"], c["schemaEncoding"]) == ("cdr", "ros2msg"), c
            assert c["schema"] == full_definition(c["schemaName"]), topic
        ids = {i: topic for i, topic in enumerate(sorted(wanted), start=1)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in ids.items()]}))
        got: dict[str, list[Any]] = {t: [] for t in wanted}
        end = time.monotonic() + 30.0
        while (len(got["/cvt/state"]) < 100 or not all(got.values())) and time.monotonic() < end:
            probe.publish_setpoint(600.0)
            try:
                msg = ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if isinstance(msg, bytes):
                assert msg[0] == MESSAGE_DATA
                sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
                topic = ids[sub_id]
                got[topic].append(deserialize_message(msg[13:], get_message(channels[topic]["schemaName"])))
                assert log_time > 0
    assert all(got.values()), {t: len(v) for t, v in got.items()}
    # The samples as the plant stamped them: on the 10 ms grid from its epoch, in order, finite.
    states = got["/cvt/state"]
    stamps = [s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec for s in states]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert all((t - stamps[0]) % 10_000_000 == 0 for t in stamps), stamps[:5]
    assert all(math.isfinite(s.spring_torque) and math.isfinite(s.flywheel_speed) for s in states)
    assert any(abs(s.data - 600.0) < 1e-9 for s in got["/cvt/torque_setpoint"])
    assert any(st.name == "cvt_sim: plant" for d in got["/diagnostics"] for st in d.status)


def test_max_rate_hz_thins_each_topic_by_publish_time(nodes: Nodes) -> None:
    nodes.start("live_view", "-p", "port:=0", "-p", "max_rate_hz:=50.0")
    port = wait_for_port(nodes, "live_view")
    nodes.start("plant", "-p", "publish_rate_hz:=1000.0")
    with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        channel = channels_until(ws, {"/cvt/state"}, 20.0)["/cvt/state"]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
        times: list[int] = []
        end = time.monotonic() + 20.0
        while len(times) < 60 and time.monotonic() < end:
            msg = ws.recv(timeout=5.0)
            if isinstance(msg, bytes):
                times.append(struct.unpack_from("<IQ", msg, 1)[1])
    assert len(times) == 60
    gaps = [b - a for a, b in itertools.pairwise(times)]
    # At most 50 a second from a 1 kHz stream: no two within 20 ms of each other, and none held back long.
    assert min(gaps) >= 20_000_000, min(gaps)
    assert sorted(gaps)[len(gaps) // 2] < 40_000_000, sorted(gaps)


def test_a_port_out_of_range_or_in_use_is_refused_by_name(nodes: Nodes, tmp_path: Path) -> None:
    p = nodes.start("live_view", "-p", "port:=70000", key="out_of_range")
    assert p.wait(timeout=30) == 2
    log = nodes.log("out_of_range")
    assert "port" in log and "65535" in log, log
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        p = nodes.start("live_view", "-p", f"port:={taken.getsockname()[1]}", key="in_use")
        assert p.wait(timeout=30) == 2
    log = nodes.log("in_use")
    assert "cannot listen" in log and "port" in log, log
    nodes.procs.clear()  # both exited, as they should
