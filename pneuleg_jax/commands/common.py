"""Options and loaders shared by the subcommands."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..params import (
    PAPER_GAINS,
    Gains,
    Params,
    Scenario,
    as_dict,
    check_scenario,
    load_gains,
    load_params,
    load_scenario,
    read_json_object,
)
from ..settings import FLOW_FORMS, Settings


def add_out(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument("--out", default=default, metavar="DIR", help=f"output folder ({default})")


def add_model(
    parser: argparse.ArgumentParser, *, gains: bool = True, scenario: bool = True
) -> None:
    """``--params``, ``--gains``, ``--scenario`` and the numerical settings."""
    parser.add_argument("--params", metavar="F", help="params.json (partial is fine; SI)")
    if gains:
        parser.add_argument("--gains", metavar="F", help="gains.json (default: the paper's)")
    if scenario:
        parser.add_argument("--scenario", metavar="F", help="scenario JSON (default: the paper's)")
    parser.add_argument("--flow", choices=FLOW_FORMS, default="iso6358", help="valve flow form")
    parser.add_argument(
        "--n-sub", type=int, default=Settings().n_sub, metavar="N", help="RK4 substeps per Tc"
    )


def load_model(args: argparse.Namespace) -> tuple[Params, Gains, Scenario, Settings]:
    """The plant, gains, scenario and settings the options name (defaults: MODEL.md, the paper)."""
    params = load_params(args.params) if args.params else Params()
    gains = load_gains(args.gains) if getattr(args, "gains", None) else PAPER_GAINS
    scenario_file = getattr(args, "scenario", None)
    scenario = load_scenario(scenario_file, params) if scenario_file else Scenario()
    check_scenario(scenario, params)
    if args.n_sub < 1:
        raise ValueError(f"--n-sub {args.n_sub}: must be >= 1")
    return params, gains, scenario, Settings(flow=args.flow, n_sub=args.n_sub)


def n_periods(t_final: float, Tc: float) -> int:
    """Number of controller periods in ``t_final`` [s]; refuses a non-positive or non-finite one."""
    if not math.isfinite(t_final) or t_final <= 0:
        raise ValueError(f"--t-final {t_final:g}: must be a positive number of seconds")
    n = round(t_final / Tc)
    if n < 1 or abs(n * Tc - t_final) > 1e-9 * max(1.0, t_final):
        raise ValueError(f"--t-final {t_final:g}: must be a whole number of periods Tc = {Tc:g} s")
    return n


# --- which plant a gains file was tuned on ----------------------------------------------------
PLANT_KEY = "plant"
"""The extra key of ``gains.json`` recording the plant the gains were tuned on (CONTRACT.md
allows extra keys; the flat gain keys stay as they are)."""

DEFAULT_PLANT = "defaults (MODEL.md)"


def plant_sha256(p: Params) -> str:
    """SHA-256 of the plant's canonical values: ``as_dict(p)`` as JSON with sorted keys and
    Python's shortest round-trip float text. Two files giving the same values (whatever their
    formatting, order or omitted defaults) give the same checksum."""
    text = json.dumps(as_dict(p), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def plant_record(p: Params, params_file: str | Path | None = None) -> dict[str, Any]:
    """What ``gains.json`` says of the plant it was tuned on: its values, their canonical
    checksum, and the params file (with the SHA-256 of its bytes) when one was given."""
    from ..export import file_sha256

    rec: dict[str, Any] = {"params": as_dict(p), "sha256": plant_sha256(p)}
    if params_file is None:
        rec["params_file"] = DEFAULT_PLANT
    else:
        rec["params_file"] = str(params_file)
        rec["params_file_sha256"] = file_sha256(params_file)
    return rec


def gains_with_plant(g: Gains, p: Params, params_file: str | Path | None = None) -> dict:
    """The contents of a ``gains.json``: the flat gains plus the plant record."""
    return {**as_dict(g), PLANT_KEY: plant_record(p, params_file)}


def plant_mismatch(
    gains_obj: Mapping[str, Any], p: Params, params_file: str | Path | None = None
) -> str | None:
    """A one-line description of how ``p`` differs from the plant ``gains_obj`` (a gains file's
    JSON object) was tuned on, or ``None`` when they agree or the file records no plant (an
    older file: nothing to compare with)."""
    rec = gains_obj.get(PLANT_KEY)
    if not isinstance(rec, Mapping) or not isinstance(rec.get("params"), Mapping):
        return None
    values = rec["params"]
    here = as_dict(p)
    differ = []
    for name, v in values.items():
        try:
            if name in here and not math.isclose(float(v), here[name], rel_tol=1e-12):
                differ.append(f"{name} {float(v):.6g} -> {here[name]:.6g}")
        except (TypeError, ValueError):
            differ.append(f"{name} {v!r} -> {here[name]:.6g}")
    if not differ:
        return None
    tuned_on = rec.get("params_file", "?")
    now = DEFAULT_PLANT + ", no --params" if params_file is None else str(params_file)
    more = f" and {len(differ) - 3} more" if len(differ) > 3 else ""
    return (
        f"the gains were tuned on another plant ({tuned_on}) than the one evaluated ({now}):"
        f" {', '.join(differ[:3])}{more}"
    )


def warn_if_other_plant(command: str, gains_file: str | None, p: Params, params_file) -> None:
    """One warning line on stderr when ``gains_file`` records a plant other than ``p``."""
    if not gains_file:
        return
    try:
        obj = read_json_object(gains_file, "gains")
    except ValueError:
        return  # the gains reader has already refused it, or will
    msg = plant_mismatch(obj, p, params_file)
    if msg:
        sys.stderr.write(f"pneuleg {command}: warning: {msg}\n")
