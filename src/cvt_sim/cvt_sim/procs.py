"""Nodes as processes: start one in its own process group, stop it with SIGINT and a bound.

Every node stops on SIGINT within a documented bound (the plant: 2 s for its
threads and up to 4 s in real time, 8 s in lockstep, for its readers'
acknowledgements; the recorder: up to 10 s of draining, then the file). A
node that outlives its bound gets SIGTERM, then, as a last resort, SIGKILL,
and that is reported: its exit code is then -9.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

# [s] from SIGINT to exit, by node: its documented shutdown bound and a margin.
STOP_BOUND = {"plant": 15.0, "recorder": 30.0, "controller": 10.0, "setpoint": 10.0, "replay": 10.0,
              "live_view": 10.0}


def node_command(name: str) -> list[str]:
    """The installed executable (lib/cvt_sim/NAME), as `ros2 run cvt_sim NAME` would find it."""
    from ament_index_python.packages import get_package_prefix

    return [str(Path(get_package_prefix("cvt_sim")) / "lib" / "cvt_sim" / name)]


def start(cmd: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    f = log.open("wb")
    return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _signal(p: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass


def stop(procs: list[subprocess.Popen[bytes]], timeout: float = 15.0) -> list[int]:
    """SIGINT to each process group, then wait ``timeout`` [s]; SIGTERM, then SIGKILL what outlives it."""
    for p in procs:
        if p.poll() is None:
            _signal(p, signal.SIGINT)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=timeout))
            continue
        except subprocess.TimeoutExpired:
            pass
        print(f"{' '.join(map(str, p.args[:1]))}: still running {timeout:g} s after SIGINT; SIGTERM",  # type: ignore[index]
              file=sys.stderr)
        _signal(p, signal.SIGTERM)
        try:
            codes.append(p.wait(timeout=5.0))
        except subprocess.TimeoutExpired:
            print("  ... and 5 s after SIGTERM: SIGKILL", file=sys.stderr)
            _signal(p, signal.SIGKILL)
            codes.append(p.wait())
    return codes
