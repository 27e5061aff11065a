"""Visibility and range constraints (eqs. 8a-8e), their tightening, and the paper's constants.

Each of the seven state constraints is written ``g_i(x) >= 0`` and scaled so that ``g_i`` is a
distance in metres for a fixed heading; that makes the field-of-view margin readable and gives each
``g_i`` a simple bound on its gradient, which the tightening ``X_j = X ~ B(r_j)`` needs.

The field of view is the exact one of a pinhole camera at the body origin looking along body
x: a corner ``c = (0, y_c, z_c)`` of the target is in view when its depth ``d_c`` along the
optical axis and its lateral offset ``l_c`` satisfy ``|l_c| <= tan(a/2) d_c`` and
``|z_c - z| <= tan(b/2) d_c``. Both are linear in the corner, so the four corners are the
extreme cases. The printed 8a-8b are this condition for the worst corner; the printed 8c-8d use
``-chi`` as depth, which is the pinhole depth only at ``psi = 0`` (see ``visibility_paper``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.model import lipschitz_paper, lipschitz_tight

__all__ = [
    "CONSTRAINT_NAMES",
    "Geometry",
    "PaperConstants",
    "paper_constants",
    "tightening_radii",
    "visibility",
    "visibility_bound",
    "visibility_paper",
]

FloatArray = NDArray[np.float64]

CONSTRAINT_NAMES = (
    "right_edge",
    "left_edge",
    "bottom_edge_corner_left",
    "bottom_edge_corner_right",
    "top_edge_corner_left",
    "top_edge_corner_right",
    "range",
)


@dataclass(frozen=True, slots=True, kw_only=True)
class Geometry:
    """What the visibility set needs: half angles of view, target half size, range."""

    half_a: float
    half_b: float
    y_t: float
    z_t: float
    range_max: float

    @classmethod
    def from_config(cls, cfg: Config) -> Geometry:
        """Angles from ``[camera]``, size from ``[target]``, range from ``[limits]``."""
        return cls(
            half_a=math.radians(cfg.camera.hfov_deg) / 2.0,
            half_b=math.radians(cfg.camera.vfov_deg) / 2.0,
            y_t=cfg.target.half_width,
            z_t=cfg.target.half_height,
            range_max=cfg.limits.range_max,
        )


def _corner_terms(x: Any, y_c: float, cos: Any, sin: Any) -> tuple[Any, Any]:
    """Depth along the optical axis and lateral offset (to the right) of corner ``y_c``."""
    chi, y, psi = x[0], x[1], x[3]
    depth = -chi * cos(psi) + (y_c - y) * sin(psi)
    lateral = chi * sin(psi) + (y_c - y) * cos(psi)
    return depth, lateral


def visibility(
    x: Any, geo: Geometry, *, cos: Any = np.cos, sin: Any = np.sin, sqrt: Any = np.sqrt
) -> list[Any]:
    """The seven constraints ``g_i(x) >= 0`` of the exact visible set (``CONSTRAINT_NAMES`` order).

    Generic over numpy and CasADi (pass ``ca.cos``, ``ca.sin``, ``ca.sqrt``).
    """
    sa, ca_ = math.sin(geo.half_a), math.cos(geo.half_a)
    tb = math.tan(geo.half_b)
    nb = 1.0 / math.sqrt(1.0 + tb * tb)
    out: list[Any] = []
    corners = (-geo.y_t, geo.y_t)
    # Right edge (lateral <= tan(a/2) depth): the corner coefficient is -y_c cos(psi + a/2),
    # so the right corner (+y_T) binds whenever |psi + a/2| < pi/2; the left edge likewise
    # binds at -y_T whenever |psi - a/2| < pi/2. Outside that domain the target cannot be in
    # view from chi < 0 anyway. Two constraints instead of four keep the QP small.
    for s, y_c in ((1.0, geo.y_t), (-1.0, -geo.y_t)):
        depth, lateral = _corner_terms(x, y_c, cos, sin)
        out.append(sa * depth - s * ca_ * lateral)
    z = x[2]
    for s in (1.0, -1.0):  # bottom edge (z_c - z <= tan(b/2) depth with z_c = +z_T), then top
        for y_c in corners:
            depth, _ = _corner_terms(x, y_c, cos, sin)
            out.append(nb * (tb * depth - geo.z_t + s * z))
    out.append((geo.range_max**2 - x[0] ** 2 - x[1] ** 2) / (2.0 * geo.range_max))
    return out


def visibility_bound(x: Any, geo: Geometry, radius: Any, *, sqrt: Any = np.sqrt) -> list[Any]:
    """Upper bounds of ``||grad g_i||`` over the ball of ``radius`` around ``x``.

    With these, ``g_i(x) >= L_i(x, r) r`` implies ``g_i(x + e) >= 0`` for all ``||e|| <= r``
    (mean value theorem): the Pontryagin difference ``X ~ B(r)``, soundly, not to first order.
    """
    chi, y = x[0], x[1]
    sb = math.sin(geo.half_b)
    out: list[Any] = []
    dists = [sqrt(chi**2 + (y_c - y) ** 2) + radius for y_c in (-geo.y_t, geo.y_t)]
    out.extend(sqrt(1.0 + d**2) for d in (dists[1], dists[0]))
    out.extend(sqrt(1.0 + (sb * d) ** 2) for d in dists)
    out.extend(sqrt(1.0 + (sb * d) ** 2) for d in dists)
    out.append((sqrt(chi**2 + y**2) + radius) / geo.range_max)
    return out


def visibility_paper(x: FloatArray, geo: Geometry) -> FloatArray:
    """Eqs. 8a-8e exactly as printed (unscaled), for comparison and for the paper's constants."""
    chi, y, z, psi = (float(v) for v in x)
    tb = math.tan(geo.half_b)
    return np.array(
        [
            -y + chi * math.tan(psi - geo.half_a) - geo.y_t,
            y - chi * math.tan(psi + geo.half_a) - geo.y_t,
            -z - chi * tb - geo.z_t,
            z - chi * tb - geo.z_t,
            geo.range_max**2 - chi**2 - y**2,
        ]
    )


