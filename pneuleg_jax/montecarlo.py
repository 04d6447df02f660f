"""Monte Carlo fluctuation studies: sampled plants, batched closed-loop rollouts, statistics.

The numerical core of ``pneuleg montecarlo`` (no matplotlib here). The design:

- **Sampling.** A study varies a subset of :class:`~pneuleg_jax.Params` fields (default
  ``Fc Fs Bv ps``, the paper's friction and supply fluctuations). Each varied field is
  ``base * (1 + spread * xi)`` with ``xi`` drawn independently per field from a distribution on
  ``[-1, 1]`` (``"uniform"``, ``"normal"`` (a normal of standard deviation 1/2 truncated at +-1,
  i.e. sigma = spread / 2), ``"corners"`` (``xi = +-1``), or any callable
  ``(key, shape) -> xi``). Draws come from an explicit ``jax.random`` key, one sub-key per field
  (:func:`jax.random.fold_in` with the field's index in ``Params``), so the numbers of a field do
  not change when another field is added to ``vary``, and a seed reproduces a study exactly.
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
"""

from __future__ import annotations

import math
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
from .params import Gains, Params, Scenario, check_params
from .rollout import Trajectory
from .settings import DEFAULT_SETTINGS, Settings
from .summary import SETTLING_BAND, summarize

DEFAULT_VARY: tuple[str, ...] = ("Fc", "Fs", "Bv", "ps")
"""The paper's fluctuations: friction (``Fc Fs Bv``) and supply pressure (``ps``)."""

METRICS: tuple[str, ...] = (
    "overshoot_mm",
    "final_error_mm",
    "final_p1_error_MPa",
    "final_p2_error_MPa",
    "settling_time_s",
)
"""The quantities of ``summary.json`` (CONTRACT.md), in the order they are reported."""

OVERSHOOT_THRESHOLD_MM = 1e-3
"""A sample overshoots if ``overshoot_mm`` exceeds this [mm] (CONTRACT.md's ``n_overshoot``)."""

DEFAULT_CHUNK = 1024
"""Samples per compiled batch; a chunk keeps ``(periods + 1)`` positions per sample."""

LANES_PER_DEVICE = 1024
"""Lanes each device runs per chunk by default. Measured (bench/montecarlo_bench.py, 2-core
CPU, 1 s rollouts): rollouts per CPU-second within about 15 % of each other from 256 to 8192
lanes per chunk, 64 clearly slower; 1024 sits inside that flat region with a few MB of state."""


def default_chunk(n_devices: int = 1) -> int:
    """Samples per batch for ``n_devices`` devices: :data:`LANES_PER_DEVICE` each."""
    return LANES_PER_DEVICE * max(1, n_devices)


DISTRIBUTIONS = ("uniform", "normal", "corners")

Distribution = str | Callable[[jax.Array, tuple[int, ...]], jax.Array]
Progress = Callable[[int, int, float], None]
"""``progress(done, total, elapsed_s)``, called after each chunk."""


class Study(NamedTuple):
    """A finished study: per-sample values of the varied fields and their summaries.

    Attributes:
        values: varied field -> ``(N,)`` numpy array of the sampled values (SI).
        summaries: metric (:data:`METRICS`) -> ``(N,)`` numpy array.
        wall_s: time of the rollouts, compilation included [s].
        n_devices: devices the chunks were sharded over.
        chunk: samples per compiled batch (after rounding to the device count).
    """

    values: dict[str, np.ndarray]
    summaries: dict[str, np.ndarray]
    wall_s: float
    n_devices: int
    chunk: int


# --------------------------------------------------------------------------------------------
# Validation and sampling


