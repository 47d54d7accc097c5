"""``cvt-sim``: the model from the command line (no ROS needed).

    cvt-sim paper [--out DIR] [--json]
    cvt-sim simulate SCENARIO.yaml [--out FILE.csv] [--json]
    cvt-sim analyze BAG [--out DIR] [--json]
    cvt-sim recover BAG [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from .model import Mode, Parameters, load_config
from .model.paper import hysteresis_run, switch_time_runs, table2, table3
from .model.scenario import load_scenario


def _params(path: str | None) -> Parameters:
    return load_config(path) if path else Parameters()


def cmd_paper(args: argparse.Namespace) -> int:
    p = _params(args.params)
    t2 = table2(p)
    t3 = table3(p)
    if args.json:
        print(json.dumps({
            "table2": [{"on_percent": r.on_percent, "error_norm": r.error_norm, "paper": r.paper,
                        "rel_diff": r.rel_diff} for r in t2],
            "table3": [{"zeta": r.zeta, "ts_percent": r.ts_percent, "error_norm": r.error_norm,
                        "continuous_ts_percent": r.continuous_ts_percent,
                        "continuous_error_norm": r.continuous_error_norm,
                        "paper_ts_percent": r.paper_ts_percent, "paper_error_norm": r.paper_error_norm,
                        "rel_diff": r.rel_diff} for r in t3],
        }))
    else:
        print(f"Table 2: first-period error norm ||y - Tout|| (b = {p.damping_rate:.1f} N*m*s/rad)")
        print(f"{'on [% of period]':>17} {'ours':>12} {'paper':>10} {'rel. diff':>10}")
        for r in t2:
            print(f"{r.on_percent:17.1f} {r.error_norm:12.4f} {r.paper:10.4f} {r.rel_diff:+10.2e}")
        print()
        print("Table 3: Optimization II, best on-time on the 0.0125 % grid per damping ratio")
        print(f"{'zeta':>5} {'ts %':>8} {'paper':>8} {'norm':>9} {'paper':>8} {'rel. diff':>10}"
              f" {'continuous ts %':>16} {'norm':>9}")
        for r in t3:
            print(f"{r.zeta:5.2f} {r.ts_percent:8.4f} {r.paper_ts_percent:8.4f} {r.error_norm:9.4f}"
                  f" {r.paper_error_norm:8.4f} {r.rel_diff:+10.2%} {r.continuous_ts_percent:16.5f}"
                  f" {r.continuous_error_norm:9.4f}")
    if args.out:
        from . import paper_figures as plots

        out = Path(args.out)
        samples, _ = hysteresis_run(p)
        paths = [
            plots.figure5(samples, p.load_torque, out / "fig5_hysteresis.png"),
            plots.figure6(switch_time_runs(p), p.load_torque, out / "fig6_switch_times.png"),
            plots.figure7(t3, out / "fig7_damping.png"),
        ]
        print("figures: " + ", ".join(str(x) for x in paths), file=sys.stderr if args.json else sys.stdout)
    return 0


SAMPLE_COLUMNS = ("t", "theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "spring_torque", "mode")


def _write_samples(stream: TextIO, samples: Any) -> None:
    w = csv.writer(stream)
    w.writerow(SAMPLE_COLUMNS)
    x = samples.state
    names = [m.name for m in Mode]
    for i in range(len(samples)):
        w.writerow([repr(float(samples.time[i])), repr(float(x[i, 0])), repr(float(x[i, 4])),
                    repr(float(x[i, 1])), repr(float(x[i, 2])), repr(float(samples.omega2[i])),
                    repr(float(x[i, 3])), repr(float(samples.spring_torque[i])), names[samples.mode[i]]])


def cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, base=_params(args.params))
    plant, res = scenario.run()
    final = plant.sample()
    samples = res.samples
    # The run's end is a sample too when it falls on the sample grid.
    t_end = plant.time
    step_ns = round(scenario.sample_interval * 1e9)
    if round(t_end * 1e9) % step_ns == 0:
        from .model.plant import Samples

        samples = Samples.concat([samples, final])
    changes = [{"time": c.time, "from": c.previous.name, "to": c.mode.name, "cause": c.cause}
               for c in res.mode_changes]
    now = plant.stored()
    rms = math.sqrt(sum(r.tracking_error ** 2 for r in res.periods) / max(t_end, 1e-300))
    summary = {
        "duration": t_end, "periods": len(res.periods), "samples": len(samples),
        "mode_changes": changes,
        "rms_tracking_error": rms,
        "energy": {"flywheel": now.flywheel, "output": now.output, "spring": now.spring,
                   "input_work": plant.ledger.input_work, "load_work": plant.ledger.load_work,
                   "dissipated": plant.ledger.dissipated,
                   "balance_residual": plant.ledger.residual(now),
                   "relative_residual": plant.ledger.relative_residual(now)},
    }
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w", newline="", encoding="utf-8") as f:
            _write_samples(f, samples)
        modes_path = out.with_suffix(".modes.csv")
        with modes_path.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(("time", "from", "to", "cause"))
            for c in changes:
                w.writerow((repr(c["time"]), c["from"], c["to"], c["cause"]))
        summary["samples_csv"] = str(out)
        summary["mode_changes_csv"] = str(modes_path)
    elif not args.json:
        _write_samples(sys.stdout, samples)
        return 0
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['periods']} periods, {summary['samples']} samples -> {args.out}")
        print(f"mode changes ({len(changes)}) -> {summary['mode_changes_csv']}")
        for c in changes[:20]:
            print(f"  t = {c['time']:.9f} s  {c['from']:>8} -> {c['to']:<8} ({c['cause']})")
        if len(changes) > 20:
            print(f"  ... {len(changes) - 20} more")
        e = summary["energy"]
        print(f"energy balance residual {e['balance_residual']:.3e} J "
              f"(relative {e['relative_residual']:.1e}); RMS tracking error {rms:.3f} N*m")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from .bag.analyze import analyze, print_report

    report = analyze(args.bag, args.out)
    if args.json:
        print(json.dumps(report, default=float))
    else:
        print_report(report)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from .bag import recover

    print(recover(args.bag, args.out).describe())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cvt-sim", description="Exact switch-mode CVT model (no ROS).")
    parser.add_argument("--params", metavar="YAML", help="parameter file (default: the paper's values)")
    sub = parser.add_subparsers(dest="command", required=True)
    pp = sub.add_parser("paper", help="recompute the paper's Tables 2 and 3 and Figures 5-7",
                        description="Recompute Table 2 and Table 3 beside the paper's values (with the "
                                    "relative difference and the continuous optimum per damping ratio); "
                                    "with --out, write Figures 5, 6 and 7 as PNG.")
    pp.add_argument("--out", metavar="DIR", help="write fig5/fig6/fig7 PNGs to DIR")
    pp.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    pp.set_defaults(func=cmd_paper)
    ps = sub.add_parser("simulate", help="run a scenario file through the exact plant",
                        description="Batch simulation without ROS. Writes one CSV row per sample "
                                    f"({', '.join(SAMPLE_COLUMNS)}) and the mode changes with their "
                                    "exact times (FILE.modes.csv). The scenario format is in the README.")
    ps.add_argument("scenario", metavar="SCENARIO.yaml")
    ps.add_argument("--out", metavar="FILE.csv", help="samples CSV (default: CSV to stdout)")
    ps.add_argument("--json", action="store_true", help="print a JSON summary (mode changes, energy)")
    ps.set_defaults(func=cmd_simulate)
    pa = sub.add_parser("analyze", help="report on a recorded bag: tracking, energy, timing; plots and CSV",
                        description="Read a bag (rosbag2 directory or .mcap) without ROS and report, per phase "
                                    "(consecutive periods with one torque reference) and overall, the exact "
                                    "per-period tracking error, mean and RMS torque error, energy flows and "
                                    "efficiency, the energy balance residual, timing and message counts.")
    pa.add_argument("bag", metavar="BAG")
    pa.add_argument("--out", metavar="DIR", help="write torque/speeds/energies/period_error PNGs and samples.csv")
    pa.add_argument("--json", action="store_true", help="print one JSON object")
    pa.set_defaults(func=cmd_analyze)
    pr = sub.add_parser("recover", help="complete a bag whose recorder was killed hard",
                        description="Copy every message up to the last complete chunk of the bag's MCAP file "
                                    "into a new, complete bag (summary, metadata.yaml).")
    pr.add_argument("bag", metavar="BAG")
    pr.add_argument("--out", metavar="DIR", help="the new bag directory (default: BAG_recovered)")
    pr.set_defaults(func=cmd_recover)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError) as exc:  # bad input of any kind: BagError, a parameter, a file
        print(f"cvt-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
