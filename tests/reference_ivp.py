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


# The modes that hold the flywheel at rest with the intermediate shaft (omega1 = omega2 = 0).
AT_REST = ("STALLED", "RELEASED_AT_REST", "HELD_AT_REST", "BRAKED_AT_REST")
# An event function within this of zero is at zero: entering a mode, starting a piece.
AT_ZERO = 1e-9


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
        if mode in AT_REST:  # the shaft held, and the flywheel at rest with it
            return [0.0, w3, 0.0, (m.k * d - m.b * w3 - m.t_out) / m.i3, 0.0]
        return [w1, w3, m.t_in / m.i1, (m.k * d - m.t_out) / m.i3, w3]
    return f


def _events(m: Machine, mode: str) -> list[tuple[object, str]]:
    """Each mode's state events, (g(x) falling through 0, the mode it leads to), from the one-way
    devices: the ratchet keeps the shaft from turning backwards, the over-running clutch keeps the
    flywheel from turning slower than the shaft."""
    def delta(x):
        return x[4] - x[1]

    def lock(x):  # the torque the ratchet must push to hold shaft and flywheel at rest
        return m.k * (x[4] - x[1]) - m.b * x[3] - m.t_in

    def w1(x):
        return x[2]

    drag = m.t_in < 0.0
    table = {
        "ENGAGED": [(w1, "STALLED")],
        "STALLED": [(lock, "ENGAGED")],
        "HELD": [(delta, "FREE")] + ([(w1, "HELD_AT_REST")] if drag else []),
        "HELD_AT_REST": [(delta, "FREE")],
        "BRAKED": [(w1, "BRAKED_AT_REST")] if drag else [],
        "BRAKED_AT_REST": [],
        "RELEASED": [(lambda x: -delta(x), "FREE"), (w1, "RELEASED_AT_REST")],
        "RELEASED_AT_REST": [(lock, "RELEASED"), (lambda x: -delta(x), "FREE")],
        "FREE": [(lambda x: x[3], "HELD"), (lambda x: x[2] - x[3], "RELEASED")],
    }
    return table[mode]


def _enter(m: Machine, mode: str, x: np.ndarray, tol: float = AT_ZERO, probe: float = 1e-6) -> str:
    """Into ``mode`` at x (snapped: delta = 0 in FREE, omega1 = 0 at rest), and on at once
    through any event whose function is already below zero there, or at zero and heading
    below it (its value a ``probe`` [s] along the mode's rate at x: a device that takes
    hold at once, such as the ratchet under a flywheel that would turn backwards)."""
    for _ in range(6):
        if mode == "FREE":
            x[4] = x[1]
        if mode in AT_REST:
            x[2] = 0.0
        ahead = x + probe * np.asarray(_rhs(m, mode)(0.0, x))
        nxt = next((to for g, to in _events(m, mode) if g(x) < -tol or (g(x) <= tol and g(ahead) < -tol)), None)
        if nxt is None:
            return mode
        mode = nxt
    return mode


def _start_mode(m: Machine, actuator: str, on: bool, x: np.ndarray, tol: float = AT_ZERO) -> str:
    """The mode a switch leaves the machine in."""
    stopped = x[2] <= 0.0
    lock = m.k * (x[4] - x[1]) - m.b * x[3] - m.t_in
    if on:
        if actuator == "clutch":
            return "STALLED" if stopped and lock >= 0.0 else "ENGAGED"
        return "BRAKED_AT_REST" if stopped and m.t_in < 0.0 else "BRAKED"
    d = x[4] - x[1]
    if d > tol:
        return "HELD_AT_REST" if stopped and m.t_in < 0.0 else "HELD"
    if d < -tol:
        return "RELEASED_AT_REST" if stopped and lock >= 0.0 else "RELEASED"
    return "FREE"


