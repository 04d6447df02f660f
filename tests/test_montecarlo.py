"""Monte Carlo studies: sampling, validation, batched/chunked/sharded rollouts, the CLI."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from pneuleg.cli import main
from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings, closed_loop, summarize
from pneuleg_jax import montecarlo as mc

N_PERIODS = 200  # 0.2 s: the move and its settling (about 0.12 s) are inside
ST = Settings(n_sub=1)  # one RK4 step per period: half the compile time of the default
ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------
# Sampling


def test_sampling_is_reproducible_and_seed_dependent():
    key = jax.random.key(7)
    a = mc.sample_values(key, Params(), 500, 0.2)
    b = mc.sample_values(key, Params(), 500, 0.2)
    c = mc.sample_values(jax.random.key(8), Params(), 500, 0.2)
    assert list(a) == list(mc.DEFAULT_VARY)
    for name in a:
        assert a[name].shape == (500,)
        np.testing.assert_array_equal(a[name], b[name])
        assert not np.allclose(a[name], c[name])


def test_a_fields_draws_do_not_depend_on_the_other_fields():
    key = jax.random.key(3)
    both = mc.sample_values(key, Params(), 100, 0.2, vary=("Fc", "ps"))
    alone = mc.sample_values(key, Params(), 100, 0.2, vary=("ps",))
    np.testing.assert_array_equal(both["ps"], alone["ps"])
    assert not np.allclose(both["Fc"] / 10.0, both["ps"] / 0.52e6)  # fields drawn independently


@pytest.mark.parametrize("dist", ["uniform", "normal", "corners"])
def test_samples_stay_inside_the_spread(dist):
    base = Params()
    spread = 0.2
    vals = mc.sample_values(jax.random.key(0), base, 4000, spread, dist=dist)
    for name, v in vals.items():
        f = v / getattr(base, name)
        assert np.all(f >= 1 - spread - 1e-12) and np.all(f <= 1 + spread + 1e-12)
        if dist == "uniform":  # fills the interval, mean near 1
            assert f.min() < 1 - 0.95 * spread and f.max() > 1 + 0.95 * spread
            assert abs(f.mean() - 1) < 0.01
        if dist == "corners":
            np.testing.assert_allclose(np.abs(f - 1), spread, rtol=1e-12)
        if dist == "normal":  # sigma = spread / 2 before truncation at +-1
            assert 0.4 * spread < np.std(f) < 0.5 * spread


def test_a_callable_distribution_is_used():
    vals = mc.sample_values(
        jax.random.key(0), Params(), 10, 0.5, vary=("m",), dist=lambda k, s: -np.ones(s)
    )
    np.testing.assert_allclose(vals["m"], Params().m * 0.5)


def test_grid_values_moves_grouped_fields_together():
    vals = mc.grid_values(Params(), {("Fc", "Fs"): [0.8, 1.2], "ps": [1.0, 1.1, 1.2]})
    assert vals["Fc"].shape == (6,)
    np.testing.assert_allclose(vals["Fc"] / 10.0, vals["Fs"] / 12.0)
    np.testing.assert_allclose(vals["ps"][:3] / 0.52e6, [1.0, 1.1, 1.2])


# ------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_samples": 0}, r"samples = 0: must be >= 1"),
        ({"n_samples": -3}, r"samples = -3"),
        ({"spread": -0.1}, r"spread = -0.1: must be a finite number >= 0"),
        ({"spread": float("nan")}, r"spread = nan"),
        ({"spread": 1.5, "vary": ("m",)}, r"spread = 1.5: m = 1.277 x -0.5 is not physical.*m"),
        ({"spread": 1.0, "vary": ("ps",)}, r"spread = 1: ps = 520000 x 0 is not physical"),
        ({"spread": 0.8, "vary": ("Cd",)}, r"Cd = 0.57 x 1.8 is not physical.*\(0, 1\]"),
        ({"vary": ("Fc", "mass")}, r"unknown parameter\(s\) mass"),
        ({"vary": ("Fc", "Fc")}, r"named twice: Fc"),
        ({"chunk": 0}, r"chunk = 0"),
    ],
)
def test_validation_refuses_with_a_message(kwargs, match):
    args = {"n_samples": 10, "spread": 0.2, "vary": mc.DEFAULT_VARY, "chunk": 8} | kwargs
    with pytest.raises(ValueError, match=match):
        mc.validate(Params(), args["n_samples"], args["spread"], args["vary"], args["chunk"])


def test_a_spread_of_one_on_friction_is_physical():
    mc.validate(Params(), 10, 1.0, ("Fc", "Fs", "Bv"))  # down to zero friction: allowed


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--samples", "0", "--spread", "0.2"], "--samples 0: must be >= 1"),
        (["--samples", "10", "--spread", "-0.2"], "--spread -0.2: must be"),
        (["--samples", "10", "--spread", "1.5", "--vary", "m"], "m = 1.277 x -0.5"),
        (["--samples", "10", "--spread", "0.2", "--vary", "Fc,zz"], "unknown parameter"),
    ],
)
def test_cli_refuses_bad_input_before_anything_runs(argv, match, tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before the output folder was made


# ------------------------------------------------------------------------------------------
# Statistics


def test_percentile_sorts_inf_above_finite():
    x = np.array([0.1, 0.2, 0.3, np.inf])
    assert mc.percentile(x, 50) == pytest.approx(0.25)
    assert mc.percentile(x, 99) == math.inf
    assert mc.percentile(np.array([1.0, 2.0, 3.0]), 99) == pytest.approx(
        np.percentile([1, 2, 3], 99)
    )
    s = mc.metric_stats(np.array([np.inf, np.inf, 1.0]))
    assert s == {"max": math.inf, "p99": math.inf, "p50": math.inf, "min": 1.0}


def test_statistics_count_overshoot_failures_and_unsettled():
    summaries = {m: np.zeros(5) for m in mc.METRICS}
    summaries["overshoot_mm"] = np.array([0.0, 0.0005, 0.002, 0.3, np.nan])
    summaries["settling_time_s"] = np.array([0.1, np.inf, 0.2, 0.1, 0.1])
    study = mc.Study({"Fc": np.ones(5)}, summaries, 0.0, 1, 5)
    stats = mc.statistics(study)
    assert stats["n_overshoot"] == 2 and stats["n_failed"] == 1 and stats["n_not_settled"] == 1
    assert stats["metrics"]["overshoot_mm"]["max"] == pytest.approx(0.3)
    assert mc.worst_indices(study, 2)["overshoot_mm"] == [4, 3]  # NaN first


# ------------------------------------------------------------------------------------------
# Batched rollouts


@pytest.fixture(scope="module")
def values():
    return mc.sample_values(jax.random.key(11), Params(), 10, 0.2)


@pytest.fixture(scope="module")
def unchunked(values):
    return mc.run_values(Params(), PAPER_GAINS, PAPER_SCENARIO, values, N_PERIODS, ST, chunk=16)


def _assert_same(a: mc.Study, b: mc.Study):
    for m in mc.METRICS:
        np.testing.assert_allclose(a.summaries[m], b.summaries[m], rtol=1e-10, atol=1e-12)


def test_chunked_equals_unchunked(values, unchunked):
    progress = []
    chunked = mc.run_values(
        Params(),
        PAPER_GAINS,
        PAPER_SCENARIO,
        values,
        N_PERIODS,
        ST,
        chunk=4,
        progress=lambda d, n, t: progress.append((d, n)),
    )
    assert chunked.chunk == 4 and unchunked.chunk == 10
    assert progress == [(4, 10), (8, 10), (10, 10)]  # last chunk padded, padding dropped
    assert all(v.shape == (10,) for v in chunked.summaries.values())
    _assert_same(chunked, unchunked)


def test_batched_equals_one_rollout_at_a_time(values, unchunked):
    for i in (0, 7):
        p = mc.sample_params(Params(), unchunked, i)
        s = summarize(closed_loop(p, PAPER_GAINS, PAPER_SCENARIO, N_PERIODS, ST), PAPER_SCENARIO)
        for m in mc.METRICS:
            assert float(s[m]) == pytest.approx(unchunked.summaries[m][i], rel=1e-10, abs=1e-12)
    # the samples differ, and so do their results: the batch is not one plant repeated
    assert np.ptp(unchunked.summaries["final_error_mm"]) > 0.01


_SHARDED = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params
from pneuleg_jax import montecarlo as mc
values = mc.sample_values(jax.random.key(11), Params(), 10, 0.2)
st = mc.run_values(Params(), PAPER_GAINS, PAPER_SCENARIO, values, {n}, mc.Settings(n_sub=1),
                   chunk=3)
fn = mc._batched(mc.device_mesh(), {n}, mc.Settings(n_sub=1))
part = {{k: jax.device_put(v[:4], mc.NamedSharding(mc.device_mesh(), mc.P("batch")))
        for k, v in values.items()}}
out = fn(Params(), PAPER_GAINS, PAPER_SCENARIO, part)
json.dump({{"n_devices": st.n_devices, "chunk": st.chunk,
           "out_devices": len(out["final_error_mm"].sharding.device_set),
           "summaries": {{k: v.tolist() for k, v in st.summaries.items()}}}}, sys.stdout)
"""


