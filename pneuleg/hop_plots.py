"""The hopping figure, in the manner of the paper's Fig. 10: piston position (and the foot),
both pressures, both commands against time, the controller's phases shaded, touchdowns marked.
matplotlib stays out of the numerical core."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from pneuleg_jax.hopping import HopTrajectory  # noqa: E402

PHASES = (("FLIGHT", "#ffffff"), ("COMPRESSION", "#cfe3ff"), ("THRUST", "#ffd6c2"))
"""The controller's phases (0, 1, 2) and their shading."""


def _shade(ax, t: np.ndarray, phase: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(phase) != 0) + 1
    starts = np.r_[0, edges]
    ends = np.r_[edges, len(t) - 1]
    for a, b in zip(starts, ends, strict=True):
        colour = PHASES[int(phase[a])][1]
        if colour != "#ffffff":
            ax.axvspan(t[a], t[b], color=colour, lw=0)


def hop_figure(
    path: str | Path,
    traj: HopTrajectory,
    *,
    z_f: float,
    p1f: float,
    p2f: float,
    touchdowns: list[float],
    title: str = "",
) -> None:
    """Write the figure to ``path`` (module docstring); ``z_f p1f p2f`` (SI, gauge) the flight
    set points, ``touchdowns`` the touchdown times [s]."""
    a = {k: np.asarray(v) for k, v in traj._asdict().items()}
    t, phase = a["t"], a["phase"].astype(int)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    ax = axes[0]
    ax.plot(t, a["z"] * 1e3, label="piston z")
    ax.plot(t, a["h_f"] * 1e3, label="foot height h_f", lw=0.9)
    ax.axhline(z_f * 1e3, color="k", ls="--", lw=0.8, label="flight set point z_f")
    ax.set_ylabel("position [mm]")
    ax = axes[1]
    ax.plot(t, a["p1"] * 1e-6, label="p1 (upper)")
    ax.plot(t, a["p2"] * 1e-6, label="p2 (lower)")
    for target, colour in ((p1f, "C0"), (p2f, "C1")):
        ax.axhline(target * 1e-6, color=colour, ls="--", lw=0.8)
    ax.set_ylabel("pressure [MPa gauge]")
    ax = axes[2]
    ax.plot(t, a["u1"], label="u1")
    ax.plot(t, a["u2"], label="u2")
    ax.set_ylabel("valve command [V]")
    ax.set_xlabel("t [s]")
    for ax in axes:
        _shade(ax, t, phase)
        for td in touchdowns:
            ax.axvline(td, color="k", lw=0.7, ls=":")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    handles += [Patch(color=c, label=n) for n, c in PHASES[1:]]
    handles += [plt.Line2D([], [], color="k", lw=0.7, ls=":", label="touchdown")]
    axes[0].legend(handles=handles, fontsize=8, ncol=3, loc="upper right")
    axes[1].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
