"""Normal equations with the segment locals eliminated (Schur complement)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .segments import N_LOCAL

RIDGE = 1e-9
"""Ridge added to each segment's locals' normal matrix (in their scaled units,
:data:`identify.segments.LOCAL_SCALE`) where they are eliminated: a local the segment does not
see (the initial spools of a segment that is not a log's first) stays at zero."""


def _blocks(r, Jg, Jl):
    Hgg = jnp.einsum("sri,srj->ij", Jg, Jg)
    bg = jnp.einsum("sri,sr->i", Jg, r)
    Hgl = jnp.einsum("sri,srj->sij", Jg, Jl)
    Hll = jnp.einsum("sri,srj->sij", Jl, Jl)
    bl = jnp.einsum("sri,sr->si", Jl, r)
    return Hgg, bg, Hgl, Hll, bl


def normal_diagonals(Jg, Jl):
    """The diagonals of ``J^T J``: globals (n,), each segment's locals (S, 6)."""
    return jnp.einsum("sri,sri->i", Jg, Jg), jnp.einsum("sri,sri->si", Jl, Jl)


@jax.jit
def lm_step(r, Jg, Jl, lam, dg, dl):
    """Levenberg-Marquardt step ``(dw (n,), ddelta (S, 6))`` with damping ``lam``, scaled by
    ``dg`` (n,) and ``dl`` (S, 6) (Marquardt's scaling: the diagonals of ``J^T J``), the locals
    eliminated by the Schur complement."""
    Hgg, bg, Hgl, Hll, bl = _blocks(r, Jg, Jl)
    dg_diag = dg + 1e-12 * jnp.max(dg)
    dl_diag = dl + 1e-9
    Hll_d = Hll + lam * jax.vmap(jnp.diag)(dl_diag) + RIDGE * jnp.eye(N_LOCAL)
    Hll_inv = jnp.linalg.inv(Hll_d)
    S = Hgg + lam * jnp.diag(dg_diag) - jnp.einsum("sij,sjk,slk->il", Hgl, Hll_inv, Hgl)
    rhs = bg - jnp.einsum("sij,sjk,sk->i", Hgl, Hll_inv, bl)
    dw = -jnp.linalg.solve(S, rhs)
    ddelta = -jnp.einsum("sij,sj->si", Hll_inv, bl + jnp.einsum("sji,j->si", Hgl, dw))
    return dw, ddelta


@jax.jit
def local_gn_step(r, Jl):
    """Gauss-Newton step of each segment's locals with the globals held, (S, 6)."""
    Hll = jnp.einsum("sri,srj->sij", Jl, Jl) + RIDGE * jnp.eye(N_LOCAL)
    bl = jnp.einsum("sri,sr->si", Jl, r)
    return -jnp.linalg.solve(Hll, bl[..., None])[..., 0]


@jax.jit
def predicted_cost(r, Jg, Jl, dw, ddelta):
    """Cost of the linearised residuals ``r + J dx`` (the Gauss-Newton model's prediction)."""
    lin = r + jnp.einsum("sri,i->sr", Jg, dw) + jnp.einsum("sri,si->sr", Jl, ddelta)
    return 0.5 * jnp.sum(lin**2)


def cost(r: jnp.ndarray) -> jnp.ndarray:
    """Half the sum of squared weighted residuals."""
    return 0.5 * jnp.sum(r**2)
