"""Where one step's time goes: XLA's CPU profile of a chunk, grouped by the step's named scopes.

    python -m benchmarks.profile_step [--mode remap|no_remap] [--side 80] [--steps 50]

The scaling block (``benchmarks.scaling.block``, side² points) runs ``steps`` leapfrog steps in one
compiled chunk under ``jax.profiler``; every fused kernel in the trace is mapped to its HLO instruction,
whose op name carries the ``jax.named_scope`` of the step function that produced it (``transport``: the
predictor–corrector's; the leapfrog transports the points with v_{k+1/2} from ``pressure_rate``'s pass),
``remap/search``, ``remap/lme``, ``remap/consistency``, ``lumped`` (a scene that never re-maps lumps in
``acceleration``'s pass), ``stress``, ``acceleration``, ``pressure_rate``; "other" is the integrator's
own work). Reported: µs of CPU time per step and per
point for each scope, and its largest kernels. CPU time exceeds wall time where XLA runs kernels on
both cores. JSON in benchmarks/results/profile_{mode}.json.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import re
import tempfile

import jax

from benchmarks.harness import parser, wall, write_results
from benchmarks.scaling import block

SCOPES = ("search", "lme", "consistency", "remap", "transport", "lumped", "stress", "acceleration",
          "pressure_rate")


def _kernel_times(trace_dir, steps):
    """µs per step of every named kernel in the perfetto trace."""
    path = glob.glob(f"{trace_dir}/**/*perfetto_trace.json.gz", recursive=True)[0]
    with gzip.open(path) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total = collections.Counter()
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e.get("dur", 0) / steps
    return total


def kernel_ops(kernels, hlo):
    """(µs per step, kernel name, op name) of each kernel of the compiled program ``hlo`` (its text) in the
    profile ``kernels`` (``_kernel_times``); containers (while, conditional), whose insides are counted, left out."""
    lines = {}
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = ", line)
        if m:
            lines[m.group(1)] = line
    out = []
    for name, us in kernels.items():
        line = lines.get(name)
        if line is None or re.search(r"\b(conditional|while)\(", line):
            continue  # not a kernel of the program, or a container
        m = re.search(r'op_name="([^"]*)"', line)
        out.append((us, name, m.group(1) if m else ""))
    return out


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--mode", default="remap", choices=("remap", "no_remap"))
    ap.add_argument("--side", type=int, default=80)
    ap.add_argument("--steps", type=int, default=50)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from otmjax import make_step
    from otmjax.adjoint import _jit_chunk
    from otmjax.integrators import get as get_integrator

    opts = {"remap": {"remap_every": 1, "neighbor_every": 10}, "no_remap": {"remap_every": 0}}[args.mode]
    scene, params = block(args.side, **opts)
    init, step = make_step(scene, params, integrator="leapfrog", stabilization="adaptive")
    state = init()

    def run(s):
        return step.run(s, 1e-5, args.steps)

    jax.block_until_ready(run(state))  # compile and warm up
    wall_us = wall(run, state, repeats=5) / args.steps * 1e6
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            jax.block_until_ready(run(state))
        kernels = _kernel_times(trace_dir, args.steps)
    # the program step.run ran (kernels.jit's, with our compiler options), so the kernel names match
    hlo = _jit_chunk.lower(get_integrator("leapfrog"), step.model, params, state, 1e-5, args.steps).compile() \
        .compiled.as_text()
    by_scope, top = collections.Counter(), collections.defaultdict(list)
    for us, name, op in kernel_ops(kernels, hlo):
        scope = next((sc for sc in SCOPES if f"/{sc}/" in op + "/"), "other")
        by_scope[scope] += us
        top[scope].append((us, name, op.rsplit("/", 1)[-1]))
    p = scene.n_points
    print(f"{args.mode}, {p} points, K = {state.nbr.shape[1]}: wall {wall_us / p:.3f} µs per point-step; "
          f"CPU time {sum(by_scope.values()) / p:.3f}")
    rows = []
    for scope, us in by_scope.most_common():
        biggest = sorted(top[scope], reverse=True)[:4]
        print(f"  {scope:14s} {us / p:.3f} µs/point  " + ", ".join(f"{n} ({o}) {u:.0f} µs" for u, n, o in biggest))
        rows.append({"scope": scope, "us_per_point": us / p, "us_per_step": us,
                     "kernels": [{"name": n, "op": o, "us_per_step": u} for u, n, o in biggest]})
    write_results(f"profile_{args.mode}", {
        "mode": args.mode, "points": p, "K": int(state.nbr.shape[1]), "wall_us_per_point_step": wall_us / p,
        "cpu_us_per_point_step": sum(by_scope.values()) / p, "scopes": rows})


if __name__ == "__main__":
    main()
