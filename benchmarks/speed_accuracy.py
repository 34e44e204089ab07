"""Speed–accuracy trade of the solver's knobs: error against the analytic Terzaghi solution vs wall time.

    python -m benchmarks.speed_accuracy                       # everything (~12 min on the 2-core CPU)
    python -m benchmarks.speed_accuracy --only spacing,dtype  # some knobs (plus the base), --repeats N
    python -m benchmarks.speed_accuracy --out /tmp/dir        # write the results elsewhere
    python -m benchmarks.speed_accuracy --from-json           # redraw PNG + markdown from the saved JSON

The D.1 Terzaghi set (``scenes.get("terzaghi")``) on a 2.5 m column, so t_end = 0.3 H²/c_v (T_v ≈ 0.3)
is 0.607 s; the load ramp keeps the scene's t0 = 2 s, so the load is still rising at t_end (the reference
is the analytic ramp solution). Knobs are varied one at a time from a base (leapfrog + adaptive, τ0 0.5,
spacing 0.125 m, dt_factor 0.8, float64, LME γ 1.8, re-map every step), plus a few combinations.

Per configuration: one warm-up ``simulate`` call, then the median of ``--repeats`` (default 3) identical
calls timed around the call ("wall", ``harness.stopwatch``); ``info["wall_time_s"]`` (the time-stepping
loop alone) is kept as "loop", µs per step = median loop / n_steps, set-up = median(wall − loop) (host
work before the loop: model, shape functions, time-step bounds), compile = first wall − median wall.
XLA compilations are counted per call (jax.monitoring) to show what a repeated call recompiles.
Error: relative L2 of nodal pw along the centre line against ``scenes.terzaghi_reference`` at the last
snapshot, and the largest |pw − Terzaghi| divided by the applied load at that time.

Writes benchmarks/results/speed_accuracy.{json,png,md}; prints the markdown table.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

import otmjax
from benchmarks.harness import RESULTS, load_average, machine, parser, stopwatch, write_results
from otmjax import scenes
from otmjax.plotting import depth_profile

HEIGHT = 2.5
CHUNK = 5000
BASE = {
    "spacing": 0.125,
    "dt_factor": 0.8,
    "dtype": "float64",
    "gamma_lme": 1.8,
    "remap_every": 1,
    "integrator": "leapfrog",
    "stabilization": "adaptive",
    "tau0": 0.5,
}
SCHEMES = (
    ("leapfrog", "adaptive", 0.5),
    ("leapfrog", "projection", 0.25),
    ("leapfrog", "projection", 0.5),
    ("leapfrog", "none", 0.5),
    ("predictor-corrector", "stable-pairing", 0.25),
)
# (knob, label, values); "scheme" values set integrator, stabilization and tau0 together.
SWEEPS = (
    ("spacing", "nodal spacing h [m]", (0.5, 0.25, 0.125, 0.0625)),
    ("dt_factor", "dt_factor", (0.2, 0.5, 0.8, 0.95)),
    ("dtype", "dtype", ("float32", "float64")),
    ("gamma_lme", "LME γ", (1.0, 1.8, 4.0)),
    ("remap_every", "re-map every (steps)", (1, 10, 100, 0)),
    ("scheme", "integrator + stabilization τ0", SCHEMES),
)
# Combinations of the single-knob winners, chosen from a first pass of the sweeps: dt_factor and the re-map
# cadence cost nothing in accuracy, γ = 4 and the unstabilized leapfrog were each at or below the base error
# for less stepping time.
FAST = {"dt_factor": 0.95, "remap_every": 0}
COMBOS = (
    {"scheme": ("leapfrog", "none", 0.5), **FAST},
    {"gamma_lme": 4.0, **FAST},
    {"scheme": ("leapfrog", "none", 0.5), "gamma_lme": 4.0, **FAST},
    {"spacing": 0.25, "gamma_lme": 4.0, **FAST},
    {"spacing": 0.0625, "gamma_lme": 4.0, **FAST},
)
MARKERS = {
    "spacing": ("o", "tab:blue"),
    "dt_factor": ("s", "tab:orange"),
    "dtype": ("D", "tab:green"),
    "gamma_lme": ("^", "tab:red"),
    "remap_every": ("v", "tab:purple"),
    "scheme": ("P", "tab:brown"),
    "combo": ("*", "tab:cyan"),
}

# XLA compilations seen by the process (jax.monitoring): count and seconds.
_COMPILES = {"n": 0, "s": 0.0}


def _on_event(event, duration, **_):
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES["n"] += 1
        _COMPILES["s"] += duration


jax.monitoring.register_event_duration_secs_listener(_on_event)


def config(**changes) -> dict:
    cfg, changes = dict(BASE), dict(changes)
    if "scheme" in changes:
        cfg["integrator"], cfg["stabilization"], cfg["tau0"] = changes.pop("scheme")
    cfg.update(changes)
    return cfg


def key(cfg) -> tuple:
    return tuple(sorted(cfg.items()))


def value_label(knob, value) -> str:
    if knob == "scheme":
        integ, stab, tau0 = value
        name = ("LF" if integ == "leapfrog" else "PC") + " + " + stab
        return name if stab == "none" else f"{name} τ0={tau0:g}"
    if knob == "remap_every":
        return "never" if value == 0 else f"{value}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def combo_label(changes) -> str:
    parts = []
    for k, v in changes.items():
        if k == "scheme":
            parts.append(value_label(k, v))
            continue
        parts.append(
            {
                "spacing": f"h={v:g}",
                "dt_factor": f"dt×{v:g}",
                "dtype": "f32" if v == "float32" else "f64",
                "gamma_lme": f"γ={v:g}",
                "remap_every": "no re-map" if v == 0 else f"re-map {v}",
                "tau0": f"τ0={v:g}",
            }.get(k, f"{k}={v}")
        )
    return ", ".join(parts)


def measure(cfg, repeats) -> dict:
    """Warm-up + ``repeats`` identical simulate calls of one configuration; error of the last."""
    sc, p = scenes.get(
        "terzaghi",
        height=HEIGHT,
        spacing=cfg["spacing"],
        gamma_lme=cfg["gamma_lme"],
        remap_every=cfg["remap_every"],
        tau0=cfg["tau0"],
    )
    kw = {
        "dt_factor": cfg["dt_factor"],
        "integrator": cfg["integrator"],
        "stabilization": cfg["stabilization"],
        "dtype": jnp.float32 if cfg["dtype"] == "float32" else None,
        "chunk": CHUNK,
    }
    calls, res, first_pw = [], None, None
    for i in range(1 + repeats):
        n0, s0 = _COMPILES["n"], _COMPILES["s"]
        clock = stopwatch()  # each call timed: its compile count and loop time go with it
        res = otmjax.simulate(sc, p, **kw)
        wall = clock()
        calls.append(
            {
                "wall_s": wall,
                "loop_s": res.info["wall_time_s"],
                "xla_compiles": _COMPILES["n"] - n0,
                "xla_compile_s": _COMPILES["s"] - s0,
            }
        )
        if i == 0:
            first_pw = np.array(res.snapshots[-1]["nodes_pw"])
        if res.info["diverged_at"]:  # a diverged run is not repeated
            break
    snap = res.snapshots[-1]
    depth, pw = depth_profile(sc, snap)
    t = float(snap["t"])
    ref = scenes.terzaghi_reference(sc, p, depth, t)
    load = float(p.load) * float(sc.load_history(t))
    finite = bool(np.all(np.isfinite(pw)))
    reps = calls[1:] or calls
    wall = float(np.median([c["wall_s"] for c in reps]))
    loop = float(np.median([c["loop_s"] for c in reps]))
    div = res.info["diverged_at"]
    out = {
        **cfg,
        "height": HEIGHT,
        "t_end": sc.t_end,
        "t": t,
        "load_at_t": load,
        "n_steps": res.info["n_steps"],
        "steps_run": res.info["steps_run"],
        "dt": res.info["dt"],
        "dt_crit": res.info["dt_crit"],
        "dt_diffusion": res.info["dt_diffusion"],
        "points": sc.n_points,
        "nodes": sc.n_nodes,
        "rel_l2": float(np.linalg.norm(pw - ref) / np.linalg.norm(ref)) if finite and not div else None,
        "max_err_over_load": float(np.max(np.abs(pw - ref)) / load) if finite and not div else None,
        "wall_s": wall,
        "loop_s": loop,
        "us_per_step": None if div and len(calls) == 1 else 1e6 * loop / max(res.info["steps_run"], 1),
        "setup_s": float(np.median([c["wall_s"] - c["loop_s"] for c in reps])),
        "compile_s": calls[0]["wall_s"] - wall if len(calls) > 1 else None,
        "loop_compile_s": calls[0]["loop_s"] - loop if len(calls) > 1 else None,
        "repeat_identical": bool(np.array_equal(first_pw, np.asarray(snap["nodes_pw"]), equal_nan=True)),
        "calls": calls,
        "diverged_at": div,
        "report": res.info["report"],
        "profile": {"depth": depth.tolist(), "pw": np.asarray(pw, float).tolist(), "terzaghi": ref.tolist()},
    }
    return out


def pareto(points):
    """Indices of the points (x, y) not beaten by a cheaper-and-more-accurate one, by increasing x."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], np.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _fmt(v, spec):
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def note(row, base) -> str:
    if row["diverged_at"]:
        return f"**diverged**: {row['report']}"
    bits = []
    if key(row["cfg"]) == key(BASE):
        bits.append("base")
    if row["pareto"]:
        bits.append("Pareto")
    if row["knob"] == "scheme" and row["rel_l2"] is not None and row["rel_l2"] > 5 * base["rel_l2"]:
        bits.append(f"**biased**: {row['rel_l2'] / base['rel_l2']:.0f}× the base error")
    return ", ".join(bits)


