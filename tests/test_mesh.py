"""Scenes from meshes: the layout and boundary integrals of a triangulation, named groups, a file round
trip, and Terzaghi consolidation on a triangle mesh."""

import jax
import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

import otmjax
from otmjax.loads import Ramp
from otmjax.scenes import (
    from_mesh,
    mesh_layout,
    terzaghi_reference,
)
from otmjax.scenes._box import box
from otmjax.scenes.column import terzaghi_params
from otmjax.scenes.mesh import cuboid_mesh
from otmjax.scenes.mesh import rectangle_mesh as public_rectangle_mesh


def rectangle_mesh(width, height, h, jitter=0.0, seed=0):
    """``scenes.mesh.rectangle_mesh`` (sides "left", "right", "base", "top" as gmsh physical lines, the body
    "soil"), its interior vertices moved by up to jitter x h (an irregular mesh with the same boundary)."""
    mesh = public_rectangle_mesh(width, height, h)
    pts = mesh.points
    interior = (pts[:, 0] > 0) & (pts[:, 0] < width) & (pts[:, 1] > 0) & (pts[:, 1] < height)
    pts[interior, :2] += jitter * h * np.random.default_rng(seed).uniform(-1, 1, (int(interior.sum()), 2))
    return mesh


def test_the_boundary_integrals_of_a_triangulated_box_are_the_box_builders():
    lay = mesh_layout(rectangle_mesh(1.0, 2.0, 0.25))
    ref = box(1.0, 2.0, 0.25)
    order = np.lexsort((lay.nodes[:, 0], lay.nodes[:, 1]))
    ref_order = np.lexsort((ref.nodes[:, 0], ref.nodes[:, 1]))
    np.testing.assert_allclose(lay.nodes[order], ref.nodes[ref_order], atol=1e-15)
    # the same lumped ∮ N n dΓ: the trapezoid rule on each side, by hand in box(), from facets here
    np.testing.assert_allclose(lay.boundary[order], ref.boundary[ref_order], atol=1e-14)
    assert lay.volumes.sum() == pytest.approx(2.0, rel=1e-14) and len(lay.points) == 2 * len(ref.points)
    np.testing.assert_allclose(lay.point_spacing, 0.25, rtol=1e-14)  # the median edge of a half square: h
    assert set(lay.facets) == {"base", "top", "left", "right"} and lay.regions["soil"].all()
    np.testing.assert_allclose(lay.integral("top").sum(axis=0), [0.0, 1.0], atol=1e-14)  # outward, |top| = 1 m


def test_the_boundary_integrals_obey_the_divergence_theorem_on_an_irregular_mesh():
    # ∮ n dΓ = 0 and ∮ x ⊗ n dΓ = V I, which the lumped rule gets exactly for straight facets
    lay = mesh_layout(rectangle_mesh(1.5, 1.0, 0.25, jitter=0.3))
    np.testing.assert_allclose(lay.boundary.sum(axis=0), 0.0, atol=1e-14)
    np.testing.assert_allclose(lay.nodes.T @ lay.boundary, lay.volumes.sum() * np.eye(2), atol=1e-14)
    assert lay.volumes.sum() == pytest.approx(1.5, rel=1e-13)


def test_a_mesh_file_reads_back_with_its_names(tmp_path):
    path = tmp_path / "box.msh"
    meshio.write(path, rectangle_mesh(1.0, 2.0, 0.25), file_format="gmsh22", binary=False)
    direct, read = mesh_layout(rectangle_mesh(1.0, 2.0, 0.25)), mesh_layout(path)
    np.testing.assert_allclose(read.boundary, direct.boundary, atol=1e-14)
    assert set(read.facets) == set(direct.facets) and set(read.regions) == {"soil"}


