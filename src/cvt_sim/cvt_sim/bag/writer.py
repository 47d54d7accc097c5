"""A rosbag2 bag directory (one MCAP file and ``metadata.yaml``), no ROS needed.

Lifecycle as in the mcap library's own writer: :meth:`BagWriter.start`,
then :meth:`add_topic` and :meth:`write` as messages come, then
:meth:`finish`, which closes the MCAP file with its summary and writes
``metadata.yaml``. Chunks are zstd-compressed and closed at least every
``flush_interval`` seconds of wall time, so a process killed hard leaves a
file readable up to its last closed chunk (:func:`cvt_sim.bag.recover`
rebuilds summary and metadata from it).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml
from mcap.writer import CompressionType, Writer

from ..wire.msgdefs import full_definition, normalize

ROS_DISTRO = "kilted"
METADATA_VERSION = 9


@dataclass
class TopicInfo:
    """One recorded topic: its channel, type and what its publishers offered."""

    name: str
    type: str                      # pkg/msg/Type
    offered_qos: list[dict[str, Any]]
    channel_id: int = 0
    count: int = 0
    sequence: int = 0


@dataclass
class BagStats:
    start_ns: int = 0
    end_ns: int = 0
    topics: dict[str, TopicInfo] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


def qos_yaml(profiles: list[dict[str, Any]]) -> str:
    """``offered_qos_profiles`` as rosbag2 writes it into MCAP channel metadata."""
    return yaml.safe_dump(profiles, sort_keys=False).strip() if profiles else ""


def metadata_document(name: str, stats: BagStats, *, compression: str = "zstd",
                      custom: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``metadata.yaml`` content (rosbag2 format version 9); ``custom`` joins its custom_data."""
    path = f"{name}_0.mcap"
    duration = max(stats.end_ns - stats.start_ns, 0)
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": stats.start_ns},
        "message_count": stats.message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                "offered_qos_profiles": t.offered_qos, "type_description_hash": ""},
             "message_count": t.count}
            for t in stats.topics.values()
        ],
        # Compression is MCAP's own, per chunk; rosbag2's file-level compression is off.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [path],
        "files": [{"path": path, "starting_time": {"nanoseconds_since_epoch": stats.start_ns},
                   "duration": {"nanoseconds": duration}, "message_count": stats.message_count}],
        "custom_data": {"writer": "cvt_sim", "chunk_compression": compression, **(custom or {})},
        "ros_distro": ROS_DISTRO,
    }}


def write_metadata(directory: Path, name: str, stats: BagStats, *, compression: str = "zstd",
                   custom: Mapping[str, str] | None = None) -> str:
    text = yaml.safe_dump(metadata_document(name, stats, compression=compression, custom=custom), sort_keys=False)
    tmp = directory / "metadata.yaml.tmp"
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(directory / "metadata.yaml")  # never a half-written metadata file
    return text


class BagWriter:
    """Writes ``directory/<name>_0.mcap`` and ``directory/metadata.yaml``.

    ``name`` defaults to the directory's; a bag written under a temporary name
    and renamed afterwards (recovery) gives the final one.
    """

    def __init__(self, directory: str | Path, *, chunk_size: int = 1 << 20, flush_interval: float = 0.5,
                 compression: str = "zstd", name: str | None = None) -> None:
        if compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression = {compression!r} is not allowed: zstd, lz4 or none")
        if not 0.0 < flush_interval <= 60.0:
            raise ValueError(f"flush_interval = {flush_interval!r} is out of range: allowed (0, 60] [s]")
        self.directory = Path(directory)
        self.name = name if name is not None else self.directory.name
        self.chunk_size = chunk_size
        self.flush_interval = flush_interval
        self.compression = compression
        self.stats = BagStats()
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._last_flush = 0.0

    @property
    def mcap_path(self) -> Path:
        return self.directory / f"{self.name}_0.mcap"

    def start(self) -> None:
        """Create the directory (it must not exist or be empty) and open the MCAP file."""
        if self.directory.exists() and any(self.directory.iterdir()):
            raise ValueError(f"bag directory {self.directory} exists and is not empty: choose another name")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._file = self.mcap_path.open("wb")
        self._writer = Writer(self._file, chunk_size=self.chunk_size,
                              compression={"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                           "none": CompressionType.NONE}[self.compression])
        self._writer.start(profile="ros2", library="cvt_sim recorder")
        self._last_flush = time.monotonic()

    def add_topic(self, name: str, type_name: str, offered_qos: list[dict[str, Any]] | None = None,
                  definition: str | None = None) -> TopicInfo:
        """Register a topic; its schema is the full ``ros2msg`` definition (found, or given)."""
        w = self._require()
        if name in self.stats.topics:
            return self.stats.topics[name]
        t = normalize(type_name)
        if t not in self._schemas:
            text = definition if definition is not None else full_definition(t)
            self._schemas[t] = w.register_schema(name=t, encoding="ros2msg", data=text.encode())
        info = TopicInfo(name, t, list(offered_qos or []))
        info.channel_id = w.register_channel(topic=name, message_encoding="cdr", schema_id=self._schemas[t],
                                             metadata={"offered_qos_profiles": qos_yaml(info.offered_qos)})
        self.stats.topics[name] = info
        return info

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None,
              sequence: int | None = None) -> None:
        """One serialized (CDR) message; times in ns since the epoch."""
        w = self._require()
        info = self.stats.topics[topic]
        info.count += 1
        info.sequence += 1
        w.add_message(channel_id=info.channel_id, log_time=log_time, data=data,
                      publish_time=log_time if publish_time is None else publish_time,
                      sequence=info.sequence if sequence is None else sequence)
        st = self.stats
        if st.start_ns == 0 or log_time < st.start_ns:
            st.start_ns = log_time
        if log_time > st.end_ns:
            st.end_ns = log_time

    def flush_if_due(self) -> None:
        """Close the chunk in progress if it is older than ``flush_interval`` (bounded loss on a kill)."""
        now = time.monotonic()
        if self._writer is not None and now - self._last_flush >= self.flush_interval:
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._last_flush = now

    def finish(self, custom: Mapping[str, str] | None = None) -> BagStats:
        """Close the MCAP file (summary, rosbag2 metadata record) and write ``metadata.yaml``.

        ``custom``: string pairs for metadata.yaml's ``custom_data`` (and an MCAP
        metadata record ``cvt_sim``), such as the losses the recorder counted.
        """
        w = self._require()
        text = yaml.safe_dump(metadata_document(self.name, self.stats, compression=self.compression, custom=custom),
                              sort_keys=False)
        w.add_metadata("rosbag2", {"serialized_metadata": text})
        if custom:
            w.add_metadata("cvt_sim", dict(custom))
        w.finish()  # type: ignore[no-untyped-call]
        assert self._file is not None
        self._file.close()
        self._writer = None
        self._file = None
        write_metadata(self.directory, self.name, self.stats, compression=self.compression, custom=custom)
        return self.stats

    def _require(self) -> Writer:
        if self._writer is None:
            raise RuntimeError("BagWriter: call start() first (or the bag is finished)")
        return self._writer
