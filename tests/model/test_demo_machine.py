"""The demo's scenario on its machines, in the core's closed loop: the default one tracks, the paper's drains.

The same phases, load, machines and controller settings as `launch_scripts/demo`
(cvt_sim.demo), without ROS: what the demo shows is a property of the model and
the strategy, checked here in seconds.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cvt_sim.demo import DEMO_LOAD, MACHINES, PHASES, phase_setpoint, ripple_floor, shortest_period, tracking_bound
from cvt_sim.model import ControllerSettings, Parameters, PeriodMode, Strategy
from cvt_sim.model.closedloop import LoopResult, run_closed_loop

DURATION = 12.0  # the demo's default


def _run(machine: str) -> LoopResult:
    params = Parameters().replace(load_torque=DEMO_LOAD, **MACHINES[machine].overrides)
    settings = ControllerSettings(strategy=Strategy.OPTIMAL, period_mode=PeriodMode.ADAPTIVE)
    return run_closed_loop(params, lambda t: phase_setpoint(t, DURATION), DURATION, settings=settings)


def _phase_errors(r: LoopResult) -> dict[str, tuple[float, float]]:
    """(mean, RMS) of y - setpoint per phase [N*m], from 0.3 s into it (the step itself excluded)."""
    out = {}
    for name, a, b, v in PHASES:
        m = (r.time >= a * DURATION + 0.3) & (r.time < b * DURATION)
        e = r.spring_torque[m] - v
        out[name] = (float(e.mean()), float(np.sqrt(np.mean(e * e))))
    return out


def _floors(r: LoopResult, k: float) -> dict[str, float]:
    """The demo's ripple floor per phase (cvt_sim.demo.ripple_floor), from the loop's own periods."""
    out = {}
    for name, a, b, _v in PHASES:
        reps = [SimpleNamespace(period_index=p.period_index, period=p.duration) for p in r.periods
                if a * DURATION <= p.start < b * DURATION]
        speeds = {p.period_index: float(r.output_speed[np.searchsorted(r.time, p.start)]) for p in r.periods}
        out[name] = ripple_floor(reps, speeds, k, shortest_period("adaptive"))
    return out


def test_the_default_demo_machine_tracks_every_phase_and_keeps_its_charge() -> None:
    r = _run("light-damping")
    floors = _floors(r, Parameters().spring_rate)
    for (name, _a, _b, v), (mean, rms) in zip(PHASES, _phase_errors(r).values(), strict=True):
        assert abs(mean) <= 0.06 * abs(v), (name, mean, rms)
        # The demo's own judgement: 10 % of |setpoint|, or 1.5 x the ripple floor where that is more
        # (the hold: the spring unwinds at the car's speed between pulses).
        assert rms <= tracking_bound(v, floors[name]), (name, mean, rms, floors[name])
    assert floors["hold"] > 0.1 * PHASES[1][3], "the hold's floor is what makes 10 % out of reach there"
    assert r.state_of_charge[-1] > 0.7


def test_the_ripple_floor_is_the_rms_of_a_sawtooth() -> None:
    # A sawtooth of height k * omega3 * T has the RMS k * omega3 * T / sqrt(12) about its mean.
    k, w, T = 995.0, 11.0, 0.01
    t = (np.arange(100_000) + 0.5) / 100_000 * T
    saw = -k * w * t
    assert ripple_floor([SimpleNamespace(period_index=0, period=0.05)], {0: w}, k, T) == pytest.approx(
        float(np.std(saw)), rel=1e-6)


def test_the_papers_machine_drains_its_flywheel_in_the_launch() -> None:
    r = _run("paper")
    launch_end = PHASES[0][2] * DURATION
    assert r.state_of_charge[np.searchsorted(r.time, launch_end)] < 0.02
    hold_mean, _ = _phase_errors(r)["hold"]
    assert hold_mean < -0.9 * PHASES[1][3]  # next to no torque left to hold with


@pytest.mark.parametrize("machine", sorted(MACHINES))
def test_every_demo_machine_is_a_valid_parameter_set(machine: str) -> None:
    Parameters().replace(**MACHINES[machine].overrides)


def test_the_drive_cycle_scenario_takes_its_trace_length_and_its_own_machine(
        capsys: pytest.CaptureFixture[str]) -> None:
    from cvt_sim.demo import DRIVE_DURATION, parse_args

    steps, drive = parse_args([]), parse_args(["--scenario", "drive-cycle"])
    assert (steps.scenario, steps.duration, steps.machine) == ("steps", 12.0, "light-damping")
    assert (drive.duration, drive.machine) == (DRIVE_DURATION, "drive-cycle")
    assert parse_args(["--scenario", "drive-cycle", "--duration", "5"]).duration == 5.0
    with pytest.raises(SystemExit) as exc:
        parse_args(["--scenario", "drive-cycle", "--machine", "paper"])
    assert exc.value.code == 2
    assert "--machine = 'paper' applies to --scenario steps only" in capsys.readouterr().err


def test_the_drive_cycle_trace_is_as_long_as_the_demo_says() -> None:
    from pathlib import Path

    from cvt_sim.demo import DRIVE_DURATION, DRIVE_TRACE
    from cvt_sim.model.drivecycle import load_speed_trace

    trace = Path(__file__).resolve().parents[2] / "src" / "cvt_sim" / DRIVE_TRACE
    assert load_speed_trace(trace).duration == DRIVE_DURATION


def _summary(guard_held: int, tracks: bool) -> dict[str, object]:
    from cvt_sim.demo import Collected, summarize

    data = Collected(controller={"guard_held": str(guard_held), "solves": "600", "strategy": "optimal"})
    s = summarize(data, DURATION, realtime=True)
    phase = {"phase": "hold", "setpoint": 100.0, "periods": 130, "mean_torque_error": -19.0,
             "rms_torque_error": 72.6, "ripple_floor": 32.1, "bound": 48.2, "tracks": tracks,
             "work_into_vehicle_J": 2707.2, "flywheel_energy_change_J": -48674.6, "dissipated_J": 46081.7,
             "efficiency": 0.0555}
    s.update(phases=[phase], strategy="optimal", period_mode="adaptive", clock="realtime")
    return s


def test_a_real_time_summary_puts_a_missed_phase_down_to_the_solve_guard_where_it_held_the_periods(
        capsys: pytest.CaptureFixture[str]) -> None:
    from cvt_sim.demo import Collected, print_summary, summarize

    assert "controller" not in summarize(Collected(controller={"guard_held": "9", "solves": "10"}), DURATION,
                                         realtime=False)  # lockstep has no guard
    held = _summary(500, tracks=False)
    assert held["controller"] == {"guard_held": 500, "solves": 600}
    print_summary(held)
    out = capsys.readouterr().out
    assert "solve guard lengthened 500 of 600 periods" in out and "too long for the shortest period" in out
    print_summary(_summary(500, tracks=True))  # every phase tracked: the count alone
    print_summary(_summary(100, tracks=False))  # a miss the guard does not explain
    out = capsys.readouterr().out
    assert out.count("solve guard lengthened") == 2 and "too long" not in out
