"""Stabilizations judged in the field against refined references (issue 18), and the modes they leave.

- **column** (the paper's §5.1, graded 0.5/0.25 m): pw *at the material points* of each strategy's run
  against the unstabilized leapfrog refined to h/4 (to 0.5 s) and h/2 (to 2 s), read at the same
  positions through the refined run's LME field: max and rms error at 0.05, 0.5 and 2 s.
- **combos** (``combos``): the integrator × stabilization pairings of the README's table (leapfrog and
  predictor–corrector) on the same column to 7.5 s, judged as ``column`` at 0.05, 0.5 and 2 s and against
  Terzaghi at the points at 7.5 s (below 1 m, in the top metre, the field's largest value).
- **column at the probes** (``column_probes``): the same errors at the centre line's node depths, where
  probes read the field, each run read from its points (as probes read it) and through its LME
  coefficients (the equal-order mode is zero at the points, not between them), against the h/4 run's points.
- **footing readings** (``footing_readings``): its probes read as the field and from the points, none and
  adaptive, on the box layout and on a triangle mesh of it.
- **column at 7.5 s** (``column75``): the unstabilized field (what ``auto`` runs) at h and h/2 against Terzaghi.
- **strip footing at the probes** (``footing``, §5.2 at 0.1 s): each strategy's field at h (and the
  unstabilized h/2, and the h/4 runs themselves), read as a probe reads it (the run's LME field) at the h
  run's points, at the probes A and B, along the edge line (every 0.05 m of depth: the plotted profile)
  and at 2,000 random positions, against two references: the unstabilized and the adaptive h/4 runs
  (12,800 points) read at their own points (where the equal-order mode is zero) and carried to each
  position from the 4 nearest.
- **Terzaghi D.1** (``terzaghi``): relative L2 of the field against the analytic solution.
- **wave** (``wave``): a wave-dominated column with a drained, harmonically loaded top against its h/4, the
  probes reading the field (Σ N_a pw_a) and reading the points (``Scene.probe_reading``).
- **vertical cut** (§5.3, 12 × 12 cells, 2 × 2 points per cell, Δt = 1 ms, to 10 s): field roughness
  (mean |pw_P − mean of its 4 nearest points|, at the current positions) and the rms / max difference from
  the same strategy at h/2 (24 × 24, Δt = 0.5 ms), read at each point from the 4 nearest refined points:
  whether the field converges; the strip's vertical reaction at h and h/2 (mean over the 0.25 s before t).
- **cut_h4** (session 18, ~30 min): auto (``plastic``) on the cut at h/2 and h/4 (24 and 48 cells): roughness at
  each, the h/2 field against h/4's, the strip's reaction: whether the refinement converges.
- **cut_hardening** (session 20, ~28 min): the same at h, h/2 and h/4 to 5 s with hardening H = 0.5 MPa (above
  the Rudnicki-Rice bound of the non-associated cone): whether the cut converges once its band has a width
  (the reaction does at 5 s; the peak pw at the strip's edge, a corner singularity, does not).
- **cut_far** (session 21, ~30 min): both laws (H = 0 and 0.5 MPa) at h, h/2, h/4 to 5 s, the field's rms
  difference from the next refinement also away from the strip's two top corners (beyond 2 h), where pw is
  singular; the points' pw kept in results/stabilization_study_cut_far.npz.
- **infsup** (session 18): the layouts' numerical inf-sup test (``otmjax.infsup``): min λ of the whole layout
  (dense; box and triangle-mesh footings at h = 1, 0.5, 0.25 m, the columns, the vertical cut with 2 × 2 and
  1 point per cell at 12 and 24 cells), the patches' median / min λ, and what ``auto`` chooses.
- **modes**: the least damped eigenmodes of the linearized step (``stability.modes``) of a permeable
  column (k = 0.05 m/s, Kw = 1e9 Pa) at h and h/2: the slow-decaying skeleton modes' frequency ∝ 1/h.

    python -m benchmarks.stabilization_study   # ~100 min on 2 cores (cut_h4 ~25, cut_hardening ~28, combos ~10) -> results/stabilization_study.json
    python -m benchmarks.stabilization_study --only cut   # one part -> results/stabilization_study_cut.json
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np

from benchmarks.harness import RESULTS, parser, stopwatch, write_results
from otmjax.scenes.vertical_cut import cut_params, vertical_cut
from otmjax.stabilization import field_roughness

COLUMN_STRATEGIES = ("none", "adaptive", "local", "local-linear", "projection", "stable-pairing")
CUT_STRATEGIES = ("none", "auto", "adaptive")  # auto: "plastic" there (the local form, one region)
CUT_TIMES = (1.0, 2.0, 5.0, 10.0)
# the cut's square, strip width and ramp time, as vertical_cut builds them
CUT_SIZE, CUT_STRIP, CUT_RAMP = (inspect.signature(vertical_cut).parameters[name].default
                                 for name in ("size", "strip", "ramp"))


def _column_field(level, t_end, times):
    """(scene, params, {t: nodal pw}) of the unstabilized leapfrog on the column refined 2**level times."""
    import otmjax
    from otmjax import scenes

    f = 2**level
    scene, params = scenes.consolidation(spacing=((9.0, 0.5 / f), (1.0, 0.25 / f)), snapshot_times=times, t_end=t_end)
    res = otmjax.simulate(scene, params, t_end=t_end, stabilization="none", chunk=2000)
    return scene, params, {round(s["t"], 2): np.asarray(s["nodes_pw_coefficients"]) for s in res.snapshots}


def _read(scene, params, nodal, positions):
    from otmjax.stabilization import NONE
    from otmjax.step import build_model, field_weights

    N, nbr = field_weights(scene, params, build_model(scene, params, NONE).grid, positions)
    N, nbr = np.asarray(N), np.asarray(nbr)
    return {t: (N * pw[nbr]).sum(1) for t, pw in nodal.items()}


def _column_refs(points):
    """{t: (label, pw)}: the unstabilized leapfrog refined to h/4 (0.05, 0.5 s) and h/2 (2 s), read through
    its LME field at ``points``."""
    refs = {}
    for level, t_end, times in ((2, 0.5, (0.05, 0.5)), (1, 2.0, (2.0,))):
        clock = stopwatch()
        sc, p, nodal = _column_field(level, t_end, times)
        refs.update({t: (f"h/{2**level}", v) for t, v in _read(sc, p, nodal, points).items()})
        print(f"reference h/{2**level} to {t_end} s: {clock():.0f} s", flush=True)
    return refs


def _errors(e):
    return {"max": float(np.abs(e).max()), "rms": float(np.sqrt(np.mean(e**2)))}


def _judge(coarse, params, refs, integrator, name):
    """One pairing's run of the column ``coarse`` (its snapshots): pw at the points against ``refs`` (``_column_refs``)
    and, at 7.5 s, against Terzaghi at the points (below 1 m, the top metre, the field's largest value)."""
    import otmjax
    from otmjax import scenes

    depth = coarse.nodes[:, 1].max() - np.asarray(coarse.points)[:, 1]
    clock = stopwatch()
    res = otmjax.simulate(coarse, params, integrator=integrator, stabilization=name, chunk=2000)
    div = res.info["diverged_at"]
    row = {"integrator": integrator, "strategy": name, "ran": res.info["stabilization"], "wall_s": clock(),
           "run": f"diverged at t = {div['t']:.3g} s" if div else "completed"}
    for snap in res.snapshots:
        t, pw = round(snap["t"], 2), np.asarray(snap["points_pw"])
        if div or not np.all(np.isfinite(pw)):  # a diverged run is reported by its "run", not scored
            continue
        if t not in refs and t != 7.5:
            raise ValueError(f"a snapshot at t = {snap['t']} s has no reference")
        if t in refs:
            row[f"t={t:g}"] = {"reference": refs[t][0], **_errors(pw - refs[t][1])}
        elif t == 7.5:
            e = pw - scenes.terzaghi_reference(coarse, params, depth, snap["t"])
            row["t=7.5"] = {"reference": "Terzaghi", "max_below_1m": float(np.abs(e[depth >= 1.0]).max()),
                            "max_top_1m": float(np.abs(e[depth < 1.0]).max()), "field_max": float(pw.max())}
    print(row, flush=True)
    return row


def column():
    from otmjax import scenes

    coarse, params = scenes.consolidation(snapshot_times=(0.05, 0.5, 2.0), t_end=2.0)
    refs = _column_refs(np.asarray(coarse.points))
    return [_judge(coarse, params, refs, "leapfrog", name) for name in COLUMN_STRATEGIES]


COMBOS = ([("leapfrog", s) for s in ("none", "auto") + COLUMN_STRATEGIES[1:]]
          + [("predictor-corrector", s) for s in ("none", "auto", "adaptive", "projection", "stable-pairing")])


def combos():
    """The README's integrator × stabilization table in the field: each pairing's pw at the column's points
    against the refined unstabilized leapfrog (h/4 at 0.05 and 0.5 s, h/2 at 2 s; ``column``'s references),
    and at 7.5 s against Terzaghi at the points: the largest error below 1 m and in the top metre (the
    drained boundary layer) and the field's largest value at the points (load 100 Pa)."""
    from otmjax import scenes

    coarse, params = scenes.consolidation(snapshot_times=(0.05, 0.5, 2.0, 7.5), t_end=7.5)
    refs = _column_refs(np.asarray(coarse.points))
    return [_judge(coarse, params, refs, integrator, name) for integrator, name in COMBOS]


def column_probes():
    """The column's field error where probes read it, at the centre line's node depths (not at the points):
    none / auto / adaptive / local-linear against the unstabilized h/4 read at its own points (where its
    mode is zero; carried from the 4 nearest), at 0.05 and 0.5 s (max, rms [Pa]); each run read as the
    probes read it (from its points: ``step.point_field_weights``) and through its LME coefficients (how
    probes read before)."""
    import otmjax
    from otmjax import scenes
    from otmjax.step import point_field_weights

    coarse, params = scenes.consolidation(snapshot_times=(0.05, 0.5), t_end=0.5)
    nodes = np.asarray(coarse.nodes)
    line = np.isclose(nodes[:, 0], np.median(nodes[:, 0])) & (nodes[:, 1] < nodes[:, 1].max() - 1e-9)
    positions = nodes[line]  # below the drained top, where the field is 0 in every run
    sc, p = scenes.consolidation(spacing=((9.0, 0.125), (1.0, 0.0625)), snapshot_times=(0.05, 0.5), t_end=0.5)
    fine = otmjax.simulate(sc, p, t_end=0.5, stabilization="none", chunk=2000)
    ref = {round(s["t"], 2): _sample(np.asarray(sc.points), np.asarray(s["points_pw"]), positions) for s in fine.snapshots}
    W, idx = point_field_weights(coarse, positions)
    rows = []
    for name in ("none", "auto", "adaptive", "local-linear"):
        res = otmjax.simulate(coarse, params, stabilization=name, chunk=2000)
        row = {"strategy": name, "ran": res.info["stabilization"]}
        for snap in res.snapshots:
            t = round(snap["t"], 2)
            if t in ref:
                read = {"from the points": (W * np.asarray(snap["points_pw"])[idx]).sum(1),
                        "LME coefficients": _read(coarse, params, {0: np.asarray(snap["nodes_pw_coefficients"])}, positions)[0]}
                row[f"t={t:g}"] = {how: {"max": float(np.abs(v - ref[t]).max()), "rms": float(np.sqrt(np.mean((v - ref[t]) ** 2)))}
                                   for how, v in read.items()}
        rows.append(row)
        print(row, flush=True)
    return rows


FOOTING_STRATEGIES = ("none", "adaptive", "local", "projection")


def footing(t=0.1):
    import otmjax
    from otmjax import scenes

    def run(level, strategy):
        scene, params = scenes.get("strip-footing", spacing=0.25 / 2**level, snapshot_times=(t,), t_end=t)
        res = otmjax.simulate(scene, params, t_end=t, stabilization=strategy, chunk=2000)
        snap = res.snapshots[-1]
        return scene, params, np.asarray(snap["nodes_pw_coefficients"]), np.asarray(snap["points_pw"])

    def read(scene, params, coef, positions):  # the run's LME field at positions (initial configuration)
        return _read(scene, params, {0: coef}, positions)[0]

    coarse, _ = scenes.get("strip-footing")
    depth = np.arange(0.05, 9.951, 0.05)
    sets = {"points": np.asarray(coarse.points), "probes": np.array([(1.0, 9.0), (1.0, 5.0)]),
            "edge line": np.column_stack([np.full(depth.size, 1.0), 10.0 - depth]),
            "random": np.random.default_rng(0).uniform((0.0, 0.0), (5.0, 10.0), size=(2000, 2))}
    fields, refs = {}, {}
    for level, strategy in [(2, "none"), (2, "adaptive"), (1, "none")] + [(0, s) for s in FOOTING_STRATEGIES]:
        clock = stopwatch()
        sc, p, coef, at_points = run(level, strategy)
        fields[(level, strategy)] = {k: read(sc, p, coef, x) for k, x in sets.items()}
        if level == 2:  # a reference: the refined run's field at its own points (where its mode is zero),
            # carried to the positions from the 4 nearest (inverse squared distance; h/4 = 0.0625 m)
            refs[strategy] = {k: _sample(np.asarray(sc.points), at_points, x) for k, x in sets.items()}
        print(f"{strategy} at h/{2**level}: {clock():.0f} s", flush=True)
    rows = []
    for (level, strategy), field in fields.items():
        row = {"strategy": strategy, "spacing": f"h/{2**level}", "unit": "MPa",
               "probes_MPa": (field["probes"] / 1e6).tolist()}
        for ref_name, ref in refs.items():
            for k in sets:
                e = (field[k] - ref[k]) / 1e6
                row[f"{k} vs {ref_name} h/4"] = {"max": float(np.abs(e).max()), "rms": float(np.sqrt(np.mean(e**2)))}
        rows.append(row)
        print(row, flush=True)
    return {"rows": rows, "t": t, "reference_probes_MPa": {n: (r["probes"] / 1e6).tolist() for n, r in refs.items()}}


def footing_readings(t=0.1):
    """The strip footing's probes at the load's peak (0.1 s) read as the field (Σ N_a pw_a) and from the
    points (``Scene.probe_reading = "points"``), unstabilized, adaptive and auto, on the box layout and on a
    meshio triangle mesh of it (two triangles per square, one point per triangle): whether reading from the
    points makes the unstabilized run agree with the refined one (h/4 at its points: A 2.257, B 1.276 MPa)
    and across layouts; auto runs the box unstabilized and the mesh with ``local`` (its inf-sup test)."""
    import dataclasses

    import otmjax
    from otmjax import scenes
    from otmjax.scenes.strip_footing import triangle_mesh_footing

    box, params = scenes.get("strip-footing", snapshot_times=(t,), t_end=t)
    mesh = triangle_mesh_footing(0.25, t_end=t, snapshot_times=(t,))
    rows = []
    for layout, scene in (("box", box), ("triangle mesh", mesh)):
        for reading in ("field", "points"):
            for name in ("none", "adaptive", "auto"):
                res = otmjax.simulate(dataclasses.replace(scene, probe_reading=reading), params, t_end=t,
                                      stabilization=name, chunk=2000)
                snap = res.snapshots[-1]
                rows.append({"layout": layout, "reading": reading, "strategy": name, "ran": res.info["stabilization"],
                             "probes_MPa": {p: float(r["pw"][-1]) / 1e6 for p, r in res.probes.items()},
                             "roughness_MPa": field_roughness(np.asarray(snap["points_x"]),
                                                              np.asarray(snap["points_pw"])) / 1e6})
                print(rows[-1], flush=True)
    return rows


def column75():
    """The column at 7.5 s unstabilized (what ``auto`` runs it with) at h and h/2 against Terzaghi, in the
    field at the centre line's node depths: whether the error below 1 m is discretization (it converges)."""
    import otmjax
    from otmjax import scenes

    rows = []
    for level in (0, 1):
        f = 2**level
        scene, params = scenes.consolidation(spacing=((9.0, 0.5 / f), (1.0, 0.25 / f)), snapshot_times=(), t_end=7.5)
        clock = stopwatch()
        res = otmjax.simulate(scene, params, t_end=7.5, stabilization="none", chunk=5000)
        m = scenes.profile_metrics(scene, params, res.snapshots[-1])
        rows.append({"h": f"h/{f}", "ran": res.info["stabilization"], "wall_s": clock(), **m})
        print(rows[-1], flush=True)
    return rows


WAVE_STRATEGIES = ("none", "auto", "adaptive", "local", "local-linear", "projection")
WAVE_DEPTHS = (0.25, 0.5, 1.0, 2.5)


def _wave_run(f_level, stabilization, frequency, periods, reading="field"):
    """Probe histories (t, {depth: pw}) of the harmonic wave column refined 2**f_level times, the probes
    reading as ``reading`` says (``Scene.probe_reading``)."""
    import dataclasses

    import otmjax
    from otmjax import scenes
    from otmjax.loads import Harmonic

    p = otmjax.Params(k=1e-4)
    h = 0.25 / 2**f_level
    t_end = periods / frequency
    scene = scenes.column(p, height=5.0, width=2 * h, spacing=h, name="wave", probe_depths=WAVE_DEPTHS,
                          load_history=Harmonic(frequency, t_ramp=3 / frequency), t_end=t_end)
    scene = dataclasses.replace(scene, probe_reading=reading)
    res = otmjax.simulate(scene, p, t_end=t_end, stabilization=stabilization, chunk=2000)
    return np.asarray(res.times), {z: np.asarray(res.probes[f"z={z:g}"]["pw"]) for z in WAVE_DEPTHS}, float(p.load), res.info


def wave(frequency=400.0, periods=10):
    """A wave-dominated column with a drained, harmonically loaded top (k = 1e-4 m/s, Kw = 2.2e10 Pa:
    Vc = 5.4 km/s; 5 m high, so between its first two modes, 270 and 810 Hz; at 400 Hz the wavelength is
    13.5 m = 54 h and the Darcy boundary layer sqrt(κ Kw / (n ω)) ≈ 0.49 m ≈ 2 h): pw at the probes (the
    field) over the last three periods against the unstabilized run at h/4, as fractions of the load's
    amplitude (half the load: (1 − cos)/2): the largest pointwise difference and the error of the
    amplitude (half the peak-to-peak); h/2 unstabilized for the reference's own convergence."""
    rows = []
    for reading in ("field", "points"):  # as the probes read: Σ N_a pw_a, or from the points
        t_ref, ref, load, _ = _wave_run(2, "none", frequency, periods, reading)
        last = t_ref[-1] - 3 / frequency
        for level, names in ((0, WAVE_STRATEGIES), (1, ("none",))):
            for name in names:
                t, pw, _, info = _wave_run(level, name, frequency, periods, reading)
                sel = t >= last
                amp = 0.5 * load
                err = {f"z={z:g}": float(np.abs(pw[z][sel] - np.interp(t[sel], t_ref, ref[z])).max() / amp)
                       for z in WAVE_DEPTHS}
                ref_sel = t_ref >= last
                amp_err = {f"z={z:g}": float((np.ptp(pw[z][sel]) - np.ptp(ref[z][ref_sel])) / 2 / amp) for z in WAVE_DEPTHS}
                rows.append({"reading": reading, "h": f"h/{2**level}", "strategy": name, "ran": info["stabilization"],
                             "max_err_over_amplitude": err, "amplitude_err_over_amplitude": amp_err})
                print(rows[-1], flush=True)
    return rows


def terzaghi():
    """Terzaghi D.1 (uniform 0.25 m, ramp over 2 s): relative L2 of the pw field at the centre line's nodes."""
    import otmjax
    from otmjax import scenes
    from otmjax.plotting import depth_profile, field_profile

    rows = []
    for name in ("auto", "adaptive", "none"):
        scene, params = scenes.get("terzaghi")
        res = otmjax.simulate(scene, params, stabilization=name, chunk=5000)
        snap = res.snapshots[-1]
        depth, pw = field_profile(scene, params, snap, depth_profile(scene, snap)[0])
        ref = scenes.terzaghi_reference(scene, params, depth, snap["t"])
        rows.append({"strategy": name, "ran": res.info["stabilization"], "t": snap["t"],
                     "rel_l2_field": float(np.linalg.norm(pw - ref) / np.linalg.norm(ref))})
        print(rows[-1], flush=True)
    return rows


def _sample(ref_x, ref_v, x, k=4):
    d2 = ((x[:, None] - ref_x[None]) ** 2).sum(-1)
    near = np.argsort(d2, axis=1)[:, :k]
    w = 1 / (np.take_along_axis(d2, near, 1) + 1e-12)
    return (w * ref_v[near]).sum(1) / w.sum(1)


def _cut_run(cells, stabilization, t_end, **overrides):
    """One run of the cut at ``cells`` cells (Δt = 1 ms × 12 / cells): (snapshots, the strip's vertical reaction
    [kN/m] averaged over the 0.25 s before each of CUT_TIMES up to ``t_end`` (it rings with the soil's waves),
    wall seconds, the strategy that ran, points). ``overrides``: Params fields (``hardening``)."""
    import otmjax
    from otmjax.scenes.vertical_cut import cut as cut_scene

    times = tuple(t for t in CUT_TIMES if t <= t_end)
    scene, params = cut_scene(cells=cells, snapshot_times=times, t_end=t_end, **overrides)
    clock = stopwatch()
    dt = 1e-3 * 12 / cells
    res = otmjax.simulate(scene, params, t_end=t_end, dt=dt, stabilization=stabilization, chunk=500,
                          saveat=otmjax.SaveAt(times=times, every=round(0.01 / dt), fn=otmjax.reaction_force))
    at, force = np.asarray(res.times), np.asarray(res.saved)[:, 1]
    reaction = {t: float(force[(at > t - 0.25 - 1e-9) & (at <= t + 1e-9)].mean()) / 1e3 for t in times}
    return res.snapshots, reaction, clock(), res.info["stabilization"], len(scene.points)


def _cut_compare(coarse_snaps, fine_snaps, h=None):
    """{t: (coarse roughness, fine roughness, rms and max of coarse − fine at the coarse points, coarse and fine
    max pw, rms of coarse − fine at the coarse points farther than 2 ``h`` from both of the strip's top corners
    (None without ``h``))} [kPa], the fine field read at each coarse point from its 4 nearest."""
    out = {}
    for coarse, fine in zip(coarse_snaps, fine_snaps):
        if coarse["t"] == 0.0:
            continue
        x, pw = np.asarray(coarse["points_x"]), np.asarray(coarse["points_pw"])
        fx, fpw = np.asarray(fine["points_x"]), np.asarray(fine["points_pw"])
        e = pw - _sample(fx, fpw, x)
        far = None
        if h is not None:  # the corners where the rigid strip meets the cut face and the free top, moved down with it
            top = CUT_SIZE - float(cut_params().load) * min(coarse["t"] / CUT_RAMP, 1.0)
            corners = np.array([[0.0, top], [CUT_STRIP, top]])
            away = (((x[:, None] - corners[None]) ** 2).sum(-1) > (2 * h) ** 2).all(axis=1)
            far = float(np.sqrt(np.mean(e[away] ** 2)) / 1e3)
        out[coarse["t"]] = (field_roughness(x, pw) / 1e3, field_roughness(fx, fpw) / 1e3,
                            float(np.sqrt(np.mean(e**2)) / 1e3), float(np.abs(e).max() / 1e3),
                            float(pw.max() / 1e3), float(fpw.max() / 1e3), far)
    return out


def cut(t_end=10.0):
    rows = []
    for name in CUT_STRATEGIES:
        runs = {cells: _cut_run(cells, name, t_end) for cells in (12, 24)}
        row = {"strategy": name, "ran": runs[24][3], "wall_s": {c: r[2] for c, r in runs.items()},
               "reaction_kn_per_m": {c: r[1] for c, r in runs.items()}}
        for t, (rough, rough_fine, rms, big, peak, *_) in _cut_compare(runs[12][0], runs[24][0]).items():
            row[f"t={t:g}"] = {"roughness_kpa": rough, "roughness_h2_kpa": rough_fine, "max_pw_kpa": peak,
                               "vs_h2_rms_kpa": rms, "vs_h2_max_kpa": big}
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


PARTS = ("column", "combos", "column_probes", "footing", "footing_readings", "column75", "terzaghi", "wave", "cut", "modes",
         "cut_h4", "infsup", "cut_hardening", "cut_far")


def _cut_refinements(cells_list, t_end, out, **overrides):
    """auto on the cut at each of ``cells_list`` (``_cut_run``): the runs by cells, each run's wall time, strategy,
    reactions and point count added to ``out`` under its cells."""
    runs = {}
    for cells in cells_list:
        runs[cells] = _cut_run(cells, "auto", t_end, **overrides)
        _, reaction, wall, ran, points = runs[cells]
        out[cells] = {"wall_s": wall, "ran": ran, "reaction_kn_per_m": reaction, "points": points}
        print(cells, out[cells], flush=True)
    return runs


def cut_h4(t_end=10.0):
    out = {}
    runs = _cut_refinements((24, 48), t_end, out)
    for t, (rough, rough_fine, rms, big, _, peak_fine, _) in _cut_compare(runs[24][0], runs[48][0]).items():
        out[f"t={t:g}"] = {"roughness_h2_kpa": rough, "roughness_h4_kpa": rough_fine, "h2_vs_h4_rms_kpa": rms,
                           "h2_vs_h4_max_kpa": big, "max_pw_h4_kpa": peak_fine}
        print(t, out[f"t={t:g}"], flush=True)
    return out


# Hardening for the regularized cut: above the Rudnicki-Rice estimate of the localization bound of
# non-associated Drucker-Prager, h_crit ≈ G (1 + ν) / (9 (1 − ν)) (β − μ)² in τ̄ = √J2 against γ̄ᵖ (its stress
# state term dropped): the plane-strain cone (φ = 20°, ψ = 0) has μ = 3 α_F / √2 = 0.34, β = 0, so h_crit ≈
# 0.023 G ≈ 90 kPa; with dτ̄ = β_c H / 2 dγ̄ᵖ (β_c = 1.30) that is H ≈ 0.14 MPa in c = c0 + H εᵖ. At H = 0 the band
# has no width of its own (it takes the spacing); 0.5 MPa is ~3.5× the estimate.
CUT_HARDENING = 0.5e6


def cut_hardening(t_end=5.0, hardening=CUT_HARDENING):
    """auto on the cut with hardening H at h, h/2, h/4 (12, 24, 48 cells) to ``t_end``: whether the field and
    the reaction converge once the continuum problem keeps its ellipticity (H = 0 does not: cut_h4)."""
    out = {"hardening_pa": hardening, "t_end": t_end}
    runs = _cut_refinements((12, 24, 48), t_end, out, hardening=hardening)
    _refinement_rows(runs, out, hardening)
    return out


def _refinement_rows(runs, out, hardening):
    """``out["{coarse}_vs_{fine}_t={t}"]``: ``_cut_compare`` of each run against the next refinement (12 vs 24, 24
    vs 48 cells), the corners excluded at 2 h of the coarser spacing."""
    for coarse, fine in ((12, 24), (24, 48)):
        for t, (rough, rough_fine, rms, big, peak, peak_fine, far) in _cut_compare(
                runs[coarse][0], runs[fine][0], CUT_SIZE / coarse).items():
            out[f"{coarse}_vs_{fine}_t={t:g}"] = {"roughness_kpa": rough, "roughness_fine_kpa": rough_fine,
                                                 "rms_kpa": rms, "rms_beyond_2h_of_corners_kpa": far, "max_kpa": big,
                                                 "max_pw_kpa": peak, "max_pw_fine_kpa": peak_fine}
            print(hardening, coarse, fine, t, out[f"{coarse}_vs_{fine}_t={t:g}"], flush=True)


def cut_far(t_end=5.0):
    """Both laws (H = 0, the scene; H = CUT_HARDENING) at h, h/2, h/4 to ``t_end``: the reaction and the field's
    rms difference from the next refinement over all points and away from the strip's two top corners (beyond
    2 h of the coarser run's spacing), where pw is singular; each run's points and pw at each snapshot kept in
    results/stabilization_study_cut_far.npz for measures still to come."""
    out, arrays = {"t_end": t_end}, {}
    for hardening in (0.0, CUT_HARDENING):
        law = out[f"H={hardening:g}"] = {}
        runs = _cut_refinements((12, 24, 48), t_end, law, hardening=hardening)
        for cells, run in runs.items():
            for snap in run[0]:
                arrays[f"H{hardening:g}_c{cells}_t{snap['t']:g}_x"] = np.asarray(snap["points_x"])
                arrays[f"H{hardening:g}_c{cells}_t{snap['t']:g}_pw"] = np.asarray(snap["points_pw"])
        _refinement_rows(runs, law, hardening)
    np.savez_compressed(RESULTS / "stabilization_study_cut_far.npz", **arrays)
    return out


def infsup():
    import dataclasses

    from otmjax import infsup as test
    from otmjax import scenes
    from otmjax.materials import NeoHookean
    from otmjax.scenes.strip_footing import triangle_mesh_footing
    from otmjax.stabilization import choose

    cases = [(f"footing box {h}", lambda h=h: scenes.get("strip-footing", spacing=h)[0]) for h in (1.0, 0.5, 0.25)]
    cases += [(f"footing triangles {h}", lambda h=h: triangle_mesh_footing(h)) for h in (1.0, 0.5, 0.25)]
    cases += [("consolidation", lambda: scenes.get("consolidation")[0]), ("terzaghi", lambda: scenes.get("terzaghi")[0])]
    for cells in (12, 24):
        for ppc in (2, 1):
            cases.append((f"cut {cells} cells {ppc}x{ppc} points", lambda c=cells, p=ppc: scenes.get(
                "vertical-cut", cells=c, points_per_cell=p)[0]))
    cases.append(("cut 12 cells 2x2 points, elastic", lambda: dataclasses.replace(scenes.get("vertical-cut")[0],
                                                                                 material=NeoHookean())))
    rows = []
    for name, make in cases:
        scene = make()
        clock = stopwatch()
        whole = test.global_inf_sup(scene)
        global_s, clock = clock(), stopwatch()
        median, low = test.region_inf_sup(scene)[0]
        patches_s = clock()
        strategy, why = choose(scene)
        rows.append({"case": name, "nodes": int(scene.n_nodes), "points": len(scene.points), "global": whole,
                     "global_s": global_s, "patch_median": median, "patch_min": low,
                     "patches_s": patches_s, "auto": strategy.name, "why": why})
        print(f"{name:36s} nodes {scene.n_nodes:5d}: global {whole:.3g} ({global_s:.0f} s, the model built), patches "
              f"median {median:.3f} min {low:.3f} ({patches_s:.1f} s); auto -> {strategy.name}", flush=True)
    return rows


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--only", choices=PARTS, default=None)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    out = {}
    for part in PARTS:
        if args.only in (None, part):
            out[part] = globals()[part]()
    write_results("stabilization_study" + (f"_{args.only}" if args.only else ""), out)


if __name__ == "__main__":
    main()
