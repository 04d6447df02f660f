"""The globals' Schur complement per segment (``identify.curvature.schur_parts``) against the
normal-matrix formula it replaces, where that formula can be trusted, and where it cannot: a
global almost wholly explained by a segment's locals, where ``Hgg - Hgl Hll^-1 Hlg`` cancels to
rounding noise."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from identify.curvature import RIDGE, schur_parts
from identify.segments import N_LOCAL


def _normal_formula(r, Jg, Jl):
    """``S_s = Hgg - Hgl (Hll + RIDGE)^-1 Hlg`` and ``g_s = Jg^T r - Hgl (Hll + RIDGE)^-1 Jl^T
    r``, per segment, as the textbook writes them."""
    Hgg = np.einsum("sri,srj->sij", Jg, Jg)
    Hgl = np.einsum("sri,srj->sij", Jg, Jl)
    Hll = np.einsum("sri,srj->sij", Jl, Jl) + RIDGE * np.eye(N_LOCAL)
    X = np.linalg.solve(Hll, np.swapaxes(Hgl, 1, 2))  # Hll^-1 Hlg
    S = Hgg - Hgl @ X
    g = np.einsum("sri,sr->si", Jg, r) - np.einsum("sji,sj->si", X, np.einsum("srj,sr->sj", Jl, r))
    return S, g


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 9), rows=st.integers(20, 80))
def test_agrees_with_the_normal_formula_where_it_is_well_conditioned(seed, n, rows):
    rng = np.random.default_rng(seed)
    n_seg = int(rng.integers(1, 5))
    Jl = rng.normal(size=(n_seg, rows, N_LOCAL)) * rng.uniform(0.1, 10.0, size=N_LOCAL)
    Jl[1:, :, 4:] = 0.0  # the spools: seen by the first segment only
    Jg = rng.normal(size=(n_seg, rows, n)) + Jl[..., :1] * rng.normal(size=n)
    r = rng.normal(size=(n_seg, rows))
    S, g = schur_parts(r, Jg, Jl)
    S_ref, g_ref = _normal_formula(r, Jg, Jl)
    scale = np.max(np.abs(np.einsum("sri,srj->sij", Jg, Jg)))
    np.testing.assert_allclose(S, S_ref, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-10 * np.sqrt(scale) * np.abs(r).max())


def test_a_global_the_locals_nearly_explain_keeps_its_small_positive_information():
    """``Jg = Jl C + eps N`` with ``N`` orthogonal to the locals' columns: the exact Schur
    complement is ``eps^2 N^T N + RIDGE C^T Hll (Hll + RIDGE)^-1 C`` (the ridge's share of the
    part the locals explain), positive definite at 1e-19 of ``Hgg``, which the normal formula
    cannot resolve."""
    rng = np.random.default_rng(3)
    rows, n, eps = 200, 3, 1e-4
    Jl = rng.normal(size=(1, rows, N_LOCAL)) * 1e4
    Q, _ = np.linalg.qr(np.concatenate([Jl[0], rng.normal(size=(rows, n))], axis=1))
    N = Q[:, N_LOCAL:] * rng.uniform(1.0, 3.0, size=n)  # orthogonal to Jl's columns
    C = rng.normal(size=(N_LOCAL, n))
    Jg = (Jl[0] @ C + eps * N)[None]
    Hll = Jl[0].T @ Jl[0]
    exact = eps**2 * N.T @ N + RIDGE * C.T @ Hll @ np.linalg.solve(Hll + RIDGE * np.eye(N_LOCAL), C)
    assert np.abs(exact).max() < 1e-18 * np.abs(Jg[0].T @ Jg[0]).max()
    S, _ = schur_parts(np.zeros((1, rows)), Jg, Jl)
    np.testing.assert_allclose(S[0], exact, rtol=0, atol=1e-6 * np.abs(exact).max())
    # the normal formula's error is larger than the answer: it cannot say what S is
    S_ref, _ = _normal_formula(np.zeros((1, rows)), Jg, Jl)
    assert np.abs(S_ref[0] - exact).max() > np.abs(exact).max()
