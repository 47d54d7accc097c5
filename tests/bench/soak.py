"""Soak: one simulated hour in lockstep with recording, then ten minutes in real time.

Lockstep (plant, controller, recorder; samples at --lockstep-rate, 200 Hz by
default: at 1 kHz the Python recorder, ~5k messages/s, paces lockstep to
about 1.2x real time and the hour takes 50 min): resident memory of each
process every 10 s (growth after a warm-up of --warmup wall seconds; target
under 20 MB), messages lost (the plant's published counts against the bag's),
and the energy balance residual at the end.

Real time (plant at 1 kHz and controller, --realtime-minutes): memory growth,
overruns, and drift, how far simulated time moved against the wall clock:
the change of (DDS source time - sample stamp), median over the last minute
against the first.

    python tests/bench/soak.py [--sim-hours 1] [--realtime-minutes 10] [--lockstep-rate 200]

Prints a machine calibration figure first and its figures as one JSON line last.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_realtime import holding_monitor, latest_state, private_ros_env
from calibrate import calibration, describe, run_steal
from scratch import finish, scratch_dir

RSS_TARGET_MB = 20.0


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def growth(samples: list[tuple[float, dict[str, float]]], warmup: float) -> dict[str, float]:
    """RSS at the end minus RSS at the end of the warm-up [MB], per process."""
    if not samples:
        return {}
    t0 = samples[0][0]
    base = next((s for t, s in samples if t - t0 >= warmup), samples[-1][1])
    return {k: samples[-1][1][k] - base[k] for k in base}


def published(log: Path) -> tuple[int, int]:
    m = re.search(r"published (\d+) samples and (\d+) period reports", log.read_text())
    if not m:
        raise SystemExit(f"no published counts in {log}")
    return int(m.group(1)), int(m.group(2))


def lockstep_soak(sim_seconds: float, rate: float, warmup: float, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.node import Node

    from cvt_sim.bag import bag_counts
    from cvt_sim.procs import node_command, start, stop

    node = Node("soak_lockstep_monitor")
    sim_end = holding_monitor(node)
    procs = {
        "recorder": start([*node_command("recorder"), "--ros-args", "-p", f"bag_directory:={tmp}",
                           "-p", "name:=soak"], tmp / "recorder.log", env),
        "controller": start([*node_command("controller"), "--ros-args", "-p", "use_sim_time:=true"],
                            tmp / "controller.log", env),
    }
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    procs["plant"] = start([*node_command("plant"), "--ros-args", "-p", "clock_mode:=lockstep",
                            "-p", f"publish_rate_hz:={rate}", "-p", "lockstep_min_subscribers:=2"],
                           tmp / "plant.log", env)
    mem: list[tuple[float, dict[str, float]]] = []
    w0 = time.monotonic()
    last = 0.0
    try:
        while sim_end[0] < sim_seconds:
            rclpy.spin_once(node, timeout_sec=0.1)
            now = time.monotonic()
            if now - last >= 10.0:
                mem.append((now, {k: rss_mb(p.pid) for k, p in procs.items()}))
                last = now
                print(f"  lockstep: {sim_end[0]:7.0f} s simulated, {now - w0:6.0f} s wall, "
                      + ", ".join(f"{k} {v:.0f} MB" for k, v in mem[-1][1].items()), flush=True)
            if any(p.poll() is not None for p in procs.values()):
                raise SystemExit(f"a process ended early; logs in {tmp}")
        wall = time.monotonic() - w0
        state = latest_state(node)
        mem.append((time.monotonic(), {k: rss_mb(p.pid) for k, p in procs.items()}))
        codes = stop([procs["plant"]]) + stop([procs["controller"]])
        os.killpg(procs["recorder"].pid, signal.SIGINT)
        codes.append(procs["recorder"].wait(timeout=120))
    finally:
        stop(list(procs.values()))
        node.destroy_node()
    samples, reports = published(tmp / "plant.log")
    counts = bag_counts(tmp / "soak")
    lost = {t: samples - counts.get(t, 0) for t in ("/cvt/state", "/cvt/joint_states", "/cvt/spring_torque",
                                                     "/clock")}
    lost["/cvt/cycle"] = reports - counts.get("/cvt/cycle", 0)
    size = (tmp / "soak" / "soak_0.mcap").stat().st_size
    g = growth(mem, warmup)
    return {"sim_seconds": samples / rate, "wall_seconds": wall, "sim_s_per_wall_s": samples / rate / wall,
            "rate_hz": rate, "rss_growth_mb": g, "rss_end_mb": mem[-1][1], "lost": lost,
            "lost_total": sum(lost.values()), "bag_bytes": size,
            "energy_residual_J": float(state.energy_residual) if state is not None else float("nan"),
            "stored_energy_J": float(state.flywheel_energy + state.output_energy + state.spring_energy)
            if state is not None else float("nan"), "exit_codes": codes}


def realtime_soak(seconds: float, warmup: float, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cvt_sim.nodes.qos import STREAM_QOS
    from cvt_sim.procs import node_command, start, stop

    node = Node("soak_realtime_monitor")
    holding_monitor(node)  # the setpoint; the period count is not needed here
    procs = {"controller": start(node_command("controller"), tmp / "rt_controller.log", env),
             "plant": start([*node_command("plant"), "--ros-args", "-p", "realtime_min_subscribers:=1"],
                            tmp / "rt_plant.log", env)}

    def lag_window(duration: float) -> float:
        """Median of (source time - stamp) over a window [s]: subscribed only that long."""
        lags: list[int] = []
        sub = node.create_subscription(
            JointState, "/cvt/joint_states",
            lambda m, info: lags.append(info["source_timestamp"] - (m.header.stamp.sec * 1_000_000_000
                                                                     + m.header.stamp.nanosec)), STREAM_QOS)
        end = time.monotonic() + duration
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        node.destroy_subscription(sub)
        return float(np.median(lags)) / 1e9 if lags else float("nan")

    mem: list[tuple[float, dict[str, float]]] = []
    try:
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        s0 = latest_state(node)
        w0 = time.monotonic()
        first = lag_window(60.0)
        last_mem = 0.0
        while time.monotonic() - w0 < seconds - 60.0:
            rclpy.spin_once(node, timeout_sec=0.1)
            now = time.monotonic()
            if now - last_mem >= 10.0:
                mem.append((now, {k: rss_mb(p.pid) for k, p in procs.items()}))
                last_mem = now
                print(f"  real time: {now - w0:5.0f} s, " + ", ".join(f"{k} {v:.0f} MB" for k, v in mem[-1][1].items()),
                      flush=True)
            if any(p.poll() is not None for p in procs.values()):
                raise SystemExit(f"a process ended early; logs in {tmp}")
        final = lag_window(60.0)
        s1 = latest_state(node)
        mem.append((time.monotonic(), {k: rss_mb(p.pid) for k, p in procs.items()}))
        wall = time.monotonic() - w0
    finally:
        codes = stop(list(procs.values()))
        node.destroy_node()
    return {"wall_seconds": wall, "drift_s": final - first, "rss_growth_mb": growth(mem, warmup),
            "rss_end_mb": mem[-1][1], "overruns": int(s1.overruns - s0.overruns),
            "late_commands": int(s1.late_commands - s0.late_commands),
            "watchdog_trips": int(s1.watchdog_trips - s0.watchdog_trips),
            "energy_residual_J": float(s1.energy_residual), "exit_codes": codes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-hours", type=float, default=1.0, help="lockstep: simulated hours (default 1)")
    ap.add_argument("--lockstep-rate", type=float, default=200.0, help="lockstep sample rate [Hz]")
    ap.add_argument("--realtime-minutes", type=float, default=10.0, help="real-time part [min] (>= 3)")
    ap.add_argument("--warmup", type=float, default=60.0, help="memory growth counted after this [wall s]")
    args = ap.parse_args()
    import rclpy

    cal = calibration()
    print(describe(cal), flush=True)
    env = private_ros_env()
    tmp = scratch_dir("cvt_soak_")
    rclpy.init()
    try:
        lock = lockstep_soak(args.sim_hours * 3600.0, args.lockstep_rate, args.warmup, env, tmp)
        rt = realtime_soak(args.realtime_minutes * 60.0, args.warmup, env, tmp)
    finally:
        rclpy.try_shutdown()
    worst = max([*lock["rss_growth_mb"].values(), *rt["rss_growth_mb"].values()])
    # A recorder's own loss count (sequence numbers, every topic) shows in its exit code.
    clean = not any(lock["exit_codes"]) and not any(rt["exit_codes"])
    met = worst < RSS_TARGET_MB and lock["lost_total"] == 0 and abs(rt["drift_s"]) < 2e-3 and clean
    print(f"lockstep: {lock['sim_seconds']:.0f} s simulated at {lock['rate_hz']:g} Hz in {lock['wall_seconds']:.0f} s "
          f"wall ({lock['sim_s_per_wall_s']:.2f}x), recorded {lock['bag_bytes'] / 1e6:.0f} MB, lost "
          f"{lock['lost_total']}; RSS growth after warm-up " +
          ", ".join(f"{k} {v:+.1f} MB" for k, v in lock["rss_growth_mb"].items()) +
          f"; energy residual {lock['energy_residual_J']:.3e} J of {lock['stored_energy_J']:.4g} J stored")
    print(f"real time: {rt['wall_seconds']:.0f} s at 1 kHz, drift {rt['drift_s'] * 1e3:.3f} ms, overruns "
          f"{rt['overruns']}, late commands {rt['late_commands']}, watchdog trips {rt['watchdog_trips']}; RSS growth "
          + ", ".join(f"{k} {v:+.1f} MB" for k, v in rt["rss_growth_mb"].items())
          + f"; energy residual {rt['energy_residual_J']:.3e} J")
    print(f"targets (RSS growth < {RSS_TARGET_MB:g} MB, nothing lost, drift < 2 ms, every exit code 0) met: {met}")
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "lockstep": lock, "realtime": rt, "worst_rss_growth_mb": worst,
                      "targets": {"rss_growth_mb": RSS_TARGET_MB, "lost_total": 0, "drift_s": 2e-3},
                      "targets_met": bool(met)}))
    return 0


if __name__ == "__main__":
    sys.exit(finish(main()))
