"""Random rigs and experiments for the identification benchmark (a test fixture).

Not the bundled-log script (``data.generate_logs``) and not the identifier's assumptions: its
own integration (``N_SUB`` substeps a period; the identifier's default is 1), its own start
conventions (a closed-loop step from its first row with the spools at null, a step with a
pre-trigger that starts with them at null too, a log cut from a longer run, open-loop PRBS and
chirps from null, moves into a stop), its own sensors (pressure noise, converter resolution and
encoder count drawn per rig), per-valve nulls realised in the valve itself, and in a third of
the rigs an effect the identified model does not have (a chamber leak, a valve dead band of
0.1..0.3 V, or a pressure sensor lag of 1..3 ms). The physics of the plant itself (chambers,
flow, friction) is the model's: ``pneuleg_jax.plant.period``, driven with the valve's
effective command.

Truth ranges (issue 13): Fc 3..25 N, Fs/Fc 1..2, Bv 40..300 N s/m, tau_v 2..10 ms, flow gain
(Cd) +-30 % about the default, valve nulls 5 V +-0.15 V.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from data.generate_logs import experiment, leaky_rig
from data.logs import RigLog, make_log
from pneuleg_jax import Gains, Params, Scenario, Settings, loop, plant
from pneuleg_jax.controller import energy_pd

TC = 1e-3  # s
N_SUB = 6  # substeps per period of the truth's integration (the identifier: Settings().n_sub)
SETTINGS = Settings(n_sub=N_SUB)
DEFAULT = Params()
INITIAL_SPOOLS = "null"  # every run starts with both spools at null (``_scan``'s y0)
EFFECTS = ("leak", "dead_band", "sensor_lag")
KINDS = ("step_first_row", "step_pretrigger", "cut", "prbs", "chirp", "stop")


class Rig(NamedTuple):
    """A random rig: the plant, its valves' nulls [V], its sensors and its unmodelled effect."""

    p: Params  # u0 = 5 V: the nominal null the controller uses; the valves' own are below
    u0_1: float  # V
    u0_2: float  # V
    sigma_p: float  # Pa, pressure noise (1 sigma)
    lsb_p: float  # Pa, converter step
    count_z: float  # m, encoder count
    effect: str | None  # one of EFFECTS or None
    leak: float  # kg/(s Pa), laminar leak of each chamber
    dead_band: float  # V, full width
    lag: float  # s, pressure sensor time constant

    def truth(self) -> dict[str, float]:
        """The identified quantities' true values (SI)."""
        p = self.p
        return {
            "Fs": p.Fs,
            "Fc": p.Fc,
            "Bv": p.Bv,
            "tau_v": p.tau_v,
            "Cd": p.Cd,
            "u0_1": self.u0_1,
            "u0_2": self.u0_2,
            "G1": self.leak,
            "G2": self.leak,
        }


def draw_rig(rng: np.random.Generator, effect: str | None) -> Rig:
    Fc = rng.uniform(3.0, 25.0)
    p = DEFAULT._replace(
        Fc=Fc,
        Fs=Fc * rng.uniform(1.0, 2.0),
        Bv=math.exp(rng.uniform(math.log(40.0), math.log(300.0))),
        tau_v=rng.uniform(2e-3, 10e-3),
        Cd=DEFAULT.Cd * rng.uniform(0.7, 1.3),
    )
    return Rig(
        p=p,
        u0_1=5.0 + rng.uniform(-0.15, 0.15),
        u0_2=5.0 + rng.uniform(-0.15, 0.15),
        sigma_p=rng.uniform(0.5e3, 3e3),  # PSE520: repeatability 0.2 % F.S. = 2 kPa, about
        lsb_p=1e6 / 2 ** int(rng.choice([10, 12])),  # a 10- or 12-bit converter on 0..1 MPa
        count_z=float(rng.choice([5e-6, 1e-5, 2e-5])),
        effect=effect,
        # 10..60 kPa/s decay of a closed chamber at 0.3 MPa, mid-stroke
        leak=rng.uniform(0.7e-10, 4e-10) if effect == "leak" else 0.0,
        dead_band=rng.uniform(0.1, 0.3) if effect == "dead_band" else 0.0,
        lag=rng.uniform(1e-3, 3e-3) if effect == "sensor_lag" else 0.0,
    )


