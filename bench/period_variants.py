"""EXPERIMENT (bench only, not the library's code): "no work done twice under vmap".

``plant.substep`` integrates a substep in two segments, up to a predicted friction or stop
event and after it. Unbatched, ``lax.cond`` skips the second segment when there is no event;
under ``vmap`` the condition is per lane, so the cond becomes a select and EVERY lane pays for
both segments: a jvp of the right-hand side, 3 + 1 + 3 more evaluations and 4 ``phi``
evaluations per substep, where a lane without an event needs the jvp, 3 evaluations and 2.

The variant here is a modified COPY of that substep (``plant.py`` is untouched), restructured
so that each batch lane runs ONE pass of ETDRK4 stages per loop iteration, with its own step
length and masked mode switches:

- a lane at the start of a substep predicts its event as ``plant.substep`` does and steps to
  it (``t_event``) or over the whole substep (``h``); at an event it switches mode and stays
  in the substep with ``h - t_event`` left (``cont``), carrying the substep's frozen stiff part
  ``lam`` so that its next pass is exactly ``plant.substep``'s second segment;
- a lane in ``cont`` runs that remainder (no event prediction, as the second segment) and then
  the miss repair, as ``plant.substep`` does;
- the controller samples (and the summary statistics accumulate) when a lane starts a period.

Lanes drift apart in time (a lane with an event needs one pass more for that substep), so the
loop is a ``while_loop`` until every lane has done its periods: about ``n_periods`` plus the
largest event count of a lane, instead of ``n_periods`` passes each costing both segments.
Each device runs its own loop (``shard_map``), so one device's lanes do not wait for the
other's. Only ``Settings.n_sub == 1`` (the default) is written out here; only the summaries
(and, unbatched, the position at each period start, for the comparison) are recorded.

    .venv/bin/python -m bench.period_variants [--n 1024] [--repeats 5]

compares, in one process, interleaved: its summaries and trajectories against the current
plant (``pneuleg_jax.montecarlo``'s engine and ``closed_loop``), and batched rollouts/s of
both; prints them and writes ``bench/period_variants_results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path
from typing import NamedTuple

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from pneuleg_jax import (  # noqa: E402
    PAPER_GAINS,
    PAPER_SCENARIO,
    Params,
    Settings,
    etdrk4,  # noqa: E402
    mechanics,
    plant,
    valve,
)
from pneuleg_jax import montecarlo as mc  # noqa: E402
from pneuleg_jax.controller import energy_pd  # noqa: E402
from pneuleg_jax.flow import flow_law  # noqa: E402
from pneuleg_jax.summary import SETTLING_BAND  # noqa: E402

RESULTS = Path(__file__).with_name("period_variants_results.json")
DEFAULT = Settings()


class Lane(NamedTuple):
    y: plant.PlantState
    c: object  # controller state
    k: jax.Array  # periods finished (int32)
    cont: jax.Array  # bool: in the remainder of a split substep
    h_left: jax.Array  # time left in that substep [s]
    lam1: jax.Array  # the substep's frozen stiff part, chamber 1 [1/s]
    lam2: jax.Array  # chamber 2
    u1: jax.Array  # commands held over the period [V]
    u2: jax.Array
    over: jax.Array  # running max of direction * (z - zd) over period starts [m]
    last_out: jax.Array  # last period start outside the settling band (int32, -1: none)


def one_pass(L: Lane, p: Params, g, sc, st: Settings, law, ctrl, n: int, direction) -> Lane:
    """One pass of one lane (module docstring); a lane that has finished is returned as is."""
    h = g.Tc  # n_sub == 1: the substep is the period
    done = L.k >= n
    start = ~L.cont
    y = L.y
    x = y.x
    # Period start: sample, accumulate the summary, the controller's commands (held).
    z_m, p1_m, p2_m = plant.observe(y)
    (u1n, u2n), cn = ctrl.step(L.c, z_m, p1_m, p2_m)
    u1 = jnp.where(start, valve.saturate(u1n), L.u1)
    u2 = jnp.where(start, valve.saturate(u2n), L.u2)
    c = jax.tree.map(lambda a, b: jnp.where(start, a, b), cn, L.c)
    err = z_m - sc.zd
    over = jnp.where(start, jnp.maximum(L.over, direction * err), L.over)
    last_out = jnp.where(start & (jnp.abs(err) > SETTLING_BAND), L.k, L.last_out)

    def f(xx):
        return plant.rhs(xx, y.stuck, y.d, u1, u2, p, law, st)

    k1, lam = etdrk4.stiff_part(x, f)
    k2 = plant.curvature(f, x, k1, lam)  # the event prediction's, at this state
    lam = (None, None, jnp.where(start, lam[2], L.lam1), jnp.where(start, lam[3], L.lam2))
    lam = (*lam, None, None)
    # The event prediction of plant.substep (used only at a substep's start).
    F0 = mechanics.applied_force(x.p1, x.p2, p)
    dF, ddF = (k1.p2 - k1.p1) * p.A, (k2.p2 - k2.p1) * p.A
    t_break, d_break = mechanics.time_to_break(F0, dF, ddF, x.z, p)
    t_rest = mechanics.time_to_rest(x.v, k1.v, y.d)
    t_stop = mechanics.time_to_stop(x.z, x.v, k1.v, y.d, p)
    t_event = jnp.where(y.stuck, t_break, jnp.minimum(t_rest, t_stop))
    event = start & (t_event <= h)
    h_a = jnp.where(event, t_event, jnp.where(start, h, L.h_left))

    xa = etdrk4.etdrk4(x, k1, h_a, f, lam)  # the one pass of stages

    # The mode switch at the event (lanes with an event).
    hits_stop = ~y.stuck & (t_stop <= t_rest)
    stop_z = jnp.where(y.d > 0.0, p.s, 0.0)
    z_a = jnp.where(event & hits_stop, stop_z, xa.z)
    v_a = jnp.where(event & ~y.stuck, 0.0, xa.v)
    rest_stuck, rest_d = mechanics.at_rest_mode(
        mechanics.applied_force(xa.p1, xa.p2, p), z_a, y.d, p
    )
    stuck_a = jnp.where(event, jnp.where(y.stuck, False, hits_stop | rest_stuck), y.stuck)
    d_a = jnp.where(event, jnp.where(y.stuck, d_break, jnp.where(hits_stop, y.d, rest_d)), y.d)
    xa = xa._replace(z=z_a, v=v_a)

    # The end of a substep (no event, or the remainder done): repair a missed event.
    reversed_ = ~stuck_a & (d_a * xa.v < 0.0)
    past = (xa.z < 0.0) | (xa.z > p.s)
    z_b = jnp.clip(xa.z, 0.0, p.s)
    v_b = jnp.where(reversed_ | past, 0.0, xa.v)
    miss_stuck, miss_d = mechanics.at_rest_mode(
        mechanics.applied_force(xa.p1, xa.p2, p), z_b, d_a, p
    )
    stuck_b = jnp.where(past, True, jnp.where(reversed_, miss_stuck, stuck_a))
    d_b = jnp.where(reversed_ & ~past, miss_d, d_a)
    finish = ~event
    y_new = plant.PlantState(
        jax.tree.map(lambda a, b: jnp.where(finish, a, b), xa._replace(z=z_b, v=v_b), xa),
        jnp.where(finish, stuck_b, stuck_a),
        jnp.where(finish, d_b, d_a),
    )
    new = Lane(
        y_new,
        c,
        L.k + finish.astype(L.k.dtype),
        event,
        jnp.where(event, h - h_a, 0.0),
        lam[2],
        lam[3],
        u1,
        u2,
        over,
        last_out,
    )
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), L, new)


def _start(p, g, sc, st, dtype):
    ctrl = energy_pd(p, g, sc)
    zero = jnp.zeros((), dtype)
    y0 = mc._cast(plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p), dtype)
    L0 = Lane(y0, ctrl.init(), jnp.int32(0), jnp.bool_(False), zero, zero, zero, zero, zero,
              jnp.full((), -jnp.inf, dtype), jnp.int32(-1))  # fmt: skip
    return ctrl, L0


def _finish(L: Lane, g, sc, n: int, direction) -> dict:
    """The summaries of :func:`pneuleg_jax.summarize` from the accumulated ones and the final
    sample (period start ``n``)."""
    z, p1, p2 = plant.observe(L.y)
    err = z - sc.zd
    over = jnp.maximum(L.over, direction * err)
    last_out = jnp.where(jnp.abs(err) > SETTLING_BAND, n, L.last_out)
    settle = jnp.where(last_out + 1 < n + 1, (last_out + 1).astype(z.dtype) * g.Tc, jnp.inf)
    return {
        "overshoot_mm": jnp.maximum(over, 0.0) * 1e3,
        "final_error_mm": err * 1e3,
        "final_p1_error_MPa": (p1 - sc.p1d) * 1e-6,
        "final_p2_error_MPa": (p2 - sc.p2d) * 1e-6,
        "settling_time_s": settle,
    }


def batched(mesh, n: int, st: Settings, dtype=np.float64):
    """The variant's jitted, sharded batch: ``(base, g, sc, values) -> summaries``."""
    assert st.n_sub == 1, "the experiment writes out n_sub == 1 only"

    def per_device(base, g, sc, values):
        def lanes(v):
            p, g_, sc_ = mc._cast((base._replace(**v), g, sc), dtype)
            return p, g_, sc_

        def run(values):
            def init(v):
                p, g_, sc_ = lanes(v)
                return _start(p, g_, sc_, st, dtype)[1]

            L = jax.vmap(init)(values)
            direction = jnp.where(sc.zd >= sc.z0, 1.0, -1.0)

            def body(L):
                def lane(L, v):
                    p, g_, sc_ = lanes(v)
                    law = flow_law(p, st.flow, st.pr_lam)
                    ctrl = energy_pd(p, g_, sc_)
                    return one_pass(L, p, g_, sc_, st, law, ctrl, n, direction)

                return jax.vmap(lane)(L, values)

            L = jax.lax.while_loop(lambda L: jnp.any(L.k < n), body, L)

            def fin(L, v):
                _, g_, sc_ = lanes(v)
                return _finish(L, g_, sc_, n, direction)

            return jax.vmap(fin)(L, values)

        return run(values)

    f = jax.shard_map(
        per_device,
        mesh=mesh,
        in_specs=(P(), P(), P(), P("batch")),
        out_specs=P("batch"),
        check_vma=False,
    )
    batch = NamedSharding(mesh, P("batch"))
    repl = NamedSharding(mesh, P())
    return jax.jit(f, in_shardings=(repl, repl, repl, batch), out_shardings=batch)


