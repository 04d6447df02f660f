"""Firmware export (`pneuleg export`, `pneuleg.firmware`) and the C controller in `firmware/`.

The C code is compiled with gcc into a temporary folder (with a header generated there) and
driven through ctypes with the same sensor traces as `pneuleg_jax.run_controller`: the paper
scenario's closed-loop trajectory and a random trace that sweeps the sensors' whole range.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import shutil
import subprocess
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from data import sensors
from pneuleg import firmware as ex
from pneuleg.cli import main
from pneuleg_jax import (
    PAPER_GAINS,
    PAPER_SCENARIO,
    Gains,
    Params,
    closed_loop,
    run_controller,
)
from pneuleg_jax.controller import chamber_energies, setpoint_energies

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
P = Params()
SC = PAPER_SCENARIO
# Gains unlike the paper's (larger, unequal, with offsets): catches a swapped or dropped term.
OTHER_GAINS = Gains(Kp1=0.12, Kp2=0.031, Kd1=4e-4, Kd2=2.5e-5, dE1=-3.5, dE2=1.25, Tc=2e-3)
# A dead band wide enough for the random trace to fall inside and outside it [J].
BAND = (40.0, 25.0)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


# --- building and driving the C library -------------------------------------------------------
class CController:
    """ctypes handle on one build of firmware/pneuleg_ctrl.c."""

    def __init__(self, path: Path):
        lib = ctypes.CDLL(str(path))
        f, d, i32 = ctypes.c_float, ctypes.c_double, ctypes.c_int32
        lib.pneuleg_ctrl_step.argtypes = [ctypes.c_void_p, f, f, f, *[ctypes.POINTER(f)] * 2]
        lib.pneuleg_ctrl_step_d.argtypes = [ctypes.c_void_p, d, d, d, *[ctypes.POINTER(d)] * 2]
        lib.pneuleg_ctrl_q_step.argtypes = [ctypes.c_void_p, i32, i32, i32]
        lib.pneuleg_ctrl_q_step.argtypes += [ctypes.POINTER(i32)] * 2
        lib.pneuleg_ctrl_q_step_f.argtypes = [ctypes.c_void_p, f, f, f, *[ctypes.POINTER(f)] * 2]
        self.lib = lib

    def _run(self, init, step, ctype, z, p1, p2, cast):
        state = ctypes.create_string_buffer(256)  # larger than either state struct
        init(state)
        a, b = ctype(), ctype()
        out = np.empty((len(z), 2))
        for n in range(len(z)):
            step(state, cast(z[n]), cast(p1[n]), cast(p2[n]), ctypes.byref(a), ctypes.byref(b))
            out[n] = a.value, b.value
        return out[:, 0], out[:, 1]

    def float_d(self, z, p1, p2):
        lib = self.lib
        return self._run(lib.pneuleg_ctrl_init, lib.pneuleg_ctrl_step_d, ctypes.c_double, z, p1,
                         p2, float)  # fmt: skip

    def float_f(self, z, p1, p2):
        lib = self.lib
        return self._run(lib.pneuleg_ctrl_init, lib.pneuleg_ctrl_step, ctypes.c_float, z, p1, p2,
                         float)  # fmt: skip

    def fixed(self, z_q, p1_q, p2_q):
        lib = self.lib
        u1, u2 = self._run(lib.pneuleg_ctrl_q_init, lib.pneuleg_ctrl_q_step, ctypes.c_int32, z_q,
                           p1_q, p2_q, int)  # fmt: skip
        return u1.astype(np.int64), u2.astype(np.int64)

    def fixed_f(self, z, p1, p2):
        lib = self.lib
        return self._run(lib.pneuleg_ctrl_q_init, lib.pneuleg_ctrl_q_step_f, ctypes.c_float, z, p1,
                         p2, float)  # fmt: skip


def build(folder: Path, spec: ex.FirmwareSpec, *defines: str) -> CController:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / ex.HEADER_NAME).write_text(ex.c_header(spec))
    lib = folder / "libpneuleg_ctrl.so"
    cmd = ["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC"]
    cmd += ["-shared", *(f"-D{d}" for d in defines), f"-I{folder}", f"-I{FIRMWARE}"]
    subprocess.run([*cmd, str(FIRMWARE / "pneuleg_ctrl.c"), "-o", str(lib)], check=True)
    return CController(lib)


@pytest.fixture(scope="module")
def specs():
    return {
        "paper": ex.firmware_spec(P, PAPER_GAINS, SC),
        "other": ex.firmware_spec(P, OTHER_GAINS, SC),
        "q11": ex.firmware_spec(P, OTHER_GAINS, SC, q=11),
        "band": ex.firmware_spec(P, OTHER_GAINS, SC, dead_band=BAND),
    }


@pytest.fixture(scope="module")
def libs(tmp_path_factory, specs):
    root = tmp_path_factory.mktemp("firmware")
    out = {name: build(root / name, spec) for name, spec in specs.items()}
    out["paper_f32"] = build(root / "paper_f32", specs["paper"], "PNEULEG_REAL_FLOAT")
    return out


# --- sensor traces ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def traces():
    traj = closed_loop(P, PAPER_GAINS, SC, 600)
    paper = tuple(np.asarray(a) for a in (traj.z, traj.p1, traj.p2))
    rng = np.random.default_rng(20260302)
    n = 800
    # random walks with jumps, over the whole stroke and the PSE520's accepted range
    z = np.clip(0.12 + np.cumsum(rng.normal(0, 4e-3, n)), 0.0, P.s)
    z[rng.integers(0, n, 20)] = rng.uniform(0, P.s, 20)
    pr = [
        np.clip(3e5 + np.cumsum(rng.normal(0, 8e3, n)), -0.9e5, sensors.PRESSURE_LOG_MAX_PA)
        for _ in range(2)
    ]
    for p_ in pr:
        p_[rng.integers(0, n, 20)] = rng.uniform(-1e5, sensors.PRESSURE_LOG_MAX_PA, 20)
    return {"paper": paper, "random": (z, pr[0], pr[1])}


def on_grid(spec, z, p1, p2):
    """The traces as the fixed-point controller's Q inputs, and the same values in SI."""
    qz, qp = spec.q["z"], spec.q["p"]
    zq = np.asarray(ex.to_q_input(z, qz, *spec.inputs["z"]))
    p1q = np.asarray(ex.to_q_input(p1, qp, *spec.inputs["p"]))
    p2q = np.asarray(ex.to_q_input(p2, qp, *spec.inputs["p"]))
    return (zq, p1q, p2q), (zq / 2.0**qz, p1q / 2.0**qp, p2q / 2.0**qp)


