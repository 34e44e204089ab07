"""A vmapped sweep over 64 parameter sets against 64 sequential runs: wall times.

Run ``python -m benchmarks.bench_sweep``; writes benchmarks/results/sweep.json and sweep.png.

Column: 2 m × 0.5 m at 0.25 m spacing (27 nodes, 16 material points), the D.1 set with Kw = 1e7 Pa,
500 steps of dt ≈ 1.0e-3 s, LME re-mapped every step. Batch: 8 k (1e-4 … 2e-3 m/s, log-spaced) × 8 τ0
(0.1 … 1.0). Compared:
- ``otmjax.sweep`` on one device (one vmapped program): trace + compile, then the batched run;
- the same sweep sharded over 2 simulated host devices (``--xla_force_host_platform_device_count=2``, one
  per core; in a subprocess);
- a single-run function jitted once and called 64 times (the best a Python loop can do);
- 64 calls of ``otmjax.simulate`` (what a plain loop over parameters does: each call re-derives the
  neighbour table, the initial state and the time-step bounds on the host, then runs the compiled chunk).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np

from benchmarks.harness import RESULTS, load_average, parser, stopwatch, write_results

N_STEPS = 500
KS = np.logspace(-4, np.log10(2e-3), 8)
TAUS = np.linspace(0.1, 1.0, 8)


def setup():
    from otmjax import scenes
    from otmjax.loads import Ramp
    from otmjax.scenes.column import terzaghi_params
    from otmjax.sweep import batch_params, time_step

    params = terzaghi_params().replace(Kw=1e7)
    scene = scenes.column(params, height=2.0, width=0.5, spacing=0.25, probe_depths=(0.5, 1.0, 2.0),
                          load_history=Ramp(0.05), name="sweep-column", remap_every=1)  # as measured
    batch = batch_params(params, k=KS, tau0=TAUS)  # τ0 moves only a stabilized run: kwargs name adaptive
    dt = time_step(scene, [params.replace(k=KS.max(), tau0=TAUS.max())], {"stabilization": "adaptive"})
    return scene, params, batch, {"t_end": N_STEPS * dt, "dt": dt, "stabilization": "adaptive"}


def run_sweep() -> dict:
    """Two sweeps in this process (the second compiles again: sweep builds its program per call)."""
    import otmjax

    scene, _, batch, kwargs = setup()
    out = []
    for _ in range(2):
        res = otmjax.sweep(scene, batch, **kwargs)
        out.append(res.info)
    return {"compile_s": out[0]["compile_s"], "run_s": min(o["run_s"] for o in out), "devices": out[0]["devices"],
            "pw": np.asarray(res.probes["z=1"]["pw"]).tolist()}


def main():
    import jax.numpy as jnp

    import otmjax
    from otmjax.kernels import compiler_options
    from otmjax.sweep import members, traced_run

    scene, params, batch, kwargs = setup()
    report = {"batch": len(KS) * len(TAUS), "steps": N_STEPS, "nodes": scene.n_nodes, "points": scene.n_points,
              "notes": __doc__}
    report["load_average_1min_start"] = load_average()[0]

    swept = run_sweep()
    pw_sweep = np.array(swept.pop("pw"))
    report["sweep_1_device"] = swept
    print(f"sweep, 1 device: compile {swept['compile_s']:.1f} s, run {swept['run_s']:.2f} s", flush=True)

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_sweep", "--sharded"], env=env, capture_output=True,
                          text=True, check=False, cwd=pathlib.Path(__file__).parent.parent)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-2000:])
    sharded = json.loads(proc.stdout.strip().splitlines()[-1])
    report["sweep_2_host_devices"] = {k: v for k, v in sharded.items() if k != "pw"}
    report["sharded_max_abs_diff_pa"] = float(np.max(np.abs(np.array(sharded["pw"]) - pw_sweep)))
    print(f"sweep, 2 host devices: compile {sharded['compile_s']:.1f} s, run {sharded['run_s']:.2f} s", flush=True)

    single = jax.jit(lambda k, tau0: traced_run(scene, params.replace(k=k, tau0=tau0), **kwargs).probes["z=1"]["pw"],
                     compiler_options=compiler_options())  # as the sweep's program
    clock = stopwatch()  # one-shot timings: the whole loop of 64 calls, not a median
    compiled = single.lower(jnp.asarray(KS[0]), jnp.asarray(TAUS[0])).compile()
    compile_s = clock()
    clock = stopwatch()
    pw_loop = np.array([jax.block_until_ready(compiled(m.k, m.tau0)) for m in members(batch)])
    report["loop_jitted"] = {"compile_s": compile_s, "run_s": clock()}
    report["loop_jitted_max_abs_diff_pa"] = float(np.max(np.abs(pw_loop - pw_sweep)))
    print(f"loop of a jitted run: compile {compile_s:.1f} s, run {report['loop_jitted']['run_s']:.2f} s", flush=True)

    total = stopwatch()
    times = []
    for m in members(batch):
        clock = stopwatch()
        jax.block_until_ready(otmjax.simulate(scene, m, snapshot_times=(), **kwargs).probes["z=1"]["pw"])
        times.append(clock())
    report["loop_simulate"] = {"total_s": total(), "first_s": times[0],
                               "median_s": float(np.median(times[1:]))}
    print(f"loop of simulate: {report['loop_simulate']['total_s']:.1f} s (first {times[0]:.1f} s, then median "
          f"{report['loop_simulate']['median_s']:.2f} s)", flush=True)
    write_results("sweep", report)
    _plot(report)


def _plot(report):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ["sweep\n1 device", "sweep\n2 host devices", "loop of one\njitted run", "loop of\nsimulate"]
    one, two, loop = report["sweep_1_device"], report["sweep_2_host_devices"], report["loop_jitted"]
    run = [one["run_s"], two["run_s"], loop["run_s"], report["loop_simulate"]["total_s"]]
    comp = [one["compile_s"], two["compile_s"], loop["compile_s"], 0.0]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.bar(labels, run, label="run")
    ax.bar(labels, comp, bottom=run, label="trace + compile", alpha=0.5)
    ax.set(ylabel="wall time [s]", yscale="log",
           title=f"{report['batch']} runs × {report['steps']} steps, 27-node column, 2-core CPU")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "sweep.png", dpi=120)


if __name__ == "__main__":
    ap = parser(__doc__)
    ap.add_argument("--sharded", action="store_true",
                    help="child process: the sweep on the devices XLA_FLAGS gives, printed as a JSON line")
    if ap.parse_args().sharded:
        print(json.dumps(run_sweep()))  # the child's answer to its parent, on stdout
    else:
        main()
