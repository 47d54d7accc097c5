"""``live_view``: the running emulator in Foxglove, without a bridge (foxglove-sdk's WebSocket server).

Reads every topic matching ``topics`` (shell patterns; default every
``/cvt/*`` topic, ``/clock`` and ``/diagnostics``, also topics that appear
later; none matching ``exclude_topics``, by default ``/cvt/period_state``,
a repeat of ``/cvt/state``) as the wire carries it, and offers each as a Foxglove channel: ``cdr``
encoding with the full ``ros2msg`` schema, as a rosbag2 MCAP bag holds it, so
the shipped layout (``viewing/foxglove_layout.json``) shows a live run as it
shows a bag. In Foxglove: Open connection, Foxglove WebSocket,
``ws://HOST:PORT``.

A viewer never holds back the run: its readers are best effort, keep-last
(a latched topic with reliable writers is read reliably), and a slow client loses
messages, not the plant's time. A topic's messages are taken only while a
client subscribes to its channel (a client that subscribes gets the newest
100 first, from the reader's queue); with no client the node still receives
in DDS, about 4 % of a core beside a 1 kHz plant on the benchmarks' AMD VM,
and about 16 % while a client takes every topic; ``max_rate_hz`` thins what
goes to clients (not what is received), for a client that cannot keep up.
It reads ``/cvt/state``, so it counts among the plant's ``*_min_subscribers``;
it takes part in no ready handshake, so no run waits for it. foxglove-sdk is installed by
``launch_scripts/setup``; without it the node exits 2 naming the package.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from rclpy.node import Node

from ..model.params import FieldSpec
from ..wire.msgdefs import full_definition, normalize
from .base import CvtNode, run_node, take_queued
from .qos import LATCHED_QOS, VIEWER_QOS
from .topics import EXCLUDE_TOPICS, KNOWN_TOPICS, TopicFilter, get_message, new_offered

SETTINGS: tuple[FieldSpec, ...] = (
    FieldSpec("topics", "", "topic patterns to offer (fnmatch); every matching topic, also later ones",
              kind=list, default=["/cvt/*", "/clock", "/diagnostics"], read_only=True),
    EXCLUDE_TOPICS,
    FieldSpec("host", "", "address the WebSocket server listens on (0.0.0.0: every interface)", kind=str,
              default="127.0.0.1", read_only=True),
    FieldSpec("port", "", "WebSocket port; 0: any free one (the log names it)", kind=int, low=0, high=65535,
              default=8765, read_only=True),
    FieldSpec("discovery_interval_s", "s", "how often new topics are looked for", low=0.0, high=10.0,
              low_inclusive=False, default=0.5, read_only=True),
    FieldSpec("max_rate_hz", "Hz", "at most this many messages a second per topic go to clients (by publish "
              "time); 0: every one", low=0.0, high=1e6, default=0.0, read_only=True),
)
# Offered from the start beside cvt_sim's own (other topics are found by polling): the layout shows it.
DIAGNOSTICS = {"/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", False)}
IDLE_SLEEP = 0.005  # [s] between takes when nothing was queued
UNHEARD_SLEEP = 0.05  # [s] between looks while no client listens to any channel


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise ValueError("live_view needs the Python package foxglove-sdk (launch_scripts/setup installs it; "
                         "or pip install foxglove-sdk)") from None
    return foxglove


class LiveViewNode(CvtNode):
    """Subscriptions live on a second node that no executor spins: a thread takes what is queued
    on each in turn and logs it on the topic's channel (as the recorder does)."""

    def __init__(self) -> None:
        super().__init__("live_view")
        s = self.declare_settings(SETTINGS)
        self.refuse_unknown_overrides()
        self.fox = _foxglove()
        self.topics = TopicFilter.from_settings(s)
        self.schemas: dict[str, Any] = {}
        self.channels: dict[str, tuple[Any, Any]] = {}  # topic: (subscription, channel)
        self.lock = threading.Lock()
        self.relayed = 0
        self.min_gap_ns = int(1e9 / s["max_rate_hz"]) if s["max_rate_hz"] > 0 else 0
        self.last_sent: dict[str, int] = {}  # topic: publish time of the last message passed on [ns]
        self.takers = Node(f"{self.get_name()}_takers", namespace=self.get_namespace(), context=self.context,
                           use_global_arguments=False)
        for topic, (type_name, latched) in {**KNOWN_TOPICS, **DIAGNOSTICS}.items():
            if self.topics.wants(topic):
                self._offer(topic, type_name, latched)
        self.discover()
        # The server last: a client then finds every channel so far in its first advertisement.
        # (A channel added while a client is connected is advertised to it too, but a subscription
        # that follows at once can reach the server first and be refused as an unknown channel.)
        try:
            self.server = self.fox.start_server(name="cvt_sim", host=s["host"], port=s["port"])
        except Exception as exc:  # the SDK raises its own error for a port in use or an address not here
            raise ValueError(f"live_view: cannot listen on {s['host']}:{s['port']} (host, port): {exc}") from None
        self.port = int(self.server.port)
        self.get_logger().info(f"Foxglove live view on ws://{s['host']}:{self.port} "
                               f"(Foxglove: Open connection, Foxglove WebSocket), offering "
                               f"{', '.join(self.topics.patterns)}")
        self.create_timer(s["discovery_interval_s"], self.discover)
        self.running = True
        self.listened = False  # a client listens to some channel
        self.taker = threading.Thread(target=self._take_loop, name="live-view-take", daemon=True)
        self.taker.start()

    def discover(self) -> None:
        for topic, type_name, reliable, latched in new_offered(self, self.channels, self.topics):
            # A reliable reader would not match a best-effort writer: such a topic is read best effort.
            self._offer(topic, type_name, latched and reliable)

    def _offer(self, topic: str, type_name: str, latched: bool) -> None:
        """A reader and a channel for ``topic``; a type not installed here is skipped with a warning."""
        try:
            msg_type = get_message(type_name)
            name = normalize(type_name)
            if name not in self.schemas:
                self.schemas[name] = self.fox.Schema(name=name, encoding="ros2msg", data=full_definition(name).encode())
        except (LookupError, OSError, ValueError) as exc:
            self.get_logger().warning(f"{topic} ({type_name}) not offered: {exc}")
            with self.lock:
                self.channels[topic] = (None, None)
            return
        sub = self.takers.create_subscription(msg_type, topic, lambda *a: None,
                                              LATCHED_QOS if latched else VIEWER_QOS, raw=True)
        channel = self.fox.Channel(topic, schema=self.schemas[name], message_encoding="cdr")
        with self.lock:
            self.channels[topic] = (sub, channel)

    def _take_loop(self) -> None:
        while self.running:
            if not self.take_all():
                time.sleep(IDLE_SLEEP if self.listened else UNHEARD_SLEEP)

    def take_all(self) -> int:
        """Take what is queued on every reader that a client listens to, and log it there; how many."""
        n = 0
        with self.lock:
            pairs = [(t, *p) for t, p in self.channels.items() if p[0] is not None and p[1].has_sinks()]
        # Nobody listens to the others: their readers' queues keep the newest, in DDS, at no cost here.
        self.listened = bool(pairs)
        for topic, sub, channel in pairs:
            last = self.last_sent.get(topic, -(1 << 62))
            for data, info in take_queued(sub, 1000):
                n += 1
                stamp = int(info["source_timestamp"])
                if stamp - last >= self.min_gap_ns:
                    channel.log(data, log_time=stamp)
                    last = stamp
                    self.relayed += 1
            self.last_sent[topic] = last
        return n

    def stop(self) -> None:
        self.running = False
        self.taker.join(timeout=5.0)
        self.server.stop()
        with self.lock:
            for _, channel in self.channels.values():
                if channel is not None:
                    channel.close()
        self.get_logger().info(f"live view stopped: {self.relayed} messages passed on")
        self.takers.destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(LiveViewNode, "live_view", args)


if __name__ == "__main__":
    main()
