"""Plots people would rather look at than read: pw along depth, probe histories, point fields."""

from __future__ import annotations

import numpy as np


def depth_profile(scene, snapshot, field="nodes_pw"):
    """(depth, values) of a nodal field on the scene's vertical profile line, sorted by depth (``nodes_pw``:
    the pw field at the nodes; ``nodes_pw_coefficients``: the LME coefficients)."""
    x0 = scene.profile_x if scene.profile_x is not None else float(np.median(scene.nodes[:, 0]))
    on = np.abs(scene.nodes[:, 0] - x0) < 1e-9 * max(1.0, abs(x0))
    top = scene.nodes[:, 1].max()
    depth = top - scene.nodes[on, 1]
    order = np.argsort(depth)
    return depth[order], np.asarray(snapshot[field])[on][order]


def coefficients_key(snapshot) -> str:
    """The snapshot's key of the nodal LME coefficients (files written before the nodal field was added
    hold them as ``nodes_pw``)."""
    return "nodes_pw_coefficients" if "nodes_pw_coefficients" in snapshot else "nodes_pw"


def field_profile(scene, params, snapshot, depth=201, read=None):
    """(depth, pw) of the pw *field* along the scene's vertical profile line (initial configuration, as the
    probes read it) at ``depth`` [m] below the top (or that many even depths): the values the solution has
    there, unlike the nodal LME coefficients (``depth_profile``), which LME does not interpolate. ``read``
    (default the scene's ``probe_reading``): "field", Σ N_a pw_a; "points", a quadratic fit through the
    nearest material points (``step.point_field_weights``), without the equal-order mode."""
    from .stabilization import get
    from .step import build_model, check_reading, field_weights, point_field_weights

    read = check_reading(read or scene.probe_reading, "read")
    x0 = scene.profile_x if scene.profile_x is not None else float(np.median(scene.nodes[:, 0]))
    top, bottom = scene.nodes[:, 1].max(), scene.nodes[:, 1].min()
    depth = np.linspace(0.0, top - bottom, depth) if np.ndim(depth) == 0 else np.asarray(depth, float)
    positions = np.stack([np.full(len(depth), x0), top - depth], axis=1)
    if read == "points":
        W, idx = point_field_weights(scene, positions)
        return depth, (W * points_pw(scene, params, snapshot)[idx]).sum(1)
    model = build_model(scene, params, get("none"))
    N, nbr = field_weights(scene, params, model.grid, positions)
    pw = np.einsum("qk,qk->q", np.asarray(N), np.asarray(snapshot[coefficients_key(snapshot)])[np.asarray(nbr)])
    return depth, pw


def points_pw(scene, params, snapshot):
    """The snapshot's pw at the points; for one holding only the nodal coefficients (a file from before the
    points were written), the coefficients interpolated at the points of the initial configuration."""
    if "points_pw" in snapshot:
        return np.asarray(snapshot["points_pw"])
    import jax.numpy as jnp

    from .stabilization import get
    from .step import build_model, rest_state

    model = build_model(scene, params, get("none"))
    state = rest_state(model, params)
    return np.asarray(model.stencil(state).interpolate(jnp.asarray(snapshot[coefficients_key(snapshot)], state.pw.dtype)))


def run_status(info) -> str:
    """"" for a completed run, else ": diverged at t = … s" / ": interrupted at t = … s"."""
    for key, word in (("diverged_at", "diverged"), ("interrupted", "interrupted")):
        if info.get(key) is not None:
            return f": {word} at t = {info[key]['t']:.4g} s"
    return ""


