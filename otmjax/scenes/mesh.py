"""Scenes from meshes (issue 16, part 1): a triangulation (2-D) or tetrahedralization (3-D) read with
``meshio`` becomes nodes (the vertices), one material point per cell (its barycentre, its area or volume),
named regions (cells) and boundaries (facets), and the boundary integrals ∮ N_a n dΓ from the boundary
facets: never by hand."""

from __future__ import annotations

import math
from itertools import combinations
from typing import NamedTuple

import numpy as np

from ..loads import Ramp
from ..scene import Scene

CELLS = {2: "triangle", 3: "tetra"}  # meshio cell types of the bodies
FACETS = {2: "line", 3: "triangle"}  # and of their boundaries
DIMENSION = {"line": 1, "triangle": 2, "tetra": 3}
UNSUPPORTED = {2: ("quad", "triangle6", "quad8", "quad9"), 3: ("hexahedron", "wedge", "pyramid", "tetra10")}


class MeshLayout(NamedTuple):
    """A mesh as otmjax reads it (numpy, SI units).

    ``nodes (Nn, d)``; ``points (P, d)`` cell barycentres; ``volumes (P,)`` cell areas (2-D) or volumes;
    ``point_spacing (P,)`` the median edge length of each cell (LME β = γ/h², the CFL bound);
    ``boundary (Nn, d)`` ∮ N_a n dΓ over the whole boundary, lumped (each facet's measure × its outward
    normal shared equally by its vertices: the trapezoid rule on straight sides); ``regions`` {name: (P,)
    bool} from named cell groups; ``facets`` {name: (F, d) vertex indices} of named boundary facets
    (``normals`` {name: (F, d)} their measure-weighted outward normals); ``interfaces`` {name: (F, d)}
    named facet groups with facets inside the mesh.
    """

    nodes: np.ndarray
    points: np.ndarray
    volumes: np.ndarray
    point_spacing: np.ndarray
    boundary: np.ndarray
    regions: dict
    facets: dict
    normals: dict
    interfaces: dict  # named facet groups inside the mesh (layer interfaces): not boundaries

    @property
    def dim(self) -> int:
        return self.nodes.shape[1]

    def _facets(self, name: str):
        if name in self.interfaces:
            raise ValueError(f"{name!r} names facets inside the mesh (an interface), not on its boundary: a "
                             "boundary condition needs boundary facets")
        if name not in self.facets:
            raise ValueError(f"the mesh has no boundary named {name!r}; its named boundaries are "
                             f"{sorted(self.facets)}")
        return self.facets[name], self.normals[name]

    def nodes_on(self, name: str) -> np.ndarray:
        """(Nn,) mask of the nodes of the named boundary."""
        facets, _ = self._facets(name)
        mask = np.zeros(len(self.nodes), bool)
        mask[facets.ravel()] = True
        return mask

    def integral(self, name: str) -> np.ndarray:
        """(Nn, d) ∮ N_a n dΓ over the named boundary, lumped as ``boundary``."""
        facets, normals = self._facets(name)
        out = np.zeros_like(self.nodes)
        np.add.at(out, facets, np.repeat(normals[:, None, :] / facets.shape[1], facets.shape[1], axis=1))
        return out


def _read(mesh):
    if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
        try:
            import meshio
        except ImportError:
            raise ImportError("reading a mesh file needs meshio: pip install 'otmjax[mesh]'") from None
        return meshio.read(mesh)
    return mesh


def _dimension(mesh) -> int:
    types = {block.type for block in mesh.cells}
    if "tetra" in types:
        return 3
    if "triangle" in types:
        return 2
    raise ValueError(f"the mesh has no triangles or tetrahedra (its cells: {sorted(types)}); otmjax reads "
                     "linear triangles (2-D) and tetrahedra (3-D)")


def _named_blocks(mesh, cell_type: str) -> dict:
    """{name: (n, k) vertex indices} of the cells of ``cell_type`` in each named group: gmsh physical groups
    (field_data + cell_data "gmsh:physical"), else meshio's cell_sets (Abaqus, Exodus, ...)."""
    out = {}
    tags = mesh.cell_data.get("gmsh:physical")
    if tags is not None and mesh.field_data:
        # gmsh numbers physical groups per dimension: (dim, tag) -> name
        names = {(int(v[1]), int(v[0])): name for name, v in mesh.field_data.items()}
        dim = DIMENSION[cell_type]
        for block, block_tags in zip(mesh.cells, tags, strict=True):
            if block.type != cell_type:
                continue
            for tag in np.unique(block_tags):
                if (dim, int(tag)) in names:
                    out.setdefault(names[dim, int(tag)], []).append(block.data[block_tags == tag])
    elif mesh.cell_sets:
        for name, per_block in mesh.cell_sets.items():
            for block, index in zip(mesh.cells, per_block, strict=True):
                if block.type == cell_type and index is not None and len(index):
                    out.setdefault(name, []).append(block.data[np.asarray(index)])
    return {name: np.concatenate(parts) for name, parts in out.items()}


