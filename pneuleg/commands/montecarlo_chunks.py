"""The chunk store of a Monte Carlo study: finished chunks on disk so ``--resume`` picks them up.

``pneuleg montecarlo`` (:mod:`pneuleg.commands.montecarlo`) saves each finished chunk's
summaries under ``--out``, keyed by a hash of everything the chunk depends on; a resumed run
loads those and runs only the rest; the store is removed once the study has succeeded. Under
``jax.distributed`` only process 0 holds a store and the others take its set of chunks.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np

from pneuleg_jax import montecarlo
from pneuleg_jax.params import Gains, Params, Scenario, as_dict
from pneuleg_jax.settings import Settings

CHUNK_STORE = ".pneuleg-montecarlo-chunks"
"""Folder inside ``--out`` where a study keeps its finished chunks until it succeeds (one
sub-folder per study, named by a hash of its inputs), so ``--resume`` can pick them up."""

STOP_AFTER_CHUNKS = "PNEULEG_MONTECARLO_STOP_AFTER_CHUNKS"
"""A test hook (environment variable): process 0 stops, as a Ctrl-C would, after this many
chunks of its run, leaving them in the chunk store."""


def out_root(staged: str) -> Path:
    """The ``--out`` folder itself: the CLI runs a command in a staging folder inside it."""
    path = Path(staged)
    return path.parent if path.name.startswith(".pneuleg-montecarlo-") else path


class ChunkStore:
    """Finished chunks of one study on disk (``<--out>/.pneuleg-montecarlo-chunks/<hash>/``,
    one ``chunk-<i>.npz`` of its summaries each, written atomically), removed after success."""

    def __init__(self, root: Path, key: str, n_chunks: int) -> None:
        self.folder = root / CHUNK_STORE / key
        self.n_chunks = n_chunks

    def load(self) -> dict[int, dict[str, np.ndarray]]:
        done = {}
        for i in range(self.n_chunks):
            path = self.folder / f"chunk-{i:06d}.npz"
            try:
                with np.load(path) as z:
                    done[i] = {m: np.asarray(z[m]) for m in montecarlo.METRICS}
            except (OSError, KeyError, ValueError):
                continue  # missing or unreadable: run it again
        return done

    def save(self, i: int, summaries: dict[str, np.ndarray]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f".chunk-{i:06d}.{os.getpid()}.npz"
        np.savez(tmp, **summaries)
        os.replace(tmp, self.folder / f"chunk-{i:06d}.npz")

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self.folder.parent.rmdir()  # the store itself, once no study is left in it
        except OSError:
            pass


def study_key(
    params: Params,
    gains: Gains,
    scenario: Scenario,
    settings: Settings,
    n: int,
    values: dict[str, np.ndarray],
    dtype: str,
    chunk: int,
) -> str:
    """A hash of everything a study's chunks depend on: the plant, gains, scenario, settings,
    periods, float type, chunk size and the sampled values themselves (so the seed, spread,
    distribution, sample count and varied fields too)."""
    h = hashlib.sha256()
    meta = {
        "params": as_dict(params),
        "gains": as_dict(gains),
        "scenario": as_dict(scenario),
        "settings": [settings.flow, settings.n_sub, settings.pr_lam, settings.ad],
        "n_periods": n,
        "dtype": dtype,
        "chunk": chunk,
        "varied": list(values),
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    for name in values:
        h.update(np.ascontiguousarray(values[name], dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def agree(done: dict[int, dict[str, np.ndarray]], n_chunks: int) -> dict:
    """Under ``jax.distributed``: every process takes process 0's set of finished chunks (the
    others hold no chunk store: their entries are placeholders, never written out)."""
    if jax.process_count() == 1:
        return done
    from jax.experimental import multihost_utils

    mask = np.zeros(n_chunks, dtype=np.int32)
    mask[list(done)] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    if jax.process_index() == 0:
        return done
    nan = {m: np.full(1, np.nan) for m in montecarlo.METRICS}
    return {int(i): nan for i in np.flatnonzero(mask)}
