"""The identification's progress lines (identify.progress): stage names, elapsed time and an
estimate of what is left, on a fake clock."""

import io
import re

import pytest

from identify import progress
from identify.progress import Progress


@pytest.mark.parametrize("rest_chunks", [None, 7.0, 39.0])
def test_the_estimate_is_exact_when_the_stages_take_their_shares(monkeypatch, rest_chunks):
    """Each stage lasting its share times 100 s: every estimate, from the stage after
    Levenberg-Marquardt on, is the time the remaining stages then take, to the rounding of
    the line."""
    now = [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    out = io.StringIO()
    skip = () if rest_chunks is not None else ("rest of the logs",)
    p = Progress(out, skip, rest_chunks)
    shares = progress.shares(rest_chunks)
    names = [n for n in shares if n not in skip]
    left_true = []
    for k, name in enumerate(names):
        p.start(name)
        left_true.append(100.0 * sum(shares[n] for n in names[k:]))
        now[0] += 100.0 * shares[name]
        p.finish(name)
    lines = out.getvalue().splitlines()
    assert len(lines) == len(names)
    for k, (line, name) in enumerate(zip(lines, names, strict=True)):
        assert line.startswith(f"identify [{k + 1}/{len(names)}] {name} (elapsed "), line
        left = re.search(r"about (\d+) s left", line)
        if k <= names.index("search") + 1:
            assert left is None, line  # no rate before a stage after the search is done
        else:
            assert int(left.group(1)) == pytest.approx(left_true[k], abs=0.51), line


def test_a_long_rest_gets_a_larger_share_and_the_fit_quality_a_smaller():
    whole, short, long = progress.shares(None), progress.shares(7.0), progress.shares(39.0)
    assert whole["rest of the logs"] == 0.0
    assert 0.0 < short["rest of the logs"] < long["rest of the logs"]
    assert long["fit quality"] < whole["fit quality"]