def jax_u(g, z, p1, p2):
    return tuple(np.asarray(u) for u in run_controller(P, g, SC, z, p1, p2))


# --- float version: within 1e-5 V of JAX ------------------------------------------------------
@pytest.mark.parametrize("trace", ["paper", "random"])
@pytest.mark.parametrize("which", ["paper", "other"])
def test_float_controller_matches_jax(libs, traces, trace, which):
    g = PAPER_GAINS if which == "paper" else OTHER_GAINS
    z, p1, p2 = traces[trace]
    u_ref = jax_u(g, z, p1, p2)
    u_c = libs[which].float_d(z, p1, p2)
    for ref, c in zip(u_ref, u_c, strict=True):
        assert np.max(np.abs(c - ref)) <= 1e-5
    # the float API: float32 inputs (compare on the same float32 values) and outputs
    z32, p132, p232 = (np.float32(a).astype(float) for a in (z, p1, p2))
    u_ref32 = jax_u(g, z32, p132, p232)
    for ref, c in zip(u_ref32, libs[which].float_f(z32, p132, p232), strict=True):
        assert np.max(np.abs(c - ref)) <= 1e-5
    # the trace must exercise saturation and the linear range, or the test proves little
    u = np.concatenate(u_ref)
    assert np.any((u > 0.1) & (u < 9.9))
    if trace == "random":
        assert np.any(u == 0.0) and np.any(u == 10.0)


