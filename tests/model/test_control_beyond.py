"""Road load, drive cycle, switching limits, adaptive period and the predictive strategy (no ROS)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cvt_sim.model import Actuator, Parameters, Plant, PwmCommand
from cvt_sim.model.closedloop import run_closed_loop
from cvt_sim.model.drivecycle import load_speed_trace, torque_demand
from cvt_sim.model.predictive import PredictiveSettings, solve_horizon
from cvt_sim.model.roadload import GRAVITY, RoadLoad, state_of_charge
from cvt_sim.model.strategy import ControllerSettings, PeriodMode, Strategy
from cvt_sim.model.switching import ActuatorLimits, AdaptivePeriod

ROOT = Path(__file__).resolve().parents[2]
ROAD = {"load_torque": 0.0, "rolling_resistance": 0.01, "drag_area": 0.66}


# -- road load -------------------------------------------------------------------
def test_road_load_terms_by_hand() -> None:
    road = RoadLoad(mass=1500.0, wheel_radius=0.375, rolling_resistance=0.01, drag_area=0.66,
                    air_density=1.2, grade_percent=5.0)
    v = 10.0
    a = math.atan(0.05)
    f = 0.01 * 1500 * GRAVITY * math.cos(a) + 0.5 * 1.2 * 0.66 * v * v + 1500 * GRAVITY * math.sin(a)
    assert road.force(v) == pytest.approx(f, rel=1e-12)
    assert road.torque(v / 0.375) == pytest.approx(0.375 * f, rel=1e-12)
    # Drag and rolling oppose the motion; grade does not care about its direction.
    flat = RoadLoad(rolling_resistance=0.01, drag_area=0.66)
    assert flat.force(-v) == pytest.approx(-flat.force(v))
    # At rest the rolling term is no static friction: it vanishes.
    assert flat.force(0.0) == 0.0
    assert not RoadLoad().active


def test_paper_car_is_the_output_inertia() -> None:
    p = Parameters()
    assert p.vehicle_mass * p.wheel_radius ** 2 == pytest.approx(p.output_inertia, rel=1e-3)
    assert not p.road_load_active  # the paper's Tout is constant


def test_plant_holds_the_road_load_per_period_and_updates_it_at_boundaries() -> None:
    p = Parameters().replace(**ROAD, initial_output_speed=20.0)
    plant = Plant(p)
    road = RoadLoad.from_params(p)
    assert plant.load_torque == pytest.approx(road.torque(20.0))
    res = plant.run_periods([PwmCommand(period=0.05)] * 4)
    for rep in res.periods:
        # Load work over each period = the load held at its start times the output angle it turned.
        assert rep.load_work > 0.0
    assert plant.load_torque == pytest.approx(road.torque(float(plant.state[3])), rel=1e-12)
    # Coasting: drag and rolling slow the car, and the energy balance still closes.
    assert plant.state[3] < 20.0
    assert abs(plant.ledger.relative_residual(plant.stored())) < 1e-9


def test_state_of_charge_is_energy_relative_to_rated() -> None:
    p = Parameters()
    assert state_of_charge(p, p.flywheel_rated_speed) == 1.0
    assert state_of_charge(p, 0.5 * p.flywheel_rated_speed) == pytest.approx(0.25)


# -- drive cycle -----------------------------------------------------------------
def test_drive_cycle_demand_follows_newton() -> None:
    trace = load_speed_trace(ROOT / "src/cvt_sim/scenarios/urban_short.csv")
    p = Parameters().replace(**ROAD)
    d = torque_demand(trace, p, smoothing=0.0)
    # Mid-way up the first ramp (2-7 s, 0 -> 3 m/s): a = 0.6 m/s^2.
    t = 4.5
    v = trace.at(t)
    want = p.output_inertia * 0.6 / p.wheel_radius + RoadLoad.from_params(p).torque(v / p.wheel_radius)
    assert d.at(t) == pytest.approx(want, rel=1e-9)
    smooth = torque_demand(trace, p)
    assert np.max(np.abs(np.diff(smooth.torque))) < np.max(np.abs(np.diff(d.torque)))
    assert smooth.torque.min() < 0.0  # braking: regenerative


@pytest.mark.parametrize("text, field", [
    ("t,speed\n0,0\n1,nan\n", "speed"),
    ("t,speed\n0,0\n0,1\n", "t = 0.0"),
    ("time,v\n0,0\n", "columns t"),
    ("t,speed\n1,0\n2,1\n", "t = 0"),
])
def test_bad_speed_traces_are_refused_naming_the_field(tmp_path: Path, text: str, field: str) -> None:
    f = tmp_path / "cycle.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=field):
        load_speed_trace(f)


# -- switching limits and period -----------------------------------------------------
def test_dwell_projection() -> None:
    lim = ActuatorLimits(min_dwell=1e-4, max_duty=1.0)
    P = 0.05
    assert lim.project(0.0, P) == 0.0
    assert lim.project(4e-5, P) == 0.0       # nearer 0 than the dwell
    assert lim.project(6e-5, P) == 1e-4      # nearer the dwell
    assert lim.project(3e-4, P) == 3e-4
    assert lim.project(P - 4e-5, P) == P     # an off-time shorter than the dwell: stay on
    assert lim.project(P - 6e-5, P) == P - 1e-4
    capped = ActuatorLimits(min_dwell=1e-4, max_duty=0.5)
    assert capped.project(0.04, P) == 0.025
    for u in np.linspace(0, P, 101):
        v = lim.project(float(u), P)
        assert v == 0.0 or v == P or 1e-4 <= v <= P - 1e-4
    with pytest.raises(ValueError, match="max_duty"):
        ActuatorLimits(max_duty=0.0)
    with pytest.raises(ValueError, match="min_dwell"):
        ActuatorLimits(min_dwell=-1.0)


def test_adaptive_period_shortens_with_speed_within_limits() -> None:
    law = AdaptivePeriod(min_period=0.01, max_period=0.05, step=0.001, ripple_fraction=0.05)
    k = 995.0
    assert law.period(0.0, 600.0, k) == 0.05          # standstill: the longest
    p1 = law.period(0.5, 600.0, k)
    p2 = law.period(2.0, 600.0, k)
    assert 0.01 <= p2 < p1 <= 0.05
    assert law.period(50.0, 600.0, k) == 0.01         # never below min_period
    assert round(p1 * 1e9) % 1_000_000 == 0           # whole steps
    assert law.period(0.5, 1200.0, k) >= p1           # more torque tolerates a longer period
    with pytest.raises(ValueError, match="min_pwm_period"):
        AdaptivePeriod(min_period=0.0)
    with pytest.raises(ValueError, match="max_pwm_period"):
        AdaptivePeriod(min_period=0.02, max_period=0.01)


# -- predictive --------------------------------------------------------------------
def _moving_plant() -> Plant:
    plant = Plant(Parameters().replace(**ROAD))
    plant.run_periods([PwmCommand(), PwmCommand(Actuator.CLUTCH, 3e-4, 0.05, 600.0)] + [
        PwmCommand(Actuator.CLUTCH, 6e-5, 0.05, 600.0)] * 5)
    return plant


@pytest.mark.parametrize("dwell, duty", [(5e-5, 1.0), (2e-4, 1.0), (0.0, 0.002)])
def test_predictive_plan_obeys_the_limits(dwell: float, duty: float) -> None:
    plant = _moving_plant()
    lim = ActuatorLimits(min_dwell=dwell, max_duty=duty)
    plan = solve_horizon(plant, [600.0, 650.0, 700.0], 0.02, limits=lim, settings=PredictiveSettings(horizon=3))
    for u in plan.on_times:
        assert lim.allows(u, 0.02), u
        assert u <= duty * 0.02 + 1e-15
    # No predicted pulse winds the spring past its capacity.
    q = plant.clone()
    for rep in q.run_periods([plan.command(j) for j in range(3)]).periods:
        assert rep.peak_torque <= plant.params.max_spring_torque


def test_predictive_plan_is_no_worse_than_the_threshold_start() -> None:
    from cvt_sim.model import threshold_on_time

    plant = _moving_plant()
    refs = [600.0, 600.0]
    plan = solve_horizon(plant, refs, 0.02, limits=ActuatorLimits(min_dwell=0.0))
    q = plant.clone()
    cost = 0.0
    for r in refs:
        u = threshold_on_time(q, r, margin=0.0, period=0.02)
        cost += q.run_periods([PwmCommand(Actuator.CLUTCH, u, 0.02, r)]).periods[0].tracking_error ** 2
    q2 = plant.clone()
    got = sum(rep.tracking_error ** 2 for rep in q2.run_periods([plan.command(j) for j in range(2)]).periods)
    assert got <= cost * 1.0001
    assert plan.solve_time > 0.0 and plan.evaluations > 0


def test_the_trend_guess_follows_a_line_or_an_alternation() -> None:
    from cvt_sim.model.strategy import trend_guess

    assert trend_guess([1.0]) is None
    assert trend_guess([3.0, 2.0]) == 4.0
    assert trend_guess([5.0, 4.0, 3.0, 2.0, 1.0]) == 6.0
    # Braking: the answers alternate between two lengths (the latest first), each on its own line.
    assert trend_guess([10.3, 20.0, 10.2, 20.1, 10.1]) == pytest.approx(19.9, abs=1e-12)


def test_a_foretold_plan_is_the_same_plan_to_the_searchs_tolerance_in_fewer_batches(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import cvt_sim.model.predictive as predictive

    calls: list[int] = []
    real = predictive.predict_periods

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(predictive, "predict_periods", counted)
    plant, refs, settings = _moving_plant(), [1500.0, 1500.0], PredictiveSettings()  # (it pulses in both)
    first = solve_horizon(plant, refs, 0.01)
    calls.clear()
    warm = solve_horizon(plant, refs, 0.01, warm=first.on_times)
    warm_calls = len(calls)
    calls.clear()
    foretold = solve_horizon(plant, refs, 0.01, warm=first.on_times, trend=[u + 3e-8 for u in warm.on_times])
    for a, b in zip(foretold.on_times, warm.on_times, strict=True):
        assert abs(a - b) <= 2.0 * settings.xatol
    assert foretold.cost == pytest.approx(warm.cost, rel=1e-4)  # (1e-7 s of on-time moves it ~1e-5)
    # One batch per period's search (two predictions for the first: its period and the next), the
    # prefix of the warm plan's first on-time, and no batch for the branches' first periods
    # (each search's first batch holds them).
    assert len(calls) == 4 < warm_calls, (len(calls), warm_calls)


@pytest.mark.parametrize("terminal", [0, 1, 2])
def test_predictive_cost_counts_its_terminal_periods_in_batch_and_one_by_one_alike(terminal: int) -> None:
    from cvt_sim.model import threshold_on_time
    from cvt_sim.model.predictive import _HorizonSearch

    plant, refs, period = _moving_plant(), [600.0, 650.0], 0.02
    lim, settings = ActuatorLimits(min_dwell=5e-5), PredictiveSettings(horizon=2, terminal_periods=terminal)
    plan = solve_horizon(plant, refs, period, limits=lim, settings=settings)
    # The plan's cost, rebuilt on a plant: its two periods, then `terminal` under the threshold rule.
    q = plant.clone()
    want = sum(rep.tracking_error ** 2 for rep in q.run_periods([plan.command(j) for j in range(2)]).periods)
    for _ in range(terminal):
        u = lim.project(min(threshold_on_time(q, refs[-1], margin=0.0, period=period), lim.highest(period)), period)
        want += q.run_periods([PwmCommand(Actuator.CLUTCH, u, period, refs[-1])]).periods[0].tracking_error ** 2
    assert plan.cost == pytest.approx(want, rel=1e-9)
    # The batch scores candidates as the one-by-one run does, terminal periods included.
    search = _HorizonSearch(plant, refs, period, lim, settings)
    us = np.linspace(1e-4, 2e-3, 7)
    batch = search.costs(search.root, 0, us, plan.on_times[1:])
    one_by_one = [search.run(plant, 0, [float(u), *plan.on_times[1:]])[0] for u in us]
    assert batch == pytest.approx(one_by_one, rel=1e-9)
    assert len({round(float(c), 3) for c in batch}) == len(us)  # candidates that differ, not one value


def test_predictive_tracks_a_moving_reference_better_than_the_paper_rule() -> None:
    p = Parameters().replace(**ROAD)
    ref = lambda t: 400.0 + 200.0 * math.sin(2.0 * math.pi * t)
    out = {}
    for strat in (Strategy.THRESHOLD, Strategy.PREDICTIVE):
        res = run_closed_loop(p, ref, 1.0, settings=ControllerSettings(strategy=strat))
        m = res.time >= 0.05
        out[strat] = float(np.sqrt(np.mean((res.spring_torque[m] - res.reference[m]) ** 2)))
        assert np.all(np.isfinite(res.spring_torque))
        if strat is Strategy.PREDICTIVE:
            assert min(r.duration for r in res.periods[1:]) < 0.05  # the period adapted
    assert out[Strategy.PREDICTIVE] < 0.7 * out[Strategy.THRESHOLD]


def test_period_mode_auto_adapts_only_for_predictive() -> None:
    assert ControllerSettings(strategy=Strategy.PREDICTIVE).adapts
    assert not ControllerSettings(strategy=Strategy.THRESHOLD).adapts
    assert ControllerSettings(strategy=Strategy.OPTIMAL, period_mode=PeriodMode.ADAPTIVE).adapts


def test_sliding_overrunning_clutch_does_not_stall_the_plant() -> None:
    """Flywheel and output creeping together (the state a drained drive cycle reached), delta = 0 and a
    vanishing load: the over-running clutch flip-flops. Held 1 ns per flip it took 25 s per period."""
    p = Parameters().replace(**ROAD)
    plant = Plant(p, PwmCommand(Actuator.CLUTCH, 0.0, 0.05, 56.0))
    plant.set_state(np.array([9706.612019085129, 74.2310439345147, 2.7362808295963786e-09,
                              2.736420479138861e-09, 74.2310439345147]))
    plant.set_torques(load_torque=1.134163760976766e-06)
    before = plant.ledger.residual(plant.stored())  # set_state moved the stores, not the ledger
    res = plant.advance_to(0.05)
    assert len(res.mode_changes) < 5000
    assert np.all(np.isfinite(plant.state))
    assert abs(plant.ledger.residual(plant.stored()) - before) < 1e-6


def test_period_floor_keeps_adaptive_periods_above_the_solve_time() -> None:
    from cvt_sim.model.strategy import PwmController

    plant = Plant(Parameters().replace(**ROAD, initial_output_speed=10.0))
    ctrl = PwmController(ControllerSettings(strategy=Strategy.PREDICTIVE))
    fast = ctrl.choose_period(plant, 600.0, 0.05)
    assert fast == pytest.approx(0.01)  # the law's minimum at this speed
    ctrl.period_floor = 0.0234
    assert ctrl.choose_period(plant, 600.0, 0.05) == pytest.approx(0.024)  # whole steps, above the floor
    ctrl.period_floor = 1.0
    assert ctrl.choose_period(plant, 600.0, 0.05) == pytest.approx(0.05)  # never past max_pwm_period


@pytest.mark.parametrize("fit", [True, False])
def test_fit_horizon_drops_one_period_where_the_guard_holds_most_periods_up(fit: bool) -> None:
    from cvt_sim.model.strategy import FIT_SHARE, FIT_WINDOW, PwmController

    plant = Plant(Parameters().replace(**ROAD, initial_output_speed=10.0))
    ctrl = PwmController(ControllerSettings(strategy=Strategy.PREDICTIVE,
                                            predictive=PredictiveSettings(horizon=3, fit_horizon=fit)))
    for _ in range(FIT_WINDOW):  # simulated time: no floor, nothing counted
        ctrl.choose_period(plant, 600.0, 0.05)
    assert not ctrl.fit_horizon() and ctrl.horizon == 3
    # A floor the rule's choice (10 ms at this speed) stays above in just FIT_SHARE of the window: kept.
    held = int(FIT_SHARE * FIT_WINDOW)
    for i in range(FIT_WINDOW):
        ctrl.period_floor = 0.005 if i < FIT_WINDOW - held else 0.03
        ctrl.choose_period(plant, 600.0, 0.05)
    assert not ctrl.fit_horizon() and ctrl.horizon == 3
    # Held up one decision more than that: one period shorter (where fit_horizon is on), then a fresh count.
    ctrl.period_floor = 0.03
    ctrl.choose_period(plant, 600.0, 0.05)
    assert ctrl.fit_horizon() is fit and ctrl.horizon == (2 if fit else 3)
    assert not ctrl.fit_horizon()
    for _ in range(FIT_WINDOW):
        ctrl.choose_period(plant, 600.0, 0.05)
    assert ctrl.fit_horizon() is fit and ctrl.horizon == (1 if fit else 3)
    for _ in range(FIT_WINDOW):
        ctrl.choose_period(plant, 600.0, 0.05)
    assert not ctrl.fit_horizon() and ctrl.horizon == (1 if fit else 3)  # never below one period
    cmd = ctrl.decide(plant.clone(), lambda tau: 600.0, 0.05)
    assert ctrl.plan is not None and len(ctrl.plan.on_times) == ctrl.horizon
    assert cmd.period == pytest.approx(0.03) and cmd.actuator is Actuator.CLUTCH
