"""Calibration from a start 10× off with each iterate at its own time step (``adjoint.Bounded``, the default
when no dt is given) against one dt fixed at the start's bound (what calibrate did before), each with
Adam's gradient by forward mode (the default for ≤ 4 fields) and by reverse mode; and Levenberg–Marquardt
(10 steps at most) the same two ways, and from 10× below without an upper bound (a trial point asks for
more steps than compiled: taken again in a program compiled for them).

Run ``python -m benchmarks.calibration_dt``; writes benchmarks/results/calibration_dt.json.

The calibration column (2 m × 0.5 m at 0.25 m: 27 nodes, 16 points; the D.1 set with Kw = 1e7 Pa), data from
a run at k = 1e-2 m/s over 0.15 s (three probes), Adam from k = 1e-1 m/s with bounds (1e-3, 1e-1). There the
diffusion bound sets dt: 0.095 ms at the start, 0.72 ms at the truth (the CFL bound is 1.26 ms), so the
start's dt costs 7.5× the steps the truth needs in every iteration.
"""

from __future__ import annotations

import time

from benchmarks.harness import load_average, parser, write_results


def main(steps: int = 30):
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from otmjax import scenes
    from otmjax.calibrate import calibrate
    from otmjax.loads import Ramp
    from otmjax.scenes.column import terzaghi_params
    from otmjax.sweep import time_step, traced_run

    true = terzaghi_params().replace(Kw=1e7, k=1e-2)
    scene = scenes.column(true, height=2.0, width=0.5, spacing=0.25, probe_depths=(0.5, 1.0, 2.0),
                          load_history=Ramp(0.05), name="calibration-column")
    t_end = 0.15
    stab = {"stabilization": "adaptive"}  # as measured (the default then; its α-Laplacian moves the diffusion bound)
    dt_true = time_step(scene, [true], stab)
    res = jax.jit(lambda k: traced_run(scene, true.replace(k=k), t_end=t_end, dt=dt_true, **stab))(true.k)
    data = {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}
    start = true.replace(k=1e-1)
    dt_start = time_step(scene, [start], stab)
    rows = []
    bounds = {"k": (1e-3, 1e-1)}
    cases = (("per-iterate dt, forward-mode gradient", None, "forward", "adam", start, bounds),
             ("per-iterate dt, reverse mode", None, "reverse", "adam", start, bounds),
             ("dt fixed at the start's bound, forward", {"dt": dt_start}, "forward", "adam", start, bounds),
             ("dt fixed at the start's bound, reverse", {"dt": dt_start}, "reverse", "adam", start, bounds),
             ("LM, per-iterate dt, forward Jacobian", None, "forward", "levenberg-marquardt", start, bounds),
             ("LM, dt fixed at the start's bound, forward", {"dt": dt_start}, "forward", "levenberg-marquardt", start,
              bounds),
             ("LM from 10x below, no upper bound, per-iterate dt", None, "forward", "levenberg-marquardt",
              true.replace(k=1e-3), None))
    for label, sim_kwargs, gradient, method, x0, box in cases:
        load = load_average()[0]
        clock = time.perf_counter()
        fit = calibrate(scene, x0, data, fit=("k",), steps=steps if method == "adam" else 10, bounds=box,
                        sim_kwargs={**stab, **(sim_kwargs or {})}, gradient=gradient, method=method)
        wall = time.perf_counter() - clock
        dts = np.asarray(fit.info["dt_history"]) if len(fit.info.get("dt_history", ())) else np.full(
            len(fit.loss_history), dt_start)
        row = {"mode": label, "wall_s": wall, "loop_s": fit.info["wall_time_s"], 
               "first_iterate_s": fit.info["iterate_wall_s"][0],  # compiling included
               "per_iteration_s": float(np.mean(fit.info["iterate_wall_s"][1:])), "k": float(fit.params.k),
               "k_error": float(fit.params.k) / float(true.k) - 1, "iterations": len(fit.loss_history),
               "steps_total": int(np.sum(np.round(t_end / dts))),  # least squares: of the accepted iterates
               "evaluations": fit.info["steps_run"] + 1, "dt_first": float(dts[0]), "dt_last": float(dts[-1]),
               "compilations": fit.info.get("compilations", 1), "load_average_1min": load}
        rows.append(row)
        print(f"{label:>40}: {wall:6.1f} s total, the first iterate {row['first_iterate_s']:.1f} s (compiling), "
              f"then {row['per_iteration_s']:.3f} s per accepted iteration, {row['evaluations']} evaluations, "
              f"k {row['k']:.5g} ({100 * row['k_error']:+.3f} %), {row['steps_total']} steps in "
              f"{row['iterations']} runs, dt {row['dt_first']:.3g} -> {row['dt_last']:.3g} s, "
              f"{row['compilations']} compilation(s)", flush=True)
    write_results("calibration_dt", {"rows": rows, "dt_true": dt_true, "dt_start": dt_start, "notes": __doc__})


if __name__ == "__main__":
    ap = parser(__doc__)
    ap.add_argument("--steps", type=int, default=30, help="Adam steps")
    main(ap.parse_args().steps)
