"""Options and loaders shared by the subcommands."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from data import io
from data.io import load_gains, load_params, load_scenario, read_json_object
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.params import (
    PAPER_GAINS,
    Gains,
    Params,
    Scenario,
    as_dict,
    check_scenario,
    unusual,
)
from pneuleg_jax.settings import FLOW_FORMS, Settings


@contextmanager
def flag_names(flags: Mapping[str, str]) -> Iterator[None]:
    """Map a library's ``ValueError`` about an argument (``"starts = 0: must be >= 1"``,
    ``"vary: ..."``) to the command line's flag (``"--starts 0: must be >= 1"``): the library
    speaks in its own terms, the CLI in its flags."""
    try:
        yield
    except ValueError as exc:
        text = str(exc)
        for name, flag in flags.items():
            for sep, to in ((" = ", " "), (": ", ": ")):
                if text.startswith(name + sep):
                    raise ValueError(flag + to + text[len(name + sep) :]) from None
        raise


def prepare_out(out: str | Path) -> Path:
    """``data.io.prepare_out`` with its refusal naming ``--out``."""
    try:
        return io.prepare_out(out)
    except ValueError as exc:
        text = str(exc)
        for what, flag_text in ((": cannot create it", ": cannot create the folder"),
                                (": not writable", ": folder is not writable")):  # fmt: skip
            head, sep, tail = text.partition(what)
            if sep and head.startswith("output folder "):
                raise ValueError(
                    f"--out {head[len('output folder ') :]}{flag_text}{tail}"
                ) from None
        raise


def add_out(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument("--out", default=default, metavar="DIR", help=f"output folder ({default})")


def add_model(
    parser: argparse.ArgumentParser, *, gains: bool = True, scenario: bool = True
) -> None:
    """``--params`` (with ``--allow-unusual``), ``--gains``, ``--scenario`` and the numerical
    settings."""
    add_params(parser)
    if gains:
        parser.add_argument("--gains", metavar="F", help="gains.json (default: the paper's)")
    if scenario:
        parser.add_argument("--scenario", metavar="F", help="scenario JSON (default: the paper's)")
    parser.add_argument("--flow", choices=FLOW_FORMS, default="iso6358", help="valve flow form")
    parser.add_argument(
        "--n-sub", type=int, default=Settings().n_sub, metavar="N", help="RK4 substeps per Tc"
    )


def add_params(parser: argparse.ArgumentParser, help: str = "params.json (partial is fine; SI)"):
    """``--params F`` and ``--allow-unusual``."""
    parser.add_argument("--params", metavar="F", help=help)
    parser.add_argument(
        "--allow-unusual",
        action="store_true",
        help="accept params (and gains Tc) values outside the plausible ranges of a rig (README)",
    )


def load_plant(args: argparse.Namespace) -> Params:
    """The plant ``--params`` names (MODEL.md's defaults without one)."""
    return load_params(args.params, args.allow_unusual) if args.params else Params()


def load_scenario_for(args: argparse.Namespace, params: Params) -> Scenario:
    """The scenario ``--scenario`` names (the paper's without one), checked against the plant;
    a misfit names the file at fault and where the plant came from."""
    path = getattr(args, "scenario", None)
    try:
        return load_scenario(path, params) if path else check_scenario(Scenario(), params)
    except ValueError as exc:
        where = "" if path else "the paper's scenario (no --scenario): "
        plant = f"params file {args.params}" if args.params else "MODEL.md's default plant"
        raise ValueError(f"{where}{exc} (the plant: {plant})") from None


def load_model(
    args: argparse.Namespace, scenario: bool = True
) -> tuple[Params, Gains, Scenario, Settings]:
    """The plant, gains, scenario and settings the options name (defaults: MODEL.md, the paper);
    ``scenario=False`` for a run that uses none (the paper's is returned unchecked)."""
    params = load_plant(args)
    gains = (
        load_gains(args.gains, args.allow_unusual) if getattr(args, "gains", None) else PAPER_GAINS
    )
    sc = load_scenario_for(args, params) if scenario else Scenario()
    if args.n_sub < 1:
        raise ValueError(f"--n-sub {args.n_sub}: must be >= 1")
    return params, gains, sc, Settings(flow=args.flow, n_sub=args.n_sub)


def n_periods(t_final: float, Tc: float) -> int:
    """Number of controller periods in ``t_final`` [s]; refuses a non-positive or non-finite one."""
    if not math.isfinite(t_final) or t_final <= 0:
        raise ValueError(f"--t-final {t_final:g}: must be a positive number of seconds")
    n = round(t_final / Tc)
    if n < 1 or abs(n * Tc - t_final) > 1e-9 * max(1.0, t_final):
        raise ValueError(f"--t-final {t_final:g}: must be a whole number of periods Tc = {Tc:g} s")
    return n


SEED_MAX = 2**63 - 1
"""Largest seed ``jax.random.key`` (and numpy's generator) takes: a signed 64-bit integer."""


def seed(text: str) -> int:
    """``--seed``: an integer in 0..:data:`SEED_MAX` (argparse type; refuses with one line)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(
            f"{text} is outside the valid seeds 0..{SEED_MAX} (2**63 - 1)"
        )
    return value


def available_memory() -> int | None:
    """Bytes of memory this machine can give a new allocation now (``MemAvailable``; the free
    physical pages where ``/proc/meminfo`` is missing), or less where a control group limits this
    process (``memory.max``); None if unknown."""
    found = []
    try:
        with open("/proc/meminfo") as fh:
            found += [int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("MemAvailable:")]
    except (OSError, ValueError, IndexError):
        pass
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            found.append(int(fh.read()))  # "max" (no limit) is not a number
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def check_memory(request: str, need: float, available: int | None = None) -> None:
    """Refuse, before anything is computed, a ``request`` (the options, as the user gave them)
    whose estimated memory ``need`` [bytes] exceeds what the machine has available."""
    have = available_memory() if available is None else available
    if have is not None and need > have:
        raise ValueError(
            f"{request}: needs about {_bytes(need)} of memory; this machine has"
            f" {_bytes(have)} available"
        )


def _bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError  # unreachable


def check_finite(traj: Any, params: Params, settings: Settings, gains: Gains | None = None) -> None:
    """Refuse to report a simulation that diverged: NaN or infinity, or a chamber below vacuum
    (``CommandError``, exit 3), naming where and its likely cause: an implausible value let
    through by ``--allow-unusual``, or a step too coarse for the plant."""
    from pneuleg.runtime import CommandError

    first = {}
    for name in ("z", "v", "p1", "p2"):
        a = np.asarray(getattr(traj, name))
        broken = ~np.isfinite(a) | ((a < -P_ATM) if name in ("p1", "p2") else False)
        if broken.any():
            first[name] = int(np.argmax(broken))
    if not first:
        return
    name = min(first, key=first.__getitem__)
    k = first[name]
    value = np.asarray(getattr(traj, name))[k]
    odd = unusual(params) + unusual(gains) if gains is not None else unusual(params)
    cause = (
        "; ".join(odd)
        if odd
        else f"an integration step too coarse for this plant (--n-sub {settings.n_sub})"
    )
    raise CommandError(
        f"the simulation diverged: {name} = {value:g} at t = {float(traj.t[k]):g} s (period"
        f" {k}); likely cause: {cause}; nothing written"
    )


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


def plant_record(
    p: Params, params_file: str | Path | None = None, name: str | None = None
) -> dict[str, Any]:
    """What ``gains.json`` says of the plant it was tuned on: its values, their canonical
    checksum, and the params file (with the SHA-256 of its bytes) when one was given, recorded
    as ``name`` (default: the path as given; a file written beside the gains is better named
    relative to them than by the run's staging path)."""
    from pneuleg.firmware import file_sha256

    rec: dict[str, Any] = {"params": as_dict(p), "sha256": plant_sha256(p)}
    if params_file is None:
        rec["params_file"] = DEFAULT_PLANT
    else:
        rec["params_file"] = str(params_file) if name is None else name
        rec["params_file_sha256"] = file_sha256(params_file)
    return rec


def gains_with_plant(
    g: Gains, p: Params, params_file: str | Path | None = None, name: str | None = None
) -> dict:
    """The contents of a ``gains.json``: the flat gains plus the plant record."""
    return {**as_dict(g), PLANT_KEY: plant_record(p, params_file, name)}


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
