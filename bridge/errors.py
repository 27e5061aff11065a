"""Errors of the bridge package."""

from __future__ import annotations

__all__ = ["AckError", "BridgeError", "LinkError", "SigningError"]


class BridgeError(Exception):
    """Root of every error the bridge package raises on purpose."""


class LinkError(BridgeError, ConnectionError):
    """The vehicle link (MAVLink) or the transport (Zenoh) failed; the message names it."""


class SigningError(BridgeError, ValueError):
    """A MAVLink signing key file is missing, malformed or not mode 0600."""


class AckError(LinkError):
    """The vehicle refused a MAVLink command, or sent no ``COMMAND_ACK`` in time.

    The message names the command, the vehicle and the result (``MAV_RESULT_DENIED`` ...).
    """
