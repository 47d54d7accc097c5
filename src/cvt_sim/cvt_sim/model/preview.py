"""A previewed reference: torque points on a fixed grid of time, merged as they arrive.

A setpoint node publishes, at its own rate, the profile from a little before
its present to some horizon ahead, always on the same grid of time, so that
consecutive previews agree where they overlap. A reader that keeps what it has
already been told (``Preview.merged``) still knows the reference at an instant
that the newest preview no longer reaches back to, which a reader running
behind its source (a controller with a backlog of states) needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Stamps on one grid differ by whole intervals up to this [ns] (integer-ns stamps of float times).
GRID_TOLERANCE_NS = 1000


@dataclass(frozen=True)
class Preview:
    """Reference torque [N*m] at grid points ``first`` .. of ``origin_ns`` + k * ``interval``.

    Stamps are integer ns, the interval in s. A merged preview keeps the grid
    origin of the first one it grew from: a point's time is then computed the
    same way (the same float) whichever previews happened to arrive, so a
    lockstep run does not depend, even in its last bits, on their timing.
    """

    origin_ns: int
    interval: float
    torque: np.ndarray
    first: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.interval) and self.interval > 0.0):
            raise ValueError(f"interval = {self.interval!r} is out of range: allowed (0, inf) [s]")
        if self.torque.ndim != 1 or self.torque.size == 0 or not np.all(np.isfinite(self.torque)):
            raise ValueError("torque must be a non-empty sequence of finite values [N*m]")

    def times(self, epoch_ns: int) -> np.ndarray:
        """The points' simulated times [s] for a plant whose time 0 is ``epoch_ns``."""
        return (self.origin_ns - epoch_ns) / 1e9 + self.interval * np.arange(self.first, self.first + self.torque.size)

    def span(self, epoch_ns: int) -> tuple[float, float]:
        """(first, last) point in simulated time [s]."""
        base = (self.origin_ns - epoch_ns) / 1e9  # the same float operations as times()
        return base + self.interval * self.first, base + self.interval * (self.first + self.torque.size - 1)

    def at(self, t: float, epoch_ns: int) -> float:
        """Linear between points; the end values hold beyond them [N*m]."""
        return float(np.interp(t, self.times(epoch_ns), self.torque))

    def merged(self, newer: Preview, keep: float) -> Preview:
        """``newer``, extended back with up to ``keep`` [s] of this one's earlier points.

        Only when both lie on one grid (same interval, points whole intervals
        apart) and ``newer`` does not start earlier: otherwise the source
        restarted or changed its grid, and ``newer`` alone holds. Where they
        overlap, ``newer`` wins.
        """
        if newer.interval != self.interval:
            return newer
        step_ns = self.interval * 1e9
        # newer's first point as a grid index of this one's origin
        shift = (newer.origin_ns - self.origin_ns) / step_ns + newer.first
        j = round(shift)
        end = self.first + self.torque.size
        if abs(j - shift) * step_ns > GRID_TOLERANCE_NS or not self.first <= j <= end:
            return newer  # off the grid, earlier (a restart), or a gap between the two
        lo = max(j - round(keep / self.interval), self.first)
        return Preview(self.origin_ns, self.interval,
                       np.concatenate([self.torque[lo - self.first:j - self.first], newer.torque]), lo)
