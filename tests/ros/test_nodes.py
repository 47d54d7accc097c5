"""The real executables as separate processes, checked on what crosses the wire.

Runs on the private ROS_DOMAIN_ID that launch_scripts/test sets; discovery is
confined to this host. Every process is started in its own process group and
must exit 0 on SIGINT; none may be left behind.
"""

from __future__ import annotations

import subprocess
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe, exe, over_udp, start_lockstep_loop
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from cvt_sim.nodes.controller import GUARD_FACTOR, GUARD_SPARED, GUARD_WINDOW, answer_time, solve_guard
from cvt_sim.wire.convert import stamp_ns


def _driven_periods(probe: Probe, ref: float, n: int, timeout: float = 40.0) -> list[Any]:
    """Keep the setpoint up until n periods have run with commands aimed at it.

    Discovery between plant and controller takes 0.1 s or ~3 s here; until
    then the plant's watchdog keeps the switches released.
    """
    def enough() -> bool:
        probe.publish_setpoint(ref)
        return sum(c.torque_reference == ref for c in probe.cycles) >= n
    assert probe.spin_until(enough, timeout), [c.torque_reference for c in probe.cycles][-20:]
    first = next(i for i, c in enumerate(probe.cycles) if c.torque_reference == ref)
    return probe.cycles[first:]


def _from_rest(probe: Probe, ref: float, n: int, timeout: float = 30.0) -> list[Any]:
    """Close the loop, reset the plant to rest (/cvt/reset), return n driven periods from there.

    Until the controller's first command arrives (discovery: 0.1-3 s here) the
    plant idles and its output rolls back under the load torque; the reset
    starts the run from the paper's initial state with the loop already closed.
    """
    from std_srvs.srv import Trigger

    _driven_periods(probe, ref, 3)
    client = probe.node.create_client(Trigger, "/cvt/reset")
    assert client.wait_for_service(timeout_sec=10.0)
    assert probe.call(client, Trigger.Request()).success  # a repeated reset: after_reset() takes the last

    def after_reset() -> list[Any]:
        zero = [i for i, c in enumerate(probe.cycles) if c.period_index == 0]
        return [c for c in probe.cycles[zero[-1]:] if c.torque_reference == ref] if zero else []

    def enough() -> bool:
        probe.publish_setpoint(ref)
        return len(after_reset()) >= n
    assert probe.spin_until(enough, timeout), [c.period_index for c in probe.cycles][-20:]
    return after_reset()


def _wait_subscribers(probe: Probe, timeout: float = 10.0) -> None:
    assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, timeout), \
        "the controller never subscribed to /cvt/torque_setpoint"


def test_spring_torque_follows_the_setpoint(nodes: Nodes, probe: Probe) -> None:
    # Standstill hold at the paper's 600 N*m load: the threshold rule tops the spring up each period.
    nodes.start("controller")
    _wait_subscribers(probe)
    probe.publish_setpoint(600.0, 0.3)
    nodes.start("plant", "-p", "publish_rate_hz:=200.0")
    driven = _from_rest(probe, 600.0, 40)
    steady = driven[10:40]  # after the first pulses wound the spring up
    assert all(c.torque_reference == 600.0 for c in steady), [c.torque_reference for c in steady]
    mean = sum(c.integral_torque for c in steady) / sum(c.period for c in steady)
    # The rule switches off at +1 % and the held spring then swings within the
    # period (the paper's Fig. 5); the model alone, from the same rest state and
    # with exact timing, gives 601.8 N*m over these periods. 2 % leaves room for a
    # period whose command came late, never for a loop that does not track.
    assert abs(mean - 600.0) <= 0.02 * 600.0, (mean, [(c.period_index, c.actuator, round(c.on_time * 1e6),
                                                       round(c.integral_torque / c.period)) for c in driven[:40]])
    assert all(np.isfinite([c.tracking_error for c in probe.cycles]))
    # Stamps are exact simulated times on the 200 Hz grid (the last 2 s: after the reset).
    stamps = np.array([s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec for s in probe.states[-400:]])
    assert np.all(np.diff(stamps) == 5_000_000), np.unique(np.diff(stamps))


