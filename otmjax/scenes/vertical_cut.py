"""Vertical cut: a rigid strip pushed into saturated Drucker–Prager soil (paper §5.3, REFERENCE.md C).

From the paper: φ = 20°, ψ = 0°, a 1 m imposed displacement of the strip C4 over the 10 s run,
Δt = 1 ms, a regular 12 × 12 discretisation at 0.833 m (so a 10 m × 10 m square). Cohesion, hardening,
E, ν, n, k, densities, Kw, the cone fit and C4 itself are in the paper's Fig. 8, which we do not have:
each value marked "ours" is our choice, with the reason next to it.
"""

from __future__ import annotations

import numpy as np

from ..loads import Ramp
from ..params import Params
from ..scene import Scene
from ._box import box
from .column import _split


def cut_params() -> Params:
    """Soil of the cut. φ = 20°, ψ = 0° are the paper's; the rest is ours.

    - E = 10 MPa, ν = 0.3: a soft soil, so the strip's 1 m is ~1 % elastic and the rest plastic.
    - cohesion c = 20 kPa, hardening H = 0 (perfect plasticity): without gravity the strip's collapse
      pressure is a few c (undrained, ψ = 0: plastic flow is isochoric, so pw cannot relieve it); ~60 kPa
      on a 3.3 m strip, reached after a few cm of the 1 m.
    - n0 = 0.3, ρs = 2700, ρw = 1000 kg/m³.
    - k = 1e-8 m/s: "lowered to reach undrained conditions" ([N23] on its references); c_v ≈ 1.4e-5 m²/s,
      so √(c_v · 10 s) ≈ 1 cm: undrained at the grid's scale over the whole run.
    - Kw = 2.5e8 Pa: Δt = 1 ms must satisfy the CFL bound (Eq. 14) at h = 0.833 m, i.e. Vc ≤ h/Δt = 833 m/s
      (REFERENCE C.1). With Kw = 2.5e8 Pa, Vc = sqrt((D + Kw/n)/ρ) = 622 m/s, so Δt = 1 ms is 0.75 of the
      bound (≤ 0.8, the default factor), while Q/D = 62 keeps the pore water nearly incompressible.
    - τ0 = 0.5 (the solver's default): stable at Δt = 1 ms (0.75 of the bound) to 10 s.
    - load = 1.0: the imposed displacement of the strip is 1 m × Ramp(10 s).
    """
    return Params(E=10e6, nu=0.3, n0=0.3, rho_s=2700.0, rho_w=1000.0, Kw=2.5e8, k=1e-8,
                  cohesion=20e3, phi=20.0, psi=0.0, hardening=0.0, tau0=0.5, load=1.0)


def vertical_cut(
    params: Params,
    *,
    name: str = "vertical-cut",
    size: float = 10.0,
    cells: int = 12,
    strip: float = 10.0 / 3.0,
    points_per_cell: int = 2,
    ramp: float = 10.0,
    t_end: float = 10.0,
    snapshot_times=(1.0, 2.0, 5.0, 10.0),
    neighbor_every: int = 10,
    **scene_options,
) -> Scene:
    """A ``size`` × ``size`` m square at ``cells`` × ``cells`` regular spacing, the vertical cut face at x = 0.

    C4 (ours): the rigid, rough strip 0 ≤ x ≤ ``strip`` on the top, at the crest of the cut: its nodes are
    fixed in x and moved down by ``params.load`` × Ramp(``ramp``)(t). Boundary conditions (ours): the
    cut face x = 0 free and drained; the top outside the strip free and drained, under the strip
    impermeable (a rigid plate); the far side x = ``size`` fixed in x and the base fixed, both
    impermeable. No gravity: the strip alone drives the failure, a wedge pushed out of the face along an
    inclined shear band from the strip's inner edge. ``strip`` = 4 spacings (a third of the width) and
    ``points_per_cell`` = 2 × 2 (ours) give the band a few points across.
    Probes (ours): "footing" under the strip's centre at one spacing depth, "toe" on the face at
    mid-height (where the band should outcrop), "far" at the centre of the square.
    """
    from ..materials import DruckerPrager

    h = size / cells
    b = box(size, size, h, points_per_cell=points_per_cell)
    x = b.nodes[:, 0]
    on_strip = b.top & (x <= strip + 1e-9 * h)
    fixed = np.stack([b.right | on_strip, b.base | on_strip], axis=1)
    prescribed = np.zeros_like(b.nodes)
    prescribed[on_strip, 1] = -1.0  # downward, per unit params.load [m]
    probes = (("footing", (strip / 2, size - h)), ("toe", (0.0, size / 2)), ("far", (size / 2, size / 2)))
    return Scene(
        name=name, nodes=b.nodes, points=b.points, volumes=b.volumes, point_spacing=b.point_spacing,
        fixed=fixed, drained=(b.top & ~on_strip) | b.left, traction=np.zeros_like(b.nodes),
        prescribed=prescribed, boundary=b.boundary,
        material=DruckerPrager(fit="plane_strain", in_plane=True), load_history=Ramp(ramp), probes=probes,
        snapshot_times=tuple(snapshot_times), t_end=t_end, neighbor_every=neighbor_every, profile_x=float(strip),
        **scene_options,
    )


def cut(**overrides):
    """The paper's §5.3 vertical cut: a rigid strip pushed into saturated Drucker–Prager soil.

    `cut_params`; Params fields and builder options may be overridden.
    """
    params, opts = _split(cut_params(), overrides)
    return vertical_cut(params, **opts), params
