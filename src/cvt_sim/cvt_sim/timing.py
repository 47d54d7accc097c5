"""Real-time bookkeeping without ROS: lateness statistics and the overload monitor.

The real-time plant publishes each sample at the wall-clock instant of its
stamp. :class:`OverloadMonitor` watches how late it publishes, window by
window of wall time, and says when the machine cannot hold the rate: most
samples of a window a whole interval late and the lag not shrinking, or a
lag past ``MAX_LAG``. It also measures what holding the rate costs (CPU
per sample) and what this machine holds (samples published per second of
wall time while behind), for the error it logs and for ``degrade``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MAX_LAG = 0.5       # [s] behind the wall clock: overloaded, whatever the share of late samples
LATE_SHARE = 0.5    # share of a window's samples a whole interval late that counts as overload
WINDOW = 0.5        # [s] of wall time per verdict
HEADROOM = 0.5      # degrade: publish at most this share of what the machine was measured to hold


class OverloadPolicy(enum.Enum):
    WARN = "warn"        # log the error, flag it in PlantState, go on (behind the wall clock)
    STOP = "stop"        # log the error and exit non-zero
    DEGRADE = "degrade"  # publish every m-th sample of the grid: a rate this machine holds


class Lateness:
    """Wake-up and publish lateness against each sample's deadline, over the last 2^16 samples [s]."""

    SIZE = 1 << 16

    def __init__(self) -> None:
        self.woke = np.zeros(self.SIZE)
        self.published = np.zeros(self.SIZE)
        self.n = 0

    def add(self, woke: float, published: float) -> None:
        i = self.n % self.SIZE
        self.woke[i] = woke
        self.published[i] = published
        self.n += 1

    def summary(self) -> str:
        m = min(self.n, self.SIZE)
        if m == 0:
            return "no samples"
        w = np.percentile(self.woke[:m], [50, 99]) * 1e6
        p = np.percentile(self.published[:m], [50, 99]) * 1e6
        return (f"last {m} samples: woke p50 {w[0]:.0f} us, p99 {w[1]:.0f} us, max {self.woke[:m].max() * 1e6:.0f} us; "
                f"published p50 {p[0]:.0f} us, p99 {p[1]:.0f} us, max {self.published[:m].max() * 1e6:.0f} us late")


@dataclass(frozen=True)
class Verdict:
    """One window's figures."""

    overloaded: bool
    samples: int
    late_share: float        # of the window's samples, a whole interval late or more
    lag: float               # how far behind the wall clock at the window's end [s]
    cost_per_sample: float   # CPU [s] the process spent per sample published
    held_rate: float         # samples published per wall second in the window [Hz]


class OverloadMonitor:
    """Feed it every published sample; every ``WINDOW`` of wall time it returns a :class:`Verdict`."""

    def __init__(self, interval: float) -> None:
        self.interval = interval  # the sample interval being published [s]
        self._reset(0.0, 0.0, None)

    def _reset(self, wall: float, cpu: float, lag: float | None) -> None:
        self._wall0, self._cpu0 = wall, cpu
        self._lag0 = lag  # the lag the window starts from (None: its first sample's)
        self._n = 0
        self._late = 0

    def restart(self, wall: float, cpu: float, interval: float | None = None) -> None:
        """Start afresh (a reset, a new rate)."""
        if interval is not None:
            self.interval = interval
        self._reset(wall, cpu, None)

    def sample(self, lag: float, wall: float, cpu: Callable[[], float]) -> Verdict | None:
        """One sample published ``lag`` [s] after its deadline, at ``wall`` (monotonic); ``cpu`` reads the
        process's CPU time [s] (called once per window)."""
        if self._lag0 is None:
            self._lag0 = lag
        self._n += 1
        if lag >= self.interval:
            self._late += 1
        span = wall - self._wall0
        if span < WINDOW:
            return None
        share = self._late / self._n
        overloaded = lag > MAX_LAG or (share >= LATE_SHARE and lag >= self._lag0 - self.interval)
        now_cpu = cpu()
        v = Verdict(overloaded, self._n, share, lag, (now_cpu - self._cpu0) / self._n, self._n / span)
        self._reset(wall, now_cpu, lag)
        return v


def degraded_stride(rate: float, held_rate: float, stride: int) -> int:
    """The smallest multiple of the sample interval whose rate is at most HEADROOM of what was held."""
    target = max(HEADROOM * held_rate, 1e-9)
    return max(stride + 1, math.ceil(rate / target))
