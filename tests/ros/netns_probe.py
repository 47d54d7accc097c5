"""A probe for the two-host test, run inside the plant's namespace.

Holds a 600 N*m setpoint, resets the plant once the loop is closed (so the
run starts from rest), and appends one JSON line per period report (with
the watchdog flag of the latest state) to the file given as argv[1].
"""

from __future__ import annotations

import json
import signal
import sys
from typing import Any

import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from cvt_sim.nodes.qos import COMMAND_QOS, STREAM_QOS
from cvt_sim_interfaces.msg import CycleReport, PlantState


def main() -> None:
    out = open(sys.argv[1], "a", buffering=1, encoding="utf-8")  # line-buffered: the test reads it live
    rclpy.init()
    node = Node("netns_probe")
    pub = node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
    node.create_timer(0.05, lambda: pub.publish(Float64(data=600.0)))
    reset = node.create_client(Trigger, "/cvt/reset")
    state: dict[str, Any] = {"watchdog": False, "driven": 0, "reset": False}

    def on_state(m: PlantState) -> None:
        state["watchdog"] = bool(m.watchdog_active)

    def on_cycle(m: CycleReport) -> None:
        if m.torque_reference == 600.0:
            state["driven"] += 1
        if state["driven"] >= 3 and not state["reset"] and reset.service_is_ready():
            state["reset"] = True
            reset.call_async(Trigger.Request())
            out.write(json.dumps({"event": "reset"}) + "\n")
        out.write(json.dumps({"i": m.period_index, "ref": m.torque_reference, "mean": m.mean_torque,
                              "wd": state["watchdog"]}) + "\n")

    node.create_subscription(PlantState, "/cvt/state", on_state, STREAM_QOS)
    node.create_subscription(CycleReport, "/cvt/cycle", on_cycle, STREAM_QOS)
    stop = [False]
    signal.signal(signal.SIGINT, lambda *a: stop.__setitem__(0, True))
    signal.signal(signal.SIGTERM, lambda *a: stop.__setitem__(0, True))
    while not stop[0]:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