class Run(NamedTuple):
    """One experiment: recorded from row ``skip`` of ``n`` periods."""

    kind: str
    n: int  # periods simulated
    skip: int  # periods before the recording starts (a log cut from a longer run)
    sc: Scenario
    closed: bool
    pre: int  # periods of pre-trigger (valves commanded to the nominal null)
    u_open: np.ndarray  # (n, 2) V, open loop


def _start(rng, p: Params) -> tuple[float, float, float]:
    z0 = rng.uniform(0.03, 0.2)
    p10 = rng.uniform(0.15e6, 0.32e6)
    # Near the balance m g / A, within the static friction: the piston starts at rest.
    p20 = p10 + (p.m * p.g + rng.uniform(-0.5, 0.5) * p.Fs) / p.A
    return z0, p10, p20


def draw_run(rng: np.random.Generator, p: Params, duration: float, kind: str) -> Run:
    n = round(duration / TC)
    z0, p10, p20 = _start(rng, p)
    sc = Scenario(z0=z0, p10=p10, p20=p20)
    u_open = np.full((n, 2), 5.0)
    pre, skip, closed = 0, 0, kind in ("step_first_row", "step_pretrigger", "cut", "stop")
    if closed:
        zd = rng.uniform(0.03, 0.22)
        if kind == "stop":
            zd = float(rng.choice([0.0, p.s]))
        p1d = rng.uniform(0.18e6, 0.35e6)
        sign = 1.0 if zd >= z0 else -1.0
        p2d = p1d + (p.m * p.g + sign * 10.0) / p.A  # the controller's (nominal) balance
        if kind == "stop":
            p2d = p1d + (0.2e6 if zd > z0 else -0.15e6)
        sc = sc._replace(zd=zd, p1d=p1d, p2d=p2d)
        if kind == "step_pretrigger":
            pre = int(rng.integers(10, 100))
        if kind == "cut":
            skip = int(rng.integers(30, 300))
    else:
        a = rng.uniform(0.15, 0.5)
        if kind == "prbs":
            s = np.empty(n)
            i, level = 0, float(rng.choice([-1.0, 1.0]))
            while i < n:
                k = int(rng.integers(10, 80))
                s[i : i + k] = level
                level, i = -level, i + k
        else:
            t = np.arange(n) * TC
            f0, f1 = rng.uniform(0.5, 3.0), rng.uniform(8.0, 25.0)
            s = np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / t[-1] * t**2))
        u_open[:, 0] = 5.0 + a * s
        u_open[:, 1] = 5.0 - a * s
    return Run(kind, n + pre + skip, skip, sc, closed, pre, u_open)


def _dead_band(x, width):
    return jnp.sign(x) * jnp.maximum(jnp.abs(x) - 0.5 * width, 0.0)


def _dac(u):
    return jnp.round(jnp.clip(u, 0, 10) * 1e4) * 1e-4


def _sensors(s_lsb, count, lag, p10, p20) -> loop.Sensor:
    """The rig's sensors: the pressure sensors a first-order lag (time constant ``lag``, 0:
    none; state: the lagged gauge pressures, from the start's) plus the period's noise ``x``,
    through a converter of step ``s_lsb`` [Pa]; the encoder's count ``count`` [m]."""
    decay = jnp.where(lag > 0, jnp.exp(-TC / jnp.maximum(lag, 1e-9)), 0.0)

    def read(ps, observed, nz):
        z, p1, p2 = observed
        ps = decay * ps + (1.0 - decay) * jnp.stack([p1, p2])
        pm = jnp.round((ps + nz) / s_lsb) * s_lsb
        return (jnp.round(z / count) * count, pm[0], pm[1]), ps

    return loop.Sensor(lambda: jnp.stack([jnp.asarray(p10, float), jnp.asarray(p20, float)]), read)


