"""The float32 path of the Monte Carlo engine: chosen by the caller (x64 stays enabled), it
runs in float32, and its accuracy cost on the paper's section-3 metrics stays what was measured.

Measured (``python -m bench.montecarlo_bench``, its ``float32_accuracy``: 2048 samples, +-20 %
on Fc Fs Bv ps, 1 s, the paper's scenario, float32 against float64 over the same samples): at
most 1.67e-4 mm in the final position and in the overshoot, 0.33 Pa in the final pressures;
the overshoot fraction 49.17 % in float64, 49.12 % in float32 (1 sample of 2048, whose
overshoot lies within that 1.7e-4 mm of the 1 um threshold, changes its verdict). The bounds
below are the measured ones with a margin of about 3x.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings
from pneuleg_jax import montecarlo as mc

FINAL_Z_MM = 5e-4
FINAL_P_MPA = 1e-6  # 1 Pa
OVERSHOOT_MM = 5e-4


@pytest.fixture(scope="module")
def pair():
    values = mc.sample_values(jax.random.key(2), Params(), 48, 0.2)
    args = (Params(), PAPER_GAINS, PAPER_SCENARIO, values, 1000, Settings())
    return {dt: mc.run_values(*args, chunk=48, dtype=dt) for dt in ("float64", "float32")}


def test_float32_runs_in_float32():
    fn = mc._batched(mc.device_mesh(), 5, Settings(), "float32")
    values = {
        k: np.asarray(v, np.float32)
        for k, v in mc.sample_values(jax.random.key(0), Params(), 2, 0.2).items()
    }
    out = fn(Params(), PAPER_GAINS, PAPER_SCENARIO, values)
    assert all(v.dtype == np.float32 for v in out.values())
    assert jax.numpy.result_type(float) == np.float64  # the caller's x64 left as it was


def test_float32_accuracy_on_the_section3_metrics(pair):
    a, b = pair["float64"].summaries, pair["float32"].summaries
    assert all(v.dtype == np.float64 for v in b.values())  # returned as float64
    assert np.max(np.abs(a["final_error_mm"] - b["final_error_mm"])) < FINAL_Z_MM
    for m in ("final_p1_error_MPa", "final_p2_error_MPa"):
        assert np.max(np.abs(a[m] - b[m])) < FINAL_P_MPA
    assert np.max(np.abs(a["overshoot_mm"] - b["overshoot_mm"])) < OVERSHOOT_MM
    over_a = a["overshoot_mm"] > mc.OVERSHOOT_THRESHOLD_MM
    over_b = b["overshoot_mm"] > mc.OVERSHOOT_THRESHOLD_MM
    near = np.abs(a["overshoot_mm"] - mc.OVERSHOOT_THRESHOLD_MM) < OVERSHOOT_MM
    assert not np.any((over_a != over_b) & ~near)  # a verdict changes only at the threshold
    assert 0 < np.sum(over_a) < len(over_a)  # the verdict is tested on both sides
    # the two differ at all (float32 is not float64 under another name)
    assert np.max(np.abs(a["final_error_mm"] - b["final_error_mm"])) > 0


def test_a_bad_dtype_is_refused():
    with pytest.raises(ValueError, match="dtype = 'int32': must be float32 or float64"):
        mc.run_values(Params(), PAPER_GAINS, PAPER_SCENARIO, {"Fc": np.ones(2)}, 5, dtype="int32")


def test_cli_dtype_float32(tmp_path, capsys):
    from pneuleg.cli import main

    argv = ["montecarlo", "--samples", "4", "--spread", "0.2", "--t-final", "0.2", "--n-sub", "1"]
    argv += ["--worst", "0", "--quiet", "--dtype", "float32"]
    assert main([*argv, "--out", str(tmp_path / "f32")]) == 0
    res = json.loads((tmp_path / "f32" / "montecarlo.json").read_text())
    assert res["dtype"] == "float32" and jax.numpy.result_type(float) == np.float64
    assert main([*argv[:-2], "--out", str(tmp_path / "f64")]) == 0
    ref = json.loads((tmp_path / "f64" / "montecarlo.json").read_text())
    a, b = ref["metrics"]["final_error_mm"], res["metrics"]["final_error_mm"]
    assert a != b and abs(a["max"] - b["max"]) < FINAL_Z_MM
