"""The main job: the lockstep demo gives the same result on a starved machine, and every node exits 0.

Lockstep results do not depend on machine speed: the demo's lockstep run
(threshold strategy, setpoints from the setpoint node, recorded) is run as
it is, then with every process confined to one core beside a CPU hog, and
the per-phase figures must be equal; every node must exit 0 without being
killed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

DURATION = "4"


def _demo(tmp: Path, name: str, *, confined: bool) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "cvt_sim.demo", "--clock", "lockstep", "--strategy", "threshold",
           "--duration", DURATION, "--json",
           "--log-dir", str(tmp / name / "logs"), "--bag-dir", str(tmp / name / "bags")]
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # a domain of its own, as the demo picks
    hog = None
    if confined:
        cmd = ["taskset", "-c", "0", *cmd]
        hog = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"])
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


def _first_periods(summary: dict[str, Any]) -> list[tuple[int, float, float]]:
    """(index, reference, on-time) of the first periods recorded, for a failure's message."""
    from cvt_sim.bag.run import load_run

    cycles = sorted(load_run(summary["bag"]).cycles, key=lambda c: c.period_index)
    return [(c.period_index, c.torque_reference, c.on_time) for c in cycles[:6]]


@pytest.mark.skipif(not Path("/usr/bin/taskset").exists(), reason="needs taskset (util-linux)")
def test_lockstep_demo_is_the_same_on_one_core_beside_a_cpu_hog(tmp_path: Path) -> None:
    free = _demo(tmp_path, "free", confined=False)
    starved = _demo(tmp_path, "starved", confined=True)
    for s in (free, starved):
        assert all(c == 0 for c in s["exit_codes"].values()), s["exit_codes"]
        assert s["analysis"]["losses"]["total"] == 0, s["analysis"]["losses"]
    assert [p["periods"] for p in free["phases"]] == [p["periods"] for p in starved["phases"]], (
        _first_periods(free), _first_periods(starved))
    assert all(p["periods"] > 0 for p in free["phases"])
    # The figures of every phase, to the last bit: the run is the same.
    assert free["phases"] == starved["phases"]


def test_the_drive_cycle_demo_runs_its_own_machine_on_the_speed_trace(tmp_path: Path) -> None:
    # Lockstep, so that the figures do not depend on the machine; 8 s: standing still for 2 s, then
    # the first hill's pull-away, where the car's demand moves every period.
    cmd = [sys.executable, "-m", "cvt_sim.demo", "--scenario", "drive-cycle", "--clock", "lockstep",
           "--strategy", "threshold", "--duration", "8", "--json", "--no-record", "--log-dir", str(tmp_path / "logs")]
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert (s["scenario"], s["machine"]) == ("drive-cycle", "drive-cycle")
    assert all(c == 0 for c in s["exit_codes"].values()), s["exit_codes"]
    (phase,) = s["phases"]
    assert phase["phase"] == "drive cycle" and phase["periods"] > 100
    # The car's demand, not the steps' setpoints: it pulls away with a few hundred N*m at most,
    # and the controller aimed at it (the plant drove the car forward).
    assert 0.0 < phase["setpoint"] < 600.0
    assert phase["work_into_vehicle_J"] > 0.0
    # The road's machine: no constant load (the steps' 100 N*m), the flywheel still charged.
    assert s["timing"]["flywheel_state_of_charge_end"] > 0.5
