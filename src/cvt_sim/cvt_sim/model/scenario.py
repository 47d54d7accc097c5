"""Batch scenarios: a YAML list of PWM periods run through the exact plant.

Format (every field optional except ``periods``; SI units)::

    parameters:            # overrides of the parameter file's fields
      damping_rate: 55.0
    initial_state:         # theta1, theta3, theta2 [rad], omega1, omega3 [rad/s]
      flywheel_speed: 2100.0
      output_speed: 0.0
    input_torque: 0.0      # Tin [N*m]
    load_torque: 600.0     # Tout [N*m]
    sample_interval: 0.001 # [s]
    periods:
      - {actuator: clutch, on_time: 0.0003}          # on-time in seconds
      - {actuator: clutch, duty: 0.006, repeat: 19}  # or a duty in [0, 1]
      - {actuator: brake, duty: 0.01, period: 0.025, torque_reference: -300.0}
      - {actuator: none, repeat: 10}

``period`` defaults to ``parameters.pwm_period``; ``torque_reference``
(for the tracking report) to the load torque; ``repeat`` to 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from . import yaml_numbers
from .commands import PwmCommand
from .modes import Actuator
from .params import FIELD_BY_NAME, Parameters
from .plant import AdvanceResult, Plant

_INITIAL_KEYS = {
    "flywheel_angle": "initial_flywheel_angle",
    "output_angle": "initial_output_angle",
    "spring_input_angle": "initial_spring_input_angle",
    "flywheel_speed": "initial_flywheel_speed",
    "output_speed": "initial_output_speed",
}
_TOP_KEYS = {"parameters", "initial_state", "input_torque", "load_torque", "sample_interval", "periods"}
_PERIOD_KEYS = {"actuator", "on_time", "duty", "period", "torque_reference", "repeat"}
MAX_PERIODS = 10_000_000


@dataclass(frozen=True)
class Scenario:
    params: Parameters
    commands: tuple[PwmCommand, ...]
    sample_interval: float

    @property
    def duration(self) -> float:
        return sum(c.period_ns for c in self.commands) / 1e9

    def run(self) -> tuple[Plant, AdvanceResult]:
        plant = Plant(self.params)
        return plant, plant.run_periods(list(self.commands), self.sample_interval)


def _number(value: Any, where: str, *, low: float = -math.inf, high: float = math.inf,
            low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    v = float(value)
    if v < low or v > high or (low_open and v == low):
        lo = "(" if low_open else "["
        raise ValueError(f"{where} = {v!r} is out of range: allowed {lo}{low}, {high}]")
    return v


def _mapping(value: Any, where: str, allowed: set[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(value).__name__}")
    unknown = sorted(str(k) for k in value if k not in allowed)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    return value


def parse_scenario(doc: Any, *, base: Parameters | None = None, source: str = "scenario") -> Scenario:
    """Validate a scenario document; errors name the field and its allowed range."""
    top = _mapping(doc, source, _TOP_KEYS)
    if "periods" not in top:
        raise ValueError(f"{source}: missing required field 'periods' (a list of PWM periods)")
    changes: dict[str, Any] = {}
    if "parameters" in top:
        section = _mapping(top["parameters"], f"{source}.parameters", set(FIELD_BY_NAME))
        changes.update(section)
    if "initial_state" in top:
        section = _mapping(top["initial_state"], f"{source}.initial_state", set(_INITIAL_KEYS))
        changes.update({_INITIAL_KEYS[k]: v for k, v in section.items()})
    for key in ("input_torque", "load_torque"):
        if key in top:
            changes[key] = top[key]
    try:
        params = (base or Parameters()).replace(**changes)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    interval = _number(top.get("sample_interval", 1e-3), f"{source}.sample_interval", low=0.0,
                       high=3600.0, low_open=True)
    if interval < 1e-9:
        raise ValueError(f"{source}.sample_interval = {interval!r} is out of range: allowed [1e-9, 3600] [s]")
    periods = top["periods"]
    if not isinstance(periods, list) or not periods:
        raise ValueError(f"{source}.periods: expected a non-empty list of periods")
    commands: list[PwmCommand] = []
    for i, entry in enumerate(periods):
        where = f"{source}.periods[{i}]"
        e = _mapping(entry, where, _PERIOD_KEYS)
        name = e.get("actuator", "none")
        try:
            actuator = Actuator[str(name).upper()]
        except KeyError:
            raise ValueError(f"{where}.actuator = {name!r} is not allowed: one of clutch, brake, none") from None
        period = _number(e.get("period", params.pwm_period), f"{where}.period", low=0.0, high=10.0,
                         low_open=True)
        if "on_time" in e and "duty" in e:
            raise ValueError(f"{where}: give either on_time [s] or duty [0, 1], not both")
        if "duty" in e:
            on_time = _number(e["duty"], f"{where}.duty", low=0.0, high=1.0) * period
        else:
            on_time = _number(e.get("on_time", 0.0), f"{where}.on_time", low=0.0, high=period)
        if actuator is Actuator.NONE and on_time > 0:
            raise ValueError(f"{where}: actuator none cannot have an on-time")
        ref = _number(e.get("torque_reference", params.load_torque), f"{where}.torque_reference")
        repeat = e.get("repeat", 1)
        if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= MAX_PERIODS:
            raise ValueError(f"{where}.repeat = {repeat!r} is out of range: allowed integers [1, {MAX_PERIODS}]")
        commands.extend([PwmCommand(actuator, on_time, period, ref)] * repeat)
        if len(commands) > MAX_PERIODS:
            raise ValueError(f"{source}.periods: more than {MAX_PERIODS} periods in all")
    return Scenario(params, tuple(commands), interval)


def load_scenario(path: str | Path, *, base: Parameters | None = None) -> Scenario:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read scenario: {exc.strerror}") from None
    try:
        doc = yaml_numbers.load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from None
    return parse_scenario(doc, base=base, source=str(p))
