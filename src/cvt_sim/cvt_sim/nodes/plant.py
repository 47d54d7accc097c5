"""``plant``: the emulated switch-mode CVT on ROS 2 topics.

Publishes ``/cvt/joint_states`` (sensor_msgs/JointState), ``/cvt/spring_torque``
(std_msgs/Float64) and ``/cvt/state`` (cvt_sim_interfaces/PlantState) at
``publish_rate_hz``, and ``/cvt/cycle`` (CycleReport) at each period's end;
takes ``/cvt/pwm_cmd`` (PwmCommand) from the next period boundary on; serves
``/cvt/reset`` (std_srvs/Trigger).

JointState joints ``flywheel``, ``spring_input``, ``output``: positions
theta1, theta2, theta3 [rad]; velocities omega1, omega2, omega3 [rad/s];
efforts [N*m]: flywheel = the input torque Tin, spring_input = the spring
torque k*delta, output = spring plus damper torque on the output shaft.

Clocks (``clock_mode``):
- ``realtime``: simulated time is paced to the wall clock from absolute
  deadlines; sample k is the exact state at k / publish_rate_hz, stamped
  with the start time plus that, and published even when the wake-up is
  late (counted as an overrun): simulated time is never lost or gained.
  The simulation thread asks for SCHED_FIFO at ``thread_priority`` (as
  ros2_control's controller manager does) and carries on, with a warning,
  where the system refuses it.
- ``lockstep``: publishes ``/clock``; runs a PWM period once the command
  for it has arrived (the one a controller sends in answer to the previous
  period's first sample), as fast as it can or at ``real_time_factor``.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
import yaml
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from cvt_sim_interfaces.msg import CycleReport, PlantState
from cvt_sim_interfaces.msg import PwmCommand as PwmCommandMsg

from ..bag.analyze import stamp_ns
from ..model import Actuator, Plant, PwmCommand, roadload
from ..model.faults import CommandGate, Faults, FaultSettings
from ..model.plant import PeriodReport, Samples
from .common import (
    COMMAND_QOS,
    LATCHED_QOS,
    LOCKSTEP_STREAM_QOS,
    REALTIME_CONTROL_QOS,
    STREAM_QOS,
    RateLimitedLog,
    accepted,
    check_unknown_overrides,
    declare_model_parameters,
    refused,
    run_node,
    stamp_from_ns,
    validate_changes,
)

JOINTS = ["flywheel", "spring_input", "output"]


class Lateness:
    """Wake-up and publish lateness against each sample's deadline, over the last 2^16 samples [s]."""

    SIZE = 1 << 16

    def __init__(self) -> None:
        self.woke = np.zeros(self.SIZE)
        self.published = np.zeros(self.SIZE)
        self.n = 0

    def add(self, woke: float, published: float) -> None:
        i = self.n % self.SIZE
        self.woke[i] = woke
        self.published[i] = published
        self.n += 1

    def summary(self) -> str:
        m = min(self.n, self.SIZE)
        if m == 0:
            return "no samples"
        w = np.percentile(self.woke[:m], [50, 99]) * 1e6
        p = np.percentile(self.published[:m], [50, 99]) * 1e6
        return (f"last {m} samples: woke p50 {w[0]:.0f} us, p99 {w[1]:.0f} us, max {self.woke[:m].max() * 1e6:.0f} us; "
                f"published p50 {p[0]:.0f} us, p99 {p[1]:.0f} us, max {self.published[:m].max() * 1e6:.0f} us late")


@dataclass
class Prepared:
    """A sample computed ahead of its deadline: the plant after it and its messages."""

    index: int
    plant: Plant
    joint: JointState
    torque: Float64
    state: PlantState
    cycles: list[CycleReport]


