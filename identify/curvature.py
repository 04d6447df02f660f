"""The covariance of the globals at the optimum (Gauss-Newton and cluster-robust)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params

from .coords import dxi_dw
from .jacobian import jacobian_ad_b, jacobian_ad_fused_b
from .model import _arrays
from .normal import RIDGE
from .segments import N_LOCAL, N_SEGMENT_LOCAL, Config, Segments, n_real_segments

NULL_EIG = 1e-13
"""Eigenvalues of the Schur complement below this fraction of the largest count as unseen."""
MOVE_MAX = 1.0
"""The largest expected one-step move of a segment's deletion, in the globals' coordinates
``xi`` (an e-fold of a positive parameter), that :func:`jackknife` takes as the fit without it;
beyond, the direction is that segment's alone."""
LOAD_MIN = 0.1
"""A parameter lies along such a direction when it is at least this much of its unit vector."""


class Curvature(NamedTuple):
    cov_xi: np.ndarray  # (n, n) covariance of xi (log of positive parameters): jackknife
    cov_gn: np.ndarray  # (n, n) the plain Gauss-Newton covariance s^2 S^-1
    s2: float  # residual variance (chi-square per degree of freedom)
    dof: int
    n_data: int
    r: np.ndarray | None = None  # (S, 3 L + 3) the weighted residuals at the optimum
    Jg: np.ndarray | None = None  # (S, 3 L + 3, n) their Jacobian in the globals' xi
    Jl: np.ndarray | None = None  # (S, 3 L + 3, 6) ... and in the segments' locals
    Ja: np.ndarray | None = None  # (S, 3 L + 3, 2) ... and in the leaks G1 G2 [per kg/(s Pa)]
    S: np.ndarray | None = None  # (n, n) the globals' Schur complement of J^T J (in xi)


def _one(w, deltas, segs: Segments):
    """A batch of one start: ``(w (1, n), deltas (1, S, 4), rest (1, S))``, the modes those
    of ``segs``."""
    return jnp.asarray(w)[None], jnp.asarray(deltas)[None], jnp.asarray(segs.rest)[None]


def schur(r, Jg, Jl, n_seg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The globals' normal matrix with the locals eliminated, ``S`` (n, n) (the Schur
    complement of ``J^T J``), their scores ``g`` (S, n) per segment with the locals eliminated
    (``g_s = Jg_s^T r_s - Hgl_s Hll_s^-1 Jl_s^T r_s``), and the cluster-robust "meat"
    ``sum_s g_s g_s^T`` (n, n) over the ``n_seg`` real segments, with its small-sample factor."""
    S, g = schur_parts(r, Jg, Jl)
    S = S.sum(axis=0)
    n = Jg.shape[-1]
    meat = np.einsum("si,sj->ij", g, g) * n_seg / max(n_seg - n, 1)
    return 0.5 * (S + S.T), g, meat


def schur_parts(r, Jg, Jl) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's share of :func:`schur`'s ``S`` (S, n, n) (they sum to it) and its score
    ``g_s`` (S, n), the locals eliminated.

    Formed from a QR factorisation of each segment's ``[Jl Jg r]`` with the locals' ridge
    (:data:`RIDGE`) as extra rows: ``R`` = [[R11 R12 c1], [0 R22 c2], ...] gives ``S_s =
    R22^T R22`` and ``g_s = R22^T c2``, the same as ``Hgg - Hgl Hll^-1 Hlg`` and ``Jg^T r -
    Hgl Hll^-1 Jl^T r`` in exact arithmetic, but positive semi-definite by construction.
    Formed from the normal matrices, the difference cancels to rounding noise of ``Hgg``
    scaled by ``Hll``'s condition: on seed 13's plant 2 of bench.identify_random (both
    leaks fitted) it gave ``S`` an eigenvalue of -4.9e3 beside a largest of 5.3e7, and every
    parameter was reported not determined."""
    n_s, _, n = Jg.shape
    ridge = jnp.broadcast_to(
        np.sqrt(RIDGE) * jnp.eye(N_LOCAL, N_LOCAL + n + 1), (n_s, N_LOCAL, N_LOCAL + n + 1)
    )
    A = jnp.concatenate([jnp.concatenate([Jl, Jg, r[..., None]], axis=-1), ridge], axis=1)
    R = jnp.linalg.qr(A, mode="r")
    R22 = R[:, N_LOCAL : N_LOCAL + n, N_LOCAL : N_LOCAL + n]
    c2 = R[:, N_LOCAL : N_LOCAL + n, -1]
    S_s = jnp.einsum("ski,skj->sij", R22, R22)
    g = jnp.einsum("ski,sk->si", R22, c2)
    return np.asarray(S_s), np.asarray(g)


