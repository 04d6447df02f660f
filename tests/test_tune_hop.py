"""tune.hop: the hop tuning's problem and solver on a surrogate hop whose optimum is known.

The surrogate (smooth, analytic) stands in for the hybrid rollout so that the problem's
pieces (scaling, constraint rows, robust samples, the solver's best feasible iterate) are
tested against a closed-form answer; the rollout-driven tuning is tested where the rollout is.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from pneuleg_jax.hop_params import Body, Hop, hop_from_dict
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.hopping_measures import hop_table
from pneuleg_jax.params import PAPER_GAINS, Params
from tune import hop as th

P = Params()
TARGET = 0.15


def surrogate(z_slope=0.2, ps_gain=1.0):
    """apex = 0.2 (a_T T_T / 30 ms)^0.8 (1 + ps_gain (ps/ps0 - 1)); air = T_T (a_T^2 + 0.02 /
    ... ) so that at a fixed impulse a_T T_T the air a_T C + 0.02 C / a_T is least at
    a_T = sqrt(0.02); z_max = 0.2 + z_slope T_T."""

    def measure(hop: Hop, p: Params) -> th.HopMeasure:
        c = hop.a_T * hop.T_T
        apex = 0.2 * (c / 0.03) ** 0.8 * (1.0 + ps_gain * (p.ps / 0.52e6 - 1.0))
        air = hop.a_T * c + 0.02 * hop.T_T
        return th.HopMeasure(apex, air, 0.2 + z_slope * hop.T_T)

    return measure


C_TARGET = 0.03 * 0.75**1.25  # the impulse a_T T_T that reaches 0.15 m nominally


def test_nominal_tuning_finds_the_least_air_on_the_target():
    out = th.tune_hop(surrogate(), Hop(), P, TARGET)
    assert out.feasible
    assert abs(out.tuned.apex[0] - TARGET) <= 10 * th.APEX_TOL
    assert out.hop.a_T == pytest.approx(np.sqrt(0.02), abs=2e-3)
    assert out.hop.a_T * out.hop.T_T == pytest.approx(C_TARGET, rel=1e-3)
    assert out.tuned.air[0] < out.start.air[0]
    assert out.evaluations <= 80


def test_least_air_at_full_amplitude():
    """When the air only falls with a_T (air = T_T), the end a_T = 1 is the optimum."""

    def m(hop, p):
        base = surrogate()(hop, p)
        return base._replace(air=hop.T_T)

    out = th.tune_hop(m, Hop(a_T=0.5), P, TARGET)
    assert out.feasible and out.hop.a_T == 1.0
    assert out.hop.T_T == pytest.approx(C_TARGET, rel=1e-3)


def test_bottoming_constraint_binds():
    """With z_max = 0.2 + 0.5 T_T the least-air point (T_T 0.149 s) bottoms out; the stroke
    margin (s - 5 mm) caps T_T at 0.09 s, so a_T rises to C / 0.09."""
    out = th.tune_hop(surrogate(z_slope=0.5), Hop(), P, TARGET)
    assert out.feasible
    assert out.tuned.z_max[0] <= P.s - 0.005
    assert out.hop.a_T == pytest.approx(C_TARGET / 0.09, abs=2e-3)
    assert out.hop.T_T == pytest.approx(0.09, rel=0.01)


def test_plant_samples_spread():
    s = th.plant_samples(P, 500, 7)
    for name in th.VARY:
        r = np.asarray(getattr(s, name)) / getattr(P, name)
        assert r.min() >= 0.8 and r.max() <= 1.2 and r.max() - r.min() > 0.35
    assert np.all(np.asarray(s.m) == P.m)


def test_robust_tuning_holds_on_fresh_samples():
    """Apex 10 % sensitive to ps (+-2 % over the spread): the robust hop keeps every training
    sample within 4 % and 200 fresh ones within 5 %; the nominal one need not."""
    m = surrogate(ps_gain=0.1)
    train = th.plant_samples(P, 16, 1)
    out = th.tune_hop(m, Hop(), P, TARGET, samples=train)
    assert out.feasible and abs(np.mean(out.tuned.apex) - TARGET) <= 10 * th.APEX_TOL
    assert np.max(np.abs(out.tuned.apex / TARGET - 1.0)) <= 0.04 + 1e-6
    fresh = th.batched(m, th.plant_samples(P, 200, 99), P)(out.hop)
    assert np.max(np.abs(np.asarray(fresh.apex) / TARGET - 1.0)) <= 0.05


def test_bad_target_is_refused():
    with pytest.raises(ValueError, match="target"):
        th.tune_hop(surrogate(), Hop(), P, -0.1)


# --- on the hybrid rollout --------------------------------------------------------------------
@pytest.fixture(scope="module")
def drop():
    hop, shape = hop_from_dict({}, P)
    return hop, shape, hop_rollout(P, Body(), PAPER_GAINS, hop, shape, 1300)


def test_hop_measure_is_the_hop_table_traceably(drop):
    """Under jit, hop k's apex and air equal pneuleg_jax.hopping_measures' table (numpy, exact
    event times); z_max is stance k's highest z; a hop the horizon does not close is NaN."""
    hop, _, traj = drop
    rows = hop_table(traj, hop, P.g)
    for k in (1, 2):
        m = jax.jit(th.hop_measure, static_argnums=(1, 2))(traj, k, P.g)
        assert float(m.apex) == pytest.approx(rows[k - 1]["apex_foot_m"], abs=1e-12)
        assert float(m.air) * 1e3 == pytest.approx(rows[k - 1]["air_g"], rel=1e-12)
        c = np.asarray(traj.contact)
        n_td = np.cumsum(np.diff(c.astype(int), prepend=0) == 1)
        assert float(m.z_max) == np.max(np.asarray(traj.z)[c & (n_td == k)])
    assert np.isnan(float(th.hop_measure(traj, 3, P.g).apex))


@pytest.mark.slow
def test_tuned_hop_reaches_its_target_with_less_air():
    """Nominal tuning of a_T, T_T and p1f for a 0.20 m apex on the hybrid rollout; re-measured
    with the DSP's whole periods from the 5 cm drop, hops 3..7 are within 2 mm of the target and
    use less air than the untuned default (a_T 1, p1f 0.25 MPa) with only T_T brought on target.
    Measured (this machine, `tune_hop(..., free=("a_T", "p1f"), max_evals=40)`): apexes 200.4
    to 202.0 mm, 0.505 g of air a hop against 0.598 g (default, 198.0 mm)."""
    hop, shape = hop_from_dict({}, P)
    target = 0.20
    out = th.tune_hop(th.cycle_measure(Body(), PAPER_GAINS, shape, target), hop, P, target,
                      free=("a_T", "p1f"), max_evals=40)  # fmt: skip
    assert out.feasible
    untuned = hop._replace(T_T=out.on_target_start.T)
    air = {}
    for name, h in (("tuned", Hop(**out.hop._asdict())), ("untuned", untuned)):
        rows = hop_table(hop_rollout(P, Body(), PAPER_GAINS, h, shape, 4000, whole_periods=True),
                         h, P.g)[2:7]  # fmt: skip
        air[name] = np.mean([r["air_g"] for r in rows])
        if name == "tuned":
            assert all(abs(r["apex_foot_m"] - target) <= 0.002 for r in rows)
            assert not any(r["bottomed"] for r in rows)
    assert air["tuned"] < air["untuned"]
