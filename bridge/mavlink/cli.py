"""The ``vehicle-sim`` subcommand: a simulated ArduSub vehicle on a MAVLink link."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from dataclasses import replace
from types import FrameType

__all__ = ["register", "run_vehicle_sim"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``vehicle-sim`` to the ``auv-servo`` subcommands."""
    parser = sub.add_parser(
        "vehicle-sim",
        help="simulated ArduSub vehicle: the autopilot side of MAVLink over the perturbed plant",
        description=(
            "Speak MAVLink 2 as ArduSub does (HEARTBEAT as MAV_TYPE_SUBMARINE, COMMAND_ACK for "
            "arm and mode, GUIDED velocity setpoints and MANUAL_CONTROL, the 3 s setpoint "
            "timeout, ATTITUDE and LOCAL_POSITION_NED) while integrating the perturbed plant "
            "from [start] with a lagging setpoint follower ([mavlink] sim_tau_s, sim_gain). "
            "Runs until SIGINT/SIGTERM or --duration. Exit codes: 0 ok, 2 bad input."
        ),
    )
    parser.add_argument("--config", metavar="F", help="scenario/service TOML file or name")
    parser.add_argument(
        "--mavlink",
        metavar="URL",
        help="connection string (default [mavlink] sim_url, e.g. udpout:127.0.0.1:14550)",
    )
    parser.add_argument(
        "--signing-key",
        metavar="F",
        help="MAVLink 2 signing key file, mode 0600 (default [mavlink] signing_key)",
    )
    parser.add_argument(
        "--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: never)"
    )
    parser.set_defaults(func=run_vehicle_sim)


def _fail(msg: str) -> int:
    print(f"auv-servo vehicle-sim: error: {msg}", file=sys.stderr)
    return 2


def run_vehicle_sim(args: argparse.Namespace) -> int:
    """Handler of ``vehicle-sim``: 0 after a clean stop, 2 on bad input (message on stderr)."""
    from bridge.errors import BridgeError
    from bridge.mavlink.signing import load_signing_key
    from bridge.mavlink.vehicle_sim import VehicleSim, VehicleSimServer
    from controller.config import Config, load_config
    from controller.errors import ConfigError

    try:
        config = load_config(args.config) if args.config else Config()
    except ConfigError as err:
        return _fail(str(err))
    mcfg = config.mavlink
    if args.mavlink:
        try:
            mcfg = replace(mcfg, sim_url=args.mavlink)
        except ConfigError as err:
            return _fail(f"--mavlink: {err}")
    if not (args.duration >= 0):
        return _fail(f"--duration must be >= 0, got {args.duration}")
    key_path = args.signing_key or (config.resolve(mcfg.signing_key) if mcfg.signing_key else "")
    try:
        key = load_signing_key(key_path) if key_path else None
        server = VehicleSimServer(VehicleSim(config), mcfg, signing_key=key)
        server.open()
    except BridgeError as err:
        return _fail(str(err))

    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    print(
        f"vehicle-sim: system {mcfg.target_system} on {server.url}, "
        f"signing {'on' if key else 'off'}, tau {mcfg.sim_tau_s:g} s, gain {mcfg.sim_gain:g}",
        file=sys.stderr,
        flush=True,
    )
    try:
        server.run(stop, args.duration or None)
    finally:
        counters = server.counters()
        server.close()
    print(f"vehicle-sim: stopped ({counters})", file=sys.stderr, flush=True)
    return 0
