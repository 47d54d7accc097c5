"""The switch-mode CVT model core: plain numpy/scipy, no ROS.

Usable from a notebook::

    from cvt_sim.model import Plant, PwmCommand, Actuator
    plant = Plant()                                   # the paper's machine
    res = plant.run_periods([PwmCommand(Actuator.CLUTCH, 0.0003, 0.05, 600.0)], 1e-4)
    res.periods[0].tracking_error                     # ~6.15, the paper's Table 2
"""

from . import roadload
from .commands import PwmCommand
from .control import optimal_on_time, threshold_on_time
from .energy import EnergyLedger, StoredEnergy, stored_energy
from .modes import MODE_DYNAMICS, Actuator, Dynamics, Mode, paper_matrices, system_matrix
from .params import FIELDS, FieldSpec, Parameters, load_config, save_config
from .plant import AdvanceResult, Plant
from .propagator import ModePropagator
from .report import ModeChange, PeriodReport
from .roadload import RoadLoad
from .samples import Samples, sample_grid
from .scenario import Scenario, load_scenario, parse_scenario
from .strategy import ControllerSettings, PeriodMode, PwmController, Strategy
from .switching import ActuatorLimits, AdaptivePeriod

__all__ = [
    "FIELDS",
    "MODE_DYNAMICS",
    "Actuator",
    "ActuatorLimits",
    "AdaptivePeriod",
    "AdvanceResult",
    "ControllerSettings",
    "Dynamics",
    "EnergyLedger",
    "FieldSpec",
    "Mode",
    "ModeChange",
    "ModePropagator",
    "Parameters",
    "PeriodMode",
    "PeriodReport",
    "Plant",
    "PwmCommand",
    "PwmController",
    "RoadLoad",
    "Samples",
    "Scenario",
    "StoredEnergy",
    "Strategy",
    "load_config",
    "load_scenario",
    "optimal_on_time",
    "paper_matrices",
    "parse_scenario",
    "roadload",
    "sample_grid",
    "save_config",
    "stored_energy",
    "system_matrix",
    "threshold_on_time",
]
