"""Cost per point-step of the full OTM step for 10² … 10⁵ material points (2-D), and where it goes.

    python -m benchmarks.scaling [--sizes 100,1000,6400,25600,102400] [--dtype float64|float32]

A square block (Table 1 soil, Ehlers–Eipper, drained top, pressure load) on a uniform grid with one point
per cell; the leapfrog step with the adaptive stabilization (the default when measured; pinned). Per size: µs per point-step with the LME
re-mapped every step (neighbour search every 10 steps), with re-map but a search every step, and without
re-mapping; and the parts (LME, neighbour search, stress, assembly = forces + pressure rate) timed alone.
Median of 5 runs after a warm-up; compile time reported apart. JSON + PNG in benchmarks/results/.
"""

from __future__ import annotations

import jax
import numpy as np

from benchmarks.harness import RESULTS, load_average, parser, stopwatch, timed, write_results


def block(n_side, **opts):
    import otmjax
    from otmjax import scenes

    h = 0.25
    return scenes.column(otmjax.Params(), height=n_side * h, width=n_side * h, spacing=h, name="block",
                         probe_depths=(), **opts), otmjax.Params()


def _median_time(fn, *args):
    return timed(fn, *args)[1]


def measure(n_side, steps):
    import jax.numpy as jnp

    from otmjax import make_step
    from otmjax.kinematics import beta_of, effective_stress
    from otmjax.lme import lme_shape_functions
    from otmjax.mass_balance import pressure_rate
    from otmjax.momentum import accelerate

    row = {}
    # remap_every given explicitly: the column builder's default (every 20 steps) is a column's choice
    for label, opts in (("remap", {"remap_every": 1, "neighbor_every": 10}),
                        ("remap_search_every_step", {"remap_every": 1, "neighbor_every": 1}),
                        ("no_remap", {"remap_every": 0})):
        scene, params = block(n_side, **opts)
        init, step = make_step(scene, params, integrator="leapfrog", stabilization="adaptive")
        model, state = step.model, init()
        dt = 1e-5
        clock = stopwatch()  # the first call: compile + one run
        jax.block_until_ready(step.run(state, dt, steps))
        compile_s = clock()
        wall = _median_time(lambda s, run=step.run, h=dt: run(s, h, steps), state)
        row[label] = wall / (steps * scene.n_points) * 1e6
        row[f"{label}_compile_s"] = compile_s - wall
        # neighbour slots: re-searching scenes keep the column's 10 % spare, the others exactly the need
        row[f"{label}_K"] = int(state.nbr.shape[1])
    row["points"], row["K"] = scene.n_points, row["remap_K"]

    # the parts, each in a loop whose carry feeds the input so XLA cannot hoist it
    beta = beta_of(scene, params)
    parts = {
        "lme": lambda c: c + 1e-30 * lme_shape_functions(state.xp + c, state.x, state.nbr, state.mask, beta,
                                                         state.lam).lam,
        "search": lambda c: c + 1e-30 * model.grid(state.xp + c, state.x, model.radius).neighbors[:, :1],
        "stress": lambda c: c + effective_stress(scene.material, params, state.H + c[:, :1, None], state.F,
                                                 state.history)[0][:, :2, 0] * 1e-30,
        "assembly": lambda c: c + 1e-30 * jnp.sum(accelerate(model, params, state, state.pw + c[0, 0], 0.0)[1])
        + 1e-30 * jnp.sum(pressure_rate(model, params, state, state.v, state.a, state.pw + c[0, 0], state.a_pw)),
    }
    for name, f in parts.items():
        loop = jax.jit(lambda c, f=f: jax.lax.fori_loop(0, 50, lambda i, x: f(x), c))
        c0 = jnp.zeros_like(state.xp)
        row[f"part_{name}"] = _median_time(loop, c0) / (50 * scene.n_points) * 1e6
    return row


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", default="100,1024,6400,25600,102400")
    ap.add_argument("--dtype", default="float64")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", args.dtype == "float64")
    rows, load_before = [], load_average()[0]
    for p in (int(s) for s in args.sizes.split(",")):
        n_side = round(np.sqrt(p))
        steps = max(20, min(2000, 2_000_000 // p))
        rows.append(measure(n_side, steps))
        r = rows[-1]
        print(f"P={r['points']:6d} K={r['remap_K']}/{r['no_remap_K']} us/pt-step: remap {r['remap']:.3f}  search-every-step "
              f"{r['remap_search_every_step']:.3f}  no-remap {r['no_remap']:.3f} | parts: lme {r['part_lme']:.3f} "
              f"search {r['part_search']:.3f} stress {r['part_stress']:.3f} assembly {r['part_assembly']:.3f} "
              f"| compile {r['remap_compile_s']:.1f} s", flush=True)
    # machine()'s load average, taken after the runs, includes this benchmark's own ~1.2 cores
    write_results(f"scaling_{args.dtype}", {"dtype": args.dtype, "load_average_before": load_before,
                                            "rows": rows})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    pts = [r["points"] for r in rows]
    for key in ("remap", "remap_search_every_step", "no_remap", "part_lme", "part_search", "part_stress", "part_assembly"):
        ax.loglog(pts, [r[key] for r in rows], "o-", label=key)
    ax.set_xlabel("material points")
    ax.set_ylabel("µs per point-step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / f"scaling_{args.dtype}.png", dpi=110)


if __name__ == "__main__":
    main()
