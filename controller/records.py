"""Shared records of the decision core.

Units are SI (metres, radians, seconds) unless the field name says otherwise (``stamp_ns``,
``_ms``). Every record is immutable so that a decision, once taken, cannot be edited by a
driver, and so that two runs can be compared field by field.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

__all__ = [
    "DECISION_FIELDS_COMPARED",
    "ZERO_COMMAND",
    "Command",
    "Decision",
    "Frame",
    "MarkerObservation",
    "Measurement",
    "State",
    "decision_from_dict",
    "decision_to_dict",
]


class State(NamedTuple):
    """Pose of the vehicle in the target frame: ``[chi, y, z, psi]`` (eq. 3)."""

    chi: float
    y: float
    z: float
    psi: float


class Command(NamedTuple):
    """Body-frame velocity command ``[u, w, r]``: surge m/s, heave m/s (down), yaw rate rad/s."""

    u: float
    w: float
    r: float


ZERO_COMMAND = Command(0.0, 0.0, 0.0)
"""The safe command: what a fault gives, never a stale one."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    """One camera frame as it arrives from a bag, the network or the synthetic camera.

    ``encoding`` is ``"jpeg"`` or ``"png"`` for compressed data, or one of ``"rgb8"``,
    ``"bgr8"``, ``"mono8"`` for raw pixels (then ``width``/``height``/``step`` are set).
    """

    stamp_ns: int
    encoding: str
    data: bytes
    width: int = 0
    height: int = 0
    step: int = 0
    frame_id: str = "camera"


@dataclass(frozen=True, slots=True, kw_only=True)
class MarkerObservation:
    """One detected marker (or board) and the pose it implies."""

    marker_id: int
    corners_px: tuple[tuple[float, float], ...]
    state: State | None
    reprojection_error_px: float


@dataclass(frozen=True, slots=True, kw_only=True)
class Measurement:
    """What the vision tracking algorithm (or the state oracle in pure simulation) returns.

    ``state`` is ``None`` when the target was not found or the estimate was rejected;
    ``reason`` then says why (``"target_lost"``, ``"rejected: ..."``). ``error_bound`` is the
    bound on ``||state - true state||`` that the source vouches for (0 for the state oracle);
    the trigger rule's open-loop tube starts from it.
    """

    state: State | None
    reason: str | None = None
    vta_ms: float = 0.0
    observation: MarkerObservation | None = None
    error_bound: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Decision:
    """Everything the scheduler decided at one sample, enough to audit it afterwards.

    Attributes:
        k: sample index, the decision applies over ``[t0 + k dt, t0 + (k + 1) dt)``.
        stamp_ns: sample time ``t0 + k dt`` in integer nanoseconds.
        triggered: whether the VTA and the OCP ran at this sample.
        x: the measured state at a trigger, the nominal prediction between triggers,
            ``None`` when the target was lost.
        command: the command applied over this sample (zero on any fault).
        plan: the planned inputs of the last solve, ``V*(k_i|k_i) ... V*(k_i+N-1|k_i)``
            (only at a trigger; empty otherwise).
        d: the chosen inter-trigger interval ``d_i`` (only at a trigger).
        rule: the trigger rule's name.
        inequality: the values of the rule's inequality, per candidate ``d``, as named
            lists of floats (see ``controller.triggers``), so that the choice can be checked.
        solver: solver status: ``"solve_succeeded"``, ``"fallback_ipopt"``, ``"failed"`` ...
        reason: why the command is zero or the guarantee is void, else ``None``.
        timing_ms: wall-clock timings of the parts that ran (``ocp``, ``vta``, ``step``).
    """

    k: int
    stamp_ns: int
    triggered: bool
    x: State | None
    command: Command
    plan: tuple[Command, ...] = ()
    d: int | None = None
    rule: str = ""
    inequality: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    solver: str | None = None
    reason: str | None = None
    cost: float | None = None
    timing_ms: Mapping[str, float] = field(default_factory=dict)


def decision_to_dict(decision: Decision) -> dict[str, Any]:
    """A JSON-ready dict of a decision; :func:`decision_from_dict` inverts it exactly.

    Floats are kept as Python floats: ``json`` writes their shortest repr, which reads back to
    the same double, so a digest over this form is bit-exact.
    """
    return {
        "k": decision.k,
        "stamp_ns": decision.stamp_ns,
        "triggered": decision.triggered,
        "x": None if decision.x is None else [float(v) for v in decision.x],
        "command": [float(v) for v in decision.command],
        "plan": [[float(v) for v in c] for c in decision.plan],
        "d": decision.d,
        "rule": decision.rule,
        "inequality": {key: [float(v) for v in vals] for key, vals in decision.inequality.items()},
        "solver": decision.solver,
        "reason": decision.reason,
        "cost": decision.cost,
        "timing_ms": dict(decision.timing_ms),
    }


def decision_from_dict(data: Mapping[str, Any]) -> Decision:
    """The inverse of :func:`decision_to_dict`.

    Raises:
        KeyError, TypeError, ValueError: when ``data`` is not a decision.
    """
    x = data["x"]
    return Decision(
        k=int(data["k"]),
        stamp_ns=int(data["stamp_ns"]),
        triggered=bool(data["triggered"]),
        x=None if x is None else State(*(float(v) for v in x)),
        command=Command(*(float(v) for v in data["command"])),
        plan=tuple(Command(*(float(v) for v in c)) for c in data.get("plan", ())),
        d=None if data.get("d") is None else int(data["d"]),
        rule=str(data.get("rule", "")),
        inequality={
            k: tuple(float(v) for v in vals) for k, vals in data.get("inequality", {}).items()
        },
        solver=data.get("solver"),
        reason=data.get("reason"),
        cost=None if data.get("cost") is None else float(data["cost"]),
        timing_ms={k: float(v) for k, v in data.get("timing_ms", {}).items()},
    )


DECISION_FIELDS_COMPARED = (
    "k",
    "stamp_ns",
    "triggered",
    "x",
    "command",
    "plan",
    "d",
    "rule",
    "reason",
)
"""Fields that define a decision for regression (timings and solver timings are excluded)."""
