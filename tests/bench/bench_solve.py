"""Solve time against the period, per strategy, with the plant at 1 kHz on the same machine; real time against lockstep.

For each strategy the demo (cvt_sim.demo: plant at 1 kHz, controller,
setpoint node, this process's monitor; not recorded) runs in real time and
then in lockstep. The controller logs, at exit, each solve's wall time as a
share of the period it decided (p50, p99, max), and the solve's CPU time
alone (the wall time less what it waited for a CPU); the demo's summary gives
each phase's RMS tracking error. Targets (issue 12, on the machine of
docs/benchmarks.md): in real time, predictive's p99 at most 25 % of its
period at the 10 ms minimum, threshold's and optimal's at most 5 %; the
real-time RMS error of the scenario's judged phase (the steps' launch, or
the whole drive cycle) within 25 % of lockstep's. In real time it also
reports the controller's answers (sample instant to command, p99) and how
many periods its solve guard lengthened, from the controller's exit log.

    python tests/bench/bench_solve.py [--scenario steps|drive-cycle] [--duration S]
                                      [--strategies threshold,optimal,predictive]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibrate import calibration, describe, run_steal
from scratch import finish, scratch_dir

from cvt_sim.demo import DRIVE_PHASE, PHASES

SHARE_TARGET = {"threshold": 0.05, "optimal": 0.05, "predictive": 0.25}
RMS_TOLERANCE = 0.25  # real-time RMS of the judged phase within this fraction of lockstep's
# The phase each scenario is judged on: the steps' launch, the drive cycle's one phase.
JUDGED = {"steps": PHASES[0][0], "drive-cycle": DRIVE_PHASE}


def run_demo(strategy: str, clock: str, duration: float | None, tmp: Path, scenario: str = "steps") -> dict[str, Any]:
    logs = tmp / f"{strategy}_{clock}"
    length = [] if duration is None else ["--duration", str(duration)]
    cmd = [sys.executable, "-m", "cvt_sim.demo", "--scenario", scenario, "--strategy", strategy, "--clock", clock,
           *length, "--json", "--no-record", "--log-dir", str(logs)]
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # a domain of its own, as the demo picks
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60 * (duration or 60.0) + 300, env=env)
    if not r.stdout.strip():
        raise SystemExit(f"{strategy} {clock}: demo failed ({r.returncode}): {r.stderr[-2000:]}")
    summary = dict(json.loads(r.stdout.strip().splitlines()[-1]))
    log = (logs / "controller.log").read_text(errors="replace")
    m = re.search(r"solve time per period: p50 ([\d.]+), p99 ([\d.]+), max ([\d.]+)", log)
    cpu = re.search(r"solve CPU time per period: p50 ([\d.]+), p99 ([\d.]+)", log)
    periods = re.search(r"adaptive period \[([\d.e-]+), ([\d.e-]+)\]|period ([\d.e-]+) s", log)
    # Real time: the answers from the sample's instant, and how often the guard lengthened a period.
    ans = re.search(r"answers from the sample's instant: p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; "
                    r"the solve guard lengthened (\d+) of (\d+) periods", log)
    horizon = re.search(r"horizon (\d+) at the end", log)
    judged = next((p for p in summary["phases"] if p["phase"] == JUDGED[scenario]), {})
    periods_run = sum(int(p["periods"]) for p in summary["phases"])
    return {"strategy": strategy, "clock": clock, "exit_codes": summary["exit_codes"],
            "share_p50": float(m.group(1)) if m else None, "share_p99": float(m.group(2)) if m else None,
            "share_max": float(m.group(3)) if m else None,
            # The solve's CPU time alone: the wall time less what the controller waited for a CPU.
            "cpu_share_p50": float(cpu.group(1)) if cpu else None,
            "cpu_share_p99": float(cpu.group(2)) if cpu else None,
            # The run's own periods (the phases'): the monitor also receives some past its end.
            "periods": periods_run,
            "period_setting": periods.group(0) if periods else None,
            "mean_period_s": summary["duration"] / max(periods_run, 1),
            "judged_phase": JUDGED[scenario], "judged_rms": judged.get("rms_torque_error"),
            "rms": {p["phase"]: p.get("rms_torque_error") for p in summary["phases"]},
            "late_commands": summary["timing"].get("late_commands"),
            "overruns": summary["timing"].get("overruns"),
            "answer_ms": {"p50": float(ans.group(1)), "p99": float(ans.group(2)), "max": float(ans.group(3))}
            if ans else None,
            "guard_lengthened": int(ans.group(4)) if ans else None,
            "horizon_at_end": int(horizon.group(1)) if horizon else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--scenario", choices=sorted(JUDGED), default="steps", help="the demo's scenario")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds per run (default the demo's: 12, the drive cycle 45)")
    ap.add_argument("--strategies", default="threshold,optimal,predictive")
    args = ap.parse_args()
    cal = calibration()
    print(describe(cal), flush=True)
    tmp = scratch_dir("cvt_bench_solve_")
    rows = []
    length = "the demo's length" if args.duration is None else f"{args.duration:g} s"
    for strategy in args.strategies.split(","):
        for clock in ("realtime", "lockstep"):
            print(f"{strategy}, {clock}: {args.scenario}, {length} ...", flush=True)
            rows.append(run_demo(strategy, clock, args.duration, tmp, args.scenario))
    print(f"{'strategy':>11} {'clock':>9} {'solve/period p50':>17} {'p99':>7} {'max':>7} {'CPU p50':>8} "
          f"{'CPU p99':>8} {'periods':>8} "
          f"{'mean period':>12} {JUDGED[args.scenario] + ' RMS':>16} {'late cmds':>10} {'answer p99':>11} "
          f"{'guard held':>11}")
    for r in rows:
        share = ("{:17.3f} {:7.3f} {:7.3f}".format(r["share_p50"], r["share_p99"], r["share_max"])
                 if r["share_p50"] is not None else f"{'n/a':>17} {'':>7} {'':>7}")
        share += (" {:8.3f} {:8.3f}".format(r["cpu_share_p50"], r["cpu_share_p99"])
                  if r["cpu_share_p50"] is not None else f" {'n/a':>8} {'':>8}")
        guard = (f"{r['answer_ms']['p99']:8.2f} ms {r['guard_lengthened']:11d}" if r["answer_ms"]
                 else f"{'-':>11} {'-':>11}")  # lockstep has no guard
        print(f"{r['strategy']:>11} {r['clock']:>9} {share} {r['periods']:8d} {r['mean_period_s'] * 1e3:10.1f} ms "
              f"{r['judged_rms'] or float('nan'):16.1f} {r['late_commands']!s:>10} {guard}")
    targets = {}
    for strategy in args.strategies.split(","):
        rt = next(r for r in rows if r["strategy"] == strategy and r["clock"] == "realtime")
        ls = next(r for r in rows if r["strategy"] == strategy and r["clock"] == "lockstep")
        targets[f"{strategy}_share_p99"] = rt["share_p99"] is not None and rt["share_p99"] <= SHARE_TARGET[strategy]
        targets[f"{strategy}_rms_rt_vs_lockstep"] = (
            rt["judged_rms"] is not None and ls["judged_rms"] is not None
            and rt["judged_rms"] <= (1.0 + RMS_TOLERANCE) * ls["judged_rms"])
        ratio = (rt["judged_rms"] / ls["judged_rms"]) if rt["judged_rms"] and ls["judged_rms"] else float("nan")
        print(f"{strategy}: real-time solve p99 {rt['share_p99']} of the period (target <= "
              f"{SHARE_TARGET[strategy]:g}; its CPU time alone {rt['cpu_share_p99']}); "
              f"{JUDGED[args.scenario]} RMS real time / lockstep {ratio:.2f} "
              f"(target <= {1 + RMS_TOLERANCE:g})")
    ok = all(all(c == 0 for c in r["exit_codes"].values()) for r in rows)
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "scenario": args.scenario, "rows": rows, "targets": targets,
                      "exit_codes_ok": ok}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(finish(main()))
