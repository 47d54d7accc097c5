"""Fixed CDR layouts of ROS 2 messages, built from their ``.msg`` definitions.

ROS 2 puts a message on the wire as plain CDR (XCDR1, little endian): a
4-byte encapsulation header, then every field in order, each aligned to
its own size (at most 8) counted from after the header; a string is a
uint32 length (with its NUL) and the bytes, a sequence a uint32 count and
the elements.

A :class:`Layout` fixes everything that varies in length (strings,
sequence counts) to given constants, so that every message of the stream
has the same size and its fields fixed offsets: a numpy structured dtype.
A whole period's samples are then encoded in a few vectorized assignments
(``publish()`` takes the bytes as they are), and a reader can take the
fields it needs straight from the bytes. Padding is zero, unlike rclpy's
own serializer, which leaves uninitialised bytes there.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .msgdefs import msg_text, normalize

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian
_HEADER = len(ENCAPSULATION)

# Primitive types: numpy type, size = alignment.
PRIMITIVE_TYPES: dict[str, str] = {
    "bool": "u1", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1", "uint16": "<u2", "int16": "<i2",
    "uint32": "<u4", "int32": "<i4", "uint64": "<u8", "int64": "<i8", "float32": "<f4", "float64": "<f8",
}
# Their struct codes (standard sizes under "<").
_STRUCT = {"u1": "B", "i1": "b", "<u2": "H", "<i2": "h", "<u4": "I", "<i4": "i", "<u8": "Q", "<i8": "q",
           "<f4": "f", "<f8": "d"}
_ARRAY = re.compile(r"^(?P<base>[^\[]+)(\[(?P<bound><=)?(?P<n>\d*)\])?$")


@dataclass(frozen=True)
class FieldDef:
    """One field of a ``.msg``: its name, base type and array form."""

    name: str
    base: str            # primitive name, "string", or pkg/msg/Type
    array: str = ""      # "" (scalar), "fixed" (T[N]) or "sequence" (T[] and T[<=N])
    length: int = 0      # N of T[N]


def fields_of(type_name: str) -> list[FieldDef]:
    """The fields (not the constants) of a message type, in wire order."""
    full = normalize(type_name)
    pkg = full.split("/")[0]
    out: list[FieldDef] = []
    for raw in msg_text(full).splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1] or "=" in line.split()[0]:
            continue  # a constant NAME=value
        m = _ARRAY.match(parts[0])
        if m is None:
            raise ValueError(f"{full}: cannot read the field type {parts[0]!r}")
        base = m.group("base")
        if base.startswith("string<=") or base.startswith("wstring"):
            base = "string"
        if base not in PRIMITIVE_TYPES and base != "string":
            base = "std_msgs/msg/Header" if base == "Header" else normalize(base) if "/" in base \
                else f"{pkg}/msg/{base}"
        array = ""
        length = 0
        if m.group(2):
            if m.group("n") and not m.group("bound"):
                array, length = "fixed", int(m.group("n"))
            else:
                array = "sequence"
        out.append(FieldDef(parts[1], base, array, length))
    return out


class Layout:
    """A message type with every variable length fixed: one numpy record per message.

    ``constants`` give the value of each string (and string sequence) field,
    by dotted path (``header.frame_id``, default ""); ``lengths`` the count
    of each other sequence (default 0). Record fields are the dotted paths
    of the primitive fields; :meth:`encode` fills them.
    """

    def __init__(self, type_name: str, *, constants: Mapping[str, str | Sequence[str]] | None = None,
                 lengths: Mapping[str, int] | None = None) -> None:
        self.type_name = normalize(type_name)
        self._constants = dict(constants or {})
        self._lengths = dict(lengths or {})
        self._names: list[str] = []
        self._formats: list[Any] = []
        self._offsets: list[int] = []
        self._fixed: list[tuple[int, bytes]] = []  # constant bytes at an offset
        end = self._lay_out(self.type_name, "", 0)
        self.size = _HEADER + end
        self.padded_size = -(-self.size // 4) * 4  # what a Fast DDS reader receives
        self.dtype = np.dtype({"names": self._names, "formats": self._formats,
                               "offsets": [_HEADER + o for o in self._offsets], "itemsize": self.size})
        template = bytearray(self.size)
        template[:_HEADER] = ENCAPSULATION
        for off, data in self._fixed:
            template[_HEADER + off:_HEADER + off + len(data)] = data
        self.template = bytes(template)

    # -- building -----------------------------------------------------------------
    def _lay_out(self, type_name: str, prefix: str, pos: int) -> int:
        for f in fields_of(type_name):
            path = prefix + f.name
            if f.base == "string":
                pos = self._strings(path, f, pos)
            elif f.base in PRIMITIVE_TYPES:
                pos = self._primitive(path, f, pos)
            else:
                if f.array:
                    raise ValueError(f"{self.type_name}: arrays of messages ({path}) have no fixed layout")
                pos = self._lay_out(f.base, path + ".", pos)
        return pos

    def _primitive(self, path: str, f: FieldDef, pos: int) -> int:
        size = np.dtype(PRIMITIVE_TYPES[f.base]).itemsize
        count = f.length
        if f.array == "sequence":
            count = int(self._lengths.get(path, 0))
            pos = self._constant(pos, struct.pack("<I", count))
        if not f.array or count:
            pos = _align(pos, size)
        self._names.append(path)
        self._formats.append((PRIMITIVE_TYPES[f.base], (count,)) if f.array else PRIMITIVE_TYPES[f.base])
        self._offsets.append(pos)
        return pos + size * (count if f.array else 1)

    def _strings(self, path: str, f: FieldDef, pos: int) -> int:
        value = self._constants.get(path, [] if f.array == "sequence" else "")
        values = [value] if isinstance(value, str) else list(value)
        if f.array == "sequence":
            pos = self._constant(pos, struct.pack("<I", len(values)))
        elif (f.array == "fixed" and len(values) != f.length) or (not f.array and len(values) != 1):
            raise ValueError(f"{self.type_name}: {path} needs {f.length or 1} string(s), got {values!r}")
        for v in values:
            data = v.encode() + b"\x00"
            pos = self._constant(pos, struct.pack("<I", len(data)) + data)
        return pos

    def _constant(self, pos: int, data: bytes) -> int:
        pos = _align(pos, 4) if len(data) >= 4 else pos
        self._fixed.append((pos, data))
        return pos + len(data)

    # -- use ----------------------------------------------------------------------
    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._names)

    def offset(self, path: str) -> int:
        """Byte offset of a field in the serialized message (encapsulation header included)."""
        return _HEADER + self._offsets[self._names.index(path)]

    def records(self, n: int) -> NDArray[np.void]:
        """``n`` records holding the constants, the fields zero: fill them, then :meth:`to_bytes`.

        Built from bytes: numpy copies a structured record field by field, so
        copying records would leave the constants and the padding between
        fields undefined.
        """
        return np.frombuffer(bytearray(self.template * n), dtype=self.dtype)

    def to_bytes(self, records: NDArray[np.void]) -> list[bytes]:
        """One serialized message per record."""
        buf = records.tobytes()
        size = self.size
        return [buf[i:i + size] for i in range(0, len(buf), size)]

    def encode(self, columns: Mapping[str, Any], n: int) -> list[bytes]:
        """``n`` messages; ``columns`` maps field paths to arrays (n or n x count) or scalars."""
        rec = self.records(n)
        for name, value in columns.items():
            rec[name] = value
        return self.to_bytes(rec)

    def fits(self, data: bytes) -> bool:
        """Are these the bytes of a message of this layout? Its size, or (as a reader gets it
        from Fast DDS, which pads every payload to a multiple of 4 bytes) that size padded."""
        n = len(data)
        return (n == self.size or n == self.padded_size) and data[:_HEADER] == ENCAPSULATION

    def decode(self, data: bytes) -> np.void:
        """The fields of one serialized message of this layout (its size is checked)."""
        if not self.fits(data):
            raise ValueError(f"{self.type_name}: {len(data)} bytes do not match the fixed layout "
                             f"({self.size} bytes, CDR little endian)")
        out: np.void = np.frombuffer(data, dtype=self.dtype, count=1)[0]
        return out

    def picker(self, *paths: str) -> Callable[[bytes], tuple[Any, ...] | None]:
        """A reader of a few scalar fields (in wire order) straight from a serialized message of
        this layout; it answers None for bytes of another size or encoding. Cheaper than :meth:`decode` for a
        reader that looks at most messages only to pass them by."""
        idx = [self._names.index(p) for p in paths]
        if idx != sorted(idx):
            raise ValueError(f"{self.type_name}: a picker reads scalars in wire order, not {paths}")
        start, packer = self._packed(idx, "a picker reads scalars")
        unpack, fits = packer.unpack_from, self.fits

        def pick(data: bytes) -> tuple[Any, ...] | None:
            return unpack(data, start) if fits(data) else None
        return pick

    def tail(self, first: str) -> tuple[int, struct.Struct]:
        """(offset, packer) of the fields from ``first`` to the end, scalars only, with their padding.

        For fields known only when a message goes out: ``data[:offset] + packer.pack(*values)``.
        """
        i = self._names.index(first)
        return self._packed(list(range(i, len(self._names))), "a tail holds scalars")

    def _packed(self, idx: list[int], why: str) -> tuple[int, struct.Struct]:
        """(offset in the message, struct) of the scalar fields ``idx`` (in wire order), padding between."""
        fmt = "<"
        pos = self._offsets[idx[0]]
        for i in idx:
            f, off = self._formats[i], self._offsets[i]
            if not isinstance(f, str):
                raise ValueError(f"{self.type_name}: {self._names[i]} is an array; {why}")
            fmt += "x" * (off - pos) + _STRUCT[f]
            pos = off + np.dtype(f).itemsize
        return _HEADER + self._offsets[idx[0]], struct.Struct(fmt)


def _align(pos: int, size: int) -> int:
    a = min(size, 8)
    return (pos + a - 1) // a * a
