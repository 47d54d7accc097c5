"""Timing of the real-time plant against a plain rclpy timer, measured in the same run.

Real time: the plant at 1 kHz (realtime clock) with the controller and a
600 N*m setpoint, for --duration seconds, while a baseline process publishes
the same message type (sensor_msgs/JointState) from a plain rclpy
``create_timer(0.001)``. A monitor here reads both streams with their DDS
source timestamps (the publisher's wall clock at publish, so subscriber
latency is left out for both) and reports per stream:

- rate: samples per second over the run, from the first to the last sample;
- period error |t_k - t_(k-1) - 1 ms|: p50, p99, max;
- overruns: intervals longer than two sample periods (a whole sample late);
- CPU share of the publishing process (from /proc);
- plant only: drift, how far simulated time moved against the wall clock
  (the change of source time minus sample stamp, median of the last second
  against the first), and the plant's own overrun counter.

Targets: drift under 2 ms, rate within 0.01 % of 1000 Hz, p99 period error at
most a quarter of the baseline's.

Lockstep: plant (lockstep, as fast as it can) and controller on use_sim_time,
for --lockstep-seconds of wall time at two sample rates: simulated seconds per
wall second (target >= 20 at the controller's need, one sample per 5 ms).

    python tests/bench/bench_realtime.py [--duration 60] [--lockstep-seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

SAMPLE = 1e-3


def baseline_main() -> None:
    """The baseline: a plain rclpy timer publishing JointState at 1 kHz."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cvt_sim.nodes.common import STREAM_QOS

    rclpy.init()
    node = Node("bench_timer_baseline")
    pub = node.create_publisher(JointState, "/bench/timer", STREAM_QOS)

    def tick() -> None:
        m = JointState()
        m.header.stamp = node.get_clock().now().to_msg()
        m.name = ["flywheel", "spring_input", "output"]
        m.position = [0.0, 0.0, 0.0]
        m.velocity = [0.0, 0.0, 0.0]
        m.effort = [0.0, 0.0, 0.0]
        pub.publish(m)

    node.create_timer(SAMPLE, tick)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def private_ros_env() -> dict[str, str]:
    """This process's environment with a private domain (unless set) and host-only discovery, applied."""
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 199)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.update(env)
    return env


def holding_monitor(node: Any, setpoint: float = 600.0) -> list[float]:
    """Publish ``setpoint`` [N*m] every 50 ms from ``node``; returns [simulated end of the last period, s]."""
    from std_msgs.msg import Float64

    from cvt_sim.nodes.common import COMMAND_QOS, STREAM_QOS
    from cvt_sim_interfaces.msg import CycleReport

    pub = node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
    node.create_timer(0.05, lambda: pub.publish(Float64(data=setpoint)))
    sim_end = [0.0]
    node.create_subscription(CycleReport, "/cvt/cycle", lambda m: sim_end.__setitem__(0, m.period_start + m.period),
                             STREAM_QOS)
    return sim_end


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stream_figures(src_ns: np.ndarray) -> dict[str, float]:
    dt = np.diff(src_ns) / 1e9
    err = np.abs(dt - SAMPLE)
    return {
        "samples": int(src_ns.size),
        "rate_hz": float((src_ns.size - 1) / ((src_ns[-1] - src_ns[0]) / 1e9)),
        "period_error_p50_s": float(np.percentile(err, 50)),
        "period_error_p99_s": float(np.percentile(err, 99)),
        "period_error_max_s": float(err.max()),
        "overruns": int(np.count_nonzero(dt > 2 * SAMPLE)),
    }


def spin_for(node: Any, seconds: float) -> None:
    import rclpy

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)


def latest_state(node: Any) -> Any:
    """One /cvt/state sample, from a subscription held only that long (the monitor stays light)."""
    import rclpy

    from cvt_sim.nodes.common import STREAM_QOS
    from cvt_sim_interfaces.msg import PlantState

    got: list[Any] = []
    sub = node.create_subscription(PlantState, "/cvt/state", got.append, STREAM_QOS)
    end = time.monotonic() + 5.0
    while not got and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_subscription(sub)
    return got[-1] if got else None


