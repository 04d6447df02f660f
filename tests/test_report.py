"""The demo report tells the truth: every number its prose states is the number in the table or
the JSON file it describes, and every verdict follows from those numbers.

:func:`check_report` reads a report (Markdown) and the JSON files beside it, and checks each
prose claim against them. The fast tests run it on sections rendered from made-up numbers (the
renderers are the demo's own), including numbers that must flip a verdict, and show that it
fails when a prose number is changed; the slow one runs it on sections computed on small
studies. ``python -m tests.test_report demo_out`` checks a full demo's report.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from pneuleg.commands import export as export_cmd
from pneuleg.commands import section3 as s3_cmd
from pneuleg.commands import section3_report as mc_cmd
from pneuleg.commands import tune as tune_cli

NUM = r"([-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?)"


def _f(text: str) -> float:
    return float(text)


def _table(md: str, first_cell: str) -> list[list[str]]:
    """Rows of the Markdown tables whose first cell starts with ``first_cell``."""
    rows = []
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if cells[0].startswith(first_cell):
                rows.append(cells)
    return rows


def _one(pattern: str, text: str) -> re.Match:
    m = re.search(pattern, text)
    assert m, f"report: no sentence matching {pattern!r}"
    return m


def _blocks(md: str, start: str) -> list[str]:
    """The report's parts that begin with a heading containing ``start``, each up to the next
    heading of any level."""
    parts = re.split(r"\n(?=#+ )", "\n" + md)
    return [p for p in parts if p.lstrip().startswith("#") and start in p.splitlines()[0]]


def check_study3(block: str, nums: dict) -> None:
    """One section-3 study: its table against its JSON, its prose against its table."""
    rows = {}
    for case in ("friction", "supply", "both"):
        (cells,) = _table(block, f"{case} +-")
        z, over, p = (_f(c.split()[0]) for c in (cells[2], cells[3], cells[5]))
        r = nums["rows"][case]
        assert z == round(r["max_abs_final_error_mm"], 3), case
        assert over == round(r["max_overshoot_mm"], 3), case
        assert p == round(r["max_abs_final_p_error_kPa"], 3), case
        rows[case] = (z, over, p)
    p_max = max(r[2] for r in rows.values())
    m = _one(r"Pressure errors (agree|differ)\*\*: .*?(?:largest|up to) " + NUM + " kPa", block)
    assert _f(m.group(2)) == p_max and (m.group(1) == "agree") == (p_max < 1.0)
    m = _one(r"Supply (agrees|differs)\*\* on the rest point: the final position error stays"
             r" within " + NUM + " mm", block)  # fmt: skip
    assert _f(m.group(2)) == rows["supply"][0]
    assert (m.group(1) == "agrees") == (rows["supply"][0] < 0.02)
    m = _one(r"Friction: the model's error is (larger than|within) the paper's\*\*, " + NUM, block)
    assert _f(m.group(2)) == rows["friction"][0]
    assert (m.group(1) == "larger than") == (rows["friction"][0] > 0.18)
    m = _one(r"the sweep's fitted slope is " + NUM + " mm", block)
    assert _f(m.group(1)) == round(nums["friction"]["slope_mm_per_factor"], 3)
    m = _one(r"F_s alone over [\d.]+\.\.[\d.]+ moves the final position over " + NUM + r" um \(max"
             r" - min\), a (small|large) part", block)  # fmt: skip
    fs, spread = (
        nums["friction"]["Fs_only_final_error_spread_mm"],
        nums["friction"]["final_error_spread_mm"],
    )
    assert _f(m.group(1)) == round(fs * 1e3, 2) and (m.group(2) == "small") == (fs < 0.1 * spread)
    m = _one(r"Low friction (overshoots, by up to|does not overshoot \(at most) " + NUM, block)
    lo = nums["friction"]["low_max_overshoot_mm"]
    if m.group(1).startswith("overshoots"):
        assert _f(m.group(2)) == round(lo, 3) and lo > 1e-3
        assert _f(m.group(2)) <= rows["friction"][1]
    else:
        assert _f(m.group(2)) == round(lo * 1e3, 3) and lo <= 1e-3
    for name, vals in nums["corners"].items():
        (cells,) = _table(block, name)
        assert _f(cells[1]) == round(vals["final_error_mm"], 4)
        assert _f(cells[2]) == round(vals["overshoot_mm"], 4)
    if "High friction lands" in block:
        ab = nums["absolute"]
        k = len(ab["levels"])
        (hi_row,) = _table(block, f"x{ab['levels'][-1]:g}")
        hi = [_f(c.split("/")[0]) for c in hi_row[1:]]
        assert hi == [round(v, 3) for v in ab["final_error_mm"][k * (k - 1) :]]
        m = _one(r"High friction lands at (the predicted )?" + NUM, block)
        pred = round(-nums["predicted_shift_mm"]["absolute"], 3)
        if m.group(1):
            assert _f(m.group(2)) == pred
            assert all(abs(v - pred) <= 0.1 * abs(pred) + 1e-3 for v in hi)
        else:
            assert _f(m.group(2)) == min(hi)
            assert not all(abs(v - pred) <= 0.1 * abs(pred) - 1e-3 for v in hi)


def check_mc(block: str, folder: Path) -> None:
    """The Monte Carlo part: each count in the prose is the JSON file's."""
    rec = json.loads((folder / "montecarlo.json").read_text())
    files = [("recommended", rec)]
    if (folder / "montecarlo_nominal.json").exists() and "nominal gains:" in block:
        files.append(("nominal", json.loads((folder / "montecarlo_nominal.json").read_text())))
    for name, r in files:
        m = _one(
            name
            + r"[^:\n]*gains: (\d+) of (\d+) samples overshoot by more than 1 um \(max "
            + NUM
            + r" mm\); (\d+) end outside",
            block,
        )
        assert int(m.group(1)) == r["n_overshoot"] and int(m.group(2)) == r["N"]
        assert _f(m.group(3)) == float(f"{r['metrics']['overshoot_mm']['max']:.4g}")
        assert int(m.group(4)) == r["n_not_settled"]
    (cells,) = _table(block, "overshoot_mm")
    assert _f(cells[4]) == float(f"{rec['metrics']['overshoot_mm']['max']:.4g}")