def jackknife(S_s: np.ndarray, g: np.ndarray, real: np.ndarray, s2: float = 1.0) -> np.ndarray:
    """The delete-one-segment jackknife covariance (n, n) of the globals: the fit without
    segment ``s`` moves them by about ``(S - S_s)^-1 g_s`` (one Newton step), and the spread
    of those moves over the ``real`` segments is the covariance (CR3: unlike the sandwich, it
    does not shrink where a few segments hold most of a parameter's information).

    Where one segment holds nearly all that the logs say in some direction (a single
    break-away for ``F_s``), the fit without it is not defined there, or so far away that one
    Newton step says nothing about it: the parameters along that direction get an infinite
    variance. In ``S``'s whitened metric, let ``S - S_s`` keep the fraction ``f`` of the
    information along a direction ``u`` (``W u`` in ``xi``). The segment's score along ``u``
    has the variance ``s2 (1 - f)`` (``s2`` the residual variance), so its deletion moves
    the globals along ``W u`` by a standard deviation of ``|W u| sqrt(s2 (1 - f)) / f``;
    where that exceeds :data:`MOVE_MAX`, the direction is lost. It is the leverage, not the
    residual: a segment that keeps ``f`` = 6.6e-7 (the issue's full design, plant 7 at the
    optimum of 22b66da's run, one of 143 segments) moves ``xi`` by 3.3e3, and that one move
    was 94..99 % of every parameter's variance, while one segment's 24-sigma pull on the
    globals (plant 4, ``f`` = 0.11, expected 0.09, moved 2.2; the fitted values 11..34 % off
    the truth) is the spread the jackknife is there to show (both of
    ``bench.identify_random --seed 2027`` with the issue's full design).
    Decided in ``S``'s own metric, not by a pseudo-inverse's cutoff (``pinv`` drops singular
    values below 1e-15 of the largest: such a direction either vanished from the moves, the
    parameter then reported determined, or survived as rounding noise blown up, depending on
    the last bits)."""
    S_s, g = S_s[real], g[real]
    S = S_s.sum(axis=0)
    S = 0.5 * (S + S.T)
    ev, V = np.linalg.eigh(S)
    seen = ev > NULL_EIG * max(ev.max(), 1e-300)
    W = V[:, seen] / np.sqrt(ev[seen])  # W^T S W = I: the directions S sees, whitened
    A = np.einsum("ia,sij,jb->sab", W, S[None] - S_s, W)
    f, U = np.linalg.eigh(0.5 * (A + np.swapaxes(A, 1, 2)))  # fractions kept without s
    dirs = np.einsum("ia,sac->sci", W, U)  # (S, c, n): the directions u in xi, W u
    reach = np.linalg.norm(dirs, axis=2) * np.sqrt(s2 * np.clip(1.0 - f, 0.0, None))
    lost = ~(reach <= MOVE_MAX * f)  # f <= 0 (rounding) included
    y = np.einsum("sac,sa->sc", U, g @ W) / np.where(lost, np.inf, f)
    d = np.einsum("sac,sc->sa", U, y) @ W.T
    d = d - d.mean(axis=0)
    G = len(g)
    cov = (G - 1) / G * d.T @ d
    dirs = dirs[lost]
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    held = np.any(np.abs(dirs) > LOAD_MIN, axis=0)
    cov[held, :] = 0.0
    cov[:, held] = 0.0
    cov[held, held] = np.inf
    return cov


