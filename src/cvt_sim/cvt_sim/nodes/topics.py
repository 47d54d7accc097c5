"""What the recorder and the live view share: which topics they read, raw, and how to find more.

Both read messages as the wire carries them (CDR bytes) and never import a
message class they do not need beyond its type support.
"""

from __future__ import annotations

import fnmatch
import importlib
from collections.abc import Container, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from ..model.params import FieldSpec

# The state of each period's first sample, alone (PlantState, as on /cvt/state): what the
# controller answers. It repeats /cvt/state, so it is not recorded or viewed unless asked for.
PERIOD_STATE = "/cvt/period_state"
REPEATS = (PERIOD_STATE,)
EXCLUDE_TOPICS = FieldSpec("exclude_topics", "", "topic patterns (fnmatch) left out where `topics` matches them; "
                           "by default /cvt/period_state, which repeats /cvt/state's first sample of each period",
                           kind=list, default=list(REPEATS), read_only=True)

# cvt_sim's own topics: type, and whether the topic is latched (transient local).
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


def get_message(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type`` (rosidl_runtime_py's lookup, which the wheels lack)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"{type_name!r} is not a message type (pkg/msg/Type)")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"message type {type_name} is not installed here") from None


@dataclass(frozen=True)
class TopicFilter:
    """Which topics a node takes: those matching a shell pattern of ``patterns`` and none of ``exclude``."""

    patterns: tuple[str, ...]
    exclude: tuple[str, ...] = ()

    @classmethod
    def from_settings(cls, s: Mapping[str, Any]) -> TopicFilter:
        """From a node's ``topics`` and ``exclude_topics`` settings."""
        return cls(tuple(str(p) for p in s["topics"]), tuple(str(p) for p in s["exclude_topics"]))

    def wants(self, topic: str) -> bool:
        return (any(fnmatch.fnmatchcase(topic, p) for p in self.patterns)
                and not any(fnmatch.fnmatchcase(topic, p) for p in self.exclude))


def new_offered(node: Node, have: Container[str], topics: TopicFilter) -> Iterator[tuple[str, str, bool, bool]]:
    """(topic, type, reliable, latched) of every topic in the graph that ``topics`` wants, is not in
    ``have`` and has a publisher: reliable only if all its publishers are, latched only if all are
    transient local (what a reader must ask for to match them all)."""
    for topic, types in node.get_topic_names_and_types():
        if topic in have or not topics.wants(topic):
            continue
        pubs = node.get_publishers_info_by_topic(topic)
        if not pubs:
            continue  # only subscribers so far: nothing offered
        yield (topic, types[0],
               all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs),
               all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs))
