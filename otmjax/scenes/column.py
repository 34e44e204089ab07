"""1-D consolidation columns posed in 2-D plane strain (paper §5.1, REFERENCE.md A and D.1)."""

from __future__ import annotations

import numpy as np

from .. import analytic
from ..layouts import axis
from ..loads import Ramp
from ..params import Params
from ..scene import Scene
from .structured import grid_layout

# Sabetamal et al. layout used by the paper (§5.1): 0.25 m in the top metre, 0.5 m below.
PAPER_SPACING = ((9.0, 0.5), (1.0, 0.25))
PAPER_RAMP = Ramp(7.5)  # our reading of §5.1: the load reaches Pmax at t0 = 7.5 s (REFERENCE A.1)
OEDOMETER_RAMP = Ramp(0.1)  # the oedometer's plate force: fast against consolidation, slow against waves


def column(
    params: Params,
    *,
    name: str = "column",
    height: float = 10.0,
    width: float = 1.0,
    spacing=PAPER_SPACING,
    width_spacing: float | None = None,
    load_history=PAPER_RAMP,
    t_end: float = 7.5,
    material=None,
    points_per_cell: int = 1,
    probe_depths=(0.25, 0.5, 1.0, 2.0, 5.0, 10.0),
    snapshot_times=(),
    remap_every: int = 20,
    neighbor_every: int = 5,
    capacity_slack: float = 1.1,
    layers=(),
    layer_materials=None,
    **scene_options,
) -> Scene:
    """A column of ``height`` × ``width`` m: sides fixed horizontally, base fixed vertically, drained top
    loaded by a pressure ``params.load × load_history(t)``, impermeable sides and base.

    ``spacing``: a float (uniform) or ((length, spacing), ...) segments from the base up.
    ``width_spacing``: horizontal spacing (default: the finest vertical spacing).
    Probes ``z=<depth>`` sit on the centre line at the given depths below the top.
    ``remap_every``: LME re-map cadence in steps; ``neighbor_every``: neighbour search every this many
    re-maps. A column deforms by far less than a nodal spacing, so the defaults re-map every 20 steps,
    search every 100 and leave 10 % spare neighbour slots (``capacity_slack``; overflow would be
    reported). Measured on the paper's column to 7.5 s: re-mapping every 10 or 20 steps instead of every
    step changes max pw and the errors against Terzaghi by < 1e-7 relative; the run takes 97 s every
    step, 33 s every 10 (loaded machine), 20.2 s every 10 and 18.7 s every 20 (quiet machine);
    pass ``remap_every=1`` for large deformation.

    ``layers``: ((name, thickness), ...) from the top down, summing to ``height``: the scene's regions (a
    point belongs to the layer its centre lies in; put interfaces on node lines so cells do not straddle
    them), with per-layer parameters in ``Params.regions`` ("k@clay") and laws in ``layer_materials``
    {name: law}.
    """
    from ..materials import EhlersEipper

    ys = axis(float(spacing), length=height) if np.ndim(spacing) == 0 else axis(spacing)
    if abs(ys[-1] - height) > 1e-9 * height:
        raise ValueError(f"column spacing segments sum to {ys[-1]:g} m, but height = {height:g} m")
    hx = width_spacing or float(np.min(np.diff(ys)))
    xs = axis(float(hx), length=width)
    lay = grid_layout(xs, ys, points_per_cell)  # its sides, boundary integrals and per-point spacing
    nodes = lay.nodes
    left, right, base, top = (lay.nodes_on(side) for side in ("left", "right", "base", "top"))
    fixed = np.stack([left | right, base], axis=1)
    traction = np.zeros_like(nodes)
    traction[top, 1] = -lay.integral("top")[top, 1]  # pressure q on the top: f = -q ∮ N n dΓ per unit q
    probes = tuple((f"z={z:g}", (width / 2.0, height - z)) for z in probe_depths if 0 <= z <= height)
    material = material or EhlersEipper()
    return Scene(**_layers(layers, layer_materials or {}, material, height, lay.points[:, 1], ys),
        name=name, nodes=nodes, points=lay.points, volumes=lay.volumes,
        point_spacing=lay.point_spacing, fixed=fixed, drained=top, traction=traction,
        boundary=lay.boundary,
        material=material, load_history=load_history, probes=probes,
        snapshot_times=tuple(snapshot_times), t_end=t_end, remap_every=remap_every, neighbor_every=neighbor_every,
        capacity_slack=capacity_slack, profile_x=_nearest(xs, width / 2.0), **scene_options,
    )