def jacobians_xi(w, deltas, segs: Segments, base: Params, cfg: Config, fused: bool = False):
    """``(r, Jg, Jl, Ja)`` of every segment at the globals ``w`` and locals ``deltas`` (S, 6),
    by forward-mode AD through the segments' integration passes, ``Jg`` in the globals'
    coordinates ``xi`` (the chain rule through ``dxi/dw``), ``Ja`` in the leaks
    (:data:`identify.coords.LEAKS`); ``fused``: the program compiled with XLA's
    instruction fusion, for many calls (:data:`identify.jacobian.UNFUSED`)."""
    program = jacobian_ad_fused_b if fused else jacobian_ad_b
    r, Jg, Jl, Ja = (x[0] for x in program(*_one(w, deltas, segs), _arrays(segs), base, cfg))
    return r, Jg @ jnp.asarray(np.linalg.inv(dxi_dw(w, cfg.free))), Jl, Ja


def data_and_dof(segs: Segments, n_free: int) -> tuple[int, int]:
    """The measured samples of ``segs`` (three a row) and their degrees of freedom after
    ``n_free`` globals and the real segments' locals (the priors' residuals are counted with
    the locals they hold; a log's first segment has two more, its initial spools)."""
    n_data = int(np.sum(np.asarray(segs.mask))) * 3
    n_seg = n_real_segments(segs)
    return n_data, n_data - n_free - N_SEGMENT_LOCAL * n_seg - 2 * int(np.sum(segs.first))


def curvature(
    w, deltas, segs: Segments, base: Params, cfg: Config, fused: bool = False
) -> Curvature:
    """Covariance of the globals' coordinates ``xi`` at the optimum, locals eliminated: the
    Gauss-Newton one ``s^2 S^-1`` (``S`` the Schur complement of ``J^T J``, ``s^2 = chi^2 /
    dof``) and the cluster-robust one, the delete-one-segment jackknife (:func:`jackknife`);
    ``fused`` as :func:`jacobians_xi`'s."""
    r, Jg, Jl, Ja = jacobians_xi(w, deltas, segs, base, cfg, fused)
    n_data, dof = data_and_dof(segs, len(cfg.free))
    s2 = float(jnp.sum(r**2)) / dof
    # Cluster-robust covariance, one cluster per segment: the residuals of a segment are
    # correlated (encoder quantisation of a slowly moving piston is nearly constant for many
    # samples), those of different segments are not. The delete-one-segment jackknife, not
    # the sandwich S^-1 (sum_s g_s g_s^T) S^-1: where a few segments hold most of what the logs
    # say about a parameter (a valve transient, a break-away), the sandwich shrinks with their
    # residuals. On 11 ok plants of bench.identify_random (63 parameter-plant pairs) the
    # curvature's 95 % intervals held the truth in 71 % with the sandwich, 78 % with
    # Gauss-Newton's, 92 % with the jackknife.
    S_s, g = schur_parts(r, Jg, Jl)
    S = S_s.sum(axis=0)
    S = 0.5 * (S + S.T)
    # A direction the data do not see (a parameter without effect, as Fs pinned at Fs = Fc
    # where only max(Fs, Fc) matters) makes S singular: those directions are dropped from the
    # inverse and every parameter that loads on them gets an infinite variance.
    ev, V = np.linalg.eigh(S)
    seen = ev > NULL_EIG * max(ev.max(), 1e-300)
    S_inv = (V[:, seen] / ev[seen]) @ V[:, seen].T
    blind = np.any(np.abs(V[:, ~seen]) > 1e-6, axis=1)
    cov_robust = jackknife(S_s, g, np.asarray(segs.log_index) >= 0, s2)
    cov_gn = s2 * S_inv
    for cov in (cov_robust, cov_gn):
        cov[blind, :] = cov[:, blind] = 0.0
        cov[blind, blind] = np.inf
    return Curvature(cov_robust, cov_gn, s2, dof, n_data, np.asarray(r), np.asarray(Jg),
                     np.asarray(Jl), np.asarray(Ja), S)  # fmt: skip
