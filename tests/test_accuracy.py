"""The model against the independent SciPy reference (tests/reference.py), and its convergence
as the step shrinks."""

import numpy as np
import pytest
from conftest import as_np, run_hard_case

import pneuleg_jax as pj

P, G, SC = pj.Params(), pj.PAPER_GAINS, pj.PAPER_SCENARIO


def test_paper_scenario_meets_the_issue_figures():
    """Default settings, paper gains: within 0.005 mm of z_d after 1 s, overshoot under
    0.001 mm, both final pressures within 100 Pa of their set points."""
    traj = pj.closed_loop(P, G, SC, 1000)
    s = {k: float(v) for k, v in pj.summarize(traj, SC).items()}
    assert abs(s["final_error_mm"]) < 0.005
    assert s["overshoot_mm"] < 0.001
    assert abs(s["final_p1_error_MPa"]) * 1e6 < 100
    assert abs(s["final_p2_error_MPa"]) * 1e6 < 100


@pytest.mark.parametrize(
    ("n_sub", "z_tol", "p_tol"),
    [(1, 5e-7, 3.0), (2, 5e-7, 3.0)],
    ids=["default-1-substep", "2-substeps"],
)
def test_paper_scenario_matches_reference(paper_reference, n_sub, z_tol, p_tol):
    """Exact stick-slip: the end point agrees with the reference to 1e-8 m at any step (both end
    0.31 um past z_d, where the set points' energy balance lies). Along the fast move (0.5 m/s)
    the default single substep per 1 ms period is within 0.12 um and 0.4 Pa of the reference
    (measured), two substeps within 0.07 um and 0.8 Pa. With the break-away predicted from a
    linear extrapolation of the applied force (before 2026-12-22) they were 12 um and 153 Pa,
    0.6 um and 8 Pa (:func:`pneuleg_jax.mechanics.time_to_break`)."""
    a = as_np(pj.closed_loop(P, G, SC, 1000, pj.Settings(n_sub=n_sub)))
    ref = paper_reference
    assert abs(a["z"][-1] - ref["z"][-1]) < 1e-8
    assert abs(a["z"][-1] - SC.zd) < 1e-6
    assert np.max(np.abs(a["z"] - ref["z"])) < z_tol
    assert np.max(np.abs(a["p1"] - ref["p1"])) < p_tol
    assert np.max(np.abs(a["p2"] - ref["p2"])) < p_tol
    np.testing.assert_allclose(a["u1"][:-1], ref["u1"], atol=0.01)


def _open_loop(case, n_sub):
    return run_hard_case(case, n_sub)


def _rms_errors(a, ref):
    n = len(ref["z"])
    ez = np.sqrt(np.mean((a["z"][:n] - ref["z"]) ** 2))
    ep = np.sqrt(np.mean(((a["p1"][:n] - ref["p1"]) ** 2 + (a["p2"][:n] - ref["p2"]) ** 2) / 2))
    return ez, ep


def test_hard_open_loop_case_is_hard(hard_case):
    """The case does what it claims: both stops, sticking, near-atmosphere and near-supply."""
    ref = hard_case["ref"]
    assert np.sum(ref["z"] <= 0.0) > 100 and np.sum(ref["z"] >= P.s) > 100
    assert ref["n_events"]["stick"] >= 5 and ref["n_events"]["breakaway"] >= 5
    p_all = np.concatenate([ref["p1"], ref["p2"]])
    assert p_all.min() < 5e3 and p_all.max() > P.ps - 5e3


def test_hard_open_loop_case_at_default_settings(hard_case):
    """Position within 0.05 mm RMS and pressures within 0.5 kPa RMS of the converged reference
    at the default single substep per period (measured: 0.003 mm and 40 Pa; two substeps:
    0.0008 mm and 10 Pa)."""
    ez, ep = _rms_errors(_open_loop(hard_case, pj.Settings().n_sub), hard_case["ref"])
    assert ez < 0.05e-3
    assert ep < 500.0


def test_hard_open_loop_case_converges(hard_case):
    """Halving the step cuts the error by more than 3x at every refinement (observed order
    about 2 to 4: events are located to second order, the smooth parts are RK4)."""
    errors = [_rms_errors(_open_loop(hard_case, n), hard_case["ref"]) for n in (1, 2, 4, 8)]
    ez = np.array([e[0] for e in errors])
    ep = np.array([e[1] for e in errors])
    assert np.all(ez[1:] < ez[:-1] / 3.0), ez
    assert np.all(ep[1:] < ep[:-1] / 3.0), ep
    assert ez[-1] < 1e-6 and ep[-1] < 20.0


def test_stops_are_never_passed(hard_case):
    a = _open_loop(hard_case, 2)
    assert a["z"].min() >= 0.0 and a["z"].max() <= P.s
    assert np.sum(a["z"] == 0.0) > 100 and np.sum(a["z"] == P.s) > 100


@pytest.mark.parametrize("flow", ["iso6358", "isentropic"])
def test_both_flow_forms_match_reference(flow):
    import reference

    ref = reference.closed_loop_reference(
        reference.DEFAULT_PARAMS, reference.PAPER_GAINS, reference.PAPER_SCENARIO, 0.3, flow=flow
    )
    a = as_np(pj.closed_loop(P, G, SC, 300, pj.Settings(flow=flow)))
    assert np.max(np.abs(a["z"] - ref["z"])) < 5e-7  # measured 0.118 um (iso6358), 0.117 um
    assert np.max(np.abs(a["p2"] - ref["p2"])) < 3.0  # measured 0.37 Pa, 0.37 Pa
