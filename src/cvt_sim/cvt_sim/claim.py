"""One commander at a time: the plant's claim on its command input, as ros2_control claims an interface.

The first publisher whose command the plant accepts holds the claim; commands
from any other publisher are refused while it does. The claim passes on when
its holder goes away (it is no longer among the topic's publishers) or falls
silent for the watchdog time, or when it is released (a service). Publishers
are told apart by their DDS publisher GID, from each message's info. No ROS
here: the node passes GIDs and the live publisher set in.
"""

from __future__ import annotations

import enum
from collections.abc import Collection
from dataclasses import dataclass


class ClaimVerdict(enum.Enum):
    HELD = "held"          # from the holder: accepted
    TAKEN = "taken"        # no holder (first command, or released): this publisher holds it now
    PASSED = "passed"      # the holder went away or fell silent: this publisher holds it now
    REFUSED = "refused"    # another publisher holds it


@dataclass
class CommandClaim:
    """Who may command. Times [s] are the plant's simulated time."""

    holder: bytes | None = None
    last_command: float = 0.0   # when the holder's last command was accepted [s]
    refused: int = 0            # commands refused because another publisher held the claim
    changes: int = 0            # times the claim went to a new holder

    def admit(self, gid: bytes | None, now: float, silent_after: float,
              alive: Collection[bytes] | None = None) -> ClaimVerdict:
        """The verdict on a command from ``gid`` at ``now``.

        ``silent_after`` [s]: a holder with no command for that long loses the claim.
        ``alive``: the publishers the graph shows now (None: not looked up); a
        holder missing from it has gone away. ``gid`` None (a middleware that
        gives no publisher GID) is always admitted: there is nothing to tell apart.
        """
        if gid is None:
            return ClaimVerdict.HELD
        if self.holder is None:
            return self._give(gid, now, ClaimVerdict.TAKEN)
        if gid == self.holder:
            self.last_command = now
            return ClaimVerdict.HELD
        gone = alive is not None and not any(same_gid(self.holder, g) for g in alive)
        if gone or now - self.last_command > silent_after:
            return self._give(gid, now, ClaimVerdict.PASSED)
        self.refused += 1
        return ClaimVerdict.REFUSED

    def release(self) -> bytes | None:
        """Give the claim up (the next command's publisher takes it); the one who held it."""
        was, self.holder = self.holder, None
        return was

    def _give(self, gid: bytes, now: float, verdict: ClaimVerdict) -> ClaimVerdict:
        self.holder = gid
        self.last_command = now
        self.changes += 1
        return verdict


def same_gid(a: bytes, b: bytes) -> bool:
    """GIDs from message info and from the graph can differ in padding (16 vs 24 bytes)."""
    n = min(len(a), len(b))
    return a[:n] == b[:n] and not a[n:].strip(b"\x00") and not b[n:].strip(b"\x00")


__all__ = ["ClaimVerdict", "CommandClaim", "same_gid"]