def _layers(layers, laws: dict, material, height: float, y, ys) -> dict:
    """Scene region options of a layered column (``column(layers=...)``)."""
    if not layers:
        if laws:
            raise ValueError("layer_materials given without layers")
        return {}
    from ..regions import layer_index

    names = tuple(str(n) for n, _ in layers)
    point_region = layer_index(layers, height, y, ys)
    unknown = sorted(set(laws) - set(names))
    if unknown:
        raise ValueError(f"layer_materials names layer(s) {unknown} not in layers {list(names)}")
    region_laws = tuple(laws.get(n, material) for n in names)
    return {"regions": names, "point_region": point_region,
            "region_materials": region_laws if any(m != material for m in region_laws) else ()}


def _tributary(x):
    """Trapezoid-rule weights of nodes at positions x along a line (the lumped boundary integral of N)."""
    order = np.argsort(x)
    xs = x[order]
    w = np.zeros_like(xs)
    w[1:] += 0.5 * np.diff(xs)
    w[:-1] += 0.5 * np.diff(xs)
    out = np.empty_like(w)
    out[order] = w
    return out


def _nearest(xs, x):
    return float(xs[np.argmin(np.abs(xs - x))])


def consolidation(**overrides):
    """The paper's §5.1 column with Table 1 parameters; load ramped to 100 Pa at 7.5 s; t_end 7.5 s.

    Table 1 (REFERENCE A.1): E = 4 MPa, ν = 0.2857, n = 0.363, k = 1e-5 m/s, Kw = 2.2e10 Pa (read as
    2.2·10⁴ MPa), ρw = 1000, ρs = 2700 kg/m³, rigid grains. Pmax = 100 Pa and the ramp to 7.5 s are
    our reading of the garbled text (REFERENCE A.1); LME γ = 1.8 and τ0 are ours (not in the paper).
    """
    params, opts = _split(Params(), overrides)
    opts.setdefault("name", "consolidation")
    opts.setdefault("snapshot_times", (0.05, 0.5, 2.0, 7.5))
    return column(params, **opts), params


def terzaghi_params() -> Params:
    """REFERENCE D.1 test set ([Y25] Table 1): E = 30 MPa, ν = 0.2, n = 0.3, k = 1e-3 m/s, Kf = 100 MPa,
    ρs = 2000, ρw = 1000 kg/m³, load 5 kPa."""
    return Params(E=30e6, nu=0.2, n0=0.3, k=1e-3, Kw=1e8, rho_s=2000.0, rho_w=1000.0, load=5000.0)


def terzaghi(**overrides):
    """The D.1 Terzaghi set on a uniform 0.25 m column, load ramped over t0 = 2 s; t_end at T_v ≈ 0.3.

    t_end scales with ``height``² but the ramp stays D.1's 2 s, so below H ≈ 4.5 m (t_end < 2 s) the load
    is still rising at t_end; the reference (``terzaghi_reference``) follows the ramp either way. Pass
    ``load_history=Ramp(t0)`` (``otmjax.loads``) for another ramp.
    """
    params, opts = _split(terzaghi_params(), overrides)
    c_v = analytic.consolidation_coefficient(float(params.E), float(params.nu), float(params.n0),
                                             float(params.Kw), float(params.k), float(params.rho_w))
    height = opts.get("height", 10.0)
    opts.setdefault("name", "terzaghi")
    opts.setdefault("spacing", 0.25)
    opts.setdefault("load_history", Ramp(2.0))
    opts.setdefault("t_end", round(0.3 * height**2 / c_v, 3))
    return column(params, **opts), params


def oedometer_column(params: Params, *, force=None, tangential: str = "fixed", name: str = "oedometer",
                     height: float = 2.0, width: float = 0.25, spacing=0.125, load_history=OEDOMETER_RAMP,
                     t_end: float = 1.0, probe_depths=(0.0, 0.25, 0.5, 1.0, 2.0), layers=(), layer_materials=None,
                     **column_options) -> Scene:
    """A ``column`` loaded through a rigid plate under force control on its drained top (a porous stone):
    the plate pushes with ``force × load_history(t)`` [N/m] (default: ``params.load`` × the width, the
    column's pressure), its settlement is an unknown of the step, recorded with its reaction
    (``Result.plates["plate"]``); impermeable base and sides, base fixed, sides fixed horizontally."""
    import dataclasses

    from ..plates import Plate

    scene = column(params, name=name, height=height, width=width, spacing=spacing, load_history=load_history,
                   t_end=t_end, probe_depths=probe_depths, layers=layers, layer_materials=layer_materials,
                   **column_options)
    top = np.flatnonzero(np.abs(scene.nodes[:, 1] - scene.nodes[:, 1].max()) < 1e-9)
    width = float(np.ptp(scene.nodes[:, 0]))
    amplitude = float(params.load) * width if force is None else float(force)
    plate = Plate("plate", top, "+y", amplitude, load_history, tangential)
    return dataclasses.replace(scene, traction=np.zeros_like(scene.traction), plates=(plate,))


