"""Monte Carlo of hopping: ``pneuleg montecarlo --hop HOP.json --samples N --spread X``.

The hop of ``HOP.json`` (HOPPING.md's defaults for ``{}``) from its release, on ``N`` plants with
the ``--vary`` fields (``Fc Fs Bv ps`` by default) drawn as the servo study draws them
(:func:`pneuleg_jax.montecarlo.sample_values`, the same ``--seed``, ``--spread`` and ``--dist``),
with the DSP's whole-period thrust: one ``vmap`` of :func:`pneuleg_jax.hopping.hop_rollout` per
chunk of samples, sharded over the devices, and the per-hop measures computed inside the same
compiled function (:func:`per_hop`, jnp, so no trajectory comes back to the host).

Per sample and hop ``k = 1..K`` (``K = --hops``; hop ``k`` runs from touchdown ``k`` to touchdown
``k + 1``, HOPPING.md): the foot's apex (:func:`tune.hop.hop_measure`, the same as
:func:`pneuleg_jax.hopping_measures.hop_table`), the air used, bottoming, and the flight's
errors ``z - z_f``, ``p1 - p1f``, ``p2 - p2f`` at the last sample before the foot meets the
ground. A sample **fails to reach a stable cycle** if it does not complete its ``K`` hops in the
horizon or its last two apexes differ by :data:`STABLE_MM` or more (the issue's "apex change
under 1 mm between the last hops").

Writes ``montecarlo_hop.json`` and ``montecarlo_hop.png`` (histograms).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from data import io
from pneuleg.commands.common import check_memory, flag_names, load_model
from pneuleg.commands.hop import HOP_GUESS_S, load_hop
from pneuleg_jax import montecarlo
from pneuleg_jax.hop_params import Body, Hop, HopShape
from pneuleg_jax.hopping import HopTrajectory, hop_rollout
from pneuleg_jax.params import Gains, Params, as_dict
from pneuleg_jax.settings import Settings
from tune.hop import hop_measure

STABLE_MM = 1.0
"""[mm] A sample's cycle is stable if its last two apexes differ by less than this."""

DEFAULT_HOPS = 6
"""Hops per sample by default: the default hop settles within five (docs/hopping.md)."""

MAX_CHUNK = 256
"""Samples per compiled batch at most: each keeps its whole trajectory inside the batch."""

BYTES_PER_SAMPLE_PERIOD = 400
"""Memory per sample and period inside a batch [bytes]: the trajectory's 20 columns of 8 bytes,
and as much again for the scan's buffers, rounded up."""

MEASURES = ("apex_foot_m", "air_g", "touchdown_z_error_mm", "touchdown_p1_error_MPa",
            "touchdown_p2_error_MPa", "bottomed")  # fmt: skip
"""The per-hop measures of :func:`per_hop` (each ``(K,)`` per sample)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The hopping study's options (``pneuleg montecarlo``'s hook)."""
    parser.add_argument(
        "--hop", metavar="F", help="hopping study of this hop.json ({} for HOPPING.md's defaults)"
    )
    parser.add_argument(
        "--hops", type=int, metavar="K", help=f"--hop: hops per sample ({DEFAULT_HOPS})"
    )


def per_hop(traj: HopTrajectory, hop: Hop, g, K: int) -> dict:
    """The measures of hops ``1..K`` of one trajectory (jnp, ``vmap``-able; module docstring):
    each of :data:`MEASURES` a ``(K,)`` array, NaN (``bottomed`` False) for a hop the horizon
    does not complete, and ``complete`` (``(K,)`` bool)."""
    c = traj.contact
    td = jnp.concatenate([c[:1], c[1:] & ~c[:-1]])
    n_td = jnp.cumsum(td)
    rows: dict = {k: [] for k in (*MEASURES, "complete")}
    for k in range(1, K + 1):
        m = hop_measure(traj, k, g)
        done = jnp.any(n_td == k + 1)
        i0 = jnp.argmax(n_td == k)
        i1 = jnp.argmax(n_td == k + 1)
        before = jnp.maximum(i1 - 1, 0)  # the last sample before the foot meets the ground
        nan = jnp.nan
        rows["apex_foot_m"].append(m.apex)
        rows["air_g"].append(m.air * 1e3)
        rows["touchdown_z_error_mm"].append(jnp.where(done, (traj.z[before] - hop.z_f) * 1e3, nan))
        for i, f in ((1, hop.p1f), (2, hop.p2f)):
            e = (getattr(traj, f"p{i}")[before] - f) * 1e-6
            rows[f"touchdown_p{i}_error_MPa"].append(jnp.where(done, e, nan))
        rows["bottomed"].append(done & (traj.bottoms[i1] > traj.bottoms[i0]))
        rows["complete"].append(done)
    return {k: jnp.stack(v) for k, v in rows.items()}


