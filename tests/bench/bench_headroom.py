"""Headroom: the demo's real-time loop on one core beside a CPU hog, against the same loop unconfined.

The demo's loop (plant at 1 kHz in real time, controller, setpoint node and
recorder, as processes; the threshold rule at the fixed 50 ms period on the
paper's machine, so that it measures the data path, not the controller's
compute or its 10 ms adaptive periods, which bench_solve measures) runs for
--duration simulated seconds twice in the same session:

- unconfined, on every core;
- with every process confined to core 0 (``taskset -c 0``) and a CPU hog (a
  busy Python loop at ordinary priority) on that core.

Targets (the confined run): 0 messages lost (counted by the recorder from
sequence numbers), 0 late commands, drift of simulated time against the wall
clock < 2 ms, and every phase's RMS tracking error within 2 % of the
unconfined run's.

    python tests/bench/bench_headroom.py [--duration 60]

Prints a machine calibration figure first and its figures as one JSON line last.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibrate import calibration, describe, run_steal
from scratch import finish, scratch_dir


def demo(duration: float, tmp: Path, name: str, *, confined: bool) -> dict[str, Any]:
    # The data path's headroom: the paper's rule on the paper's machine, whose controller costs
    # next to nothing (the controller's own compute is bench_solve's).
    cmd = [sys.executable, "-m", "cvt_sim.demo", "--duration", str(duration), "--json", "--strategy", "threshold",
           "--machine", "paper", "--period-mode", "fixed",
           "--log-dir", str(tmp / name / "logs"), "--bag-dir", str(tmp / name / "bags")]
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    hog = None
    if confined:
        cmd = ["taskset", "-c", "0", *cmd]
        hog = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"])
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30 * duration + 300, env=env)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    if r.returncode not in (0, 1) or not r.stdout.strip():
        raise SystemExit(f"{name}: demo failed ({r.returncode}): {r.stderr[-2000:]}")
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


def figures(s: dict[str, Any]) -> dict[str, Any]:
    t = s["timing"]
    lost = s.get("analysis", {}).get("losses", {})
    return {"lost": lost.get("total"), "late_commands": t.get("late_commands"), "overruns": t.get("overruns"),
            "drift_s": t.get("drift_s"), "watchdog_trips": t.get("watchdog_trips"),
            "rms_error": {p["phase"]: p.get("rms_torque_error") for p in s["phases"]},
            "exit_codes": s["exit_codes"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds per run")
    args = ap.parse_args()
    cal = calibration()
    print(describe(cal), flush=True)
    tmp = scratch_dir("cvt_bench_headroom_")
    print(f"unconfined: {args.duration:g} s ...", flush=True)
    free = figures(demo(args.duration, tmp, "free", confined=False))
    print(f"one core beside a CPU hog: {args.duration:g} s ...", flush=True)
    starved = figures(demo(args.duration, tmp, "starved", confined=True))
    rel = {k: abs(starved["rms_error"][k] - v) / v for k, v in free["rms_error"].items() if v}
    checks = {"lost": starved["lost"] == 0, "late_commands": starved["late_commands"] == 0,
              "drift": abs(starved["drift_s"]) < 2e-3, "tracking": all(x <= 0.02 for x in rel.values())}
    for name, f in (("unconfined", free), ("one core + hog", starved)):
        print(f"{name:>16}: lost {f['lost']}, late commands {f['late_commands']}, overruns {f['overruns']}, "
              f"watchdog trips {f['watchdog_trips']}, drift {f['drift_s'] * 1e3:.3f} ms, RMS error "
              + ", ".join(f"{k} {v:.2f}" for k, v in f["rms_error"].items()) + f"; exit codes {f['exit_codes']}")
    print("RMS error, confined against unconfined: " + ", ".join(f"{k} {v:+.2%}" for k, v in rel.items())
          + " (target within 2 %)")
    print(f"targets met: {all(checks.values())} {checks}")
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "unconfined": free, "confined": starved, "rms_rel_diff": rel,
                      "checks": checks, "targets_met": all(checks.values())}))
    return 0


if __name__ == "__main__":
    sys.exit(finish(main()))
