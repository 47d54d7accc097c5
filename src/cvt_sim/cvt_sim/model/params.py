"""Model parameters: the paper's defaults, validation, YAML load and save.

One flat, frozen :class:`Parameters` record holds everything the plant
needs. Its defaults are read from the package's parameter file
(``config/cvt_sim.yaml``, a ROS 2 parameter file), so that file is the only
place the paper's values are written down. Every field has a unit and an
allowed range in :data:`FIELDS`; the ROS nodes build their parameter
descriptors from the same table.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from . import yaml_numbers
from .refusal import Refusal, RefusalKind

INF = math.inf


@dataclass(frozen=True)
class FieldSpec:
    """One setting: name, unit, meaning, type, default and allowed values.

    The model's fields (:data:`FIELDS`, defaults from the parameter file)
    and every node parameter are rows of such tables; nodes build their ROS
    parameter descriptors from them and validate every value with
    :meth:`check`, so each range is written once. Numbers lie in the
    closed or open interval [low, high]; strings, where ``choices`` are
    given, are one of them.
    """

    name: str
    unit: str
    description: str
    low: float = -INF
    high: float = INF
    low_inclusive: bool = True
    high_inclusive: bool = True
    kind: type = float          # float, int, bool, str, or list (of floats or of strings: see default)
    default: Any = None         # None: the model's fields take theirs from the parameter file
    choices: tuple[str, ...] = ()
    read_only: bool = False     # a node parameter that cannot change while the node runs
    attr: str = ""              # the core record's field it sets, where not ``name``

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "any text"
        lo = "[" if self.low_inclusive else "("
        hi = "]" if self.high_inclusive else ")"
        text = f"{lo}{_fmt(self.low)}, {_fmt(self.high)}{hi}"
        return ("integers " + text) if self.kind is int else text

    def allows(self, v: float) -> bool:
        ok = math.isfinite(v)
        ok = ok and (v >= self.low if self.low_inclusive else v > self.low)
        return ok and (v <= self.high if self.high_inclusive else v < self.high)

    def check(self, value: Any) -> Any:
        """``value`` as this setting's type, or a ValueError naming the field and what is allowed."""
        if self.kind is list:
            return self._check_list(value)
        if self.kind is bool:
            if not isinstance(value, bool):
                raise self._refuse(value, f"{self.name}: expected true or false, got {type(value).__name__} {value!r}")
            return value
        if self.kind is str:
            if not isinstance(value, str):
                raise self._refuse(value, f"{self.name}: expected text, got {type(value).__name__} {value!r}")
            if self.choices and value not in self.choices:
                raise self._refuse(value, f"{self.name} = {value!r} is not allowed: {self.range_text()}")
            return value
        number = value if self.kind is float else None
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self._refuse(value, f"{self.name}: expected an integer [{self.unit}] in {self.range_text()}, "
                                          f"got {type(value).__name__} {value!r}")
            number = value
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            raise self._refuse(value, f"{self.name}: expected a number [{self.unit}] in {self.range_text()}, "
                                      f"got {type(value).__name__} {value!r}")
        v = int(number) if self.kind is int else float(number)
        if not self.allows(float(v)):
            raise self._refuse(v, f"{self.name} = {v!r} is out of range: allowed {self.range_text()} "
                                  f"[{self.unit}], finite ({self.description})")
        return v

    def _refuse(self, value: Any, message: str) -> Refusal:
        return Refusal(RefusalKind.VALUE, self.name, value, f"{self.range_text()} [{self.unit}]", message)

    def _check_list(self, value: Any) -> list[Any]:
        if value is None:
            return []  # ROS gives an empty list (`-p name:=[]`) no type: it arrives unset
        if not isinstance(value, (list, tuple)):
            raise self._refuse(value, f"{self.name}: expected a list, got {type(value).__name__} {value!r}")
        texts = bool(self.default) and all(isinstance(d, str) for d in self.default)
        out: list[Any] = []
        for i, v in enumerate(value):
            if texts:
                if not isinstance(v, str):
                    raise self._refuse(value, f"{self.name}[{i}]: expected text, got {type(v).__name__} {v!r}")
                out.append(v)
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not self.allows(float(v)):
                raise self._refuse(value, f"{self.name}[{i}] = {v!r} is out of range: allowed finite numbers "
                                          f"in {self.range_text()} [{self.unit}]")
            else:
                out.append(float(v))
        return out


