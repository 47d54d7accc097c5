"""Refused input as a value: what kind of refusal, which field, its value, what is allowed.

A :class:`Refusal` is a ValueError (so callers that only report it need
nothing new), and carries its parts, so that rate-limited logging and the
plant's counters key on ``kind`` and ``field`` instead of parsing text.
"""

from __future__ import annotations

import enum
from typing import Any


class RefusalKind(enum.Enum):
    VALUE = "value"      # a field outside its range, of the wrong type, or not one of the choices
    AHEAD = "ahead"      # a stamp too far ahead of the plant's time
    STALE = "stale"      # a stamp too old (real time)
    ORDER = "order"      # a stamp older than the last accepted one
    ORIGIN = "origin"    # a stamp from before the plant's time origin (a reset or restart)


class Refusal(ValueError):
    """Why an input was refused: ``kind``, ``field``, ``value`` and ``allowed`` (text)."""

    def __init__(self, kind: RefusalKind, field: str, value: Any, allowed: str, message: str | None = None) -> None:
        self.kind = kind
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(message or f"{field} = {value!r} is out of range: allowed {allowed}")

    @property
    def key(self) -> str:
        """One rate-limited log line per key: the kind and the field."""
        return f"{self.kind.value}:{self.field}"