def _model_hold_error(periods: int, skip: int) -> float:
    """Mean per-period L2 error of the paper's threshold rule holding 600 N*m, model only."""
    from cvt_sim.model import Actuator, Parameters, Plant, PwmCommand, threshold_on_time

    plant = Plant(Parameters())
    errors = []
    for _ in range(periods):
        on = threshold_on_time(plant, 600.0, period=0.05)
        errors.append(plant.run_periods([PwmCommand(Actuator.CLUTCH, on, 0.05, 600.0)]).periods[0].tracking_error)
    return float(np.mean(errors[skip:]))


def test_optimal_strategy_beats_the_threshold_rule(nodes: Nodes, probe: Probe) -> None:
    # The paper's Optimization I solved online each period from the measured state. In lockstep,
    # where every command runs on its own boundary: in real time a machine too slow to answer
    # within the period runs commands a period late (counted in late_commands), and what that
    # measures is the machine, not the strategy.
    start_lockstep_loop(nodes, probe, 600.0, controller=("-p", "strategy:=optimal"))
    assert probe.spin_until(lambda: sum(c.torque_reference == 600.0 for c in probe.cycles) >= 40, 60.0), \
        nodes.log("plant")[-2000:]
    cycles = sorted(probe.cycles, key=lambda c: c.period_index)
    assert [c.period_index for c in cycles] == list(range(len(cycles))), "every period reported, in order"
    driven = [c for c in cycles if c.torque_reference == 600.0]
    assert driven[0].period_index <= 1, "the loop closed from the first boundary"
    steady = driven[10:40]
    mean = sum(c.integral_torque for c in steady) / sum(c.period for c in steady)
    # Each period's on-time minimises the predicted error from a measured state the
    # model reproduces exactly: the mean sits on the reference (model alone: 599.99).
    assert abs(mean - 600.0) <= 0.02 * 600.0, (mean, [(c.period_index, round(c.on_time * 1e6),
                                                       round(c.mean_torque)) for c in driven[:40]])
    error = float(np.mean([c.tracking_error for c in steady]))
    # The model alone gives 0.50 (optimal) against 0.67 N*m*s^0.5 (threshold).
    assert error < 0.9 * _model_hold_error(40, 10), error
    assert all(c.actuator == 1 for c in steady)  # the clutch


def test_optimal_strategy_in_real_time_holds_the_setpoint_when_its_commands_are_on_time(
        nodes: Nodes, probe: Probe) -> None:
    nodes.start("controller", "-p", "strategy:=optimal")
    _wait_subscribers(probe)
    probe.publish_setpoint(600.0, 0.3)
    nodes.start("plant", "-p", "publish_rate_hz:=200.0")
    driven = _from_rest(probe, 600.0, 40)
    steady = driven[10:40]
    assert all(c.actuator == 1 and np.isfinite(c.integral_torque) for c in steady)  # the clutch
    # The plant's count of commands that missed their boundary, from the reset to the window's end.
    states = probe.states
    reset = max(i for i, s in enumerate(states) if s.period_index == 0 and (i == 0 or states[i - 1].period_index > 0))
    after = [s for s in states[reset:] if s.period_index <= steady[-1].period_index]
    late = after[-1].late_commands - after[0].late_commands
    mean = sum(c.integral_torque for c in steady) / sum(c.period for c in steady)
    if late:
        # A machine too slow to answer within the period: a command runs a period late, and
        # the rule (no on-time above the reference) coasts down from the overshoot through the
        # damper. That measures the machine; the strategy is measured in lockstep (test above).
        pytest.skip(f"{late} commands missed their boundary on this machine (mean {mean:.1f} N*m)")
    # Every command on its boundary: the real-time loop is the lockstep one.
    assert abs(mean - 600.0) <= 0.02 * 600.0, (mean, [(c.period_index, round(c.on_time * 1e6),
                                                       round(c.mean_torque)) for c in driven[:40]])


