"""Pause, step and run-until for a lockstep plant's simulated time. No ROS: the plant node asks it,
before each period, whether that period may start; its service sets it."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class SimState(enum.Enum):
    RUNNING = "running"
    PAUSED = "paused"
    STEPPING = "stepping"            # a number of periods left, then paused
    RUNNING_UNTIL = "running_until"  # until a simulated time, then paused


# PlantState.sim_state's constants (SIM_*), by state.
SIM_STATE_CODES = {SimState.RUNNING: 0, SimState.PAUSED: 1, SimState.STEPPING: 2, SimState.RUNNING_UNTIL: 3}


class SimCommand(enum.IntEnum):
    """cvt_sim_interfaces/srv/SimControl's command constants."""

    RUN = 0
    PAUSE = 1
    STEP = 2
    RUN_UNTIL = 3


@dataclass
class SimControl:
    state: SimState = SimState.RUNNING
    left: int = 0           # periods still to run (STEPPING)
    until: float = math.inf  # [s] simulated time to stop at (RUNNING_UNTIL)

    def command(self, command: int, periods: int, until: float, now: float) -> tuple[bool, str]:
        """Apply a request; (accepted, what it did or why not). ``now``: the next period's start [s]."""
        try:
            cmd = SimCommand(command)
        except ValueError:
            return False, f"command = {command!r} is not allowed: 0 (run), 1 (pause), 2 (step), 3 (run until)"
        if cmd is SimCommand.RUN:
            self.state, self.left, self.until = SimState.RUNNING, 0, math.inf
            return True, "running"
        if cmd is SimCommand.PAUSE:
            self.state, self.left = SimState.PAUSED, 0
            return True, f"paused at {now:.6f} s"
        if cmd is SimCommand.STEP:
            if periods < 1:
                return False, f"periods = {periods!r} is out of range: allowed >= 1 for step"
            self.state, self.left = SimState.STEPPING, int(periods)
            return True, f"stepping {periods} periods from {now:.6f} s"
        if not (math.isfinite(until) and until > now):
            return False, f"time = {until!r} is out of range: allowed a finite time after {now:.6f} s [s]"
        self.state, self.until = SimState.RUNNING_UNTIL, float(until)
        return True, f"running until {until:.6f} s"

    def may_start(self, period_start: float) -> bool:
        """May the period starting at ``period_start`` [s] run? (A step is used up by a True.)"""
        if self.state is SimState.RUNNING:
            return True
        if self.state is SimState.STEPPING:
            if self.left > 0:
                self.left -= 1
                return True
            self.state = SimState.PAUSED
        elif self.state is SimState.RUNNING_UNTIL:
            if period_start < self.until - 1e-12:
                return True
            self.state = SimState.PAUSED
        return False


__all__ = ["SIM_STATE_CODES", "SimCommand", "SimControl", "SimState"]