def oedometer(**overrides):
    """An oedometer: the D.1 set on a 2 m sample under a rigid plate (force control, ramped over 0.1 s),
    drained top; t_end at T_v = 1."""
    params, opts = _split(terzaghi_params(), overrides)
    c_v = analytic.consolidation_coefficient(float(params.E), float(params.nu), float(params.n0),
                                             float(params.Kw), float(params.k), float(params.rho_w))
    opts.setdefault("t_end", round(opts.get("height", 2.0) ** 2 / c_v, 3))
    return oedometer_column(params, **opts), params


def terzaghi_reference(scene: Scene, params: Params, depth, t):
    """Analytic ramp (or step) solution for a column scene at depths ``depth`` [m] and time t."""
    p = {k: float(getattr(params, k)) for k in ("E", "nu", "n0", "Kw", "k", "rho_w")}
    H = float(scene.nodes[:, 1].max() - scene.nodes[:, 1].min())
    c_v = analytic.consolidation_coefficient(p["E"], p["nu"], p["n0"], p["Kw"], p["k"], p["rho_w"])
    g_le = analytic.loading_efficiency(p["E"], p["nu"], p["n0"], p["Kw"])
    hist = scene.load_history
    q0 = float(params.load)
    if isinstance(hist, Ramp):
        return analytic.terzaghi_ramp(depth, t, H=H, c_v=c_v, q0=q0, t0=hist.t0, g_le=g_le)
    return analytic.terzaghi_step(depth, t, H=H, c_v=c_v, q0=q0, g_le=g_le)


def _split(params: Params, overrides: dict):
    """Separate Params fields from scene-builder options in ``overrides``."""
    from ..params import field_names

    names = set(field_names())
    changes = {k: v for k, v in overrides.items() if k in names}
    opts = {k: v for k, v in overrides.items() if k not in names}
    return params.replace(**changes) if changes else params, opts


def profile_metrics(scene: Scene, params: Params, snapshot, *, field: bool = True, read: str = "field") -> dict:
    """Accuracy measures of a column's pw-along-depth profile at one snapshot, at the depths of the nodes
    on the centre line: of the pw field there (default; read as ``read`` says: "field", Σ N_a pw_a, what
    the README's column tables measured, or "points", what probes read by default) or, ``field=False``, of
    the nodal LME coefficients (which LME does not interpolate: they carry modes the field does not show).

    ``max_over_load``, ``min_pw`` [Pa], ``oscillation`` (excess total variation / load,
    ``analytic.oscillation_measure``), the largest error against Terzaghi below 1 m and 2 m depth [Pa]
    and the boundary-layer values at 0.25 and 0.5 m depth with Terzaghi's.
    """
    from ..plotting import coefficients_key, depth_profile, field_profile

    depth, pw = depth_profile(scene, snapshot, coefficients_key(snapshot))
    if field:
        depth, pw = field_profile(scene, params, snapshot, depth, read=read)
    t = snapshot["t"]
    load = float(params.load) * float(scene.load_history(t))
    ref = terzaghi_reference(scene, params, depth, t)
    err = np.abs(pw - ref)
    out = {
        "t": t, "load": load, "max_over_load": float(pw.max() / load), "min_pw": float(pw.min()),
        "oscillation": analytic.oscillation_measure(depth, pw, load),
        "err_below_1m": float(err[depth >= 1.0 - 1e-9].max()), "err_below_2m": float(err[depth >= 2.0 - 1e-9].max()),
    }
    for z in (0.25, 0.5):
        i = int(np.argmin(np.abs(depth - z)))
        out[f"pw_{z:g}m"], out[f"terzaghi_{z:g}m"] = float(pw[i]), float(ref[i])
    return out
