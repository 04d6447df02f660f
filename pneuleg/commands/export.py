"""Export gains to the DSP firmware: a C header (float and IQmath constants) or JSON.

``pneuleg export GAINS.json --format c-header|json [--q N] [--params F] [--scenario F] --out DIR``
writes ``pneuleg_gains.h`` (included by ``firmware/pneuleg_ctrl.c``) or ``pneuleg_gains.json``.
Set points come from the scenario (the paper's by default); the Q formats follow the rule in
:mod:`pneuleg.firmware`, or ``QN`` for everything with ``--q N``.
"""

from __future__ import annotations

import argparse
import math
import sys
from functools import partial
from pathlib import Path
from typing import Any

import jax
import numpy as np

import data.sensors as sensors
from data import io
from data.io import read_json_object
from pneuleg import firmware as export
from pneuleg import plots
from pneuleg.commands.common import (
    add_out,
    add_params,
    load_plant,
    load_scenario_for,
    warn_if_other_plant,
)
from pneuleg.hop_firmware import export_command as export_hop
from pneuleg_jax.params import (
    PAPER_GAINS,
    PAPER_SCENARIO,
    Gains,
    Params,
    Scenario,
)
from pneuleg_jax.rollout import closed_loop
from pneuleg_jax.settings import Settings
from pneuleg_jax.summary import summarize

FORMATS = ("c-header", "json")

# The paper's rig results (section 4) the co-simulation is held to.
PAPER_Z_ERROR_MM = 0.31
PAPER_P_ERROR_MPA = 0.002
COARSE = 1e-3  # relative error of a stored constant above which export warns
OVERSHOOT_MM = 0.001  # as montecarlo's n_overshoot: an excursion past z_d above 1 um


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("gains", metavar="GAINS.json", help="gains file (every field required)")
    parser.add_argument("--format", choices=FORMATS, default="c-header", help="output (c-header)")
    parser.add_argument(
        "--q",
        type=int,
        metavar="N",
        help="one IQmath format QN (1..30) for every constant and quantity; default: per quantity",
    )
    add_params(parser)
    parser.add_argument("--scenario", metavar="F", help="scenario JSON (default: the paper's)")
    parser.add_argument(
        "--dead-band",
        metavar="J",
        help="dead band on the energy errors [J]: 'auto' (the sensors' resolution), one number"
        " or 'J1,J2'; 0 for none (default: the gains file's dead_band_J, else auto)",
    )
    parser.add_argument("--hop", metavar="HOP.json", help="export the hop controller instead")
    add_out(parser, "out/export")


def dead_band(arg: str | None, gains_obj: dict, p: Params, sc: Scenario) -> tuple[float, float]:
    """The dead band [J] for chambers 1 and 2 that ``--dead-band`` (or the gains file's
    ``dead_band_J``, or the default) asks for."""
    if arg is None:
        arg = gains_obj.get("dead_band_J", "auto")
        what = "gains file's dead_band_J"
    else:
        what = "--dead-band"
    if arg == "auto":
        return export.sensor_dead_band(p, sc)
    try:
        items = arg if isinstance(arg, list) else [float(v) for v in str(arg).split(",")]
        values = [float(v) for v in items]
    except (TypeError, ValueError):
        raise ValueError(f"{what} {arg!r}: expected 'auto', a number or two numbers") from None
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"{what} {arg!r}: expected one or two finite numbers >= 0 [J]")
    return values[0], values[1]


def run(args: argparse.Namespace) -> int:
    gains = export.read_gains_strict(args.gains, args.allow_unusual)
    params = load_plant(args)
    if args.hop:  # the hop firmware, pneuleg.hop_firmware.export_command
        band_of = partial(dead_band, args.dead_band, read_json_object(args.gains, "gains"), params)
        return export_hop(args, gains, params, band_of)
    scenario = load_scenario_for(args, params)
    warn_if_other_plant("export", args.gains, params, args.params)
    prov = export.provenance(
        params,
        gains,
        scenario,
        gains_file=args.gains,
        params_file=args.params,
        scenario_file=args.scenario,
    )
    band = dead_band(args.dead_band, read_json_object(args.gains, "gains"), params, scenario)
    prov["dead_band_J"] = list(band)
    spec = export.firmware_spec(params, gains, scenario, args.q, prov, band)
    out = io.prepare_out(args.out)
    if args.format == "c-header":
        path = out / export.HEADER_NAME
        io.atomic_write_text(path, export.c_header(spec))
    else:
        path = out / export.JSON_NAME
        io.write_json(path, export.export_json(spec))
    worst = max(spec.constants.values(), key=_rel_error)
    print(
        f"{path}: Q z{spec.q['z']} p{spec.q['p']} ph{spec.q['ph']} e{spec.q['e']} u{spec.q['u']};"
        f" largest constant error {worst.name} {_rel_error(worst):.2e} (relative)"
    )
    for c in spec.constants.values():
        if _rel_error(c) > COARSE:
            sys.stderr.write(
                f"pneuleg export: warning: {c.name} = {c.value:.6g} is stored as {c.stored:.6g}"
                f" in Q{c.q} (relative error {_rel_error(c):.1%})\n"
            )
    return 0


