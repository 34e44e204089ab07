"""What the in-graph health checks (``checks.update_status``, every step) cost: a chunk of steps with and
without them, alternated in one process. (An optimization barrier around the checked fields, tried first
against XLA fusing the step into the reductions, cost 70 us a step on its own: it copied the fields.)

    python -m benchmarks.checks_cost            # 6,400-point block, no re-map and re-mapped
"""

from __future__ import annotations

import jax
import numpy as np

from benchmarks.harness import parser, wall, write_results
from benchmarks.scaling import block


def _chunk(variant: str):
    import equinox as eqx

    from otmjax import adjoint, checks

    check = {"without": None, "with": checks.update_status}[variant]

    def run(integ, model, params, state, dt, n):
        def body(s, _):
            if check is not None:  # as adjoint._one_step: the state the step starts from
                s = check(model, params, s)
            s = adjoint._clock(integ.step(model, params, s, dt), state.t, state.step, dt)
            return s, adjoint.record(model, params, s, None)

        return jax.lax.scan(body, state, None, length=n)

    return eqx.filter_jit(run)


def measure(n_side: int, repeats: int) -> dict:
    from otmjax import integrators, stabilization
    from otmjax.step import build_model, initial_state

    rows = {}
    for label, opts, steps in (("no_remap", {"remap_every": 0}, 300),
                               ("remap", {"remap_every": 1, "neighbor_every": 10}, 100)):
        scene, params = block(n_side, **opts)
        model = build_model(scene, params, stabilization.get("adaptive"))
        state, integ = initial_state(model, params), integrators.get("leapfrog")
        fns = {v: _chunk(v) for v in ("without", "with")}
        for f in fns.values():
            jax.block_until_ready(f(integ, model, params, state, 1e-5, steps))
        times = {v: [] for v in fns}
        for _ in range(repeats):  # alternated: the machine's drift hits every variant alike
            for v, f in fns.items():
                times[v].append(wall(f, integ, model, params, state, 1e-5, steps, repeats=1))
        base = np.array(times["without"])
        rows[label] = {"points": scene.n_points, "steps": steps,
                       **{f"{v} us/pt-step": float(np.median(t)) / (steps * scene.n_points) * 1e6 for v, t in times.items()},
                       **{f"{v} / without (median, IQR)": [float(np.median(np.array(t) / base)),
                                                           *np.percentile(np.array(t) / base, [25, 75]).tolist()]
                          for v, t in times.items() if v != "without"}}
        print(label, rows[label], flush=True)
    return rows


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--points", type=int, default=6400)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    rows = measure(round(np.sqrt(args.points)), args.repeats)
    write_results("checks_cost", {"repeats": args.repeats, "rows": rows})


if __name__ == "__main__":
    main()
