"""The hop firmware (firmware/pneuleg_hop.c, pneuleg.hop_firmware) against the JAX controllers.

The C code is compiled with gcc into a temporary folder with the headers generated there
(``pneuleg_gains.h`` at the flight set points, ``pneuleg_hop_consts.h``) and driven through
ctypes with the same traces as ``pneuleg_jax.hop_controller.run_hop_controller``: a hand-made
hop (switch on, compression, z falling, switch off) and a random trace of many switch blocks
that sweeps the sensors' range. The float C equals the float JAX controller within rounding;
the fixed-point C equals its JAX emulation bit for bit, phases included.
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pneuleg import firmware as fw
from pneuleg import hop_firmware as hf
from pneuleg.cli import main
from pneuleg_jax.hop_controller import COMPRESSION, FLIGHT, THRUST, run_hop_controller
from pneuleg_jax.hop_params import Body, Hop, HopShape, hop_from_dict
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.hopping_measures import hop_table
from pneuleg_jax.params import PAPER_GAINS, Gains, Params, as_dict

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
P = Params()
OTHER_GAINS = Gains(Kp1=0.12, Kp2=0.031, Kd1=4e-4, Kd2=2.5e-5, dE1=-3.5, dE2=1.25, Tc=2e-3)
CASES = {
    "default": (PAPER_GAINS, Hop(), HopShape(), {}),
    "delay": (PAPER_GAINS, Hop(t_d=0.004, T_T=0.0213, a_T=0.7), HopShape(trigger="delay"), {}),
    "other_q11": (OTHER_GAINS, Hop(z_f=0.08, p1f=0.3e6, T_T=0.024), HopShape(), {"q": 11}),
    "band": (PAPER_GAINS, Hop(a_T=0.9, t_flight_min=0.03), HopShape(), {"dead_band": (20.0, 12.0)}),
    # the flight-time regulator: on the random trace's flights of 20..80 periods the thrust
    # length moves every hop and reaches both of its bounds
    "held": (PAPER_GAINS, Hop(T_T=0.012, t_air=0.05, k_air=0.37, T_T_max=0.03), HopShape(), {}),
}

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


class CHop:
    """ctypes handle on one build of firmware/pneuleg_hop.c (with pneuleg_ctrl.c)."""

    def __init__(self, path: Path):
        lib = ctypes.CDLL(str(path))
        f, d, i32, i = ctypes.c_float, ctypes.c_double, ctypes.c_int32, ctypes.c_int
        vp = ctypes.c_void_p
        lib.pneuleg_hop_step_d.argtypes = [vp, d, d, d, i, *[ctypes.POINTER(d)] * 2]
        lib.pneuleg_hop_step.argtypes = [vp, f, f, f, i, *[ctypes.POINTER(f)] * 2]
        lib.pneuleg_hop_q_step.argtypes = [vp, i32, i32, i32, i, *[ctypes.POINTER(i32)] * 2]
        lib.pneuleg_hop_q_step_f.argtypes = [vp, f, f, f, i, *[ctypes.POINTER(f)] * 2]
        lib.pneuleg_hop_phase.argtypes = [vp]
        lib.pneuleg_hop_q_phase.argtypes = [vp]
        self.lib = lib

    def _run(self, init, step, phase, ctype, tr, cast):
        state = ctypes.create_string_buffer(512)  # larger than either state struct
        init(state)
        a, b = ctype(), ctype()
        z, p1, p2, sw = tr
        out = np.empty((len(z), 3))
        for n in range(len(z)):
            step(state, cast(z[n]), cast(p1[n]), cast(p2[n]), int(sw[n]), ctypes.byref(a),
                 ctypes.byref(b))  # fmt: skip
            out[n] = a.value, b.value, phase(state)
        return out[:, 0], out[:, 1], out[:, 2].astype(int)

    def float_d(self, tr):
        lib = self.lib
        return self._run(lib.pneuleg_hop_init, lib.pneuleg_hop_step_d, lib.pneuleg_hop_phase,
                         ctypes.c_double, tr, float)  # fmt: skip

    def float_f(self, tr):
        lib = self.lib
        return self._run(lib.pneuleg_hop_init, lib.pneuleg_hop_step, lib.pneuleg_hop_phase,
                         ctypes.c_float, tr, float)  # fmt: skip

    def fixed(self, tr):
        lib = self.lib
        u1, u2, ph = self._run(lib.pneuleg_hop_q_init, lib.pneuleg_hop_q_step,
                               lib.pneuleg_hop_q_phase, ctypes.c_int32, tr, int)  # fmt: skip
        return u1.astype(np.int64), u2.astype(np.int64), ph

    def fixed_f(self, tr):
        lib = self.lib
        return self._run(lib.pneuleg_hop_q_init, lib.pneuleg_hop_q_step_f,
                         lib.pneuleg_hop_q_phase, ctypes.c_float, tr, float)  # fmt: skip


def build(folder: Path, spec: hf.HopSpec, *defines: str) -> CHop:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / fw.HEADER_NAME).write_text(fw.c_header(spec.ctrl))
    (folder / hf.HOP_HEADER_NAME).write_text(hf.hop_header(spec))
    lib = folder / "libpneuleg_hop.so"
    cmd = ["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC"]
    cmd += ["-shared", *(f"-D{d}" for d in defines), f"-I{folder}", f"-I{FIRMWARE}"]
    srcs = [str(FIRMWARE / "pneuleg_ctrl.c"), str(FIRMWARE / "pneuleg_hop.c")]
    subprocess.run([*cmd, *srcs, "-o", str(lib)], check=True)
    return CHop(lib)


@pytest.fixture(scope="module")
def specs():
    return {name: hf.hop_spec(P, g, hop, shape, **kw) for name, (g, hop, shape, kw) in
            CASES.items()}  # fmt: skip


@pytest.fixture(scope="module")
def libs(tmp_path_factory, specs):
    root = tmp_path_factory.mktemp("hop_firmware")
    out = {name: build(root / name, spec) for name, spec in specs.items()}
    out["default_f32"] = build(root / "default_f32", specs["default"], "PNEULEG_REAL_FLOAT")
    return out


# --- traces -----------------------------------------------------------------------------------
def hop_trace(n=300, on=60, peak=78, off=150):
    """One hand-made hop: flight, the switch on, z rising 1 mm a sample to ``peak`` then
    falling, the switch off at ``off``, flight again; pressures wandering."""
    t = np.arange(n)
    z = 0.05 + 1e-3 * np.clip(t - on, 0, peak - on) - 1e-3 * np.clip(t - peak, 0, 40)
    p1 = 0.24e6 + 3e3 * np.sin(t / 7.0)
    p2 = 0.26e6 + 2e3 * np.cos(t / 5.0)
    return z, p1, p2, (t >= on) & (t < off)


def random_trace(seed=20261216, n=3000):
    """Switch blocks of 3..80 samples; z a random walk over the stroke (with jumps); pressures
    random walks over the PSE520's range: every transition many times, saturation too."""
    rng = np.random.default_rng(seed)
    sw = np.zeros(n, bool)
    i, state = 0, False
    while i < n:
        m = int(rng.integers(3, 80))
        sw[i : i + m] = state
        i, state = i + m, not state
    z = np.clip(0.1 + np.cumsum(rng.normal(0, 1.5e-3, n)), 0.0, P.s)
    z[rng.integers(0, n, 20)] = rng.uniform(0, P.s, 20)
    pr = [np.clip(3e5 + np.cumsum(rng.normal(0, 8e3, n)), -0.9e5, 0.7e6) for _ in range(2)]
    return z, pr[0], pr[1], sw