def test_float32_build_matches_jax_on_the_paper_trace(libs, traces):
    """With ``PNEULEG_REAL_FLOAT`` (float arithmetic, as the C28x's 32-bit double): measured
    5e-6 V at worst on this trace; ``E ~ 200 J`` in float32 carries ~1e-5 J of rounding, times
    ``Kp + 2 Kd/Tc = 0.25 V/J``, so 1e-5 V holds here but is not guaranteed for larger gains."""
    z, p1, p2 = (np.float32(a).astype(float) for a in traces["paper"])
    for ref, c in zip(jax_u(PAPER_GAINS, z, p1, p2), libs["paper_f32"].float_f(z, p1, p2),
                      strict=True):  # fmt: skip
        assert np.max(np.abs(c - ref)) <= 1e-5


# --- fixed-point version: bit-exact with the Python emulation, within a derived bound of JAX ----
@pytest.mark.parametrize("trace", ["paper", "random"])
@pytest.mark.parametrize("which", ["paper", "other", "q11", "band"])
def test_fixed_controller_c_equals_python_emulation(libs, specs, traces, trace, which):
    spec = specs[which]
    (zq, p1q, p2q), _ = on_grid(spec, *traces[trace])
    c1, c2 = libs[which].fixed(zq, p1q, p2q)
    e1, e2 = ex.run_fixed_controller(spec, zq, p1q, p2q)
    np.testing.assert_array_equal(c1, e1)
    np.testing.assert_array_equal(c2, e2)


def test_fixed_float_wrapper_converts_like_iqmath(libs, specs, traces):
    """``pneuleg_ctrl_q_step_f``: clamp, truncate towards zero (``_IQN``), step, back to volts."""
    spec = specs["paper"]
    z, p1, p2 = (np.float32(a).astype(float) for a in traces["random"])
    (zq, p1q, p2q), _ = on_grid(spec, z, p1, p2)
    e1, e2 = ex.run_fixed_controller(spec, zq, p1q, p2q)
    c1, c2 = libs["paper"].fixed_f(z, p1, p2)
    qu = spec.q["u"]
    np.testing.assert_array_equal(c1, np.float32(e1 / 2.0**qu))
    np.testing.assert_array_equal(c2, np.float32(e2 / 2.0**qu))


