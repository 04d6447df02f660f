"""``gains.json`` records the plant it was tuned on; commands that evaluate the gains on another
plant say so on stderr (one line), and files without the record are read as before."""

from __future__ import annotations

import json

import pytest

from data.io import load_gains
from pneuleg.cli import main
from pneuleg.commands.common import (
    gains_with_plant,
    plant_mismatch,
    plant_record,
    plant_sha256,
)
from pneuleg.firmware import read_gains_strict
from pneuleg_jax import PAPER_GAINS, Params

IDENTIFIED = Params(Fc=13.0, Fs=16.0, Bv=140.0)


@pytest.fixture
def files(tmp_path):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"Fc": 13.0, "Fs": 16.0, "Bv": 140.0}))
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps(gains_with_plant(PAPER_GAINS, IDENTIFIED, params)))
    return gains, params


def test_the_record_holds_values_and_checksums(files):
    gains, params = files
    obj = json.loads(gains.read_text())
    assert {k: obj[k] for k in PAPER_GAINS._fields} == PAPER_GAINS._asdict()  # flat, unchanged
    rec = obj["plant"]
    assert rec["params"]["Fc"] == 13.0 and rec["params"]["m"] == Params().m
    assert rec["sha256"] == plant_sha256(IDENTIFIED) != plant_sha256(Params())
    assert rec["params_file"] == str(params) and len(rec["params_file_sha256"]) == 64
    assert load_gains(gains) == read_gains_strict(gains) == PAPER_GAINS


def test_the_checksum_is_of_the_values_not_the_text(tmp_path):
    assert plant_sha256(Params(Fc=13.0)) == plant_sha256(Params(Fc=13))
    assert plant_sha256(Params(Fc=13.0)) != plant_sha256(Params(Fc=13.0 * (1 + 1e-15)))


def test_mismatch_names_the_differences():
    obj = gains_with_plant(PAPER_GAINS, IDENTIFIED)
    assert plant_mismatch(obj, IDENTIFIED) is None
    msg = plant_mismatch(obj, Params())
    assert msg and "Fc 13 -> 10" in msg and "no --params" in msg and "\n" not in msg
    assert plant_mismatch(PAPER_GAINS._asdict(), Params()) is None  # older file: no record


@pytest.mark.parametrize("command", ["export", "montecarlo"])
def test_commands_warn_on_another_plant(files, tmp_path, capsys, command):
    gains, params = files
    if command == "export":
        argv = ["export", str(gains), "--format", "json"]
    else:
        argv = ["montecarlo", "--gains", str(gains), "--samples", "2", "--spread", "0.1"]
        argv += ["--t-final", "0.01", "--worst", "0", "--quiet"]

    def run(*extra):
        assert main([*argv, *extra, "--out", str(tmp_path / "o")]) == 0
        return [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]

    same = run("--params", str(params))
    assert same == []
    default = run()  # no --params: the default plant, not the one the gains were tuned on
    assert len(default) == 1 and f"pneuleg {command}: warning:" in default[0]
    assert "Fc 13 -> 10" in default[0] and "no --params" in default[0]
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"Fc": 13.0, "Fs": 16.0, "Bv": 141.0}))
    assert len(run("--params", str(other))) == 1


def test_an_older_gains_file_gives_no_warning(tmp_path, capsys):
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps(PAPER_GAINS._asdict()))
    out = str(tmp_path / "o")
    assert main(["export", str(gains), "--format", "json", "--out", out]) == 0
    assert "warning" not in capsys.readouterr().err


def test_the_record_can_name_the_file_relative_to_the_gains(files):
    # The demo writes into a staging folder that is gone afterwards: it names the file as seen
    # from its gains.json, and the checksum is still of the file's bytes.
    _, params = files
    rec = gains_with_plant(PAPER_GAINS, IDENTIFIED, params, "identify/params.json")["plant"]
    assert rec["params_file"] == "identify/params.json"
    assert rec["params_file_sha256"] == plant_record(IDENTIFIED, params)["params_file_sha256"]
