"""The ``pneuleg simulate`` command: its files, and every CLI error as one line and exit 2;
the console script's CPU devices."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import data
from pneuleg.cli import main


def test_simulate_writes_log_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--t-final", "0.5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "overshoot_mm",
        "final_error_mm",
        "final_p1_error_MPa",
        "final_p2_error_MPa",
        "settling_time_s",
    ):
        assert isinstance(summary[key], float)
    log = data.read_log(out / "trajectory.csv")
    assert len(log) == 501 and log.Tc == pytest.approx(1e-3)
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert "final error" in capsys.readouterr().out


def test_open_loop_on_a_log(tmp_path):
    out = tmp_path / "cl"
    assert main(["simulate", "--out", str(out), "--t-final", "0.2"]) == 0
    out2 = tmp_path / "ol"
    assert main(["simulate", "--open-loop", str(out / "trajectory.csv"), "--out", str(out2)]) == 0
    log = data.read_log(out2 / "trajectory.csv")
    src = data.read_log(out / "trajectory.csv")
    np.testing.assert_array_equal(log.t, src.t)
    fit = json.loads((out2 / "summary.json").read_text())["fit"]
    assert set(fit) >= {"rms_z", "rms_p1", "rms_p2", "nrmse_z"}


def test_open_loop_spools_at_null_replay_a_step_from_its_first_row(tmp_path):
    """The closed loop starts with the valves at null and its first command already the step's:
    replayed with ``--spools null`` it is reproduced; the default (at rest for the first
    voltages) is not, and each summary says which it used."""
    out = tmp_path / "cl"
    assert main(["simulate", "--out", str(out), "--t-final", "0.2"]) == 0
    rms = {}
    for spools in ("rest", "null"):
        o = tmp_path / spools
        args = ["simulate", "--open-loop", str(out / "trajectory.csv"), "--out", str(o)]
        assert main([*args, "--spools", spools]) == 0
        summary = json.loads((o / "summary.json").read_text())
        assert summary["spools"] == spools
        rms[spools] = summary["fit"]["rms_p2"]
    assert rms["null"] < 50.0  # Pa: the logged voltages' rounding only
    assert rms["rest"] > 20 * rms["null"]


def _bad_params(tmp_path):
    f = tmp_path / "p.json"
    f.write_text('{"m": -2}')
    return ["--params", str(f)]


def _bad_json(tmp_path):
    f = tmp_path / "g.json"
    f.write_text("{")
    return ["--gains", str(f)]


def _bad_log(tmp_path):
    f = tmp_path / "log.csv"
    f.write_text("t_s,z_m,p1_MPa,p2_MPa,u1_V\n0,0.1,0.2,0.2,5\n")
    return ["--open-loop", str(f)]


@pytest.mark.parametrize(
    ("make_args", "match"),
    [
        (lambda t: ["--t-final", "-1"], "--t-final -1: must be a positive"),
        (lambda t: ["--t-final", "0.0015"], "whole number of periods"),
        (lambda t: ["--t-final", "soon"], "invalid float value"),
        (lambda t: ["--n-sub", "0"], "--n-sub 0: must be >= 1"),
        (lambda t: ["--flow", "magic"], "invalid choice"),
        (lambda t: ["--bogus"], "unrecognized arguments"),
        (_bad_params, "m = -2: must be > 0"),
        (_bad_json, "not valid JSON"),
        (lambda t: ["--scenario", str(t / "missing.json")], "cannot read"),
        (_bad_log, "missing"),
        (lambda t: ["--open-loop", str(t / "none.csv")], "none.csv"),
    ],
)
def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, make_args, match):
    args = ["simulate", "--out", str(tmp_path / "o"), *make_args(tmp_path)]
    with (
        pytest.raises(SystemExit)
        if match in ("invalid float value", "invalid choice", "unrecognized arguments")
        else _nullcontext()
    ):
        status = main(args)
        assert status == 2
    err = capsys.readouterr().err
    assert match in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


_DEVICES = """
import jax
from pneuleg.cli import use_every_core
use_every_core()
print(len(jax.devices()))
"""


@pytest.mark.parametrize(
    ("chosen", "expected"),
    [
        ({}, None),  # one per core
        ({"JAX_NUM_CPU_DEVICES": "1"}, 1),
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}, 3),
    ],
)
def test_console_script_makes_one_cpu_device_per_core_unless_told(chosen, expected):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_NUM_CPU_DEVICES", "XLA_FLAGS")}
    env.update(chosen, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", _DEVICES], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    cores = len(os.sched_getaffinity(0))
    assert int(proc.stdout) == (cores if expected is None else expected)


_CPUINFO = "processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 avx2 fma {extra}\n\n"


@pytest.mark.parametrize(
    ("extra", "flags", "expected"),
    [
        ("avx512f avx512dq", "", "--xla_cpu_prefer_vector_width=512"),
        ("avx512f", "--xla_force_host_platform_device_count=2",
         "--xla_force_host_platform_device_count=2 --xla_cpu_prefer_vector_width=512"),
        ("avx512f", "--xla_cpu_prefer_vector_width=256", "--xla_cpu_prefer_vector_width=256"),
        ("avx512vl", "", ""),  # no avx512f: XLA's own width
        ("", "", ""),
    ],
)  # fmt: skip
def test_wide_vectors_only_on_avx512_cores_and_never_over_the_users_choice(
    monkeypatch, extra, flags, expected
):
    from pneuleg.runtime import cpu_has_avx512, use_wide_vectors

    monkeypatch.setenv("XLA_FLAGS", flags)
    assert use_wide_vectors(_CPUINFO.format(extra=extra)) == (expected != flags)
    assert os.environ["XLA_FLAGS"] == expected
    assert cpu_has_avx512("") is False  # an unreadable cpuinfo: no claim


def test_a_cache_folder_that_cannot_be_made_is_reported_and_skipped(tmp_path, capsys):
    import jax

    from pneuleg.cli import use_compilation_cache

    before = jax.config.jax_compilation_cache_dir
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    use_compilation_cache(str(blocker / "cache"))
    assert "no compilation cache" in capsys.readouterr().err
    use_compilation_cache("")  # none asked for
    assert jax.config.jax_compilation_cache_dir == before


def test_the_cache_folder_defaults_to_the_environment_then_the_home(monkeypatch):
    """``PNEULEG_CACHE_DIR`` (this suite's own, tests/conftest.py) is the default where set, the
    user's ``~/.cache/pneuleg/jax`` where not; ``--cache-dir`` wins over both."""
    import argparse

    from pneuleg.runtime import CACHE_DIR, add_cache_dir

    def parsed(*argv):
        ap = argparse.ArgumentParser()
        add_cache_dir(ap)
        return ap.parse_args(list(argv)).cache_dir

    monkeypatch.setenv("PNEULEG_CACHE_DIR", "/somewhere/else")
    assert parsed() == "/somewhere/else" and parsed("--cache-dir", "") == ""
    monkeypatch.delenv("PNEULEG_CACHE_DIR")
    assert parsed() == str(CACHE_DIR)


def test_python_m_runs_the_console_script(tmp_path):
    # bench.tune_bench (and users without the console script on PATH) run it this way.
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-m", "pneuleg.cli", "export", "missing.json", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("pneuleg export: error:") and "missing.json" in proc.stderr