def _batch(base: Params, body: Body, g: Gains, hop: Hop, values: dict, *, shape: HopShape,
           n: int, st: Settings, K: int) -> dict:  # fmt: skip
    def one(vals):
        q = base._replace(**vals)
        return per_hop(hop_rollout(q, body, g, hop, shape, n, st, True), hop, q.g, K)

    return jax.vmap(one)(values)


class HopStudy(NamedTuple):
    """Per-sample hop measures (each ``(N, K)``), the times and the layout."""

    values: dict[str, np.ndarray]
    measures: dict[str, np.ndarray]
    compile_s: float
    run_s: float
    n_periods: int
    n_devices: int
    chunk: int


def horizon(hop: Hop, p: Params, Tc: float, K: int) -> int:
    """Periods for the drop and ``K`` hops with one hop's guess to spare (as ``pneuleg hop``)."""
    t_drop = math.sqrt(2.0 * hop.h0 / p.g) if p.g > 0 else 1.0
    return int(math.ceil((t_drop + (K + 1) * HOP_GUESS_S) / Tc))


def run_hop_values(p: Params, body: Body, g: Gains, hop: Hop, shape: HopShape, values: dict,
                   K: int, st: Settings, chunk: int = MAX_CHUNK,
                   n_periods: int | None = None) -> HopStudy:  # fmt: skip
    """The hop on the plants ``p`` with ``values`` (field -> ``(N,)``) replaced, in chunks of
    ``chunk`` samples (rounded to the device count; the last padded) sharded over every device;
    compiled once ahead of time, so ``run_s`` is the rollouts' own time."""
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in values.items()}
    N = len(next(iter(arrays.values())))
    n = horizon(hop, p, float(g.Tc), K) if n_periods is None else n_periods
    mesh = montecarlo.device_mesh()
    n_dev = mesh.devices.size
    chunk = -(-int(min(chunk, MAX_CHUNK, N)) // n_dev) * n_dev
    check_memory(f"a batch of {chunk} hopping samples x {n} periods",
                 chunk * n * BYTES_PER_SAMPLE_PERIOD)  # fmt: skip
    n_chunks = -(-N // chunk)
    pad = n_chunks * chunk - N
    padded = {k: np.concatenate([a, np.repeat(a[-1:], pad)]) for k, a in arrays.items()}
    batch = NamedSharding(mesh, P("batch"))
    parts = [{k: jax.device_put(a[i * chunk : (i + 1) * chunk], batch) for k, a in padded.items()}
             for i in range(n_chunks)]  # fmt: skip
    fn = jax.jit(partial(_batch, shape=shape, n=n, st=st, K=K))
    t0 = time.perf_counter()
    compiled = fn.lower(p, body, g, hop, parts[0]).compile()
    t1 = time.perf_counter()
    outs = [compiled(p, body, g, hop, part) for part in parts]
    got = {k: np.concatenate([np.asarray(o[k]) for o in outs])[:N] for k in outs[0]}
    t2 = time.perf_counter()
    return HopStudy(arrays, got, t1 - t0, t2 - t1, n, n_dev, chunk)


def summary(study: HopStudy) -> dict:
    """The study's verdicts and distributions (``montecarlo_hop.json``'s numbers)."""
    m = study.measures
    apex = m["apex_foot_m"]
    complete = np.all(m["complete"], axis=1)
    change_mm = (apex[:, -1] - apex[:, -2]) * 1e3 if apex.shape[1] >= 2 else np.full(len(apex), 0.0)
    stable = complete & (np.abs(change_mm) < STABLE_MM)
    N = len(apex)
    later = slice(1, None) if apex.shape[1] >= 2 else slice(None)  # from the second hop on
    per_sample = {
        "apex_foot_m": apex[:, -1],
        "apex_change_mm": change_mm,
        "air_g": m["air_g"][:, -1],
        **{f"{k}": m[k][:, -1] for k in MEASURES if k.startswith("touchdown")},
        **{f"max_abs_{k}": np.max(np.abs(m[k][:, later]), axis=1)
           for k in MEASURES if k.startswith("touchdown")},
    }  # fmt: skip
    return {
        "n_incomplete": int(np.sum(~complete)),
        "n_unstable": int(np.sum(~stable)),
        "fraction_unstable": float(np.sum(~stable) / N),
        "n_bottomed": int(np.sum(np.any(m["bottomed"], axis=1))),
        "n_apex_change_at_least_mm": {
            f"{t:g}": int(np.sum(~complete | ~(np.abs(change_mm) < t)))
            for t in (0.5, 1.0, 2.0, 5.0)
        },  # fmt: skip
        "metrics_last_hop": {
            k: montecarlo.metric_stats(v[complete]) for k, v in per_sample.items()
        },  # fmt: skip
        "_per_sample": per_sample,
        "_stable": stable,
    }


def run(args: argparse.Namespace) -> int:
    """``pneuleg montecarlo --hop F``: the study, its JSON and its histograms."""
    ignored = {"--scenario": args.scenario, "--worst": None if args.worst == 3 else args.worst,
               "--t-final": None if args.t_final == 1.0 else args.t_final}  # fmt: skip
    for flag, value in ignored.items():
        if value is not None:
            raise ValueError(f"{flag}: has no effect with --hop (the horizon follows --hops)")
    servo_only = {"--processes": args.processes != 1, "--coordinator": args.coordinator,
                  "--num-processes": args.num_processes, "--process-id": args.process_id,
                  "--resume": args.resume, "--dtype": args.dtype != "float64"}  # fmt: skip
    for flag, given in servo_only.items():
        if given:
            raise ValueError(f"{flag}: not offered for the hopping study (--hop) yet")
    K = DEFAULT_HOPS if args.hops is None else args.hops
    if not 2 <= K <= 100:
        raise ValueError(f"--hops {K}: must be in 2..100 (the stability test needs two hops)")
    p, g, _, st = load_model(args, scenario=False)
    body, hop, shape = load_hop(args, p)
    chunk = MAX_CHUNK if args.chunk is None else args.chunk  # --chunk unset: the largest batch
    flags = {"samples": "--samples", "spread": "--spread", "chunk": "--chunk", "vary": "--vary"}
    with flag_names(flags):
        vary = montecarlo.parse_vary(args.vary)
        montecarlo.validate(p, args.samples, args.spread, vary, chunk)
    values = montecarlo.sample_values(jax.random.key(args.seed), p, args.samples, args.spread,
                                      vary, args.dist)  # fmt: skip
    out = io.prepare_out(args.out)
    study = run_hop_values(p, body, g, hop, shape, values, K, st, chunk)
    s = summary(study)
    rate = args.samples / study.run_s
    result = {
        "N": args.samples, "seed": args.seed, "spread": args.spread, "dist": args.dist,
        "varied": list(vary),
        "varied_parameters": {name: {"nominal": float(getattr(p, name)),
                                     "sampled_min": float(np.min(values[name])),
                                     "sampled_max": float(np.max(values[name]))}
                              for name in vary},
        "n_hops": K,
        "stable_rule": f"all {K} hops completed and |apex_K - apex_(K-1)| < {STABLE_MM:g} mm",
        **{k: v for k, v in s.items() if not k.startswith("_")},
        "touchdown_errors_at": "the last sample before the foot meets the ground",
        "whole_periods": True, "n_periods": study.n_periods,
        "samples_per_s": rate, "compile_s": study.compile_s, "run_s": study.run_s,
        "n_devices": study.n_devices, "chunk": study.chunk,
        "settings": {"flow": st.flow, "n_sub": st.n_sub, "pr_lam": st.pr_lam},
        "params": as_dict(p), "body": dict(body._asdict()),
        "hop": {**hop._asdict(), **shape._asdict()}, "gains": as_dict(g),
    }  # fmt: skip
    io.write_json(out / "montecarlo_hop.json", result)
    title = (f"hopping, {args.samples} samples, {args.dist} +-{args.spread * 100:g} % on"
             f" {', '.join(vary)}, hop {K}")  # fmt: skip
    histogram_figure(out / "montecarlo_hop.png", s["_per_sample"], s["_stable"], title)
    a = result["metrics_last_hop"]["apex_foot_m"]
    print(
        f"{args.samples} hopping samples: {s['n_unstable']} not stable ({s['n_incomplete']} did"
        f" not complete {K} hops), apex at hop {K} {a['min'] * 1e3:.1f}..{a['max'] * 1e3:.1f} mm;"
        f" {rate:.1f} samples/s after {study.compile_s:.0f} s compiling -> {out}"
    )
    if s["n_unstable"] and not getattr(args, "quiet", False):
        sys.stderr.write(f"pneuleg montecarlo: {s['n_unstable']} sample(s) without a stable"
                         " cycle (montecarlo_hop.json)\n")  # fmt: skip
    return 0


UNITS = {"apex_foot_m": ("apex of the last hop [mm]", 1e3),
         "apex_change_mm": ("apex change, last two hops [mm]", 1.0),
         "air_g": ("air, last hop [g]", 1.0),
         "touchdown_z_error_mm": ("z - z_f before touchdown [mm]", 1.0),
         "touchdown_p1_error_MPa": ("p1 - p1f before touchdown [kPa]", 1e3),
         "touchdown_p2_error_MPa": ("p2 - p2f before touchdown [kPa]", 1e3)}  # fmt: skip


def histogram_figure(path, per_sample: dict, stable: np.ndarray, title: str) -> None:
    """Histograms of the last hop's measures, the stable samples and the others stacked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (key, (label, scale)) in zip(axes.flat, UNITS.items(), strict=True):
        x = per_sample[key] * scale
        groups = [x[stable & np.isfinite(x)], x[~stable & np.isfinite(x)]]
        if any(gr.size for gr in groups):
            ax.hist(groups, bins=30, stacked=True, label=["stable", "not stable"],
                    color=["C0", "C3"])  # fmt: skip
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes.flat[0].set_ylabel("samples")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
