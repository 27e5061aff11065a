"""Subcommands of the replay package: ``replay``."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the replay subcommands (filled in by the replay work)."""
    del sub
