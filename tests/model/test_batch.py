"""Batched period predictions against the plant's sequential path, and the searches built on them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from cvt_sim.model import Parameters, Plant, PwmCommand
from cvt_sim.model.batch import predict_periods
from cvt_sim.model.control import batch_squares, minimize_on_grid, minimize_on_grids, optimal_on_time
from cvt_sim.model.modes import N_STATE, Actuator, Mode

MACHINES = {"paper": {}, "light damper": {"damping_rate": 0.9162}}


def _moving_plant(params: Parameters, rng: np.random.Generator) -> Plant:
    plant = Plant(params, PwmCommand(period=0.05))
    on = float(rng.uniform(1e-4, 6e-4))
    plant.run_periods([PwmCommand(Actuator.CLUTCH, on, 0.05, 600.0)] * int(rng.integers(0, 40)))
    return plant


def _sequential(plant: Plant, cmd: PwmCommand) -> tuple[float, np.ndarray]:
    trial = plant.clone()
    report = trial.predict_period(cmd)
    trial.run_periods([cmd])
    return report.tracking_error, trial.state.copy()


@pytest.mark.parametrize("machine", MACHINES)
@pytest.mark.parametrize("actuator", [Actuator.CLUTCH, Actuator.BRAKE])
def test_batch_agrees_with_the_plant_where_it_says_exact(machine: str, actuator: Actuator) -> None:
    rng = np.random.default_rng(7)
    params = Parameters().replace(load_torque=100.0, **MACHINES[machine])
    checked = 0
    for _ in range(6):
        plant = _moving_plant(params, rng)
        period = float(rng.choice([0.01, 0.02, 0.05]))
        ref = float(rng.uniform(50.0, 1500.0)) * (1.0 if actuator is Actuator.CLUTCH else -0.5)
        ons = np.concatenate([[0.0, period], rng.uniform(0.0, min(period, 0.008), 10)])
        b = predict_periods(plant.tables, plant.augmented_state(), actuator, ons, period, ref)
        for i in np.flatnonzero(b.exact):
            err, state = _sequential(plant, PwmCommand(actuator, float(ons[i]), period, ref))
            assert b.tracking_error[i] == pytest.approx(err, rel=1e-11, abs=1e-9)
            scale = np.maximum(np.abs(state), 1.0)
            assert np.all(np.abs(b.end[i, :N_STATE] - state) <= 1e-9 * scale), (b.end[i, :N_STATE], state)
            checked += 1
    assert checked >= 30  # the rest: ratchet releases and stalls (see the next test)


@pytest.mark.parametrize(("load", "speed"), [(0.0, 10.0), (2000.0, 0.5), (3000.0, 0.3)])
@pytest.mark.parametrize("actuator", [Actuator.CLUTCH, Actuator.BRAKE])
def test_a_release_in_the_period_is_predicted_and_what_follows_it_too(
        load: float, speed: float, actuator: Actuator) -> None:
    # A barely wound spring while the car rolls: the ratchet (clutch) or the over-running
    # clutch (brake) lets go within the period, HELD or RELEASED -> FREE. Against a heavy
    # load the car then stops in FREE as well, and the ratchet catches it (ratchet_lock,
    # FREE -> HELD): the batch follows that chain too.
    params = Parameters().replace(load_torque=load, damping_rate=0.9162, initial_output_speed=speed)
    plant = Plant(params, PwmCommand(period=0.05))
    ref = 100.0 if actuator is Actuator.CLUTCH else -100.0
    ons = np.array([2e-6, 5e-6, 2e-5, 2e-3])
    b = predict_periods(plant.tables, plant.augmented_state(), actuator, ons, 0.05, ref)
    released = caught = 0
    for i, u in enumerate(ons.tolist()):
        cmd = PwmCommand(actuator, u, 0.05, ref)
        causes = [c.cause for c in plant.clone().run_periods([cmd]).mode_changes]
        assert b.exact[i], (u, causes)
        released += any(c in causes for c in ("ratchet_release", "overrun_release"))
        caught += "ratchet_lock" in causes
        err, state = _sequential(plant, cmd)
        assert b.tracking_error[i] == pytest.approx(err, rel=1e-11)
        assert np.allclose(b.end[i, :N_STATE], state, rtol=1e-11, atol=1e-12)
    if load == 0.0:
        assert released >= 3, "the short pulses here release within the period"
    if (load, actuator) == (3000.0, Actuator.BRAKE):
        assert caught >= 1, "against this load the car stops in the period and the ratchet catches it"


@pytest.mark.parametrize("speed", [-0.05, -1e-4, 0.0, 1e-4, 0.02])
def test_a_car_braked_to_rest_is_predicted_through_the_ratchet_catching_it(speed: float) -> None:
    # The car at rest or nearly, the spring wound backwards (regenerative braking), the
    # brake let go within the period: the over-running clutch lets go (RELEASED -> FREE),
    # and as the car stops or rolls back the ratchet catches it (FREE -> HELD), at once or
    # later in the period. The drive cycle's stops are this; there the batch once left most
    # candidates to the plant, a decision then taking ~100 ms.
    params = Parameters().replace(load_torque=40.0, damping_rate=0.9162)
    plant = Plant(params, PwmCommand(period=0.05))
    plant.set_state(np.array([0.0, 0.0, 1500.0, speed, -0.1]))
    checked = caught = 0
    for period in (0.01, 0.05):
        ons = np.linspace(0.0, period, 21)
        for ref in (-150.0, -20.0):
            b = predict_periods(plant.tables, plant.augmented_state(), Actuator.BRAKE, ons, period, ref)
            assert b.exact.mean() >= 0.9, (period, ref, b.exact)
            for i in np.flatnonzero(b.exact):
                cmd = PwmCommand(Actuator.BRAKE, float(ons[i]), period, ref)
                causes = [c.cause for c in plant.clone().run_periods([cmd]).mode_changes]
                caught += "ratchet_lock" in causes
                err, state = _sequential(plant, cmd)
                assert b.tracking_error[i] == pytest.approx(err, rel=1e-10, abs=1e-9), (period, ref, ons[i], causes)
                scale = np.maximum(np.abs(state), 1.0)
                assert np.all(np.abs(b.end[i, :N_STATE] - state) <= 1e-9 * scale), (causes, b.end[i], state)
                checked += 1
    assert checked >= 70
    assert caught >= 20, "the ratchet catches the car in most of these periods"


@pytest.mark.parametrize("actuator", [Actuator.CLUTCH, Actuator.BRAKE])
def test_a_period_that_coasts_in_free_is_predicted(actuator: Actuator) -> None:
    # The spring unwound while the car rolls (FREE): no pulse, or one so short it leaves
    # the spring as it was, coasts the period in FREE.
    params = Parameters().replace(load_torque=100.0, damping_rate=0.9162, initial_output_speed=10.0)
    plant = Plant(params, PwmCommand(period=0.01))
    assert plant.mode.name == "FREE"
    ons = np.array([0.0, 1e-7, 5e-5])
    ref = 100.0 if actuator is Actuator.CLUTCH else -100.0
    b = predict_periods(plant.tables, plant.augmented_state(), actuator, ons, 0.01, ref)
    assert b.exact[0], "a period in FREE throughout is the batch's, not left to the plant"
    for i, u in enumerate(ons.tolist()):
        if not b.exact[i]:
            continue
        err, state = _sequential(plant, PwmCommand(actuator, u, 0.01, ref))
        assert b.tracking_error[i] == pytest.approx(err, rel=1e-12)
        assert np.allclose(b.end[i, :N_STATE], state, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("machine", MACHINES)
def test_optimal_on_time_finds_the_sequential_searchs_minimum(machine: str) -> None:
    rng = np.random.default_rng(3)
    params = Parameters().replace(load_torque=100.0, **MACHINES[machine])
    for _ in range(8):
        plant = _moving_plant(params, rng)
        for actuator, ref in ((Actuator.CLUTCH, float(rng.uniform(50, 1500))),
                              (Actuator.BRAKE, -float(rng.uniform(50, 800)))):
            period = float(rng.choice([0.01, 0.02, 0.05]))
            on, cost = optimal_on_time(plant, ref, period=period, actuator=actuator, grid=24)

            def scalar(u: float, a: Actuator = actuator, r: float = ref, p: float = period) -> float:
                return plant.predict_period(PwmCommand(a, min(max(u, 0.0), p), p, r)).tracking_error

            _, old_cost = minimize_on_grid(scalar, 0.0, period, 24)
            assert cost == pytest.approx(scalar(on), rel=1e-12)  # what it reports is what the plant does
            assert cost <= old_cost * (1.0 + 1e-12)  # and no worse than Brent on the same grid


def test_a_guess_near_the_minimum_saves_batches_and_a_wrong_one_costs_none() -> None:
    def f(x: np.ndarray) -> np.ndarray:  # smooth, minimum at 0.3141; lower than at 0.8 (a local one)
        return np.asarray((x - 0.3141) ** 2 * (1.0 + 2.0 * x) * (x - 0.8) ** 2 + 1e-3 * (x - 0.3141) ** 2)

    def search(guesses: list[tuple[float, float]]) -> tuple[float, int]:
        calls = []

        def cost(xs: np.ndarray) -> np.ndarray:
            calls.append(xs.size)
            return f(xs)

        x, v = minimize_on_grids(cost, 0.0, 1.0, 24, xatol=1e-9, refine=16, guesses=guesses)
        assert v == pytest.approx(float(f(np.array([x]))[0]), rel=1e-15, abs=0)
        return x, len(calls)

    plain, plain_calls = search([])
    near, near_calls = search([(0.3141 + 2e-7, 1e-6)])
    assert abs(near - 0.3141) <= 2e-9 and abs(plain - 0.3141) <= 2e-9
    assert near_calls == 2 < plain_calls, (near_calls, plain_calls)
    wrong, wrong_calls = search([(0.8, 1e-6), (0.05, 1e-3)])  # a local minimum, and nothing
    assert abs(wrong - 0.3141) <= 2e-9 and wrong_calls == plain_calls

    def falling(xs: np.ndarray) -> np.ndarray:
        return np.asarray(1.0 - xs + 0.1 * xs ** 2)

    calls = []
    x, _ = minimize_on_grids(lambda xs: (calls.append(xs.size), falling(xs))[1], 0.0, 1.0, 24, xatol=1e-9,
                             guesses=[(1.0, 0.0)])
    assert x == 1.0 and len(calls) == 1  # the end cell is the guess's grid: a corner checked at once


def test_a_last_grid_on_a_foretold_minimum_ends_the_search_with_its_first_batch() -> None:
    def f(x: np.ndarray) -> np.ndarray:
        return np.asarray((x - 0.3141) ** 2 * (1.0 + 2.0 * x) + 1e-3 * x)

    def search(guesses: list[tuple[float, float]]) -> tuple[float, list[int]]:
        calls: list[int] = []

        def cost(xs: np.ndarray) -> np.ndarray:
            calls.append(xs.size)
            return f(xs)

        x, v = minimize_on_grids(cost, 0.0, 1.0, 24, xatol=1e-9, refine=16, guesses=guesses)
        assert v == float(f(np.array([x]))[0])
        return x, calls

    true_min = 0.3141 - 1e-3 / (2.0 * (1.0 + 2.0 * 0.3141))  # to first order: good to ~1e-7
    plain, plain_calls = search([])
    assert abs(plain - true_min) < 1e-6
    foretold, calls = search([(plain + 3e-9, 0.0)])  # (half-width 0: a last grid)
    assert abs(foretold - plain) <= 1e-9
    assert calls == [2 * 25 + 17], calls  # the first grid with its slopes' partners, the last grid without
    missed, missed_calls = search([(0.5, 0.0)])  # foretold wrong: the search goes on as without it
    assert missed == plain and len(missed_calls) == len(plain_calls)
    # Reaching an end of [lo, hi] it is no last grid (a dip beside the end must be looked for).
    _, end_calls = search([(2e-9, 0.0)])
    assert end_calls[0] == 2 * 25, end_calls


@pytest.mark.parametrize("reference", [100.0, 300.0])
def test_optimal_on_time_from_an_unwound_spring_finds_the_pulse_that_winds_it(reference: float) -> None:
    # The demo's hold: the car rolls on an unwound spring. Pulses too short to hold the spring
    # cost as much as none, so the cost is flat from 0 before its dip, all inside the grid's
    # first cell: a search that trusts the flat end keeps the clutch off all period.
    params = Parameters().replace(load_torque=100.0, damping_rate=0.9162, initial_output_speed=10.0)
    plant = Plant(params, PwmCommand(period=0.01))
    on, cost = optimal_on_time(plant, reference, period=0.01, actuator=Actuator.CLUTCH, grid=24)

    def scalar(u: float) -> float:
        return plant.predict_period(PwmCommand(Actuator.CLUTCH, min(max(u, 0.0), 0.01), 0.01, reference)).tracking_error

    brent_on, brent_cost = minimize_on_grid(scalar, 0.0, 0.01, 24)
    assert 0.0 < brent_on < 0.01 / 24, "the minimum lies inside the first cell"
    assert on == pytest.approx(brent_on, abs=2e-9)
    assert cost <= brent_cost * (1.0 + 1e-9)


def _all_exact_and_agreeing(plant: Plant, actuator: Actuator, ons: np.ndarray, period: float,
                            reference: float) -> list[list[Mode]]:
    """Every candidate is exact and agrees with the plant's own period; each one's mode changes."""
    b = predict_periods(plant.tables, plant.augmented_state(), actuator, ons, period, reference)
    modes = []
    for i, u in enumerate(ons.tolist()):
        cmd = PwmCommand(actuator, u, period, reference)
        modes.append([c.mode for c in plant.clone().run_periods([cmd]).mode_changes])
        assert b.exact[i], u
        err, state = _sequential(plant, cmd)
        assert b.tracking_error[i] == pytest.approx(err, rel=1e-11)
        assert np.allclose(b.end[i, :N_STATE], state, rtol=1e-11, atol=1e-12)
        assert b.end[i, 2] >= 0.0, "the flywheel turned backwards"
    return modes


@pytest.mark.parametrize("machine", MACHINES)
def test_a_pulse_that_drains_the_flywheel_to_rest_is_predicted(machine: str) -> None:
    # A long pulse from rest winds the spring until the flywheel stops against the ratchet
    # (ENGAGED -> STALLED), then the switch-off holds the spring (HELD).
    params = Parameters().replace(load_torque=100.0, **MACHINES[machine])
    plant = Plant(params, PwmCommand(period=0.05))
    modes = _all_exact_and_agreeing(plant, Actuator.CLUTCH, np.array([0.005, 0.03, 0.04, 0.05]), 0.05, 600.0)
    assert sum(Mode.STALLED in m for m in modes) == 3, "the three long pulses stall the flywheel"


@pytest.mark.parametrize("actuator", [Actuator.CLUTCH, Actuator.BRAKE])
def test_a_flywheel_caught_by_the_ratchet_in_the_rest_of_a_period_is_predicted(actuator: Actuator) -> None:
    # A car rolling back under a heavy load, the spring wound backwards, a nearly empty flywheel:
    # after the pulse, RELEASED drains the flywheel to rest (-> RELEASED_AT_REST), the car unwinds
    # the spring (-> FREE) and the ratchet takes it (-> HELD), all within the period.
    plant = Plant(Parameters().replace(load_torque=2103.68), PwmCommand(period=0.05))
    plant.set_state(np.array([0.0, 0.0, 22.03, 0.0, -0.1566]))
    modes = _all_exact_and_agreeing(plant, actuator, np.array([0.0, 0.0014, 0.004, 0.012, 0.016]), 0.05, -200.0)
    assert sum(Mode.RELEASED_AT_REST in m for m in modes) >= 4, "the ratchet catches the flywheel"


@pytest.mark.parametrize("actuator", [Actuator.CLUTCH, Actuator.BRAKE])
def test_a_flywheel_run_down_by_a_drag_is_predicted(actuator: Actuator) -> None:
    # Tin < 0 on a slow flywheel: it stops in the pulse (STALLED, BRAKED_AT_REST) or after it
    # (HELD_AT_REST), and the over-running clutch holds it at rest with the shaft.
    plant = Plant(Parameters().replace(input_torque=-10.0, load_torque=50.0), PwmCommand(period=0.05))
    plant.set_state(np.array([0.0, 0.0, 0.5, 2.0, 0.3]))
    modes = _all_exact_and_agreeing(plant, actuator, np.array([0.0, 0.001, 0.01, 0.03, 0.05]), 0.05, 100.0)
    assert sum(Mode.HELD_AT_REST in m or Mode.BRAKED_AT_REST in m for m in modes) >= 4


@pytest.mark.parametrize(("name", "f", "x_min"), [
    # smooth, with a cubic term: no parabola's vertex is the minimum
    ("smooth", lambda x: (x - 0.3141) ** 2 * (1.0 + 2.0 * x), 0.3141),
    # a kink at the minimum: no cubic fits there, and the slopes jump
    ("kink", lambda x: np.abs(x - 0.2718) + 0.1 * (x - 0.2718) ** 2, 0.2718),
    # steep on one side of the minimum, flat on the other (an event's onset)
    ("onset", lambda x: np.where(x < 0.6, (0.6 - x) * 5.0, 0.0) + (x - 0.6) ** 2, 0.6),
    # rising out of an end of the interval, with a dip inside the first cell that no grid point
    # sees (the hold's cost: a pulse too short to wind the spring, then one that holds it)
    ("dip beside an end", lambda x: 1.0 + 1e-3 * x - 0.9 * np.exp(-((x - 0.02) / 0.005) ** 2)
     + 5.0 * np.sqrt(np.maximum(x - 0.03, 0.0)), 0.02 - 1e-3 * 0.005 ** 2 / 1.8),  # (the slope moves it)
])
def test_grid_search_finds_the_minimum_to_its_tolerance(name: str, f: Any, x_min: float) -> None:
    calls = []

    def cost(xs: np.ndarray) -> np.ndarray:
        calls.append(xs.size)
        return np.asarray(f(xs), dtype=float)

    x, v = minimize_on_grids(cost, 0.0, 1.0, 24, xatol=1e-9, refine=32)
    assert abs(x - x_min) <= 2e-9, (name, x - x_min)
    assert v == pytest.approx(float(f(np.array([x]))[0]), rel=1e-15, abs=0)
    if name == "smooth":  # the slopes' cubic skips rounds a grid alone needs (six)
        assert len(calls) <= 4, calls


def test_the_controllers_guesses_leave_every_optimal_decision_where_a_fresh_search_puts_it() -> None:
    # The controller hands each optimal search its recent answers as guesses; across a launch and
    # regenerative braking every decision is as good as a search without guesses makes, and the
    # same one to its 1 ns tolerance wherever the cost is not flat there (the first braking
    # periods: a brake on a spring wound forward does nothing, however long).
    from cvt_sim.model.engine import run_period
    from cvt_sim.model.strategy import ControllerSettings, PeriodMode, PwmController, Strategy

    params = Parameters().replace(load_torque=100.0, damping_rate=0.9162)
    ctrl = PwmController(ControllerSettings(strategy=Strategy.OPTIMAL, period_mode=PeriodMode.FIXED))
    plant = Plant(params, PwmCommand(period=0.01))
    guided = sharp = 0
    for k in range(160):
        ref = 600.0 if k < 100 else -400.0
        model = plant.clone()
        model.advance_to(model.period_end)
        cmd = ctrl.decide(model, lambda tau, v=ref: v, 0.01)
        actuator = Actuator.CLUTCH if ref > 0 else Actuator.BRAKE
        fresh, norm = optimal_on_time(model, ref, period=0.01, actuator=actuator, grid=24)
        squares = batch_squares(model, actuator, 0.01, ref)(np.array([cmd.on_time, fresh - 1e-6, fresh + 1e-6]))
        if min(squares[1:]) > squares[0] * (1.0 + 1e-9):  # not flat around the minimum
            assert cmd.on_time == pytest.approx(fresh, abs=2e-9), k
            sharp += 1
        else:
            assert math.sqrt(squares[0]) == pytest.approx(norm, rel=1e-9), k
        guided += len(ctrl.recent_on[1]) > 1
        run_period(plant, 1_000_000)
        plant.apply_at_boundary(cmd)
    assert guided >= 150 and sharp >= 100, (guided, sharp)
