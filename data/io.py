"""Files at the edge: trajectories as rig logs, JSON results, atomic writes.

Everything here converts between the SI arrays of the model and what users keep on disk.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import data
from pneuleg_jax.hop_params import Body, body_from_dict
from pneuleg_jax.params import (
    Gains,
    Params,
    Scenario,
    gains_from_dict,
    params_from_dict,
    scenario_from_dict,
)
from pneuleg_jax.rollout import Trajectory


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``, so
    a failure never leaves a half-written file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no inf/nan; null means "not reached" / "undefined"
    return value


def write_json(path: str | Path, obj: Mapping[str, Any]) -> None:
    """Write ``obj`` as indented JSON, atomically; non-finite floats become ``null``."""
    atomic_write_text(path, json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n")


def trajectory_log(traj: Trajectory, meta: Mapping[str, object] | None = None) -> data.RigLog:
    """A rig log (CONTRACT.md) of a simulated trajectory: one row per controller period."""
    a = {name: np.asarray(value, dtype=float) for name, value in traj._asdict().items()}
    return data.make_log(
        a["t"], a["z"], a["p1"], a["p2"], a["u1"], a["u2"], v=a["v"], meta=dict(meta or {})
    )


def write_trajectory(
    path: str | Path, traj: Trajectory, stroke: float, meta: Mapping[str, object] | None = None
) -> None:
    """Write ``traj`` as ``trajectory.csv`` in the canonical log form."""
    data.write_log(path, trajectory_log(traj, meta), stroke=stroke)


def prepare_out(out: str | Path) -> Path:
    """Create the output folder ``out`` (and its parents) and return it."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"output folder {out}: cannot create it ({exc.strerror})") from None
    if not os.access(out, os.W_OK):
        raise ValueError(f"output folder {out}: not writable")
    return out


# --- the parameter, gains and scenario files (CONTRACT.md) ---------------------------------
def read_json_object(path: str | Path, what: str) -> dict[str, Any]:
    """Read a flat JSON object from ``path``, refusing anything else with a ``ValueError``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{what} file {path}: cannot read ({exc.strerror})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"{what} file {path}: not valid JSON ({exc.msg}, line {exc.lineno})"
        ) from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} file {path}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _from_file(path: str | Path, what: str, build: Any) -> Any:
    try:
        return build(read_json_object(path, what))
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(
            msg if msg.startswith(f"{what} file") else f"{what} file {path}: {msg}"
        ) from None


def load_params(path: str | Path, allow_unusual: bool = False) -> Params:
    """Read ``params.json`` (CONTRACT.md): a flat object of SI values keyed by MODEL.md symbols;
    a value outside :data:`pneuleg_jax.params.PLAUSIBLE` is refused unless ``allow_unusual``."""
    return _from_file(path, "params", lambda d: params_from_dict(d, allow_unusual))


def load_gains(path: str | Path, allow_unusual: bool = False) -> Gains:
    """Read ``gains.json`` (CONTRACT.md): every gain and ``Tc`` given; other keys (the plant the
    gains were tuned on, ``plant``; the firmware's dead band, ``dead_band_J``) ignored; a ``Tc``
    outside :data:`pneuleg_jax.params.GAINS_PLAUSIBLE` refused unless ``allow_unusual``."""
    return _from_file(path, "gains", lambda d: gains_from_dict(d, False, allow_unusual))


def load_body(path: str | Path | None) -> Body:
    """The hopping rig's body (HOPPING.md) from ``params.json``'s rig keys; its plant keys are
    ignored here. ``None`` (no params file): HOPPING.md's defaults."""
    if path is None:
        return Body()
    return _from_file(path, "params", body_from_dict)


def load_scenario(path: str | Path, params: Params) -> Scenario:
    """Read a scenario JSON file (keys of :class:`pneuleg_jax.params.Scenario`, SI, gauge
    pressures)."""
    return _from_file(path, "scenario", lambda d: scenario_from_dict(d, params))
