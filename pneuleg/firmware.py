"""Firmware export: the controller's constants in TI IQmath Q formats, the C header the firmware
(``firmware/pneuleg_ctrl.c``) includes, and a bit-exact emulation of its fixed-point arithmetic
for closed-loop co-simulation with the sensors' quantisation.

Fixed point, as IQmath does it on the TMS320F2812: a quantity ``x`` in format ``Qn`` is the
int32 ``round(x 2^n)``; its range is ``[-2^(31-n), (2^31 - 1) 2^-n]``, its resolution ``2^-n``. A
product of ``a`` (``Qa``) and ``b`` (``Qb``) into ``Qr`` is ``(int64 a * b) >> (Qa + Qb - Qr)``:
the shift truncates towards minus infinity (the C28x's arithmetic shift), as ``_IQNmpy`` does.
Sums and differences in one format are exact while they stay in range.

Q rule (auto mode). Each runtime quantity has a documented bound (:func:`quantity_bounds`) and
gets the largest Q in ``[1, 30]`` (IQmath's ``_IQ1`` .. ``_IQ30``) whose range holds it:

    z   position and the chamber lengths h1 = s + z10 - z, h2 = z + z20   [m]
    p   gauge pressures (the PSE520's accepted range)                      [Pa]
    ph  products p h and their differences p_d h_d - p h                  [Pa m]
    e   energy errors dE_i = E_id - E_i and their one-period differences  [J]
    u   the command sum u_0 + K_p dE + (K_d/T_c) (dE - dE_prev)          [V]

A constant that is added to or compared with a runtime quantity is stored in that quantity's
format (``s z10 z20 z_d`` in ``z``; ``p_1d p_2d`` in ``p``; ``dE_i`` in ``e``; ``u_0`` and the
0..10 V limits in ``u``). A constant that only multiplies (``A/(k-1)``, ``K_p``, ``K_d/T_c``), or
is exported for information only (``A k T_c K_d``), gets the best Q for its own value. With
``q=N`` (``--q N``) everything is in ``QN``, IQmath's ``GLOBAL_Q`` style; a constant or a
quantity bound that does not fit is refused with its value, the format and the format's range.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import data.sensors as sensors
from data.io import load_gains
from pneuleg_jax import loop, plant
from pneuleg_jax.constants import U_MAX, U_MIN
from pneuleg_jax.controller import Controller, chamber_energies
from pneuleg_jax.flow import flow_law
from pneuleg_jax.params import Gains, Params, Scenario, as_dict, check_gains
from pneuleg_jax.rollout import Trajectory, row
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings

Q_MIN = 1
Q_MAX = 30
"""IQmath's formats: ``_IQ1`` .. ``_IQ30`` (32-bit signed)."""

QUANTITIES = ("z", "p", "ph", "e", "u")
HEADER_NAME = "pneuleg_gains.h"
JSON_NAME = "pneuleg_gains.json"


# --- Q numbers --------------------------------------------------------------------------------
def q_range(q: int) -> tuple[float, float]:
    """``(lowest, highest)`` value of the int32 format ``Qq``."""
    return -(2.0 ** (31 - q)), (2**31 - 1) / 2.0**q


def _fits(value: float, q: int) -> bool:
    return -(2**31) <= math.floor(value * 2.0**q + 0.5) <= 2**31 - 1


def best_q(value: float, name: str) -> int:
    """The largest ``Q`` in ``[Q_MIN, Q_MAX]`` whose range holds ``value`` (a bound or a
    constant); refuses one that fits none."""
    for q in range(Q_MAX, Q_MIN - 1, -1):
        if _fits(value, q):
            return q
    lo, hi = q_range(Q_MIN)
    raise ValueError(
        f"{name} = {value:.6g} does not fit any IQmath format (Q{Q_MIN} holds [{lo:g}, {hi:g}])"
    )


def to_iq(value: float, q: int, name: str) -> int:
    """``value`` as a ``Qq`` integer, rounded to nearest; refuses one outside the range."""
    if not _fits(value, q):
        lo, hi = q_range(q)
        raise ValueError(f"{name} = {value:.6g} does not fit Q{q} (range [{lo:.10g}, {hi:.10g}])")
    return math.floor(value * 2.0**q + 0.5)


