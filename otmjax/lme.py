"""Local max-ent (LME) shape functions (Arroyo & Ortiz 2006), for many material points at once.

For a point x with nodal neighbours x_a (REFERENCE E.1):

    p_a(x) = exp(-β|x - x_a|² + λ·(x - x_a)) / Z(x, λ),     λ* = argmin_λ log Z(x, λ),
    r = Σ_a p_a (x - x_a),   J = Σ_a p_a (x - x_a) ⊗ (x - x_a) - r ⊗ r,   ∇p_a = -p_a J⁻¹ (x - x_a).

λ* is found by Newton (λ ← λ - J⁻¹ r) in a `lax.while_loop` on `stop_gradient` inputs, then ONE more
Newton step from `stop_gradient(λ)` is taken with the differentiable inputs and N, ∇N are evaluated at
its result. At a converged root that step has exactly the implicit derivative dλ*/dθ = -J⁻¹ ∂r/∂θ, so
`jax.grad` / `jax.jvp` of N and ∇N with respect to point positions, node positions and β are exact and
need no unrolled Newton history. The step's value reuses the loop's last r, J (a `custom_jvp`), and the
moments at its result come from the loop's last p as p·exp(Δλ·(x - x_a)), renormalised (`_moments_from`,
exact, without the base exponent and the max), so a call costs 1 + iterations evaluations of the moments
(each: K exponentials and one pass over [P, K]) plus that one pass.
Convergence means |r| <= max(tol, 64·eps·s) with s² = Σ p_a |x - x_a|²: the floor matters in float32 only.

Robustness (points on or outside the node hull, where J becomes singular): J is regularised by
`_REG · tr(J) · I` (_REG = 16 machine epsilons, far below the accuracy asked of N, ∇N), the Newton step is
limited to |Δλ| ≤ `_MAX_STEP / s` with s² = Σ p_a |x - x_a|² (the exponents change by at most about
_MAX_STEP per step, a trust region), points already converged are frozen, and every division is guarded:
the outputs are finite for any input, and such points are reported with `converged = False`.

Layout: point-major [P, K], one array per vector component, sums over K by ``kernels.row_sums``
(why, measured against neighbour-major [K, P]: benchmarks/README.md, "Layout of the LME").
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .kernels import kept, row_sums

# Newton iteration cap. Measured cold starts (λ0 = 0) to |r| <= 1e-10 m, float64, h = 1 m, thousands of
# random points >= 0.02 h inside a regular node grid, most over all points: γ = 0.8 / 1.8 / 4 take
# 7 / 6 / 5 iterations in 2-D and in 3-D; within 1e-3 h of the hull, up to 9. Warm start from the last
# λ after a move of 1e-3 h (a time step): 3 (4 within 1e-3 h of the hull), of 0.01 h: 4 to 6. On the
# hull itself λ* is infinite and Newton converges only linearly (about 20 iterations to 1e-10 m).
MAX_ITER = 20
_REG = 16.0  # J regularisation, in machine epsilons of the input dtype, times tr(J)
_FLOOR = 64.0  # |r| below _FLOOR·eps·s counts as converged (s ~ h): float32 cannot reach 1e-10 m
_MAX_STEP = 10.0  # trust region |Δλ| <= _MAX_STEP / s: λ·(x - x_a) changes by ~_MAX_STEP at most


class LMEShape(eqx.Module):
    """LME shape functions and their gradients at P material points with K neighbour slots each."""

    N: Float[Array, "points K"]  # exactly 0 at masked slots
    dN: Float[Array, "points K dim"]  # 1/m
    lam: Float[Array, "points dim"]  # converged Lagrange multipliers λ* (1/m), for the next warm start
    converged: Bool[Array, " points"]  # |r| <= tol (or the float32 rounding floor), neighbours > 0
    residual: Float[Array, " points"]  # |r| at exit (m)
    iterations: Int[Array, ""]  # Newton iterations used (max over points)


def cutoff_radius(h: ArrayLike, gamma: ArrayLike, tol0: float = 1e-6) -> Array:
    """Neighbour cut-off R = h sqrt(-ln tol0 / γ): nodes with exp(-β r²) ≤ tol0 are left out (E.1)."""
    return h * jnp.sqrt(-jnp.log(tol0) / gamma)


def _moments(lam, dx, outer, base):
    """p_a, r and the upper triangle of J at λ (the exponent shifted by its max, log-sum-exp)."""
    d = len(dx)
    e = base + sum(lam[i][:, None] * dx[i] for i in range(d))  # [P, K]; -inf at masked slots
    m = jax.lax.stop_gradient(jnp.max(e, axis=1))  # p does not depend on the shift
    return _normalised(jnp.exp(e - jnp.where(jnp.isfinite(m), m, 0.0)[:, None]), dx, outer)


def _normalised(w, dx, outer):
    """(p, r, J) from unnormalised weights w [P, K]: one variadic reduce for Z, Z r and the J sums."""
    d = len(dx)
    z, *sums = row_sums(w, *(w * dx[i] for i in range(d)), *(w * o for o in outer.values()))
    inv_z = 1.0 / jnp.where(z > 0, z, 1.0)
    r = [sums[i] * inv_z for i in range(d)]
    jac = {ij: sums[d + n] * inv_z - r[ij[0]] * r[ij[1]] for n, ij in enumerate(outer)}
    return w * inv_z[:, None], r, jac


@jax.custom_jvp
def _moments_from(lam, dx, outer, base, lam_loop, p_loop):
    """``_moments(lam, dx, outer, base)`` from the loop's p at a nearby ``lam_loop``: p ∝ p_loop ·
    exp((λ - λ_loop)·(x - x_a)), the same softmax without the base exponent and the max. At a converged
    point the exponent is ~|r|/h ≤ 1e-9; it is capped at half the log of the dtype's largest number so
    that an unconverged point (trust-region step, flagged) stays finite. The tangent is that of ``_moments``."""
    d = len(dx)
    cap = 0.5 * math.log(float(jnp.finfo(p_loop.dtype).max))
    shift = jnp.minimum(sum((lam[i] - lam_loop[i])[:, None] * dx[i] for i in range(d)), cap)
    return _normalised(p_loop * jnp.exp(shift), dx, outer)


@_moments_from.defjvp
def _moments_from_jvp(primals, tangents):
    return _moments_from(*primals), jax.jvp(_moments, primals[:4], tangents[:4])[1]


def _inverse(jac, d):
    """Entries (i ≤ j) of the closed-form (adjugate) inverse of the regularised symmetric J; 0 if singular."""
    eps = _REG * jnp.finfo(jac[0, 0].dtype).eps
    tr = sum(jac[i, i] for i in range(d))
    a = {ij: (jac[ij] + eps * tr if ij[0] == ij[1] else jac[ij]) for ij in jac}
    if d == 2:
        det = a[0, 0] * a[1, 1] - a[0, 1] ** 2
        adj = {(0, 0): a[1, 1], (1, 1): a[0, 0], (0, 1): -a[0, 1]}
    else:
        adj = {
            (0, 0): a[1, 1] * a[2, 2] - a[1, 2] ** 2,
            (1, 1): a[0, 0] * a[2, 2] - a[0, 2] ** 2,
            (2, 2): a[0, 0] * a[1, 1] - a[0, 1] ** 2,
            (0, 1): a[0, 2] * a[1, 2] - a[0, 1] * a[2, 2],
            (0, 2): a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1],
            (1, 2): a[0, 1] * a[0, 2] - a[0, 0] * a[1, 2],
        }
        det = a[0, 0] * adj[0, 0] + a[0, 1] * adj[0, 1] + a[0, 2] * adj[0, 2]
    ok = det > jnp.finfo(det.dtype).tiny
    inv_det = jnp.where(ok, 1.0 / jnp.where(ok, det, 1.0), 0.0)
    return {ij: c * inv_det for ij, c in adj.items()}


def _apply(inv, v):
    """J⁻¹ v for v = d arrays [P] or [P, K] (components of one vector per point or per slot)."""
    d = len(v)
    c = {ij: jnp.reshape(m, m.shape + (1,) * (v[0].ndim - 1)) for ij, m in inv.items()}
    return [sum(c[min(i, j), max(i, j)] * v[j] for j in range(d)) for i in range(d)]


def _newton_step(lam, r, jac):
    """λ - J⁻¹ r, with the step limited to the trust region |Δλ| ≤ _MAX_STEP / s."""
    d = len(lam)
    step = _apply(_inverse(jac, d), r)
    s2 = sum(jac[i, i] + r[i] ** 2 for i in range(d))  # Σ p_a |x - x_a|²
    norm2 = sum(si**2 for si in step)
    limit2 = _MAX_STEP**2 / jnp.where(s2 > 0, s2, 1.0)
    scale = jnp.where(norm2 > limit2, jnp.sqrt(limit2 / jnp.where(norm2 > 0, norm2, 1.0)), 1.0)
    return [lam[i] - scale * step[i] for i in range(d)]


def _tolerance(r, jac, tol):
    """max(tol, rounding floor): the floor _FLOOR·eps·s, s² = Σ p_a |x - x_a|², only matters in float32."""
    s2 = sum(jac[i, i] + r[i] ** 2 for i in range(len(r)))
    return jnp.maximum(tol, _FLOOR * jnp.finfo(s2.dtype).eps * jnp.sqrt(s2))


def _norm(v):
    return jnp.sqrt(sum(vi**2 for vi in v))


def _offsets(x_p, x_nodes, neighbors, mask, beta):
    """Offsets x - x_a (d arrays [P, K]), their products, and the base exponent -β|x - x_a|² (-inf if masked)."""
    d = x_p.shape[-1]
    dx = [x_p[:, i][:, None] - x_nodes[:, i][neighbors] for i in range(d)]
    outer = {(i, j): dx[i] * dx[j] for i in range(d) for j in range(i, d)}
    r2 = sum(outer[i, i] for i in range(d))
    base = jnp.where(mask, -beta[:, None] * r2, -jnp.inf)
    return dx, outer, base


def _converge(offsets, lam0, tol, max_iter):
    """Newton on log Z from lam0 until every point has |r| <= tol or max_iter (inputs without gradients).

    Returns λ with p, the residual r and Hessian J there, and the number of iterations."""
    d = lam0.shape[-1]

    def evaluate(lam):
        p, r, jac = _moments(lam, *offsets)
        return p, r, jac, _norm(r) > _tolerance(r, jac, tol)

    def cond(carry):
        *_, open_, it = carry
        return (it < max_iter) & jnp.any(open_)

    def body(carry):
        lam, _, r, jac, open_, it = carry
        new = _newton_step(lam, r, jac)
        lam = [jnp.where(open_, new[i], lam[i]) for i in range(d)]  # converged points are frozen
        return (lam, *evaluate(lam), it + 1)

    lam = [lam0[:, i] for i in range(d)]
    lam, p, r, jac, _, iterations = jax.lax.while_loop(cond, body, (lam, *evaluate(lam), jnp.int32(0)))
    return jax.lax.stop_gradient((lam, p, r, jac)), iterations


@jax.custom_jvp
def _polish(x_p, x_nodes, beta, neighbors, mask, lam, r, jac):
    """One Newton step from the converged λ (its r, J given). The value reuses the loop's r, J; the tangent
    is that of the step recomputed from the differentiable inputs: dλ = -J⁻¹ ∂r/∂θ, exact at the root.
    (Saves a moment evaluation when no derivative is taken.)"""
    return _newton_step(lam, r, jac)


@_polish.defjvp
def _polish_jvp(primals, tangents):
    x_p, x_nodes, beta, neighbors, mask, lam, r, jac = primals

    def step(x_p, x_nodes, beta):
        _, r, jac = _moments(lam, *_offsets(x_p, x_nodes, neighbors, mask, beta))
        return _newton_step(lam, r, jac)

    _, tangent = jax.jvp(step, (x_p, x_nodes, beta), tuple(tangents[:3]))
    return _newton_step(lam, r, jac), tangent


def lme_shape_functions(
    x_p: Float[Array, "points dim"],
    x_nodes: Float[Array, "nodes dim"],
    neighbors: Int[Array, "points K"],
    mask: Bool[Array, "points K"],
    beta: Float[ArrayLike, "*points"],
    lam0: Float[Array, "points dim"] | None = None,
    *,
    tol: float = 1e-10,
    max_iter: int = MAX_ITER,
) -> LMEShape:
    """LME shape functions N_a(x_p) and gradients ∇N_a(x_p) for P points at once.

    Arguments:
        x_p: point positions (m). x_nodes: node positions (m). dim = 2 or 3.
        neighbors: node index of each neighbour slot; padded slots hold any valid index with mask False.
        mask: which slots are real neighbours.
        beta: locality β = γ/h² (1/m²), a scalar or one per point.
        lam0: warm start for λ (1/m), e.g. the previous step's `LMEShape.lam`; zeros when None.
        tol: convergence tolerance on |r| (m). max_iter: Newton iteration cap (static).
    Returns:
        `LMEShape`; derivatives flow to x_p, x_nodes and beta (not to lam0).
    """
    d = x_p.shape[-1]
    if d not in (2, 3):
        raise ValueError(f"LME shape functions need points in 2-D or 3-D, got dim={d}")
    beta = jnp.broadcast_to(jnp.asarray(beta, x_p.dtype), x_p.shape[:1])
    if lam0 is None:
        lam0 = jnp.zeros_like(x_p)
    sg = jax.lax.stop_gradient
    (lam_loop, p, r, jac), iterations = kept(_converge(
        _offsets(sg(x_p), sg(x_nodes), neighbors, mask, sg(beta)), sg(lam0), tol, max_iter
    ))  # kept by reverse mode's re-run of a step, not iterated again
    # One differentiable Newton step from the converged λ: exact implicit derivatives at the root.
    lam = _polish(x_p, x_nodes, beta, neighbors, mask, lam_loop, r, jac)
    dx, outer, base = _offsets(x_p, x_nodes, neighbors, mask, beta)
    p, r, jac = _moments_from(lam, dx, outer, base, lam_loop, p)
    grad = _apply(_inverse(jac, d), dx)  # J⁻¹ (x - x_a), [P, K] per component
    residual = _norm(r)
    converged = (residual <= _tolerance(r, jac, tol)) & jnp.any(mask, axis=1)
    return LMEShape(
        N=p,
        dN=jnp.stack([-(p * g) for g in grad], axis=-1),
        lam=jnp.stack(lam, axis=-1),
        converged=converged,
        residual=residual,
        iterations=iterations,
    )
