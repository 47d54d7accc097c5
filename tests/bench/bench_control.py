"""Tracking by strategy: threshold, optimal and predictive through the real nodes, in lockstep.

Each scenario runs plant (lockstep, 1 kHz samples), controller and setpoint
as separate processes, once per strategy, all with a 50 us minimum dwell,
each otherwise with its defaults
(threshold and optimal at the paper's fixed 20 Hz; predictive with its
adaptive period and the setpoint's preview). A monitor here reads every
/cvt/state sample and /cvt/cycle report and computes, from the first
commanded period on (period 0 runs before any command):

- RMS error: sqrt(mean (y - r(t))^2) over the 1 kHz samples, r the
  scenario's reference evaluated at each sample's stamp [N*m];
- L2 per period: the mean over periods of the exact ||y - T|| the plant
  reports (its command's reference) [N*m*s^0.5]; it grows as sqrt(period),
  so the RMS column is the fair one across periods of different lengths;
- efficiency: shaft work into the vehicle and load per energy drawn from
  the flywheel, over the clutch periods; regenerative efficiency likewise
  over the brake periods (see efficiencies());
- final flywheel speed and state of charge.

Scenarios: a standstill hold at 600 N*m against a 600 N*m load (the paper's
case), a launch from rest at 600 N*m on the road, a sine reference on the
road (400 + 200 sin(2 pi t) N*m), and the short urban drive cycle
(config/drive_cycle.yaml, scenarios/urban_short.csv). Target: predictive at
least 30 % lower RMS error than threshold on the moving scenarios, with no
worse efficiency.

    python tests/bench/bench_control.py [--only launch,sine] [--strategies threshold,predictive]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_realtime import private_ros_env, spin_for

STRATEGIES = ("threshold", "optimal", "predictive")
MOVING = ("launch", "sine", "drive_cycle")
# Every strategy under the same switch: a fast clutch cannot pulse for less. (The
# controller's default, 0, is the paper's ideal switch.)
MIN_DWELL = 5e-5  # [s]
STANDSTILL = 0.05  # [m]: a car that moved less did no work worth a ratio
RADIUS = 0.375  # [m], the paper's car


@dataclass(frozen=True)
class BenchScenario:
    name: str
    duration: float                 # simulated [s]
    setpoint_args: tuple[str, ...]  # the setpoint node's profile parameters
    params_files: tuple[str, ...]   # config files after cvt_sim.yaml
    overrides: tuple[str, ...] = ()  # -p NAME:=VALUE for every node


def scenarios(share: Path) -> list[BenchScenario]:
    cycle = share / "scenarios" / "urban_short.csv"
    return [
        BenchScenario("hold", 2.0, ("profile:=constant", "value:=600.0"), (), ("load_torque:=600.0",)),
        BenchScenario("launch", 2.0, ("profile:=constant", "value:=600.0"), ("road_load.yaml",)),
        BenchScenario("sine", 2.0, ("profile:=sine", "offset:=400.0", "amplitude:=200.0", "frequency:=1.0"),
                      ("road_load.yaml",)),
        BenchScenario("drive_cycle", 45.0, ("profile:=drive_cycle", f"file:={cycle}"), ("drive_cycle.yaml",)),
    ]


@dataclass
class Collected:
    stamps: list[float] = field(default_factory=list)
    torque: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)  # vehicle [m/s]
    soc: list[float] = field(default_factory=list)
    states: list[Any] = field(default_factory=list)
    cycles: list[Any] = field(default_factory=list)
    end: float = -math.inf  # stamp of states[-1] [s]


def reference_of(sc: BenchScenario, share: Path) -> Any:
    """The scenario's reference r(t) [N*m], computed as the setpoint node computes it."""
    from cvt_sim.model import load_config
    from cvt_sim.nodes.setpoint import make_profile

    params = load_config(share / "config" / "cvt_sim.yaml")
    for f in sc.params_files:
        params = params.replace(**_section(share / "config" / f))
    for o in sc.overrides:
        k, v = o.split(":=")
        params = params.replace(**{k: float(v)})
    a = dict(s.split(":=", 1) for s in sc.setpoint_args)
    num = lambda k, d=0.0: float(a.get(k, d))
    return make_profile(a["profile"], value=num("value"), offset=num("offset"), amplitude=num("amplitude"),
                        frequency=num("frequency"), file=a.get("file", ""), params=params)


def _section(path: Path) -> dict[str, float]:
    import yaml

    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    return {k: float(v) for k, v in doc["/**"]["ros__parameters"].items()}


