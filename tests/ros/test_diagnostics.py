"""/diagnostics from plant, controller and recorder: once a second, levels by the documented thresholds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from nodes_harness import Nodes, Probe, over_udp  # noqa: E402

NAMES = ("cvt_sim: plant", "cvt_sim: controller", "cvt_sim: recorder")


def test_every_node_reports_its_health_and_the_plant_warns_when_the_watchdog_fires(
        nodes: Nodes, probe: Probe, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)  # it kills a node: see Nodes.kill
    seen: list[tuple[float, Any]] = []
    probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                   lambda m: seen.extend((m.header.stamp.sec, s) for s in m.status), 50)

    def latest(name: str) -> Any:
        return next((s for _, s in reversed(seen) if s.name == name), None)

    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=diag")
    nodes.start("controller")
    nodes.start("plant", "-p", "publish_rate_hz:=100.0")

    def all_ok() -> bool:
        probe.publish_setpoint(600.0)
        if not all(latest(n) is not None and latest(n).level == DiagnosticStatus.OK for n in NAMES):
            return False
        # A controller's status from a second with solves in it (its first may come before the plant's samples).
        return any(kv.key == "solves_last_second" and int(kv.value) > 0 for kv in latest(NAMES[1]).values)

    assert probe.spin_until(all_ok, 30.0), [(s.name, s.level, s.message) for _, s in seen[-6:]]
    values = {n: {kv.key: kv.value for kv in latest(n).values} for n in NAMES}
    assert float(values["cvt_sim: plant"]["publish_rate_hz"]) == 100.0
    assert int(values["cvt_sim: plant"]["samples_last_second"]) > 50
    assert values["cvt_sim: controller"]["strategy"] == "threshold"
    # Its fixed period (threshold under period_mode auto) leaves the solve guard nothing to lengthen.
    assert (values["cvt_sim: controller"]["guard_held"], values["cvt_sim: controller"]["guard_share"]) == ("0", "0")
    assert 0.0 < float(values["cvt_sim: controller"]["solve_share_max"]) < 0.5
    # The same solves' CPU time alone: no more than their wall time (to the clocks' resolution).
    cpu = float(values["cvt_sim: controller"]["solve_cpu_share_max"])
    assert 0.0 < cpu <= float(values["cvt_sim: controller"]["solve_share_max"]) * 1.05 + 1e-3
    assert int(values["cvt_sim: recorder"]["messages_written"]) > 0
    assert float(values["cvt_sim: recorder"]["disk_free_mb"]) > 0.0
    assert all(latest(n).hardware_id == "cvt_sim" for n in NAMES)
    # About once a second each (wall time), not once per sample.
    plant_reports = [t for t, s in seen if s.name == "cvt_sim: plant"]
    assert len(plant_reports) <= 2 + (plant_reports[-1] - plant_reports[0])
    # The controller gone: the plant's watchdog releases the switches, and its status says so.
    nodes.kill("controller")

    def warned() -> bool:
        s = latest("cvt_sim: plant")
        return s is not None and s.level == DiagnosticStatus.WARN and "watchdog" in s.message

    assert probe.spin_until(warned, 10.0), [(s.name, s.level, s.message) for _, s in seen[-6:]]
