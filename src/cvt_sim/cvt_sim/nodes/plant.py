"""``plant``: the emulated switch-mode CVT on ROS 2 topics.

Publishes ``/cvt/joint_states`` (sensor_msgs/JointState), ``/cvt/spring_torque``
(std_msgs/Float64) and ``/cvt/state`` (cvt_sim_interfaces/PlantState) at
``publish_rate_hz``, each period's first state sample again on
``/cvt/period_state`` (what the controller answers), and ``/cvt/cycle``
(CycleReport) at each period's end;
takes ``/cvt/pwm_cmd`` (PwmCommand), or the same as switch duties in
``/cvt/joint_commands`` (sensor_msgs/JointState, joints ``clutch``, ``brake``
and optionally ``pwm_period``), from the next period boundary on; serves
``/cvt/reset`` (std_srvs/Trigger).

JointState joints ``flywheel``, ``spring_input``, ``output``: positions
theta1, theta2, theta3 [rad]; velocities omega1, omega2, omega3 [rad/s];
efforts [N*m]: flywheel = the input torque Tin, spring_input = the spring
torque k*delta, output = spring plus damper torque on the output shaft.

Each PWM period is computed whole once its command is latched
(:func:`cvt_sim.model.engine.run_period`) and its messages serialized in
one go (:class:`cvt_sim.wire.convert.Wire`); the clocks only publish them:

- ``realtime`` (:mod:`.realtime`): every message at the wall-clock instant
  of its stamp (epoch + exact simulated time); a late wake-up publishes its
  backlog at once with the true stamps; overload is detected and acted on
  (``overload_policy``).
- ``lockstep`` (:mod:`.lockstep`): publishes ``/clock``; runs period k once
  the command for it has arrived, as fast as it can or at ``real_time_factor``.
"""

from __future__ import annotations

import math
import operator
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import rclpy
import yaml
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from cvt_sim_interfaces.msg import CycleReport, PlantState
from cvt_sim_interfaces.msg import PwmCommand as PwmCommandMsg
from cvt_sim_interfaces.srv import SimControl as SimControlSrv

from ..claim import ClaimVerdict, CommandClaim, same_gid
from ..health import Deltas, Status, judge
from ..model import Actuator, Plant, PwmCommand, roadload
from ..model.commands import command_from_joints
from ..model.faults import FAULT_FIELDS, CommandGate, Faults, FaultSettings
from ..model.modes import W3
from ..model.params import FIELDS, FieldSpec, Parameters
from ..model.refusal import Refusal, RefusalKind
from ..simtime import SIM_STATE_CODES, SimControl
from ..timing import OverloadPolicy
from ..wire.convert import EncodedPeriod, Wire, command_from_msg, stamp_ns
from .base import CvtNode, RateLimitedLog, accepted, checked_changes, refused, run_node, unacknowledged
from .diagnostics import DiagnosticsPublisher
from .qos import COMMAND_QOS, LATCHED_QOS, LOCKSTEP_STREAM_QOS, QUIET_PUB, REALTIME_CONTROL_QOS, STREAM_QOS
from .ready import waiting_for
from .topics import PERIOD_STATE

if TYPE_CHECKING:
    from rclpy.subscription import MessageInfo

MAX_RATE_HZ = 100_000.0

