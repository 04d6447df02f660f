"""The firmware's fixed-point controller, bit-exact with ``firmware/pneuleg_ctrl.c``: IQmath's
arithmetic (:mod:`pneuleg.firmware.spec`) emulated on int64 arrays, and the same behind
its input conversion, as the closed loop (:func:`pneuleg_jax.loop.run`) drives it."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax.controller import Controller

from .spec import FirmwareSpec, _shifts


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