def settings_from(table: tuple[FieldSpec, ...], values: Mapping[str, Any]) -> dict[str, Any]:
    """The checked value of every row of ``table`` from ``values`` (keyed by name; missing: the default),
    keyed by the row's ``attr`` (or name): the keyword arguments of the core record the table describes."""
    return {(spec.attr or spec.name): spec.check(values.get(spec.name, spec.default)) for spec in table}


def _fmt(x: float) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def _positive(name: str, unit: str, description: str) -> FieldSpec:
    return FieldSpec(name, unit, description, low=0.0, low_inclusive=False)


def _nonnegative(name: str, unit: str, description: str) -> FieldSpec:
    return FieldSpec(name, unit, description, low=0.0)


FIELDS: tuple[FieldSpec, ...] = (
    _positive("flywheel_inertia", "kg*m^2", "I1, flywheel and clutch"),
    _positive("output_inertia", "kg*m^2", "I3, drive train and vehicle"),
    _positive("spring_rate", "N*m/rad", "k, torsional spring"),
    _nonnegative("damping_rate", "N*m*s/rad", "b, spring damper"),
    _positive("max_spring_torque", "N*m", "spring capacity"),
    FieldSpec("pwm_period", "s", "switching period", low=0.0, high=10.0, low_inclusive=False),
    FieldSpec("load_torque", "N*m", "Tout, load on the output shaft"),
    FieldSpec("input_torque", "N*m", "Tin, torque on the flywheel"),
    _nonnegative("initial_flywheel_speed", "rad/s", "omega1(0)"),
    FieldSpec("initial_output_speed", "rad/s", "omega3(0)"),
    FieldSpec("initial_flywheel_angle", "rad", "theta1(0)"),
    FieldSpec("initial_output_angle", "rad", "theta3(0)"),
    FieldSpec("initial_spring_input_angle", "rad", "theta2(0)"),
    # Road load (cvt_sim.model.roadload): off while all three coefficients are 0.
    _positive("vehicle_mass", "kg", "road load: vehicle mass for rolling resistance and grade"),
    _positive("wheel_radius", "m", "road load: rolling radius (output speed to road speed)"),
    FieldSpec("rolling_resistance", "-", "road load: rolling resistance coefficient Crr", low=0.0, high=1.0),
    _nonnegative("drag_area", "m^2", "road load: drag coefficient times frontal area, Cd*A"),
    _nonnegative("air_density", "kg/m^3", "road load: air density"),
    FieldSpec("road_grade_percent", "%", "road load: grade, rise per 100 of run (> 0 uphill)",
              low=-100.0, high=100.0),
    _positive("flywheel_rated_speed", "rad/s", "flywheel speed at full state of charge"),
)
FIELD_BY_NAME: dict[str, FieldSpec] = {f.name: f for f in FIELDS}


def _packaged_defaults() -> dict[str, float]:
    text = resources.files("cvt_sim").joinpath("data/cvt_sim.yaml").read_text(encoding="utf-8")
    section = _model_section(yaml_numbers.load(text), "cvt_sim.yaml")
    return {f.name: f.check(section[f.name]) for f in FIELDS}


def _model_section(doc: Any, source: str) -> Mapping[str, Any]:
    """The model mapping of a parameter file: flat, or a ROS 2 ``/**`` section."""
    if not isinstance(doc, Mapping):
        raise ValueError(f"{source}: expected a YAML mapping of parameters, got {type(doc).__name__}")
    if "/**" in doc:
        node = doc["/**"]
        if not isinstance(node, Mapping) or not isinstance(node.get("ros__parameters"), Mapping):
            raise ValueError(f"{source}: '/**' must hold a 'ros__parameters' mapping")
        params: Mapping[str, Any] = node["ros__parameters"]
        return params
    return doc


_DEFAULTS = _packaged_defaults()


