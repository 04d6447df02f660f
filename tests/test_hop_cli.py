"""The ``pneuleg hop`` command: its files (CONTRACT.md's hops.json keys, the log with the
rig's columns, the figure) and its bad input, one line naming the field and exit 2."""

import json

import numpy as np
import pytest

import data
from pneuleg.cli import main

HOP_KEYS = {
    "apex_foot_m", "apex_body_m", "period_s", "stance_s", "touchdown_z_error_mm",
    "touchdown_p1_error_MPa", "touchdown_p2_error_MPa", "switch_z_error_mm",
    "switch_p1_error_MPa", "switch_p2_error_MPa", "air_g", "bottomed",
}  # fmt: skip


def test_hop_writes_log_hops_and_figure(tmp_path, capsys):
    out = tmp_path / "hop"
    assert main(["hop", "--hops", "2", "--out", str(out)]) == 0
    result = json.loads((out / "hops.json").read_text())
    assert len(result["hops"]) == 2 and {"apex_change_mm", "return_map_slope"} <= set(result)
    assert all(HOP_KEYS <= set(h) for h in result["hops"])
    log = data.read_log(out / "trajectory.csv")
    assert log.Tc == pytest.approx(1e-3) and log.contact is not None
    assert {"y_m", "hf_m", "phase"} <= set(log.extra)
    assert set(np.unique(log.extra["phase"])) == {0.0, 1.0, 2.0}
    # The log runs past the touchdown that completes the second hop until the switch is seen.
    assert result["hops"][-1]["touchdown_s"] < log.t[-1] < result["hops"][-1]["touchdown_s"] + 0.03
    assert log.contact[-1] == 1.0 and log.extra["switch"][-1] == 1.0
    assert all(isinstance(result["hops"][-1][k], float) for k in HOP_KEYS - {"bottomed"})
    np.testing.assert_allclose(log.extra["hf_m"], log.extra["y_m"] + log.z - 0.35, atol=1e-12)
    assert (out / "hop.png").stat().st_size > 10_000
    assert "2 hops" in capsys.readouterr().out


def _write(path, obj):
    path.write_text(json.dumps(obj))
    return str(path)


@pytest.mark.parametrize(
    ("params", "hop", "needle"),
    [
        ({"ps": 5e4}, {}, "a_T = 1: the thrust cannot lift the rig"),
        ({"M": 100.0}, {}, "a_T = 1: the thrust cannot lift the rig"),
        (None, {"a_T": 0.0}, "a_T = 0: must be in (0, 1]"),
        (None, {"z_f": 0.3}, "z_f = 0.3: must be inside the stroke"),
        (None, {"p1f": 0.6e6}, "p1f = 600000: above the supply pressure"),
        (None, {"h0": 0.002}, "h0 = 0.002: below the switch's range"),
        (None, {"t_air": 0.01}, "t_air = 0.01: a flight time to hold must be longer"),
        (None, {"t_air": 0.4, "k_air": 0.0}, "k_air = 0: must be in (0, 1]"),
        (None, {"t_air": 0.4, "T_T_max": 0.01}, "T_T_max = 0.01: must be at least T_T"),
        (None, {"h_on": 0.02}, "h_on = 0.02: must be inside the switch's sensing range"),
        (None, {"trigger": "soon"}, "trigger = 'soon'"),
        (None, {"zf": 0.05}, "unknown hop keys: zf"),
        ({"M": -1.0}, {}, "M = -1: must be > 0"),
    ],
)
def test_bad_hop_input_is_one_line_and_exit_2(tmp_path, capsys, params, hop, needle):
    out = tmp_path / "out"
    argv = ["hop", "--hop", _write(tmp_path / "hop.json", hop), "--out", str(out)]
    if params is not None:
        argv += ["--params", _write(tmp_path / "params.json", params)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()


def test_servo_commands_take_a_params_file_with_the_rig_keys(tmp_path):
    """CONTRACT.md: params.json may carry ``M l_r F_gc B_g``; simulate passes over them."""
    params = _write(tmp_path / "params.json", {"M": 12.0, "l_r": 0.3, "Fc": 10.0})
    assert main(["simulate", "--params", params, "--t-final", "0.01", "--out", str(tmp_path)]) == 0