def realtime_run(duration: float, env: dict[str, str], logs: Path) -> dict[str, Any]:
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from cvt_sim.demo import node_command, start, stop
    from cvt_sim.nodes.common import COMMAND_QOS, STREAM_QOS
    node = Node("bench_realtime_monitor")
    plant_src: list[int] = []
    plant_stamp: list[int] = []
    base_src: list[int] = []
    recording = [False]

    def on_plant(m: Any, info: Any) -> None:
        if recording[0]:
            plant_src.append(info["source_timestamp"])
            plant_stamp.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)

    def on_base(m: Any, info: Any) -> None:
        if recording[0]:
            base_src.append(info["source_timestamp"])

    node.create_subscription(JointState, "/cvt/joint_states", on_plant, STREAM_QOS)
    node.create_subscription(JointState, "/bench/timer", on_base, STREAM_QOS)
    setpoint = node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
    node.create_timer(0.1, lambda: setpoint.publish(Float64(data=600.0)))

    procs = {
        "controller": start(node_command("controller"), logs / "controller.log", env),
        "plant": start([*node_command("plant"), "--ros-args", "-p", "publish_rate_hz:=1000.0"],
                       logs / "plant.log", env),
        "baseline": start([sys.executable, __file__, "--baseline"], logs / "baseline.log", env),
    }
    try:
        spin_for(node, 5.0)  # discovery and warm-up, not measured
        state0 = latest_state(node)
        cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        recording[0] = True
        w0 = time.monotonic()
        spin_for(node, duration)
        recording[0] = False
        wall = time.monotonic() - w0
        cpu = {k: (cpu_seconds(p.pid) - cpu0[k]) / wall for k, p in procs.items()}
        state1 = latest_state(node)
    finally:
        codes = stop(list(procs.values()))
        node.destroy_node()
    if not plant_src or not base_src or state0 is None or state1 is None:
        raise SystemExit(f"no data: plant {len(plant_src)}, baseline {len(base_src)} samples; logs in {logs}")
    src = np.array(plant_src, dtype=np.int64)
    stamp = np.array(plant_stamp, dtype=np.int64)
    lag = (src - stamp) / 1e9
    n = min(1000, lag.size // 4)
    plant = stream_figures(src)
    plant["cpu_share"] = cpu["plant"]
    plant["controller_cpu_share"] = cpu["controller"]
    plant["drift_s"] = float(np.median(lag[-n:]) - np.median(lag[:n]))
    plant["stamp_interval_exact"] = bool(np.all(np.diff(stamp) == round(SAMPLE * 1e9)))
    plant["plant_overruns"] = int(state1.overruns - state0.overruns)
    plant["late_commands"] = int(state1.late_commands - state0.late_commands)
    plant["watchdog_trips"] = int(state1.watchdog_trips - state0.watchdog_trips)
    base = stream_figures(np.array(base_src, dtype=np.int64))
    base["cpu_share"] = cpu["baseline"]
    return {"plant": plant, "baseline": base, "wall_s": wall, "exit_codes": codes}


def lockstep_run(seconds: float, rate_hz: float, env: dict[str, str], logs: Path) -> dict[str, Any]:
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from cvt_sim.demo import node_command, start, stop
    from cvt_sim.nodes.common import COMMAND_QOS, STREAM_QOS
    from cvt_sim_interfaces.msg import CycleReport

    node = Node(f"bench_lockstep_monitor_{int(rate_hz)}")
    cycles: list[tuple[float, float]] = []
    node.create_subscription(CycleReport, "/cvt/cycle",
                             lambda m: cycles.append((time.monotonic(), m.period_start + m.period)), STREAM_QOS)
    setpoint = node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
    node.create_timer(0.05, lambda: setpoint.publish(Float64(data=600.0)))
    procs = [start([*node_command("controller"), "--ros-args", "-p", "use_sim_time:=true"],
                   logs / f"lockstep_controller_{int(rate_hz)}.log", env)]
    spin_for(node, 2.0)  # the controller has its setpoint before the plant starts
    procs.append(start([*node_command("plant"), "--ros-args", "-p", "clock_mode:=lockstep",
                        "-p", f"publish_rate_hz:={rate_hz}"],
                       logs / f"lockstep_plant_{int(rate_hz)}.log", env))
    try:
        spin_for(node, 3.0 + seconds)
    finally:
        codes = stop(procs)
        node.destroy_node()
    # The steady part: skip the first 3 s of wall time (start-up and discovery).
    t0 = cycles[0][0] + 3.0 if cycles else 0.0
    steady = [c for c in cycles if c[0] >= t0]
    if len(steady) < 2:
        raise SystemExit(f"lockstep at {rate_hz:g} Hz: {len(cycles)} periods only; logs in {logs}")
    wall = steady[-1][0] - steady[0][0]
    sim = steady[-1][1] - steady[0][1]
    return {"rate_hz": rate_hz, "sim_s_per_wall_s": sim / wall, "periods": len(steady), "exit_codes": codes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="measured real-time run [s]")
    ap.add_argument("--lockstep-seconds", type=float, default=10.0, help="measured lockstep run per rate [s]")
    ap.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.baseline:
        baseline_main()
        return 0

    import rclpy

    env = private_ros_env()
    logs = Path(tempfile.mkdtemp(prefix="cvt_bench_rt_"))
    rclpy.init()
    try:
        rt = realtime_run(args.duration, env, logs)
        lock = [lockstep_run(args.lockstep_seconds, r, env, logs) for r in (1000.0, 200.0)]
    finally:
        rclpy.try_shutdown()
    p, b = rt["plant"], rt["baseline"]
    ratio = p["period_error_p99_s"] / b["period_error_p99_s"] if b["period_error_p99_s"] > 0 else float("inf")
    at_200 = next(x for x in lock if x["rate_hz"] == 200.0)
    targets = {"drift_s": 2e-3, "rate_rel_error": 1e-4, "p99_ratio_to_baseline": 0.25,
               "lockstep_sim_s_per_wall_s": 20.0}
    met = (abs(p["drift_s"]) < targets["drift_s"] and abs(p["rate_hz"] / 1000.0 - 1.0) <= targets["rate_rel_error"]
           and ratio <= targets["p99_ratio_to_baseline"]
           and at_200["sim_s_per_wall_s"] >= targets["lockstep_sim_s_per_wall_s"])
    print(f"real time, {rt['wall_s']:.1f} s at 1 kHz         plant          rclpy timer")
    print(f"  rate [Hz]                    {p['rate_hz']:12.4f}   {b['rate_hz']:12.4f}")
    for q in ("p50", "p99", "max"):
        key = f"period_error_{q}_s"
        print(f"  period error {q} [us]        {p[key] * 1e6:12.1f}   {b[key] * 1e6:12.1f}")
    print(f"  overruns (> 2 ms)            {p['overruns']:12d}   {b['overruns']:12d}")
    print(f"  CPU share of one core        {p['cpu_share']:12.3f}   {b['cpu_share']:12.3f}")
    print(f"  p99 ratio plant/baseline: {ratio:.3f} (target <= 0.25); drift {p['drift_s'] * 1e3:.3f} ms "
          f"(target < 2 ms); plant overrun counter {p['plant_overruns']}, late commands {p['late_commands']}")
    for x in lock:
        print(f"lockstep at {x['rate_hz']:g} Hz samples: {x['sim_s_per_wall_s']:.1f} simulated s per wall s")
    print(f"targets met: {met}")
    print(json.dumps({"realtime": rt, "lockstep": lock, "p99_ratio_to_baseline": ratio,
                      "targets": targets, "targets_met": bool(met)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