def test_watchdog_fires_when_the_controller_dies(nodes: Nodes, probe: Probe,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)  # it kills a node: see Nodes.kill
    nodes.start("controller")
    _wait_subscribers(probe)
    probe.publish_setpoint(600.0, 0.3)
    nodes.start("plant", "-p", "publish_rate_hz:=100.0", "-p", "command_timeout_periods:=3")
    _driven_periods(probe, 600.0, 10)
    assert not probe.states[-1].watchdog_active
    trips_before = probe.states[-1].watchdog_trips
    seen = len(probe.states)
    # Measured on the plant's stamps (its start on the system clock plus simulated
    # time), not by what this probe had received: on a loaded machine it lags.
    killed_ns = time.time_ns()
    nodes.kill("controller")
    assert probe.spin_until(lambda: bool(probe.states) and probe.states[-1].watchdog_active, 10.0)
    released = next(st for st in probe.states[seen:] if st.watchdog_active)
    # Released within its timeout after the last command: at most 3 periods plus the one running.
    period = probe.cycles[-1].period
    assert (stamp_ns(released) - killed_ns) / 1e9 <= 4 * period + 0.02, (stamp_ns(released) - killed_ns) / 1e9
    assert probe.states[-1].watchdog_trips == trips_before + 1
    probe.states.clear()
    probe.spin_until(lambda: len(probe.states) > 20, 5.0)
    assert all(s.mode not in (0, 3) for s in probe.states)  # neither ENGAGED nor BRAKED any more
    assert "watchdog: no command" in nodes.log("plant")


