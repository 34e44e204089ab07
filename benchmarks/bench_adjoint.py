"""Reverse mode through long runs: peak memory and wall time of checkpointed and plain adjoints against the
forward run.

Run ``python -m benchmarks.bench_adjoint``; writes benchmarks/results/adjoint.json and adjoint.png.

Column: 2 m × 0.5 m at 0.25 m spacing (27 nodes, 16 material points, K = the scene's neighbour capacity),
the D.1 set with Kw = 1e7 Pa, dt ≈ 1.0e-3 s (0.8 × CFL), LME re-mapped every step, leapfrog + the adaptive
stabilization (the default when measured; pinned). Loss: Σ_t Σ_probes pw(t)² at three probes; gradient with respect to (k, τ0), eagerly through
``simulate``'s host loop of jitted chunks (2000 steps per chunk for the forward run and plain reverse mode,
√n for ``Checkpointed()``). Each (mode, steps) runs in a fresh subprocess; its peak memory is the process's
peak resident set (VmHWM), and the baseline is the resident set after imports and scene set-up. "first"
is the first call (tracing, compiling, running); "again" a second call of the same function (running only).
"ratios": the forward run (``Plain()``, as the forward rows) and the checkpointed gradient alternated three
times in one process, on this column (10⁵ steps) and on the same column at 0.05 m (400 points, 2,000 steps);
``--only-ratios`` re-runs just those (keeping the other rows and their machine, under "rows_machine"). The
gradient is an eager ``jax.grad`` through ``simulate``, so its runner compiles without our compiler options
(JAX refuses them on the staged call: ``otmjax.kernels.jit``), while the forward run's host loop has them.
"""

from __future__ import annotations

import functools
import json
import pathlib
import subprocess
import sys

from benchmarks.harness import RESULTS, load_average, parser, stopwatch, write_results

RUNS = [("forward", n) for n in (10**3, 10**4, 10**5)] + [("checkpointed", n) for n in (10**3, 10**4, 10**5)] \
    + [("plain", n) for n in (10**3, 3 * 10**3, 10**4)]
# Reverse over forward in one process, the two alternated (the machine's speed drifts between processes by
# up to 2x, which made the ratio of separate runs 3.7-6.8x): (column spacing [m], steps). 0.25 m is the
# column above (16 points), 0.05 m the same column with 400 points.
RATIOS = [(0.25, 10**5), (0.05, 2000)]


def _rss_mb(key: str) -> float:
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    raise KeyError(key)


def _problem(n_steps: int, spacing: float = 0.25):
    """(scene, dt, loss, x): the column, its dt, ``loss(x, adjoint)`` = Σ pw² at its probes over ``n_steps``
    steps, and x = (k, τ0)."""
    import jax.numpy as jnp

    import otmjax
    from otmjax import scenes
    from otmjax.loads import Ramp
    from otmjax.scenes.column import terzaghi_params
    from otmjax.sweep import time_step

    params = terzaghi_params().replace(Kw=1e7)
    scene = scenes.column(params, height=2.0, width=0.5, spacing=spacing, probe_depths=(0.5, 1.0, 2.0),
                          load_history=Ramp(0.05), name="adjoint-column", remap_every=1)  # as measured
    dt = time_step(scene, [params], {"stabilization": "adaptive"})

    def loss(x, adjoint):
        res = otmjax.simulate(scene, params.replace(k=x[0], tau0=x[1]), t_end=n_steps * dt, dt=dt,
                              adjoint=adjoint, snapshot_times=(), stabilization="adaptive")  # as measured
        return sum(jnp.sum(rec["pw"] ** 2) for rec in res.probes.values())

    return scene, dt, loss, jnp.array([float(params.k), float(params.tau0)])


def child_ratio(spacing: float, n_steps: int, rounds: int = 3) -> dict:
    """Forward run and checkpointed gradient of the same loss, each compiled, then alternated ``rounds``
    times in this process: the ratio of the best of each (and of each pair)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import otmjax

    # the forward run as users run it (Plain: the host loop's 2,000-step chunks; Checkpointed outside reverse
    # mode runs √n-step chunks, 1.4x slower at 2·10⁴ steps)
    scene, dt, loss_with, x = _problem(n_steps, spacing)
    loss = functools.partial(loss_with, adjoint=otmjax.Plain())
    grad = jax.grad(functools.partial(loss_with, adjoint=otmjax.Checkpointed()))
    jax.block_until_ready((loss(x), grad(x)))  # compile both
    forward, reverse = [], []
    for _ in range(rounds):
        for fn, times in ((loss, forward), (grad, reverse)):
            clock = stopwatch()
            jax.block_until_ready(fn(x))
            times.append(clock())
    return {"mode": "ratio", "spacing": spacing, "steps": n_steps, "points": scene.n_points, "dt": dt,
            "forward_s": forward, "reverse_s": reverse, "ratio_best": min(reverse) / min(forward),
            "ratio_pairs": [r / f for f, r in zip(forward, reverse)]}


def child(mode: str, n_steps: int) -> dict:
    """One measurement in this (fresh) process."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import otmjax

    adjoint = otmjax.Checkpointed() if mode == "checkpointed" else otmjax.Plain()
    scene, dt, loss, x = _problem(n_steps)
    loss = functools.partial(loss, adjoint=adjoint)
    fn = loss if mode == "forward" else jax.grad(loss)
    baseline = _rss_mb("VmRSS")
    times = []
    for _ in range(2):  # first call (trace, compile, run) and a second one: not a median
        clock = stopwatch()
        out = jax.block_until_ready(fn(x))
        times.append(clock())
    return {"mode": mode, "steps": n_steps, "first_s": times[0], "again_s": times[1],
            "us_per_step": 1e6 * times[1] / n_steps, "peak_rss_mb": _rss_mb("VmHWM"), "baseline_rss_mb": baseline,
            "nodes": scene.n_nodes, "points": scene.n_points, "dt": dt, "value": [float(v) for v in jnp.ravel(out)]}