def check_firmware(block: str, rep: dict) -> None:
    before = rep["dead_band_scan"]["recommended"][0]
    m = _one(r"switch " + NUM + r" \(u1\) and " + NUM + r" \(u2\) times a second", block)
    assert _f(m.group(1)) == before["u1_switchings_per_s"]
    assert _f(m.group(2)) == before["u2_switchings_per_s"]
    m = _one(r"the overshoot is " + NUM + " um", block)
    assert _f(m.group(1)) == round(before["overshoot_mm"] * 1e3, 3)
    m = re.search(r"The narrowest width .*? is " + NUM + " J, " + NUM + " J", block)
    if m:
        assert [_f(m.group(1)), _f(m.group(2))] == [float(f"{v:.4g}") for v in rep["dead_band_J"]]
    fw = rep["summaries"]["firmware"]
    (cells,) = _table(block, "overshoot [mm]")
    assert _f(cells[3]) == round(fw["overshoot_mm"], 4)
    assert (cells[5].startswith("yes")) == (fw["overshoot_mm"] <= 1e-3)
    (cells,) = _table(block, "u1 switchings/s")
    assert _f(cells[3]) == fw["u1_switchings_per_s"]
    assert (cells[5] == "yes") == (fw["u1_switchings_per_s"] == fw["u2_switchings_per_s"] == 0)


def check_tuning(block: str, rep: dict) -> None:
    cols = ("paper", "nominal", "robust")
    (cells,) = _table(block, "Kp [V/J]")
    assert [_f(c) for c in cells[1:]] == [float(f"{rep['gains'][c]['Kp1']:.4g}") for c in cols]
    (cells,) = _table(block, "objective")
    assert [_f(c) for c in cells[1:]] == [
        float(f"{rep['evaluation'][c]['objective']:.4g}") for c in cols
    ]
    m = _one(r"The recommended gains, `gains.json`, are the (\w+) ones", block)
    assert m.group(1) == rep["recommended"]


