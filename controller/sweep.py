"""A sweep over start poses and currents: every rule against the periodic baseline.

Each case draws a start pose inside the visible set (with room for the tightening), a current
speed in ``[0, current_max]`` and a direction (azimuth uniform, elevation in +-30 degrees), and a
seed for the sway. Every case is run under ``classic``, ``periodic`` with periods 1..5, the
``paper`` rule and the ``self`` rule for each ``sigma``; costs are divided by the same case's
classic cost so that cases of different difficulty can be averaged. ``w_bar`` is the bound of
the whole sweep, ``(sway_max + current_max) dt``, so every case stays within it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.config import Config, PoseConfig
from controller.constraints import Geometry, visibility
from controller.sim import simulate

__all__ = ["SweepCase", "make_cases", "pareto_summary", "plot_pareto", "run_sweep"]

PERIODS = (1, 2, 3, 4, 5)


@dataclass(frozen=True, slots=True, kw_only=True)
class SweepCase:
    """One start pose, current and seed."""

    index: int
    start: tuple[float, float, float, float]
    current_speed: float
    azimuth_deg: float
    elevation_deg: float
    seed: int


def make_cases(cfg: Config, n: int, *, seed: int = 0, current_max: float = 0.05) -> list[SweepCase]:
    """``n`` cases drawn from a seeded generator (the same ``seed`` gives the same cases)."""
    rng = np.random.default_rng(seed)
    geo = Geometry.from_config(cfg)
    cases: list[SweepCase] = []
    while len(cases) < n:
        x = (
            float(rng.uniform(-1.4, -0.8)),
            float(rng.uniform(-0.5, 0.5)),
            float(rng.uniform(-0.25, 0.25)),
            float(rng.uniform(-0.5, 0.5)),
        )
        if min(float(g) for g in visibility(np.array(x), geo)) < 0.05:
            continue
        cases.append(
            SweepCase(
                index=len(cases),
                start=x,
                current_speed=float(rng.uniform(0.0, current_max)),
                azimuth_deg=float(rng.uniform(0.0, 360.0)),
                elevation_deg=float(rng.uniform(-30.0, 30.0)),
                seed=int(rng.integers(0, 2**31 - 1)),
            )
        )
    return cases


def _variants(sigmas: Sequence[float]) -> list[tuple[str, dict[str, Any]]]:
    out: list[tuple[str, dict[str, Any]]] = [("classic", {})]
    # Period 1 is classic itself; it is reported under both names without running twice.
    out += [(f"periodic-{p}", {"rule": "periodic", "period": p}) for p in PERIODS if p > 1]
    out.append(("paper", {"rule": "paper"}))
    out += [(f"self-{s:g}", {"rule": "self", "sigma": s}) for s in sigmas]
    return out


def _case_config(cfg: Config, case: SweepCase, w_bar: float) -> Config:
    dist = replace(
        cfg.disturbance,
        current_speed=case.current_speed,
        current_azimuth_deg=case.azimuth_deg,
        current_elevation_deg=case.elevation_deg,
    )
    return replace(
        cfg,
        start=PoseConfig(pose=case.start),
        disturbance=dist,
        scenario=replace(cfg.scenario, seed=case.seed),
        trigger=replace(cfg.trigger, w_bar=w_bar),
    )


def _run_case(args: tuple[Config, SweepCase, float, tuple[float, ...]]) -> list[dict[str, Any]]:
    cfg, case, w_bar, sigmas = args
    base = _case_config(cfg, case, w_bar)
    rows: list[dict[str, Any]] = []
    for name, trig in _variants(sigmas):
        rule = trig.get("rule", "classic")
        run_cfg = replace(base, trigger=replace(base.trigger, **{"rule": rule, **trig}))
        m = simulate(run_cfg).metrics
        rows.append(
            {
                "case": case.index,
                "variant": name,
                "triggers": m["triggers"],
                "steps": m["steps"],
                "cost": m["cost"],
                "fov_violations": m["fov_violations"],
                "input_violations": m["input_violations"],
                "claims": m["claims"],
                "claims_certified": m["claims_certified"],
                "claims_void": m["claims_void"],
                "faults": m["faults"],
                "final_error": m["final_error"],
            }
        )
        if name == "classic":
            rows.append({**rows[-1], "variant": "periodic-1"})
    return rows


def run_sweep(
    cfg: Config,
    n: int,
    *,
    sigmas: Sequence[float] = (0.05, 0.1, 0.2, 0.4, 0.8),
    current_max: float = 0.05,
    workers: int = 2,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run the sweep; returns per-case rows and the Pareto summary."""
    cases = make_cases(cfg, n, seed=seed, current_max=current_max)
    w_bar = (cfg.disturbance.sway_max + current_max) * cfg.model.dt
    jobs = [(cfg, case, w_bar, tuple(sigmas)) for case in cases]
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        for i, job in enumerate(jobs):
            rows += _run_case(job)
            if progress is not None:
                progress(i + 1, len(jobs))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, part in enumerate(pool.map(_run_case, jobs)):
                rows += part
                if progress is not None:
                    progress(i + 1, len(jobs))
    return {
        "scenario": cfg.scenario.name,
        "cases": n,
        "w_bar": w_bar,
        "current_max": current_max,
        "sigmas": list(sigmas),
        "summary": pareto_summary(rows),
        "rows": rows,
    }


