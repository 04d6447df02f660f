"""The demo's hopping section: the default hop (figure, hop table), a hop tuned for a target
apex (nominal, :func:`pneuleg.commands.tune_hop.tune_for_target`), and the tuned hop against
the untuned default brought to the same height (``T_T`` only).

Files: ``hop_default.json`` (``hops.json`` of the default hop), ``hop_default.png``,
``hop_tuned.json`` (the tuned ``hop.json``), ``hop_tuning.json``, ``hop_tuning.png``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from data import io
from pneuleg import hop_plots
from pneuleg.commands import montecarlo_hop, tune_hop
from pneuleg.commands.hop import touchdown_times
from pneuleg_jax.hop_params import Body, check_hop, hop_from_dict
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.hopping_measures import hops_json
from pneuleg_jax.params import PAPER_GAINS, Params
from pneuleg_jax.settings import Settings

DEMO_HOPS = 6
"""Hops of the default run."""
DEMO_TARGET = 0.20
"""[m] The tuned hop's target apex."""
DEMO_MAX_EVALS = 30
"""The tuning's evaluations at most (the demo's time: tests/test_tune_hop.py's 40 reach the
same point; docs/hopping.md has the measured time)."""


def demo_section(out: Path, context: dict) -> str:
    """The section (module docstring) on the identified plant (``context["params"]``, MODEL.md's
    defaults without one), the body of HOPPING.md, the paper's gains for the flight law."""
    out = Path(out)
    identified = context.get("params") is not None
    p = context["params"] if identified else Params()
    body, g, st = Body(), PAPER_GAINS, Settings()
    hop, shape = hop_from_dict({}, p)
    check_hop(hop, p, body)
    t0 = time.perf_counter()
    n = montecarlo_hop.horizon(hop, p, float(g.Tc), DEMO_HOPS)
    traj = hop_rollout(p, body, g, hop, shape, n, st, True)
    result = hops_json(traj, hop, p.g, DEMO_HOPS)
    result["plant"] = "the identified plant" if identified else "MODEL.md's default plant"
    io.write_json(out / "hop_default.json", result)
    hop_plots.hop_figure(out / "hop_default.png", traj, z_f=hop.z_f, p1f=hop.p1f, p2f=hop.p2f,
                         touchdowns=touchdown_times(traj),
                         title=f"default hop from h0 = {hop.h0 * 1e3:g} mm")  # fmt: skip
    wall_default = time.perf_counter() - t0  # the section's time: hop_tuning.json
    tuned, report = tune_hop.tune_for_target(p, body, g, hop, shape, DEMO_TARGET, st,
                                             max_evals=DEMO_MAX_EVALS)  # fmt: skip
    report["default_run_wall_s"] = wall_default
    report["plant"] = result["plant"]
    io.write_json(out / "hop_tuned.json", {**tuned._asdict(), **shape._asdict()})
    io.write_json(out / "hop_tuning.json", report)
    tune_hop.figure(out / "hop_tuning.png", report)
    return hop_markdown(result, report)


