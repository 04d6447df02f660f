"""Levenberg-Marquardt runs that stop on their iteration limit (identify.lm.continue_at_limit,
as the scans' runs and the multi-start's final fit use it): one goes on from where it stopped,
once; one that converged is not run again."""

import numpy as np

from identify import lm as lm_module
from identify import scans
from identify.lm import FitResult


def _fake_lm(results):
    """A stand-in for ``levenberg_marquardt`` returning ``results`` in turn, recording where
    each call started."""
    calls = []

    def lm(w, d, rest, segs, base, cfg, *, max_iter, stream=None):
        calls.append((np.array(w[0]), np.array(d[0]), np.array(rest[0]), max_iter))
        return [results[len(calls) - 1]]

    return lm, calls


def _fit(w, cost, iterations, converged, at_limit, history):
    return FitResult(np.array(w), np.full((3, 6), w[0]), np.array([True, False, True]), cost,
                     cost0=100.0, iterations=iterations, converged=converged,
                     history=history, at_limit=at_limit)  # fmt: skip


def test_a_run_stopped_on_its_limit_goes_on_from_its_end_once(monkeypatch):
    first = _fit([0.5, 0.25], 20.0, 60, False, True, [30.0, 20.0])
    second = _fit([0.75, 0.125], 10.0, 11, True, False, [15.0, 10.0])
    lm, calls = _fake_lm([first, second])
    monkeypatch.setattr(scans, "levenberg_marquardt", lm)
    monkeypatch.setattr(lm_module, "levenberg_marquardt", lm)
    w0, d0, rest0 = np.array([0.0, 0.0]), np.zeros((3, 6)), np.array([True, True, False])
    fit = scans._continued(w0, d0, rest0, None, None, None, 60, None)
    assert len(calls) == 2
    np.testing.assert_array_equal(calls[0][0], w0)
    # the second run starts where the first stopped: its globals, locals and modes
    np.testing.assert_array_equal(calls[1][0], first.w)
    np.testing.assert_array_equal(calls[1][1], first.deltas)
    np.testing.assert_array_equal(calls[1][2], first.rest)
    assert calls[1][3] == 60
    assert fit.cost == 10.0 and fit.converged and not fit.at_limit
    assert fit.iterations == 71 and fit.history == [30.0, 20.0, 15.0, 10.0]
    assert fit.cost0 == first.cost0


def test_a_converged_run_is_not_continued_and_a_second_stop_on_the_limit_is_reported(
    monkeypatch,
):
    done = _fit([0.5, 0.25], 20.0, 12, True, False, [20.0])
    lm, calls = _fake_lm([done])
    monkeypatch.setattr(scans, "levenberg_marquardt", lm)
    monkeypatch.setattr(lm_module, "levenberg_marquardt", lm)
    fit = scans._continued(np.zeros(2), np.zeros((3, 6)), np.ones(3, bool), None, None, None,
                           60, None)  # fmt: skip
    assert len(calls) == 1 and fit is done

    limit = [_fit([0.5, 0.25], 20.0 - k, 60, False, True, [20.0 - k])
             for k in range(1 + lm_module.CONTINUATIONS)]  # fmt: skip
    lm, calls = _fake_lm(limit)
    monkeypatch.setattr(scans, "levenberg_marquardt", lm)
    monkeypatch.setattr(lm_module, "levenberg_marquardt", lm)
    fit = scans._continued(np.zeros(2), np.zeros((3, 6)), np.ones(3, bool), None, None, None,
                           60, None)  # fmt: skip
    assert len(calls) == 1 + lm_module.CONTINUATIONS
    assert fit.at_limit and not fit.converged  # still on its limit: reported as such
    assert fit.iterations == 60 * (1 + lm_module.CONTINUATIONS)


def test_the_final_fit_stopped_on_its_limit_goes_on_from_its_end(monkeypatch):
    """continue_at_limit alone (the multi-start's final fit): a fit on its limit is run once
    more from its globals, locals and modes; its cost0 and the added history are kept."""
    first = _fit([0.5, 0.25], 20.0, 60, False, True, [30.0, 20.0])
    second = _fit([0.75, 0.125], 10.0, 11, True, False, [15.0, 10.0])
    lm, calls = _fake_lm([second])
    monkeypatch.setattr(lm_module, "levenberg_marquardt", lm)
    fit = lm_module.continue_at_limit(first, None, None, None, 60)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0][0], first.w)
    np.testing.assert_array_equal(calls[0][1], first.deltas)
    np.testing.assert_array_equal(calls[0][2], first.rest)
    assert fit.converged and not fit.at_limit and fit.cost == 10.0
    assert fit.iterations == 71 and fit.cost0 == first.cost0
    assert fit.history == [30.0, 20.0, 15.0, 10.0]
    done = second
    assert lm_module.continue_at_limit(done, None, None, None, 60) is done
    assert len(calls) == 1  # a converged fit is not run again