def test_bad_meshes_and_names_are_refused_with_the_name():
    mesh = rectangle_mesh(1.0, 1.0, 0.5)
    with pytest.raises(ValueError, match=r"no boundary named 'tpo'; its named boundaries are \['base', 'left'"):
        from_mesh(mesh, drained=("tpo",))
    with pytest.raises(ValueError, match="fixed\\['base'\\] = 'q'"):
        from_mesh(mesh, fixed={"base": "q"})
    lines_only = meshio.Mesh(mesh.points, [("line", np.array([[0, 1]]))])
    with pytest.raises(ValueError, match="no triangles or tetrahedra"):
        mesh_layout(lines_only)


def test_terzaghi_consolidation_on_a_triangle_mesh():
    # the D.1 set on a 4 m column of triangles (two points per 0.25 m square), pw at the points near the
    # centre line against the analytic ramp solution at T_v = 0.3; the D.1 bar is 0.5 % L2 (the box column's
    # nodal profile on the 10 m set: 0.37 %, README)
    jax.config.update("jax_enable_x64", True)
    params = terzaghi_params()
    c_v = otmjax.analytic.consolidation_coefficient(*(float(getattr(params, k)) for k in ("E", "nu", "n0", "Kw", "k", "rho_w")))
    height, width = 4.0, 0.5
    t_end = round(0.3 * height**2 / c_v, 3)
    scene = from_mesh(rectangle_mesh(width, height, 0.25), name="mesh-column", fixed={"left": "x", "right": "x", "base": "y"},
                      drained=("top",), pressure={"top": 1.0}, load_history=Ramp(2.0), t_end=t_end,
                      remap_every=20, neighbor_every=5, capacity_slack=1.1)
    res = otmjax.simulate(scene, params, snapshot_times=())
    snap = res.snapshots[-1]
    centre = np.abs(scene.points[:, 0] - 0.25) < 0.2  # points near the centre line
    depth = height - scene.points[centre, 1]
    pw = snap["points_pw"][centre]
    ref = terzaghi_reference(scene, params, depth, snap["t"])
    err = float(np.linalg.norm(pw - ref) / np.linalg.norm(ref))
    assert res.info["diverged_at"] is None and err < 5e-3, err  # measured 5.8e-4 (3,756 steps)