def fixed_point_bound(spec: ex.FirmwareSpec, g: Gains, z, p1, p2) -> tuple[np.ndarray, ...]:
    """Per-sample bound on |u_fixed - u_float64| [V] for inputs on the Q grid (so the inputs are
    exact and only the arithmetic and the stored constants differ).

    Notation: ``d(x)`` the error of the firmware's ``x``; ``c^`` a stored constant, ``d(c)`` =
    ``|c^ - c|`` (from the header); a truncating multiply into ``Qr`` adds at most ``2^-Qr``.
    Channel 1 (channel 2 alike with ``h2 = z + z20``, ``h2d = zd + z20``):

    - ``h = L1^ - z``:                 ``d(h) = d(L1)`` (``z`` exact, the subtraction exact)
    - ``ph = p h`` into ``Q_ph``:      ``d(ph) <= |p| d(h) + 2^-Qph``
    - ``phd = p1d^ (L1^ - zd^)``:      ``d(phd) <= |p1d| (d(L1) + d(zd)) + |hd^| d(p1d) + 2^-Qph``
    - ``D = phd - ph``:                ``d(D) <= d(ph) + d(phd)``
    - ``e = CE^ D`` into ``Q_e``, ``+ dE^``: ``d(e) <= |D| d(CE) + |CE^| d(D) + 2^-Qe + d(dE)``
    - ``De = e - e_prev`` (0 first):   ``d(De) <= d(e_n) + d(e_n-1)``
    - ``u = u0^ + Kp^ e + KDT^ De``, two multiplies into ``Q_u``:
      ``d(u) <= d(u0) + |e| d(Kp) + |Kp^| d(e) + |De| d(KDT) + |KDT^| d(De) + 2 2^-Qu``
    - the clip to [0, 10] V (exact in ``Q_u``) is 1-Lipschitz, so ``d(u)`` bounds the output.

    ``|p|, |D|, |e|, |De|`` are the exact values, taken from float64 (a relative 1e-9 margin
    covers float64's own rounding). Each ``d(...)`` term uses the sample's own magnitudes.
    """
    k = {name: c for name, c in spec.constants.items()}

    def d(name):
        return abs(k[name].stored - k[name].value)

    def s(name):
        return abs(k[name].stored)

    qph, qe, qu = (2.0 ** -spec.q[n] for n in ("ph", "e", "u"))
    E1, E2 = chamber_energies(jnp.asarray(z), jnp.asarray(p1), jnp.asarray(p2), P)
    E1d, E2d = setpoint_energies(P, g, SC)
    out = []
    for i, E, Ed, p, dh, zd_term in (
        ("1", E1, E1d, p1, d("L1"), d("L1") + d("ZD")),
        ("2", E2, E2d, p2, d("Z20"), d("ZD") + d("Z20")),
    ):
        pd = k[f"P{i}D"]
        hd = (P.s + P.z10 - SC.zd) if i == "1" else (SC.zd + P.z20)
        e = np.asarray(Ed - E)
        De = np.concatenate([[0.0], np.diff(e)])
        D = (e - g.dE1 if i == "1" else e - g.dE2) / k["CE"].value
        d_ph = np.abs(p) * dh + qph
        d_phd = abs(pd.value) * zd_term + (hd + zd_term) * d(f"P{i}D") + qph
        d_e = np.abs(D) * d("CE") + s("CE") * (d_ph + d_phd) + qe + d(f"DE{i}")
        d_De = d_e + np.concatenate([[0.0], d_e[:-1]])
        d_De[0] = 0.0
        d_u = (
            d("U0")
            + np.abs(e) * d(f"KP{i}")
            + s(f"KP{i}") * d_e
            + np.abs(De) * d(f"KDT{i}")
            + s(f"KDT{i}") * d_De
            + 2 * qu
        )
        out.append(d_u * (1 + 1e-9) + 1e-12)
    return tuple(out)


@pytest.mark.parametrize("trace", ["paper", "random"])
@pytest.mark.parametrize("which", ["paper", "other", "q11"])
def test_fixed_controller_within_derived_bound_of_jax(libs, specs, traces, trace, which):
    spec = specs[which]
    g = PAPER_GAINS if which == "paper" else OTHER_GAINS
    (zq, p1q, p2q), (z, p1, p2) = on_grid(spec, *traces[trace])
    u_ref = jax_u(g, z, p1, p2)
    u_q = libs[which].fixed(zq, p1q, p2q)
    bounds = fixed_point_bound(spec, g, z, p1, p2)
    for ref, uq, bound in zip(u_ref, u_q, bounds, strict=True):
        err = np.abs(uq / 2.0 ** spec.q["u"] - ref)
        assert np.all(err <= bound), f"worst {np.max(err - bound):.3g} V over the bound"
    if which == "paper":
        # auto formats on the paper's gains: the bound itself is tight enough to matter
        assert max(np.max(b) for b in bounds) < 2e-4


