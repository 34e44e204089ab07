"""A/B of the step's speed in one process: a git revision's otmjax (imported as ``otmjax_base``) against
the working tree's, alternated round by round, so both see the same machine load.

On a noisy machine separate runs of ``benchmarks.scaling`` differ by ±15 %; alternating in one process
the ratio new/base is stable to a few per cent. Per round and size: the best of 3 runs of ``--steps``
leapfrog steps (adaptive stabilization) of the scaling block, re-mapped (LME every step, search every
10) and not; ``--column`` adds the paper's column run to 7.5 s by ``simulate``. Prints and writes the
median ratio and every round's (``results/ab.json``).

    python -m benchmarks.ab --base HEAD --sizes 6400 --rounds 7
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from benchmarks.harness import parser, stopwatch, write_results

REPO = Path(__file__).resolve().parent.parent


def import_revision(rev: str, into: Path):
    """The package ``otmjax`` of git revision ``rev``, extracted under ``into`` and imported as
    ``otmjax_base`` (its imports are relative, so it runs beside the working tree's)."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "otmjax"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    (into / "otmjax").rename(into / "otmjax_base")
    sys.path.insert(0, str(into))
    return importlib.import_module("otmjax_base")


def chunk_runner(pkg, scene, params, steps):
    """(jitted state -> (state, records) over ``steps`` steps, initial state): ``step.run`` where the
    revision has it, else its private chunk runner (revisions before the stencil)."""
    init, step = pkg.make_step(scene, params, integrator="leapfrog", stabilization="adaptive")
    if hasattr(step, "run"):
        return (lambda s: step.run(s, 1e-5, steps)), init()  # step.run is the top-level program users run
    chunk = importlib.import_module(pkg.__name__ + ".adjoint")._jit_chunk
    integ = pkg.integrators.get("leapfrog")
    return jax.jit(lambda s: chunk(integ, step.model, params, s, 1e-5, steps)), init()


def best_of(fn, state, n=3):
    times = []
    for _ in range(n):
        clock = stopwatch()
        jax.block_until_ready(fn(state))
        times.append(clock())
    return min(times)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--base", default="HEAD", help="git revision to compare the working tree against")
    ap.add_argument("--sizes", default="6400", help="comma-separated point counts (squares)")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--column", action="store_true", help="also the paper's column to 7.5 s")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import otmjax

    with tempfile.TemporaryDirectory() as tmp:
        base = import_revision(args.base, Path(tmp))
        pkgs = {"base": base, "new": otmjax}
        rows = []
        for size in (int(s) for s in args.sizes.split(",")):
            side = round(size**0.5)
            for label, opts in (("remap", {"remap_every": 1, "neighbor_every": 10}), ("no_remap", {"remap_every": 0})):
                runs = {}
                for name, pkg in pkgs.items():
                    scene = pkg.scenes.column(pkg.Params(), height=side * 0.25, width=side * 0.25, spacing=0.25,
                                              name="block", probe_depths=(), **opts)
                    fn, s0 = chunk_runner(pkg, scene, pkg.Params(), args.steps)
                    jax.block_until_ready(fn(s0))
                    runs[name] = (fn, s0, scene.n_points)
                us = {name: [] for name in runs}
                for _ in range(args.rounds):
                    for name, (fn, s0, p) in runs.items():
                        us[name].append(best_of(fn, s0) / (args.steps * p) * 1e6)
                ratios = np.array(us["new"]) / np.array(us["base"])
                rows.append({"case": f"{label} {side * side}", "base_us": float(np.median(us["base"])),
                             "new_us": float(np.median(us["new"])), "median_ratio": float(np.median(ratios)),
                             "ratios": ratios.round(4).tolist()})
                print(rows[-1], flush=True)
        if args.column:
            runs = {}
            for name, pkg in pkgs.items():
                scene, params = pkg.scenes.get("consolidation")
                runs[name] = lambda pkg=pkg, sc=scene, p=params: pkg.simulate(sc, p, t_end=7.5)
                runs[name]()
            secs = {name: [] for name in runs}
            for _ in range(args.rounds):
                for name, f in runs.items():
                    clock = stopwatch()
                    f()
                    secs[name].append(clock())
            ratios = np.array(secs["new"]) / np.array(secs["base"])
            rows.append({"case": "column to 7.5 s", "base_s": float(np.median(secs["base"])),
                         "new_s": float(np.median(secs["new"])), "median_ratio": float(np.median(ratios)),
                         "ratios": ratios.round(4).tolist()})
            print(rows[-1], flush=True)
    write_results("ab", {"base": args.base, "steps": args.steps, "rounds": args.rounds, "rows": rows})


if __name__ == "__main__":
    main()
