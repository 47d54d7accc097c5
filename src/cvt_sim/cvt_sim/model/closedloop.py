"""A closed loop without ROS: plant and controller alternating in simulated time.

It keeps the nodes' timing: the command for period k+1 is decided at the
start of period k, from the state there advanced exactly (with period k's
command) to the boundary, as the ``controller`` node does with the first
sample of each period. The paper's rules see the reference's present value
(a setpoint topic); ``predictive`` sees a preview of it (the setpoint
node's ``/cvt/torque_preview``). The plant steps with :func:`.engine.run_period`,
as the plant node does. For tests and notebooks; the benchmark runs the real nodes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .commands import PwmCommand
from .engine import run_period
from .modes import W1, W3, FloatArray
from .params import Parameters
from .plant import Plant
from .report import PeriodReport
from .roadload import state_of_charge
from .strategy import ControllerSettings, PwmController


@dataclass
class LoopResult:
    time: FloatArray            # sample times [s]
    spring_torque: FloatArray   # y [N*m]
    reference: FloatArray       # r(t) [N*m]
    flywheel_speed: FloatArray  # [rad/s]
    output_speed: FloatArray    # [rad/s]
    state_of_charge: FloatArray  # [-]
    periods: list[PeriodReport] = field(default_factory=list)
    solve_times: list[float] = field(default_factory=list)
    plant: Plant | None = None

    @property
    def rms_error(self) -> float:
        """RMS of y - r over the samples [N*m]."""
        return float(np.sqrt(np.mean((self.spring_torque - self.reference) ** 2)))


def run_closed_loop(params: Parameters, reference: Callable[[float], float], duration: float, *,
                    settings: ControllerSettings | None = None, sample_interval: float = 1e-3,
                    preview: bool | None = None) -> LoopResult:
    """Run ``duration`` [s] of closed loop tracking ``reference`` (time [s] -> torque [N*m]).

    ``preview`` (default: for the strategies that look ahead) lets the controller see
    the reference ahead; without it the reference is held at its value at
    decision time.
    """
    settings = settings or ControllerSettings()
    ctrl = PwmController(settings)
    sees_ahead = settings.capabilities.looks_ahead if preview is None else preview
    plant = Plant(params, PwmCommand(period=params.pwm_period))
    sample_ns = round(sample_interval * 1e9)
    reports: list[PeriodReport] = []
    solve: list[float] = []
    cols: list[FloatArray] = []
    while plant.time < duration:
        t_decide = plant.time
        model = plant.clone()
        model.advance_to(model.period_end)  # to the boundary, with the command now running
        t_next = model.time
        if sees_ahead:
            ref = (lambda tau, t=t_next: reference(t + tau))
        else:
            held = reference(t_decide)
            ref = (lambda tau, v=held: v)
        cmd = ctrl.decide(model, ref, params.pwm_period)
        solve.append(ctrl.last_solve_time)
        run = run_period(plant, sample_ns)
        reports.append(run.report)
        s = run.samples
        if len(s):
            cols.append(np.vstack([s.time, s.spring_torque, s.state[:, W1], s.state[:, W3]]))
        plant.apply_at_boundary(cmd)
    data = np.hstack(cols) if cols else np.zeros((4, 0))
    keep = data[0] < duration
    data = data[:, keep]
    refs = np.array([reference(float(t)) for t in data[0]])
    soc = np.array([state_of_charge(params, float(w)) for w in data[2]])
    return LoopResult(data[0], data[1], refs, data[2], data[3], soc, reports, solve, plant)
