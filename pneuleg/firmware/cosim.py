"""The firmware in the loop: the paper's loop with the fixed-point controller reading the DSP's
sensors (:data:`data.sensors.DSP`), the dead band that quiets the valves at rest, and the
valves' switching rate."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import data.sensors as sensors
from pneuleg_jax import loop, plant
from pneuleg_jax.controller import chamber_energies
from pneuleg_jax.flow import flow_law
from pneuleg_jax.params import Params, Scenario
from pneuleg_jax.rollout import Trajectory, row
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings

from .fixed import firmware_controller
from .spec import FirmwareSpec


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