def test_bound_derivation_is_not_vacuous(specs, traces):
    """A one-LSB change of the stored Kp (a wrong rounding) must break the bound on the random
    trace, so the derived bound is sharp enough to catch arithmetic slips."""
    spec = specs["other"]
    kp = spec.constants["KP1"]
    bad = spec._replace(constants={**spec.constants, "KP1": kp._replace(iq=kp.iq + 2**12)})
    (zq, p1q, p2q), (z, p1, p2) = on_grid(spec, *traces["random"])
    u1, _ = ex.run_fixed_controller(bad, zq, p1q, p2q)
    ref1, _ = jax_u(OTHER_GAINS, z, p1, p2)
    bound1, _ = fixed_point_bound(spec, OTHER_GAINS, z, p1, p2)
    assert np.any(np.abs(u1 / 2.0 ** spec.q["u"] - ref1) > bound1)


# --- Q formats ----------------------------------------------------------------------------------
def test_auto_formats_are_the_finest_that_hold_each_range(specs):
    spec = specs["paper"]
    for name, q in spec.q.items():
        lo, hi = ex.q_range(q)
        assert spec.bounds[name] <= hi
        if q < ex.Q_MAX:
            assert spec.bounds[name] > ex.q_range(q + 1)[1]
    for c in spec.constants.values():
        assert abs(c.stored - c.value) <= 2.0 ** -(c.q + 1)
        assert -(2**31) <= c.iq < 2**31


def test_global_q_puts_everything_in_one_format(specs):
    spec = specs["q11"]
    assert set(spec.q.values()) == {11}
    assert {c.q for c in spec.constants.values()} == {11}


def test_inputs_at_their_clamps_stay_in_range(specs):
    """At every corner of the clamped input box the fixed-point step's intermediates stay inside
    int32 (computed exactly with Python integers, so no wrap-around can hide an overflow)."""
    lim = 2**31
    for spec in specs.values():
        c = {n: k.iq for n, k in spec.constants.items()}
        sh = ex._shifts(spec)
        phd = {
            "1": (c["P1D"] * (c["L1"] - c["ZD"])) >> sh["ph"],
            "2": (c["P2D"] * (c["ZD"] + c["Z20"])) >> sh["ph"],
        }
        for i in ("1", "2"):
            errors = []
            for z in spec.inputs["z"]:
                for p in spec.inputs["p"]:
                    zq = math.trunc(z * 2.0 ** spec.q["z"])
                    pq = math.trunc(p * 2.0 ** spec.q["p"])
                    h = c["L1"] - zq if i == "1" else zq + c["Z20"]
                    D = phd[i] - ((pq * h) >> sh["ph"])
                    assert abs(D) < lim
                    errors.append(((c["CE"] * D) >> sh["e"]) + c[f"DE{i}"])
            for e in errors:
                for de in (max(errors) - min(errors), min(errors) - max(errors)):
                    u = c["U0"] + ((c[f"KP{i}"] * e) >> sh[f"kp{i}"])
                    u += (c[f"KDT{i}"] * de) >> sh[f"kdt{i}"]
                    assert abs(de) < lim and abs(u) < lim


# --- the command ----------------------------------------------------------------------------------
def gains_file(tmp_path: Path, **values) -> Path:
    obj = {**PAPER_GAINS._asdict(), **values}
    obj = {k: v for k, v in obj.items() if v is not DROP}
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(obj))
    return path


DROP = object()


def test_export_header_says_what_it_was_made_from(tmp_path, capsys):
    gf = gains_file(tmp_path, Kp1=0.05)
    assert main(["export", str(gf), "--format", "c-header", "--out", str(tmp_path / "o")]) == 0
    text = (tmp_path / "o" / ex.HEADER_NAME).read_text()
    assert hashlib.sha256(gf.read_bytes()).hexdigest() in text
    assert str(gf) in text and "pneuleg_version: 0.1.0" in text
    assert "Kp1=0.05" in text and "m=1.277" in text and "p2d=313660.0" in text
    for name in ("A", "S", "Z10", "Z20", "K", "U0", "TC", "KP1", "KP2", "KD1", "KD2", "DE1",
                 "DE2", "ZD", "P1D", "P2D"):  # fmt: skip
        assert f"#define PNEULEG_{name} " in text
        assert f"#define PNEULEG_{name}_Q " in text
        assert f"#define PNEULEG_{name}_IQ " in text
    assert "#define PNEULEG_KP1 0.05\n" in text
    assert ex.HEADER_NAME in capsys.readouterr().out


