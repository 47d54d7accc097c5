"""Recovering what a damaged bag still holds: every complete, intact chunk, into a new bag.

A recorder killed hard (SIGKILL, power loss) leaves an MCAP file without its
summary and footer, and its last chunk torn; a disk or a copy can flip bytes.
The file is walked record by record from its start: a record that runs past
the end of the file is where the readable part ends; a chunk whose contents
fail their CRC or do not decompress is skipped and counted, and the walk goes
on past it (its length still frames it; a whole file's summary still gives
the channels such a chunk defined). Everything read is written anew,
with a summary and ``metadata.yaml``, into a temporary directory beside the
destination that is renamed into place at the end: a failed recovery leaves
nothing behind, and a second one can start afresh.
"""

from __future__ import annotations

import io
import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from .check import MAGIC, BagError, mcap_file
from .writer import BagStats, BagWriter

_HEADER = struct.Struct("<BQ")  # opcode, record length
_OPCODES = {int(op) for op in Opcode}


@dataclass
class Recovery:
    """What a recovery kept and what it could not."""

    out: Path
    stats: BagStats
    damaged_chunks: int = 0     # skipped: their contents failed the CRC or did not decompress
    orphaned: int = 0           # messages whose channel was only in a damaged chunk
    readable_bytes: int = 0     # where the readable part of the file ends (its size if whole)
    whole: bool = False         # the file ended in its footer

    def describe(self) -> str:
        parts = [f"recovered {self.stats.message_count} messages into {self.out}: "
                 + (", ".join(f"{t.name} {t.count}" for t in self.stats.topics.values()) or "none")]
        if not self.whole:
            parts.append(f"the file is readable up to byte {self.readable_bytes}")
        if self.damaged_chunks:
            parts.append(f"{self.damaged_chunks} damaged chunk(s) skipped")
        if self.orphaned:
            parts.append(f"{self.orphaned} message(s) of channels defined only in those dropped")
        return "; ".join(parts)


def _frames(f: IO[bytes], size: int) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of each whole record after the magic, until the footer or the cut."""
    pos = len(MAGIC)
    while pos + _HEADER.size <= size:
        op, length = _HEADER.unpack(f.read(_HEADER.size))
        if op not in _OPCODES or pos + _HEADER.size + length > size:
            return  # torn (or framing lost to a flipped byte): the readable part ends here
        body = f.read(length)
        yield pos, op, body
        pos += _HEADER.size + length
        if op == Opcode.FOOTER:
            return


def _chunk_records(body: bytes) -> list[Schema | Channel | Message] | None:
    """The records in a chunk, or None when its contents are damaged."""
    try:
        records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
    except Exception:  # decompressors and parsers raise many kinds on garbage
        return None
    return [r for r in records if isinstance(r, Schema | Channel | Message)]


def _record(op: int, body: bytes) -> Schema | Channel | Message | None:
    stream = ReadDataStream(io.BytesIO(body))
    rec: Schema | Channel | Message | None = None
    if op == Opcode.SCHEMA:
        rec = Schema.read(stream)
    elif op == Opcode.CHANNEL:
        rec = Channel.read(stream)
    elif op == Opcode.MESSAGE:
        rec = Message.read(stream, len(body))
    return rec


class _Copier:
    """Writes what the walk finds; channels and schemas are known once their records have passed."""

    def __init__(self, writer: BagWriter, result: Recovery) -> None:
        self.writer = writer
        self.result = result
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def take(self, rec: Schema | Channel | Message) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        else:
            ch = self.channels.get(rec.channel_id)
            sc = self.schemas.get(ch.schema_id) if ch is not None else None
            if ch is None or sc is None:
                self.result.orphaned += 1
                return
            if ch.topic not in self.writer.stats.topics:
                text = ch.metadata.get("offered_qos_profiles", "")
                qos = yaml.safe_load(text) if text else []
                self.writer.add_topic(ch.topic, sc.name, qos if isinstance(qos, list) else [],
                                      definition=sc.data.decode("utf-8", "replace"))
            self.writer.write(ch.topic, rec.data, rec.log_time, rec.publish_time, rec.sequence)


def recover(bag: str | Path, out: str | Path | None = None) -> Recovery:
    """Copy every intact record of a bag's MCAP file into a complete new bag.

    ``out`` defaults to the bag directory with ``_recovered`` appended; it must
    not exist or be empty. What was only in the killed process's memory (at
    most the recorder's ``flush_interval``, 0.5 s by default) is gone.
    """
    src = mcap_file(bag) if Path(bag).is_file() else _mcap_in(Path(bag))
    dest = Path(out) if out is not None else src.parent.with_name(src.parent.name + "_recovered")
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise BagError(f"{dest} exists and is not empty: remove it or choose another with --out")
    tmp = dest.with_name(f".{dest.name}.recovering")
    shutil.rmtree(tmp, ignore_errors=True)  # a recovery that died half-way (ours by its name)
    writer = BagWriter(tmp, name=dest.name)
    result = Recovery(dest, writer.stats)
    try:
        writer.start()
        copier = _Copier(writer, result)
        _seed_from_summary(src, copier)
        size = src.stat().st_size
        with src.open("rb") as f:
            f.seek(len(MAGIC))
            result.readable_bytes = len(MAGIC)
            for pos, op, body in _frames(f, size):
                result.readable_bytes = pos + _HEADER.size + len(body)
                if op == Opcode.CHUNK:
                    records = _chunk_records(body)
                    if records is None:
                        result.damaged_chunks += 1
                        continue
                    for rec in records:
                        copier.take(rec)
                elif op == Opcode.FOOTER:
                    result.whole = True
                elif op == Opcode.DATA_END:
                    continue  # the summary after it repeats what the data section had
                else:
                    single = _record(op, body)
                    if single is not None:
                        copier.take(single)
        writer.finish({"recovered_from": str(src), "damaged_chunks": str(result.damaged_chunks),
                       "readable_bytes": str(result.readable_bytes)})
        if dest.exists():
            dest.rmdir()  # empty, checked above
        tmp.rename(dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def _seed_from_summary(src: Path, copier: _Copier) -> None:
    """A whole file repeats its schemas and channels in its summary: messages of a channel
    first defined in a damaged chunk then still have it. A cut file has none to give."""
    try:
        with src.open("rb") as f:
            found = make_reader(f).get_summary()
    except Exception:  # a torn footer parses as anything
        return
    if found is not None:
        copier.schemas.update(found.schemas)
        copier.channels.update(found.channels)


def _mcap_in(directory: Path) -> Path:
    """A bag directory's MCAP file, whatever its metadata.yaml (recover rebuilds that)."""
    if not directory.is_dir():
        raise BagError(f"{directory}: no such bag (no file or directory of that name)")
    files = sorted(directory.glob("*.mcap"))
    if not files:
        raise BagError(f"{directory}: no bag here (no .mcap file in this directory)")
    return mcap_file(files[0])


__all__ = ["Recovery", "recover"]
