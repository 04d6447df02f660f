"""The hopping rig (HOPPING.md): energy per phase, the event losses, the centre of mass in
flight, the default hop's limit cycle and touchdown errors, gradients of the apex height."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pneuleg_jax import hopping, hopping_measures, loop
from pneuleg_jax.controller import Controller
from pneuleg_jax.flow import flow_law
from pneuleg_jax.hop_params import Body, hop_from_dict
from pneuleg_jax.hopping_plant import HopContinuous, RigState, hop_mechanics
from pneuleg_jax.mechanics import PistonEvents
from pneuleg_jax.params import Gains, Params
from pneuleg_jax.settings import Settings

P, BODY, G = Params(), Body(), Gains()
HOP, SHAPE = hop_from_dict({}, P)
FRICTIONLESS = P._replace(Fc=0.0, Bv=0.0, Fs=0.0)
P_ATM = 101325.0


def energy(a: dict, p: Params, body: Body) -> np.ndarray:
    """HOPPING.md's total energy (mechanical plus gas, absolute pressures) of sampled states."""
    M, m, g = body.M, p.m, p.g
    V1, V2 = p.A * (p.s - a["z"] + p.z10), p.A * (a["z"] + p.z20)
    gas = ((a["p1"] + P_ATM) * V1 + (a["p2"] + P_ATM) * V2) / (p.k - 1.0)
    kinetic = M * a["w"] ** 2 / 2 + m * (a["w"] + a["v"]) ** 2 / 2
    return kinetic + M * g * a["y"] + m * g * a["h_f"] + gas


def constant(u1: float, u2: float) -> Controller:
    """Commands held constant (phase recorded as 0)."""
    u = (jnp.asarray(u1), jnp.asarray(u2), jnp.asarray(0))
    return Controller(lambda: jnp.zeros(()), lambda c, *measured: (u, c))


# The switch recorded as the foot on or below the ground (no controller reads it here).
GROUND = loop.Sensor(lambda: (), lambda s, o, x: ((o[0], o[1], o[2], o[3] <= 0.0), s))


def open_run(p: Params, u1: float, u2: float, n: int, n_sub: int, hop=HOP) -> dict:
    st = Settings(n_sub=n_sub)
    rig = hopping.hopping_rig(p, BODY, hop, 1e-3, st)
    tr = hopping.rig_rollout(rig, constant(u1, u2), n, BODY, 1e-3, GROUND)
    return {k: np.asarray(v) for k, v in tr._asdict().items()}


def segments(a: dict) -> list[tuple[int, int]]:
    """Sample ranges with no event of the ground between them: split where the contact changes
    or a touchdown or lift-off clock restarted (a touchdown and lift-off within one period)."""
    cut = (np.diff(a["contact"].astype(int)) != 0) | (np.diff(a["t_td"]) < 0)
    cut |= np.diff(a["t_lo"]) < 0
    edges = [0, *(np.flatnonzero(cut) + 1), len(a["t"])]
    return [(s, e) for s, e in zip(edges[:-1], edges[1:], strict=True) if e - s > 2]


def test_energy_is_conserved_within_each_phase_with_valves_shut_and_no_friction():
    """Valves at null with the spools at 0 (no flow), no friction: the total energy is constant
    within every flight and stance to integration accuracy (measured: drift <= 2e-5 J at
    n_sub 4 on 410 J; the drop from 5 cm brings 6 J of kinetic energy), and it shrinks with
    the substep (n_sub 20: the substeps run as a loop, quick to compile)."""
    drift = {}
    for n_sub in (4, 20):
        a = open_run(FRICTIONLESS, 5.0, 5.0, 700, n_sub)
        assert np.all(a["xv1"] == 0.0) and np.all(a["z"] > 0.0) and np.all(a["z"] < P.s)
        E = energy(a, FRICTIONLESS, BODY)
        segs = segments(a)
        phases = {bool(a["contact"][s]) for s, _ in segs}
        assert phases == {True, False} and len(segs) >= 3
        drift[n_sub] = max(np.ptp(E[s:e]) for s, e in segs)
    assert drift[4] < 1e-4, drift
    assert drift[20] < drift[4] / 10, drift


