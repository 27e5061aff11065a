"""The paper's figures for several runs side by side, as PNG (matplotlib, no display needed).

* ``pose.png``: chi, y, z, psi against time, one column per rule (the paper's Fig. 6);
* ``triggers.png``: triggering instants (Fig. 9);
* ``inputs.png``: u, w, r with their bounds (Fig. 10);
* ``fov_margin.png``: the smallest field-of-view / range margin over time, all rules.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controller.constraints import Geometry, visibility
from controller.sim import RunResult

__all__ = ["plot_runs"]


def _save(fig: Any, path: Path) -> Path:
    """Write atomically: a temp file in the same folder, then rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        Path(tmp).replace(path)
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    return path


def plot_runs(runs: Sequence[RunResult], out_dir: Path, *, title: str = "") -> list[Path]:
    """Write the four figures for ``runs`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cols = len(runs)
    paths: list[Path] = []
    names = ("chi [m]", "y [m]", "z [m]", "psi [rad]")

    fig, axes = plt.subplots(4, cols, figsize=(4.2 * cols, 8), sharex=True, squeeze=False)
    for c, run in enumerate(runs):
        dt = run.cfg.model.dt
        t = np.arange(run.states.shape[0]) * dt
        goal = run.cfg.goal.pose
        for i in range(4):
            ax = axes[i][c]
            ax.plot(t, run.states[:, i], lw=1.4)
            ax.axhline(goal[i], ls="--", c="k", lw=0.8)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(names[i])
        axes[0][c].set_title(f"{run.rule}: {run.metrics['triggers']} triggers")
        axes[3][c].set_xlabel("time [s]")
    fig.suptitle(f"{title} pose in the target frame (cf. Fig. 6)")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / "pose.png"))

    fig, axes = plt.subplots(cols, 1, figsize=(10, 1.6 * cols + 0.8), sharex=True, squeeze=False)
    for c, run in enumerate(runs):
        ax = axes[c][0]
        trig = np.array([1.0 if d.triggered else 0.0 for d in run.decisions])
        ks = np.nonzero(trig)[0]
        ax.vlines(ks, 0, 1, lw=0.8)
        ax.set_ylim(-0.05, 1.15)
        ax.set_yticks([0, 1])
        ax.set_ylabel(run.rule)
        ax.set_title(f"{run.rule}: {len(ks)} of {len(trig)} samples", fontsize=9, loc="left")
    axes[-1][0].set_xlabel("sample k")
    fig.suptitle(f"{title} triggering instants (cf. Fig. 9)")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / "triggers.png"))

    fig, axes = plt.subplots(3, cols, figsize=(4.2 * cols, 6.5), sharex=True, squeeze=False)
    labels = ("u [m/s]", "w [m/s]", "r [rad/s]")
    for c, run in enumerate(runs):
        lim = run.cfg.limits
        bounds = (lim.u_max, lim.w_max, lim.r_max)
        t = np.arange(run.commands.shape[0]) * run.cfg.model.dt
        for i in range(3):
            ax = axes[i][c]
            ax.step(t, run.commands[:, i], where="post", lw=1.2)
            for s in (-1, 1):
                ax.axhline(s * bounds[i], ls=":", c="r", lw=0.8)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(labels[i])
        axes[0][c].set_title(run.rule)
        axes[2][c].set_xlabel("time [s]")
    fig.suptitle(f"{title} control inputs (cf. Fig. 10)")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / "inputs.png"))

    fig, ax = plt.subplots(figsize=(10, 4))
    for run in runs:
        geo = Geometry.from_config(run.cfg)
        margin = [min(float(g) for g in visibility(x, geo)) for x in run.states]
        t = np.arange(len(margin)) * run.cfg.model.dt
        ax.plot(t, margin, lw=1.2, label=run.rule)
    ax.axhline(0.0, c="r", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("smallest visibility margin [m]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"{title} field-of-view and range margin (negative: target out of view)")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / "fov_margin.png"))
    return paths
