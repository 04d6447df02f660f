"""Figures for reports and the CLI (matplotlib stays out of the numerical core)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pneuleg_jax.rollout import Trajectory  # noqa: E402


def response_figure(
    path: str | Path,
    runs: dict[str, Trajectory],
    *,
    targets: dict[str, float] | None = None,
    title: str = "",
) -> None:
    """The paper's Fig. 2 layout: position, velocity, both pressures and both valve voltages
    against time, one line per run in ``runs``; ``targets`` (``zd p1d p2d``, SI) as dashed lines."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    panels = [
        ("z", 1e3, "position z [mm]", "zd"),
        ("v", 1e3, "velocity v [mm/s]", None),
        ("p1", 1e-6, "upper pressure p1 [MPa gauge]", "p1d"),
        ("p2", 1e-6, "lower pressure p2 [MPa gauge]", "p2d"),
        ("u1", 1.0, "valve 1 command u1 [V]", None),
        ("u2", 1.0, "valve 2 command u2 [V]", None),
    ]
    for ax, (field, scale, label, target) in zip(axes.flat, panels, strict=True):
        for name, traj in runs.items():
            ax.plot(np.asarray(traj.t), np.asarray(getattr(traj, field)) * scale, label=name)
        if targets and target in targets:
            ax.axhline(targets[target] * scale, color="k", ls="--", lw=0.8, label="set point")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
