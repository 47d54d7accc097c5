"""Re-run a recording through a fresh plant and compare with what was recorded.

The plant's parameters come from the recorded ``/cvt/parameters``. The PWM
commands are the ones each period report says were applied: in real time
when a command arrives is not reproducible, what it did is (the watchdog's
releases included); for lockstep they are checked against the recorded
``/cvt/pwm_cmd`` stream (the k-th command runs period k). Every period is
stepped by :func:`cvt_sim.model.engine.run_period`, the plant node's own
stepping in both clocks, so a recording is reproduced bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model import Parameters, Plant, PwmCommand
from ..model.engine import run_period
from ..model.modes import FloatArray
from ..wire.convert import command_from_msg
from .run import load_run

COMPARED = ("flywheel_angle", "output_angle", "flywheel_speed", "output_speed", "spring_input_angle")


@dataclass
class Comparison:
    clock_mode: str
    periods: int
    samples: int
    identical: bool
    max_abs_deviation: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        return {"clock_mode": self.clock_mode, "periods": self.periods, "samples": self.samples,
                "identical": self.identical, "max_abs_deviation": self.max_abs_deviation}


def resimulate(bag: str | Path) -> Comparison:
    run = load_run(bag)
    doc = run.parameters
    if not doc or "model" not in doc:
        raise ValueError(f"{bag}: no /cvt/parameters recorded: cannot rebuild the plant")
    params = Parameters.from_mapping(doc["model"], source=f"{bag}:/cvt/parameters")
    mode = str(doc.get("clock_mode", "realtime"))
    sample_ns = int(doc["sample_ns"])
    epoch = int(doc.get("epoch_ns", 0))
    cycles = sorted(run.cycles, key=lambda c: c.period_index)
    if not cycles or cycles[0].period_index != 0:
        raise ValueError(f"{bag}: the recording does not start at period 0: start the recorder before the plant")
    n_periods = cycles[-1].period_index + 1
    by_period = {int(c.period_index): c for c in cycles}
    missing = [k for k in range(1, n_periods) if k not in by_period]
    if missing:
        raise ValueError(f"{bag}: period reports missing for periods {missing[:5]}: cannot resimulate")
    commands = [command_from_msg(by_period[k]) for k in range(1, n_periods)]  # period k's applied PWM command
    issued = [command_from_msg(m) for _, m in run.commands]
    if mode == "lockstep" and len(issued) >= len(commands) and issued[:len(commands)] != commands:
        raise ValueError(f"{bag}: the recorded /cvt/pwm_cmd stream differs from the commands the reports "
                         "say were applied")
    # Recorded states by sample index (load_run has read them already).
    rows = np.column_stack([run.state[f] for f in COMPARED])
    recorded = {round((int(ns) - epoch) / sample_ns): rows[i] for i, ns in enumerate(run.state_stamp_ns)}
    plant = Plant(params, PwmCommand(period=params.pwm_period))
    sim = _replayed(plant, commands, n_periods, sample_ns)
    common = sorted(set(sim) & set(recorded))
    if not common:
        raise ValueError(f"{bag}: no recorded state sample falls in the resimulated span")
    a = np.array([sim[i] for i in common])
    b = np.array([recorded[i] for i in common])
    dev = np.abs(a - b).max(axis=0)
    return Comparison(mode, plant.period_index, len(common), bool(np.array_equal(a, b)),
                      {f: float(d) for f, d in zip(COMPARED, dev, strict=True)})


def _replayed(plant: Plant, commands: list[PwmCommand], n_periods: int, sample_ns: int) -> dict[int, FloatArray]:
    """The states of every sample by grid index: period k run with the k-th command, as the node runs it."""
    sim: dict[int, FloatArray] = {}
    for k in range(min(n_periods, len(commands) + 1)):
        run = run_period(plant, sample_ns, commands[k - 1] if k > 0 else None)
        for t, x in zip((run.times_ns // sample_ns).tolist(), run.samples.state, strict=True):
            sim[t] = x
    return sim
