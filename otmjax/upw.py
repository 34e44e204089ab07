"""Discrete u-pw operators on material points (Navas et al. 2023, Eqs. 9-10, 31-33).

Every operator is a gather from the point's K neighbour nodes or a scatter-add back to nodes. Arrays:
``N (P, K)``, ``dN (P, K, d)`` (exactly zero in padded slots), ``nbr (P, K)`` node indices, point
fields with leading ``P``, nodal fields with leading ``Nn``.

While the table does not change, the sums into nodes are faster read by node (``ByNode``, ``node_sums``):
a gather of point fields from each node's M supporting points instead of a scatter-add.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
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


@jax.custom_jvp
def row_sums(*arrays):
    """Sums over axis 1 of several (P, K) arrays in one variadic reduce: one pass over memory instead of
    one per array. XLA CPU, K = 24: the 2-D LME moments 0.09 µs/point, not 0.15; Δu's value and gradient
    (6 sums) 0.054 µs/point against 0.118 for the einsum on a concatenated [N, ∇N] (measured alone, 6,400
    points, K = 27). XLA ran those einsums as batched dots.
    """
    if len(arrays) == 1 and arrays[0].shape[1] > 1:
        # A single sum goes as two halves of the row in one variadic reduce: XLA CPU (JAX 0.10) hands a
        # single reduce to YNNPACK, which took 88 µs for pw at 6,400 points (K = 24, alone), the halves 49.
        # In the step, XLA had also written the gather out first: 190 µs -> 75 with the halves.
        x = arrays[0]
        h = x.shape[1] // 2
        first, second = _reduce(x[:, :h], x[:, h:2 * h])
        return (first + second + x[:, 2 * h] if x.shape[1] % 2 else first + second,)
    return _reduce(*arrays)


def _reduce(*arrays):
    zero = jnp.zeros((), arrays[0].dtype)
    return jax.lax.reduce(arrays, (zero,) * len(arrays), lambda a, b: tuple(x + y for x, y in zip(a, b)), (1,))


@row_sums.defjvp
def _row_sums_jvp(primals, tangents):
    return row_sums(*primals), tuple(jnp.sum(t, axis=1) for t in tangents)  # linear: plain sums transpose


def gather(nodal, nbr):
    """Nodal field (Nn, ...) -> its values at each point's neighbours (P, K, ...)."""
    return nodal[nbr]


def scatter(values, nbr, n_nodes):
    """Sum per-(point, neighbour) contributions (P, K, ...) into nodes (Nn, ...)."""
    return jnp.zeros((n_nodes,) + values.shape[2:], values.dtype).at[nbr].add(values)


def interpolate(N, nbr, nodal):
    """Σ_a N_a f_a at each point: (P,) for scalar nodal fields, (P, d) for vector ones."""
    if nodal.ndim == 1:
        return row_sums(N * gather(nodal, nbr))[0]
    return jnp.stack(row_sums(*(N * gather(nodal[:, i], nbr) for i in range(nodal.shape[1]))), axis=-1)


def gradient(dN, nbr, nodal_scalar):
    """∇f = Σ_a f_a ∇N_a at each point (P, d)."""
    return point_sums(None, dN, nbr, gradients=(nodal_scalar,))[1][0]


def value_and_gradient(N, dN, nbr, nodal_vector):
    """(Σ_a N_a v_a (P, d), Σ_a v_a ⊗ ∇N_a (P, d, d)): one pass of ``point_sums``.

    The second is the (velocity) gradient, whose trace is the divergence (B m in Eq. 10)."""
    return point_sums(N, dN, nbr, values_and_gradients=(nodal_vector,))[0][0]


def point_sums(N, dN, nbr, *, values_and_gradients=(), gradients=(), divergences=()):
    """Several nodal fields at the points in one pass over the table (one gather of packed nodal rows,
    one variadic reduce): ([(Σ N v (P, d), Σ v ⊗ ∇N (P, d, d)) for v in values_and_gradients], [Σ f ∇N
    (P, d) for the scalars f in gradients], [Σ v · ∇N (P,) for v in divergences]). ``N`` is read only for
    the values.

    The pressure rate's ∇pw and two or three divergences in one pass, not four einsums: 0.99 → 0.86 µs per
    point-step with re-mapping, 0.39 → 0.35 without at 6,400 points; the leapfrog's transport (v_{k+1/2}'s
    value and gradient) in the same pass, one pass fewer (0.217 → 0.203 without re-mapping, A/B, when it
    still gathered Δu). The nodal fields are stacked before
    the gather, as in ``node_sums``: gathered one by one, their producers (v_{k+1/2} = v + dt a, Δu, the
    projection's field) were fused into the gather and recomputed in every slot; stacked, the leapfrog's
    pass took 275 µs per step instead of 360 (no re-map 0.187 → 0.168, re-map 0.90 → 0.85, A/B)."""
    d = dN.shape[-1]
    cols = ([v[:, i] for v in values_and_gradients for i in range(d)] + list(gradients)
            + [v[:, i] for v in divergences for i in range(d)])
    if not cols:
        return [], [], []
    packed = gather(jnp.stack(cols, axis=0).T, nbr)  # (P, K, C); the stack along axis 0: see node_sums
    col = iter(packed[..., i] for i in range(len(cols)))
    terms = []
    for _ in values_and_gradients:
        g = [next(col) for _ in range(d)]
        terms += [N * gi for gi in g] + [gi * dN[..., j] for gi in g for j in range(d)]
    for _ in gradients:
        g = next(col)
        terms += [dN[..., i] * g for i in range(d)]
    terms += [sum(dN[..., i] * next(col) for i in range(d)) for _ in divergences]
    out = iter(row_sums(*terms))

    def take(n):
        return [next(out) for _ in range(n)]

    pairs = []
    for _ in values_and_gradients:
        value = jnp.stack(take(d), axis=-1)
        pairs.append((value, jnp.stack(take(d * d), axis=-1).reshape(value.shape[:1] + (d, d))))
    grads = [jnp.stack(take(d), axis=-1) for _ in gradients]
    return pairs, grads, take(len(divergences))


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


