"""Errors of the controller package: one root, subclasses that also derive from builtins."""

from __future__ import annotations

__all__ = ["ConfigError", "ControllerError", "SolverError", "VisionError"]


class ControllerError(Exception):
    """Root of every error the controller package raises on purpose."""


class ConfigError(ControllerError, ValueError):
    """A scenario or config file, key or value is invalid; the message names it."""


class SolverError(ControllerError, RuntimeError):
    """The optimal control problem could not be built or solved."""


class VisionError(ControllerError, ValueError):
    """An image, camera calibration or marker setting is unusable; the message names it."""