def parse_vary(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"Fc,Fs,Bv,ps"`` (or a sequence) -> a tuple of Params fields, refusing unknown or repeated
    names and an empty list with a ``ValueError``."""
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    if not names:
        raise ValueError("vary: no parameter named; give e.g. Fc,Fs,Bv,ps")
    unknown = [n for n in names if n not in Params._fields]
    if unknown:
        raise ValueError(
            f"vary: unknown parameter(s) {', '.join(unknown)}; known: {' '.join(Params._fields)}"
        )
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"vary: parameter(s) named twice: {', '.join(repeated)}")
    return tuple(names)


def validate(
    base: Params,
    n_samples: int,
    spread: float,
    vary: Sequence[str] = DEFAULT_VARY,
    chunk: int = DEFAULT_CHUNK,
) -> None:
    """Refuse a study before anything runs (``ValueError`` naming the argument and the value).

    ``n_samples`` must be a positive integer, ``spread`` a finite number >= 0, ``chunk`` a
    positive integer, and every varied field must stay physical (:func:`check_params`) at both
    ends ``base * (1 +- spread)``: a spread >= 1 on a positive quantity (a mass, an area, the
    supply) is refused, a spread of 1 on a friction coefficient (down to 0) is not.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer):
        raise ValueError(f"samples = {n_samples!r}: must be an integer")
    if n_samples < 1:
        raise ValueError(f"samples = {n_samples}: must be >= 1")
    if isinstance(chunk, bool) or not isinstance(chunk, int | np.integer) or chunk < 1:
        raise ValueError(f"chunk = {chunk!r}: must be an integer >= 1")
    if isinstance(spread, bool) or not isinstance(spread, int | float | np.floating):
        raise ValueError(f"spread = {spread!r}: must be a number")
    if not math.isfinite(spread) or spread < 0:
        raise ValueError(
            f"spread = {spread:g}: must be a finite number >= 0 (a fraction: 0.2 = +-20 %)"
        )
    vary = parse_vary(vary)
    for name in vary:
        value = float(getattr(base, name))
        for factor in (1.0 - spread, 1.0 + spread):
            try:
                check_params(base._replace(**{name: value * factor}))
            except ValueError as exc:
                raise ValueError(
                    f"spread = {spread:g}: {name} = {value:g} x {factor:g} is not physical ({exc})"
                ) from None


def _xi(key: jax.Array, n: int, dist: Distribution) -> jax.Array:
    """``n`` draws on ``[-1, 1]`` of the distribution ``dist``."""
    shape = (n,)
    if callable(dist):
        xi = jnp.asarray(dist(key, shape), dtype=jnp.result_type(float))
        if xi.shape != shape:
            raise ValueError(f"dist: returned shape {xi.shape}, expected {shape}")
        return xi
    if dist == "uniform":
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    if dist == "normal":
        return 0.5 * jax.random.truncated_normal(key, -2.0, 2.0, shape)
    if dist == "corners":
        return jnp.where(jax.random.bernoulli(key, 0.5, shape), 1.0, -1.0)
    raise ValueError(f"dist = {dist!r}: must be one of {', '.join(DISTRIBUTIONS)} or a callable")


def sample_values(
    key: jax.Array,
    base: Params,
    n_samples: int,
    spread: float,
    vary: Sequence[str] = DEFAULT_VARY,
    dist: Distribution = "uniform",
) -> dict[str, np.ndarray]:
    """Sampled values of the varied fields: ``base.<name> * (1 + spread * xi)``, ``xi`` on
    ``[-1, 1]`` from ``dist``; field ``name`` uses ``fold_in(key, Params._fields.index(name))``.

    Returns:
        field -> ``(n_samples,)`` float64 numpy array (SI, the field's unit).
    """
    validate(base, n_samples, spread, vary)
    out: dict[str, np.ndarray] = {}
    for name in parse_vary(vary):
        draws = _xi(jax.random.fold_in(key, Params._fields.index(name)), n_samples, dist)
        xi = np.clip(np.asarray(draws, dtype=np.float64), -1.0, 1.0)  # a callable may stray
        out[name] = float(getattr(base, name)) * (1.0 + spread * xi)
    return out


