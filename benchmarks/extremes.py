"""Stability at the edges of parameter space, on a small consolidation column (2 m × 1 m, 0.25 m spacing,
Table 1 parameters unless stated, leapfrog + the adaptive stabilization, the default when measured, pinned here, float64).

    python -m benchmarks.extremes            # every case (~6 min on 2 cores); writes benchmarks/results/
    python -m benchmarks.extremes k dt       # only some groups (k, Kw, nu, dt, compaction, sealed); writes /tmp/

Groups: (1) hydraulic conductivity k from 1e-2 to 1e-12 m/s, default dt rule (0.8 × the smaller of the CFL
and diffusion bounds); the pw at the impermeable base, averaged over the second half of the hold after the 0.01 s ramp, is
compared with Biot's undrained value B·load (Terzaghi's ramp solution where the column drains);
(2) water bulk modulus Kw (the CFL bound shrinks with Vc); (3) Poisson's ratio up to 0.499; (4) dt around
and above the CFL bound at k = 1e-8 (where the CFL bound binds): refused by the check, then run without it,
beside the spectral radius of the linearized step; (5) large compaction under the drained top (k = 1e-3,
load up to 2 E, Ehlers–Eipper and neo-Hookean skeletons): min J against 1 − n0 and the drained equilibrium;
(extra) two undrained columns the default stabilization gets wrong: a sealed column (no drained node) and
compressible water (Kw = 2.2e6 Pa).

Every case runs inside try/except; the outcome is "bounded", "diverged" (reported: step, time, check),
"refused" (ValueError before the first step, with its message), "error" (any other exception) or
"SILENT NaN" (non-finite values without a report: a bug). Writes benchmarks/results/extremes.json,
extremes.png and extremes.md (the table).
"""

from __future__ import annotations

import dataclasses
import traceback
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import otmjax
from benchmarks.harness import RESULTS, machine, parser, stopwatch, write_results
from otmjax import analytic, scenes
from otmjax.loads import Ramp
from otmjax.materials import NeoHookean
from otmjax.timestep import critical_time_step

PROBES = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0)  # depths below the top [m]; z=2 is the impermeable base
BASE = "z=2"
T_RAMP = 0.01  # s: the load reaches its amplitude in 0.01 s (27 wave transits of the 2 m column)
T_END = 0.1  # s: groups 1-3
COLUMN = {"height": 2.0, "spacing": 0.25, "load_history": Ramp(T_RAMP), "probe_depths": PROBES, "snapshot_times": ()}


def biot_ratio(params) -> float:
    """Undrained Δpw/Δσ for 1-D constrained loading, incompressible grains: (Kw/n)/(Kw/n + D)."""
    Q = float(params.Kw) / float(params.n0)
    return Q / (Q + float(params.constrained_modulus))


def drained_equilibrium_J(params, material) -> float | None:
    """J of the fully consolidated column (pw = 0) under the load: σ'_yy(F = diag(1, J, 1)) = −load, from the
    skeleton's own law (an independent 1-D solve by bisection). None where the load is not compressive."""
    load = float(params.load)
    if load <= 0:
        return None

    def residual(J):
        F = np.diag([1.0, J, 1.0])[None]
        tau, _, _ = material.stress(params, F, F, material.init_history(1, np.float64))
        return float(np.asarray(tau)[0, 1, 1]) / J + load

    lo, hi = 1.0 - float(params.n0) + 1e-12, 1.0  # residual(hi) = load > 0; EE: residual(lo) → −∞
    if residual(lo) > 0:  # a law without a compaction point may need J below 1 − n0
        lo = 1e-6
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if residual(mid) > 0 else (mid, hi)
    return 0.5 * (lo + hi)


def time_factor(params, t) -> float:
    """Terzaghi T_v = c_v t / H² (H = 2 m)."""
    c_v = analytic.consolidation_coefficient(float(params.E), float(params.nu), float(params.n0),
                                             float(params.Kw), float(params.k), float(params.rho_w))
    return c_v * t / COLUMN["height"] ** 2


