"""Benchmark of the exact model against solve_ivp, measured in the same run.

Scenario: 60 s of simulated time, 1200 PWM periods of 50 ms, the clutch
switching every period, output sampled at 1 kHz. The vehicle launches
against Tout = 550 N*m while the on-times (fixed beforehand with the exact
threshold rule, not timed) hold the spring near 600 N*m, and an engine
torque Tin = 100 N*m keeps the flywheel charged (without it this model's
engagement damping drains the flywheel in seconds and the run would stall).

Baseline: the same hybrid model integrated by scipy.integrate.solve_ivp
(DOP853, rtol 1e-10, event functions for the state events), written
independently from MODEL.md's equations (tests/reference_ivp.py).

Also times the full Optimization II grid (six damping ratios, the 0.0125 %
grid over 0.5-0.7 %). Prints a table, then one line of JSON.

    python tests/bench/bench_model.py [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from cvt_sim.model import Actuator, Parameters, Plant, PwmCommand, sample_grid, threshold_on_time
from cvt_sim.model.paper import table3
from reference_ivp import Machine, expm_reference, simulate

SIM_SECONDS = 60.0
PERIOD = 0.05
SAMPLE = 1e-3
T_IN, T_OUT, T_REF = 100.0, 550.0, 600.0


def schedule(params: Parameters) -> list[PwmCommand]:
    plant = Plant(params)
    cmds = []
    for _ in range(round(SIM_SECONDS / PERIOD)):
        ts = threshold_on_time(plant, T_REF, period=PERIOD)
        cmd = PwmCommand(Actuator.CLUTCH, ts, PERIOD, T_REF)
        plant.run_periods([cmd])
        cmds.append(cmd)
    return cmds


def best_of(n: int, fn) -> tuple[float, object]:  # type: ignore[no-untyped-def]
    best, out = float("inf"), None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of the exact model (best is kept)")
    ap.add_argument("--ivp-repeat", type=int, default=2, help="runs of solve_ivp (best is kept)")
    args = ap.parse_args()
    from calibrate import calibration, describe, run_steal

    cal = calibration()
    print(describe(cal), flush=True)

    params = Parameters(input_torque=T_IN, load_torque=T_OUT)
    cmds = schedule(params)
    assert all(c.on_time < PERIOD for c in cmds), "the flywheel must not run empty in this scenario"
    times = sample_grid(0.0, SIM_SECONDS, SAMPLE)

    t_exact, res = best_of(args.repeat, lambda: Plant(params).run_periods(cmds, SAMPLE))
    machine = Machine(i1=params.flywheel_inertia, i3=params.output_inertia, k=params.spring_rate,
                      b=params.damping_rate, t_in=T_IN, t_out=T_OUT)
    x0 = [0.0, 0.0, params.initial_flywheel_speed, 0.0, 0.0]
    t_ivp, ivp = best_of(args.ivp_repeat, lambda: simulate(
        machine, x0, [("clutch", c.on_time, c.period) for c in cmds], times, rtol=1e-10, atol=1e-12))
    ref = ivp[0]  # type: ignore[index]
    exact = res.samples.state  # type: ignore[union-attr]
    diff = np.abs(exact - ref)
    max_diff = float(np.nanmax(diff))
    per_state = np.nanmax(diff, axis=0)

    def rel(a: np.ndarray, b: np.ndarray) -> float:
        """Largest error relative to each state's own size (angles grow to 1e5 rad)."""
        return float(np.nanmax(np.abs(a - b) / (1.0 + np.abs(b))))

    # Accuracy of each against an independent third opinion on the first 2 s:
    # scipy's expm piece by piece, with the matrices written from MODEL.md.
    n2 = round(2.0 / PERIOD)
    t2 = times[times < 2.0]
    third = expm_reference(machine, x0, [("clutch", c.on_time, c.period) for c in cmds[:n2]], t2)
    err_exact = rel(exact[: t2.size], third)
    err_ivp = rel(ref[: t2.size], third)

    t_grid, _ = best_of(args.repeat, lambda: table3(Parameters()))

    figures = {
        "sim_seconds": SIM_SECONDS,
        "periods": len(cmds),
        "samples": int(exact.shape[0]),
        "exact_wall_s": t_exact,
        "ivp_wall_s": t_ivp,
        "realtime_factor": SIM_SECONDS / t_exact,
        "speedup_vs_ivp": t_ivp / t_exact,
        "max_state_diff": max_diff,
        "max_state_diff_per_state": per_state.tolist(),
        "max_state_rel_diff": rel(exact, ref),
        "rel_err_vs_expm_exact": err_exact,
        "rel_err_vs_expm_ivp": err_ivp,
        "optimization_ii_grid_s": t_grid,
        "targets": {"realtime_factor": 1000.0, "speedup_vs_ivp": 50.0, "optimization_ii_grid_s": 0.2},
        "calibration": cal,
    }
    # "Equal or better accuracy": the exact model's measured error must lie within
    # the tolerance solve_ivp was asked for (rtol 1e-10). Both measured errors are
    # printed: on these smooth pieces DOP853 reaches rounding, as does the exact model.
    ok = (figures["realtime_factor"] >= 1000 and figures["speedup_vs_ivp"] >= 50
          and t_grid < 0.2 and err_exact <= 1e-10)
    figures["targets_met"] = bool(ok)
    print(f"exact model : {t_exact * 1e3:8.1f} ms for {SIM_SECONDS:.0f} s simulated "
          f"({figures['realtime_factor']:.0f}x real time, target >= 1000x)")
    print(f"solve_ivp   : {t_ivp * 1e3:8.1f} ms  -> exact is {figures['speedup_vs_ivp']:.1f}x faster (target >= 50x)")
    print(f"max |exact - ivp| over all states and samples: {max_diff:.3e} (per state {per_state})")
    print(f"relative error vs piecewise expm (first 2 s): exact {err_exact:.2e}, "
          f"solve_ivp at rtol 1e-10 {err_ivp:.2e} (exact must be within rtol 1e-10)")
    print(f"Optimization II grid (6 zeta x 17 on-times): {t_grid * 1e3:.1f} ms (target < 200 ms)")
    print(run_steal(cal))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
