"""The default closed-loop run: plant, controller and setpoint as separate processes.

Scenario ``steps`` (the default; times as fractions of ``--duration``): a
launch from rest at +600 N*m against a 100 N*m load (0-40 %), a hold at the
load torque, so at constant speed (40-65 %), then regenerative braking at
-400 N*m. Scenario ``drive-cycle``: the paper's car on the road
(config/drive_cycle.yaml) following the urban speed trace
(scenarios/urban_short.csv, 45 s), the torque it demands as the setpoint. A
monitor node here collects the plant's period reports and samples and
prints, per phase, the tracking error, the energy moved, the efficiency and
the timing. Stops on its own or on Ctrl-C, and always stops the nodes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from .health import status_name
from .procs import STOP_BOUND, node_command, start, stop

PHASES = (("launch", 0.0, 0.40, 600.0), ("hold", 0.40, 0.65, 100.0), ("regenerative braking", 0.65, 1.0, -400.0))
DEMO_LOAD = 100.0
SCENARIOS = ("steps", "drive-cycle")


def phase_setpoint(t: float, duration: float) -> float:
    """The steps scenario's setpoint [N*m] at t [s] of a run of ``duration`` [s]: each phase's from
    its start on (the setpoint node's steps profile), the last one's past the end."""
    return next((v for _, a, b, v in PHASES if a * duration <= t < b * duration), PHASES[-1][3])
# The drive cycle: a speed trace and the machine that follows it, files of the package's share directory.
DRIVE_TRACE = "scenarios/urban_short.csv"
DRIVE_CONFIG = "config/drive_cycle.yaml"
DRIVE_DURATION = 45.0  # [s], the trace's length
DRIVE_PHASE = "drive cycle"
TRACKING_SHARE = 0.10  # a phase tracks within 10 % RMS of |setpoint| ...
RIPPLE_MARGIN = 1.5    # ... or within 1.5 times the ripple floor where that is higher (see ripple_floor)
POLL_INTERVAL = 0.01   # the monitor takes what its readers hold this often [s]
# A real-time phase that misses its bound is put down to the controller's speed where the solve
# guard lengthened at least this share of the periods (the periods then run long, the ripple too).
GUARD_NOTE = 0.25


@dataclass(frozen=True)
class Machine:
    """A machine the demo can run: model parameters over the defaults, and what to say about it."""

    overrides: dict[str, float]
    about: str


MACHINES = {
    # The drive-cycle spring (config/drive_cycle.yaml): the flywheel keeps its charge through the run.
    "light-damping": Machine({"damping_rate": 0.9162},
                             "the paper's car, flywheel and spring, with the spring's own damping (ratio 0.001, "
                             "config/drive_cycle.yaml) in place of the paper's damper"),
    "paper": Machine({}, "the paper's machine (Table 1). Its damper (ratio 0.06) sits across the spring: while the "
                         "clutch slips at the flywheel's speed it dissipates most of what each pulse moves "
                         "(about b*omega1*omega3), so the launch drains the flywheel within seconds and the later "
                         "phases get little torque"),
}
# The drive-cycle scenario's machine (its parameters come from DRIVE_CONFIG, not overrides).
DRIVE_MACHINE = Machine({}, f"the paper's car on the road (rolling resistance and drag) with the light-damping "
                            f"spring ({DRIVE_CONFIG})")


@dataclass
class Collected:
    cycles: list[Any] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)  # when this monitor's reader received each [s, system clock]
    lags: list[float] = field(default_factory=list)  # DDS source time less stamp [s]: its drift is the plant's
    output_speeds: dict[int, float] = field(default_factory=dict)  # omega3 [rad/s] at each period's first sample
    last_state: Any = None
    controller: dict[str, str] = field(default_factory=dict)  # the controller's last /diagnostics values


def ripple_floor(reports: list[Any], output_speeds: dict[int, float], spring_rate: float,
                 shortest_period: float) -> float:
    """About the least RMS error [N*m] one switching per period allows: a sawtooth of slope k*omega3.

    With the switches off and the ratchet holding the spring input (driving),
    or with the brake on (braking), the spring's output end moves at omega3,
    so the spring torque changes at k*omega3 whatever the controller does; one
    pulse per period T can at best reset it once, and a sawtooth of height
    k*omega3*T has an RMS of k*omega3*T/sqrt(12) about its mean. T is the
    shortest period the controller may choose (not the one it chose: a
    controller too slow for short periods does not earn a looser bound).
    """
    terms = [(spring_rate * abs(output_speeds[c.period_index]) * shortest_period) ** 2 * c.period
             for c in reports if c.period_index in output_speeds]
    seconds = sum(c.period for c in reports if c.period_index in output_speeds)
    return math.sqrt(sum(terms) / seconds / 12.0) if seconds > 0 else math.nan


def tracking_bound(setpoint: float, floor: float) -> float:
    """A phase tracks when its RMS error is within this [N*m]: 10 % of |setpoint|, or, where the machine's
    ripple floor is above that, RIPPLE_MARGIN times the floor."""
    return max(TRACKING_SHARE * abs(setpoint), RIPPLE_MARGIN * floor if math.isfinite(floor) else 0.0)


def shortest_period(period_mode: str) -> float:
    """The shortest PWM period [s] the demo's controller may choose in ``period_mode``."""
    from .model.params import Parameters
    from .model.switching import AdaptivePeriod

    return float(Parameters().pwm_period if period_mode == "fixed" else AdaptivePeriod().min_period)


def scenario_phases(data: Collected, duration: float, scenario: str) -> list[tuple[str, list[Any], float]]:
    """(name, period reports, setpoint [N*m]) of each phase. Steps: a period belongs to the phase
    whose setpoint its command aimed at. The drive cycle is one phase; its setpoint is the RMS of
    the periods' references, weighted by their lengths."""
    if scenario == "drive-cycle":
        reps = [c for c in data.cycles if c.period_start < duration]
        seconds = sum(c.period for c in reps)
        rms = math.sqrt(sum(c.torque_reference ** 2 * c.period for c in reps) / seconds) if seconds > 0 else 0.0
        return [(DRIVE_PHASE, reps, rms)]
    return [(name, [c for c in data.cycles if c.torque_reference == ref and c.period_start < duration], ref)
            for name, _a, _b, ref in PHASES]


def summarize(data: Collected, duration: float, realtime: bool = True, spring_rate: float | None = None,
              period_mode: str = "adaptive", scenario: str = "steps") -> dict[str, Any]:
    from .bag.analyze import phase_figures
    from .model.params import Parameters

    k = Parameters().spring_rate if spring_rate is None else spring_rate
    shortest = shortest_period(period_mode)
    phases = []
    for name, reps, ref in scenario_phases(data, duration, scenario):
        if not reps:
            phases.append({"phase": name, "periods": 0})
            continue
        figures = phase_figures(reps)
        floor = ripple_floor(reps, data.output_speeds, k, shortest)
        bound = tracking_bound(ref, floor)
        phases.append({"phase": name, "setpoint": ref, **figures, "ripple_floor": floor, "bound": bound,
                       "tracks": bool(figures["rms_torque_error"] <= bound)})
    timing: dict[str, Any] = {}
    if len(data.stamps) > 2:
        ds = [b - a for a, b in zip(data.stamps, data.stamps[1:], strict=False)]
        mean_step = sum(ds) / len(ds)
        da = sorted(abs(b - a - mean_step) for a, b in zip(data.arrivals, data.arrivals[1:], strict=False))
        span = data.stamps[-1] - data.stamps[0]
        step = min(ds)
        wall = data.arrivals[-1] - data.arrivals[0]
        timing = {
            "samples": len(data.stamps), "rate_hz": (len(data.stamps) - 1) / span if span > 0 else float("nan"),
            # Samples on the plant's grid that this monitor did not receive (it fell behind).
            "samples_missed": max(round(span / step) + 1 - len(data.stamps), 0) if step > 0 else 0,
            "sim_s_per_wall_s": span / wall if wall > 0 else float("nan"),
            "stamp_step_min_s": min(ds), "stamp_step_max_s": max(ds),
            "arrival_jitter_p50_s": da[len(da) // 2], "arrival_jitter_p99_s": da[int(0.99 * (len(da) - 1))],
        }
        if realtime:  # lockstep's simulated time is not paced to the wall clock
            n = max(1, min(1000, len(data.lags) // 4))
            lags = sorted(data.lags[:n]), sorted(data.lags[-n:])
            timing["drift_s"] = lags[1][len(lags[1]) // 2] - lags[0][len(lags[0]) // 2]
    st = data.last_state
    if st is not None:
        timing["flywheel_state_of_charge_end"] = float(st["flywheel_state_of_charge"])
        timing.update({"overruns": int(st["overruns"]), "late_commands": int(st["late_commands"]),
                       "watchdog_trips": int(st["watchdog_trips"]), "energy_residual_J": float(st["energy_residual"])})
    out: dict[str, Any] = {"duration": duration, "phases": phases, "timing": timing, "cycles": len(data.cycles)}
    c = data.controller
    if realtime and "guard_held" in c and "solves" in c:
        out["controller"] = {"guard_held": int(c["guard_held"]), "solves": int(c["solves"])}
    return out


def print_summary(s: dict[str, Any]) -> None:
    from .bag.analyze import format_efficiency

    print(f"cvt_sim demo: {s['duration']:.1f} s, {s['cycles']} periods, {s.get('strategy')} strategy, "
          f"{s.get('period_mode')} period")
    if "machine" in s:
        machine = DRIVE_MACHINE if s["machine"] == "drive-cycle" else MACHINES[s["machine"]]
        print(f"machine: {s['machine']}: {machine.about}")
    if s.get("scenario") == "drive-cycle":
        print(f"scenario: the drive cycle ({DRIVE_TRACE}); its setpoint below is the RMS of the torque demanded")
    print(f"{'phase':>22} {'setpoint':>9} {'periods':>7} {'mean err':>9} {'RMS err':>9} {'floor':>7} {'bound':>7} "
          f"{'tracks':>6} {'vehicle J':>11} {'flywheel dJ':>12} {'damper J':>11} {'eff.':>8}")
    for p in s["phases"]:
        if not p["periods"]:
            print(f"{p['phase']:>22}   (no periods)")
            continue
        print(f"{p['phase']:>22} {p['setpoint']:9.1f} {p['periods']:7d} {p['mean_torque_error']:9.2f} "
              f"{p['rms_torque_error']:9.2f} {p['ripple_floor']:7.1f} {p['bound']:7.1f} "
              f"{'yes' if p['tracks'] else 'NO':>6} {p['work_into_vehicle_J']:11.1f} "
              f"{p['flywheel_energy_change_J']:12.1f} {p['dissipated_J']:11.1f} "
              f"{format_efficiency(p['efficiency']):>8}")
    print(f"  (N*m, J; floor: about the least RMS error one switching per shortest period T allows, "
          "k*omega3*T/sqrt(12); a phase\n"
          f"   tracks within {TRACKING_SHARE:.0%} of |setpoint| or {RIPPLE_MARGIN:g} x its floor, whichever is more; "
          "vehicle J: work of\n"
          "   spring and damper on the output shaft; eff.: driving, vehicle J per energy drawn from flywheel and\n"
          "   spring; braking, energy recovered per energy taken, 'net loss' when flywheel and spring lost energy.)")
    t = s["timing"]
    if "flywheel_state_of_charge_end" in t:
        print(f"flywheel: {t['flywheel_state_of_charge_end']:.0%} charged at the end")
    if t:
        pace = (f"{t.get('sim_s_per_wall_s', float('nan')):.2f} simulated s per wall s"
                if s.get("clock") == "lockstep" else f"{t.get('rate_hz', float('nan')):.3f} Hz")
        print(f"timing: {t.get('samples', 0)} samples ({t.get('samples_missed', 0)} missed by this monitor), "
              f"{pace}; arrival jitter "
              f"p50 {t.get('arrival_jitter_p50_s', float('nan')) * 1e3:.3f} ms, p99 "
              f"{t.get('arrival_jitter_p99_s', float('nan')) * 1e3:.3f} ms; overruns {t.get('overruns')}, "
              f"late commands {t.get('late_commands')}, watchdog trips {t.get('watchdog_trips')}; "
              + (f"simulated time against the wall clock drifted {t['drift_s'] * 1e3:.3f} ms; "
                 if "drift_s" in t else "")
              + f"energy residual {t.get('energy_residual_J', float('nan')):.2e} J")
    g = s.get("controller")
    if g and g["solves"]:
        line = f"controller: its solve guard lengthened {g['guard_held']} of {g['solves']} periods (its last report)"
        if g["guard_held"] >= GUARD_NOTE * g["solves"] and not all(p.get("tracks", True) for p in s["phases"]):
            line += (":\n  its answers took too long for the shortest period on this machine, so the periods ran "
                     "long and the ripple with them;\n  `--clock lockstep` runs the same controller without deadlines")
        print(line)
    lost = s.get("analysis", {}).get("losses")
    if lost is not None and lost.get("counted"):
        none = ", ".join(lost["topics_without_messages"])
        print(f"recording: {lost['total']} messages lost" + (f" (and nothing on {none})" if none else ""))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="demo", description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--scenario", choices=SCENARIOS, default="steps",
                    help="steps (default): launch, hold, regenerative braking; drive-cycle: the car on the road "
                         f"following {DRIVE_TRACE} (its own machine, {DRIVE_CONFIG})")
    ap.add_argument("--duration", type=float, default=None,
                    help=f"simulated seconds (default 12; the drive cycle: {DRIVE_DURATION:g}, its trace)")
    ap.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    from .model.strategy import Strategy

    ap.add_argument("--strategy", choices=[m.value for m in Strategy], default="optimal",
                    help="the controller's strategy (default optimal: the paper's Optimization I each period; "
                         "threshold is the paper's rule, which tracks the launch but barely brakes)")
    ap.add_argument("--period-mode", choices=("adaptive", "fixed", "auto"), default="adaptive",
                    help="the controller's period_mode (default adaptive: 10-50 ms periods, shorter at speed; "
                         "fixed: pwm_period, 50 ms)")
    ap.add_argument("--machine", choices=sorted(MACHINES), default="light-damping",
                    help="light-damping (default): the paper's machine with a steel spring's own damping, whose "
                         "flywheel keeps its charge; paper: the paper's damper, which drains it")
    ap.add_argument("--rate", type=float, default=1000.0, help="plant sample rate [Hz]")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress line while it runs")
    ap.add_argument("--log-dir", default="out/demo", help="node logs and the analysis of the recording go here")
    ap.add_argument("--bag-dir", default="bags", help="the run is recorded to BAG_DIR/demo_<date>_<time>")
    ap.add_argument("--no-record", action="store_true", help="do not record the run")
    ap.add_argument("--live-view", type=int, metavar="PORT",
                    help="also serve the run to Foxglove on ws://127.0.0.1:PORT (the live_view node)")
    args = ap.parse_args(argv)
    drive = args.scenario == "drive-cycle"
    if args.duration is None:
        args.duration = DRIVE_DURATION if drive else 12.0
    if drive and args.machine != "light-damping":
        ap.error(f"--machine = {args.machine!r} applies to --scenario steps only: the drive cycle runs its own "
                 f"machine ({DRIVE_CONFIG})")
    if drive:
        args.machine = "drive-cycle"
    if not (math.isfinite(args.duration) and 0 < args.duration <= 3600):
        ap.error(f"--duration = {args.duration!r} is out of range: allowed (0, 3600] s")
    if args.live_view is not None and not 1 <= args.live_view <= 65535:
        ap.error(f"--live-view = {args.live_view} is out of range: allowed 1..65535")
    return args


def share_file(relative: str) -> str:
    """A file of the installed package's share directory (config/, scenarios/)."""
    from ament_index_python.packages import get_package_share_directory

    return str(Path(get_package_share_directory("cvt_sim")) / relative)


def machine_spring_rate(args: argparse.Namespace) -> float | None:
    """The run's spring rate [N*m/rad] where its machine sets one: the drive cycle's file, or a
    --machine's overrides (None: the paper's)."""
    if args.scenario == "drive-cycle":
        from .model.params import load_config

        return load_config(share_file(DRIVE_CONFIG)).spring_rate
    return MACHINES[args.machine].overrides.get("spring_rate")


def node_commands(args: argparse.Namespace, bag: Path, readers: int) -> dict[str, list[str]]:
    sim = ["-p", "use_sim_time:=true"] if args.clock == "lockstep" else []
    # Plant and controller share the model: the controller predicts with it.
    if args.scenario == "drive-cycle":
        model = ["--params-file", share_file(DRIVE_CONFIG)]
        load: list[str] = []  # the road's, from the file
        profile = ["-p", "profile:=drive_cycle", "-p", f"file:={share_file(DRIVE_TRACE)}", *model]
    else:
        model = [a for name, v in MACHINES[args.machine].overrides.items() for a in ("-p", f"{name}:={v!r}")]
        load = ["-p", f"load_torque:={DEMO_LOAD}"]
        times = [a * args.duration for _, a, _, _ in PHASES]
        values = [v for _, _, _, v in PHASES]
        fmt = lambda xs: "[" + ",".join(f"{x:.6f}" for x in xs) + "]"
        profile = ["-p", "profile:=steps", "-p", f"times:={fmt(times)}", "-p", f"values:={fmt(values)}",
                   "-p", "value:=600.0"]
    return {
        "recorder": [*node_command("recorder"), "--ros-args", "-p", f"bag_directory:={bag.parent}",
                     "-p", f"name:={bag.name}"],
        "plant": [*node_command("plant"), "--ros-args", *model, "-p", f"clock_mode:={args.clock}",
                  "-p", f"publish_rate_hz:={args.rate}", *load,
                  # Time 0 once controller, this monitor (and the recorder) read the state, and
                  # in lockstep controller and setpoint node /clock: nothing is missed.
                  "-p", f"lockstep_min_subscribers:={readers}", "-p", f"realtime_min_subscribers:={readers}",
                  "-p", "lockstep_min_clock_subscribers:=2"],
        # Adaptive periods: at speed the spring unwinds k*omega3 per second between pulses.
        "controller": [*node_command("controller"), "--ros-args", *model, "-p", f"strategy:={args.strategy}",
                       "-p", f"period_mode:={args.period_mode}", "-p", "wait_for_setpoint:=true", *sim],
        "setpoint": [*node_command("setpoint"), "--ros-args", *profile, *sim],
        "live_view": [*node_command("live_view"), "--ros-args", "-p", f"port:={args.live_view}"],
    }


class Monitor:
    """A node here: collects the plant's period reports and samples, and shows progress.

    Its readers are not served by an executor: :meth:`poll` takes what is queued
    on them every POLL_INTERVAL. An executor round per message (a thousand a
    second) took half a core of the two the plant and controller run on. The
    state is taken raw, its few fields read from the bytes. Its own node is spun
    only until the ready marker is done: ``rclpy.spin_once`` every POLL_INTERVAL
    cost 0.04-0.07 of a core more on a slow machine.
    """

    def __init__(self, lockstep: bool, quiet: bool) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from cvt_sim_interfaces.msg import CycleReport, PlantState

        from .nodes.base import take_queued
        from .nodes.qos import LOCKSTEP_STREAM_QOS, STREAM_QOS
        from .nodes.ready import ReadyMarker
        from .wire.convert import Wire

        self.take_queued = take_queued
        self.data = Collected()
        self.wire = Wire()
        self.pick = self.wire.plant_state.picker("header.stamp.sec", "header.stamp.nanosec", "period_index",
                                                 "output_speed")
        self.last_raw = b""
        self.node = Node("cvt_demo_monitor", parameter_overrides=[])
        # Lockstep: keep-all, so that the plant waits for this summary rather than losing reports.
        qos = LOCKSTEP_STREAM_QOS if lockstep else STREAM_QOS
        # The readers live on a node no executor serves (only the ready marker's is).
        self.readers = Node("cvt_demo_monitor_readers", parameter_overrides=[])
        self.cycle_sub = self.readers.create_subscription(CycleReport, "/cvt/cycle", lambda m: None, qos)
        self.state_sub = self.readers.create_subscription(PlantState, "/cvt/state", lambda m: None, STREAM_QOS,
                                                          raw=True)
        self.diagnostics_sub = self.readers.create_subscription(DiagnosticArray, "/diagnostics", lambda m: None, 10)
        self.ready = ReadyMarker(self.node, lambda: [self.cycle_sub, self.state_sub])  # the plant starts once matched
        self.quiet = quiet
        self.shown = 0.0

    def poll(self) -> None:
        """Take everything queued: the reports, the controller's last status, then the samples."""
        self.data.cycles.extend(msg for msg, _ in self.take_queued(self.cycle_sub, None, raw=False))
        for msg, _ in self.take_queued(self.diagnostics_sub, None, raw=False):
            for st in msg.status:
                if st.name == status_name("controller"):
                    self.data.controller = {kv.key: kv.value for kv in st.values}
        for data, info in self.take_queued(self.state_sub, None):
            self._take(data, info)

    def destroy(self) -> None:
        self.readers.destroy_node()
        self.node.destroy_node()

    def _take(self, data: bytes, info: Any) -> None:
        # A few fields straight from the bytes (the whole record costs a tenth of a core at
        # 1 kHz, taken from the controller on two cores); the whole of the last one when shown.
        got = self.pick(data)
        if got is None:
            return  # another version of PlantState: not ours to summarize
        sec, nsec, k, w3 = got
        d = self.data
        stamp = sec + 1e-9 * nsec
        d.stamps.append(stamp)
        d.arrivals.append(info["received_timestamp"] / 1e9)  # not when polled
        d.lags.append(info["source_timestamp"] / 1e9 - stamp)
        d.output_speeds.setdefault(k, w3)
        self.last_raw = data

    def last_state(self) -> Any:
        """The last state received, all its fields (None before the first)."""
        return self.wire.state_record(self.last_raw) if self.last_raw else None

    def elapsed(self) -> float:
        d = self.data
        return d.stamps[-1] - d.stamps[0] if d.stamps else 0.0

    def reported_until(self) -> float:
        """Simulated time [s] up to which every period's report has arrived."""
        c = self.data.cycles
        return c[-1].period_start + c[-1].period if c else 0.0

    def progress(self) -> None:
        """One line every second of wall time: simulated time, torque against setpoint, charge, rate, overruns."""
        now = time.monotonic()
        if self.quiet or not self.last_raw or now - self.shown < 1.0:
            return
        st = self.last_state()
        if st is None:
            return
        self.shown = now
        ref = self.data.cycles[-1].torque_reference if self.data.cycles else 0.0
        wall = time.time()
        recent = sum(1 for t in self.data.arrivals[-3000:] if t > wall - 1.0)
        print(f"  t = {self.elapsed():6.2f} s  spring torque {float(st['spring_torque']):8.1f} N*m (setpoint "
              f"{ref:7.1f})  charge {float(st['flywheel_state_of_charge']):5.1%}  {recent:5d} samples/s  "
              f"overruns {int(st['overruns'])}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace, logs: Path, env: dict[str, str]) -> dict[str, Any]:
    """Start the nodes, follow the run to --duration of simulated time, stop them; the summary."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    record = not args.no_record
    bag = Path(args.bag_dir) / datetime.now().strftime("demo_%Y%m%d_%H%M%S")
    # The plant's state readers: controller (/cvt/period_state), this monitor (and the recorder, the
    # live view) (/cvt/state).
    cmds = node_commands(args, bag, 2 + record + (args.live_view is not None))
    # Ctrl-C (or SIGTERM) sets a flag: the run then stops its nodes, the recorder
    # last, and prints what it has (rclpy's own handler would tear the context down).
    stop_requested = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop_requested.set())
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    mon = Monitor(args.clock == "lockstep", args.quiet or args.json)
    procs: dict[str, Any] = {}
    recorder = start(cmds["recorder"], logs / "recorder.log", env) if record else None
    try:
        # Controller and setpoint first, so that the plant's first samples find them.
        live = ("live_view",) if args.live_view is not None else ()
        for name in (*live, "setpoint", "controller", "plant"):
            procs[name] = start(cmds[name], logs / f"{name}.log", env)
            if name == "controller":
                time.sleep(0.5)
        t0 = time.monotonic()
        while not stop_requested.is_set():
            if mon.ready.ready:  # nothing left for an executor: the readers are polled
                time.sleep(POLL_INTERVAL)
            else:  # the ready marker's timer
                rclpy.spin_once(mon.node, timeout_sec=POLL_INTERVAL)
            mon.poll()
            mon.progress()
            if any(p.poll() is not None for p in procs.values()):
                print("a node exited early; see " + str(logs), file=sys.stderr)
                break
            # Done once the reports cover the run: they decide the summary (samples run ahead of them).
            if mon.reported_until() >= args.duration or time.monotonic() - t0 > 20 + 5 * args.duration:
                break
    finally:
        # The plant first: stopped after the controller, its watchdog would fire at the end of every run.
        codes = {n: stop([procs[n]], STOP_BOUND[n])[0] for n in reversed(procs)}
        try:
            for _ in range(20):  # drain what is already on the wire
                time.sleep(0.01)
                mon.poll()
            mon.destroy()
        finally:
            rclpy.try_shutdown()
            # The recorder last, once everything it should keep has reached it.
            if recorder is not None:
                codes["recorder"] = stop([recorder], STOP_BOUND["recorder"])[0]
    mon.data.last_state = mon.last_state()
    summary = summarize(mon.data, args.duration, realtime=args.clock == "realtime",
                        spring_rate=machine_spring_rate(args),
                        period_mode=args.period_mode, scenario=args.scenario)
    summary.update(clock=args.clock, strategy=args.strategy, machine=args.machine, period_mode=args.period_mode,
                   scenario=args.scenario,
                   exit_codes=codes,
                   interrupted=stop_requested.is_set(), logs=str(logs))
    if recorder is not None:
        summary["bag"] = str(bag)
        if codes["recorder"] in (0, 3):  # complete, or complete but for losses it counted
            from .bag.analyze import analyze

            report = analyze(bag, logs / "analysis")
            summary["analysis"] = {k: report[k] for k in ("plots", "csv", "message_counts", "energy_balance",
                                                          "losses")}
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 200)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    logs = Path(args.log_dir)
    logs.mkdir(parents=True, exist_ok=True)
    if not args.json:
        print(f"cvt_sim demo: {args.duration:g} s simulated, {args.clock} clock, {args.strategy} strategy, "
              f"{args.machine} machine; node logs in {logs}", file=sys.stderr, flush=True)
        if args.live_view is not None:
            from .viewing.layout import LAYOUT_FILE

            print(f"live view: in Foxglove, Open connection, Foxglove WebSocket, ws://127.0.0.1:{args.live_view}; "
                  f"layout {LAYOUT_FILE}", file=sys.stderr, flush=True)
    summary = run(args, logs, env)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
        print(f"node logs: {logs}; exit codes {summary['exit_codes']}")
        if "analysis" in summary:
            a = summary["analysis"]
            bag = summary["bag"]
            print(f"recorded: {bag} ({sum(a['message_counts'].values())} messages); "
                  f"`cvt-sim analyze {bag}` wrote {logs / 'analysis'}: {', '.join(Path(p).name for p in a['plots'])}, "
                  f"{Path(a['csv']).name}; replay: `ros2 run cvt_sim replay {bag}`")
    return 0 if all(c == 0 for c in summary["exit_codes"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
