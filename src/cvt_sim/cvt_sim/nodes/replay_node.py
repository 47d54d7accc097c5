"""The replay node: a bag's messages republished at their recorded times (``replay`` runs it).

Kept apart from ``replay.py`` so that ``replay --resimulate`` imports no ROS.
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..bag.reader import BagError, bag_topics, raw_messages
from .base import CvtNode, ros_time, unacknowledged
from .qos import STREAM_QOS
from .topics import get_message


def offered_qos(offered: list[dict[str, Any]]) -> QoSProfile:
    """A publisher's QoS from what the recorded publishers offered (reliability, durability), 1000 deep."""
    first = offered[0] if offered else {}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1000,
        reliability=(ReliabilityPolicy.BEST_EFFORT if first.get("reliability") in ("best_effort", 2)
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if first.get("durability") in ("transient_local", 1)
                    else DurabilityPolicy.VOLATILE))


# The longest stop waits for readers to acknowledge the last messages [s] (one that never
# answers, such as a killed one, costs all of it).
ACK_WAIT = 4.0


class ReplayNode(CvtNode):
    def __init__(self, opts: argparse.Namespace) -> None:
        super().__init__("replay")
        self.opts = opts
        self.running = True
        topics = bag_topics(opts.bag)
        wanted = set(opts.topics) if opts.topics else set(topics)
        unknown = wanted - set(topics)
        if unknown:
            raise ValueError(f"--topics: {', '.join(sorted(unknown))} not in the bag "
                             f"(it has {', '.join(sorted(topics))})")
        if opts.clock is not None:
            wanted.discard("/clock")  # ours replaces the recorded one
        remap = dict(r.split(":=", 1) for r in opts.remap)
        self.pubs: dict[str, Any] = {}
        for topic in sorted(wanted):
            try:
                kind = get_message(topics[topic][0])
            except ValueError as exc:
                raise ValueError(f"{opts.bag}: {topic}: {exc}; replay the others with --topics") from None
            self.pubs[topic] = self.create_publisher(kind, remap.get(topic, topic), offered_qos(topics[topic][1]))
        self.topics = wanted
        self.bag_time_ns = 0
        if opts.clock is not None:
            self.clock_pub = self.create_publisher(Clock, "/clock", STREAM_QOS)
            self.create_timer(1.0 / opts.clock, self.tick_clock)
        self.count = 0
        self.thread = threading.Thread(target=self.play, name="replay", daemon=True)
        self.thread.start()

    def tick_clock(self) -> None:
        if self.bag_time_ns:
            self.clock_pub.publish(Clock(clock=ros_time(self.bag_time_ns)))

    def play(self) -> None:
        opts = self.opts
        end = time.monotonic() + 30.0
        while opts.wait_for_subscribers > 0 and self.running and time.monotonic() < end and any(
                p.get_subscription_count() < opts.wait_for_subscribers for p in self.pubs.values()):
            time.sleep(0.02)
        try:
            while self.running:
                self.play_once()
                if not opts.loop:
                    break
        except BagError as exc:  # damage past the checks at start: what was played stands
            self.get_logger().error(str(exc))
            self.exit_code = 2
        finally:
            self.get_logger().info(f"replay: {self.count} messages published")
            self.finished.set()

    def play_once(self) -> None:
        opts = self.opts
        first: int | None = None
        wall0: float | None = None
        offset_ns = round(opts.start_offset * 1e9)
        for m in raw_messages(opts.bag, self.topics):
            if not self.running:
                return
            if first is None:
                first = m.log_time
            rel_ns = m.log_time - first - offset_ns
            if rel_ns < 0:
                continue
            if wall0 is None:
                # Time 0 is the first message played, once the bag is open and its
                # first chunk read: opening it is not part of the schedule.
                wall0 = time.monotonic() - rel_ns / 1e9 / opts.rate
            if opts.duration is not None and rel_ns > opts.duration * 1e9:
                return
            delay = wall0 + rel_ns / 1e9 / opts.rate - time.monotonic()
            while delay > 0 and self.running:  # sleep in slices: SIGINT ends it promptly
                time.sleep(min(delay, 0.1))
                delay = wall0 + rel_ns / 1e9 / opts.rate - time.monotonic()
            self.bag_time_ns = m.log_time
            self.pubs[m.topic].publish(m.data)
            self.count += 1

    def stop(self) -> None:
        """Playing stopped, then what was played acknowledged by every reliable reader
        (at most ACK_WAIT): a reader behind at the end still gets the last messages."""
        self.running = False
        self.thread.join(timeout=2.0)
        late = unacknowledged(self.pubs.values(), ACK_WAIT)
        if late:
            self.get_logger().warning(f"{', '.join(late)}: not every reader acknowledged the last messages "
                                      f"within {ACK_WAIT:g} s")