def run_one(sc: BenchScenario, strategy: str, share: Path, env: dict[str, str], logs: Path) -> dict[str, Any]:
    from rclpy.node import Node

    from cvt_sim.nodes.qos import LATEST_QOS, LOCKSTEP_STREAM_QOS
    from cvt_sim.nodes.ready import ReadyMarker
    from cvt_sim.procs import node_command, start, stop
    from cvt_sim_interfaces.msg import CycleReport, PlantState, TorquePreview

    files: list[str] = []
    for f in ("cvt_sim.yaml", *sc.params_files):
        files += ["--params-file", str(share / "config" / f)]
    over: list[str] = []
    for o in sc.overrides:
        over += ["-p", o]
    sim = ["-p", "use_sim_time:=true"]
    data = Collected()
    node = Node(f"bench_control_{sc.name}_{strategy}")

    def on_state(m: Any) -> None:
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        data.stamps.append(t)
        data.torque.append(m.spring_torque)
        data.speed.append(m.vehicle_speed)
        data.soc.append(m.flywheel_state_of_charge)
        # The first state and the last one inside the scenario (the plant runs on
        # while the nodes are being stopped).
        if not data.states:
            data.states.append(m)
        if t <= sc.duration and t >= data.end:
            data.states[1:] = [m]
            data.end = t

    subs = [node.create_subscription(PlantState, "/cvt/state", on_state, LOCKSTEP_STREAM_QOS),
            node.create_subscription(CycleReport, "/cvt/cycle", data.cycles.append, LOCKSTEP_STREAM_QOS)]
    ReadyMarker(node, lambda: subs)  # the lockstep plant waits until this monitor is matched
    tag = f"{sc.name}_{strategy}"
    procs = [
        start([*node_command("setpoint"), "--ros-args", *files, *over, *sim,
               *[x for s in sc.setpoint_args for x in ("-p", s)], "-p", "publish_rate_hz:=100.0",
               # Profile time 0 is simulated time 0, and the controller has the first
               # value before the plant's first sample (no start-up race).
               "-p", "start_with_plant:=false"],
              logs / f"{tag}_setpoint.log", env),
        start([*node_command("controller"), "--ros-args", *files, *over, *sim, "-p", f"strategy:={strategy}",
               "-p", f"min_dwell:={MIN_DWELL}"],
              logs / f"{tag}_controller.log", env),
    ]
    # The plant starts once the setpoint's preview is out (its start-up takes a
    # varying second or two): a fixed wait sometimes left the controller without
    # it for the first period, and the run then started a period late.
    previews: list[Any] = []
    node.create_subscription(TorquePreview, "/cvt/torque_preview", previews.append, LATEST_QOS)
    waited = time.monotonic()
    while not previews and time.monotonic() - waited < 30.0:
        spin_for(node, 0.1)
    spin_for(node, 0.5)  # the controller's copy, a steady-clock repeat later
    procs.append(start([*node_command("plant"), "--ros-args", *files, *over, "-p", "clock_mode:=lockstep",
                        "-p", "publish_rate_hz:=1000.0", "-p", "lockstep_min_subscribers:=2",  # controller, monitor
                        # ...and the setpoint node, which reads no state: until it has
                        # matched /clock its previews stop at simulated time 1.1 s.
                        "-p", "lockstep_min_clock_subscribers:=2"],  # controller, setpoint
                       logs / f"{tag}_plant.log", env))
    wall0 = time.monotonic()
    limit = 60.0 + 20.0 * sc.duration
    try:
        while (not data.stamps or data.stamps[-1] < sc.duration) and time.monotonic() - wall0 < limit:
            spin_for(node, 0.2)
    finally:
        wall = time.monotonic() - wall0
        codes = stop(procs)
        spin_for(node, 0.3)
        node.destroy_node()
    if not data.stamps or data.stamps[-1] < sc.duration:
        raise SystemExit(f"{tag}: reached {data.stamps[-1] if data.stamps else 0:.2f} of {sc.duration} s "
                         f"in {wall:.0f} s; logs in {logs}")
    ref = reference_of(sc, share)
    runs[(sc.name, strategy)] = data
    return figures(sc, strategy, data, ref, wall, codes, logs / f"{tag}_controller.log")


runs: dict[tuple[str, str], Collected] = {}  # kept for the plot