def grid_values(
    base: Params, factors: Mapping[str | tuple[str, ...], Sequence[float] | np.ndarray]
) -> dict[str, np.ndarray]:
    """The full factorial grid ``base.<name> * factor`` over ``factors`` (field -> factors);
    fields listed together in a tuple key, e.g. ``{("Fc", "Fs", "Bv"): f}``, move together.

    Returns:
        field -> ``(n,)`` array, ``n`` the product of the factor counts, the first key varying
        slowest (``numpy.meshgrid(..., indexing="ij")`` order).
    """
    keys = list(factors)
    axes = [np.asarray(factors[k], dtype=np.float64) for k in keys]
    mesh = np.meshgrid(*axes, indexing="ij")
    out: dict[str, np.ndarray] = {}
    for key, grid in zip(keys, mesh, strict=True):
        for name in (key,) if isinstance(key, str) else key:
            parse_vary([name])
            out[name] = float(getattr(base, name)) * grid.ravel()
    return out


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


# --------------------------------------------------------------------------------------------
# Statistics


def percentile(x: np.ndarray, q: float) -> float:
    """The ``q``-th percentile (linear between order statistics, numpy's default), with ``+inf``
    sorted above every finite value: the result is ``inf`` if an order statistic it interpolates
    from is ``inf``. (numpy would return ``nan`` between two infinities.) NaNs are excluded."""
    x = np.sort(np.asarray(x, dtype=np.float64)[~np.isnan(x)])
    if x.size == 0:
        return float("nan")
    pos = q / 100.0 * (x.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if not (math.isfinite(x[lo]) and math.isfinite(x[hi])):
        return float(x[hi]) if math.isinf(x[hi]) else float(x[lo])
    return float(x[lo] + (pos - lo) * (x[hi] - x[lo]))


def metric_stats(x: np.ndarray) -> dict[str, float]:
    """``{"max", "p99", "p50", "min"}`` of the samples ``x`` (signed; see :func:`percentile`)."""
    finite = np.asarray(x, dtype=np.float64)
    finite = finite[~np.isnan(finite)]
    if finite.size == 0:
        nan = float("nan")
        return {"max": nan, "p99": nan, "p50": nan, "min": nan}
    return {
        "max": float(np.max(finite)),
        "p99": percentile(finite, 99.0),
        "p50": percentile(finite, 50.0),
        "min": float(np.min(finite)),
    }


def statistics(study: Study) -> dict[str, Any]:
    """CONTRACT.md's statistics of a study: ``n_overshoot``, ``metrics`` (max/p99/p50/min of each
    summary quantity), plus ``n_failed`` (samples with a NaN summary, left out of the metrics) and
    ``n_not_settled`` (samples that end outside the settling band: ``settling_time_s = inf``)."""
    s = study.summaries
    failed = np.zeros_like(s[METRICS[0]], dtype=bool)
    for m in METRICS:
        failed |= np.isnan(s[m])
    ok = ~failed
    return {
        "n_overshoot": int(np.sum(s["overshoot_mm"][ok] > OVERSHOOT_THRESHOLD_MM)),
        "n_failed": int(np.sum(failed)),
        "n_not_settled": int(np.sum(np.isinf(s["settling_time_s"][ok]))),
        "metrics": {m: metric_stats(s[m][ok]) for m in METRICS},
    }


def worst_indices(study: Study, k: int) -> dict[str, list[int]]:
    """Indices of the ``k`` worst samples by ``|final_error_mm|``, by ``overshoot_mm`` and by the
    larger ``|final_p*_error_MPa|`` (NaN samples first: a failed rollout is the worst of all)."""
    s = study.summaries
    scores = {
        "final_error_mm": np.abs(s["final_error_mm"]),
        "overshoot_mm": s["overshoot_mm"],
        "pressure_error_MPa": np.maximum(
            np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"])
        ),
    }
    out = {}
    for name, score in scores.items():
        score = np.where(np.isnan(score), np.inf, score)
        out[name] = [int(i) for i in np.argsort(-score, kind="stable")[:k]]
    return out


def sample_params(base: Params, study: Study, i: int) -> Params:
    """The plant of sample ``i`` of ``study`` (plain floats)."""
    return base._replace(**{k: float(v[i]) for k, v in study.values.items()})
