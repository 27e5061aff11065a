"""Subcommands of the replay package: ``replay``.

``auv-servo replay BAG [--config F] [--topic T] [--golden F] [--update-golden] [--out F] [--json]``

Exit codes: 0 success; 1 a check failed (the golden file differs, or the decisions recorded in
the bag are not reproduced); 2 bad input (a message on stderr naming the file, key or value;
nothing is written half-way).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["controller_hooks", "register"]


def controller_hooks() -> dict[str, Any]:
    """Hooks that the replay package hands to the controller's ``sim`` and ``bench``."""
    return {}


def _fail(msg: str) -> int:
    print(f"auv-servo replay: error: {msg}", file=sys.stderr)
    return 2


def _replay(args: argparse.Namespace) -> int:
    from controller.config import Config, load_config
    from controller.errors import ControllerError
    from replay.decisions import write_decisions_jsonl, write_decisions_mcap
    from replay.errors import ReplayError
    from replay.golden import compare_decisions, read_golden, update_golden
    from replay.run import replay_bag

    if args.update_golden and not args.golden:
        return _fail("--update-golden needs --golden FILE (the file to rewrite)")
    out = Path(args.out) if args.out else None
    if out is not None:
        if out.suffix not in (".jsonl", ".mcap"):
            return _fail(f"--out {out}: expected a .jsonl or .mcap file name")
        if not out.parent.is_dir():
            return _fail(f"--out {out}: folder {out.parent} does not exist")
    if args.steps is not None and args.steps < 1:
        return _fail(f"--steps must be at least 1, got {args.steps}")
    try:
        cfg = load_config(args.config) if args.config else Config()
        golden = read_golden(args.golden) if args.golden and not args.update_golden else None
        result = replay_bag(
            args.bag,
            cfg,
            topic=args.topic,
            steps=args.steps,
            keep_frames=out is not None and out.suffix == ".mcap",
            quiet=args.quiet or args.json,
        )
    except (ReplayError, ControllerError, ValueError) as err:
        return _fail(str(err))

    report: dict[str, Any] = result.summary()
    report["mismatches"] = None
    report["first_mismatch"] = None
    report["recorded_mismatches"] = None
    report["golden"] = args.golden
    report["golden_update"] = None
    report["out"] = None if out is None else str(out)
    failed: list[str] = []

    if result.recorded is not None and not args.ignore_recorded:
        live = compare_decisions(result.decisions, result.recorded)
        report["recorded_mismatches"] = live.mismatches
        if not live.ok:
            failed.append(f"the decisions recorded in {args.bag}: {live.describe()}")
    try:
        if out is not None:
            if out.suffix == ".mcap":
                write_decisions_mcap(
                    out,
                    result.decisions,
                    result.triggered,
                    metadata={"bag": str(args.bag), "topic": result.topic},
                )
            else:
                write_decisions_jsonl(out, result.decisions)
        if args.update_golden:
            report["golden_update"] = update_golden(args.golden, result.decisions)
    except ReplayError as err:
        return _fail(str(err))
    if golden is not None:
        cmp = compare_decisions(result.decisions, golden)
        report["mismatches"] = cmp.mismatches
        if cmp.first is not None:
            report["first_mismatch"] = cmp.first.describe()
            failed.append(f"golden {args.golden}: {cmp.describe()}")

    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"replay {result.bag} ({result.kind}, {result.topic}): {result.frames} frames, "
            f"{result.samples} samples, {result.triggers} triggers, "
            f"{result.realtime_factor:.1f}x real time"
        )
        print(f"decisions digest {result.digest}")
        if report["recorded_mismatches"] == 0:
            print(f"reproduces the {len(result.recorded or ())} decisions recorded in the bag")
        if report["mismatches"] == 0:
            print(f"matches golden {args.golden} ({len(golden or ())} samples)")
        if report["golden_update"]:
            print(report["golden_update"])
        if out is not None:
            print(f"decisions written to {out}")
    for line in failed:
        print(f"auv-servo replay: check failed: {line}", file=sys.stderr)
    return 1 if failed else 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser(
        "replay",
        help="run a recorded camera bag through vision and controller; check against goldens",
        description=(
            "Replay the camera topic of BAG (MCAP with the ROS 2 profile, ROS 1 .bag, or a "
            "rosbag2 directory with sqlite3 or mcap storage) through the vision tracking "
            "algorithm and the scheduler: at sample k the newest frame stamped at or before "
            "t0 + k dt, decoded only at triggers. Checks the decisions against --golden and "
            "against the decisions a `sim --record` recording carries. Exit codes: 0 ok, "
            "1 a check failed, 2 bad input."
        ),
    )
    p.add_argument("bag", metavar="BAG", help="the bag file or rosbag2 directory")
    p.add_argument(
        "--config", metavar="F", help="scenario/config TOML (default: the built-in defaults)"
    )
    p.add_argument("--topic", metavar="T", help="camera topic, when the bag has several")
    p.add_argument(
        "--golden", metavar="F", help="golden decisions (JSON lines) to compare with; exit 1 if not"
    )
    p.add_argument(
        "--update-golden",
        action="store_true",
        help="rewrite the --golden file with this replay's decisions and say what changed",
    )
    p.add_argument(
        "--out", metavar="F", help="write the decisions: F.jsonl (JSON lines) or F.mcap (Foxglove)"
    )
    p.add_argument("--steps", type=int, metavar="N", help="replay at most N samples")
    p.add_argument(
        "--ignore-recorded",
        action="store_true",
        help="do not check the decisions recorded in the bag (after a deliberate change)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.set_defaults(func=_replay)
