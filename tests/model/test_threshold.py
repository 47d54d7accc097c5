"""The threshold rule's on-time: the first crossing of its level, found by a scan and brentq."""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from cvt_sim.model import Actuator, Parameters, Plant, PwmCommand, threshold_on_time
from cvt_sim.model.plant import PulseTorque

SCAN = 64


def _point_by_point(model: Plant, reference: float, margin: float, period: float, actuator: Actuator) -> float:
    """The rule's definition: the first scan point at or past the level (each a scalar sum),
    brentq in the span before it; 0 when already past, the period when none gets there."""
    y = model.actuated_torque(actuator)
    side = 1.0 if actuator is Actuator.CLUTCH else -1.0
    level = reference + side * margin * abs(reference)
    points = [0.0, *(period * i / SCAN for i in range(1, SCAN + 1))]
    past = [side * (y(t) - level) >= 0.0 for t in points]
    if past[0] or not any(past):
        return 0.0 if past[0] else period
    k = past.index(True)
    return float(brentq(lambda t: side * (y(t) - level), points[k - 1], points[k], xtol=1e-13))


def _states() -> list[tuple[Plant, float, Actuator]]:
    """Plants along a threshold-driven run: rest, a launch, holds at three torques, and braking."""
    plant = Plant(Parameters())
    out = []
    for ref in [600.0] * 12 + [300.0] * 6 + [900.0] * 6 + [-400.0] * 12:
        act = Actuator.CLUTCH if ref > 0 else Actuator.BRAKE
        out.append((plant.clone(), ref, act))
        on = threshold_on_time(plant, ref, period=0.02, actuator=act)
        plant.run_periods([PwmCommand(act, on, 0.02, ref)])
    return out


def test_the_rule_gives_the_point_by_point_scans_answer() -> None:
    kinds = set()
    for model, ref, act in _states():
        for margin, period in ((0.01, 0.02), (0.0, 0.005), (0.05, 0.05)):
            u = threshold_on_time(model, ref, margin=margin, period=period, actuator=act)
            assert u == _point_by_point(model, ref, margin, period, act), (ref, act, margin, period)
            kinds.add("past" if u == 0.0 else "never" if u == period else
                      "in the first span" if u <= period / SCAN else "later")
    assert kinds == {"past", "never", "in the first span", "later"}  # every branch was taken


def test_a_scan_point_the_product_misjudges_is_scanned_again() -> None:
    """Where the product puts a point on the wrong side of the level (rounding), the answer is
    still the scalar scan's: here it claims a crossing at every point."""
    margin, period = 0.0, 0.005
    model, ref, act = next((m, r, a) for m, r, a in _states() if a is Actuator.CLUTCH  # (far above: past it)
                           and period / SCAN < _point_by_point(m, r, margin, period, a) < period)

    class Early(PulseTorque):
        def at(self, t: np.ndarray) -> np.ndarray:
            return np.full(t.shape, 1e9)

    class Misjudged(Plant):
        def actuated_torque(self, actuator: Actuator) -> PulseTorque:
            y = super().actuated_torque(actuator)
            return Early(y.y0, y.rows, y.coefficients, y.prop)

    trial = model.clone()
    trial.__class__ = Misjudged
    want = _point_by_point(model, ref, margin, period, act)
    assert threshold_on_time(trial, ref, margin=margin, period=period, actuator=act) == want
    y = model.actuated_torque(act)
    assert abs(y(want) - (1.0 + margin) * ref) < 1e-6  # and that is where the torque reaches the level
