"""``replay`` on bad input, as the installed executable: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from cvt_sim.bag import BagWriter

pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import exe

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "bag_2026_12_14"


def _bag(tmp: Path, case: str) -> Path:
    d = tmp / case
    if case == "absent":
        return d
    d.mkdir()
    data = (FIXTURE / "bag_2026_12_14_0.mcap").read_bytes()
    if case == "noise":
        (d / "noise_0.mcap").write_bytes(random.Random(2).randbytes(5000))
    elif case == "cut":
        (d / "cut_0.mcap").write_bytes(data[: len(data) // 2])
    elif case == "no_metadata":
        (d / "no_metadata_0.mcap").write_bytes(data)
        return d
    elif case == "foreign":
        shutil.rmtree(d)
        w = BagWriter(d)
        w.start()
        w.add_topic("/odd", "odd_msgs/msg/Odd", definition="int32 x\n")
        w.write("/odd", b"\x00\x01\x00\x00\x07\x00\x00\x00", 1)
        w.finish()
        return d
    shutil.copy(FIXTURE / "metadata.yaml", d / "metadata.yaml")
    return d


@pytest.mark.parametrize("case, needle", [
    ("absent", "no such bag"), ("noise", "not an MCAP file"), ("cut", "cvt-sim recover"),
    ("no_metadata", "metadata.yaml"), ("foreign", "odd_msgs/msg/Odd is not installed here"),
])
@pytest.mark.parametrize("resimulate", [False, True])
def test_replay_refuses_bad_input_in_one_line(tmp_path: Path, case: str, needle: str, resimulate: bool) -> None:
    if resimulate and case == "foreign":
        needle = "not a cvt_sim recording"
    r = subprocess.run([exe("replay"), str(_bag(tmp_path, case)), *(["--resimulate"] if resimulate else [])],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and needle in r.stderr, r.stderr
    assert len([ln for ln in r.stderr.splitlines() if ln.strip()]) == 1, r.stderr
