"""Scenario files and the cvt-sim command line (run as the installed console script)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cvt_sim.model import Actuator, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]  # not from conftest: tests/ros has one of its own

EXAMPLE = ROOT / "src" / "cvt_sim" / "scenarios" / "paper_first_periods.yaml"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("cvt-sim")
    cmd = [exe] if exe else [sys.executable, "-m", "cvt_sim.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120, env=os.environ.copy())


def test_example_scenario_parses() -> None:
    sc = load_scenario(EXAMPLE)
    assert len(sc.commands) == 18 and sc.sample_interval == 0.0005
    assert sc.commands[0].actuator is Actuator.CLUTCH and sc.commands[0].on_time == pytest.approx(0.0003)
    assert sc.commands[-1].actuator is Actuator.BRAKE and sc.commands[-1].torque_reference == -300.0


@pytest.mark.parametrize("doc, needle", [
    ({}, "missing required field 'periods'"),
    ({"periods": []}, "non-empty list"),
    ({"periods": [{"actuator": "gearbox"}]}, "periods[0].actuator = 'gearbox' is not allowed"),
    ({"periods": [{"actuator": "clutch", "duty": 1.5}]}, "periods[0].duty = 1.5 is out of range: allowed [0.0, 1.0]"),
    ({"periods": [{"actuator": "clutch", "on_time": 0.06}]}, "periods[0].on_time = 0.06 is out of range"),
    ({"periods": [{"actuator": "clutch", "period": 0}]}, "periods[0].period = 0.0 is out of range"),
    ({"periods": [{"actuator": "clutch", "duty": 0.1, "on_time": 0.001}]}, "either on_time"),
    ({"periods": [{"actuator": "none", "repeat": 0}]}, "periods[0].repeat = 0 is out of range"),
    ({"periods": [{"actuator": "none", "speed": 3}]}, "unknown field(s) speed"),
    ({"periods": [{}], "parameters": {"spring_rate": -1}}, "spring_rate = -1.0 is out of range"),
    ({"periods": [{}], "initial_state": {"flywheel_speed": "fast"}}, "flywheel_speed"),
    ({"periods": [{}], "sample_interval": 0}, "sample_interval = 0.0 is out of range"),
    ({"periods": [{}], "gravity": 9.81}, "unknown field(s) gravity"),
])
def test_bad_scenarios_name_the_field(doc: dict, needle: str) -> None:
    with pytest.raises(ValueError) as exc:
        parse_scenario(doc)
    assert needle in str(exc.value)


def test_simulate_writes_samples_and_mode_changes(tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    r = _cli("simulate", str(EXAMPLE), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["t", "theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "spring_torque", "mode"]
    assert len(rows) == summary["samples"] == round(18 * 0.05 / 0.0005) + 1
    assert rows[0]["mode"] == "ENGAGED" and float(rows[1]["spring_torque"]) > 600.0
    changes = list(csv.DictReader(Path(summary["mode_changes_csv"]).open()))
    assert changes[1] == {"time": repr(0.0003), "from": "ENGAGED", "to": "HELD", "cause": "switch_off"} \
        or float(changes[1]["time"]) == pytest.approx(0.0003, abs=1e-15)
    assert abs(summary["energy"]["relative_residual"]) < 1e-9


def test_simulate_bad_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"periods": [{"actuator": "clutch", "duty": 2}]}))
    r = _cli("simulate", str(bad))
    assert r.returncode == 2
    assert "periods[0].duty = 2.0 is out of range: allowed [0.0, 1.0]" in r.stderr
    r = _cli("simulate", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "cannot read scenario" in r.stderr


def test_paper_json_and_figures(tmp_path: Path) -> None:
    r = _cli("paper", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [row["on_percent"] for row in doc["table2"]] == [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    keys = {"zeta", "ts_percent", "error_norm", "continuous_ts_percent", "continuous_error_norm"}
    assert keys <= set(doc["table3"][0])
    for name in ("fig5_hysteresis.png", "fig6_switch_times.png", "fig7_damping.png"):
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


@pytest.mark.parametrize("sub", [[], ["paper"], ["simulate"]])
def test_help_on_every_subcommand(sub: list[str]) -> None:
    r = _cli(*sub, "--help")
    assert r.returncode == 0 and "usage: cvt-sim" in r.stdout


@pytest.mark.parametrize("text, expected", [
    ("sample_interval: 1e-3", 1e-3), ("sample_interval: 5E-4", 5e-4), ("sample_interval: 2.5e-3", 2.5e-3),
    ("sample_interval: +1e-3", 1e-3), ("sample_interval: .001", 1e-3), ("sample_interval: 1", 1.0),
])
def test_numbers_as_people_write_them(tmp_path: Path, text: str, expected: float) -> None:
    """YAML 1.2 numerals: PyYAML alone (YAML 1.1) reads 1e-3 as a string."""
    p = tmp_path / "s.yaml"
    p.write_text(text + "\nperiods:\n  - {actuator: clutch, on_time: 3e-4}\n")
    sc = load_scenario(p)
    assert sc.sample_interval == expected and sc.commands[0].on_time == pytest.approx(3e-4)


@pytest.mark.parametrize("value", ["1e-12", "1E-12"])
def test_a_number_out_of_range_is_refused_by_range_not_as_text(tmp_path: Path, value: str) -> None:
    p = tmp_path / "s.yaml"
    p.write_text(f"sample_interval: {value}\nperiods: [{{actuator: clutch}}]\n")
    with pytest.raises(ValueError, match=r"sample_interval = 1e-12 is out of range: allowed \[1e-9, 3600\]"):
        load_scenario(p)


@pytest.mark.parametrize("value", ["fast", "'1e-3'", "1e", "e-3", "1.0.0"])
def test_text_that_is_no_number_is_still_refused_naming_the_field(tmp_path: Path, value: str) -> None:
    p = tmp_path / "s.yaml"
    p.write_text(f"sample_interval: {value}\nperiods: [{{actuator: clutch}}]\n")
    with pytest.raises(ValueError, match="sample_interval"):
        load_scenario(p)
