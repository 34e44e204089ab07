"""Discrete u-pw operators on material points (Navas et al. 2023, Eqs. 9-10, 31-33).

Every operator is a gather from the point's K neighbour nodes or a scatter-add back to nodes. Arrays:
``N (P, K)``, ``dN (P, K, d)`` (exactly zero in padded slots), ``nbr (P, K)`` node indices, point
fields with leading ``P``, nodal fields with leading ``Nn``.
"""

from __future__ import annotations

import jax.numpy as jnp


def _contract_last(a, b):
    """Σ_j a[..., j] b[..., j] (broadcasting), written as d products.

    XLA on CPU runs a tiny batched einsum ("pij,pkj->pki", "pkd,pd->pk") as a batched dot, ~3x slower
    than these products, which fuse into the scatter that consumes them (benchmarks/scaling.py).
    """
    out = a[..., 0] * b[..., 0]
    for j in range(1, a.shape[-1]):
        out = out + a[..., j] * b[..., j]
    return out


def gather(nodal, nbr):
    """Nodal field (Nn, ...) -> its values at each point's neighbours (P, K, ...)."""
    return nodal[nbr]


def scatter(values, nbr, n_nodes):
    """Sum per-(point, neighbour) contributions (P, K, ...) into nodes (Nn, ...)."""
    return jnp.zeros((n_nodes,) + values.shape[2:], values.dtype).at[nbr].add(values)


def interpolate(N, nbr, nodal):
    """Σ_a N_a f_a at each point: (P,) for scalar nodal fields, (P, d) for vector ones."""
    f = gather(nodal, nbr)
    return jnp.einsum("pk,pk...->p...", N, f)


def gradient(dN, nbr, nodal_scalar):
    """∇f = Σ_a f_a ∇N_a at each point (P, d)."""
    return jnp.einsum("pkd,pk->pd", dN, gather(nodal_scalar, nbr))


def value_and_gradient(N, dN, nbr, nodal_vector):
    """(Σ_a N_a v_a (P, d), Σ_a v_a ⊗ ∇N_a (P, d, d)) from one gather and one contraction with [N, ∇N].

    The second is the (velocity) gradient, whose trace is the divergence (B m in Eq. 10)."""
    both = jnp.einsum("pki,pkj->pij", gather(nodal_vector, nbr), jnp.concatenate([N[..., None], dN], axis=-1))
    return both[..., 0], both[..., 1:]


def divergence(dN, nbr, nodal_vector):
    """div v = Σ_a ∇N_a · v_a at each point (P,)."""
    return jnp.einsum("pkd,pkd->p", dN, gather(nodal_vector, nbr))


def lumped(N, nbr, point_weight, n_nodes):
    """Row-sum lumped matrix Σ_P N_a w_P (e.g. w = ρV: the lumped mass Ms of Eq. 10)."""
    return scatter(N * point_weight[:, None], nbr, n_nodes)


def nodal_force(dN, nbr, volume, stress, n_nodes):
    """Σ_P V_P σ_P ∇N_a for point tensors σ (P, m, d), m ≥ d rows stacked (Rs, Rpw of Eq. 9), (Nn, m)."""
    return scatter(volume[:, None, None] * _contract_last(stress[:, None], dN[:, :, None, :]), nbr, n_nodes)


def weak_source_and_flux(N, dN, nbr, volume, density, flux, n_nodes):
    """Σ_P V_P (N_a s_P + ∇N_a · q_P): a source density s and a flux q tested together, one scatter, (Nn,)."""
    per = N * density[:, None] + _contract_last(dN, flux[:, None, :])
    return scatter(volume[:, None] * per, nbr, n_nodes)


def consistent_gradients(N, dN, nbr, volume, boundary, n_nodes, xi, iterations=1):
    """Shape-function gradients corrected for integration consistency (after VCI, Chen et al. 2013).

    With one quadrature point per cell, Σ_P V_P ∇N_a(x_P) differs from the boundary integral
    b_a = ∮ N_a n dΓ wherever a node's neighbourhood is not symmetric (graded spacing, near boundaries),
    so a uniform stress or pore pressure produces spurious nodal forces (REFERENCE E.4 item 5's bump at a
    0.25 → 0.5 m grading). We use

        ∇Ñ_a(x_P) = ∇N_a(x_P) + N_a(x_P) (ξ_a - Σ_c N_c(x_P) ξ_c),

    for trial and test functions alike, so the discrete operators keep their symmetric (energy-
    conserving) pairing and Σ_a ∇Ñ_a = 0 (rigid translations stay strain-free). ξ (Nn, d) solves
    Σ_P V_P ∇Ñ_a = b_a by Jacobi sweeps on the lumped-minus-consistent mass system (its constant null
    space does not change ∇Ñ), warm-started from the previous ``xi`` like the LME multipliers.
    Returns (∇Ñ, ξ).
    """
    m = lumped(N, nbr, volume, n_nodes)[:, None]
    weighted = volume[:, None, None] * N[..., None]
    base = scatter(volume[:, None, None] * dN, nbr, n_nodes)

    def correction(xi):
        xi_nb = gather(xi, nbr)
        return xi_nb - jnp.einsum("pk,pkd->pd", N, xi_nb)[:, None, :]

    for _ in range(iterations):
        xi = xi + (boundary - base - scatter(weighted * correction(xi), nbr, n_nodes)) / m
    return dN + N[..., None] * correction(xi), xi
