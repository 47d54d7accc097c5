"""The real-time plant's Fast DDS publication mode, read off its command line before the node exists."""

from __future__ import annotations

from pathlib import Path

from cvt_sim.nodes import publication


def test_clock_mode_from_parameters_and_files(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    clock_mode: lockstep\n")
    nested = tmp_path / "n.yaml"
    nested.write_text("ns:\n  plant:\n    ros__parameters:\n      clock_mode: realtime\n      other: 1\n")
    assert publication.clock_mode_in(["plant"]) is None
    assert publication.clock_mode_in(["plant", "--ros-args", "-p", "clock_mode:=lockstep"]) == "lockstep"
    assert publication.clock_mode_in(["--ros-args", "-p", "plant:clock_mode:='lockstep'"]) == "lockstep"
    assert publication.clock_mode_in(["--ros-args", "--params-file", str(f)]) == "lockstep"
    # The last setting wins, as in rcl; a -p outside --ros-args is not ROS's.
    assert publication.clock_mode_in(["--ros-args", "--params-file", str(f), "--params-file", str(nested)]) \
        == "realtime"
    assert publication.clock_mode_in(["--ros-args", "--params-file", str(f), "-p", "clock_mode:=realtime"]) \
        == "realtime"
    assert publication.clock_mode_in(["-p", "clock_mode:=lockstep"]) is None
    assert publication.clock_mode_in(["--ros-args", "--params-file", str(tmp_path / "missing.yaml")]) is None


def test_real_time_publishes_asynchronously_and_a_set_mode_is_kept() -> None:
    env: dict[str, str] = {}
    assert publication.choose(["plant"], env) == "ASYNCHRONOUS"
    assert env == {publication.ENV: "ASYNCHRONOUS"}
    env = {}
    assert publication.choose(["plant", "--ros-args", "-p", "clock_mode:=lockstep"], env) is None
    assert env == {}
    env = {publication.ENV: "SYNCHRONOUS"}
    assert publication.choose(["plant"], env) == "SYNCHRONOUS"
    assert env == {publication.ENV: "SYNCHRONOUS"}
