"""Plant behaviour: switch placement, command timing, sampling, and two engines agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand, sample_grid
from reference_ivp import Machine, simulate


def test_command_takes_effect_at_the_next_period_boundary() -> None:
    plant = Plant()
    plant.advance_to(0.02)
    plant.set_command(PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0))
    res = plant.advance_to(0.12)
    on = [c for c in res.mode_changes if c.mode is Mode.ENGAGED]
    off = [c for c in res.mode_changes if c.cause == "switch_off"]
    assert [c.time for c in on] == [0.05, 0.1]          # kept every period, like a hardware timer
    assert [c.time for c in off] == [0.05 + 0.0003, 0.1 + 0.0003]


def test_stepping_in_small_increments_changes_nothing() -> None:
    # A real-time plant advances 1 ms at a time; the result must not depend on it.
    cmds = [PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0), PwmCommand(Actuator.CLUTCH, 0.00001, 0.05, 600.0)]
    a = Plant()
    ra = a.run_periods(cmds, 0.001)
    b = Plant(command=cmds[0])
    b.set_command(cmds[1])
    rows, reports = [], []
    for t in sample_grid(0.0, 0.1, 0.001):
        rows.append(b.sample().state[0])
        reports += b.advance_to(t + 0.001).periods
    x = np.array(rows)
    # Composing 100 exact 1 ms steps rounds a little differently, nothing more.
    assert np.max(np.abs(x - ra.samples.state) / (1.0 + np.abs(ra.samples.state))) < 1e-10
    assert [r.tracking_error for r in reports] == pytest.approx([r.tracking_error for r in ra.periods], rel=1e-9)


def test_samples_at_arbitrary_times_are_exact() -> None:
    plant = Plant()
    cmd = PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0)
    plant.set_command(cmd)
    plant.apply_at_boundary(cmd)
    times = np.sort(np.random.default_rng(0).uniform(0.0, 0.05, 50))
    s = plant.advance_to(0.05, times)
    ref, _ = simulate(Machine(), [0, 0, 2100.0, 0, 0], [("clutch", 0.0003, 0.05)], times, rtol=1e-12, atol=1e-14)
    assert np.allclose(s.samples.state, ref, rtol=1e-9, atol=1e-9)
    assert np.all(s.samples.mode[times < 0.0003] == Mode.ENGAGED)
    assert np.all(s.samples.mode[times >= 0.0003] == Mode.HELD)


def test_agrees_with_solve_ivp_over_mixed_periods() -> None:
    cmds = [("clutch", 0.0003, 0.05)] + [("clutch", 0.00001, 0.05)] * 5 + [("none", 0.0, 0.05)] * 3 + \
        [("brake", 0.001, 0.05)] * 3
    ts = sample_grid(0.0, 0.6, 0.001)
    ref, _ = simulate(Machine(), [0, 0, 2100.0, 0, 0], cmds, ts)
    plant = Plant()
    res = plant.run_periods([PwmCommand(Actuator[a.upper()], o, p, 600.0) for a, o, p in cmds], 0.001)
    scale = 1.0 + np.abs(ref)
    assert np.nanmax(np.abs(res.samples.state - ref) / scale) < 1e-8


@pytest.mark.parametrize(("machine", "x0", "cmds", "held_in"), [
    # a car rolling back drags a nearly empty flywheel to rest in RELEASED
    (Machine(t_out=2103.68), [0, 0, 22.03, 0, -0.1566], [("clutch", 0.0014, 0.05)] * 3, "RELEASED_AT_REST"),
    # a drag on the flywheel (Tin < 0), spring wound: HELD, then held at rest
    (Machine(t_in=-10.0, t_out=0.0), [0, 0, 0.1, 0, 0.2], [("none", 0.0, 0.05)] * 2, "HELD_AT_REST"),
    # a drag, with clutch and brake pulses
    (Machine(t_in=-10.0, t_out=50.0), [0, 0, 0.5, 2.0, 0.3],
     [("clutch", 0.01, 0.05), ("brake", 0.02, 0.05), ("brake", 0.001, 0.05), ("clutch", 0.03, 0.05),
      ("none", 0.0, 0.05)], "BRAKED_AT_REST"),
    # held at rest from the start, then let go where the spring would turn the flywheel forwards
    (Machine(b=500.0, t_out=-2000.0), [0, 0, 0, -1.2, -0.5], [("none", 0.0, 0.1)], "RELEASED"),
])
def test_agrees_with_solve_ivp_where_the_flywheel_is_held_at_rest(machine: Machine, x0: list[float],
                                                                  cmds: list[tuple[str, float, float]],
                                                                  held_in: str) -> None:
    ts = sample_grid(0.0, sum(c[2] for c in cmds), 1e-4)
    ref, changes = simulate(machine, x0, cmds, ts)
    assert held_in in [mode for _, mode in changes], "the reference passes through the case"
    p = Parameters().replace(input_torque=machine.t_in, load_torque=machine.t_out, damping_rate=machine.b)
    plant = Plant(p, PwmCommand(period=cmds[0][2]))
    plant.set_state(np.array(x0, dtype=float))
    res = plant.run_periods([PwmCommand(Actuator[a.upper()], o, period, 0.0) for a, o, period in cmds], 1e-4)
    assert res.samples.state.shape == ref.shape
    assert np.max(np.abs(res.samples.state - ref) / (1.0 + np.abs(ref))) < 1e-8


def _random_scenario(rng: np.random.Generator) -> tuple[Machine, list[float], list[tuple[str, float, float]]]:
    """A machine, a state and a few periods' commands, drawn wide: damping from none to heavy,
    loads both ways, a drive or a drag on the flywheel or neither, the flywheel at rest, slow
    or fast, the spring wound either way or not, pulses from a microsecond to a whole period."""
    m = Machine(i1=float(rng.uniform(0.05, 1.0)), i3=float(rng.uniform(20.0, 400.0)),
                k=float(rng.uniform(200.0, 3000.0)),
                b=float(rng.choice([0.0, rng.uniform(0.1, 5.0), rng.uniform(5.0, 200.0)])),
                t_in=float(rng.choice([0.0, 0.0, rng.uniform(-30.0, 30.0)])), t_out=float(rng.uniform(-1500.0, 1500.0)))
    x0 = [0.0, 0.0, float(rng.choice([0.0, rng.uniform(0.0, 5.0), rng.uniform(50.0, 2500.0)])),
          float(rng.uniform(-20.0, 40.0)), float(rng.choice([0.0, rng.uniform(-1.5, 1.5)]))]
    cmds = []
    for _ in range(int(rng.integers(2, 8))):
        actuator = str(rng.choice(["clutch", "brake", "none"], p=[0.5, 0.3, 0.2]))
        period = float(rng.choice([0.01, 0.02, 0.05]))
        on = 0.0 if actuator == "none" else float(rng.choice([rng.uniform(1e-6, 1e-4), rng.uniform(1e-4, period)]))
        cmds.append((actuator, on, period))
    return m, x0, cmds


def test_agrees_with_solve_ivp_on_random_scenarios() -> None:
    # The reference at 1e-12: at its default 1e-10 it is the less accurate of the two where
    # heavy damping makes the slip stiff (off by up to 8.5e-6 there; where checked against
    # expm, the plant matched it).
    rng = np.random.default_rng(2026)
    visited: set[str] = set()
    worst = 0.0
    for _ in range(150):
        machine, x0, cmds = _random_scenario(rng)
        ts = sample_grid(0.0, sum(c[2] for c in cmds), 5e-4)
        ref, changes = simulate(machine, x0, cmds, ts, rtol=1e-12, atol=1e-13)
        visited |= {mode for _, mode in changes}
        p = Parameters().replace(flywheel_inertia=machine.i1, output_inertia=machine.i3, spring_rate=machine.k,
                                 damping_rate=machine.b, input_torque=machine.t_in, load_torque=machine.t_out,
                                 max_spring_torque=1e9)
        plant = Plant(p, PwmCommand(period=cmds[0][2]))
        plant.set_state(np.array(x0))
        res = plant.run_periods([PwmCommand(Actuator[a.upper()], on, period, 0.0) for a, on, period in cmds], 5e-4)
        assert res.samples.state.shape == ref.shape
        assert np.all(np.isfinite(res.samples.state)) and np.all(res.samples.state[:, 2] >= 0.0)
        err = float(np.max(np.abs(res.samples.state - ref) / (1.0 + np.abs(ref))))
        assert err < 1e-6, (machine, x0, cmds, err)
        worst = max(worst, err)
    # Every mode, the at-rest ones included, is in these scenarios: none is left unchecked.
    assert visited == {mode.name for mode in Mode}, sorted(visited)
    assert worst > 0.0  # the two were compared


def test_batched_periods_equal_sequential() -> None:
    p = Parameters(load_torque=550.0, input_torque=100.0)
    rng = np.random.default_rng(5)
    cmds = [PwmCommand(Actuator.CLUTCH, float(rng.uniform(4e-6, 2e-5)), 0.05, 600.0) for _ in range(200)]
    cmds[0] = PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0)
    batched = Plant(p)
    rb = batched.run_periods(cmds, 0.001)
    seq = Plant(p)
    reports, changes, samples = [], [], []
    for c in cmds:  # one at a time: never batched
        r = seq.run_periods([c], 0.001)
        reports += r.periods
        changes += r.mode_changes
        samples.append(r.samples.state)
    assert np.allclose(rb.samples.state, np.concatenate(samples), rtol=1e-11, atol=1e-11)
    assert [(c.time, c.mode, c.cause) for c in rb.mode_changes] == [(c.time, c.mode, c.cause) for c in changes]
    for a, b in zip(rb.periods, reports, strict=True):
        assert a.period_index == b.period_index and a.start == b.start and a.mode_changes == b.mode_changes
        assert a.integral_torque_sq == pytest.approx(b.integral_torque_sq, rel=1e-10)
        assert a.peak_torque == pytest.approx(b.peak_torque, rel=1e-10)
        assert a.dissipated == pytest.approx(b.dissipated, rel=1e-10)
    assert np.allclose(batched.state, seq.state, rtol=1e-12)


def test_predict_period_leaves_the_plant_alone() -> None:
    plant = Plant()
    before = plant.state.copy()
    rep = plant.predict_period(PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0))
    assert rep.tracking_error == pytest.approx(6.1497, abs=1e-3)
    assert np.array_equal(plant.state, before) and plant.time == 0.0


def test_never_nan_in_extreme_but_valid_settings() -> None:
    p = Parameters(spring_rate=1e7, damping_rate=0.0, output_inertia=1e-3, flywheel_inertia=1e-3)
    plant = Plant(p)
    res = plant.run_periods([PwmCommand(Actuator.CLUTCH, 0.01, 0.05, 600.0)] * 5, 0.001)
    assert np.all(np.isfinite(res.samples.state)) and np.all(np.isfinite(res.samples.spring_torque))
    assert np.all(res.samples.state[:, 2] >= 0.0)
    # Undamped, the ratchet rattles (many stall/unstall events) but energy is kept.
    assert len(res.mode_changes) > 100
    assert abs(plant.ledger.relative_residual(plant.stored())) < 1e-9
