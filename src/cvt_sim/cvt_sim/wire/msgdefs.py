"""Full ``ros2msg`` definitions, as rosbag2 embeds them in MCAP schemas.

The schema of ``pkg/msg/Type`` is its ``.msg`` text, then for every type it
depends on (depth first, each once) a separator line of 80 ``=``, a line
``MSG: pkg/Type`` and that type's text. The ``.msg`` files are found the way
ament finds them, under ``<prefix>/share/<pkg>/msg/`` for each prefix of
``AMENT_PREFIX_PATH``; no ROS import is needed.
"""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path

SEPARATOR = "=" * 80
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
    "int64", "uint64", "string", "wstring",
})
_BOUNDED_STRING = re.compile(r"^w?string<=\d+$")


def normalize(type_name: str) -> str:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``pkg/msg/Type``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return type_name
    raise ValueError(f"message type {type_name!r}: expected 'pkg/msg/Type' or 'pkg/Type'")


def _prefixes() -> list[Path]:
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


@lru_cache(maxsize=256)
def msg_text(type_name: str) -> str:
    """The ``.msg`` text of a message type, from the ament prefixes."""
    pkg, _, name = normalize(type_name).split("/")
    for prefix in _prefixes():
        path = prefix / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text(encoding="utf-8")
    raise LookupError(f"no definition of {type_name} under AMENT_PREFIX_PATH (share/{pkg}/msg/{name}.msg)")


def field_types(text: str, package: str) -> list[str]:
    """The complex (non-primitive) field types of a ``.msg`` text, as ``pkg/msg/Type``."""
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1]:
            continue  # a constant (NAME=value) or malformed
        base = re.sub(r"\[[^\]]*\]$", "", parts[0])  # arrays: T[], T[3], T[<=3]
        if base in PRIMITIVES or _BOUNDED_STRING.match(base):
            continue
        if base == "Header":
            out.append("std_msgs/msg/Header")
        elif "/" in base:
            out.append(normalize(base))
        else:
            out.append(f"{package}/msg/{base}")  # a type of the same package
    return out


def full_definition(type_name: str) -> str:
    """The rosbag2/MCAP ``ros2msg`` schema text of ``type_name`` with all its dependencies."""
    root = normalize(type_name)
    seen: set[str] = {root}
    parts = [msg_text(root).rstrip("\n")]

    def visit(t: str) -> None:
        pkg = t.split("/")[0]
        for dep in field_types(msg_text(t), pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, _, dname = dep.split("/")
            parts.append(f"{SEPARATOR}\nMSG: {dpkg}/{dname}\n{msg_text(dep).rstrip(chr(10))}")
            visit(dep)
    visit(root)
    return "\n".join(parts) + "\n"