def test_export_json_and_q_option(tmp_path, capsys):
    gf = gains_file(tmp_path)
    out = tmp_path / "o"
    assert main(["export", str(gf), "--format", "json", "--q", "10", "--out", str(out)]) == 0
    obj = json.loads((out / ex.JSON_NAME).read_text())
    assert obj["q_mode"] == "Q10"
    assert {v["q"] for v in obj["quantities"].values()} == {10}
    kp = obj["constants"]["KP1"]
    assert kp["q"] == 10 and kp["iq"] == round(0.0458 * 1024)
    assert obj["provenance"]["gains_sha256"] == hashlib.sha256(gf.read_bytes()).hexdigest()


def test_export_uses_scenario_and_params(tmp_path):
    gf = gains_file(tmp_path)
    sc = tmp_path / "sc.json"
    sc.write_text(json.dumps({"zd": 0.12, "p1d": 250000.0}))
    pf = tmp_path / "p.json"
    pf.write_text(json.dumps({"A": 1.5e-3}))
    out = tmp_path / "o"
    args = ["export", str(gf), "--format", "json", "--scenario", str(sc), "--params", str(pf)]
    assert main([*args, "--out", str(out)]) == 0
    obj = json.loads((out / ex.JSON_NAME).read_text())
    assert obj["constants"]["ZD"]["value"] == 0.12
    assert obj["constants"]["P1D"]["value"] == 250000.0
    assert obj["constants"]["A"]["value"] == 1.5e-3
    assert obj["provenance"]["params_sha256"] == hashlib.sha256(pf.read_bytes()).hexdigest()