def ratios():
    """The ``RATIOS`` children: each (spacing, steps) in a fresh process."""
    out = []
    for spacing, n in RATIOS:
        proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_adjoint", "ratio", str(n), "--spacing",
                               str(spacing)], capture_output=True, text=True, check=False,
                              cwd=pathlib.Path(__file__).parent.parent)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"ratio {spacing} {n} failed")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        out.append(row)
        print(f"{row['points']:>5} points, {n} steps: forward {min(row['forward_s']):.2f} s, checkpointed reverse "
              f"{min(row['reverse_s']):.2f} s, best/best {row['ratio_best']:.2f}x, pairs "
              + ", ".join(f"{r:.2f}" for r in row["ratio_pairs"]), flush=True)
    return out


def main(only_ratios: bool = False):
    if only_ratios:  # the rows kept from the last full run
        previous = json.loads((RESULTS / "adjoint.json").read_text())
        write_results("adjoint", {"machine": {"x64": True}, "rows": previous["rows"], "ratios": ratios(),
                                  "rows_machine": previous.get("rows_machine", previous["machine"]), "notes": __doc__})
        return
    rows = []
    for mode, n in RUNS:
        load = load_average()[0]
        proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_adjoint", mode, str(n)], capture_output=True,
                              text=True, check=False, cwd=pathlib.Path(__file__).parent.parent)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"{mode} {n} failed")
        row = json.loads(proc.stdout.strip().splitlines()[-1]) | {"load_average_1min": load}
        rows.append(row)
        print(f"{mode:>12} {n:>7} steps: first {row['first_s']:7.1f} s, again {row['again_s']:7.2f} s "
              f"({row['us_per_step']:6.0f} µs/step), peak RSS {row['peak_rss_mb']:7.0f} MB "
              f"(baseline {row['baseline_rss_mb']:.0f}), load {load:.1f}", flush=True)
    # x64: the children's (this process only spawns them)
    write_results("adjoint", {"machine": {"x64": True}, "rows": rows, "ratios": ratios(), "notes": __doc__})
    _plot(rows)


def _plot(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for mode, marker in (("forward", "o"), ("checkpointed", "s"), ("plain", "^")):
        sel = [r for r in rows if r["mode"] == mode]
        steps = [r["steps"] for r in sel]
        ax[0].loglog(steps, [r["peak_rss_mb"] - r["baseline_rss_mb"] for r in sel], marker=marker, label=mode)
        ax[1].loglog(steps, [r["again_s"] for r in sel], marker=marker, label=mode)
    ax[0].set(xlabel="steps", ylabel="peak RSS above baseline [MB]", title="memory")
    ax[1].set(xlabel="steps", ylabel="wall time, compiled [s]", title="time")
    for a in ax:
        a.legend()
        a.grid(True, which="both", lw=0.3)
    fig.suptitle("gradient of Σ pw² wrt (k, τ0), 27-node column, float64, 2-core CPU")
    fig.tight_layout()
    fig.savefig(RESULTS / "adjoint.png", dpi=120)


if __name__ == "__main__":
    ap = parser(__doc__)
    ap.add_argument("mode", nargs="?", choices=sorted({m for m, _ in RUNS} | {"ratio"}),
                    help="child process: one measurement, printed as a JSON line (no arguments: every run)")
    ap.add_argument("steps", nargs="?", type=int, help="child process: number of steps")
    ap.add_argument("--spacing", type=float, help="child process 'ratio': the column's spacing [m] (0.25)")
    ap.add_argument("--only-ratios", action="store_true",
                    help="run only the alternated ratios, keeping the other rows of results/adjoint.json")
    args = ap.parse_args()
    if args.spacing is not None and args.mode != "ratio":
        ap.error("--spacing is for the child process 'ratio'")
    if args.mode == "ratio" and args.steps is not None:
        print(json.dumps(child_ratio(args.spacing or 0.25, args.steps)))
    elif args.mode is not None and args.steps is not None:
        print(json.dumps(child(args.mode, args.steps)))  # the child's answer to its parent, on stdout
    elif args.mode is None and args.steps is None:
        main(args.only_ratios)
    else:
        ap.error("a child measurement needs both mode and steps")