def simulate(m: Machine, x0, commands, sample_times, *, rtol=1e-10, atol=1e-12):
    """commands: list of (actuator 'clutch'|'brake'|'none', on_time, period).

    Returns (samples at sample_times (n, 5), list of (time, mode) changes).
    """
    x = np.array(x0, dtype=float)
    out = np.full((len(sample_times), 5), np.nan)
    ts = np.asarray(sample_times)
    changes: list[tuple[float, str]] = []

    def run(mode, t_a, tau, x):
        """Integrate one piece in local time [0, tau] (exact durations), from absolute t_a."""
        evs = []
        for g, _ in _events(m, mode):
            if abs(g(x)) <= AT_ZERO:
                # At zero where the piece starts, and not heading out (_enter went on through
                # those): its root there is not the event. Positive at t = 0, so the root
                # finder brackets the crossing after it instead.
                e = (lambda g: lambda t, x: g(x) if t > 0.0 else 1.0)(g)
            else:
                e = (lambda g: lambda t, x: g(x))(g)
            e.terminal, e.direction = True, -1
            evs.append(e)
        sol = solve_ivp(_rhs(m, mode), (0.0, tau), x, method="DOP853", rtol=rtol, atol=atol,
                        events=evs or None, dense_output=True)
        tau_end = sol.t[-1]
        hit = None
        if sol.status == 1:
            for i, te in enumerate(sol.t_events):
                if len(te):
                    hit = i
        sel = (ts >= t_a) & (ts - t_a < tau_end)
        if np.any(sel):
            out[sel] = sol.sol(ts[sel] - t_a).T
        return tau_end, sol.y[:, -1].copy(), hit

    def follow(mode, t_p0, off, end, x):
        """From offset off to end of the period starting at t_p0, event to event."""
        while off < end:
            tau_end, x, hit = run(mode, t_p0 + off, end - off, x)
            if hit is None:
                return mode, x
            off += tau_end
            mode = _enter(m, _events(m, mode)[hit][1], x)
            changes.append((t_p0 + off, mode))
        return mode, x

    t_ns = 0
    for actuator, on_time, period in commands:
        t_p0 = t_ns / 1e9  # period starts on the nanosecond grid, as the plant's
        t_ns += round(period * 1e9)
        length = t_ns / 1e9 - t_p0
        off = 0.0  # offset within the period
        if actuator != "none" and on_time > 0:
            mode = _enter(m, _start_mode(m, actuator, True, x), x)
            changes.append((t_p0, mode))
            mode, x = follow(mode, t_p0, 0.0, on_time, x)
            off = on_time
        mode = _enter(m, _start_mode(m, actuator, False, x), x)
        changes.append((t_p0 + off, mode))
        _, x = follow(mode, t_p0, off, length, x)
    return out, changes


def _matrix(m: Machine, mode: str) -> np.ndarray:
    """MODEL.md's A with the torques as constant states, z = [x, Tin, Tout] (written here, not imported)."""
    i1, i3, k, b = m.i1, m.i3, m.k, m.b
    a = np.zeros((7, 7))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 5], a[3, 6] = 1.0 / i1, -1.0 / i3
    if mode == "on":
        a[2, 1:5] = [k / i1, -b / i1, b / i1, -k / i1]
        a[3, 1:5] = [-k / i3, b / i3, -b / i3, k / i3]
        a[4, 2] = 1.0
    else:  # held by the ratchet
        a[3, 1:5] = [-k / i3, 0.0, -b / i3, k / i3]
    return a


def expm_reference(m: Machine, x0, commands, sample_times):
    """Clutch-pulse-then-HELD periods (no state events) by scipy's expm, piece by piece in local time."""
    from scipy.linalg import expm

    a_on, a_off = _matrix(m, "on"), _matrix(m, "off")
    z = np.array([*x0, m.t_in, m.t_out], dtype=float)
    ts = np.asarray(sample_times)
    out = np.full((ts.size, 5), np.nan)
    t_ns = 0
    for _, on_time, period in commands:
        t0 = t_ns / 1e9
        t_ns += round(period * 1e9)
        length = t_ns / 1e9 - t0
        for a, lo, hi in ((a_on, 0.0, on_time), (a_off, on_time, length)):
            sel = np.flatnonzero((ts - t0 >= lo) & (ts - t0 < hi))
            for j in sel:
                out[j] = (expm(a * (ts[j] - t0 - lo)) @ z)[:5]
            z = expm(a * (hi - lo)) @ z
    return out
