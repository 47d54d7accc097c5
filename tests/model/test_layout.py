"""The shipped Foxglove layout: what cvt_sim.viewing.layout builds, and every path a field of our messages."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from cvt_sim.viewing.layout import LAYOUT_FILE

ROOT = Path(__file__).resolve().parents[2]
FIELDS = {
    "/cvt/state": ROOT / "src/cvt_sim_interfaces/msg/PlantState.msg",
    "/cvt/cycle": ROOT / "src/cvt_sim_interfaces/msg/CycleReport.msg",
}


def _paths(node: object) -> list[str]:
    if isinstance(node, dict):
        out = [node["value"]] if isinstance(node.get("value"), str) else []
        return out + [p for v in node.values() for p in _paths(v)]
    if isinstance(node, list):
        return [p for v in node for p in _paths(v)]
    return []


def test_the_shipped_layout_is_what_the_builder_makes() -> None:
    pytest.importorskip("foxglove.layouts", reason="foxglove-sdk is installed by launch_scripts/setup")
    from cvt_sim.viewing.layout import render

    assert LAYOUT_FILE.read_text() == render(), "run: python -m cvt_sim.viewing.layout"


def test_every_plotted_path_is_a_field_of_its_message() -> None:
    layout = json.loads(LAYOUT_FILE.read_text())
    paths = _paths(layout)
    assert len(paths) >= 7
    for path in paths:
        topic, _, field = path.partition(".")
        if topic in FIELDS:
            names = re.findall(r"^\s*[\w/\[\]]+\s+(\w+)", FIELDS[topic].read_text(), re.M)
            assert field in names, (path, names)
        else:
            assert path == "/cvt/torque_setpoint.data", path  # std_msgs/Float64
    panels = json.dumps(layout)
    assert '"/diagnostics"' in panels and "StateTransitions" in panels
