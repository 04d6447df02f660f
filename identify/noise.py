"""Each log's measurement noise, estimated from the log itself (no model involved).

The fit weights every residual by one over its channel's noise, and the adequacy verdict
compares the residuals with the same figures, so they must not be assumed: a rig's encoder may
count 5 or 20 um, its pressure sensors and converter may be noisier or quieter than the PSE520's
datasheet figure. Two facts of the samples give them without any model:

- the encoder's count: the smallest step between two readings is one count ``q``; the reading of
  a moving piston is off by a uniform error of ``q / sqrt(12)`` (1 sigma);
- the pressure's second difference ``p[k+1] - 2 p[k] + p[k-1]``: for a smooth signal sampled at
  1 kHz it is far below the noise (a valve transient of 10 MPa/s^2 gives 10 Pa), for white noise
  of ``sigma`` its standard deviation is ``sqrt(6) sigma``. Taken robustly (from the median
  absolute deviation, then clipped at 4 sigma, so the few fast transients do not count),
  floored at the converter's own quantisation ``lsb / sqrt(12)`` (``lsb``: the smallest step
  between two readings).

A channel that gives no such fact (a piston that never moves, a constant pressure) keeps the
assumed sensor figure (``identify.core.SIGMA_Z``, ``SIGMA_P``) and says so.
"""

from __future__ import annotations

import math

import numpy as np

from data.logs import RigLog

MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4): the MAD of a normal variable over sigma
CHANNELS = ("z", "p1", "p2")
CLIP = 4.0  # second differences further than this many sigma out are signal, not noise


def smallest_step(x: np.ndarray) -> float:
    """The smallest non-zero difference between successive samples (0.0 if none): one count
    of the encoder or one code of the converter."""
    d = np.abs(np.diff(np.asarray(x, float)))
    d = d[d > 1e-12 * max(float(np.max(np.abs(x))), 1e-300)]
    return float(np.min(d)) if d.size else 0.0


def white_noise_sigma(x: np.ndarray) -> float:
    """Robust standard deviation of white noise on a smooth signal, from the second
    differences (``sqrt(6) sigma`` for white noise)."""
    d2 = np.diff(np.asarray(x, float), 2)
    if d2.size < 10:
        return 0.0
    # Clipped at CLIP standard deviations, from the median absolute deviation: the MAD alone
    # is coarse where the converter's step is near the noise (the differences take few values).
    s = MAD_TO_SIGMA * float(np.median(np.abs(d2 - np.median(d2)))) or float(np.std(d2))
    for _ in range(10):
        kept = d2[np.abs(d2 - np.median(d2)) <= CLIP * s]
        if kept.size < 10:
            break
        s = float(np.std(kept))
    return s / math.sqrt(6.0)


def estimate(log: RigLog, assumed: dict[str, float]) -> dict[str, dict]:
    """Per channel of ``log``: ``sigma`` [m or Pa] and how it was found (``source``), with the
    quantisation step seen. ``assumed``: the sensor figures for a channel that says nothing."""
    out: dict[str, dict] = {}
    q = smallest_step(log.z)
    if q > 0:
        out["z"] = {"sigma": q / math.sqrt(12.0), "step": q, "source": "encoder count / sqrt(12)"}
    else:
        out["z"] = {"sigma": assumed["z"], "step": None, "source": "assumed (no count change)"}
    for c in ("p1", "p2"):
        x = np.asarray(getattr(log, c))
        lsb = smallest_step(x)
        s = max(white_noise_sigma(x), lsb / math.sqrt(12.0))
        if s > 0:
            out[c] = {"sigma": s, "step": lsb, "source": "second differences (robust)"}
        else:
            out[c] = {"sigma": assumed[c], "step": None, "source": "assumed (constant reading)"}
    return out
