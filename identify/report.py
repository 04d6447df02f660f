"""Figures and Markdown for an identification (matplotlib stays out of the numerical core).

The figures are drawn on ``matplotlib.figure.Figure`` objects, not through ``pyplot``: no
backend is chosen or switched here (importing ``identify`` leaves the user's as it was).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from data import io
from pneuleg_jax.params import as_dict

from . import leak

_CHANNELS = (("z", 1e3, "z [mm]"), ("p1", 1e-6, "p1 [MPa gauge]"), ("p2", 1e-6, "p2 [MPa gauge]"))


def fit_figure(path: str | Path, name: str, trace: dict[str, Any]) -> None:
    """Measured against simulated position and pressures of one log, residuals below:
    the multiple-shooting prediction (each segment from its fitted start) and the free run
    (the whole log open loop from its first row)."""
    log = trace["log"]
    t = trace["t"]
    fig = Figure(figsize=(14, 6.5))
    axes = fig.subplots(2, 3, sharex=True)
    for j, (c, scale, label) in enumerate(_CHANNELS):
        meas = np.asarray(getattr(log, c))
        ax = axes[0, j]
        ax.plot(t, meas * scale, color="0.6", lw=1.0, label="measured")
        ax.plot(t, trace["free"][c] * scale, lw=1.0, label="free run (open loop)")
        if trace["seg"] is not None:
            ax.plot(t, trace["seg"][c] * scale, lw=0.8, ls="--", label="multiple shooting")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        res = axes[1, j]
        res.plot(t, (meas - trace["free"][c]) * scale, lw=0.8, label="free run")
        if trace["seg"] is not None:
            res.plot(t, (meas - trace["seg"][c]) * scale, lw=0.6, label="multiple shooting")
        res.set_ylabel(f"residual {label}")
        res.set_xlabel("t [s]")
        res.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    role = " (held out: not fitted)" if trace.get("heldout") else ""
    fig.suptitle(f"{name}{role}: measured - simulated")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def write_results(out: Path, result) -> dict[str, str]:
    """Figures, then ``identification.json``, then (only for a fit that passed) ``params.json``;
    each written atomically. Returns the figure file names by log."""
    figures = {}
    for name, trace in result.traces.items():
        fname = f"fit_{name}.png"
        tmp = out / f".{fname}.tmp.png"
        fit_figure(tmp, name, trace)
        tmp.replace(out / fname)
        figures[name] = fname
    doc = result.report.to_json()
    doc["figures"] = figures
    io.write_json(out / "identification.json", doc)
    # A fit that did not pass keeps its best point under a name no script mistakes for a result.
    name = "params.json" if result.ok else "params_unaccepted.json"
    io.write_json(out / name, as_dict(result.params))
    return figures


def value_lines(report: Mapping[str, Any]) -> list[str]:
    """The fitted values with their 95 % intervals, one line each (the CLI's closing lines)."""
    out = []
    for n, r in report["parameters"].items():
        ci = r.get("ci95")
        tail = (
            f"[{r['ci95'][0]:.5g}, {r['ci95'][1]:.5g}] (95 %)"
            if ci
            else f"not determined: {r.get('reason')}"
        )
        out.append(f"  {n} = {r['value']:.5g} {r['unit']}  {tail}")
    out += [f"  note: {q['note']}" for q in report.get("heldout_fit", {}).values() if "note" in q]
    q = report.get("adequacy", {}).get("leak")
    if q and leak.significant(q) and not q["shown"]:  # a refusal gives it as a reason
        out.append("  " + leak.summary(q, tuple(report["free"])))
    again = leak.resealed_line(report)
    if again:
        out.append("  " + again)
    st = report.get("stretches") or {}
    if st.get("used"):
        q = st["rest"]
        out.append(
            f"  fitted on {len(st['stretches'])} stretches, {st['fitted_s']:.0f} s of"
            f" {st['logs_s']:.0f} s; the rest would move the parameters by at most"
            f" {q['largest']:.2g} of their 95 % half-widths (T = {q['T']:.3g} <="
            f" {q['T_limit']:.3g})"
        )
    return out


def _fmt(x: float) -> str:
    return f"{x:.5g}" if math.isfinite(x) else "-"


def markdown(report: Mapping[str, Any], figures: dict[str, str], truth: dict | None = None) -> str:
    """The parameter table with intervals, the identifiability verdict and the fits."""
    lines = []
    head = "| parameter | value | 95 % interval | rel. std | start |"
    sep = "| --- | --- | --- | --- | --- |"
    if truth:
        head += " truth | error |"
        sep += " --- | --- |"
    lines += [head, sep]
    for n, r in report["parameters"].items():
        ci = (
            f"{_fmt(r['ci95'][0])} .. {_fmt(r['ci95'][1])}"
            if r.get("ci95")
            else f"not determined: {r.get('reason', '')}"
        )
        row = (
            f"| {n} [{r['unit']}] | {_fmt(r['value'])} | {ci} | {r['std_relative']:.2%} |"
            f" {_fmt(r['initial'])} |"
        )
        if truth and n in truth:
            row += f" {_fmt(truth[n])} | {(r['value'] / truth[n] - 1):+.2%} |"
        lines.append(row)
    ee = report.get("optimizer", {}).get("search", {}).get("equation_error")
    if ee and ee["values"]:
        lines += [
            "",
            "Equation-error start (the logs alone, before any simulation): "
            + ", ".join(f"{n} {_fmt(v)}" for n, v in ee["values"].items())
            + ".",
        ]
    scope = report.get("noise_model", {}).get("interval_scope")
    if scope:
        lines += ["", f"The intervals describe {scope}."]
    lines += ["", f"Identifiability: {report['identifiability']['verdict']}", ""]
    if "adequacy" in report:
        lines += [f"Adequacy: {report['adequacy']['verdict']}.", ""]
        if report["adequacy"].get("leak"):
            lines += [leak.summary(report["adequacy"]["leak"], tuple(report["free"])), ""]
        again = leak.resealed_line(report)
        if again:
            lines += [again, ""]
    so = report["second_opinion"]
    if "values" in so:
        lines.append(
            f"Second opinion ({so['solver']}): largest relative difference"
            f" {so['max_relative_difference']:.3%}"
            f" ({'agrees' if so['agree_within_1pct'] else 'DISAGREES'} within 1 %)."
        )
        lines.append("")
    lines += ["| log | NRMSE z | NRMSE p1 | NRMSE p2 | free-run z | free-run p1 | free-run p2 |"]
    lines += ["| --- | --- | --- | --- | --- | --- | --- |"]
    fits = dict(report["fit"])
    fits.update({f"{k} (held out)": v for k, v in report["heldout_fit"].items()})
    for n, q in fits.items():
        fr = q["free_run"]
        ms = q.get("multiple_shooting")
        head = f"| {ms['z']:.2%} | {ms['p1']:.2%} | {ms['p2']:.2%} |" if ms else "| - | - | - |"
        lines.append(f"| {n} {head} {fr['z']:.2%} | {fr['p1']:.2%} | {fr['p2']:.2%} |")
    lines += [
        "",
        "NRMSE: root-mean-square error over the measured range; multiple shooting = each"
        " segment from its fitted start; free run = the whole log open loop from its first row.",
        "",
    ]
    lines += [f"Note: {q['note']}." for q in report["heldout_fit"].values() if "note" in q]
    for n, f in figures.items():
        lines += [f"![{n}]({f})", ""]
    return "\n".join(lines)


def bundled_logs() -> tuple[list[Path], list[Path]]:
    """The bundled logs (``data/logs``): those to fit, and the held-out ones."""
    from data.generate_logs import DEFAULT_OUT

    paths = sorted(DEFAULT_OUT.glob("*.csv"))
    fit = [p for p in paths if not p.name.startswith("heldout_")]
    held = [p for p in paths if p.name.startswith("heldout_")]
    if not fit:
        raise ValueError(f"no bundled logs in {DEFAULT_OUT}; run python -m data.generate_logs")
    return fit, held


def demo_section(out: Path, context: dict) -> str:
    """``pneuleg demo``'s identification section: the fit on the bundled logs, the parameter
    table with intervals against the generator's truth, the identifiability verdict, the fits.
    Sets ``context["params"]`` to the identified plant."""
    import json
    import time

    from data.generate_logs import DEFAULT_OUT
    from data.logs import read_log
    from pneuleg_jax import Params

    from .fit import identify

    out = Path(out) / "identify"
    out.mkdir(parents=True, exist_ok=True)
    fit_paths, held_paths = bundled_logs()
    base = context.get("params", Params())
    start = time.perf_counter()
    result = identify(
        [read_log(p) for p in fit_paths],
        base,
        heldout=[read_log(p) for p in held_paths],
        names=[p.stem for p in fit_paths],
        heldout_names=[p.stem for p in held_paths],
        stream=None,
    )
    wall = time.perf_counter() - start
    figures = write_results(out, result)
    truth_file = DEFAULT_OUT / "truth.json"
    truth = None
    if truth_file.exists():
        known = json.loads(truth_file.read_text())
        leak = known.get("leak_kg_per_s_Pa", 0.0)  # the same in both chambers
        truth = known["params"] | ({"G1": leak, "G2": leak} if leak else {})
    if result.ok:
        context["params"] = result.params
    status = (
        "converged"
        if result.ok
        else "FAILED: " + "; ".join(result.problems) + " (context params left unchanged)"
    )
    body = markdown(result.report, {k: f"identify/{v}" for k, v in figures.items()}, truth)
    return "\n".join(
        [
            "## Identification from the bundled rig logs",
            "",
            f"Logs: {', '.join(p.name for p in fit_paths)}; held out: "
            f"{', '.join(p.name for p in held_paths) or 'none'}. They are generated by"
            " `python -m data.generate_logs` from a known plant with a small leak of each"
            " chamber to the atmosphere (`data/logs/truth.json`), which MODEL.md's sealed"
            " chambers do not have: the identification's leak test finds it, and the fit with"
            " the chambers' leaks G1 G2 free is the result where it shows (`identify/leak.py`).",
            "",
            f"Fit status: {status}. Wall time {wall:.1f} s (including compilation).",
            "",
            body,
            "Files: [identification.json](identify/identification.json)"
            + (", [params.json](identify/params.json)." if result.ok else "."),
        ]
    )