# The plant's own parameters (the model's and the faults' tables come on top).
SETTINGS: tuple[FieldSpec, ...] = (
    FieldSpec("publish_rate_hz", "Hz", "sample rate of joint_states, spring_torque and state", low=0.0,
              high=MAX_RATE_HZ, low_inclusive=False, default=1000.0, read_only=True),
    FieldSpec("clock_mode", "", "'realtime' (paced to the wall clock) or 'lockstep' (/clock, one period per "
              "command)", kind=str, choices=("realtime", "lockstep"), default="realtime", read_only=True),
    FieldSpec("real_time_factor", "-", "lockstep pacing: simulated/wall seconds; 0 = as fast as possible",
              low=0.0, default=0.0, read_only=True),
    FieldSpec("lockstep_min_subscribers", "", "lockstep: start once the state (/cvt/state and "
              "/cvt/period_state together) has this many subscribers (controller, recorder...)", low=1, high=1000,
              kind=int, default=1, read_only=True),
    FieldSpec("lockstep_min_clock_subscribers", "", "lockstep: and once /clock has this many (nodes on "
              "simulated time that read no state, such as a setpoint node timed from simulated time 0)",
              low=0, high=1000, kind=int, default=0, read_only=True),
    FieldSpec("realtime_min_subscribers", "", "realtime: start once the state (/cvt/state and "
              "/cvt/period_state together) has this many subscribers (a recorder that must see the first sample); "
              "0 = at once", low=0, high=1000, kind=int, default=0,
              read_only=True),
    FieldSpec("thread_priority", "", "realtime: SCHED_FIFO priority of the publishing thread; 0 = ordinary "
              "scheduling", low=0, high=99, kind=int, default=50, read_only=True),
    FieldSpec("spin_before_deadline_s", "s", "realtime: wake this early and spin to each deadline, at most half "
              "a sample interval; costs that share of a core, so only where a core is reserved for the plant",
              low=0.0, high=0.01, default=0.0, read_only=True),
    FieldSpec("overload_policy", "", "realtime, when the rate cannot be held: 'warn' (log, flag, go on), "
              "'stop' (exit 3) or 'degrade' (publish every m-th sample of the grid)", kind=str,
              choices=tuple(p.value for p in OverloadPolicy), default="warn", read_only=True),
    FieldSpec("command_timeout_periods", "periods", "watchdog: release both switches after this many periods "
              "without a command", low=1, high=1_000_000, kind=int, default=3),
)
AUTOSTART = FieldSpec("autostart", "", "configure and activate at start; false: start unconfigured, for a "
                      "lifecycle manager (ros2 lifecycle set /plant configure)", kind=bool, default=True,
                      read_only=True)
EXIT_OVERLOAD = 3
LIFECYCLE_INACTIVE, LIFECYCLE_ACTIVE = 2, 3  # lifecycle_msgs/State.PRIMARY_STATE_*