ROLL_N = 1200  # 1.2 s from the 5 cm drop: the drop, two hops


@pytest.fixture(scope="module")
def rollout():
    """The hybrid rollout with the default hop controller (whole periods), the drop and two
    hops: its measured traces are what the DSP would have recorded."""
    hop, shape = hop_from_dict({}, P)
    return hop_rollout(P, Body(), PAPER_GAINS, hop, shape, ROLL_N, whole_periods=True)


@pytest.fixture(scope="module")
def traces(rollout):
    rec = tuple(np.asarray(a) for a in (rollout.z, rollout.p1, rollout.p2, rollout.switch))
    return {"hop": hop_trace(), "random": random_trace(), "rollout": rec}


def on_grid(spec, tr):
    """A trace as the fixed-point inputs, and the same values in SI (for the float runs)."""
    z, p1, p2, sw = tr
    zq, p1q, p2q = (np.asarray(a) for a in hf.quantise_inputs(spec, z, p1, p2))
    qz, qp = spec.ctrl.q["z"], spec.ctrl.q["p"]
    return (zq, p1q, p2q, sw), (zq / 2.0**qz, p1q / 2.0**qp, p2q / 2.0**qp, sw)


def jax_float(case, tr):
    g, hop, shape, _ = CASES[case]
    return tuple(np.asarray(a) for a in run_hop_controller(P, g, hop, shape, *tr, True))


