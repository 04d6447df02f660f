"""The intervals' covariance (``identify.curvature.jackknife``) on clustered regressions built
here: correlated errors within a cluster (a segment), a local offset per cluster eliminated as
the fit eliminates a segment's locals, and one parameter whose information sits in six of 40
clusters (as a valve transient or a break-away in a few segments of a log)."""

import numpy as np

from identify.curvature import jackknife, schur, schur_parts
from identify.segments import N_LOCAL

G, M = 40, 30  # clusters, rows per cluster
TRUE = np.array([1.0, -0.5, 2.0])
Z95 = 1.959963984540054


def _draw(rng):
    """Residuals and Jacobians at the least-squares fit of one clustered data set."""
    x = rng.normal(size=(G, M, 3))
    x[6:, :, 2] = 0.0  # the third parameter is seen in six clusters only
    e = np.empty((G, M))
    for g in range(G):  # AR(1) errors within a cluster, a scale per cluster
        a = rng.normal(size=M)
        for k in range(1, M):
            a[k] = 0.8 * a[k - 1] + 0.6 * a[k]
        e[g] = a * rng.uniform(0.5, 2.0)
    offset = rng.normal(size=(G, 1))
    y = np.einsum("gmi,i->gm", x, TRUE) + offset + e
    A = np.zeros((G * M, 3 + G))
    A[:, :3] = x.reshape(G * M, 3)
    for g in range(G):
        A[g * M : (g + 1) * M, 3 + g] = 1.0
    beta = np.linalg.lstsq(A, y.ravel(), rcond=None)[0]
    r = (A @ beta - y.ravel()).reshape(G, M)
    Jl = np.zeros((G, M, N_LOCAL))
    Jl[:, :, 0] = 1.0
    return beta[:3], r, x, Jl


def test_the_jackknife_covers_where_the_sandwich_shrinks():
    rng = np.random.default_rng(7)
    hits = {"jackknife": np.zeros(3), "sandwich": np.zeros(3)}
    n = 200
    for _ in range(n):
        beta, r, Jg, Jl = _draw(rng)
        S_s, g = schur_parts(r, Jg, Jl)
        S, _, meat = schur(r, Jg, Jl, G)
        S_inv = np.linalg.inv(S)
        covs = {"jackknife": jackknife(S_s, g, np.ones(G, bool)),
                "sandwich": S_inv @ meat @ S_inv}  # fmt: skip
        for k, cov in covs.items():
            hits[k] += np.abs(beta - TRUE) <= Z95 * np.sqrt(np.diag(cov))
    cover = {k: v / n for k, v in hits.items()}
    # every parameter near 95 % with the jackknife (binomial 2 sigma at 200 draws: +-3 %);
    # measured 93.5 %, 93.5 %, 91 %
    assert np.all(cover["jackknife"] >= 0.90), cover
    # the parameter held by six clusters: the sandwich's interval too narrow (86 %, the same
    # draws; with three clusters 80 % against the jackknife's 86 %)
    assert cover["sandwich"][2] <= cover["jackknife"][2] - 0.04, cover


def test_padding_segments_do_not_count():
    rng = np.random.default_rng(1)
    _, r, Jg, Jl = _draw(rng)
    S_s, g = schur_parts(r, Jg, Jl)
    pad = lambda a: np.concatenate([a, np.zeros((5, *a.shape[1:]))])  # noqa: E731
    real = np.r_[np.ones(G, bool), np.zeros(5, bool)]
    np.testing.assert_allclose(
        jackknife(pad(S_s), pad(g), real), jackknife(S_s, g, np.ones(G, bool)), rtol=1e-12
    )


def test_a_parameter_one_cluster_holds_is_not_determined_however_the_inverse_rounds():
    """The third parameter seen in one cluster only: without it the fit is not defined, so the
    jackknife gives that parameter an infinite variance and keeps the others finite; with
    rounding-sized noise on the segments' matrices, the same. Seen in two clusters, it is
    finite."""
    rng = np.random.default_rng(3)
    _, r, Jg, Jl = _draw(rng)
    Jg[1:, :, 2] = 0.0
    S_s, g = schur_parts(r, Jg, Jl)
    real = np.ones(G, bool)
    for eps in (0.0, 1e-15, 1e-12):
        cov = jackknife(S_s * (1.0 + eps * rng.normal(size=S_s.shape)), g, real)
        assert np.isinf(cov[2, 2]) and np.all(np.isfinite(cov[:2, :2])), (eps, cov)
        assert np.all(cov[:2, 2] == 0.0)
    Jg2 = Jg.copy()
    Jg2[1, :, 2] = rng.normal(size=M)
    S2, g2 = schur_parts(r, Jg2, Jl)
    assert np.all(np.isfinite(jackknife(S2, g2, real)))


def test_a_parameter_the_other_clusters_barely_see_is_held_by_one():
    """The third parameter seen by the other 39 clusters at 1e-4 of its weight in the first:
    without the first cluster the fit keeps ~4e-7 of what it knows about it, and one Newton
    step to that fit moves it by ~300 of its standard deviations (garbage that would swamp
    every correlated parameter's spread). The jackknife gives it an infinite variance and keeps
    the others as they are without the third parameter's column; seen at 0.3 of the weight
    elsewhere, it is finite and near its sampling spread."""
    rng = np.random.default_rng(5)
    _, r, Jg, Jl = _draw(rng)
    Jg[:, :, 2] = rng.normal(size=(G, M)) + 0.8 * Jg[:, :, 0]  # correlated with the first
    real = np.ones(G, bool)
    base = jackknife(*schur_parts(r, Jg[..., :2], Jl), real)
    for scale, lost in ((1e-4, True), (0.3, False)):
        J = Jg.copy()
        J[1:, :, 2] *= scale
        S_s, g = schur_parts(r, J, Jl)
        cov = jackknife(S_s, g, real)
        gn = np.linalg.inv(S_s.sum(axis=0))
        if lost:
            assert np.isinf(cov[2, 2]) and np.all(cov[:2, 2] == 0.0), cov
            # the first two: their spread without the lost direction, within sampling noise of
            # the two-parameter fit's (the directions differ only by the third's share)
            ratio = np.sqrt(np.diag(cov)[:2] / np.diag(base))
            assert np.all((0.5 < ratio) & (ratio < 2.0)), ratio
        else:
            ratio = np.sqrt(np.diag(cov) / np.diag(gn))
            assert np.all(np.isfinite(cov)) and np.all((0.3 < ratio) & (ratio < 3.0)), ratio
