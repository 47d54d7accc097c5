"""A recorded run in arrays: what the analysis, the plots and resimulation read from a bag.

Fields are read as the bag's own message definitions have them: a bag
written by an older version, whose PlantState lacks a field added since,
loads with that field missing (:attr:`Run.missing`), never an error.

Setpoints carry no stamp. They are placed on simulated time by their publish
time (the DDS source timestamp, recorded as MCAP publish_time) against the
plant's own publish times of its samples, whose stamps are simulated time.
Both are the publishers' clocks, so a recorder that runs behind (lockstep
on a slow machine) does not shift them, as receive times would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import yaml_numbers
from ..wire.convert import stamp_ns
from .check import require_topics
from .reader import bag_counts, bag_topics, decoded_messages

# PlantState fields the analysis uses (older bags may lack some).
STATE_FIELDS = ("mode", "flywheel_angle", "spring_input_angle", "output_angle", "flywheel_speed",
                "spring_input_speed", "output_speed", "spring_torque", "damper_torque", "flywheel_energy",
                "output_energy", "spring_energy", "input_work", "load_work", "dissipated", "energy_residual",
                "overruns", "late_commands", "watchdog_trips", "refused_commands", "overloaded", "publish_rate")
TOPICS = {"/cvt/state", "/cvt/cycle", "/cvt/torque_setpoint", "/cvt/pwm_cmd", "/cvt/parameters"}


@dataclass
class Run:
    """A recorded run in arrays; times [s] are simulated time since the plant's start."""

    cycles: list[Any] = field(default_factory=list)
    state_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_stamp_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # as recorded
    state_log: np.ndarray = field(default_factory=lambda: np.zeros(0))   # recorder receive time [s]
    state_pub: np.ndarray = field(default_factory=lambda: np.zeros(0))   # plant's publish time [s]
    state: dict[str, np.ndarray] = field(default_factory=dict)
    missing: tuple[str, ...] = ()  # STATE_FIELDS this bag's PlantState does not have
    setpoint_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    setpoint: np.ndarray = field(default_factory=lambda: np.zeros(0))
    commands: list[Any] = field(default_factory=list)
    parameters: dict[str, Any] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def has(self, name: str) -> bool:
        return name in self.state


RECORDING = {"/cvt/state": "cvt_sim_interfaces/msg/PlantState", "/cvt/cycle": "cvt_sim_interfaces/msg/CycleReport",
             "/cvt/pwm_cmd": "cvt_sim_interfaces/msg/PwmCommand"}  # what makes a bag a cvt_sim recording


def load_run(bag: str | Path) -> Run:
    """The run in ``bag``; a bag that is no cvt_sim recording, or is damaged, raises a BagError."""
    require_topics(bag, RECORDING, bag_topics(bag))
    run = Run(counts=bag_counts(bag))
    stamps: list[int] = []
    logs: list[int] = []
    pubs: list[int] = []
    rows: dict[str, list[float]] | None = None
    sp_pub: list[int] = []
    sp: list[float] = []
    for m in decoded_messages(bag, TOPICS):
        msg = m.message
        if m.topic == "/cvt/state":
            if rows is None:  # the fields this bag's definition has
                rows = {k: [] for k in STATE_FIELDS if hasattr(msg, k)}
            stamps.append(stamp_ns(msg))
            logs.append(m.log_time)
            pubs.append(m.publish_time)
            for k, col in rows.items():
                col.append(getattr(msg, k))
        elif m.topic == "/cvt/cycle":
            run.cycles.append(msg)
        elif m.topic == "/cvt/torque_setpoint":
            sp_pub.append(m.publish_time)
            sp.append(msg.data)
        elif m.topic == "/cvt/pwm_cmd":
            run.commands.append((m.log_time, msg))
        elif m.topic == "/cvt/parameters":
            doc = yaml_numbers.load(msg.data)
            if isinstance(doc, dict):
                run.parameters = doc
    rows = rows if rows is not None else {k: [] for k in STATE_FIELDS}
    run.missing = tuple(k for k in STATE_FIELDS if k not in rows)
    epoch = int(run.parameters.get("epoch_ns", stamps[0] if stamps else 0))
    st = np.array(stamps, dtype=np.int64)
    run.state_stamp_ns = st
    run.state_t = (st - epoch) / 1e9
    run.state_log = np.array(logs, dtype=np.int64) / 1e9
    run.state_pub = np.array(pubs, dtype=np.int64) / 1e9
    run.state = {k: np.array(v, dtype=float) for k, v in rows.items()}
    run.setpoint = np.array(sp, dtype=float)
    run.setpoint_t = setpoint_times(np.array(sp_pub, dtype=np.int64) / 1e9, run.state_pub, run.state_t)
    return run


def setpoint_times(published: np.ndarray, state_pub: np.ndarray, state_t: np.ndarray) -> np.ndarray:
    """Simulated times [s] of messages published at ``published`` [s], from the samples' publish times."""
    if published.size == 0 or state_pub.size < 2:
        return published
    order = np.argsort(state_pub, kind="stable")  # a resent sample can arrive out of order
    out: np.ndarray = np.interp(published, state_pub[order], state_t[order])
    return out
