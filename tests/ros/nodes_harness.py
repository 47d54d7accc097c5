"""Harness for tests that run the real executables: processes, a probe node, fixtures.

Every process is started in its own process group and must exit 0 on
SIGINT; none may be left behind.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from cvt_sim.nodes.base import TEARDOWN_HANG_BANNER, take_queued  # noqa: E402
from cvt_sim.nodes.qos import COMMAND_QOS, STREAM_QOS  # noqa: E402
from cvt_sim.nodes.ready import ReadyMarker  # noqa: E402
from cvt_sim.wire.convert import stamp_ns  # noqa: E402
from cvt_sim_interfaces.msg import CycleReport, PlantState  # noqa: E402

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


# rclpy gives the publisher's GID with a message from Kilted on (Jazzy's 7.x does not): the command claim needs it.
GID_IN_MESSAGE_INFO = "publisher_gid" in getattr(getattr(rclpy.subscription, "MessageInfo", None),
                                                 "__annotations__", {})
NO_CLAIM_WARNING = "the one-commander claim needs ROS 2 Kilted or newer"


def over_udp(monkeypatch: pytest.MonkeyPatch) -> None:
    """Nodes started from here on talk over UDP, not Fast DDS's shared memory ("A reader that
    receives nothing" in docs/reliability.md). rmw_fastrtps takes FASTDDS_BUILTIN_TRANSPORTS
    only with a discovery range other than LOCALHOST, which picks its own transports."""
    monkeypatch.setenv("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")


def exe(name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix("cvt_sim")) / "lib" / "cvt_sim" / name)


def group_alive(pgid: int) -> bool:
    """Whether any process (a child's children too) is left in a process group."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def dump_stacks(pid: int, log: Path) -> None:
    """Every thread's stack of a process that did not exit: the Python stacks at the end
    of its log (run_node registers faulthandler on SIGUSR1) and, where gdb is had, the
    native ones in ``stacks_file(log)`` (a hang inside the middleware shows only there)."""
    try:
        os.kill(pid, signal.SIGUSR1)
    except ProcessLookupError:
        return
    time.sleep(1.0)
    if shutil.which("gdb") is None:
        return
    with stacks_file(log).open("wb") as out:
        try:
            subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt"],
                           stdout=out, stderr=subprocess.STDOUT, timeout=60)
        except subprocess.TimeoutExpired:
            out.write(b"gdb took longer than 60 s\n")


def stacks_file(log: Path) -> Path:
    return log.with_suffix(".stacks")


def native_stacks(log: Path, limit: int = 12000) -> str:
    """The frames of ``dump_stacks``'s native stacks, if any, one line each, cut to ``limit``."""
    f = stacks_file(log)
    if not f.exists():
        return ""
    lines = [ln[:200] for ln in f.read_text(errors="replace").splitlines() if ln.startswith(("Thread ", "#"))]
    return "\n".join(lines)[:limit]


def middleware_teardown_hang(log: str) -> str | None:
    """The main thread's stack where run_node's teardown deadline fired inside the middleware
    (an rclpy frame, or run_node's own teardown calling into C: destroy, shutdown, collect),
    else None. The deadline is armed only once the node's ``stop`` has run."""
    if TEARDOWN_HANG_BANNER not in log:
        return None
    dump = log.split(TEARDOWN_HANG_BANNER, 1)[1]
    main = next((b for b in dump.split("\nThread ") if " in run_node" in b), None)
    if main is None:
        return None
    frames = [ln.strip() for ln in main.splitlines() if ln.strip().startswith("File ")]
    top = frames[0] if frames else ""
    inside = "/rclpy/" in top or (top.endswith(" in run_node") and "nodes/base.py" in top)
    return main if inside else None


def stop_groups(procs: dict[str, subprocess.Popen[bytes]], timeout: float = 10.0,
                logs: dict[str, Path] | None = None) -> dict[str, int]:
    """SIGINT to each process group, wait (SIGKILL after ``timeout``), check none is left; empties procs.

    With ``logs``: a process still running at the timeout has its stacks dumped to its log
    first, so that a hang at exit says where it was; and an exit 1 by run_node's teardown
    deadline inside the middleware (:func:`middleware_teardown_hang`) counts as 0, with a
    warning: our part had ended (docs/reliability.md, "Shutdown")."""
    codes = {}
    for p in procs.values():
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            if logs is not None and name in logs:
                dump_stacks(p.pid, logs[name])
            os.killpg(p.pid, signal.SIGKILL)
            codes[name] = p.wait()
    for name, p in procs.items():
        assert not group_alive(p.pid), f"{name}: a process of its group is still running"
        hang = middleware_teardown_hang(logs[name].read_text(errors="replace")) \
            if logs is not None and name in logs and codes[name] == 1 else None
        if hang is not None:
            warnings.warn(f"{name}: the middleware's teardown hung; run_node's deadline ended it. "
                          f"Main thread:\n{hang[:3000]}", stacklevel=2)
            codes[name] = 0
    procs.clear()
    return codes


