"""Random rigs and experiments for the identification benchmark (a test fixture).

Not the bundled-log script (``data.generate_logs``) and not the identifier's assumptions: its
own integration (``N_SUB`` substeps a period, the identifier uses 2), its own start conventions
(a closed-loop step from its first row with the spools at null, a step with a pre-trigger that
starts with them at null too, a log cut from a longer run, open-loop PRBS and chirps from null,
moves into a stop), its own sensors (pressure noise, converter resolution and encoder count drawn
per rig), per-valve nulls realised in the valve itself, and in a third of the rigs an effect the
identified model does not have (a chamber leak, a valve dead band of 0.1..0.3 V, or a pressure
sensor lag of 1..3 ms). The physics of the plant itself (chambers, flow, friction) is the model's:
``pneuleg_jax.plant.period``, driven with the valve's effective command.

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

from data.logs import RigLog, make_log
from pneuleg_jax import Gains, Params, Scenario, Settings, chamber, plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.controller import energy_pd
from pneuleg_jax.flow import flow_law

TC = 1e-3  # s
N_SUB = 6  # substeps per period of the truth's integration (the identifier: Settings().n_sub)
SETTINGS = Settings(n_sub=N_SUB)
DEFAULT = Params()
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


@partial(jax.jit, static_argnames=("closed",))
def _scan(rig_p, nulls, sensors, effect, sc, noise, u_open, active, closed: bool):
    """The true rig over ``n`` periods: sensors (lag, noise, converter, encoder), controller or
    recorded voltages, the valves (own null, dead band), the plant, the leak."""
    p = rig_p
    ctrl = energy_pd(p, Gains(Tc=TC), sc)
    law = flow_law(p, SETTINGS.flow, SETTINGS.pr_lam)
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, 0.0, 0.0, p)  # spools at null
    sigma_lsb, count = sensors[0], sensors[1]
    leak, width, lag = effect[0], effect[1], effect[2]
    decay = jnp.where(lag > 0, jnp.exp(-TC / jnp.maximum(lag, 1e-9)), 0.0)

    def body(carry, inp):
        y, c, ps = carry
        nz, uo, on = inp
        # The pressure sensors see a first-order lag of the true gauge pressure.
        true = jnp.stack([plant.gauge(y.x.p1), plant.gauge(y.x.p2)])
        ps = decay * ps + (1.0 - decay) * true
        pm = jnp.round((ps + nz) / sigma_lsb) * sigma_lsb
        zm = jnp.round(y.x.z / count) * count
        if closed:
            (u1, u2), c_next = ctrl.step(c, zm, pm[0], pm[1])
            u1, u2 = jnp.where(on, u1, p.u0), jnp.where(on, u2, p.u0)
            c = jax.tree_util.tree_map(lambda a, b: jnp.where(on, a, b), c_next, c)
        else:
            u1, u2 = uo[0], uo[1]
        u1, u2 = (
            jnp.round(jnp.clip(u1, 0, 10) * 1e4) * 1e-4,
            jnp.round(jnp.clip(u2, 0, 10) * 1e4) * 1e-4,
        )
        # The valve's own null and dead band: the plant's valve (null p.u0) gets the command
        # that moves its spool as this valve's would.
        e1 = p.u0 + _dead_band(u1 - nulls[0], width)
        e2 = p.u0 + _dead_band(u2 - nulls[1], width)
        y_next = plant.period(y, e1, e2, TC, p, SETTINGS, law)
        x = y_next.x
        V1, V2 = chamber.volumes(x.z, p)
        q1, q2 = leak * (x.p1 - P_ATM), leak * (x.p2 - P_ATM)
        p1 = x.p1 + TC * chamber.pressure_rate(
            x.p1, V1, 0.0, 0.0, q1, chamber.sqrt_temperature(x.p1, p), p
        )
        p2 = x.p2 + TC * chamber.pressure_rate(
            x.p2, V2, 0.0, 0.0, q2, chamber.sqrt_temperature(x.p2, p), p
        )
        y_next = y_next._replace(x=x._replace(p1=p1, p2=p2))
        return (y_next, c, ps), (zm, pm[0], pm[1], u1, u2)

    ps0 = jnp.stack([jnp.asarray(sc.p10, float), jnp.asarray(sc.p20, float)])
    return jax.lax.scan(body, (y0, ctrl.init(), ps0), (noise, u_open, active))[1]


def simulate(rig: Rig, run: Run, rng: np.random.Generator) -> RigLog:
    """The log a rig records of ``run`` (SI), from row ``run.skip`` on."""
    noise = rng.normal(0.0, rig.sigma_p, size=(run.n, 2))
    u_open = np.full((run.n, 2), 5.0)
    u_open[run.n - len(run.u_open) :] = run.u_open
    active = np.arange(run.n) >= run.pre
    rows = _scan(
        rig.p,
        jnp.array([rig.u0_1, rig.u0_2]),
        jnp.array([rig.lsb_p, rig.count_z]),
        jnp.array([rig.leak, rig.dead_band, rig.lag]),
        run.sc,
        jnp.asarray(noise),
        jnp.asarray(u_open),
        jnp.asarray(active),
        run.closed,
    )
    z, p1, p2, u1, u2 = (np.asarray(r, float)[run.skip :] for r in rows)
    n = len(z)
    t = np.round(np.arange(n) * TC, 9)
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