def check_hop(block: str, hops: dict, rep: dict) -> None:
    """The hopping section: its hop table against ``hop_default.json``, its tuning table and
    verdict against ``hop_tuning.json``."""
    rows = [r for r in _table(block, "") if r[0].isdigit()]
    assert len(rows) == len(hops["hops"])
    for cells, h in zip(rows, hops["hops"], strict=True):
        assert _f(cells[1]) == round(h["apex_foot_m"] * 1e3, 2)
        assert _f(cells[8]) == round(h["air_g"], 3)
        assert (cells[9] == "yes") == h["bottomed"]
    m = _one(r"Apex change between the last two hops: " + NUM + " mm", block)
    assert _f(m.group(1)) == round(hops["apex_change_mm"], 3)
    t, u = rep["remeasured"]["tuned"], rep["remeasured"]["untuned"]
    (cells,) = _table(block, "mean apex [mm]")
    assert [_f(c) for c in cells[1:]] == [round(r["mean_apex_m"] * 1e3, 2) for r in (u, t)]
    (cells,) = _table(block, "mean air per hop [g]")
    assert [_f(c) for c in cells[1:]] == [round(r["mean_air_g"], 3) for r in (u, t)]
    m = _one(r"The tuned hop (reaches|misses) its target\*\*.*?; it uses " + NUM
             + r" % (less|more) air per hop", block)  # fmt: skip
    assert (m.group(1) == "reaches") == rep["nominal_ok"]
    change = (t["mean_air_g"] / u["mean_air_g"] - 1.0) * 100.0
    assert _f(m.group(2)) == round(abs(change), 1) and (m.group(3) == "less") == (change < 0)


def check_paper_scenario(block: str, s: dict) -> None:
    (cells,) = _table(block, "final position error")
    err = _f(cells[1].split()[0])
    assert err == round(s["final_error_mm"] * 1e3, 3)
    m = _one(r"The piston ends " + NUM + r" um (past|short of) z_d", block)
    assert _f(m.group(1)) == abs(err) and (m.group(2) == "past") == (err > 0)


def check_report(md: str, folder: Path) -> int:
    """Check every section of ``md`` whose JSON is in ``folder``; returns how many were."""
    checked = 0
    for block in _blocks(md, "The paper's scenario"):
        check_paper_scenario(block, json.loads((folder / "paper_scenario.json").read_text()))
        checked += 1
    for block in _blocks(md, "Fluctuations") + _blocks(md, "The same study"):
        files = re.findall(r"Numbers: \[(section3_[a-z_]+\.json)\]", block)
        assert len(files) == 1, "a section-3 study names its numbers"
        check_study3(block, json.loads((folder / files[0]).read_text()))
        checked += 1
    for block in _blocks(md, "Monte Carlo on"):
        check_mc(block, folder)
        checked += 1
    for block in _blocks(md, "Firmware export"):
        check_firmware(block, json.loads((folder / "firmware_cosim.json").read_text()))
        checked += 1
    for block in _blocks(md, "Hopping"):
        check_hop(block, *(json.loads((folder / f).read_text())
                           for f in ("hop_default.json", "hop_tuning.json")))  # fmt: skip
        checked += 1
    for block in _blocks(md, "Tuned gains"):
        check_tuning(block, json.loads((folder / "demo_tuning.json").read_text()))
        checked += 1
    return checked


# --- made-up numbers through the demo's own renderers ------------------------------------------
def fake_study3(supply_mm=0.0004, friction_mm=0.235, low_over=0.235, hi_abs=-0.176) -> dict:
    f = list(np.linspace(0.8, 1.2, 5))
    corners = {
        f"friction x{a:g}, supply x{b:g}": {
            "final_error_mm": 0.2 * (1 - a) * 5,
            "overshoot_mm": max(0.0, (1 - a)),
            "final_p1_error_MPa": 4e-4,
            "final_p2_error_MPa": -7e-4,
            "settling_time_s": 0.12,
        }
        for a in (0.8, 1.2)
        for b in (0.8, 1.2)
    }
    return {
        "factor": f,
        "grid_factor": [0.8, 1.0, 1.2],
        "rows": {
            "friction": {"max_abs_final_error_mm": friction_mm, "max_overshoot_mm": low_over,
                         "max_abs_final_p_error_kPa": 0.783},
            "supply": {"max_abs_final_error_mm": supply_mm, "max_overshoot_mm": 0.0003,
                       "max_abs_final_p_error_kPa": 0.0012},
            "both": {"max_abs_final_error_mm": friction_mm, "max_overshoot_mm": low_over,
                     "max_abs_final_p_error_kPa": 0.79},
        },
        "supply": {"settling_time_s": [0.101, 0.153],
                   "lowest_ps_with_p_error_below_1kPa_MPa": 0.416,
                   "lowest_ps_swept_MPa": 0.416, "p2d_MPa": 0.31366},
        "friction": {"slope_mm_per_factor": -1.174, "low_max_overshoot_mm": low_over,
                     "low_final_error_mm": [0.118, low_over],
                     "high_final_error_mm": [-0.234, -0.117],
                     "final_error_spread_mm": 0.469,
                     "Fs_only_final_error_spread_mm": 0.0003},
        "dF_N": 2.0,
        "Fc_N": 10.0,
        "stiffness_N_per_m": {"gauge": 8521.0, "absolute": 11318.0},
        "predicted_shift_mm": {"gauge": 0.2347, "absolute": 0.1767},
        "balance_Pa": {"set_points": 13660.0, "needed_up": 13658.0},
        "corners": corners,
        "absolute": {"levels": [0.8, 1.0, 1.2],
                     "final_error_mm": [0.175, 0.566, 0.809, 0.0, 0.003, 0.941, hi_abs, hi_abs,
                                        hi_abs - 0.001],
                     "overshoot_mm": [0.175, 0.825, 3.729, 0, 0.003, 1.112, 0, 0, 0]},
    }  # fmt: skip


