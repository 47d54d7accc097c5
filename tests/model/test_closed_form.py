"""Each mode against its closed-form solution (written from the physics, not the matrices)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvt_sim.model import Actuator, Mode, Parameters, Plant, PwmCommand
from cvt_sim.model.modes import TH1, TH2, TH3, W1, W3

P = Parameters()
I1, I3, K, B = P.flywheel_inertia, P.output_inertia, P.spring_rate, P.damping_rate


def _plant(state: list[float], tin: float, tout: float, actuator: Actuator = Actuator.NONE,
           on: float = 0.0) -> Plant:
    plant = Plant(P.replace(input_torque=tin, load_torque=tout))
    plant.reset(PwmCommand(actuator, on, 10.0))
    plant.set_state(np.array(state))
    return plant


def test_held_is_a_damped_oscillator() -> None:
    # theta2 held; u = theta3 - (theta2 - Tout/k) obeys u'' + (b/I3) u' + (k/I3) u = 0.
    th2, tin, tout = 0.8, 7.0, 400.0
    x0 = [1.0, 0.1, 1500.0, 0.3, th2]
    plant = _plant(x0, tin, tout)
    assert plant.mode is Mode.HELD
    t = np.linspace(0.0, 0.2, 41)
    res = plant.advance_to(0.2 + 1e-9, t)
    wn, zeta = math.sqrt(K / I3), B / (2 * math.sqrt(K * I3))
    wd = wn * math.sqrt(1 - zeta**2)
    u0, v0 = x0[1] - (th2 - tout / K), x0[3]
    e = np.exp(-zeta * wn * t)
    u = e * (u0 * np.cos(wd * t) + (v0 + zeta * wn * u0) / wd * np.sin(wd * t))
    th3 = u + th2 - tout / K
    w3 = e * (v0 * np.cos(wd * t) - (wn * u0 + zeta * v0) / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    x = res.samples.state
    assert np.allclose(x[:, TH3], th3, rtol=0, atol=1e-12)
    assert np.allclose(x[:, W3], w3, rtol=0, atol=1e-12)
    assert np.allclose(x[:, TH2], th2, atol=1e-12)
    assert np.allclose(x[:, W1], 1500.0 + tin / I1 * t, rtol=1e-14)
    assert np.allclose(x[:, TH1], 1.0 + 1500.0 * t + tin / I1 * t**2 / 2, rtol=1e-13)


def test_engaged_is_a_two_mass_oscillator() -> None:
    # delta'' + (b/mu) delta' + (k/mu) delta = Tin/I1 + Tout/I3; momentum rate Tin - Tout.
    tin, tout = 5.0, 600.0
    x0 = [0.0, 0.0, 2100.0, 0.0, 0.0]
    plant = _plant(x0, tin, tout, Actuator.CLUTCH, 10.0)
    assert plant.mode is Mode.ENGAGED
    # The flywheel stalls at ~15.6 ms (then the ratchet acts); compare before that.
    t = np.linspace(0.0, 0.012, 25)
    res = plant.advance_to(0.05, t)
    x = res.samples.state
    mu = I1 * I3 / (I1 + I3)
    a = tin / I1 + tout / I3
    dstar = a * mu / K
    disc = math.sqrt((B / mu) ** 2 - 4 * K / mu)
    l1, l2 = (-B / mu + disc) / 2, (-B / mu - disc) / 2
    d0, r0 = 0.0 - dstar, 2100.0
    c1 = (r0 - l2 * d0) / (l1 - l2)
    c2 = d0 - c1
    delta = dstar + c1 * np.exp(l1 * t) + c2 * np.exp(l2 * t)
    rate = c1 * l1 * np.exp(l1 * t) + c2 * l2 * np.exp(l2 * t)
    mom = I1 * 2100.0 + (tin - tout) * t
    w1 = (mom + I3 * rate) / (I1 + I3)
    w3 = (mom - I1 * rate) / (I1 + I3)
    assert np.allclose(x[:, TH2] - x[:, TH3], delta, rtol=1e-11, atol=1e-12)
    assert np.allclose(x[:, W1], w1, rtol=1e-11, atol=1e-9)
    assert np.allclose(x[:, W3], w3, rtol=1e-11, atol=1e-11)
    assert np.allclose(x[:, TH2] - x[:, TH1], 0.0, atol=1e-9)  # theta2 moves with the flywheel
    # The stall is where the closed-form omega1 reaches zero, to 1e-9 s.
    from scipy.optimize import brentq

    def w1_of(tt: float) -> float:
        rate_t = c1 * l1 * math.exp(l1 * tt) + c2 * l2 * math.exp(l2 * tt)
        return (I1 * 2100.0 + (tin - tout) * tt + I3 * rate_t) / (I1 + I3)

    t_stall = brentq(w1_of, 0.001, 0.05, xtol=1e-15)
    stalls = [c for c in res.mode_changes if c.mode is Mode.STALLED]
    assert len(stalls) == 1 and stalls[0].cause == "flywheel_stall"
    assert abs(stalls[0].time - t_stall) < 1e-9


def test_free_keeps_delta_and_accelerates_uniformly() -> None:
    tin, tout = 3.0, -50.0  # pushed forward, so the output keeps turning forward: stays FREE
    x0 = [0.5, 2.0, 800.0, 4.0, 2.0]
    plant = _plant(x0, tin, tout)
    assert plant.mode is Mode.FREE
    t = np.linspace(0.0, 0.5, 11)
    x = plant.advance_to(0.5 + 1e-9, t).samples.state
    assert np.allclose(x[:, W3], 4.0 - tout / I3 * t, rtol=1e-14)
    assert np.allclose(x[:, TH3], 2.0 + 4.0 * t - tout / I3 * t**2 / 2, rtol=1e-13)
    assert np.max(np.abs(x[:, TH2] - x[:, TH3])) < 1e-13  # delta stays 0
    assert np.allclose(x[:, W1], 800.0 + tin / I1 * t, rtol=1e-14)


@pytest.mark.parametrize("actuator, mode", [(Actuator.BRAKE, Mode.BRAKED), (Actuator.CLUTCH, Mode.ENGAGED)])
def test_actuated_modes(actuator: Actuator, mode: Mode) -> None:
    plant = _plant([0, 0, 2100.0, 0, -0.1], 0.0, 600.0, actuator, 10.0)
    assert plant.mode is mode
