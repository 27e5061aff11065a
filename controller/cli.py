"""Subcommands of the controller package: ``sim``, ``bench``, ``detect``."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the controller subcommands."""
    del sub