def fake_mc(n_over: int, over_max: float, N: int = 1024) -> dict:
    metric = {"min": 0.0, "p50": 0.0, "p99": over_max, "max": over_max}
    other = {"min": -0.4, "p50": -0.2, "p99": -0.01, "max": -0.005}
    metrics = {m: (metric if m == "overshoot_mm" else other) for m in mc_cmd.montecarlo.METRICS}
    return {"N": N, "seed": 0, "spread": 0.2, "varied": ["Fc", "Fs", "Bv", "ps"],
            "n_overshoot": n_over, "n_not_settled": 3, "n_failed": 0,
            "metrics": metrics}  # fmt: skip


def fake_firmware() -> dict:
    def s(over, sw):
        return {"overshoot_mm": over, "final_error_mm": -0.24, "final_p1_error_MPa": -1e-4,
                "final_p2_error_MPa": -2e-4, "settling_time_s": 0.112,
                "last_0.2s_band_mm": [-0.24, -0.24], "u1_switchings_per_s": sw,
                "u2_switchings_per_s": sw}  # fmt: skip

    scan = [{"factor": f, "dead_band_J": [0.17 * f, 0.1 * f],
             **s(0.0028 * (f == 0), 400.0 * (f == 0))} for f in (0.0, 0.5, 1.0)]  # fmt: skip
    return {"summaries": {"ideal": s(0, 0), "fixed": s(0, 0), "firmware": s(0.0, 0.0)},
            "meets_paper": {"no_overshoot": True, "no_chatter": True, "position": True,
                            "pressure": True},
            "q": {"z": 30, "p": 11, "ph": 12, "e": 18, "u": 21}, "t_final_s": 2.0,
            "dead_band_J": [0.085, 0.05], "dead_band_scan": {"recommended": scan},
            "rest_from_s": 1.0}  # fmt: skip


def fake_tuning() -> dict:
    g = {c: {"Kp1": k, "Kd1": 1e-4, "dE1": 0.1, "dE2": -0.2} for c, k in
         (("paper", 0.0458), ("nominal", 0.0631), ("robust", 0.0513))}  # fmt: skip
    s = {"overshoot_mm": 0.0, "final_error_mm": -0.01, "final_p1_error_MPa": 1e-5,
         "final_p2_error_MPa": 1e-5, "settling_time_s": 0.1}  # fmt: skip
    ev = {c: {"objective": j, "summary": s} for c, j in (("paper", 1.27), ("nominal", 0.83),
                                                           ("robust", 25.3))}  # fmt: skip
    chk = {"n_any_excursion": 0, "max_overshoot_mm": 0.0, "worst_abs_final_error_mm": 0.47}
    return {"plant": "the identified plant", "recommended": "robust",
            "robust": {"N": 32, "spread": 0.2, "fields": ["Fc", "Fs", "Bv", "ps"], "wall_s": 50},
            "nominal": {"wall_s": 30}, "gains": g, "evaluation": ev,
            "on_tuning_samples": {c: chk for c in g}}  # fmt: skip


