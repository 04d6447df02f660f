"""The contenders' shared inputs: the setup constants, the parameter sets, the loss, the
SciPy reference's rollout (``tests/reference.py``)."""

from __future__ import annotations

import resource
import statistics
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent  # bench/
ROOT = HERE.parent
RESULTS_JSON = HERE / "results.json"
RESULTS_MD = HERE / "RESULTS.md"

THETA = ("Fs", "Fc", "Bv", "tau_v", "Cd")
"""The identification parameters the gradient is taken with respect to (and the batch varies)."""
TARGET_FACTORS = (1.1, 0.9, 1.15, 0.9, 1.05)
"""The target trajectory of the loss: the fine reference at the nominal values times these."""
SPREAD = 0.2
"""Batch: each of THETA uniform within +-20 % of its nominal value (numpy seed 0)."""
N_PERIODS = 1000  # 1 s of the paper's 1 ms controller periods
SMOOTH_N_SUB = 2
"""RK4 steps a period of the CasADi contender's smoothed plant (``tune.smooth.Smoothing``'s
defaults otherwise): the rows measured so far; the cross-check runs the exact model's
``Settings.n_sub``."""
SCALE_Z = 1e-3  # [m] position error scale of the loss
SCALE_P = 1e4  # [Pa] pressure error scale of the loss
FINE = {"method": "Radau", "rtol": 1e-10, "atol_scale": 1e-10}
FINAL_TOL = 5e-6  # [m] the 0.005 mm on the final position
TOL_LADDER = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
CASADI_THREADS = 2
JAX_DEVICES_BATCH = 2
FD_STEP = 1e-4  # relative step of the central differences


# ---------------------------------------------------------------------------------------------
# Shared inputs


def _reference():
    """``tests/reference.py`` (the NumPy/SciPy implementation), a package import from the
    repository root (the folder ``python -m bench.compare`` runs in)."""
    from tests import reference

    return reference


def theta_nominal() -> np.ndarray:
    ref = _reference()
    return np.array([ref.DEFAULT_PARAMS[k] for k in THETA])


def batch_thetas(n: int) -> np.ndarray:
    """``(n, 5)`` parameter sets of the batch, the same for every contender."""
    xi = np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, len(THETA)))
    return theta_nominal() * (1.0 + SPREAD * xi)


def loss_np(z, p1, p2, target) -> float:
    """The trajectory loss: the mean over the N+1 period samples of
    ``((z - z*) / 1 mm)^2 + ((p1 - p1*)^2 + (p2 - p2*)^2) / (10 kPa)^2`` (gauge pressures)."""
    ez = (np.asarray(z) - target["z"]) / SCALE_Z
    e1 = (np.asarray(p1) - target["p1"]) / SCALE_P
    e2 = (np.asarray(p2) - target["p2"]) / SCALE_P
    return float(np.mean(ez * ez + e1 * e1 + e2 * e2))


def scipy_rollout(theta, tol: dict) -> dict:
    """One 1 s closed loop of the paper's scenario by the SciPy reference."""
    ref = _reference()
    params = {**ref.DEFAULT_PARAMS, **dict(zip(THETA, map(float, theta), strict=True))}
    return ref.closed_loop_reference(
        params, ref.PAPER_GAINS, ref.PAPER_SCENARIO, N_PERIODS * ref.PAPER_GAINS["Tc"], **tol
    )


def _median_time(f, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _load(data: Path, name: str) -> dict:
    with np.load(data / f"{name}.npz") as f:
        return {k: f[k] for k in f.files}