def refused(tmp_path, capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    return err


def test_refuses_missing_field(tmp_path, capsys):
    gf = gains_file(tmp_path, Kd2=DROP)
    err = refused(tmp_path, capsys, ["export", str(gf), "--out", str(tmp_path / "o")])
    assert "missing field Kd2" in err and str(gf) in err


def test_refuses_non_numeric_field(tmp_path, capsys):
    gf = gains_file(tmp_path, Kp2="0.0458")
    err = refused(tmp_path, capsys, ["export", str(gf), "--out", str(tmp_path / "o")])
    assert "Kp2: expected a number" in err


def test_refuses_nan_field(tmp_path, capsys):
    gf = tmp_path / "gains.json"
    gf.write_text(json.dumps({**PAPER_GAINS._asdict(), "dE1": float("nan")}))  # writes NaN
    err = refused(tmp_path, capsys, ["export", str(gf), "--out", str(tmp_path / "o")])
    assert "dE1: expected a finite number, got nan" in err


@pytest.mark.parametrize("tc", [0.0, -1e-3])
def test_refuses_non_positive_period(tmp_path, capsys, tc):
    gf = gains_file(tmp_path, Tc=tc)
    err = refused(tmp_path, capsys, ["export", str(gf), "--out", str(tmp_path / "o")])
    assert "Tc = " in err and "must be > 0 s" in err


def test_extra_keys_are_ignored(tmp_path):
    # CONTRACT.md welcomes extra keys (e.g. a record of the plant the gains were tuned on).
    gf = gains_file(tmp_path, plant={"Fc": 10.0}, note="tuned 2026-12-16")
    assert main(["export", str(gf), "--out", str(tmp_path / "o")]) == 0


def test_refuses_value_that_does_not_fit_requested_q(tmp_path, capsys):
    gf = gains_file(tmp_path)
    argv = ["export", str(gf), "--q", "20", "--out", str(tmp_path / "o")]
    err = refused(tmp_path, capsys, argv)
    # the pressures' bound (the PSE520 range) is the first that cannot fit Q20's +-2048
    assert "1.02e+06" in err and "Q20" in err and "range [-2048, 2047.999999" in err


def test_refuses_gain_too_large_for_requested_q(tmp_path, capsys):
    gf = gains_file(tmp_path, Kp1=3000.0)
    err = refused(tmp_path, capsys, ["export", str(gf), "--q", "11", "--out", str(tmp_path / "o")])
    assert "does not fit Q11" in err and "range [-1048576" in err


@pytest.mark.parametrize("q", ["0", "31"])
def test_refuses_q_outside_iqmath(tmp_path, capsys, q):
    gf = gains_file(tmp_path)
    err = refused(tmp_path, capsys, ["export", str(gf), "--q", q, "--out", str(tmp_path / "o")])
    assert f"--q {q}" in err and "Q1 .. Q30" in err


def test_refuses_unreadable_gains_file(tmp_path, capsys):
    err = refused(tmp_path, capsys, ["export", str(tmp_path / "nope.json"), "--out",
                                     str(tmp_path / "o")])  # fmt: skip
    assert "nope.json" in err and "cannot read" in err


# --- the firmware in the loop -------------------------------------------------------------------
@pytest.fixture(scope="module")
def cosim(specs):
    return ex.cosimulate(P, SC, specs["paper"], 400)


def test_cosimulation_reads_the_sensors_grids(cosim):
    z_counts = np.asarray(cosim.z_meas) / sensors.ENCODER_RESOLUTION_M
    codes = np.asarray(cosim.p1_meas) / sensors.PRESSURE_LSB_PA
    np.testing.assert_allclose(z_counts, np.round(z_counts), atol=1e-6)
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-6)
    assert np.max(np.abs(np.asarray(cosim.z_meas - cosim.traj.z))) <= 0.5e-5 + 1e-12
    assert np.max(np.abs(np.asarray(cosim.p2_meas - cosim.traj.p2))) <= sensors.PRESSURE_LSB_PA / 2


def test_cosimulation_commands_are_the_c_controllers(libs, specs, cosim):
    """The loop's commands are bit for bit what the C library gives on the loop's own readings."""
    spec = specs["paper"]
    (zq, p1q, p2q), _ = on_grid(spec, cosim.z_meas, cosim.p1_meas, cosim.p2_meas)
    c1, c2 = libs["paper"].fixed(zq, p1q, p2q)
    qu = spec.q["u"]
    np.testing.assert_array_equal(c1 / 2.0**qu, np.asarray(cosim.traj.u1))
    np.testing.assert_array_equal(c2 / 2.0**qu, np.asarray(cosim.traj.u2))


def test_cosimulation_without_sensor_quantisation_is_the_model(specs):
    """Fixed-point arithmetic alone moves the paper's run by far less than an encoder count."""
    fw = ex.cosimulate(P, SC, specs["paper"], 600, quantise_sensors=False)
    ideal = closed_loop(P, PAPER_GAINS, SC, 600)  # the traces fixture's compiled rollout
    assert np.max(np.abs(np.asarray(fw.traj.z - ideal.z))) < 1e-7
    assert np.max(np.abs(np.asarray(fw.traj.p1 - ideal.p1))) < 1.0


