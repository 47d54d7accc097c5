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
