"""The demo's section on the paper's section 3 and the Monte Carlo study: figures, JSON and the
Markdown whose every claim is computed from the numbers of :mod:`pneuleg.commands.section3`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from data import io
from pneuleg import plots
from pneuleg.commands import section3 as s3
from pneuleg.commands.montecarlo_report import histogram_figure, scatter_figure, sweep_figures
from pneuleg.commands.section3 import (
    AGREE_REL,
    PAPER_FRICTION_MM,
    PAPER_P_ERROR_MPA,
    PAPER_SUPPLY_MM,
    SPREAD,
    mc_numbers,
    public,
    study3_numbers,
)
from pneuleg_jax import montecarlo
from pneuleg_jax.params import PAPER_GAINS, PAPER_SCENARIO, Params
from pneuleg_jax.settings import Settings


def _span(lo_hi: list[float]) -> str:
    return f"{lo_hi[0]:+.3f}..{lo_hi[1]:+.3f}"


def _within(x: float, ref: float, rel: float = AGREE_REL) -> bool:
    return abs(x - ref) <= rel * abs(ref)


def study3_markdown(nums: dict[str, Any], title: str, files: str, full: bool = True) -> str:
    """Markdown of one section-3 study; every claim is computed from ``nums``
    (:func:`study3_numbers`, written to ``files``). ``full``: with the figures and the
    absolute-energy diagnostic."""
    rows, su, fr = nums["rows"], nums["supply"], nums["friction"]
    kg, ka = nums["stiffness_N_per_m"]["gauge"], nums["stiffness_N_per_m"]["absolute"]
    pred_g, pred_a = nums["predicted_shift_mm"]["gauge"], nums["predicted_shift_mm"]["absolute"]
    dF = nums["dF_N"]
    paper = {"friction": ("<= 0.18 mm", "< 0.001 MPa"), "supply": ("< 0.02 mm",
             "negligible above 0.43 MPa"), "both": ("<= 0.19 mm", "< 0.001 MPa")}  # fmt: skip

    def table_row(case):
        r, (zp, pp) = rows[case], paper[case]
        return (
            f"| {case} +-{SPREAD * 100:g} % | {zp} | {r['max_abs_final_error_mm']:.3f} mm"
            f" | {r['max_overshoot_mm']:.3f} mm | {pp} | {r['max_abs_final_p_error_kPa']:.3f} kPa |"
        )

    bullets = []
    p_max = max(r["max_abs_final_p_error_kPa"] for r in rows.values())
    bullets.append(
        "- **Pressure errors agree**: below 1 kPa (0.001 MPa) in every case (largest"
        f" {p_max:.3f} kPa)."
        if p_max < PAPER_P_ERROR_MPA * 1e6 / 1e3
        else f"- **Pressure errors differ**: up to {p_max:.3f} kPa (paper: < 1 kPa)."
    )
    sz = rows["supply"]["max_abs_final_error_mm"]
    low_ok = su["lowest_ps_with_p_error_below_1kPa_MPa"]
    bullets.append(
        f"- **Supply {'agrees' if sz < PAPER_SUPPLY_MM else 'differs'}** on the rest point: the"
        f" final position error stays within {sz:.3f} mm over the supply sweep (paper:"
        f" < {PAPER_SUPPLY_MM} mm); the settling time ranges over"
        f" {su['settling_time_s'][0]:.3f}..{su['settling_time_s'][1]:.3f} s. The final pressure"
        " errors stay below 1 kPa "
        + (f"for p_s >= {low_ok:.3f} MPa (lowest swept {su['lowest_ps_swept_MPa']:.3f} MPa;"
           " the paper: above 0.43 MPa)." if low_ok is not None
           else "for no supply in the sweep.")
        + f" A supply below p2d = {su['p2d_MPa']:.3f} MPa could not reach the set point at all."
    )  # fmt: skip
    fz = rows["friction"]["max_abs_final_error_mm"]
    slope = fr["slope_mm_per_factor"]
    slope_pred = -nums["Fc_N"] / kg * 1e3
    slope_holds = _within(slope, slope_pred)
    abs_is_paper = abs(pred_a - PAPER_FRICTION_MM) <= 0.01
    bullets.append(
        f"- **Friction: the model's error is"
        f" {'larger than' if fz > PAPER_FRICTION_MM else 'within'} the paper's**,"
        f" {fz:.3f} mm against <= {PAPER_FRICTION_MM} mm. At rest both energies"
        " sit at their set points (valves at null), so the chamber pressures follow the position"
        " as p_i = E_id (k-1)/V_i(z): a spring of stiffness A (p2d/(z_d+z20) + p1d/(s-z_d+z10))"
        f" = {kg:.0f} N/m. +-{dF:.3g} N of Coulomb friction would move the rest point by"
        f" -+{pred_g:.3f} mm, a slope of {slope_pred:.3f} mm per unit friction factor; the sweep's"
        f" fitted slope is {slope:.3f} mm, "
        + ("which the stiffness explains" if slope_holds else "which the stiffness does NOT"
           " explain (the piston does not creep into that rest point)")
        + f" (within {AGREE_REL:.0%}: {'yes' if slope_holds else 'no'}). With the energies from"
        f" ABSOLUTE pressures the spring is {ka:.0f} N/m and the same +-{dF:.3g} N gives"
        f" -+{pred_a:.3f} mm, "
        + ("the paper's 0.18 mm: the paper's simulation may have used absolute pressures in eq. 9"
           " (MODEL.md fixes gauge, as the DSP reads the sensors)." if abs_is_paper
           else f"not the paper's {PAPER_FRICTION_MM} mm.")
    )  # fmt: skip
    fs = fr["Fs_only_final_error_spread_mm"]
    bullets.append(
        f"- F_s alone over {1 - SPREAD:g}..{1 + SPREAD:g} moves the final position over"
        f" {fs * 1e3:.2f} um (max - min), "
        + ("a small part of the friction sweep's effect: the piston ends sliding slowly into its"
           " rest point rather than sticking short of it."
           if fs < 0.1 * fr["final_error_spread_mm"]
           else "a large part of the friction sweep's effect: where the piston stops depends on"
           " when it sticks, not only on the energy spring.")
    )  # fmt: skip
    lo_over = fr["low_max_overshoot_mm"]
    bullets.append(
        (f"- Low friction overshoots, by up to {lo_over:.3f} mm"
         if lo_over > montecarlo.OVERSHOOT_THRESHOLD_MM
         else f"- Low friction does not overshoot (at most {lo_over * 1e3:.3f} um)")
        + f"; its final errors span {_span(fr['low_final_error_mm'])} mm, high friction's"
        f" {_span(fr['high_final_error_mm'])} mm. The paper reports no overshoot."
    )  # fmt: skip
    bal = nums["balance_Pa"]
    if bal["set_points"] < bal["needed_up"]:
        bullets.append(
            f"- The set points carry p2d - p1d = {bal['set_points']:.0f} Pa, less than"
            f" (m g + F_c)/A = {bal['needed_up']:.0f} Pa on this plant: they cannot hold the"
            " piston at z_d after an upward move, whatever the fluctuation."
        )
    corner_rows = [
        f"| {k} | {v['final_error_mm']:+.4f} | {v['overshoot_mm']:.4f}"
        f" | {v['final_p1_error_MPa'] * 1e3:+.3f} | {v['final_p2_error_MPa'] * 1e3:+.3f}"
        f" | {v['settling_time_s']:.3f} |"
        for k, v in nums["corners"].items()
    ]
    lines = [
        title,
        "",
        "Each study runs the paper's scenario for 1 s (default settings) with the paper's gains"
        " and the plant's friction (F_c, F_s, B_v scaled together) and/or supply pressure p_s"
        f" scaled by a factor in {1 - SPREAD:g}..{1 + SPREAD:g} ({len(nums['factor'])} factors"
        f" per sweep, a {len(nums['grid_factor'])}^2 grid for both together), all rollouts"
        " batched with vmap. Errors are the final values at t = 1 s.",
        "",
        "| case | paper: position error | model: max abs final z error | model: max overshoot"
        " | paper: pressure error | model: max abs final p error |",
        "| --- | --- | --- | --- | --- | --- |",
        *(table_row(c) for c in ("friction", "supply", "both")),
        "",
    ]
    if full:
        lines += [
            "![Fig. 3](fig3_friction_position.png) ![Fig. 4](fig4_friction_pressure.png)",
            "",
            "![Fig. 5](fig5_supply_position.png) ![Fig. 6](fig6_supply_pressure.png)",
            "",
            "![Fig. 7](fig7_both.png)",
            "",
        ]
    lines += [
        "Corner cases (mm, kPa, s):",
        "",
        "| case | final z error | overshoot | p1 error | p2 error | settling time |",
        "| --- | --- | --- | --- | --- | --- |",
        *corner_rows,
        "",
    ]
    if full:
        lines += ["![corners](fig7_corners.png)", ""]
    lines += ["Where this model agrees with the paper, and where not:", "", *bullets, ""]
    if full:
        ab = nums["absolute"]
        lv = ab["levels"]
        k = len(lv)
        hi = [ab["final_error_mm"][k * (k - 1) + j] for j in range(k)]
        lo = [ab["final_error_mm"][j] for j in range(k)]
        lo_over_abs = max(ab["overshoot_mm"][j] for j in range(k))
        lands = all(_within(-v, pred_a) for v in hi)
        lines += [
            "Check of the absolute-pressure explanation: the controller with absolute-pressure"
            " energies (`closed_loop_absolute_energy`, a diagnostic, not the project's model) on"
            " the friction x supply corners (final z error / overshoot, mm):",
            "",
            "| friction \\ supply | " + " | ".join(f"x{v:g}" for v in lv) + " |",
            "| --- | --- | --- | --- |",
            *[
                f"| x{lv[i]:g} | "
                + " | ".join(
                    f"{ab['final_error_mm'][k * i + j]:+.3f} / {ab['overshoot_mm'][k * i + j]:.3f}"
                    for j in range(k)
                )
                + " |"
                for i in range(k)
            ],
            "",
            (f"High friction lands at the predicted {-pred_a:+.3f} mm for every supply"
             f" ({min(hi):+.3f}..{max(hi):+.3f} mm, within {AGREE_REL:.0%})." if lands
             else f"High friction lands at {min(hi):+.3f}..{max(hi):+.3f} mm, not at the"
             f" predicted {-pred_a:+.3f} mm.")
            + f" Low friction ends at {min(lo):+.3f}..{max(lo):+.3f} mm"
            + (f" and overshoots by up to {lo_over_abs:.3f} mm." if lo_over_abs
               > montecarlo.OVERSHOOT_THRESHOLD_MM else " without overshoot.")
            + (" Absolute energies explain the paper's friction bound only if both ends match"
               " it, so the paper's gauge/absolute choice is not settled by its table alone."),
            "",
        ]  # fmt: skip
    lines.append(f"Numbers: [{files}]({files}).")
    return "\n".join(lines)


def mc_markdown(rec: dict, nom: dict | None, label: str, names: tuple[str, str]) -> str:
    """The Monte Carlo part: the recommended gains' statistics (``rec``, montecarlo.json) and the
    other set's counts (``nom``, montecarlo_nominal.json) beside them."""
    sm = rec["metrics"]
    N = rec["N"]

    def count(r):
        over = r["metrics"]["overshoot_mm"]["max"]
        return (
            f"{r['n_overshoot']} of {r['N']} samples overshoot by more than"
            f" {montecarlo.OVERSHOOT_THRESHOLD_MM * 1e3:g} um (max {over:.4g} mm);"
            f" {r['n_not_settled']} end outside the 0.5 mm band"
        )

    lines = [
        f"### Monte Carlo on {label}: {N} samples, uniform +-{rec['spread'] * 100:g} % on"
        f" {', '.join(rec['varied'])} independently",
        "",
        f"The {names[0]} gains:",
        "",
        "| quantity | min | p50 | p99 | max |",
        "| --- | --- | --- | --- | --- |",
        *[
            f"| {m} | {sm[m]['min']:.4g} | {sm[m]['p50']:.4g} | {sm[m]['p99']:.4g}"
            f" | {sm[m]['max']:.4g} |"
            for m in montecarlo.METRICS
        ],
        "",
        f"- {names[0]} gains: {count(rec)}.",
    ]
    if nom is not None:
        frac = nom["n_overshoot"] / nom["N"]
        warn = "**Warning**: " if nom["n_overshoot"] else ""
        lines.append(
            f"- {warn}{names[1]} gains: {count(nom)}; {frac:.1%} of the samples overshoot."
        )
    lines += [
        "",
        "![histograms](montecarlo_hist.png)",
        "",
        "![scatter](montecarlo_scatter.png)",
        "",
        "Files: [montecarlo.json](montecarlo.json)"
        + (", [montecarlo_nominal.json](montecarlo_nominal.json)." if nom is not None else "."),
    ]
    return "\n".join(lines)


