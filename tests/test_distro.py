"""The suite runs on the ROS 2 distribution set-up says it installed (CVT_SIM_DISTRO: kilted or jazzy)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "launch_scripts"
DISTROS = {"kilted": "requirements-ros.txt", "jazzy": "requirements-ros-jazzy.txt"}


def pins(name: str) -> dict[str, str]:
    text = (SCRIPTS / name).read_text()
    return dict(re.findall(r"^([A-Za-z0-9_.-]+)==([^\s#]+)", text, re.MULTILINE))


@pytest.mark.skipif(os.environ.get("ROS_DISTRO") is not None, reason="a sourced ROS 2 brings its own rclpy")
def test_the_wheels_installed_are_the_distributions_pins() -> None:
    distro = os.environ.get("CVT_SIM_DISTRO", "kilted")
    assert distro in DISTROS, f"CVT_SIM_DISTRO={distro!r}"
    expected = pins(DISTROS[distro])
    assert "ros-rclpy" in expected and "ros-rmw-fastrtps-cpp" in expected
    wrong = {name: (want, metadata.version(name)) for name, want in expected.items()
             if metadata.version(name) != want}
    assert not wrong, f"{distro}: pinned vs installed {wrong}"
    # The interface package this venv imports was built by this distribution's rosidl.
    import cvt_sim_interfaces

    suffix = "" if distro == "kilted" else f"-{distro}"
    assert Path(cvt_sim_interfaces.__file__).resolve().is_relative_to(ROOT / "ros2_ws" / f"install{suffix}")


def test_both_distributions_pin_the_same_ros_packages() -> None:
    kilted, jazzy = (set(pins(f)) for f in DISTROS.values())
    runtime = {n for n in kilted if n.endswith(("-msgs", "-srvs", "-interfaces")) or n in ("ros-rclpy",
                                                                                            "ros-rmw-fastrtps-cpp")}
    assert runtime <= jazzy, f"Jazzy lacks {sorted(runtime - jazzy)}"
    assert pins("requirements-ros-jazzy.txt")["ros-rclpy"].startswith("7.")


def test_an_unknown_distribution_is_refused_naming_the_allowed_ones() -> None:
    r = subprocess.run(["bash", str(SCRIPTS / "setup"), "--distro", "foxy"], capture_output=True, text=True,
                       timeout=60, env={**os.environ, "PYTHON": sys.executable})
    assert r.returncode == 2
    assert "foxy" in r.stderr and "kilted, jazzy" in r.stderr


def test_env_sh_takes_out_another_installs_paths(tmp_path: Path) -> None:
    """Sourced over another checkout's set-up (or this one's other distribution), env.sh
    leaves none of its paths behind: mixed, one's libraries load into the other's rclpy."""
    other = tmp_path / "other"
    venv, install = other / ".venv", other / "ros2_ws" / "install"
    suffix = "-jazzy" if os.environ.get("CVT_SIM_DISTRO", "kilted") == "kilted" else ""
    sibling = ROOT / "ros2_ws" / f"install{suffix}" / "cvt_sim_interfaces" / "lib"  # this checkout, other distro
    base = os.environ.copy()
    for var in ("PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH"):
        base.pop(var, None)
    env = {**base, "CVT_SIM_PREFIXES": f"{venv}:{install}", "VIRTUAL_ENV": str(venv),
           "PATH": f"{venv}/bin:{install}/cvt_sim/lib/cvt_sim:/usr/local/bin:/usr/bin:/bin",
           "PYTHONPATH": f"{install}/cvt_sim_interfaces/lib/python3.11/site-packages:/kept/one",
           "LD_LIBRARY_PATH": f"{install}/cvt_sim_interfaces/lib:{sibling}",
           "AMENT_PREFIX_PATH": f"{install}/cvt_sim_interfaces:{venv}"}
    script = (f"source {SCRIPTS / 'env.sh'} && python -c 'import json, os, cvt_sim_interfaces; "
              "print(json.dumps({**dict(os.environ), \"imported\": cvt_sim_interfaces.__file__}))'")
    r = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    assert f"this shell had {install} set up" in r.stderr
    got = json.loads(r.stdout.splitlines()[-1])
    for var in ("PATH", "PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        entries = got.get(var, "").split(":")
        gone = (str(other), str(sibling.parents[1]))
        assert not [e for e in entries if e in gone or e.startswith(tuple(g + "/" for g in gone))], (var, entries)
    assert "/kept/one" in got["PYTHONPATH"].split(":")  # what is not an install of ours stays
    assert Path(got["imported"]).resolve().is_relative_to(ROOT / "ros2_ws")
    assert got["CVT_SIM_PREFIXES"].endswith(str(Path(got["imported"]).parents[5]))
