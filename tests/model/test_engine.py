"""The period engine: one call per period, the same as stepping sample by sample."""

from __future__ import annotations

import numpy as np
import pytest

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand
from cvt_sim.model.engine import grid_times_ns, run_period
from cvt_sim.model.samples import WORK_DISSIPATED, WORK_INPUT, WORK_LOAD

SAMPLE_NS = 1_000_000

COMMANDS = ([PwmCommand(Actuator.CLUTCH, 4e-4, 0.05, 600.0)] * 6 + [PwmCommand(Actuator.NONE, 0.0, 0.02, 0.0)] * 3
            + [PwmCommand(Actuator.BRAKE, 2e-3, 0.03, -400.0)] * 6 + [PwmCommand(Actuator.CLUTCH, 3.3e-4, 0.05, 100.0)])


def _stepped(params: Parameters) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
    """The plant stepped one sample at a time, each command latched at its boundary."""
    plant = Plant(params)
    states, ledgers = [], []
    k = 0
    for cmd in COMMANDS:
        plant.apply_at_boundary(cmd)
        end_ns = plant.period_start_ns + cmd.period_ns
        while k * SAMPLE_NS < end_ns:
            plant.advance_to(k * SAMPLE_NS / 1e9)
            states.append(plant.sample().state[0].copy())
            led = plant.ledger
            ledgers.append((led.input_work, led.load_work, led.dissipated))
            k += 1
        plant.advance_to(end_ns / 1e9)
    return states, ledgers


def test_a_period_in_one_call_equals_stepping_sample_by_sample() -> None:
    params = Parameters().replace(load_torque=100.0, input_torque=50.0)
    plant = Plant(params)
    runs = [run_period(plant, SAMPLE_NS, cmd) for cmd in COMMANDS]
    states, ledgers = _stepped(params)
    x = np.vstack([r.samples.state for r in runs])
    work = np.vstack([r.samples.work for r in runs])
    assert x.shape == (len(states), 5)
    scale = 1.0 + np.abs(np.array(states))
    assert np.max(np.abs(x - np.array(states)) / scale) < 1e-11
    led = np.array(ledgers)
    assert np.allclose(work[:, [WORK_INPUT, WORK_LOAD, WORK_DISSIPATED]], led, rtol=1e-11, atol=1e-6)
    # Every sample's energy balance closes to rounding (here ~2e-15 of the energy stored).
    for r in runs:
        assert np.all(np.abs(r.residual) <= 1e-13 * float(r.stored.sum(axis=1).max()))


def test_samples_lie_on_the_grid_and_the_boundary_sample_opens_the_next_period() -> None:
    plant = Plant()
    first = run_period(plant, SAMPLE_NS, PwmCommand(Actuator.CLUTCH, 3e-4, 0.0335, 600.0))
    second = run_period(plant, SAMPLE_NS, PwmCommand(Actuator.CLUTCH, 3e-4, 0.0335, 600.0))
    assert first.times_ns.tolist() == list(range(0, 34_000_000, SAMPLE_NS))
    assert second.times_ns[0] == 34_000_000 and second.period_start_ns == 33_500_000
    assert second.offsets[0] == pytest.approx(0.0005, abs=1e-15)
    assert first.report.period_index == 0 and second.report.period_index == 1
    assert first.samples.mode[0] == Mode.ENGAGED and first.samples.mode[1] == Mode.HELD
    assert first.mode_changes[0].cause == "command"


def test_the_rest_of_a_period_from_where_the_plant_stands() -> None:
    cmd = PwmCommand(Actuator.CLUTCH, 3e-4, 0.05, 600.0)
    whole = run_period(Plant(), SAMPLE_NS, cmd)
    plant = Plant()
    plant.apply_at_boundary(cmd)
    plant.advance_to(0.0201)
    rest = run_period(plant, SAMPLE_NS)
    assert rest.times_ns[0] == 21_000_000 and rest.report.period_index == 0
    assert np.allclose(rest.samples.state, whole.samples.state[21:], rtol=1e-12)
    with pytest.raises(ValueError, match="latched at a period boundary"):
        plant.advance_to(0.06)
        run_period(plant, SAMPLE_NS, cmd)
    # Standing on a sample instant (whose float time rounds past it): the rest starts after it.
    plant = Plant()
    plant.apply_at_boundary(cmd)
    plant.advance_to(0.05)
    plant.advance_to(0.06)
    assert plant.time > 0.06
    rest = run_period(plant, SAMPLE_NS)
    assert rest.times_ns[0] == 61_000_000
    # No sample left in the period (a coarse grid): an empty run, its report whole.
    plant = Plant()
    plant.apply_at_boundary(cmd)
    plant.advance_to(0.041)
    rest = run_period(plant, 20_000_000)
    assert len(rest) == 0 and rest.samples.work is not None and rest.report.duration == 0.05


def test_grid_times() -> None:
    assert grid_times_ns(0, 3, 1).tolist() == [0, 1, 2]
    assert grid_times_ns(5, 25, 10).tolist() == [10, 20]
    with pytest.raises(ValueError, match="sample_ns"):
        grid_times_ns(0, 10, 0)