def demo_section(out: Path, context: dict) -> str:
    """The paper's section 3 (Figs. 3 to 7 and its results table) on the paper's own plant
    (MODEL.md's values) with the paper's gains, as the paper ran it; the same study on the
    identified plant (``context["params"]``), labelled as such; and a Monte Carlo study of the
    recommended gains (``context["gains"]``) beside the nominal ones
    (``context["nominal_gains"]``) on the plant they were tuned on. Markdown; figures and JSON
    go to ``out``."""
    start = time.perf_counter()
    paper_plant = Params()
    sc = context.get("scenario", PAPER_SCENARIO)
    st = Settings()
    g = PAPER_GAINS
    nums = study3_numbers(paper_plant, g, sc, st)
    sweep_figures(out, nums["_res"], paper_plant, sc)
    plots.response_figure(
        out / "fig7_corners.png",
        nums["_corners"],
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="corner cases: friction and supply +-20 %",
    )
    io.write_json(out / "section3_paper_plant.json", public(nums))
    parts = [
        study3_markdown(
            nums,
            "## Fluctuations of friction and supply (the paper's section 3, Figs. 3 to 7),"
            " on the paper's plant",
            "section3_paper_plant.json",
        )
    ]
    identified = context.get("params")
    base = identified if identified is not None else paper_plant
    if identified is not None:
        nums_id = study3_numbers(identified, g, sc, st)
        io.write_json(out / "section3_identified_plant.json", public(nums_id))
        parts.append(
            study3_markdown(
                nums_id,
                "### The same study on the identified plant (not the paper's: its F_c, F_s, B_v,"
                " tau_v, C_d are the identification's; the paper's gains and set points)",
                "section3_identified_plant.json",
                full=False,
            )
        )
    g_rec = context.get("gains", PAPER_GAINS)
    g_nom = context.get("nominal_gains")
    rec, study = mc_numbers(base, g_rec, sc, st)
    nom = mc_numbers(base, g_nom, sc, st)[0] if g_nom is not None else None
    histogram_figure(out / "montecarlo_hist.png", study, title=f"{s3.N_MC} samples, uniform +-20 %")
    scatter_figure(out / "montecarlo_scatter.png", study, base, title="+-20 % on Fc Fs Bv ps")
    io.write_json(out / "montecarlo.json", rec)
    if nom is not None:
        io.write_json(out / "montecarlo_nominal.json", nom)
    which = context.get("recommended", "tuned") if "gains" in context else "paper's"
    names = (f"recommended ({which})" if "gains" in context else "paper's", "nominal")
    label = "the identified plant" if identified is not None else "the paper's plant"
    parts.append(mc_markdown(rec, nom, label, names))
    parts.append(
        f"This section took {time.perf_counter() - start:.0f} s on {study.n_devices} device(s),"
        " mostly compilation; throughput: `python -m bench.montecarlo_bench`."
    )
    return "\n\n".join(parts)