def _n(v, scale=1.0, fmt="{:.3f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v * scale)


def _yes(b: bool) -> str:
    return "yes" if b else "no"


def hop_markdown(result: dict, report: dict) -> str:
    """The section's Markdown, every number from ``result`` (``hop_default.json``) and
    ``report`` (``hop_tuning.json``)."""
    rows = [
        f"| {k} | {_n(h['apex_foot_m'], 1e3, '{:.2f}')} | {_n(h['apex_body_m'], 1e3, '{:.2f}')}"
        f" | {_n(h['period_s'])} | {_n(h['stance_s'])}"
        f" | {_n(h['touchdown_z_error_mm'], 1, '{:.2g}')}"
        f" | {_n(h['touchdown_p1_error_MPa'], 1e3, '{:.2g}')}"
        f" | {_n(h['switch_z_error_mm'], 1, '{:.2g}')} | {_n(h['air_g'])}"
        f" | {_yes(h['bottomed'])} |"
        for k, h in enumerate(result["hops"], 1)
    ]  # fmt: skip
    target = report["target_apex_m"]
    t, u = report["remeasured"]["tuned"], report["remeasured"]["untuned"]
    if t["mean_air_g"] is not None and u["mean_air_g"] is not None:
        less = t["mean_air_g"] < u["mean_air_g"]
        change = (t["mean_air_g"] / u["mean_air_g"] - 1.0) * 100.0
        air = (f"it uses {abs(change):.1f} % {'less' if less else 'more'} air per hop than the"
               " untuned hop at the same height")  # fmt: skip
    else:
        air = "a hop did not complete its re-measured hops: no air to compare"
    free = ", ".join(report["free"])

    def col(key, scale=1.0, fmt="{:.4g}"):
        return (f" | {_n(report['start'].get(key) if key != 'T_T' else report['untuned_T_T_on_target'], scale, fmt)}"  # noqa: E501
                f" | {_n(report['tuned'][key], scale, fmt)} |")  # fmt: skip

    within = t["max_abs_apex_error_m"]
    verdict = (
        f"**The tuned hop reaches its target**: hops {report['remeasured']['hops'].split(' ')[0]}"
        f" within {_n(within, 1e3)} mm of {target * 1e3:g} mm"
        if report["nominal_ok"]
        else f"**The tuned hop misses its target**: largest apex error {_n(within, 1e3)} mm"
        f" (limit {report['nominal_within_m'] * 1e3:g} mm)"
    )
    return "\n".join(
        [
            "## Hopping (`pneuleg hop`, `pneuleg tune --hop`)",
            "",
            f"The rig of HOPPING.md on {result['plant']}, HOPPING.md's default hop from"
            f" {report['h0_m'] * 1e3:g} mm, the DSP's whole-period thrust, the"
            " paper's gains for the flight law.",
            "",
            "![default hop](hop_default.png)",
            "",
            "| hop | apex foot [mm] | apex body [mm] | period [s] | stance [s] | z error before"
            " touchdown [mm] | p1 error before touchdown [kPa] | z error where the switch is"
            " seen [mm] | air [g] | bottomed |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *rows,
            "",
            f"Apex change between the last two hops: {_n(result['apex_change_mm'], 1, '{:+.3f}')}"
            f" mm; return-map slope {_n(result['return_map_slope'], 1, '{:.3f}')}."
            " Numbers: [hop_default.json](hop_default.json).",
            "",
            f"**A hop tuned for a {target * 1e3:g} mm apex.**",
            "",
            f"Nominal tuning of {free} (`pneuleg tune --hop`) for the least air per hop with"
            f" {report['evaluations']} evaluations of the batched rollout's Jacobian"
            f" ({report['tuning_wall_s']:.0f} s, compilation included). Against it the untuned"
            " default with only T_T brought onto the same height; both re-measured, hops"
            f" {report['remeasured']['hops']}.",
            "",
            "| | untuned (T_T on target) | tuned |",
            "| --- | --- | --- |",
            "| a_T" + col("a_T"),
            "| T_T [ms]" + col("T_T", 1e3, "{:.3f}"),
            *(["| p1f [MPa]" + col("p1f", 1e-6, "{:.4f}")] if "p1f" in report["tuned"] else []),
            f"| mean apex [mm] | {_n(u['mean_apex_m'], 1e3, '{:.2f}')}"
            f" | {_n(t['mean_apex_m'], 1e3, '{:.2f}')} |",
            f"| largest apex error [mm] | {_n(u['max_abs_apex_error_m'], 1e3)}"
            f" | {_n(t['max_abs_apex_error_m'], 1e3)} |",
            f"| mean air per hop [g] | {_n(u['mean_air_g'])} | {_n(t['mean_air_g'])} |",
            f"| bottomed | {_yes(u['bottomed'])} | {_yes(t['bottomed'])} |",
            "",
            f"{verdict}; {air}.",
            "",
            "![tuned vs untuned](hop_tuning.png)",
            "",
            "Numbers: [hop_tuning.json](hop_tuning.json); the tuned hop:"
            " [hop_tuned.json](hop_tuned.json).",
        ]
    )  # fmt: skip


__all__ = ["demo_section", "hop_markdown"]
