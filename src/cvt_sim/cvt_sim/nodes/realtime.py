"""The plant's real-time clock: periods planned ahead, every message published at its instant.

Two threads share the plan list under the node's condition:

- the *planner* (ordinary priority) keeps the period being published and
  the next one computed and serialized: :func:`run_period` from the end of
  the last plan, with the command that arrived for it (or the watchdog's
  release, or a repeat). A command, a parameter change or a reset drops
  the plans it changes and the planner computes them again;
- the *publisher* (SCHED_FIFO where permitted) only waits, stamps and
  publishes: it sleeps to the wall-clock instant of the next message's
  stamp, takes it and publishes the pre-serialized bytes. A period's
  report goes out at its end, and taking it latches the next period: a
  command that arrives before the boundary instant runs from it.

Simulated time is the truth: sample k is published at the wall-clock
instant of its stamp, or, when the wake-up is late, at once with the same
stamp (counted in ``overruns`` when a whole interval late). The overload
monitor (:mod:`cvt_sim.timing`) turns a backlog that does not clear into
one loud error and the ``overload_policy``.
"""

from __future__ import annotations

import bisect
import os
import statistics
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..model import Actuator, Plant, PwmCommand
from ..model.engine import run_period
from ..timing import Lateness, OverloadMonitor, OverloadPolicy, Verdict, degraded_stride
from ..wire.convert import EncodedPeriod
from .threads import run_guarded

if TYPE_CHECKING:
    from collections.abc import Callable

    from .plant import PlantNode

# Simulated time 0 lies this far ahead of the instant the clock starts (or is reset)
# [s]: the first period is planned before its first sample is due.
LEAD = 0.05
# The next period is planned once its command has come, or, on the last command, this long
# [s] plus PLAN_LEAD_FACTOR times the median of the last PLAN_TIMES_KEPT plans' wall times
# before it starts: a plan made before the command comes is made again when it does.
PLAN_LEAD = 0.002
PLAN_LEAD_FACTOR = 2.0
PLAN_TIMES_KEPT = 21


@dataclass
class Plan:
    """One period, computed and serialized ahead of its instants."""

    index: int
    start: Plant             # the plant where the plan starts (for a change in mid-period)
    end: Plant               # the plant after it: the next period's start
    msgs: EncodedPeriod
    watchdog_trip: bool      # this period runs released by the watchdog
    times: list[int]         # msgs.times_ns as Python ints (bisect)
    begun: bool = False      # its first message has gone out


