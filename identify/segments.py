"""The logs cut into multiple-shooting segments, with the measured states and each log's noise."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from data import sensors
from data.logs import RigLog
from pneuleg_jax import Settings

from .coords import DEFAULT_FREE

# Measurement noise [SI], 1 sigma: encoder quantisation; PSE520 noise and ADC quantisation.
SIGMA_Z = sensors.ENCODER_RESOLUTION_M / math.sqrt(12.0)  # m
SIGMA_P = math.sqrt(sensors.PSE520_NOISE_PA**2 + sensors.PRESSURE_LSB_PA**2 / 12.0)  # Pa
SIGMA_V_PRIOR = 0.05  # m/s: weak prior of a segment's v0 on the encoder's slope
SIGMA_SPOOL_PRIOR = 3.0  # V: weak prior of a log's initial spools on rest for its first voltage
# Units of the local variables (their scale in the optimiser): z0 [m], v0 [m/s], p10 p20 [Pa],
# then the initial spools of a log's first segment as voltage equivalents [V] (no effect on
# the other segments: their columns are zero and the damping keeps them at 0).
LOCAL_SCALE = np.array([1e-5, 1e-2, 1e3, 1e3, 1.0, 1.0])
N_LOCAL = 6
N_SEGMENT_LOCAL = 4  # locals every segment has; the last two only on a log's first segment
PRE_WINDOW = 100  # periods of voltage history run through the valve lag before a segment
SLOPE_HALF = 5  # half-width [samples] of the encoder's slope window (and of the rest test)


class Segments(NamedTuple):
    """The logs cut into ``S`` segments of ``L`` rows (SI; padded rows have ``mask`` 0)."""

    u1: jnp.ndarray  # (S, L) V, held over each row's period
    u2: jnp.ndarray  # (S, L) V
    u1_pre: jnp.ndarray  # (S, PRE_WINDOW) V, the voltages before the segment
    u2_pre: jnp.ndarray  # (S, PRE_WINDOW) V
    z: jnp.ndarray  # (S, L) m, measured
    p1: jnp.ndarray  # (S, L) Pa gauge, measured
    p2: jnp.ndarray  # (S, L) Pa gauge, measured
    mask: jnp.ndarray  # (S, L) 1.0 for a log row, 0.0 for padding
    v_fd: jnp.ndarray  # (S,) m/s, encoder slope (+-5 samples) at the segment's first row
    rest: jnp.ndarray  # (S,) bool: the encoder shows no motion there (the start is at rest)
    first: jnp.ndarray  # (S,) 1.0 for a log's first segment (its spools are unknowns), else 0
    weight: jnp.ndarray  # (S, 3) 1/m, 1/Pa, 1/Pa: one over the noise of z, p1, p2 of its log
    log_index: np.ndarray  # (S,) int: which log (-1: a padding segment)
    start: np.ndarray  # (S,) int: the segment's first row in its log


@dataclass(frozen=True)
class Config:
    """Static choices of a fit (hashable: a jit static argument)."""

    free: tuple[str, ...] = DEFAULT_FREE
    st: Settings = Settings()
    Tc: float = 1e-3


def make_segments(
    logs: list[RigLog], L: int, sigmas: np.ndarray | None = None, pad_to: int = 1
) -> Segments:
    """Cut every log into segments of ``L`` rows (the last one of each log padded, masked).

    ``sigmas`` (n_logs, 3): the noise of z [m], p1, p2 [Pa] of each log (default: the assumed
    ``SIGMA_Z SIGMA_P``). The segment count is padded with empty (fully masked) segments to a
    multiple of ``pad_to``, so that fits of log sets of similar length share one compilation."""
    if L < 2:
        raise ValueError(f"segment length {L} rows: must be >= 2")
    if pad_to < 1:
        raise ValueError(f"pad_to {pad_to}: must be >= 1")
    if sigmas is None:
        sigmas = np.tile([SIGMA_Z, SIGMA_P, SIGMA_P], (len(logs), 1))
    cols: dict[str, list] = {k: [] for k in Segments._fields}
    for i, log in enumerate(logs):
        n = len(log)
        z = np.asarray(log.z)
        v = _slope(z, log.Tc, SLOPE_HALF)
        for k in range(0, n, L):
            idx = np.minimum(np.arange(k, k + L), n - 1)
            pre = np.maximum(np.arange(k - PRE_WINDOW, k), 0)
            cols["u1"].append(log.u1[idx])
            cols["u2"].append(log.u2[idx])
            cols["u1_pre"].append(log.u1[pre])
            cols["u2_pre"].append(log.u2[pre])
            cols["z"].append(z[idx])
            cols["p1"].append(log.p1[idx])
            cols["p2"].append(log.p2[idx])
            cols["mask"].append((np.arange(k, k + L) < n).astype(float))
            cols["v_fd"].append(v[k])
            win = z[max(0, k - SLOPE_HALF) : k + SLOPE_HALF + 1]
            cols["rest"].append(bool(np.all(win == win[0])))
            cols["first"].append(1.0 if k == 0 else 0.0)
            cols["weight"].append(1.0 / np.asarray(sigmas[i], float))
            cols["log_index"].append(i)
            cols["start"].append(k)
    for _ in range(-len(cols["start"]) % pad_to):
        for key in cols:
            cols[key].append(cols[key][-1])
        cols["mask"][-1] = np.zeros(L)
        cols["first"][-1] = 0.0
        cols["log_index"][-1] = -1
        cols["start"][-1] = -1
    out = {k: np.asarray(v) for k, v in cols.items()}
    return Segments(
        **{k: (v if k in ("log_index", "start") else jnp.asarray(v)) for k, v in out.items()}
    )


def n_real_segments(segs: Segments) -> int:
    """Segments that hold log rows (not padding)."""
    return int(np.sum(np.asarray(segs.log_index) >= 0))


def _slope(z: np.ndarray, Tc: float, half: int = 5) -> np.ndarray:
    """Velocity [m/s] from the encoder: the least-squares slope over +-``half`` samples (the
    window shrinks at the ends). A 1 ms difference of a 10 um encoder jumps by 5 mm/s at
    every count; the slope over 11 samples is ten times finer.

    The full windows at once, as shifted products summed in the order ``np.sum`` takes for a
    short array (eight partial sums, then the rest in turn), so the result is the per-row
    sum's to the bit (12.8 s a 10-minute log row by row, 0.1 s so); the shrunken end
    windows row by row."""
    z = np.asarray(z, float)
    n = len(z)
    v = np.zeros(n)
    width = 2 * half + 1
    if n >= width:
        j = np.arange(width) - half
        jc = j - j.mean()
        terms = [jc[i] * z[i : n - width + 1 + i] for i in range(width)]
        if width >= 8:
            r = terms[:8]
            for i in range(8, width - width % 8, 8):
                r = [r[q] + terms[i + q] for q in range(8)]
            acc = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
            rest = range(width - width % 8, width)
        else:
            acc, rest = terms[0], range(1, width)
        for i in rest:
            acc = acc + terms[i]
        v[half : n - half] = acc / np.sum(jc**2) / Tc
    for k in (*range(min(half, n)), *range(max(half, n - half), n)):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        if hi - lo >= 2:
            jk = np.arange(lo, hi) - k
            jc = jk - jk.mean()
            v[k] = float(np.sum(jc * z[lo:hi]) / np.sum(jc**2)) / Tc
    return v
