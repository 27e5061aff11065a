"""Errors of the bridge package."""

from __future__ import annotations

__all__ = ["BridgeError", "LinkError", "SigningError"]


class BridgeError(Exception):
    """Root of every error the bridge package raises on purpose."""


class LinkError(BridgeError, ConnectionError):
    """The vehicle link (MAVLink) or the transport (Zenoh) failed; the message names it."""


class SigningError(BridgeError, ValueError):
    """A MAVLink signing key file is missing, malformed or not mode 0600."""