# --- float: within rounding of JAX --------------------------------------------------------------
@pytest.mark.parametrize("trace", ["hop", "random", "rollout"])
@pytest.mark.parametrize("case", ["default", "delay", "other_q11", "held"])
def test_float_hop_controller_matches_jax(libs, traces, case, trace):
    tr = traces[trace]
    u1, u2, ph = jax_float(case, tr)
    c1, c2, cph = libs[case].float_d(tr)
    np.testing.assert_array_equal(cph, ph)
    assert np.max(np.abs(c1 - u1)) <= 1e-9 and np.max(np.abs(c2 - u2)) <= 1e-9
    # the trace must visit every phase and the thrust, or the test proves little
    assert {FLIGHT, COMPRESSION, THRUST} <= set(ph.tolist())
    assert np.any(np.isclose(u1, P.u0 + 5.0 * CASES[case][1].a_T))


def test_float32_build_on_the_hop_trace(libs, traces):
    """``PNEULEG_REAL_FLOAT`` (the C28x's 32-bit double): same phases, commands within 1e-5 V
    on float32 inputs (the energy-PD's float32 rounding, as tests/test_export.py)."""
    tr = tuple(np.float32(a).astype(float) for a in traces["hop"][:3]) + (traces["hop"][3],)
    u1, u2, ph = jax_float("default", tr)
    c1, c2, cph = libs["default_f32"].float_f(tr)
    np.testing.assert_array_equal(cph, ph)
    assert np.max(np.abs(c1 - u1)) <= 1e-5 and np.max(np.abs(c2 - u2)) <= 1e-5