# --- the gains file, strictly -----------------------------------------------------------------
def read_gains_strict(path: str | Path, allow_unusual: bool = False) -> Gains:
    """Read ``gains.json`` (CONTRACT.md) as every command does (``data.io.load_gains``): every
    gain and ``Tc`` present (firmware must not run a default it was not given), numbers, finite,
    gains >= 0, ``Tc > 0`` (and plausible unless ``allow_unusual``); other keys ignored."""
    return load_gains(path, allow_unusual)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# --- the firmware constants -------------------------------------------------------------------
class Constant(NamedTuple):
    """One header constant: exact value, its Q format and the stored integer."""

    name: str  # C macro stem, e.g. "KP1" -> PNEULEG_KP1, PNEULEG_KP1_Q, PNEULEG_KP1_IQ
    value: float  # SI value
    unit: str
    q: int
    iq: int  # round(value 2^q)
    doc: str

    @property
    def stored(self) -> float:
        """The value the fixed-point firmware actually holds."""
        return self.iq / 2.0**self.q


class FirmwareSpec(NamedTuple):
    """Everything the header says: constants, the runtime quantities' formats and bounds, and
    what it was made from."""

    constants: dict[str, Constant]
    q: dict[str, int]  # runtime quantity -> Q
    bounds: dict[str, float]  # runtime quantity -> the bound its Q holds (SI)
    inputs: dict[str, tuple[float, float]]  # "z", "p": the range inputs are clamped to (SI)
    global_q: int | None  # the requested --q, or None (auto)
    provenance: dict[str, Any]

    def iq(self, name: str) -> int:
        return self.constants[name].iq

    def cq(self, name: str) -> int:
        return self.constants[name].q


def quantity_bounds(p: Params, g: Gains, sc: Scenario) -> dict[str, float]:
    """The largest magnitude each runtime quantity can take (module docstring), SI.

    ``z`` : the stroke plus the log reader's tolerance, and the longest chamber length
    ``s + max(z10, z20)`` plus that tolerance. ``p`` : the PSE520's accepted range
    (``data.sensors``) and the set points. ``ph`` : twice ``p h`` (a difference of two).
    ``e`` : twice ``A/(k-1) ph + |dE|`` (the one-period difference). ``u`` : ``u_0`` plus both
    PD terms at their bounds, the larger channel.
    """
    tol = sensors.POSITION_TOLERANCE_M
    h = p.s + max(p.z10, p.z20) + tol
    z = max(p.s + tol, h)
    pres = max(sensors.PRESSURE_LOG_MAX_PA, -sensors.PRESSURE_LOG_MIN_PA, abs(sc.p1d), abs(sc.p2d))
    ph = 2.0 * pres * h
    c = abs(p.A / (p.k - 1.0))
    e_one = c * ph + max(abs(g.dE1), abs(g.dE2))
    e = 2.0 * e_one
    u = max(
        abs(p.u0) + abs(kp) * e_one + abs(kd / g.Tc) * e
        for kp, kd in ((g.Kp1, g.Kd1), (g.Kp2, g.Kd2))
    )
    return {"z": z, "p": pres, "ph": ph, "e": e, "u": u}


def input_ranges(p: Params, sc: Scenario) -> dict[str, tuple[float, float]]:
    """What the firmware clamps its float inputs to before conversion (a reading outside is a
    sensor fault): ``z`` the stroke plus the log reader's tolerance [m], ``p`` the PSE520's
    accepted gauge range, widened to the set points [Pa]. Inside these, no quantity leaves the
    bounds of :func:`quantity_bounds`."""
    tol = sensors.POSITION_TOLERANCE_M
    p_hi = max(sensors.PRESSURE_LOG_MAX_PA, sc.p1d, sc.p2d)
    p_lo = min(sensors.PRESSURE_LOG_MIN_PA, sc.p1d, sc.p2d)
    return {"z": (-tol, p.s + tol), "p": (p_lo, p_hi)}


