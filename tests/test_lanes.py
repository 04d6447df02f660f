"""One integration pass at a time (plant.hybrid_pass, loop.run_lanes): passes until a substep is
done equal the substep bit for bit (clamped and hopping mechanics), the lane engine's Monte Carlo
summaries equal the vmapped engine's, and it runs under jit/vmap and in float32."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings, hopping, loop, plant
from pneuleg_jax import montecarlo as mc
from pneuleg_jax.controller import Controller, energy_pd
from pneuleg_jax.etdrk4 import stiff_part
from pneuleg_jax.flow import flow_law
from pneuleg_jax.hop_controller import hop_controller, touchdown_switch
from pneuleg_jax.hop_params import Body, hop_from_dict
from pneuleg_jax.hopping_plant import hop_mechanics
from pneuleg_jax.params import Gains

P = Params()
ST = Settings(n_sub=1)


def by_passes(y, u1, u2, h, mech):
    """:func:`plant.hybrid_substep` as passes: one, and a second where the first split it."""
    y1, pend, done1 = plant.hybrid_pass(y, plant.no_pending(y.x), u1, u2, h, mech)
    y2, _, done2 = plant.hybrid_pass(y1, pend, u1, u2, h, mech)
    return jax.tree.map(lambda a, b: jnp.where(done1, a, b), y1, y2), done1, done2


def assert_trees_equal(a, b):
    for la, lb in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))


def random_states(n: int, seed: int = 0) -> tuple:
    """Clamped states of every kind: stuck and sliding either way, on and near the stops,
    chambers from the atmosphere to the supply, spools and commands anywhere."""
    r = np.random.default_rng(seed)
    z = r.uniform(0.0, P.s, n)
    z[: n // 8] = 0.0
    z[n // 8 : n // 4] = P.s
    z[n // 4 : n // 3] = r.choice([1e-5, P.s - 1e-5], n // 3 - n // 4)
    v = r.normal(0.0, 0.3, n)
    stuck = r.random(n) < 0.4
    v[stuck] = 0.0
    d = np.where(r.random(n) < 0.5, 1.0, -1.0)
    d[~stuck] = np.sign(v[~stuck])
    x = plant.Continuous(
        jnp.asarray(z),
        jnp.asarray(v),
        jnp.asarray(r.uniform(1.1e5, P.ps + 1e5, n)),
        jnp.asarray(r.uniform(1.1e5, P.ps + 1e5, n)),
        jnp.asarray(r.uniform(-1e-3, 1e-3, n)),
        jnp.asarray(r.uniform(-1e-3, 1e-3, n)),
    )
    y = plant.PlantState(x, jnp.asarray(stuck), jnp.asarray(d))
    return y, jnp.asarray(r.uniform(-3.0, 3.0, n)), jnp.asarray(r.uniform(-3.0, 3.0, n))


def test_passes_equal_the_clamped_substep_bit_for_bit():
    y, u1, u2 = random_states(512)
    mech = plant.clamped_mechanics(P, flow_law(P, ST.flow, ST.pr_lam), ST)
    h = PAPER_GAINS.Tc

    @jax.jit
    def both(y, u1, u2):
        sub = jax.vmap(lambda y, a, b: plant.hybrid_substep(y, a, b, h, mech))(y, u1, u2)

        def predict(y, a, b):
            f = mech.field(y, a, b)
            k1, lam = stiff_part(y.x, f)
            return mech.predict(y, k1, plant.curvature(f, y.x, k1, lam))

        t_event, info = jax.vmap(predict)(y, u1, u2)
        return sub, jax.vmap(lambda y, a, b: by_passes(y, a, b, h, mech))(y, u1, u2), info

    sub, (got, done1, done2), ev = both(y, u1, u2)
    assert_trees_equal(got, sub)
    split = ~np.asarray(done1)
    assert np.all(np.asarray(done2)[split])  # no substep needs a third pass
    stuck = np.asarray(y.stuck)
    # Every kind of event is among the split substeps: break-aways, rests, stops.
    assert np.any(split & stuck)
    assert np.any(split & ~stuck & (np.asarray(ev.t_rest) < np.asarray(ev.t_stop)))
    assert np.any(split & ~stuck & (np.asarray(ev.t_stop) <= np.asarray(ev.t_rest)))
    assert 0.05 < split.mean() < 0.95
    # Unbatched, where the substep's cond really skips the second segment.
    one = jax.jit(
        lambda y, a, b: (plant.hybrid_substep(y, a, b, h, mech), by_passes(y, a, b, h, mech)[0])
    )
    for i in [int(np.flatnonzero(split)[0]), int(np.flatnonzero(~split)[0])]:
        yi = jax.tree.map(lambda a, i=i: a[i], y)
        s_i, p_i = one(yi, u1[i], u2[i])
        assert_trees_equal(p_i, s_i)


def test_passes_equal_the_hopping_substep_bit_for_bit():
    body, g = Body(), Gains()
    hop, shape = hop_from_dict({}, P)
    n = 300  # release, the fall, touchdown, stance, thrust and lift-off
    rig = hopping.hopping_rig(P, body, hop, g.Tc, ST)
    res = loop.run(
        rig,
        hop_controller(P, g, hop, shape, whole_periods=True, emit_phase=True),
        n,
        sensor=touchdown_switch(hop, shape),
        record=lambda y, u, measured: (y, u[0], u[1]),
    )
    ys, u1, u2 = jax.tree.map(lambda a: a[:-1], res.rows)
    mech = hop_mechanics((P, body), flow_law(P, ST.flow, ST.pr_lam), ST)
    h = g.Tc

    @jax.jit
    def both(y, u1, u2):
        u1, u2 = jax.numpy.clip(u1, -10.0, 10.0), jax.numpy.clip(u2, -10.0, 10.0)
        sub = jax.vmap(lambda y, a, b: plant.hybrid_substep(y, a, b, h, mech))(y, u1, u2)
        return sub, jax.vmap(lambda y, a, b: by_passes(y, a, b, h, mech))(y, u1, u2)

    sub, (got, done1, done2) = both(ys, u1, u2)
    assert_trees_equal(got, sub)
    assert np.all(np.asarray(done2)[~np.asarray(done1)])
    contact = np.asarray(ys.contact)
    assert contact.any() and (~contact).any()  # both phases
    assert np.any(np.diff(contact.astype(int)) != 0)  # and the ground events between them
    assert np.any(~np.asarray(done1))  # split substeps


def summaries(engine: str, values: dict, n_periods: int, st: Settings) -> dict:
    fn = mc._batched(mc.device_mesh(), n_periods, st, engine=engine)
    out = fn(P, PAPER_GAINS, PAPER_SCENARIO, {k: jnp.asarray(v) for k, v in values.items()})
    return {m: np.asarray(out[m]) for m in mc.METRICS}


@pytest.mark.parametrize("n_sub", [1, 2])
def test_lane_engine_summaries_equal_the_vmapped_engines(n_sub):
    """16 samples at +-40 %: stick-slip, lanes stuck off the target, a wide spread of events."""
    values = mc.sample_values(jax.random.key(3), P, 16, 0.4)
    st = Settings(n_sub=n_sub)
    n_periods = 250
    lanes, vmapped = (
        summaries("lanes", values, n_periods, st),
        summaries("vmap", values, n_periods, st),
    )
    for m in mc.METRICS:
        if n_sub == 1:  # the default: bit for bit
            np.testing.assert_array_equal(lanes[m], vmapped[m], err_msg=m)
        else:  # XLA fuses two substeps per period differently: last-digit differences
            np.testing.assert_allclose(lanes[m], vmapped[m], rtol=1e-11, atol=1e-13, err_msg=m)
    # The batch is a hard one: some lanes end stuck outside the settling band, some settle.
    assert np.any(np.isinf(lanes["settling_time_s"]))
    assert np.any(np.isfinite(lanes["settling_time_s"]))
    assert np.any(lanes["overshoot_mm"] > mc.OVERSHOOT_THRESHOLD_MM)


def up_then_down(n_up: int) -> Controller:
    """A program: full supply under the piston for ``n_up`` periods, then above it."""

    def step(c, *measured):
        up = c < n_up
        return (jnp.where(up, 0.0, 10.0), jnp.where(up, 10.0, 0.0)), c + 1

    return Controller(lambda: jnp.int32(0), step)


def test_run_lanes_folds_run_s_rows_exactly_and_goes_through_vmap():
    """The accumulator sees :func:`loop.run`'s samples: the positions and commands it folds
    equal the rows of the scan, lane by lane under vmap (lanes apart in time), into the stops."""
    n = 260
    values = mc.sample_values(jax.random.key(5), P, 4, 0.4)
    sc = PAPER_SCENARIO

    def rig(p, passes):
        zero = jnp.zeros(())
        y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p)
        return (plant.clamped_passes if passes else plant.clamped_rig)(y0, PAPER_GAINS.Tc, p, ST)

    def one(v):
        p = P._replace(**v)
        ctrl = up_then_down(110)
        rows = loop.run(rig(p, False), ctrl, n, record=lambda y, u, m: (y.x.z, u[0])).rows

        def acc(a, k, y, u, m):
            return a[0].at[k].set(y.x.z), a[1].at[k].set(u[0]), a[2] + 1

        folded, lane = loop.run_lanes(
            rig(p, True), ctrl, n, acc, (jnp.zeros(n + 1), jnp.zeros(n + 1), jnp.int32(0))
        )
        return rows, folded, lane.k

    rows, folded, k = jax.jit(jax.vmap(one))({k: jnp.asarray(v) for k, v in values.items()})
    np.testing.assert_array_equal(np.asarray(folded[0]), np.asarray(rows[0]))
    np.testing.assert_array_equal(np.asarray(folded[1]), np.asarray(rows[1]))
    assert np.all(np.asarray(folded[2]) == n + 1)  # one sample per period start, and the end
    assert np.all(np.asarray(k) == n)
    z = np.asarray(rows[0])
    assert np.all(np.any(z == P.s, axis=1)) and np.all(np.any(z == 0.0, axis=1))  # both stops


def test_run_lanes_runs_in_float32():
    """A float32 plant, gains and state stay float32 through the loop (the carry's types)."""

    def f32(tree):
        def one(a):
            a = jnp.asarray(a)
            return a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a

        return jax.tree.map(one, tree)

    p, g, sc = f32((P, PAPER_GAINS, PAPER_SCENARIO))
    zero = jnp.zeros((), jnp.float32)
    y0 = f32(plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p))
    n = 150

    @jax.jit
    def run(p, g, sc, y0):
        def acc(a, k, y, u, m):
            return a.at[k].set(y.x.z)

        return loop.run_lanes(
            plant.clamped_passes(y0, g.Tc, p, ST),
            energy_pd(p, g, sc),
            n,
            acc,
            jnp.zeros(n + 1, jnp.float32),
        )

    z, lane = run(p, g, sc, y0)
    assert z.dtype == jnp.float32 and lane.y.x.p1.dtype == jnp.float32
    z64 = np.asarray(
        loop.run(
            plant.clamped_rig(
                plant.initial_state(
                    PAPER_SCENARIO.z0, PAPER_SCENARIO.p10, PAPER_SCENARIO.p20, 0.0, 0.0, P
                ),
                PAPER_GAINS.Tc,
                P,
                ST,
            ),
            energy_pd(P, PAPER_GAINS, PAPER_SCENARIO),
            n,
            record=lambda y, u, m: y.x.z,
        ).rows
    )
    assert np.max(np.abs(np.asarray(z, np.float64) - z64)) < 1e-3  # float32's error, not a bug's


