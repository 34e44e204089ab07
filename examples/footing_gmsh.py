"""Mesh the paper's strip footing (§5.2) with gmsh and write ``footing.msh`` beside this file.

    pip install 'otmjax[mesh]'
    python examples/footing_gmsh.py [--spacing 0.25]
    otmjax run examples/footing.toml --out footing.h5 --plot footing.png

The symmetric half of the stratum, 5 m wide and 10 m deep, a 1 m half footing at the top left: named
boundaries "left" (the symmetry line), "right", "base", "top" (drained, free) and "footing" (drained,
loaded), the body "soil". Unstructured linear triangles of size ``spacing`` (the box version's 0.25 m).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def footing_mesh(path, spacing: float = 0.25, width: float = 5.0, height: float = 10.0, half_width: float = 1.0):
    """Write the footing's mesh to ``path`` (gmsh .msh) and return the path."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("strip-footing")
        geo = gmsh.model.geo
        corners = [(0.0, 0.0), (width, 0.0), (width, height), (half_width, height), (0.0, height)]
        p = [geo.addPoint(x, y, 0.0, spacing) for x, y in corners]
        names = ["base", "right", "top", "footing", "left"]  # the sides, counter-clockwise from (0, 0)
        lines = [geo.addLine(p[i], p[(i + 1) % len(p)]) for i in range(len(p))]
        surface = geo.addPlaneSurface([geo.addCurveLoop(lines)])
        geo.synchronize()
        for name, line in zip(names, lines, strict=True):
            gmsh.model.addPhysicalGroup(1, [line], name=name)
        gmsh.model.addPhysicalGroup(2, [surface], name="soil")
        gmsh.model.mesh.generate(2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return Path(path)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.25, help="element size [m] (default 0.25)")
    parser.add_argument("--out", default=str(Path(__file__).with_name("footing.msh")), help="the .msh to write")
    args = parser.parse_args()
    print(footing_mesh(args.out, args.spacing))
