"""The recorder on the 1 kHz real-time plant, against a bare take-and-write loop in the same run.

Plant (real time, 1 kHz), controller and two recorders as processes, for
--duration seconds of simulated time; the plant starts its clock once the
controller and both recorders read its state, and is stopped before them,
so every message it published had the chance to arrive.

- the recorder node (what ``ros2 run cvt_sim recorder`` runs);
- the floor: a bare loop with the same subscriptions (raw, keep-all, the same
  QoS) that takes every queued message and writes it with a plain
  ``mcap.writer.Writer`` (zstd, 1 MiB chunks), sleeping 1 ms when all are
  empty. It is what taking and writing cost at all.

Figures: messages lost per topic (the plant's published counts minus the
recorded ones; target 0) and the recorder's own count of lost messages
(from sequence numbers), CPU per recorded message of both (target: the
recorder at most 3x the floor's) and bytes per simulated hour.

    python tests/bench/bench_recorder.py [--duration 60]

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

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_realtime import cpu_seconds, holding_monitor, private_ros_env
from calibrate import calibration, describe, run_steal
from scratch import finish, scratch_dir

STREAMS = ("/cvt/state", "/cvt/joint_states", "/cvt/spring_torque", "/cvt/cycle")


def floor_main(out: str) -> None:
    """The bare loop: raw take until empty on every topic, a plain mcap write, sleep 1 ms."""
    import rclpy
    from mcap.writer import CompressionType, Writer
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cvt_sim.nodes.topics import KNOWN_TOPICS, get_message
    from cvt_sim.wire.msgdefs import full_definition

    stop = [False]
    signal.signal(signal.SIGINT, lambda *a: stop.__setitem__(0, True))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_recorder_floor")
    f = open(out, "wb")
    w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    w.start(profile="ros2", library="bench floor")
    subs = []
    for topic, (type_name, latched) in KNOWN_TOPICS.items():
        msg_type = get_message(type_name)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        sid = w.register_schema(type_name, "ros2msg", full_definition(type_name).encode())
        cid = w.register_channel(topic, "cdr", sid)
        subs.append((node.create_subscription(msg_type, topic, lambda *a: None, qos, raw=True), msg_type, cid))
    n = 0
    while not stop[0]:
        for sub, msg_type, cid in subs:
            with sub.handle:
                while (got := sub.handle.take_message(msg_type, True)) is not None:
                    t = time.time_ns()
                    w.add_message(cid, t, got[0], got[1]["source_timestamp"])
                    n += 1
        time.sleep(0.001)
    w.finish()
    f.close()
    print(f"floor: {n} messages", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def run(duration: float, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.node import Node

    from cvt_sim.bag import bag_counts
    from cvt_sim.bag.analyze import losses
    from cvt_sim.procs import node_command, start, stop

    rclpy.init()
    node = Node("bench_recorder_monitor")
    sim_end = holding_monitor(node)
    rec = start([*node_command("recorder"), "--ros-args", "-p", f"bag_directory:={tmp}", "-p", "name:=bench"],
                tmp / "recorder.log", env)
    floor = start([sys.executable, __file__, "--floor", str(tmp / "floor.mcap")], tmp / "floor.log", env)
    ctl = start(node_command("controller"), tmp / "controller.log", env)
    plant = start([*node_command("plant"), "--ros-args", "-p", "realtime_min_subscribers:=3"],
                  tmp / "plant.log", env)
    try:
        cpu0: dict[str, float] | None = None
        w0 = 0.0
        while sim_end[0] < duration:
            rclpy.spin_once(node, timeout_sec=0.05)
            if cpu0 is None and sim_end[0] > 0:  # the first period closed: measure from here
                cpu0, w0 = {"recorder": cpu_seconds(rec.pid), "floor": cpu_seconds(floor.pid)}, time.monotonic()
            if any(p.poll() is not None for p in (rec, ctl, plant, floor)):
                raise SystemExit(f"a process ended early; logs in {tmp}")
        assert cpu0 is not None
        cpu = {"recorder": cpu_seconds(rec.pid) - cpu0["recorder"], "floor": cpu_seconds(floor.pid) - cpu0["floor"]}
        wall = time.monotonic() - w0
        codes = stop([plant]) + stop([ctl])
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        for p in (rec, floor):
            os.killpg(p.pid, signal.SIGINT)
        codes += [rec.wait(timeout=60), floor.wait(timeout=60)]
    finally:
        stop([rec, floor, ctl, plant])
        node.destroy_node()
        rclpy.try_shutdown()
    log = (tmp / "plant.log").read_text()
    m = re.search(r"published (\d+) samples and (\d+) period reports", log)
    if not m:
        raise SystemExit(f"no published counts in {tmp / 'plant.log'}")
    samples, reports = int(m.group(1)), int(m.group(2))
    counts = bag_counts(tmp / "bench")
    lost = {t: samples - counts.get(t, 0) for t in STREAMS[:3]}
    lost["/cvt/cycle"] = reports - counts.get("/cvt/cycle", 0)
    recorded = sum(counts.values())
    fm = re.search(r"floor: (\d+) messages", (tmp / "floor.log").read_text())
    floor_msgs = int(fm.group(1)) if fm else 0
    size = (tmp / "bench" / "bench_0.mcap").stat().st_size
    sim_s = samples / 1000.0
    return {"sim_seconds": sim_s, "published_samples": samples, "published_reports": reports, "recorded": counts,
            "lost": lost, "lost_total": sum(lost.values()), "recorder_counted_lost": losses(tmp / "bench"),
            "recorder_cpu_share": cpu["recorder"] / wall, "floor_cpu_share": cpu["floor"] / wall,
            "recorder_cpu_per_message_s": cpu["recorder"] / recorded,
            "floor_cpu_per_message_s": cpu["floor"] / max(floor_msgs, 1), "floor_messages": floor_msgs,
            "bytes_per_sim_hour": size / sim_s * 3600.0,
            "floor_bytes_per_sim_hour": (tmp / "floor.mcap").stat().st_size / sim_s * 3600.0,
            "exit_codes": codes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds recorded")
    ap.add_argument("--floor", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.floor:
        floor_main(args.floor)
        return 0
    cal = calibration()
    print(describe(cal), flush=True)
    env = private_ros_env()
    tmp = scratch_dir("cvt_bench_rec_")
    print(f"recording {args.duration:g} s of the 1 kHz plant, beside the bare floor loop ...", flush=True)
    r = run(args.duration, env, tmp)
    ratio = r["recorder_cpu_per_message_s"] / r["floor_cpu_per_message_s"]
    print(f"{r['sim_seconds']:.1f} s at 1 kHz              recorder   bare take+write")
    print(f"  messages lost            {r['lost_total']:10d}   (target 0; the recorder counted "
          f"{r['recorder_counted_lost'].get('total')})")
    print(f"  CPU share of one core    {r['recorder_cpu_share']:10.3f}   {r['floor_cpu_share']:10.3f}")
    print(f"  CPU per message [us]     {r['recorder_cpu_per_message_s'] * 1e6:10.1f}   "
          f"{r['floor_cpu_per_message_s'] * 1e6:10.1f}   (ratio {ratio:.2f}, target <= 3)")
    mb, mb_floor = r["bytes_per_sim_hour"] / 1e6, r["floor_bytes_per_sim_hour"] / 1e6
    print(f"  MB per simulated hour    {mb:10.1f}   {mb_floor:10.1f}")
    print(f"  lost per topic: {r['lost']}; exit codes {r['exit_codes']}")
    met = r["lost_total"] == 0 and ratio <= 3.0
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, **r, "cpu_per_message_ratio": ratio,
                      "targets": {"lost_total": 0, "cpu_per_message_ratio": 3.0}, "targets_met": met}))
    return 0


if __name__ == "__main__":
    sys.exit(finish(main()))
