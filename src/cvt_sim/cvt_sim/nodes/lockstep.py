"""The plant's lockstep clock: period k runs once its command has arrived, then goes out whole.

Simulated time waits for the controller: period k runs with the k-th
command (the answer to the first sample of period k - 1; a command delay
shifts that by whole periods), computed in one call and published sample
by sample with ``/clock``, then its report. Streams are keep-all: a
reliable reader that falls behind (a recorder) holds the plant back, so
nothing is lost, and two runs give identical samples whatever the
machine's speed.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

from ..model.engine import run_period
from ..wire.convert import EncodedPeriod
from .ready import waiting_for
from .threads import run_guarded

# [s] of wall time without the awaited command before the plant says so (then every 30 s).
STALL_WARN = 10.0

if TYPE_CHECKING:
    from collections.abc import Callable

    from ..model import Plant, PwmCommand
    from .plant import PlantNode


class LockstepClock:
    def __init__(self, node: PlantNode) -> None:
        self.node = node
        self.cond = node.cond
        self.queue: list[PwmCommand | None] = []  # commands in order; None: one lost (the last one repeats)
        self.gen = 0  # bumped by a reset: a period being published is abandoned
        self.published_samples = 0
        self.published_cycles = 0
        self.backpressure_waits = 0  # publishes retried while a reader caught up
        self.thread = threading.Thread(target=self._guarded, name="cvt-lockstep", daemon=True)

    # -- the node's side (node.cond held) -------------------------------------------
    def start(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.command_executor = SingleThreadedExecutor(context=self.node.context)
        self.command_executor.add_node(self.node.command_node)
        self.thread.start()

    def join(self, timeout: float) -> None:
        self.thread.join(timeout)

    def position(self) -> tuple[float, float, float]:
        p = self.node.plant
        return p.time, p.period_start, p.command.period

    def command(self, cmd: PwmCommand) -> None:
        self.queue.append(cmd)

    def activated(self) -> None:
        """Active again (lifecycle): the loop waits on node.active itself."""

    def dropped(self) -> None:
        self.queue.append(None)  # the period still runs, with the last command
        self.cond.notify_all()

    def change(self, apply: Callable[[Plant], None]) -> None:
        apply(self.node.plant)  # between periods: the loop holds the lock while it computes one

    def reset(self) -> None:
        self.queue.clear()
        self.gen += 1

    def summary(self) -> None:
        self.node.get_logger().info(f"published {self.published_samples} samples and {self.published_cycles} period "
                                    f"reports ({self.backpressure_waits} waits for a reader to catch up)")

    # -- the loop ------------------------------------------------------------------------
    def _wait_for_readers(self) -> None:
        """Nothing may be missed: start once a controller is matched both ways (and the readers asked for)."""
        node = self.node
        need = int(node.settings["lockstep_min_subscribers"])
        need_clock = int(node.settings["lockstep_min_clock_subscribers"])
        clock = node.streams.clock
        assert clock is not None
        t0 = time.monotonic()
        next_log = 5.0  # [s] of wall time waited: then every 30 s
        while node.running and not (node.command_publishers() > 0
                                    and node.streams.state_readers() >= need
                                    and clock.get_subscription_count() >= need_clock
                                    and node.streams.all_ready(node)):
            time.sleep(0.05)
            if time.monotonic() - t0 >= next_log:
                next_log += 30.0
                s = node.streams
                node.get_logger().info(
                    f"lockstep: waiting for a controller on the state and /cvt/pwm_cmd: "
                    f"{node.command_publishers()} command publishers, "
                    f"{s.state_readers()} of {need} readers of the state (/cvt/state, /cvt/period_state), "
                    f"{clock.get_subscription_count()} of {need_clock} of /clock; announced readers not ready: "
                    f"{', '.join(sorted(waiting_for(node))) or 'none'}; every reader in the graph matched: "
                    f"{s.readers_matched(node)}")
        node.get_logger().info(f"lockstep: starting; the state read by {node.streams.readers(node)}")

    def _loop(self) -> None:
        node = self.node
        self._wait_for_readers()
        rtf = float(node.settings["real_time_factor"])
        wall0 = time.monotonic()
        delay_periods = node.faults.delay_periods(node.plant.command.period)
        while node.running:
            with self.cond:
                plant = node.plant
                # Inactive (lifecycle), or paused (or a step or run-until used up): wait for
                # activation or /cvt/sim_control.
                while node.running and not (node.active and node.sim_control.may_start(plant.period_start)):
                    self.cond.wait(0.05)
                    plant = node.plant
                if not node.running:
                    return
                if plant.period_index > delay_periods:
                    waited_from, next_warn = time.monotonic(), STALL_WARN
                    while node.running and not self.queue:
                        self._take_commands()
                        if time.monotonic() - waited_from >= next_warn:
                            next_warn += 30.0
                            self._warn_stalled(plant.period_index, time.monotonic() - waited_from)
                    if not node.running:
                        return
                    cmd = self.queue.pop(0)
                else:
                    cmd = None
                gen = self.gen
                run = run_period(plant, node.sample_ns, cmd)
                msgs = node.wire.encode_period(run, node.epoch_ns, node.faults, plant.params, with_clock=True)
            self._publish(msgs, gen, wall0, rtf)

    def _warn_stalled(self, period: int, waited: float) -> None:
        sub = self.node.commands
        self.node.get_logger().warning(
            f"lockstep: no command for period {period} in {waited:.0f} s of wall time (simulated time stands "
            f"still); {sub.get_publisher_count() + self.node.joint_commands.get_publisher_count()} command publishers "
            "matched to this node's readers. A controller that "
            "is stopped, or that receives no state (see 'A reader that receives nothing' in "
            "docs/reliability.md), looks like this")

    def _take_commands(self) -> None:
        """Wait for the next command on this thread (node.cond held; released meanwhile so
        that resets and parameter changes get through). The command subscription's own
        node is spun here, so its callback runs without a hand-over to another thread."""
        self.cond.release()
        try:
            self.command_executor.spin_once(timeout_sec=0.05)
        finally:
            self.cond.acquire()

    def _publish(self, m: EncodedPeriod, gen: int, wall0: float, rtf: float) -> None:
        node = self.node
        s = node.streams
        assert s.clock is not None
        # The live fields once per period: commands (and their refusals) are taken on this
        # thread between periods, so nothing they count changes while a period goes out.
        with self.cond:
            live = node.live()
        send = self._send
        reading = s.read()  # streams nobody reads are not published (Streams.read)
        for i in range(len(m.times_ns)):
            if gen != self.gen or not node.running:
                return  # reset while it went out (gen is bumped under the lock): the rest is of the run before
            s.send_sample(send, m, i, live, reading, first=i == 0)
            send(s.clock, m.clock[i])
            self.published_samples += 1
            if rtf > 0:
                lag = wall0 + m.times_ns[i] / 1e9 / rtf - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        if gen == self.gen:
            self._send(s.cycle, m.cycle)
            self.published_cycles += 1

    def _send(self, pub: Any, data: bytes) -> None:
        """Publish; a keep-all queue that is full (a reader behind) is waited for.

        The writer refuses a sample while its history holds as many unacknowledged
        ones as it may: that is the back-pressure that keeps a lockstep recording
        complete, so the sample is offered again until a reader has caught up.
        """
        while True:
            try:
                pub.publish(data)
                return
            except RuntimeError:  # rclpy's RCLError: 'cannot publish data'
                if not self.node.running:
                    raise
                self.backpressure_waits += 1
                time.sleep(0.002)

    def _guarded(self) -> None:
        run_guarded(self.node, self.cond, self._loop)