def consistent_gradients(N, dN, nbr, volume, boundary, n_nodes, xi, sweeps=1):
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
    more, for the next call. Per re-map (one sweep) that is one gather of ξ and two scatters instead of
    two gathers and four (0.32 → 0.18 µs of CPU time per point in the profile of the re-mapped block),
    the correction lagging the geometry by one re-map. (The divisor Σ_P V_P N_a costs a scatter; the last
    lumped mass over ρ(n0) saves it, 3.6 % of a re-mapped step, but under strong compaction, V ∝ J, it
    overestimates by 1/J and slows the sweep: a column compacted to J = 0.65 then failed an LME check
    before its pores closed. Kept exact.) Returns (∇Ñ, ξ).
    """
    d = dN.shape[-1]
    m = lumped(N, nbr, volume, n_nodes)[:, None]

    def corrected(xi):
        xi_nb = [gather(xi[:, i], nbr) for i in range(d)]
        mean = row_sums(*(N * x for x in xi_nb))  # Σ_c N_c ξ_c at each point
        return jnp.stack([dN[..., i] + N * (x - c[:, None]) for i, (x, c) in enumerate(zip(xi_nb, mean))], axis=-1)

    dn = corrected(xi)
    for sweep in range(sweeps):
        xi = xi - (scatter(volume[:, None, None] * dn, nbr, n_nodes) - boundary) / m
        if sweep < sweeps - 1:  # the last sweep's ξ is for the next call
            dn = corrected(xi)
    return dn, xi


class ByNode(eqx.Module):
    """The neighbour table read by node: for node a, the points whose support holds it, (Nn, M).

    ``points[a, m]`` is the m-th point whose table lists a, ``N[a, m]`` and ``dN[a, m]`` its shape function
    and gradient there; padded slots carry point 0 with N = ∇N = 0. A width-0 table stands for "not kept"
    (scenes that re-map: transposing their table again at every re-map costs a sort).
    """

    points: Any  # (Nn, M) int32
    N: Any  # (Nn, M)
    dN: Any  # (Nn, M, d)

    @property
    def width(self) -> int:
        return self.points.shape[1]


def by_node(N, dN, nbr, mask, n_nodes, width):
    """(``ByNode`` of width M, overflow): the table (P, K) transposed by a stable sort of its slots by node.

    overflow is True where a node is listed by more than ``width`` points (those slots are dropped)."""
    P, K = nbr.shape
    d = dN.shape[-1]
    node = jnp.where(mask, nbr, n_nodes).ravel()  # padded slots sort last, under a sentinel node
    order = jnp.argsort(node, stable=True).astype(jnp.int32)
    node = node[order]
    first = jnp.searchsorted(node, jnp.arange(n_nodes + 1, dtype=node.dtype))
    rank = jnp.arange(P * K, dtype=jnp.int32) - first[node]
    slot = jnp.full((n_nodes + 1, width), P * K, jnp.int32).at[node, rank].set(order, mode="drop")[:n_nodes]
    pad = slot == P * K
    safe = jnp.where(pad, 0, slot)
    count = first[1:] - first[:-1]
    return ByNode(
        points=jnp.where(pad, 0, safe // K),
        N=jnp.where(pad, 0.0, N.reshape(P * K)[safe]),
        dN=jnp.where(pad[..., None], 0.0, dN.reshape(P * K, d)[safe]),
    ), jnp.any(count > width)


def node_sums(table: ByNode, values=(), divergences=(), gradients=()):
    """Sums into nodes read by node, in one variadic reduce over the (Nn, M) table: a flat tuple of

    Σ_P N_a w_P (Nn,) for each point scalar w in ``values``, Σ_P ∇N_a · q_P (Nn,) for each point vector q
    in ``divergences``, and the d components of Σ_P g_P ∇N_a for each point scalar g in ``gradients``.

    The same sums as ``scatter`` in another order (round-off apart), without the scatter-add: at 6,400
    points, K = 24 (``benchmarks.primitives``, each alone) the force 0.115 → 0.028 µs per point, the mass
    and storage 0.057 → 0.025, the pressure rate 0.046 → 0.027."""
    dN = table.dN
    d = dN.shape[-1]
    cols = list(values) + [q[:, j] for q in divergences for j in range(d)] + list(gradients)
    # One gather of packed point rows. The stack also makes XLA write the point fields out first: gathered
    # one by one, their producers (the whole stress law, for the force) were fused into the gather and
    # recomputed for every slot (the force's reduce 520 µs per step, not 143, at 6,400 points).
    # Stacked along axis 0 and transposed, not along the last axis: XLA CPU writes a last-axis stack of
    # C columns element by element, choosing the operand for each (the pressure rate's 7 nodal columns:
    # 96 µs per step at 6,400 points); blocks then a transpose are cheaper (no re-map 0.157 → 0.144, A/B).
    packed = jnp.stack(cols, axis=0).T[table.points]  # (Nn, M, C)
    col = iter(packed[..., i] for i in range(len(cols)))
    terms = [table.N * next(col) for _ in values]
    terms += [sum(dN[..., j] * next(col) for j in range(d)) for _ in divergences]
    for _ in gradients:
        gp = next(col)
        terms += [dN[..., j] * gp for j in range(d)]
    return row_sums(*terms)
