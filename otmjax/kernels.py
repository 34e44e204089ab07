"""Performance kernels: how the sums over the neighbour table are laid out for XLA on CPU, how our programs
are compiled (``jit``, ``compiler_options``) and what reverse mode keeps when it re-runs a step (``kept``).

Everything here computes what its plain ``jnp`` form would (round-off apart); each trick carries a one-line
why and the measurement that chose it. The physics calls the sums through the ``Stencil``
(``otmjax.stencil``), whose two implementations (scatter-add; read by node) are built on these; the LME marks
its Newton root with ``kept``.
Arrays: ``N (P, K)``, ``dN (P, K, d)`` (exactly zero in padded slots), ``nbr (P, K)`` node indices.
"""

from __future__ import annotations

import functools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

# XLA CPU (JAX 0.10) hands reduces over a few components, and the elementwise chains around them, to YNNPACK
# fusions, which at our shapes ran at 9-60 ns an element (the 400-point column's reverse step: a 400×27×4
# multiply-reduce 383 µs, a 10-term chain of (400, 27) products 643 µs). Without them (A/B in one process,
# best of 5): that column's checkpointed reverse run 14.2 -> 12.3 µs per point-step, the 6,400-point step
# 2.02 -> 1.79 re-mapped and 0.246 -> 0.225 not, the 16-point column unchanged; results bit-identical.
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


# Reverse mode re-runs each (checkpointed) step before transposing it; the LME Newton loop's root (λ, p, r, J at
# the last iterate, stop_gradient'd: no derivative of its own) is kept from that re-run instead of iterated
# again: the checkpointed gradient (jitted, alternated with the revision before, 7 rounds) 12.09 -> 11.60 µs per
# point-step on the 400-point column, 14.18 -> 13.45 on the 16-point one (medians of pairs -3.4 %, -5.5 %),
# bit-identical, for P (K + 2d + d(d+1)/2) more numbers per step of a chunk in memory (~30 % of a step's saved
# state in 2-D).
KEPT = "otmjax_kept"
STEP_REMAT_POLICY = jax.checkpoint_policies.save_only_these_names(KEPT)


def kept(tree):
    """``tree`` marked for ``STEP_REMAT_POLICY`` to keep in reverse mode (an identity otherwise)."""
    return checkpoint_name(tree, KEPT)


def compiler_options():
    """The options our top-level programs compile with on this process's default backend: ``CPU_OPTIONS`` on
    a CPU whose XLA knows them, else None (read when called, not at import: a ``jax.distributed`` process
    initializes its backend later)."""
    options = _options_for(jax.default_backend())
    return None if options is None else dict(options)


@functools.cache
def _options_for(backend):
    if backend != "cpu":
        return None
    try:  # an XLA without the option refuses it by name ("No such compile option"): compile without it then
        jax.jit(lambda x: x + 1, compiler_options=CPU_OPTIONS).lower(jnp.zeros(())).compile()
    except Exception:  # noqa: BLE001 (whatever this XLA raises for an unknown option)
        return None
    return CPU_OPTIONS


def jit(fn, **jitkwargs):
    """``eqx.filter_jit(fn)`` compiled with ``compiler_options()`` where it is a top-level program (called on
    concrete arrays). Called on tracers (inside a user's ``jax.jit``, a scan, ``jax.checkpoint``, an eager
    ``jax.grad``, whose linearization stages the call, and also an eager ``jax.jvp`` or ``jax.vmap``) it is
    traced plainly: JAX refuses options on a nested jit, and the enclosing program's options apply
    (calibrate's Adam iterate, the least-squares steps, the NUTS run and the sweep's program pass
    ``compiler_options()``; for a gradient of your own, ``jax.jit(jax.grad(f),
    compiler_options=otmjax.kernels.compiler_options())``). ``call.tuned`` holds the program with options
    once a call has used it."""
    plain = eqx.filter_jit(fn, **jitkwargs)

    def tuned(options):
        if call.tuned is None:
            call.tuned = eqx.filter_jit(fn, compiler_options=options, **jitkwargs)
        return call.tuned

    @functools.wraps(fn)
    def call(*args, **kwargs):
        options = compiler_options()
        if options is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs))):
            return plain(*args, **kwargs)  # traced: staged, nearly always (a failed try re-traces at every call)
        try:
            return tuned(options)(*args, **kwargs)
        except ValueError as error:  # concrete arguments, staged all the same (a closure inside a user's jit):
            if "can only be passed to top-level" not in str(error):  # JAX says so as it stages the call
                raise
        return plain(*args, **kwargs)

    def lower(*args, **kwargs):
        """The top-level program (``.compile().compiled.as_text()``: what XLA made of it)."""
        options = compiler_options()
        return (plain if options is None else tuned(options)).lower(*args, **kwargs)

    call.tuned = None
    call.lower = lower
    return call


def contract_last(a, b):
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
    # Linear: plain sums transpose. Dividing by a one XLA cannot fold makes the tangent's last op
    # "expensive", which XLA CPU does not fuse into a consumer that reuses its elements: reverse mode
    # broadcasts these sums' cotangents over the K slots, and into that broadcast XLA had fused the chains
    # accumulating them (~40 adds of (P, d, d) cotangents per point) once per slot and column. The
    # 400-point column's step vjp 4.6 -> 3.4 ms on one core (that chain 1.6 ms -> 0.07 ms; whole runs:
    # benchmarks/bench_adjoint.py). Exactly 1, whatever x[0, 0] is.
    x = primals[0]
    one = 1.0 + 0.0 * jnp.isnan(x[0, 0]).astype(x.dtype) if x.size else 1.0  # (an empty table: no fusion)
    return row_sums(*primals), tuple(jnp.sum(t, axis=1) / one for t in tangents)


def gather(nodal, nbr):
    """Nodal field (Nn, ...) -> its values at each point's neighbours (P, K, ...)."""
    return nodal[nbr]


def scatter(values, nbr, n_nodes):
    """Sum per-(point, neighbour) contributions (P, K, ...) into nodes (Nn, ...)."""
    return jnp.zeros((n_nodes,) + values.shape[2:], values.dtype).at[nbr].add(values)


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


def trace(L):
    """Σ_i L[:, i, i] of a stack of d×d matrices, written as d adds: ``jnp.trace`` is a YNNPACK reduce on
    XLA CPU (JAX 0.10), 180 µs per step for div v at 6,400 points."""
    return sum(L[:, i, i] for i in range(L.shape[-1]))


def squared_norms(v):
    """|v|² per row of an (n, d) array as d products: ``jnp.sum(axis=-1)`` is another YNNPACK call."""
    return sum(v[:, i] ** 2 for i in range(v.shape[-1]))


def totals(*vectors):
    """Σ of each 1-D array, all in one variadic reduce: as separate sums XLA CPU (0.10) hands each to a
    YNNPACK call, ~65 µs each on 6,561 nodes (0.02 µs per point-step of the 6,400-point block)."""
    return tuple(x[0] for x in row_sums(*(v[None] for v in vectors)))


def matmul(A, B):
    """A @ B for stacks of small matrices, written out as products: XLA CPU runs a batched 3×3 dot as a
    library call, 90 µs per step on 6,400 points against ~15 µs for products it fuses with their neighbours."""
    rows = [[sum(A[..., i, k] * B[..., k, j] for k in range(A.shape[-1])) for j in range(B.shape[-1])]
            for i in range(A.shape[-2])]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
