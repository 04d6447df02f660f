"""Which plants a fluctuation study runs: the varied fields, their draws, their grids.

A study varies a subset of :class:`~pneuleg_jax.Params` fields (default ``Fc Fs Bv ps``, the
paper's friction and supply fluctuations). Each varied field is ``base * (1 + spread * xi)``
with ``xi`` drawn independently per field from a distribution on ``[-1, 1]`` (``"uniform"``,
``"normal"`` (a normal of standard deviation 1/2 truncated at +-1, i.e. sigma = spread / 2),
``"corners"`` (``xi = +-1``), or any callable ``(key, shape) -> xi``). Draws come from an
explicit ``jax.random`` key, one sub-key per field (:func:`jax.random.fold_in` with the field's
index in ``Params``), so the numbers of a field do not change when another field is added to
``vary``, and a seed reproduces a study exactly. :mod:`pneuleg_jax.montecarlo` runs them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .params import Params, check_params

DEFAULT_VARY: tuple[str, ...] = ("Fc", "Fs", "Bv", "ps")
"""The paper's fluctuations: friction (``Fc Fs Bv``) and supply pressure (``ps``)."""

DISTRIBUTIONS = ("uniform", "normal", "corners")

Distribution = str | Callable[[jax.Array, tuple[int, ...]], jax.Array]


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
    chunk: int | None = None,
) -> None:
    """Refuse a study before anything runs (``ValueError`` naming the argument and the value).

    ``n_samples`` must be a positive integer, ``spread`` a finite number >= 0, ``chunk`` (where
    given) a positive integer, and every varied field must stay physical (:func:`check_params`)
    at both ends ``base * (1 +- spread)``: a spread >= 1 on a positive quantity (a mass, an
    area, the supply) is refused, a spread of 1 on a friction coefficient (down to 0) is not.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer):
        raise ValueError(f"samples = {n_samples!r}: must be an integer")
    if n_samples < 1:
        raise ValueError(f"samples = {n_samples}: must be >= 1")
    if chunk is not None and (
        isinstance(chunk, bool) or not isinstance(chunk, int | np.integer) or chunk < 1
    ):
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
