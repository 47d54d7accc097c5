"""Benchmark of the batched predictions a controller's decisions make, against one at a time.

The core's closed loop of the demo's steps (launch at +600 N*m, hold at 100,
braking at -400; the light-damping machine, a 100 N*m load, adaptive periods)
runs once per strategy, and every call it makes to
:func:`cvt_sim.model.batch.predict_periods` is kept. Those calls are then
replayed, best of three, and split by phase; the baseline, in the same run,
predicts a sample of the same candidates one at a time with
:meth:`Plant.predict_period`, as the batch's fallback does. The figures say
where a decision's time goes (docs/benchmarks.md). Prints a machine
calibration figure first and one line of JSON last.

    python tests/bench/bench_batch.py [--duration 12] [--strategies optimal predictive]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cvt_sim.demo import DEMO_LOAD, MACHINES, PHASES, phase_setpoint
from cvt_sim.model import Parameters, Plant, PwmCommand, batch, control, predictive
from cvt_sim.model.closedloop import run_closed_loop
from cvt_sim.model.modes import N_STATE, TIN, TOUT
from cvt_sim.model.strategy import ControllerSettings, PeriodMode, Strategy

SAMPLED = 200  # candidates predicted one at a time for the baseline


def key(phase: str) -> str:
    """A phase's name as a JSON key: its last word (launch, hold, braking)."""
    return phase.split()[-1]


def captured_run(strategy: str, duration: float) -> tuple[Parameters, list[tuple[Any, ...]], list[float]]:
    """The closed loop's batch calls (start, actuator, on-times, period, reference) and its solve times [s]."""
    params = Parameters().replace(**MACHINES["light-damping"].overrides, load_torque=DEMO_LOAD)
    calls: list[tuple[Any, ...]] = []
    real = batch.predict_periods

    def keep(tables: Any, start: Any, actuator: Any, on_times: Any, period: float, reference: float) -> Any:
        calls.append((np.array(start), actuator, np.array(on_times), period, reference))
        return real(tables, start, actuator, on_times, period, reference)

    control.predict_periods = predictive.predict_periods = keep  # type: ignore[assignment]
    try:
        run = run_closed_loop(params, lambda t: phase_setpoint(t, duration), duration, settings=ControllerSettings(
            strategy=Strategy(strategy), period_mode=PeriodMode.ADAPTIVE))
    finally:
        control.predict_periods = predictive.predict_periods = real  # type: ignore[assignment]
    return params, calls, run.solve_times


def replay(tables: Any, calls: list[tuple[Any, ...]], repeat: int = 3) -> float:
    """Best wall time [s] of all ``calls`` over ``repeat`` rounds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for start, actuator, ons, period, ref in calls:
            batch.predict_periods(tables, start, actuator, ons, period, ref)
        best = min(best, time.perf_counter() - t0)
    return best


def one_at_a_time(params: Parameters, calls: list[tuple[Any, ...]], rng: np.random.Generator) -> float:
    """Mean wall time [s] of one candidate predicted by the plant, over SAMPLED candidates of ``calls``."""
    picks = [(calls[i], int(rng.integers(calls[i][2].size))) for i in rng.integers(len(calls), size=SAMPLED)]
    plants = []
    for (starts, actuator, ons, period, ref), j in picks:
        start = starts[j] if starts.ndim == 2 else starts  # (one start per candidate, or one for all)
        plant = Plant(params, PwmCommand(period=period))
        plant.set_torques(load_torque=float(start[TOUT]), input_torque=float(start[TIN]))
        plant.set_state(start[:N_STATE])
        plants.append((plant, PwmCommand(actuator, float(ons[j]), period, ref)))
    t0 = time.perf_counter()
    for plant, cmd in plants:
        plant.predict_period(cmd)
    return (time.perf_counter() - t0) / SAMPLED


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=12.0, help="simulated seconds of the closed loop")
    ap.add_argument("--strategies", nargs="+", default=["optimal", "predictive"], choices=[s.value for s in Strategy])
    args = ap.parse_args()
    from calibrate import calibration, describe, run_steal

    cal = calibration()
    print(describe(cal), flush=True)
    from cvt_sim.model.tables import build_tables

    rng = np.random.default_rng(0)
    rows: list[dict[str, Any]] = []
    for strategy in args.strategies:
        params, calls, solves = captured_run(strategy, args.duration)
        tables = build_tables(params)
        sizes = np.array([c[2].size for c in calls])
        row: dict[str, Any] = {"strategy": strategy, "decisions": len(solves), "calls": len(calls),
                               "candidates_per_call": float(sizes.mean()),
                               "solve_p50_s": float(np.median(solves)), "solve_p99_s": float(np.percentile(solves, 99)),
                               "call_s": replay(tables, calls) / len(calls)}
        for name, _, _, ref in PHASES:
            part = [c for c in calls if c[4] == ref]
            row[f"call_s_{key(name)}"] = replay(tables, part) / len(part) if part else None
        row["candidate_s_batched"] = row["call_s"] / float(sizes.mean())
        row["candidate_s_one_at_a_time"] = one_at_a_time(params, calls, rng)
        row["speedup"] = row["candidate_s_one_at_a_time"] / row["candidate_s_batched"]
        rows.append(row)
        phases = ", ".join(f"{key(name)} {row[f'call_s_{key(name)}'] * 1e6:.0f}" for name, *_ in PHASES
                           if row[f"call_s_{key(name)}"] is not None)
        print(f"{strategy}: {row['decisions']} decisions, solve p50 {row['solve_p50_s'] * 1e3:.2f} ms, p99 "
              f"{row['solve_p99_s'] * 1e3:.2f} ms; {row['calls']} batch calls of {row['candidates_per_call']:.0f} "
              f"candidates on average, {row['call_s'] * 1e6:.0f} us a call ({phases}); a candidate "
              f"{row['candidate_s_batched'] * 1e6:.1f} us batched against {row['candidate_s_one_at_a_time'] * 1e6:.0f} "
              f"us one at a time ({row['speedup']:.0f}x)", flush=True)
    print(run_steal(cal))
    print(json.dumps({"calibration": cal, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