def _json_of(code: str, xla_flags: str) -> dict:
    """The JSON a fresh CPU-only Python process running ``code`` prints, with ``xla_flags``."""
    env = dict(os.environ, XLA_FLAGS=xla_flags, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_sharded_over_two_cpu_devices_equals_one_device(unchunked):
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    res = _json_of(_SHARDED.format(n=N_PERIODS), flags.strip())
    assert res["n_devices"] == 2 and res["out_devices"] == 2
    assert res["chunk"] == 4  # 3 rounded up to a multiple of the device count
    for m in mc.METRICS:
        np.testing.assert_allclose(
            np.asarray(res["summaries"][m], dtype=float),
            unchunked.summaries[m],
            rtol=1e-10,
            atol=1e-12,
        )


_WIDTH = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params
from pneuleg_jax import montecarlo as mc
values = mc.sample_values(jax.random.key(5), Params(), 16, 0.2)
st = mc.run_values(Params(), PAPER_GAINS, PAPER_SCENARIO, values, {n}, mc.Settings(), chunk=8)
json.dump({{k: v.tolist() for k, v in st.summaries.items()}}, sys.stdout)
"""


def test_512_bit_vectors_change_no_result():
    """The console script asks XLA:CPU for 512-bit vectors on AVX-512 cores
    (pneuleg.runtime.use_wide_vectors) for speed only: every summary bit for bit as with XLA's
    own width (elementwise code: the width changes no rounding)."""
    out = {
        w: _json_of(_WIDTH.format(n=N_PERIODS), f"--xla_cpu_prefer_vector_width={w}")
        for w in (256, 512)
    }
    assert out[512] == out[256]
    assert all(math.isfinite(x) for x in out[512]["final_error_mm"])


# ------------------------------------------------------------------------------------------
# The command


def test_cli_writes_montecarlo_json(tmp_path, capsys):
    out = tmp_path / "mc"
    argv = ["montecarlo", "--samples", "6", "--spread", "0.2", "--seed", "5", "--chunk", "4"]
    argv += ["--t-final", "0.2", "--n-sub", "1", "--worst", "1", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "montecarlo: 6/6 samples" in captured.err  # progress on stderr
    assert "6 samples" in captured.out
    res = json.loads((out / "montecarlo.json").read_text())
    assert res["N"] == 6 and res["seed"] == 5 and res["spread"] == 0.2
    assert res["varied"] == list(mc.DEFAULT_VARY)
    assert set(res["metrics"]) == set(mc.METRICS)
    for stats in res["metrics"].values():
        assert set(stats) == {"max", "p99", "p50", "min"}
        assert stats["min"] <= stats["p50"] <= stats["p99"] <= stats["max"]
    with (out / "samples.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    over = [float(r["overshoot_mm"]) for r in rows]
    assert res["n_overshoot"] == sum(o > mc.OVERSHOOT_THRESHOLD_MM for o in over)
    fe = [float(r["final_error_mm"]) for r in rows]
    assert res["metrics"]["final_error_mm"]["max"] == pytest.approx(max(fe))
    assert res["metrics"]["final_error_mm"]["min"] == pytest.approx(min(fe))
    # the same seed draws the same samples as the library
    vals = mc.sample_values(jax.random.key(5), Params(), 6, 0.2)
    np.testing.assert_allclose([float(r["Fc"]) for r in rows], vals["Fc"], rtol=1e-15)
    for name in ("histograms.png", "scatter.png", "worst.png"):
        assert (out / name).stat().st_size > 1000


@pytest.mark.slow
def test_demo_section_reports_the_computed_friction_row(tmp_path, monkeypatch):
    from pneuleg.commands import section3
    from pneuleg.commands.montecarlo import demo_section

    monkeypatch.setattr(section3, "N_FACTOR", 5)
    monkeypatch.setattr(section3, "N_GRID", 3)
    monkeypatch.setattr(section3, "N_MC", 16)
    md = demo_section(tmp_path, {})
    for name in ("fig3_friction_position.png", "fig7_both.png", "montecarlo.json"):
        assert (tmp_path / name).exists()
    # The friction row's model columns, recomputed here one plant at a time (Fc, Fs, Bv scaled
    # together by each factor of the sweep, 1 s of the paper's step): the largest final error
    # and overshoot are those of the printed row and of the JSON it is written from.
    base, st = Params(), Settings()
    runs = [
        summarize(
            closed_loop(
                base._replace(Fc=base.Fc * f, Fs=base.Fs * f, Bv=base.Bv * f),
                PAPER_GAINS,
                PAPER_SCENARIO,
                1000,
                st,
            ),
            PAPER_SCENARIO,
        )
        for f in np.linspace(0.8, 1.2, 5)
    ]
    err = max(abs(float(r["final_error_mm"])) for r in runs)
    over = max(float(r["overshoot_mm"]) for r in runs)
    row = json.loads((tmp_path / "section3_paper_plant.json").read_text())["rows"]["friction"]
    assert row["max_abs_final_error_mm"] == pytest.approx(err, rel=1e-9)
    assert row["max_overshoot_mm"] == pytest.approx(over, rel=1e-9, abs=1e-12)
    assert err > 0.05  # the friction moves the rest point: a row that could not be all zeros
    assert f"| friction +-20 % | <= 0.18 mm | {err:.3f} mm | {over:.3f} mm |" in md
