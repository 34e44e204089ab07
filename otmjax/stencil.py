"""The stencil: each material point's neighbour nodes and shape functions, as the discrete operators of the
weak form (paper Eqs. 9-10, 31-33).

A ``Stencil`` holds the table ``nbr (P, K)``, its ``mask``, ``N (P, K)`` and ``∇N (P, K, d)`` (exactly
zero in padded slots). The physics asks it for fields at the points (``interpolate``, ``at_points``) and
for sums over the points into nodes (``node_sums``, ``weak_form``). Two implementations give the same
sums (round-off apart), chosen once when the model is built (``Model.stencil``):

- ``Stencil``: sums into nodes by scatter-add, for scenes that re-map (their table changes every re-map);
- ``NodeStencil``: the table also read by node (``kernels.ByNode``), for scenes that keep their table:
  each node gathers from its supporting points, without a scatter-add.

How the sums are laid out for the hardware is ``otmjax.kernels``' business.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp

from . import kernels


class Stencil(eqx.Module):
    """Neighbour table and shape functions of the material points; sums into nodes by scatter-add."""

    nbr: Any  # (P, K) int32 node indices
    mask: Any  # (P, K) bool: the slot holds a neighbour
    N: Any  # (P, K)
    dN: Any  # (P, K, d)
    n_nodes: int = eqx.field(static=True)

    # ---- nodal fields at the points
    def interpolate(self, nodal):
        """Σ_a N_a f_a at each point: (P,) for a scalar nodal field (Nn,), (P, d) for a vector one."""
        if nodal.ndim == 1:
            return kernels.row_sums(self.N * kernels.gather(nodal, self.nbr))[0]
        cols = (self.N * kernels.gather(nodal[:, i], self.nbr) for i in range(nodal.shape[1]))
        return jnp.stack(kernels.row_sums(*cols), axis=-1)

    def gradient(self, nodal_scalar):
        """∇f = Σ_a f_a ∇N_a at each point, (P, d)."""
        return self.at_points(gradients=(nodal_scalar,))[1][0]

    def at_points(self, *, values_and_gradients=(), gradients=(), divergences=()):
        """Several nodal fields at the points in one pass: ([(Σ N v, Σ v ⊗ ∇N) for each vector v in
        ``values_and_gradients``], [Σ f ∇N for each scalar f in ``gradients``], [Σ v · ∇N for each vector v
        in ``divergences``]); shapes (P, d), (P, d, d), (P, d), (P,)."""
        return kernels.point_sums(self.N, self.dN, self.nbr, values_and_gradients=values_and_gradients,
                                  gradients=gradients, divergences=divergences)

    # ---- point fields summed into nodes
    def node_sums(self, *, values=(), divergences=(), gradients=()):
        """Sums over the points into nodes: a tuple of Σ_P N_a w_P (Nn,) for each point scalar w in
        ``values``, Σ_P T_P ∇N_a for each entry of ``divergences`` (a point vector (P, d) gives (Nn,), a
        stack of row vectors (P, m, d) gives (Nn, m)), and Σ_P g_P ∇N_a (Nn, d) for each point scalar g in
        ``gradients``. Point weights (volumes) are the caller's: pass V w, V T, V g."""
        out = []
        nn = self.n_nodes
        if values:
            w = jnp.stack(values, axis=-1)
            both = kernels.scatter(self.N[..., None] * w[:, None, :], self.nbr, nn)  # one scatter for all
            out += [both[:, i] for i in range(len(values))]
        if divergences or gradients:  # all rows in one scatter: [T; g I] · ∇N
            d = self.dN.shape[-1]
            rows = [t[:, None, :] if t.ndim == 2 else t for t in divergences]
            rows += [g[:, None, None] * jnp.eye(d, dtype=g.dtype) for g in gradients]
            f = kernels.scatter(kernels.contract_last(jnp.concatenate(rows, axis=1)[:, None], self.dN[:, :, None, :]),
                                self.nbr, nn)
            start = 0
            for t, r in zip(tuple(divergences) + (None,) * len(gradients), rows):
                m = r.shape[1]
                out.append(f[:, start] if t is not None and t.ndim == 2 else f[:, start:start + m])
                start += m
        return tuple(out)

    def weak_form(self, source, flux):
        """Σ_P (N_a s_P + ∇N_a · q_P) (Nn,): a scalar balance's source density s (P,) and flux q (P, d),
        tested together (weighted by the caller)."""
        per = self.N * source[:, None] + kernels.contract_last(self.dN, flux[:, None, :])
        return kernels.scatter(per, self.nbr, self.n_nodes)


