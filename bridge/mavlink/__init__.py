"""MAVLink for ArduSub: the vehicle link (adapter), signing keys, and a simulated vehicle.

See ``README.md`` in this folder for the wire format, the ArduSub parameters a vehicle needs
and the failsafes that interact with the adapter.
"""

from bridge.mavlink.adapter import AdapterStatus, MavlinkAdapter, manual_sticks
from bridge.mavlink.link import (
    ARDUSUB_MODES,
    FRAMES,
    TYPE_MASK_VELOCITY_YAW_RATE,
    LinkCounters,
    MavlinkLink,
)
from bridge.mavlink.signing import load_signing_key
from bridge.mavlink.vehicle_sim import SimSnapshot, VehicleSim, VehicleSimServer

__all__ = [
    "ARDUSUB_MODES",
    "FRAMES",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "AdapterStatus",
    "LinkCounters",
    "MavlinkAdapter",
    "MavlinkLink",
    "SimSnapshot",
    "VehicleSim",
    "VehicleSimServer",
    "load_signing_key",
    "manual_sticks",
]
