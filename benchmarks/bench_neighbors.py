"""Neighbour search and LME evaluation cost versus problem size (2-D, one point per cell, float64).

Run `python -m benchmarks.bench_neighbors`; writes benchmarks/results/neighbors.json and prints a table.
Times are the median of `REPEATS` runs of the jitted function after a warm-up; compile time is measured
separately (lower + compile). LME: γ = 1.8, cut-off tol0 = 1e-6, capacity = the largest count found;
points = cell centres jittered by up to 0.1 h; cold = from λ = 0, warm = from the converged λ after the
points moved by up to 1e-3 h more (a time step).
"""

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import load_average, parser, timed, write_results
from otmjax.layouts import axis, rectangle
from otmjax.lme import cutoff_radius, lme_shape_functions
from otmjax.neighbors import CellGrid, check

SIZES = (10**2, 10**3, 10**4, 10**5)
REPEATS = 9
GAMMA = 1.8


def _timed(fn, *args):
    c, med, _, out = timed(fn, *args, repeats=REPEATS)
    return c, med, out


def bench(n_points: int) -> dict:
    """One row of the table: a square of ~n_points unit cells, one point per cell."""
    n = round(np.sqrt(n_points))
    lay = rectangle(axis(1.0, length=n), axis(1.0, length=n))
    rng = np.random.default_rng(0)
    x_p = jnp.asarray(lay.points + rng.uniform(-0.1, 0.1, lay.points.shape))  # a slightly deformed layout
    x_nodes = jnp.asarray(lay.nodes)
    radius = float(cutoff_radius(1.0, GAMMA))
    grid = CellGrid.build(lay.nodes, radius, x_p=x_p, slack=1.0)
    c_nb, t_nb, table = _timed(lambda a, b: grid(a, b), x_p, x_nodes)
    check(table)
    beta = GAMMA / jnp.asarray(lay.point_spacing) ** 2

    def lme(x, lam0, neighbors, mask, beta):
        return lme_shape_functions(x, x_nodes, neighbors, mask, beta, lam0)

    args = (table.neighbors, table.mask, beta)
    c_lme, t_cold, cold = _timed(lme, x_p, jnp.zeros_like(x_p), *args)
    moved = x_p + 1e-3 * jnp.asarray(rng.uniform(-1, 1, x_p.shape))
    _, t_warm, warm = _timed(lme, moved, cold.lam, *args)
    p = x_p.shape[0]
    return {
        "points": p, "nodes": x_nodes.shape[0], "capacity": grid.capacity, "max_per_cell": grid.max_per_cell,
        "neighbors_compile_s": c_nb, "neighbors_s": t_nb, "neighbors_us_per_point": 1e6 * t_nb / p,
        "lme_compile_s": c_lme, "lme_cold_s": t_cold, "lme_cold_us_per_point": 1e6 * t_cold / p,
        "lme_cold_iterations": int(cold.iterations), "lme_warm_s": t_warm,
        "lme_warm_us_per_point": 1e6 * t_warm / p, "lme_warm_iterations": int(warm.iterations),
        "all_converged": bool(cold.converged.all() & warm.converged.all()),
    }


def main(argv=None) -> list[dict]:
    parser(__doc__).parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    load_before = load_average()[0]
    rows = [bench(n) for n in SIZES]
    meta = {"dtype": "float64", "gamma": GAMMA, "repeats": REPEATS,
            "load_average": [load_before, load_average()[0]]}  # other work on the machine inflates times
    path = write_results("neighbors", {"meta": meta, "rows": rows})
    print(f"{'points':>8} {'K':>3} {'search µs/pt':>13} {'compile s':>9} {'LME cold µs/pt':>15} {'it':>3}"
          f" {'LME warm µs/pt':>15} {'it':>3} {'compile s':>9}")
    for r in rows:
        print(f"{r['points']:>8} {r['capacity']:>3} {r['neighbors_us_per_point']:>13.3f} "
              f"{r['neighbors_compile_s']:>9.2f} {r['lme_cold_us_per_point']:>15.3f} {r['lme_cold_iterations']:>3}"
              f" {r['lme_warm_us_per_point']:>15.3f} {r['lme_warm_iterations']:>3} {r['lme_compile_s']:>9.2f}")
    print(f"written to {path}")
    return rows


if __name__ == "__main__":
    main()
