"""The randomized identification benchmark's short version (``bench.identify_random``).

Marked slow: even two plants with one short log each compile the batched rollouts once
(about 2.5 min on this loaded 2-core CPU) before their fits (about 15 s each).
"""

import copy
import json

import numpy as np
import pytest

from bench import identify_random, random_rig


def test_random_rig_starts_as_drawn():
    """The fixture's own conventions: a step recorded from its first row has the step's command
    at once (after a pre-trigger: the nominal null first), the truths lie in their ranges."""
    rng = np.random.default_rng(0)
    rig = random_rig.draw_rig(rng, None)
    first = random_rig.draw_run(rng, rig.p, 0.3, "step_first_row")
    pre = random_rig.draw_run(rng, rig.p, 0.3, "step_pretrigger")
    assert first.pre == 0 and first.skip == 0 and pre.pre >= 10
    twin = copy.deepcopy(rng)
    log = random_rig.simulate(rig, pre, rng)  # one simulation: it compiles (about 20 s)
    assert len(log) == pre.n
    # padded to more periods (the calibration's one compilation), the same log to the bit
    padded = random_rig.simulate(rig, pre, twin, pad_to=pre.n + 37)
    for name in ("t", "z", "p1", "p2", "u1", "u2"):
        np.testing.assert_array_equal(getattr(padded, name), getattr(log, name))
    assert rng.random() == twin.random()  # the same draws taken
    np.testing.assert_array_equal(log.u1[: pre.pre], 5.0)
    assert abs(log.u1[pre.pre] - 5.0) > 0.05  # the step's first command
    for key, (lo, hi) in {"Fc": (3, 25), "Bv": (40, 300), "tau_v": (2e-3, 10e-3)}.items():
        assert lo <= getattr(rig.p, key) <= hi
    assert 1.0 <= rig.p.Fs / rig.p.Fc <= 2.0 and abs(rig.u0_1 - 5.0) <= 0.15


@pytest.mark.slow
def test_short_randomized_benchmark_reports_no_wrong_answer_as_ok(tmp_path):
    out = tmp_path / "short.json"
    args = ["--plants", "2", "--max-logs", "1", "--min-s", "0.5", "--max-s", "0.6"]
    assert identify_random.main([*args, "--iters", "15", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["plants"]) == 2
    assert all(p["status"] != "crashed" for p in doc["plants"]), doc["plants"]
    assert doc["summary"]["wrong_answers_reported_ok"] == 0


@pytest.mark.parametrize(
    "args",
    [
        ["--count-z", "0"],
        ["--lsb-p", "-1"],
        ["--count-z", "nan"],
        ["--calibrate", "--lsb-p", "1"],
        ["--segment", "1"],
    ],
)
def test_a_sensor_override_that_cannot_apply_is_refused_before_any_run(args, tmp_path, capsys):
    out = tmp_path / "x.json"
    with pytest.raises(SystemExit) as e:
        identify_random.main([*args, "--out", str(out)])
    assert e.value.code == 2 and not out.exists()
    assert args[-2] in capsys.readouterr().err  # the message names the flag


def test_a_leak_the_resealed_fit_did_not_confirm_is_not_counted_as_shown():
    """``leak_shown`` counts a fitted leak as shown; one that identify.fit's resealed fit did
    not confirm (``leak_fit`` with nothing fitted) is not."""
    recs = [
        {"effect": None, "status": "ok", "leak": {"shown": False}, "leak_fit": {"fitted": []}},
        {"effect": None, "status": "ok", "leak": {"shown": False}, "leak_fit": {"fitted": ["G1"]}},
        {"effect": None, "status": "ok", "leak": {"shown": True}},
        {"effect": None, "status": "crashed", "leak": {"shown": True}},
        {"effect": "leak", "status": "inadequate", "leak": None},
    ]
    assert identify_random._shown(recs, "leak", "leak", False) == "2 of 3"
    assert identify_random._shown(recs, "leak", "leak", True) == "0 of 1"


def _report(values, std_rel, corr, **extra):
    """A report's parameter table and correlation (the parts ``identify_random.joint`` reads)."""
    names = list(values)
    table = {n: {"value": values[n], "std_relative": s, "determined": True}
             for n, s in zip(names, std_rel, strict=True)}  # fmt: skip
    for n, q in extra.items():
        table[n].update(q)
    return {"correlation": {"names": names, "matrix": corr}, "parameters": table}


def test_the_joint_region_misses_a_truth_that_each_interval_holds():
    """tau_v and Cd each 1.5 standard deviations high, both within their intervals, while the
    logs say they move oppositely (correlation -0.985): the joint region does not hold them."""
    values = {"tau_v": 0.01, "Cd": 0.6, "u0_1": 5.0}
    rep = _report(values, [0.01, 0.01, 1e-4], [[1, -0.985, 0], [-0.985, 1, 0], [0, 0, 1]])
    high = {"tau_v": 0.01 * np.exp(0.015), "Cd": 0.6 * np.exp(0.015), "u0_1": 5.0}
    q = identify_random.joint(rep, high)
    assert q["names"] == ["tau_v", "Cd", "u0_1"] and not q["covered"]
    # 2 (1.5 sigma)^2 / (1 - 0.985) in the pair's summed direction
    assert q["mahalanobis2"] == pytest.approx(2 * 1.5**2 / (1 - 0.985), rel=1e-6)
    along = {"tau_v": 0.01 * np.exp(0.015), "Cd": 0.6 * np.exp(-0.015), "u0_1": 5.0 + 1e-4}
    q = identify_random.joint(rep, along)  # along the ridge the logs do not pin
    assert q["covered"] and q["mahalanobis2"] < q["chi2_95"]
    # a parameter reported not determined leaves the region (its draws span its range)
    rep = _report(values, [0.01, 0.01, 1e-4], [[1, -0.985, 0], [-0.985, 1, 0], [0, 0, 1]],
                  Cd={"determined": False, "std_relative": float("inf")})  # fmt: skip
    assert identify_random.joint(rep, high)["names"] == ["tau_v", "u0_1"]


def test_the_summary_counts_joint_regions_only_where_recorded():
    rec = {"status": "ok", "adequate": True}
    recs = [rec | {"joint": {"covered": True}}, rec | {"joint": {"covered": False}}, rec,
            {"status": "not_determined", "adequate": True, "joint": {"covered": True}}]  # fmt: skip
    assert identify_random._joint_coverage(recs) == {
        "ok_plants": "1 of 2", "adequate_plants": "2 of 3"
    }  # fmt: skip
