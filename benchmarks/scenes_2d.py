"""The paper's 2-D scenes at full length: strip footing (§5.2), Breuer/Markert pulse (B.3), vertical cut (§5.3).

    python -m benchmarks.scenes_2d footing   # pw along depth under the footing edge at 0.1 s, every integrator ×
                                             # stabilization, a τ0 sweep; pw histories at A and B
    python -m benchmarks.scenes_2d pulse     # pw at B against the fast-wave arrival r/Vc, both readings of [Q26]
    python -m benchmarks.scenes_2d cut       # stabilized and unstabilized cut to 10 s at Δt = 1 ms: εᵖ maps, reaction

Writes benchmarks/figures/<scene>_*.png and benchmarks/results/scenes_2d_<mode>.json; run one mode at a time.
"""

from __future__ import annotations

from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import otmjax
from benchmarks.harness import load_average, parser, stopwatch, write_results
from otmjax import scenes
from otmjax.analytic import oscillation_measure
from otmjax.plotting import depth_profile, draw_points, pyplot
from otmjax.scenes.wave_pulse import fast_wave_arrival

FIGURES = Path(__file__).parent / "figures"
SHORT = {"leapfrog": "LF", "predictor-corrector": "PC"}


def _label(info, tau0=None):
    text = f"{SHORT[info['integrator']]} {info['stabilization']}"
    if tau0 is not None and info["stabilization"] != "none":
        text += f" τ0={tau0:g}"
    if info["diverged_at"] is not None:
        text += f" (diverged at t = {info['diverged_at']['t'] * 1e3:.3g} ms)"
    return text


def _summary(res, wall):
    info = res.info
    return {"integrator": info["integrator"], "stabilization": info["stabilization"], "dt": info["dt"],
            "n_steps": info["n_steps"], "steps_run": info["steps_run"], "wall_s": wall,
            "diverged_at": info["diverged_at"], "report": info["report"]}


def _run(scene, params, **kw):
    clock = stopwatch()  # one run, compile included
    res = otmjax.simulate(scene, params, chunk=kw.pop("chunk", 1000), **kw)
    return res, clock()


# ---------------------------------------------------------------------------------------------- footing

FOOTING_RUNS = [  # (integrator, stabilization, τ0): every combination, and a τ0 sweep of the default
    ("leapfrog", "none", 0.0),
    *(("leapfrog", "projection", tau0) for tau0 in (0.1, 0.25, 0.5, 1.0)),
    ("leapfrog", "stable-pairing", 0.5),
    ("predictor-corrector", "none", 0.0),
    ("predictor-corrector", "dme", 0.5),
    ("predictor-corrector", "projection", 0.25),
    ("predictor-corrector", "stable-pairing", 0.25),
    ("predictor-corrector", "stable-pairing", 0.5),
]
PROFILE_T = 0.1  # s, the paper's snapshot (peak of the load)
SHOWN = [("leapfrog", "none", 0.0), ("leapfrog", "projection", 0.25), ("leapfrog", "projection", 0.1),
         ("leapfrog", "projection", 0.5), ("predictor-corrector", "none", 0.0),
         ("predictor-corrector", "stable-pairing", 0.5)]


def _at(res, t):
    """The snapshot of ``res`` at time t, or None (diverged before)."""
    for snap in res.snapshots:
        if abs(snap["t"] - t) < 1e-9 and np.all(np.isfinite(snap["nodes_pw"])):
            return snap
    return None


def footing():
    rows, runs = [], {}
    for integ, stab, tau0 in FOOTING_RUNS:
        scene, params = scenes.get("strip-footing", tau0=tau0)
        res, wall = _run(scene, params, integrator=integ, stabilization=stab)
        row = _summary(res, wall) | {"tau0": tau0}
        snap = _at(res, PROFILE_T)
        if snap is not None:
            depth, pw = depth_profile(scene, snap)
            load = float(params.load) * float(scene.load_history(snap["t"]))
            row |= {"t": snap["t"], "oscillation": oscillation_measure(depth, pw, load), "pw_max": float(pw.max()),
                    "pw_min": float(pw.min()), "J_min": float(snap["points_J"].min()),
                    "pw_A_max": float(np.max(res.probes["A"]["pw"])), "pw_B_max": float(np.max(res.probes["B"]["pw"])),
                    "profile": [depth.tolist(), pw.tolist()]}
        rows.append(row)
        runs[(integ, stab, tau0)] = res
        print({k: v for k, v in row.items() if k != "profile"}, flush=True)
    scene, params = scenes.get("strip-footing")
    _footing_figures(scene, params, runs)
    return {"rows": rows}


