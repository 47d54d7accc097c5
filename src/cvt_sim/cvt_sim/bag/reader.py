"""Reading bags back: raw records (mcap library) and decoded messages (rosbags).

Neither needs ROS: messages decode from the definitions embedded in the
file. Input is checked first (:mod:`.check`); data damaged past those
checks ends in a :class:`BagError` too, never a parser's traceback.
:func:`recover` (in :mod:`.recover`) turns a cut or damaged file into a
complete bag.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.records import Channel

from .check import BagError, mcap_file, recover_hint, summary
from .recover import Recovery, recover
from .writer import TopicInfo, write_metadata


@dataclass
class RawMessage:
    topic: str
    type: str          # pkg/msg/Type
    data: bytes        # CDR, as on the wire
    log_time: int      # ns
    publish_time: int  # ns
    sequence: int
    offered_qos: list[dict[str, Any]]


def _qos(channel: Channel) -> list[dict[str, Any]]:
    text = channel.metadata.get("offered_qos_profiles", "")
    loaded = yaml.safe_load(text) if text else []
    return loaded if isinstance(loaded, list) else []


def raw_messages(bag: str | Path, topics: set[str] | None = None) -> Iterator[RawMessage]:
    """Every message in log-time order, undecoded.

    A channel's QoS list is parsed once and shared by its messages (do not modify it).
    """
    qos: dict[int, list[dict[str, Any]]] = {}  # parsing the YAML per message cost 0.5 ms each
    summary(bag)  # a cut file is refused before its first message, not part-way
    with mcap_file(bag).open("rb") as f, _damage(bag):
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(topics=list(topics) if topics else None,
                                                         log_time_order=True):
            if channel.id not in qos:
                qos[channel.id] = _qos(channel)
            yield RawMessage(channel.topic, schema.name if schema else "", msg.data, msg.log_time,
                             msg.publish_time, msg.sequence, qos[channel.id])


@contextmanager
def _damage(bag: str | Path) -> Iterator[None]:
    """Data that passed the checks but does not parse (a flipped byte in a chunk): a BagError."""
    try:
        yield
    except BagError:
        raise
    except Exception as exc:  # decompressors and parsers raise many kinds on garbage
        raise BagError(f"{bag}: damaged data ({type(exc).__name__}: {str(exc)[:80]}): {recover_hint(bag)}, "
                       "skipping damaged ones") from None


@dataclass
class DecodedMessage:
    topic: str
    log_time: int      # recorder receive time [ns]
    publish_time: int  # the publisher's clock at publish (DDS source timestamp) [ns]
    message: Any       # decoded with the bag's own definitions


def decoded_messages(bag: str | Path, topics: set[str] | None = None) -> Iterator[DecodedMessage]:
    """Every message of ``topics`` in log-time order, decoded by rosbags with the embedded definitions."""
    from rosbags.highlevel import AnyReader

    p = Path(bag)
    summary(bag)
    with _damage(bag), AnyReader([p if p.is_dir() else p.parent]) as types, mcap_file(bag).open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=list(topics) if topics else None,
                                                                 log_time_order=True):
            yield DecodedMessage(channel.topic, msg.log_time, msg.publish_time,
                                 types.deserialize(msg.data, schema.name if schema else ""))


def bag_topics(bag: str | Path) -> dict[str, tuple[str, list[dict[str, Any]]]]:
    """topic -> (type, offered QoS profiles), from the MCAP summary."""
    s = summary(bag)
    return {ch.topic: (s.schemas[ch.schema_id].name if ch.schema_id in s.schemas else "", _qos(ch))
            for ch in s.channels.values()}


def bag_custom_data(bag: str | Path) -> dict[str, str]:
    """``custom_data`` of the bag's ``metadata.yaml`` (the recorder's loss counts); {} without one."""
    p = Path(bag)
    meta = (p if p.is_dir() else p.parent) / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError):
        return {}  # mcap_file() has refused a bag directory like this already
    info = doc.get("rosbag2_bagfile_information", {}) if isinstance(doc, dict) else {}
    custom = info.get("custom_data") if isinstance(info, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def bag_counts(bag: str | Path) -> dict[str, int]:
    """Per-topic message counts from the MCAP summary."""
    s = summary(bag)
    assert s.statistics is not None  # summary() refuses a file without
    return {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items() if cid in s.channels}


__all__ = ["BagError", "DecodedMessage", "RawMessage", "Recovery", "TopicInfo", "bag_counts", "bag_custom_data",
           "bag_topics", "decoded_messages", "mcap_file", "raw_messages", "recover", "write_metadata"]
