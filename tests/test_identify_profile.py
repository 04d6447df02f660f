"""identify.profile: the friction terms' intervals from the cost's rise across the scan, on
made-up scan costs (the scan itself is the fit's, tested with it)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from identify import profile
from identify.scans import SCAN
from identify.table import Z95


def _intervals(monkeypatch, rises: dict[str, list[float]], s2=1.0, effect=None):
    monkeypatch.setattr(profile, "scan_costs",
                        lambda fr, name, *a, **k: 100.0 + np.asarray(rises[name]))  # fmt: skip
    cfg = SimpleNamespace(free=tuple(rises))
    values = {n: 10.0 for n in rises}
    return profile.intervals(None, None, None, cfg, s2, effect or {}, values)


def test_the_interval_reaches_past_the_last_value_inside_to_the_quadratic_crossing(monkeypatch):
    """Threshold chi2_1(0.95) s^2 / 2 (1.92 at s^2 = 1). Fs: inside down to 0.97, outside at
    0.94 (rise 9): the quadratic through the optimum and 0.94 crosses the threshold above 0.97,
    so the end stays at 0.97; above, 1.015 is outside at once (rise 30): the end is the
    quadratic crossing at 1 + 0.015 sqrt(1.92 / 30). A cost that never rises gives the scan's
    ends, said so; a non-finite cost is outside, its end the last value inside."""
    assert SCAN["Fs"] == (0.9, 0.94, 0.97, 0.985, 1.0, 1.015, 1.03, 1.06, 1.1)
    out = _intervals(monkeypatch, {
        "Fs": [50, 9, 1.9, 0.5, 0, 30, 60, 90, 99],
        "Fc": [0, 0, 0, 0, 0, 0, 0, 0, 0],
        "Bv": [np.nan, 1, 1, 1, 0, 1, 1, 1, np.inf],
    })  # fmt: skip
    t = 0.5 * profile.CHI2_1_95
    np.testing.assert_allclose(out["Fs"]["ci95"], [9.7, 10.0 * (1 + 0.015 * np.sqrt(t / 30))])
    assert out["Fs"]["beyond_scan"] == {"low": False, "high": False}
    np.testing.assert_allclose(out["Fc"]["ci95"], [9.0, 11.0])
    assert out["Fc"]["beyond_scan"] == {"low": True, "high": True}
    np.testing.assert_allclose(out["Bv"]["ci95"], [9.4, 10.6])
    assert out["Bv"]["beyond_scan"] == {"low": False, "high": False}


def test_the_threshold_scales_with_the_residual_variance_and_the_design_effect(monkeypatch):
    """0.97 (rise 3) is outside at s^2 = 1 (threshold 1.92) and inside at s^2 = 2 or a design
    effect of 2 (3.84); a design effect below 1 does not narrow the interval."""
    rise = {"Fs": [50, 9, 3.0, 0.5, 0, 30, 60, 90, 99]}
    t = 0.5 * profile.CHI2_1_95
    lo1 = 10.0 * (1 - 0.03 * np.sqrt(t / 3.0))
    lo2 = 10.0 * (1 - 0.06 * np.sqrt(2 * t / 9.0))
    np.testing.assert_allclose(_intervals(monkeypatch, rise)["Fs"]["ci95"][0], lo1)
    np.testing.assert_allclose(_intervals(monkeypatch, rise, s2=2.0)["Fs"]["ci95"][0], lo2)
    out = _intervals(monkeypatch, rise, effect={"Fs": 2.0})
    np.testing.assert_allclose(out["Fs"]["ci95"][0], lo2)
    assert out["Fs"]["threshold"] == 2 * t
    out = _intervals(monkeypatch, rise, effect={"Fs": 0.3})
    np.testing.assert_allclose(out["Fs"]["ci95"][0], lo1)


def _table(cov, prof, cov_gn=None):
    from identify.curvature import Curvature
    from identify.table import parameter_table
    from pneuleg_jax import Params

    free = ("Fs", "Fc")
    values = {"Fs": 16.0, "Fc": 13.0}
    cv = Curvature(cov, cov if cov_gn is None else cov_gn, 1.0, 1000, 1100)
    return parameter_table(cv, values, free, Params(), Params(), [], {}, prof).table


def test_the_reported_interval_is_the_hull_and_an_unseen_parameter_stays_undetermined():
    """Fc: curvature +-1 % (95 %), profile [0.97, 1.015]: the hull, both kept beside it, and
    poorly determined judged on the hull (not: +-2.3 % < +-10 %). Fs unseen (infinite
    variance): not determined, no interval, whatever the profile says."""
    prof = {n: {"ci95": [v * 0.97, v * 1.015]} for n, v in (("Fs", 16.0), ("Fc", 13.0))}
    s = 0.01 / Z95
    t = _table(np.diag([np.inf, s**2]), prof)
    assert t["Fs"]["determined"] is False and t["Fs"]["ci95"] is None
    assert "the logs hold nothing about it" in t["Fs"]["reason"], t["Fs"]["reason"]
    np.testing.assert_allclose(t["Fc"]["ci95"], [13.0 * 0.97, 13.0 * 1.015])
    np.testing.assert_allclose(
        t["Fc"]["ci95_curvature"], [13.0 * np.exp(-0.01), 13.0 * np.exp(0.01)]
    )
    assert t["Fc"]["profile"] is prof["Fc"] and not t["Fc"]["poorly_determined"]


def test_a_variance_beyond_float_range_is_not_determined_not_a_crash():
    """A finite variance whose interval overflows ``exp`` (the jackknife blown up by the one
    segment that holds a parameter): not determined, no interval; the other kept."""
    s = 0.01 / Z95
    t = _table(np.diag([1e6, s**2]), {})
    assert t["Fs"]["determined"] is False and t["Fs"]["ci95"] is None
    assert "relative standard deviation" in t["Fs"]["reason"]
    np.testing.assert_allclose(t["Fc"]["ci95"], [13.0 * np.exp(-0.01), 13.0 * np.exp(0.01)])


def test_a_parameter_one_segment_holds_is_not_determined_and_says_so():
    """Fs with an infinite jackknife variance (one segment holds it) but a finite
    Gauss-Newton one: not determined, the reason naming the single segment."""
    s = 0.01 / Z95
    t = _table(np.diag([np.inf, s**2]), {}, cov_gn=np.diag([0.02**2, s**2]))
    assert t["Fs"]["determined"] is False and t["Fs"]["ci95"] is None
    assert "one segment of the logs alone holds" in t["Fs"]["reason"]
    assert t["Fc"]["determined"] is True
