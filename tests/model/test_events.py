"""State events are located on the exact solution to within 1e-9 s."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand
from reference_ivp import Machine, simulate

P = Parameters()
I1, I3, K, B = P.flywheel_inertia, P.output_inertia, P.spring_rate, P.damping_rate


def _plant(state: list[float], tout: float, tin: float = 0.0) -> Plant:
    plant = Plant(P.replace(load_torque=tout, input_torque=tin))
    plant.reset(PwmCommand(Actuator.NONE, 0.0, 10.0))
    plant.set_state(np.array(state))
    return plant


def test_ratchet_release_held_to_free() -> None:
    # Output running forward unwinds a small deflection: HELD until delta = 0.
    th2, tout = 0.02, 100.0
    x0 = [0.0, 0.0, 1000.0, 1.5, th2]
    plant = _plant(x0, tout)
    assert plant.mode is Mode.HELD
    res = plant.advance_to(1.0)
    wn, zeta = math.sqrt(K / I3), B / (2 * math.sqrt(K * I3))
    wd = wn * math.sqrt(1 - zeta**2)
    u0, v0 = -(th2 - tout / K), 1.5

    def delta(t: float) -> float:
        e = math.exp(-zeta * wn * t)
        u = e * (u0 * math.cos(wd * t) + (v0 + zeta * wn * u0) / wd * math.sin(wd * t))
        return th2 - (u + th2 - tout / K)

    t_ref = brentq(delta, 0.0, 0.1, xtol=1e-16)
    first = res.mode_changes[0]
    assert (first.previous, first.mode, first.cause) == (Mode.HELD, Mode.FREE, "ratchet_release")
    assert abs(first.time - t_ref) < 1e-9


def test_ratchet_lock_free_to_held() -> None:
    # FREE with the load decelerating the output: the ratchet locks when omega3 reaches 0.
    tout = 300.0
    plant = _plant([0.0, 1.0, 1000.0, 0.4, 1.0], tout)
    assert plant.mode is Mode.FREE
    res = plant.advance_to(1.0)
    t_ref = 0.4 * I3 / tout
    lock = res.mode_changes[0]
    assert (lock.previous, lock.mode, lock.cause) == (Mode.FREE, Mode.HELD, "ratchet_lock")
    assert abs(lock.time - t_ref) < 1e-9
    # Afterwards the output is held by the spring: delta grows from 0, the ratchet holds.
    assert plant.mode is Mode.HELD and plant.spring_torque() > 0


def test_overrunning_clutch_release_and_engage() -> None:
    # Negative deflection, brake released: the over-running clutch returns the
    # spring's energy to the flywheel until delta = 0 (RELEASED -> FREE).
    plant = _plant([0.0, 0.3, 500.0, 10.0, 0.0], -20.0)
    assert plant.mode is Mode.RELEASED
    res = plant.advance_to(0.2)
    rel = [c for c in res.mode_changes if c.cause == "overrun_release"]
    assert rel and rel[0].mode is Mode.FREE
    # Check the instant against an independent root of delta(t) from expm.
    import scipy.linalg as sla

    from cvt_sim.model import Dynamics, system_matrix
    m = system_matrix(Dynamics.ON, P.replace(load_torque=-20.0))
    z0 = np.array([0.0, 0.3, 500.0, 10.0, 0.0, 0.0, -20.0])
    t_ref = brentq(lambda t: (sla.expm(m * t) @ z0)[4] - (sla.expm(m * t) @ z0)[1], 1e-6, 0.1, xtol=1e-15)
    assert abs(rel[0].time - t_ref) < 1e-9

    # FREE with the output faster than a slow flywheel and pushed forward: engage.
    plant = _plant([0.0, 0.0, 2.0, 1.0, 0.0], -400.0)
    res = plant.advance_to(1.0)
    eng = [c for c in res.mode_changes if c.cause == "overrun_engage"]
    t_ref = (2.0 - 1.0) / (400.0 / I3)
    assert eng and eng[0].mode is Mode.RELEASED and abs(eng[0].time - t_ref) < 1e-9


def test_event_between_samples_is_not_missed() -> None:
    # A clutch pulse of 0.3 ms between 1 ms samples: the switch lands exactly.
    plant = Plant()
    res = plant.run_periods([PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0)], 0.001)
    off = [c for c in res.mode_changes if c.cause == "switch_off"]
    assert off[0].time == 0.0003
    assert res.samples.spring_torque[1] > 600.0  # the sample after the pulse sees its full effect


def test_no_chattering_at_rest_under_load() -> None:
    # At rest with a load and no pulse: FREE -> HELD at once, then held (no loop).
    plant = Plant()
    res = plant.advance_to(0.5)
    assert [(c.mode, c.cause) for c in res.mode_changes] == [(Mode.HELD, "ratchet_lock")]


def _root(dyn_name: str, params: Parameters, z0: np.ndarray, row: np.ndarray, t_max: float) -> float:
    """Where row . z(t) crosses zero in one mode's dynamics, from scipy's expm (independent of the plant)."""
    import scipy.linalg as sla

    from cvt_sim.model import Dynamics, system_matrix
    m = system_matrix(Dynamics[dyn_name], params)
    return float(brentq(lambda t: row @ (sla.expm(m * t) @ z0), 1e-9, t_max, xtol=1e-15))


def test_a_flywheel_dragged_towards_a_car_rolling_back_is_caught_by_the_ratchet() -> None:
    # Brake off, spring wound backwards (RELEASED), a nearly empty flywheel and a heavy load
    # rolling the car back: the damper drags the flywheel towards the output until it stops.
    # The ratchet holds it there through the over-running clutch (RELEASED_AT_REST); it never turns backwards.
    tout = 2103.68
    x0 = [0.0, 0.0, 22.03, 0.0, -0.1566]
    plant = _plant(x0, tout)
    assert plant.mode is Mode.RELEASED
    r0 = plant.ledger.residual(plant.stored())
    res = plant.advance_to(0.15, np.linspace(0.0, 0.15, 1501))
    caught = [c for c in res.mode_changes if c.mode is Mode.RELEASED_AT_REST]
    assert caught and caught[0].cause == "flywheel_stall" and caught[0].previous is Mode.RELEASED
    z0 = np.array([*x0, 0.0, tout])
    w1 = np.eye(7)[2]
    assert abs(caught[0].time - _root("ON", P.replace(load_torque=tout), z0, w1, 0.1)) < 1e-9
    s = res.samples
    assert np.all(s.state[:, 2] >= 0.0), "the flywheel turned backwards"
    held = s.mode == int(Mode.RELEASED_AT_REST)
    assert held.any() and np.all(s.state[held, 2] == 0.0) and np.all(s.omega2[held] == 0.0)
    # The car rolls on back, unwinding the spring: the over-running clutch lets go (FREE), and
    # the ratchet takes the spring's input (HELD).
    assert [c.cause for c in res.mode_changes][1:3] == ["overrun_release", "ratchet_lock"]
    stored = plant.stored()
    assert abs(plant.ledger.residual(stored) - r0) <= 1e-9 * (abs(stored.total) + plant.ledger.dissipated)


def test_a_caught_flywheel_is_let_go_where_the_spring_would_turn_it_forwards() -> None:
    # At rest, spring wound backwards, the car rolling back fast enough that the damper's drag
    # outweighs the spring: caught from the start. A forward push slows the car until the
    # ratchet's lock torque k delta - b omega3 - Tin reaches zero: the spring then drives the
    # flywheel forwards through the over-running clutch (RELEASED).
    params = P.replace(damping_rate=500.0, load_torque=-2000.0)
    plant = Plant(params)
    plant.reset(PwmCommand(Actuator.NONE, 0.0, 10.0))
    x0 = [0.0, 0.0, 0.0, -1.2, -0.5]
    plant.set_state(np.array(x0))
    assert plant.mode is Mode.RELEASED_AT_REST
    res = plant.advance_to(0.1)
    let_go = [c for c in res.mode_changes if c.cause == "flywheel_unstall"]
    assert let_go and let_go[0].previous is Mode.RELEASED_AT_REST and let_go[0].mode is Mode.RELEASED
    k, b = params.spring_rate, params.damping_rate
    lock = np.array([0.0, -k, 0.0, -b, k, -1.0, 0.0])
    z0 = np.array([*x0, 0.0, -2000.0])
    assert abs(let_go[0].time - _root("STALL", params, z0, lock, 0.1)) < 1e-9
    assert plant.mode is Mode.RELEASED and plant.state[2] > 0.0


@pytest.mark.parametrize(("start", "actuator", "held_in"), [
    ([0.0, 0.0, 0.1, 0.0, 0.2], Actuator.NONE, Mode.HELD_AT_REST),      # spring wound: the ratchet holds the shaft
    ([0.0, 0.0, 0.1, 1.0, 0.5], Actuator.BRAKE, Mode.BRAKED_AT_REST),   # the brake holds it
    ([0.0, 0.0, 0.1, 0.0, 0.0], Actuator.NONE, Mode.RELEASED_AT_REST),  # FREE: the flywheel meets the shaft first
])
def test_a_drag_runs_a_flywheel_left_to_itself_down_to_rest_and_no_further(
        start: list[float], actuator: Actuator, held_in: Mode) -> None:
    # Tin < 0 (a drag on the flywheel) with the clutch open: the flywheel slows at Tin / I1 until
    # it would turn slower than the shaft, which the over-running clutch does not let it: held
    # there at rest with the shaft (which the ratchet or the brake holds).
    tin = -10.0
    params = P.replace(input_torque=tin, load_torque=0.0)
    plant = Plant(params)
    plant.reset(PwmCommand(actuator, 10.0 if actuator is Actuator.BRAKE else 0.0, 10.0))
    plant.set_state(np.array(start))
    r0 = plant.ledger.residual(plant.stored())
    res = plant.advance_to(0.05, np.linspace(0.0, 0.05, 501))
    stop = [c for c in res.mode_changes if c.mode is held_in]
    assert stop and stop[0].cause == "flywheel_stall"
    assert abs(stop[0].time - start[2] * I1 / -tin) < 1e-12
    s = res.samples
    assert np.all(s.state[:, 2] >= 0.0), "the flywheel turned backwards"
    assert np.all(s.state[s.time > stop[0].time + 1e-9, 2] == 0.0)
    assert plant.mode is held_in
    stored = plant.stored()
    assert abs(plant.ledger.residual(stored) - r0) <= 1e-9 * (abs(stored.total) + plant.ledger.dissipated + 1.0)
    # Driven forwards again (Tin > 0), it turns: out of the hold at once.
    plant.set_torques(input_torque=5.0)
    assert plant.mode not in (Mode.HELD_AT_REST, Mode.BRAKED_AT_REST)
    plant.advance_to(0.06)
    assert plant.state[2] > 0.0


def test_no_shaft_ever_turns_the_ratchet_backwards() -> None:
    # The one-way devices' invariant, on random machines, loads both ways, drags and drives on
    # the flywheel, states and commands: omega1 >= 0 and omega2 >= 0 at every sample, the state
    # finite, and the energy balance closed.
    rng = np.random.default_rng(11)
    for trial in range(200):
        params = P.replace(load_torque=float(rng.uniform(-3000, 3000)),
                           input_torque=float(rng.choice([0.0, rng.uniform(-50, 50)])),
                           damping_rate=float(rng.choice([0.9162, 55.0, 500.0])))
        plant = Plant(params, PwmCommand(period=0.02))
        plant.set_state(np.array([0.0, 0.0, rng.choice([0.0, rng.uniform(0, 5), rng.uniform(0, 2000)]),
                                  rng.uniform(-20, 40), rng.uniform(-1, 1)]))
        r0 = plant.ledger.residual(plant.stored())
        cmds = [PwmCommand(Actuator(int(rng.integers(0, 3))), float(rng.uniform(0, 0.02)), 0.02, 0.0)
                for _ in range(5)]
        s = plant.run_periods(cmds, 1e-4).samples
        assert np.all(np.isfinite(s.state)), trial
        assert s.state[:, 2].min() >= 0.0 and s.omega2.min() >= 0.0, trial
        led, stored = plant.ledger, plant.stored()
        scale = abs(stored.total) + led.dissipated + abs(led.input_work) + abs(led.load_work) + 1.0
        assert abs(led.residual(stored) - r0) <= 1e-11 * scale, trial


def test_a_chain_of_events_at_one_instant_is_followed_not_held() -> None:
    # A stiff spring (48 700 rad/s against this flywheel) rattling the ratchet many times a
    # millisecond, under a drag that would stop a turning flywheel within microseconds (a fuzz
    # find). RELEASED_AT_REST -> FREE -> HELD fall at one instant, and in HELD the drag stops
    # the flywheel at once: HELD_AT_REST. The chatter dwell, meant for a mode flip-flopping
    # back and forth, held HELD instead (1 ms by then: its doubling never reset between the
    # rattles), and the flywheel ran backwards, to -415 rad/s.
    m = Machine(i1=0.007419960628096186, i3=0.06637921503160929, k=17607658.15018595, b=9.461369576891544,
                t_in=-2877.0014272797093, t_out=808.1799904958999)
    x0 = [0.0, 0.0, 0.0, -153.513651, 1.20161031e-05]
    p = Parameters().replace(flywheel_inertia=m.i1, output_inertia=m.i3, spring_rate=m.k, damping_rate=m.b,
                             input_torque=m.t_in, load_torque=m.t_out, max_spring_torque=1e9, pwm_period=0.02)
    plant = Plant(p, PwmCommand(period=0.02))
    plant.set_state(np.array(x0))
    r0 = plant.ledger.residual(plant.stored())
    res = plant.run_periods([PwmCommand(Actuator.NONE, 0.0, 0.02, 0.0)], 1e-5)
    s = res.samples.state
    assert s[:, 2].min() >= 0.0 and res.samples.omega2.min() >= 0.0
    # The chain, 45 times in these 20 ms: each HELD entered is left again at the same instant.
    changes = res.mode_changes
    held = [i for i, c in enumerate(changes) if c.mode is Mode.HELD]
    assert len(held) >= 10
    assert all(changes[i + 1].mode is Mode.HELD_AT_REST and changes[i + 1].time - changes[i].time < 1e-12
               and changes[i - 1].mode is Mode.FREE for i in held)
    ref, _ = simulate(m, x0, [("none", 0.0, 0.02)], res.samples.time, rtol=1e-12, atol=1e-13)
    assert np.max(np.abs(s - ref) / (1.0 + np.abs(ref))) < 1e-6
    led, stored = plant.ledger, plant.stored()
    # Closed to rounding over 274 mode changes (1.1e-11 of the flows measured).
    assert abs(led.residual(stored) - r0) <= 1e-10 * (led.dissipated + abs(led.input_work) + abs(led.load_work))
