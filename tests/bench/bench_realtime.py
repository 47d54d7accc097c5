"""Timing and cost of the real-time plant against two baselines measured in the same run.

Real time: the plant at 1 kHz (realtime clock) with the controller and a
600 N*m setpoint, for --duration seconds, beside two baseline processes:

- a plain rclpy ``create_timer(0.001)`` publishing sensor_msgs/JointState
  (what a ROS user would write);
- the *publish floor*: a bare deadline loop (SCHED_FIFO as the plant's
  publisher, sleeping to absolute 1 ms deadlines) publishing the plant's
  three sample messages, pre-built, on topics of their own. It is what
  publishing costs at all; the plant's CPU per sample is judged against it
  (target: at most 2x). The monitor reads all three streams of each, so the
  plant, which skips a stream nobody reads, publishes all three too (and the
  period's first state again on /cvt/period_state, for the controller).

A monitor here reads the streams with their DDS source timestamps (the
publisher's wall clock at publish, so subscriber latency is left out) and
reports per stream:

- rate: samples per second over the run, from the first to the last sample;
- period error |t_k - t_(k-1) - 1 ms|: p50, p99, max;
- overruns: intervals longer than two sample periods (a whole sample late);
- CPU share of the publishing process (from /proc);
- plant only: drift, how far simulated time moved against the wall clock
  (the change of source time minus sample stamp, median of the last second
  against the first), and the plant's own overrun counter.

Targets: drift under 2 ms, rate within 0.01 % of 1000 Hz, p99 period error at
most a quarter of the rclpy timer's, CPU per sample at most twice the floor's,
and the plant's SCHED_FIFO publishing thread busy at most 10 % of a core (its
own CPU time over its run, which the plant logs at exit).

Lockstep: plant (lockstep, as fast as it can) and controller on use_sim_time,
for --lockstep-seconds of wall time at 1 kHz and 200 Hz samples: simulated
seconds per wall second (target >= 20 at 1 kHz on the README's machine).

Prints a machine calibration figure first and its figures as one JSON line last.

    python tests/bench/bench_realtime.py [--duration 60] [--lockstep-seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

SAMPLE = 1e-3
HEADER_STAMP = struct.Struct("<iI")  # std_msgs/Header stamp: int32 sec, uint32 nanosec


def floor_main() -> None:
    """The publish floor: three pre-built sample messages at 1 kHz absolute deadlines, nothing else."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from cvt_sim.model import Actuator, Plant, PwmCommand
    from cvt_sim.model.engine import run_period
    from cvt_sim.model.faults import Faults, FaultSettings
    from cvt_sim.nodes.qos import STREAM_QOS
    from cvt_sim.wire.convert import Wire
    from cvt_sim_interfaces.msg import PlantState

    rclpy.init()
    node = rclpy.create_node("bench_publish_floor")
    pubs = [node.create_publisher(t, f"/bench/floor/{n}", STREAM_QOS)
            for t, n in ((JointState, "joint_states"), (Float64, "spring_torque"), (PlantState, "state"))]
    plant = Plant()
    wire = Wire()
    m = wire.encode_period(run_period(plant, 1_000_000, PwmCommand(Actuator.CLUTCH, 4e-4, 0.05, 600.0)), 0,
                           Faults(FaultSettings()), plant.params)
    msgs = [m.joint_states[1], m.spring_torque[1], wire.finish_state(m.state[1], *([0] * len(wire.live_fields)))]
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except OSError:
        pass
    t0 = time.monotonic()
    k = 0
    try:
        while True:
            delay = t0 + k * SAMPLE - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for p, data in zip(pubs, msgs, strict=True):
                p.publish(data)
            k += 1
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def baseline_main() -> None:
    """The baseline: a plain rclpy timer publishing JointState at 1 kHz."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cvt_sim.nodes.qos import STREAM_QOS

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

    from cvt_sim.nodes.qos import COMMAND_QOS, STREAM_QOS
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

    from cvt_sim.nodes.qos import STREAM_QOS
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

    from cvt_sim.nodes.base import take_queued
    from cvt_sim.nodes.qos import COMMAND_QOS, STREAM_QOS
    from cvt_sim.procs import node_command, start, stop
    from cvt_sim_interfaces.msg import PlantState

    node = Node("bench_realtime_monitor")
    src: dict[str, list[int]] = {"plant": [], "baseline": [], "floor": []}
    plant_stamp: list[int] = []
    recording = [False]

    def on_plant(data: bytes, info: Any) -> None:
        if recording[0]:
            src["plant"].append(info["source_timestamp"])
            sec, nsec = HEADER_STAMP.unpack_from(data, 4)  # after the 4-byte CDR encapsulation header
            plant_stamp.append(sec * 1_000_000_000 + nsec)

    def keep(name: str) -> Any:
        return lambda data, info: src[name].append(info["source_timestamp"]) if recording[0] else None

    def drained(topic: str, kind: Any, take: Any) -> None:
        """Raw, and all that is queued taken per wake-up: one executor round per message
        cannot keep up with four 1 kHz streams, and a sample the monitor misses would
        count as a period error of the publisher's."""
        holder: list[Any] = []

        def cb(data: bytes, info: Any) -> None:
            take(data, info)
            for got, got_info in take_queued(holder[0], 2000):
                take(got, got_info)

        holder.append(node.create_subscription(kind, topic, cb, STREAM_QOS, raw=True))

    drained("/cvt/joint_states", JointState, on_plant)
    drained("/bench/timer", JointState, keep("baseline"))
    drained("/bench/floor/joint_states", JointState, keep("floor"))
    # Each of the three streams has a reader on both sides, so that the plant publishes all
    # three (it skips a stream nobody reads, and its controller reads /cvt/period_state), as
    # the floor does.
    for prefix in ("/cvt", "/bench/floor"):
        drained(f"{prefix}/spring_torque", Float64, lambda data, info: None)
        drained(f"{prefix}/state", PlantState, lambda data, info: None)
    setpoint = node.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
    node.create_timer(0.1, lambda: setpoint.publish(Float64(data=600.0)))

    procs = {
        "controller": start(node_command("controller"), logs / "controller.log", env),
        "plant": start([*node_command("plant"), "--ros-args", "-p", "publish_rate_hz:=1000.0"],
                       logs / "plant.log", env),
        "baseline": start([sys.executable, __file__, "--baseline"], logs / "baseline.log", env),
        "floor": start([sys.executable, __file__, "--floor"], logs / "floor.log", env),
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
    if not all(src.values()) or state0 is None or state1 is None:
        raise SystemExit(f"no data: {({k: len(v) for k, v in src.items()})} samples; logs in {logs}")
    plant_src = np.array(src["plant"], dtype=np.int64)
    stamp = np.array(plant_stamp, dtype=np.int64)
    lag = (plant_src - stamp) / 1e9
    n = min(1000, lag.size // 4)
    plant = stream_figures(plant_src)
    plant["cpu_share"] = cpu["plant"]
    plant["cpu_per_sample_s"] = cpu["plant"] / plant["rate_hz"]
    plant["controller_cpu_share"] = cpu["controller"]
    plant["drift_s"] = float(np.median(lag[-n:]) - np.median(lag[:n]))
    plant["stamp_interval_exact"] = bool(np.all(np.diff(stamp) == round(SAMPLE * 1e9)))
    plant["monitor_missed"] = int((stamp[-1] - stamp[0]) // round(SAMPLE * 1e9) + 1 - stamp.size)
    plant["plant_overruns"] = int(state1.overruns - state0.overruns)
    plant["late_commands"] = int(state1.late_commands - state0.late_commands)
    plant["watchdog_trips"] = int(state1.watchdog_trips - state0.watchdog_trips)
    # The SCHED_FIFO publishing thread's own CPU over its run, as the plant logs it at exit.
    busy = re.search(r"publishing thread: .* busy share ([0-9.]+)", (logs / "plant.log").read_text())
    plant["publisher_busy_share"] = float(busy.group(1)) if busy else float("nan")
    out = {"plant": plant, "wall_s": wall, "exit_codes": codes}
    for name in ("baseline", "floor"):
        f = stream_figures(np.array(src[name], dtype=np.int64))
        f["cpu_share"] = cpu[name]
        f["cpu_per_sample_s"] = cpu[name] / f["rate_hz"]
        out[name] = f
    return out


def lockstep_run(seconds: float, rate_hz: float, env: dict[str, str], logs: Path) -> dict[str, Any]:
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from cvt_sim.nodes.qos import COMMAND_QOS, STREAM_QOS
    from cvt_sim.procs import node_command, start, stop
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
    ap.add_argument("--floor", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.baseline:
        baseline_main()
        return 0
    if args.floor:
        floor_main()
        return 0

    import rclpy
    from calibrate import calibration, describe, run_steal
    from scratch import scratch_dir

    cal = calibration()
    print(describe(cal), flush=True)
    env = private_ros_env()
    logs = scratch_dir("cvt_bench_rt_")
    rclpy.init()
    try:
        print(f"real time: {args.duration:g} s at 1 kHz, beside an rclpy timer and the publish floor ...", flush=True)
        rt = realtime_run(args.duration, env, logs)
        lock = []
        for r in (1000.0, 200.0):
            print(f"lockstep at {r:g} Hz samples: {args.lockstep_seconds:g} s ...", flush=True)
            lock.append(lockstep_run(args.lockstep_seconds, r, env, logs))
    finally:
        rclpy.try_shutdown()
    p, b, f = rt["plant"], rt["baseline"], rt["floor"]
    ratio = p["period_error_p99_s"] / b["period_error_p99_s"] if b["period_error_p99_s"] > 0 else float("inf")
    cpu_ratio = p["cpu_per_sample_s"] / f["cpu_per_sample_s"] if f["cpu_per_sample_s"] > 0 else float("inf")
    at_1k = next(x for x in lock if x["rate_hz"] == 1000.0)
    targets = {"drift_s": 2e-3, "rate_rel_error": 1e-4, "p99_ratio_to_baseline": 0.25,
               "cpu_per_sample_ratio_to_floor": 2.0, "lockstep_1khz_sim_s_per_wall_s": 20.0,
               "publisher_busy_share": 0.10}
    checks = {
        "drift": abs(p["drift_s"]) < targets["drift_s"],
        "rate": abs(p["rate_hz"] / 1000.0 - 1.0) <= targets["rate_rel_error"],
        "p99_ratio": ratio <= targets["p99_ratio_to_baseline"],
        "cpu_per_sample": cpu_ratio <= targets["cpu_per_sample_ratio_to_floor"],
        "publisher_busy": p["publisher_busy_share"] <= targets["publisher_busy_share"],
        # Set on the README's machine: compare with the calibration figure on another.
        "lockstep_1khz": at_1k["sim_s_per_wall_s"] >= targets["lockstep_1khz_sim_s_per_wall_s"],
    }
    print(f"real time, {rt['wall_s']:.1f} s at 1 kHz         plant    rclpy timer  publish floor")
    print(f"  rate [Hz]                    {p['rate_hz']:10.4f}   {b['rate_hz']:10.4f}   {f['rate_hz']:10.4f}")
    for q in ("p50", "p99", "max"):
        key = f"period_error_{q}_s"
        print(f"  period error {q} [us]        {p[key] * 1e6:10.1f}   {b[key] * 1e6:10.1f}   {f[key] * 1e6:10.1f}")
    print(f"  overruns (> 2 ms)            {p['overruns']:10d}   {b['overruns']:10d}   {f['overruns']:10d}")
    print(f"  CPU share of one core        {p['cpu_share']:10.3f}   {b['cpu_share']:10.3f}   {f['cpu_share']:10.3f}")
    print(f"  CPU per sample [us]          {p['cpu_per_sample_s'] * 1e6:10.1f}   {b['cpu_per_sample_s'] * 1e6:10.1f}"
          f"   {f['cpu_per_sample_s'] * 1e6:10.1f}")
    print(f"  p99 ratio plant/timer: {ratio:.3f} (target <= 0.25); CPU per sample plant/floor: {cpu_ratio:.2f} "
          f"(target <= 2); drift {p['drift_s'] * 1e3:.3f} ms (target < 2 ms); plant overrun counter "
          f"{p['plant_overruns']}, late commands {p['late_commands']}; plant samples this monitor missed "
          f"{p['monitor_missed']}")
    print(f"  the plant's SCHED_FIFO publishing thread: busy share {p['publisher_busy_share']:.3f} of a core "
          "(target <= 0.10)")
    for x in lock:
        print(f"lockstep at {x['rate_hz']:g} Hz samples: {x['sim_s_per_wall_s']:.1f} simulated s per wall s")
    print(f"targets met: {all(checks.values())} {checks}")
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "realtime": rt, "lockstep": lock, "p99_ratio_to_baseline": ratio,
                      "cpu_per_sample_ratio_to_floor": cpu_ratio, "targets": targets, "checks": checks,
                      "targets_met": all(checks.values())}))
    return 0


if __name__ == "__main__":
    from scratch import finish

    sys.exit(finish(main()))
