"""Scenes from meshes (issue 16, part 1): a triangulation (2-D) or tetrahedralization (3-D) read with
``meshio`` becomes nodes (the vertices), one material point per cell (its barycentre, its area or volume),
named regions (cells) and boundaries (facets), and the boundary integrals ∮ N_a n dΓ from the boundary
facets: never by hand."""

from __future__ import annotations

import math
from itertools import combinations
from typing import NamedTuple

import numpy as np

from ..conditions import Motion, NamedLoad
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

    def measure(self, name: str) -> np.ndarray:
        """(Nn,) ∮ N_a dΓ over the named boundary (its length or area shared by the facets' vertices)."""
        facets, normals = self._facets(name)
        out = np.zeros(len(self.nodes))
        np.add.at(out, facets, np.repeat(np.linalg.norm(normals, axis=1)[:, None] / facets.shape[1], facets.shape[1], 1))
        return out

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


def from_mesh(mesh, *, name: str = "mesh", fixed=None, drained=(), pressure=None, traction=None, displacement=None,
              material=None, materials=None, plates=None, load_history=RAMP_1S, probes=(), t_end: float = 1.0,
              reactions: bool = True, **scene_options) -> Scene:
    """A ``Scene`` on a mesh (a ``meshio.Mesh``, a mesh file or a ``MeshLayout``), conditions by boundary name.

    Arguments:
        fixed: {boundary: components}, components a string of axes ("x", "y", "xy", "xyz").
        drained: boundaries with pw = 0 (the others are impermeable).
        pressure: {boundary: factor}: a pressure factor × ``params.load`` × ``load_history(t)`` pushing on
            the boundary (positive: compression), as the nodal forces -factor ∮ N n dΓ; or {boundary:
            {"factor": f, "history": t -> factor}}: the same with the boundary's own history.
        traction: {boundary: {"x": fx, "y": fy, ..., "history": t -> factor}}: a traction vector
            (fx, fy, ...) × ``params.load`` [Pa] on the boundary, as the nodal forces t ∮ N dΓ (a shear on a
            side: {"x": 1.0}); with its own history if "history" is given, else ``load_history``'s.
        displacement: {boundary: {"x": m, "y": m, ..., "history": t -> factor}}: the named components of
            the boundary's nodes move to value × history(t) (default history ``Ramp(1.0)``).
        plates: {boundary: {"force": N/m or N, "history": t -> factor, "tangential": "free" | "fixed"}}:
            a rigid plate under force control on the boundary (``otmjax.plates``; its normal, the
            boundary's outward normal, must lie along an axis); with "displacement": m instead of "force",
            under displacement control: its nodes move by displacement × history(t) into the soil.
        reactions: record the force of the soil on every boundary that ``fixed``, ``displacement`` or a
            displacement-controlled plate constrains, on the components it constrains (``Result.reactions``):
            one more pass over the neighbour table per recorded step (2,048 points without re-mapping:
            0.39 → 0.80 µs per point-step recording every step, 0.37 → 0.40 with ``record_every=10``).
        probes: ((name, position), ...) in the initial configuration.
        materials: {region: law} for the mesh's named cell groups (the others get ``material``). The scene
            has regions when the mesh's named cell groups cover every cell once (layers: per-region
            parameters in ``Params.regions``, "k@clay"); ``materials`` requires that.
    The remaining options go to ``Scene`` (remap_every, neighbor_every, snapshot_times, gravity, ...).
    """
    from ..materials import EhlersEipper

    lay = mesh if isinstance(mesh, MeshLayout) else mesh_layout(mesh)
    d = lay.dim
    fixed_mask = np.zeros_like(lay.nodes, bool)
    fixed_axes = {b: _axes(f"fixed[{b!r}]", components, d) for b, components in (fixed or {}).items()}
    for boundary, axes in fixed_axes.items():
        fixed_mask[np.ix_(lay.nodes_on(boundary), axes)] = True
    drained_mask = np.zeros(len(lay.nodes), bool)
    for boundary in ((drained,) if isinstance(drained, str) else drained):
        drained_mask |= lay.nodes_on(boundary)
    traction_force = np.zeros_like(lay.nodes)
    named_loads, tractions = [], []
    for boundary, spec in (pressure or {}).items():
        if isinstance(spec, dict):  # its own history: a named load
            _known(f"pressure[{boundary!r}]", spec, {"factor", "history"})
            named_loads.append(NamedLoad(boundary, spec.get("history", RAMP_1S)))
            tractions.append(-float(spec.get("factor", 1.0)) * lay.integral(boundary))
        else:
            traction_force = traction_force - float(spec) * lay.integral(boundary)
    for boundary, spec in (traction or {}).items():
        if not isinstance(spec, dict) or not set(spec) & set("xyz"[:d]):
            raise ValueError(f"traction[{boundary!r}] = {spec!r}: give {{'x': factor, ..., 'history': t -> factor}}")
        _known(f"traction[{boundary!r}]", spec, set("xyz"[:d]) | {"history"})
        force = lay.measure(boundary)[:, None] * np.array([float(spec.get(c, 0.0)) for c in "xyz"[:d]])[None, :]
        if "history" in spec:
            named_loads.append(NamedLoad(f"{boundary} (traction)", spec["history"]))
            tractions.append(force)
        else:
            traction_force = traction_force + force
    motions = [_motion(lay, boundary, spec) for boundary, spec in (displacement or {}).items()]
    plate_list = []
    for boundary, spec in (plates or {}).items():
        plate = _plate(lay, boundary, spec)
        (motions if isinstance(plate, Motion) else plate_list).append(plate)
    moved, nonzero = np.zeros_like(fixed_mask), np.zeros_like(fixed_mask)
    for motion in motions:  # a component held at zero twice agrees; moved and held, or moved twice, does not
        idx = np.asarray(motion.nodes)
        for i in motion.components():
            clash = (fixed_mask[idx, i] | moved[idx, i]) & (nonzero[idx, i] | (motion.displacement[i] != 0))
            if clash.any():
                raise ValueError(f"displacement on {motion.name!r}: its {'xyz'[i]} component is also fixed or "
                                 f"prescribed on {int(clash.sum())} of its nodes (e.g. node {int(idx[clash][0])} at "
                                 f"{lay.nodes[idx[clash][0]].tolist()}) by another boundary: one condition per component")
            moved[idx, i] = True
            nonzero[idx, i] |= motion.displacement[i] != 0
    supports = ()
    if reactions:
        held = {}  # the components each boundary's own conditions constrain
        for boundary, axes in fixed_axes.items():
            held.setdefault(boundary, set()).update(axes)
        for motion in motions:
            held.setdefault(motion.name, set()).update(motion.components())
        supports = tuple((b, np.flatnonzero(lay.nodes_on(b)), tuple(sorted(c))) for b, c in held.items())
    material = material or EhlersEipper()
    region_options = _regions(lay, material, materials or {})
    return Scene(**region_options, plates=tuple(plate_list), name=name, nodes=lay.nodes, points=lay.points,
                 volumes=lay.volumes, point_spacing=lay.point_spacing, fixed=fixed_mask | moved,
                 drained=drained_mask, traction=traction_force, boundary=lay.boundary, material=material,
                 load_history=load_history, probes=tuple(probes), t_end=t_end, loads=tuple(named_loads),
                 load_tractions=np.stack(tractions) if tractions else None, motions=tuple(motions),
                 supports=supports, **scene_options)