@dataclass
class Counters:
    """PlantState's live fields (from watchdog_active on), known only as a sample goes out."""

    watchdog_active: bool = False
    watchdog_trips: int = 0
    overruns: int = 0
    late_commands: int = 0
    refused_commands: int = 0
    dropped_commands: int = 0
    foreign_commands: int = 0
    overloaded: bool = False
    publish_rate: float = 0.0
    sim_state: int = 0        # PlantState.SIM_*
    lifecycle_state: int = LIFECYCLE_INACTIVE
    names: tuple[str, ...] = field(default=(), repr=False)
    _get: Callable[[Counters], tuple[Any, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # One C call a sample: a generator over the names cost the publishing thread ~2 us a sample.
        get = operator.attrgetter(*self.names) if self.names else (lambda _c: ())
        self._get = get if len(self.names) != 1 else (lambda c: (get(c),))

    def live(self) -> tuple[Any, ...]:
        return self._get(self)


class Streams:
    """The plant's publishers, and what goes out on them."""

    def __init__(self, node: CvtNode, lockstep: bool, wire: Wire) -> None:
        self.wire = wire
        qos = LOCKSTEP_STREAM_QOS if lockstep else STREAM_QOS
        quiet = QUIET_PUB
        self.joint = node.create_publisher(JointState, "/cvt/joint_states", qos, event_callbacks=quiet)
        self.torque = node.create_publisher(Float64, "/cvt/spring_torque", qos, event_callbacks=quiet)
        self.state = node.create_publisher(PlantState, "/cvt/state", qos, event_callbacks=quiet)
        # A period's first sample again, alone: a controller answers one state a period
        # and need not take the twenty to fifty others (1 kHz cost it half a core).
        self.period_state = node.create_publisher(PlantState, PERIOD_STATE, qos, event_callbacks=quiet)
        self.cycle = node.create_publisher(CycleReport, "/cvt/cycle", qos, event_callbacks=quiet)
        self.clock = node.create_publisher(Clock, "/clock", qos, event_callbacks=quiet) if lockstep else None
        # The run's parameters, latched: recorders keep them, replay --resimulate uses them.
        self.params = node.create_publisher(String, "/cvt/parameters", LATCHED_QOS, event_callbacks=quiet)

    def all(self) -> list[Any]:
        return [p for p in (self.params, self.joint, self.torque, self.state, self.period_state, self.cycle,
                            self.clock) if p is not None]

    def samples(self) -> list[Any]:
        return [p for p in (self.joint, self.torque, self.state, self.period_state, self.cycle, self.clock)
                if p is not None]

    def read(self) -> tuple[bool, bool, bool, bool]:
        """Which sample streams (joint states, spring torque, state, period state) have a reader now.

        A stream nobody reads is not published (each publish costs ~10-20 us of the
        publishing thread); the clocks look once a period, so a reader that joins gets
        the samples from the next period on.
        """
        return (self.joint.get_subscription_count() > 0, self.torque.get_subscription_count() > 0,
                self.state.get_subscription_count() > 0, self.period_state.get_subscription_count() > 0)

    def send_sample(self, send: Callable[[Any, bytes], None], m: EncodedPeriod, i: int, live: tuple[Any, ...],
                    reading: tuple[bool, bool, bool, bool], *, first: bool) -> None:
        """Sample i of ``m`` through ``send`` on each stream ``reading`` (:meth:`read`) says has a reader,
        the state with the ``live`` fields; a period's ``first`` sample also on /cvt/period_state, before
        the rest, since the controller answers it. /clock and the report are the clocks' own."""
        joint, torque, state, period_state = reading
        answered = first and period_state
        data = self.wire.finish_state(m.state[i], *live) if state or answered else b""
        if answered:
            send(self.period_state, data)
        if joint:
            send(self.joint, m.joint_states[i])
        if torque:
            send(self.torque, m.spring_torque[i])
        if state:
            send(self.state, data)

    def state_readers(self) -> int:
        """Readers matched to the state, on /cvt/state and /cvt/period_state together (the
        ``*_min_subscribers`` settings count these)."""
        return self.state.get_subscription_count() + self.period_state.get_subscription_count()

    def readers_matched(self, node: CvtNode) -> bool:
        """Every reader the graph shows on each sample stream is matched to its writer.

        A reader a writer has not matched yet gets nothing published before the
        match (volatile durability): a recorder whose joint_states reader lags its
        state reader would lose the first samples of that stream.
        """
        return all(p.get_subscription_count() >= len(node.get_subscriptions_info_by_topic(p.topic_name))
                   for p in self.samples())

    def all_ready(self, node: CvtNode) -> bool:
        """Every announced reader is matched on its side, and every reader in the graph on ours."""
        if waiting_for(node):
            return False
        time.sleep(0.2)  # a ready reader's last subscriptions show in the graph within moments
        return not waiting_for(node) and self.readers_matched(node)

    def readers(self, node: CvtNode) -> str:
        """Who reads the state, by node name and topic (for the start-up log)."""
        subs = [(i, p.topic_name) for p in (self.state, self.period_state)
                for i in node.get_subscriptions_info_by_topic(p.topic_name)]
        return ", ".join(sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name} ({topic})"
                                for i, topic in subs)) or "nobody"


