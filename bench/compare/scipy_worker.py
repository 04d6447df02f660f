"""The SciPy contender's workers: one rollout (tolerance calibrated), a batch, the gradient."""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

from bench.compare.shared import (
    FD_STEP,
    FINAL_TOL,
    THETA,
    TOL_LADDER,
    _load,
    _median_time,
    _rss_mib,
    batch_thetas,
    loss_np,
    scipy_rollout,
    theta_nominal,
)

# ---------------------------------------------------------------------------------------------
# SciPy


def worker_scipy_single(data: Path, quick: bool, max_dz: float) -> dict:
    fine = _load(data, "fine")
    th = theta_nominal()
    rss0 = _rss_mib()
    ladder = []
    chosen = None
    for tol in TOL_LADDER:
        t = {"method": "LSODA", "rtol": tol, "atol_scale": tol}
        start = time.perf_counter()
        r = scipy_rollout(th, t)
        wall = time.perf_counter() - start
        dz_final = abs(float(r["z"][-1] - fine["z"][-1]))
        dz_max = float(np.max(np.abs(r["z"] - fine["z"])))
        ok = dz_final <= FINAL_TOL and dz_max <= max(max_dz, FINAL_TOL * 1e-3)
        ladder.append(
            {"rtol": tol, "wall_s": wall, "dz_final_m": dz_final, "dz_max_m": dz_max, "ok": ok}
        )
        if ok:
            chosen = t
            break
    if chosen is None:
        chosen = {"method": "LSODA", "rtol": TOL_LADDER[-1], "atol_scale": TOL_LADDER[-1]}
    r = None

    def run():
        nonlocal r
        r = scipy_rollout(th, chosen)

    med, times = _median_time(run, 3 if quick else 7)
    np.savez(data / "scipy_single.npz", z=r["z"], p1=r["p1"])
    (data / "scipy_tol.json").write_text(json.dumps(chosen))
    return {
        "time_s": med,
        "times_s": times,
        "tolerance": chosen,
        "calibration": ladder,
        "n_events": r["n_events"],
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_scipy_batch(data: Path, quick: bool, n: int, subset: int) -> dict:
    tol = json.loads((data / "scipy_tol.json").read_text())
    thetas = batch_thetas(n)[:subset]
    rss0 = _rss_mib()
    walls, zf = [], []
    for th in thetas:
        start = time.perf_counter()
        r = scipy_rollout(th, tol)
        walls.append(time.perf_counter() - start)
        zf.append(float(r["z"][-1]))
    np.savez(data / "scipy_batch.npz", z_final=np.array(zf))
    per = statistics.median(walls)
    return {
        "N": n,
        "subset": subset,
        "per_trajectory_s": per,
        "times_s": walls,
        "time_s": per * n,
        "scaled": True,
        "tolerance": tol,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_scipy_grad(data: Path, quick: bool) -> dict:
    tol = json.loads((data / "scipy_tol.json").read_text())
    tgt = _load(data, "target")
    th0 = theta_nominal()

    def loss(th):
        r = scipy_rollout(th, tol)
        return loss_np(r["z"], r["p1"], r["p2"], tgt)

    def grad():
        g = np.empty(len(THETA))
        for i in range(len(THETA)):
            h = FD_STEP * th0[i]
            e = np.zeros(len(THETA))
            e[i] = h
            g[i] = (loss(th0 + e) - loss(th0 - e)) / (2.0 * h)
        return g

    rss0 = _rss_mib()
    fwd_med, fwd_times = _median_time(lambda: loss(th0), 1 if quick else 3)
    g = None

    def run():
        nonlocal g
        g = grad()

    med, times = _median_time(run, 1 if quick else 3)
    return {
        "forward": {"time_s": fwd_med, "times_s": fwd_times, "value": loss(th0)},
        "fd_central": {
            "time_s": med,
            "times_s": times,
            "value": g.tolist(),
            "rollouts": 2 * len(THETA),
            "step_relative": FD_STEP,
        },
        "tolerance": tol,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }
