"""Forward or reverse mode for a calibration's derivatives, measured: what ``gradient="auto"`` reads
(``leastsquares.REVERSE_COST``, ``calibrate.FORWARD_FIELDS``), and a k profile with a field per row of points.

The scene: the D.1 Terzaghi column, 4 m × 0.5 m at 0.25 m (16 rows of 2 points, 32 points), cut into p equal
layers with a k each ("k@L0" … top down); the truth k_i = 1e-3 (1 + 0.5 sin i) m/s, the start 2e-3 m/s for
every layer, bounds (1e-4, 4e-3) (so no iterate asks for more steps than compiled: timings without
recompiles), the runs unstabilized, each iterate at its own dt (~4,000 steps to 1-1.5 s).

- ``adam``: seconds per Adam iteration after compiling (value and gradient of the loss: p tangents in one
  forward run, or one checkpointed backward pass), p = 1, 4, 16; pw at 16 depths, 20 times.
- ``lm``: seconds per Levenberg–Marquardt evaluation (the residuals' Jacobian: p tangents, or n backward
  passes batched), p = 16, n = 1 and 4 residuals (pw at 1 or 4 depths at t = 1 s).
- ``profile``: the 16-layer profile (a k per row of points) from pw at 16 depths at 20 times to 1.5 s (320
  residuals): Levenberg–Marquardt with ``auto``'s forward Jacobian against Adam (lr 0.1, b1 0.5, b2 0.9, 120
  steps) with ``auto``'s reverse-mode gradient.

Run ``python -m benchmarks.gradient_modes [--only adam|lm|profile]``; writes
benchmarks/results/gradient_modes.json (a part run alone keeps the others' rows).
"""

from __future__ import annotations

import json
import time

from benchmarks.harness import RESULTS, load_average, parser, write_results

H = 4.0


def _problem(p: int, t_end: float, depths, n_times: int):
    import numpy as np

    import otmjax
    from otmjax import scenes

    layers = tuple((f"L{i}", H / p) for i in range(p))
    scene, params = scenes.get("terzaghi", height=H, layers=layers, probe_depths=tuple(depths), width=0.5)
    k_true = np.array([1e-3 * (1 + 0.5 * np.sin(i)) for i in range(p)])
    fit = tuple(f"k@L{i}" for i in range(p))
    true = params.replace(**dict(zip(fit, k_true)))
    t_data = np.linspace(t_end / n_times, t_end, n_times)
    res = otmjax.simulate(scene, true, t_end=t_end, stabilization="none")
    data = {f"z={z:g}": (t_data, np.interp(t_data, res.times, res.probes[f"z={z:g}"]["pw"])) for z in depths}
    start = true.replace(**{f: 2e-3 for f in fit})
    return scene, start, data, fit, k_true, {f: (1e-4, 4e-3) for f in fit}


def _fit(problem, **kwargs):
    import numpy as np

    from otmjax.calibrate import calibrate

    scene, start, data, fit, k_true, bounds = problem
    load = load_average()[0]
    clock = time.perf_counter()
    cal = calibrate(scene, start, data, fit=fit, bounds=bounds, sim_kwargs={"stabilization": "none"}, **kwargs)
    wall = time.perf_counter() - clock
    walls = np.asarray(cal.info["iterate_wall_s"])
    errors = np.array([[cal.param_history[f][j] / k_true[i] - 1 for i, f in enumerate(fit)]
                       for j in range(len(cal.loss_history))])
    return {"fields": len(fit), "residuals": sum(len(t) for t, _ in data.values()), "gradient": cal.info["gradient"],
            "method": cal.info.get("method", "adam"), "wall_s": wall, "first_s": float(walls[0]),
            "per_iteration_s": float(np.median(walls[1:])), "iterations": len(cal.loss_history) - 1,
            "compilations": cal.info["compilations"], "max_steps": cal.info["max_steps"],
            "max_error": float(np.abs(errors[-1]).max()), "max_error_history": np.abs(errors).max(1).tolist(),
            "load_average_1min": load}


def adam():
    import numpy as np

    depths = 0.125 + 0.25 * np.arange(16)
    rows = []
    for p in (1, 4, 16):
        problem = _problem(p, 1.0, depths, 20)
        for gradient in ("forward", "reverse"):
            import optax

            row = _fit(problem, steps=4, tol=0.0, optimizer=optax.adam(0.1), gradient=gradient)
            rows.append(row)
            print(f"adam, {p:2d} fields, {gradient:>7}: {row['per_iteration_s']:.3f} s per iteration "
                  f"(the first {row['first_s']:.1f} s, compiling)", flush=True)
    return rows


def lm():
    rows = []
    for depths in ((0.125,), (0.125, 1.125, 2.125, 3.125)):
        problem = _problem(16, 1.0, depths, 1)
        for gradient in ("forward", "reverse", "forward", "reverse"):  # alternated: the second pair compiled
            row = _fit(problem, steps=3, tol=0.0, method="levenberg-marquardt", gradient=gradient)
            rows.append(row)
            print(f"LM, 16 fields, {row['residuals']} residual(s), {gradient:>7}: {row['per_iteration_s']:.3f} s "
                  f"per evaluation (the first {row['first_s']:.1f} s)", flush=True)
    return rows


def profile():
    import numpy as np
    import optax

    problem = _problem(16, 1.5, 0.125 + 0.25 * np.arange(16), 20)
    rows = [_fit(problem, steps=20, method="levenberg-marquardt"),
            _fit(problem, steps=120, tol=1e-6, optimizer=optax.adam(0.1, b1=0.5, b2=0.9))]
    for row in rows:
        print(f"profile, {row['method']} ({row['gradient']}): max error {100 * row['max_error']:.3g} % after "
              f"{row['iterations']} iterations, {row['wall_s']:.1f} s ({row['per_iteration_s']:.2f} s each after "
              f"compiling)", flush=True)
    return rows


PARTS = {"adam": adam, "lm": lm, "profile": profile}


def main(only=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    path = RESULTS / "gradient_modes.json"
    kept = json.loads(path.read_text()) if only and path.exists() else {}
    out = {name: kept[name] for name in PARTS if name in kept}
    for name, part in PARTS.items():
        if only in (None, name):
            out[name] = part()
    write_results("gradient_modes", {**out, "notes": __doc__})


if __name__ == "__main__":
    ap = parser(__doc__)
    ap.add_argument("--only", choices=sorted(PARTS))
    main(ap.parse_args().only)
