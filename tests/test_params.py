"""Parameters, gains and scenarios: checked when built from a file or the CLI."""

import json

import jax
import pytest

import pneuleg_jax as pj
from data.io import load_params
from pneuleg_jax import params as pp


def test_defaults_are_model_md_table():
    p = pj.Params()
    assert (p.m, p.A, p.s, p.Fc, p.Bv, p.Fs, p.Cd) == (
        1.277,
        1649.34e-6,
        0.25,
        10.0,
        100.0,
        12.0,
        0.57,
    )
    assert (p.Kv, p.Kva, p.u0, p.tau_v, p.ps) == (0.8e-3, 12.5664e-3, 5.0, 4.8e-3, 0.52e6)
    assert pj.PAPER_GAINS == pj.Gains(0.0458, 0.0458, 0.0001, 0.0001, 0.0, 0.0, 0.001)


def test_every_number_is_a_pytree_leaf():
    for tree in (pj.Params(), pj.Gains(), pj.Scenario()):
        assert len(jax.tree_util.tree_leaves(tree)) == len(tree._fields)


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"m": -1.0}, r"^m = -1: must be > 0"),
        ({"Cd": 0.0}, r"^Cd = 0: must be in \(0, 1\]"),
        ({"Cd": 1.2}, r"^Cd = 1.2: must be in \(0, 1\]"),
        ({"k": 1.0}, r"^k = 1: must be > 1"),
        ({"u0": 12.0}, r"^u0 = 12: must be inside"),
        ({"Fc": -3.0}, r"^Fc = -3: must be >= 0"),
        ({"mass": 1.0}, r"unknown key\(s\) mass"),
        ({"m": "heavy"}, r"^m: expected a number, got 'heavy'"),
        ({"m": True}, r"^m: expected a number"),
        ({"m": float("nan")}, r"^m: expected a finite number"),
    ],
)
def test_bad_params_name_the_field(values, match):
    with pytest.raises(ValueError, match=match):
        pp.params_from_dict(values)


def test_stroke_shorter_than_start_position():
    p = pp.params_from_dict({"s": 0.02})
    with pytest.raises(ValueError, match=r"^z0 = 0.03: must be inside the stroke \[0, 0.02\] m"):
        pp.scenario_from_dict({}, p)


def test_gains_period_must_be_positive():
    with pytest.raises(ValueError, match=r"^Tc = 0: must be > 0 s"):
        pp.gains_from_dict({"Tc": 0.0})


def test_partial_file_takes_defaults(tmp_path):
    f = tmp_path / "params.json"
    f.write_text(json.dumps({"Fc": 12.5, "ps": 0.6e6}))
    p = load_params(f)
    assert p.Fc == 12.5 and p.ps == 0.6e6 and p.m == pj.Params().m


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", r"params file .*: not valid JSON"),
        ("[1, 2]", r"params file .*: expected a JSON object, got list"),
        ('{"Cd": 2}', r"params file .*: Cd = 2: must be in"),
    ],
)
def test_bad_params_files(tmp_path, text, match):
    f = tmp_path / "params.json"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_params(f)


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"params file .*nope.json: cannot read"):
        load_params(tmp_path / "nope.json")


def test_settings_are_checked():
    with pytest.raises(ValueError, match="flow = 'laminar'"):
        pj.Settings(flow="laminar")
    with pytest.raises(ValueError, match="n_sub = 0"):
        pj.Settings(n_sub=0)


def test_an_unusual_value_is_refused_in_the_librarys_own_terms():
    with pytest.raises(ValueError, match=r"allow_unusual=True") as exc:
        pp.params_from_dict({"m": 1e300}, allow_unusual=False)
    assert "--" not in str(exc.value)  # the flag is the command line's business (pneuleg.cli)