def write_report(folder: Path, study3: dict, rec: dict, nom: dict) -> str:
    files = {"section3_paper_plant.json": study3, "montecarlo.json": rec,
             "montecarlo_nominal.json": nom, "firmware_cosim.json": fake_firmware(),
             "demo_tuning.json": fake_tuning()}  # fmt: skip
    for name, obj in files.items():
        (folder / name).write_text(json.dumps(obj))
    return "\n\n".join(
        [
            "# pneuleg demo report",
            tune_cli.demo_markdown(files["demo_tuning.json"], 0.4),
            mc_cmd.study3_markdown(
                study3, "## Fluctuations (section 3)", "section3_paper_plant.json"
            ),  # fmt: skip
            mc_cmd.mc_markdown(
                rec, nom, "the identified plant", ("recommended (robust)", "nominal")
            ),  # fmt: skip
            export_cmd.firmware_markdown(files["firmware_cosim.json"], True, "recommended"),
        ]
    )


def test_report_from_made_up_numbers_checks_out(tmp_path):
    md = write_report(tmp_path, fake_study3(), fake_mc(0, 0.0), fake_mc(556, 2.18))
    assert check_report(md, tmp_path) == 4
    assert "Supply agrees" in md and "High friction lands at the predicted -0.177" in md
    assert "**Warning**: nominal gains: 556 of 1024 samples overshoot" in md and "54.3%" in md


def test_verdicts_follow_the_numbers(tmp_path):
    """The issue's contradictions: a 345 um supply error, high friction at -0.488 mm, low
    friction that does not overshoot; the prose must say so."""
    nums = fake_study3(supply_mm=0.345, friction_mm=0.655, low_over=0.0, hi_abs=-0.488)
    md = write_report(tmp_path, nums, fake_mc(0, 0.0), fake_mc(0, 0.0))
    assert check_report(md, tmp_path) == 4
    assert "Supply differs" in md and "Supply agrees" not in md
    assert "High friction lands at -0.489..-0.488 mm, not at the predicted -0.177 mm" in md
    assert "Low friction does not overshoot" in md and "Warning" not in md


@pytest.mark.parametrize(
    "old, new",
    [
        ("stays within 0.000 mm", "stays within 0.020 mm"),  # the supply sentence
        ("by up to 0.235 mm", "by up to 0.000 mm"),  # low friction's overshoot
        ("predicted -0.177 mm", "predicted -0.176 mm"),  # the absolute-energy check
        ("556 of 1024", "203 of 1024"),  # the nominal gains' overshooting samples
        ("0 of 1024 samples", "1 of 1024 samples"),  # the recommended gains'
        ("switch 400 (u1)", "switch 0 (u1)"),  # chatter before the dead band
        ("are the robust ones", "are the nominal ones"),
    ],
)
def test_a_changed_prose_number_fails_the_check(tmp_path, old, new):
    md = write_report(tmp_path, fake_study3(), fake_mc(0, 0.0), fake_mc(556, 2.18))
    assert old in md
    with pytest.raises(AssertionError):
        check_report(md.replace(old, new, 1), tmp_path)


@pytest.mark.slow  # two small section-3 studies, two Monte Carlo batches, the firmware scan
def test_report_sections_computed_on_small_studies(tmp_path, monkeypatch):
    from pneuleg_jax import PAPER_GAINS, Params

    monkeypatch.setattr(s3_cmd, "N_FACTOR", 5)
    monkeypatch.setattr(s3_cmd, "N_GRID", 3)
    monkeypatch.setattr(s3_cmd, "N_MC", 16)
    context = {
        "params": Params(Fc=13.0, Fs=16.0, Bv=140.0),
        "gains": PAPER_GAINS._replace(Kp1=0.05, Kp2=0.05, dE1=0.15, dE2=-0.38),
        "nominal_gains": PAPER_GAINS,
        "recommended": "robust",
    }
    md = mc_cmd.demo_section(tmp_path, context)
    md += "\n\n" + export_cmd.demo_section(tmp_path, context)
    assert check_report(md, tmp_path) == 4  # two studies, the Monte Carlo, the firmware


if __name__ == "__main__":  # python -m tests.test_report DEMO_OUT
    folder = Path(sys.argv[1])
    n = check_report((folder / "report.md").read_text(), folder)
    print(f"{folder / 'report.md'}: {n} sections checked against their numbers")