# name, value(p, g, sc), unit, format ("own" or a runtime quantity), description
_CONSTANTS = (
    ("A", lambda p, g, sc: p.A, "m^2", "own", "effective piston area"),
    ("S", lambda p, g, sc: p.s, "m", "z", "stroke"),
    ("Z10", lambda p, g, sc: p.z10, "m", "z", "upper dead volume as piston travel"),
    ("Z20", lambda p, g, sc: p.z20, "m", "z", "lower dead volume as piston travel"),
    ("K", lambda p, g, sc: p.k, "-", "own", "ratio of specific heats"),
    ("U0", lambda p, g, sc: p.u0, "V", "u", "valve null voltage"),
    ("TC", lambda p, g, sc: g.Tc, "s", "own", "controller period"),
    ("KP1", lambda p, g, sc: g.Kp1, "V/J", "own", "proportional gain, valve 1"),
    ("KP2", lambda p, g, sc: g.Kp2, "V/J", "own", "proportional gain, valve 2"),
    ("KD1", lambda p, g, sc: g.Kd1, "V s/J", "own", "derivative gain, valve 1"),
    ("KD2", lambda p, g, sc: g.Kd2, "V s/J", "own", "derivative gain, valve 2"),
    ("DE1", lambda p, g, sc: g.dE1, "J", "e", "energy offset, chamber 1 (eq. 16)"),
    ("DE2", lambda p, g, sc: g.dE2, "J", "e", "energy offset, chamber 2 (eq. 16)"),
    ("ZD", lambda p, g, sc: sc.zd, "m", "z", "desired position"),
    ("P1D", lambda p, g, sc: sc.p1d, "Pa", "p", "desired upper pressure, gauge"),
    ("P2D", lambda p, g, sc: sc.p2d, "Pa", "p", "desired lower pressure, gauge"),
    # derived: what the fixed-point step multiplies and adds with
    ("CE", lambda p, g, sc: p.A / (p.k - 1.0), "m^2", "own", "A/(k-1): energy per p h"),
    ("L1", lambda p, g, sc: p.s + p.z10, "m", "z", "s + z10: h1 = L1 - z"),
    ("KDT1", lambda p, g, sc: g.Kd1 / g.Tc, "V/J", "own", "Kd1/Tc: gain on dE1 - dE1_prev"),
    ("KDT2", lambda p, g, sc: g.Kd2 / g.Tc, "V/J", "own", "Kd2/Tc: gain on dE2 - dE2_prev"),
    ("U_MIN", lambda p, g, sc: U_MIN, "V", "u", "lowest command (MPYE 0..10 V)"),
    ("U_MAX", lambda p, g, sc: U_MAX, "V", "u", "highest command (MPYE 0..10 V)"),
)


def firmware_spec(
    p: Params,
    g: Gains,
    sc: Scenario,
    q: int | None = None,
    provenance: Mapping[str, Any] | None = None,
    dead_band: tuple[float, float] = (0.0, 0.0),
) -> FirmwareSpec:
    """The header's constants and Q formats for plant ``p``, gains ``g`` and set points ``sc``;
    ``q`` forces one format for everything (refusing what does not fit), ``None`` chooses per
    quantity and constant (module docstring). ``dead_band``: the half-widths [J] of the dead
    band on each chamber's energy error (:func:`sensor_dead_band`; 0: none)."""
    for i, b in enumerate(dead_band, 1):
        if not (math.isfinite(b) and b >= 0.0):
            raise ValueError(f"dead band {i} = {b!r} J: must be a finite number >= 0")
    if q is not None and not (isinstance(q, int) and Q_MIN <= q <= Q_MAX):
        raise ValueError(f"--q {q}: IQmath formats are Q{Q_MIN} .. Q{Q_MAX}")
    check_gains(g)
    bounds = quantity_bounds(p, g, sc)
    formats: dict[str, int] = {}
    for name, bound in bounds.items():
        what = f"bound of quantity {name} ({_QUANTITY_DOC[name]})"
        if q is None:
            formats[name] = best_q(bound, what)
        else:
            to_iq(bound, q, what)  # refuses
            formats[name] = q
    constants = {}
    rows = [*_CONSTANTS, *(
        (f"DB{i}", lambda p, g, sc, b=b: b, "J", "e", f"dead band on energy error {i}")
        for i, b in enumerate(dead_band, 1)
    )]  # fmt: skip
    for name, fn, unit, fmt, doc in rows:
        value = float(fn(p, g, sc))
        if q is not None:
            cq = q
        elif fmt == "own":
            cq = best_q(value, name)
        else:
            cq = formats[fmt]
        constants[name] = Constant(name, value, unit, cq, to_iq(value, cq, name), doc)
    spec = FirmwareSpec(constants, formats, bounds, input_ranges(p, sc), q, dict(provenance or {}))
    _shifts(spec)  # refuses a format set the multiplies cannot realise
    return spec


