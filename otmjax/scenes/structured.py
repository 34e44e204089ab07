"""Structured meshes as ``meshio.Mesh`` es with gmsh physical groups (the box of the scene files, the tests'
rectangles and blocks): the same path into ``scenes.from_mesh`` as a mesh read from a file; and
``grid_layout``, the ``MeshLayout`` of a tensor grid of quadrilaterals, of which the box and column
builders are made."""

from __future__ import annotations

import numpy as np


def grid_layout(xs, ys, points_per_cell: int = 1):
    """The ``MeshLayout`` of the tensor grid ``xs`` × ``ys`` (increasing node coordinates, m): quadrilateral
    cells with ``points_per_cell``² Gauss points each (``layouts.rectangle``), the sides "left", "right",
    "base", "top" as named boundaries of segments between consecutive nodes, the boundary integrals
    lumped from them as for any mesh (the trapezoid rule along each side), and each point's spacing the
    smallest edge of its cell (LME β = γ/h² and α must resolve the finer direction). The box and column
    builders are made of it."""
    from ..layouts import rectangle
    from .mesh import MeshLayout

    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    lay = rectangle(xs, ys, points_per_cell=points_per_cell)
    nodes, points = np.asarray(lay.nodes, float), np.asarray(lay.points, float)
    ix = np.clip(np.searchsorted(xs, points[:, 0]) - 1, 0, len(xs) - 2)
    iy = np.clip(np.searchsorted(ys, points[:, 1]) - 1, 0, len(ys) - 2)
    spacing = np.minimum(np.diff(xs)[ix], np.diff(ys)[iy])
    index = {(round(float(x), 12), round(float(y), 12)): a for a, (x, y) in enumerate(nodes)}
    node = lambda x, y: index[round(float(x), 12), round(float(y), 12)]
    sides = {"left": ([node(xs[0], y) for y in ys], (-1.0, 0.0)), "right": ([node(xs[-1], y) for y in ys], (1.0, 0.0)),
             "base": ([node(x, ys[0]) for x in xs], (0.0, -1.0)), "top": ([node(x, ys[-1]) for x in xs], (0.0, 1.0))}
    boundary = np.zeros_like(nodes)
    facets, normals = {}, {}
    for name, (line, n) in sides.items():
        facets[name] = np.array([[line[i], line[i + 1]] for i in range(len(line) - 1)], np.int64)
        length = np.linalg.norm(nodes[facets[name][:, 1]] - nodes[facets[name][:, 0]], axis=1)
        normals[name] = length[:, None] * np.asarray(n)[None, :]
        np.add.at(boundary, facets[name], np.repeat(normals[name][:, None, :] / 2, 2, axis=1))
    return MeshLayout(nodes, points, np.asarray(lay.volumes, float), spacing, boundary, {}, facets, normals, {})


