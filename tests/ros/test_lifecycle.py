"""The plant as a managed node, driven through its lifecycle services as a lifecycle manager would."""

from __future__ import annotations

from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from nodes_harness import Nodes, Probe, over_udp, start_lockstep_loop  # noqa: E402

from cvt_sim.wire.convert import Wire, stamp_ns  # noqa: E402
from cvt_sim_interfaces.msg import PwmCommand  # noqa: E402


class Manager:
    """ros2 lifecycle get / set, on /plant."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.get = probe.node.create_client(GetState, "/plant/get_state")
        self.change = probe.node.create_client(ChangeState, "/plant/change_state")
        assert self.get.wait_for_service(timeout_sec=20.0) and self.change.wait_for_service(timeout_sec=20.0)

    def state(self) -> str:
        return str(self.probe.call(self.get, GetState.Request()).current_state.label)

    def set(self, transition: int) -> bool:
        # Not asked again (a transition is not idempotent): one attempt, a long wait.
        r = self.probe.call(self.change, ChangeState.Request(transition=Transition(id=transition)), attempts=1,
                            timeout=30.0)
        return bool(r.success)


TIMEOUT_PERIODS = 5


def _quiet(probe: Probe, seconds: float = 1.0) -> bool:
    """No sample and no period report arrives for ``seconds`` of wall time."""
    n = len(probe.states) + len(probe.cycles)
    probe.spin_until(lambda: False, seconds)
    return len(probe.states) + len(probe.cycles) == n


def _clutch_periods(cycles: list[Any]) -> int:
    """Periods run on a clutch command (the controller's answer to a positive setpoint)."""
    return sum(1 for c in cycles if c.actuator == PwmCommand.ACTUATOR_CLUTCH)


def test_real_time_configure_activate_deactivate_cleanup_shutdown(nodes: Nodes, probe: Probe,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)  # as the other service tests: see test_sim_control.py
    nodes.start("controller")
    assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
    # The watchdog at 5 periods (250 ms): half the inactive phase below, so a reactivation that
    # counted the inactive time would trip at once, and a controller some periods late (a loaded
    # machine, or a command path still being matched over UDP) does not.
    nodes.start("plant", "-p", "autostart:=false", "-p", "publish_rate_hz:=100.0",
                "-p", f"command_timeout_periods:={TIMEOUT_PERIODS}")
    m = Manager(probe)
    assert m.state() == "unconfigured"
    assert probe.node.count_publishers("/cvt/state") == 0, "an unconfigured plant has no publishers"

    assert m.set(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "inactive"
    assert probe.spin_until(lambda: probe.node.count_publishers("/cvt/state") == 1, 10.0)
    assert _quiet(probe), "configured but not active: the clock must not run"

    # The setpoint first: a controller without one sends nothing, and a setpoint that comes
    # only after activation (slow on one core) lets the watchdog trip before the first command.
    probe.publish_setpoint(300.0, 0.2)
    assert m.set(Transition.TRANSITION_ACTIVATE)
    assert m.state() == "active"
    probe.publish_setpoint(300.0, 0.2)
    assert probe.spin_until(lambda: _clutch_periods(probe.cycles) >= 5, 30.0), "active: the controller drives it"

    # Inactive: samples go on (real time follows the wall clock), commands are refused,
    # and from the next period boundary on both switches are released.
    assert m.set(Transition.TRANSITION_DEACTIVATE)
    assert m.state() == "inactive"
    mark = len(probe.cycles)
    assert probe.spin_until(lambda: len(probe.cycles) >= mark + 2 * TIMEOUT_PERIODS, 20.0), \
        "inactive real time keeps publishing"
    released = probe.cycles[mark + 2:]
    assert released and all(c.actuator == PwmCommand.ACTUATOR_NONE for c in released), \
        [(c.actuator, c.on_time) for c in released]
    refused = probe.states[-1].refused_commands
    assert refused > 0, "the controller's commands must be refused while inactive"
    assert not probe.states[-1].watchdog_active, "inactive is not a watchdog trip"
    assert probe.states[-1].lifecycle_state == State.PRIMARY_STATE_INACTIVE
    # Our own reader of the bytes (the demo's monitor, analyze) takes the state as DDS delivers it.
    rec = Wire().state_record(probe.last_raw_state)
    assert rec is not None and int(rec["lifecycle_state"]) == State.PRIMARY_STATE_INACTIVE

    # Only this activation's trips: the first one's first command can be late on a slow machine
    # (a trip there is the watchdog doing its job, not a lifecycle fault).
    trips = probe.states[-1].watchdog_trips
    assert m.set(Transition.TRANSITION_ACTIVATE)
    mark = len(probe.cycles)
    assert probe.spin_until(lambda: _clutch_periods(probe.cycles[mark:]) >= 5, 30.0), "active again: commands taken"
    assert probe.states[-1].watchdog_trips == trips, \
        "the inactive time counted towards the watchdog\n" + nodes.log("plant")[-3000:]
    assert probe.states[-1].lifecycle_state == State.PRIMARY_STATE_ACTIVE

    # Cleanup: stopped and unmade; a second configure starts a fresh plant at period 0.
    assert m.set(Transition.TRANSITION_DEACTIVATE) and m.set(Transition.TRANSITION_CLEANUP)
    assert m.state() == "unconfigured"
    assert probe.spin_until(lambda: probe.node.count_publishers("/cvt/state") == 0, 10.0)
    probe.cycles.clear()
    assert m.set(Transition.TRANSITION_CONFIGURE) and m.set(Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: len(probe.cycles) >= 3, 30.0)
    assert probe.cycles[0].period_index == 0

    assert m.set(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert nodes.procs["plant"].wait(timeout=20.0) == 0, nodes.log("plant")[-2000:]
    assert "[ERROR]" not in nodes.log("plant") and "Traceback" not in nodes.log("plant")


def _trip_after_activation(probe: Probe, trips: int) -> int:
    """Periods from the first active sample to the first sample with ``trips`` watchdog trips."""
    assert probe.spin_until(lambda: bool(probe.states) and probe.states[-1].watchdog_trips >= trips, 30.0), \
        f"no watchdog trip {trips} with no controller"
    states = sorted(probe.states, key=stamp_ns)
    active = next(s.period_index for s in states if s.lifecycle_state == State.PRIMARY_STATE_ACTIVE)
    tripped = next(s.period_index for s in states if s.watchdog_trips >= trips)
    return int(tripped - active)


def test_each_activation_arms_the_watchdog_afresh(nodes: Nodes, probe: Probe,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    # No controller: the watchdog trips, and only from command_timeout_periods after each
    # activation. Counted in simulated periods, so it holds on any machine.
    over_udp(monkeypatch)
    nodes.start("plant", "-p", "autostart:=false", "-p", "publish_rate_hz:=100.0",
                "-p", f"command_timeout_periods:={TIMEOUT_PERIODS}")
    m = Manager(probe)
    assert m.set(Transition.TRANSITION_CONFIGURE) and m.set(Transition.TRANSITION_ACTIVATE)
    assert _trip_after_activation(probe, 1) >= TIMEOUT_PERIODS

    assert m.set(Transition.TRANSITION_DEACTIVATE)
    mark = len(probe.cycles)
    assert probe.spin_until(lambda: len(probe.cycles) >= mark + 2 * TIMEOUT_PERIODS, 20.0)
    assert probe.states[-1].watchdog_trips == 1, "inactive is not a watchdog trip"
    probe.states.clear()
    # Deactivated for twice the watchdog time: counted from before, the trip would come at once.
    assert m.set(Transition.TRANSITION_ACTIVATE)
    assert _trip_after_activation(probe, 2) >= TIMEOUT_PERIODS
    log = nodes.log("plant")
    assert log.count("watchdog: no command") == 2, log[-3000:]


def test_configure_refuses_a_bad_parameter_naming_it_and_stays_unconfigured(nodes: Nodes, probe: Probe,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)
    nodes.start("plant", "-p", "autostart:=false", "-p", "publish_rate_hz:=-5.0")
    m = Manager(probe)
    assert m.state() == "unconfigured"
    assert not m.set(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "unconfigured"
    log = nodes.log("plant")
    assert "configure failed" in log and "publish_rate_hz" in log and "-5" in log, log[-2000:]


def test_lockstep_inactive_holds_simulated_time(nodes: Nodes, probe: Probe,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)
    start_lockstep_loop(nodes, probe)
    m = Manager(probe)
    assert m.state() == "active", "autostart: configured and active at start"
    assert probe.spin_until(lambda: len(probe.cycles) >= 5, 30.0)
    assert m.set(Transition.TRANSITION_DEACTIVATE)
    probe.spin_until(lambda: False, 0.5)  # the period under way finishes
    assert _quiet(probe), "inactive lockstep: simulated time must stand still"
    held = len(probe.cycles)
    assert m.set(Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: len(probe.cycles) >= held + 10, 30.0), "active again: lockstep resumes"
    indices = sorted(c.period_index for c in probe.cycles)
    assert indices == list(range(len(indices))), "no period lost or repeated across deactivation"


DESTROY_SCRIPT = """
import sys, time
import rclpy
from rclpy.node import Node
from cvt_sim.nodes.plant import PlantNode

rclpy.init(args=["--ros-args", "-r", "__node:=plant_destroyed", "-p", "publish_rate_hz:=100.0"])
watcher = Node("destroy_watcher", use_global_arguments=False)
plant = PlantNode()
listed_before = "plant_destroyed" in watcher.get_node_names()
plant.stop()
plant.destroy_node()
end = time.monotonic() + 2.0
while "plant_destroyed" in watcher.get_node_names() and time.monotonic() < end:
    time.sleep(0.05)
listed_after = "plant_destroyed" in watcher.get_node_names()
print(f"listed before {listed_before}, after {listed_after}")
watcher.destroy_node()
rclpy.try_shutdown()
sys.exit(0 if listed_before and not listed_after else 1)
"""


def test_a_destroyed_plant_leaves_the_graph_at_once() -> None:
    """destroy_node lets go of the rcl node then, before rclpy shuts down, not at interpreter exit.

    rclpy's LifecycleNode leaves its state machine, which holds the rcl node, to the
    collector. The node's name stays in the graph for as long as its rcl node lives.
    """
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", DESTROY_SCRIPT], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
