"""What stands between the wire and the plant: command checks and injected faults.

:class:`CommandGate` refuses commands whose stamp makes no sense against
the plant's simulated time (far in the future, stale, out of order).
:class:`Faults` injects, for testing controllers, sensor noise and encoder
quantization on measured angles and speeds, a command delay and a command
drop probability, all from one seed so that a run can be repeated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .modes import FloatArray
from .params import FieldSpec, settings_from
from .refusal import Refusal, RefusalKind


@dataclass
class CommandGate:
    """Stamp checks in simulated seconds; a stamp of 0 means unstamped and is accepted.

    ``future`` [s]: how far ahead of the plant a stamp may be (clock offsets);
    ``stale_periods``: how many PWM periods old it may be.
    """

    future: float = 1.0
    stale_periods: float = 2.0
    last_issued: float = -math.inf

    def check(self, issued: float, now: float, period: float) -> Refusal | None:
        """None if the command may pass, else why not (kind, the stamp, what is allowed)."""
        if issued == 0.0:
            return None
        if not math.isfinite(issued):
            return Refusal(RefusalKind.VALUE, "header.stamp", issued, "finite times",
                           f"header.stamp = {issued!r} is not a finite time")
        if issued > now + self.future:
            allowed = f"up to {self.future:g} s ahead of the plant's time {now:.9f} s"
            return Refusal(RefusalKind.AHEAD, "header.stamp", issued, allowed,
                           f"header.stamp = {issued:.9f} s is out of range: allowed {allowed}")
        if issued < now - self.stale_periods * period:
            allowed = f"at most {self.stale_periods:g} periods before the plant's time {now:.9f} s"
            return Refusal(RefusalKind.STALE, "header.stamp", issued, allowed,
                           f"header.stamp = {issued:.9f} s is stale: allowed {allowed}")
        if issued < 0.0:
            # Recent, but computed for the run before a reset or restart: aimed at a state that is gone.
            return Refusal(RefusalKind.ORIGIN, "header.stamp", issued, ">= 0 s",
                           f"header.stamp = {issued:.9f} s is before the plant's time origin: allowed >= 0 s "
                           "(computed before the plant started or was reset)")
        if issued < self.last_issued:
            allowed = f">= the last command's {self.last_issued:.9f} s"
            return Refusal(RefusalKind.ORDER, "header.stamp", issued, allowed,
                           f"header.stamp = {issued:.9f} s is out of order: older than the last command "
                           f"({self.last_issued:.9f} s)")
        self.last_issued = issued
        return None

    def reset(self) -> None:
        self.last_issued = -math.inf


# The injected faults as node parameters (the plant's ``fault_*``), each with its range.
FAULT_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("fault_angle_noise", "rad", "fault injection: std of Gaussian noise on published angles",
              low=0.0, default=0.0, read_only=True, attr="angle_noise"),
    FieldSpec("fault_speed_noise", "rad/s", "fault injection: std of Gaussian noise on published speeds",
              low=0.0, default=0.0, read_only=True, attr="speed_noise"),
    FieldSpec("fault_encoder_counts", "1/rev", "fault injection: encoder counts per revolution of published "
              "angles; 0 = exact", low=0, high=2**31, kind=int, default=0, read_only=True, attr="encoder_counts"),
    FieldSpec("fault_command_delay", "s", "fault injection: a command is taken this long after it arrives "
              "(lockstep: rounded up to whole periods)", low=0.0, high=60.0, default=0.0, read_only=True,
              attr="command_delay"),
    FieldSpec("fault_drop_probability", "-", "fault injection: probability of losing an arriving command",
              low=0.0, high=1.0, default=0.0, read_only=True, attr="drop_probability"),
    FieldSpec("fault_seed", "-", "fault injection: seed of the injected faults (a run repeats with the same seed)",
              low=0, high=2**63 - 1, kind=int, default=0, read_only=True, attr="seed"),
)


@dataclass(frozen=True)
class FaultSettings:
    """Injected faults; all zero is a perfect plant. Ranges: :data:`FAULT_FIELDS`."""

    angle_noise: float = 0.0        # std of Gaussian noise on measured angles [rad]
    speed_noise: float = 0.0        # std of Gaussian noise on measured speeds [rad/s]
    encoder_counts: int = 0         # counts per revolution of the angle encoders (0 = exact)
    command_delay: float = 0.0      # before a command is taken [s]
    drop_probability: float = 0.0   # of losing an arriving command, [0, 1]
    seed: int = 0

    def __post_init__(self) -> None:
        for spec in FAULT_FIELDS:
            object.__setattr__(self, spec.attr, spec.check(getattr(self, spec.attr)))

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> FaultSettings:
        """From node parameters keyed by their names (``fault_*``, :data:`FAULT_FIELDS`)."""
        return cls(**settings_from(FAULT_FIELDS, values))

    @property
    def active(self) -> bool:
        return bool(self.angle_noise or self.speed_noise or self.encoder_counts or self.command_delay
                    or self.drop_probability)


class Faults:
    """The seeded random source of :class:`FaultSettings`."""

    def __init__(self, settings: FaultSettings) -> None:
        self.settings = settings
        # Commands are dropped from a stream of their own; measurement noise is
        # drawn per period (measure), so neither changes the other.
        self.drop_rng = np.random.default_rng(np.random.SeedSequence(settings.seed).spawn(2)[1])
        self.dropped = 0

    def measure(self, angles: FloatArray, speeds: FloatArray, key: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
        """What the sensors report of exact angles [rad] and speeds [rad/s] (arrays of one shape).

        Angles: noise, then the encoder's quantization (to the count below);
        speeds: noise. The noise is drawn from the seed and ``key`` (the
        period and its first sample), so a period computed again reads the same.
        """
        s = self.settings
        a = np.asarray(angles, dtype=float)
        w = np.asarray(speeds, dtype=float)
        if s.angle_noise or s.speed_noise:
            rng = np.random.default_rng(np.random.SeedSequence([s.seed, *key]))
            if s.angle_noise:
                a = a + rng.normal(0.0, s.angle_noise, a.shape)
            if s.speed_noise:
                w = w + rng.normal(0.0, s.speed_noise, w.shape)
        if s.encoder_counts:
            step = 2.0 * math.pi / s.encoder_counts
            a = np.floor(a / step) * step
        return a, w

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