def _measure_and_normal(x, facet, inside):
    """(measure, unit normal pointing away from ``inside``) of a facet with vertex positions ``x``."""
    if x.shape[0] == 2:  # a segment in 2-D
        t = x[1] - x[0]
        n = np.array([t[1], -t[0]])
    else:  # a triangle in 3-D
        n = 0.5 * np.cross(x[1] - x[0], x[2] - x[0])
    measure = float(np.linalg.norm(n))
    if measure <= 0:
        raise ValueError(f"boundary facet {facet.tolist()} has zero measure (repeated or collinear vertices)")
    n = n / measure
    return measure, (n if np.dot(n, x.mean(axis=0) - inside) > 0 else -n)


def mesh_layout(mesh) -> MeshLayout:
    """The ``MeshLayout`` of a ``meshio.Mesh`` or a mesh file (gmsh ``.msh``, VTK, Abaqus, ...): linear
    triangles in 2-D (z = 0 dropped) or tetrahedra in 3-D; named regions and boundaries from the
    mesh's physical groups or cell sets."""
    mesh = _read(mesh)
    d = _dimension(mesh)
    nodes = np.asarray(mesh.points, float)
    if d == 2 and nodes.shape[1] == 3:
        if np.any(np.abs(nodes[:, 2]) > 1e-12 * max(1.0, np.ptp(nodes[:, :2]))):
            raise ValueError("a triangle mesh with z != 0: otmjax's 2-D scenes lie in the x-y plane")
        nodes = nodes[:, :2]
    other = sorted({b.type for b in mesh.cells if b.type in UNSUPPORTED[d]})
    if other:
        raise ValueError(f"the mesh has {other} cells: otmjax reads linear {CELLS[d]} cells only (re-mesh, or "
                         "split them)")
    cells = np.concatenate([b.data for b in mesh.cells if b.type == CELLS[d]]).astype(np.int64)
    orphans = np.setdiff1d(np.arange(len(nodes)), cells)
    if len(orphans):  # they would carry no mass: 1/0 at the first step
        raise ValueError(f"{len(orphans)} mesh vertices belong to no {CELLS[d]} (e.g. vertex {int(orphans[0])} at "
                         f"{nodes[orphans[0]].tolist()}): remove them (meshio: mesh.remove_orphaned_nodes())")
    x = nodes[cells]  # (P, d + 1, d)
    volumes = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / math.factorial(d)  # area or volume
    if np.any(volumes <= 0):
        bad = int(np.argmin(volumes))
        raise ValueError(f"cell {bad} (vertices {cells[bad].tolist()}) has zero area/volume: a degenerate mesh")
    lengths = np.stack([np.linalg.norm(x[:, i] - x[:, j], axis=-1) for i, j in combinations(range(d + 1), 2)], -1)
    spacing = np.median(lengths, axis=1)
    points = x.mean(axis=1)

    # the boundary: facets of exactly one cell, each with its owner's barycentre to orient it outward
    owner = {}
    for c, cell in enumerate(cells):
        for face in combinations(cell.tolist(), d):
            key = tuple(sorted(face))
            owner[key] = None if key in owner else c
    outer = {key: c for key, c in owner.items() if c is not None}
    boundary = np.zeros_like(nodes)
    oriented = {}
    for key, c in outer.items():
        face = np.asarray(key)
        measure, n = _measure_and_normal(nodes[face], face, points[c])
        oriented[key] = measure * n
        boundary[face] += measure * n / d

    facets, normals, interfaces = {}, {}, {}
    for name, faces in _named_blocks(mesh, FACETS[d]).items():
        keys = [tuple(sorted(f.tolist())) for f in faces]
        if any(k not in outer for k in keys):  # e.g. a layer interface: a name, not a boundary
            interfaces[name] = np.asarray(keys, np.int64)
            continue
        facets[name] = np.asarray(keys, np.int64)
        normals[name] = np.asarray([oriented[k] for k in keys])
    regions = {}
    index = {tuple(sorted(c.tolist())): i for i, c in enumerate(cells)}
    for name, group in _named_blocks(mesh, CELLS[d]).items():
        mask = np.zeros(len(cells), bool)
        mask[[index[tuple(sorted(c.tolist()))] for c in group]] = True
        regions[name] = mask
    return MeshLayout(nodes, points, volumes, spacing, boundary, regions, facets, normals, interfaces)


_AXES = {"x": 0, "y": 1, "z": 2}
RAMP_1S = Ramp(1.0)  # the Scene's default load history


