"""Monte Carlo fluctuation studies: sampled plants, batched closed-loop rollouts, statistics.

The numerical core of ``pneuleg montecarlo`` (no matplotlib here). The design:

- **Sampling** (:mod:`pneuleg_jax.sampling`): which fields vary, drawn how, from which key.
- **Batching.** One rollout is :func:`~pneuleg_jax.closed_loop` followed by
  :func:`~pneuleg_jax.summarize`; ``jax.vmap`` maps it over the varied leaves (a dict of ``(n,)``
  arrays) while the base plant, gains and scenario stay unbatched arguments (never constants baked
  into the compiled function, so a new base plant does not recompile). By default (:data:`ENGINE`)
  the same loop runs one integration pass per lane at a time (:func:`_one_lanes`, bit for bit
  the same summaries), so a lane without an event does not pay for the event's second segment.
  Samples run in chunks of a fixed size (the last chunk padded), so memory is bounded by the
  chunk, not by ``N``, and one compilation serves every chunk.
- **Sharding.** A chunk is laid out over a one-axis :class:`jax.sharding.Mesh` of every device
  JAX sees (``NamedSharding`` with ``PartitionSpec("batch")``); the chunk size is rounded up to a
  multiple of the device count. With two CPU devices (the ``pneuleg`` console script makes one
  per core, :func:`pneuleg.cli.use_every_core`) the two cores each run half a chunk; on a
  GPU the chunk runs there; under ``jax.distributed`` the mesh spans every host's devices (each
  process draws the same samples from the same seed, feeds its own shards, and the summaries
  are gathered to every process).
- **Statistics** (:mod:`pneuleg_jax.study`): the finished :class:`Study` and what is reported.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from . import loop, plant
from .controller import energy_pd
from .params import Gains, Params, Scenario
from .rollout import Trajectory
from .sampling import (
    DEFAULT_VARY,
    DISTRIBUTIONS,
    Distribution,
    grid_values,
    parse_vary,
    sample_values,
    validate,
)
from .settings import DEFAULT_SETTINGS, Settings
from .study import (
    METRICS,
    OVERSHOOT_THRESHOLD_MM,
    Study,
    metric_stats,
    percentile,
    sample_params,
    statistics,
    worst_indices,
)
from .summary import SETTLING_BAND, summarize

__all__ = [  # the study's whole API in one place: sampling and statistics are re-exported
    "DEFAULT_CHUNK",
    "DEFAULT_VARY",
    "DISTRIBUTIONS",
    "ENGINE",
    "ENGINES",
    "METRICS",
    "OVERSHOOT_THRESHOLD_MM",
    "Distribution",
    "Study",
    "chunk_layout",
    "default_chunk",
    "device_mesh",
    "grid_values",
    "metric_stats",
    "parse_vary",
    "percentile",
    "run_study",
    "run_values",
    "sample_params",
    "sample_values",
    "statistics",
    "validate",
    "worst_indices",
]

DEFAULT_CHUNK = 1024
"""Samples per compiled batch; a chunk keeps ``(periods + 1)`` positions per sample."""

LANES_PER_DEVICE = 2048
"""Lanes each device runs per chunk by default. Measured (``python -m bench.montecarlo_bench``,
the 2-core EPYC, two devices, 512-bit vectors, 1 s rollouts, float64): 5872 / 6814 / 7189 /
7374 rollouts/s at 512 / 1024 / 2048 / 4096 lanes a device (``pneuleg montecarlo`` itself at
2048: 6730/s, ``python -m bench.montecarlo_cli``). 2048 takes nearly all of it with a few MB
of state a device (only the summaries' accumulators are kept per lane) and a chunk's progress
about every half second."""


def default_chunk(n_devices: int = 1) -> int:
    """Samples per batch for ``n_devices`` devices: :data:`LANES_PER_DEVICE` each."""
    return LANES_PER_DEVICE * max(1, n_devices)


Progress = Callable[[int, int, float], None]
"""``progress(done, total, elapsed_s)``, called after each chunk."""


# --------------------------------------------------------------------------------------------
# Batched, sharded rollouts


def _cast(tree, dtype):
    """Every float leaf of ``tree`` as ``dtype`` (Python floats included; bools kept)."""

    def one(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(one, tree)


class _Seen(NamedTuple):
    """What :func:`summarize` reads of a trajectory: times, positions, final gauge pressures."""

    t: jax.Array
    z: jax.Array
    p1: jax.Array
    p2: jax.Array


def _one(base: Params, g: Gains, sc: Scenario, values: dict, n_periods: int, st: Settings, dtype):
    """Summary of one closed-loop rollout of ``base`` with the fields in ``values`` replaced,
    computed in ``dtype``.

    The loop of :func:`~pneuleg_jax.closed_loop` (:func:`pneuleg_jax.loop.run` with the clamped
    rig and the energy-PD controller, ideal sensors, the same start), recording only the
    position; the plant, gains, scenario and initial state are cast to ``dtype`` first, so with
    x64 enabled a ``float32`` study runs in float32 throughout (the state's constructors would
    otherwise make it float64)."""
    p, g, sc = _cast((base._replace(**values), g, sc), dtype)
    zero = jnp.zeros((), dtype)
    y0 = _cast(plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p), dtype)
    res = loop.run(
        plant.clamped_rig(y0, g.Tc, p, st),
        energy_pd(p, g, sc),
        n_periods,
        record=lambda y, u, measured: y.x.z,
    )
    y_end = res.final[0]
    t = jnp.arange(n_periods + 1, dtype=dtype) * g.Tc
    p1, p2 = plant.gauge(y_end.x.p1)[None], plant.gauge(y_end.x.p2)[None]
    return summarize(cast(Trajectory, _Seen(t, res.rows, p1, p2)), sc)


def _one_lanes(
    base: Params, g: Gains, sc: Scenario, values: dict, n_periods: int, st: Settings, dtype
):
    """:func:`_one`'s summary (bit for bit) from :func:`pneuleg_jax.loop.run_lanes`: the same
    loop, start and samples as :func:`~pneuleg_jax.closed_loop`, one integration pass at a time,
    folding :func:`summarize`'s quantities sample by sample instead of keeping the trajectory;
    cast to ``dtype`` first, as :func:`_one`."""
    p, g, sc = _cast((base._replace(**values), g, sc), dtype)
    zero = jnp.zeros((), dtype)
    y0 = _cast(plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p), dtype)
    direction = jnp.where(sc.zd >= sc.z0, 1.0, -1.0)

    def accumulate(acc, k, y, u, measured):
        over, last_out, _ = acc
        z, p1, p2 = plant.observe(y)
        err = z - sc.zd
        last_out = jnp.where(jnp.abs(err) > SETTLING_BAND, k, last_out)
        return jnp.maximum(over, direction * err), last_out, (err, p1, p2)

    acc0 = (jnp.full_like(zero, -jnp.inf), jnp.int32(-1), (zero, zero, zero))
    rig = plant.clamped_passes(y0, g.Tc, p, st)
    (over, last_out, (err, p1, p2)), _ = loop.run_lanes(
        rig, energy_pd(p, g, sc), n_periods, accumulate, acc0
    )
    settle = (last_out + 1).astype(err.dtype) * g.Tc
    return {
        "overshoot_mm": jnp.maximum(over, 0.0) * 1e3,
        "final_error_mm": err * 1e3,
        "final_p1_error_MPa": (p1 - sc.p1d) * 1e-6,
        "final_p2_error_MPa": (p2 - sc.p2d) * 1e-6,
        "settling_time_s": jnp.where(last_out < n_periods, settle, jnp.inf),
    }


ENGINES = ("lanes", "vmap")
ENGINE = "lanes"
"""The engine's rollout: ``"lanes"`` (:func:`_one_lanes`, one pass per lane at a time, each
device running its own loop; measured in bench/lanes_results.json) or ``"vmap"`` (:func:`_one`
vmapped, every lane paying for both event segments of each substep)."""


def _engine(engine: str, n_periods: int, st: Settings, mesh: Mesh, dtype) -> Callable:
    """The batch ``(base, g, sc, values) -> summaries`` of ``engine`` (:data:`ENGINES`) in
    ``dtype``."""
    if engine not in ENGINES:
        raise ValueError(f"engine = {engine!r}: must be one of {', '.join(ENGINES)}")
    one = _one_lanes if engine == "lanes" else _one
    fn = jax.vmap(
        lambda base, g, sc, values: one(base, g, sc, values, n_periods, st, dtype),
        in_axes=(None, None, None, 0),
    )
    if engine == "vmap":
        return fn
    # Each device its own loop: its lanes wait for its slowest, not for the other devices'.
    return jax.shard_map(
        fn, mesh=mesh, in_specs=(P(), P(), P(), P("batch")), out_specs=P("batch"), check_vma=False
    )


def device_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh (``"batch"``) over ``devices`` (default: every device JAX sees, all
    hosts under ``jax.distributed``)."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return Mesh(devs, ("batch",))


_COMPILED: dict[tuple, Callable] = {}


def _batched(
    mesh: Mesh, n_periods: int, st: Settings, dtype=None, engine: str | None = None
) -> Callable:
    """The jitted batched rollout for ``mesh`` in ``dtype`` (cached, so a repeated study does
    not re-trace), by ``engine`` (default :data:`ENGINE`)."""
    dtype = _dtype(dtype)
    engine = ENGINE if engine is None else engine
    key = (tuple(d.id for d in mesh.devices.flat), n_periods, st, dtype.name, engine)
    if key not in _COMPILED:
        batch = NamedSharding(mesh, P("batch"))
        repl = NamedSharding(mesh, P())
        fn = _engine(engine, n_periods, st, mesh, dtype)
        _COMPILED[key] = jax.jit(fn, in_shardings=(repl, repl, repl, batch), out_shardings=batch)
    return _COMPILED[key]


def _dtype(dtype) -> np.dtype:
    """The study's float type: ``dtype`` (``"float32"``, ``"float64"``, a numpy type) or, for
    ``None``, JAX's default float (float64 with x64 enabled). Refuses anything else."""
    out = np.dtype(jnp.result_type(float) if dtype is None else dtype)
    if out not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype = {dtype!r}: must be float32 or float64")
    if out == np.float64 and np.dtype(jnp.result_type(float)) != np.float64:
        raise ValueError("dtype = float64: needs jax_enable_x64 (set by the caller)")
    return out


