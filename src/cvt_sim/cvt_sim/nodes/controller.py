"""``controller``: torque setpoint in, one PWM command per period out.

Subscribes ``/cvt/torque_setpoint`` (std_msgs/Float64, N*m: positive drives
through the clutch, negative brakes regeneratively through the brake, zero
releases both), ``/cvt/torque_preview`` (TorquePreview: the reference
ahead, for ``predictive``) and ``/cvt/period_state`` (``state_topic``: the
plant's first state sample of each period, as on ``/cvt/state``). On that
sample it predicts, with the exact model and the measured state, the state
at the next period boundary and sends the command for that period, chosen
by ``strategy`` (cvt_sim.model.strategy):

- ``threshold``: the paper's rule, on until the spring torque exceeds the
  reference by ``threshold_margin`` (1 %), the switch instant predicted
  (a 0.3 ms pulse falls between samples);
- ``optimal``: the paper's Optimization I, the on-time minimising the
  predicted integral of (y - T)^2 over the period;
- ``predictive``: the on-times over ``horizon`` periods minimising the
  predicted error against the previewed reference (the setpoint held where
  no preview covers the horizon).

Every on-time obeys ``min_dwell`` and ``max_duty``. ``period_mode``:
``fixed`` (``pwm_period``), ``adaptive`` (from output speed and torque,
in [``min_pwm_period``, ``max_pwm_period``]) or ``auto`` (adaptive for
``predictive`` only). A setpoint that is not finite or beyond the spring's
capacity (``max_spring_torque``) is refused with a logged reason; the last
valid one is kept.

Previews are merged as they arrive (the last ``PREVIEW_KEEP`` seconds of
points kept), so a controller behind its setpoint node still reads the
reference at its own sample's time. On simulated time (lockstep) an answer
whose reference the newest preview does not yet reach waits for one that
does (at most ``PREVIEW_WAIT`` of wall time, and not again until a preview
arrives): the reference, and so the run, is then the same however the
setpoint node's scheduling went.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Collection
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rclpy.timer import Timer
from std_msgs.msg import Float64

from cvt_sim_interfaces.msg import PlantState, TorquePreview
from cvt_sim_interfaces.msg import PwmCommand as PwmCommandMsg

from ..health import Deltas, Status, judge
from ..model import Plant, PwmCommand
from ..model.params import FIELDS, FieldSpec
from ..model.predictive import PREDICTIVE_FIELDS
from ..model.preview import Preview
from ..model.strategy import CONTROLLER_FIELDS, FIT_WINDOW, ControllerSettings, PwmController, Reference, Strategy
from ..model.switching import LIMIT_FIELDS, PERIOD_FIELDS
from ..wire.convert import StateSample, Wire, stamp_ns, state_sample
from .base import CvtNode, RateLimitedLog, accepted, checked_changes, refused, ros_time, run_node, take_queued
from .diagnostics import DiagnosticsPublisher
from .qos import COMMAND_QOS, LATEST_QOS, QUIET_PUB, QUIET_SUB, REALTIME_CONTROL_QOS, STREAM_QOS
from .ready import ReadyMarker
from .topics import PERIOD_STATE

PREVIEW_KEEP = 2.0  # [s] of points kept from earlier previews
# [s] of wall time a lockstep answer waits for a preview reaching its reference: a
# setpoint node started before the plant may take a few seconds to discover its /clock.
PREVIEW_WAIT = 5.0
# [s] of wall time a lockstep command waits for every reader of /cvt/pwm_cmd in the graph to match.
MATCH_WAIT = 2.0

SHARES_KEPT = 100_000  # solves whose time share the exit summary reports
# Real time: the shortest adaptive period is GUARD_FACTOR times the slowest of the last
# GUARD_WINDOW answers (sample instant to command) but the GUARD_SPARED slowest (see solve_guard).
GUARD_WINDOW = 50
GUARD_SPARED = 2
GUARD_FACTOR = 1.25

# Every setting of the controller, each row with its range (the model's come on top).
SETTINGS = (*CONTROLLER_FIELDS, *LIMIT_FIELDS, *PERIOD_FIELDS, *PREDICTIVE_FIELDS)
# The node's own.
NODE_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("wait_for_setpoint", "", "real time: hold the plant's clock until a setpoint has arrived, for a "
              "launch that starts a setpoint node (lockstep waits for the first reference anyway)", kind=bool,
              default=False, read_only=True),
    FieldSpec("state_topic", "", "the plant's state to answer (PlantState): /cvt/period_state carries each "
              "period's first sample alone; /cvt/state every sample (twenty to fifty a period to screen)",
              kind=str, choices=(PERIOD_STATE, "/cvt/state"), default=PERIOD_STATE, read_only=True),
)


def solve_guard(recent: Collection[float]) -> float:
    """The shortest period [s] a real-time controller whose recent answers took these times [s]
    (from the answered sample's instant to the command) may choose.

    An answer to the first sample of a period is the command for the next one, so
    it has a whole period: the next period must outlast the next answer. The
    margin covers their spread; the slowest few are spared, so that one preemption
    on a busy machine does not lengthen the next fifty periods (it may make one
    command late, which the plant counts and runs from the next boundary).
    """
    if not recent:
        return 0.0
    ranked = sorted(recent)
    return GUARD_FACTOR * ranked[max(len(ranked) - 1 - GUARD_SPARED, 0)]


def keep_recent(values: list[float], value: float) -> None:
    """Append ``value``, keeping at least the last SHARES_KEPT (trimmed now and then, not per call)."""
    values.append(value)
    if len(values) > 2 * SHARES_KEPT:
        del values[:-SHARES_KEPT]


def answer_time(now_ns: int, stamp_ns: int, received_ns: int, lags: deque[int]) -> float:
    """Real time: from a sample's instant (its stamp [ns]) to now [s], so that the wait for it to
    arrive and be taken counts too (on a busy machine as much as the solve).

    From its reception (``received_ns``, on this host's clock, as ``now_ns``), plus how much
    longer than the shortest of the recent answered samples' ``lags`` (stamp to reception,
    which this one joins) it took to arrive: a sample the plant published late. The stamp is
    on the plant's clock: an offset between the two clocks (the plant on another host, or a
    clock stepped during the run) is in every lag alike, and so in none of these times.
    Without a reception time (0), from the stamp.
    """
    if received_ns <= 0:
        return (now_ns - stamp_ns) / 1e9
    lag = received_ns - stamp_ns
    lags.append(lag)
    return (now_ns - received_ns + lag - min(lags)) / 1e9


class ControllerNode(CvtNode):
    def __init__(self) -> None:
        super().__init__("controller")
        self.params = self.declare_model()
        # A bad value stops the node naming the field and its range.
        self.ctrl = PwmController(ControllerSettings.from_parameters(self.declare_settings(SETTINGS)))
        own = self.declare_settings(NODE_FIELDS)
        self.model = Plant(self.params)
        self.ctrl.warm_up(self.model)
        self.preview: Preview | None = None  # merged: the newest and up to PREVIEW_KEEP before it
        self.preview_length = 0.0  # the newest preview's span [s]
        self.waiting: tuple[StateSample, float] | None = None  # lockstep: an answer held for a preview, since
        self.backlog: list[StateSample] = []  # states that arrived meanwhile, answered in order after it
        self.preview_waits = 0
        self.preview_stalled = False  # a wait timed out: none again until a preview arrives
        self.solves = 0
        # Real time: the last answers, sample instant to command [s] (answer_time), and the
        # last answered samples' lags from their stamp to their reception [ns].
        self.recent_answers: deque[float] = deque(maxlen=GUARD_WINDOW)
        self.recent_lags: deque[int] = deque(maxlen=GUARD_WINDOW)
        self.solve_shares: list[float] = []  # each solve's time per period it decided [-], the last SHARES_KEPT
        self.cpu_shares: list[float] = []  # and its CPU time's (the rest of the wall time waited for a CPU)
        self.answer_times: list[float] = []  # real time: each answer's time from its sample's instant [s], as many
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.previewed = 0  # solves that had a preview covering their horizon
        self.fallbacks = 0  # solves on the last setpoint message (no preview covered the sample)
        self.setpoint = 0.0
        self.setpoint_received = False
        self.sent_for: int = -1  # period index the last command was computed for
        self.epoch: int | None = None  # the plant's stamp at simulated time 0 [ns]
        self.current = PwmCommand(period=self.params.pwm_period)
        self.log = RateLimitedLog(self)
        self.pub = self.create_publisher(PwmCommandMsg, "/cvt/pwm_cmd", COMMAND_QOS, event_callbacks=QUIET_PUB)
        self.unsent: PwmCommandMsg | None = None  # a command waiting for the plant's reader to match
        self.unsent_timer: Timer | None = None
        self.unsent_since = 0.0  # when the held command was held [monotonic s]
        # The state first (the executor serves subscriptions in creation order), and
        # only the latest setpoint kept: a flood of setpoints never delays a command.
        # On simulated time (lockstep) every state and preview must arrive; in real
        # time a lost one must not stall the ones behind it. Setpoints are events
        # (one may be published once): reliable either way.
        control = STREAM_QOS if self.sim_time else REALTIME_CONTROL_QOS
        # Raw, and drained whole on each wake-up: one executor round per message cost more
        # than everything else the controller does (in lockstep, twenty thousand a second).
        self.wire = Wire()
        self.state_sub = self.create_subscription(PlantState, own["state_topic"], self.on_state_data, control,
                                                  raw=True, event_callbacks=QUIET_SUB)
        self.create_subscription(Float64, "/cvt/torque_setpoint", self.on_setpoint, LATEST_QOS)
        self.create_subscription(TorquePreview, "/cvt/torque_preview", self.on_preview,
                                 LATEST_QOS if self.sim_time else REALTIME_CONTROL_QOS)
        # The plant waits for this before its first sample: the state reader matched, and with
        # wait_for_setpoint in real time a setpoint in hand. The real-time plant does not wait for
        # answers, and a setpoint published before both sides of its link had matched is lost: on
        # a loaded machine the run started without one for up to a second (the setpoint node
        # repeats its profile's first value until the plant starts).
        waits = own["wait_for_setpoint"] and not self.sim_time
        self.ready = ReadyMarker(self, lambda: [self.state_sub], (lambda: self.setpoint_received) if waits else None)
        if self.sim_time:
            # Wall time: simulated time stands still while the plant waits for us.
            self.create_timer(0.05, self.check_wait, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.refuse_unknown_overrides()
        self.deltas = Deltas(default=0.0)  # the first report counts from the start
        self.diagnostics = DiagnosticsPublisher(self, self.health)
        s = self.ctrl.settings
        period = (f"adaptive period [{s.adaptive.min_period:g}, {s.adaptive.max_period:g}] s" if s.adapts
                  else f"period {self.params.pwm_period:g} s")
        self.get_logger().info(f"controller: {s.strategy.value} strategy, {period}, min dwell {s.limits.min_dwell:g} s")

    def health(self) -> Status:
        """The last second's solves against their periods (cvt_sim.health)."""
        new = int(self.deltas.new("solves", self.solves))
        held = self.deltas.new("guard_held", self.ctrl.guard_held)
        shares = self.solve_shares[-new:] if new else []
        cpu = self.cpu_shares[-new:] if new else []
        figures = {"solve_share_max": max(shares) if shares else 0.0, "guard_share": held / new if new else 0.0}
        # Beside the wall-time shares, the CPU time's: how much of a slow solve waited for a CPU.
        shown = {"strategy": self.ctrl.settings.strategy.value, "horizon": self.ctrl.horizon, "solves_last_second": new,
                 "solve_share_p50": float(np.median(shares)) if shares else 0.0,
                 "solve_cpu_share_max": max(cpu) if cpu else 0.0, "period_s": self.current.period,
                 "worst_solve_ms": self.ctrl.worst_solve_time * 1e3, "solves": self.solves,
                 "guard_held": self.ctrl.guard_held}
        return judge("controller", figures, shown)

    def on_set_parameters(self, params: list[Parameter]) -> Any:
        """strategy and threshold_margin may change while running; the rest is read-only (rclpy refuses it)."""
        try:
            mine = checked_changes(SETTINGS, params)
            model = checked_changes(FIELDS, params)
            new = self.params.replace(**model) if model else self.params
        except ValueError as exc:
            return refused(str(exc))
        if "strategy" in mine:
            self.ctrl.settings.strategy = Strategy(mine["strategy"])
            self.ctrl.reset()
        if "threshold_margin" in mine:
            self.ctrl.settings.threshold_margin = mine["threshold_margin"]
        if new != self.params:
            self.params = new
            self.model = Plant(new)
        return accepted()

    def on_setpoint(self, msg: Float64) -> None:
        value = msg.data
        cap = self.params.max_spring_torque
        if not math.isfinite(value) or abs(value) > cap:
            self.log.warn("setpoint", f"torque setpoint {value!r} refused: allowed finite values in "
                          f"[-{cap:g}, {cap:g}] N*m (max_spring_torque); keeping {self.setpoint:g} N*m")
            return
        self.setpoint = float(value)
        self.setpoint_received = True
        if self.waiting is not None:
            self.resume()

    def on_preview(self, msg: TorquePreview) -> None:
        cap = self.params.max_spring_torque
        values = list(msg.torque)
        if not (math.isfinite(msg.interval) and msg.interval > 0.0) or not values \
                or not all(math.isfinite(v) and abs(v) <= cap for v in values):
            self.log.warn("preview", f"torque preview refused: interval must be > 0 [s] and every torque finite "
                          f"in [-{cap:g}, {cap:g}] N*m (max_spring_torque), got interval {msg.interval!r}, "
                          f"{len(values)} points")
            return
        new = Preview(stamp_ns(msg), float(msg.interval), np.array(values, dtype=float))
        self.preview_length = new.interval * (new.torque.size - 1)
        self.preview = new if self.preview is None else self.preview.merged(new, PREVIEW_KEEP)
        self.preview_stalled = False
        if self.waiting is not None:
            self.resume()

    def reference(self, t_now: float, t_next: float, horizon: float) -> tuple[Reference, str]:
        """The reference from the next boundary (simulated time t_next [s]) on, and where it came from.

        A strategy that looks ahead: the preview where it covers t_next (its last
        value held beyond its end): "horizon" where it covers the whole horizon,
        else "ahead". The paper's rules, and a look-ahead without a preview: the
        setpoint held at its value now (t_now, the sample's time), read from the
        preview where it covers that instant ("now"; in lockstep the setpoint
        topic may lag simulated time), else the last setpoint received ("setpoint").
        """
        held = self.setpoint
        preview, epoch = self.preview, self.epoch
        if preview is None or epoch is None:
            return (lambda tau: held), "setpoint"
        # The points' times once per answer: a predictive solve reads the reference
        # at many instants.
        times, values = preview.times(epoch), preview.torque
        t0, t_end = float(times[0]), float(times[-1])

        def at(t: float) -> float:
            return float(np.interp(t, times, values))  # linear, the end values held beyond

        if self.ctrl.settings.capabilities.looks_ahead and t0 <= t_next + 1e-9 <= t_end + 2e-9:
            # Past its last point the preview's last value holds (a setpoint node behind simulated time).
            kind = "horizon" if t_next + horizon <= t_end + 1e-9 else "ahead"
            return (lambda tau: at(t_next + tau)), kind
        if t0 <= t_now + 1e-9 <= t_end + 2e-9:
            now = at(t_now)
            return (lambda tau: now), "now"
        return (lambda tau: held), "setpoint"

    def preview_behind(self, t_now: float, t_next: float, horizon: float) -> bool:
        """Does the newest preview stop short of this answer's reference, where a later one would not?

        A preview as long as the newest, made at the sample's time, would reach
        it: the setpoint node is behind (simulated time has reached t_now, so it
        will catch up). A preview too short for that is never waited for; the
        first one is, where a node publishes previews.
        """
        if self.epoch is None or self.preview_stalled:
            return False  # no sample yet, or the preview source has gone quiet
        if self.preview is None:
            # None yet: wait for the first reference, a preview or, where no node publishes
            # previews, a setpoint (a setpoint node that starts its profile at the plant's
            # first sample publishes both then). Not waiting because no preview publisher
            # was discovered yet made a loaded machine's run start from a setpoint of 0.
            return not self.setpoint_received or self.count_publishers("/cvt/torque_preview") > 0
        need = t_next + horizon if self.ctrl.settings.capabilities.looks_ahead else t_now
        _, t_end = self.preview.span(self.epoch)
        return t_end + 1e-9 < need and self.preview_length >= need - t_now

    def resume(self, *, forced: bool = False) -> None:
        """Answer the held state (with what preview there is, if ``forced``), then those behind it."""
        if self.waiting is None:
            return
        msg, _ = self.waiting
        if not forced and self.preview_behind(*self._times(msg)):
            return
        self.waiting = None
        queued, self.backlog = self.backlog, []
        self.answer(msg)
        for i, m in enumerate(queued):
            self.on_state(m)
            if self.waiting is not None:  # held again: the rest wait behind it
                self.backlog = queued[i + 1:] + self.backlog
                return

    def check_wait(self) -> None:
        if self.waiting is not None and time.monotonic() - self.waiting[1] > PREVIEW_WAIT:
            t_now = self._times(self.waiting[0])[0]
            span = (0.0, 0.0) if self.preview is None or self.epoch is None else self.preview.span(self.epoch)
            self.log.warn("preview_wait", f"no torque preview reached the reference of the sample at {t_now:.3f} s "
                          f"within {PREVIEW_WAIT:g} s of wall time (the last covers {span[0]:.3f}..{span[1]:.3f} "
                          "s): answering with it, and waiting for none until a preview arrives")
            self.preview_stalled = True
            self.resume(forced=True)

    def on_state_data(self, data: bytes, info: dict[str, Any]) -> None:
        """A serialized state, then every one already queued behind it."""
        self._take(data, info)
        for got, got_info in take_queued(self.state_sub):
            self._take(got, got_info)

    def _take(self, data: bytes, info: dict[str, Any]) -> None:
        """One serialized state: screened on its first fields, decoded only when it is answered
        or held (most are passed by: one answer per period, twenty to fifty samples)."""
        received = int(info.get("received_timestamp", 0) or 0)
        head = self.wire.state_head(data)
        if head is None or self.waiting is not None:
            self.on_state(self._decoded(data, received))
            return
        stamp, k, start, t_in = head
        if self._screen(stamp, k, start + t_in, t_in):
            self._proceed(self._decoded(data, received))

    def _decoded(self, data: bytes, received: int) -> StateSample:
        rec = self.wire.state_record(data)
        return state_sample(rec if rec is not None else deserialize_message(data, PlantState))._replace(
            received_ns=received)

    def _times(self, msg: StateSample) -> tuple[float, float, float]:
        """(sample time, next boundary, reference horizon) [s] of an answer to ``msg``."""
        return msg.time, msg.period_start + self.current.period, self.ctrl.settings.reference_horizon

    def on_state(self, msg: StateSample) -> None:
        if self.waiting is not None:
            self.backlog.append(msg)
            return
        if self._screen(msg.stamp_ns, msg.period_index, msg.time, msg.time_in_period):
            self._proceed(msg)

    def _screen(self, stamp: int, k: int, t: float, time_in_period: float) -> bool:
        """Follow the plant's time origin from a state's stamp [ns], period index, time and time
        in its period [s]; True for the state this period is answered on."""
        # The plant's time origin: stamp less its simulated time. A reset or a
        # restarted plant moves it (or sends the period index back): it runs no
        # command of ours now.
        epoch = stamp - round(t * 1e9)
        moved = self.epoch is not None and abs(epoch - self.epoch) > 0.5e9 * self.current.period
        if k < self.sent_for or moved:
            self.get_logger().info(f"plant restarted or reset (period {self.sent_for} -> {k}, time origin moved "
                                   f"{0 if self.epoch is None else (epoch - self.epoch) / 1e9:+.3f} s): "
                                   "resynchronising")
            self.sent_for = -1
            self.current = PwmCommand(period=self.params.pwm_period)
            self.ctrl.reset()
            self.recent_lags.clear()
        self.epoch = epoch
        return not (k <= self.sent_for or time_in_period > 0.5 * self.current.period)  # once, early in it

    def _proceed(self, msg: StateSample) -> None:
        """Answer the state a period is answered on, or hold it for a preview that reaches it."""
        if self.sim_time and self.preview_behind(*self._times(msg)):
            self.preview_waits += 1
            self.waiting = (msg, time.monotonic())
            return
        self.answer(msg)

    def answer(self, msg: StateSample) -> None:
        """The command for the period after the one ``msg`` is in: predicted, decided, published."""
        k = msg.period_index
        t_now, t_next, horizon = self._times(msg)
        model = self.model
        model.reset(self.current)  # the command the plant is running now (sent a period ago)
        model.set_torques(load_torque=msg.load_torque, input_torque=msg.input_torque)
        model.offset = min(float(msg.time_in_period), self.current.period)
        model.set_state(msg.state)
        # Where will the machine be when the next period starts? (advance_to closes
        # the period there, so the model then stands at that period's start.)
        model.advance_to(model.period_end)
        self.sent_for = k
        s = self.ctrl.settings
        reference, source = self.reference(t_now, t_next, horizon)
        self.previewed += source == "horizon"  # a preview covered the whole horizon
        self.fallbacks += source == "setpoint"
        cmd = self.ctrl.decide(model, reference, self.params.pwm_period)
        self.solves += 1
        keep_recent(self.solve_shares, self.ctrl.last_solve_time / cmd.period)
        keep_recent(self.cpu_shares, self.ctrl.last_solve_cpu / cmd.period)
        # Real time: a command must be ready before its boundary (lockstep waits for
        # it), so the adaptive period stays above the guard (solve_guard), and a solve
        # that took most of what was left is reported.
        left = self.current.period - float(msg.time_in_period)
        if not self.sim_time:
            since = answer_time(self.get_clock().now().nanoseconds, msg.stamp_ns, msg.received_ns, self.recent_lags)
            self.recent_answers.append(max(self.ctrl.last_solve_time, since))
            keep_recent(self.answer_times, self.recent_answers[-1])
            self.ctrl.period_floor = solve_guard(self.recent_answers)
            floor = self.ctrl.period_floor
            if self.ctrl.fit_horizon():  # the answers to come are a shorter horizon's: a fresh guard
                self.recent_answers.clear()
                self.ctrl.period_floor = 0.0
                self.get_logger().warning(
                    f"predictive: horizon {self.ctrl.horizon + 1}'s solves held the period above the adaptive "
                    f"rule's in most of the last {FIT_WINDOW} decisions (guard {floor * 1e3:.1f} ms): horizon "
                    f"{self.ctrl.horizon} from now on (fit_horizon; a faster machine, or fit_horizon false, "
                    "keeps it)")
            waited = since - self.ctrl.last_solve_time
            if waited > 0.5 * left:
                self.log.warn("slow_answer", f"a sample at {msg.time:.3f} s was answered {since * 1e3:.1f} ms after "
                              f"its instant, {self.ctrl.last_solve_time * 1e3:.1f} ms of it the solve: it waited "
                              f"{waited * 1e3:.1f} ms to arrive and be taken, of the {left * 1e3:.1f} ms left in "
                              "its period (a busy machine or executor)")
        if not self.sim_time and self.ctrl.last_solve_time > 0.5 * left:
            self.log.warn("slow_solve", f"{s.strategy.value}: a solve took {self.ctrl.last_solve_time * 1e3:.1f} ms of "
                          f"the {left * 1e3:.1f} ms left in the period (worst so far "
                          f"{self.ctrl.worst_solve_time * 1e3:.1f} ms); raise min_pwm_period or lower horizon")
        self.current = cmd
        out = PwmCommandMsg()
        # Stamped with when it was computed: on simulated time that is the sample's
        # instant (the plant waits meanwhile), which makes a lockstep run's commands
        # the same however /clock reached this node; in real time the ROS clock.
        out.header.stamp = ros_time(msg.stamp_ns) if self.sim_time else self.get_clock().now().to_msg()
        out.actuator = int(cmd.actuator)
        out.period = cmd.period
        out.on_time = cmd.on_time
        out.torque_reference = cmd.torque_reference
        self.send(out)

    def send(self, out: PwmCommandMsg) -> None:
        """Publish, or hold until the plant's reader has matched.

        The plant's first sample can arrive before this writer has matched the
        plant's command reader; a command published then is lost, and a lockstep
        plant would wait for it forever.
        """
        if self._readers_matched():
            self.pub.publish(out)
            return
        self.unsent = out
        self.unsent_since = time.monotonic()
        if self.unsent_timer is None:
            self.unsent_timer = self.create_timer(0.005, self._send_unsent,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _readers_matched(self) -> bool:
        """Some reader is matched to the command writer; on simulated time, every reader the graph
        shows (a recorder's, matched first, must not stand for the plant's), for at most
        MATCH_WAIT of wall time: a reader that never matches (another QoS) then holds nothing up."""
        n = self.pub.get_subscription_count()
        if n == 0:
            return False
        if not self.sim_time or n >= self.count_subscribers(self.pub.topic_name):
            return True
        if self.unsent is not None and time.monotonic() - self.unsent_since > MATCH_WAIT:
            self.log.warn("unmatched", f"{self.pub.topic_name}: {self.count_subscribers(self.pub.topic_name) - n} "
                          f"of its readers not matched to this writer after {MATCH_WAIT:g} s (incompatible QoS?): "
                          "sending to the others")
            return True
        return False

    def _send_unsent(self) -> None:
        if self.unsent is not None and self._readers_matched():
            self.pub.publish(self.unsent)
            self.unsent = None
        if self.unsent is None and self.unsent_timer is not None:
            self.destroy_timer(self.unsent_timer)
            self.unsent_timer = None

    def stop(self) -> None:
        self.get_logger().info(f"{self.solves} commands ({self.previewed} with a preview covering the horizon, "
                               f"{self.fallbacks} on the last setpoint message, {self.preview_waits} waited "
                               f"for a preview); "
                               f"worst solve {self.ctrl.worst_solve_time * 1e3:.2f} ms"
                               + (f"; horizon {self.ctrl.horizon} at the end"
                                  if self.ctrl.settings.capabilities.multi_period else ""))
        if self.solve_shares:
            q = np.percentile(self.solve_shares[-SHARES_KEPT:], [50, 99, 100])
            self.get_logger().info(f"solve time per period: p50 {q[0]:.4f}, p99 {q[1]:.4f}, max {q[2]:.4f} "
                                   f"(last {min(len(self.solve_shares), SHARES_KEPT)} solves)")
            c = np.percentile(self.cpu_shares[-SHARES_KEPT:], [50, 99, 100])
            self.get_logger().info(f"solve CPU time per period: p50 {c[0]:.4f}, p99 {c[1]:.4f}, max {c[2]:.4f} "
                                   "(the rest of the solve time waited for a CPU)")
        if self.answer_times:
            a = np.percentile(self.answer_times[-SHARES_KEPT:], [50, 99, 100]) * 1e3
            self.get_logger().info(f"answers from the sample's instant: p50 {a[0]:.2f} ms, p99 {a[1]:.2f} ms, max "
                                   f"{a[2]:.2f} ms; the solve guard lengthened {self.ctrl.guard_held} of "
                                   f"{self.solves} periods")


def main(args: list[str] | None = None) -> None:
    run_node(ControllerNode, "controller", args)


if __name__ == "__main__":
    main()
