"""The demo's hopping section tells the truth (:func:`tests.test_report.check_hop`): its tables
and verdict against ``hop_default.json`` and ``hop_tuning.json``, from made-up numbers through
the section's own renderer and (slow) from a computed section."""

from __future__ import annotations

import json

import pytest

from pneuleg.commands import hop_report as hop_cmd
from tests.test_report import check_report


def fake_hops(apex_mm=(191.5, 222.2, 224.8, 226.3, 226.35)) -> dict:
    keys = ("apex_body_m", "period_s", "stance_s", "touchdown_z_error_mm",
            "touchdown_p1_error_MPa", "touchdown_p2_error_MPa", "switch_z_error_mm",
            "switch_p1_error_MPa", "switch_p2_error_MPa")  # fmt: skip
    hops = [{"apex_foot_m": a * 1e-3, "air_g": 0.67, "bottomed": False, **dict.fromkeys(keys, 0.1)}
            for a in apex_mm]  # fmt: skip
    return {"hops": hops, "apex_change_mm": apex_mm[-1] - apex_mm[-2], "return_map_slope": 0.1,
            "plant": "MODEL.md's default plant"}  # fmt: skip


def fake_hop_tuning(tuned_air=0.507, ok=True) -> dict:
    def hops(apex, air):
        return {
            "apex_foot_m": [apex] * 7,
            "air_g": [air] * 7,
            "n_hops": 7,
            "mean_apex_m": apex,
            "mean_air_g": air,
            "max_abs_apex_error_m": abs(apex - 0.2),
            "bottomed": False,
        }

    return {"target_apex_m": 0.2, "h0_m": 0.05, "free": ["T_T", "a_T", "p1f"],
            "evaluations": 30, "tuning_wall_s": 80.0, "feasible": True, "nominal_ok": ok,
            "nominal_within_m": 0.002, "untuned_T_T_on_target": 0.0254,
            "start": {"a_T": 1.0, "T_T": 0.03, "p1f": 0.25e6},
            "tuned": {"a_T": 1.0, "T_T": 0.0256, "p1f": 0.34e6},
            "remeasured": {"hops": "3..7 from the release", "tuned": hops(0.2011, tuned_air),
                           "untuned": hops(0.1981, 0.599)}}  # fmt: skip


@pytest.mark.parametrize("tuned_air, ok", [(0.507, True), (0.65, False)])
def test_hop_section_checks_out_and_fails_when_changed(tmp_path, tuned_air, ok):
    hops, rep = fake_hops(), fake_hop_tuning(tuned_air, ok)
    (tmp_path / "hop_default.json").write_text(json.dumps(hops))
    (tmp_path / "hop_tuning.json").write_text(json.dumps(rep))
    md = "# pneuleg demo report\n\n" + hop_cmd.hop_markdown(hops, rep)
    assert check_report(md, tmp_path) == 1
    word = "less" if tuned_air < 0.599 else "more"
    assert f"% {word} air per hop" in md and ("reaches" in md) == ok
    verdicts = ("reaches its target", "misses its target")
    for old, new in (("| 226.35 |", "| 226.30 |"), (f"% {word} air", "% lezz air"),
                     verdicts if ok else verdicts[::-1]):  # fmt: skip
        with pytest.raises(AssertionError):
            check_report(md.replace(old, new, 1), tmp_path)


def test_the_demo_runs_the_hopping_section_after_the_firmware():
    from pneuleg.commands import demo

    titles = [t for t, _ in demo.SECTIONS]
    assert titles[-2:] == ["firmware export", "hopping"]
    assert dict(demo.SECTIONS)["hopping"] is hop_cmd


@pytest.mark.slow  # the default hop, a short hop tuning and two re-measures: about 1.5 min
def test_hop_section_computed_checks_out(tmp_path, monkeypatch):
    monkeypatch.setattr(hop_cmd, "DEMO_MAX_EVALS", 6)
    md = hop_cmd.demo_section(tmp_path, {})
    assert check_report(md, tmp_path) == 1
    assert "default plant" in md and (tmp_path / "hop_tuned.json").exists()
