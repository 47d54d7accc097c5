"""``replay BAG``: republish a recorded bag with its original timing, like ``ros2 bag play``.

    ros2 run cvt_sim replay BAG [--rate R] [--start-offset S] [--duration S] [--loop] [--topics T ...]
                                [--remap FROM:=TO ...] [--clock [HZ]] [--resimulate]

Messages go out as recorded (serialized bytes) at their recorded log times,
scaled by ``--rate``, each on a publisher with the QoS its recorded
publishers offered (reliability, durability), 1000 deep. ``--clock`` also
publishes ``/clock`` with the bag's time at HZ (default 100; a recorded
``/clock`` is then not replayed). ``--resimulate`` runs no ROS at all: it
feeds the recorded commands into a fresh plant with the recorded parameters
and compares with the recorded states (identical for lockstep recordings;
the maximum deviation otherwise). Exits 0 when done (or on SIGINT).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

from ..bag.reader import bag_topics, raw_messages


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="replay", description=__doc__.splitlines()[0])
    ap.add_argument("bag", metavar="BAG", help="bag directory (or its .mcap file)")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor, > 0 (default 1)")
    ap.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="play only S seconds of the bag")
    ap.add_argument("--loop", action="store_true", help="play again from the start when done")
    ap.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                    help="start once every replayed topic has N subscribers (at most 30 s)")
    ap.add_argument("--topics", nargs="+", metavar="T", help="only these topics")
    ap.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM on TO")
    ap.add_argument("--clock", nargs="?", type=float, const=100.0, default=None, metavar="HZ",
                    help="publish /clock with the bag's time at HZ (default 100)")
    ap.add_argument("--resimulate", action="store_true",
                    help="no ROS: re-run the recorded commands through a fresh plant and compare")
    ap.add_argument("--json", action="store_true", help="with --resimulate: print one JSON object")
    opts = ap.parse_args(argv)
    if not (opts.rate > 0 and opts.rate < 1e6):
        ap.error(f"--rate = {opts.rate!r} is out of range: allowed (0, 1e6)")
    if opts.duration is not None and not opts.duration > 0:
        ap.error(f"--duration = {opts.duration!r} is out of range: allowed > 0 [s]")
    if not opts.start_offset >= 0:
        ap.error(f"--start-offset = {opts.start_offset!r} is out of range: allowed >= 0 [s]")
    if opts.clock is not None and not 0 < opts.clock <= 10000:
        ap.error(f"--clock = {opts.clock!r} is out of range: allowed (0, 10000] [Hz]")
    for r in opts.remap:
        if ":=" not in r:
            ap.error(f"--remap {r!r}: expected FROM:=TO")
    return opts


def make_node(opts: argparse.Namespace) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from .base import CvtNode, ros_time
    from .qos import STREAM_QOS
    from .recorder import get_message

    class ReplayNode(CvtNode):
        def __init__(self) -> None:
            super().__init__("replay")
            self.running = True
            remap = dict(r.split(":=", 1) for r in opts.remap)
            topics = bag_topics(opts.bag)
            wanted = set(opts.topics) if opts.topics else set(topics)
            unknown = wanted - set(topics)
            if unknown:
                raise ValueError(f"--topics: {', '.join(sorted(unknown))} not in the bag "
                                 f"(it has {', '.join(sorted(topics))})")
            if opts.clock is not None:
                wanted.discard("/clock")  # ours replaces the recorded one
            self.pubs: dict[str, Any] = {}
            for topic in sorted(wanted):
                type_name, offered = topics[topic]
                first = offered[0] if offered else {}
                qos = QoSProfile(
                    history=HistoryPolicy.KEEP_LAST, depth=1000,
                    reliability=(ReliabilityPolicy.BEST_EFFORT if first.get("reliability") in ("best_effort", 2)
                                 else ReliabilityPolicy.RELIABLE),
                    durability=(DurabilityPolicy.TRANSIENT_LOCAL
                                if first.get("durability") in ("transient_local", 1) else DurabilityPolicy.VOLATILE))
                self.pubs[topic] = self.create_publisher(get_message(type_name), remap.get(topic, topic), qos)
            self.topics = wanted
            self.bag_time_ns = 0
            if opts.clock is not None:
                clock_pub = self.create_publisher(Clock, "/clock", STREAM_QOS)
                self.create_timer(1.0 / opts.clock, lambda: clock_pub.publish(Clock(clock=ros_time(
                    self.bag_time_ns))) if self.bag_time_ns else None)
            self.count = 0
            self.thread = threading.Thread(target=self.play, name="replay", daemon=True)
            self.thread.start()

        def play(self) -> None:
            end = time.monotonic() + 30.0
            while opts.wait_for_subscribers > 0 and self.running and time.monotonic() < end and any(
                    p.get_subscription_count() < opts.wait_for_subscribers for p in self.pubs.values()):
                time.sleep(0.02)
            try:
                while self.running:
                    self.play_once()
                    if not opts.loop:
                        break
            finally:
                self.get_logger().info(f"replay: {self.count} messages published")
                self.finished.set()

        def play_once(self) -> None:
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
            self.running = False
            self.thread.join(timeout=2.0)

    return ReplayNode()


def main(args: list[str] | None = None) -> None:
    # Our arguments come before any --ros-args; rcl never sees them (it would take
    # FROM:=TO for one of its own legacy remappings).
    raw = list(args if args is not None else sys.argv)
    cut = raw.index("--ros-args") if "--ros-args" in raw else len(raw)
    opts = parse(raw[1:cut])
    ros_args = raw[:1] + raw[cut:]
    if opts.resimulate:
        from ..bag.resimulate import resimulate

        try:
            c = resimulate(opts.bag)
        except (ValueError, FileNotFoundError) as exc:
            print(f"replay: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        if opts.json:
            print(json.dumps(c.as_dict()))
        else:
            dev = ", ".join(f"{k} {v:.3g}" for k, v in c.max_abs_deviation.items())
            print(f"resimulated {c.periods} periods ({c.clock_mode} recording), {c.samples} samples compared: "
                  f"{'identical' if c.identical else 'max |deviation| ' + dev}")
        raise SystemExit(0 if c.identical or c.clock_mode != "lockstep" else 1)
    from .base import run_node

    run_node(lambda: make_node(opts), "replay", ros_args)


if __name__ == "__main__":
    main()