def plot_drive_cycle(share: Path, path: Path) -> None:
    """Torque against demand, speed against the trace and state of charge, per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cvt_sim.model.drivecycle import load_speed_trace

    sc = next(s for s in scenarios(share) if s.name == "drive_cycle")
    ref = reference_of(sc, share)
    trace = load_speed_trace(share / "scenarios" / "urban_short.csv")
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    tt = np.linspace(0.0, sc.duration, 2000)
    ax[0].plot(tt, [ref(float(x)) for x in tt], "k", lw=1.5, label="demand")
    ax[1].plot(trace.time, trace.speed, "k", lw=1.5, label="trace")
    for strategy in STRATEGIES:
        d = runs.get(("drive_cycle", strategy))
        if d is None:
            continue
        o = np.argsort(d.stamps, kind="stable")
        t = np.array(d.stamps)[o]
        m = t <= sc.duration
        ax[0].plot(t[m], np.array(d.torque)[o][m], lw=0.6, alpha=0.8, label=strategy)
        ax[1].plot(t[m], np.array(d.speed)[o][m], lw=1.0, label=strategy)
        ax[2].plot(t[m], np.array(d.soc)[o][m], lw=1.0, label=strategy)
    ax[0].set_ylabel("spring torque [N*m]")
    ax[1].set_ylabel("vehicle speed [m/s]")
    ax[2].set_ylabel("flywheel state of charge [-]")
    ax[2].set_xlabel("simulated time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle("Short urban cycle, lockstep: threshold and optimal at 20 Hz, predictive adaptive")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figures(sc: BenchScenario, strategy: str, data: Collected, ref: Any, wall: float, codes: list[int],
            controller_log: Path) -> dict[str, Any]:
    t = np.array(data.stamps)
    y = np.array(data.torque)
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    cycles = sorted(data.cycles, key=lambda c: c.period_index)
    # From the first period that ran a command (before it the controller had no
    # setpoint yet: in lockstep the plant's first sample and the setpoint race).
    driven = [c for c in cycles if c.actuator != 0]
    start = driven[0].period_start if driven else math.inf
    keep = (t >= start) & (t < sc.duration)
    r = np.array([ref(float(x)) for x in t[keep]])
    rms = float(np.sqrt(np.mean((y[keep] - r) ** 2)))
    used = [c for c in cycles if start <= c.period_start < sc.duration]
    l2 = float(np.mean([c.tracking_error for c in used])) if used else math.nan
    last = data.states[-1]
    eff, regen = efficiencies(used)
    first = data.states[0]
    if abs(last.output_angle - first.output_angle) * RADIUS < STANDSTILL:
        eff = regen = math.nan  # a hold at a standstill does no work: efficiency has no meaning
    solve = math.nan
    for line in controller_log.read_text(errors="replace").splitlines():
        if "worst solve" in line:
            solve = float(line.rsplit("worst solve", 1)[1].split("ms")[0]) / 1e3
    periods = [c.period for c in used]
    return {"scenario": sc.name, "strategy": strategy, "rms_error_Nm": rms, "l2_per_period": l2,
            "efficiency": eff, "regen_efficiency": regen, "final_flywheel_speed": float(last.flywheel_speed),
            "final_state_of_charge": float(last.flywheel_state_of_charge), "periods": len(used),
            "period_min_s": min(periods, default=math.nan), "period_max_s": max(periods, default=math.nan),
            "worst_solve_s": solve, "wall_s": wall, "exit_codes": codes}


def efficiencies(cycles: list[Any]) -> tuple[float, float]:
    """(drive, regenerative) efficiency from the plant's exact per-period energy figures.

    Per period the shaft work into the output (vehicle and load) is what the
    flywheel and input gave less what the spring kept and the damper lost:
    W = -dE_flywheel + W_in - dE_spring - E_damper. Drive: sum of W over
    clutch periods per energy drawn from the flywheel in them. Regenerative:
    energy the flywheel gained in brake periods per work taken from the
    output in them. Either is n/a without such periods. (A whole-run ratio
    would count a car left to coast, its energy spent on the road, as useful.)
    """
    def work(c: Any) -> float:
        return -c.flywheel_energy_change + c.input_work - c.spring_energy_change - c.dissipated

    drive = [c for c in cycles if c.actuator == 1]
    brake = [c for c in cycles if c.actuator == 2]
    drawn = sum(-c.flywheel_energy_change + c.input_work for c in drive)
    taken = sum(-work(c) for c in brake)
    gained = sum(c.flywheel_energy_change - c.input_work for c in brake)
    eff = sum(work(c) for c in drive) / drawn if drawn > 1e-6 else math.nan
    regen = gained / taken if taken > 1e-6 else math.nan
    return eff, regen


def table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Adds ratios to the same scenario's threshold row and prints the table."""
    base = {r["scenario"]: r for r in rows if r["strategy"] == "threshold"}
    print(f"{'scenario':>12} {'strategy':>10} {'RMS err':>8} {'ratio':>6} {'L2/period':>9} {'ratio':>6} "
          f"{'efficiency':>10} {'ratio':>6} {'regen':>7} {'final w1':>8} {'SoC':>5} {'periods [ms]':>12} "
          f"{'worst solve':>11}")
    for r in rows:
        b = base.get(r["scenario"])
        ratio = lambda k, b=b, r=r: (r[k] / b[k]) if b and b[k] and math.isfinite(b[k]) else math.nan
        r["rms_ratio"], r["l2_ratio"], r["efficiency_ratio"] = ratio("rms_error_Nm"), ratio("l2_per_period"), \
            ratio("efficiency")
        eff = f"{r['efficiency'] * 100:9.3f}%" if math.isfinite(r["efficiency"]) else f"{'n/a':>10}"
        print(f"{r['scenario']:>12} {r['strategy']:>10} {r['rms_error_Nm']:8.1f} {r['rms_ratio']:6.2f} "
              f"{r['l2_per_period']:9.2f} {r['l2_ratio']:6.2f} {eff} {r['efficiency_ratio']:6.2f} "
              f"{_pct(r['regen_efficiency'])} "
              f"{r['final_flywheel_speed']:8.1f} {r['final_state_of_charge']:5.2f} "
              f"{r['period_min_s'] * 1e3:5.0f}-{r['period_max_s'] * 1e3:<6.0f} {r['worst_solve_s'] * 1e3:8.1f} ms")
    return rows


