"""Vibrating strip footing on a saturated square stratum (paper §5.2, REFERENCE.md B.1).

The paper gives only Kw = 1e10 Pa, a neo-Hookean skeleton, a harmonic load and results at t = 0.1 s;
geometry, spacing, material and load are in its Fig. 4, which we do not have. Every value below marked
"ours" is our choice, made so that the undrained-incompressible pathology of equal-order u-pw shows:
a low permeability (undrained in 0.1 s), Q = Kw/n ≫ D (incompressible), and a load whose edge, a
stress singularity, excites the pressure modes the discrete divergence cannot see.
"""

from __future__ import annotations

import numpy as np

from ..loads import Harmonic
from ..params import Params
from ..scene import Scene
from ._box import box
from .column import _split


def footing_params() -> Params:
    """Material and load of the footing; only Kw is the paper's.

    - Kw = 1e10 Pa: [N23] §5.2.
    - E = 100 MPa, ν = 0.3 (ours): a stiff clay. With the ~MPa load the paper's 3 MPa pore pressures
      imply, a softer skeleton would settle by more than a nodal spacing in 0.1 s; D = 135 MPa keeps
      Q/D = 250, deep in the incompressible limit.
    - n0 = 0.3, ρs = 2700, ρw = 1000 kg/m³ (ours; REFERENCE B.1 estimates with n ≈ 0.3): Vc = 3.9 km/s.
    - k = 1e-8 m/s (ours, "lower than Li et al.'s", [N23]): c_v = kD/γw = 1.4e-4 m²/s, so the drained
      boundary layer √(c_v t) is 4 mm at 0.1 s: undrained everywhere the grid can resolve.
    - load = 6 MPa (ours): the peak footing pressure. Under the edge the undrained mean total stress is
      about half the footing pressure, so pw there peaks near the paper's ≈ 3 MPa (measured: 3.1 MPa).
    - τ0 = 0.25 (ours; the paper gives none): the middle of the window measured at CFL 0.8 with the leapfrog
      and the projection (τ0 = 0.1 to 0.5 remove the oscillation, τ0 = 1 diverges; smaller τ0 drains
      less through the drained top, benchmarks/scenes_2d.py footing).
    """
    return Params(E=100e6, nu=0.3, n0=0.3, rho_s=2700.0, rho_w=1000.0, Kw=1e10, k=1e-8, load=6e6, tau0=0.25)


def strip_footing(
    params: Params,
    *,
    name: str = "strip-footing",
    width: float = 5.0,
    height: float = 10.0,
    spacing: float = 0.25,
    half_width: float = 1.0,
    frequency: float = 5.0,
    probe_a_depth: float = 1.0,
    probe_b_depth: float = 5.0,
    t_end: float = 0.2,
    snapshot_times=(0.05, 0.1),
    neighbor_every: int = 20,
    **scene_options,
) -> Scene:
    """Symmetric half of the stratum: x ∈ [0, ``width``] (x = 0 the footing's centre line), y ∈ [0, ``height``].

    Boundary conditions: the symmetry side and the far side fixed horizontally and impermeable, the base
    fixed and impermeable, the top drained and free except for the footing pressure
    ``params.load × Harmonic(frequency)(t)`` on 0 ≤ x ≤ ``half_width`` (a flexible strip footing).
    Choices (ours): a 10 m × 10 m square stratum (``width`` 5 m half), a 2 m footing (``half_width`` 1 m,
    a fifth of the stratum, so the base and far side are ≥ 4 footing widths away); ``spacing`` 0.25 m
    (4 spacings under the half footing); ``frequency`` 5 Hz with the (1 - cos)/2 history, so the load
    rises smoothly from zero and peaks at t = 0.1 s, the paper's snapshot time; ``t_end`` 0.2 s is one
    load cycle. Probes (ours) under the
    footing edge x = ``half_width``: A at ``probe_a_depth`` (shallow), B at ``probe_b_depth`` (deep).
    The pw-vs-depth profile line (``profile_x``) is the footing edge.
    """
    from ..materials import NeoHookean

    b = box(width, height, spacing)
    traction = np.zeros_like(b.nodes)
    traction[:, 1] = -b.top_strip(0.0, half_width)  # downward pressure on the strip, per unit load
    fixed = np.stack([b.left | b.right, b.base], axis=1)
    probes = (("A", (half_width, height - probe_a_depth)), ("B", (half_width, height - probe_b_depth)))
    return Scene(
        name=name, nodes=b.nodes, points=b.points, volumes=b.volumes, point_spacing=b.point_spacing,
        fixed=fixed, drained=b.top, traction=traction, boundary=b.boundary, material=NeoHookean(),
        load_history=Harmonic(frequency), probes=probes, snapshot_times=tuple(snapshot_times), t_end=t_end,
        neighbor_every=neighbor_every, profile_x=float(half_width), **scene_options,
    )


def footing(**overrides):
    """The paper's §5.2 vibrating strip footing on a saturated square stratum (Neo-Hookean).

    `footing_params`; Params fields and builder options may be overridden.
    """
    params, opts = _split(footing_params(), overrides)
    return strip_footing(params, **opts), params


def triangle_mesh_footing(spacing: float = 0.25, **options) -> Scene:
    """The strip footing's scene (``strip_footing``'s defaults) on a triangle mesh of its domain: the box
    layout's squares cut in two, one material point per triangle, written with meshio and read back by
    ``from_mesh`` (needs ``pip install "otmjax[mesh]"``). An inf-sup unstable layout (``otmjax.infsup``:
    min λ 7.4e-3 / 2.1e-3 / 5.5e-4 at 1 / 0.5 / 0.25 m against the box's 0.96), which the comparisons of
    benchmarks/stabilization_study.py and the tests run against the box. ``options``: ``from_mesh``'s."""
    import tempfile
    from pathlib import Path

    import meshio

    from .mesh import from_mesh, rectangle_mesh

    box_scene = strip_footing(footing_params(), spacing=spacing)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "footing.msh"
        meshio.write(path, rectangle_mesh(5.0, 10.0, spacing, strips={"footing": ("top", 0.0, 1.0)}),
                     file_format="gmsh22")
        options = {"name": "footing-mesh", "material": box_scene.material, "probes": box_scene.probes,
                   "neighbor_every": box_scene.neighbor_every, **options}
        return from_mesh(path, fixed={"left": "x", "right": "x", "base": "y"}, drained=("top", "footing"),
                         pressure={"footing": {"factor": 1.0, "history": box_scene.load_history}}, **options)

