"""/cvt/sim_control on a lockstep plant: pause, step N periods, run until a time, run; refused in real time."""

from __future__ import annotations

from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe, over_udp, start_lockstep_loop  # noqa: E402

from cvt_sim_interfaces.msg import PlantState  # noqa: E402
from cvt_sim_interfaces.srv import SimControl  # noqa: E402


def _request(probe: Probe, client: Any, command: int, periods: int = 0, time: float = 0.0) -> Any:
    return probe.call(client, SimControl.Request(command=command, periods=periods, time=time))


def _still(probe: Probe, seconds: float = 1.0) -> int:
    """Cycles received after ``seconds`` of wall time with nothing expected to run."""
    probe.spin_until(lambda: False, seconds)
    return len(probe.cycles)


def test_lockstep_time_pauses_steps_and_runs_until_a_time(nodes: Nodes, probe: Probe,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # Over UDP, as the next test: over shared memory, repeated runs on one core went silent.
    # 2 of 14 real-time runs got no response to any request (the plant's callback never
    # ran), 1 of 14 lockstep runs had controller and probe receive nothing after the first
    # period: a plant started right after the module's previous one, with the probe alive
    # across both.
    over_udp(monkeypatch)
    start_lockstep_loop(nodes, probe)
    client = probe.node.create_client(SimControl, "/cvt/sim_control")
    assert client.wait_for_service(timeout_sec=10.0)
    assert probe.spin_until(lambda: len(probe.cycles) >= 5, 30.0)
    r = _request(probe, client, SimControl.Request.PAUSE)
    assert r.success and r.state == "paused", r.message
    settled = _still(probe)
    assert _still(probe) == settled, "simulated time moved while paused"
    # PlantState says what the samples ran under (a pause shows in no sample: none go out).
    assert probe.states[0].sim_state == PlantState.SIM_RUNNING and probe.states[0].lifecycle_state == 3
    # Step 7 periods: exactly 7 more reports, then still.
    r = _request(probe, client, SimControl.Request.STEP, periods=7)
    assert r.success and r.state == "stepping", r.message
    assert probe.spin_until(lambda: len(probe.cycles) >= settled + 7, 20.0)
    assert _still(probe) == settled + 7
    assert probe.states[-1].sim_state == PlantState.SIM_STEPPING
    # Run until a time: it stops at the first period boundary at or past it.
    end = probe.cycles[-1].period_start + probe.cycles[-1].period
    target = end + 0.5
    r = _request(probe, client, SimControl.Request.RUN_UNTIL, time=target)
    assert r.success and r.state == "running_until", r.message
    assert probe.spin_until(lambda: probe.cycles[-1].period_start + probe.cycles[-1].period >= target - 1e-9, 20.0)
    n = _still(probe)
    last = probe.cycles[-1]
    assert n == len(probe.cycles) and last.period_start < target <= last.period_start + last.period + 1e-9
    assert probe.states[-1].sim_state == PlantState.SIM_RUNNING_UNTIL
    # Bad requests are refused with the field named; run resumes.
    r = _request(probe, client, SimControl.Request.STEP, periods=0)
    assert not r.success and "periods = 0" in r.message
    r = _request(probe, client, SimControl.Request.RUN)
    assert r.success and r.state == "running"
    assert probe.spin_until(lambda: len(probe.cycles) >= n + 10, 20.0)


def test_real_time_refuses_simulated_time_control(nodes: Nodes, probe: Probe,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)
    nodes.start("plant", "-p", "publish_rate_hz:=50.0")
    client = probe.node.create_client(SimControl, "/cvt/sim_control")
    assert client.wait_for_service(timeout_sec=10.0)
    r = _request(probe, client, SimControl.Request.PAUSE)
    assert not r.success and "lockstep" in r.message