def _pct(x: float) -> str:
    """A percentage; 'loss' where the flywheel lost energy while braking (see the README)."""
    if not math.isfinite(x):
        return f"{'n/a':>7}"
    return f"{x * 100:6.2f}%" if x >= 0.0 else f"{'loss':>7}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated scenarios (default: all)")
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--log-dir", default="", help="node logs (default: a temporary directory)")
    ap.add_argument("--plot", default="out/bench_control/drive_cycle.png",
                    help="the drive-cycle figure (when that scenario runs); '' for none")
    args = ap.parse_args()
    import rclpy
    from ament_index_python.packages import get_package_share_directory
    from calibrate import calibration, describe, run_steal
    from scratch import scratch_dir

    cal = calibration()
    print(describe(cal), flush=True)
    env = private_ros_env()
    share = Path(get_package_share_directory("cvt_sim"))
    logs = Path(args.log_dir) if args.log_dir else scratch_dir("bench_control_")
    logs.mkdir(parents=True, exist_ok=True)
    chosen = [s for s in scenarios(share) if not args.only or s.name in args.only.split(",")]
    strategies = [s for s in args.strategies.split(",") if s]
    rclpy.init()
    rows = []
    try:
        total, done = len(chosen) * len(strategies), 0
        for sc in chosen:
            for st in strategies:
                print(f"# [{done + 1}/{total}] {sc.name} {st} ...", flush=True)
                rows.append(run_one(sc, st, share, env, logs))
                done += 1
                print(f"# {sc.name} {st}: RMS {rows[-1]['rms_error_Nm']:.1f} N*m in {rows[-1]['wall_s']:.0f} s wall",
                      flush=True)
    finally:
        rclpy.try_shutdown()
    table(rows)
    if args.plot and any(k[0] == "drive_cycle" for k in runs):
        plot_drive_cycle(share, Path(args.plot))
        print(f"# drive-cycle figure: {args.plot}")
    pred = {r["scenario"]: r for r in rows if r["strategy"] == "predictive"}
    # Judged only when every moving scenario ran with both strategies (else null).
    met = all(pred[s]["rms_ratio"] <= 0.7 and not pred[s]["efficiency_ratio"] < 0.999 for s in MOVING) \
        if all(s in pred for s in MOVING) and "threshold" in strategies else None
    # Strict JSON: figures that do not apply (n/a) are null, not NaN.
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "rows": clean, "moving": list(MOVING), "target_met": met},
                     allow_nan=False))
    return 0


if __name__ == "__main__":
    from scratch import finish

    sys.exit(finish(main()))
