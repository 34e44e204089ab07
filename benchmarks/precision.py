"""float32 against float64 on every built-in scene: the largest probe pw difference and the speed ratio.

    python -m benchmarks.precision                      # every built-in scene, each to its own t_end
    python -m benchmarks.precision --scenes terzaghi    # some of them

Each run is a fresh process (float32 needs jax_enable_x64 off from the start), the default solver
(leapfrog, stabilization auto, probes read from the points). The error is max over probes and recorded times
of |pw32 − pw64| (the float32 history read at the float64 record times where the two chose different steps:
``same_record_times``), divided by the load where the load is a pressure and by max |pw64| over the probes in every case; the speed ratio is
float32 wall time / float64 wall time (set-up and compile included, as a user sees it). Writes
benchmarks/results/precision.json and prints a markdown table.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.harness import parser, write_results

# The child, one fresh process per run (argv: scene, dtype, output .npz): one simulate call as a user makes
# it, set-up and compile included, so its wall time is one-shot, not a median of repeats.
RUN = """
import sys, time, numpy as np, jax
name, dtype, out = sys.argv[1:4]
jax.config.update("jax_enable_x64", dtype == "float64")
import otmjax
from otmjax import scenes
scene, params = scenes.get(name)
t0 = time.perf_counter()
res = otmjax.simulate(scene, params, dtype=dtype, warn_steps=None)
wall = time.perf_counter() - t0
np.savez(out, times=np.asarray(res.times, float), wall=wall, final_t=float(res.final.t),
         pressure_load=float(params.load) if np.any(scene.traction) else np.nan,
         diverged=res.info["diverged_at"] is not None, n_steps=res.info["n_steps"],
         **{"pw_" + k: np.asarray(v["pw"], float) for k, v in res.probes.items()})
"""


def compare(name: str, folder: Path) -> dict:
    runs = {}
    for dtype in ("float64", "float32"):
        out = folder / f"{name}_{dtype}.npz"
        subprocess.run([sys.executable, "-c", RUN, name, dtype, str(out)], check=True)
        runs[dtype] = np.load(out)
    a, b = runs["float64"], runs["float32"]
    probes = [k for k in a.files if k.startswith("pw_")]
    # the same record times, or the records are not comparable row by row (a float32 run that chose another dt
    # was compared at misaligned times here: 33 % on the oedometer); then the float32 history at the float64
    # times, read linearly, over the time both ran
    same = len(a["times"]) == len(b["times"]) and np.allclose(a["times"], b["times"], rtol=1e-6, atol=0)
    if same:
        diff = max(float(np.max(np.abs(a[k] - b[k]))) for k in probes)
    else:
        keep = a["times"] <= b["times"][-1]
        diff = max(float(np.max(np.abs(a[k][keep] - np.interp(a["times"][keep], b["times"], b[k])))) for k in probes)
    scale = max(float(np.max(np.abs(a[k]))) for k in probes)
    load = float(a["pressure_load"])
    return {"scene": name, "n_steps": int(a["n_steps"]), "n_steps32": int(b["n_steps"]), "same_record_times": bool(same), "max_abs_diff_pa": diff,
            "over_load": diff / abs(load) if np.isfinite(load) else None, "over_max_pw64": diff / scale,
            "final_t64": float(a["final_t"]), "final_t32": float(b["final_t"]),
            "wall64_s": float(a["wall"]), "wall32_s": float(b["wall"]),
            "speed_ratio_32_over_64": float(b["wall"]) / float(a["wall"]),
            "diverged64": bool(a["diverged"]), "diverged32": bool(b["diverged"])}


def main(argv=None):
    from otmjax.scenes import names

    p = parser(__doc__)
    p.add_argument("--scenes", default=",".join(names()))
    args = p.parse_args(argv)
    rows = []
    print("| scene | steps | max abs(pw32 − pw64) / load | / max abs(pw64) | t_end 64 / 32 [s] | wall 64 / 32 [s] | ratio |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes.split(","):
            r = compare(name, Path(tmp))
            rows.append(r)
            over_load = "—" if r["over_load"] is None else f"{r['over_load']:.2e}"
            steps = f"{r['n_steps']:,}" if r["n_steps32"] == r["n_steps"] else f"{r['n_steps']:,} / {r['n_steps32']:,}"
            print(f"| {name} | {steps} | {over_load} | {r['over_max_pw64']:.2e} | "
                  f"{r['final_t64']:.6g} / {r['final_t32']:.6g} | {r['wall64_s']:.1f} / {r['wall32_s']:.1f} | "
                  f"{r['speed_ratio_32_over_64']:.2f} |", flush=True)
    write_results("precision", {"machine": {"x64": None}, "rows": rows})  # x64: each run sets its own (RUN)


if __name__ == "__main__":
    main()
