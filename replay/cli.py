"""Subcommands of the replay package: ``replay``."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["controller_hooks", "register"]


def controller_hooks() -> dict[str, Any]:
    """Hooks that the replay package hands to the controller's ``sim`` and ``bench``."""
    return {}


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the replay subcommands (filled in by the replay work)."""
    del sub
