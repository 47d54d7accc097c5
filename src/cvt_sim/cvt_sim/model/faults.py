"""What stands between the wire and the plant: command checks and injected faults.

:class:`CommandGate` refuses commands whose stamp makes no sense against
the plant's simulated time (far in the future, stale, out of order).
:class:`Faults` injects, for testing controllers, sensor noise and encoder
quantization on measured angles and speeds, a command delay and a command
drop probability, all from one seed so that a run can be repeated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .modes import FloatArray


@dataclass
class CommandGate:
    """Stamp checks in simulated seconds; a stamp of 0 means unstamped and is accepted.

    ``future`` [s]: how far ahead of the plant a stamp may be (clock offsets);
    ``stale_periods``: how many PWM periods old it may be.
    """

    future: float = 1.0
    stale_periods: float = 2.0
    last_issued: float = -math.inf

    def check(self, issued: float, now: float, period: float) -> str | None:
        """None if the command may pass, else the reason (field, value, allowed range)."""
        if issued == 0.0:
            return None
        if not math.isfinite(issued):
            return f"header.stamp = {issued!r} is not a finite time"
        if issued > now + self.future:
            return (f"header.stamp = {issued:.9f} s is out of range: allowed up to {self.future:g} s ahead of "
                    f"the plant's time {now:.9f} s")
        if issued < now - self.stale_periods * period:
            return (f"header.stamp = {issued:.9f} s is stale: allowed at most {self.stale_periods:g} periods "
                    f"before the plant's time {now:.9f} s")
        if issued < 0.0:
            # Recent, but computed for the run before a reset or restart: aimed at a state that is gone.
            return (f"header.stamp = {issued:.9f} s is before the plant's time origin: allowed >= 0 s "
                    "(computed before the plant started or was reset)")
        if issued < self.last_issued:
            return (f"header.stamp = {issued:.9f} s is out of order: older than the last command "
                    f"({self.last_issued:.9f} s)")
        self.last_issued = issued
        return None

    def reset(self) -> None:
        self.last_issued = -math.inf


@dataclass(frozen=True)
class FaultSettings:
    """Injected faults; all zero is a perfect plant."""

    angle_noise: float = 0.0        # std of Gaussian noise on measured angles [rad]
    speed_noise: float = 0.0        # std of Gaussian noise on measured speeds [rad/s]
    encoder_counts: int = 0         # counts per revolution of the angle encoders (0 = exact)
    command_delay: float = 0.0      # before a command is taken [s]
    drop_probability: float = 0.0   # of losing an arriving command, [0, 1]
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("angle_noise", "speed_noise", "command_delay"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"fault_{name} = {v!r} is out of range: allowed finite values >= 0")
        if not (isinstance(self.encoder_counts, int) and 0 <= self.encoder_counts <= 2**31):
            raise ValueError(f"fault_encoder_counts = {self.encoder_counts!r} is out of range: allowed integers "
                             "[0, 2^31] (0 = exact)")
        p = self.drop_probability
        if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
            raise ValueError(f"fault_drop_probability = {p!r} is out of range: allowed [0, 1]")

    @property
    def active(self) -> bool:
        return bool(self.angle_noise or self.speed_noise or self.encoder_counts or self.command_delay
                    or self.drop_probability)


class Faults:
    """The seeded random source of :class:`FaultSettings`."""

    def __init__(self, settings: FaultSettings) -> None:
        self.settings = settings
        # Separate streams: how many samples were measured never changes which
        # commands are dropped (they interleave differently from run to run).
        measure, drop = np.random.SeedSequence(settings.seed).spawn(2)
        self.rng = np.random.default_rng(measure)
        self.drop_rng = np.random.default_rng(drop)
        self.dropped = 0

    def measure_angles(self, angles: FloatArray) -> FloatArray:
        """Noise, then the encoder's quantization (to the count below) [rad]."""
        s = self.settings
        out = np.asarray(angles, dtype=float)
        if s.angle_noise:
            out = out + self.rng.normal(0.0, s.angle_noise, out.shape)
        if s.encoder_counts:
            step = 2.0 * math.pi / s.encoder_counts
            out = np.floor(out / step) * step
        return out

    def measure_speeds(self, speeds: FloatArray) -> FloatArray:
        s = self.settings
        out = np.asarray(speeds, dtype=float)
        if s.speed_noise:
            out = out + self.rng.normal(0.0, s.speed_noise, out.shape)
        return out

    def drop(self) -> bool:
        """Whether this arriving command is lost."""
        if self.settings.drop_probability and self.drop_rng.random() < self.settings.drop_probability:
            self.dropped += 1
            return True
        return False

    def delay_periods(self, period: float) -> int:
        """The command delay in whole PWM periods (lockstep), rounded up."""
        d = self.settings.command_delay
        return math.ceil(d / period - 1e-9) if d > 0 else 0
