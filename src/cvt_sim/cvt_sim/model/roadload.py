"""Road load on the output shaft: rolling resistance, aerodynamic drag and grade.

The output shaft is the wheel (the paper lumps drive train and car into
I3 = m r^2, no final drive), so road speed v = r * omega3 and the load
torque is r * F(v) with

    F(v) = Crr m g cos(a) s(v) + 1/2 rho CdA v |v| + m g sin(a),   tan(a) = grade / 100,

s(v) the direction of motion. Drag is quadratic in omega3, which would make
every mode nonlinear; the plant instead holds the load constant over each
PWM period and updates it at every boundary from the output speed there
(a zero-order hold, like a real dynamometer's load loop). Over a 50 ms
period at 50 km/h the drag changes by < 0.1 %, so the hold's error is far
below the torque ripple the controller is judged on.

A load held for a whole period cannot act as static friction: below
ROLLING_RAMP_SPEED the rolling term shrinks in proportion to speed, so
it stops the car instead of pushing it backwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np

from .modes import FloatArray
from .params import Parameters

GRAVITY = 9.80665  # [m/s^2], standard
ROLLING_RAMP_SPEED = 0.05  # [m/s]


@dataclass(frozen=True)
class RoadLoad:
    """The vehicle's resistance to motion, in SI units (see the module text)."""

    mass: float = 1500.0              # [kg]
    wheel_radius: float = 0.375       # [m]
    rolling_resistance: float = 0.0   # Crr [-]
    drag_area: float = 0.0            # Cd * A [m^2]
    air_density: float = 1.2          # [kg/m^3]
    grade_percent: float = 0.0        # [%], > 0 uphill

    @classmethod
    def from_params(cls, p: Parameters) -> "RoadLoad":
        return cls(p.vehicle_mass, p.wheel_radius, p.rolling_resistance, p.drag_area, p.air_density,
                   p.road_grade_percent)

    @property
    def active(self) -> bool:
        return self.rolling_resistance > 0.0 or self.drag_area > 0.0 or self.grade_percent != 0.0

    def _force(self, speed: float | FloatArray) -> FloatArray:
        """F(v) [N] of the module text for a speed or an array of them [m/s]: the one formula."""
        angle = math.atan(self.grade_percent / 100.0)
        weight = self.mass * GRAVITY
        rolling = self.rolling_resistance * weight * math.cos(angle) * np.clip(speed / ROLLING_RAMP_SPEED, -1.0, 1.0)
        drag = 0.5 * self.air_density * self.drag_area * speed * np.abs(speed)
        out: FloatArray = rolling + drag + weight * math.sin(angle)
        return out

    def force(self, speed: float) -> float:
        """Resisting force F [N] at road speed ``speed`` [m/s] (> 0 opposes forward motion)."""
        return float(self._force(speed))

    def torque(self, output_speed: float) -> float:
        """Load torque [N*m] on the output shaft turning at ``output_speed`` [rad/s]."""
        return self.wheel_radius * self.force(self.wheel_radius * output_speed)

    def torques(self, output_speeds: FloatArray) -> FloatArray:
        """:meth:`torque` for an array of output speeds [rad/s] (the same operations, so the same values)."""
        out: FloatArray = self.wheel_radius * self._force(self.wheel_radius * output_speeds)
        return out

    def speed(self, output_speed: float) -> float:
        """Road speed [m/s] of an output speed [rad/s]."""
        return self.wheel_radius * output_speed


def load_torque(p: Parameters, output_speed: float) -> float:
    """Total load on the output [N*m]: the parameters' constant load plus the road's."""
    if not p.road_load_active:
        return p.load_torque
    return p.load_torque + RoadLoad.from_params(p).torque(output_speed)


def load_torques(p: Parameters, output_speeds: FloatArray) -> FloatArray:
    """:func:`load_torque` for an array of output speeds [rad/s]."""
    if not p.road_load_active:
        return np.full(output_speeds.shape, p.load_torque)
    out: FloatArray = p.load_torque + RoadLoad.from_params(p).torques(output_speeds)
    return out


@overload
def state_of_charge(p: Parameters, flywheel_speed: float) -> float: ...
@overload
def state_of_charge(p: Parameters, flywheel_speed: FloatArray) -> FloatArray: ...
def state_of_charge(p: Parameters, flywheel_speed: float | FloatArray) -> float | FloatArray:
    """Flywheel energy as a fraction of its energy at ``flywheel_rated_speed`` [-] (of a speed or an array)."""
    return (flywheel_speed / p.flywheel_rated_speed) ** 2