def _axes(where: str, components, d: int) -> list[int]:
    axes = [_AXES.get(c) for c in components] if isinstance(components, str) else [None]
    if not components or any(a is None or a >= d for a in axes):
        raise ValueError(f"{where} = {components!r}: name the components with {'xyz'[:d]!r} letters, e.g. "
                         f"'x' or '{'xyz'[:d]}'")
    return axes


def _known(where: str, spec: dict, allowed: set) -> None:
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(allowed)}")


def _motion(lay: MeshLayout, boundary: str, spec: dict) -> Motion:
    """A prescribed displacement {"x": m, ..., "history": ...} on a named boundary."""
    d = lay.dim
    if not isinstance(spec, dict):
        raise ValueError(f"displacement[{boundary!r}] = {spec!r}: give {{'y': metres, 'history': t -> factor}}")  # noqa: TRY004
    _known(f"displacement[{boundary!r}]", spec, set("xyz"[:d]) | {"history"})
    values = [spec.get(c) for c in "xyz"[:d]]
    return Motion(boundary, np.flatnonzero(lay.nodes_on(boundary)),
                  tuple(None if v is None else float(v) for v in values), spec.get("history", RAMP_1S))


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
    """A ``Plate`` (force control) or a ``Motion`` with a normal (displacement control) on a named boundary,
    its normal the boundary's (which must lie along one axis)."""
    from ..loads import Step
    from ..plates import Plate

    _, normals = lay._facets(boundary)
    total = normals.sum(axis=0)
    axis = int(np.argmax(np.abs(total)))
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if np.any(np.abs(np.abs(unit[:, axis]) - 1.0) > 1e-9) or np.any(np.sign(unit[:, axis]) != np.sign(total[axis])):
        raise ValueError(f"plate on boundary {boundary!r}: its facets' outward normals are not all along one "
                         "axis (a rigid plate needs a straight side along x, y or z)")
    _known(f"plate on boundary {boundary!r}", spec, {"force", "displacement", "history", "tangential"})
    if ("force" in spec) == ("displacement" in spec):
        raise ValueError(f"plate on boundary {boundary!r}: give either 'force' (force control) or 'displacement' "
                         "(displacement control), not " + ("both" if "force" in spec else "neither"))
    normal = ("+" if total[axis] > 0 else "-") + "xyz"[axis]
    nodes = np.flatnonzero(lay.nodes_on(boundary))
    tangential = spec.get("tangential", "free")
    if "force" in spec:
        return Plate(boundary, nodes, normal, float(spec["force"]), spec.get("history", Step()), tangential)
    if tangential not in ("free", "fixed"):
        raise ValueError(f"plate {boundary!r}: tangential = {tangential!r} must be 'free' or 'fixed'")
    into = -float(spec["displacement"]) * (1.0 if total[axis] > 0 else -1.0)  # into the soil: against the normal
    values = [into if i == axis else (0.0 if tangential == "fixed" else None) for i in range(lay.dim)]
    return Motion(boundary, nodes, tuple(values), spec.get("history", RAMP_1S), normal)


from .structured import cuboid_mesh, grid_layout, rectangle_mesh  # noqa: F401 (structured meshes and layouts)
