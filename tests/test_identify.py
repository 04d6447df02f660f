"""Identification (issue 3): refusals, exit statuses, recovery of a known plant, multi-start.

The fits (marked slow: compiling the batched rollouts takes minutes on a loaded 2-core CPU) use
short logs generated without the unmodelled leak, so the model's equations are the truth's (the
generator integrates them finer, ``SETTINGS``) and the 95 % intervals must contain the truth. The
default suite checks everything that needs no compiled rollout.
"""

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data import generate_logs as gen
from data import make_log, read_log, write_log
from identify import coords, core, fit, initial, jacobian, lm, model, verdict
from identify.fit import parse_free
from pneuleg.cli import main
from pneuleg_jax import Params, Scenario

SMALL = (
    gen.Experiment(
        "t_prbs",
        "open",
        0.55,
        Scenario(z0=0.12, p10=0.28e6, p20=0.29366e6),
        "test PRBS",
        prbs_amplitude=0.25,
    ),
    gen.Experiment(
        "t_step",
        "closed",
        0.55,
        Scenario(z0=0.05, p10=0.22e6, p20=0.23366e6, zd=0.12, p1d=0.28e6, p2d=0.29366e6),
        "test step",
    ),
)
TRUTH = gen.TRUTH


def identify_cli(args: list[str]) -> int:
    """``pneuleg identify ARGS`` in this process, without the persistent compilation cache
    (which would stay set for every later test)."""
    return main(["identify", "--cache-dir", "", *args])


@pytest.fixture
def tiny_log(tmp_path):
    """A valid synthetic log (no simulation): 250 rows at 1 kHz."""
    n = 250
    t = np.arange(n) * 1e-3
    z = 0.1 + 0.01 * np.sin(2 * np.pi * t)
    log = make_log(t, z, np.full(n, 2e5), np.full(n, 2.2e5), np.full(n, 5.2), np.full(n, 4.8))
    path = tmp_path / "tiny.csv"
    write_log(path, log)
    return str(path)


@pytest.fixture(scope="module")
def small_logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    return [str(p) for p in gen.generate(folder, leak=False, experiments=SMALL)]


# ------------------------------------------------------------------ cheap: no fit is run


def test_parse_free_defaults_and_valve_nulls():
    assert parse_free(None) == core.DEFAULT_FREE
    assert parse_free("Fc,Bv u0_1") == ("Fc", "Bv", "u0_1")
    assert parse_free("Cd G1 G2") == ("Cd", "G1", "G2")
    # a sealed plant's leak starts at LEAK_START (its logarithm is fitted), a given one at its own
    assert core.initial_values(Params(), ("G1",)) == {"G1": coords.LEAK_START}
    assert core.initial_values(Params(G2=4e-11), ("G2",)) == {"G2": 4e-11}


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("Kv", "product Cd Kv Kva"),
        ("Cd Kva", "product Cd Kv Kva"),
        ("u0", "per valve"),
        ("Fc m", "not a fittable parameter"),
        ("Fc Fc", "named twice"),
        (",", "empty"),
    ],
)
def test_parse_free_refuses(text, match):
    with pytest.raises(ValueError, match=match):
        parse_free(text)


def test_bounded_coordinates_round_trip():
    free = ("Fs", "Fc", "Bv", "tau_v", "Cd", "u0_1")
    values = {"Fs": 16.0, "Fc": 13.0, "Bv": 140.0, "tau_v": 5.5e-3, "Cd": 0.52, "u0_1": 5.1}
    w = core.xi_to_w(core.values_to_xi(values, free), free)
    back = [float(v) for v in core.xi_to_values(core.w_to_xi(w, free), free)]
    np.testing.assert_allclose(back, [values[n] for n in free], rtol=1e-12)


def test_segments_cover_every_row_once(tiny_log):
    logs = [read_log(tiny_log), read_log(tiny_log)]
    segs = core.make_segments(logs, 100)
    assert segs.z.shape == (6, 100)  # 250 rows: two whole segments and a padded one per log
    for i, log in enumerate(logs):
        mine = segs.log_index == i
        covered = int(np.sum(np.asarray(segs.mask)[mine]))
        assert covered == len(log)
        # the first segment starts at rest for the log's first voltage
        first = np.flatnonzero(mine)[0]
        assert np.all(np.asarray(segs.u1_pre)[first] == log.u1[0])
    with pytest.raises(ValueError, match="segment length"):
        core.make_segments(logs, 1)


def _jacobian_on(path: str):
    """The fit's batched residuals and Jacobian (``core.jacobian_b``) of three starts on a log
    cut into an odd number of segments, as numpy arrays, and the devices that hold them."""
    log = read_log(path)
    segs = core.make_segments([log], 50)
    free = core.DEFAULT_FREE
    cfg = core.Config(free=free, Tc=log.Tc)
    w = core.w_of(core.initial_values(Params(), free), free)
    ws = np.stack([w, w + 0.01, w - 0.02])
    deltas = np.zeros((3, segs.z.shape[0], core.N_LOCAL))
    deltas[1, :, 2] = 3.0 * np.arange(segs.z.shape[0])  # chamber 1 moved 0 to 12 kPa
    rest = np.repeat(np.asarray(segs.rest)[None], 3, 0)
    out = core.jacobian_b(ws, deltas, rest, core._arrays(segs), Params(), cfg)
    assert all(len(a.sharding.device_set) == 1 for a in out)  # results on the first device
    if len(jax.devices()) == 1:
        return [np.asarray(a) for a in out], 1
    (_, d, _, _, _), n_padded = jacobian._over_devices(ws, deltas, rest, segs, Params())
    assert n_padded % len(jax.devices()) == 0 and n_padded >= segs.z.shape[0]
    return [np.asarray(a) for a in out], len(d.sharding.device_set)  # the batch's layout