def from_mesh(mesh, *, name: str = "mesh", fixed=None, drained=(), pressure=None, material=None,
              materials=None, plates=None, load_history=RAMP_1S, probes=(), t_end: float = 1.0,
              **scene_options) -> Scene:
    """A ``Scene`` on a mesh (a ``meshio.Mesh``, a mesh file or a ``MeshLayout``), conditions by boundary name.

    Arguments:
        fixed: {boundary: components}, components a string of axes ("x", "y", "xy", "xyz").
        drained: boundaries with pw = 0 (the others are impermeable).
        pressure: {boundary: factor}: a pressure factor × ``params.load`` × ``load_history(t)`` pushing on
            the boundary (positive: compression), as the nodal forces -factor ∮ N n dΓ.
        probes: ((name, position), ...) in the initial configuration.
        plates: {boundary: {"force": N/m or N, "history": t -> factor, "tangential": "free" | "fixed"}}:
            a rigid plate under force control on the boundary (``otmjax.plates``; its normal, the
            boundary's outward normal, must lie along an axis).
        materials: {region: law} for the mesh's named cell groups (the others get ``material``). The scene
            has regions when the mesh's named cell groups cover every cell once (layers: per-region
            parameters in ``Params.regions``, "k@clay"); ``materials`` requires that.
    The remaining options go to ``Scene`` (remap_every, neighbor_every, snapshot_times, gravity, ...).
    """
    from ..materials import EhlersEipper

    lay = mesh if isinstance(mesh, MeshLayout) else mesh_layout(mesh)
    d = lay.dim
    fixed_mask = np.zeros_like(lay.nodes, bool)
    for boundary, components in (fixed or {}).items():
        axes = [_AXES.get(c) for c in components]
        if not components or any(a is None or a >= d for a in axes):
            raise ValueError(f"fixed[{boundary!r}] = {components!r}: name the components to fix with "
                             f"{'xyz'[:d]!r} letters, e.g. 'x' or '{'xyz'[:d]}'")
        fixed_mask[np.ix_(lay.nodes_on(boundary), axes)] = True
    drained_mask = np.zeros(len(lay.nodes), bool)
    for boundary in ((drained,) if isinstance(drained, str) else drained):
        drained_mask |= lay.nodes_on(boundary)
    traction = np.zeros_like(lay.nodes)
    for boundary, factor in (pressure or {}).items():
        traction -= float(factor) * lay.integral(boundary)
    material = material or EhlersEipper()
    region_options = _regions(lay, material, materials or {})
    plate_list = tuple(_plate(lay, boundary, spec) for boundary, spec in (plates or {}).items())
    return Scene(**region_options, plates=plate_list,name=name, nodes=lay.nodes, points=lay.points, volumes=lay.volumes, point_spacing=lay.point_spacing,
                 fixed=fixed_mask, drained=drained_mask, traction=traction, boundary=lay.boundary,
                 material=material, load_history=load_history, probes=tuple(probes),
                 t_end=t_end, **scene_options)


def _regions(lay: MeshLayout, material, materials: dict) -> dict:
    """Scene region options from the mesh's named cell groups when they partition the cells, else none."""
    unknown = sorted(set(materials) - set(lay.regions))
    if unknown:
        raise ValueError(f"materials names region(s) {unknown} that the mesh does not have "
                         f"(its named cell groups: {sorted(lay.regions) or 'none'})")
    if not lay.regions:
        return {}
    names = tuple(lay.regions)
    cover = np.sum([lay.regions[r] for r in names], axis=0)
    if np.any(cover != 1):
        if materials:
            raise ValueError(f"the mesh's named cell groups {list(names)} do not cover every cell exactly once "
                             f"({int(np.sum(cover == 0))} cells in none, {int(np.sum(cover > 1))} in several): "
                             "regions with their own laws need a partition")
        return {}
    point_region = np.argmax(np.stack([lay.regions[r] for r in names]), axis=0)
    laws = tuple(materials.get(r, material) for r in names)
    return {"regions": names, "point_region": point_region,
            "region_materials": laws if any(m != material for m in laws) else ()}


def _plate(lay: MeshLayout, boundary: str, spec: dict):
    """A ``Plate`` on a named boundary, its normal the boundary's (which must lie along one axis)."""
    from ..loads import Step
    from ..plates import Plate

    _, normals = lay._facets(boundary)
    total = normals.sum(axis=0)
    axis = int(np.argmax(np.abs(total)))
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if np.any(np.abs(np.abs(unit[:, axis]) - 1.0) > 1e-9) or np.any(np.sign(unit[:, axis]) != np.sign(total[axis])):
        raise ValueError(f"plate on boundary {boundary!r}: its facets' outward normals are not all along one "
                         "axis (a rigid plate needs a straight side along x, y or z)")
    unknown = sorted(set(spec) - {"force", "history", "tangential"})
    if unknown or "force" not in spec:
        raise ValueError(f"plate on boundary {boundary!r}: give 'force' (and optionally 'history', 'tangential'); "
                         f"unknown key(s) {unknown}" if unknown else f"plate on boundary {boundary!r}: 'force' is missing")
    normal = ("+" if total[axis] > 0 else "-") + "xyz"[axis]
    return Plate(boundary, np.flatnonzero(lay.nodes_on(boundary)), normal, float(spec["force"]),
                 spec.get("history", Step()), spec.get("tangential", "free"))


def rectangle_mesh(width: float, height: float, h: float, layers=()):
    """A ``meshio.Mesh`` of a ``width`` × ``height`` rectangle of h × h squares cut into two triangles,
    with gmsh physical groups: the sides "left", "right", "base", "top" and the body "soil", or one cell
    group per layer for ``layers = ((name, thickness), ...)`` top down (interfaces on grid lines)."""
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
