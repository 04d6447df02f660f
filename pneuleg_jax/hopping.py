"""The hopping rig of HOPPING.md as a :class:`pneuleg_jax.loop.Rig`, and its closed-loop rollout
with the hop controller and the touchdown switch (:mod:`pneuleg_jax.hop_controller`), through
the one loop :func:`pneuleg_jax.loop.run`.

The rig's state is :class:`pneuleg_jax.hopping_plant.RigState`; one controller period is
:func:`pneuleg_jax.plant.hybrid_period` with the hopping mechanics, so the clamped cylinder and
the hopping rig share the substep, its event logic and its differentiation. The rig's ideal
sensors read ``(z [m], p1, p2 gauge [Pa], h_f [m])``: the switch turns ``h_f`` into what the DSP
sees.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import loop, mechanics, plant
from .constants import P_ATM
from .flow import FlowLaw, flow_law
from .hop_controller import hop_controller, touchdown_switch
from .hop_params import Body, Hop, HopShape
from .hopping_plant import HopContinuous, RigState, foot_height, hop_mechanics
from .params import Gains, Params
from .settings import DEFAULT_SETTINGS, Settings


def release_state(p: Params, body: Body, hop: Hop) -> RigState:
    """HOPPING.md's release: the foot at ``h0``, body and piston at rest (``w = v = 0``) with
    the piston at the flight set point ``z_f``, the chambers at ``p1f p2f`` (gauge), the spools
    at null, in flight; stuck or sliding as the flight's applied force says."""
    z = jnp.asarray(hop.z_f, dtype=jnp.result_type(float))
    zero = jnp.zeros_like(z)
    p1 = hop.p1f + P_ATM + zero
    p2 = hop.p2f + P_ATM + zero
    x = HopContinuous(
        z, zero, p1, p2, zero, zero, hop.h0 + body.l_r - z + zero, zero, zero, zero, zero
    )
    F_app = mechanics.flight_applied_force(mechanics.pressure_force(p1, p2, p), 0.0, p, body.M)
    stuck, d = mechanics.at_rest_mode(F_app, z, jnp.ones_like(z), p)
    return RigState(x, stuck, d, jnp.zeros(z.shape, bool), jnp.zeros(z.shape, jnp.int32))


def observe(y: RigState, body: Body) -> tuple:
    """What the rig's ideal sensors read: ``(z [m], p1, p2 gauge [Pa], h_f [m])``."""
    x = y.x
    return x.z, plant.gauge(x.p1), plant.gauge(x.p2), foot_height(x, body)


def hopping_rig(
    p: Params,
    body: Body,
    hop: Hop,
    Tc: jnp.ndarray,
    st: Settings = DEFAULT_SETTINGS,
    law: FlowLaw | None = None,
    y0: RigState | None = None,
) -> loop.Rig:
    """The hopping rig from its release (or ``y0``), one :func:`plant.hybrid_period` of ``Tc``
    [s] per sample. ``period(y, u1, u2, *extra)`` ignores extra commands (the controller's
    phase, when it emits it for the record)."""
    law = flow_law(p, st.flow, st.pr_lam) if law is None else law
    y0 = release_state(p, body, hop) if y0 is None else y0

    def period(y, u1, u2, *_):
        return plant.hybrid_period(y, u1, u2, Tc, (p, body), st, hop_mechanics, law)

    return loop.Rig(y0, period, lambda y: observe(y, body))


class HopTrajectory(NamedTuple):
    """Samples at the start of each period ``t_n = n Tc``, n = 0..N, as :class:`Trajectory`
    (CONTRACT's log columns) plus the rig's body and the hop's phases. ``u1 u2`` are held over
    the period that starts there; ``phase`` is the controller's phase at that sample (0 FLIGHT,
    1 COMPRESSION, 2 THRUST), ``contact`` the rig's (stance), ``switch`` what the DSP sees."""

    t: jnp.ndarray  # [s]
    z: jnp.ndarray  # [m]
    v: jnp.ndarray  # [m/s]
    p1: jnp.ndarray  # gauge [Pa]
    p2: jnp.ndarray  # gauge [Pa]
    xv1: jnp.ndarray  # [m]
    xv2: jnp.ndarray  # [m]
    u1: jnp.ndarray  # [V]
    u2: jnp.ndarray  # [V]
    stuck: jnp.ndarray  # bool
    y: jnp.ndarray  # body height [m]
    w: jnp.ndarray  # body velocity [m/s]
    h_f: jnp.ndarray  # foot height [m]
    phase: jnp.ndarray  # int: the controller's phase
    contact: jnp.ndarray  # bool: the rig in stance
    switch: jnp.ndarray  # bool: the touchdown switch as the DSP sees it
    air: jnp.ndarray  # air let in since release [kg]
    t_td: jnp.ndarray  # time since the last touchdown (release before the first) [s]
    t_lo: jnp.ndarray  # time since the last lift-off (release before the first) [s]
    bottoms: jnp.ndarray  # int: bottoming events since release


def _row(y: RigState, u: tuple, measured: tuple, body: Body) -> tuple:
    x = y.x
    u1, u2, phase = u
    return (
        x.z, x.v, plant.gauge(x.p1), plant.gauge(x.p2), x.xv1, x.xv2, u1, u2, y.stuck,
        x.y, x.w, foot_height(x, body), phase, y.contact, measured[3], x.air, x.t_td, x.t_lo,
        y.bottoms,
    )  # fmt: skip


@partial(jax.jit, static_argnames=("shape", "n_periods", "st", "whole_periods"))
def hop_rollout(
    p: Params,
    body: Body,
    g: Gains,
    hop: Hop,
    shape: HopShape,
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
    whole_periods: bool = False,
) -> HopTrajectory:
    """The hopping rig from its release under the hop controller (gains ``g``, period ``g.Tc``)
    seeing the touchdown switch, ``n_periods`` periods (:func:`pneuleg_jax.loop.run`).
    ``whole_periods``: the DSP's whole-period thrust (reported numbers) instead of the
    continuous one (gradients); ``hop.p2f`` must be a number (:func:`hop_params.hop_from_dict`
    fills the flight equilibrium)."""
    return rig_rollout(
        hopping_rig(p, body, hop, g.Tc, st),
        hop_controller(p, g, hop, shape, whole_periods=whole_periods, emit_phase=True),
        n_periods,
        body,
        g.Tc,
        sensor=touchdown_switch(hop, shape),
        checkpoint=st.checkpoint and st.ad == "native",
    )


def rig_rollout(
    rig: loop.Rig,
    controller,
    n_periods: int,
    body: Body,
    Tc,
    sensor: loop.Sensor = loop.IDEAL,
    checkpoint: bool = False,
) -> HopTrajectory:
    """Any controller on the hopping ``rig`` (:func:`pneuleg_jax.loop.run`), recorded as a
    :class:`HopTrajectory`: the controller's step gives ``(u1, u2, phase)``, the sensor's
    fourth reading is recorded as ``switch``."""
    res = loop.run(
        rig,
        controller,
        n_periods,
        sensor=sensor,
        record=lambda y, u, measured: _row(y, u, measured, body),
        checkpoint=checkpoint,
    )
    return HopTrajectory(jnp.arange(n_periods + 1) * Tc, *res.rows)