def table(rows, base) -> str:
    head = (
        "| knob | value | n_steps | points | rel L2 | max err / load | Δ base | median wall [s] | µs / step | "
        "compile [s] | set-up [s] | note |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['knob_label']} | {r['value_label']} | {r['n_steps']} | {r['points']} | "
            f"{_fmt(r['rel_l2'], '.3e')} | {_fmt(r['max_err_over_load'], '.3e')} | {_fmt(r['diff_base'], '.1e')} | "
            f"{_fmt(r['wall_s'], '.2f')} | {_fmt(r['us_per_step'], '.0f')} | {_fmt(r['compile_s'], '.1f')} | "
            f"{_fmt(r['setup_s'], '.2f')} | {note(r, base)} |"
        )
    return "\n".join(lines)


def convergence(rows):
    """Least-squares slope of log rel L2 vs log h over the spacing sweep, and the slope of each pair."""
    hs = [(r["spacing"], r["rel_l2"]) for r in rows if r["knob"] == "spacing" and r["rel_l2"]]
    hs.sort()
    if len(hs) < 2:
        return None
    h, e = np.log([x[0] for x in hs]), np.log([x[1] for x in hs])
    out = {
        "h": [x[0] for x in hs],
        "rel_l2": [x[1] for x in hs],
        "rate": float(np.polyfit(h, e, 1)[0]),
        "pair_rates": [float((e[i + 1] - e[i]) / (h[i + 1] - h[i])) for i in range(len(h) - 1)],
    }
    # Self-convergence (the discrete solutions' own limit, blind to any model error of the reference):
    # ‖pw_2h − pw_h‖ / ‖Terzaghi‖ on the nodes of the coarser level (they are nodes of the finer one too).
    prof = {r["spacing"]: r["profile"] for r in rows if r["knob"] == "spacing" and r["rel_l2"]}
    diffs = []
    for coarse, fine in zip(out["h"][1:], out["h"][:-1]):
        z, pc, ref = (np.array(prof[coarse][k]) for k in ("depth", "pw", "terzaghi"))
        pf = np.interp(z, prof[fine]["depth"], prof[fine]["pw"])
        diffs.append(
            {"coarse": coarse, "fine": fine, "rel_diff": float(np.linalg.norm(pc - pf) / np.linalg.norm(ref))}
        )
    out["successive_differences"] = diffs
    if len(diffs) >= 2:
        d = np.log([x["rel_diff"] for x in diffs])
        hc = np.log([x["coarse"] for x in diffs])
        out["self_rate"] = float(np.polyfit(hc, d, 1)[0])
    # Terzaghi is quasi-static; the u–pw run carries inertia, so its pw lags the consolidation by a fraction
    # of the travel time H/Vc. Fit that lag δ on the finest profile, then measure every level against
    # Terzaghi at t − δ: what remains is the discretization error.
    finest = prof[out["h"][0]]
    t = next(r["t"] for r in rows if r["knob"] == "spacing" and r["spacing"] == out["h"][0])
    sc, p = scenes.get("terzaghi", height=HEIGHT, spacing=out["h"][0])
    z, pw = np.array(finest["depth"]), np.array(finest["pw"])
    lags = np.linspace(-5e-3, 10e-3, 301)
    errs = [
        np.linalg.norm(pw - scenes.terzaghi_reference(sc, p, z, t - dl)) / np.linalg.norm(pw) for dl in lags
    ]
    lag = float(lags[int(np.argmin(errs))])
    m = _material(p)
    out["lag"] = {"delta_s": lag, "travel_time_s": HEIGHT / m["Vc"], "Vc": m["Vc"], "rel_l2": []}
    for h in out["h"]:
        sc, p = scenes.get("terzaghi", height=HEIGHT, spacing=h)
        z, pw = np.array(prof[h]["depth"]), np.array(prof[h]["pw"])
        ref = scenes.terzaghi_reference(sc, p, z, t - lag)
        out["lag"]["rel_l2"].append(float(np.linalg.norm(pw - ref) / np.linalg.norm(ref)))
    e = np.log(out["lag"]["rel_l2"])
    out["lag"]["rate"] = float(np.polyfit(np.log(out["h"]), e, 1)[0])
    out["lag"]["pair_rates"] = [
        float((e[i + 1] - e[i]) / (np.log(out["h"][i + 1]) - np.log(out["h"][i]))) for i in range(len(e) - 1)
    ]
    return out


