"""The paper's consolidation column (§5.1) for every integrator × stabilization, and a τ0 sweep per CFL.

    python -m benchmarks.column_study combos      # the README table
    python -m benchmarks.column_study tau0        # stable-τ0 window per CFL (spectral radius) + accuracy
    python -m benchmarks.column_study terzaghi    # D.1 Terzaghi set at T_v ≈ 0.3 (relative L2 error)
    python -m benchmarks.column_study adaptive    # the adaptive weight's q0, CFL and re-map cadence
    python -m benchmarks.column_study speed       # wall time of the paper's column to 7.5 s, with its bars

Writes benchmarks/results/column_<mode>.json and a PNG beside it; prints a markdown table.
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import otmjax
from benchmarks.harness import RESULTS, load_average, parser, stopwatch, write_results
from otmjax import scenes
from otmjax.plotting import depth_profile, field_profile

SNAPS = (0.05, 0.5, 2.0, 7.5)


def run_column(integrator, stabilization, tau0, cfl, t_end=7.5, **overrides):
    scene, params = scenes.get("consolidation", tau0=tau0, **overrides)
    clock = stopwatch()  # one run, compile included
    res = otmjax.simulate(scene, params, t_end=t_end, integrator=integrator, stabilization=stabilization,
                          dt_factor=cfl, snapshot_times=SNAPS, chunk=5000)
    wall = clock()
    row = {"integrator": integrator, "stabilization": stabilization, "tau0": tau0, "cfl": cfl,
           "wall_s": wall, "n_steps": res.info["n_steps"], "diverged_at": res.info["diverged_at"],
           "report": res.info["report"], "snapshots": [scenes.profile_metrics(scene, params, s) for s in res.snapshots]}
    # the pw field at the centre-line nodes' depths (what probes read), not the nodal LME coefficients
    profiles = [field_profile(scene, params, s, depth_profile(scene, s)[0]) for s in res.snapshots]
    row["profiles"] = [[depth.tolist(), pw.tolist()] for depth, pw in profiles]
    return row


def _fmt(row):
    by_t = {round(s["t"], 3): s for s in row["snapshots"]}
    cells = []
    for t in SNAPS:
        s = by_t.get(round(t, 3))
        cells.append("diverged" if s is None or not np.isfinite(s["max_over_load"]) else f"{s['max_over_load']:.3f} / {s['min_pw']:.3g} / {s['oscillation']:.3g}")
    last = by_t.get(7.5)
    extra = "—" if last is None else f"{last['err_below_1m']:.2f} / {last['err_below_2m']:.2f} / {last['pw_0.25m']:.1f} ({last['terzaghi_0.25m']:.1f})"
    div = row["diverged_at"]
    status = f"diverged at t = {div['t']:.3g} s" if div else "completed"
    return (f"| {row['integrator']} | {row['stabilization']} | {row['tau0']:g} | {row['cfl']:g} | "
            + " | ".join(cells) + f" | {extra} | {status} |")


HEADER = ("| integrator | stabilization | τ0 | CFL | t = 0.05 s | t = 0.5 s | t = 2 s | t = 7.5 s | "
          "err > 1 m / > 2 m / pw(0.25 m) (Terzaghi) at 7.5 s [Pa] | run |\n|---|---|---|---|---|---|---|---|---|---|")


def combos(tau0=0.5, cfl=0.8):
    rows = []
    for integ in ("leapfrog", "predictor-corrector"):
        for stab in ("none", "adaptive", "projection", "stable-pairing", "dme"):
            rows.append(run_column(integ, stab, tau0, cfl))
            print(_fmt(rows[-1]), flush=True)
    return rows


def tau0_sweep():
    from otmjax.stability import spectral_radius

    small = scenes.column(otmjax.Params(k=1e-12), height=3.0, width=0.5, spacing=((2.0, 0.5), (1.0, 0.25)),
                          name="spectral", probe_depths=())
    window = []
    for cfl in (0.2, 0.4, 0.8, 0.95):
        for tau0 in (0.125, 0.25, 0.5, 1.0, 2.0):
            rho = spectral_radius(small, otmjax.Params(k=1e-12, tau0=tau0), integrator="leapfrog",
                                  stabilization="projection", cfl=cfl)
            window.append({"cfl": cfl, "tau0": tau0, "rho": rho})
            print(f"spectral radius leapfrog+projection cfl={cfl} tau0={tau0}: {rho:.8f}", flush=True)
    rows = []
    for cfl, tau0 in ((0.8, 0.125), (0.8, 0.25), (0.8, 0.5), (0.4, 0.5), (0.4, 1.0)):
        if min(w["rho"] for w in window if w["cfl"] == cfl and w["tau0"] == tau0) > 1 + 1e-9:
            continue
        rows.append(run_column("leapfrog", "projection", tau0, cfl))
        print(_fmt(rows[-1]), flush=True)
    return {"window": window, "runs": rows}


def terzaghi():
    rows = []
    for integ, stab in (("leapfrog", "adaptive"), ("leapfrog", "projection"), ("leapfrog", "none")):
        scene, params = scenes.get("terzaghi")
        res = otmjax.simulate(scene, params, integrator=integ, stabilization=stab, chunk=5000)
        depth, pw = depth_profile(scene, res.snapshots[-1])
        ref = scenes.terzaghi_reference(scene, params, depth, res.snapshots[-1]["t"])
        err = float(np.linalg.norm(pw - ref) / np.linalg.norm(ref))
        rows.append({"integrator": integ, "stabilization": stab, "t": res.snapshots[-1]["t"], "rel_l2": err,
                     "wall_s": res.info["wall_time_s"], "n_steps": res.info["n_steps"]})
        print(rows[-1], flush=True)
    return rows


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SNAPS), figsize=(14, 5), sharey=True)
    scene, params = scenes.get("consolidation")
    for ax, t in zip(axes, SNAPS):
        z = np.linspace(0, 4, 300)
        ax.plot(scenes.terzaghi_reference(scene, params, z, t), z, "k--", lw=1, label="Terzaghi")
        for row in rows:
            for s, prof in zip(row["snapshots"], row["profiles"]):
                if abs(s["t"] - t) < 1e-3:
                    ax.plot(prof[1], prof[0], ".-", ms=3, lw=0.8,
                            label=f"{row['integrator'][:4]} {row['stabilization']} τ0={row['tau0']:g} cfl={row['cfl']:g}")
        ax.set_ylim(4, 0)
        ax.set_title(f"t = {t} s")
        ax.set_xlabel("pw [Pa]")
    axes[0].set_ylabel("depth [m]")
    axes[-1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def adaptive_sweep():
    """The adaptive stabilization's knobs on the paper's column: q0 (CFL 0.8), CFL, LME re-map cadence."""
    from otmjax.stabilization import ADAPTIVE, Stabilization

    rows = []
    for q0, cfl, remap in ((0.003, 0.8, 1), (0.01, 0.8, 1), (0.03, 0.8, 1), (0.01, 0.5, 1), (0.01, 0.8, 10)):
        stab = Stabilization("adaptive", ADAPTIVE.lap_sign, ADAPTIVE.acc_sign, ADAPTIVE.projection, sensor_q0=q0)
        row = run_column("leapfrog", stab, 0.5, cfl, remap_every=remap)
        row.update(stabilization=f"adaptive q0={q0:g} remap={remap}", q0=q0, remap_every=remap)
        print(_fmt(row), f"{row['wall_s']:.0f} s", flush=True)
        rows.append(row)
    return rows


def speed(repeats=3):
    """Wall time of the default run of the paper's column to 7.5 s: a warm-up (compile), then the median of
    ``repeats`` runs, with the issue's accuracy bars evaluated on each run."""
    scene, params = scenes.get("consolidation")
    walls = []
    for k in range(repeats + 1):  # each run's metrics are printed, so timed one by one
        clock = stopwatch()
        res = otmjax.simulate(scene, params, chunk=20000)
        walls.append(clock())
        m = scenes.profile_metrics(scene, params, res.snapshots[-1])
        print(f"run {k}: {walls[-1]:.2f} s ({res.info['n_steps']} steps), max/load {m['max_over_load']:.4f}, "
              f"err > 1 m {m['err_below_1m']:.3f} Pa", flush=True)
    first, warm = walls[0], walls[1:]  # the first run compiles
    return {"n_steps": res.info["n_steps"], "first_run_s": first, "wall_s": warm,
            "median_wall_s": float(np.median(warm)), "us_per_step": 1e6 * float(np.median(warm)) / res.info["n_steps"],
            "metrics_7_5s": m, "remap_every": scene.remap_every, "neighbor_every": scene.neighbor_every,
            "stabilization": res.info["stabilization"], "integrator": res.info["integrator"]}


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("mode", nargs="?", default="combos",
                    choices=("combos", "tau0", "terzaghi", "speed", "adaptive"))
    mode = ap.parse_args(argv).mode
    RESULTS.mkdir(exist_ok=True)
    result = {"load_average": load_average()[0]}  # before the runs
    if mode == "combos":
        print(HEADER)
        result["rows"] = combos()
        plot([r for r in result["rows"] if not r["diverged_at"]], RESULTS / "column_combos.png")
    elif mode == "tau0":
        result.update(tau0_sweep())
        plot(result["runs"], RESULTS / "column_tau0.png")
    elif mode == "terzaghi":
        result["rows"] = terzaghi()
    elif mode == "speed":
        result.update(speed())
    elif mode == "adaptive":
        print(HEADER)
        result["rows"] = adaptive_sweep()
    write_results(f"column_{mode}", result)


if __name__ == "__main__":
    main()
