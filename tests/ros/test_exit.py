"""How a node's process ends: the stacks on SIGUSR1, and the deadline on the middleware's teardown."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe, middleware_teardown_hang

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
def test_a_hang_in_the_teardown_ends_in_its_stacks_and_exit_1(where: str, tolerated: bool) -> None:
    """Once the node's stop has run, the teardown has TEARDOWN_GRACE_S; then every thread's
    stack and exit 1, not a process left for SIGKILL. The test harness lets such an exit
    pass only where the stack's top frame is rclpy's, never where it is ours."""
    start = time.monotonic()
    out = subprocess.run([sys.executable, "-c", HANGS, where], capture_output=True, text=True,
                         timeout=TEARDOWN_GRACE_S + 30)
    took = time.monotonic() - start
    assert out.returncode == 1, (out.returncode, out.stdout, out.stderr[-3000:])
    assert out.stdout.startswith("stopped")
    assert took >= TEARDOWN_GRACE_S, took  # the deadline is a grace, not a cut-off
    assert TEARDOWN_HANG_BANNER in out.stderr, out.stderr[-3000:]
    assert "in destroy_node" in out.stderr and "in forever" in out.stderr, out.stderr[-3000:]
    hang = middleware_teardown_hang(out.stderr)
    assert (hang is not None) == tolerated, out.stderr[-3000:]
    if tolerated:
        assert "in run_node" in hang