def _material(p) -> dict:
    """Undrained wave speed Vc = √((D + Kw/n0)/ρ) (Eq. 14) of the Terzaghi set."""
    E, nu, n0, Kw = (float(getattr(p, k)) for k in ("E", "nu", "n0", "Kw"))
    D = E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    rho = n0 * float(p.rho_w) + (1 - n0) * float(p.rho_s)
    return {"Vc": float(np.sqrt((D + Kw / n0) / rho))}


def summary(rows, base, conv) -> list[str]:
    """One sentence per knob with its measured cost and accuracy relative to the base."""
    out = []
    if conv:
        pairs = ", ".join(f"{a:.2f}" for a in conv["pair_rates"])
        out.append(
            f"- **convergence**: rel L2 ∝ h^{conv['rate']:.2f} over h = "
            f"{', '.join(f'{x:g}' for x in conv['h'])} m (successive pairs: {pairs})."
        )
        if conv.get("successive_differences"):
            sd = ", ".join(
                f"{x['coarse']:g}→{x['fine']:g}: {x['rel_diff']:.2e}" for x in conv["successive_differences"]
            )
            out.append(
                f"- **self-convergence** (‖pw_2h − pw_h‖ / ‖Terzaghi‖ on the coarse nodes): {sd}"
                + (f"; rate h^{conv['self_rate']:.2f}." if "self_rate" in conv else ".")
            )
        lag = conv["lag"]
        out.append(
            f"- **inertial lag**: the finest profile matches Terzaghi at t − {1e3 * lag['delta_s']:.2f} ms "
            f"(H/Vc = {1e3 * lag['travel_time_s']:.2f} ms); against Terzaghi at that t − δ, rel L2 = "
            + ", ".join(f"{e:.2e}" for e in lag["rel_l2"])
            + f" for h = {', '.join(f'{h:g}' for h in conv['h'])} m: "
            f"rate h^{lag['rate']:.2f} (pairs: {', '.join(f'{a:.2f}' for a in lag['pair_rates'])})."
        )
    for knob, label, _ in SWEEPS + (("combo", "combinations", ()),):
        sel = [r for r in rows if r["knob"] == knob and key(r["cfg"]) != key(BASE)]
        if not sel:
            continue
        bits = []
        for r in sel:
            if r["diverged_at"]:
                bits.append(f"{r['value_label']}: diverged")
                continue
            e, w = r["rel_l2"] / base["rel_l2"], r["wall_s"] / base["wall_s"]
            verdict = "same error" if abs(e - 1) < 0.05 else "more accurate" if e < 1 else "less accurate"
            verdict += ", cheaper" if w < 0.95 else ", dearer" if w > 1.05 else ", same time"
            bits.append(
                f"{r['value_label']}: error ×{e:.2f}, wall ×{w:.2f}, loop ×{r['loop_s'] / base['loop_s']:.2f} "
                f"({verdict})"
            )
        out.append(f"- **{label}** (against the base): " + "; ".join(bits) + ".")
    return out


