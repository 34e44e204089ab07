"""The floor under the step on XLA:CPU: what its gathers and sums into nodes cost alone, and their sum.

    python -m benchmarks.primitives

On the no-remap scaling block at 6,400 points (its own table, N and ∇N), each operator of ``otmjax.kernels`` / ``otmjax.stencil``
that the leapfrog step calls is timed alone, in a loop whose carry feeds the input (so XLA cannot hoist
it), median of 5 runs after a warm-up. A no-remap leapfrog step needs at least: one pass over the table for
v_{k+1/2}'s value and gradient (the transport is dt times them, div v their trace), ∇pw and the
divergences of ü and the projection's field; pw at the points; and two sums into nodes, read by node
(``kernels.node_sums``: the pressure rate; the forces with the mass and storage). Their sum is what the step
pays before its pointwise work (stress, porosity, the integrator). The scatter-adds that a re-mapping
scene uses for the same sums are timed too (count 0 in the no-remap sum), and the separate passes and
sums the step used before (count 0). JSON in benchmarks/results/primitives.json.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from benchmarks.harness import load_average, parser, timed, write_results
from benchmarks.scaling import block

LOOP = 100


def _total(out):
    """Everything an operator returns, summed: keeps every output alive in the timed loop."""
    return sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(out))


def main(argv=None):
    parser(__doc__).parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from otmjax import kernels, stabilization
    from otmjax.stencil import Stencil
    from otmjax.step import build_model, initial_state

    load_before = load_average()[0]
    scene, params = block(80, remap_every=0)
    model = build_model(scene, params, stabilization.get("adaptive"))
    s = initial_state(model, params)
    P, K = s.nbr.shape
    nn = scene.n_nodes
    table = s.by_node
    # (name, count in one no-remap leapfrog step, operator of a nodal array c and the point data)
    ops = {
        "gather: one pass for v (value and gradient), ∇pw and two divergences": (
            1, lambda c, N, dN, nbr, V, S, T: _total(kernels.point_sums(
                N, dN, nbr, values_and_gradients=(c,), gradients=(c[:, 0],), divergences=(2.0 * c, c + 1.0)))),
        "gather: interpolation of a nodal scalar (pw at points)": (
            1, lambda c, N, dN, nbr, V, S, T: Stencil(nbr, None, N, dN, nn).interpolate(c[:, 0])),
        "sum read by node: forces with mass and storage (σ' rows, pw, ρV, Vn/Kw: 7 columns)": (
            1, lambda c, N, dN, nbr, V, S, T: _total(kernels.node_sums(
                T, values=(V * c[:P, 0], V * c[:P, 1]), divergences=(S[:, 0] * c[:P], S[:, 1] * c[:P]),
                gradients=(V * c[:P, 0],)))),
        "sum read by node: pressure rate, source and flux (3 columns)": (
            1, lambda c, N, dN, nbr, V, S, T: _total(kernels.node_sums(T, values=(V * c[:P, 0],),
                                                                    divergences=(V[:, None] * c[:P],)))),
        "sum read by node: mass and storage alone (2 columns)": (
            0, lambda c, N, dN, nbr, V, S, T: _total(kernels.node_sums(T, values=(V * c[:P, 0], V * c[:P, 1])))),
        "sum read by node: forces alone, σ' rows and pw (5 columns)": (
            0, lambda c, N, dN, nbr, V, S, T: _total(kernels.node_sums(
                T, divergences=(S[:, 0] * c[:P], S[:, 1] * c[:P]), gradients=(V * c[:P, 0],)))),
        "gather: one pass for Δu (value and gradient), ∇pw and three divergences (session 5)": (
            0, lambda c, N, dN, nbr, V, S, T: _total(kernels.point_sums(
                N, dN, nbr, values_and_gradients=(c,), gradients=(c[:, 0],), divergences=(c, 2.0 * c, c + 1.0)))),
        "scatter: weak source and flux, 1 component (pressure rate)": (
            0, lambda c, N, dN, nbr, V, S, T: Stencil(nbr, None, N, dN, nn).weak_form(V * c[:P, 0], V[:, None] * c[:P])),
        "scatter: lumped matrices, 2 components (mass, storage)": (
            0, lambda c, N, dN, nbr, V, S, T: kernels.scatter(N[..., None] * c[:P, None, :], nbr, nn)),
        "scatter: nodal force, 4 components": (
            0, lambda c, N, dN, nbr, V, S, T: Stencil(nbr, None, N, dN, nn).node_sums(
                divergences=(V[:, None, None] * jnp.concatenate([S, S], 1) * c[:P, :1, None],))[0]),
        "gather: value and gradient of a nodal vector (Δu) alone": (
            0, lambda c, N, dN, nbr, V, S, T: Stencil(nbr, None, N, dN, nn).at_points(values_and_gradients=(c,))[0][0][1]),
        "gather: ∇pw and three divergences alone": (
            0, lambda c, N, dN, nbr, V, S, T: _total(kernels.point_sums(
                None, dN, nbr, gradients=(c[:, 0],), divergences=(c, 2.0 * c, c + 1.0)))),
    }
    data = (s.N, s.dN, s.nbr, s.volume, jnp.ones((P, 2, 2)), table)
    rows, total = [], 0.0
    c0 = jnp.ones((nn, 2))
    for name, (count, op) in ops.items():
        def loop(c, data, op=op):
            # the point data ride in the carry: as closure constants XLA compiles them differently
            def body(i, carry):
                x, d = carry
                return x + 1e-30 * jnp.sum(op(x, *d)), d
            return jax.lax.fori_loop(0, LOOP, body, (c, data))[0]

        _, wall, _, _ = timed(loop, c0, data)
        us = wall / (LOOP * P) * 1e6
        total += count * us
        rows.append({"op": name, "per_step": count, "us_per_point": us})
        print(f"{us:.3f} us/point  x{count}  {name}", flush=True)
    print(f"sum over one no-remap step: {total:.3f} us per point-step (P = {P}, K = {K})")
    write_results("primitives", {"dtype": "float64", "points": P, "K": K, "load_average_before": load_before,
                                 "rows": rows, "sum_us_per_point_step": total})


if __name__ == "__main__":
    main()
