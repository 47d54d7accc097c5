"""The recorder on the 1 kHz real-time plant, against a plain mcap writer without ROS.

Recorder: plant (real time, 1 kHz), controller and recorder as processes for
--duration seconds of simulated time; the plant starts its clock once the
controller and the recorder read its state, and is stopped before the
recorder, so every message it published had the chance to arrive. Figures:
messages lost per topic (published, from the plant's own count, minus
recorded; target 0), the recorder's CPU share of one core over the run, and
bytes per simulated hour.

Baseline: the same recorded messages (same bytes, schemas and count) written
by a bare ``mcap.writer.Writer`` (zstd, 1 MiB chunks) with no ROS, its CPU
time spread over the same simulated time, and its bytes per simulated hour.

    python tests/bench/bench_recorder.py [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_realtime import cpu_seconds, holding_monitor, private_ros_env


def record(duration: float, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.node import Node

    from cvt_sim.bag import bag_counts
    from cvt_sim.demo import node_command, start, stop

    rclpy.init()
    node = Node("bench_recorder_monitor")
    sim_end = holding_monitor(node)
    rec = start([*node_command("recorder"), "--ros-args", "-p", f"bag_directory:={tmp}", "-p", "name:=bench"],
                tmp / "recorder.log", env)
    ctl = start(node_command("controller"), tmp / "controller.log", env)
    plant = start([*node_command("plant"), "--ros-args", "-p", "realtime_min_subscribers:=2"],
                  tmp / "plant.log", env)
    try:
        cpu0 = w0 = None
        while sim_end[0] < duration:
            rclpy.spin_once(node, timeout_sec=0.05)
            if cpu0 is None and sim_end[0] > 0:  # the first period closed: measure from here
                cpu0, w0 = cpu_seconds(rec.pid), time.monotonic()
            if any(p.poll() is not None for p in (rec, ctl, plant)):
                raise SystemExit(f"a process ended early; logs in {tmp}")
        assert cpu0 is not None and w0 is not None
        t_cpu = cpu_seconds(rec.pid) - cpu0
        wall = time.monotonic() - w0
        codes = stop([plant]) + stop([ctl])
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        os.killpg(rec.pid, signal.SIGINT)
        codes.append(rec.wait(timeout=60))
    finally:
        stop([rec, ctl, plant])
        node.destroy_node()
        rclpy.try_shutdown()
    log = (tmp / "plant.log").read_text()
    m = re.search(r"published (\d+) samples and (\d+) period reports", log)
    if not m:
        raise SystemExit(f"no published counts in {tmp / 'plant.log'}")
    samples, reports = int(m.group(1)), int(m.group(2))
    counts = bag_counts(tmp / "bench")
    lost = {t: samples - counts.get(t, 0) for t in ("/cvt/state", "/cvt/joint_states", "/cvt/spring_torque")}
    lost["/cvt/cycle"] = reports - counts.get("/cvt/cycle", 0)
    size = (tmp / "bench" / "bench_0.mcap").stat().st_size
    sim_s = samples / 1000.0
    return {"sim_seconds": sim_s, "published_samples": samples, "published_reports": reports, "recorded": counts,
            "lost": lost, "lost_total": sum(lost.values()), "cpu_share": t_cpu / wall,
            "bytes_per_sim_hour": size / sim_s * 3600.0, "file_bytes": size, "exit_codes": codes}


def baseline(bag: Path, sim_seconds: float, tmp: Path) -> dict[str, Any]:
    """The same messages through a bare mcap writer (no ROS, no subscription)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with (bag / "bench_0.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        msgs = [(ch.id, m.log_time, m.publish_time, m.data) for _, ch, m in reader.iter_messages()]
    out = tmp / "baseline.mcap"
    t0 = time.process_time()
    with out.open("wb") as f:
        w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="bench baseline")
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        chan = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
                for cid, c in summary.channels.items()}
        for cid, log_time, pub_time, data in msgs:
            w.add_message(chan[cid], log_time, data, pub_time)
        w.finish()
    cpu = time.process_time() - t0
    size = out.stat().st_size
    return {"messages": len(msgs), "lost_total": 0, "cpu_share": cpu / sim_seconds,
            "bytes_per_sim_hour": size / sim_seconds * 3600.0, "file_bytes": size}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds recorded")
    args = ap.parse_args()
    env = private_ros_env()
    tmp = Path(tempfile.mkdtemp(prefix="cvt_bench_rec_"))
    rec = record(args.duration, env, tmp)
    base = baseline(tmp / "bench", rec["sim_seconds"], tmp)
    print(f"{rec['sim_seconds']:.1f} s at 1 kHz          recorder     plain mcap writer")
    print(f"  messages lost            {rec['lost_total']:10d}   {base['lost_total']:10d}   (target 0)")
    print(f"  CPU share of one core    {rec['cpu_share']:10.3f}   {base['cpu_share']:10.4f}")
    mb_rec, mb_base = rec["bytes_per_sim_hour"] / 1e6, base["bytes_per_sim_hour"] / 1e6
    print(f"  MB per simulated hour    {mb_rec:10.1f}   {mb_base:10.1f}")
    print(f"  lost per topic: {rec['lost']}")
    print(json.dumps({"recorder": rec, "baseline": base, "cpu_ratio": rec["cpu_share"] / base["cpu_share"],
                      "targets": {"lost_total": 0}, "targets_met": rec["lost_total"] == 0}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
