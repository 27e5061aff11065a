"""The decision core: model, constraints, OCP, trigger rules, scheduler, vision and simulation."""

from controller.config import Config, load_config
from controller.errors import ConfigError, ControllerError, SolverError, VisionError
from controller.records import (
    ZERO_COMMAND,
    Command,
    Decision,
    Frame,
    MarkerObservation,
    Measurement,
    State,
)

__all__ = [
    "ZERO_COMMAND",
    "Command",
    "Config",
    "ConfigError",
    "ControllerError",
    "Decision",
    "Frame",
    "MarkerObservation",
    "Measurement",
    "SolverError",
    "State",
    "VisionError",
    "load_config",
]
