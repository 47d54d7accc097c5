"""Exact samples of the plant, and the buffer an advance writes them into."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .modes import N_STATE, FloatArray
from .tables import N_COMMON, ROW_SLIP, ROW_W2, ROW_Y

IntArray = NDArray[np.int64]

# Columns of Samples.work: the energy account at each sample [J].
WORK_INPUT, WORK_LOAD, WORK_DISSIPATED = 0, 1, 2


@dataclass(frozen=True)
class Samples:
    """Exact plant states at requested times; arrays share the first axis."""

    time: FloatArray     # [s]
    state: FloatArray    # (n, 5): theta1, theta3, omega1, omega3, theta2 [rad, rad/s]
    omega2: FloatArray   # spring input (intermediate shaft) speed [rad/s]
    mode: NDArray[np.int_]  # Mode values
    spring_torque: FloatArray  # k delta [N*m]
    damper_torque: FloatArray  # b (omega2 - omega3) [N*m]
    # (n, 3): input work, load work and damper loss since the plant's start [J]
    # (WORK_*), where the advance was asked for them (``work=True``).
    work: FloatArray | None = None

    @staticmethod
    def empty(work: bool = False) -> Samples:
        z = np.zeros(0)
        return Samples(z, np.zeros((0, N_STATE)), z, np.zeros(0, dtype=int), z, z, np.zeros((0, 3)) if work else None)

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        if not parts:
            return Samples.empty()
        if len(parts) == 1:
            return parts[0]
        work = None
        if all(p.work is not None for p in parts):
            work = np.concatenate([p.work for p in parts if p.work is not None])
        return Samples(
            np.concatenate([p.time for p in parts]),
            np.concatenate([p.state for p in parts]),
            np.concatenate([p.omega2 for p in parts]),
            np.concatenate([p.mode for p in parts]),
            np.concatenate([p.spring_torque for p in parts]),
            np.concatenate([p.damper_torque for p in parts]),
            work,
        )

    def __len__(self) -> int:
        return int(self.time.size)


class SampleSink:
    """Collects the sample rows of one advance into one preallocated buffer.

    Samples arrive in time order; writing each piece straight into its place
    saves a concatenation of the whole run (the largest single cost of a
    long batch run). ``capacity`` is the number of requested times; with
    ``work`` the energy account is kept per sample too.
    """

    def __init__(self, capacity: int, *, work: bool = False) -> None:
        self.times = np.empty(capacity)
        self.rows = np.empty((N_COMMON, capacity))
        self.modes = np.empty(capacity, dtype=int)
        self.work = np.empty((3, capacity)) if work else None
        self.n = 0

    def reserve(self, times: FloatArray, mode: int | NDArray[np.int_]) -> FloatArray:
        """Claim the next ``len(times)`` slots; returns their (N_COMMON, m) rows to fill."""
        a, b = self.n, self.n + times.size
        if b > self.times.size:
            raise AssertionError("more samples than requested times")  # a bug, not bad input
        self.times[a:b] = times
        self.modes[a:b] = mode
        self.n = b
        return self.rows[:, a:b]

    def add(self, times: FloatArray, rows: FloatArray, mode: int | NDArray[np.int_]) -> None:
        """``rows``: (>= N_COMMON, len(times)), one column per time; one mode or one per time."""
        self.reserve(times, mode)[:] = rows[:N_COMMON]

    def add_work(self, start: int, work: FloatArray) -> None:
        """The energy account (3, m) of the samples from slot ``start`` on."""
        if self.work is not None:
            self.work[:, start:start + work.shape[1]] = work

    def samples(self, damping_rate: float) -> Samples:
        n = self.n
        if n == 0:
            return Samples.empty(work=self.work is not None)
        v = self.rows[:, :n]
        # Views of the one buffer; state is its transposed (column-major) view.
        return Samples(time=self.times[:n], state=v[:N_STATE].T, omega2=v[ROW_W2], mode=self.modes[:n],
                       spring_torque=v[ROW_Y], damper_torque=damping_rate * v[ROW_SLIP],
                       work=None if self.work is None else self.work[:, :n].T)


def sample_grid(t_start: float, t_end: float, interval: float) -> FloatArray:
    """Times k * interval in [t_start, t_end), computed on the nanosecond grid."""
    step = round(interval * 1e9)
    if step <= 0:
        raise ValueError(f"sample interval = {interval!r} is out of range: allowed >= 1e-9 [s]")
    k0 = math.ceil(round(t_start * 1e9) / step)
    k1 = math.ceil(round(t_end * 1e9) / step)
    return np.arange(k0, k1, dtype=np.int64) * step / 1e9
