"""Breuer / Markert 2-D pulse on a saturated half-space (REFERENCE.md B.3), a dynamic check with data.

Everything but the layout is the published set ([Y25] Table 3 at the k that u-p can represent,
[Q26] §3.2 for the half model and the monitors). Which side of [Q26]'s half model carries the load is
not stated with the coordinates; see `wave_pulse` for the reading we take.
"""

from __future__ import annotations

import numpy as np

from ..loads import SinePulse
from ..params import Params
from ..scene import Scene
from ._box import box
from .column import _split

FULL_WIDTH = 21.0  # m, [Y25]; the half model is 10.5 m wide


def pulse_params() -> Params:
    """[Y25] Table 3: E = 14.5 MPa, ν = 0.3, n = 0.33, ρs = 2000, ρw = 1000 kg/m³, Kf = 2.2 GPa, with
    k = 1e-4 m/s (where [Y25] found u-p and u-w-p agree; REFERENCE B.3), σc0 = 100 kPa."""
    return Params(E=14.5e6, nu=0.3, n0=0.33, rho_s=2000.0, rho_w=1000.0, Kw=2.2e9, k=1e-4, load=1e5)


def wave_pulse(
    params: Params,
    *,
    name: str = "wave-pulse",
    height: float = 10.0,
    spacing: float = 0.25,
    strip: float = 0.5,
    symmetry_side: str = "right",
    probe_a=(5.0, 10.0),
    probe_b=(8.0, 8.0),
    t_end: float = 0.1,
    snapshot_times=(0.005, 0.02, 0.04),
    neighbor_every: int = 50,
    **scene_options,
) -> Scene:
    """The symmetric half, 10.5 m × ``height``, loaded by σc0 sin(25πt) for t ≤ 0.04 s on a half-strip of
    ``strip`` m at the top, next to the symmetry side.

    Boundary conditions: top drained and free (traction-loaded on the strip), both sides free-slip
    (fixed in x: the symmetry side by symmetry, the far side as in [Y25]) and impermeable, base fixed and
    impermeable.

    ``symmetry_side``: [Q26] gives A = (5, 10) and B = (8, 8) in its half-model coordinates without
    saying where the load is. We read the half model as the left half of [Y25]'s 21 m domain in that
    domain's coordinates: x ∈ [0, 10.5], symmetry side and load at the right (x = 10.5), so B lies
    2.5 m off the axis at 2 m depth (3.2 m from the load centre) and A on the surface 5.5 m off the axis.
    ``symmetry_side="left"`` mirrors the load to x = 0 and keeps the probes where they are (B then
    8 m off the axis): the other reading. ``spacing`` 0.25 m (ours) puts two spacings under the half
    strip; ``t_end`` 0.1 s (ours) covers the pulse and 60 fast-wave transits of the depth.
    """
    from ..materials import NeoHookean

    if symmetry_side not in ("left", "right"):
        raise ValueError(f"symmetry_side must be 'left' or 'right', got {symmetry_side!r}")
    width = FULL_WIDTH / 2
    b = box(width, height, spacing)
    lo, hi = (width - strip, width) if symmetry_side == "right" else (0.0, strip)
    traction = np.zeros_like(b.nodes)
    traction[:, 1] = -b.top_strip(lo, hi)  # the pulse presses down on the strip, per unit σc0
    fixed = np.stack([b.left | b.right, b.base], axis=1)
    return Scene(
        name=name, nodes=b.nodes, points=b.points, volumes=b.volumes, point_spacing=b.point_spacing,
        fixed=fixed, drained=b.top, traction=traction, boundary=b.boundary, material=NeoHookean(),
        load_history=SinePulse(12.5, 0.04), probes=(("A", tuple(probe_a)), ("B", tuple(probe_b))),
        snapshot_times=tuple(snapshot_times), t_end=t_end, neighbor_every=neighbor_every,
        profile_x=float(hi if symmetry_side == "right" else lo), **scene_options,
    )


def fast_wave_arrival(scene: Scene, params: Params, position) -> float:
    """r / Vc [s]: the time the undrained P wave (Eq. 14) needs from the nearest loaded point to
    ``position`` (the load starts at t = 0 with zero value, so this is the onset of the response)."""
    from ..analytic import p_wave_speed

    loaded = scene.nodes[np.abs(scene.traction[:, 1]) > 0]
    r = np.min(np.linalg.norm(loaded - np.asarray(position, float), axis=1))
    p = {k: float(getattr(params, k)) for k in ("E", "nu", "n0", "rho_s", "rho_w", "Kw")}
    return float(r / p_wave_speed(p["E"], p["nu"], p["n0"], p["rho_s"], p["rho_w"], p["Kw"]))


def pulse(**overrides):
    """A 2-D pressure pulse on a saturated half-space (Breuer / Markert, REFERENCE B.3): a dynamic check.

    `pulse_params`; Params fields and builder options may be overridden.
    """
    params, opts = _split(pulse_params(), overrides)
    return wave_pulse(params, **opts), params