_QUANTITY_DOC = {
    "z": "position and chamber lengths, m",
    "p": "gauge pressure, Pa",
    "ph": "p h and differences, Pa m",
    "e": "energy error and its difference, J",
    "u": "command before saturation, V",
}


def _shifts(spec: FirmwareSpec) -> dict[str, int]:
    """Right shifts of the fixed-point step's multiplies (must be >= 0, as in the C code)."""
    qz, qp, qph, qe, qu = (spec.q[k] for k in QUANTITIES)
    shifts = {"ph": qp + qz - qph, "e": spec.cq("CE") + qph - qe}
    for i in ("1", "2"):
        shifts[f"kp{i}"] = spec.cq(f"KP{i}") + qe - qu
        shifts[f"kdt{i}"] = spec.cq(f"KDT{i}") + qe - qu
    bad = {k: v for k, v in shifts.items() if v < 0}
    if bad:
        raise ValueError(f"Q formats give a negative multiply shift {bad}: choose a smaller --q")
    return shifts


# --- files ------------------------------------------------------------------------------------
def _c_int32(n: int) -> str:
    return "(INT32_C(-2147483647) - 1)" if n == -(2**31) else f"INT32_C({n})"


def c_header(spec: FirmwareSpec) -> str:
    """The text of ``pneuleg_gains.h``: every constant as a double literal (``PNEULEG_X``), its
    Q (``PNEULEG_X_Q``) and its IQmath integer (``PNEULEG_X_IQ``); the runtime formats
    ``PNEULEG_Q_Z`` .. ``PNEULEG_Q_U``; a comment saying what it was made from."""
    prov = spec.provenance
    lines = [
        "/* pneuleg_gains.h: constants of the energy-PD controller in firmware/pneuleg_ctrl.c.",
        " * GENERATED by `pneuleg export`; do not edit: re-export from the gains file instead.",
        " *",
    ]
    for key in ("pneuleg_version", "gains_file", "gains_sha256", "params_file", "params_sha256",
                "scenario_file", "scenario_sha256"):  # fmt: skip
        if key in prov:
            lines.append(f" * {key}: {prov[key]}")
    for key in ("params", "gains", "scenario"):
        if key in prov:
            body = " ".join(f"{k}={v!r}" for k, v in prov[key].items())
            lines += _wrap(f"{key} (SI, gauge Pa): {body}")
    mode = (
        f"all in Q{spec.global_q} (--q {spec.global_q}, GLOBAL_Q style)"
        if spec.global_q is not None
        else "per quantity and constant, the largest Q in [1, 30] that holds its range"
    )
    lines += [" *", *_wrap(f"Q formats: {mode}.")]
    lines += [
        " * A value x in Qn is the int32 round(x 2^n); a product into Qr is",
        " * ((int64) a * b) >> (Qa + Qb - Qr), truncating as IQmath's _IQNmpy does.",
        " */",
        "#ifndef PNEULEG_GAINS_H",
        "#define PNEULEG_GAINS_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Runtime quantities: Q format and the bound (SI) it was chosen to hold. */",
    ]
    for name in QUANTITIES:
        lo, hi = q_range(spec.q[name])
        lines.append(
            f"#define PNEULEG_Q_{name.upper()} {spec.q[name]}"
            f" /* {_QUANTITY_DOC[name]}: |x| <= {spec.bounds[name]:.6g} in [{lo:g}, {hi:g}] */"
        )
    lines.append("/* Float inputs are clamped to these ranges (SI) before conversion. */")
    for name in ("z", "p"):
        lo, hi = spec.inputs[name]
        lines.append(f"#define PNEULEG_{name.upper()}_IN_MIN {_c_double(lo)}")
        lines.append(f"#define PNEULEG_{name.upper()}_IN_MAX {_c_double(hi)}")
    lines += ["", "/* Constants: value, Q format, IQmath integer (stored value in the comment). */"]
    for c in spec.constants.values():
        err = c.stored - c.value
        lines += [
            f"/* {c.name}: {c.doc} [{c.unit}]; stored {c.stored:.10g} (error {err:+.3g}) */",
            f"#define PNEULEG_{c.name} {_c_double(c.value)}",
            f"#define PNEULEG_{c.name}_Q {c.q}",
            f"#define PNEULEG_{c.name}_IQ {_c_int32(c.iq)}",
        ]
    lines += ["", "#endif /* PNEULEG_GAINS_H */", ""]
    return "\n".join(lines)


