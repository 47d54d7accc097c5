"""Overload is loud: a plant asked for a rate no machine holds says so, and acts on overload_policy.

100 kHz samples, each published on three topics with a reader, is beyond what
the Python publisher can hold anywhere; the monitor judges every half second of
wall time.
"""

from __future__ import annotations

import re
import time
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe  # noqa: E402

RATE = "publish_rate_hz:=100000.0"


def _log_times(log: str, pattern: str) -> list[float]:
    """ROS log timestamps [s] of the lines matching ``pattern``."""
    return [float(m.group(1)) for m in re.finditer(r"\[(\d+\.\d+)\] \[plant\]: " + pattern, log)]


def _wait_log(nodes: Nodes, pattern: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if re.search(pattern, nodes.log("plant")):
            return True
        time.sleep(0.1)
    return False


def _read_every_stream(probe: Probe) -> None:
    """Readers of the sample streams the probe does not read already (it reads /cvt/state), so
    that every sample is published: a plant whose streams nobody reads only paces itself
    (11 us of CPU a sample here), and once held 99 865 samples/s for 13 s. Read, 56-65 us."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from cvt_sim.nodes.qos import STREAM_QOS

    probe.node.create_subscription(JointState, "/cvt/joint_states", lambda m: None, STREAM_QOS)
    probe.node.create_subscription(Float64, "/cvt/spring_torque", lambda m: None, STREAM_QOS)


def test_overload_stop_logs_the_error_within_2_s_and_exits_3(tmp_path: Any, probe: Probe) -> None:
    _read_every_stream(probe)
    nodes = Nodes(tmp_path)
    p = nodes.start("plant", "-p", RATE, "-p", "overload_policy:=stop", "-p", "realtime_min_subscribers:=1")
    try:
        # Spun until the plant starts (it waits for this reader to be matched), then left
        # alone: what it is sent waits in its queue, and costs this process no Python.
        assert probe.spin_until(lambda: "starting; the state read by" in nodes.log("plant"), 30.0), \
            nodes.log("plant")[-2000:]
        code = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            nodes.close()  # a plant that did not stop itself goes (SIGINT, then SIGKILL)
    nodes.procs.clear()
    log = nodes.log("plant")
    assert code == 3, log[-2000:]
    started = _log_times(log, "starting; the state read by")
    errors = _log_times(log, "overload: this machine cannot hold 100000 Hz")
    assert started and errors and errors[0] - started[0] <= 2.0, log[-2000:]
    line = next(x for x in log.splitlines() if "overload: this machine" in x)
    assert re.search(r"\d+ us of CPU per sample; it held \d+ samples/s", line), line


def test_overload_degrade_settles_at_a_rate_it_holds_on_the_same_grid(nodes: Nodes, probe: Probe) -> None:
    _read_every_stream(probe)
    nodes.start("plant", "-p", RATE, "-p", "overload_policy:=degrade")
    assert _wait_log(nodes, "overload_policy degrade: publishing every", 30.0), nodes.log("plant")[-2000:]
    assert _wait_log(nodes, "overload over: holding", 60.0), nodes.log("plant")[-3000:]
    got: list[Any] = []
    from cvt_sim.nodes.qos import REALTIME_CONTROL_QOS
    from cvt_sim_interfaces.msg import PlantState

    # Best effort: a reliable reader this slow would itself hold the writer back. Reading
    # costs CPU too: on one core it can overload the plant again, which then degrades
    # further, so what must hold is that it settles, with this reader on.
    probe.node.create_subscription(PlantState, "/cvt/state", got.append, REALTIME_CONTROL_QOS)

    def settled() -> bool:
        # Not overloaded, and ten of the last twenty received at its rate: a plant that has
        # just degraded once more (seen on one core: 8 at the new rate so far) is still settling.
        if len(got) < 50 or got[-1].overloaded:
            return False
        return sum(m.publish_rate == got[-1].publish_rate for m in got[-20:]) >= 10

    assert probe.spin_until(settled, 60.0), nodes.log("plant")[-3000:]
    last = got[-1]
    assert 0 < last.publish_rate < 100000.0 and not last.overloaded, (last.publish_rate, last.overloaded)
    stride_ns = round(1e9 / last.publish_rate)
    # The samples published at that rate (on one core the plant may have degraded once more
    # within the last twenty received): each on the degraded grid.
    same = [m for m in got if m.publish_rate == last.publish_rate][-20:]
    assert len(same) >= 10, [m.publish_rate for m in got[-30:]]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in same]
    assert all(s % stride_ns == (stamps[0] % stride_ns) for s in stamps), (stride_ns, stamps)
    assert stride_ns % 10_000 == 0  # a whole multiple of the 10 us grid asked for


def test_overload_warn_flags_it_and_runs_on(nodes: Nodes, probe: Probe) -> None:
    _read_every_stream(probe)
    nodes.start("plant", "-p", RATE)
    assert _wait_log(nodes, "overload: this machine cannot hold", 30.0), nodes.log("plant")[-2000:]
    got: list[Any] = []
    from cvt_sim.nodes.qos import REALTIME_CONTROL_QOS
    from cvt_sim_interfaces.msg import PlantState

    probe.node.create_subscription(PlantState, "/cvt/state", got.append, REALTIME_CONTROL_QOS)
    assert probe.spin_until(lambda: any(m.overloaded for m in got), 20.0)
