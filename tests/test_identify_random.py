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
    [["--count-z", "0"], ["--lsb-p", "-1"], ["--count-z", "nan"], ["--calibrate", "--lsb-p", "1"]],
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
