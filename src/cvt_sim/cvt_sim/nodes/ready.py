"""A reader tells the plant it is matched: so that no stream sample goes out before it can arrive.

DDS matches a writer and a reader on each side separately. The plant sees a
reader as soon as *its* side has matched it, but a volatile reader drops what
arrives before *its* side has matched the writer; on a loaded machine that
side can lag by seconds, and the reader then misses the run's first samples
(a recorder missing whole periods, a lockstep controller never answering).

cvt_sim's readers therefore announce themselves, with two marker topics that
carry no messages, only subscriptions the plant sees in the ROS graph:

- at start, a subscription on ``/cvt/readers`` says "I will announce";
- once every one of its stream subscriptions has matched a publisher (its
  own side), a subscription on ``/cvt/ready`` says "I am ready".

The plant starts its clock only when every node on ``/cvt/readers`` is also
on ``/cvt/ready`` (:func:`waiting_for`). A reader of some other tool takes
part in nothing and is not waited for.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Empty

from .qos import QUIET_SUB

READERS_TOPIC = "/cvt/readers"
READY_TOPIC = "/cvt/ready"
_MARKER_QOS = QoSProfile(depth=1)


class ReadyMarker:
    """Announce ``node`` as a reader; mark it ready once ``subscriptions()`` have all matched a publisher
    (and ``also()`` holds, where given)."""

    def __init__(self, node: Node, subscriptions: Callable[[], Sequence[Any]],
                 also: Callable[[], bool] | None = None) -> None:
        self._node = node
        self._subscriptions = subscriptions
        self._also = also
        self.ready = False
        node.create_subscription(Empty, READERS_TOPIC, lambda m: None, _MARKER_QOS, event_callbacks=QUIET_SUB)
        self._timer = node.create_timer(0.02, self._check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check(self) -> None:
        subs = self._subscriptions()
        if subs and all(s.get_publisher_count() > 0 for s in subs) and (self._also is None or self._also()):
            self._node.create_subscription(Empty, READY_TOPIC, lambda m: None, _MARKER_QOS, event_callbacks=QUIET_SUB)
            self._node.destroy_timer(self._timer)
            self.ready = True


def _nodes(node: Node, topic: str) -> set[str]:
    return {f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in node.get_subscriptions_info_by_topic(topic)}


def waiting_for(node: Node) -> set[str]:
    """The announced readers not ready yet (by node name): the plant waits while there are any."""
    return _nodes(node, READERS_TOPIC) - _nodes(node, READY_TOPIC)