def _reset(y: RigState, ev: PistonEvents, ground_first: bool) -> RigState:
    mech = hop_mechanics((FRICTIONLESS, BODY), flow_law(FRICTIONLESS, "iso6358", 0.999), Settings())
    return mech.switch(y, y.x, (ev, jnp.asarray(ground_first)), jnp.asarray(True))


def _state(z, v, w, h_f, contact, stuck=False, d=1.0) -> RigState:
    f = jnp.asarray
    x = HopContinuous(
        f(z), f(v), f(3.0e5), f(3.2e5), f(0.0), f(0.0), f(h_f + BODY.l_r - z), f(w),
        f(0.0), f(0.0), f(0.0),
    )  # fmt: skip
    return RigState(x, f(stuck), f(d), f(contact), f(0))


def _energy_of(y: RigState) -> float:
    x = y.x
    a = {
        "z": np.asarray(x.z), "v": np.asarray(x.v), "w": np.asarray(x.w), "y": np.asarray(x.y),
        "p1": np.asarray(x.p1) - P_ATM, "p2": np.asarray(x.p2) - P_ATM,
        "h_f": np.asarray(x.y + x.z - BODY.l_r),
    }  # fmt: skip
    return float(energy(a, FRICTIONLESS, BODY))


def test_touchdown_removes_exactly_the_foots_kinetic_energy():
    """Plastic foot: ``w+ = w-``, ``v+ = -w-``; the loss is ``m (w- + v-)^2 / 2``."""
    none = PistonEvents(*(jnp.asarray(v) for v in (jnp.inf, 1.0, jnp.inf, jnp.inf)))
    for w, v in ((-1.2, 0.3), (-0.8, -0.5), (0.2, -0.9)):
        y = _state(0.07, v, w, 0.0, False)
        y_plus = _reset(y, none, True)
        assert bool(y_plus.contact)
        assert float(y_plus.x.w) == w and float(y_plus.x.v) == -w
        loss = _energy_of(y) - _energy_of(y_plus)
        np.testing.assert_allclose(loss, P.m * (w + v) ** 2 / 2, rtol=1e-9, atol=1e-9)


def test_lift_off_at_full_extension_loses_mu_w_squared_over_two():
    """Stance, the piston reaching ``z = 0`` extending: ``w+ = M w-/(M + m)``, ``v+ = 0``, flight;
    the loss is ``mu w-^2 / 2``."""
    hit = PistonEvents(*(jnp.asarray(v) for v in (0.0, 1.0, jnp.inf, 0.0)))
    mu = P.m * BODY.M / (P.m + BODY.M)
    for w in (0.4, 1.1):
        y = _state(0.0, -w, w, 0.0, True, d=-1.0)
        y_plus = _reset(y, hit, False)
        assert not bool(y_plus.contact) and bool(y_plus.stuck) and float(y_plus.x.v) == 0.0
        np.testing.assert_allclose(float(y_plus.x.w), BODY.M * w / (BODY.M + P.m), rtol=1e-15)
        loss = _energy_of(y) - _energy_of(y_plus)
        np.testing.assert_allclose(loss, mu * w**2 / 2, rtol=1e-9, atol=1e-9)


