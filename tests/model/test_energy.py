"""The energy account closes to rounding in every mode and over many periods."""

from __future__ import annotations

import numpy as np

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand


def _mixed_commands(n: int, seed: int = 3) -> list[PwmCommand]:
    rng = np.random.default_rng(seed)
    cmds = []
    for i in range(n):
        kind = i % 10
        if kind < 6:
            cmds.append(PwmCommand(Actuator.CLUTCH, float(rng.uniform(2e-6, 3e-4)), 0.05, 600.0))
        elif kind < 8:
            cmds.append(PwmCommand(Actuator.NONE, 0.0, 0.05, 0.0))
        else:
            cmds.append(PwmCommand(Actuator.BRAKE, float(rng.uniform(1e-3, 2e-2)), 0.05, -300.0))
    return cmds


def test_balance_over_100_mixed_periods() -> None:
    plant = Plant(Parameters(input_torque=40.0, load_torque=250.0))
    res = plant.run_periods(_mixed_commands(100), 0.001)
    modes = {Mode(m) for m in np.unique(res.samples.mode)}
    assert {Mode.ENGAGED, Mode.HELD, Mode.BRAKED} <= modes
    now = plant.stored()
    led = plant.ledger
    assert abs(led.relative_residual(now)) < 1e-9
    # Relative to the energy that actually moved, not just the flywheel's store.
    moved = led.dissipated + abs(led.load_work) + abs(led.input_work)
    assert abs(led.residual(now)) < 1e-9 * moved
    # Per period the reports close too.
    for r in res.periods:
        d = r.stored_end.total - r.stored_start.total
        assert abs(d - (r.input_work - r.load_work - r.dissipated)) < 1e-9 * max(
            r.stored_start.total, r.dissipated, 1.0)


def test_balance_through_regeneration_and_stall() -> None:
    # Drain the flywheel with long pulses (it stalls), then brake regeneratively.
    plant = Plant(Parameters(load_torque=-100.0, initial_output_speed=20.0))
    cmds = [PwmCommand(Actuator.CLUTCH, 0.02, 0.05, 600.0)] * 20 + \
        [PwmCommand(Actuator.BRAKE, 0.01, 0.05, -500.0)] * 40
    res = plant.run_periods(cmds, 0.001)
    causes = {c.cause for c in res.mode_changes}
    assert "flywheel_stall" in causes
    assert np.all(np.isfinite(res.samples.state))
    assert np.all(res.samples.state[:, 2] >= 0.0)  # the flywheel never turns backwards
    now = plant.stored()
    assert abs(plant.ledger.relative_residual(now)) < 1e-9
    moved = plant.ledger.dissipated + abs(plant.ledger.load_work)
    assert abs(plant.ledger.residual(now)) < 1e-9 * moved


def test_runtime_parameter_change_is_accounted() -> None:
    plant = Plant()
    plant.run_periods([PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0)])
    plant.set_parameters(plant.params.replace(spring_rate=1500.0))
    plant.run_periods([PwmCommand(Actuator.CLUTCH, 0.0001, 0.05, 600.0)] * 5)
    assert plant.ledger.parameter_steps != 0.0
    assert abs(plant.ledger.relative_residual(plant.stored())) < 1e-9
