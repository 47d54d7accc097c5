"""Per-mode tables of the plant: the propagator and every output it evaluates.

For each mode one matrix ``full`` maps the augmented state z to the outputs
the plant needs at any time: the state itself, the spring torque y and its
rate, the damper slip, omega2, and each state event's function g with its
rate. ``op`` turns a start state into the increment coefficients of all of
them at once (:meth:`ModePropagator.output_operator`), so one basis
evaluation serves sampling, event location and quadrature alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .modes import MODE_DYNAMICS, N_AUG, TH2, TH3, TIN, W1, W3, Dynamics, FloatArray, Mode, omega2_row, system_matrix
from .params import Parameters
from .propagator import ModePropagator

# Rows of the output block (the first N_AUG rows are the augmented state).
ROW_Y = N_AUG          # spring torque y = k delta [N*m]
ROW_YD = N_AUG + 1     # dy/dt [N*m/s]
ROW_SLIP = N_AUG + 2   # damper slip omega2 - omega3 [rad/s]
ROW_W2 = N_AUG + 3     # omega2 [rad/s]
N_COMMON = N_AUG + 4   # the rows every mode has; event functions follow


@dataclass(frozen=True)
class EventFn:
    """A state event of a mode: g(z) crossing from >= 0 to < 0 switches to ``target``."""

    cause: str
    target: Mode
    row: int  # the row of g in the mode's outputs; row + 1 holds dg/dt


@dataclass
class ModeTables:
    prop: ModePropagator
    full: FloatArray  # (7, n_rows): identity (the state), then y, dy/dt, w2 - w3, w2, event g, dg/dt
    events: list[EventFn] = field(default_factory=list)
    op: FloatArray = field(default_factory=lambda: np.zeros(0))  # z0 -> basis coefficients of `full`
    abs_full_t: FloatArray = field(default_factory=lambda: np.zeros(0))  # |full|^T, for rounding scales
    # For batched predictions (.batch): the rows y, then each event's g and dg/dt, and the state.
    watch_full: FloatArray = field(default_factory=lambda: np.zeros(0))  # (7, n_watch): their values at z
    watch_op: FloatArray = field(default_factory=lambda: np.zeros(0))    # (n_watch * nb, 7): their increments
    state_op: FloatArray = field(default_factory=lambda: np.zeros(0))    # (7 * nb, 7): the state's increments

    def __post_init__(self) -> None:
        if self.op.size:
            nb = self.prop.n_basis
            rows = [ROW_Y] + [r for ev in self.events for r in (ev.row, ev.row + 1)]
            per_row = self.op.reshape(-1, nb, self.op.shape[1])
            self.watch_full = np.ascontiguousarray(self.full[:, rows])
            self.watch_op = np.ascontiguousarray(per_row[rows].reshape(-1, self.op.shape[1]))
            self.state_op = np.ascontiguousarray(per_row[:N_AUG].reshape(-1, self.op.shape[1]))


def build_tables(p: Parameters, *, flywheel_drag: bool = False,
                 like: dict[Mode, ModeTables] | None = None) -> dict[Mode, ModeTables]:
    """The tables of every mode for the parameters ``p`` (built once per parameter set).

    ``flywheel_drag``: the tables for Tin < 0, under which a flywheel left to itself
    (HELD, BRAKED) runs down, and its stop is watched too. With Tin >= 0 it cannot
    turn backwards there, so those tables leave the event out. ``like``: tables built
    for ``p`` before, whose propagators are reused.
    """
    props = ({MODE_DYNAMICS[m]: t.prop for m, t in like.items()} if like is not None
             else {dyn: ModePropagator(system_matrix(dyn, p)) for dyn in Dynamics})
    k = p.spring_rate
    e = np.eye(N_AUG)
    c_delta = e[TH2] - e[TH3]
    # Torque the ratchet must push on the locked flywheel and shaft: k delta - b w3 - Tin.
    c_lock = k * c_delta - p.damping_rate * e[W3] - e[TIN]
    event_defs: dict[Mode, list[tuple[str, FloatArray, Mode]]] = {
        Mode.ENGAGED: [("flywheel_stall", e[W1], Mode.STALLED)],
        Mode.STALLED: [("flywheel_unstall", c_lock, Mode.ENGAGED)],
        Mode.HELD: [("ratchet_release", c_delta, Mode.FREE)],
        # The flywheel drained to rest (the damper dragging it towards a car rolling backwards):
        # the ratchet catches it through the over-running clutch, until RELEASED's dynamics would
        # turn it forwards again (the lock torque, as STALLED's) or the spring unwinds.
        Mode.RELEASED: [("overrun_release", -c_delta, Mode.FREE), ("flywheel_stall", e[W1], Mode.RELEASED_AT_REST)],
        Mode.RELEASED_AT_REST: [("flywheel_unstall", c_lock, Mode.RELEASED), ("overrun_release", -c_delta, Mode.FREE)],
        Mode.FREE: [("ratchet_lock", e[W3], Mode.HELD),
                    ("overrun_engage", e[W1] - e[W3], Mode.RELEASED)],
        # Held under a drag: only the shaft's release (the brake's is a command's).
        Mode.HELD_AT_REST: [("ratchet_release", c_delta, Mode.FREE)],
    }
    if flywheel_drag:
        # Slower than the held shaft, the flywheel is coupled to it by the over-running clutch.
        event_defs[Mode.HELD] = [*event_defs[Mode.HELD], ("flywheel_stall", e[W1], Mode.HELD_AT_REST)]
        event_defs[Mode.BRAKED] = [("flywheel_stall", e[W1], Mode.BRAKED_AT_REST)]
    tables: dict[Mode, ModeTables] = {}
    for mode in Mode:
        prop = props[MODE_DYNAMICS[mode]]
        mt = prop.matrix.T
        w2 = omega2_row(mode)
        cols = [k * c_delta, mt @ (k * c_delta), w2 - e[W3], w2]
        events = []
        for cause, c, target in event_defs.get(mode, []):
            events.append(EventFn(cause, target, N_AUG + len(cols)))
            cols += [c, mt @ c]
        full = np.hstack([np.eye(N_AUG), np.array(cols).T])
        tables[mode] = ModeTables(prop, full, events, prop.output_operator(full), np.abs(full.T))
    return tables