def _place_labels(ax, items):
    """Annotate (x, y, text, colour, bold) points, each at the first of a ring of offsets where its text
    overlaps no marker and no label placed before (greedy; a thin leader line when it sits far away)."""
    from matplotlib.transforms import Bbox

    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    px = [ax.transData.transform((x, y)) for x, y, *_ in items]
    taken = [Bbox.from_bounds(a - 7, b - 7, 14, 14) for a, b in px]
    if ax.get_legend() is not None:
        taken.append(ax.get_legend().get_window_extent(renderer))
    ring = [(6, 4), (6, -13), (-6, 4), (-6, -13)]
    for r in (16, 28, 42, 58):
        ring += [
            (r, r),
            (r, -r - 8),
            (-r, r),
            (-r, -r - 8),
            (0, r + 4),
            (0, -r - 12),
            (1.6 * r, 0),
            (-1.6 * r, 0),
        ]
    for (x, y, text, colour, bold), _ in sorted(zip(items, px), key=lambda t: t[1][0]):
        style = {"fontsize": 8.5, "color": colour, "weight": "bold" if bold else "normal"}
        for dx, dy in ring:
            ha = "left" if dx > 0 else "right" if dx < 0 else "center"
            t = ax.annotate(text, (x, y), xytext=(dx, dy), textcoords="offset points", ha=ha, **style)
            box = t.get_window_extent(renderer).expanded(1.04, 1.15)
            inside = frame.contains(box.x0, box.y0) and frame.contains(box.x1, box.y1)
            if inside and not any(box.overlaps(b) for b in taken):
                break
            t.remove()
        else:
            dx, dy = 6, 4
            ha = "left"
        t = ax.annotate(
            text,
            (x, y),
            xytext=(dx, dy),
            textcoords="offset points",
            ha=ha,
            zorder=5,
            arrowprops=None
            if abs(dx) + abs(dy) < 20
            else {"arrowstyle": "-", "lw": 0.5, "color": colour, "shrinkA": 0, "shrinkB": 4},
            **style,
        )
        taken.append(t.get_window_extent(renderer).expanded(1.04, 1.15))


