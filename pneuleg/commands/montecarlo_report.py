"""The Monte Carlo command's files beside ``montecarlo.json``: ``samples.csv``, the histograms, the
scatter plots, the worst samples' responses; and the section-3 sweep figures of the demo (Figs. 3
to 7 of the paper)."""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path
from typing import Any

import numpy as np

from pneuleg import plots
from pneuleg_jax import montecarlo
from pneuleg_jax.params import Gains, Params, Scenario
from pneuleg_jax.rollout import Trajectory, closed_loop
from pneuleg_jax.settings import Settings
from tune.bound import energy_stiffness  # the CLI layer sits above tuning


def samples_csv(study: montecarlo.Study) -> str:
    """Every sample: its index, the varied values (SI) and its summary (``inf`` kept as ``inf``)."""
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(study.values)
    w.writerow(["index", *names, *montecarlo.METRICS])
    for i in range(len(study.summaries[montecarlo.METRICS[0]])):
        row = [study.values[k][i] for k in names] + [
            study.summaries[m][i] for m in montecarlo.METRICS
        ]
        w.writerow([i, *(repr(float(x)) for x in row)])
    return buf.getvalue()


_LABELS = {
    "overshoot_mm": "overshoot [mm]",
    "final_error_mm": "final position error z - z_d [mm]",
    "final_p1_error_MPa": "final p1 error [kPa]",
    "final_p2_error_MPa": "final p2 error [kPa]",
    "settling_time_s": "settling time (0.5 mm band) [s]",
}
_SCALE = {"final_p1_error_MPa": 1e3, "final_p2_error_MPa": 1e3}


def histogram_figure(path: Path, study: montecarlo.Study, title: str = "") -> None:
    """One histogram per summary quantity; unsettled samples are counted in the title."""
    plt = plots.plt
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, m in zip(axes.flat, montecarlo.METRICS, strict=False):
        x = study.summaries[m] * _SCALE.get(m, 1.0)
        finite = x[np.isfinite(x)]
        ax.hist(finite, bins=40, color="C0")
        ax.set_xlabel(_LABELS[m])
        ax.set_ylabel("samples")
        if finite.size < x.size:
            ax.set_title(f"{x.size - finite.size} not finite (not shown)", fontsize=9)
        ax.grid(alpha=0.3)
    axes.flat[-1].axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def scatter_figure(path: Path, study: montecarlo.Study, base: Params, title: str = "") -> None:
    """Final position error and the larger final pressure error against each varied factor."""
    plt = plots.plt
    names = list(study.values)
    fig, axes = plt.subplots(2, len(names), figsize=(3.2 * len(names) + 1, 6), squeeze=False)
    s = study.summaries
    perr = np.maximum(np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"])) * 1e3
    for j, name in enumerate(names):
        f = study.values[name] / float(getattr(base, name))
        axes[0, j].plot(f, s["final_error_mm"], ".", ms=2)
        axes[1, j].plot(f, perr, ".", ms=2, color="C1")
        axes[1, j].set_xlabel(f"{name} / nominal")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("final z - z_d [mm]")
    axes[1, 0].set_ylabel("max |final p error| [kPa]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def worst_figure(
    path: Path,
    study: montecarlo.Study,
    worst: dict[str, list[int]],
    base: Params,
    g: Gains,
    sc: Scenario,
    n: int,
    st: Settings,
) -> None:
    """The worst samples' responses (re-simulated one by one) beside the nominal plant."""
    runs: dict[str, Trajectory] = {"nominal": closed_loop(base, g, sc, n, st)}
    seen: set[int] = set()
    for crit, idx in worst.items():
        for i in idx:
            if i in seen:
                continue
            seen.add(i)
            runs[f"#{i} (worst {crit})"] = closed_loop(
                montecarlo.sample_params(base, study, i), g, sc, n, st
            )
    plots.response_figure(
        path, runs, targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d}, title="worst samples"
    )


def perr(s: dict[str, np.ndarray]) -> np.ndarray:
    return np.maximum(np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"]))


def _line_figure(path: Path, x, lines, xlabel: str, ylabel: str, title: str) -> None:
    """One small figure of ``lines`` (``(y, style, label)``) against ``x``."""
    plt = plots.plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for y, style, label in lines:
        ax.plot(x, y, style, ms=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def sweep_figures(out: Path, res: dict[str, Any], base: Params, sc: Scenario) -> None:
    """Figs. 3 to 7: final position and pressure errors against the friction and the supply
    factor, and both together on the grid."""
    plt = plots.plt
    f = res["factor"]
    k_e = energy_stiffness(base, sc)
    for case, (zfig, pfig), xlabel in (
        ("friction", ("fig3_friction_position.png", "fig4_friction_pressure.png"), "Fc, Fs, Bv"),
        ("supply", ("fig5_supply_position.png", "fig6_supply_pressure.png"), "ps"),
    ):
        s = res[case]
        lines = [
            (s["final_error_mm"], "o-", "final z - z_d"),
            (s["overshoot_mm"], "s--", "overshoot"),
        ]
        if case == "friction":
            label = f"-dF_c / {k_e:.0f} N/m (energy stiffness)"
            lines.append((-(f - 1.0) * base.Fc / k_e * 1e3, "k:", label))
        title = f"position error against the {case} fluctuation (t = 1 s)"
        _line_figure(out / zfig, f, lines, f"{xlabel} / nominal", "[mm]", title)
        lines = [(s["final_p1_error_MPa"] * 1e3, "o-", "p1 - p1d"),
                 (s["final_p2_error_MPa"] * 1e3, "s-", "p2 - p2d")]  # fmt: skip
        title = f"pressure error against the {case} fluctuation (t = 1 s)"
        _line_figure(
            out / pfig, f, lines, f"{xlabel} / nominal", "final pressure error [kPa]", title
        )
    fg = res["grid_factor"]
    s = res["both"]
    k = len(fg)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, field, label, scale in (
        (axes[0], s["final_error_mm"], "final z - z_d [mm]", 1.0),
        (axes[1], perr(s), "max |final p error| [kPa]", 1e3),
    ):
        im = ax.imshow(
            (field * scale).reshape(k, k).T,
            origin="lower",
            extent=(fg[0], fg[-1], fg[0], fg[-1]),
            aspect="auto",
            cmap="coolwarm" if scale == 1.0 else "viridis",
        )
        ax.set_xlabel("friction Fc, Fs, Bv / nominal")
        ax.set_ylabel("supply ps / nominal")
        ax.set_title(label)
        fig.colorbar(im, ax=ax)
    fig.suptitle("friction and supply fluctuating together (Fig. 7)")
    fig.tight_layout()
    fig.savefig(out / "fig7_both.png", dpi=100)
    plt.close(fig)
