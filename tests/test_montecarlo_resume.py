"""A study interrupted after some chunks, run again with --resume, reuses them (it does not
redo them) and ends with the montecarlo.json of an uninterrupted run; a different study does
not pick them up."""

from __future__ import annotations

import json

import numpy as np

from pneuleg.cli import main
from pneuleg.commands.montecarlo_chunks import CHUNK_STORE, STOP_AFTER_CHUNKS

STUDY = ["montecarlo", "--samples", "9", "--spread", "0.2", "--chunk", "2", "--t-final", "0.2"]
STUDY += ["--n-sub", "1", "--worst", "0"]


def _json(out):
    res = json.loads((out / "montecarlo.json").read_text())
    res.pop("wall_s_including_compile")
    return res


def _stopped(argv: list[str], chunks: int, monkeypatch) -> int:
    """``main(argv)`` stopped, as by Ctrl-C, after ``chunks`` chunks of the run."""
    monkeypatch.setenv(STOP_AFTER_CHUNKS, str(chunks))
    try:
        return main(argv)
    finally:
        monkeypatch.delenv(STOP_AFTER_CHUNKS)


def test_interrupted_study_resumes_to_the_uninterrupted_result(tmp_path, capsys, monkeypatch):
    whole = tmp_path / "whole"
    assert main([*STUDY, "--seed", "4", "--out", str(whole)]) == 0
    assert not (whole / CHUNK_STORE).exists()

    out = tmp_path / "mc"
    # stopped as by Ctrl-C after 2 of the 5 chunks: nothing written but the chunk store
    assert _stopped([*STUDY, "--seed", "4", "--out", str(out)], 2, monkeypatch) == 130
    assert not (out / "montecarlo.json").exists()
    (study,) = (out / CHUNK_STORE).iterdir()
    stored = sorted(p.name for p in study.iterdir())
    assert stored == ["chunk-000000.npz", "chunk-000001.npz"]

    # a different study (another seed) ignores them, and its interruption leaves its own
    assert _stopped([*STUDY, "--seed", "5", "--resume", "--out", str(out)], 1, monkeypatch)
    assert "resuming, 0 of 5 chunks already done" in capsys.readouterr().err
    assert len(list((out / CHUNK_STORE).iterdir())) == 2

    # resumed and interrupted again after one more chunk: three are stored
    assert _stopped([*STUDY, "--seed", "4", "--resume", "--out", str(out)], 1, monkeypatch)
    assert "resuming, 2 of 5 chunks already done" in capsys.readouterr().err
    assert len(list(study.iterdir())) == 3

    assert main([*STUDY, "--seed", "4", "--resume", "--out", str(out)]) == 0
    assert "resuming, 3 of 5 chunks already done" in capsys.readouterr().err
    assert _json(out) == _json(whole)
    assert (out / "samples.csv").read_text() == (whole / "samples.csv").read_text()
    # the finished study's chunks are gone; the other study's stay for its own resume
    assert [p.name for p in (out / CHUNK_STORE).iterdir()] != [study.name]
    assert not study.exists()


def test_resumed_chunks_are_not_recomputed(tmp_path, capsys, monkeypatch):
    """A stored chunk, marked by hand, shows in the resumed result: it was read, not rerun."""
    out = tmp_path / "mc"
    assert _stopped([*STUDY, "--seed", "4", "--out", str(out)], 1, monkeypatch) == 130
    (study,) = (out / CHUNK_STORE).iterdir()
    path = study / "chunk-000000.npz"
    with np.load(path) as z:
        marked = {k: z[k].copy() for k in z.files}
    marked["settling_time_s"][1] = 123.0
    np.savez(path, **marked)
    assert main([*STUDY, "--seed", "4", "--resume", "--out", str(out)]) == 0
    assert _json(out)["metrics"]["settling_time_s"]["max"] == 123.0