def test_identification_segments_replayed_by_passes_read_what_the_scan_of_periods_reads():
    """The identification's segments (identify.model.simulate_segment, the recorded voltages
    replayed by loop.run_lanes) read, at each period's start, what the plain scan of
    plant.period (rollout.open_loop) reads from the same start: segments of a bundled
    closed-loop step, their pistons sticking, breaking away and moving, under vmap. To rounding,
    not to the bit: the two are different XLA programs, fused differently (measured: a pressure
    1 ulp apart here and there)."""
    from pathlib import Path

    from data.logs import read_log
    from identify import core
    from identify.model import _SEG_AXES, _arrays, _spool_after, simulate_segment
    from pneuleg_jax import open_loop

    log = read_log(str(Path(__file__).resolve().parents[1] / "data/logs/step_up_large.csv"))
    segs = core.make_segments([log], 50)
    cfg = core.Config()
    w = jnp.asarray(core.w_of(core.initial_values(P, cfg.free), cfg.free))
    p, du1, du2 = core.model_of(w, P, cfg.free)
    at_rest = np.flatnonzero(np.asarray(segs.rest))  # open_loop starts at rest
    sub = jax.tree.map(lambda a: a[at_rest], _arrays(segs))

    def by_passes(seg):
        return simulate_segment(w, jnp.zeros(6), seg, P, cfg)

    def by_scan(seg):
        xv1, xv2 = (
            _spool_after(u - du, p, cfg) for u, du in ((seg.u1_pre, du1), (seg.u2_pre, du2))
        )
        z0 = jnp.clip(seg.z[0], 0.0, p.s)
        tr = open_loop(p, seg.u1 - du1, seg.u2 - du2, cfg.Tc, z0, seg.p1[0], seg.p2[0],
                       cfg.st, xv1, xv2)  # fmt: skip
        return tr.z, tr.p1, tr.p2

    got = jax.jit(jax.vmap(by_passes, (_SEG_AXES,)))(sub)
    want = jax.jit(jax.vmap(by_scan, (_SEG_AXES,)))(sub)
    for a, b, atol in zip(got, want, (1e-15, 1e-9, 1e-9), strict=True):  # m, Pa, Pa
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=atol)
    z = np.asarray(got[0])
    moved = np.ptp(z, axis=1) > 1e-4
    assert 0 < moved.sum() < len(z)  # pistons at rest and moving among them