def _draw(ax, rows, uniq, b, shown, items, sweep_lines=True, unlabelled=()):
    """Markers (and the thin line through each knob's values) of ``uniq`` on ``ax``; labels into ``items``."""
    names = {k: lab for k, lab, _ in SWEEPS}
    if sweep_lines:
        for knob, values in [(k, v) for k, _, v in SWEEPS if k not in ("scheme", "dtype")]:
            line = [
                r
                for v in values
                for r in rows
                if r["knob"] == knob and r["value"] == v and r["rel_l2"] is not None
            ]
            ax.plot(
                [r["wall_s"] for r in line],
                [shown(r) for r in line],
                color=MARKERS[knob][1],
                lw=0.8,
                alpha=0.45,
                zorder=1,
            )
    for knob, (marker, colour) in MARKERS.items():
        sel = [r for r in uniq if r["knob"] == knob and key(r["cfg"]) != key(BASE)]
        if not sel:
            continue
        ax.scatter(
            [r["wall_s"] for r in sel],
            [shown(r) for r in sel],
            marker=marker,
            color=colour,
            s=170 if knob == "combo" else 70,
            label=names.get(knob, "combination"),
            zorder=3,
            edgecolor="k",
            lw=0.5,
        )
        for r in sel:
            if key(r["cfg"]) in unlabelled:
                continue
            text = r["short"] if r["rel_l2"] == shown(r) else f"{r['short']}: {r['rel_l2']:.3g} (off scale ↑)"
            items.append((r["wall_s"], shown(r), text, colour, False))
    ax.scatter([b["wall_s"]], [b["rel_l2"]], marker="X", color="k", s=150, zorder=4, label="base")
    items.append((b["wall_s"], b["rel_l2"], "base", "k", True))


def reading(rows, base, conv) -> list[str]:
    """The short reading: which single-knob changes are free, which buy accuracy, the front, the rate."""
    single = [r for r in rows if r["knob"] not in ("combo",) and key(r["cfg"]) != key(BASE) and r["rel_l2"]]
    e = lambda r: r["rel_l2"] / base["rel_l2"]
    w = lambda r: r["wall_s"] / base["wall_s"]
    name = lambda r: f"{r['knob_label']} {r['value_label']}"
    free = [f"{name(r)} (×{w(r):.2f} time)" for r in single if abs(e(r) - 1) < 0.05 and w(r) < 0.95]
    buys = [f"{name(r)} (error ×{e(r):.2f}, time ×{w(r):.2f})" for r in single if e(r) <= 0.95]
    waste = [f"{name(r)} (×{w(r):.2f} time)" for r in single if abs(e(r) - 1) < 0.05 and w(r) > 1.05]
    worse = [f"{name(r)} (error ×{e(r):.2f}, time ×{w(r):.2f})" for r in single if e(r) >= 1.05]
    div = [name(r) for r in rows if r["diverged_at"]]
    pts = list({key(r["cfg"]): r for r in rows if r["rel_l2"] is not None}.values())
    front = [pts[i] for i in pareto([(r["wall_s"], r["rel_l2"]) for r in pts])]
    out = [
        f"- Free (same error within 5 %, cheaper): {'; '.join(free) or 'none'}.",
        f"- Buy accuracy: {'; '.join(buys) or 'none'}.",
        f"- Cost time for nothing: {'; '.join(waste) or 'none'}.",
        f"- Less accurate: {'; '.join(worse) or 'none'}.",
    ]
    if div:
        out.append(f"- Diverged: {'; '.join(div)}.")
    out.append(
        "- Pareto front (cheapest first): "
        + "; ".join(
            f"{r['short'] if r['knob'] == 'combo' else name(r)} ({r['wall_s']:.2f} s, {r['rel_l2']:.2e})"
            for r in front
        )
        + "."
    )
    if conv and "lag" in conv:
        lag = conv["lag"]
        diffs = ", ".join(f"{x['rel_diff']:.1e}" for x in conv["successive_differences"])
        out.append(
            f"- Convergence: against Terzaghi the local rates are "
            f"{', '.join(f'{a:.2f}' for a in conv['pair_rates'])} (finest pair first; fit h^{conv['rate']:.2f}), "
            f"yet the discrete solutions keep converging (successive differences {diffs}). The finest profile "
            f"matches Terzaghi delayed by {1e3 * lag['delta_s']:.2f} ms (H/Vc = {1e3 * lag['travel_time_s']:.2f} ms: "
            f"the inertia a quasi-static solution lacks) to {lag['rel_l2'][0]:.1e}; against that delayed "
            f"solution the rates are {', '.join(f'{a:.2f}' for a in lag['pair_rates'])} (fit h^{lag['rate']:.2f})."
        )
    return out


