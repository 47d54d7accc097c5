"""An independent reference: the same hybrid model integrated by solve_ivp.

Written from MODEL.md's equations directly (not from cvt_sim.model's
matrices), with event functions for the state events, so that agreement
with the exact plant checks both the matrices and the event logic.
Used by the tests and by tests/bench/bench_model.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp


@dataclass
class Machine:
    i1: float = 0.328
    i3: float = 210.9
    k: float = 995.0
    b: float = 55.0
    t_in: float = 0.0
    t_out: float = 600.0


def _rhs(m: Machine, mode: str):
    # x = [th1, th3, w1, w3, th2]
    def f(t, x):
        _, th3, w1, w3, th2 = x
        d = th2 - th3
        if mode in ("ENGAGED", "RELEASED"):
            slip = w1 - w3
            return [w1, w3, (m.t_in - m.k * d - m.b * slip) / m.i1, (m.k * d + m.b * slip - m.t_out) / m.i3, w1]
        if mode in ("HELD", "BRAKED"):
            return [w1, w3, m.t_in / m.i1, (m.k * d - m.b * w3 - m.t_out) / m.i3, 0.0]
        return [w1, w3, m.t_in / m.i1, (m.k * d - m.t_out) / m.i3, w3]
    return f


def _off_mode(x, tol=1e-9):
    d = x[4] - x[1]
    if d > tol:
        return "HELD"
    if d < -tol:
        return "RELEASED"
    return "FREE"


def simulate(m: Machine, x0, commands, sample_times, *, rtol=1e-10, atol=1e-12):
    """commands: list of (actuator 'clutch'|'brake'|'none', on_time, period).

    Returns (samples at sample_times (n, 5), list of (time, mode) changes).
    """
    x = np.array(x0, dtype=float)
    t = 0.0
    out = np.full((len(sample_times), 5), np.nan)
    ts = np.asarray(sample_times)
    changes = []
    mode = None

    def run(mode, t_a, t_b, x):
        evs = []
        if mode == "HELD":
            e = lambda t, x: x[4] - x[1]
            e.terminal, e.direction = True, -1
            evs = [e]
        elif mode == "RELEASED":
            e = lambda t, x: x[1] - x[4]
            e.terminal, e.direction = True, -1
            evs = [e]
        elif mode == "FREE":
            e1 = lambda t, x: x[3]
            e1.terminal, e1.direction = True, -1
            e2 = lambda t, x: x[2] - x[3]
            e2.terminal, e2.direction = True, -1
            evs = [e1, e2]
        sel = (ts >= t_a) & (ts < t_b)
        sol = solve_ivp(_rhs(m, mode), (t_a, t_b), x, method="DOP853", rtol=rtol, atol=atol,
                        events=evs or None, dense_output=True)
        t_end = sol.t[-1]
        hit = None
        if sol.status == 1:
            for i, te in enumerate(sol.t_events):
                if len(te):
                    hit = i
        sel &= ts < t_end
        if np.any(sel):
            out[sel] = sol.sol(ts[sel]).T
        return t_end, sol.y[:, -1].copy(), hit

    for actuator, on_time, period in commands:
        t_p0, t_pe = t, t + period
        if actuator != "none" and on_time > 0:
            mode = "ENGAGED" if actuator == "clutch" else "BRAKED"
            changes.append((t, mode))
            t, x, _ = run(mode, t, t_p0 + on_time, x)
        mode = _off_mode(x)
        if mode == "FREE":
            x[4] = x[1]
        changes.append((t, mode))
        while t < t_pe:
            t_new, x, hit = run(mode, t, t_pe, x)
            if hit is not None:
                if mode == "FREE":
                    mode = "HELD" if hit == 0 else "RELEASED"
                else:
                    mode = "FREE"
                x[4] = x[1]
                changes.append((t_new, mode))
            t = t_new
        t = t_pe
    return out, changes