def _put(host: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from a host array every process holds in full (works on one host and
    under ``jax.distributed``, where each process supplies only its addressable shards)."""
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _fetch(x: jax.Array) -> np.ndarray:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def chunk_layout(n: int, chunk: int, n_devices: int) -> tuple[int, int]:
    """``(chunk, n_chunks)`` for ``n`` samples: ``chunk`` capped at ``n`` and rounded up to a
    multiple of ``n_devices``; the chunks a study runs (and a resumed one skips) are these."""
    c = int(min(chunk, n))
    c = -(-c // n_devices) * n_devices
    return c, -(-n // c)


ChunkDone = Callable[[int, dict[str, np.ndarray]], None]
"""``on_chunk(i, summaries)``: chunk ``i`` finished, its summaries (metric -> ``(chunk,)``)."""


def run_values(
    base: Params,
    g: Gains,
    sc: Scenario,
    values: Mapping[str, np.ndarray],
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
    *,
    chunk: int = DEFAULT_CHUNK,
    mesh: Mesh | None = None,
    progress: Progress | None = None,
    dtype: Any = None,
    done: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    on_chunk: ChunkDone | None = None,
) -> Study:
    """Closed-loop rollouts of ``base`` with the fields of ``values`` (field -> ``(N,)`` SI
    values) replaced sample by sample, ``n_periods`` periods of ``g.Tc`` each, summarised.

    Runs ``ceil(N / chunk)`` batches of ``chunk`` samples (:func:`chunk_layout`: rounded up to
    a multiple of the mesh size; the last batch padded with copies of the last sample, whose
    results are dropped), each sharded over ``mesh`` (default: :func:`device_mesh`). The next
    batch is dispatched before the previous one is fetched, so the devices do not idle while
    the host collects results.

    ``dtype``: the float type the rollouts run in (``"float32"`` or ``"float64"``; default
    JAX's default float); the summaries are returned as float64 either way. ``done``: chunk
    index -> its summaries from an earlier, interrupted run of the same study (not run again;
    under ``jax.distributed`` every process must pass the same indices). ``on_chunk`` is called
    with each chunk run here, as it completes (e.g. to store it for a resume).
    """
    if not values:
        raise ValueError("values: no parameter to vary")
    dtype = _dtype(dtype)
    arrays = {name: np.asarray(v, dtype=np.float64) for name, v in values.items()}
    parse_vary(list(arrays))
    sizes = {a.shape for a in arrays.values()}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise ValueError(f"values: expected equal-length 1-D arrays, got shapes {sorted(sizes)}")
    n = next(iter(sizes))[0]
    if n < 1:
        raise ValueError("values: no samples")
    mesh = device_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    chunk, n_chunks = chunk_layout(n, chunk, n_dev)
    done = {} if done is None else dict(done)
    fn = _batched(mesh, n_periods, st, dtype)
    batch = NamedSharding(mesh, P("batch"))
    pad = n_chunks * chunk - n
    padded = {
        k: np.concatenate([a, np.repeat(a[-1:], pad)]).astype(dtype) for k, a in arrays.items()
    }

    parts: list[dict[str, np.ndarray] | None] = [None] * n_chunks
    for i, s in done.items():
        parts[i] = {m: np.asarray(s[m], dtype=np.float64) for m in METRICS}
    todo = [i for i in range(n_chunks) if parts[i] is None]
    start = time.perf_counter()
    pending: tuple[int, Any] | None = None
    for j in range(len(todo) + 1):
        launched = None
        if j < len(todo):
            i = todo[j]
            part = {k: _put(a[i * chunk : (i + 1) * chunk], batch) for k, a in padded.items()}
            launched = (i, fn(base, g, sc, part))
        if pending is not None:
            i_done, res = pending
            parts[i_done] = {m: np.asarray(_fetch(res[m]), dtype=np.float64) for m in METRICS}
            if on_chunk is not None:
                on_chunk(i_done, parts[i_done])
            if progress is not None:
                n_have = sum(len(c[METRICS[0]]) for c in parts if c is not None)
                progress(min(n_have, n), n, time.perf_counter() - start)
        pending = launched
    wall = time.perf_counter() - start
    summaries = {m: np.concatenate([c[m] for c in parts if c is not None])[:n] for m in METRICS}
    return Study(arrays, summaries, wall, n_dev, chunk)


def run_study(
    key: jax.Array,
    base: Params,
    g: Gains,
    sc: Scenario,
    n_samples: int,
    spread: float,
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
    *,
    vary: Sequence[str] = DEFAULT_VARY,
    dist: Distribution = "uniform",
    chunk: int = DEFAULT_CHUNK,
    mesh: Mesh | None = None,
    progress: Progress | None = None,
    dtype: Any = None,
    done: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    on_chunk: ChunkDone | None = None,
) -> Study:
    """Validate, sample (:func:`sample_values`) and run (:func:`run_values`) a study."""
    validate(base, n_samples, spread, vary, chunk)
    values = sample_values(key, base, n_samples, spread, vary, dist)
    return run_values(
        base,
        g,
        sc,
        values,
        n_periods,
        st,
        chunk=chunk,
        mesh=mesh,
        progress=progress,
        dtype=dtype,
        done=done,
        on_chunk=on_chunk,
    )