class NodeStencil(Stencil):
    """The same stencil with its table also read by node: sums into nodes gather from each node's
    supporting points (``kernels.node_sums``) instead of scattering. Built for scenes that never re-map."""

    by_node: kernels.ByNode = None

    def node_sums(self, *, values=(), divergences=(), gradients=()):
        d = self.dN.shape[-1]
        cols = []
        for t in divergences:
            cols += [t] if t.ndim == 2 else [t[:, i] for i in range(t.shape[1])]
        sums = iter(kernels.node_sums(self.by_node, values=values, divergences=tuple(cols), gradients=gradients))
        out = [next(sums) for _ in values]
        for t in divergences:
            out.append(next(sums) if t.ndim == 2 else jnp.stack([next(sums) for _ in range(t.shape[1])], axis=-1))
        out += [jnp.stack([next(sums) for _ in range(d)], axis=-1) for _ in gradients]
        return tuple(out)

    def weak_form(self, source, flux):
        s, q = kernels.node_sums(self.by_node, values=(source,), divergences=(flux,))
        return s + q


def consistent_gradients(stencil: Stencil, volume, boundary, xi, sweeps=1):
    """Shape-function gradients corrected for integration consistency (after VCI, Chen et al. 2013).

    With one quadrature point per cell, Σ_P V_P ∇N_a(x_P) differs from the boundary integral
    b_a = ∮ N_a n dΓ wherever a node's neighbourhood is not symmetric (graded spacing, near boundaries),
    so a uniform stress or pore pressure produces spurious nodal forces (REFERENCE E.4 item 5's bump at a
    0.25 → 0.5 m grading). We use

        ∇Ñ_a(x_P) = ∇N_a(x_P) + N_a(x_P) (ξ_a - Σ_c N_c(x_P) ξ_c),

    for trial and test functions alike, so the discrete operators keep their symmetric (energy-
    conserving) pairing and Σ_a ∇Ñ_a = 0 (rigid translations stay strain-free). ξ (Nn, d) solves
    Σ_P V_P ∇Ñ_a = b_a by Jacobi sweeps ξ ← ξ - (Σ_P V_P ∇Ñ_a(ξ) - b_a) / Σ_P V_P N_a (on the lumped-minus-
    consistent mass system, whose constant null space does not change ∇Ñ), warm-started from the
    previous ``xi`` like the LME multipliers.

    The sweep's residual is the scatter of the corrected gradients themselves, so the gradients are built
    with ξ before the last sweep: ∇Ñ uses ξ after ``sweeps - 1`` sweeps, and the returned ξ has one sweep
    more, for the next call (per re-map, one sweep: one gather of ξ and two scatters instead of two
    gathers and four; the correction lags the geometry by one re-map). The divisor Σ_P V_P N_a is kept
    exact: the last lumped mass over ρ(n0) would save a scatter, but under strong compaction (V ∝ J) it
    overestimates by 1/J and slows the sweep (a column compacted to J = 0.65 then failed an LME check
    before its pores closed). Returns (∇Ñ, ξ).
    """
    N, dN, nbr, n_nodes = stencil.N, stencil.dN, stencil.nbr, stencil.n_nodes
    d = dN.shape[-1]
    m = kernels.scatter(N * volume[:, None], nbr, n_nodes)[:, None]

    def corrected(xi):
        xi_nb = [kernels.gather(xi[:, i], nbr) for i in range(d)]
        mean = kernels.row_sums(*(N * x for x in xi_nb))  # Σ_c N_c ξ_c at each point
        return jnp.stack([dN[..., i] + N * (x - c[:, None]) for i, (x, c) in enumerate(zip(xi_nb, mean))], axis=-1)

    dn = corrected(xi)
    for sweep in range(sweeps):
        xi = xi - (kernels.scatter(volume[:, None, None] * dn, nbr, n_nodes) - boundary) / m
        if sweep < sweeps - 1:  # the last sweep's ξ is for the next call
            dn = corrected(xi)
    return dn, xi
