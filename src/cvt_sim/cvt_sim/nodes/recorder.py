"""``recorder``: topics to a rosbag2 MCAP bag, as the wire carried them.

Subscribes, as serialized messages (the CDR bytes, as ``ros2 bag record``
does), to every topic matching ``topics`` (shell patterns; default every
``/cvt/*`` topic, ``/clock`` and ``/diagnostics``; none matching
``exclude_topics``, by default ``/cvt/period_state``, a repeat of
``/cvt/state``), including topics that appear later
(discovery is polled every ``discovery_interval_s``). Each subscription is
keep-all and offers what the topic's publishers offer (reliable only if all
are, transient-local only if all are). Each wake-up takes everything queued
on the subscription, not one message per executor round.

Losses are counted as they happen, per topic, from the writers' sequence
numbers (:mod:`cvt_sim.bag.losses`), logged, and written into
``metadata.yaml``'s ``custom_data``. Writes
``<bag_directory>/<name>/<name>_0.mcap`` and ``metadata.yaml``; chunks are
closed at least every ``flush_interval_s`` (a hard kill loses at most that;
``cvt-sim recover BAG`` completes such a file). On SIGINT/SIGTERM it
finishes the file and the metadata, prints the per-topic counts and exits:
0 when complete, 3 when messages were lost or a plant stream is missing
while its others arrived, 1 on a write error (out of disk), 2 on bad
parameters.
"""

from __future__ import annotations

import shutil
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.losses import SequenceTracker
from ..bag.writer import BagStats, BagWriter
from ..health import Deltas, Status, judge
from ..model.params import FieldSpec
from .base import CvtNode, RateLimitedLog, run_node, take_queued
from .diagnostics import DiagnosticsPublisher
from .ready import ReadyMarker
from .topics import EXCLUDE_TOPICS, KNOWN_TOPICS, TopicFilter, get_message, new_offered

_NS_MAX = {"sec": 2147483647, "nsec": 4294967295}


