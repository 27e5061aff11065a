"""The live edge: Zenoh service, telemetry, MAVLink adapter, vehicle simulator, systemd."""

from bridge.errors import BridgeError, LinkError

__all__ = ["BridgeError", "LinkError"]
