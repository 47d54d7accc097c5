"""Reading bags back: raw records (mcap library) and decoded messages (rosbags).

Neither needs ROS: messages decode from the definitions embedded in the
file. :func:`recover` turns the file a hard-killed recorder left (no
summary, maybe a torn last record) into a complete bag.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from .writer import BagStats, BagWriter, TopicInfo, write_metadata


@dataclass
class RawMessage:
    topic: str
    type: str          # pkg/msg/Type
    data: bytes        # CDR, as on the wire
    log_time: int      # ns
    publish_time: int  # ns
    sequence: int
    offered_qos: list[dict[str, Any]]


def mcap_file(bag: str | Path) -> Path:
    """The MCAP file of a bag directory (or the file itself)."""
    p = Path(bag)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"{p}: no .mcap file in this bag directory")
        return files[0]
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such bag")
    return p


def _qos(channel: Channel) -> list[dict[str, Any]]:
    text = channel.metadata.get("offered_qos_profiles", "")
    loaded = yaml.safe_load(text) if text else []
    return loaded if isinstance(loaded, list) else []


def raw_messages(bag: str | Path, topics: set[str] | None = None) -> Iterator[RawMessage]:
    """Every message in log-time order, undecoded.

    A channel's QoS list is parsed once and shared by its messages (do not modify it).
    """
    qos: dict[int, list[dict[str, Any]]] = {}  # parsing the YAML per message cost 0.5 ms each
    with mcap_file(bag).open("rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(topics=list(topics) if topics else None,
                                                         log_time_order=True):
            if channel.id not in qos:
                qos[channel.id] = _qos(channel)
            yield RawMessage(channel.topic, schema.name if schema else "", msg.data, msg.log_time,
                             msg.publish_time, msg.sequence, qos[channel.id])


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
    with AnyReader([p if p.is_dir() else p.parent]) as types, mcap_file(bag).open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=list(topics) if topics else None,
                                                                 log_time_order=True):
            yield DecodedMessage(channel.topic, msg.log_time, msg.publish_time,
                                 types.deserialize(msg.data, schema.name if schema else ""))


def recover(bag: str | Path, out: str | Path | None = None) -> BagStats:
    """Copy the readable part of a bag's MCAP file into a complete bag.

    A recorder killed hard (SIGKILL, power loss) leaves an MCAP file without
    its summary and footer, the last chunk in progress never written. Every
    record up to the last complete one is read sequentially and written
    anew, with a summary and ``metadata.yaml``, to ``out`` (default: the bag
    directory with ``_recovered`` appended). What was only in the killed
    process's memory (at most ``flush_interval``, 0.5 s by default) is gone.
    """
    src = mcap_file(bag)
    dest = Path(out) if out is not None else src.parent.with_name(src.parent.name + "_recovered")
    writer = BagWriter(dest)
    writer.start()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with src.open("rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    sc = schemas[ch.schema_id]
                    if ch.topic not in writer.stats.topics:
                        writer.add_topic(ch.topic, sc.name, _qos(ch), definition=sc.data.decode())
                    writer.write(ch.topic, rec.data, rec.log_time, rec.publish_time, rec.sequence)
        except (McapError, EOFError, ValueError, KeyError):
            pass  # the torn tail: everything before it is kept
    return writer.finish({"recovered_from": str(src)})


def bag_topics(bag: str | Path) -> dict[str, tuple[str, list[dict[str, Any]]]]:
    """topic -> (type, offered QoS profiles), from the MCAP summary."""
    with mcap_file(bag).open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise ValueError(f"{bag}: no summary (a recorder killed hard?): run `cvt-sim recover {bag}`")
    return {ch.topic: (summary.schemas[ch.schema_id].name, _qos(ch)) for ch in summary.channels.values()}


def bag_custom_data(bag: str | Path) -> dict[str, str]:
    """``custom_data`` of the bag's ``metadata.yaml`` (the recorder's loss counts); {} without one."""
    p = Path(bag)
    meta = (p if p.is_dir() else p.parent) / "metadata.yaml"
    if not meta.is_file():
        return {}
    doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    info = doc.get("rosbag2_bagfile_information", {}) if isinstance(doc, dict) else {}
    custom = info.get("custom_data") if isinstance(info, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def bag_counts(bag: str | Path) -> dict[str, int]:
    """Per-topic message counts from the MCAP summary."""
    with mcap_file(bag).open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{bag}: no summary (a recorder killed hard?): run `cvt-sim recover {bag}`")
    return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}


__all__ = ["DecodedMessage", "RawMessage", "TopicInfo", "bag_counts", "bag_custom_data", "bag_topics",
           "decoded_messages", "mcap_file", "raw_messages", "recover", "write_metadata"]
