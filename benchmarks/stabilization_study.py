"""Stabilizations judged in the field against refined references (issue 18), and the modes they leave.

- **column** (the paper's §5.1, graded 0.5/0.25 m): pw *at the material points* of each strategy's run
  against the unstabilized leapfrog refined to h/4 (to 0.5 s) and h/2 (to 2 s), read at the same
  positions through the refined run's LME field: max and rms error at 0.05, 0.5 and 2 s.
- **vertical cut** (§5.3, 12 × 12 cells, 2 × 2 points per cell, Δt = 1 ms, to 5 s): field roughness
  (mean |pw_P − mean of its 4 nearest points|, at the current positions) and the rms / max difference from
  the same strategy at h/2 (24 × 24, Δt = 0.5 ms), read at each point from the 4 nearest refined points:
  whether the field converges.
- **modes**: the least damped eigenmodes of the linearized step (``stability.modes``) of a permeable
  column (k = 0.05 m/s, Kw = 1e9 Pa) at h and h/2: the slow-decaying skeleton modes' frequency ∝ 1/h.

    python -m benchmarks.stabilization_study   # ~12 min on 2 cores -> results/stabilization_study.json
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.harness import parser, stopwatch, write_results

COLUMN_STRATEGIES = ("none", "adaptive", "local", "projection", "stable-pairing")
CUT_STRATEGIES = ("none", "adaptive", "local")


def _column_field(level, t_end, times):
    """(scene, params, {t: nodal pw}) of the unstabilized leapfrog on the column refined 2**level times."""
    import otmjax
    from otmjax import scenes

    f = 2**level
    scene, params = scenes.consolidation(spacing=((9.0, 0.5 / f), (1.0, 0.25 / f)), snapshot_times=times, t_end=t_end)
    res = otmjax.simulate(scene, params, t_end=t_end, stabilization="none", chunk=2000)
    return scene, params, {round(s["t"], 2): np.asarray(s["nodes_pw"]) for s in res.snapshots}


def _read(scene, params, nodal, positions):
    from otmjax.stabilization import NONE
    from otmjax.step import build_model, field_weights

    N, nbr = field_weights(scene, params, build_model(scene, params, NONE).grid, positions)
    N, nbr = np.asarray(N), np.asarray(nbr)
    return {t: (N * pw[nbr]).sum(1) for t, pw in nodal.items()}


def column():
    import otmjax
    from otmjax import scenes

    rows = []
    coarse, params = scenes.consolidation(snapshot_times=(0.05, 0.5, 2.0), t_end=2.0)
    points = np.asarray(coarse.points)
    refs = {}
    for level, t_end, times in ((2, 0.5, (0.05, 0.5)), (1, 2.0, (2.0,))):
        clock = stopwatch()
        sc, p, nodal = _column_field(level, t_end, times)
        refs.update({t: (f"h/{2**level}", v) for t, v in _read(sc, p, nodal, points).items()})
        print(f"reference h/{2**level} to {t_end} s: {clock():.0f} s", flush=True)
    for name in COLUMN_STRATEGIES:
        res = otmjax.simulate(coarse, params, stabilization=name, chunk=2000)
        row = {"strategy": name}
        for snap in res.snapshots:
            t = round(snap["t"], 2)
            label, ref = refs[t]
            e = np.asarray(snap["points_pw"]) - ref
            row[f"t={t:g}"] = {"reference": label, "max": float(np.abs(e).max()), "rms": float(np.sqrt(np.mean(e**2)))}
        rows.append(row)
        print(row, flush=True)
    return rows


def _roughness(points, values, k=4):
    d2 = ((points[:, None] - points[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    near = np.argsort(d2, axis=1)[:, :k]
    return float(np.mean(np.abs(values - values[near].mean(1))))


def _sample(ref_x, ref_v, x, k=4):
    d2 = ((x[:, None] - ref_x[None]) ** 2).sum(-1)
    near = np.argsort(d2, axis=1)[:, :k]
    w = 1 / (np.take_along_axis(d2, near, 1) + 1e-12)
    return (w * ref_v[near]).sum(1) / w.sum(1)


def cut(t_end=5.0):
    import otmjax
    from otmjax.scenes.vertical_cut import cut as cut_scene

    rows = []
    for name in CUT_STRATEGIES:
        snaps = {}
        for cells in (12, 24):
            scene, params = cut_scene(cells=cells, snapshot_times=(1.0, 2.0, 5.0), t_end=t_end)
            clock = stopwatch()
            res = otmjax.simulate(scene, params, t_end=t_end, dt=1e-3 * 12 / cells, stabilization=name, chunk=500)
            snaps[cells] = (res.snapshots, clock())
        row = {"strategy": name, "wall_s": {c: w for c, (_, w) in snaps.items()}}
        for coarse, fine in zip(*(snaps[c][0] for c in (12, 24))):
            x, pw = np.asarray(coarse["points_x"]), np.asarray(coarse["points_pw"])
            e = pw - _sample(np.asarray(fine["points_x"]), np.asarray(fine["points_pw"]), x)
            row[f"t={coarse['t']:g}"] = {
                "roughness_kpa": _roughness(x, pw) / 1e3, "roughness_h2_kpa": _roughness(
                    np.asarray(fine["points_x"]), np.asarray(fine["points_pw"])) / 1e3,
                "max_pw_kpa": float(pw.max() / 1e3), "vs_h2_rms_kpa": float(np.sqrt(np.mean(e**2)) / 1e3),
                "vs_h2_max_kpa": float(np.abs(e).max() / 1e3)}
        rows.append(row)
        print(row, flush=True)
    return rows


def modes():
    import otmjax
    from otmjax import scenes
    from otmjax.damping import Rayleigh
    from otmjax.stability import modes as find_modes
    from otmjax.stability import simulate_time_step

    # stiffness-proportional damping with ξ = 5 % at the h = 0.25 m grid modes' 46.8 Hz (ξ ∝ f: 0.13 % at
    # the column's first dry mode, 1.25 Hz)
    damped = otmjax.Leapfrog(damping=Rayleigh(stiffness=2 * 0.05 / (2 * np.pi * 46.8)))
    rows, shapes = [], []
    for h, integrator in ((0.25, "leapfrog"), (0.125, "leapfrog"), (0.25, damped)):
        p = otmjax.Params(k=0.05, Kw=1e9)
        height = 10 * h
        scene = scenes.column(p, height=height, width=2 * h, spacing=h, name="permeable", probe_depths=())
        found = find_modes(scene, p, count=5000, dt=simulate_time_step(scene, p), integrator=integrator)
        x = np.asarray(scene.nodes)
        layers = [np.isclose(x[:, 1], y) for y in np.unique(x[:, 1])]

        def one_d(m, layers=layers):  # u_y the same across the width, u_x ~ 0: what a uniform load excites
            top = max(np.abs(m.u[:, 1]).max(), 1e-300)
            return (max(np.ptp(m.u[sel, 1]) for sel in layers) < 0.05 * top and np.abs(m.u[:, 0]).max() < 0.05 * top)

        slow = sorted((m for m in found if one_d(m) and m.frequency > 1), key=lambda m: m.decay_rate)[:3]
        centre = np.isclose(x[:, 0], 0.0)
        shapes.append((f"h = {h} m" + ("" if integrator == "leapfrog" else ", β_K: ξ = 5 % at 46.8 Hz"),
                       height - x[centre, 1], [(m.frequency, m.decay_rate, m.u[centre, 1]) for m in slow]))
        label = "none" if integrator == "leapfrog" else integrator.damping.describe()
        rows.append({"h": h, "height": height, "damping": label, "least_damped_1d": [
            {"frequency_hz": m.frequency, "decay_per_s": m.decay_rate, "depth_of_centre": height - float(m.centre[1]),
             "pw_share": m.pw_share, "kind": m.kind} for m in slow]})
        print(rows[-1], flush=True)
    _modes_figure(shapes)
    return rows


def _modes_figure(shapes):
    from otmjax.plotting import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, len(shapes), figsize=(5.5 * len(shapes), 4.5), sharey=False)
    for ax, (title, depth, modes_h) in zip(axes, shapes):
        order = np.argsort(depth)
        for f, decay, uy in modes_h:
            ax.plot(uy[order] / np.abs(uy).max(), depth[order], marker=".", label=f"{f:.1f} Hz, e-fold {1 / decay:.2g} s")
        ax.invert_yaxis()
        ax.set(xlabel="u_y (normalized)", ylabel="depth [m]", title=f"least damped modes, {title}")
        ax.legend(fontsize=8)
    fig.suptitle("Permeable column (k = 0.05 m/s, Kw = 1e9 Pa): the slow-decaying modes are grid modes (f ∝ 1/h)")
    fig.tight_layout()
    out = Path(__file__).parent / "figures" / "modes_permeable.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--only", choices=("column", "cut", "modes"), default=None)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    out = {}
    for part in ("column", "cut", "modes"):
        if args.only in (None, part):
            out[part] = globals()[part]()
    write_results("stabilization_study" + (f"_{args.only}" if args.only else ""), out)


if __name__ == "__main__":
    main()
