"""Bad input, faults and fault injection, with the real executables.

Each bad input is refused (or clamped) with a rate-limited log line naming
the field, the plant's state stays finite, and a recorder running alongside
loses nothing.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from mcap.stream_reader import StreamReader  # noqa: E402
from nodes_harness import GID_IN_MESSAGE_INFO, NO_CLAIM_WARNING, Nodes, Probe, exe, over_udp  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from cvt_sim.nodes.base import ros_time as stamp_from_ns  # noqa: E402
from cvt_sim.nodes.qos import COMMAND_QOS  # noqa: E402
from cvt_sim_interfaces.msg import PwmCommand  # noqa: E402

STATE_FLOATS = ("flywheel_angle", "spring_input_angle", "output_angle", "flywheel_speed", "spring_input_speed",
                "output_speed", "spring_torque", "damper_torque", "energy_residual")


def finite(states: list[Any]) -> bool:
    return all(math.isfinite(getattr(s, f)) for s in states for f in STATE_FLOATS)


def published(log: str) -> tuple[int, int]:
    m = re.search(r"published (\d+) samples and (\d+) period reports", log)
    assert m, log[-2000:]
    return int(m.group(1)), int(m.group(2))


def stop_in_order(nodes: Nodes, *names: str) -> None:
    for name in names:
        p = nodes.procs.pop(name)
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(timeout=30) == 0, nodes.log(name)[-2000:]


def _driven(probe: Probe, ref: float, n: int, timeout: float = 30.0, since: int = 0) -> bool:
    def enough() -> bool:
        probe.publish_setpoint(ref)
        return sum(c.torque_reference == ref for c in probe.cycles[since:]) >= n
    return probe.spin_until(enough, timeout)


def test_bad_pwm_commands_are_refused_and_nothing_recorded_is_lost(nodes: Nodes, probe: Probe,
                                                                   tmp_path: Path) -> None:
    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=bad")
    # A 0.5 s period: a good command stays inside the stale bound (2 periods) however
    # long a loaded machine takes to deliver it (CI once refused one at 0.05 s).
    nodes.start("plant", "-p", "publish_rate_hz:=100.0", "-p", "realtime_min_subscribers:=2",
                "-p", "pwm_period:=0.5")
    pub = probe.node.create_publisher(PwmCommand, "/cvt/pwm_cmd", COMMAND_QOS)
    assert probe.spin_until(lambda: pub.get_subscription_count() >= 2 and len(probe.states) > 10, 20.0)

    def cmd(on: float = 0.0003, period: float = 0.5, actuator: int = 1, dt: float = 0.0) -> PwmCommand:
        m = PwmCommand(actuator=actuator, period=period, on_time=on, torque_reference=600.0)
        m.header.stamp = stamp_from_ns(probe.node.get_clock().now().nanoseconds + round(dt * 1e9))
        return m
    bad = {
        "on_time": [cmd(on=0.6), cmd(on=-0.001), cmd(on=float("nan"))],   # duty > 1, < 0, NaN
        "pwm_period": [cmd(period=0.0), cmd(period=-0.5)],
        "actuator": [cmd(actuator=7)],
        "ahead": [cmd(dt=10.0)],                                          # far in the future
        "stale": [cmd(dt=-10.0)],                                         # long past
    }
    sent = 0
    for _ in range(20):
        for msgs in bad.values():
            for m in msgs:
                pub.publish(m)
                sent += 1
        good = cmd()
        pub.publish(good)
        older = cmd(dt=-0.03)  # within the stale bound, but older than the one before: out of order
        pub.publish(older)
        sent += 1
        probe.spin_until(lambda: False, 0.1)
    assert probe.spin_until(lambda: probe.states[-1].refused_commands >= sent, 10.0), \
        (probe.states[-1].refused_commands, sent)
    assert probe.states[-1].refused_commands == sent
    assert finite(probe.states)
    stop_in_order(nodes, "plant", "recorder")
    log = nodes.log("plant")
    refusals = [line for line in log.splitlines() if "PWM command refused" in line]
    for word in ("on_time", "pwm_period", "actuator", "ahead", "stale", "out of order"):
        assert any(word in line for line in refusals), (word, refusals)
    # Rate-limited: one line per kind every 2 s, however many came (160 here in ~2 s).
    assert len(refusals) <= 8 * 3, len(refusals)
    samples, reports = published(log)
    from cvt_sim.bag import bag_counts

    counts = bag_counts(tmp_path / "bad")
    assert counts["/cvt/state"] == samples and counts["/cvt/cycle"] == reports


def test_bad_setpoints_keep_the_last_valid_one(nodes: Nodes, probe: Probe) -> None:
    commands: list[Any] = []
    probe.node.create_subscription(PwmCommand, "/cvt/pwm_cmd", commands.append, COMMAND_QOS)
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    assert _driven(probe, 600.0, 5)
    first = len(commands)
    end = time.monotonic() + 2.0
    for v in [float("nan"), float("inf"), -float("inf"), 1e6, -13000.0] * 100:
        probe.setpoint_pub.publish(Float64(data=v))
        rclpy.spin_once(probe.node, timeout_sec=0.002)
        if time.monotonic() > end:
            break
    probe.spin_until(lambda: False, 0.5)
    later = commands[first:]
    assert len(later) >= 10 and all(c.torque_reference == 600.0 for c in later), \
        {c.torque_reference for c in later}
    assert finite(probe.states)
    lines = [line for line in nodes.log("controller").splitlines() if "torque setpoint" in line]
    assert lines and all("max_spring_torque" in line and "keeping 600" in line for line in lines), lines
    assert len(lines) <= 3  # rate-limited


def test_bad_parameter_files_fail_clearly(tmp_path: Path) -> None:
    cases = {
        "sprng_rate: 900.0": "unknown parameter 'sprng_rate' (did you mean 'spring_rate'?)",   # misspelt field
        "spring_rate: stiff": "spring_rate",                                                    # mistyped
        "damping_rate: -1.0": "damping_rate",                                                   # out of range
        "spring_rate: 0.0": "spring_rate = 0.0 is out of range: allowed (0.0, inf]",            # model range
        "fault_drop_probability: 2.0": "fault_drop_probability = 2.0 is out of range: allowed [0.0, 1.0]",
    }
    for body, expected in cases.items():
        f = tmp_path / "p.yaml"
        f.write_text(f"plant:\n  ros__parameters:\n    {body}\n")
        r = subprocess.run([exe("plant"), "--ros-args", "--params-file", str(f)], capture_output=True, text=True,
                           timeout=30)
        assert r.returncode == 2 and expected in r.stderr, (body, r.returncode, r.stderr[-500:])


def test_controller_killed_and_restarted_resumes_tracking(nodes: Nodes, probe: Probe,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)  # it kills a node: see Nodes.kill
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    assert _driven(probe, 600.0, 10)
    nodes.kill("controller")
    assert probe.spin_until(lambda: probe.states[-1].watchdog_active, 10.0)
    since = len(probe.cycles)
    nodes.start("controller")
    assert _driven(probe, 600.0, 10, since=since), "tracking did not resume after the restart"
    assert not probe.states[-1].watchdog_active
    stop_in_order(nodes, "plant")
    assert "watchdog: commands are back" in nodes.log("plant")


def test_one_commander_at_a_time(nodes: Nodes, probe: Probe) -> None:
    """A second controller is refused while the first holds the claim; it takes over when the first goes."""
    from std_srvs.srv import Trigger

    nodes.start("controller")
    # A watchdog time of 2 s, not 0.15: on one loaded core the first controller can be starved
    # that long, and its claim would then pass on by design. Going away passes it at once.
    nodes.start("plant", "-p", "publish_rate_hz:=100.0", "-p", "command_timeout_periods:=40")
    assert _driven(probe, 600.0, 10)
    other = probe.node.create_publisher(Float64, "/cvt/setpoint_b", COMMAND_QOS)
    nodes.start("controller", "-r", "__node:=controller_b", "-r", "/cvt/torque_setpoint:=/cvt/setpoint_b",
                key="controller_b")

    def both(ref_a: float = 600.0) -> None:
        probe.publish_setpoint(ref_a)
        other.publish(Float64(data=-300.0))

    if not GID_IN_MESSAGE_INFO:  # Jazzy: no claim, but a plant that says so
        assert probe.spin_until(lambda: both() or NO_CLAIM_WARNING in nodes.log("plant"), 30.0), \
            nodes.log("plant")[-2000:]
        return
    since = len(probe.cycles)
    t0 = time.monotonic()
    assert probe.spin_until(lambda: both() or (probe.states and probe.states[-1].foreign_commands >= 20), 60.0)
    assert all(c.torque_reference == 600.0 for c in probe.cycles[since:]), "the second controller got through"
    lines = nodes.log("plant").count("holds the command claim")
    assert 1 <= lines <= 2 + (time.monotonic() - t0) / 2.0, "one line per 2 s at most"
    assert "/controller holds the command claim" in nodes.log("plant")
    # The first one goes: the claim passes to the second, whose commands now drive.
    stop_in_order(nodes, "controller")
    since = len(probe.cycles)
    assert probe.spin_until(lambda: both() or sum(c.torque_reference == -300.0 for c in probe.cycles[since:]) >= 5,
                            30.0), nodes.log("plant")[-2000:]
    assert "command claim passed: /controller_b commands the plant" in nodes.log("plant")
    refused = probe.states[-1].foreign_commands
    assert probe.spin_until(lambda: both() and False, 1.0) is False
    assert probe.states[-1].foreign_commands == refused, "nobody else is commanding"
    # Released, the next command's publisher (the same one) takes it anew.
    client = probe.node.create_client(Trigger, "/cvt/release_command_claim")
    assert client.wait_for_service(timeout_sec=10.0)
    assert probe.call(client, Trigger.Request()).success
    assert probe.spin_until(lambda: both() or "command claim taken: /controller_b" in nodes.log("plant"), 10.0)
    stop_in_order(nodes, "controller_b", "plant")


def test_plant_restarted_the_controller_resynchronises(nodes: Nodes, probe: Probe) -> None:
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    assert _driven(probe, 600.0, 10)
    stop_in_order(nodes, "plant")
    probe.spin_until(lambda: False, 0.5)
    since = len(probe.cycles)
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    assert _driven(probe, 600.0, 10, since=since), nodes.log("controller")[-1500:]
    stop_in_order(nodes, "plant", "controller")  # its log is complete once it has exited
    assert "resynchronising" in nodes.log("controller")


FLOOD = """
import sys, time, rclpy
from rclpy.node import Node
from std_msgs.msg import Float64
from cvt_sim.nodes.qos import COMMAND_QOS
rclpy.init()
n = Node("setpoint_flood")
pub = n.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
while pub.get_subscription_count() == 0:
    time.sleep(0.01)