def rectangle_mesh(width: float, height: float, h: float, layers=(), strips=None):
    """A ``meshio.Mesh`` of a ``width`` × ``height`` rectangle of h × h squares cut into two triangles,
    with gmsh physical groups: the sides "left", "right", "base", "top" and the body "soil", or one cell
    group per layer for ``layers = ((name, thickness), ...)`` top down (interfaces on grid lines).
    ``strips = {name: (side, lo, hi)}`` names the part lo ≤ s ≤ hi of a side (s its x or y, ends on
    grid lines) apart from the rest of it: a footing, {"footing": ("top", 0.0, 1.0)}."""
    import meshio

    nx, ny = round(width / h), round(height / h)
    if abs(nx * h - width) > 1e-9 * width or abs(ny * h - height) > 1e-9 * height:
        raise ValueError(f"width {width:g} and height {height:g} m must be whole numbers of spacings h = {h:g} m")
    xs, ys = np.linspace(0.0, width, nx + 1), np.linspace(0.0, height, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = lambda i, j: j * (nx + 1) + i
    tris, rows = [], []
    for j in range(ny):
        for i in range(nx):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            tris += [[a, b, c], [a, c, d]]
            rows += [j, j]
    sides = {"base": [[idx(i, 0), idx(i + 1, 0)] for i in range(nx)],
             "top": [[idx(i, ny), idx(i + 1, ny)] for i in range(nx)],
             "left": [[idx(0, j), idx(0, j + 1)] for j in range(ny)],
             "right": [[idx(nx, j), idx(nx, j + 1)] for j in range(ny)]}
    for strip, (side, lo, hi) in (strips or {}).items():
        if side not in sides or strip in sides:
            raise ValueError(f"strip {strip!r}: its side {side!r} must be one of {list(sides)[:4]}, its name new")
        along = 0 if side in ("base", "top") else 1

        def inside(e, along=along, lo=lo, hi=hi):  # a facet's middle within the strip
            return lo < pts[e, along].mean() < hi

        if min(abs(lo / h - round(lo / h)), abs(hi / h - round(hi / h))) > 1e-9 or not lo < hi:
            raise ValueError(f"strip {strip!r}: its ends {lo:g}, {hi:g} m must be grid lines (h = {h:g} m), lo < hi")
        sides[strip] = [e for e in sides[side] if inside(e)]
        sides[side] = [e for e in sides[side] if not inside(e)]
    names = list(sides)
    cell_tag = np.full(len(tris), 10)
    groups = {"soil": 10}
    if layers:
        from ..regions import layer_index

        layer_of = layer_index(layers, height, (np.asarray(rows) + 0.5) * h, ys)  # by the cells' centres
        groups = {str(name): 20 + k for k, (name, _) in enumerate(layers)}
        cell_tag = 20 + layer_of
    lines = np.array([e for n in names for e in sides[n]])
    line_tags = np.array([k + 1 for k, n in enumerate(names) for _ in sides[n]])
    field_data = {n: np.array([k + 1, 1]) for k, n in enumerate(names)}
    field_data.update({n: np.array([tag, 2]) for n, tag in groups.items()})
    return meshio.Mesh(pts, [("line", lines), ("triangle", np.array(tris))],
                       cell_data={"gmsh:physical": [line_tags, cell_tag], "gmsh:geometrical": [line_tags, cell_tag]},
                       field_data=field_data)


def cuboid_mesh(lx: float, ly: float, lz: float, h: float):
    """A ``meshio.Mesh`` of an lx × ly × lz block of h-cubes, each cut into six tetrahedra around its
    main diagonal (the Kuhn subdivision: faces match between cubes), with gmsh physical groups: the faces
    "left"/"right" (x = 0 / lx), "front"/"back" (y = 0 / ly), "base"/"top" (z = 0 / lz), the body "soil"."""
    import meshio

    n = [round(length / h) for length in (lx, ly, lz)]
    if any(abs(k * h - length) > 1e-9 * length for k, length in zip(n, (lx, ly, lz))):
        raise ValueError(f"the block {lx:g} x {ly:g} x {lz:g} m must be whole numbers of spacings h = {h:g} m")
    axes = [np.linspace(0.0, k * h, k + 1) for k in n]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    vid = lambda i, j, k: (i * (n[1] + 1) + j) * (n[2] + 1) + k
    paths = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]  # the order the axes step
    tets = []
    for i in range(n[0]):
        for j in range(n[1]):
            for k in range(n[2]):
                for path in paths:
                    c = [i, j, k]
                    verts = [vid(*c)]
                    for ax in path:
                        c[ax] += 1
                        verts.append(vid(*c))
                    tets.append(verts)
    tets = np.array(tets)
    faces = {}
    names = {(0, 0): "left", (0, 1): "right", (1, 0): "front", (1, 1): "back", (2, 0): "base", (2, 1): "top"}
    for (ax, side), name in names.items():
        level = 0.0 if side == 0 else n[ax] * h
        tris = []
        for tet in tets:
            on = [v for v in tet if abs(pts[v, ax] - level) < 1e-9 * h]
            if len(on) == 3:
                tris.append(on)
        faces[name] = tris
    order = list(names.values())
    tri = np.array([f for name in order for f in faces[name]])
    tri_tags = np.array([t + 1 for t, name in enumerate(order) for _ in faces[name]])
    field_data = {name: np.array([t + 1, 2]) for t, name in enumerate(order)}
    field_data["soil"] = np.array([10, 3])
    return meshio.Mesh(pts, [("triangle", tri), ("tetra", tets)],
                       cell_data={"gmsh:physical": [tri_tags, np.full(len(tets), 10)],
                                  "gmsh:geometrical": [tri_tags, np.full(len(tets), 10)]},
                       field_data=field_data)
