"""The fitted parameters' bounded coordinates: ``w`` (unbounded, what the solvers move),
``eta`` (bounded), ``xi`` (the parameters' own: log of a positive one), and the plant they give."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params


@dataclass(frozen=True)
class Bound:
    """A free parameter's range; ``log``: fitted as its logarithm (positive quantities)."""

    lo: float
    hi: float
    log: bool
    unit: str


BOUNDS: dict[str, Bound] = {
    "Fs": Bound(0.5, 80.0, True, "N"),
    "Fc": Bound(0.5, 60.0, True, "N"),
    "Bv": Bound(1.0, 1000.0, True, "N s/m"),
    "tau_v": Bound(0.5e-3, 30e-3, True, "s"),
    "Cd": Bound(0.05, 1.0, True, "-"),
    "u0_1": Bound(4.0, 6.0, False, "V"),
    "u0_2": Bound(4.0, 6.0, False, "V"),
    # The chambers' leaks (Params.G1 G2, pneuleg_jax.chamber.leak_flow), fitted as logarithms:
    # a leak the logs show is positive, and 1e-13 kg/(s Pa) loses 0.03 mg/s at 3 bar gauge,
    # nothing a log of minutes could see.
    "G1": Bound(1e-13, 1e-8, True, "kg/(s Pa)"),
    "G2": Bound(1e-13, 1e-8, True, "kg/(s Pa)"),
}
DEFAULT_FREE = ("Fs", "Fc", "Bv", "tau_v", "Cd")
LEAKS = ("G1", "G2")
LEAK_START = 1e-11
"""A fitted leak's start [kg/(s Pa)] where the plant given has none (0, sealed: outside its
logarithm's range); the bundled logs' is 1.7 of it."""
FS_RATIO = Bound(1.0, 5.0, True, "-")
"""Range of ``Fs / Fc``, the coordinate of ``Fs`` when ``Fc`` is free too. The break-away force
is ``max(Fs, Fc)`` (MODEL.md), so below ``Fc`` the cost does not depend on ``Fs`` at all: a fit
that strayed there would find no gradient back. Static friction at least as large as Coulomb
friction is what every friction model assumes; the bound 1 means no excess."""
AT_BOUND = 1e-3  # a parameter whose sigmoid is within this of 0 or 1 sits at its bound


def coordinate_bound(n: str, free: tuple[str, ...]) -> Bound:
    """The range of ``n``'s fitted coordinate: its :data:`BOUNDS`, or :data:`FS_RATIO` for
    ``Fs`` fitted beside ``Fc``."""
    return FS_RATIO if n == "Fs" and "Fc" in free else BOUNDS[n]


def linear_map(free: tuple[str, ...]) -> np.ndarray:
    """``T`` with ``xi = T eta``: the identity, but ``log Fs = log Fc + log(Fs / Fc)`` when
    both are free."""
    T = np.eye(len(free))
    if "Fs" in free and "Fc" in free:
        T[free.index("Fs"), free.index("Fc")] = 1.0
    return T


def eta_bounds(free: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the fitted coordinates ``eta`` (log for positive quantities)."""
    bs = [coordinate_bound(n, free) for n in free]
    lo = np.array([math.log(b.lo) if b.log else b.lo for b in bs])
    hi = np.array([math.log(b.hi) if b.log else b.hi for b in bs])
    return lo, hi


def w_to_xi(w: jnp.ndarray, free: tuple[str, ...]) -> jnp.ndarray:
    """The parameters' coordinates ``xi`` (log of positive ones) of the unbounded ``w``
    (any leading batch axes)."""
    lo, hi = eta_bounds(free)
    return (lo + (hi - lo) * jax.nn.sigmoid(w)) @ linear_map(free).T


def xi_to_w(xi: np.ndarray, free: tuple[str, ...]) -> np.ndarray:
    lo, hi = eta_bounds(free)
    eta = np.linalg.solve(linear_map(free), np.asarray(xi))
    s = np.clip((eta - lo) / (hi - lo), 1e-9, 1 - 1e-9)
    return np.log(s) - np.log1p(-s)


def random_w(rng: np.random.Generator, size) -> np.ndarray:
    """Bounded coordinates ``w`` of shape ``size`` (..., n) drawn uniformly across the middle
    70 % of each fitted coordinate's range (:func:`eta_bounds`): random starts and guesses."""
    u = rng.uniform(0.15, 0.85, size=size)
    return np.log(u) - np.log1p(-u)


def dxi_dw(w: jnp.ndarray, free: tuple[str, ...]) -> np.ndarray:
    """The Jacobian ``d xi / d w`` (n, n) at ``w`` (n,). The sigmoid's slope is floored at
    ``AT_BOUND**2`` so that the matrix stays invertible for a coordinate pinned at its bound
    (whose interval is then meaningless; the fit reports it at the bound)."""
    lo, hi = eta_bounds(free)
    s = np.asarray(jax.nn.sigmoid(jnp.asarray(w)))
    return linear_map(free) * ((hi - lo) * np.maximum(s * (1.0 - s), AT_BOUND**2))[None, :]


def xi_to_values(xi, free: tuple[str, ...]):
    """Physical values (SI) of the coordinates ``xi``."""
    return [jnp.exp(x) if BOUNDS[n].log else x for x, n in zip(xi, free, strict=True)]


def values_to_xi(values: dict[str, float], free: tuple[str, ...]) -> np.ndarray:
    return np.array([math.log(values[n]) if BOUNDS[n].log else values[n] for n in free])


def values_of(w, free: tuple[str, ...]) -> dict[str, float]:
    """The free parameters' physical values (SI) at the bounded coordinates ``w`` (n,)."""
    xi = w_to_xi(jnp.asarray(w), free)
    return dict(zip(free, [float(v) for v in xi_to_values(xi, free)], strict=True))


def w_of(values: dict[str, float], free: tuple[str, ...]) -> np.ndarray:
    """The bounded coordinates ``w`` (n,) of physical values (the inverse of :func:`values_of`)."""
    return xi_to_w(values_to_xi(values, free), free)


def initial_values(base: Params, free: tuple[str, ...]) -> dict[str, float]:
    """The starting values of the free parameters from ``base`` (``u0_i``: ``base.u0``; a leak
    ``base`` has not: :data:`LEAK_START`)."""

    def start(n: str) -> float:
        if n.startswith("u0_"):
            return float(base.u0)
        v = float(getattr(base, n))
        return LEAK_START if n in LEAKS and v <= 0.0 else v

    return {n: start(n) for n in free}


def model_of(w: jnp.ndarray, base: Params, free: tuple[str, ...]):
    """``(params, du1, du2)``: the plant with the free values in ``w``, and the valve-null
    offsets [V] (logged voltage minus offset drives a valve whose null is ``base.u0``)."""
    vals = dict(zip(free, xi_to_values(w_to_xi(w, free), free), strict=True))
    p = base._replace(**{k: v for k, v in vals.items() if k in Params._fields})
    du1 = vals.get("u0_1", base.u0) - base.u0
    du2 = vals.get("u0_2", base.u0) - base.u0
    return p, du1, du2