@dataclass(frozen=True)
class Parameters:
    """Physical parameters, operating point and initial state (SI units).

    Defaults are the paper's (Table 1) from the packaged parameter file.
    Constructing a record validates it; use :meth:`replace` to change fields.
    """

    flywheel_inertia: float = _DEFAULTS["flywheel_inertia"]
    output_inertia: float = _DEFAULTS["output_inertia"]
    spring_rate: float = _DEFAULTS["spring_rate"]
    damping_rate: float = _DEFAULTS["damping_rate"]
    max_spring_torque: float = _DEFAULTS["max_spring_torque"]
    pwm_period: float = _DEFAULTS["pwm_period"]
    load_torque: float = _DEFAULTS["load_torque"]
    input_torque: float = _DEFAULTS["input_torque"]
    initial_flywheel_speed: float = _DEFAULTS["initial_flywheel_speed"]
    initial_output_speed: float = _DEFAULTS["initial_output_speed"]
    initial_flywheel_angle: float = _DEFAULTS["initial_flywheel_angle"]
    initial_output_angle: float = _DEFAULTS["initial_output_angle"]
    initial_spring_input_angle: float = _DEFAULTS["initial_spring_input_angle"]
    vehicle_mass: float = _DEFAULTS["vehicle_mass"]
    wheel_radius: float = _DEFAULTS["wheel_radius"]
    rolling_resistance: float = _DEFAULTS["rolling_resistance"]
    drag_area: float = _DEFAULTS["drag_area"]
    air_density: float = _DEFAULTS["air_density"]
    road_grade_percent: float = _DEFAULTS["road_grade_percent"]
    flywheel_rated_speed: float = _DEFAULTS["flywheel_rated_speed"]

    def __post_init__(self) -> None:
        for spec in FIELDS:
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))

    # -- derived quantities -------------------------------------------------
    @property
    def damping_ratio(self) -> float:
        """zeta = b / (2 sqrt(k I3)) of the held output oscillator."""
        return self.damping_rate / (2.0 * math.sqrt(self.spring_rate * self.output_inertia))

    @property
    def output_natural_frequency(self) -> float:
        """sqrt(k / I3) [rad/s]: the output oscillator while the ratchet holds."""
        return math.sqrt(self.spring_rate / self.output_inertia)

    @property
    def road_load_active(self) -> bool:
        """True when any road-load term can be nonzero (the load then varies with speed)."""
        return self.rolling_resistance > 0.0 or self.drag_area > 0.0 or self.road_grade_percent != 0.0

    def replace(self, **changes: Any) -> "Parameters":
        unknown = set(changes) - set(FIELD_BY_NAME)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def with_damping_ratio(self, zeta: float) -> "Parameters":
        """The same machine with b chosen for damping ratio ``zeta`` (>= 0)."""
        if not (math.isfinite(zeta) and zeta >= 0.0):
            raise ValueError(f"damping_ratio = {zeta!r} is out of range: allowed [0, inf)")
        return self.replace(damping_rate=2.0 * zeta * math.sqrt(self.spring_rate * self.output_inertia))

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in FIELDS}

    # -- YAML -----------------------------------------------------------------
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "parameters") -> "Parameters":
        """Build from a mapping; missing fields keep the defaults, unknown ones are refused."""
        section = _model_section(data, source)
        unknown = [k for k in section if k not in FIELD_BY_NAME]
        if unknown:
            raise ValueError(
                f"{source}: unknown parameter(s) {', '.join(map(str, unknown))}; "
                f"known: {', '.join(FIELD_BY_NAME)}"
            )
        checked = {k: FIELD_BY_NAME[k].check(v) for k, v in section.items()}
        return cls(**checked)

    def to_yaml(self, *, ros: bool = True) -> str:
        body = self.as_dict()
        doc: dict[str, Any] = {"/**": {"ros__parameters": body}} if ros else body
        return str(yaml.safe_dump(doc, sort_keys=False))


def load_config(path: str | Path) -> Parameters:
    """Read parameters from a YAML file (flat mapping or ROS 2 parameter file)."""
    p = Path(path)
    try:
        doc = yaml_numbers.load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from exc
    if doc is None:
        doc = {}
    return Parameters.from_mapping(doc, source=str(p))


def save_config(params: Parameters, path: str | Path, *, ros: bool = True) -> None:
    """Write parameters as a ROS 2 parameter file (or a flat mapping)."""
    Path(path).write_text(params.to_yaml(ros=ros), encoding="utf-8")
