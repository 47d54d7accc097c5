"""Offline analysis of a recorded run (no ROS): per phase and overall.

A phase is a stretch of consecutive PWM periods whose commands aimed at the
same torque reference (the period reports say which). Tracking error comes
from the reports' exact integrals; energies from the reports and from the
plant's running ledger in its state samples; timing from the state samples'
stamps (simulated time) and log times (when the recorder got them).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .reader import bag_custom_data
from .run import Run, load_run


def phase_figures(reports: Sequence[Any]) -> dict[str, Any]:
    """Tracking error and energy flows over a set of period reports (CycleReport fields)."""
    t = sum(c.period for c in reports)
    err_sq = sum(c.tracking_error ** 2 for c in reports)
    inp = sum(c.input_work for c in reports)
    load = sum(c.load_work for c in reports)
    diss = sum(c.dissipated for c in reports)
    fly = sum(c.flywheel_energy_change for c in reports)
    spring = sum(c.spring_energy_change for c in reports)
    # Work of spring and damper on the output shaft (into the vehicle), by the
    # energy balance: input work less what flywheel, spring and damper kept.
    w_out = inp - diss - spring - fly
    eff: float | None = None  # n/a below 1 J moved
    if w_out > 1.0:     # driving: energy into the vehicle per energy drawn from the stores
        eff = w_out / (w_out + diss)
    elif w_out < -1.0:  # braking: energy recovered into the stores per energy taken from the vehicle
        eff = 1.0 - diss / -w_out
    errors = [c.tracking_error for c in reports]
    return {
        "periods": len(reports), "seconds": t,
        "mean_torque_error": (sum(c.integral_torque - c.torque_reference * c.period for c in reports) / t
                              if t > 0 else math.nan),
        "rms_torque_error": math.sqrt(err_sq / t) if t > 0 else math.nan,
        "period_error_mean": float(np.mean(errors)) if errors else math.nan,
        "period_error_max": float(np.max(errors)) if errors else math.nan,
        "input_work_J": inp, "load_work_J": load, "dissipated_J": diss, "flywheel_energy_change_J": fly,
        "spring_energy_change_J": spring, "work_into_vehicle_J": w_out, "efficiency": eff,
    }


def format_efficiency(eff: float | None) -> str:
    """For tables: n/a (nothing moved), 'net loss' (the stores lost energy while braking), or a percentage."""
    if eff is None:
        return "n/a"
    return "net loss" if eff < 0 else f"{eff:.2%}"


def phases(cycles: Sequence[Any]) -> list[list[Any]]:
    """Consecutive periods with the same torque reference."""
    out: list[list[Any]] = []
    for c in cycles:
        if out and out[-1][-1].torque_reference == c.torque_reference:
            out[-1].append(c)
        else:
            out.append([c])
    return out


def timing_figures(run: Run) -> dict[str, Any]:
    t, log, s = run.state_t, run.state_log, run.state
    if t.size < 3:
        return {"samples": int(t.size)}
    steps = np.diff(t)
    step = float(np.median(steps))
    dlog = np.abs(np.diff(log) - step)
    span = float(t[-1] - t[0])
    wall = float(log[-1] - log[0])
    out: dict[str, Any] = {
        "samples": int(t.size),
        "rate_hz": (t.size - 1) / span if span > 0 else math.nan,
        "samples_missing": int(max(round(span / step) + 1 - t.size, 0)) if step > 0 else 0,
        "stamp_step_min_s": float(steps.min()), "stamp_step_max_s": float(steps.max()),
        "receive_jitter_p50_s": float(np.percentile(dlog, 50)), "receive_jitter_p99_s": float(np.percentile(dlog, 99)),
        "sim_s_per_wall_s": span / wall if wall > 0 else math.nan,
    }
    # Counters over the recording, as far as this bag's PlantState has them.
    for name in ("overruns", "late_commands", "watchdog_trips", "refused_commands"):
        if run.has(name):
            out[name] = int(s[name][-1] - s[name][0])
    if run.has("overloaded"):
        out["overloaded_samples"] = int(np.count_nonzero(s["overloaded"]))
    return out


def energy_balance(run: Run) -> dict[str, float]:
    """Stored energy change against net work between the first and last state sample."""
    s = run.state
    need = ("flywheel_energy", "output_energy", "spring_energy", "input_work", "load_work", "dissipated",
            "energy_residual")
    if run.state_t.size < 2 or not all(run.has(k) for k in need):
        return {}
    stored = s["flywheel_energy"] + s["output_energy"] + s["spring_energy"]
    net = s["input_work"] - s["load_work"] - s["dissipated"]
    d_stored = float(stored[-1] - stored[0])
    d_net = float(net[-1] - net[0])
    scale = max(abs(d_stored), abs(d_net), float(np.abs(stored).max()), 1e-300)
    return {"stored_change_J": d_stored, "net_work_J": d_net, "residual_J": d_stored - d_net,
            "relative_residual": (d_stored - d_net) / scale, "plant_residual_J": float(s["energy_residual"][-1])}


def losses(bag: str | Path) -> dict[str, Any]:
    """What the recorder counted as lost (from metadata.yaml); ``counted`` is False for a bag it did not write."""
    custom = bag_custom_data(bag)
    if "lost_messages" not in custom:
        return {"counted": False}
    prefix = "lost_messages."
    return {"counted": True, "total": int(custom["lost_messages"]),
            "per_topic": {k[len(prefix):]: int(v) for k, v in custom.items() if k.startswith(prefix)},
            "topics_without_messages": [t for t in custom.get("topics_without_messages", "").split(",") if t]}


def analyze(bag: str | Path, out: str | Path | None = None) -> dict[str, Any]:
    """The report as a dict; with ``out``, also PNG plots and a CSV of the samples there."""
    run = load_run(bag)
    result: dict[str, Any] = {
        "bag": str(bag),
        "phases": [{"setpoint": p[0].torque_reference, "start": p[0].period_start, **phase_figures(p)}
                   for p in phases(run.cycles)],
        "overall": phase_figures(run.cycles) if run.cycles else {},
        "energy_balance": energy_balance(run),
        "timing": timing_figures(run),
        "message_counts": run.counts,
        "losses": losses(bag),
        "missing_fields": list(run.missing),
        "parameters": run.parameters,
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        result["csv"] = str(write_csv(run, out / "samples.csv"))
        from .run_plots import plot_run

        result["plots"] = [str(p) for p in plot_run(run, out)]
    return result


def write_csv(run: Run, path: Path) -> Path:
    s = run.state
    cols = ("mode", "flywheel_angle", "spring_input_angle", "output_angle", "flywheel_speed", "spring_input_speed",
            "output_speed", "spring_torque", "damper_torque")
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t", *cols])
        for i in range(run.state_t.size):
            w.writerow([repr(float(run.state_t[i])), *(int(s[c][i]) if c == "mode" else repr(float(s[c][i]))
                                                      for c in cols)])
    return path


def print_report(r: dict[str, Any]) -> None:
    print(f"bag {r['bag']}")
    print(f"{'from [s]':>9} {'setpoint':>9} {'periods':>7} {'mean err':>9} {'RMS err':>9} {'L2/period':>10} "
          f"{'vehicle J':>11} {'damper J':>11} {'eff.':>8}")
    for p in [*r["phases"], {"start": math.nan, "setpoint": math.nan, **r["overall"]}]:
        if not p.get("periods"):
            continue
        eff = format_efficiency(p["efficiency"])
        print(f"{p['start']:9.2f} {p['setpoint']:9.1f} {p['periods']:7d} {p['mean_torque_error']:9.2f} "
              f"{p['rms_torque_error']:9.2f} {p['period_error_mean']:10.3f} {p['work_into_vehicle_J']:11.1f} "
              f"{p['dissipated_J']:11.1f} {eff:>8}")
    print("(last row: overall; N*m, N*m*s^0.5, J)")
    e = r["energy_balance"]
    if e:
        print(f"energy balance over the recording: stored change {e['stored_change_J']:.6g} J, net work "
              f"{e['net_work_J']:.6g} J, residual {e['residual_J']:.3e} J ({e['relative_residual']:.1e} relative)")
    t = r["timing"]
    if t.get("samples", 0) >= 3:
        counters = ", ".join(f"{k.replace('_', ' ')} {t[k]}" for k in ("overruns", "late_commands", "watchdog_trips",
                                                                       "refused_commands", "overloaded_samples")
                             if k in t)
        print(f"timing: {t['samples']} samples at {t['rate_hz']:.3f} Hz (simulated), {t['samples_missing']} "
              f"missing; receive jitter p50 {t['receive_jitter_p50_s'] * 1e3:.3f} ms, p99 "
              f"{t['receive_jitter_p99_s'] * 1e3:.3f} ms; {t['sim_s_per_wall_s']:.2f} simulated s per wall s; "
              f"{counters}")
    if r["missing_fields"]:
        print(f"this bag's PlantState has no {', '.join(r['missing_fields'])} (written by an older version): "
              "those figures are left out")
    print("messages: " + ", ".join(f"{k} {v}" for k, v in sorted(r["message_counts"].items())))
    lost = r["losses"]
    if not lost["counted"]:
        print("losses: not counted (a bag this recorder did not write, or recovered)")
    elif lost["total"] or lost["topics_without_messages"]:
        per = ", ".join(f"{k} {v}" for k, v in sorted(lost["per_topic"].items()))
        none = ", ".join(lost["topics_without_messages"])
        print(f"LOSSES: {lost['total']} messages lost ({per or 'none per topic'})"
              + (f"; nothing recorded on {none}" if none else ""))
    else:
        print("losses: none (counted from the writers' sequence numbers)")
    if "csv" in r:
        print(f"samples CSV: {r['csv']}; plots: {', '.join(r['plots'])}")