def _rel_error(c: export.Constant) -> float:
    return abs(c.stored - c.value) / abs(c.value) if c.value else abs(c.stored)


def cosimulation_report(
    p: Params,
    g: Gains,
    sc: Scenario,
    t_final: float = 2.0,
    st: Settings | None = None,
    dead_band: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """The paper's loop three ways: the float64 model; the firmware's fixed-point controller
    (auto Q formats, ``dead_band``) on the exact state; and the firmware reading the encoder and
    the 12-bit converter. Trajectories, summaries (with the valve commands' switchings per
    second at rest, from ``REST_FROM_S`` on), and whether the last meets the paper's rig
    results."""
    st = st or Settings()
    n = round(t_final / g.Tc)
    spec = export.firmware_spec(p, g, sc, None, export.provenance(p, g, sc), dead_band)
    runs = {
        "ideal": closed_loop(p, g, sc, n, st),
        "fixed": export.cosimulate(p, sc, spec, n, st, quantise_sensors=False).traj,
        "firmware": export.cosimulate(p, sc, spec, n, st).traj,
    }
    jax.block_until_ready(runs)
    summaries: dict[str, dict[str, Any]] = {
        k: {m: float(v) for m, v in summarize(tr, sc).items()} for k, tr in runs.items()
    }
    for name, tr in runs.items():
        tail = np.asarray(tr.z[-round(0.2 / g.Tc) :]) - sc.zd
        summaries[name]["last_0.2s_band_mm"] = [float(tail.min()) * 1e3, float(tail.max()) * 1e3]
        for u in ("u1", "u2"):
            summaries[name][f"{u}_switchings_per_s"] = export.switchings_per_s(
                getattr(tr, u), g.Tc, REST_FROM_S
            )
    s = summaries["firmware"]
    ok = {
        "no_overshoot": s["overshoot_mm"] <= OVERSHOOT_MM,
        "no_chatter": s["u1_switchings_per_s"] == 0.0 and s["u2_switchings_per_s"] == 0.0,
        "position": abs(s["final_error_mm"]) <= PAPER_Z_ERROR_MM,
        "pressure": max(abs(s["final_p1_error_MPa"]), abs(s["final_p2_error_MPa"]))
        <= PAPER_P_ERROR_MPA,
    }
    return {"spec": spec, "runs": runs, "summaries": summaries, "n": n, "meets_paper": ok}


REST_FROM_S = 1.0
"""Switchings are counted from here on (the paper's move settles in ~0.12 s)."""

DEAD_BAND_SCAN = (0.0, 0.25, 0.5, 1.0, 2.0)
"""Dead band widths the demo tries, in units of the sensors' energy resolution."""


def dead_band_scan(p: Params, g: Gains, sc: Scenario, t_final: float = 2.0) -> list[dict]:
    """The firmware loop (encoder and 12-bit converter) with each width of ``DEAD_BAND_SCAN``:
    overshoot, final errors and the commands' switchings per second at rest."""
    rows = []
    for factor in DEAD_BAND_SCAN:
        band = export.sensor_dead_band(p, sc, factor)
        spec = export.firmware_spec(p, g, sc, None, None, band)
        tr = export.cosimulate(p, sc, spec, round(t_final / g.Tc)).traj
        s = {m: float(v) for m, v in summarize(tr, sc).items()}
        rows.append({
            "factor": factor,
            "dead_band_J": list(band),
            **s,
            "u1_switchings_per_s": export.switchings_per_s(tr.u1, g.Tc, REST_FROM_S),
            "u2_switchings_per_s": export.switchings_per_s(tr.u2, g.Tc, REST_FROM_S),
        })  # fmt: skip
    return rows


def choose_dead_band(rows: list[dict]) -> dict | None:
    """The narrowest band of a :func:`dead_band_scan` with no switching at rest and no overshoot
    beyond ``OVERSHOOT_MM``; ``None`` when none passes."""
    ok = [
        r
        for r in rows
        if r["u1_switchings_per_s"] == 0.0
        and r["u2_switchings_per_s"] == 0.0
        and r["overshoot_mm"] <= OVERSHOOT_MM
    ]
    return min(ok, key=lambda r: r["factor"]) if ok else None


def demo_section(out: Path, context: dict) -> str:
    """Demo report section: the dead band chosen in the firmware loop for ``context["gains"]``
    (the recommended gains; the paper's by default), with the nominal ones
    (``context["nominal_gains"]``) checked too; the header with that band; the closed loop with
    the firmware's arithmetic and the sensors' quantisation."""
    p = context.get("params", Params())
    g = context.get("gains", PAPER_GAINS)
    sc = PAPER_SCENARIO
    scan = {"recommended": dead_band_scan(p, g, sc)}
    if context.get("nominal_gains") is not None:
        scan["nominal"] = dead_band_scan(p, context["nominal_gains"], sc)
    chosen = choose_dead_band(scan["recommended"])
    band = tuple(chosen["dead_band_J"]) if chosen else export.sensor_dead_band(p, sc)
    rep = cosimulation_report(p, g, sc, dead_band=band)  # type: ignore[arg-type]
    spec, sm, ok = rep["spec"], rep["summaries"], rep["meets_paper"]
    io.atomic_write_text(out / export.HEADER_NAME, export.c_header(spec))
    gains_file = out / "gains.json"
    if "gains" in context and gains_file.exists():  # the tuning section's recommended gains
        io.write_json(gains_file, {**read_json_object(gains_file, "gains"),
                                   "dead_band_J": list(band)})  # fmt: skip
    record = {
        "summaries": sm,
        "meets_paper": ok,
        "q": spec.q,
        "t_final_s": rep["n"] * g.Tc,
        "dead_band_J": list(band),
        "dead_band_scan": scan,
        "rest_from_s": REST_FROM_S,
    }
    io.write_json(out / "firmware_cosim.json", record)  # fmt: skip
    runs = rep["runs"]
    plots.response_figure(
        out / "firmware_cosim.png",
        {"float64 model": runs["ideal"], "firmware + encoder + 12-bit ADC": runs["firmware"]},
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="paper scenario with the DSP's fixed-point arithmetic and sensors in the loop",
    )
    return firmware_markdown(
        record, chosen is not None, "recommended" if "gains" in context else "paper"
    )


def firmware_markdown(rep: dict, band_found: bool, gains_from: str) -> str:
    """The firmware section's Markdown; every number from ``rep`` (``firmware_cosim.json``)."""
    sm, ok, q = rep["summaries"], rep["meets_paper"], rep["q"]
    yes = {True: "yes", False: "**no**"}
    rest = rep["rest_from_s"]

    def row(label, key, scale, fmt, paper, met):
        cells = " | ".join(format(sm[r][key] * scale, fmt) for r in ("ideal", "fixed", "firmware"))
        return f"| {label} | {cells} | {paper} | {met} |"

    def scan_rows(name):
        return [
            f"| {name} | {r['factor']:g} | {r['dead_band_J'][0]:.4g}, {r['dead_band_J'][1]:.4g}"
            f" | {r['u1_switchings_per_s']:g} | {r['u2_switchings_per_s']:g}"
            f" | {r['overshoot_mm'] * 1e3:.3f} | {r['final_error_mm']:+.4f}"
            f" | {r['final_p1_error_MPa'] * 1e3:+.3f} | {r['final_p2_error_MPa'] * 1e3:+.3f} |"
            for r in rep["dead_band_scan"][name]
        ]

    p_err = max(
        abs(sm["firmware"]["final_p1_error_MPa"]), abs(sm["firmware"]["final_p2_error_MPa"])
    )
    band = sm["firmware"]["last_0.2s_band_mm"]
    db = rep["dead_band_J"]
    before = rep["dead_band_scan"]["recommended"][0]
    choice = (
        f"The narrowest width with no switching at rest and no overshoot beyond"
        f" {OVERSHOOT_MM * 1e3:g} um is {db[0]:.4g} J, {db[1]:.4g} J; the header carries it"
        " (`PNEULEG_DB1`, `PNEULEG_DB2`), and so does `gains.json` (`dead_band_J`), so that"
        " `pneuleg export gains.json` makes the same header."
        if band_found
        else "**No width in the scan silences the valves without overshoot**; the header"
        f" carries the default ({db[0]:.4g} J, {db[1]:.4g} J)."
    )
    return "\n".join(
        [
            "## Firmware export: the DSP's arithmetic and sensors in the loop",
            "",
            f"[`{export.HEADER_NAME}`]({export.HEADER_NAME}) ({gains_from} gains) is the header"
            " `firmware/pneuleg_ctrl.c` includes. Q formats: z Q{z}, p Q{p}, p h Q{ph}, energy"
            " error Q{e}, command Q{u}, each the finest that holds its range.".format(**q),
            "",
            f"With the encoder ({sensors.ENCODER_RESOLUTION_M * 1e3:g} mm per count) and the"
            f" 12-bit converter ({sensors.PRESSURE_LSB_PA:.0f} Pa per code) in the loop, the"
            " energy errors the DSP computes move in steps, and at rest the loop limit-cycles"
            " between neighbouring codes: the valve commands switch"
            f" {before['u1_switchings_per_s']:g} (u1) and {before['u2_switchings_per_s']:g} (u2)"
            f" times a second from t = {rest:g} s on without a dead band, the overshoot is"
            f" {before['overshoot_mm'] * 1e3:.3f} um. The fix: a dead band on each energy error"
            " (zero within +-DB, unchanged outside), its width a multiple of the sensors' energy"
            " resolution (one converter code plus one encoder count through eq. 9 at the set"
            " point), scanned in the same loop (2 s of the paper's scenario; switchings counted"
            f" from {rest:g} s; overshoot [um], final errors [mm, kPa]):",
            "",
            "| gains | width [resolution] | DB1, DB2 [J] | u1 switchings/s | u2 switchings/s"
            " | overshoot [um] | final z - z_d | final p1 error | final p2 error |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *scan_rows("recommended"),
            *(scan_rows("nominal") if "nominal" in rep["dead_band_scan"] else []),
            "",
            choice,
            "",
            f"Paper scenario, {rep['t_final_s']:g} s, with that band. *fixed point*: the"
            " firmware's IQmath controller (bit-exact with the C code) on the exact state;"
            " *firmware*: the same reading the encoder and the converter.",
            "",
            "![firmware co-simulation](firmware_cosim.png)",
            "",
            "| quantity | float64 model | fixed point | firmware | paper (rig) | firmware meets |",
            "| --- | --- | --- | --- | --- | --- |",
            row("overshoot [mm]", "overshoot_mm", 1, ".4f", "none",
                f"{yes[ok['no_overshoot']]} (<= {OVERSHOOT_MM} mm)"),
            row("final z - z_d [mm]", "final_error_mm", 1, "+.4f", f"<= {PAPER_Z_ERROR_MM}",
                yes[ok["position"]]),
            row("final p1 - p1d [kPa]", "final_p1_error_MPa", 1e3, "+.3f",
                f"<= {PAPER_P_ERROR_MPA * 1e3:g}", yes[ok["pressure"]]),
            row("final p2 - p2d [kPa]", "final_p2_error_MPa", 1e3, "+.3f",
                f"<= {PAPER_P_ERROR_MPA * 1e3:g}", ""),
            row("settling time [s]", "settling_time_s", 1, ".3f", "-", ""),
            row(f"u1 switchings/s from {rest:g} s", "u1_switchings_per_s", 1, "g", "-",
                yes[ok["no_chatter"]]),
            row(f"u2 switchings/s from {rest:g} s", "u2_switchings_per_s", 1, "g", "-", ""),
            "",
            f"Largest final pressure error with the firmware: {p_err * 1e3:.3f} kPa. Over the last"
            f" 0.2 s its z - z_d stays in [{band[0]:+.4f}, {band[1]:+.4f}] mm. Numbers:"
            " [firmware_cosim.json](firmware_cosim.json).",
        ]
    )  # fmt: skip