def test_invalid_parameter_change_is_refused(nodes: Nodes, probe: Probe) -> None:
    nodes.start("plant", "-p", "publish_rate_hz:=50.0")
    client = probe.node.create_client(SetParameters, "/plant/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0)

    def set_param(name: str, value: float) -> Any:
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return probe.call(client, req).results[0]

    bad = set_param("spring_rate", -5.0)  # refused by the descriptor's range (rclpy's message)
    assert not bad.successful and "spring_rate" in bad.reason and "range" in bad.reason
    bad = set_param("spring_rate", 0.0)  # inside the descriptor's closed range, refused by the model
    assert not bad.successful and "spring_rate = 0.0 is out of range: allowed (0.0, inf]" in bad.reason
    bad = set_param("damping_rate", float("nan"))
    assert not bad.successful and "damping_rate" in bad.reason
    good = set_param("load_torque", 450.0)
    assert good.successful
    assert probe.spin_until(lambda: bool(probe.states) and probe.states[-1].load_torque == 450.0, 5.0)


def _lockstep_run(nodes: Nodes, name: str, periods: int) -> np.ndarray:
    probe = Probe(name)  # fresh subscriptions: nothing queued from an earlier run
    nodes.start("controller", "-p", "use_sim_time:=true")
    _wait_subscribers(probe)
    probe.publish_setpoint(600.0, 0.5)
    # Paced at twice real time so that the Python probe keeps up (it has no say in lockstep).
    nodes.start("plant", "-p", "clock_mode:=lockstep", "-p", "publish_rate_hz:=100.0",
                "-p", "real_time_factor:=2.0", "-p", "lockstep_min_subscribers:=2")  # the controller and this probe
    # Reports and samples are separate topics: wait for both, in full.
    ok = probe.spin_until(lambda: probe.first_complete(periods * 5, 10_000_000, periods) is not None, 60.0)
    assert ok, f"{len(probe.cycles)} periods: " + nodes.log("plant")[-800:] + nodes.log("controller")[-800:]
    codes = nodes.close()
    assert all(c == 0 for c in codes.values()), codes
    got = probe.first_complete(periods * 5, 10_000_000, periods)
    assert got is not None
    rows = [(s.header.stamp.sec, s.header.stamp.nanosec, s.mode, s.flywheel_speed, s.output_speed,
             s.spring_torque, s.deflection) for s in got[0]]
    probe.close()
    return np.array(rows, dtype=float)


def test_two_lockstep_runs_are_identical(nodes: Nodes, ros: None) -> None:
    a = _lockstep_run(nodes, "probe_lockstep_a", 30)
    b = _lockstep_run(nodes, "probe_lockstep_b", 30)
    # Both hold the first 150 samples, every one: they must agree bit for bit.
    assert np.array_equal(a, b)
    assert np.max(a[:, 5]) > 500.0  # the controller did drive the spring


def test_bad_startup_parameters_fail_clearly(tmp_path: Path) -> None:
    r = subprocess.run([exe("plant"), "--ros-args", "-p", "clock_mode:=sundial"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode != 0 and "clock_mode = 'sundial' is not allowed" in (r.stdout + r.stderr)


def _predictive_run(nodes: Nodes, name: str) -> tuple[list[Any], list[Any], str]:
    """A moving car (road load) and a sine setpoint with its preview, predictive, lockstep, to 1.5 s."""
    from ament_index_python.packages import get_package_share_directory

    road = str(Path(get_package_share_directory("cvt_sim")) / "config" / "road_load.yaml")
    probe = Probe(name)
    sim = ("-p", "use_sim_time:=true")
    nodes.start("setpoint", "--params-file", road, *sim, "-p", "profile:=sine", "-p", "offset:=400.0",
                "-p", "amplitude:=200.0", "-p", "frequency:=1.0", "-p", "publish_rate_hz:=100.0")
    nodes.start("controller", "--params-file", road, *sim, "-p", "strategy:=predictive", "-p", "min_dwell:=1e-4")
    _wait_subscribers(probe)
    nodes.start("plant", "--params-file", road, "-p", "clock_mode:=lockstep", "-p", "publish_rate_hz:=1000.0",
                "-p", "lockstep_min_subscribers:=2", "-p", "lockstep_min_clock_subscribers:=2")  # controller,
    # this probe; the setpoint node reads /clock (and the plant's parameters), not the state
    ok = probe.spin_until(lambda: bool(probe.cycles) and probe.cycles[-1].period_start > 1.5, 90.0)
    assert ok, nodes.log("plant")[-800:] + nodes.log("controller")[-800:]
    codes = nodes.close()
    assert all(c == 0 for c in codes.values()), codes
    # Closed now: a reader of /cvt/state left standing would count among the next run's readers.
    probe.close()
    return probe.cycles, probe.states, nodes.log("controller")  # its summary: written as it stopped


def test_predictive_strategy_in_lockstep_adapts_its_period_and_keeps_its_limits(nodes: Nodes, ros: None) -> None:
    # The predictive controller shortens the period as the output speeds up, and
    # every on-time is 0 or at least the dwell.
    cycles, states, log = _predictive_run(nodes, "probe_predictive")
    driven = [c for c in cycles if c.actuator != 0]
    assert driven and all(c.on_time == 0.0 or c.on_time >= 1e-4 - 1e-15 for c in driven)
    assert min(c.period for c in driven) < 0.05 <= max(c.period for c in cycles) + 1e-12
    assert all(0.01 - 1e-12 <= c.period <= 0.05 + 1e-12 for c in driven)
    # The preview was used, and the spring torque followed the sine within 15 % of its
    # 400 N*m swing (the threshold rule at 20 Hz: about 80 N*m RMS).
    assert "with a preview" in log and " 0 with a preview" not in log, log[-600:]
    late = [c for c in driven if c.period_start > 0.5]
    assert np.mean([c.rms_error for c in late]) < 60.0, [round(c.rms_error) for c in late]
    assert np.all(np.isfinite([s.spring_torque for s in states]))
    assert states[-1].vehicle_speed > 0.0 and 0.0 < states[-1].flywheel_state_of_charge < 1.0
    # A second run, its previews arriving whenever its scheduling let them, is the
    # same bit for bit: the commands and the references they aimed at.
    again, _, _ = _predictive_run(nodes, "probe_predictive_again")
    row = lambda c: (c.period_index, c.period_start, c.period, c.actuator, c.on_time, c.torque_reference, c.mean_torque)
    first = [row(c) for c in cycles if c.period_start <= 1.5]
    second = [row(c) for c in again if c.period_start <= 1.5]
    assert len(first) > 40 and first == second, next(
        (i, a, b) for i, (a, b) in enumerate(zip(first, second, strict=False)) if a != b) if first != second else None


@pytest.mark.parametrize("args, text", [
    (("-p", "strategy:=clairvoyant"), "strategy = 'clairvoyant' is not allowed"),
    (("-p", "min_dwell:=-1.0"), "min_dwell = -1.0 is out of range"),
    (("-p", "horizon:=0"), "horizon = 0 is out of range"),
    (("-p", "period_mode:=sometimes"), "period_mode = 'sometimes' is not allowed"),
    (("-p", "min_pwm_period:=0.1", "-p", "max_pwm_period:=0.05"), "max_pwm_period"),
])
def test_bad_controller_parameters_fail_clearly(args: tuple[str, ...], text: str) -> None:
    r = subprocess.run([exe("controller"), "--ros-args", *args], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and text in (r.stdout + r.stderr), r.stdout + r.stderr


def test_setpoint_repeats_its_preview_while_simulated_time_stands_still(nodes: Nodes, ros: None) -> None:
    # A lockstep plant waits for the controller, which may wait for a preview that
    # was published before its reader matched (and so lost). The setpoint node must
    # repeat it for a reader that joins while simulated time stands still.
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    from cvt_sim.nodes.qos import LATEST_QOS
    from cvt_sim_interfaces.msg import TorquePreview

    probe = Probe("probe_preview_repeat")
    clock = probe.node.create_publisher(Clock, "/clock", 10)
    nodes.start("setpoint", "-p", "use_sim_time:=true", "-p", "start_with_plant:=false", "-p", "profile:=sine",
                "-p", "offset:=400.0", "-p", "amplitude:=200.0", "-p", "frequency:=1.0")
    assert probe.spin_until(lambda: clock.get_subscription_count() > 0, 20.0)
    for _ in range(10):  # simulated time 2.0 s, then it stands still
        clock.publish(Clock(clock=Time(sec=2)))
        probe.spin_until(lambda: False, 0.1)
    time.sleep(1.0)
    got: list[Any] = []
    probe.node.create_subscription(TorquePreview, "/cvt/torque_preview", got.append, LATEST_QOS)
    assert probe.spin_until(lambda: bool(got), 5.0), nodes.log("setpoint")[-800:]
    first = got[-1].header.stamp.sec + 1e-9 * got[-1].header.stamp.nanosec
    # From 0.1 s before simulated time 2.0 s, a second ahead: the profile at the present.
    assert first == pytest.approx(1.9, abs=1e-6) and len(got[-1].torque) == round(1.1 / 0.005) + 1
    probe.close()


def test_the_real_time_guard_spares_the_slowest_few_answers() -> None:
    steady = [0.004] * (GUARD_WINDOW - GUARD_SPARED)
    assert solve_guard([]) == 0.0
    # A lone preemption (or two) does not set the period for the next fifty ...
    assert solve_guard([*steady, *[0.040] * GUARD_SPARED]) == pytest.approx(GUARD_FACTOR * 0.004)
    # ... a machine that is slow every few answers does.
    assert solve_guard([*steady[:-1], *[0.040] * (GUARD_SPARED + 1)]) == pytest.approx(GUARD_FACTOR * 0.040)


def test_answer_times_do_not_take_in_an_offset_between_the_plants_clock_and_the_controllers() -> None:
    ms = 1_000_000
    # The plant's clock 80 ms behind this host's (another host, or a clock stepped in the run):
    # every sample seems 80 ms old on arrival. Received 0.2 ms after its instant, answered 3 ms later.
    lags: deque[int] = deque(maxlen=GUARD_WINDOW)
    for k in range(10):
        stamp = k * 10 * ms - 80 * ms
        received = k * 10 * ms + ms // 5
        assert answer_time(received + 3 * ms, stamp, received, lags) == pytest.approx(0.003)
    # One published 2 ms late: its 2 ms count.
    stamp, received = 100 * ms - 80 * ms, 100 * ms + 2 * ms + ms // 5
    assert answer_time(received + 3 * ms, stamp, received, lags) == pytest.approx(0.005)
    # The offset stepped by +40 ms: for at most a guard window, the step counts; then it does not.
    times = [answer_time(k * 10 * ms + ms // 5 + 3 * ms, k * 10 * ms - 120 * ms, k * 10 * ms + ms // 5, lags)
             for k in range(11, 11 + 2 * GUARD_WINDOW)]
    assert times[0] == pytest.approx(0.043)
    assert times[-1] == pytest.approx(0.003)
    # No reception time: from the stamp.
    assert answer_time(50 * ms, 40 * ms, 0, deque()) == pytest.approx(0.010)


def test_a_controller_waiting_for_its_setpoint_holds_the_real_time_plant_until_it_has_one(
        nodes: Nodes, ros: None) -> None:
    # In real time the plant does not wait for answers: a setpoint published before the
    # controller's reader matched its writer is lost, and the run starts without one (a loaded
    # machine's discovery took a second of the demo's launch). wait_for_setpoint holds the
    # plant's clock until the controller has a setpoint.
    probe = Probe("probe_late_setpoint", setpoint_writer=False)
    nodes.start("controller", "-p", "wait_for_setpoint:=true")
    nodes.start("plant", "-p", "publish_rate_hz:=200.0", "-p", "realtime_min_subscribers:=2")
    probe.spin_until(lambda: False, 4.0)
    assert not probe.cycles, "the plant started before the controller had a setpoint"
    probe.add_setpoint_writer()

    def four() -> bool:
        probe.setpoint_pub.publish(Float64(data=600.0))
        return len(probe.cycles) >= 4

    assert probe.spin_until(four, 30.0), nodes.log("plant")[-600:]
    first = sorted(probe.cycles, key=lambda c: c.period_index)[:4]
    assert [c.period_index for c in first] == [0, 1, 2, 3]
    # Period 0 runs before any command; the first commanded one already aims at the setpoint.
    assert first[1].torque_reference == 600.0 and first[1].actuator == 1, [(c.torque_reference, c.actuator)
                                                                          for c in first]
    probe.close()


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_a_reader_that_joins_mid_run_gets_the_streams_nobody_read_before(nodes: Nodes, probe: Probe,
                                                                         clock: str) -> None:
    """The plant skips a per-sample stream without a reader (Streams.read); one that joins
    gets it from the next period on, the same samples the state carries."""
    from sensor_msgs.msg import JointState

    from cvt_sim.nodes.qos import STREAM_QOS

    if clock == "lockstep":
        start_lockstep_loop(nodes, probe)
    else:
        nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    assert probe.spin_until(lambda: len(probe.states) > 30, 30.0), nodes.log("plant")[-2000:]
    joints: list[Any] = []
    torques: list[float] = []
    probe.node.create_subscription(JointState, "/cvt/joint_states", joints.append, STREAM_QOS)
    probe.node.create_subscription(Float64, "/cvt/spring_torque", lambda m: torques.append(m.data), STREAM_QOS)
    assert probe.spin_until(lambda: len(joints) >= 20 and len(torques) >= 20, 30.0), (len(joints), len(torques))
    assert probe.spin_until(lambda: stamp_ns(joints[-1]) in {stamp_ns(s) for s in probe.states}, 10.0)
    states = {stamp_ns(s): s for s in probe.states}
    matched = [(j, states[stamp_ns(j)]) for j in joints if stamp_ns(j) in states]
    assert len(matched) >= 10
    for j, s in matched:
        assert list(j.velocity) == [s.flywheel_speed, s.spring_input_speed, s.output_speed]
    assert all(np.isfinite(torques))


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_the_period_state_is_each_periods_first_state_sample(nodes: Nodes, probe: Probe, clock: str) -> None:
    """/cvt/period_state carries, once a period, the same message as the period's first sample
    on /cvt/state (the controller answers it), also where a parameter change replans the rest
    of a period (real time); a recorder leaves it out by default."""
    from cvt_sim.nodes.qos import STREAM_QOS
    from cvt_sim.nodes.recorder import SETTINGS
    from cvt_sim.nodes.topics import PERIOD_STATE, TopicFilter
    from cvt_sim_interfaces.msg import PlantState

    firsts: list[Any] = []
    probe.node.create_subscription(PlantState, PERIOD_STATE, firsts.append, STREAM_QOS)
    if clock == "lockstep":
        # 200 Hz samples: ten a period at the controller's 50 ms. Three readers of the state: the
        # controller's and both of this probe's (they are counted together).
        start_lockstep_loop(nodes, probe, readers=3)
    else:
        nodes.start("plant", "-p", "publish_rate_hz:=100.0")  # five a period
        client = probe.node.create_client(SetParameters, "/plant/set_parameters")
        assert client.wait_for_service(timeout_sec=10.0)
        assert probe.spin_until(lambda: len(firsts) >= 2, 30.0), nodes.log("plant")[-2000:]
        for j in range(8):  # each replans the period from its last sample (most fall inside a period)
            value = 400.0 + 10.0 * (j % 2)
            req = SetParameters.Request(parameters=[Parameter("load_torque", value=value).to_parameter_msg()])
            assert probe.call(client, req).results[0].successful
            probe.spin_until(lambda: False, 0.013 * (j + 1))
    assert probe.spin_until(lambda: len(firsts) >= 12 and len(probe.states) > 60, 30.0), \
        (len(firsts), len(probe.states), nodes.log("plant")[-2000:])
    done = {s.period_index for s in probe.states if s.period_index < probe.states[-1].period_index}
    by_period: dict[int, list[Any]] = {}
    for s in probe.states:
        by_period.setdefault(s.period_index, []).append(s)
    judged = [f for f in firsts if f.period_index in done]
    assert len(judged) >= 8
    assert len({f.period_index for f in firsts}) == len(firsts), "a period's state went out twice"
    for f in judged:
        first = min(by_period[f.period_index], key=stamp_ns)
        assert len(by_period[f.period_index]) > 1
        assert f == first, (f, first)  # the same message, field for field
    defaults = TopicFilter.from_settings({f.name: f.default for f in SETTINGS})
    assert not defaults.wants(PERIOD_STATE)
    assert defaults.wants("/cvt/state")


def test_a_node_that_exits_leaves_no_shared_memory_behind(nodes: Nodes, probe: Probe) -> None:
    """A clean exit deletes the node's DDS participant, and with it Fast DDS's shared-memory
    segment (/dev/shm/fastdds_<guid>, Fast DDS 2 on Jazzy: fastrtps_<guid>; the per-port
    segments are shared, and not judged)."""
    import os
    import signal

    shm = Path("/dev/shm")

    def segments() -> set[str]:
        return {p.name for prefix in ("fastdds_", "fastrtps_") for p in shm.glob(prefix + "*")
                if not p.name.startswith(prefix + "port")}

    for name in ("plant", "controller"):
        before = segments()
        p = nodes.start(name, "-p", "publish_rate_hz:=100.0") if name == "plant" else nodes.start(name)
        if not probe.spin_until(lambda: bool(segments() - before), 20.0):
            pytest.skip("no Fast DDS shared-memory segment appeared (another transport)")
        probe.spin_until(lambda: False, 1.0)
        nodes.procs.pop(name)
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(timeout=30) == 0, nodes.log(name)[-2000:]
        assert not segments() - before, (name, sorted(segments() - before))


def test_every_sample_after_a_real_time_reset_carries_the_new_time_origin(nodes: Nodes, probe: Probe) -> None:
    """A stamp is the time origin plus the sample's simulated time, and a reset moves the origin.

    With no controller the planner spends most of each period waiting for a command; a
    reset in that wait once let it plan the new run's first period on the old origin: a
    controller took that period for the old run's, and the plant refused its next command
    for a stamp seconds ahead.
    """
    from std_srvs.srv import Trigger

    nodes.start("plant", "-p", "publish_rate_hz:=100.0")
    client = probe.node.create_client(Trigger, "/cvt/reset")
    assert client.wait_for_service(timeout_sec=10.0)
    assert probe.spin_until(lambda: len(probe.states) >= 20, 20.0), nodes.log("plant")[-2000:]

    def origin(s: Any) -> int:
        return stamp_ns(s) - round((s.period_start + s.time_in_period) * 1e9)

    for reset in range(6):
        probe.spin_until(lambda: False, 0.13 + 0.011 * reset)  # resets at several points of a period
        assert probe.call(client, Trigger.Request()).success
        n = len(probe.states)
        assert probe.spin_until(lambda: any(s.period_index >= 2 for s in probe.states[n:]), 10.0)
        # The new run: the samples of period 0 just before its period 1, and on from there.
        after = probe.states[n:]
        first = next(i for i, s in enumerate(after) if s.period_index == 1)
        while first > 0 and after[first - 1].period_index == 0:
            first -= 1
        run = after[first:]
        origins = {origin(s) for s in run}
        assert max(origins) - min(origins) < 1000, (reset, [(s.period_index, origin(s)) for s in run])
