"""Operating modes of the switch-mode CVT and their linear system matrices.

State order is the paper's, x = [theta1, theta3, omega1, omega3, theta2]:
flywheel angle, output angle, flywheel speed, output speed, spring input
(intermediate shaft) angle. Each mode is linear time invariant; the two
external torques are carried as constant states, z = [x, Tin, Tout], so one
7x7 matrix per mode describes the affine dynamics exactly.

Both one-way devices are always fitted (the generative and regenerative
hardware of the paper's Fig. 3), so with clutch and brake released the
spring deflection delta = theta2 - theta3 picks the mode: > 0 the ratchet
holds (HELD), < 0 the over-running clutch drives the flywheel (RELEASED),
0 the intermediate shaft freewheels with the output (FREE). The paper's
generative FREE and regenerative FREE are the same physics, so there are
five distinct modes for MODEL.md's six rows.

The rest follow from the same one-way devices where the flywheel would turn
backwards. The ratchet then holds it at rest with the intermediate shaft,
through the clutch held on (STALLED: a pulse drained it) or through the
over-running clutch, which couples a flywheel slower than the shaft: with
the brake off and delta < 0 (RELEASED_AT_REST: the damper drags the
flywheel towards a car rolling backwards), and, under a drag on the
flywheel (Tin < 0), with the shaft held by the ratchet (HELD_AT_REST) or by
the brake (BRAKED_AT_REST). Those four hold omega1 = omega2 = 0 exactly.
"""

from __future__ import annotations

import enum

import numpy as np
from numpy.typing import NDArray

from .params import Parameters

# Indices into the state vector.
TH1, TH3, W1, W3, TH2 = 0, 1, 2, 3, 4
TIN, TOUT = 5, 6
N_STATE = 5
N_AUG = 7

FloatArray = NDArray[np.float64]


class Actuator(enum.IntEnum):
    """Which switch a PWM command pulses (matches cvt_sim_interfaces/PwmCommand)."""

    NONE = 0
    CLUTCH = 1
    BRAKE = 2


class Mode(enum.IntEnum):
    """Kinematic mode of the intermediate shaft (what omega2 equals)."""

    ENGAGED = 0   # clutch on: omega2 = omega1
    HELD = 1      # clutch off, delta > 0: ratchet holds, omega2 = 0
    FREE = 2      # switches off, delta = 0: omega2 = omega3
    BRAKED = 3    # brake on: omega2 = 0
    RELEASED = 4  # brake off, delta < 0: over-running clutch, omega2 = omega1
    STALLED = 5   # clutch on, flywheel drained to rest: the ratchet holds shaft and flywheel, omega1 = omega2 = 0
    # The flywheel at rest, held through the over-running clutch (omega1 = omega2 = 0):
    RELEASED_AT_REST = 6  # brake off, delta < 0, the ratchet holding shaft and flywheel
    HELD_AT_REST = 7      # switches off, delta > 0, Tin < 0: the ratchet holds the shaft, and the flywheel with it
    BRAKED_AT_REST = 8    # brake on, Tin < 0: the brake holds the shaft, and the flywheel with it


# The modes that hold the flywheel at rest (omega1 = 0 exactly); numbered after the others.
AT_REST = frozenset({Mode.STALLED, Mode.RELEASED_AT_REST, Mode.HELD_AT_REST, Mode.BRAKED_AT_REST})
assert AT_REST == {m for m in Mode if m >= Mode.STALLED}


class Dynamics(enum.Enum):
    """The three distinct system matrices (MODEL.md: A_on, A_off, A_free)."""

    ON = "on"      # omega2 = omega1
    OFF = "off"    # omega2 = 0
    FREE = "free"  # omega2 = omega3, delta constant
    STALL = "stall"  # as OFF, with the flywheel held at rest (omega1 = omega2 = 0)


MODE_DYNAMICS: dict[Mode, Dynamics] = {
    Mode.ENGAGED: Dynamics.ON,
    Mode.RELEASED: Dynamics.ON,
    Mode.HELD: Dynamics.OFF,
    Mode.BRAKED: Dynamics.OFF,
    Mode.FREE: Dynamics.FREE,
    Mode.STALLED: Dynamics.STALL,
    Mode.RELEASED_AT_REST: Dynamics.STALL,
    Mode.HELD_AT_REST: Dynamics.STALL,
    Mode.BRAKED_AT_REST: Dynamics.STALL,
}


def omega2_row(mode: Mode) -> FloatArray:
    """Row c with omega2 = c @ z in this mode."""
    c = np.zeros(N_AUG)
    dyn = MODE_DYNAMICS[mode]
    if dyn is Dynamics.ON:
        c[W1] = 1.0
    elif dyn is Dynamics.FREE:
        c[W3] = 1.0
    return c


def system_matrix(dyn: Dynamics, p: Parameters) -> FloatArray:
    """Augmented 7x7 matrix M with dz/dt = M z, z = [x, Tin, Tout]."""
    i1, i3, k, b = p.flywheel_inertia, p.output_inertia, p.spring_rate, p.damping_rate
    m = np.zeros((N_AUG, N_AUG))
    m[TH1, W1] = 1.0
    m[TH3, W3] = 1.0
    m[W1, TIN] = 1.0 / i1
    m[W3, TOUT] = -1.0 / i3
    if dyn is Dynamics.ON:
        # I1 w1' = Tin - k(th2 - th3) - b(w1 - w3); I3 w3' = k(th2 - th3) + b(w1 - w3) - Tout
        m[W1, [TH3, W1, W3, TH2]] = [k / i1, -b / i1, b / i1, -k / i1]
        m[W3, [TH3, W1, W3, TH2]] = [-k / i3, b / i3, -b / i3, k / i3]
        m[TH2, W1] = 1.0
    elif dyn is Dynamics.OFF:
        # I1 w1' = Tin; I3 w3' = k(th2 - th3) - b w3 - Tout; th2' = 0
        m[W3, [TH3, W3, TH2]] = [-k / i3, -b / i3, k / i3]
    elif dyn is Dynamics.STALL:
        # As OFF, with the flywheel held at rest: w1' = 0.
        m[W1, TIN] = 0.0
        m[W3, [TH3, W3, TH2]] = [-k / i3, -b / i3, k / i3]
    else:
        # I1 w1' = Tin; I3 w3' = k(th2 - th3) - Tout; th2' = w3 (delta constant)
        m[W3, [TH3, TH2]] = [-k / i3, k / i3]
        m[TH2, W3] = 1.0
    return m


def paper_matrices(p: Parameters) -> dict[Dynamics, tuple[FloatArray, FloatArray, FloatArray]]:
    """(A, B_in, B_out) in the paper's 5-state form, read off the augmented matrices."""
    out = {}
    for dyn in (Dynamics.ON, Dynamics.OFF, Dynamics.FREE):
        m = system_matrix(dyn, p)
        out[dyn] = (m[:N_STATE, :N_STATE].copy(), m[:N_STATE, TIN].copy(), m[:N_STATE, TOUT].copy())
    return out
