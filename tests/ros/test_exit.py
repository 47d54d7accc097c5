"""How a node's process ends: the stacks on SIGUSR1, and the deadline on the middleware's teardown."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe, middleware_teardown_hang, stop_groups

from cvt_sim.nodes.base import TEARDOWN_GRACE_S, TEARDOWN_HANG_BANNER


def test_sigusr1_prints_every_threads_stack_and_the_node_runs_on(nodes: Nodes, probe: Probe) -> None:
    """What the harness sends a node that will not exit: the node's log gets its threads'
    Python stacks, and the node carries on (then exits 0 on SIGINT, as the fixture checks)."""
    p = nodes.start("controller")
    assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
    os.kill(p.pid, signal.SIGUSR1)
    assert probe.spin_until(lambda: "most recent call first" in nodes.log("controller"), 10.0), \
        nodes.log("controller")[-2000:]
    log = nodes.log("controller")
    assert "Current thread" in log and "run_node" in log, log[-2000:]
    probe.spin_until(lambda: False, 0.5)
    assert p.poll() is None, nodes.log("controller")[-2000:]


# A node whose teardown never returns: destroy_node stands in for the middleware's, from a
# file named as sys.argv[1] says (rclpy's, or ours).
HANGS = """
import sys, time
from cvt_sim.nodes.base import CvtNode, run_node
code = compile("def forever():\\n    time.sleep(600)\\n", sys.argv[1], "exec")
space = {"time": time}
exec(code, space)

class Hangs(CvtNode):
    def __init__(self) -> None:
        super().__init__("hangs")
        self.finished.set()  # run_node goes straight to its teardown

    def stop(self) -> None:
        print("stopped", flush=True)

    def destroy_node(self) -> None:
        space["forever"]()

run_node(Hangs, "hangs")
"""


@pytest.mark.parametrize("where, tolerated", [("/opt/ros/lib/python3/site-packages/rclpy/node.py", True),
                                              ("/work/cvt_sim/nodes/plant.py", False)])
def test_a_hang_in_the_teardown_ends_in_its_stacks_and_exit_1(where: str, tolerated: bool, tmp_path: Path) -> None:
    """Once the node's stop has run, the teardown has TEARDOWN_GRACE_S; then every thread's
    stack and exit 1, not a process left for SIGKILL. The harness's stop counts such an exit
    as 0, with a warning, only where the stack's top frame is rclpy's, never where it is ours."""
    log = tmp_path / "hangs.log"
    start = time.monotonic()
    with log.open("wb") as out:
        p = subprocess.Popen([sys.executable, "-c", HANGS, where], stdout=out, stderr=subprocess.STDOUT,
                             start_new_session=True)
    end = time.monotonic() + 60.0  # the stop's SIGINT once run_node is in its teardown, not before
    while "stopped" not in log.read_text(errors="replace") and p.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        codes = stop_groups({"hangs": p}, timeout=TEARDOWN_GRACE_S + 30, logs={"hangs": log})
    took = time.monotonic() - start
    text = log.read_text(errors="replace")
    assert p.returncode == 1, (p.returncode, text[-3000:])
    assert text.startswith("stopped")
    assert took >= TEARDOWN_GRACE_S, took  # the deadline is a grace, not a cut-off
    assert TEARDOWN_HANG_BANNER in text, text[-3000:]
    assert "in destroy_node" in text and "in forever" in text, text[-3000:]
    hang = middleware_teardown_hang(text)
    assert (hang is not None) == tolerated, text[-3000:]
    assert codes == {"hangs": 0 if tolerated else 1}
    warned = [str(w.message) for w in said if "teardown hung" in str(w.message)]
    assert len(warned) == (1 if tolerated else 0), warned
    if tolerated:
        assert hang is not None and "in run_node" in hang and "in run_node" in warned[0]
