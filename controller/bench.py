"""Solver and scheduler timings: medians and p99 over closed-loop runs, IPOPT as the baseline.

Timings are measured here, in a benchmark, never asserted in the test suite.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from controller.config import Config
from controller.model import Plant
from controller.ocp import Ocp
from controller.records import Measurement, State
from controller.scheduler import Scheduler
from controller.triggers import PeriodicRule

__all__ = ["bench_ocp", "bench_step"]


def _stats_ms(samples: list[float]) -> tuple[float, float]:
    arr = np.asarray(samples) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 99))


def _closed_loop_states(cfg: Config, horizon: int) -> list[np.ndarray]:
    """The measured states of a classic closed-loop run (the problems every solver then gets)."""
    ocp = Ocp(cfg, horizon=horizon)
    plant = Plant.create(
        np.asarray(cfg.start.pose), cfg.model.dt, cfg.disturbance, cfg.scenario.seed
    )
    goal = np.asarray(cfg.goal.pose)
    states = []
    for _ in range(cfg.scenario.steps):
        states.append(plant.x.copy())
        sol = ocp.solve(plant.x, goal)
        ocp.shift(1)
        plant.step(sol.inputs[0] if sol.success else np.zeros(3))
    return states


def _time_solver(ocp: Ocp, states: list[np.ndarray], goal: np.ndarray) -> tuple[list[float], int]:
    times = []
    failures = 0
    for x in states:
        t = time.perf_counter()
        sol = ocp.solve(x, goal)
        times.append(time.perf_counter() - t)
        failures += 0 if sol.status == "solve_succeeded" else 1
        ocp.shift(1)
    return times, failures


def bench_ocp(
    cfg: Config,
    horizons: tuple[int, ...] = (6, 12, 25),
    *,
    jit: bool = True,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, object]]:
    """OCP solve time per horizon for the fast solver(s) and IPOPT on the same problems.

    Each row: horizon, solver, median_ms, p99_ms, fallbacks (solves not finished by the fast
    solver alone), and ``ipopt_ratio`` (IPOPT median over this median).
    """
    goal = np.asarray(cfg.goal.pose)
    rows: list[dict[str, object]] = []
    for n in horizons:
        cap = cfg.model.tightening_cap
        run_cfg = replace(cfg, model=replace(cfg.model, horizon=n, tightening_cap=min(cap, 0.1)))
        states = _closed_loop_states(run_cfg, n)
        fast = "sqp" if n <= 10 else "fatrop"
        variants = [(fast, False)]
        if jit:
            variants.append((fast, True))
        variants.append(("ipopt", False))
        medians: dict[str, float] = {}
        for solver, use_jit in variants:
            name = solver + ("+jit" if use_jit else "")
            if progress is not None:
                progress(f"ocp N={n} {name}")
            t_build = time.perf_counter()
            ocp = Ocp(run_cfg, horizon=n, solver=solver, jit=use_jit)
            build_s = time.perf_counter() - t_build
            _time_solver(ocp, states[:10], goal)  # warm caches, not counted
            ocp.reset()
            times, fails = _time_solver(ocp, states, goal)
            med, p99 = _stats_ms(times)
            medians[name] = med
            rows.append(
                {
                    "horizon": n,
                    "solver": name,
                    "median_ms": med,
                    "p99_ms": p99,
                    "solves": len(times),
                    "not_fast_solver": fails,
                    "build_s": build_s,
                }
            )
        for row in rows:
            if row["horizon"] == n:
                row["ipopt_ratio"] = medians["ipopt"] / float(str(row["median_ms"]))
    return rows


def bench_step(cfg: Config, samples: int = 2000) -> dict[str, float]:
    """Scheduler step time between triggers (open loop: read the plan), in microseconds."""
    n = cfg.model.horizon
    sched = Scheduler(cfg, rule=PeriodicRule(period=n))
    x = State(*cfg.start.pose)

    def measure(prior: State | None) -> Measurement:
        del prior
        return Measurement(state=x)

    times = []
    for k in range(samples):
        t = time.perf_counter()
        decision = sched.step(k, measure)
        dt = time.perf_counter() - t
        if not decision.triggered:
            times.append(dt)
    arr = np.asarray(times) * 1e6
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99))}