def _c_double(value: float) -> str:
    text = repr(float(value))
    if not any(ch in text for ch in ".en"):
        text += ".0"
    return f"({text})" if text.startswith("-") else text


def _wrap(text: str, width: int = 99) -> list[str]:
    """``text`` as C comment lines (`` * ``), continuation lines indented."""
    out, line = [], " *"
    for word in text.split():
        if len(line) + 1 + len(word) > width and line.strip() != "*":
            out.append(line)
            line = " *  "
        line = f"{line} {word}"
    return out + [line]


def export_json(spec: FirmwareSpec) -> dict[str, Any]:
    """The same content as the header, as a JSON-ready dict."""
    return {
        "q_mode": "auto" if spec.global_q is None else f"Q{spec.global_q}",
        "quantities": {
            name: {"q": spec.q[name], "bound": spec.bounds[name], "doc": _QUANTITY_DOC[name]}
            for name in QUANTITIES
        },
        "constants": {
            c.name: {
                "value": c.value,
                "unit": c.unit,
                "q": c.q,
                "iq": c.iq,
                "stored": c.stored,
                "error": c.stored - c.value,
                "doc": c.doc,
            }
            for c in spec.constants.values()
        },
        "provenance": spec.provenance,
    }


def provenance(
    p: Params,
    g: Gains,
    sc: Scenario,
    *,
    gains_file: str | Path | None = None,
    params_file: str | Path | None = None,
    scenario_file: str | Path | None = None,
) -> dict[str, Any]:
    """What an export was made from: the files and their SHA-256, the values, the version."""
    from pneuleg_jax import __version__

    prov: dict[str, Any] = {"pneuleg_version": __version__}
    for key, path in (("gains", gains_file), ("params", params_file), ("scenario", scenario_file)):
        if path is not None:
            prov[f"{key}_file"] = str(path)
            prov[f"{key}_sha256"] = file_sha256(path)
        elif key != "gains":
            prov[f"{key}_file"] = "defaults (MODEL.md / the paper)"
    prov.update(params=as_dict(p), gains=as_dict(g), scenario=as_dict(sc))
    return prov


# --- the fixed-point controller, bit-exact with firmware/pneuleg_ctrl.c -------------------------
class FixedState(NamedTuple):
    """The fixed-point controller's memory (int64 arrays holding int32 values)."""

    e1: jnp.ndarray  # previous dE_1, Q_e
    e2: jnp.ndarray  # previous dE_2, Q_e
    started: jnp.ndarray  # bool


def _require_x64() -> None:
    if jax.dtypes.canonicalize_dtype(jnp.int64) != jnp.int64:
        raise ValueError("the fixed-point emulation needs 64-bit integers: enable jax_enable_x64")


def _mpy(a, b, shift: int):
    """IQmath multiply: the int64 product shifted right (truncating towards -inf)."""
    return (a * b) >> shift


def to_q_input(x, q: int, lo: float, hi: float):
    """A measured value [SI] as the firmware's ``Qq`` input: clamped to ``[lo, hi]`` and
    truncated towards zero, as IQmath's ``_IQN(x)`` conversion does (``pneuleg_ctrl_q_step_f``)."""
    x = jnp.clip(jnp.asarray(x, jnp.float64), lo, hi)
    return jnp.trunc(x * 2.0**q).astype(jnp.int64)