def test_centre_of_mass_falls_at_g_in_flight_whatever_the_pressures():
    """Valves driven hard (the piston slides, hits the bottom stop in flight), with friction:
    until touchdown the centre of mass follows ``y0 - g t^2 / 2`` to rounding."""
    a = open_run(P, 9.0, 1.0, 95, 2, hop=HOP._replace(h0=0.12))
    assert not a["contact"].any() and a["z"].min() == 0.0 and np.ptp(a["v"]) > 0.5
    yc = (BODY.M * a["y"] + P.m * (a["y"] + a["z"])) / (BODY.M + P.m)
    np.testing.assert_allclose(yc, yc[0] - P.g * a["t"] ** 2 / 2, rtol=0, atol=1e-12)
    wc = (BODY.M * a["w"] + P.m * (a["w"] + a["v"])) / (BODY.M + P.m)
    np.testing.assert_allclose(wc, -P.g * a["t"], rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def default_hop():
    """The default hop from the 5 cm drop: 3.3 s (six hops) with the DSP's whole periods."""
    tr = hopping.hop_rollout(P, BODY, G, HOP, SHAPE, 3300, whole_periods=True)
    return tr, hopping_measures.hops_json(tr, HOP, P.g)


@pytest.mark.slow
def test_default_hop_settles_on_a_period_one_cycle_within_five_hops(default_hop):
    """Measured: apexes 0.192 0.222 0.225 0.226 0.226 m; the fifth hop's apex within 0.1 mm of
    the fourth; no bottoming."""
    _, out = default_hop
    hops = out["hops"]
    assert len(hops) >= 5
    apex = [h["apex_foot_m"] for h in hops]
    assert abs(apex[4] - apex[3]) < 1e-3, apex
    assert abs(out["apex_change_mm"]) < 1.0
    assert not any(h["bottomed"] for h in hops)
    for h in hops:
        assert 0.1 < h["apex_foot_m"] < 0.4 and 0.3 < h["period_s"] < 0.8
        assert 0.05 < h["stance_s"] < 0.2


@pytest.mark.slow
def test_default_hop_touchdown_errors_within_the_papers_bounds(default_hop):
    """The flight's errors at the last sample before contact within 0.31 mm and 0.002 MPa from
    the second hop on (the paper's Fig. 10 claim); where the DSP first sees the switch the leg
    is already compressing: millimetres there (reported, not bounded by the paper)."""
    _, out = default_hop
    for h in out["hops"][1:]:
        assert abs(h["touchdown_z_error_mm"]) <= 0.31
        assert abs(h["touchdown_p1_error_MPa"]) <= 0.002
        assert abs(h["touchdown_p2_error_MPa"]) <= 0.002
        assert abs(h["switch_z_error_mm"]) > abs(h["touchdown_z_error_mm"])


@pytest.mark.slow
def test_hops_json_has_the_contracts_keys(default_hop):
    _, out = default_hop
    keys = {
        "apex_foot_m", "apex_body_m", "period_s", "stance_s", "touchdown_z_error_mm",
        "touchdown_p1_error_MPa", "touchdown_p2_error_MPa", "switch_z_error_mm",
        "switch_p1_error_MPa", "switch_p2_error_MPa", "air_g", "bottomed",
    }  # fmt: skip
    assert {"hops", "apex_change_mm", "return_map_slope"} <= set(out)
    assert all(keys <= set(h) for h in out["hops"])
    assert all(0.0 < h["air_g"] < 5.0 for h in out["hops"])


N_GRAD = 420  # through the first stance and past the first hop's apex (about 0.39 s)


@pytest.mark.slow
def test_apex_gradient_matches_central_differences():
    """d(apex of the first hop)/d(a_T, T_T, F_c, M) through the hybrid rollout (continuous
    thrust) against central differences where the mode sequence stays the same. ``T_T`` is
    taken between whole periods: at a whole number of periods the thrust window's end is a
    kink (the left and right derivatives differ; JAX's min and clip give neither). Measured:
    0.147392, 4.44769 m/s, -4.89178e-4 m/N, -9.90918e-3 m/kg, within 8e-7 of the differences."""
    theta0 = jnp.array([0.8, 0.0305, 10.0, 10.0])
    tr0 = hopping.hop_rollout(P, BODY, G, HOP._replace(a_T=0.8, T_T=0.0305), SHAPE, N_GRAD)
    lo = np.flatnonzero(np.diff(np.asarray(tr0.contact).astype(int)) == -1) + 1
    window = [(int(lo[0]), N_GRAD + 1)]
    vf = np.asarray(tr0.w + tr0.v)
    assert vf[-1] < 0.0  # the apex lies inside the window

    def apex(theta):
        a_T, T_T, Fc, M = theta
        p, body = P._replace(Fc=Fc), BODY._replace(M=M)
        hop = HOP._replace(a_T=a_T, T_T=T_T, p2f=HOP.p1f + Fc / p.A)
        tr = hopping.hop_rollout(p, body, G, hop, SHAPE, N_GRAD)
        return hopping_measures.apex_heights(tr, p.g, window)[0][0]

    grad = np.asarray(jax.grad(apex)(theta0))
    steps = np.array([1e-4, 1e-6, 1e-3, 1e-3])
    apex_j = jax.jit(apex)
    for i, h in enumerate(steps):
        e = np.zeros(4)
        e[i] = h
        fd = (float(apex_j(theta0 + e)) - float(apex_j(theta0 - e))) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5, err_msg=f"component {i}")
    assert grad[0] > 0 and grad[1] > 0 and grad[2] < 0 and grad[3] < 0