def test_warns_about_constants_a_coarse_q_spoils(tmp_path, capsys):
    gf = gains_file(tmp_path)
    assert main(["export", str(gf), "--q", "11", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "warning: KD1 = 0.0001 is stored as 0 in Q11 (relative error 100.0%)" in err
    assert main(["export", str(gf), "--out", str(tmp_path / "o")]) == 0
    assert "warning" not in capsys.readouterr().err  # auto formats: all within 0.1 %


# --- the dead band on the energy errors -------------------------------------------------------
def test_dead_band_zeroes_the_error_inside_and_keeps_it_outside(libs, specs, traces):
    (zq, p1q, p2q), _ = on_grid(specs["band"], *traces["random"])
    u0 = specs["band"].iq("U0")
    for banded, plain in zip(libs["band"].fixed(zq, p1q, p2q), libs["other"].fixed(zq, p1q, p2q),
                             strict=True):  # fmt: skip
        assert np.any((banded == u0) & (plain != u0))  # inside: the command stays at null
        assert np.mean(banded == plain) > 0.3  # outside (and after a sample outside): unchanged


def test_float_controller_with_dead_band_matches_its_definition(libs, traces):
    """The float step with ``PNEULEG_DB1/2``: eq. 9's energy errors, zero within the band, then
    the PD law, computed here in NumPy from the model's energies."""
    z, p1, p2 = traces["random"]
    g = OTHER_GAINS
    E1d, E2d = (float(v) for v in setpoint_energies(P, g, SC))
    E1, E2 = (np.asarray(v) for v in chamber_energies(z, p1, p2, P))
    for i, (e, kp, kd, b) in enumerate(
        ((E1d - E1, g.Kp1, g.Kd1, BAND[0]), (E2d - E2, g.Kp2, g.Kd2, BAND[1]))
    ):
        e = np.where(np.abs(e) > b, e, 0.0)
        de = np.concatenate([[0.0], np.diff(e)]) / g.Tc
        ref = np.clip(P.u0 + kp * e + kd * de, 0.0, 10.0)
        c = libs["band"].float_d(z, p1, p2)[i]
        assert np.max(np.abs(c - ref)) <= 1e-5
        assert np.any(e == 0.0) and np.any(e != 0.0)


def test_export_dead_band_option_and_gains_file(tmp_path, capsys):
    def band(*extra, **gains):
        out = tmp_path / "o"
        gf = gains_file(tmp_path, **gains)
        assert main(["export", str(gf), "--format", "json", *extra, "--out", str(out)]) == 0
        c = json.loads((out / ex.JSON_NAME).read_text())["constants"]
        return c["DB1"]["value"], c["DB2"]["value"]

    assert band() == pytest.approx(ex.sensor_dead_band(P, SC))  # default: auto
    assert band("--dead-band", "0") == (0.0, 0.0)
    assert band("--dead-band", "0.3,0.2") == (0.3, 0.2)
    assert band(dead_band_J=[0.25, 0.125]) == (0.25, 0.125)
    assert band("--dead-band", "0", dead_band_J=[0.25, 0.125]) == (0.0, 0.0)
    assert main(["export", str(gains_file(tmp_path)), "--dead-band", "-1",
                 "--out", str(tmp_path / "o")]) == 2  # fmt: skip
    assert "--dead-band" in capsys.readouterr().err


def test_dead_band_silences_the_valves_at_rest():
    """The paper's gains with the encoder and the 12-bit converter in the loop chatter at rest
    (the commands switch between neighbouring codes' values); the default band stops that."""
    n, rest = 1200, 0.8
    plain = ex.cosimulate(P, SC, ex.firmware_spec(P, PAPER_GAINS, SC), n).traj
    band = ex.firmware_spec(P, PAPER_GAINS, SC, dead_band=ex.sensor_dead_band(P, SC))
    banded = ex.cosimulate(P, SC, band, n).traj
    Tc = PAPER_GAINS.Tc
    assert ex.switchings_per_s(plain.u1, Tc, rest) > 100
    assert ex.switchings_per_s(plain.u2, Tc, rest) > 100
    assert ex.switchings_per_s(banded.u1, Tc, rest) == 0.0
    assert ex.switchings_per_s(banded.u2, Tc, rest) == 0.0
    assert float(np.max(banded.z)) - SC.zd <= 1e-6  # no overshoot beyond 1 um