# --- fixed point: bit-exact with the emulation ------------------------------------------------
@pytest.mark.parametrize("trace", ["hop", "random", "rollout"])
@pytest.mark.parametrize("case", list(CASES))
def test_fixed_hop_controller_c_equals_emulation(libs, specs, traces, case, trace):
    spec = specs[case]
    q_tr, _ = on_grid(spec, traces[trace])
    c1, c2, cph = libs[case].fixed(q_tr)
    e1, e2, eph = hf.run_fixed_hop_controller(spec, *q_tr)
    np.testing.assert_array_equal(cph, eph)
    np.testing.assert_array_equal(c1, e1)
    np.testing.assert_array_equal(c2, e2)
    assert {FLIGHT, COMPRESSION, THRUST} <= set(eph.tolist())


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` of each run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2], strict=True))


def test_flight_time_regulator_follows_its_rule(libs, specs, traces):
    """The "held" case on the random trace, C fixed point: every THRUST sample's command is the
    one the rule predicts, re-derived here in Python integers: the length starts at N_T (Q16
    periods); a flight (k FLIGHT samples before the switch is taken) after AIR_FROM_HOP THRUSTs
    and more than AIR_DEAD from N_AIR moves it by K_AIR (N_AIR - k), clipped to 0..N_T_MAX; the
    THRUST's first whole periods command u0 + DU, the period holding the end u0 + DU times its
    fraction (floored in Q_u), the rest u0. The lengths must move, reach both bounds and have a
    fraction, or this proves little."""
    spec = specs["held"]
    h, c = spec.hop, spec.ctrl.constants
    q_tr, _ = on_grid(spec, traces["random"])
    c1, c2, ph = libs["held"].fixed(q_tr)
    u0 = c["U0"].iq
    n_q, thrusts, lengths = h.n_T << 16, 0, []
    runs = sorted([(r, THRUST) for r in _runs(ph == THRUST)] +
                  [(r, FLIGHT) for r in _runs(ph == FLIGHT)])  # fmt: skip
    for (a, b), phase in runs:
        if phase == THRUST:
            share = [65536 if j < n_q >> 16 else (n_q & 0xFFFF if j == n_q >> 16 else 0)
                     for j in range(b - a)]  # fmt: skip
            want = np.array([(h.du_iq * f) >> 16 for f in share])
            np.testing.assert_array_equal(c1[a:b] - u0, want)
            np.testing.assert_array_equal(u0 - c2[a:b], want)
            lengths.append(n_q)
            thrusts += b < len(ph) and ph[b] == FLIGHT
        elif thrusts >= hf.AIR_FROM_HOP and b < len(ph):  # a hop's flight, ended by the switch
            err = (b - a) - h.n_air
            if abs(err) > hf.AIR_DEAD:
                n_q = min(max(n_q - h.k_air_q16 * err, 0), h.n_T_max << 16)
    assert len(set(lengths)) > 5 and 0 in lengths and h.n_T_max << 16 in lengths
    assert any(n & 0xFFFF for n in lengths)


def test_fixed_float_wrapper_converts_like_iqmath(libs, specs, traces):
    spec = specs["default"]
    tr = tuple(np.float32(a).astype(float) for a in traces["random"][:3]) + (traces["random"][3],)
    q_tr, _ = on_grid(spec, tr)
    e1, e2, eph = hf.run_fixed_hop_controller(spec, *q_tr)
    c1, c2, cph = libs["default"].fixed_f(tr)
    qu = spec.ctrl.q["u"]
    np.testing.assert_array_equal(cph, eph)
    np.testing.assert_array_equal(c1, np.float32(e1 / 2.0**qu))
    np.testing.assert_array_equal(c2, np.float32(e2 / 2.0**qu))


def test_firmware_controller_in_volts_is_the_fixed_one(specs, traces):
    """The loop's drop-in (SI in, volts out) gives the emulation's commands and phases."""
    import jax

    spec = specs["delay"]
    z, p1, p2, sw = tr = traces["random"]
    e1, e2, eph = hf.run_fixed_hop_controller(spec, *on_grid(spec, tr)[0])
    ctrl = hf.firmware_hop_controller(spec, emit_phase=True)

    def body(c, meas):
        u, c = ctrl.step(c, *meas)
        return c, u

    _, (u1, u2, ph) = jax.lax.scan(body, ctrl.init(), (z, p1, p2, sw))
    qu = spec.ctrl.q["u"]
    np.testing.assert_array_equal(np.asarray(ph), eph)
    np.testing.assert_array_equal(np.asarray(u1), e1 / 2.0**qu)
    np.testing.assert_array_equal(np.asarray(u2), e2 / 2.0**qu)


@pytest.mark.parametrize("case", ["default", "delay"])
def test_fixed_follows_the_float_controller(specs, traces, case):
    """On the hand-made hop the fixed-point controller takes the float one's phases sample for
    sample, and its thrust is u0 +- 5 a_T to the command format's resolution."""
    spec = specs[case]
    q_tr, si_tr = on_grid(spec, traces["hop"])
    e1, e2, eph = hf.run_fixed_hop_controller(spec, *q_tr)
    u1, u2, ph = jax_float(case, si_tr)
    np.testing.assert_array_equal(eph, ph)
    qu = spec.ctrl.q["u"]
    thrust = (ph == THRUST) & (np.abs(u1 - P.u0) > 1.0)
    assert thrust.sum() == spec.hop.n_T
    np.testing.assert_allclose(e1[thrust] / 2.0**qu, u1[thrust], atol=2.0**-qu)
    np.testing.assert_allclose(e2[thrust] / 2.0**qu, u2[thrust], atol=2.0**-qu)


# --- the hybrid loop -------------------------------------------------------------------------
def test_recorded_rollout_replays_its_commands(rollout, traces):
    """``run_hop_controller`` on the rollout's own readings gives the commands and phases the
    rollout applied: the reference the C is compared with is the controller in the loop."""
    u1, u2, ph = jax_float("default", traces["rollout"])
    np.testing.assert_array_equal(u1, np.asarray(rollout.u1))
    np.testing.assert_array_equal(u2, np.asarray(rollout.u2))
    np.testing.assert_array_equal(ph, np.asarray(rollout.phase))
    assert len(hop_table(rollout, CASES["default"][1], P.g)) == 2


@pytest.fixture(scope="module")
def cosim(specs):
    hop, shape = hop_from_dict({}, P)
    return hf.cosimulate_hop(P, Body(), hop, shape, specs["default"], ROLL_N)


def test_cosimulation_equals_the_jax_controller_in_the_loop(rollout, cosim):
    """The fixed-point hop controller in the hybrid loop (exact state): the same phases sample
    for sample, and each hop's apex, period and stance within 10 um / 10 us of the float loop
    (measured: under 1 um and 1 us)."""
    np.testing.assert_array_equal(np.asarray(cosim.phase), np.asarray(rollout.phase))
    hop = CASES["default"][1]
    ref, got = hop_table(rollout, hop, P.g), hop_table(cosim, hop, P.g)
    assert len(ref) == len(got) == 2
    for a, b in zip(ref, got, strict=True):
        assert abs(a["apex_foot_m"] - b["apex_foot_m"]) <= 1e-5
        assert abs(a["period_s"] - b["period_s"]) <= 1e-5
        assert abs(a["stance_s"] - b["stance_s"]) <= 1e-5
    assert np.max(np.abs(np.asarray(cosim.z) - np.asarray(rollout.z))) <= 1e-5


def test_c_controller_in_the_loop_is_bit_exact(libs, specs, cosim):
    """The C fixed-point step fed what the firmware read in the co-simulation commands what
    the co-simulation applied, bit for bit: the C controller in the hybrid loop."""
    spec = specs["default"]
    tr = tuple(np.asarray(a) for a in (cosim.z, cosim.p1, cosim.p2, cosim.switch))
    q_tr, _ = on_grid(spec, tr)
    c1, c2, cph = libs["default"].fixed(q_tr)
    qu = spec.ctrl.q["u"]
    np.testing.assert_array_equal(c1, np.asarray(cosim.u1) * 2.0**qu)
    np.testing.assert_array_equal(c2, np.asarray(cosim.u2) * 2.0**qu)
    np.testing.assert_array_equal(cph, np.asarray(cosim.phase))


@pytest.mark.slow
def test_cosimulation_with_quantised_sensors(rollout, specs):
    """With the encoder and the 12-bit converter: the same phases; apexes within 0.1 mm of
    the float loop (measured 25 um at worst over three hops, 2 s)."""
    hop, shape = hop_from_dict({}, P)
    cs = hf.cosimulate_hop(P, Body(), hop, shape, specs["default"], ROLL_N, quantise_sensors=True)
    np.testing.assert_array_equal(np.asarray(cs.phase), np.asarray(rollout.phase))
    for a, b in zip(hop_table(rollout, hop, P.g), hop_table(cs, hop, P.g), strict=True):
        assert abs(a["apex_foot_m"] - b["apex_foot_m"]) <= 1e-4


# --- the exported constants -------------------------------------------------------------------
def test_whole_periods_and_header():
    spec = hf.hop_spec(P, PAPER_GAINS, Hop(T_T=0.0304, t_d=0.0026, t_thrust_min=0.0049), HopShape(
        trigger="delay"))  # fmt: skip
    h = spec.hop
    assert (h.n_T, h.n_d, h.n_flight_min, h.n_thrust_min, h.trigger) == (30, 3, 20, 5, 1)
    assert hf.hop_spec(P, PAPER_GAINS, Hop(T_T=0.0306), HopShape()).hop.n_T == 31
    text = hf.hop_header(spec)
    assert "#define PNEULEG_HOP_N_T INT32_C(30)" in text
    assert "#define PNEULEG_HOP_TRIGGER INT32_C(1)" in text
    assert f"#define PNEULEG_HOP_DU_IQ INT32_C({h.du_iq})" in text
    assert h.du_iq == round(5.0 * 2.0 ** spec.ctrl.q["u"])
    # the flight set points are the energy-PD header's: z_f, p1f and the flight equilibrium
    c = spec.ctrl.constants
    assert c["ZD"].value == 0.05 and c["P1D"].value == 0.25e6
    assert c["P2D"].value == pytest.approx(0.25e6 + P.Fc / P.A, rel=1e-15)
    assert hf.hop_json(spec)["n_T"] == 30
    # the flight-time regulator's constants, off by default and exported when t_air > 0
    assert "#define PNEULEG_HOP_N_AIR INT32_C(0)" in text
    held = hf.hop_spec(P, PAPER_GAINS, Hop(t_air=0.3874, k_air=0.15, T_T_max=0.0805), HopShape())
    assert (held.hop.n_air, held.hop.k_air_q16, held.hop.n_T_max) == (387, 9830, 81)
    text = hf.hop_header(held)
    assert "#define PNEULEG_HOP_N_AIR INT32_C(387)" in text
    assert "#define PNEULEG_HOP_K_AIR_Q16 INT32_C(9830)" in text
    assert "#define PNEULEG_HOP_N_T_MAX INT32_C(81)" in text


@pytest.mark.parametrize(
    "hop, shape, match",
    [
        (Hop(a_T=0.0), HopShape(), "a_T"),
        (Hop(a_T=1.2), HopShape(), "a_T"),
        (Hop(T_T=0.0004), HopShape(), "T_T"),
        (Hop(t_d=-0.001), HopShape(trigger="delay"), "t_d"),
        (Hop(t_flight_min=float("inf")), HopShape(), "t_flight_min"),
        (Hop(), HopShape(trigger="late"), "trigger"),
        (Hop(t_air=0.4, T_T_max=0.02), HopShape(), "T_T_max"),
        (Hop(t_air=0.4, k_air=1.5), HopShape(), "k_air"),
        (Hop(t_air=0.4, T_T_max=40.0), HopShape(), "T_T_max"),
    ],
)
def test_bad_hop_constants_are_refused(hop, shape, match):
    with pytest.raises(ValueError, match=match):
        hf.hop_spec(P, PAPER_GAINS, hop, shape)


# --- `pneuleg export GAINS.json --hop HOP.json` -----------------------------------------------
def _files(tmp_path, hop: dict):
    gf, hf_ = tmp_path / "gains.json", tmp_path / "hop.json"
    gf.write_text(json.dumps(as_dict(PAPER_GAINS)))
    hf_.write_text(json.dumps(hop))
    return gf, hf_


def test_export_hop_writes_headers_that_build_and_equal_the_library(tmp_path):
    """The command's two headers are hop_spec's (dead band 0 asked for) and build with the C."""
    gf, hop_file = _files(tmp_path, {"T_T": 0.025, "a_T": 0.8, "trigger": "delay", "t_d": 0.002})
    out = tmp_path / "o"
    assert main(["export", str(gf), "--hop", str(hop_file), "--dead-band", "0", "--out",
                 str(out)]) == 0  # fmt: skip
    hop, shape = hf.load_hop(hop_file, P)
    spec = hf.hop_spec(P, PAPER_GAINS, hop, shape)
    text = (out / hf.HOP_HEADER_NAME).read_text()
    assert "#define PNEULEG_HOP_N_T INT32_C(25)" in text and "PNEULEG_HOP_N_D INT32_C(2)" in text
    gains_h = (out / fw.HEADER_NAME).read_text()
    assert f"#define PNEULEG_P2D_IQ INT32_C({spec.ctrl.iq('P2D')})" in gains_h
    assert f"#define PNEULEG_HOP_DU_IQ INT32_C({spec.hop.du_iq})" in text
    lib = out / "lib.so"
    cmd = ["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared"]
    cmd += [f"-I{out}", f"-I{FIRMWARE}", str(FIRMWARE / "pneuleg_ctrl.c")]
    subprocess.run([*cmd, str(FIRMWARE / "pneuleg_hop.c"), "-o", str(lib)], check=True)
    assert main(["export", str(gf), "--hop", str(hop_file), "--format", "json", "--out",
                 str(tmp_path / "j")]) == 0  # fmt: skip
    rec = json.loads((tmp_path / "j" / hf.HOP_JSON_NAME).read_text())
    assert rec["n_T"] == 25 and rec["trigger"] == "delay"


@pytest.mark.parametrize(
    "hop, extra, match",
    [
        ({"a_T": 1.5}, [], "a_T"),
        ({"T_T": 0.0001}, [], "T_T"),
        ({"trigger": "soon"}, [], "trigger"),
        ({"z_f": "high"}, [], "z_f"),
        ({}, ["--scenario", "sc.json"], "--scenario"),
        ({"h0": 0.001}, [], "h0"),
        ({"p1f": 0.9e6}, [], "p1f"),
    ],
)
def test_export_hop_bad_input_exit_2_nothing_written(tmp_path, capsys, hop, extra, match):
    gf, hop_file = _files(tmp_path, hop)
    out = tmp_path / "o"
    assert main(["export", str(gf), "--hop", str(hop_file), *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())