class RealtimeClock:
    def __init__(self, node: PlantNode) -> None:
        self.node = node
        self.cond = node.cond
        self.policy = OverloadPolicy(node.settings["overload_policy"])
        self.priority = int(node.settings["thread_priority"])
        self.spin_s = float(node.settings["spin_before_deadline_s"])
        self.plans: list[Plan] = []
        self.base: Plant = node.plant    # where the next plan starts when there is none (the last one's end)
        self.gen = 0                     # bumped whenever plans are dropped
        self.next_command: tuple[int, PwmCommand] | None = None  # (the period it is for, the command)
        self.last_command_period = 0
        self.delayed: list[tuple[float, PwmCommand]] = []  # (monotonic due time, command)
        self.stride = 1                  # publish every stride-th sample of the grid (degrade)
        self.last_ns = -1                # simulated time of the last sample published [ns]
        self.wall0 = 0.0                 # monotonic instant of simulated time 0
        self.started = False
        self.reset_wall = False
        self.lateness = Lateness()
        self.monitor = OverloadMonitor(node.sample_ns / 1e9)
        self.published_samples = 0
        self.published_cycles = 0
        self.plan_waits = 0              # deadlines reached before their plan was ready
        self.just_published = threading.Event()  # set by each sample published: the planner's cue
        self.plan_times: deque[float] = deque(maxlen=PLAN_TIMES_KEPT)  # the last plans' wall times [s]
        self.plans_made = 0              # plans computed, kept or not
        self.refused: dict[str, int] = {}  # per topic, messages a writer refused (a reader too far behind)
        self.busy = (0.0, 0.0)           # the publishing thread's (CPU, wall) time while it ran [s]
        self.reading = (True, True, True, True)  # which sample streams have readers (Streams.read), once a period
        # The period whose first sample went out on /cvt/period_state: by index, since a change in
        # mid-period replans the rest of it, and that plan's first sample is not the period's.
        self.stated_period = -1
        self.publisher = threading.Thread(target=self._guarded, args=(self._publish_loop,), name="cvt-publish",
                                          daemon=True)
        self.planner = threading.Thread(target=self._guarded, args=(self._plan_loop,), name="cvt-plan",
                                        daemon=True)

    # -- the node's side (node.cond held) -------------------------------------------
    def start(self) -> None:
        self.publisher.start()
        self.planner.start()

    def join(self, timeout: float) -> None:
        for t in (self.publisher, self.planner):
            t.join(timeout)

    def position(self) -> tuple[float, float, float]:
        """(now, start of the period being published, its length) [s], simulated."""
        now = max(self.last_ns, 0) / 1e9
        if self.plans:
            p = self.plans[0]
            return now, p.start.period_start, p.start.command.period
        return now, self.base.period_start, self.base.command.period

    def command(self, cmd: PwmCommand) -> None:
        delay = self.node.faults.settings.command_delay
        if delay > 0:
            self.delayed.append((time.monotonic() + delay, cmd))
        else:
            self._take_command(cmd)

    def dropped(self) -> None:
        """A command lost to fault injection: real time runs on with the last one."""

    def activated(self) -> None:
        """Active (lifecycle): the watchdog is armed afresh and counts from now, not from the last
        command before; the switches stay released (deactivation's command) until a command comes."""
        self.last_command_period = self._current_index()
        self.node.counters.watchdog_active = False

    def change(self, apply: Callable[[Plant], None]) -> None:
        """Apply a change to the plant from the last published sample on; plans from there again."""
        if self.plans:
            p0 = self.plans[0]
            base = p0.start.clone()
            base.advance_to(max(self.last_ns / 1e9, base.time))
        else:
            base = self.base
        apply(base)
        self.base = base
        self._drop_plans(0)

    def reset(self) -> None:
        """Back to the node's (fresh) plant; simulated time 0 starts again LEAD from the publisher's next wake."""
        self.base = self.node.plant
        self.started = False
        self.next_command = None
        self.last_command_period = 0
        self.delayed.clear()
        self.last_ns = -1
        self.stated_period = -1
        self.reset_wall = True
        self._drop_plans(0)

    def summary(self) -> None:
        log = self.node.get_logger()
        refused = "".join(f", {t} {n}" for t, n in sorted(self.refused.items()))
        log.info(f"published {self.published_samples} samples and {self.published_cycles} period reports "
                 f"({self.plan_waits} deadlines reached before their period was planned, "
                 f"{sum(self.refused.values())} messages refused by a writer{refused}); "
                 f"{self.plans_made} periods planned")
        log.info(f"timing: {self.lateness.summary()}; {self.node.counters.overruns} overruns")
        cpu, wall = self.busy
        if wall > 0:
            log.info(f"publishing thread: {cpu:.3f} s of CPU in {wall:.3f} s, busy share {cpu / wall:.3f}")

    def _current_index(self) -> int:
        """The period being published (or about to be: the last plan's end, not planned yet)."""
        return self.plans[0].index if self.plans else self.base.period_index

    def _take_command(self, cmd: PwmCommand) -> None:
        """A command runs from the next boundary: the period after the one being published."""
        current = self._current_index()
        self.next_command = (current + 1, cmd)
        self.last_command_period = current
        c = self.node.counters
        if c.watchdog_active:
            c.watchdog_active = False
            self.node.get_logger().info("watchdog: commands are back, switching resumes")
        self._drop_plans(1)

    def _drop_plans(self, keep: int) -> None:
        del self.plans[keep:]
        self.gen += 1
        self.cond.notify_all()

    # -- the planner ------------------------------------------------------------------
    def _plan_loop(self) -> None:
        node = self.node
        while node.running:
            with self.cond:
                while node.running and (wait := self._plan_wait()) is not None:
                    self.cond.wait(wait)
                if not node.running:
                    return
            # Compute just after a sample went out, so that the work (a fraction of a
            # millisecond) falls between deadlines: the publisher needs the GIL to wake,
            # and a planner preempted while holding it made samples late.
            if self.plans:
                self.just_published.clear()
                self.just_published.wait(self.node.sample_ns * self.stride / 1e9)
            with self.cond:
                if self._plan_wait() is not None:  # reset meanwhile: no plan on the old time origin
                    continue
                gen = self.gen
                base = (self.plans[-1].end if self.plans else self.base).clone()
                cmd, trip = self._command_for(base) if base.offset == 0.0 else (None, False)
                sample_ns = node.sample_ns * self.stride
                epoch = node.epoch_ns
            t0 = time.monotonic()
            start = base.clone()
            run = run_period(base, sample_ns, cmd)
            msgs = node.wire.encode_period(run, epoch, node.faults, base.params)
            plan = Plan(run.period_index, start, base, msgs, trip, msgs.times_ns.tolist())
            self.plan_times.append(time.monotonic() - t0)
            self.plans_made += 1
            with self.cond:
                if gen == self.gen:
                    self.plans.append(plan)
                    self.cond.notify_all()

    def _plan_wait(self) -> float | None:
        """How long [s] the planner waits before it plans the next period (node.cond held); None: now.

        It plans nothing before the clock starts (a plan carries the time origin in its stamps),
        nor more than the period being published and the next. That next one it plans once its
        command has come, or, on the last command, the plan lead before the period starts (a plan
        on the last command is made again when the command comes, and the controller's answer
        usually comes in time).
        """
        if not self.started or len(self.plans) >= 2:
            return 0.5
        if not self.plans:
            return None
        # (A plan ends where the next period starts: run_period leaves the plant there.)
        nxt = self.plans[0].end.period_index
        if self.next_command is not None and self.next_command[0] == nxt:
            return None
        lead = PLAN_LEAD + PLAN_LEAD_FACTOR * (statistics.median(self.plan_times) if self.plan_times else 0.0)
        left = self.wall0 + self.plans[0].msgs.end_ns / 1e9 - lead - time.monotonic()
        return left if left > 0.0 else None

    def _command_for(self, base: Plant) -> tuple[PwmCommand | None, bool]:
        """What period base.period_index runs: the command that came for it, the watchdog's release
        (and whether that trips the watchdog), or None: the last one repeats."""
        q = base.period_index
        if self.next_command is not None and self.next_command[0] == q:
            return self.next_command[1], False
        node = self.node
        # Inactive (lifecycle): the switches are released already, and commands are refused.
        if node.active and not node.counters.watchdog_active \
                and (q - 1) - self.last_command_period >= node.timeout_periods:
            return PwmCommand(Actuator.NONE, 0.0, base.command.period), True
        return None, False

    # -- the publisher ------------------------------------------------------------------
    def _publish_loop(self) -> None:
        node = self.node
        need = int(node.settings["realtime_min_subscribers"])
        if need > 0:
            while node.running and not (node.streams.state_readers() >= need and node.streams.all_ready(node)):
                time.sleep(0.02)
            node.get_logger().info(f"starting; the state read by {node.streams.readers(node)}")
        with self.cond:
            self._start_wall()
        self._raise_priority()
        cpu0, wall0 = time.thread_time(), time.monotonic()
        try:
            self._publish_until_stopped()
        finally:
            self.busy = (time.thread_time() - cpu0, time.monotonic() - wall0)

    def _publish_until_stopped(self) -> None:
        node = self.node
        while node.running:
            with self.cond:
                if self.reset_wall:  # (before waiting for a plan: none is made until the clock restarts)
                    self._start_wall()
                due = self._peek()
            if due is None:
                continue
            self._sleep_until(self.wall0 + due / 1e9)
            with self.cond:
                if self.reset_wall:
                    continue
                out = self._take()
                live = node.live()
            if out is not None:
                self._publish(out, live)

    def _start_wall(self) -> None:
        """Simulated time 0 is LEAD from now, on both the ROS clock (stamps) and the monotonic one.

        The parameters (with the epoch) go out again, and planning may begin.
        """
        self.wall0 = time.monotonic() + LEAD
        self.node.epoch_ns = self.node.get_clock().now().nanoseconds + round(LEAD * 1e9)
        # A command that came between a reset and this new origin was stamped against the
        # old one: forget it and its stamp, or the first command of the new run is refused
        # as out of order (and the watchdog releases the switches for three periods).
        self.node.gate.reset()
        self.next_command = None
        self.reset_wall = False
        self.started = True
        self.monitor.restart(time.monotonic(), time.process_time())
        self.node.publish_parameters()
        self.cond.notify_all()

    def _peek(self) -> int | None:
        """The simulated time [ns] of the next message; waits (a while) for a plan when there is none."""
        if not self.plans:
            self.cond.wait(0.1)
            return None
        p = self.plans[0]
        i = self._next_sample(p)
        return p.times[i] if i is not None else p.msgs.end_ns

    def _next_sample(self, p: Plan) -> int | None:
        i = bisect.bisect_right(p.times, self.last_ns)
        step = self.node.sample_ns * self.stride
        while i < len(p.times) and p.times[i] % step:
            i += 1
        return i if i < len(p.times) else None

    def _take(self) -> tuple[str, Plan, int] | None:
        """The message due now: ("sample", plan, i) or ("cycle", plan, 0); None if its plan is being redone."""
        while self.delayed and self.delayed[0][0] <= time.monotonic():
            self._take_command(self.delayed.pop(0)[1])
        if not self.plans:
            self.plan_waits += 1
            return None
        p = self.plans[0]
        if not p.begun:
            p.begun = True
            if p.watchdog_trip and not self.node.counters.watchdog_active:
                self._trip_watchdog()
        i = self._next_sample(p)
        if i is not None:
            self.last_ns = p.times[i]
            return "sample", p, i
        # The period's end: its report goes out, and the next period is latched.
        self.plans.pop(0)
        self.base = p.end  # where the next plan starts if it is still to be made
        self.cond.notify_all()
        return "cycle", p, 0

    def _trip_watchdog(self) -> None:
        c = self.node.counters
        c.watchdog_active = True
        c.watchdog_trips += 1
        self.node.get_logger().warning(f"watchdog: no command for {self.node.timeout_periods} periods; clutch and "
                                       "brake released")

    def _publish(self, out: tuple[str, Plan, int], live: tuple[Any, ...]) -> None:
        kind, p, i = out
        s = self.node.streams
        if kind == "cycle":
            self._send(s.cycle, p.msgs.cycle)
            self.published_cycles += 1
            self.reading = s.read()  # for the next period: streams nobody reads are not published
            return
        deadline = self.wall0 + p.times[i] / 1e9
        woke = time.monotonic() - deadline
        first, self.stated_period = p.index != self.stated_period, p.index
        s.send_sample(self._send, p.msgs, i, live, self.reading, first=first)
        self.published_samples += 1
        if not self.just_published.is_set():  # (set() itself takes a lock and notifies: ~1.5 us a sample)
            self.just_published.set()
        now = time.monotonic()
        lag = now - deadline
        self.lateness.add(woke, lag)
        interval = self.node.sample_ns * self.stride / 1e9
        if woke > interval:
            with self.cond:
                self.node.counters.overruns += 1  # a whole sample late: published now, with its true stamp
        verdict = self.monitor.sample(lag, now, time.process_time)
        if verdict is not None:
            self._judge(verdict)

    def _send(self, pub: Any, data: bytes) -> None:
        """Publish; a writer that gives up (a reliable reader so far behind that its history is full
        of unacknowledged samples, after Fast DDS's 100 ms blocking time) costs that sample, not the run."""
        try:
            pub.publish(data)
        except RuntimeError as exc:  # rclpy's RCLError: 'cannot publish data'
            topic = pub.topic_name
            self.refused[topic] = n = self.refused.get(topic, 0) + 1
            self.node.log.warn(f"publish:{topic}", f"{topic}: a message could not be published "
                               f"({exc}): a reliable reader is too far behind ({n} so far on this topic)")

    def _judge(self, v: Verdict) -> None:
        node = self.node
        c = node.counters
        log = node.get_logger()
        rate = 1e9 / (node.sample_ns * self.stride)
        if not v.overloaded:
            if c.overloaded and v.lag < self.monitor.interval:
                c.overloaded = False
                log.info(f"overload over: holding {rate:g} Hz again")
            return
        if not c.overloaded:
            c.overloaded = True
            log.error(f"overload: this machine cannot hold {rate:g} Hz samples: {v.late_share:.0%} of the last "
                      f"{v.samples} published a whole interval late, {v.lag * 1e3:.0f} ms behind the wall clock; "
                      f"{v.cost_per_sample * 1e6:.0f} us of CPU per sample; it held {v.held_rate:.0f} samples/s "
                      f"(overload_policy {self.policy.value})")
        if self.policy is OverloadPolicy.STOP:
            log.error("overload_policy stop: exiting")
            node.running = False
            node.fail(3)
        elif self.policy is OverloadPolicy.DEGRADE and v.lag >= self.monitor.interval:
            base_rate = 1e9 / node.sample_ns
            with self.cond:
                self.stride = degraded_stride(base_rate, v.held_rate, self.stride)
                c.publish_rate = base_rate / self.stride
            self.monitor.restart(time.monotonic(), time.process_time(), node.sample_ns * self.stride / 1e9)
            log.error(f"overload_policy degrade: publishing every {self.stride}th sample of the grid, "
                      f"{c.publish_rate:g} Hz")

    def _sleep_until(self, deadline: float) -> None:
        delay = deadline - time.monotonic()
        while delay > 0.05:  # long waits (a period without samples) in steps: a reset or a stop cuts them
            time.sleep(0.05)
            if self.reset_wall or not self.node.running:
                return
            delay = deadline - time.monotonic()
        if delay > self.spin_s:
            time.sleep(delay - self.spin_s)
        if self.spin_s > 0 and delay > 0:
            while time.monotonic() < deadline:
                pass  # the last stretch spinning: a sleep wakes 20-100 us late, a spin by a clock read

    def _raise_priority(self) -> None:
        """SCHED_FIFO for the publishing thread; a warning, not an error, where it is not permitted."""
        if self.priority == 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except OSError as exc:
            self.node.get_logger().warning(
                f"thread_priority {self.priority}: SCHED_FIFO refused ({exc.strerror}); running with ordinary "
                "scheduling (grant CAP_SYS_NICE or an rtprio limit for tighter timing)")
            return
        # The GIL is shared with the planner and the executor: hand it over sooner than the 5 ms default.
        sys.setswitchinterval(5e-5)
        self.node.get_logger().info(f"publishing thread: SCHED_FIFO priority {self.priority}")

    def _guarded(self, loop: Callable[[], None]) -> None:
        run_guarded(self.node, self.cond, loop)