_TWO_DEVICES = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", 2)
sys.path.insert(0, {tests!r})
import jax
import numpy as np
from test_identify import _jacobian_on
arrays, n_devices = _jacobian_on({path!r})
np.savez({out!r}, *arrays, n_devices=n_devices, seen=len(jax.devices()))
"""


def test_segments_spread_over_two_cpu_devices_give_the_one_device_results(tmp_path, tiny_log):
    out = tmp_path / "two.npz"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    code = _TWO_DEVICES.format(tests=str(Path(__file__).parent), path=tiny_log, out=str(out))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    two = np.load(out)
    assert int(two["seen"]) == 2 and int(two["n_devices"]) == 2  # the batch ran on both
    (r, Jg, Jl), n_devices = _jacobian_on(tiny_log)
    assert n_devices == 1 and r.shape[1] == 5  # five segments (250 rows): uneven over two
    # The same rollouts, laid out differently: the residuals (in units of the noise) agree to
    # rounding, the forward-difference Jacobians to twice that over the step.
    tol = 1e-9
    np.testing.assert_allclose(two["arr_0"], r, rtol=0, atol=tol)
    np.testing.assert_allclose(two["arr_1"], Jg, rtol=0, atol=2 * tol / core.FD_STEP_W)
    np.testing.assert_allclose(two["arr_2"], Jl, rtol=0, atol=2 * tol / core.FD_STEP_LOCAL)
    assert np.ptp(r) > 1.0  # not a trivial comparison: the residuals vary


_LAYOUT = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", 2)
import numpy as np
from dataclasses import replace
from data import read_log
from identify import core, jacobian
from pneuleg_jax import Params

log = read_log({path!r})
segs = [core.make_segments([log], 50), core.make_segments([replace(log, z=log.z + 0.01)], 50)]
cfg = core.Config(free=core.DEFAULT_FREE, Tc=log.Tc)
w = core.w_of(core.initial_values(Params(), cfg.free), cfg.free)
ws = np.stack([w + 0.01 * k for k in range(5)])
deltas = np.zeros((5, segs[0].z.shape[0], core.N_LOCAL))
rest = np.repeat(np.asarray(segs[0].rest)[None], 5, 0)

def r(k, B, fresh=False):
    if fresh:
        jacobian._PLACED.clear()
    a = core._arrays(segs[k])
    return np.asarray(core.residuals_b(ws[:B], deltas[:B], rest[:B], a, Params(), cfg))

out = dict(a_fresh=r(0, 5, True), b_fresh=r(1, 5, True))
out.update(a=r(0, 5), b=r(1, 5), a_again=r(0, 5), b_three=r(1, 3), held=len(jacobian._PLACED))
np.savez({out!r}, **out)
"""


def test_the_segments_laid_out_once_serve_only_their_own_calls(tmp_path, tiny_log):
    """On two devices the segments are laid out over the devices once and kept (the layout
    took 5 of a residual evaluation's 8.4 ms): two segment sets of the same shapes, called in
    turn, each get their own rollouts, as with the layout made afresh; a batch of three starts
    (run one start at a time, ``jacobian.ONE_AT_A_TIME``) gives the batch of five's first
    three to rounding."""
    out = tmp_path / "layout.npz"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    code = _LAYOUT.format(path=tiny_log, out=str(out))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    q = np.load(out)
    assert int(q["held"]) == 2  # both layouts kept
    assert np.ptp(q["a_fresh"] - q["b_fresh"]) > 1.0  # the two sets differ
    for name, fresh in (("a", "a_fresh"), ("b", "b_fresh"), ("a_again", "a_fresh")):
        np.testing.assert_array_equal(q[name], q[fresh])
    assert 3 <= jacobian.ONE_AT_A_TIME < 5  # three run one at a time, five batched
    np.testing.assert_allclose(q["b_three"], q["b_fresh"][:3], rtol=0, atol=1e-9)


