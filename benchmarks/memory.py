"""Resident memory of long column runs: every step recorded, against a record cadence.

    python -m benchmarks.memory                 # 10^5 and 10^6 steps, record_every 1 and the CLI's cap
    python -m benchmarks.memory --steps 100000  # one length

Each case runs in a fresh process (the paper's column, leapfrog, adaptive; float64) and reports its peak
resident set (ru_maxrss) and the RSS after set-up and first compile, so the growth is what the run's
records cost. Writes benchmarks/results/memory.json.
"""

from __future__ import annotations

import json
import subprocess
import sys

from benchmarks.harness import parser, write_results

# The child, one fresh process per case (argv: steps, record_every); its one-shot timing and its JSON line
# on stdout are its answer to the parent.
CASE = """
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import otmjax
from otmjax import scenes
steps, every = int(sys.argv[1]), int(sys.argv[2])
scene, params = scenes.get("consolidation", snapshot_times=())
dt = 0.8 * otmjax.critical_time_step(scene, params)
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MiB (Linux: kiB)
otmjax.simulate(scene, params, t_end=2000 * dt, dt=dt, record_every=every)  # compile and warm up
base = rss()
t0 = time.perf_counter()
res = otmjax.simulate(scene, params, t_end=steps * dt, dt=dt, record_every=every, warn_steps=None)
wall = time.perf_counter() - t0
print(json.dumps({"steps": steps, "record_every": every, "records": int(res.times.shape[0]),
                  "rss_after_setup_mib": base, "peak_rss_mib": rss(), "wall_s": wall}))
"""


def main(argv=None):
    from otmjax.cli import MAX_RECORDS

    p = parser(__doc__)
    p.add_argument("--steps", type=int, nargs="*", default=[10**5, 10**6])
    args = p.parse_args(argv)
    rows = []
    for steps in args.steps:
        for every in sorted({1, max(1, -(-steps // MAX_RECORDS)), 100}):
            out = subprocess.run([sys.executable, "-c", CASE, str(steps), str(every)], capture_output=True,
                                 text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            row["growth_mib"] = row["peak_rss_mib"] - row["rss_after_setup_mib"]
            rows.append(row)
            print(f"{steps:>9,} steps  record_every {every:>4}  {row['records']:>9,} records  "
                  f"peak RSS {row['peak_rss_mib']:7.1f} MiB  growth {row['growth_mib']:6.1f} MiB  "
                  f"{row['wall_s']:6.1f} s", flush=True)
    write_results("memory", {"machine": {"x64": True}, "rows": rows})  # x64: the children's (CASE)


if __name__ == "__main__":
    main()