def plot_profile(path, scene, params, result, *, reference=None, title=None):
    """The pw field along depth at the last snapshot (line), the nodal LME coefficients (faint markers,
    labelled as such) and ``reference(depth, t)`` (e.g. Terzaghi) if given."""
    plt = pyplot()
    snap = last_finite(result)
    depth, pw = field_profile(scene, params, snap)
    node_depth, coeff = depth_profile(scene, snap)
    fig, ax = plt.subplots(figsize=(4.5, 6))
    ax.plot(pw, depth, "-", lw=1.6, label=f"otmjax pw field ({result.info['integrator']}, "
            f"{result.info['stabilization']})")
    ax.plot(coeff, node_depth, "o", ms=3, mfc="none", alpha=0.5, color="C0",
            label="nodal LME coefficients (not point values)")
    if reference is not None:
        z = np.linspace(0.0, depth.max(), 400)
        ax.plot(reference(z, snap["t"]), z, "k--", lw=1, label="Terzaghi (analytic)")
    ax.invert_yaxis()
    ax.set_xlabel("pore pressure pw [Pa]")
    ax.set_ylabel("depth [m]")
    status = run_status(result.info)  # on its own line: "diverged at t = ..." would not fit beside the rest
    ax.set_title(title or f"{scene.name}: t = {snap['t']:.4g} s" + (f"\n{status[2:]}" if status else ""),
                 fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def pyplot():
    """matplotlib.pyplot on the Agg backend: figures to files, no display needed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def last_finite(result) -> dict:
    """The last snapshot whose pore pressures are all finite (a diverged run ends with a bad one)."""
    good = [s for s in result.snapshots if np.all(np.isfinite(s["nodes_pw"]))]
    return good[-1] if good else result.snapshots[0]


FIELD_LABELS = {"points_pw": "pw [Pa]", "nodes_pw": "pw [Pa]", "points_eps_p": "εᵖ [-]", "points_J": "J [-]"}


def draw_points(ax, snapshot, field="points_pw", *, spacing=None, cmap=None, vmin=None, vmax=None, label=None):
    """Material points (or, for a ``nodes_*`` field, the nodes) of ``snapshot`` at their current positions,
    as squares coloured by ``field``.

    ``spacing``: their typical distance [m] (marker size); default from their bounding box and count.
    Returns the colour mappable (a colour bar labelled ``label`` is added).
    """
    x = np.asarray(snapshot["nodes_x" if field.startswith("nodes_") else "points_x"])
    values = np.asarray(snapshot[field])
    if spacing is None:
        spacing = float(np.sqrt(np.prod(np.ptp(x, axis=0)) / len(x)))
    ax.set_aspect("equal")
    pad = 0.5 * spacing
    ax.set_xlim(x[:, 0].min() - pad, x[:, 0].max() + pad)
    ax.set_ylim(x[:, 1].min() - pad, x[:, 1].max() + pad)
    ax.figure.canvas.draw()  # fixes the axes box so that metres map to points
    width_pt = ax.get_window_extent().width * 72.0 / ax.figure.dpi
    per_metre = width_pt / np.ptp(ax.get_xlim())
    default = "magma_r" if field.endswith("eps_p") else "viridis"
    mappable = ax.scatter(x[:, 0], x[:, 1], c=values, s=(spacing * per_metre) ** 2, marker="s", linewidths=0.4,
                          edgecolors="face", cmap=cmap or default, vmin=vmin, vmax=vmax)
    ax.figure.colorbar(mappable, ax=ax, label=label or FIELD_LABELS.get(field, field), shrink=0.85)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return mappable


def draw_histories(ax, result, quantity="pw", component=None, *, label_prefix="", **style):
    """Probe histories of ``result``: ``quantity`` "pw" [Pa] or "u" [m] (``component`` 0 = x, 1 = y)."""
    t = np.asarray(result.times)
    for name, rec in result.probes.items():
        values = np.asarray(rec[quantity])
        if component is not None:
            values = values[:, component]
        ax.plot(t, values, label=f"{label_prefix}{name}", **style)
    ax.set_xlabel("t [s]")
    ax.set_ylabel({"pw": "pw [Pa]", "u": "u [m]"}[quantity] + ("" if component is None else f" ({'xyz'[component]})"))


def plot_points(path, result, field="points_pw", *, title=None, label=None):
    """A coloured map of a material-point field at the last finite snapshot, to ``path``."""
    plt = pyplot()
    snap = last_finite(result)
    fig, ax = plt.subplots(figsize=(6, 5))
    draw_points(ax, snap, field, label=label)
    ax.set_title(title or f"t = {snap['t']:.4g} s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_overview(path, scene, result, *, title=None):
    """pw at the nodes and, where the run yielded, εᵖ at the points (last finite snapshot), and the probes'
    pw histories. pw is drawn at the nodes because that is where the equal-order checkerboard lives: the
    LME interpolation to the points averages it out."""
    plt = pyplot()
    snap = last_finite(result)
    fields = ["nodes_pw"] + (["points_eps_p"] if np.any(np.asarray(snap["points_eps_p"]) > 0) else [])
    fig, axes = plt.subplots(1, len(fields) + 1, figsize=(5.2 * (len(fields) + 1), 4.6))
    for ax, field in zip(axes, fields):
        on_points = field.startswith("points_")
        spacing = float(np.sqrt(np.median(scene.volumes))) if on_points else scene.h_min
        draw_points(ax, snap, field, spacing=spacing)
        where = "points" if on_points else "nodes"
        ax.set_title(f"{FIELD_LABELS[field].split()[0]} ({where}) at t = {snap['t']:.4g} s")
    draw_histories(axes[-1], result)
    axes[-1].legend(fontsize=8)
    axes[-1].set_title("probes")
    info = result.info
    fig.suptitle(title or f"{scene.name} ({info['integrator']}, {info['stabilization']}){run_status(info)}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