def pareto_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean trigger fraction and mean cost ratio (to the case's classic run) per variant.

    Each ``self`` variant also gets the periodic curve's cost at its trigger fraction
    (piecewise linear between periods) and whether it lies on or below it.
    """
    classic = {r["case"]: r["cost"] for r in rows if r["variant"] == "classic"}
    names = list(dict.fromkeys(r["variant"] for r in rows))
    out = []
    for name in names:
        sel = [r for r in rows if r["variant"] == name]
        frac = float(np.mean([r["triggers"] / r["steps"] for r in sel]))
        ratio = float(np.mean([r["cost"] / classic[r["case"]] for r in sel]))
        out.append(
            {
                "variant": name,
                "trigger_fraction": frac,
                "cost_ratio": ratio,
                "cost_ratio_p90": float(
                    np.percentile([r["cost"] / classic[r["case"]] for r in sel], 90)
                ),
                "fov_violations": int(sum(r["fov_violations"] for r in sel)),
                "input_violations": int(sum(r["input_violations"] for r in sel)),
                "claims": int(sum(r["claims"] for r in sel)),
                "claims_certified": int(sum(r["claims_certified"] for r in sel)),
                "claims_void": int(sum(r["claims_void"] for r in sel)),
                "faults": int(sum(r["faults"] for r in sel)),
            }
        )
    periodic = sorted(
        (
            (s["trigger_fraction"], s["cost_ratio"])
            for s in out
            if s["variant"].startswith(("periodic", "classic"))
        ),
    )
    xs = np.array([p[0] for p in periodic])
    ys = np.array([p[1] for p in periodic])
    for s in out:
        if s["variant"].startswith("self"):
            baseline = float(np.interp(s["trigger_fraction"], xs, ys))
            if s["trigger_fraction"] < xs[0]:
                # Fewer triggers than period 5: extend the last segment (a conservative line).
                slope = (ys[1] - ys[0]) / (xs[1] - xs[0]) if len(xs) > 1 else 0.0
                baseline = float(ys[0] + slope * (s["trigger_fraction"] - xs[0]))
            s["periodic_cost_at_same_triggers"] = baseline
            s["below_periodic"] = bool(s["cost_ratio"] <= baseline + 1e-12)
    return out


def plot_pareto(result: dict[str, Any], path: Any) -> Any:
    """Cost against triggers: the periodic curve, the paper rule and the self rule's points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = result["summary"]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    per = sorted(
        (s for s in summary if s["variant"].startswith(("periodic", "classic"))),
        key=lambda s: s["trigger_fraction"],
    )
    selfs = [s for s in summary if s["variant"].startswith("self")]
    curves = (
        (per, "o-", "0.4", "periodic 1..5 (baseline)", ("periodic-", "p")),
        (selfs, "s-", "tab:blue", "self (sigma)", ("self-", "σ=")),
    )
    for points, style, colour, label, (prefix, short) in curves:
        xs = [s["trigger_fraction"] for s in points]
        ys = [s["cost_ratio"] for s in points]
        ax.plot(xs, ys, style, c=colour, label=label)
        for s, x, y in zip(points, xs, ys, strict=True):
            ax.annotate(s["variant"].replace(prefix, short), (x, y), fontsize=7)
    paper = [s for s in summary if s["variant"] == "paper"]
    if paper:
        ax.plot(
            [paper[0]["trigger_fraction"]],
            [paper[0]["cost_ratio"]],
            "x",
            c="tab:red",
            ms=9,
            label="paper eq. 20",
        )
    ax.set_xlabel("triggers / samples (mean over cases)")
    ax.set_ylabel("closed-loop cost / classic cost (mean over cases)")
    ax.set_title(
        f"{result['scenario']}: {result['cases']} cases, currents up to {result['current_max']} m/s"
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