def plot(rows, path, machine):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    seen, uniq = set(), []
    for r in rows:  # the base appears in every sweep: draw it once
        if r["rel_l2"] is not None and key(r["cfg"]) not in seen:
            seen.add(key(r["cfg"]))
            uniq.append(r)
    b = next(r for r in uniq if key(r["cfg"]) == key(BASE))
    # Errors far above the rest (a biased scheme) are drawn at the top edge, labelled with their value.
    inlier = [r["rel_l2"] for r in uniq if r["rel_l2"] <= 20 * b["rel_l2"]]
    y_lo, y_hi = 0.7 * min(inlier), 2.2 * max(inlier)
    shown = lambda r: min(r["rel_l2"], 0.8 * y_hi)
    fig, (ax, zx) = plt.subplots(1, 2, figsize=(19, 8.5), gridspec_kw={"width_ratios": [1.45, 1]})
    # The runs within a few tens of per cent of the base in time and error get a linear zoom on the right
    # (and their labels there only).
    box = (0.3 * b["wall_s"], 1.3 * b["wall_s"], 0.9 * b["rel_l2"], 1.12 * b["rel_l2"])
    near = [r for r in uniq if box[0] <= r["wall_s"] <= box[1] and box[2] <= r["rel_l2"] <= box[3]]
    items = []
    _draw(ax, rows, uniq, b, shown, items, unlabelled={key(r["cfg"]) for r in near})
    front = [uniq[i] for i in pareto([(r["wall_s"], r["rel_l2"]) for r in uniq])]
    ax.step(
        [r["wall_s"] for r in front],
        [r["rel_l2"] for r in front],
        where="post",
        color="k",
        lw=1.3,
        ls="--",
        zorder=2,
        label="Pareto front",
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(y_lo, y_hi)
    walls = [r["wall_s"] for r in uniq]
    ax.set_xlim(min(walls) / 1.6, max(walls) * 1.6)
    ax.set_xlabel("wall time of one simulate call, median of repeats after a warm-up [s]")
    ax.set_ylabel("relative L2 error of pw along depth vs Terzaghi")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=9, loc="upper right")
    ax.set_title(
        "all runs (thin lines join the values of one knob; dashed: Pareto front; dotted box: zoomed "
        "on the right)",
        fontsize=10,
    )
    zitems = []
    _draw(zx, rows, near, b, shown, zitems, sweep_lines=False)
    zx.set_xlim(box[0], box[1])
    zx.set_ylim(box[2], box[3])
    zx.grid(True, alpha=0.3)
    zx.set_xlabel("wall time [s] (linear)")
    zx.set_ylabel("relative L2 error (linear)")
    zx.set_title("zoom on the runs near the base (dotted box on the left)", fontsize=10)
    ax.add_patch(
        Rectangle(
            (box[0], box[2]), box[1] - box[0], box[3] - box[2], fill=False, ec="0.5", lw=0.8, ls=":", zorder=1
        )
    )
    bad = [r for r in rows if r["rel_l2"] is None]
    if bad:
        fig.text(
            0.01,
            0.01,
            "not shown: "
            + "; ".join(
                f"{r['short']} diverged at step {r['diverged_at']['step']}, t = {r['diverged_at']['t']:.3g} s "
                f"({r['diverged_at']['check']})"
                for r in bad
            ),
            fontsize=8,
        )
    fig.suptitle(
        f"otmjax speed–accuracy: Terzaghi column H = {HEIGHT} m (T_v ≈ 0.3); base = leapfrog + adaptive "
        f"τ0 0.5, h 0.125 m, dt×0.8, f64, γ 1.8, re-map every step; {machine['cpu_count']}-core CPU, "
        f"JAX {machine['jax']}, load average {machine['load_average_start'][0]:.1f} → "
        f"{machine['load_average_end'][0]:.1f}",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    _place_labels(ax, items)
    _place_labels(zx, zitems)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def short_label(knob, value) -> str:
    if knob == "spacing":
        return f"h={value:g}"
    if knob == "dt_factor":
        return f"dt×{value:g}"
    if knob == "dtype":
        return "f32" if value == "float32" else "f64"
    if knob == "gamma_lme":
        return f"γ={value:g}"
    if knob == "remap_every":
        return "no re-map" if value == 0 else f"re-map {value}"
    if knob == "scheme":
        return value_label(knob, value)
    return combo_label(value)


def _source_version() -> dict:
    """Git HEAD of the checkout, whether otmjax/ has uncommitted changes, and a hash of its sources."""
    import hashlib
    import subprocess

    root = Path(__file__).resolve().parent.parent

    def git(*a):
        try:
            return subprocess.run(
                ["git", *a], check=False, cwd=root, capture_output=True, text=True, timeout=10
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    digest = hashlib.sha256()
    for f in sorted((root / "otmjax").rglob("*.py")):
        digest.update(f.read_bytes())
    return {
        "git_head": git("rev-parse", "HEAD"),
        "dirty": bool(git("status", "--porcelain", "--", "otmjax")),
        "otmjax_sha256": digest.hexdigest()[:16],
    }


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument(
        "--only",
        default="",
        help="comma-separated knobs (spacing, dt_factor, dtype, gamma_lme, "
        "remap_every, scheme, combo); default all",
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed calls after the warm-up (default 3)")
    ap.add_argument("--out", default=str(RESULTS), help="output folder (default benchmarks/results)")
    ap.add_argument(
        "--from-json",
        action="store_true",
        help="no runs: redraw the PNG and rewrite the markdown from OUT/speed_accuracy.json",
    )
    args = ap.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_json:
        result = json.loads((out / "speed_accuracy.json").read_text())
        report(result, _rows_from_json(result), out)
        return
    since_start = stopwatch()
    extra = {  # what harness.machine() lacks (cpu, cpu_count, platform, python, jax, ... come from it)
        "numpy": np.__version__,
        "devices": [str(d) for d in jax.devices()],
        "load_average_start": load_average(),
    }

    # Process cold start (JAX's own first-use costs) on a tiny run, so that it is not billed to the base.
    clock = stopwatch()
    sc, p = scenes.get("terzaghi", height=HEIGHT, spacing=0.5)
    otmjax.simulate(sc, p, t_end=0.01, chunk=CHUNK)
    extra["process_cold_start_s"] = clock()

    plan = [("base", None, BASE)]
    for knob, _, values in SWEEPS:
        if not only or knob in only:
            plan += [(knob, v, config(**{knob: v})) for v in values]
    if not only or "combo" in only:
        plan += [("combo", c, config(**c)) for c in COMBOS]
    runs = {}
    rows = []
    for knob, value, cfg in plan:
        k = key(cfg)
        if k not in runs:
            runs[k] = measure(cfg, args.repeats)
            m = runs[k]
            print(
                f"{knob}={value!r}: rel_l2 {m['rel_l2']}, wall {m['wall_s']:.2f} s, loop {m['loop_s']:.2f} s, "
                f"{m['us_per_step'] or float('nan'):.0f} µs/step, compile {m['compile_s']}, n_steps {m['n_steps']}, "
                f"xla compiles {[c['xla_compiles'] for c in m['calls']]}, load {load_average()[0]:.1f}, "
                f"{m['report'] or ''} [{since_start():.0f} s]",
                flush=True,
            )
        if knob == "base":
            continue
        labels = {kk: lab for kk, lab, _ in SWEEPS}
        rows.append(
            {
                **runs[k],
                "knob": knob,
                "value": value,
                "cfg": cfg,
                "knob_label": labels.get(knob, "combination"),
                "value_label": combo_label(value) if knob == "combo" else value_label(knob, value),
                "short": short_label(knob, value),
            }
        )
    base = {**runs[key(BASE)], "cfg": BASE}
    if not rows:
        rows.append(
            {
                **base,
                "knob": "base",
                "value": None,
                "knob_label": "base",
                "value_label": "base",
                "short": "base",
            }
        )
    pts = list({key(r["cfg"]): r for r in rows if r["rel_l2"] is not None}.values())
    front = {key(pts[i]["cfg"]) for i in pareto([(r["wall_s"], r["rel_l2"]) for r in pts])}
    for r in rows:
        r["pareto"] = key(r["cfg"]) in front
        same_nodes = r["rel_l2"] is not None and r["spacing"] == BASE["spacing"]
        r["diff_base"] = (
            float(
                np.linalg.norm(np.subtract(r["profile"]["pw"], base["profile"]["pw"]))
                / np.linalg.norm(base["profile"]["terzaghi"])
            )
            if same_nodes
            else None
        )
    conv = convergence(rows)
    total = since_start()
    extra["load_average_end"] = load_average()
    extra["source"] = _source_version()
    f32 = next((r for r in rows if r["knob"] == "dtype" and r["value"] == "float32"), None)
    compile_check = {
        "first_call_xla_compiles": base["calls"][0]["xla_compiles"],
        "repeat_call_xla_compiles": [c["xla_compiles"] for c in base["calls"][1:]],
        "repeat_call_xla_compile_s": [c["xla_compile_s"] for c in base["calls"][1:]],
        "first_call_loop_s": base["calls"][0]["loop_s"],
        "repeat_loop_s": [c["loop_s"] for c in base["calls"][1:]],
        "setup_s_per_repeat_call": base["setup_s"],
        "all_repeats_identical": all(r["repeat_identical"] for r in runs.values()),
    }
    result = {
        "machine": machine() | extra,
        "height": HEIGHT,
        "base": BASE,
        "chunk": CHUNK,
        "repeats": args.repeats,
        "total_script_s": total,
        "convergence": conv,
        "compile_check": compile_check,
        "float32_vs_float64": None
        if f32 is None
        else {
            "wall_ratio": f32["wall_s"] / base["wall_s"],
            "loop_ratio": f32["loop_s"] / base["loop_s"],
            "rel_l2_f32": f32["rel_l2"],
            "rel_l2_f64": base["rel_l2"],
        },
        "rows": [{k: v for k, v in r.items() if k != "cfg"} for r in rows],
    }
    write_results("speed_accuracy", result, directory=out)
    report(result, rows, out)


def _rows_from_json(result) -> list[dict]:
    """The rows of a saved result with their configuration (and tuple-valued schemes) restored."""
    rows = []
    for r in result["rows"]:
        r = dict(r)
        if r["knob"] == "scheme":
            r["value"] = tuple(r["value"])
        elif r["knob"] == "combo":
            r["value"] = {k: tuple(v) if k == "scheme" else v for k, v in r["value"].items()}
        r["cfg"] = {k: r[k] for k in BASE}
        rows.append(r)
    return rows


def report(result, rows, out):
    """Write the PNG and the markdown (table + measured ratios) of a result; print the table."""
    machine, conv, compile_check = result["machine"], result["convergence"], result["compile_check"]
    total = result["total_script_s"]
    base = {**next(r for r in rows if key(r["cfg"]) == key(BASE)), "cfg": BASE}
    plot(rows, out / "speed_accuracy.png", machine)
    tab = table(rows, base)
    lines = summary(rows, base, conv)
    md = [
        f"# Speed–accuracy of the solver's knobs (Terzaghi column, H = {HEIGHT} m)",
        "",
        (
            f"`python -m benchmarks.speed_accuracy`: JAX {machine['jax']}, {machine['cpu_count']} cores, load average "
            f"{machine['load_average_start'][0]:.1f} → {machine['load_average_end'][0]:.1f}, total {total:.0f} s. "
            f"otmjax {machine['source']['git_head'][:7]}"
            f"{' + uncommitted changes' if machine['source']['dirty'] else ''}. "
            f"Base: leapfrog + adaptive, τ0 0.5, h 0.125 m, dt_factor 0.8, float64, γ 1.8, re-map every step; "
            f"t_end {base['t_end']:g} s (T_v ≈ 0.3). Median of {result['repeats']} calls after a warm-up; "
            "wall = the whole simulate call, µs / step = the time-stepping loop alone / n_steps, compile = first "
            "call − median, set-up = host work before the loop per repeated call; Δ base = ‖pw − pw_base‖ / ‖Terzaghi‖ "
            "(same nodes only)."
        ),
        "",
        tab,
        "",
        "![speed–accuracy](speed_accuracy.png)",
        "",
        "Reading (from the numbers above):",
        "",
        *reading(rows, base, conv),
        "",
        "Measured ratios:",
        "",
        *lines,
        "",
        (
            f"Recompilation: the first base call ran {compile_check['first_call_xla_compiles']} XLA compilations, "
            f"each repeated call {compile_check['repeat_call_xla_compiles']} "
            f"({', '.join(f'{s:.2f}' for s in compile_check['repeat_call_xla_compile_s'])} s of compiling); the "
            f"loop took {compile_check['first_call_loop_s']:.2f} s in the first call and "
            f"{', '.join(f'{s:.2f}' for s in compile_check['repeat_loop_s'])} s after; set-up "
            f"{base['setup_s']:.2f} s per repeated call. Repeated calls bit-identical: "
            f"{compile_check['all_repeats_identical']}."
        ),
        "",
        "More on what each knob costs and buys: benchmarks/README.md (Speed–accuracy).",
        "",
    ]
    (out / "speed_accuracy.md").write_text("\n".join(md))
    print(tab)
    print("\n".join(lines))
    print(f"total {total:.0f} s")


if __name__ == "__main__":
    main()