def trajectory(p: Params, g, sc, n: int, st: Settings = DEFAULT) -> np.ndarray:
    """One lane, unbatched: the position at each period start ``0..n`` (for the comparison)."""

    @jax.jit
    def run(p, g, sc):
        dtype = jnp.result_type(float)
        ctrl, L = _start(p, g, sc, st, dtype)
        law = flow_law(p, st.flow, st.pr_lam)
        direction = jnp.where(sc.zd >= sc.z0, 1.0, -1.0)
        buf = jnp.zeros(n + 1, dtype)

        def body(carry):
            L, buf = carry
            buf = jnp.where(~L.cont & (L.k < n), buf.at[L.k].set(L.y.x.z), buf)
            return one_pass(L, p, g, sc, st, law, ctrl, n, direction), buf

        L, buf = jax.lax.while_loop(lambda c: c[0].k < n, body, (L, buf))
        return buf.at[n].set(L.y.x.z)

    return np.asarray(run(p, g, sc))


def _time(f) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(f())
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="EXPERIMENT: one pass per lane vs plant.substep")
    ap.add_argument("--n", type=int, default=1024, help="samples per batch (1024)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    base, g, sc, st = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()
    n_periods = 1000
    mesh = mc.device_mesh()
    values = mc.sample_values(jax.random.key(0), base, args.n, 0.2)
    dt = np.dtype(args.dtype)
    host = {k: v.astype(dt) for k, v in values.items()}
    batch = NamedSharding(mesh, P("batch"))
    dev_values = {k: jax.device_put(v, batch) for k, v in host.items()}

    current = mc._batched(mesh, n_periods, st, dt, engine="vmap")
    variant = batched(mesh, n_periods, st, dt)
    runs = {
        "current": lambda: current(base, g, sc, dev_values),
        "one_pass": lambda: variant(base, g, sc, dev_values),
    }
    compile_s = {k: _time(f) for k, f in runs.items()}
    res = {k: {m: np.asarray(v, np.float64) for m, v in f().items()} for k, f in runs.items()}
    diff = {
        m: float(np.max(np.abs(res["one_pass"][m] - res["current"][m])))
        for m in mc.METRICS
        if np.all(np.isfinite(res["current"][m]))
    }
    same = {m: bool(np.array_equal(res["one_pass"][m], res["current"][m])) for m in mc.METRICS}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, f in runs.items():
            times[k].append(_time(f))
    med = {k: statistics.median(v) for k, v in times.items()}
    rate = {k: args.n / v for k, v in med.items()}
    # Trajectories of single lanes against closed_loop (the accuracy tests' quantity).
    traj = {}
    if dt == np.float64:
        from pneuleg_jax import closed_loop

        for i in (0, 1, 2):
            p_i = base._replace(**{k: float(v[i]) for k, v in values.items()})
            z_var = trajectory(p_i, g, sc, n_periods)
            z_cur = np.asarray(closed_loop(p_i, g, sc, n_periods, st).z)
            traj[str(i)] = float(np.max(np.abs(z_var - z_cur)))
        z_var = trajectory(base, g, sc, n_periods)
        traj["nominal"] = float(
            np.max(np.abs(z_var - np.asarray(closed_loop(base, g, sc, 1000).z)))
        )
    out = {
        "what": "EXPERIMENT: one ETDRK4 pass per lane per iteration (bench/period_variants.py)"
        " against plant.substep's two segments, batched, same process, interleaved",
        "N": args.n,
        "dtype": args.dtype,
        "devices": len(mesh.devices.flat),
        "repeats": args.repeats,
        "median_s": med,
        "rollouts_per_s": rate,
        "speedup": rate["one_pass"] / rate["current"],
        "compile_s": compile_s,
        "summaries_bit_identical": same,
        "max_abs_summary_difference": diff,
        "max_abs_z_difference_m_single_lanes": traj,
        "times_s": times,
        "load_average": os.getloadavg(),
    }
    shown = ("rollouts_per_s", "speedup", "summaries_bit_identical", "max_abs_summary_difference")
    shown += ("max_abs_z_difference_m_single_lanes",)
    print(json.dumps({k: out[k] for k in shown}, indent=1))
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
