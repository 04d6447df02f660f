"""``pneuleg tune --hop``: its bad input (one line, exit 2, nothing written), a missed target
(exit 3 with ``hop_tuning.json`` and the figure, no ``hop.json``), and (slow) a nominal tuning
that reaches its target with less air than the untuned hop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneuleg.cli import main
from pneuleg.commands import tune_hop
from tune import hop as th


def _hop(tmp_path, obj=None):
    path = tmp_path / "hop.json"
    path.write_text(json.dumps(obj or {}))
    return str(path)


def _surrogate(c_on_target: float):
    """A stand-in for ``tune.hop.cycle_measure`` (analytic, fast; not the rig): the apex is on
    the 0.2 m target where the thrust's ``a_T T_T`` is ``c_on_target`` [s]."""

    def surrogate(body, g, shape, target, st=None):
        def measure(hop, p):
            c = hop.a_T * hop.T_T
            return th.HopMeasure(0.2 * (c / c_on_target) ** 0.8, hop.a_T * c, 0.05 + 0.0 * c)

        return measure

    return surrogate


@pytest.mark.parametrize(
    ("argv", "hop", "needle"),
    [
        (["--target-apex", "-0.1"], {}, "--target-apex -0.1: must be a height in (0, 1] m"),
        (["--target-apex", "2"], {}, "--target-apex 2: must be a height"),
        (["--hop-free", "a_T,M"], {}, "--hop-free a_T,M: give distinct names of"),
        (["--hop-free", "a_T,a_T"], {}, "--hop-free a_T,a_T: give distinct names"),
        (["--shared"], {}, "--shared: has no effect with --hop"),
        (["--t-final", "1"], {}, "--t-final: has no effect with --hop"),
        (["--spread", "0.1"], {}, "--spread: has no effect without --robust N"),
        (["--fresh", "10"], {}, "--fresh: has no effect without --robust N"),
        (["--robust", "1"], {}, "--robust 1: must be 0 (nominal) or >= 2"),
        (["--robust", "4", "--spread", "1.5"], {}, "--spread 1.5: Fc = 10 x -0.5 is not physical"),
        (["--robust", "4", "--fresh", "0"], {}, "--fresh 0: must be >= 1"),
        (["--robust", "4", "--hold-apex"], {}, "--hold-apex with --robust N: the held flight"),
        ([], {"T_T": -0.01}, "T_T = -0.01: must be > 0 s"),
        ([], {"z_f": 0.5}, "z_f = 0.5: must be inside the stroke"),
        ([], {"h0": 0.001}, "h0 = 0.001: below the switch's range"),
    ],
)
def test_bad_hop_tuning_input_is_one_line_and_exit_2(tmp_path, capsys, argv, hop, needle):
    out = tmp_path / "out"
    assert main(["tune", "--hop", _hop(tmp_path, hop), *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()


@pytest.mark.parametrize("flag", [["--target-apex", "0.2"], ["--hop-free", "a_T"], ["--hold-apex"]])
def test_hop_options_without_hop_are_refused(tmp_path, capsys, flag):
    out = tmp_path / "out"
    assert main(["tune", *flag, "--out", str(out)]) == 2
    assert "has no effect without --hop F" in capsys.readouterr().err
    assert not out.exists()


def test_a_missed_target_exits_3_with_the_report(tmp_path, capsys, monkeypatch):
    """The tuning on a surrogate hop (analytic, fast; not the rig) chooses a thrust that the
    rig, re-measured with whole periods, does not hop to 0.2 m: exit 3, the report and the
    figure written, no hop.json."""

    monkeypatch.setattr(tune_hop.th, "cycle_measure", _surrogate(0.01))
    out = tmp_path / "out"
    argv = ["tune", "--hop", _hop(tmp_path), "--hop-free", "a_T", "--max-evals", "20",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "missed its target apex 200 mm" in err and "no hop.json" in err
    r = json.loads((out / "hop_tuning.json").read_text())
    assert r["feasible"] and not r["nominal_ok"] and not r["ok"]  # on target on the surrogate
    assert r["remeasured"]["tuned"]["n_hops"] >= 1 and r["free"] == ["T_T", "a_T"]
    assert (out / "hop_tuning.png").stat().st_size > 5_000
    assert not (out / "hop.json").exists()


@pytest.mark.slow  # 40 s in the suite (three re-measured rollouts and a hopping batch compile)
def test_hold_apex_sets_the_flight_time_from_the_cycle_and_checks_fresh_plants(
    tmp_path, capsys, monkeypatch
):
    """``--hold-apex`` on the surrogate's thrust: the report's ``t_air`` is the flight count of
    the fixed-thrust hop of 3..7 nearest the target apex, in whole periods; the tuned hop is
    re-measured with it, the fixed-thrust one beside it, the fresh plants are checked, and a
    written hop.json carries ``t_air`` (whether the surrogate's thrust passes is not the
    point)."""

    monkeypatch.setattr(tune_hop.th, "cycle_measure", _surrogate(0.028))
    out = tmp_path / "out"
    argv = ["tune", "--hop", _hop(tmp_path), "--hop-free", "a_T", "--max-evals", "6",
            "--hold-apex", "--fresh", "6", "--out", str(out)]  # fmt: skip
    rc = main(argv)
    r = json.loads((out / "hop_tuning.json").read_text())
    held = r["hold_apex"]
    counts = held["flight_counts"][tune_hop.FIRST_HOP - 1 : tune_hop.LAST_HOP]
    apex = r["hold_apex"]["fixed_thrust"]["apex_foot_m"][tune_hop.FIRST_HOP - 1 :]
    nearest = int(np.argmin(np.abs(np.array(apex) - 0.2)))
    assert len(counts) == len(apex) == 5 and held["n_air"] == counts[nearest]
    assert held["t_air_s"] == pytest.approx(held["n_air"] * 1e-3, abs=1e-12)
    assert held["fixed_thrust"]["n_hops"] == r["remeasured"]["tuned"]["n_hops"] == 7
    assert r["robust_check"]["N"] == 6
    if rc == 0:
        hop = json.loads((out / "hop.json").read_text())
        assert hop["t_air"] == pytest.approx(held["t_air_s"]) and hop["k_air"] == 0.15
    else:
        assert rc == 3 and "missed its target apex" in capsys.readouterr().err


@pytest.mark.slow  # about 4 min on 2 shared cores: 40 Jacobians of the hybrid rollout
def test_nominal_hop_tuning_reaches_its_target_with_less_air(tmp_path):
    out = tmp_path / "out"
    argv = ["tune", "--hop", _hop(tmp_path), "--max-evals", "40", "--out", str(out)]
    assert main(argv) == 0
    r = json.loads((out / "hop_tuning.json").read_text())
    t, u = r["remeasured"]["tuned"], r["remeasured"]["untuned"]
    assert r["ok"] and t["max_abs_apex_error_m"] <= tune_hop.NOMINAL_TOL and not t["bottomed"]
    assert t["mean_air_g"] < u["mean_air_g"]
    hop = json.loads((out / "hop.json").read_text())
    assert hop["T_T"] == pytest.approx(r["tuned"]["T_T"]) and hop["trigger"] == "max_compression"