def fixed_controller(spec: FirmwareSpec) -> Controller:
    """``(init, step)`` of the firmware's fixed-point controller: ``step(state, z_q, p1_q, p2_q)
    -> ((u1_q, u2_q), state)`` with the inputs in ``Q_z``/``Q_p`` and the commands in ``Q_u``
    (int64 arrays holding int32 values). Bit-exact with ``pneuleg_ctrl_q_step`` in C."""
    _require_x64()
    sh = _shifts(spec)
    i64 = jnp.int64
    c = {name: jnp.asarray(const.iq, i64) for name, const in spec.constants.items()}

    def energy_error(ph_d, p_q, h_q, ce, de, s_ph):
        ph = _mpy(p_q, h_q, s_ph)
        return _mpy(ce, ph_d - ph, sh["e"]) + de

    h1d = c["L1"] - c["ZD"]
    h2d = c["ZD"] + c["Z20"]
    ph1d = _mpy(c["P1D"], h1d, sh["ph"])
    ph2d = _mpy(c["P2D"], h2d, sh["ph"])

    def init() -> FixedState:
        zero = jnp.zeros((), i64)
        return FixedState(zero, zero, jnp.zeros((), bool))

    def command(e, e_prev, started, i):
        de = jnp.where(started, e - e_prev, 0)
        u = c["U0"] + _mpy(c[f"KP{i}"], e, sh[f"kp{i}"]) + _mpy(c[f"KDT{i}"], de, sh[f"kdt{i}"])
        return jnp.clip(u, c["U_MIN"], c["U_MAX"])

    def band(e, b):  # the dead band: zero within +-b (pneuleg_ctrl.c, band_q)
        return jnp.where(jnp.abs(e) > b, e, 0)

    def step(state: FixedState, z_q, p1_q, p2_q):
        z_q, p1_q, p2_q = (jnp.asarray(v, i64) for v in (z_q, p1_q, p2_q))
        e1 = energy_error(ph1d, p1_q, c["L1"] - z_q, c["CE"], c["DE1"], sh["ph"])
        e2 = energy_error(ph2d, p2_q, z_q + c["Z20"], c["CE"], c["DE2"], sh["ph"])
        e1, e2 = band(e1, c["DB1"]), band(e2, c["DB2"])
        u1 = command(e1, state.e1, state.started, "1")
        u2 = command(e2, state.e2, state.started, "2")
        return (u1, u2), FixedState(e1, e2, jnp.ones((), bool))

    return Controller(init, step)


def firmware_controller(spec: FirmwareSpec) -> Controller:
    """The firmware as the loop sees it: :func:`fixed_controller` behind its input conversion
    (:func:`to_q_input`, the clamps of ``spec.inputs``) and its output scaling, so
    ``step(state, z, p1, p2)`` takes the measured position [m] and gauge pressures [Pa] and
    commands volts, as ``pneuleg_ctrl_q_step_f`` does."""
    init, step = fixed_controller(spec)
    qz, qp, qu = spec.q["z"], spec.q["p"], spec.q["u"]
    bz, bp = spec.inputs["z"], spec.inputs["p"]

    def step_f(c, z, p1, p2):
        (u1q, u2q), c = step(
            c, to_q_input(z, qz, *bz), to_q_input(p1, qp, *bp), to_q_input(p2, qp, *bp)
        )
        return (u1q / 2.0**qu, u2q / 2.0**qu), c

    return Controller(init, step_f)


def run_fixed_controller(spec: FirmwareSpec, z_q, p1_q, p2_q) -> tuple[np.ndarray, np.ndarray]:
    """Commands ``(u1_q, u2_q)`` (``Q_u`` integers) of the fixed-point controller on traces of
    ``Q_z``/``Q_p`` integer inputs, one per period."""
    init, step = fixed_controller(spec)

    def body(state, meas):
        u, state = step(state, *meas)
        return state, u

    args = tuple(jnp.asarray(np.asarray(v, np.int64)) for v in (z_q, p1_q, p2_q))
    _, (u1, u2) = jax.lax.scan(body, init(), args)
    return np.asarray(u1), np.asarray(u2)


# --- sensors and the co-simulation ------------------------------------------------------------
def measure(z, p1, p2):
    """What the DSP reads (:func:`data.sensors.quantise`): the encoder's grid and the 12-bit
    converter, without noise."""
    return sensors.quantise(z, p1, p2)


DEAD_BAND_FACTOR = 1.0
"""The default dead band's half-width in units of the sensors' energy resolution
(:func:`energy_resolution`). At rest the quantised loop limit-cycles between neighbouring
converter codes; measured in the co-simulation (paper's scenario, 2 s, switchings counted from
1 s on): without a band the paper's gains switch u1/u2 527/681 times a second, nominally tuned
ones 18/601, robust ones 111/408; a band of 0.5 resolution steps silences all three, and the
nominally tuned gains' 1.7 um overshoot falls to 0.16 um. The default doubles the smallest
width that worked; the demo scans the width in the loop for its own gains (firmware section)."""


