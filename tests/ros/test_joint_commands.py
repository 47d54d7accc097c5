"""The standard-message command path: a node that imports nothing of ours drives the plant.

The example in the README (src/cvt_sim/examples/joint_commander.py, rclpy and
sensor_msgs only) runs against the real plant; its commands obey the same
rules as /cvt/pwm_cmd: the field checks, the claim, the watchdog.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import GID_IN_MESSAGE_INFO, NO_CLAIM_WARNING, Nodes, Probe  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cvt_sim.nodes.base import ros_time  # noqa: E402
from cvt_sim.nodes.qos import COMMAND_QOS  # noqa: E402
from cvt_sim_interfaces.msg import PwmCommand  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "src" / "cvt_sim" / "examples" / "joint_commander.py"


def test_the_readme_shows_the_example_as_it_is() -> None:
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", readme[readme.index("joint_commander.py"):], re.S)
    assert block and block.group(1) == EXAMPLE.read_text()


def test_a_node_with_standard_messages_only_drives_the_plant(nodes: Nodes, probe: Probe, tmp_path: Path) -> None:
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    log = (tmp_path / "example.log").open("wb")
    nodes.procs["example"] = subprocess.Popen([sys.executable, str(EXAMPLE)], stdout=log, stderr=subprocess.STDOUT,
                                              start_new_session=True)
    # Its pulses arrive: 0.3 ms clutch periods of 50 ms, and the spring torque climbs to the target.
    assert probe.spin_until(lambda: sum(c.actuator == 1 and abs(c.on_time - 0.0003) < 1e-12
                                        for c in probe.cycles) >= 5, 30.0), nodes.log("plant")[-2000:]
    assert probe.spin_until(lambda: bool(probe.cycles) and probe.cycles[-1].peak_torque > 400.0, 30.0)
    # The same field checks: a duty above 1 is refused, naming its field.
    bad = probe.node.create_publisher(JointState, "/cvt/joint_commands", COMMAND_QOS)
    refused = probe.states[-1].refused_commands
    assert probe.spin_until(lambda: bad.get_subscription_count() > 0, 10.0)
    msg = JointState(name=["clutch"], position=[1.5])
    msg.header.stamp = probe.node.get_clock().now().to_msg()
    # The claim is the example's: this probe's commands (either topic) are another publisher's.
    other = probe.node.create_publisher(PwmCommand, "/cvt/pwm_cmd", COMMAND_QOS)
    assert probe.spin_until(lambda: other.get_subscription_count() > 0, 10.0)
    foreign = probe.states[-1].foreign_commands

    def send_both() -> None:
        bad.publish(msg)
        cmd = PwmCommand(actuator=1, period=0.05, on_time=0.01, torque_reference=0.0)
        cmd.header.stamp = ros_time(probe.node.get_clock().now().nanoseconds)
        other.publish(cmd)
        probe.spin_until(lambda: False, 0.1)

    for _ in range(5):
        send_both()
    if GID_IN_MESSAGE_INFO:
        # The plant reads commands best effort (the real-time path): one may be lost on a
        # loaded machine, so the pairs go on until ten are counted.
        end = time.monotonic() + 20.0
        while probe.states[-1].foreign_commands < foreign + 10 and time.monotonic() < end:
            send_both()
        assert probe.states[-1].foreign_commands >= foreign + 10, (probe.states[-1].foreign_commands, foreign)
        assert probe.states[-1].refused_commands == refused
        assert "holds the command claim" in nodes.log("plant")
    else:  # Jazzy: no claim; the bad duty reaches the checks at once, and the plant says why
        assert probe.spin_until(lambda: probe.states[-1].refused_commands > refused, 10.0)
        assert probe.spin_until(lambda: NO_CLAIM_WARNING in nodes.log("plant"), 10.0), nodes.log("plant")[-2000:]
    # The example gone, the watchdog releases the clutch after its 3 periods.
    p = nodes.procs.pop("example")
    os.killpg(p.pid, signal.SIGINT)
    assert p.wait(timeout=30) == 0, (tmp_path / "example.log").read_text()[-2000:]
    assert probe.spin_until(lambda: probe.states[-1].watchdog_active, 10.0)
    # Now a bad joint command reaches the checks (nobody holds the claim): refused by field.
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        msg.header.stamp = probe.node.get_clock().now().to_msg()
        bad.publish(msg)
        probe.spin_until(lambda: False, 0.1)
    assert probe.spin_until(lambda: probe.states[-1].refused_commands > refused, 10.0)
    assert re.search(r"PWM command refused: position\[clutch\] = 1\.5 is out of range: allowed \[0, 1\]",
                     nodes.log("plant")), nodes.log("plant")[-2000:]
