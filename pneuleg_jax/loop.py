"""The closed loop, written once: a rig, a controller and the sensors between them, one
``lax.scan`` over controller periods.

Every closed loop of the project is this function with different parts:

- the **rig** (:class:`Rig`): a state, ``period(y, u1, u2) -> y'`` that advances it by one
  controller period with the commands held, and ``observe(y)``, what perfect sensors would read
  (for the clamped cylinder of MODEL.md ``(z, p1, p2)``, gauge pressures). The clamped cylinder
  is :func:`pneuleg_jax.plant.clamped_rig`; another set of mechanics (the hopping rig) is
  another :class:`Rig`, not another loop. Effects outside the model compose into the period
  (the log generator's chamber leak, the benchmark rig's own valves).
- the **controller** (:class:`pneuleg_jax.controller.Controller`): ``init() -> c`` and
  ``step(c, *measured) -> ((u1, u2), c)``, once per period: the float energy-PD
  (:func:`~pneuleg_jax.controller.energy_pd`), the firmware's fixed-point one behind its input
  conversion (:func:`pneuleg.firmware.firmware_controller`), an experiment's program around
  either (:func:`data.generate_logs.experiment`: pre-trigger, recorded voltages, the DAC).
- the **sensors** (:class:`Sensor`, default :data:`IDEAL`): ``read(s, observed, x) ->
  (measured, s)`` between the rig and the controller: quantisers (:data:`data.sensors.DSP`),
  noise (drawn outside and fed in as the per-sample input ``x``), lags and delays (carried in
  ``s``).

Timing (the DSP's): at the start of each period the controller samples, its commands are held
for the whole period, then the rig advances. The last sample (the final state) is read and
answered as well, so a run of ``n`` periods records ``n + 1`` rows.

One period is :func:`body`; :func:`run` scans it, and the smoothed loop of the solver
cross-check (:mod:`tune.smooth`) evaluates the same body on CasADi symbols.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .controller import Controller


class Rig(NamedTuple):
    """What the loop drives: ``init`` (the state at ``t = 0``, a pytree), ``period(y, u1, u2)
    -> y'`` (one controller period with the commands [V] held) and ``observe(y) -> tuple``
    (what ideal sensors read in state ``y``, the controller's inputs)."""

    init: Any
    period: Callable[..., Any]
    observe: Callable[[Any], tuple]


class Sensor(NamedTuple):
    """``init() -> s``; ``read(s, observed, x) -> (measured, s)``: what the controller gets for
    the rig's ideal readings ``observed`` (a tuple), with ``x`` the period's external input
    (``None`` when the loop has none: e.g. pre-drawn noise)."""

    init: Callable[[], Any]
    read: Callable[[Any, tuple, Any], tuple[tuple, Any]]


IDEAL = Sensor(init=lambda: (), read=lambda s, observed, x: (observed, s))
"""Sensors that read the rig exactly, with no memory."""

COMMANDS = Sensor(init=lambda: (), read=lambda s, observed, x: ((x,), s))
"""What a replayed log's controller (:data:`REPLAY`) reads: the period's per-sample input, the
recorded commands ``(u1, u2)`` [V], not the rig."""

REPLAY = Controller(init=lambda: (), step=lambda c, u: (u, c))
"""A log's recorded commands as the loop's controller: it commands what it reads through
:data:`COMMANDS` (pass the commands as the loop's ``xs``, one pair per sample)."""


def default_record(y, u: tuple, measured: tuple) -> tuple:
    """The row a sample records by default: the rig's state, the commands and the readings."""
    return (y, u, measured)


class LoopResult(NamedTuple):
    """``rows``: ``record(y_n, u_n, measured_n)`` stacked over ``n = 0..N`` (the last row is the
    final state with what the controller would command there); ``final``: the carry after the
    last period ``(y_N, controller state, sensor state)``."""

    rows: Any
    final: tuple


def sample(observe, controller, sensor: Sensor, y, c, s, x) -> tuple:
    """One sample of the loop in state ``y`` (controller state ``c``, sensor state ``s``, input
    ``x``): the sensors read, the controller answers. Returns ``(u, measured, c', s')``."""
    measured, s = sensor.read(s, observe(y), x)
    u, c = controller.step(c, *measured)
    return u, measured, c, s


def body(
    period: Callable[..., Any],
    observe: Callable[[Any], tuple],
    controller,
    sensor: Sensor = IDEAL,
    record: Callable[[Any, tuple, tuple], Any] = default_record,
) -> Callable[[tuple, Any], tuple[tuple, Any]]:
    """The loop's one period as a scan body ``(carry, x) -> (carry', row)``, ``carry = (y,
    controller state, sensor state)``: sample (:func:`sample`), hold the commands for the rig's
    ``period``, record ``record(y, u, measured)`` of the period's start.

    :func:`run` scans it; the smoothed loop of the cross-check (:mod:`tune.smooth`) evaluates it
    by ``lax.scan`` and, on CasADi symbols, by ``mapaccum``: the body makes no JAX call itself,
    so it runs on whatever the parts run on."""

    def f(carry: tuple, x: Any) -> tuple[tuple, Any]:
        y, c, s = carry
        u, measured, c, s = sample(observe, controller, sensor, y, c, s, x)
        return (period(y, *u), c, s), record(y, u, measured)

    return f


def run(
    rig: Rig,
    controller,
    n_periods: int,
    *,
    sensor: Sensor = IDEAL,
    xs: Any = None,
    record: Callable[[Any, tuple, tuple], Any] = default_record,
    checkpoint: bool = False,
) -> LoopResult:
    """``n_periods`` controller periods of the closed loop (module docstring), as one
    ``lax.scan`` of :func:`body`; pure, so ``jit``, ``vmap`` and ``grad`` go through it.

    ``xs``: a pytree of per-sample inputs for the sensors with leading axis ``n_periods + 1``
    (one per recorded row, the last for the final sample), or ``None``. ``checkpoint`` wraps
    the period in ``jax.checkpoint`` (reverse mode recomputes a period instead of storing its
    substeps)."""
    f = body(rig.period, rig.observe, controller, sensor, record)
    f = jax.checkpoint(f) if checkpoint else f
    carry0 = (rig.init, controller.init(), sensor.init())
    if xs is None:
        (y, c, s), rows = jax.lax.scan(f, carry0, None, length=n_periods)
        x_last = None
    else:
        head = jax.tree.map(lambda a: a[:n_periods], xs)
        (y, c, s), rows = jax.lax.scan(f, carry0, head)
        x_last = jax.tree.map(lambda a: a[n_periods], xs)
    u, measured, _, _ = sample(rig.observe, controller, sensor, y, c, s, x_last)
    last = record(y, u, measured)
    rows = jax.tree.map(lambda r, lr: jnp.concatenate([r, jnp.asarray(lr)[None]]), rows, last)
    return LoopResult(rows, (y, c, s))


# --------------------------------------------------------------------------------------------
# The same loop one integration pass at a time, for batches that keep only accumulators.


class PassRig(NamedTuple):
    """A rig driven one integration pass at a time (:func:`run_lanes`): ``init`` (the state at
    ``t = 0``), ``begin(y, u1, u2) -> q`` (a period starting in ``y`` with the commands [V]
    held: the rig's progress through the period), ``step(y, q) -> (y', q', period_done)`` (one
    pass) and ``observe(y)``. :func:`pneuleg_jax.plant.clamped_passes` is the clamped cylinder's."""

    init: Any
    begin: Callable[..., Any]
    step: Callable[[Any, Any], tuple[Any, Any, Any]]
    observe: Callable[[Any], tuple]


class Lane(NamedTuple):
    """One lane of :func:`run_lanes` between passes."""

    y: Any  # the rig's state
    q: Any  # its progress through the period (``PassRig.begin``'s)
    c: Any  # controller state
    s: Any  # sensor state
    acc: Any  # the accumulator
    k: jnp.ndarray  # periods done (int32)
    mid: jnp.ndarray  # bool: inside a period (the next pass does not start one)


def _where(c, a, b):
    return jax.tree.map(lambda ai, bi: jnp.where(c, ai, bi), a, b)


def run_lanes(
    rig: PassRig,
    controller,
    n_periods: int,
    accumulate: Callable[..., Any],
    init_acc: Any,
    *,
    sensor: Sensor = IDEAL,
    xs: Any = None,
) -> tuple[Any, Lane]:
    """:func:`run`'s loop for a batch that keeps, per lane, only an accumulator (a Monte Carlo
    study's summaries; the identification's segments, their readings written into their rows,
    :func:`identify.model.simulate_segment`): the samples
    are :func:`run`'s (``accumulate(acc, n, y_n, u_n, measured_n) -> acc`` is called at each
    period's start ``n = 0..n_periods``, the last for the final state, where :func:`run`
    records its rows), so the accumulator of a rollout folds :func:`run`'s rows exactly.

    A ``lax.while_loop`` of rig passes (``rig.step``) until ``n_periods`` periods are done,
    the controller sampling when a pass starts a period. Under ``vmap`` each lane runs its own
    passes and lanes drift apart in time (one with an event inside a substep takes a pass
    more for it); the loop runs until the last lane is done, finished lanes held. Forward only
    (``while_loop``: no reverse mode). ``xs``: as :func:`run`'s. Returns ``(acc, final lane)``."""

    def at(k):
        return None if xs is None else jax.tree.map(lambda a: a[k], xs)

    def body(L: Lane) -> Lane:
        start = ~L.mid
        u, measured, c, s = sample(rig.observe, controller, sensor, L.y, L.c, L.s, at(L.k))
        acc = _where(start, accumulate(L.acc, L.k, L.y, u, measured), L.acc)
        q = _where(start, rig.begin(L.y, *u), L.q)
        y, q, done = rig.step(L.y, q)
        k = L.k + done.astype(L.k.dtype)
        return Lane(y, q, _where(start, c, L.c), _where(start, s, L.s), acc, k, ~done)

    c0, s0, k0 = controller.init(), sensor.init(), jnp.zeros((), jnp.int32)
    u0, _, _, _ = sample(rig.observe, controller, sensor, rig.init, c0, s0, at(k0))
    L0 = Lane(rig.init, rig.begin(rig.init, *u0), c0, s0, init_acc, k0, jnp.zeros((), bool))
    L = jax.lax.while_loop(lambda L: L.k < n_periods, body, L0)
    u, measured, _, _ = sample(rig.observe, controller, sensor, L.y, L.c, L.s, at(L.k))
    return accumulate(L.acc, L.k, L.y, u, measured), L