class PlantNode(CvtNode, LifecycleNode):
    """The plant as a managed (lifecycle) node.

    - construct: every parameter declared (``ros2 param`` works while unconfigured);
    - configure: the parameters checked and loaded, publishers, subscriptions and
      services made, the plant at simulated time 0; nothing published but the
      parameters;
    - activate: the clock starts (the first time) and commands are taken;
    - deactivate: both switches released from the next period boundary; real time goes
      on publishing with commands refused, lockstep holds simulated time there
      (commands wait in order);
    - cleanup: the clock stopped and everything configure made destroyed;
    - shutdown: the process ends (exit 0).

    With ``autostart`` (the default) it configures and activates itself at start.
    """

    def __init__(self) -> None:
        super().__init__("plant")
        self.running = False   # the clock's threads run while this is set
        self.active = False
        self.before: list[Any] = []  # the node's entities before configure: cleanup destroys the rest
        self.configured = False
        self.clock_started = False
        self.failure = ""           # why the last configure failed
        self.cond = threading.Condition()
        self.log = RateLimitedLog(self)
        # Checked by configure: a bad start-up value makes it fail (autostart: exit 2).
        self.startup_errors: list[str] = []
        self.declare_settings(FIELDS, Parameters().as_dict(), errors=self.startup_errors)
        self.declare_settings((*SETTINGS, AUTOSTART), errors=self.startup_errors)
        self.declare_settings(FAULT_FIELDS, errors=self.startup_errors)
        try:
            self.refuse_unknown_overrides()
        except ValueError as exc:
            self.startup_errors.append(str(exc))
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.before = self._entities()  # the node's own (parameter and lifecycle services): kept by cleanup
        if self.get_parameter(AUTOSTART.name).value:
            if self.trigger_configure() is not TransitionCallbackReturn.SUCCESS:
                raise ValueError(self.failure)
            self.trigger_activate()
        else:
            self.get_logger().info("plant: unconfigured; waiting for a lifecycle manager "
                                   "(ros2 lifecycle set /plant configure, then activate)")

    # -- lifecycle transitions -------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            if self.startup_errors:
                raise ValueError("; ".join(self.startup_errors))
            self._configure()
        except ValueError as exc:
            self.failure = str(exc)
            self._cleanup()
            if not self.get_parameter(AUTOSTART.name).value:  # autostart: run_node prints it and exits 2
                self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self.cond:
            self.active = True
            self.clock.activated()
            self.cond.notify_all()
        if not self.clock_started:
            self.clock_started = True
            self.clock.start()
        else:
            self.get_logger().info("plant: active again; commands are taken")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self.cond:
            self.active = False
            if not self.lockstep:  # lockstep holds simulated time instead: nothing to release
                self.clock.command(PwmCommand(Actuator.NONE, 0.0, self.plant.command.period))
            self.cond.notify_all()
        self.get_logger().info("plant: inactive; both switches released from the next period boundary" +
                               (", simulated time held there" if self.lockstep else ", commands refused"))
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_clock()
        self._cleanup()
        self.get_logger().info("plant: cleaned up (unconfigured)")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.finished.set()  # run_node stops the clock and exits 0
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        """Check and load the parameters, then make the plant's publishers, readers, services and clock."""
        self.params = Parameters.from_mapping(self.current_settings(FIELDS), source=self.get_name())
        s = self.current_settings(SETTINGS)
        self.faults = Faults(FaultSettings.from_parameters(self.current_settings(FAULT_FIELDS)))
        rate = s["publish_rate_hz"]
        self.sample_ns = max(1, round(1e9 / rate))
        if s["spin_before_deadline_s"] > 0.5 * self.sample_ns / 1e9:
            raise ValueError(f"spin_before_deadline_s = {s['spin_before_deadline_s']!r} is out of range: allowed "
                             f"[0, {0.5 / rate:g}] [s] (half a sample interval at publish_rate_hz = {rate:g})")
        self.settings = s
        self.clock_mode = s["clock_mode"]
        self.lockstep = self.clock_mode == "lockstep"
        self.timeout_periods = s["command_timeout_periods"]
        self.wire = Wire()
        self.counters = Counters(names=self.wire.live_fields, publish_rate=1e9 / self.sample_ns)
        # Lockstep consumes commands in order and may run ahead of their stamps (a
        # command delay): only stamps from the future and out of order are refused there.
        self.gate = CommandGate(stale_periods=math.inf) if self.lockstep else CommandGate()
        self.plant = Plant(self.params, PwmCommand(period=self.params.pwm_period))
        self.running = True
        self.streams = Streams(self, self.lockstep, self.wire)
        # Lockstep: the simulation thread takes its commands itself, from a node of their own
        # that it spins (the main executor's hand-over cost a tenth of lockstep's throughput).
        self.command_node: Node = Node(f"{self.get_name()}_commands", namespace=self.get_namespace(),
                                       context=self.context, use_global_arguments=False,
                                       start_parameter_services=False) if self.lockstep else self
        qos = COMMAND_QOS if self.lockstep else REALTIME_CONTROL_QOS
        self.commands = self.command_node.create_subscription(
            PwmCommandMsg, self.resolve_topic_name("/cvt/pwm_cmd"), self.on_command, qos)
        # The same commands in a standard message, for controllers without our interfaces.
        self.joint_commands = self.command_node.create_subscription(
            JointState, self.resolve_topic_name("/cvt/joint_commands"), self.on_joint_command, qos)
        self.claim = CommandClaim()
        self.alive_checked = 0.0  # when the command publishers were last looked up [monotonic s]
        self.create_service(Trigger, "/cvt/reset", self.on_reset)
        self.create_service(Trigger, "/cvt/release_command_claim", self.on_release_claim)
        self.sim_control = SimControl()
        self.create_service(SimControlSrv, "/cvt/sim_control", self.on_sim_control)
        # Stamps = epoch (integer ns) + exact simulated time (integer ns): no float rounding.
        self.epoch_ns = 0 if self.lockstep else self.get_clock().now().nanoseconds
        self.publish_parameters()
        from .lockstep import LockstepClock
        from .realtime import RealtimeClock

        self.clock: LockstepClock | RealtimeClock = LockstepClock(self) if self.lockstep else RealtimeClock(self)
        self.clock_started = False
        # The first report counts from the start (a report of 0 samples in its first second was wrong).
        self.deltas = Deltas(default=0.0, cpu=time.process_time())
        self.diagnostics = DiagnosticsPublisher(self, self.health)
        self.configured = True
        self.get_logger().info(
            f"plant: {self.clock_mode} clock, {rate:g} Hz samples, period {self.params.pwm_period:g} s, "
            f"watchdog {self.timeout_periods} periods")

    def _entities(self) -> list[Any]:
        return [*self.publishers, *self.subscriptions, *self.services, *self.timers]

    def _cleanup(self) -> None:
        """Destroy what configure made (after a failed configure: what it got to)."""
        self.configured = False
        if getattr(self, "command_node", self) is not self:
            self.command_node.destroy_node()
        self.command_node = self
        kept = self.before
        for e in self._entities():
            if e in kept:
                continue
            if isinstance(e, Publisher):
                self.destroy_publisher(e)
            elif isinstance(e, Subscription):
                self.destroy_subscription(e)
            elif isinstance(e, Service):
                self.destroy_service(e)
            elif isinstance(e, Timer):
                self.destroy_timer(e)

    def _stop_clock(self) -> None:
        with self.cond:
            self.running = False
            self.active = False
            self.cond.notify_all()
        if self.clock_started:
            self.clock.join(2.0)

    # -- inputs ------------------------------------------------------------------
    def on_command(self, msg: PwmCommandMsg, info: MessageInfo) -> None:
        self._take_command(msg, info, lambda: command_from_msg(msg))

    def on_joint_command(self, msg: JointState, info: MessageInfo) -> None:
        """/cvt/joint_commands: the switches' duties as joint positions (cvt_sim.model.commands)."""
        self._take_command(msg, info, lambda: command_from_joints(msg.name, msg.position, self.params.pwm_period))

    def _take_command(self, msg: Any, info: MessageInfo, convert: Callable[[], PwmCommand]) -> None:
        """Either command topic: the claim, the command's own checks, its stamp, then the clock."""
        if not self.active and not self.lockstep:  # lockstep's wait, in order, while time is held
            with self.cond:
                self.counters.refused_commands += 1
            self.log.warn("inactive", "PWM command refused: the plant is inactive (lifecycle); activate it to "
                          "take commands")
            return
        if not self.claimed(info):
            return
        try:
            cmd = convert()
            if self.lockstep and cmd.period_ns < self.sample_ns:
                # Every period must hold a sample: the controller answers each period's first.
                raise Refusal(RefusalKind.VALUE, "period", cmd.period,
                              f"[{self.sample_ns / 1e9!r}, 10] [s] in lockstep (at least one sample interval)")
        except Refusal as exc:
            with self.cond:
                self.counters.refused_commands += 1
            self.log.refusal("PWM command", exc)
            return
        stamp = stamp_ns(msg)
        with self.cond:
            issued = (stamp - self.epoch_ns) / 1e9 if stamp else 0.0  # simulated time it was computed at
            now, period_start, period = self.clock.position()
            refusal = self.gate.check(issued, now, period)
            if refusal is not None:
                self.counters.refused_commands += 1
                self.log.refusal("PWM command", refusal)
                return
            if self.faults.drop():
                self.counters.dropped_commands = self.faults.dropped
                self.log.warn("dropped", f"fault injection: PWM command dropped ({self.faults.dropped} so far)")
                self.clock.dropped()
                return
            # Real time: a command computed in an earlier period than the one now
            # running missed its boundary. (Lockstep waits for it: never late.)
            if not self.lockstep and stamp and issued < period_start - 1e-9:
                self.counters.late_commands += 1
            self.clock.command(cmd)
            self.cond.notify_all()

    def claimed(self, info: MessageInfo) -> bool:
        """Is this command's publisher the one that holds the claim (or may now take it)?"""
        raw = info.get("publisher_gid")
        gid = bytes(raw["data"]) if isinstance(raw, dict) and raw.get("data") else None
        if "publisher_gid" not in info:
            self._claim_unsupported()
        alive = None
        if gid is not None and self.claim.holder is not None and gid != self.claim.holder \
                and time.monotonic() - self.alive_checked > 0.2:  # a graph query per refusal would cost
            self.alive_checked = time.monotonic()
            alive = [bytes(i.endpoint_gid) for i in self.command_publisher_infos()]
        with self.cond:
            now, _start, period = self.clock.position()
            verdict = self.claim.admit(gid, now, self.timeout_periods * period, alive)
            self.counters.foreign_commands = self.claim.refused
        if verdict is ClaimVerdict.REFUSED:
            holder, count = self.claim.holder, self.claim.refused
            self.log.warn("claim", lambda: (
                f"PWM command from {self.publisher_name(gid)} refused: {self.publisher_name(holder)} holds the "
                f"command claim ({count} refused so far; it passes on when the holder goes or is silent for the "
                "watchdog time, or on /cvt/release_command_claim)"))
            return False
        if verdict is not ClaimVerdict.HELD:
            self.get_logger().info(f"command claim {verdict.value}: {self.publisher_name(gid)} commands the plant")
        return True

    def _claim_unsupported(self) -> None:
        """rclpy before Kilted (Jazzy's 7.x) gives no publisher GID with a message: commands cannot be
        told apart by publisher, so the claim admits them all; say so when more than one could command."""
        now = time.monotonic()
        if now - self.alive_checked < 2.0:
            return
        self.alive_checked = now
        n = len(self.command_publisher_infos())
        if n > 1:
            self.log.warn("claim-unsupported", f"{n} publishers on the command topics, and this rclpy gives no "
                          "publisher GID with a message: the one-commander claim needs ROS 2 Kilted or newer, "
                          "so every publisher's commands are taken")

    def command_publishers(self) -> int:
        """Publishers in the graph on either command topic."""
        return sum(self.count_publishers(sub.topic_name) for sub in (self.commands, self.joint_commands))

    def command_publisher_infos(self) -> list[Any]:
        """The graph's endpoint info of every publisher on either command topic (one claim covers both)."""
        return [i for sub in (self.commands, self.joint_commands)
                for i in self.get_publishers_info_by_topic(sub.topic_name)]

    def publisher_name(self, gid: bytes | None) -> str:
        """The node that owns a command publisher, as the graph names it."""
        if gid is None:
            return "a publisher"
        for i in self.command_publisher_infos():
            if same_gid(bytes(i.endpoint_gid), gid) and not i.node_name.startswith("_NODE_NAME_UNKNOWN"):
                return f"{i.node_namespace.rstrip('/')}/{i.node_name}"
        return f"publisher {gid.hex()[:16]} (its node not yet named in the graph)"

    def on_release_claim(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.cond:
            was = self.claim.release()
        response.success = True
        response.message = ("command claim released: the next command's publisher takes it" if was is not None
                            else "no publisher held the command claim")
        self.get_logger().info(response.message)
        return response

    def on_sim_control(self, request: SimControlSrv.Request, response: SimControlSrv.Response) -> Any:
        """Pause, step N periods, run until a time, run: lockstep only (real time follows the wall clock)."""
        with self.cond:
            now = self.plant.period_start if self.lockstep else 0.0
            if not self.lockstep:
                ok, text = False, "simulated-time control needs clock_mode lockstep (real time follows the wall clock)"
            else:
                ok, text = self.sim_control.command(request.command, request.periods, request.time, now)
                self.cond.notify_all()
            response.success, response.message = ok, text
            response.state, response.sim_time = self.sim_control.state.value, now
        if ok:
            self.get_logger().info(f"sim control: {text}")
        else:  # rclpy's logger keeps one severity per call site
            self.get_logger().warning(f"sim control refused: {text}")
        return response

    def on_set_parameters(self, params: list[Parameter[Any]]) -> Any:
        try:
            mine = checked_changes(SETTINGS, params)
            model = checked_changes(FIELDS, params)
            checked_changes(FAULT_FIELDS, params)
            if not self.configured:
                return accepted()  # configure reads them all, and checks them together
            new = self.params.replace(**model) if model else self.params
        except ValueError as exc:
            self.get_logger().warning(f"parameter change refused: {exc}")
            return refused(str(exc))
        with self.cond:
            if "command_timeout_periods" in mine:
                self.timeout_periods = mine["command_timeout_periods"]
            if new != self.params:
                self.params = new
                self.clock.change(lambda p: self._apply_parameters(p, new))
            self.publish_parameters()
        return accepted()

    @staticmethod
    def _apply_parameters(plant: Plant, new: Any) -> None:
        plant.set_parameters(new)
        plant.set_torques(load_torque=roadload.load_torque(new, float(plant.state[W3])), input_torque=new.input_torque)

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.cond:
            self.plant = Plant(self.params, PwmCommand(period=self.params.pwm_period))
            self.gate.reset()
            self.counters.watchdog_active = False
            self.counters.watchdog_trips = 0
            self.clock.reset()  # real time: a new epoch, and the parameters again
            self.publish_parameters()
            self.cond.notify_all()
        response.success = True
        response.message = "plant reset to its initial state"
        return response

    # -- outputs ------------------------------------------------------------------
    def publish_parameters(self) -> None:
        """YAML of the model parameters and what maps samples to simulated time."""
        doc = {"model": self.params.as_dict(), "clock_mode": self.clock_mode, "sample_ns": self.sample_ns,
               "epoch_ns": self.epoch_ns, "command_timeout_periods": self.timeout_periods}
        self.streams.params.publish(String(data=yaml.safe_dump(doc, sort_keys=False)))

    def wait_acked(self, timeout: float) -> bool:
        """Until every reliable reader has acknowledged what was published (or the timeout) [s].

        The parameters too: a recorder that joined before the plant may have dropped the
        latched sample (it arrived before the reader knew the writer) and gets it only on
        resend; a short run must not end before that, or the bag cannot be resimulated.
        """
        return not unacknowledged(self.streams.all(), timeout)

    def live(self) -> tuple[Any, ...]:
        """PlantState's live fields now (node.cond held)."""
        c = self.counters
        c.sim_state = SIM_STATE_CODES[self.sim_control.state]
        c.lifecycle_state = LIFECYCLE_ACTIVE if self.active else LIFECYCLE_INACTIVE
        return c.live()

    def health(self) -> Status:
        """The last second: rate held, CPU per sample, overruns, commands refused, the watchdog (cvt_sim.health)."""
        c = self.counters
        d = self.deltas
        samples = d.new("samples", self.clock.published_samples)
        cpu = d.new("cpu", time.process_time())
        interval = self.sample_ns / 1e9
        per_sample = cpu / samples if samples else 0.0
        figures = {
            "overloaded": float(c.overloaded), "watchdog_active": float(c.watchdog_active),
            "cpu_per_sample_share": per_sample / interval if not self.lockstep else 0.0,
            "overrun_share": d.new("overruns", c.overruns) / samples if samples else 0.0,
            "new_refused_commands": d.new("refused", c.refused_commands),
            "new_foreign_commands": d.new("foreign", c.foreign_commands),
            "new_dropped_commands": d.new("dropped", c.dropped_commands),
            "new_late_commands": d.new("late", c.late_commands),
        }
        shown = {"clock_mode": self.clock_mode, "lifecycle_state": "active" if self.active else "inactive",
                 "sim_state": self.sim_control.state.value,
                 "publish_rate_hz": c.publish_rate, "samples_last_second": samples,
                 "cpu_per_sample_us": per_sample * 1e6, "samples_published": self.clock.published_samples,
                 "overruns": c.overruns, "late_commands": c.late_commands, "refused_commands": c.refused_commands,
                 "foreign_commands": c.foreign_commands, "dropped_commands": c.dropped_commands,
                 "watchdog_trips": c.watchdog_trips}
        return judge("plant", figures, shown)

    def fail(self, code: int) -> None:
        """End the process with ``code`` (run_node sees ``finished``)."""
        self.exit_code = code
        self.finished.set()

    def stop(self) -> None:
        if not self.configured:
            return
        self._stop_clock()
        if self.command_node is not self:
            self.command_node.destroy_node()
            self.command_node = self
        # What is still queued reaches its readers before we go. Acknowledgements come
        # with DDS heartbeats (Fast DDS: every 3 s), so both wait longer than one: a
        # recorder behind on a loaded machine still gets the run's tail. Lockstep,
        # whose keep-all queues may hold a reader's whole backlog, waits longer.
        # (Only a reader that never answers, such as a killed one, costs the full wait.)
        limit = 8.0 if self.lockstep else 4.0
        if rclpy.ok() and not self.wait_acked(limit):
            self.get_logger().warning(f"shutdown: some samples were not acknowledged by every reader within "
                                      f"{limit:g} s")
        self.clock.summary()

    def destroy_node(self) -> None:
        super().destroy_node()
        # rclpy's LifecycleNode leaves its state machine, which holds the rcl node, to the
        # collector: node and DDS participant outlived rclpy's shutdown and went during the
        # interpreter's exit, where a crash has no Python frame. Destroyed here, they go now.
        self._state_machine.destroy_when_not_in_use()


def main(args: list[str] | None = None) -> None:
    run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    main()