def test_spool_columns_come_from_the_first_segments_alone(tiny_log):
    """The Jacobians' columns in a log's initial spools (the locals only its first segment
    has) from those segments' own rollouts: the same as every segment's rollouts give, to
    rounding, and exactly zero on the other segments."""
    logs = [read_log(tiny_log), read_log(tiny_log)]
    segs = core.make_segments(logs, 50, pad_to=4)  # 10 segments and 2 of padding
    free = core.DEFAULT_FREE
    cfg = core.Config(free=free, Tc=logs[0].Tc)
    w = core.w_of(core.initial_values(Params(), free), free)
    ws = np.stack([w, w + 0.01])
    S = segs.z.shape[0]
    deltas = np.zeros((2, S, core.N_LOCAL))
    deltas[1, :, 4] = 0.3  # the second start's spools off rest
    rest = np.repeat(np.asarray(segs.rest)[None], 2, 0)
    arrs = core._arrays(segs)
    _, Jg, Jl = (np.asarray(a) for a in core.jacobian_b(ws, deltas, rest, arrs, Params(), cfg))
    _, Jl_local = (np.asarray(a) for a in core.local_jacobian_b(ws, deltas, rest, arrs,
                                                                Params(), cfg))  # fmt: skip

    def every_segment(w, d, m):  # the locals' columns from rollouts of every segment
        el = core.FD_STEP_LOCAL * jnp.eye(core.N_LOCAL)
        ds = jnp.concatenate([d[None], d[None] + el[:, None, :]])
        res = jax.vmap(model._residuals, (None, 0, None, None, None))(
            w, ds, arrs._replace(rest=m), Params(), cfg
        )
        return jnp.moveaxis((res[1:] - res[0]) / core.FD_STEP_LOCAL, 0, -1)

    ref = np.asarray(jax.vmap(every_segment)(jnp.asarray(ws), jnp.asarray(deltas), rest))
    first = np.asarray(segs.first) > 0
    assert first.sum() == 2 and np.all(np.abs(ref[:, first, :, 4:]).max(axis=(1, 2)) > 1.0)
    assert np.all(ref[:, ~first, :, 4:] == 0) and np.all(Jl[:, ~first, :, 4:] == 0)
    tol = 2e-9 / core.FD_STEP_LOCAL  # rounding of the residuals (in noise units) over the step
    for J in (Jl, Jl_local):
        np.testing.assert_allclose(J, ref, rtol=0, atol=tol)
    assert Jg.shape == (2, S, ref.shape[2], len(free))