def energy_resolution(p: Params, sc: Scenario) -> tuple[float, float]:
    """The step [J] of each chamber's energy error as the DSP sees it near the set point: one
    converter code (``data.sensors.PRESSURE_LSB_PA``) plus one encoder count, each through the
    energy of eq. 9 at ``z_d`` and the set pressures."""
    zd, lsb, res = sc.zd, sensors.PRESSURE_LSB_PA, sensors.ENCODER_RESOLUTION_M
    E = chamber_energies(zd, sc.p1d, sc.p2d, p)
    dp = chamber_energies(zd, sc.p1d + lsb, sc.p2d + lsb, p)
    dz = chamber_energies(zd + res, sc.p1d, sc.p2d, p)
    return tuple(  # type: ignore[return-value]
        abs(float(a) - float(e)) + abs(float(b) - float(e))
        for e, a, b in zip(E, dp, dz, strict=True)
    )


def sensor_dead_band(
    p: Params, sc: Scenario, factor: float = DEAD_BAND_FACTOR
) -> tuple[float, float]:
    """Dead band half-widths [J]: ``factor`` times :func:`energy_resolution`. Inside the band the
    energy error counts as zero (both PD terms: the command stays at ``u_0``), outside it is
    used unchanged. The energies may rest anywhere inside the band: a pressure error of about
    ``factor`` converter codes, and the piston may stick a little shorter of ``z_d``."""
    return tuple(factor * r for r in energy_resolution(p, sc))  # type: ignore[return-value]


def switchings_per_s(u: jnp.ndarray, Tc: float, t_from: float) -> float:
    """How often a command changes [1/s] from ``t_from`` on (a valve chattering at rest)."""
    x = np.asarray(u)[round(t_from / Tc) :]
    return float(np.count_nonzero(x[1:] != x[:-1]) / max((x.size - 1) * Tc, Tc))


class CoSimulation(NamedTuple):
    """A closed loop with the firmware in it: the plant's trajectory and what the DSP read."""

    traj: Trajectory  # true plant states; u1 u2 as the firmware commanded them [V]
    z_meas: jnp.ndarray  # encoder reading [m]
    p1_meas: jnp.ndarray  # ADC reading, gauge [Pa]
    p2_meas: jnp.ndarray  # ADC reading, gauge [Pa]


def cosimulate(
    p: Params,
    sc: Scenario,
    spec: FirmwareSpec,
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
    *,
    quantise_sensors: bool = True,
) -> CoSimulation:
    """The paper's loop with the firmware's fixed-point controller (``spec``'s Q formats and
    constants; its ``TC`` the period) in place of the float64 one; with ``quantise_sensors`` the
    controller reads the encoder and the 12-bit converter (``data.sensors.DSP``) instead of the
    true state. The loop is :func:`pneuleg_jax.loop.run` on the clamped rig."""
    Tc = spec.constants["TC"].value
    law = flow_law(p, st.flow, st.pr_lam)
    zero = jnp.zeros(())
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p)
    ctrl = firmware_controller(spec)
    sensor = sensors.DSP if quantise_sensors else loop.IDEAL

    @jax.jit
    def run(y0):
        return loop.run(
            plant.clamped_rig(y0, Tc, p, st, law),
            ctrl,
            n_periods,
            sensor=sensor,
            record=lambda y, u, measured: (*row(y, *u), *measured),
        ).rows

    rows = run(y0)
    traj = Trajectory(jnp.arange(n_periods + 1) * Tc, *rows[:9])
    return CoSimulation(traj, *rows[9:])


__all__ = [
    "CoSimulation",
    "Constant",
    "FirmwareSpec",
    "HEADER_NAME",
    "JSON_NAME",
    "c_header",
    "cosimulate",
    "energy_resolution",
    "sensor_dead_band",
    "switchings_per_s",
    "export_json",
    "firmware_spec",
    "firmware_controller",
    "fixed_controller",
    "measure",
    "provenance",
    "quantity_bounds",
    "read_gains_strict",
    "run_fixed_controller",
    "to_iq",
    "to_q_input",
]