def test_a_tetrahedral_mesh_gives_a_3d_layout_with_exact_boundary_integrals():
    # a 2 x 1 x 1 block of unit cubes, each cut into the 6 Kuhn tetrahedra (no named groups: the boundary
    # is found from the facets of one cell only)
    nx, ny, nz = 2, 1, 1
    grid = np.stack(np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij"), -1)
    pts = grid.reshape(-1, 3).astype(float)
    idx = lambda i, j, k: (i * (ny + 1) + j) * (nz + 1) + k
    tets = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                corner = lambda a, b, c, i=i, j=j, k=k: idx(i + a, j + b, k + c)
                for path in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
                    v, tet = [0, 0, 0], [corner(0, 0, 0)]
                    for axis in path:
                        v[axis] = 1
                        tet.append(corner(*v))
                    tets.append(tet)
    lay = mesh_layout(meshio.Mesh(pts, [("tetra", np.array(tets))]))
    assert lay.dim == 3 and len(lay.points) == 12
    assert lay.volumes.sum() == pytest.approx(2.0, rel=1e-14)
    np.testing.assert_allclose(lay.boundary.sum(axis=0), 0.0, atol=1e-14)
    np.testing.assert_allclose(lay.nodes.T @ lay.boundary, 2.0 * np.eye(3), atol=1e-14)


def test_gmsh_groups_of_two_dimensions_with_one_number_keep_their_names():
    # gmsh numbers physical groups per dimension: Physical Curve("top", 1) and Physical Surface("soil", 1)
    mesh = rectangle_mesh(1.0, 1.0, 0.5)
    tags = mesh.cell_data["gmsh:physical"]
    tags[1][:] = 2  # the surface takes number 2, which the curve "top" has too
    mesh.field_data["soil"] = np.array([2, 2])
    lay = mesh_layout(mesh)
    assert lay.regions["soil"].all() and lay.nodes_on("top").sum() == 3


def test_interfaces_orphans_and_unsupported_cells_are_said():
    mesh = rectangle_mesh(1.0, 1.0, 0.5)
    # a named line through the middle (an interface between layers): a name, not a boundary
    mid = np.array([[3, 4], [4, 5]])  # the vertices at y = 0.5
    inner = meshio.Mesh(mesh.points, [("line", mesh.cells[0].data), ("line", mid), ("triangle", mesh.cells[1].data)],
                        cell_data={"gmsh:physical": [mesh.cell_data["gmsh:physical"][0], np.full(2, 7),
                                                     mesh.cell_data["gmsh:physical"][1]]},
                        field_data=mesh.field_data | {"interface": np.array([7, 1])})
    lay = mesh_layout(inner)
    assert set(lay.interfaces) == {"interface"}
    with pytest.raises(ValueError, match="'interface' names facets inside the mesh"):
        from_mesh(inner, drained=("interface",))
    orphan = meshio.Mesh(np.vstack([mesh.points, [[5.0, 5.0, 0.0]]]), [("triangle", mesh.cells[1].data)])
    with pytest.raises(ValueError, match="1 mesh vertices belong to no triangle"):
        mesh_layout(orphan)
    quads = meshio.Mesh(mesh.points, [("triangle", mesh.cells[1].data), ("quad", np.array([[0, 1, 4, 3]]))])
    with pytest.raises(ValueError, match=r"\['quad'\] cells: otmjax reads linear triangle cells only"):
        mesh_layout(quads)


@pytest.mark.slow  # 27 s cold (the 3-D step's compilation); the tetrahedral layout's integrals stay by default
def test_a_3d_block_consolidates_as_terzaghi_in_its_centre():
    """A 1 x 1 x 2 m block of 768 tetrahedra (h = 0.25 m), rollers on the sides, fixed base, drained top under
    a pressure ramped over 0.1 s: pw on the vertical centre line against 1-D Terzaghi at T_v = 0.31.
    Measured: within 0.76 % of the load at four depths (770 steps, 8.2 us per point-step with K = 192
    neighbours, against ~0.1-0.7 in 2-D: the LME support in 3-D holds ~8x the nodes)."""
    jax.config.update("jax_enable_x64", True)
    params = terzaghi_params()
    H, depths = 2.0, (0.25, 0.5, 1.0, 1.5)
    scene = from_mesh(cuboid_mesh(1.0, 1.0, H, 0.25), name="block", drained=("top",), pressure={"top": 1.0},
                      fixed={"left": "x", "right": "x", "front": "y", "back": "y", "base": "xyz"},
                      load_history=Ramp(0.1), t_end=0.4, remap_every=20, neighbor_every=5,
                      probes=tuple((f"z={z:g}", (0.5, 0.5, H - z)) for z in depths))
    assert scene.dim == 3 and scene.n_points == 768
    res = otmjax.simulate(scene, params, stabilization="none")
    keys = ("E", "nu", "n0", "Kw", "k", "rho_w")
    c_v = otmjax.analytic.consolidation_coefficient(*(float(getattr(params, k)) for k in keys))
    g_le = otmjax.analytic.loading_efficiency(*(float(getattr(params, k)) for k in keys[:4]))
    t = float(res.times[-1])
    ref = otmjax.analytic.terzaghi_ramp(np.array(depths), t, H=H, c_v=c_v, q0=float(params.load), t0=0.1, g_le=g_le)
    got = np.array([res.probes[f"z={z:g}"]["pw"][-1] for z in depths])
    # 1.5 % of the load: twice the measured 0.76 % at this coarse h (the 2-D triangle column at the same h:
    # 0.058 % L2); the profile is 12-56 % of the load, so a wrong dimension or boundary would show
    np.testing.assert_allclose(got, ref, atol=0.015 * float(params.load))