def test_firsts_are_each_devices_own_padded_to_a_common_count():
    first = np.array([1, 0, 0, 1, 0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(jacobian._firsts(first, 1), [0, 3, 8, 0])
    # two devices of five: 0 and 3 on the first, the second's own 3 (its 8); padded by repeats
    np.testing.assert_array_equal(jacobian._firsts(first, 2), [0, 3, 0, 0, 3, 3, 3, 3])
    # a device without a log's first segment gets its segment 0 (whose columns are zero)
    np.testing.assert_array_equal(
        jacobian._firsts(np.array([1, 1, 0, 0]), 2), [0, 1, 0, 0, 0, 0, 0, 0]
    )
    many = np.ones(6)
    assert len(jacobian._firsts(many, 1)) == 8  # six, padded to a multiple of FIRSTS_ROUND


def _attempt_of(status: str, cost: float, leak: dict | None = None,
                p: Params | None = None) -> fit.Identification:  # fmt: skip
    """A stand-in for one attempt's result: what :func:`identify.fit.identify` reads of it."""
    p = Params() if p is None else p
    report = SimpleNamespace(status=status, optimizer={"fit": {"cost": cost}},
                             timing_s={"total": 1.0}, adequacy={"leak": leak})  # fmt: skip
    return fit.Identification(p, report)  # type: ignore[arg-type]


def _patch(monkeypatch, attempt) -> None:
    """identify's attempts replaced by ``attempt(logs, base, **kw)``, which returns what
    :func:`_attempt_of` does: its fit's cost and leak test known before it is judged."""

    def fitted(logs, base, **kw):
        res = attempt(logs, base, **kw)
        cost, leak = res.report.optimizer["fit"]["cost"], res.report.adequacy["leak"]
        return fit._Fitted(res.params, None, cost, leak, 1.0, lambda: res)

    monkeypatch.setattr(fit, "_fitted", fitted)


def _leak_shown(t1: float, t2: float, shown: bool = True) -> dict:
    """A leak test's estimates at ``t1 t2`` standard errors (uncorrelated), ``shown`` or only
    significant."""
    return {"shown": shown, "G_kg_per_s_Pa": [3e-11, 2e-11], "t": [t1, t2],
            "chi2": t1**2 + t2**2}  # fmt: skip


@pytest.mark.parametrize(
    ("cost2", "kept", "shown"),
    [(900.0, "leaky", True), (1100.0, "sealed", True), (900.0, "leaky", False)],
)
def test_a_significant_leak_is_fitted_from_the_fit_and_the_estimates(monkeypatch, cost2, kept,
                                                                     shown):  # fmt: skip
    """Fitted whether or not the test shows it moving a parameter (``shown``)."""
    calls = []
    given = Params(G1=1e-11)  # a leak the parameter file gave, held
    fitted = given._replace(Fc=11.0, Cd=0.55)

    def attempt(logs, base, **kw):
        calls.append((base, kw))
        if len(calls) == 1:
            return _attempt_of("inadequate", 1000.0, _leak_shown(6.0, 1.5, shown), fitted)
        return _attempt_of("ok", cost2)

    _patch(monkeypatch, attempt)
    res = fit.identify([], given, free=("Fc", "Cd"), stream=None)
    assert len(calls) == 2  # the sealed fit, refused for its leak, is not tried again
    base, kw = calls[1]
    assert kw["free"] == ("Fc", "Cd", "G1")  # chamber 2's leak was not significant on its own
    # the given values (the second opinion's start) with the leak beyond the plant's own
    assert base == given._replace(G1=1e-11 + 3e-11)
    leak_fit = res.report.optimizer["leak_fit"]
    assert leak_fit["fitted"] == ["G1"] and leak_fit["sealed_fit"]["cost"] == 1000.0
    assert res.report.status == ("ok" if kept == "leaky" else "inadequate")
    assert leak_fit["kept"].startswith("with" if kept == "leaky" else "sealed")


@pytest.mark.parametrize(("again_chi2", "kept"), [(2.0, "resealed"), (30.0, "leaky")])
def test_a_leak_fit_far_below_the_sealed_one_refits_sealed_from_its_optimum(
    monkeypatch, again_chi2, kept
):
    """The sealed fit's leak test at a poorer optimum (cost 1000, chi^2 20: a gain of 10
    predicted, 600 found): the sealed fit again from the leaky optimum (its leak dropped, its
    locals kept) is the result where its own test finds no leak; otherwise the leaky fit; the
    closing lines say which."""
    from identify import leak
    from identify.report import value_lines

    calls = []
    free, more = ("Fc", "Cd"), ("Fc", "Cd", "G1")
    leaky = {"Fc": 11.0, "Cd": 0.55, "G1": 4e-11}
    deltas = np.full((3, 6), 0.25)
    leaky_fit = lm.FitResult(core.w_of(leaky, more), deltas, np.ones(3, bool), 400.0, 500.0, 5,
                             True, [])  # fmt: skip

    def attempt(logs, base, **kw):
        calls.append(kw)
        if len(calls) == 1:
            return _attempt_of("inadequate", 1000.0, _leak_shown(4.0, 2.0))
        if len(calls) == 2:
            res = _attempt_of("ok", 400.0)
            return fit.Identification(res.params, res.report, fit=leaky_fit)
        t = np.sqrt(again_chi2)
        return _attempt_of("ok", 401.0, _leak_shown(t, 0.0) | {"chi2": again_chi2})

    _patch(monkeypatch, attempt)
    res = fit.identify([], free=free, stream=None, retry_starts=0)
    assert len(calls) == 3 and calls[1]["free"] == more
    assert calls[2]["free"] == free and len(calls[2]["warm"]) == 1
    warm = calls[2]["warm"][0]
    assert core.values_of(warm.w, free) == pytest.approx({"Fc": 11.0, "Cd": 0.55})
    assert np.array_equal(warm.deltas, deltas)
    leak_fit = res.report.optimizer["leak_fit"]
    assert leak_fit["resealed"]["cost"] == 401.0 and leak_fit["resealed"]["kept"] == (
        kept == "resealed"
    )
    assert res.report.optimizer["fit"]["cost"] == (401.0 if kept == "resealed" else 400.0)
    assert leak_fit["fitted"] == ([] if kept == "resealed" else ["G1"])
    report = {"parameters": {}, "adequacy": {}, "optimizer": {"leak_fit": leak_fit}}
    line = leak.resealed_line(report)
    if kept == "resealed":
        assert line == (
            "Leak: the first sealed fit's leak test (chi^2 = 20, at cost 1000) was not made at"
            " the sealed optimum: the sealed fit done again from the fit with G1 (cost 400) ends"
            " at 401 and its leak test finds none (chi^2 = 2), so no leak is fitted."
        )
        assert value_lines(report) == ["  " + line]
    else:
        assert line is None and value_lines(report) == []


@pytest.mark.parametrize("determined", [True, False])
def test_a_leak_fit_within_its_predicted_gain_is_refitted_sealed_only_if_its_leak_is_vague(
    monkeypatch, determined
):
    """The leak's gain as its test predicts (cost 1000 to 951, chi^2 20 predicting 10: within
    RESEAL_GAIN times): the leaky fit is the result, no third fit, unless it left its leak not
    determined; then the sealed fit is done again from there (and kept: no leak there)."""
    calls = []
    more = ("Fc", "Cd", "G1")
    w = core.w_of({"Fc": 11.0, "Cd": 0.55, "G1": 4e-11}, more)

    def attempt(logs, base, **kw):
        calls.append(kw)
        if len(calls) == 1:
            return _attempt_of("inadequate", 1000.0, _leak_shown(4.0, 2.0))
        if len(calls) == 3:
            return _attempt_of("ok", 960.0, _leak_shown(1.0, 0.0))
        res = _attempt_of("ok", 1000.0 - 0.98 * fit.RESEAL_GAIN * 10.0)
        res.report.parameters = {"G1": {"determined": determined}}
        fr = lm.FitResult(w, np.zeros((1, 6)), np.ones(1, bool), 960.0, 990.0, 5, True, [])
        return fit.Identification(res.params, res.report, fit=fr)

    _patch(monkeypatch, attempt)
    res = fit.identify([], free=("Fc", "Cd"), stream=None, retry_starts=0)
    leak_fit = res.report.optimizer["leak_fit"]
    if determined:
        assert len(calls) == 2 and "resealed" not in leak_fit and leak_fit["fitted"] == ["G1"]
    else:
        assert len(calls) == 3 and leak_fit["fitted"] == [] and leak_fit["resealed"]["kept"]
        assert leak_fit["resealed"]["why"].startswith("the fit with the leaks left G1 not")


@pytest.mark.parametrize(
    ("leak", "status", "fit_leaks"),
    [(None, "ok", True), (_leak_shown(-6.0, -5.0), "inadequate", True),
     (_leak_shown(6.0, 6.0), "inadequate", False), (_leak_shown(3.0, 3.0, False), "ok", True)],
)  # fmt: skip
def test_no_leak_is_fitted_where_the_test_finds_none_or_none_positive_or_asked_not_to(
    monkeypatch, leak, status, fit_leaks
):
    calls = []
    _patch(monkeypatch, lambda logs, base, **kw: calls.append(kw) or
                        _attempt_of(status, 1.0, leak))  # fmt: skip
    res = fit.identify([], stream=None, retry_starts=0, fit_leaks=fit_leaks)
    assert len(calls) == 1 and "leak_fit" not in res.report.optimizer


@pytest.mark.parametrize(
    ("first", "second", "kept"),
    [
        (("inadequate", 1581.4), ("not_determined", 1167.6), "second"),
        (("failed", 552.4), ("failed", 560.0), "first"),
        (("inadequate", 7880.6), ("ok", 7880.6), "first"),  # not lower: the first stands
    ],
)
def test_a_refused_fit_is_tried_again_from_more_starts(monkeypatch, first, second, kept):
    calls = []

    def attempt(logs, base, **kw):
        calls.append(kw)
        return _attempt_of(*(first if len(calls) == 1 else second))

    _patch(monkeypatch, attempt)
    res = fit.identify([], starts=2, seed=21, refine_starts=2, stream=None)
    assert [(c["starts"], c["seed"], c["refine_starts"]) for c in calls] == [
        (2, 21, 2),
        (2 + fit.RETRY_STARTS, 22, 3),
    ]
    retry = res.report.optimizer["retry"]
    assert retry["ran"] and retry["kept"] == kept
    assert res.report.status == (first if kept == "first" else second)[0]
    assert retry["first_attempt"]["cost"] == first[1]
    assert retry["second_attempt"]["cost"] == second[1]
    assert "total_both_attempts" in res.report.timing_s


@pytest.mark.parametrize("status", ["ok", "not_determined"])
def test_an_accepted_or_undetermined_fit_is_not_tried_again(monkeypatch, status):
    calls = []
    _patch(monkeypatch, lambda logs, base, **kw: calls.append(kw) or
                        _attempt_of(status, 1.0))  # fmt: skip
    res = fit.identify([], stream=None)
    assert len(calls) == 1 and "retry" not in res.report.optimizer


def test_no_second_attempt_when_asked_for_none_or_the_first_was_long(monkeypatch):
    calls = []
    _patch(monkeypatch, lambda logs, base, **kw: calls.append(kw) or
                        _attempt_of("inadequate", 1.0))  # fmt: skip
    assert "retry" not in fit.identify([], retry_starts=0, stream=None).report.optimizer
    monkeypatch.setattr(fit, "RETRY_MAX_S", -1.0)  # every first attempt "too long"
    retry = fit.identify([], stream=None).report.optimizer["retry"]
    assert len(calls) == 2 and not retry["ran"] and "took" in retry["why_not"]
    with pytest.raises(ValueError, match="retry_starts"):
        fit.identify([], retry_starts=-1, stream=None)
    with pytest.raises(TypeError, match="startz"):  # the one attempt's signature checks them
        fit.identify([], startz=2)


def test_refine_gives_each_start_the_fit_it_gets_alone(small_logs, monkeypatch):
    """Refined together, each start ends where it ends refined alone, to the bit: the rounds'
    and set-aside's decisions are each start's own (each sees one start's costs)."""
    logs = [read_log(small_logs[1])]
    segs = core.make_segments(logs, fit.SEGMENT)
    cfg = core.Config(free=core.DEFAULT_FREE, Tc=logs[0].Tc)
    w = core.w_of(core.initial_values(Params(), cfg.free), cfg.free)
    ws = np.stack([w, w + 0.3])
    seen = []
    aside = lm._set_aside
    monkeypatch.setattr(lm, "_set_aside", lambda chi2, *a: seen.append(chi2.shape[0]) or
                        aside(chi2, *a))  # fmt: skip
    both = core.refine(ws, segs, Params(), cfg, max_iter=3, rounds=2)
    assert seen and set(seen) == {1}
    for k in range(2):
        alone = core.refine(ws[k : k + 1], segs, Params(), cfg, max_iter=3, rounds=2)[0]
        np.testing.assert_array_equal(both[k].w, alone.w)
        assert both[k].cost == alone.cost and both[k].iterations == alone.iterations


def test_cli_refuses_a_bad_log(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,z_m,p1_MPa,p2_MPa,u1_V\n0,0.1,0.2,0.2,5\n0.001,0.1,0.2,0.2,5\n")
    out = tmp_path / "out"
    assert identify_cli([str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "u2" in err and len(err.strip().splitlines()) == 1
    assert not (out / "params.json").exists()


def test_slope_estimate_of_the_encoder():
    t = np.arange(41) * 1e-3
    z = np.round((0.1 + 0.2 * t) / 1e-5) * 1e-5  # 0.2 m/s through the 10 um encoder
    v = core._slope(z, 1e-3)
    np.testing.assert_allclose(v[5:-5], 0.2, atol=2e-3)


def test_equation_error_start_on_the_bundled_logs():
    """The equation-error estimate (the start that does not depend on the guess) lands near
    the generator's truth: within 5 % for Fc Bv tau_v Cd (the leak and the sensors' noise
    bias it), and Fs between Fc and 1.3 times its truth (break-away forces are few and noisy)."""
    from identify.report import bundled_logs

    logs = [read_log(p) for p in bundled_logs()[0]]
    est = initial.estimate(logs, Params())
    for name in ("Fc", "Bv", "tau_v", "Cd"):
        assert est.values[name] == pytest.approx(getattr(TRUTH, name), rel=0.05), name
    assert est.values["Fc"] < est.values["Fs"] < 1.3 * TRUTH.Fs
    assert est.counts["friction_windows"] > 20 and est.counts["break_aways"] > 0


def test_equation_error_finds_the_valve_nulls_where_they_are_free():
    """A PRBS log of the model whose valves' nulls lie 0.12 V above and 0.09 V below the
    nominal one (the valve sees the logged voltage less that), pressure noise 1.5 kPa: with
    the nulls free the estimate finds them to 10 mV and tau_v, Cd to 10 %; at the nominal nulls
    the flow terms come out more than 10 % off, three times as far (the fit's start before)."""
    from pneuleg_jax import Settings, open_loop

    p = Params(tau_v=4e-3, Cd=0.6)
    rng = np.random.default_rng(11)
    n = 1500
    s = np.repeat(rng.choice([-1.0, 1.0], n // 30 + 1), 30)[:n]
    u1, u2 = 5.0 + 0.35 * s, 5.0 - 0.35 * s
    du = (0.12, -0.09)
    p20 = 0.2e6 + p.m * p.g / p.A
    tr = open_loop(p, u1 - du[0], u2 - du[1], 1e-3, 0.1, 0.2e6, p20, Settings())
    z = np.round(np.asarray(tr.z)[:n] / 1e-5) * 1e-5
    p1 = np.asarray(tr.p1)[:n] + rng.normal(0.0, 1500.0, n)
    p2 = np.asarray(tr.p2)[:n] + rng.normal(0.0, 1500.0, n)
    log = make_log(np.arange(n) * 1e-3, z, p1, p2, u1, u2)
    est = initial.estimate([log], Params(), nulls=(True, True))
    assert abs(est.values["u0_1"] - (5.0 + du[0])) < 0.010
    assert abs(est.values["u0_2"] - (5.0 + du[1])) < 0.010
    assert est.values["tau_v"] == pytest.approx(p.tau_v, rel=0.1)
    assert est.values["Cd"] == pytest.approx(p.Cd, rel=0.1)
    nominal = initial.estimate([log], Params())
    assert "u0_1" not in nominal.values

    def off(e):
        return max(abs(e.values.get(k, 0.0) / getattr(p, k) - 1.0) for k in ("tau_v", "Cd"))

    assert off(nominal) > 0.1 and off(est) < off(nominal) / 3, (off(nominal), off(est))


def test_equation_error_says_what_a_still_log_cannot_give():
    n = 300
    t = np.arange(n) * 1e-3
    log = make_log(t, np.full(n, 0.1), np.full(n, 2e5), np.full(n, 2.2e5), np.full(n, 5.2),
                   np.full(n, 4.8))  # fmt: skip
    est = initial.estimate([log], Params())
    assert {"Fc", "Bv", "Fs"}.isdisjoint(est.values)
    assert "sliding" in est.notes["Fc"] and "sliding" in est.notes["Bv"]


def test_report_lists_the_equation_error_start():
    from identify.report import markdown

    q = {"z": 0.01, "p1": 0.02, "p2": 0.03}
    report = {
        "parameters": {
            "Fc": {
                "unit": "N",
                "value": 13.0,
                "ci95": [12.9, 13.1],
                "std_relative": 0.004,
                "initial": 10.0,
            }
        },  # fmt: skip
        "identifiability": {"verdict": "each is identifiable"},
        "second_opinion": {"solver": "none (disabled)"},
        "fit": {"a": {"free_run": q, "multiple_shooting": q}},
        "heldout_fit": {},
        "optimizer": {"search": {"equation_error": {"values": {"Fc": 13.38}}}},
        "noise_model": {"interval_scope": fit.INTERVAL_SCOPE},
    }
    text = markdown(report, {})
    assert "Equation-error start" in text and "Fc 13.38" in text
    assert "The intervals describe the noise at this optimum only." in text
    assert "| Fc [N] | 13 |" in text


def test_cli_refuses_bad_options(tmp_path, capsys, tiny_log):
    out = tmp_path / "out"
    assert identify_cli([tiny_log, "--free", "Kva", "--out", str(out)]) == 2
    assert "product" in capsys.readouterr().err
    assert identify_cli([tiny_log, "--starts", "0", "--out", str(out)]) == 2
    assert "--starts" in capsys.readouterr().err
    assert identify_cli([tiny_log, "--segment-ms", "1", "--out", str(out)]) == 2
    assert identify_cli([tiny_log, "--max-fit-s", "-1", "--out", str(out)]) == 2
    assert "--max-fit-s -1: must be >= 0" in capsys.readouterr().err
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"Fc": 70.0}))  # a start outside Fc's bounds
    assert identify_cli([tiny_log, "--params", str(params), "--out", str(out)]) == 2
    assert "bounds" in capsys.readouterr().err
    assert not (out / "params.json").exists()


# ------------------------------------------------------------------ fits


@pytest.mark.slow
def test_recovers_truth_without_the_leak(tmp_path, capsys, small_logs):
    """On the model's own equations every 95 % interval holds the truth; params.json is
    complete; the second solver agrees within 1 %."""
    out = tmp_path / "fit"
    status = identify_cli([*small_logs, "--starts", "2", "--search-iters", "3", "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "identify [3/7] Levenberg-Marquardt (elapsed" in captured.err  # one line a stage
    assert "identify [4/7] scans" in captured.err and "s left)" in captured.err
    assert "iter" not in captured.err
    assert "Fc = " in captured.out and "(95 %)" in captured.out  # the values with intervals
    params = json.loads((out / "params.json").read_text())
    assert set(params) == set(Params._fields)
    doc = json.loads((out / "identification.json").read_text())
    assert doc["status"] == "ok" and doc["problems"] == []
    for name in core.DEFAULT_FREE:
        lo, hi = doc["parameters"][name]["ci95"]
        truth = getattr(TRUTH, name)
        assert lo <= truth <= hi, (name, lo, truth, hi)
        assert params[name] == pytest.approx(doc["parameters"][name]["value"], rel=1e-12)
        assert abs(doc["parameters"][name]["value"] / truth - 1) < 0.1
    assert doc["second_opinion"]["agree_within_1pct"] is True
    assert "product" in doc["identifiability"]["verdict"]
    corr = np.array(doc["correlation"]["matrix"])
    np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-9)
    for stem in ("t_prbs", "t_step"):
        assert (out / f"fit_{stem}.png").stat().st_size > 0
        assert set(doc["fit"][stem]["free_run"]) == {"z", "p1", "p2"}


@pytest.mark.slow
def test_iteration_limit_fails_with_status_3_and_no_params(tmp_path, capsys, small_logs):
    out = tmp_path / "fit"
    status = identify_cli(
        [
            small_logs[0],
            "--starts",
            "1",
            "--search-iters",
            "0",
            "--iters",
            "1",
            "--no-second-opinion",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert status == 3
    assert "iteration limit" in err
    assert not (out / "params.json").exists()
    assert set(json.loads((out / "params_unaccepted.json").read_text())) == set(Params._fields)
    doc = json.loads((out / "identification.json").read_text())
    assert doc["status"] == "failed"
    assert any("iteration limit" in p for p in doc["problems"])


@pytest.mark.slow
def test_ten_random_guesses_reach_the_same_optimum(small_logs):
    """The whole fit from ten guesses drawn across the bounds (the middle 70 % of each, in the
    fit's coordinates), each with its own seed for the random starts: one optimum, every
    parameter within 1 % over the ten, and every run says it converged."""
    logs = [read_log(p) for p in small_logs]
    free = core.DEFAULT_FREE
    rng = np.random.default_rng(7)
    finals, costs = [], []
    for k in range(10):
        guess = core.values_of(core.random_w(rng, len(free)), free)
        res = fit.identify(
            logs, Params()._replace(**guess), seed=k, second_opinion=False, stream=None
        )
        assert res.ok, (guess, res.problems)
        finals.append([res.report["parameters"][n]["value"] for n in free])
        costs.append(res.report["optimizer"]["fit"]["cost"])
    finals = np.array(finals)
    spread = (finals.max(axis=0) - finals.min(axis=0)) / np.median(finals, axis=0)
    assert np.all(spread < 0.01), (dict(zip(free, spread, strict=True)), costs)


# ------------------------------------------------------------------ issue 13: cheap checks


def test_noise_estimates_recover_a_logs_own_sensors():
    """Noise and quantisation of another rig than the assumed one, from the log alone."""
    from identify import noise

    rng = np.random.default_rng(3)
    n = 2000
    t = np.arange(n) * 1e-3
    count, sigma, lsb = 2e-5, 900.0, 1e6 / 1024
    z = np.round((0.1 + 0.02 * np.sin(2 * np.pi * t)) / count) * count
    smooth = 2e5 + 5e4 * np.sin(2 * np.pi * 3 * t)
    p1 = np.round((smooth + rng.normal(0, sigma, n)) / lsb) * lsb
    p2 = np.round((smooth + rng.normal(0, 3 * sigma, n)) / lsb) * lsb
    log = make_log(t, z, p1, p2, np.full(n, 5.0), np.full(n, 5.0))
    est = noise.estimate(log, {"z": 1.0, "p1": 1.0, "p2": 1.0})
    assert est["z"]["step"] == pytest.approx(count, rel=1e-6)
    assert est["z"]["sigma"] == pytest.approx(count / np.sqrt(12), rel=1e-6)
    exact1 = np.sqrt(sigma**2 + lsb**2 / 12)
    exact2 = np.sqrt((3 * sigma) ** 2 + lsb**2 / 12)
    assert est["p1"]["sigma"] == pytest.approx(exact1, rel=0.1)
    assert est["p2"]["sigma"] == pytest.approx(exact2, rel=0.1)
    still = make_log(t, np.full(n, 0.1), np.full(n, 2e5), p2, np.full(n, 5.0), np.full(n, 5.0))
    est = noise.estimate(still, {"z": 1.0, "p1": 2.0, "p2": 3.0})
    assert est["z"]["sigma"] == 1.0 and "assumed" in est["z"]["source"]
    assert est["p1"]["sigma"] == 2.0 and "assumed" in est["p1"]["source"]


def test_still_logs_leave_friction_and_valves_not_determined():
    n = 300
    t = np.arange(n) * 1e-3
    still = make_log(t, np.full(n, 0.1), np.full(n, 2e5), np.full(n, 2.1e5), np.full(n, 5.0),
                     np.full(n, 5.0))  # fmt: skip
    free = (*core.DEFAULT_FREE, "u0_1", "u0_2")
    out = verdict.excitation([still], Params(), free, {})
    assert set(out) == set(free)
    assert "never moves" in out["Fc"] and "never leaves its null" in out["u0_1"]
    z = 0.1 + 1e-5 * np.round(np.arange(n) / 10.0)
    moving = make_log(t, z, np.full(n, 2e5), np.full(n, 2.1e5), np.full(n, 6.0), np.full(n, 5.0))
    out = verdict.excitation([moving], Params(), free, {})
    assert set(out) == {"u0_2"}


def test_adequacy_names_the_worst_log_and_channel():
    good = {c: {"chi2_per_dof": 1.0, "lag1_autocorrelation": 0.05} for c in ("z", "p1", "p2")}
    bad = dict(good, p2={"chi2_per_dof": 9.0, "lag1_autocorrelation": 0.9})
    assert verdict.adequacy({"a": good, "b": good}, 1.05)["adequate"]
    v = verdict.adequacy({"a": good, "b": bad}, 1.6)
    assert not v["adequate"] and v["worst_logs"] == ["b"] and v["worst_channels"] == ["b p2"]
    assert "does NOT explain" in v["verdict"]
    assert not verdict.adequacy({"a": good}, 2.5)["adequate"]
    worst = {"log": "long", "from_s": 33.65, "to_s": 33.699, "chi2_per_dof": 40.0}
    rest = {"chi2_per_dof_rest": 3.5, "worst": [worst]}
    v = verdict.adequacy({"a": good}, 1.05, rest=rest)
    assert not v["adequate"] and "the rows left out of the fit" in v["worst_logs"]
    assert "worst long 33.650-33.699 s" in v["verdict"], v
    assert verdict.adequacy({"a": good}, 1.05, rest=rest | {"chi2_per_dof_rest": 2.9})["adequate"]


def test_first_segments_carry_the_initial_spools_and_padding_is_empty(tiny_log):
    logs = [read_log(tiny_log), read_log(tiny_log)]
    segs = core.make_segments(logs, 100, np.array([[1e-5, 1e3, 2e3], [2e-5, 3e3, 4e3]]), 4)
    assert segs.z.shape == (8, 100)  # 6 segments padded to a multiple of 4
    np.testing.assert_array_equal(np.asarray(segs.first), [1, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(segs.log_index, [0, 0, 0, 1, 1, 1, -1, -1])
    assert np.all(np.asarray(segs.mask)[6:] == 0) and core.n_real_segments(segs) == 6
    np.testing.assert_allclose(np.asarray(segs.weight)[3], [5e4, 1 / 3e3, 1 / 4e3])


def test_importing_identify_leaves_the_matplotlib_backend_alone():
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('svg'); import identify, identify.report, tune;"
        " print(matplotlib.get_backend())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "svg"


def test_the_report_record_is_the_json_it_replaces():
    from identify.record import IdentificationReport

    keys = [f for f in IdentificationReport.__dataclass_fields__ if f != "params_note"]
    rec = IdentificationReport(**{k: [k] for k in keys})
    assert list(rec.to_json()) == keys and dict(rec) == rec.to_json()
    assert rec["free"] == ["free"] and "params_note" not in rec
    rec.params_note = "note"
    assert list(rec.to_json())[-1] == "params_note" and rec["params_note"] == "note"


@pytest.mark.parametrize("n", [1, 2, 6, 11, 12, 300])
@pytest.mark.parametrize("half", [1, 3, 5, 8])
def test_slope_is_each_windows_least_squares_slope(n, half):
    """The vectorised slope against each row's own least-squares line (np.polyfit over the
    window, shrunk at the ends), on a random encoder trace."""
    rng = np.random.default_rng(n * 10 + half)
    z = np.round(np.cumsum(rng.normal(0.0, 3.0, n))) * 1e-5
    v = core._slope(z, 1e-3, half)
    for k in range(n):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        want = np.polyfit(np.arange(lo, hi) * 1e-3, z[lo:hi], 1)[0] if hi - lo >= 2 else 0.0
        assert v[k] == pytest.approx(want, rel=1e-9, abs=1e-12), k


def test_segments_set_aside_are_the_worst_real_ones_above_the_limit_few_and_dominant():
    from identify import lm

    S = 100
    segs = core.Segments(*([None] * 12), log_index=np.r_[np.zeros(S - 4, int), -np.ones(4, int)],
                         start=None)  # fmt: skip
    pd = np.ones((2, S))
    chi2 = 144.0 * pd

    def aside():
        return lm._set_aside(chi2, pd, segs)

    assert aside() is None
    pd[1, 7] = 400.0  # one start's cliff counts
    pd[0, 3] = lm.ASIDE_CHI2 * 1.01
    pd[:, 98] = 1e6  # a padding segment: never
    chi2[:] = 144.0 * pd
    assert np.flatnonzero(aside()).tolist() == [3, 7]  # in start 1, 400 of 495 segments' worth
    for b in range(2):  # holding a fifth of each start's chi-square: no
        others = chi2[b, :96].sum() - chi2[b, [3, 7]].sum()
        chi2[b, [3, 7]] = 0.1 * others / 0.8
    assert aside() is None
    pd[0, 10:30] = np.linspace(100.0, 200.0, 20)  # more than the share: the worst of them
    chi2[:] = 144.0 * pd
    a = aside()
    cap = int(lm.ASIDE_SHARE * (S - 4))
    assert a.sum() == cap and a[7] and not a[3]
    assert np.all(a[30 - (cap - 1) : 30])