def _flight_periods(phase: np.ndarray) -> list[int]:
    """The DSP's flight count of each hop: FLIGHT samples before the switch ends the flight
    (the release's drop left out: it comes before any THRUST)."""
    out, k, hopped = [], 0, False
    for a, b in zip(phase[:-1], phase[1:], strict=True):
        k = k + 1 if a == 0 else 0
        hopped |= a == 2 and b == 0
        if a == 0 and b != 0 and hopped:
            out.append(k)
    return out


def test_held_flight_time_keeps_the_apex_on_other_plants():
    """``t_air``: the thrust length set hop by hop from the flight time. Held at the default
    hop's own cycle (its median flight count on the nominal plant), a plant with 20 % less
    supply and 20 % more friction, and one with 20 % more supply and less friction: hops 8..12
    average within 2 periods of that flight and within 5 % of the nominal apex, where the fixed
    thrust ends more than 10 % off; on the nominal plant hops 6.. stay within 3 mm of its
    fixed-thrust cycle. Measured (k_air 0.15, dead band 2): the low plant's flight settles at
    412 periods from hop 7 (it climbs from 129 mm), the high one's at 412..414; the same flight
    time means a 2 % higher foot apex on the low-supply plant, 2 % lower on the high one (why
    is not separated here: a leg that leaves the ground at another length is the likely
    reason); the nominal plant's held hops sit 1..2 mm above its fixed ones (its second hop's
    flight, 409, still climbing, moves the thrust)."""
    n = 6600
    fixed = hopping.hop_rollout(P, BODY, G, HOP, SHAPE, n, whole_periods=True)
    nominal = hopping_measures.hop_table(fixed, HOP, P.g)
    n_air = int(np.median(_flight_periods(np.asarray(fixed.phase))[2:]))
    apex = float(np.median([r["apex_foot_m"] for r in nominal[3:]]))
    held = HOP._replace(t_air=n_air * G.Tc)
    low = P._replace(ps=0.8 * P.ps, Fc=1.2 * P.Fc, Fs=1.2 * P.Fs, Bv=1.2 * P.Bv)
    high = P._replace(ps=1.2 * P.ps, Fc=0.8 * P.Fc, Fs=0.8 * P.Fs, Bv=0.8 * P.Bv)
    for p in (low, high):
        hop = held._replace(p2f=HOP.p1f + p.Fc / p.A)
        runs = {}
        for name, h in (("fixed", hop._replace(t_air=0.0)), ("held", hop)):
            tr = hopping.hop_rollout(p, BODY, G, h, SHAPE, n, whole_periods=True)
            runs[name] = (hopping_measures.hop_table(tr, h, p.g), np.asarray(tr.phase))
        rows, phase = runs["held"]
        assert len(rows) >= 12 and abs(np.mean(_flight_periods(phase)[7:12]) - n_air) <= 2
        assert abs(np.mean([r["apex_foot_m"] for r in rows[7:12]]) / apex - 1.0) <= 0.05
        assert abs(runs["fixed"][0][9]["apex_foot_m"] / apex - 1.0) > 0.10
    tr = hopping.hop_rollout(P, BODY, G, held, SHAPE, n, whole_periods=True)
    for a, b in zip(hopping_measures.hop_table(tr, held, P.g)[5:], nominal[5:], strict=False):
        assert abs(a["apex_foot_m"] - b["apex_foot_m"]) <= 0.003