seconds = float(sys.argv[1])
print("flooding", flush=True)
start = time.monotonic()
count = 0
msg = Float64(data=600.0)
while time.monotonic() - start < seconds:
    for _ in range(10):  # 10 per millisecond: 10 kHz, in bursts (a busy-wait would take a core)
        pub.publish(msg)
    count += 10
    delay = start + count / 10000.0 - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print(count / (time.monotonic() - start))
"""


def test_setpoint_flood_at_10_khz_does_not_hold_the_loop_back(nodes: Nodes, probe: Probe,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    # Over UDP (plant, controller, flooder). Over Fast DDS's shared-memory transport
    # the flood at times stalls delivery on the control path for 250-350 ms, in
    # either direction, about 3.7 s into the run. The plant published on time and
    # the controller answered at once: the delay was in delivery.
    over_udp(monkeypatch)
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=200.0")
    assert _driven(probe, 600.0, 5)
    flood = subprocess.Popen([sys.executable, "-c", FLOOD, "4"], stdout=subprocess.PIPE, text=True,
                             env=os.environ)
    try:
        # Measured from the first flooded message: the flooder's own start-up (imports,
        # discovery on a 2-core machine) is not the flood.
        assert flood.stdout is not None and flood.stdout.readline().strip() == "flooding"
        probe.spin_until(lambda: False, 0.1)
        before = probe.states[-1]
        since = len(probe.cycles)
        probe.spin_until(lambda: flood.poll() is not None, 30.0)
        out = flood.communicate(timeout=10)[0]
    finally:
        if flood.poll() is None:
            flood.kill()
    assert flood.returncode == 0
    rate = float(out.split()[-1])
    probe.spin_until(lambda: False, 0.3)
    after = probe.states[-1]
    during = probe.cycles[since:]
    # The flooder paces itself at 10 kHz; on one busy core over UDP it managed 3.1-6.7 kHz, as fast
    # as that machine lets it. Any of these is a flood: the setpoint node publishes at most 1 kHz
    # (20 Hz by default), the plant here runs 200 Hz samples and 20 Hz periods.
    assert rate > 1000, f"{rate:.0f} Hz is no flood: the setpoint node itself may publish at 1 kHz"
    assert len(during) >= 70  # 4 s of 50 ms periods, each one reported
    # Every period on the setpoint, or released by the watchdog: nothing else.
    released = [c for c in during if c.torque_reference != 600.0]
    assert all(c.torque_reference == 0.0 and c.actuator == 0 for c in released), \
        [(c.period_index, c.torque_reference, c.actuator) for c in released]
    # Not held back: no watchdog trip, and commands on time in nine periods of ten or more
    # (a loop held back would miss most boundaries). Late samples are the machine's speed,
    # not asserted: on one core over UDP, whose every message costs more CPU than shared
    # memory's, the flood alone made 4 to 171 of the 800 samples late in repeated runs.
    held_back = after.watchdog_trips > before.watchdog_trips \
        or after.late_commands - before.late_commands > 0.1 * len(during)
    if held_back:
        # Unless the machine cannot hold even the plant's own rate beside the flood: one core
        # for plant, controller, flooder and this probe, slowed further by a CPU hog on the
        # core beside it, was held back in 6 runs of 6, the plant itself 0.1-5 s behind.
        # Then the plant says so, and the loop is back on its setpoint once the flood is over.
        assert "overload: this machine cannot hold" in nodes.log("plant"), \
            (nodes.log("plant")[-1500:], nodes.log("controller")[-1500:])
        n0 = len(probe.cycles)
        assert probe.spin_until(lambda: len(probe.cycles) >= n0 + 10 and not probe.states[-1].watchdog_active
                                and all(c.torque_reference == 600.0 for c in probe.cycles[-5:]), 20.0)


def test_recorder_out_of_disk_space_says_so_and_exits_nonzero(nodes: Nodes, probe: Probe, tmp_path: Path) -> None:
    small = tmp_path / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(small)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs CAP_SYS_ADMIN) to fill a disk")
    try:
        nodes.start("recorder", "-p", f"bag_directory:={small}", "-p", "name:=full")
        nodes.start("plant", "-p", "realtime_min_subscribers:=2")
        rec = nodes.procs["recorder"]
        assert probe.spin_until(lambda: rec.poll() is not None, 60.0), "the recorder never noticed the full disk"
        assert rec.returncode != 0
        nodes.procs.pop("recorder")
        log = nodes.log("recorder")
        assert "No space left on device" in log and "closing what was recorded" in log, log[-2000:]
        n = 0
        with (small / "full" / "full_0.mcap").open("rb") as f:
            try:
                for r in StreamReader(f, emit_chunks=False).records:
                    n += type(r).__name__ == "Message"
            except Exception:  # the torn tail
                pass
        assert n > 1000  # what fitted stays readable
    finally:
        nodes.close()
        subprocess.run(["umount", "-l", str(small)], capture_output=True)


def _faulty_lockstep(nodes: Nodes, name: str) -> tuple[list[Any], list[Any]]:
    probe = Probe(name)
    try:
        nodes.start("controller", "-p", "use_sim_time:=true")
        assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
        probe.publish_setpoint(600.0, 0.5)
        # Paced at twice real time: the Python probe then keeps up on a loaded machine;
        # as fast as possible it can fall more than its reader's depth behind and lose samples.
        nodes.start("plant", "-p", "clock_mode:=lockstep", "-p", "publish_rate_hz:=200.0",
                    "-p", "real_time_factor:=2.0",
                    "-p", "lockstep_min_subscribers:=2", "-p", "fault_angle_noise:=0.001",
                    "-p", "fault_speed_noise:=0.01", "-p", "fault_encoder_counts:=4096",
                    "-p", "fault_drop_probability:=0.3", "-p", "fault_command_delay:=0.1", "-p", "fault_seed:=7")
        assert probe.spin_until(lambda: probe.first_complete(400, 5_000_000, 40) is not None, 60.0), (
            len(probe.states), len(probe.cycles), nodes.log("plant")[-1000:])
        got = probe.first_complete(400, 5_000_000, 40)
        assert got is not None
    finally:
        codes = nodes.close()
        probe.close()
    assert all(c == 0 for c in codes.values()), codes
    return got


def test_injected_faults_repeat_with_the_seed(nodes: Nodes, ros: None) -> None:
    sa, ca = _faulty_lockstep(nodes, "probe_faults_a")
    sb, _ = _faulty_lockstep(nodes, "probe_faults_b")

    def key(s: Any) -> tuple[float, ...]:
        # The measured (noisy, quantized) values; the dropped count is left out: it
        # counts commands as they arrive, which is not tied to a sample.
        return (s.flywheel_angle, s.spring_input_angle, s.output_angle, s.flywheel_speed, s.output_speed,
                s.spring_torque)
    a = {(s.header.stamp.sec, s.header.stamp.nanosec): key(s) for s in sa}
    b = {(s.header.stamp.sec, s.header.stamp.nanosec): key(s) for s in sb}
    common = set(a) & set(b)
    differ = sorted(k for k in common if a[k] != b[k])
    assert len(common) == 400 and not differ, (len(common), differ[:3], [(a[k], b[k]) for k in differ[:2]])
    # Encoder quantization: every published angle is a whole number of counts.
    step = 2 * math.pi / 4096
    angles = np.array([[s.flywheel_angle, s.spring_input_angle, s.output_angle] for s in sa])
    assert np.allclose(angles / step, np.round(angles / step), atol=1e-6)
    assert sa[-1].dropped_commands > 0
    # Delay 0.1 s = 2 periods: periods 1 and 2 still run without a command.
    assert [c.actuator for c in ca[:3]] == [0, 0, 0] and any(c.actuator == 1 for c in ca[3:])


def test_a_lockstep_command_waits_until_every_reader_in_the_graph_is_matched(nodes: Nodes, probe: Probe) -> None:
    """On simulated time a command goes out once every /cvt/pwm_cmd reader the graph shows is matched.

    A recorder's reader matched first must not stand for the plant's: a command
    published before the plant's reader matched is lost to it, and the lockstep
    plant would wait for it for ever. Here the second reader asks for a
    durability the controller's writer does not offer, so it never matches: the
    command is held MATCH_WAIT (2 s), then sent to the others with a warning.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cvt_sim.nodes.qos import STREAM_QOS
    from cvt_sim.nodes.topics import PERIOD_STATE
    from cvt_sim_interfaces.msg import PlantState

    got: list[float] = []
    probe.node.create_subscription(PwmCommand, "/cvt/pwm_cmd", lambda m: got.append(time.monotonic()), COMMAND_QOS)
    never = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
    probe.node.create_subscription(PwmCommand, "/cvt/pwm_cmd", lambda m: None, never)
    state = probe.node.create_publisher(PlantState, PERIOD_STATE, STREAM_QOS)  # as the plant, to the controller
    nodes.start("controller", "-p", "use_sim_time:=true")
    assert probe.spin_until(lambda: state.get_subscription_count() > 0
                            and probe.setpoint_pub.get_subscription_count() > 0, 20.0), nodes.log("controller")
    probe.publish_setpoint(600.0, 0.5)
    msg = PlantState()
    msg.header.stamp = stamp_from_ns(1_000_000_000)
    sent = time.monotonic()
    state.publish(msg)
    assert probe.spin_until(lambda: bool(got), 20.0), nodes.log("controller")
    assert got[0] - sent >= 1.5, (got[0] - sent, nodes.log("controller"))
    assert re.search(r"1 of its readers not matched to this writer after 2 s", nodes.log("controller"))
