"""``pneuleg montecarlo --hop``: the batched per-hop measures equal the per-hop table of one
trajectory, the command's files and verdicts, and its bad input (one line, exit 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneuleg.cli import main
from pneuleg.commands import montecarlo_hop as mh
from pneuleg_jax.hop_params import Body, hop_from_dict
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.hopping_measures import hop_table
from pneuleg_jax.params import PAPER_GAINS, Params
from pneuleg_jax.settings import Settings

P = Params()


def test_batched_measures_are_the_hop_table():
    """Two plants (the nominal one and Fc x1.2) through the vmapped batch: the nominal one's
    hops 1, 2 are pneuleg_jax.hopping_measures' table of its own rollout (whole periods); the
    horizon of 1300 periods does not close hop 3, which is NaN and incomplete."""
    hop, shape = hop_from_dict({}, P)
    values = {"Fc": np.array([P.Fc, 1.2 * P.Fc])}
    study = mh.run_hop_values(P, Body(), PAPER_GAINS, hop, shape, values, 3, Settings(),
                              n_periods=1300)  # fmt: skip
    rows = hop_table(hop_rollout(P, Body(), PAPER_GAINS, hop, shape, 1300, Settings(), True),
                     hop, P.g)  # fmt: skip
    assert len(rows) == 2
    m = study.measures
    for k in range(2):
        r = rows[k]
        assert m["apex_foot_m"][0, k] == pytest.approx(r["apex_foot_m"], abs=1e-12)
        assert m["air_g"][0, k] == pytest.approx(r["air_g"], rel=1e-12)
        for key in ("touchdown_z_error_mm", "touchdown_p1_error_MPa", "touchdown_p2_error_MPa"):
            assert m[key][0, k] == pytest.approx(r[key], abs=1e-12), key
        assert bool(m["bottomed"][0, k]) == r["bottomed"]
    assert list(m["complete"][0]) == [True, True, False] and np.isnan(m["apex_foot_m"][0, 2])
    assert m["apex_foot_m"][1, 1] != m["apex_foot_m"][0, 1]  # the second plant is another
    s = mh.summary(study)
    assert s["n_incomplete"] == s["n_unstable"] == 2  # neither completes hop 3


def test_montecarlo_hop_writes_its_study(tmp_path, capsys):
    hop = tmp_path / "hop.json"
    hop.write_text("{}")
    out = tmp_path / "mc"
    argv = ["montecarlo", "--hop", str(hop), "--samples", "3", "--spread", "0.2", "--hops", "2",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    r = json.loads((out / "montecarlo_hop.json").read_text())
    assert r["N"] == 3 and r["n_hops"] == 2 and r["varied"] == ["Fc", "Fs", "Bv", "ps"]
    assert 0 <= r["n_unstable"] <= 3 and r["fraction_unstable"] == r["n_unstable"] / 3
    assert r["n_incomplete"] == 0  # two hops fit in the horizon on every plant
    a = r["metrics_last_hop"]["apex_foot_m"]
    assert 0.1 < a["min"] <= a["p50"] <= a["max"] < 0.4
    assert r["samples_per_s"] > 0 and r["compile_s"] > 0
    for name in ("Fc", "ps"):
        v = r["varied_parameters"][name]
        assert 0.8 * v["nominal"] <= v["sampled_min"] <= v["sampled_max"] <= 1.2 * v["nominal"]
    assert (out / "montecarlo_hop.png").stat().st_size > 10_000
    assert not (out / "montecarlo.json").exists()
    assert "hopping samples" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "hop", "needle"),
    [
        (["--hops", "1"], {}, "--hops 1: must be in 2..100"),
        (["--t-final", "2"], {}, "--t-final: has no effect with --hop"),
        (["--worst", "5"], {}, "--worst: has no effect with --hop"),
        (["--dtype", "float32"], {}, "--dtype: not offered for the hopping study"),
        (["--resume"], {}, "--resume: not offered for the hopping study"),
        (["--processes", "2"], {}, "--processes: not offered for the hopping study"),
        ([], {"a_T": 0.0}, "a_T = 0: must be in (0, 1]"),
        ([], {"h0": 0.001}, "h0 = 0.001: below the switch's range"),
        (["--vary", "Fc,nope"], {}, "--vary: unknown parameter(s) nope"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, extra, hop, needle):
    path = tmp_path / "hop.json"
    path.write_text(json.dumps(hop))
    out = tmp_path / "out"
    argv = ["montecarlo", "--hop", str(path), "--samples", "4", "--spread", "0.2", *extra,
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()


def test_spread_out_of_range_is_refused(tmp_path, capsys):
    path = tmp_path / "hop.json"
    path.write_text("{}")
    argv = ["montecarlo", "--hop", str(path), "--samples", "4", "--spread", "1.5",
            "--out", str(tmp_path / "out")]  # fmt: skip
    assert main(argv) == 2
    assert "--spread 1.5" in capsys.readouterr().err