def _thin(a, n=150):
    """About n samples of a history (the last included), to 4 significant digits: the JSON stays small."""
    a = np.asarray(a, float)
    idx = np.unique(np.r_[np.arange(0, len(a), max(1, len(a) // n)), len(a) - 1]) if len(a) else []
    return [float(f"{x:.4g}") if np.isfinite(x) else None for x in a[idx]]


def run_case(group, case, value, *, overrides=None, t_end=T_END, column=None, dt=None, dt_rel=None,
             n_dt=None, check_cfl=True, dt_factor=0.8, chunk=500, stabilization="adaptive",
             scene_edit=None, snapshot_times=None):
    """One run, never raising: a row of the table plus histories for the plot."""
    row = {"group": group, "case": case, "value": value, "overrides": {k: (v if isinstance(v, (int, float, str))
           else repr(v)) for k, v in (overrides or {}).items()}, "check_cfl": check_cfl,
           "stabilization": stabilization}
    clock = stopwatch()  # one run, never repeated
    try:
        sc, p = scenes.get("consolidation", **{**COLUMN, **(column or {}), **(overrides or {})})
        if scene_edit is not None:
            sc = scene_edit(sc)
        dt_crit = critical_time_step(sc, p)
        row.update(dt_crit=dt_crit, biot_ratio=biot_ratio(p), T_v=time_factor(p, t_end), load=float(p.load))
        if dt_rel is not None:  # dt as a multiple of the CFL bound; t_end = n_dt such steps (dt kept exactly)
            dt = dt_rel * dt_crit
            t_end = n_dt * dt
        res = otmjax.simulate(sc, p, t_end=t_end, dt=dt, dt_factor=dt_factor, check_cfl=check_cfl,
                              integrator="leapfrog", stabilization=stabilization, chunk=chunk,
                              snapshot_times=snapshot_times or ())
    except ValueError as err:
        row.update(outcome="refused", message=str(err), wall_s=clock())
        return row
    except Exception as err:  # noqa: BLE001 - anything else is a bug of the solver or this script: record it
        row.update(outcome="error", message=f"{type(err).__name__}: {err}",
                   traceback=traceback.format_exc(limit=3), wall_s=clock())
        return row
    row["wall_s"] = clock()
    info = res.info
    t = np.asarray(res.times)
    pw = np.stack([np.asarray(res.probes[name]["pw"]) for name, _ in sc.probes], axis=1)
    u_top = np.asarray(res.probes["z=0"]["u"])[:, 1]
    load = float(p.load)
    finite = np.isfinite(pw).all(axis=1)
    div = info["diverged_at"]
    last_good = div["step"] - info["first_step"] - 1 if div else len(t)  # records before the reported step
    row.update(dt=info["dt"], dt_diffusion=info["dt_diffusion"], dt_over_cfl=info["dt"] / dt_crit,
               n_steps=info["n_steps"], steps_run=info["steps_run"], run_s=info["wall_time_s"],
               diverged_at=div, message=info["report"],
               nonfinite_before_report=int((~finite[:last_good]).sum()),
               nonfinite_records=int((~finite).sum()))
    if div is not None:
        row["outcome"] = "diverged"
    elif not finite.all():
        row["outcome"] = "SILENT NaN"  # a bug: non-finite values and no report
    else:
        row["outcome"] = "bounded"
    good = pw[:last_good]
    row["max_pw_over_load"] = float(np.nanmax(np.abs(pw)) / load) if finite.any() else float("nan")
    row["max_pw_over_load_before_report"] = float(np.abs(good).max() / load) if len(good) else float("nan")
    row["min_pw"] = float(np.nanmin(pw)) if finite.any() else float("nan")
    # J: the points' own at the snapshots (and the final state); the column average 1 + u_top/H at every step
    Js = [np.asarray(s["points_J"]) for s in res.snapshots] + [np.asarray(res.final.J)]
    Js = [J.min() for J in Js if np.isfinite(J).all()]  # a diverged run's bad state is left out
    row["min_J_points"] = float(min(Js)) if Js else float("nan")
    J_avg = 1.0 + u_top / COLUMN["height"]
    row["min_J_avg"] = float(np.nanmin(J_avg[:last_good])) if last_good else float("nan")
    row["one_minus_n0"] = 1.0 - float(p.n0)
    # the base pw over the second half of the hold (after the ramp), against Biot's undrained value B·load
    # and Terzaghi's ramp solution (= B·load while the drainage front is far from the base)
    t_ramp = float(getattr(sc.load_history, "t0", 0.0))
    hold = (t >= 0.5 * (t_ramp + t_end)) & (np.arange(len(t)) < last_good)
    if hold.sum() > 10:
        ts = t[hold][:: max(1, hold.sum() // 200)]
        ref = np.array([scenes.terzaghi_reference(sc, p, np.array([2.0]), float(x))[0] for x in ts])
        base = np.interp(ts, t, pw[:, [n for n, _ in sc.probes].index(BASE)])
        row["base_hold_mean_over_load"] = float(base.mean() / load)
        row["base_err_vs_biot"] = float(base.mean() / (row["biot_ratio"] * load) - 1.0)
        row["base_err_vs_terzaghi"] = float((base - ref).mean() / ref.mean())
        row["terzaghi_over_biot"] = float(ref.mean() / (row["biot_ratio"] * load))
    row["pw_0.25m_end_over_biot"] = float(pw[last_good - 1, list(PROBES).index(0.25)] / (row["biot_ratio"] * load)) \
        if last_good else float("nan")
    row["J_drained_equilibrium"] = drained_equilibrium_J(p, sc.material)
    row["history"] = {"t": _thin(t), "max_abs_pw_over_load": _thin(np.abs(pw).max(axis=1) / load),
                      "base_pw_over_load": _thin(pw[:, -1] / load), "J_avg": _thin(J_avg)}
    return row


def group_k():
    # k = 1e-2: the diffusion bound is 1/62 of the CFL bound, so that run stops at 0.05 s (84,000 steps)
    return [run_case("1 k", f"k = {k:g} m/s", k, overrides={"k": k}, t_end=0.05 if k >= 1e-2 else T_END)
            for k in (1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12)]


def group_kw():
    return [run_case("2 Kw", f"Kw = {kw:g} Pa", kw, overrides={"Kw": kw}) for kw in (2.2e9, 2.2e10, 1e11, 1e12)]


def group_nu():
    return [run_case("3 nu", f"nu = {nu:g}", nu, overrides={"nu": nu}) for nu in (0.3, 0.45, 0.49, 0.499)]


def group_dt(n_steps=3000):
    """k = 1e-8: the diffusion bound (its α-Laplacian part) is 1.49 × the CFL bound, so the CFL bound binds."""
    from otmjax.stability import spectral_radius

    rows, rho = [], {}
    for rel, check in ((0.99, True), (1.01, True), (1.01, False), (1.5, False), (2.0, False)):
        row = run_case("4 dt", f"dt = {rel:g} x CFL" + ("" if check else ", check_cfl=False"), rel,
                       overrides={"k": 1e-8}, dt_rel=rel, n_dt=n_steps, check_cfl=check, chunk=50)
        rows.append(row)
    # the linearized step's spectral radius at rest (an independent prediction of blow-up)
    small, p = scenes.get("consolidation", **COLUMN, k=1e-8)
    for row in rows:
        try:
            if row["value"] not in rho:
                rho[row["value"]] = spectral_radius(small, p, integrator="leapfrog", stabilization="adaptive",
                                                    cfl=row["value"])
            row["spectral_radius"] = rho[row["value"]]
        except Exception as err:  # noqa: BLE001 - one failed harness call must not stop the script
            row["spectral_radius_error"] = f"{type(err).__name__}: {err}"
    return rows


COMPACTION = {"k": 1e-3, "Kw": 2.2e8}  # Kw / 100: 100x fewer steps for the same consolidation (README)


def group_compaction(t_end=0.5):
    """Drained top, k = 1e-3 m/s, load ramped over 0.1 s to a fraction of E, held to 0.5 s (the top metre
    consolidates). dt_factor 0.05: the bounds are measured at t = 0, and compaction shrinks them (n → 0
    raises Kw/n, h shrinks with J); one row keeps the default 0.8 to show it. capacity_slack 2: one row
    keeps the column's default 1.1."""
    rows = []
    E = 4.0e6
    snaps = (0.1, 0.25)

    def case(law, material, frac, dt_factor=0.05, slack=2.0):
        column = {"load_history": Ramp(0.1), "capacity_slack": slack}
        if material is not None:
            column["material"] = material
        label = f"{law}, load = {frac:g} E"
        if dt_factor != 0.05:
            label += f", dt_factor = {dt_factor:g}"
        if slack != 2.0:
            label += f", capacity_slack = {slack:g}"
        return run_case("5 compaction", label, frac, overrides={**COMPACTION, "load": frac * E}, column=column,
                        t_end=t_end, chunk=200, dt_factor=dt_factor, snapshot_times=snaps)

    for frac in (0.2, 0.5, 0.9, 2.0):
        rows.append(case("Ehlers–Eipper", None, frac))
    rows.append(case("Ehlers–Eipper", None, 2.0, dt_factor=0.8))
    rows.append(case("Ehlers–Eipper", None, 2.0, slack=1.1))
    for frac in (0.2, 0.5, 0.9, 2.0):
        rows.append(case("neo-Hookean", NeoHookean(), frac))
    return rows


def group_sealed():
    """Two undrained (k = 1e-12) columns: a sealed column (no
    drained node: an undrained oedometer, pw = B·load everywhere) and a column with compressible water
    (Kw = 2.2e6 Pa: B = 0.54) whose drained top leaks through the α-terms."""
    def seal(sc):
        return dataclasses.replace(sc, drained=np.zeros_like(sc.drained), name="sealed")

    rows = [run_case("extra", f"sealed column, {stab}", stab, overrides={"k": 1e-12}, scene_edit=seal,
                     stabilization=stab, chunk=100) for stab in ("adaptive", "projection", "stable-pairing", "none")]
    rows += [run_case("extra", f"Kw = 2.2e6, k = 1e-12, {stab}", stab, overrides={"k": 1e-12, "Kw": 2.2e6},
                      column={"load_history": Ramp(0.2)}, t_end=2.0, stabilization=stab, chunk=100)
             for stab in ("adaptive", "projection", "stable-pairing", "none")]
    return rows


GROUPS = {"k": group_k, "Kw": group_kw, "nu": group_nu, "dt": group_dt, "compaction": group_compaction,
          "sealed": group_sealed}


def _g(x, fmt=".3g"):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def outcome_text(row) -> str:
    o = row["outcome"]
    if o == "refused":
        return f"refused before start: “{row['message']}”"
    if o == "error":
        return f"error: {row['message']}"
    if o == "diverged":
        d = row["diverged_at"]
        clean = "no NaN in the record before it" if row["nonfinite_before_report"] == 0 else \
            f"{row['nonfinite_before_report']} non-finite records before the reported step"
        msg = row["message"].split(": ", 1)[1] if ": " in row["message"] else row["message"]
        return f"diverged, reported at step {d['step']} (t = {d['t']:.4g} s, {d['check']}; {clean}): {msg}"
    return o


def note(row) -> str:
    g = row["group"]
    if row["outcome"] in ("refused", "error"):
        return ""
    if g.startswith(("1", "2", "3", "extra")) and "base_err_vs_biot" in row:
        if abs(row["terzaghi_over_biot"] - 1) < 1e-3:  # Terzaghi's ramp solution at the base = B·load: undrained
            text = f"base pw / (B·load) − 1 = {row['base_err_vs_biot']:+.2%} (B = {row['biot_ratio']:.5f})"
        else:
            text = (f"base pw vs Terzaghi {row['base_err_vs_terzaghi']:+.1%} (drains: T_v = {row['T_v']:.2g}, "
                    f"ref = {row['terzaghi_over_biot']:.3f} B·load)")
        if g.startswith("extra"):
            text += f"; pw(0.25 m) at t_end = {row['pw_0.25m_end_over_biot']:.3f} B·load"
        return text
    if g.startswith("4"):
        rho = row.get("spectral_radius")
        return "" if rho is None else f"spectral radius ρ = {rho:.6f}"
    if g.startswith("5"):
        n1 = row["one_minus_n0"]
        return (f"min J / (1 − n0) = {row['min_J_points'] / n1:.4f} (points, at snapshots), "
                f"{row['min_J_avg'] / n1:.4f} (column average); drained equilibrium "
                f"{row['J_drained_equilibrium'] / n1:.4f}")
    return ""


HEADER = ("| case | dt [s] | dt/CFL | steps (run / planned) | outcome | max abs(pw)/load | min pw [Pa] | wall [s] | "
          "check |\n|---|---|---|---|---|---|---|---|---|")


def table_row(row) -> str:
    steps = f"{row['steps_run']} / {row['n_steps']}" if "n_steps" in row else "—"
    dt_over = row.get("dt_over_cfl")
    if dt_over is None and row["outcome"] == "refused" and row["group"].startswith("4"):
        dt_over = row["value"]
    mx = row.get("max_pw_over_load")
    if row["outcome"] == "diverged":
        mx_s = f"{_g(row.get('max_pw_over_load_before_report'))} (at report: {_g(mx)})"
    else:
        mx_s = _g(mx, ".4g")
    return (f"| {row['case']} | {_g(row.get('dt'))} | {_g(dt_over, '.3f')} | {steps} | {outcome_text(row)} | "
            f"{mx_s} | {_g(row.get('min_pw'))} | {row['wall_s']:.1f} | {note(row)} |")


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(19, 9))
    grid = fig.add_gridspec(2, 4, width_ratios=(1, 1, 1, 1.1))
    panels = [("1 k", "base_pw_over_load", "1: k sweep — pw at the base / load", False),
              ("2 Kw", "base_pw_over_load", "2: Kw sweep — pw at the base / load", False),
              ("3 nu", "base_pw_over_load", "3: ν sweep — pw at the base / load", False),
              ("4 dt", "max_abs_pw_over_load", "4: dt vs CFL (k = 1e-8) — max |pw| / load over the probes", True),
              ("5 compaction", "J_avg", "5: compaction — column-average J / (1 − n0)", False),
              ("extra", "base_pw_over_load", "extra: undrained, k = 1e-12 — pw at the base / (B·load)", False)]
    for i, (group, key, title, logy) in enumerate(panels):
        ax = fig.add_subplot(grid[i // 3, i % 3])
        for row in rows:
            if row["group"] != group or "history" not in row:
                continue
            h = row["history"]
            y = np.asarray(h[key], float)
            if key == "J_avg":
                y = y / row["one_minus_n0"]
            if group == "extra":
                y = y / row["biot_ratio"]
            diverged = row["outcome"] == "diverged"
            label = row["case"].replace(", check_cfl=False", " (no check)") + (" — diverged" if diverged else "")
            line, = ax.plot(h["t"], y, "--" if diverged else "-", lw=1, label=label)
            ok = np.flatnonzero(np.isfinite(y))
            if diverged and len(ok):  # a cross at the last finite sample
                ax.plot([h["t"][ok[-1]]], [y[ok[-1]]], "x", color=line.get_color(), ms=8)
        if group in ("1 k", "2 Kw", "3 nu", "extra"):
            ax.axvline(T_RAMP if group != "extra" else 0.2, color="0.7", lw=0.8)
            ax.axhline(1.0, color="k", lw=0.6)
            ax.set_ylim(-0.1, 1.7)
        if group == "5 compaction":
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_ylim(0.95, 1.6)
        if group == "extra":
            ax.set_xscale("log")
            ax.set_xlim(1e-3, 2.0)
        if logy:
            ax.set_yscale("log")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t [s]")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="lower left" if group == "5 compaction" else "best")
    ax = fig.add_subplot(grid[:, 3])  # outcome per case
    colours = {"bounded": "tab:green", "diverged": "tab:orange", "refused": "tab:blue", "error": "tab:red",
               "SILENT NaN": "black"}
    for i, r in enumerate(rows):
        ax.barh(i, 1, color=colours[r["outcome"]])
        check = f" ({r['diverged_at']['check']}, step {r['diverged_at']['step']})" if r.get("diverged_at") else ""
        ax.text(0.02, i, r["outcome"] + check, va="center", fontsize=6, color="white")
    ax.set_yticks(range(len(rows)), [r["case"] for r in rows], fontsize=6)
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_title("outcome per case", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("groups", nargs="*", metavar="group", help=f"some of {', '.join(GROUPS)} (default: all)")
    names = ap.parse_args(argv).groups or list(GROUPS)
    if set(names) - set(GROUPS):
        ap.error(f"unknown group(s) {sorted(set(names) - set(GROUPS))}: choose from {', '.join(GROUPS)}")
    clock = stopwatch()
    rows = []
    print(HEADER, flush=True)
    for name in names:
        for row in GROUPS[name]():
            rows.append(row)
            print(table_row(row), flush=True)
    total = clock()
    meta = machine()
    result = {"machine": meta, "total_wall_s": total, "column": {k: repr(v) for k, v in COLUMN.items()},
              "rows": rows}
    out = RESULTS if names == list(GROUPS) else Path("/tmp")  # partial runs never overwrite the results
    write_results("extremes", result, directory=out)
    load, cores = meta["load_average"][0], meta["cpu_count"]
    summary = f"Total wall time {total:.0f} s (load average {load:.1f}, {cores} cores)."
    md = [summary, "", HEADER] + [table_row(r) for r in rows]
    (out / "extremes.md").write_text("\n".join(md) + "\n")
    plot(rows, out / "extremes.png")
    print(f"total wall time {total:.1f} s")


if __name__ == "__main__":
    main()
