"""Messages lost on the way to a recorder, counted from the writers' sequence numbers.

DDS numbers every sample a writer publishes (1, 2, 3, ...). A reader that
sees writer W jump from n to n + 3 has lost two of W's samples, whatever
the QoS (a best-effort link, a reliable writer whose history a slow reader
fell out of). Counting starts at a writer's first sample received: a
recording that joins a running publisher loses nothing by that.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class TopicLosses:
    lost: int = 0
    gaps: int = 0
    last: dict[bytes, int] = field(default_factory=dict)  # writer GID -> last sequence number seen
    first: dict[bytes, int] = field(default_factory=dict)  # writer GID -> first sequence number seen


class SequenceTracker:
    """Per topic and writer: the messages whose sequence numbers were skipped."""

    def __init__(self) -> None:
        self.topics: dict[str, TopicLosses] = {}

    def observe(self, topic: str, writer: bytes, sequence: int | None) -> int:
        """One received message; returns how many of its writer's messages just went missing."""
        t = self.topics.get(topic)
        if t is None:
            t = self.topics[topic] = TopicLosses()
        if sequence is None:
            return 0  # this middleware does not say
        last = t.last.get(writer)
        if last is None:
            t.first[writer] = sequence
            t.last[writer] = sequence
            return 0
        if sequence <= last:
            return 0  # a duplicate or a late resend: nothing lost
        t.last[writer] = sequence
        missing = sequence - last - 1
        if missing:
            t.lost += missing
            t.gaps += 1
        return missing

    def lost(self, topic: str) -> int:
        t = self.topics.get(topic)
        return t.lost if t is not None else 0

    @property
    def total(self) -> int:
        return sum(t.lost for t in self.topics.values())