class Nodes:
    """Starts executables; on close sends SIGINT to each group and checks exit codes."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, *ros_args: str, argv: tuple[str, ...] = (),
              key: str | None = None) -> subprocess.Popen[bytes]:
        """Run executable ``name``; ``key`` (default: the name) tells two of one executable apart."""
        key = key or name
        log = (self.tmp / f"{key}.log").open("wb")
        p = subprocess.Popen([exe(name), *argv, "--ros-args", *ros_args], stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        self.procs[key] = p
        return p

    def kill(self, name: str) -> None:
        # A participant killed while it shares Fast DDS's shared-memory ports can leave them
        # so that a survivor crashes deleting its own participant at exit (SIGSEGV, about one
        # exit in 130 here: docs/reliability.md). A test that kills a node runs over UDP, so
        # the survivors' exit codes judge our code.
        assert os.environ.get("FASTDDS_BUILTIN_TRANSPORTS") == "UDPv4", \
            "a test that kills a node starts its nodes over_udp(monkeypatch)"
        p = self.procs.pop(name)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=5)
        assert not group_alive(p.pid), f"{name}: a process of its group survived SIGKILL"

    def close(self) -> dict[str, int]:
        return stop_groups(self.procs, logs={k: self.tmp / f"{k}.log" for k in self.procs})

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def report(self, name: str) -> str:
        """The end of its log, and its native stacks where its stop timed out and gdb took them."""
        stacks = native_stacks(self.tmp / f"{name}.log")
        return f"--- {name}.log (end)\n{self.log(name)[-6000:]}" + (f"\n--- {name}: native stacks\n{stacks}"
                                                                     if stacks else "")


class Probe:
    """A test node: publishes setpoints, collects states and period reports."""

    def __init__(self, name: str, *, setpoint_writer: bool = True) -> None:
        self.node = Node(name)
        self.states: list[Any] = []
        self.last_raw_state = b""
        self.cycles: list[Any] = []
        # The state raw, and everything queued taken at each wake-up: one executor round per
        # sample fell behind at 1 kHz on one core (the writer's history then moved on without it).
        self.state_sub = self.node.create_subscription(PlantState, "/cvt/state", self._on_state, STREAM_QOS,
                                                       raw=True)
        subs = [self.state_sub,
                self.node.create_subscription(CycleReport, "/cvt/cycle", self.cycles.append, STREAM_QOS)]
        # A plant waiting for its readers waits for this probe to be matched (spin it meanwhile).
        self.ready = ReadyMarker(self.node, lambda: subs)
        self.setpoint_pub: Any = None
        if setpoint_writer:
            self.add_setpoint_writer()

    def add_setpoint_writer(self) -> None:
        """The /cvt/torque_setpoint writer (made at start unless ``setpoint_writer`` is False)."""
        self.setpoint_pub = self.node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)

    def _on_state(self, data: bytes) -> None:
        self.states.append(deserialize_message(data, PlantState))
        self.last_raw_state = data  # as DDS delivered it (padded to 4 bytes)
        for got, _ in take_queued(self.state_sub):
            self.states.append(deserialize_message(got, PlantState))

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.02)
            if cond():
                return True
        return False

    def publish_setpoint(self, value: float, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            self.setpoint_pub.publish(Float64(data=value))
            rclpy.spin_once(self.node, timeout_sec=0.02)
            if time.monotonic() >= end:
                return

    def call(self, client: Any, request: Any, attempts: int = 3, timeout: float = 5.0) -> Any:
        """A service call's response, asked again if none comes within ``timeout`` [s].

        Only for requests that may be repeated. wait_for_service can return before the
        server's response writer has matched our response reader; a response sent
        then is lost (the DDS service discovery race, ros2/ros2#1253).
        """
        for _ in range(attempts):
            fut = client.call_async(request)
            if self.spin_until(fut.done, timeout):
                return fut.result()
            client.remove_pending_request(fut)
        raise AssertionError(f"no response from {client.service_name} in {attempts} attempts of {timeout} s")

    def first_complete(self, states: int, sample_ns: int, cycles: int) -> tuple[list[Any], list[Any]] | None:
        """The first ``states`` samples (by stamp) and ``cycles`` reports, if every one has come.

        By stamp, not arrival: a sample resent to a reader that was still matching
        comes late; a gap means one is still to come, never that it may be skipped.
        """
        got = sorted(self.states, key=stamp_ns)[:states]
        reports = sorted(self.cycles, key=lambda c: c.period_index)[:cycles]
        if [stamp_ns(m) for m in got] != [k * sample_ns for k in range(states)]:
            return None
        if [c.period_index for c in reports] != list(range(cycles)):
            return None
        return got, reports

    def close(self) -> None:
        self.node.destroy_node()


def start_lockstep_loop(nodes: Nodes, probe: Probe, setpoint: float = 600.0, readers: int = 2,
                        controller: tuple[str, ...] = ()) -> None:
    """A lockstep plant at 200 Hz samples and its controller on simulated time, with a setpoint
    published once the controller reads it; returns once the plant is started (the services'
    tests wait for its first periods themselves). ``readers``: the state's readers the plant
    waits for (the controller's and the probe's; more where the probe reads the period state too);
    ``controller``: more arguments for the controller."""
    nodes.start("controller", "-p", "use_sim_time:=true", *controller)
    assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
    probe.publish_setpoint(setpoint, 0.3)
    nodes.start("plant", "-p", "clock_mode:=lockstep", "-p", "publish_rate_hz:=200.0",
                "-p", f"lockstep_min_subscribers:={readers}")
