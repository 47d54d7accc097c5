"""ruff on the project and mypy --strict on the ROS-free core (model, bag, wire, timing, claim, health) as tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PKG = ROOT / "src" / "cvt_sim"


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_ruff() -> None:
    assert shutil.which("ruff"), "ruff is missing: launch_scripts/setup installs it"
    r = _run("ruff", "check", "src", "tests", "launch_scripts")
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_strict_on_the_core() -> None:
    r = _run(sys.executable, "-m", "mypy", "--strict", "--no-incremental", "--cache-dir=/dev/null",
             *(str(PKG / "cvt_sim" / part) for part in ("model", "bag", "wire", "timing.py", "claim.py",
                                                         "health.py", "simtime.py")))
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_core_imports_no_ros() -> None:
    code = ("import sys, cvt_sim.model, cvt_sim.model.paper, cvt_sim.model.scenario, cvt_sim.bag, "
            "cvt_sim.bag.analyze, cvt_sim.bag.resimulate, cvt_sim.wire.convert, cvt_sim.timing, cvt_sim.claim, "
            "cvt_sim.health, cvt_sim.simtime; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py', 'std_msgs')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = _run(sys.executable, "-c", code)
    assert r.returncode == 0, r.stdout + r.stderr