class PlantNode(Node):
    def __init__(self) -> None:
        super().__init__("plant")
        self.params = declare_model_parameters(self)
        self.declare_parameter("publish_rate_hz", 1000.0, ParameterDescriptor(
            description="sample rate of joint_states, spring_torque and state [Hz], (0, 10000]", read_only=True))
        self.declare_parameter("clock_mode", "realtime", ParameterDescriptor(
            description="'realtime' (paced to the wall clock) or 'lockstep' (/clock, one period per command)",
            read_only=True))
        self.declare_parameter("real_time_factor", 0.0, ParameterDescriptor(
            description="lockstep pacing: simulated/wall seconds; 0 = as fast as possible", read_only=True))
        self.declare_parameter("lockstep_min_subscribers", 1, ParameterDescriptor(
            description="lockstep: start once /cvt/state has this many subscribers (controller, recorder...)",
            read_only=True))
        self.declare_parameter("lockstep_min_clock_subscribers", 0, ParameterDescriptor(
            description="lockstep: and once /clock has this many (nodes on simulated time that read no "
                        "state, such as a setpoint node timed from simulated time 0)", read_only=True))
        self.declare_parameter("realtime_min_subscribers", 0, ParameterDescriptor(
            description="realtime: start once /cvt/state has this many subscribers (a recorder that must "
                        "see the first sample); 0 = at once", read_only=True))
        self.declare_parameter("thread_priority", 50, ParameterDescriptor(
            description="realtime clock: SCHED_FIFO priority of the simulation thread, 1-99; 0 = ordinary "
                        "scheduling", read_only=True))
        self.declare_parameter("spin_before_deadline_s", 2e-4, ParameterDescriptor(
            description="realtime clock: wake this early and spin to each sample's deadline [s], "
                        "[0, 0.5 / publish_rate_hz]; costs that share of a core", read_only=True))
        for name, default, text in (
                ("fault_angle_noise", 0.0, "std of Gaussian noise on published angles [rad], >= 0"),
                ("fault_speed_noise", 0.0, "std of Gaussian noise on published speeds [rad/s], >= 0"),
                ("fault_encoder_counts", 0, "encoder counts per revolution of published angles; 0 = exact"),
                ("fault_command_delay", 0.0, "a command is taken this long after it arrives [s], >= 0 "
                                             "(lockstep: rounded up to whole periods)"),
                ("fault_drop_probability", 0.0, "probability of losing an arriving command, [0, 1]"),
                ("fault_seed", 0, "seed of the injected faults (a run repeats with the same seed)")):
            self.declare_parameter(name, default, ParameterDescriptor(description=f"fault injection: {text}",
                                                                      read_only=True))
        self.declare_parameter("command_timeout_periods", 3, ParameterDescriptor(
            description="watchdog: release both switches after this many periods without a command, >= 1"))
        rate = float(self.get_parameter("publish_rate_hz").value)
        mode = str(self.get_parameter("clock_mode").value)
        if not (math.isfinite(rate) and 0.0 < rate <= 10000.0):
            raise ValueError(f"publish_rate_hz = {rate!r} is out of range: allowed (0, 10000] [Hz]")
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"clock_mode = {mode!r} is not allowed: 'realtime' or 'lockstep'")
        priority = self.get_parameter("thread_priority").value
        if not (isinstance(priority, int) and 0 <= priority <= 99):
            raise ValueError(f"thread_priority = {priority!r} is out of range: allowed integers [0, 99]")
        self.thread_priority = priority
        spin = self.get_parameter("spin_before_deadline_s").value
        if not (isinstance(spin, float) and 0.0 <= spin <= 0.5 / rate):
            raise ValueError(f"spin_before_deadline_s = {spin!r} is out of range: allowed [0, {0.5 / rate:g}] [s]")
        self.spin_s = spin
        self.sample_ns = round(1e9 / rate)
        self.clock_mode = mode
        self.rtf = float(self.get_parameter("real_time_factor").value)
        self.timeout_periods = int(self.get_parameter("command_timeout_periods").value)

        g = lambda n: self.get_parameter(n).value
        self.faults = Faults(FaultSettings(
            angle_noise=float(g("fault_angle_noise")), speed_noise=float(g("fault_speed_noise")),
            encoder_counts=int(g("fault_encoder_counts")), command_delay=float(g("fault_command_delay")),
            drop_probability=float(g("fault_drop_probability")), seed=int(g("fault_seed"))))
        # Lockstep consumes commands in order and may run ahead of their stamps (a
        # command delay): only stamps from the future and out of order are refused there.
        self.gate = CommandGate(stale_periods=math.inf) if mode == "lockstep" else CommandGate()
        self.delayed: list[tuple[float, PwmCommand]] = []  # realtime: (monotonic due time, command)
        self.refused_commands = 0
        self.plant = Plant(self.params, PwmCommand(period=self.params.pwm_period))
        self.lock = threading.Lock()
        self.log = RateLimitedLog(self)
        self.command_queue: list[PwmCommand | None] = []
        self.last_command_period = 0
        self.watchdog_active = False
        self.watchdog_trips = 0
        self.overruns = 0
        self.late_commands = 0
        self.sample_index = 0
        self.lateness = Lateness()
        self.published_samples = 0  # each on joint_states, spring_torque and state
        self.backpressure_waits = 0  # lockstep: publishes retried while a reader caught up
        self.published_cycles = 0
        self.ready: Prepared | None = None  # realtime: the next sample, computed ahead of its deadline
        self.cond = threading.Condition(self.lock)

        # Lockstep runs as fast as its readers allow: keep-all lets a reliable reader
        # that falls behind (a recorder) hold the writer back instead of losing samples.
        stream = LOCKSTEP_STREAM_QOS if mode == "lockstep" else STREAM_QOS
        self.pub_joint = self.create_publisher(JointState, "/cvt/joint_states", stream)
        self.pub_torque = self.create_publisher(Float64, "/cvt/spring_torque", stream)
        self.pub_state = self.create_publisher(PlantState, "/cvt/state", stream)
        self.pub_cycle = self.create_publisher(CycleReport, "/cvt/cycle", stream)
        self.pub_clock = self.create_publisher(Clock, "/clock", stream) if mode == "lockstep" else None
        # The run's parameters, latched: recorders keep them, replay --resimulate uses them.
        self.pub_params = self.create_publisher(String, "/cvt/parameters", LATCHED_QOS)
        self.create_subscription(PwmCommandMsg, "/cvt/pwm_cmd", self.on_command,
                                 COMMAND_QOS if mode == "lockstep" else REALTIME_CONTROL_QOS)
        self.create_service(Trigger, "/cvt/reset", self.on_reset)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.running = True
        # Stamps = epoch (integer ns) + exact simulated time (integer ns): no float rounding.
        self.epoch_ns = self.get_clock().now().nanoseconds if mode == "realtime" else 0
        check_unknown_overrides(self)
        self.publish_parameters()
        self.thread = threading.Thread(target=self.run_guarded, name="cvt-plant", daemon=True)
        self.get_logger().info(
            f"plant: {mode} clock, {rate:g} Hz samples, period {self.params.pwm_period:g} s, "
            f"watchdog {self.timeout_periods} periods")
        self.thread.start()

    # -- inputs ------------------------------------------------------------------
    def on_command(self, msg: PwmCommandMsg) -> None:
        try:
            cmd = PwmCommand(Actuator(int(msg.actuator)) if msg.actuator in (0, 1, 2) else msg.actuator,
                             float(msg.on_time), float(msg.period), float(msg.torque_reference))
        except ValueError as exc:
            with self.lock:
                self.refused_commands += 1
            field = str(exc).split(" ", 1)[0]  # one rate-limited line per field
            self.log.warn(f"bad_command:{field}", f"PWM command refused: {exc}")
            return
        if self.clock_mode == "lockstep" and cmd.period_ns < self.sample_ns:
            # Every period must hold a sample: the controller answers each period's first.
            with self.lock:
                self.refused_commands += 1
            self.log.warn("bad_command:period", f"PWM command refused: period = {cmd.period!r} is out of range: "
                          f"allowed [{self.sample_ns / 1e9!r}, 10] [s] in lockstep (at least one sample interval)")
            return
        stamp = stamp_ns(msg)
        with self.cond:
            issued = (stamp - self.epoch_ns) / 1e9 if stamp else 0.0  # simulated time it was computed at
            reason = self.gate.check(issued, self.plant.time, self.plant.command.period)
            if reason is not None:
                self.refused_commands += 1
                kind = next((k for k in ("stale", "ahead", "order", "origin") if k in reason), "stamp")
                self.log.warn(f"bad_stamp:{kind}", f"PWM command refused: {reason}")
                return
            if self.faults.drop():
                self.log.warn("dropped", f"fault injection: PWM command dropped ({self.faults.dropped} so far)")
                if self.clock_mode == "lockstep":
                    self.command_queue.append(None)  # the period still runs, with the last command
                    self.cond.notify_all()
                return
            # Real time: a command computed in an earlier period than the one now
            # running missed its boundary. (Lockstep waits for it: never late.)
            if self.clock_mode == "realtime" and stamp and issued < self.plant.period_start - 1e-9:
                self.late_commands += 1
            if self.clock_mode == "lockstep":
                self.command_queue.append(cmd)
            elif self.faults.settings.command_delay > 0:
                self.delayed.append((time.monotonic() + self.faults.settings.command_delay, cmd))
            else:
                self._take(cmd)
            self.cond.notify_all()

    def _take(self, cmd: PwmCommand) -> None:
        """Real time: the command takes effect at the next boundary (lock held)."""
        self.plant.set_command(cmd)
        self._command_to_prepared(cmd)
        self.last_command_period = self.plant.period_index
        if self.watchdog_active:
            self.watchdog_active = False
            self.get_logger().info("watchdog: commands are back, switching resumes")

    def on_set_parameters(self, params: list[Parameter]) -> Any:
        for p in params:
            if p.name == "command_timeout_periods" and (not isinstance(p.value, int) or p.value < 1):
                return refused(f"command_timeout_periods = {p.value!r} is out of range: allowed integers >= 1")
        with self.lock:
            new, reason = validate_changes(self.plant.params, params)
            if new is None:
                self.get_logger().warning(f"parameter change refused: {reason}")
                return refused(reason)
            for p in params:
                if p.name == "command_timeout_periods":
                    self.timeout_periods = int(p.value)
            if new != self.plant.params:
                self.ready = None  # computed with the old parameters
                self.plant.set_parameters(new)
                self.plant.set_torques(load_torque=roadload.load_torque(new, float(self.plant.state[3])),
                                       input_torque=new.input_torque)
                self.params = new
            self.publish_parameters()
        return accepted()

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.cond:
            self.plant.reset(PwmCommand(period=self.plant.params.pwm_period))
            self.ready = None
            self.gate.reset()
            self.delayed.clear()
            self.sample_index = 0
            self.command_queue.clear()
            self.last_command_period = 0
            self.watchdog_active = False
            self.watchdog_trips = 0
            if self.clock_mode == "realtime":
                self.epoch_ns = self.get_clock().now().nanoseconds
                self.reset_wall = True
            self.publish_parameters()
            self.cond.notify_all()
        response.success = True
        response.message = "plant reset to its initial state"
        return response

    # -- the two clocks -----------------------------------------------------------
    def run_guarded(self) -> None:
        """The simulation thread: ends quietly when ROS shuts down under it (SIGINT/SIGTERM)."""
        try:
            self.run_realtime() if self.clock_mode == "realtime" else self.run_lockstep()
        except Exception as exc:
            if self.running and rclpy.ok():
                self.get_logger().fatal(f"simulation stopped: {exc!r}")
                raise
        finally:
            self.running = False

    def _raise_priority(self) -> None:
        """SCHED_FIFO for this thread; a warning, not an error, where it is not permitted."""
        if self.thread_priority == 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.thread_priority))
        except OSError as exc:
            self.get_logger().warning(
                f"thread_priority {self.thread_priority}: SCHED_FIFO refused ({exc.strerror}); running with "
                "ordinary scheduling (grant CAP_SYS_NICE or an rtprio limit for tighter timing)")
            return
        # The GIL is shared with the executor thread: hand it over sooner than the 5 ms default.
        sys.setswitchinterval(5e-5)
        self.get_logger().info(f"simulation thread: SCHED_FIFO priority {self.thread_priority}")

    def run_realtime(self) -> None:
        """Sample k is computed ahead, then published at its deadline start + k / rate.

        Publishing at the deadline costs the same every sample, whatever the
        model had to do (a switch, a period's close), so its timing error is
        the wake-up's alone. Inputs that change the prepared sample discard it.
        """
        need = int(self.get_parameter("realtime_min_subscribers").value)
        if need > 0:
            while self.running and self.pub_state.get_subscription_count() < need:
                time.sleep(0.02)
            time.sleep(0.2)  # the same readers' other topics match within moments of the first
            with self.lock:
                self.epoch_ns = self.get_clock().now().nanoseconds  # simulated time 0 is now
                self.publish_parameters()
        self._raise_priority()
        sample_s = self.sample_ns / 1e9
        start = time.monotonic()
        self.reset_wall = False
        while self.running and rclpy.ok():
            with self.lock:
                if self.reset_wall:
                    start = time.monotonic()
                    self.reset_wall = False
                k = self.sample_index
                while self.delayed and self.delayed[0][0] <= time.monotonic():
                    self._take(self.delayed.pop(0)[1])
                if self.ready is None or self.ready.index != k:
                    self.ready = self._prepare(k)
            deadline = start + k * sample_s
            delay = deadline - time.monotonic()
            if delay > self.spin_s:
                time.sleep(delay - self.spin_s)
            if delay > 0:
                # The last stretch spinning: a sleep's wake-up is late by a varying
                # 20-100 us, a spin's by a clock read.
                while time.monotonic() < deadline:
                    pass
            elif -delay > sample_s:
                self.overruns += 1  # a whole sample late: published now, with its true stamp
            with self.lock:
                if self.reset_wall:
                    continue
                ready = self.ready
                if ready is None or ready.index != self.sample_index:
                    ready = self._prepare(self.sample_index)  # an input came while waiting
                woke = time.monotonic() - (start + self.sample_index * sample_s)
                self._commit(ready)
                self.lateness.add(woke, time.monotonic() - (start + self.sample_index * sample_s))
                self.ready = None
                self.sample_index += 1

    def _prepare(self, k: int) -> "Prepared":
        """Sample k on a copy of the plant, its messages built (lock held)."""
        trial = self.plant.clone()
        res = trial.advance_to(max(k * self.sample_ns / 1e9, trial.time))
        joint, torque, state = self.sample_messages(trial, trial.sample())
        return Prepared(k, trial, joint, torque, state, [self.cycle_message(r) for r in res.periods])

    def _command_to_prepared(self, cmd: PwmCommand) -> None:
        """A command acts from the next boundary: a prepared sample before it stays valid."""
        ready = self.ready
        if ready is not None:
            if ready.plant.period_index == self.plant.period_index:
                ready.plant.set_command(cmd)
            else:
                self.ready = None

    def _commit(self, ready: "Prepared") -> None:
        """Publish a prepared sample (lock held): the sample first, bookkeeping after."""
        self.plant = ready.plant
        self.check_watchdog()
        self._fill_counters(ready.state)
        self.pub_joint.publish(ready.joint)
        self.pub_torque.publish(ready.torque)
        self.pub_state.publish(ready.state)
        self.published_samples += 1
        for m in ready.cycles:
            self.pub_cycle.publish(m)
        self.published_cycles += len(ready.cycles)

    def run_lockstep(self) -> None:
        sample_s = self.sample_ns / 1e9
        # Nothing may be missed: start once a controller is matched both ways.
        waited = 0.0
        need = max(1, int(self.get_parameter("lockstep_min_subscribers").value))
        need_clock = int(self.get_parameter("lockstep_min_clock_subscribers").value)
        clock = self.pub_clock
        while self.running and not (self.count_publishers("/cvt/pwm_cmd") > 0
                                    and self.pub_state.get_subscription_count() >= need
                                    and (clock is None or clock.get_subscription_count() >= need_clock)):
            time.sleep(0.05)
            waited += 0.05
            if abs(waited - 5.0) < 0.025 or waited % 30.0 < 0.05 < waited:
                self.get_logger().info(f"lockstep: waiting for a controller on /cvt/state and /cvt/pwm_cmd "
                                       f"({need} readers of /cvt/state, {need_clock} of /clock)")
        wall0 = time.monotonic()
        delay_periods = self.faults.delay_periods(self.plant.command.period)
        while self.running and rclpy.ok():
            with self.cond:
                k = self.plant.period_index
                # Period k runs with the (k - delay)-th command, the answer to period
                # k - 1 - delay; a dropped one (None) leaves the last in place.
                if k > delay_periods:
                    while self.running and len(self.command_queue) == 0:
                        self.cond.wait(0.1)
                    if not self.running:
                        return
                    cmd = self.command_queue.pop(0)
                    if cmd is not None:
                        self.plant.apply_at_boundary(cmd)
                end_ns = self.plant.period_start_ns + self.plant.command.period_ns
            # Samples of this period, on the global sample grid.
            while self.running:
                with self.lock:
                    t_next = self.sample_index * sample_s
                    if round(t_next * 1e9) >= end_ns:
                        break
                    self.step_to(t_next)
                    self.sample_index += 1
                if self.rtf > 0:
                    lag = wall0 + t_next / self.rtf - time.monotonic()
                    if lag > 0:
                        time.sleep(lag)
            with self.lock:
                for rep in self.plant.advance_to(end_ns / 1e9).periods:
                    self.publish_cycle(rep)

    def step_to(self, t: float) -> None:
        """Advance exactly to t (called with the lock held), publish the sample and any reports."""
        res = self.plant.advance_to(max(t, self.plant.time))
        for rep in res.periods:
            self.publish_cycle(rep)
        self.check_watchdog()
        self.publish_sample(self.plant.sample())

    def check_watchdog(self) -> None:
        if self.clock_mode != "realtime" or self.watchdog_active:
            return
        if self.plant.period_index - self.last_command_period >= self.timeout_periods:
            self.watchdog_active = True
            self.watchdog_trips += 1
            self.plant.set_command(PwmCommand(Actuator.NONE, 0.0, self.plant.command.period))
            self.get_logger().warning(
                f"watchdog: no command for {self.timeout_periods} periods; clutch and brake released")

    # -- outputs ------------------------------------------------------------------
    def publish_parameters(self) -> None:
        """YAML of the model parameters and what maps samples to simulated time."""
        doc = {"model": self.plant.params.as_dict(), "clock_mode": self.clock_mode, "sample_ns": self.sample_ns,
               "epoch_ns": self.epoch_ns, "command_timeout_periods": self.timeout_periods}
        self.pub_params.publish(String(data=yaml.safe_dump(doc, sort_keys=False)))

    def publish_sample(self, s: Samples) -> None:
        joint, torque, state = self.sample_messages(self.plant, s)
        self._fill_counters(state)
        self.send(self.pub_joint, joint)
        self.send(self.pub_torque, torque)
        self.send(self.pub_state, state)
        self.published_samples += 1
        if self.pub_clock is not None:
            self.send(self.pub_clock, Clock(clock=state.header.stamp))

    def send(self, pub: Any, msg: Any) -> None:
        """Publish; in lockstep a keep-all queue that is full (a reader behind) is waited for.

        The writer refuses a sample while its history holds as many unacknowledged
        ones as it may: that is the back-pressure that keeps a lockstep recording
        complete, so the sample is offered again until a reader has caught up.
        """
        while True:
            try:
                pub.publish(msg)
                return
            except RuntimeError:  # rclpy's RCLError: 'cannot publish data'
                if self.clock_mode != "lockstep" or not self.running:
                    raise
                self.backpressure_waits += 1
                self.lock.release()  # let commands and services in while waiting
                try:
                    time.sleep(0.002)
                finally:
                    self.lock.acquire()

    def sample_messages(self, p: Plant, s: Samples) -> tuple[JointState, Float64, PlantState]:
        """The three sample messages of the one-row ``s`` taken from plant ``p``."""
        t = float(s.time[0])
        x = s.state[0]
        stamp = stamp_from_ns(self.epoch_ns + round(t * 1e9))
        y = float(s.spring_torque[0])
        damper = float(s.damper_torque[0])
        js = JointState()
        js.header.stamp = stamp
        js.name = JOINTS
        # What the sensors report: exact unless faults are injected.
        th1, th2, th3 = (float(v) for v in self.faults.measure_angles(np.array([x[0], x[4], x[1]])))
        w1, w2, w3 = (float(v) for v in self.faults.measure_speeds(np.array([x[2], s.omega2[0], x[3]])))
        js.position = [th1, th2, th3]
        js.velocity = [w1, w2, w3]
        js.effort = [p.input_torque, y, y + damper]
        st = PlantState()
        st.header.stamp = stamp
        st.mode = int(s.mode[0])
        st.period_index = p.period_index
        st.period_start = p.period_start
        st.time_in_period = p.offset
        st.flywheel_angle, st.output_angle = th1, th3
        st.flywheel_speed, st.output_speed = w1, w3
        st.spring_input_angle = th2
        st.spring_input_speed = w2
        st.deflection = th2 - th3
        st.spring_torque, st.damper_torque = y, damper
        st.load_torque, st.input_torque = p.load_torque, p.input_torque
        st.vehicle_speed = p.params.wheel_radius * float(x[3])
        st.flywheel_state_of_charge = roadload.state_of_charge(p.params, float(x[2]))
        e = p.stored()
        st.flywheel_energy, st.output_energy, st.spring_energy = e.flywheel, e.output, e.spring
        st.input_work, st.load_work, st.dissipated = p.ledger.input_work, p.ledger.load_work, p.ledger.dissipated
        st.energy_residual = p.ledger.residual(e)
        return js, Float64(data=y), st

    def _fill_counters(self, st: PlantState) -> None:
        st.watchdog_active = self.watchdog_active
        st.watchdog_trips = self.watchdog_trips
        st.overruns = self.overruns
        st.late_commands = self.late_commands
        st.refused_commands = self.refused_commands
        st.dropped_commands = self.faults.dropped

    def publish_cycle(self, r: PeriodReport) -> None:
        self.send(self.pub_cycle, self.cycle_message(r))
        self.published_cycles += 1

    def cycle_message(self, r: PeriodReport) -> CycleReport:
        m = CycleReport()
        m.header.stamp = stamp_from_ns(self.epoch_ns + round((r.start + r.duration) * 1e9))
        m.period_index = r.period_index
        m.period_start = r.start
        m.period = r.duration
        m.actuator = int(r.command.actuator)
        m.on_time = r.command.on_time
        m.torque_reference = r.command.torque_reference
        m.integral_torque, m.integral_torque_sq = r.integral_torque, r.integral_torque_sq
        m.mean_torque = r.mean_torque
        m.peak_torque, m.min_torque = r.peak_torque, r.min_torque
        m.tracking_error, m.rms_error = r.tracking_error, r.rms_error
        m.input_work, m.load_work, m.dissipated = r.input_work, r.load_work, r.dissipated
        m.spring_energy_change = r.stored_end.spring - r.stored_start.spring
        m.flywheel_energy_change = r.stored_end.flywheel - r.stored_start.flywheel
        m.mode_changes = r.mode_changes
        return m

    def wait_acked(self, timeout: float) -> bool:
        """Until every reliable reader has acknowledged what was published (or the timeout) [s].

        The parameters too: a recorder that joined before the plant may have dropped the
        latched sample (it arrived before the reader knew the writer) and gets it only on
        resend; a short run must not end before that, or the bag cannot be resimulated.
        """
        from rclpy.duration import Duration

        end = time.monotonic() + timeout
        ok = True
        for pub in (self.pub_params, self.pub_joint, self.pub_torque, self.pub_state, self.pub_cycle,
                    self.pub_clock):
            if pub is not None:
                ok &= pub.wait_for_all_acked(Duration(nanoseconds=max(int((end - time.monotonic()) * 1e9), 0)))
        return ok

    def stop(self) -> None:
        self.running = False
        with self.cond:
            self.cond.notify_all()
        self.thread.join(timeout=2.0)
        # What is still queued reaches its readers before we go. Acknowledgements come
        # with DDS heartbeats (Fast DDS: every 3 s), so both wait longer than one: a
        # recorder behind on a loaded machine still gets the run's tail. Lockstep,
        # whose keep-all queues may hold a reader's whole backlog, waits longer.
        # (Only a reader that never answers, such as a killed one, costs the full wait.)
        limit = 8.0 if self.clock_mode == "lockstep" else 4.0
        if not self.wait_acked(limit):
            self.get_logger().warning(f"shutdown: some samples were not acknowledged by every reader within "
                                      f"{limit:g} s")
        self.get_logger().info(f"published {self.published_samples} samples and {self.published_cycles} "
                               f"period reports ({self.backpressure_waits} waits for a reader to catch up)")
        if self.clock_mode == "realtime":
            self.get_logger().info(f"timing: {self.lateness.summary()}; {self.overruns} overruns")


def main(args: list[str] | None = None) -> None:
    run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    main()