def _valves(period, p: Params, nulls, width):
    """The rig's own valves: null ``nulls`` [V] and a dead band of full ``width`` [V]; the
    plant's valve (null ``p.u0``) gets the command that moves its spool as this valve's would."""

    def period_(y, u1, u2):
        e1 = p.u0 + _dead_band(u1 - nulls[0], width)
        e2 = p.u0 + _dead_band(u2 - nulls[1], width)
        return period(y, e1, e2)

    return period_


@partial(jax.jit, static_argnames=("closed",))
def _scan(rig_p, nulls, sensors, effect, sc, noise, u_open, pre, closed: bool):
    """The true rig over ``n`` samples (``noise``'s length) as :func:`pneuleg_jax.loop.run`:
    sensors (lag, noise, converter, encoder), the experiment's program (controller or recorded
    voltages, :func:`data.generate_logs.experiment`), the valves (own null, dead band), the
    plant, the leak (:func:`data.generate_logs.leak_period`)."""
    p = rig_p
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, 0.0, 0.0, p)  # INITIAL_SPOOLS: at null
    leak, width, lag = effect[0], effect[1], effect[2]
    rig = plant.clamped_rig(y0, TC, p, SETTINGS)
    rig = leaky_rig(rig._replace(period=_valves(rig.period, p, nulls, width)), p, leak, TC)
    program = experiment(energy_pd(p, Gains(Tc=TC), sc), p.u0, pre, u_open, closed, _dac)
    res = loop.run(
        rig,
        program,
        noise.shape[0] - 1,
        sensor=_sensors(sensors[0], sensors[1], lag, sc.p10, sc.p20),
        xs=noise,
        record=lambda y, u, m: (*m, *u),
    )
    return res.rows


def simulate(rig: Rig, run: Run, rng: np.random.Generator, pad_to: int = 0) -> RigLog:
    """The log a rig records of ``run`` (SI), from row ``run.skip`` on. ``pad_to``: simulate at
    least that many periods and cut (the last voltages held, no noise after the log), so that
    runs of other lengths share one compilation; the rig is causal, so the log's rows are the
    same numbers and ``rng`` makes the same draws."""
    n = max(run.n, pad_to)
    noise = np.zeros((n, 2))
    noise[: run.n] = rng.normal(0.0, rig.sigma_p, size=(run.n, 2))
    u_open = np.full((n, 2), 5.0)
    u_open[run.n - len(run.u_open) : run.n] = run.u_open
    u_open[run.n :] = u_open[run.n - 1]
    rows = _scan(
        rig.p,
        jnp.array([rig.u0_1, rig.u0_2]),
        jnp.array([rig.lsb_p, rig.count_z]),
        jnp.array([rig.leak, rig.dead_band, rig.lag]),
        run.sc,
        jnp.asarray(noise),
        jnp.asarray(u_open),
        run.pre,
        run.closed,
    )
    z, p1, p2, u1, u2 = (np.asarray(r, float)[run.skip : run.n] for r in rows)
    t = np.round(np.arange(len(z)) * TC, 9)
    return make_log(
        t,
        np.clip(z, 0.0, rig.p.s),
        p1,
        p2,
        np.round(u1, 4),
        np.round(u2, 4),
        meta={"source": f"bench.random_rig {run.kind}", "Tc_s": repr(TC)},
    )


def draw_case(rng: np.random.Generator, effect: str | None, n_logs: int, durations):
    """A rig, its experiment design (``n_logs`` logs of the given durations [s]) and a held-out
    closed-loop step recorded with a 100 ms pre-trigger."""
    rig = draw_rig(rng, effect)
    kinds = [str(rng.choice(KINDS)) for _ in range(n_logs)]
    runs = [draw_run(rng, rig.p, d, k) for k, d in zip(kinds, durations, strict=True)]
    held = draw_run(rng, rig.p, 1.0, "step_pretrigger")._replace(pre=100)
    held = held._replace(n=round(1.0 / TC) + 100)
    return rig, runs, held
