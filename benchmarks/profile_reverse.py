"""Where reverse mode's time goes: XLA's CPU profile of a checkpointed gradient, split by pass and scope.

    python -m benchmarks.profile_reverse [--spacing 0.05] [--steps 200] [--forward]

The bench_adjoint column (0.05 m: 400 points; 0.25 m: 16), jitted whole with our compiler options: the
gradient of Σ pw² at its probes with respect to (k, τ0) through ``steps`` leapfrog steps in √steps
checkpointed chunks (each step checkpointed too, as ``Checkpointed``), or with ``--forward`` the same run
without a gradient. Every kernel in the trace is mapped to its HLO instruction and its op name read: "forward
sweep" (``jvp(...)``: the run that stores the chunks' states), "recomputed" (``rematted_computation``: each
chunk's and each step's primal again, in the backward pass), "transpose" (the rest of the backward pass),
"unlabelled" (kernels whose op name carries none of these: ~7 % at 400 points), and within each the step's named scope (``remap/lme``, its Newton loop ``lme/while``, ``search``, the rest).
Reported: µs of CPU time per step (CPU time exceeds wall time where XLA uses both cores). JSON in
benchmarks/results/profile_reverse.json.
"""

from __future__ import annotations

import collections
import tempfile

import jax

from benchmarks.harness import parser, stopwatch, write_results
from benchmarks.profile_step import _kernel_times, kernel_ops


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--spacing", type=float, default=0.05)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--forward", action="store_true", help="profile the run without a gradient")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from benchmarks.bench_adjoint import _problem
    from otmjax import adjoint, integrators, kernels
    from otmjax import stabilization as stab
    from otmjax.scenes.column import terzaghi_params
    from otmjax.step import build_model, initial_state

    n = args.steps
    scene, dt, _, x = _problem(n, args.spacing)
    params = terzaghi_params().replace(Kw=1e7)  # _problem's
    integ = integrators.get("leapfrog")
    model = build_model(scene, params, stab.get("adaptive", scene, integ))
    s0 = initial_state(model, params, None)
    block = max(1, int(n**0.5))

    def loss(x):
        p = params.replace(k=x[0], tau0=x[1])
        if args.forward:
            _, rec = adjoint._run_chunk(integ, model, p, s0, dt, n)
        else:
            _, rec = adjoint._checkpointed_blocks(integ, model, p, s0, dt, n, block)
        return (rec[1] ** 2).sum()

    fn = jax.jit(loss if args.forward else jax.grad(loss), compiler_options=kernels.compiler_options())
    jax.block_until_ready(fn(x))
    clock = stopwatch()
    jax.block_until_ready(fn(x))
    wall = clock()
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            jax.block_until_ready(fn(x))
        kernels_us = _kernel_times(trace_dir, n)
    hlo = fn.lower(x).compile().as_text()
    parts = collections.Counter()
    for us, _, op in kernel_ops(kernels_us, hlo):
        sweep = ("recomputed" if "rematted_computation" in op else "transpose" if "transpose(" in op
                 else "forward sweep" if "jvp(" in op else "unlabelled" if not args.forward else "forward")
        scope = next((s for s in ("lme/while", "lme", "search") if f"/{s}/" in op), "rest")
        parts[(sweep, scope)] += us
    total = sum(parts.values())
    print(f"{scene.n_points} points, {n} steps, {'forward' if args.forward else 'gradient'}: wall "
          f"{1e6 * wall / n:.0f} µs per step, CPU {total:.0f}")
    rows = []
    for (sweep, scope), us in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"  {sweep:14s} {scope:10s} {us:8.0f} µs per step ({us / total:5.1%})")
        rows.append({"pass": sweep, "scope": scope, "us_per_step": us})
    write_results("profile_reverse" + ("_forward" if args.forward else ""), {
        "points": scene.n_points, "steps": n, "gradient": not args.forward, "wall_us_per_step": 1e6 * wall / n,
        "cpu_us_per_step": total, "parts": rows})


if __name__ == "__main__":
    main()
