"""``recorder``: topics to a rosbag2 MCAP bag, as the wire carried them.

Subscribes, as serialized messages (the CDR bytes, as ``ros2 bag record``
does), to every topic matching ``topics`` (shell patterns; default every
``/cvt/*`` topic and ``/clock``), including topics that appear later
(discovery is polled every ``discovery_interval_s``). Each subscription
offers what the topic's publishers offer (reliable only if all are,
transient-local only if all are), 1000 deep. Writes
``<bag_directory>/<name>/<name>_0.mcap`` and ``metadata.yaml``; chunks are
closed at least every ``flush_interval_s`` (a hard kill loses at most that;
``cvt-sim recover BAG`` completes such a file). On SIGINT/SIGTERM it
finishes the file and the metadata, prints the per-topic counts and exits 0.
"""

from __future__ import annotations

import fnmatch
import importlib
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.writer import BagWriter
from .common import run_node

_NS_MAX = {"sec": 2147483647, "nsec": 4294967295}


def get_message(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type`` (rosidl_runtime_py's lookup, which the wheels lack)."""
    pkg, kind, name = type_name.split("/")
    if kind != "msg":
        raise ValueError(f"{type_name}: not a message type")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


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


# cvt_sim's own topics, subscribed from the start so that nothing published
# before the next discovery poll is missed (others are found by polling).
# The parameters first: a plant matches a recorder's readers in the order they
# were announced, and starts a lockstep run once its /cvt/state reader is matched.
KNOWN_TOPICS = {
    "/cvt/parameters": ("std_msgs/msg/String", True),
    "/cvt/joint_states": ("sensor_msgs/msg/JointState", False),
    "/cvt/spring_torque": ("std_msgs/msg/Float64", False),
    "/cvt/state": ("cvt_sim_interfaces/msg/PlantState", False),
    "/cvt/cycle": ("cvt_sim_interfaces/msg/CycleReport", False),
    "/cvt/pwm_cmd": ("cvt_sim_interfaces/msg/PwmCommand", False),
    "/cvt/torque_setpoint": ("std_msgs/msg/Float64", False),
    "/cvt/torque_preview": ("cvt_sim_interfaces/msg/TorquePreview", False),
    "/clock": ("rosgraph_msgs/msg/Clock", False),
}


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        d = self.declare_parameter
        d("topics", ["/cvt/*", "/clock"], ParameterDescriptor(
            description="topic patterns to record (fnmatch); every matching topic, also later ones",
            read_only=True))
        d("bag_directory", "bags", ParameterDescriptor(description="where bags go", read_only=True))
        d("name", "", ParameterDescriptor(description="bag name; default cvt_<date>_<time>", read_only=True))
        d("discovery_interval_s", 0.5, ParameterDescriptor(
            description="how often new topics are looked for [s], (0, 10]", read_only=True))
        d("flush_interval_s", 0.5, ParameterDescriptor(
            description="a chunk is closed at least this often [s], (0, 60]: a hard kill loses at most this",
            read_only=True))
        d("compression", "zstd", ParameterDescriptor(description="chunk compression: zstd, lz4 or none",
                                                      read_only=True))
        g = lambda n: self.get_parameter(n).value
        self.patterns = [str(p) for p in g("topics")]
        name = str(g("name")) or datetime.now().strftime("cvt_%Y%m%d_%H%M%S")
        interval = float(g("discovery_interval_s"))
        if not 0.0 < interval <= 10.0:
            raise ValueError(f"discovery_interval_s = {interval!r} is out of range: allowed (0, 10] [s]")
        self.bag = BagWriter(Path(str(g("bag_directory"))) / name, flush_interval=float(g("flush_interval_s")),
                             compression=str(g("compression")))
        self.bag.start()
        self.subs: dict[str, Any] = {}
        self.types: dict[str, str] = {}
        self.closed = False
        self.exit_code = 0
        self.finished = threading.Event()  # run_node ends the process when this is set
        self.get_logger().info(f"recording {', '.join(self.patterns)} to {self.bag.directory}")
        for topic, (type_name, latched) in KNOWN_TOPICS.items():
            if self._wanted(topic):
                self._subscribe(topic, type_name, reliable=True, latched=latched)
        self.discover()
        self.create_timer(interval, self.discover)
        self.create_timer(0.1, self.flush)  # quiet topics: chunks still close on time

    def _wanted(self, topic: str) -> bool:
        return any(fnmatch.fnmatchcase(topic, p) for p in self.patterns)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or not self._wanted(topic):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # only subscribers so far: nothing offered to record
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
            self._subscribe(topic, types[0], reliable=reliable, latched=latched)

    def _subscribe(self, topic: str, type_name: str, *, reliable: bool, latched: bool) -> None:
        try:
            msg_type = get_message(type_name)
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            self.get_logger().warning(f"{topic} ({type_name}) not recorded: {exc}")
            self.subs[topic] = None
            return
        # Keep-all: samples wait in the reader's queue rather than being dropped, and a
        # keep-all writer (the lockstep plant) is held back when the queue is full.
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        self.types[topic] = type_name
        self.subs[topic] = self.create_subscription(
            msg_type, topic, lambda data, info, t=topic: self.on_message(t, data, info), qos, raw=True)
        self.get_logger().info(f"recording {topic} [{type_name}]")

    def on_message(self, topic: str, data: bytes, info: Any) -> None:
        if self.closed:
            return
        if topic not in self.bag.stats.topics:
            # Registered at its first message: its publishers (and their QoS) are known by then.
            pubs = self.get_publishers_info_by_topic(topic)
            try:
                self.bag.add_topic(topic, self.types[topic], [qos_dict(p.qos_profile) for p in pubs])
            except LookupError as exc:
                self.get_logger().warning(f"{topic} not recorded: {exc}")
                self.destroy_subscription(self.subs[topic])
                self.subs[topic] = None
                return
        try:
            self.bag.write(topic, data, log_time=time.time_ns(), publish_time=int(info["source_timestamp"]),
                           sequence=info.get("publication_sequence_number"))
        except OSError as exc:
            self.fail(exc)

    def flush(self) -> None:
        if self.closed:
            return
        try:
            self.bag.flush_if_due()
        except OSError as exc:
            self.fail(exc)

    def fail(self, exc: OSError) -> None:
        """Out of disk space (or any write error): say so, close what can be closed, exit non-zero."""
        self.get_logger().error(f"writing {self.bag.mcap_path} failed: {exc.strerror or exc} "
                                f"(errno {exc.errno}); closing what was recorded and stopping")
        self.exit_code = 1
        self.stop()
        self.finished.set()

    def drain_progress(self) -> int:
        """Messages written so far: run_node spins until this stops moving before stop()."""
        return self.bag.stats.message_count

    def stop(self) -> None:
        """Finish the bag: summary, metadata; print the counts."""
        if self.closed:
            return
        self.closed = True
        try:
            stats = self.bag.finish()
        except OSError as exc:
            # No room for the summary: the chunks already written stay readable
            # (`cvt-sim recover` completes them elsewhere).
            self.get_logger().error(f"finishing {self.bag.mcap_path} failed: {exc.strerror or exc}; the file is "
                                    f"readable up to its last complete chunk: cvt-sim recover {self.bag.directory}")
            self.exit_code = 1
            stats = self.bag.stats
        lines = [f"  {t.name}: {t.count}" for t in stats.topics.values()]
        print(f"recorder: {stats.message_count} messages in {self.bag.directory}\n" + "\n".join(lines), flush=True)


def main(args: list[str] | None = None) -> None:
    run_node(RecorderNode, "recorder", args)


if __name__ == "__main__":
    main()