def tightening_radii(horizon: int, l_f: float, w_bar: float, cap: float = math.inf) -> FloatArray:
    """``r_j = min(cap, sum_{i<j} L_f^i w_bar)`` for ``j = 0..N`` (Lemma 2; ``r_0 = 0``).

    The same radii serve any open-loop interval ``m``: the candidate from ``k + m`` deviates
    from the old plan at step ``j`` by ``L_f^(j-m) S(m) w_bar = r_j - r_(j-m)``, so
    ``X_j ⊕ B(r_j - r_(j-m)) ⊆ X_(j-m)``; that is what recursive feasibility needs. A cap
    breaks this argument beyond the step where it binds, which the trigger rules account for.
    """
    powers = l_f ** np.arange(horizon + 1, dtype=np.float64)
    sums = np.concatenate([[0.0], np.cumsum(powers[:horizon])]) * w_bar
    return np.minimum(sums, cap)


@dataclass(frozen=True, slots=True, kw_only=True)
class PaperConstants:
    """The paper's constants (Lemma 1, eq. 13, Assumption 3) beside the tight ones."""

    l_f_paper: float
    l_f_tight: float
    l_F_paper: float
    l_E_paper: float
    z_max: float
    q_min: float
    sigma_max_q: float
    sigma_max_p: float


def paper_constants(cfg: Config) -> PaperConstants:
    """Evaluate the printed constants for a configuration."""
    geo = Geometry.from_config(cfg)
    z_max = geo.range_max * math.tan(geo.half_b) - geo.z_t
    s_q = max(cfg.cost.q)
    s_p = max(cfg.cost.p)
    l_F = 2.0 * math.sqrt(geo.range_max**2 + z_max**2 + (math.pi / 2.0) ** 2) * s_q
    return PaperConstants(
        l_f_paper=lipschitz_paper(cfg.limits.u_max, cfg.model.dt),
        l_f_tight=lipschitz_tight(cfg.limits.u_max, cfg.model.dt),
        l_F_paper=l_F,
        l_E_paper=2.0 * cfg.trigger.epsilon0 * s_p,
        z_max=z_max,
        q_min=min(*cfg.cost.q, *cfg.cost.r),
        sigma_max_q=s_q,
        sigma_max_p=s_p,
    )
