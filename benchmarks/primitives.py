"""The floor under the step on XLA:CPU: what its gathers and scatters cost alone, and their sum.

    python -m benchmarks.primitives

On the no-remap scaling block at 6,400 points (its own table, N and ∇N), each operator of ``otmjax.upw``
that the leapfrog step calls is timed alone, in a loop whose carry feeds the input (so XLA cannot hoist
it), median of 5 runs after a warm-up. A no-remap step needs at least these: gathers for ∇pw, div v,
div ü, div ü_p (one reduce), Δu (value and gradient) and pw at the points; scatters for the pressure rate (1
component), the lumped mass and storage (2) and the forces (4). Their sum is what any formulation built
from XLA's gather and scatter pays before the pointwise work (stress, porosity, the integrator).
JSON in benchmarks/results/primitives.json.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp

from benchmarks._timing import timed
from benchmarks.scaling import block

OUT = Path(__file__).parent / "results"
LOOP = 100


def main():
    jax.config.update("jax_enable_x64", True)
    from otmjax import stabilization, upw
    from otmjax.step import build_model, initial_state

    load_before = os.getloadavg()[0]
    scene, params = block(80, remap_every=0)
    model = build_model(scene, params, stabilization.get("adaptive"))
    s = initial_state(model, params)
    P, K = s.nbr.shape
    nn = scene.n_nodes
    data = (s.N, s.dN, s.nbr, s.volume, jnp.ones((P, 4, 2)))
    # (name, count in one no-remap leapfrog step, operator of a nodal array c and the point data)
    ops = {
        "gather: gradient of a nodal scalar (∇pw)": (1, lambda c, N, dN, nbr, V, S: upw.gradient(dN, nbr, c[:, 0])),
        "gather: divergences of three nodal vectors in one reduce (div v, div ü, div ü_p)": (
            1, lambda c, N, dN, nbr, V, S: sum(upw.divergences(dN, nbr, c, 2.0 * c, c + 1.0))),
        "gather: value and gradient of a nodal vector (Δu)": (
            1, lambda c, N, dN, nbr, V, S: upw.value_and_gradient(N, dN, nbr, c)[1]),
        "gather: interpolation of a nodal scalar (pw at points)": (
            1, lambda c, N, dN, nbr, V, S: upw.interpolate(N, nbr, c[:, 0])),
        "scatter: weak source and flux, 1 component (pressure rate)": (
            1, lambda c, N, dN, nbr, V, S: upw.weak_source_and_flux(N, dN, nbr, V, c[:P, 0], c[:P], nn)),
        "scatter: lumped matrices, 2 components (mass, storage)": (
            1, lambda c, N, dN, nbr, V, S: upw.scatter(N[..., None] * c[:P, None, :], nbr, nn)),
        "scatter: nodal force, 4 components": (
            1, lambda c, N, dN, nbr, V, S: upw.nodal_force(dN, nbr, V, S * c[:P, :1, None], nn)),
    }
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
    OUT.mkdir(exist_ok=True)
    (OUT / "primitives.json").write_text(json.dumps({
        "machine": f"{os.cpu_count()} cores, CPU", "dtype": "float64", "points": P, "K": K,
        "load_average_before": load_before, "rows": rows, "sum_us_per_point_step": total}, indent=1))


if __name__ == "__main__":
    main()