def _footing_figures(scene, params, runs):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 6.5))
    for key, style in zip(SHOWN, ("o-", "s-", "^:", "v:", "x", "d--")):
        res = runs[key]
        snap = _at(res, PROFILE_T)
        if snap is None:
            ax.plot([], [], style, label=_label(res.info, key[2]))
            continue
        depth, pw = depth_profile(scene, snap)
        osc = oscillation_measure(depth, pw, float(params.load) * float(scene.load_history(snap["t"])))
        ax.plot(pw / 1e6, depth, style, ms=3.5, lw=1, label=f"{_label(res.info, key[2])}: osc = {osc:.2g}")
    ax.set_ylim(scene.nodes[:, 1].max(), 0)
    ax.set_xlabel("pw [MPa]")
    ax.set_ylabel("depth below the footing edge [m]")
    ax.set_title(f"strip footing: pw under the edge (x = {scene.profile_x:g} m) at t = {PROFILE_T:g} s", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIGURES / "footing_profile.png", dpi=130)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, probe in zip(axes, ("A", "B")):
        for key, style in zip([SHOWN[0], SHOWN[1], SHOWN[5]], ("-", "-", "--")):
            res = runs[key]
            ax.plot(np.asarray(res.times), np.asarray(res.probes[probe]["pw"]) / 1e6, style, lw=1,
                    label=_label(res.info, key[2]))
        ax.plot(np.asarray(runs[SHOWN[1]].times), float(params.load) / 1e6 * np.asarray(
            scene.load_history(runs[SHOWN[1]].times)), "k:", lw=0.8, label="footing pressure")
        pos = dict(scene.probes)[probe]
        ax.set_title(f"probe {probe} at ({pos[0]:g}, {pos[1]:g}) m: depth {scene.nodes[:, 1].max() - pos[1]:g} m")
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("pw [MPa]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURES / "footing_histories.png", dpi=130)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 7.5))
    for ax, key in zip(axes, SHOWN[:2]):
        res = runs[key]
        draw_points(ax, _at(res, PROFILE_T), "nodes_pw", spacing=scene.h_min)
        ax.set_title(f"{_label(res.info, key[2])}: nodal pw at t = {PROFILE_T:g} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIGURES / "footing_fields.png", dpi=130)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- pulse

def pulse():
    rows, runs = [], []
    for side, stab in (("right", "projection"), ("right", "none"), ("left", "projection")):
        scene, params = scenes.get("wave-pulse", symmetry_side=side)
        res, wall = _run(scene, params, stabilization=stab)
        t = np.asarray(res.times)
        pw_b = np.asarray(res.probes["B"]["pw"])
        uy_a = np.asarray(res.probes["A"]["u"])[:, 1]
        expected = fast_wave_arrival(scene, params, dict(scene.probes)["B"])
        peak = float(np.max(np.abs(pw_b)))
        onset = float(t[np.argmax(np.abs(pw_b) > 0.01 * peak)])  # first time |pw_B| exceeds 1 % of its peak
        row = _summary(res, wall) | {
            "symmetry_side": side, "arrival_expected_s": expected, "arrival_measured_s": onset,
            "pw_B_peak": float(pw_b[np.argmax(np.abs(pw_b))]), "t_pw_B_peak": float(t[np.argmax(np.abs(pw_b))]),
            "uy_A_peak": float(uy_a[np.argmax(np.abs(uy_a))]), "t_uy_A_peak": float(t[np.argmax(np.abs(uy_a))]),
            "pw_B_max": float(pw_b.max()), "pw_B_min": float(pw_b.min()),
        }
        rows.append(row)
        runs.append((scene, params, res, row))
        print(row, flush=True)
    _pulse_figures(runs)
    return {"rows": rows}


def _pulse_figures(runs):
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    for (scene, params, res, row), colour in zip(runs, ("C0", "C1", "C2")):
        t = np.asarray(res.times) * 1e3
        label = f"{row['stabilization']}, load at the {row['symmetry_side']} side"
        for ax in axes[:2]:
            ax.plot(t, np.asarray(res.probes["B"]["pw"]) / 1e3, color=colour, lw=1, label=label)
            ax.axvline(row["arrival_expected_s"] * 1e3, color=colour, ls=":", lw=1)
        axes[2].plot(t, np.asarray(res.probes["A"]["u"])[:, 1] * 1e3, color=colour, lw=1, label=label)
    axes[0].set_xlim(0, 10)
    axes[0].set_title("pw at B = (8, 8) m, first 10 ms (dotted: r/Vc)")
    axes[1].set_title("pw at B = (8, 8) m")
    axes[2].set_title("vertical displacement at A = (5, 10) m")
    for ax in axes[:2]:
        ax.set_ylabel("pw [kPa]")
    axes[2].set_ylabel("u_y [mm]")
    for ax in axes:
        ax.set_xlabel("t [ms]")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIGURES / "pulse_histories.png", dpi=130)
    plt.close(fig)

    scene, _, res, _ = runs[0]
    fig, axes = plt.subplots(1, len(res.snapshots), figsize=(4.6 * len(res.snapshots), 4))
    spacing = float(np.sqrt(np.median(scene.volumes)))
    for ax, snap in zip(axes, res.snapshots):
        lim = float(np.max(np.abs(snap["points_pw"])))
        draw_points(ax, snap, "points_pw", spacing=spacing, cmap="RdBu_r", vmin=-lim, vmax=lim)
        for name, pos in scene.probes:
            ax.plot(*pos, "k+", ms=8)
            ax.annotate(name, pos, xytext=(3, -10), textcoords="offset points")
        ax.set_title(f"pw at t = {snap['t'] * 1e3:.3g} ms")
    fig.tight_layout()
    fig.savefig(FIGURES / "pulse_fields.png", dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- cut

def run_with_reactions(scene, params, *, t_end, segment, stabilization, dt, integrator="leapfrog"):
    """Run to ``t_end`` recording the strip's reaction every ``segment`` seconds (``SaveAt(fn=...)``: before,
    the run was cut into ``segment``-long continuations to compute it at each end) and a snapshot there."""
    every = round(segment / dt)
    ends = tuple(k * segment for k in range(1, round(t_end / segment) + 1))
    save = otmjax.SaveAt(times=tuple(sorted(set(scene.snapshot_times) | set(ends))), every=every,
                         fn=otmjax.reaction_force)
    clock = stopwatch()  # one run, compile included
    res = otmjax.simulate(scene, params, t_end=t_end, dt=dt, integrator=integrator, stabilization=stabilization,
                          chunk=500, saveat=save)
    times, force = np.asarray(res.times), np.asarray(res.saved)
    on_cadence = np.isclose(times / segment, np.round(times / segment), rtol=0, atol=0.25 * dt / segment)
    reactions = np.column_stack([times, force])[on_cadence]  # a diverged run's last record is off the cadence
    for row in reactions:
        print(f"  t = {row[0]:.3f} s, reaction = {row[1:].tolist()} N/m", flush=True)
    return times, res.probes, res.snapshots, reactions, res.info, clock()


CUT_RUNS = (("leapfrog", "projection"), ("leapfrog", "none"), ("predictor-corrector", "none"),
            ("predictor-corrector", "stable-pairing"))


def cut(t_end=10.0, segment=1.0):
    rows, runs = [], []
    for integ, stab in CUT_RUNS:
        scene, params = scenes.get("vertical-cut")
        times, _, snapshots, reactions, info, wall = run_with_reactions(
            scene, params, t_end=t_end, segment=segment, stabilization=stab, dt=1e-3, integrator=integ)
        good = [s for s in snapshots if np.all(np.isfinite(s["nodes_pw"]))]
        row = {"integrator": integ, "stabilization": stab, "tau0": float(params.tau0), "dt": info["dt"],
               "t_reached": float(times[-1]) if info["diverged_at"] is None else info["diverged_at"]["t"],
               "wall_s": wall, "diverged_at": info["diverged_at"],
               "report": info["report"], "reaction_t_fx_fy": reactions.tolist()}
        if good:
            last = good[-1]
            eps = np.asarray(last["points_eps_p"])
            # plastic points away from the strip's mechanism (initially right of x = 6 m): spurious zones
            far = scene.points[:, 0] > 6.0
            row |= {"t_last_finite": last["t"], "eps_p_max": float(eps.max()),
                    "points_yielded": int(np.sum(eps > 0.01)), "points_yielded_far": int(np.sum(eps[far] > 0.01)),
                    "pw_max": float(np.max(last["nodes_pw"])), "pw_min": float(np.min(last["nodes_pw"])),
                    "J_min": float(np.min(last["points_J"]))}
        rows.append(row)
        runs.append((scene, params, good, reactions, row))
        print({k: v for k, v in row.items() if k != "reaction_t_fx_fy"}, flush=True)
    _cut_figures(runs)
    return {"rows": rows}


def _cut_figures(runs):
    plt = pyplot()
    times = (1.0, 2.0, 5.0, 10.0)
    mapped = [run for run in runs if run[2]]  # runs with a finite snapshot to draw
    fig, axes = plt.subplots(len(mapped), len(times) + 1, figsize=(4.4 * (len(times) + 1), 4 * len(mapped)),
                             squeeze=False)
    for row_axes, (scene, _, snapshots, _, row) in zip(axes, mapped):
        spacing = float(np.sqrt(np.median(scene.volumes)))
        by_t = {round(s["t"], 6): s for s in snapshots}
        name = f"{SHORT[row['integrator']]} {row['stabilization']}"
        for ax, t in zip(row_axes, times):
            if t in by_t:
                draw_points(ax, by_t[t], "points_eps_p", spacing=spacing, vmin=0)
                ax.set_title(f"{name}: εᵖ at t = {t:g} s (settlement {t / 10:g} m)", fontsize=9)
            else:
                ax.set_axis_off()
                ax.set_title(f"{name}: no state at t = {t:g} s\n{_diverged(row)}", fontsize=9)
        last = by_t[max(by_t)]
        draw_points(row_axes[-1], last, "nodes_pw", spacing=scene.h_min)
        row_axes[-1].set_title(f"{name}: nodal pw at t = {last['t']:.3g} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIGURES / "cut_eps_p.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for scene, params, _, reactions, row in runs:
        if len(reactions):
            settlement = float(params.load) * np.asarray(scene.load_history(reactions[:, 0]))
            ax.plot(settlement, reactions[:, 2] / 1e3, "o-", ms=3,
                    label=f"{SHORT[row['integrator']]} {row['stabilization']}")
    ax.set_xlabel("strip settlement [m]")
    ax.set_ylabel("vertical reaction on the strip [kN/m]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURES / "cut_reaction.png", dpi=130)
    plt.close(fig)


def _diverged(row):
    div = row["diverged_at"]
    return "" if div is None else f"diverged at step {div['step']}, t = {div['t']:.4g} s"


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("mode", nargs="?", default="footing", choices=("footing", "pulse", "cut"))
    mode = ap.parse_args(argv).mode
    FIGURES.mkdir(exist_ok=True)
    clock = stopwatch()
    result = {"load_average_start": load_average()[0]}  # machine()'s load average is the one at the end
    result |= {"footing": footing, "pulse": pulse, "cut": cut}[mode]()
    result["total_wall_s"] = clock()
    write_results(f"scenes_2d_{mode}", result)


if __name__ == "__main__":
    main()