def qos_dict(profile: Any) -> dict[str, Any]:
    """A publisher's QoS as rosbag2's metadata writes it (format version 9)."""
    def dur(d: Any) -> dict[str, int]:
        ns = int(d.nanoseconds)
        return dict(_NS_MAX) if ns <= 0 or ns >= 2**63 - 1 else {"sec": ns // 1_000_000_000,
                                                                 "nsec": ns % 1_000_000_000}
    return {
        "history": profile.history.name.lower(), "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(), "durability": profile.durability.name.lower(),
        "deadline": dur(profile.deadline), "lifespan": dur(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": dur(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


# cvt_sim's own topics (KNOWN_TOPICS) are subscribed from the start, so that nothing
# published before the next discovery poll is missed (others are found by polling).


# The plant's sample streams: if some arrive and another does not, the recording is broken.
PLANT_STREAMS = ("/cvt/joint_states", "/cvt/spring_torque", "/cvt/state", "/cvt/cycle")
EXIT_INCOMPLETE = 3
# The plant's latched parameters reach a matched reader on matching: none this long
# [s] after the match, and nothing reaches this recorder at all (docs/reliability.md).
LATCHED_WAIT = 5.0

SETTINGS: tuple[FieldSpec, ...] = (
    FieldSpec("topics", "", "topic patterns to record (fnmatch); every matching topic, also later ones",
              kind=list, default=["/cvt/*", "/clock", "/diagnostics"], read_only=True),
    EXCLUDE_TOPICS,
    FieldSpec("bag_directory", "", "where bags go", kind=str, default="bags", read_only=True),
    FieldSpec("name", "", "bag name; empty: cvt_<date>_<time>", kind=str, default="", read_only=True),
    FieldSpec("discovery_interval_s", "s", "how often new topics are looked for", low=0.0, high=10.0,
              low_inclusive=False, default=0.5, read_only=True),
    FieldSpec("flush_interval_s", "s", "a chunk is closed at least this often: a hard kill loses at most this",
              low=0.0, high=60.0, low_inclusive=False, default=0.5, read_only=True),
    FieldSpec("compression", "", "chunk compression", kind=str, choices=("zstd", "lz4", "none"), default="zstd",
              read_only=True),
)


class RecorderNode(CvtNode):
    """Recording subscriptions live on a second node that no executor spins: a thread of
    its own takes everything queued on each of them in turn (one executor round per
    message cost four times what taking and writing do)."""

    def __init__(self) -> None:
        super().__init__("recorder")
        s = self.declare_settings(SETTINGS)
        self.refuse_unknown_overrides()
        self.topics = TopicFilter.from_settings(s)
        name = s["name"] or datetime.now().strftime("cvt_%Y%m%d_%H%M%S")
        self.bag = BagWriter(Path(s["bag_directory"]) / name, flush_interval=s["flush_interval_s"],
                             compression=s["compression"])
        self.bag.start()
        self.takers = Node(f"{self.get_name()}_takers", namespace=self.get_namespace(), context=self.context,
                           use_global_arguments=False)  # a remapped __node renames the recorder alone
        self.subs: dict[str, Any] = {}
        self.types: dict[str, str] = {}
        self.lock = threading.Lock()  # subs (discovery adds to them) and the bag (both threads at stop)
        self.losses = SequenceTracker()
        self.offered: set[str] = set()  # topics a publisher was seen offering
        self.offered_at: dict[str, float] = {}  # when each was first seen offered [monotonic s]
        self.blackout_logged = False
        self.closed = False
        self.running = True
        self.log = RateLimitedLog(self)
        self.get_logger().info(f"recording {', '.join(self.topics.patterns)} to {self.bag.directory}")
        for topic, (type_name, latched) in KNOWN_TOPICS.items():
            if self.topics.wants(topic):
                self._subscribe(topic, type_name, reliable=True, latched=latched)
        # The plant waits until these have matched its writers (on this side): none of its first samples is lost.
        self.ready = ReadyMarker(self, self._plant_streams)
        self.discover()
        self.create_timer(s["discovery_interval_s"], self.discover)
        self.taker = threading.Thread(target=self._take_loop, name="recorder-take", daemon=True)
        self.taker.start()
        self.deltas = Deltas(default=0.0)  # the first report counts from the start
        self.diagnostics = DiagnosticsPublisher(self, self.health)

    def health(self) -> Status:
        """Messages written and lost, disk space left, a silent plant (cvt_sim.health)."""
        with self.lock:
            written = self.bag.stats.message_count
            lost = self.losses.total
        try:
            free_mb = shutil.disk_usage(self.bag.directory).free / 1e6
        except OSError:
            free_mb = 0.0
        figures = {"write_failed": float(self.exit_code == 1), "streams_silent": float(self.blackout_logged),
                   "disk_free_mb": free_mb, "new_lost_messages": self.deltas.new("lost", lost)}
        shown = {"messages_written": written, "messages_last_second": self.deltas.new("written", written),
                 "lost_messages": lost, "bag": str(self.bag.directory)}
        return judge("recorder", figures, shown)

    def _plant_streams(self) -> list[Any]:
        """The subscriptions to the plant's sample streams (and /clock where a plant publishes it)."""
        topics = [*PLANT_STREAMS, *(("/clock",) if self.count_publishers("/clock") > 0 else ())]
        with self.lock:
            return [self.subs[t] for t in topics if self.subs.get(t) is not None]

    def discover(self) -> None:
        with self.lock:
            subs = list(self.subs.items())
        for topic, sub in subs:
            if sub is not None and topic not in self.offered and sub.get_publisher_count() > 0:
                self.offered.add(topic)
                self.offered_at.setdefault(topic, time.monotonic())
        self._check_blackout()
        for topic, type_name, reliable, latched in new_offered(self, self.subs, self.topics):
            self._subscribe(topic, type_name, reliable=reliable, latched=latched)

    def _subscribe(self, topic: str, type_name: str, *, reliable: bool, latched: bool) -> None:
        try:
            msg_type = get_message(type_name)
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            self.get_logger().warning(f"{topic} ({type_name}) not recorded: {exc}")
            with self.lock:
                self.subs[topic] = None
            return
        # Keep-all: samples wait in the reader's queue rather than being dropped, and a
        # keep-all writer (the lockstep plant) is held back when the queue is full.
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        sub = self.takers.create_subscription(msg_type, topic, lambda *a: None, qos, raw=True)
        with self.lock:
            self.types[topic] = type_name
            self.subs[topic] = sub
        self.get_logger().info(f"recording {topic} [{type_name}]")

    # -- taking and writing (the taker thread; stop's final pass) ------------------------
    def _take_loop(self) -> None:
        while self.running:
            try:
                taken = self.take_all()
            except Exception as exc:  # a failure here must end the recording loudly, not silently
                self.get_logger().fatal(f"recorder: taking failed: {exc!r}")
                self.exit_code = 1
                self.finished.set()
                return
            if not taken:
                time.sleep(0.002)  # nothing queued: a short nap (messages wait in the readers' queues)

    def take_all(self) -> int:
        """Take and write everything queued on every subscription; how many."""
        n = 0
        with self.lock:
            if self.closed:
                return 0
            for topic, sub in list(self.subs.items()):
                if sub is None:
                    continue
                for data, info in take_queued(sub, 2000):  # then the next topic, and a flush
                    if not self._write(topic, data, info):
                        break
                    n += 1
            self._flush()
        return n

    def _write(self, topic: str, data: bytes, info: Any) -> bool:
        """Write one message; False once the topic or the bag is closed (lock held)."""
        if topic not in self.bag.stats.topics and not self._register(topic):
            return False
        gid = info.get("publisher_gid")
        lost = self.losses.observe(topic, gid["data"] if gid else b"", info.get("publication_sequence_number"))
        if lost:
            self.log.warn(f"lost:{topic}", f"{topic}: {lost} message(s) lost before this one "
                                           f"({self.losses.lost(topic)} so far)")
        try:
            self.bag.write(topic, data, log_time=time.time_ns(), publish_time=int(info["source_timestamp"]),
                           sequence=info.get("publication_sequence_number"))
        except OSError as exc:
            self.fail(exc)
            return False
        return not self.closed

    def _register(self, topic: str) -> bool:
        """The topic's channel, at its first message: its publishers (and their QoS) are known by then."""
        pubs = self.get_publishers_info_by_topic(topic)
        try:
            self.bag.add_topic(topic, self.types[topic], [qos_dict(p.qos_profile) for p in pubs])
        except LookupError as exc:
            self.get_logger().warning(f"{topic} not recorded: {exc}")
            self.takers.destroy_subscription(self.subs[topic])
            self.subs[topic] = None
            return False
        self.offered.add(topic)
        return True

    def _flush(self) -> None:
        if self.closed:
            return
        try:
            self.bag.flush_if_due()
        except OSError as exc:
            self.fail(exc)

    def fail(self, exc: OSError) -> None:
        """Out of disk space (or any write error): say so, close what can be closed, exit non-zero (lock held)."""
        self.get_logger().error(f"writing {self.bag.mcap_path} failed: {exc.strerror or exc} "
                                f"(errno {exc.errno}); closing what was recorded and stopping")
        self.exit_code = 1
        self.running = False
        self._finish()
        self.finished.set()

    def drain_progress(self) -> int:
        """Messages written so far: run_node waits until this stops moving before stop()."""
        return self.bag.stats.message_count

    def _blackout(self) -> bool:
        """The plant's latched parameters, matched LATCHED_WAIT ago or more, never came (lock held)."""
        since = self.offered_at.get("/cvt/parameters")
        info = self.bag.stats.topics.get("/cvt/parameters")
        return since is not None and (info is None or info.count == 0) and time.monotonic() - since >= LATCHED_WAIT

    def _check_blackout(self) -> None:
        with self.lock:
            blackout = not self.blackout_logged and self._blackout()
        if blackout:
            self.blackout_logged = True
            self.get_logger().error(
                f"nothing reaches this recorder: the plant's latched /cvt/parameters, matched {LATCHED_WAIT:g} s "
                "ago, has not arrived (a matched transient-local reader gets it at once); this run will be "
                "recorded without it (see 'A reader that receives nothing' in docs/reliability.md)")

    def missing_streams(self) -> list[str]:
        """Plant topics offered but never received: streams while another of them (or the parameters)
        arrived, and every offered one when not even the latched parameters came (lock held)."""
        counts = {t: i.count for t, i in self.bag.stats.topics.items()}
        blackout = self._blackout()
        plant_ran = any(counts.get(t, 0) for t in PLANT_STREAMS) or counts.get("/cvt/parameters", 0) > 0 or blackout
        streams = [t for t in PLANT_STREAMS if plant_ran and t in self.offered and not counts.get(t, 0)]
        return ["/cvt/parameters", *streams] if blackout else streams

    def stop(self) -> None:
        """The taker stopped, what is still queued taken, then the bag finished; the counts printed."""
        self.running = False
        if threading.current_thread() is not self.taker:
            self.taker.join(timeout=5.0)
        while self.take_all():
            pass
        with self.lock:
            stats = self._finish()
        if stats is None:
            return
        lines = [f"  {t.name}: {t.count}" + (f" ({self.losses.lost(t.name)} lost)" if self.losses.lost(t.name)
                                              else "") for t in stats.topics.values()]
        print(f"recorder: {stats.message_count} messages in {self.bag.directory}\n" + "\n".join(lines), flush=True)
        self.takers.destroy_node()

    def _finish(self) -> BagStats | None:
        """Finish the bag with the losses in its metadata (lock held); None if it already was."""
        if self.closed:
            return None
        self.closed = True
        missing = self.missing_streams()
        custom = {"lost_messages": str(self.losses.total),
                  **{f"lost_messages.{t}": str(v.lost) for t, v in self.losses.topics.items() if v.lost}}
        if missing:
            custom["topics_without_messages"] = ",".join(missing)
        try:
            stats = self.bag.finish(custom)
        except OSError as exc:
            # No room for the summary: the chunks already written stay readable
            # (`cvt-sim recover` completes them elsewhere).
            self.get_logger().error(f"finishing {self.bag.mcap_path} failed: {exc.strerror or exc}; the file is "
                                    f"readable up to its last complete chunk: cvt-sim recover {self.bag.directory}")
            self.exit_code = 1
            stats = self.bag.stats
        if self.losses.total:
            self.get_logger().error(f"{self.losses.total} messages lost: " + ", ".join(
                f"{t} {v.lost}" for t, v in self.losses.topics.items() if v.lost))
        if missing:
            self.get_logger().error(f"no message recorded on {', '.join(missing)} although matched to its publisher"
                                    + (": nothing from the plant reached this recorder" if self._blackout() else
                                       " while the plant's other topics arrived"))
        if (self.losses.total or missing) and not self.exit_code:
            self.exit_code = EXIT_INCOMPLETE
        return stats


def main(args: list[str] | None = None) -> None:
    run_node(RecorderNode, "recorder", args)


if __name__ == "__main__":
    main()
