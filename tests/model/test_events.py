"""State events are located on the exact solution to within 1e-9 s."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand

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
