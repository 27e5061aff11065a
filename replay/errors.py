"""Errors of the replay package."""

from __future__ import annotations

__all__ = ["BagError", "GoldenMismatch", "ReplayError"]


class ReplayError(Exception):
    """Root of every error the replay package raises on purpose."""


class BagError(ReplayError, ValueError):
    """A bag is missing, corrupt, truncated or has no usable image topic; the message names it."""


class GoldenMismatch(ReplayError):
    """Replayed decisions differ from the golden file."""
