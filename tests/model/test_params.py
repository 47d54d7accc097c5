"""Parameters: the paper's defaults, YAML round trip, validation naming field and range."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from cvt_sim.model import FIELDS, Parameters, load_config, save_config

ROOT = Path(__file__).resolve().parents[2]  # not from conftest: tests/ros has one of its own

CONFIG = ROOT / "src" / "cvt_sim" / "config" / "cvt_sim.yaml"


def test_defaults_are_the_papers_table1() -> None:
    p = Parameters()
    assert (p.flywheel_inertia, p.output_inertia, p.spring_rate, p.damping_rate) == (0.328, 210.9, 995.0, 55.0)
    assert (p.initial_flywheel_speed, p.initial_output_speed, p.pwm_period) == (2100.0, 0.0, 0.05)
    assert p.damping_ratio == pytest.approx(0.06, abs=0.0005)
    assert p.output_natural_frequency == pytest.approx(2.17, abs=0.01)


def test_the_config_file_is_the_single_source_of_defaults() -> None:
    doc = yaml.safe_load(CONFIG.read_text())
    section = doc["/**"]["ros__parameters"]
    assert set(section) == {f.name for f in FIELDS}
    assert Parameters().as_dict() == {k: float(v) for k, v in section.items()}


def test_yaml_round_trip(tmp_path: Path) -> None:
    p = Parameters().with_damping_ratio(0.02).replace(load_torque=-250.0)
    for ros in (True, False):
        f = tmp_path / f"p{ros}.yaml"
        save_config(p, f, ros=ros)
        assert load_config(f) == p


@pytest.mark.parametrize("field, value, needle", [
    ("flywheel_inertia", -1.0, "flywheel_inertia = -1.0 is out of range: allowed (0.0, inf]"),
    ("output_inertia", 0.0, "output_inertia = 0.0 is out of range"),
    ("spring_rate", 0.0, "spring_rate = 0.0 is out of range: allowed (0.0, inf]"),
    ("damping_rate", -0.1, "damping_rate = -0.1 is out of range: allowed [0.0, inf]"),
    ("damping_rate", math.nan, "damping_rate = nan is out of range"),
    ("load_torque", math.inf, "load_torque = inf is out of range"),
    ("pwm_period", 0.0, "pwm_period = 0.0 is out of range: allowed (0.0, 10.0]"),
    ("initial_flywheel_speed", -5.0, "initial_flywheel_speed = -5.0 is out of range"),
    ("spring_rate", "stiff", "spring_rate: expected a number"),
    ("spring_rate", True, "spring_rate: expected a number"),
])
def test_invalid_values_name_field_and_range(field: str, value: object, needle: str) -> None:
    with pytest.raises(ValueError) as exc:
        Parameters().replace(**{field: value})
    assert needle in str(exc.value)


def test_unknown_and_malformed_files(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("spring_rte: 3.0\n")
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) spring_rte"):
        load_config(f)
    f.write_text("spring_rate: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_config(f)
    f.write_text("/**:\n  ros__parameters:\n    spring_rate: -3.0\n")
    with pytest.raises(ValueError, match=r"spring_rate = -3\.0 is out of range"):
        load_config(f)
    f.write_text("")
    assert load_config(f) == Parameters()


def test_parameter_files_take_exponent_numerals(tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text("/**:\n  ros__parameters:\n    flywheel_inertia: 3.28e-1\n    spring_rate: 995E0\n")
    loaded = load_config(p)
    assert (loaded.flywheel_inertia, loaded.spring_rate) == (0.328, 995.0)
    p.write_text("/**:\n  ros__parameters:\n    flywheel_inertia: heavy\n")
    with pytest.raises(ValueError, match="flywheel_inertia"):
        load_config(p)


def test_a_list_setting_takes_an_empty_list_given_unset() -> None:
    """`-p name:=[]` reaches a node unset (an empty ROS array has no type): it is the empty list;
    anything else that is not a list is still refused, naming the field."""
    from cvt_sim.model.params import FieldSpec

    spec = FieldSpec("exclude_topics", "", "patterns", kind=list, default=["/cvt/period_state"])
    assert spec.check(None) == []
    assert spec.check(["/a", "/b/*"]) == ["/a", "/b/*"]
    with pytest.raises(ValueError, match=r"exclude_topics: expected a list, got str"):
        spec.check("/a")
    with pytest.raises(ValueError, match=r"exclude_topics\[1\]: expected text"):
        spec.check(["/a", 3])
